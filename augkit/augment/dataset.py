"""``augkit render``: a complete augmented KITTI set, resumable, shardable, byte-reproducible.

Layout written under ``OUT``::

    OUT/training/image_2/NNNNNN.png   augmented image (the input's bytes when unchanged)
    OUT/training/label_2/NNNNNN.txt   input lines (occlusion / 2D box updated where a new car
                                      hides them, every other token as written) + new Car lines
    OUT/training/calib/NNNNNN.txt     copied byte for byte
    OUT/training/velodyne/NNNNNN.bin  --lidar resim (default): the scan with the new cars in it
                                      (augkit.augment.lidar, docs/lidar.md); copy: the input's bytes
    OUT/training/planes/NNNNNN.txt    --planes: the frame's road plane (KITTI / OpenPCDet planes file)
    OUT/training/depth_2/NNNNNN.png   KITTI depth PNG: scene depth with the cars' depth written in
    OUT/training/mask_2/NNNNNN.png    visible instance masks, value = label line + 1
    OUT/ImageSets/train.txt           every frame of the run (written when all are done)
    OUT/manifest.jsonl                one record per frame (written when all are done)
    OUT/render_config.json            the run's settings; a later run into OUT must match them
    OUT/.render/NNNNNN.json           per-frame records: a frame is done when its record exists
    OUT/preview/                      --preview: before / after PNGs and the histogram PNG

Each frame's generator is ``np.random.default_rng([seed, int(frame_id)])``, so a frame's
bytes depend on nothing but the seed, the settings and its own inputs: not on ``--workers``,
``--shard`` or on being resumed. Every file is written atomically and the frame's record last,
so a run killed at any moment leaves only complete frames (plus temporary files, removed on
the next start) and resumes with the frames that have no record.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from augkit.augment.frame import AugmentConfig, AugmentedFrame, Augmenter, FrameInputs, augment_frame
from augkit.errors import KittiFormatError, RenderError
from augkit.formats.manifest import read_frame_record, record_text, write_manifest
from augkit.io import atomic_path, sha256_16
from augkit.pipeline.runner import Done, FileJournal, Overlap, clean_temporaries, open_settings, run_items, shard_frames

_RECORDS = ".render"


def check_out_dir(root: Path, out: Path) -> None:
    """OUT may be neither ROOT nor inside it (the input must never be touched)."""
    r, o = Path(root).resolve(), Path(out).resolve()
    top = r.parent if r.name == "training" else r
    for base in (r, top):
        if o == base or o.is_relative_to(base):
            raise RenderError(f"--out {out} lies inside the input dataset {base}; choose a folder outside it")
    if r.is_relative_to(o):
        raise RenderError(f"--out {out} contains the input dataset {r}; choose a folder beside it")


def run_settings(
    cfg: AugmentConfig, seed: int, library, depth_dir, frames: list[str], lidar=None, planes: bool = False
) -> dict:
    """What the bytes of the output depend on (besides the inputs): compared on every start
    (``lidar``: :class:`augkit.augment.lidar.LidarConfig`, default resimulated returns)."""
    from augkit.augment.lidar import LidarConfig

    return {
        "lidar": asdict(lidar or LidarConfig()),
        "planes": bool(planes),
        "config": json.loads(json.dumps(asdict(cfg))),
        "seed": int(seed),
        "meshlib_index_sha256": sha256_16(library.index_path),
        "meshes_excluded": [f"{f}: {why}" for _, f, why in getattr(library, "excluded", [])],
        "meshes_ungraded": int(getattr(library, "n_ungraded", 0)),
        "depth_dir": None if depth_dir is None else str(Path(depth_dir).resolve()),
        "frames_sha256": hashlib.sha256(",".join(sorted(frames)).encode()).hexdigest()[:16],
        "n_frames": len(frames),
    }


_OUTPUTS = (
    ("image_2", "png"),
    ("label_2", "txt"),
    ("calib", "txt"),
    ("velodyne", "bin"),
    ("depth_2", "png"),
    ("mask_2", "png"),
    ("planes", "txt"),
)


def _start_over(out: Path, frames: list[str]) -> None:
    """build-dataset's answer to OUT made with other settings: the records, the manifest and
    the outputs of frames no longer asked for are removed (the others are overwritten as they
    are redone)."""
    keep = set(frames)
    for rec in sorted((out / _RECORDS).glob("[0-9]*.json")):
        if rec.stem not in keep:
            for sub, ext in _OUTPUTS:
                (out / "training" / sub / f"{rec.stem}.{ext}").unlink(missing_ok=True)
            (out / "preview" / f"{rec.stem}.png").unlink(missing_ok=True)
        rec.unlink()
    for p in (out / "manifest.jsonl", out / "ImageSets" / "train.txt", out / "preview" / "histogram.png"):
        p.unlink(missing_ok=True)


def _temporary_folders(out: Path) -> list[Path]:
    """Where a killed run can leave temporary files."""
    return [out / "training" / sub for sub, _ in _OUTPUTS] + [out / _RECORDS, out / "preview", out, out / "ImageSets"]


def _copy(src: Path, dst: Path) -> None:
    """``dst`` gets the bytes of ``src`` (not decoded), atomically. A copy, never a hard link:
    a user writing into an output file in place would change the input dataset."""
    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)


def _write_file(path: Path, data: bytes) -> None:
    """Write a frame's file (PNG or label bytes) atomically: a temporary file renamed over
    ``path``, without fsync (a killed run leaves the complete file or none; the frame's record,
    written last, is the one file synced)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)


def _depth_u16(depth_m: np.ndarray) -> np.ndarray:
    """``round(depth * 256)`` as uint16 in float32 (exact: a power-of-two scale), the same
    values as ``augkit.kitti.depth_to_png_u16`` without its float64 copies."""
    from augkit.kitti.images import MAX_DEPTH_M

    d = np.asarray(depth_m, dtype=np.float32)
    lo, hi = float(d.min()), float(d.max())
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo < 0 or hi > MAX_DEPTH_M:
        raise ValueError(f"depth must lie in [0, {MAX_DEPTH_M:.2f}] m without NaN, got [{lo:.3f}, {hi:.3f}]")
    return np.rint(d * np.float32(256.0)).astype(np.uint16)


# -- per-frame work (runs in the workers) -----------------------------------------------------

_STATE: dict = {}


def _init_worker(
    meshlib,
    cfg: AugmentConfig,
    root: str,
    out: str,
    seed: int,
    depth_dir,
    preview: bool,
    lidar=None,
    planes: bool = False,
) -> None:
    """The state of :func:`process_frame` in this process (a worker's threads are set by the
    runner, :func:`augkit.pipeline.runner.set_threads`)."""
    from augkit.augment.meshlib import MeshLibrary

    # In-process runs hand over the library they validated (its meshes are loaded already).
    lib = meshlib if isinstance(meshlib, MeshLibrary) else MeshLibrary(meshlib, cfg.min_mesh_quality)
    _STATE.update(
        library=lib,
        cfg=cfg,
        root=Path(root),
        out=Path(out),
        seed=seed,
        depth_dir=None if depth_dir is None else Path(depth_dir),
        preview=preview,
    )
    from augkit.augment.lidar import LidarConfig

    _STATE.update(lidar=lidar or LidarConfig(), planes=bool(planes))


def frame_rng(seed: int, frame_id: str) -> np.random.Generator:
    """The generator of one frame (independent of worker, shard and order)."""
    return np.random.default_rng([int(seed), int(frame_id)])


def scene_depth_of(frame, depth_dir: Path | None, points_rect=None):
    """(depth (H, W) float32 or None, source) — ``--depth DIR`` if given, else LIDAR completion."""
    from augkit.kitti import read_depth

    W, H = frame.image_size
    if depth_dir is not None:
        p = depth_dir / f"{frame.frame_id}.png"
        if not p.is_file():
            raise KittiFormatError(p, "--depth has no depth map for this frame")
        d = read_depth(p)
        if d.shape != (H, W):
            raise KittiFormatError(p, f"depth map is {d.shape[1]} x {d.shape[0]}, the image is {W} x {H}")
        return d, "given"
    if frame.points_velo is not None:
        from augkit.depth import complete_depth

        if points_rect is None:
            points_rect = frame.calib.velo_to_rect(frame.points_velo)
        return complete_depth(points_rect, frame.calib.P2, frame.image_size), "lidar"
    return None, "none"


def prepare_frame(frame_id: str) -> tuple:
    """Read one frame, complete its depth and prepare its scene (no GL): ``(frame,
    input_mask, depth, source, scene, seconds_load, seconds_depth, seconds_scene)``. Runs on
    a reader thread for the next frame while the current one is rendered."""
    from augkit.augment.frame import prepare_scene
    from augkit.kitti import load_frame, read_mask

    st = _STATE
    root = st["root"]
    t0 = time.perf_counter()
    frame = load_frame(root, frame_id)
    mpath = root / "mask_2" / f"{frame_id}.png"
    input_mask = read_mask(mpath, frame.image_size, len(frame.labels)) if mpath.is_file() else None
    points_rect = None if frame.points_velo is None else frame.calib.velo_to_rect(frame.points_velo)
    t1 = time.perf_counter()
    depth, source = scene_depth_of(frame, st["depth_dir"], points_rect)
    t2 = time.perf_counter()
    scene = prepare_scene(
        frame,
        st["library"],
        st["cfg"],
        rng=frame_rng(st["seed"], frame_id),
        scene_depth=depth,
        depth_source=source,
        input_mask=input_mask,
        points_rect=points_rect,
        vehicles=dataset_vehicles(root, st["cfg"]),
    )
    return frame, input_mask, depth, source, scene, t1 - t0, t2 - t1, time.perf_counter() - t2


def dataset_vehicles(root, cfg: AugmentConfig):
    """The labelled vehicles of every label file of ``root`` when a prior reads them (the
    ``labels`` / ``dataset`` heading prior's fallback, ``--placement-prior labels``), else
    None; read once per process (every worker reads the same files: the same prior whatever
    the shard)."""
    pcfg = cfg.placement
    if pcfg.heading_prior == "none" and pcfg.placement_prior == "uniform":
        return None
    key = ("vehicles", str(root))
    if key not in _STATE:
        from augkit.placement.heading import DatasetVehicles

        _STATE[key] = DatasetVehicles.from_root(root)
    return _STATE[key]


def process_frame(frame_id: str, *, timings: dict | None = None, writer=None, prepared=None) -> dict:
    """Augment and write one frame (in a worker; state from :func:`_init_worker`); returns its record.

    ``writer``: a ``concurrent.futures`` executor; the PNG encoding and file writing then run
    there (overlapping the next frame) and the returned record carries the future as
    ``"_written"`` (the caller must wait for it; its result is the complete record). The
    frame's record (``OUT/.render/``) is not written here: the runner journals it once the
    frame's files are written. ``prepared``: :func:`prepare_frame`'s result (or a future of
    it) when the caller read the frame ahead.
    """
    from augkit.augment.png import encode_png
    from augkit.render import get_renderer

    st = _STATE
    out = st["out"]
    t = timings if timings is not None else {}
    if prepared is None:
        prepared = prepare_frame(frame_id)
    elif hasattr(prepared, "result"):
        prepared = prepared.result()
    frame, input_mask, depth, source, scene, dt_load, dt_depth, dt_scene = prepared
    t2 = time.perf_counter()
    renderer = get_renderer(*frame.image_size)
    res: AugmentedFrame = augment_frame(
        FrameInputs(frame, depth, source, input_mask),
        Augmenter(st["cfg"], st["library"], renderer),
        scene=scene,
        timings=t,
    )
    t3 = time.perf_counter()
    rec = {**res.record, "seed": int(st["seed"]), "frame_seed": [int(st["seed"]), int(frame_id)]}

    def write() -> dict:
        from augkit.augment.lidar import frame_outputs

        # The scan (--lidar resim) and the road plane: here, so that with a writer thread the
        # resimulation overlaps the next frame's render; the record (written last) gets its fields.
        scan_bytes, plane = frame_outputs(
            frame, res, scene.ground, st["library"], st["lidar"], st["planes"], st["seed"], rec, t
        )
        tw = time.perf_counter()
        tr = out / "training"
        if res.changed:
            _write_file(tr / "image_2" / f"{frame_id}.png", encode_png(res.image))
            _write_file(tr / "label_2" / f"{frame_id}.txt", res.label_text.encode("utf-8"))
        else:  # written unchanged: the input's bytes
            _copy(frame.path("image_2"), tr / "image_2" / f"{frame_id}.png")
            _copy(frame.path("label_2"), tr / "label_2" / f"{frame_id}.txt")
        _write_file(tr / "depth_2" / f"{frame_id}.png", encode_png(_depth_u16(res.depth)))
        m = res.mask
        _write_file(
            tr / "mask_2" / f"{frame_id}.png", encode_png(m.astype(np.uint8 if m.max(initial=0) < 256 else np.uint16))
        )
        _copy(frame.path("calib"), tr / "calib" / f"{frame_id}.txt")
        if scan_bytes is not None:  # --lidar resim with new cars: the resimulated scan
            _write_file(tr / "velodyne" / f"{frame_id}.bin", scan_bytes)
        elif frame.path("velodyne").is_file():
            _copy(frame.path("velodyne"), tr / "velodyne" / f"{frame_id}.bin")
        if plane is not None:
            _write_file(tr / "planes" / f"{frame_id}.txt", plane.encode("ascii"))
        if st["preview"]:
            from augkit.augment.preview import draw_before_after

            draw_before_after(frame, res, out / "preview" / f"{frame_id}.png")
        t["write"] = t.get("write", 0.0) + time.perf_counter() - tw
        return rec

    t["load"] = t.get("load", 0.0) + dt_load
    t["depth_completion"] = t.get("depth_completion", 0.0) + dt_depth
    t["scene"] = t.get("scene", 0.0) + dt_scene
    t["augment_total"] = t.get("augment_total", 0.0) + t3 - t2
    if writer is None:
        return write()
    return {**rec, "_written": writer.submit(write)}


def _done(frame_id: str, rec: dict) -> list[Done]:
    # The frame's record, journaled last: a frame is done when OUT/.render/NNNNNN.json exists.
    return [Done(frame_id, record_text(rec), rec)]


def _job(frame_id: str) -> list[Done]:
    return _done(frame_id, process_frame(frame_id))


def _overlapped(frame_id: str, prepared, writer):
    written = process_frame(frame_id, writer=writer, prepared=prepared)["_written"]
    # (the writes complete the record, with the resimulated scan's fields: the future's result)
    return written, lambda: _done(frame_id, written.result())


#: render's in-process pipeline: frame i + 1 is read (and its depth completed) on a reader
#: thread and frame i - 1's PNGs encoded and written on a writer thread while frame i renders.
_OVERLAP = Overlap(prepare_frame, _overlapped)


# -- the run --------------------------------------------------------------------------------


@dataclass(frozen=True)
class RenderSummary:
    """What a run did."""

    out: Path
    n_frames: int
    n_done_before: int
    n_augmented: int
    n_unchanged: int
    n_cars: int
    complete: bool
    seconds: float


@dataclass(frozen=True)
class RenderInputs:
    """A render run's inputs once checked (:func:`check_render_inputs`)."""

    root: Path
    """The folder holding ``image_2/``, ``calib/`` and ``label_2/`` (the root or its ``training/``)."""
    frames: list[str]
    """The frames to render: sorted, without repeats, each with its image, calib and label file."""
    cfg: AugmentConfig
    """The configuration as given, with ``road_masks`` made absolute."""
    depth_dir: str | None
    """Scene depth maps (every frame's checked) as given, or None (completed LIDAR)."""


def check_render_inputs(
    kitti_root, out, *, cfg: AugmentConfig = AugmentConfig(), frames: list[str] | None = None, depth_dir=None
) -> RenderInputs:
    """Resolve the KITTI root, check that ``out`` lies outside it, list the frames and check that
    each has its files, its depth map (``depth_dir``) and its road mask (``cfg.road_masks``), all
    before anything is written. :func:`render_dataset` calls it; build-dataset calls it once,
    before its first stage, and hands the result to render_dataset (``checked``).

    Raises
    ------
    RenderError : OUT inside ROOT (or holding it), no frames, a ``--depth`` or ``--road-masks``
        path that is not a folder.
    KittiFormatError : not a KITTI root, a frame without its files, a bad depth map or road mask
        (names the file).
    """
    from augkit.kitti import list_frames, resolve_root

    root = resolve_root(kitti_root)
    check_out_dir(root, Path(out))
    have = list_frames(root)
    all_frames = sorted(set(frames if frames is not None else have))
    if not all_frames:
        raise RenderError(f"{root}: no frames to render")
    have_set = set(have)
    missing = [f for f in all_frames if f not in have_set]
    if missing:
        raise KittiFormatError(
            root,
            f"frame {missing[0]} has no image / calib / label file"
            + (f" ({len(missing)} frames missing)" if len(missing) > 1 else ""),
        )
    if depth_dir is not None:
        if not Path(depth_dir).is_dir():
            raise RenderError(f"--depth {depth_dir}: not a directory")
        from augkit.augment.frame import check_frame_pngs

        # every frame's map, before anything is written (a bad map of a late frame used to stop
        # the run when that frame was reached, after the earlier frames had been written)
        check_frame_pngs(depth_dir, root, all_frames, option="--depth", missing="depth map", noun="depth map")
    if cfg.road_masks is not None:
        if not Path(cfg.road_masks).is_dir():
            raise RenderError(f"--road-masks {cfg.road_masks}: not a directory")
        from dataclasses import replace

        from augkit.augment.frame import check_road_masks

        check_road_masks(cfg.road_masks, root, all_frames)  # every frame's, before anything is written
        cfg = replace(cfg, road_masks=str(Path(cfg.road_masks).resolve()))
    return RenderInputs(root, all_frames, cfg, depth_dir)


def render_dataset(
    kitti_root,
    meshlib,
    out,
    *,
    cfg: AugmentConfig = AugmentConfig(),
    seed: int = 0,
    workers: int = 1,
    shard: tuple[int, int] = (1, 1),
    frames: list[str] | None = None,
    depth_dir=None,
    preview: bool = False,
    progress: bool = True,
    redo_if_changed: bool = False,
    lidar=None,
    planes: bool = False,
    executor=None,
    checked: RenderInputs | None = None,
) -> RenderSummary:
    """Render an augmented KITTI set into ``out`` (see the module docstring for the layout).

    Parameters
    ----------
    kitti_root : KITTI object root (holds ``training/``, or is it); read only.
    meshlib : mesh library folder (``index.jsonl`` + GLBs).
    out : output folder, outside ``kitti_root``.
    cfg : :class:`AugmentConfig`.
    seed : the run's seed (frame ``f`` uses ``default_rng([seed, int(f)])``).
    workers : processes (``spawn``; 1 = this process). Output bytes do not depend on it.
    shard : ``(K, N)``: this run does frames ``K-1, K-1+N, ...`` of the sorted frame list.
    frames : frame ids (default: every frame of the root).
    depth_dir : folder of KITTI depth PNGs for the scene depth (default: completed LIDAR).
    preview : write before / after PNGs per frame and, at the end, the histogram PNG.
    redo_if_changed : when OUT was made with other settings (another library, frames, seed),
        start over instead of failing (build-dataset, whose library grows with its frames).
    lidar : :class:`augkit.augment.lidar.LidarConfig` (default: resimulated returns, ``mode="resim"``).
    planes : write ``training/planes/NNNNNN.txt`` (the road plane) for frames that have one.
    executor : :mod:`augkit.pipeline.executors` executor (default: ``LocalExecutor(workers)``).
    checked : what ``check_render_inputs(kitti_root, out, cfg=cfg, frames=frames,
        depth_dir=depth_dir)`` returned, when the caller has checked the inputs already
        (build-dataset, once, before its first stage): its root, frames, cfg and depth_dir are
        used and not checked again.

    Raises
    ------
    RenderError : OUT inside ROOT, OUT made with other settings, bad shard, a bad ``--depth`` or
        ``--road-masks`` folder.
    MeshLibraryError : a library entry that does not parse or load (before anything is written).
    KittiFormatError : a bad input file (names it; frames done before stay valid).
    """
    from augkit.augment.meshlib import MeshLibrary

    t_start = time.perf_counter()
    inputs = checked
    if inputs is None:
        inputs = check_render_inputs(kitti_root, out, cfg=cfg, frames=frames, depth_dir=depth_dir)
    root, all_frames, cfg, depth_dir = inputs.root, inputs.frames, inputs.cfg, inputs.depth_dir
    out = Path(out)
    k, n = shard
    if not 1 <= k <= n:
        raise RenderError(f"shard must satisfy 1 <= K <= N, got {k}/{n}")
    if workers < 1:
        raise RenderError(f"--workers must be >= 1, got {workers}")
    if executor is None:
        from augkit.pipeline.executors import LocalExecutor

        executor = LocalExecutor(workers)
    library = MeshLibrary(meshlib, cfg.min_mesh_quality)
    library.validate()
    from augkit.augment.lidar import LidarConfig, check_library

    lidar = lidar or LidarConfig()
    check_library(library)
    settings = run_settings(cfg, seed, library, depth_dir, all_frames, lidar, planes)
    vehicles = dataset_vehicles(root, cfg)  # (fails on a bad label file before anything is written)
    if vehicles is not None:
        settings["label_vehicles"] = {"sha256": vehicles.sha256, "n": len(vehicles), "files": vehicles.n_files}
    out.mkdir(parents=True, exist_ok=True)
    open_settings(
        out / "render_config.json",
        settings,
        prior=(out / "render_config.json").is_file(),
        error=RenderError,
        on_change=(lambda: _start_over(out, all_frames)) if redo_if_changed else None,
    )
    clean_temporaries(_temporary_folders(out))
    mine = shard_frames(all_frames, k, n)
    rec_dir = out / _RECORDS
    journal = FileJournal(rec_dir)
    done_before = [f for f in mine if journal.has(f)]
    todo = [f for f in mine if f not in set(done_before)]

    init = (
        cfg,
        str(root),
        str(out),
        int(seed),
        None if depth_dir is None else str(depth_dir),
        bool(preview),
        lidar,
        planes,
    )
    # In this process the library validated above is handed over (its meshes are loaded).
    run_items(
        _job,
        todo,
        journal=journal,
        executor=executor,
        init=_init_worker,
        init_args=(str(library.root), *init),
        local_init_args=(library, *init),
        overlap=_OVERLAP,
        desc="render",
        unit="frame",
        total=len(mine),
        initial=len(done_before),
        progress=progress,
        shared=out,
    )

    complete = all((rec_dir / f"{f}.json").is_file() for f in all_frames)
    if complete:
        _finish(out, all_frames, preview)
    recs = [read_frame_record(rec_dir / f"{f}.json") for f in mine]
    return RenderSummary(
        out,
        len(mine),
        len(done_before),
        sum(r.augmented for r in recs),
        sum(not r.augmented for r in recs),
        sum(len(r.cars) for r in recs),
        complete,
        time.perf_counter() - t_start,
    )


def _finish(out: Path, frames: list[str], preview: bool) -> None:
    """manifest.jsonl and ImageSets/train.txt, in frame order (the same bytes for any shard)."""
    from augkit.kitti import write_split

    write_manifest(out / "manifest.jsonl", [read_frame_record(out / _RECORDS / f"{f}.json") for f in frames])
    write_split(out / "ImageSets" / "train.txt", frames)
    if preview:
        from augkit.augment.preview import draw_histograms

        draw_histograms(out, frames, out / "preview" / "histogram.png")
