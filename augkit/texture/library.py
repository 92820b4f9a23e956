r"""The mesh library: every selected SHAPES.jsonl record -> one textured GLB + one index record.

Layout (``docs/pipeline_formats.md``, "MESHLIB/")::

    MESHLIB/index.jsonl          one record per mesh, SHAPES.jsonl order (frame, then label line)
    MESHLIB/meshes/NNNNNN_K.glb  the textured mesh of label line K of frame NNNNNN
    MESHLIB/.work/NNNNNN_K.json  resume state: the record, its input key and the GLB's SHA-256

Per record: decode the latent (:meth:`ShapeSpace.decode_mesh`, scaled to ``dims_lhw``), place
it by the label box, texture it from ``image_2`` (:func:`augkit.texture.texturing.texture_mesh`)
with the other labelled objects (their fitted meshes where SHAPES.jsonl has them, else their
boxes) and the scene's LIDAR as occluders, write the GLB atomically.

Resumable: a record whose input key (the record and every record of its frame, the frame's
files, the shape space, the texture settings, :data:`FORMAT_VERSION`) matches its ``.work``
state and whose GLB is intact is not computed again. The index is written last, atomically.
Records that cannot be meshed are reported (:class:`~augkit.texture.records.RecordError`) and
skipped; the rest of the library is still written. Same inputs -> same bytes, whatever
``workers``.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from augkit.errors import AugkitError, EmptyIsosurfaceError, KittiFormatError, MeshLibraryError
from augkit.formats import meshlib as meshlib_format
from augkit.formats.meshlib import write_index
from augkit.formats.quality import grade
from augkit.geometry import (
    box_center,
    box_dims_lhw,
    box_to_corners,
    ego_to_allo,
    matrix_to_quat,
    project,
    yaw_ego_to_allo,
    yaw_to_matrix,
)
from augkit.io import atomic_write_bytes, sha256_file
from augkit.kitti import load_frame, read_mask, resolve_root
from augkit.kitti.reflectance import reflectance_fields
from augkit.pipeline.executors import LocalExecutor
from augkit.pipeline.runner import Done, FileJournal, clean_temporaries, run_items
from augkit.resources import bundled_space_path
from augkit.shape.space import ShapeSpace, decoding_space
from augkit.texture.glb import glb_bytes
from augkit.texture.records import RecordError, ShapeRecord, file_sha256_16, read_shapes
from augkit.texture.texturing import TextureConfig, texture_mesh
from augkit.texture.visibility import object_rasters, occluder_map

#: Version of the texturing; part of every resume key (bump it when the output changes).
#: 2: clean-pixel texel selection (no foreign pixels) and the quality fields of the index.
FORMAT_VERSION = 2


@dataclass(frozen=True)
class LibraryResult:
    """What :func:`extract_library` did."""

    out_dir: Path
    index_path: Path
    entries: list = field(default_factory=list)
    """The index records written (dicts, index order)."""
    errors: list = field(default_factory=list)
    """:class:`RecordError` per record that could not be meshed (bad lines of SHAPES.jsonl too)."""
    n_selected: int = 0
    """Records selected by ``min_quality``."""
    n_reused: int = 0
    """Meshes found complete from an earlier run and not computed again."""
    seconds: float = 0.0


def _json_line(obj: dict) -> str:
    return json.dumps(obj, sort_keys=True, ensure_ascii=False, allow_nan=False)


def _frame_files(kitti_dir: Path, frame: str, masks_dir: Path | None) -> dict:
    out = {}
    for sub, ext in (("image_2", "png"), ("calib", "txt"), ("label_2", "txt"), ("velodyne", "bin")):
        p = kitti_dir / sub / f"{frame}.{ext}"
        out[sub] = sha256_file(p) if p.is_file() else None
    if masks_dir is not None:
        p = masks_dir / f"{frame}.png"
        out["mask"] = sha256_file(p) if p.is_file() else None
    return out


def _input_key(rec: ShapeRecord, frame_recs: list[ShapeRecord], files: dict, space_sha: str, cfg: TextureConfig) -> str:
    blob = _json_line(
        {
            "version": FORMAT_VERSION,
            "cfg": asdict(cfg),
            "space": space_sha,
            "files": files,
            "target": rec.reproducible,
            "frame": [r.reproducible for r in frame_recs],
        }
    )
    return hashlib.sha256(blob.encode()).hexdigest()


def source_figures(rec: ShapeRecord, labels, P2: np.ndarray, stats: dict, crop) -> dict:
    """The quality fields of a mesh's index record (``docs/pipeline_formats.md``, "MESHLIB/"):
    the source's size in the image, the label's and the measured truncation / occlusion, the
    texture's contamination estimate and crop, and the fit figures of its SHAPES.jsonl record."""
    box = rec.box
    uv, d = project(box_to_corners(box), P2)
    height = float(uv[:, 1].max() - uv[:, 1].min()) if (d > 0.05).all() else 0.0
    k = rec.label_index
    raw = rec.raw

    def num(v):
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) else None

    return {
        "height_px": round(height, 3),
        "texels_per_m": round(float(P2[1, 1] / box[2]), 4) if box[2] > 0 else 0.0,
        "truncation_label": round(float(labels.truncated[k]), 4),
        "occlusion_label": int(labels.occluded[k]),
        "truncation": float(stats["truncation"]),
        "occluded": float(stats["occluded"]),
        "contamination": float(stats["contamination"]),
        "texture_crop": [int(v) for v in crop],
        "fit": {
            "mask_iou": num(raw.get("mask_iou")),
            "points_to_surface_m": num(raw.get("points_to_surface_m")),
            "ok": bool(rec.quality_ok),
        },
    }


def index_entry(
    rec: ShapeRecord, coverage: dict, n_faces: int, occluders: str, texture_size, figures: dict | None = None
) -> dict:
    """The index record of a mesh (``docs/pipeline_formats.md``; extra keys ``occluders``, ``texture_wh``).

    ``figures`` (:func:`source_figures`) adds the quality fields and the ``quality`` verdict
    (:func:`augkit.formats.quality.grade`)."""
    box = rec.box
    c = box_center(box)
    q = matrix_to_quat(ego_to_allo(yaw_to_matrix(box[6]), c))
    seen = round(float(coverage["seen"]), 6)
    mirrored = round(float(coverage["mirrored"]), 6)
    return {
        "file": f"meshes/{rec.stem}.glb",
        "frame": rec.frame,
        "label_index": rec.label_index,
        "class": rec.cls,
        "dims_lhw": [float(v) for v in rec.dims_lhw],
        "box": [float(v) for v in box],
        "alpha": float(yaw_ego_to_allo(box[6], box[0], box[2])),
        "allo_quat_wxyz": [float(v) for v in q],
        "distance_m": float(np.linalg.norm(c)),
        "latent": [float(v) for v in rec.latent],
        "space_sha256": rec.space_sha256,
        "coverage": {"seen": seen, "mirrored": mirrored, "filled": round(1.0 - seen - mirrored, 6)},
        "n_faces": int(n_faces),
        "occluders": occluders,
        "texture_wh": [int(texture_size[0]), int(texture_size[1])],
    } | ({} if figures is None else _graded(figures, seen, mirrored))


def _graded(figures: dict, seen: float, mirrored: float) -> dict:
    out = dict(figures)
    out["quality"] = grade({**out, "coverage": {"filled": round(1.0 - seen - mirrored, 6)}})
    return out


# -- one frame (runs in a worker process) ---------------------------------------------------

_SPACES: dict = {}


def _space(path: str):
    if path not in _SPACES:
        # One decode thread in every process, as annotate-shapes does: with two torch threads
        # the decoded TSDF differed in its last bits between runs (vertices by ~1e-6 m), so
        # --workers 1 and 2 did not always give the same GLB bytes.
        _SPACES[path] = decoding_space(ShapeSpace.load(path))
    return _SPACES[path]


def _check_record(rec: ShapeRecord, labels, label_path: Path, space, space_sha: str, space_path: str) -> None:
    """Raise ValueError naming what is wrong with a record for this frame and space."""
    n = len(labels)
    k = rec.label_index
    if k >= n:
        raise ValueError(f"label_index {k} is out of range: {label_path} has {n} line{'s' * (n != 1)}")
    if labels.type[k] == "DontCare":
        raise ValueError(f"{label_path}:{k + 1} is a DontCare region, not an object")
    lbox = labels.boxes[k]
    if not np.allclose(rec.box, lbox, rtol=0, atol=1e-4):
        raise ValueError(
            f"box {rec.box.tolist()} is not the box of {label_path}:{k + 1} {lbox.tolist()} "
            "(labels changed since annotate-shapes?)"
        )
    lhw = box_dims_lhw(lbox)
    if not np.allclose(rec.dims_lhw, lhw, rtol=0, atol=1e-4):
        raise ValueError(f"dims_lhw {rec.dims_lhw.tolist()} is not the label's (l, h, w) {lhw.tolist()}")
    if len(rec.latent) != space.latent_dim:
        raise ValueError(f"latent has {len(rec.latent)} values, the shape space {space_path} has {space.latent_dim}")
    if rec.space_sha256 != space_sha:
        raise ValueError(
            f"the latent lives in shape space {rec.space_sha256!r}, not in {space_path} ({space_sha}); "
            "pass the space annotate-shapes used with --shape-space"
        )


def _mesh_frame(job: dict) -> list:
    """Texture the selected records of one frame: writes their GLBs and returns one
    :class:`~augkit.pipeline.runner.Done` per record, valued ``(position, entry dict |
    RecordError)``; a mesh's journal text is its resume state (the runner writes
    ``MESHLIB/.work/NNNNNN_K.json`` after the GLB: a state file always names a complete mesh)."""
    targets: list[tuple[int, ShapeRecord, str]] = job["targets"]
    frame_recs: list[ShapeRecord] = job["frame_records"]
    kitti_dir = Path(job["kitti_dir"])
    out_dir = Path(job["out_dir"])
    cfg: TextureConfig = job["cfg"]
    fid = job["frame"]
    results = []

    def fail(pos, rec, reason):
        results.append(Done(rec.stem, None, (pos, RecordError(rec.where, reason, rec.frame, rec.label_index))))

    files = [
        kitti_dir / "image_2" / f"{fid}.png",
        kitti_dir / "calib" / f"{fid}.txt",
        kitti_dir / "label_2" / f"{fid}.txt",
    ]
    if not any(p.exists() for p in files):
        for pos, rec, _ in targets:
            fail(pos, rec, f"frame {fid} is not in {kitti_dir} (no image_2, calib or label_2 file)")
        return results
    try:
        frame = load_frame(kitti_dir, fid)
    except (KittiFormatError, OSError) as e:
        for pos, rec, _ in targets:
            fail(pos, rec, f"frame {fid} cannot be loaded: {e}")
        return results
    space = _space(job["space_path"])
    label_path = frame.path("label_2")
    P2 = frame.calib.P2

    # Meshes of every usable record of the frame (targets and occluders alike).
    meshes, bad = {}, {}
    for rec in frame_recs:
        try:
            _check_record(rec, frame.labels, label_path, space, job["space_sha"], job["space_path"])
            m = space.decode_mesh(rec.latent, rec.dims_lhw)
            meshes[rec.label_index] = (np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64))
        except (ValueError, EmptyIsosurfaceError) as e:
            bad[rec.label_index] = str(e)

    # Each labelled object's depth, once per frame: its mesh, or its box.
    boxes = frame.labels.boxes
    rasters = object_rasters(frame.labels, meshes, P2, frame.image_size)
    points = None
    if cfg.use_lidar and frame.points_velo is not None and len(frame.points_velo):
        points = frame.calib.velo_to_rect(frame.points_velo[:, :3])
    occluders = "labels+lidar" if points is not None else "labels"
    inst = None
    if job["masks_dir"] is not None and (Path(job["masks_dir"]) / f"{fid}.png").is_file():
        try:
            inst = read_mask(Path(job["masks_dir"]) / f"{fid}.png", frame.image_size, len(frame.labels))
        except KittiFormatError as e:
            for pos, rec, _ in targets:
                fail(pos, rec, f"frame {fid}: bad instance mask: {e}")
            return results
        occluders += "+mask"

    for pos, rec, key in targets:
        k = rec.label_index
        if k in bad:
            fail(pos, rec, bad[k])
            continue
        occ = occluder_map(k, rasters, boxes[k], points, P2, frame.image_size, cfg.lidar_spread_px)
        tm = texture_mesh(
            *meshes[k],
            boxes[k],
            frame.image,
            P2,
            occluder_depth=occ,
            visible_mask=None if inst is None else inst == k + 1,
            cfg=cfg,
        )
        data = glb_bytes(tm)
        figures = source_figures(rec, frame.labels, P2, tm.stats, tm.crop)
        entry = index_entry(
            rec, tm.coverage, len(tm.faces), occluders, (tm.texture.shape[1], tm.texture.shape[0]), figures
        )
        # The source car's LIDAR returns' reflectance (issue 22: render --lidar resim draws from it).
        entry.update(reflectance_fields(frame.points_velo, frame.calib, boxes[k]))
        glb_path = out_dir / entry["file"]
        atomic_write_bytes(glb_path, data)
        state = {"key": key, "glb_sha256": hashlib.sha256(data).hexdigest(), "entry": entry}
        results.append(Done(rec.stem, _json_line(state) + "\n", (pos, entry)))
    return results


def _reusable(out_dir: Path, journal, rec: ShapeRecord, key: str) -> dict | None:
    """The index entry of a mesh an earlier run made from the same inputs (its resume state in
    ``journal`` has this input key and its GLB the recorded SHA-256), else None."""
    state = journal.read(rec.stem)
    try:
        if not isinstance(state, dict) or state.get("key") != key:
            return None
        glb = out_dir / state["entry"]["file"]
        if not glb.is_file() or sha256_file(glb) != state["glb_sha256"]:
            return None
        return state["entry"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def extract_library(
    kitti_root: str | os.PathLike,
    shapes_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    space_path: str | os.PathLike | None = None,
    min_quality: Literal["ok", "all"] = "ok",
    workers: int = 1,
    cfg: TextureConfig = TextureConfig(),
    masks_dir: str | os.PathLike | None = None,
    progress: bool = True,
    on_error: Callable[[RecordError], None] | None = None,
    executor=None,
) -> LibraryResult:
    """Build (or complete) a mesh library from SHAPES.jsonl.

    Parameters
    ----------
    kitti_root : KITTI object root (the folder holding ``training/``, or ``training/`` itself).
    shapes_path : SHAPES.jsonl written by ``augkit annotate-shapes`` (or any tool following
        ``docs/pipeline_formats.md``).
    out_dir : the library folder (created; an earlier run's complete meshes are reused).
    space_path : the shape space the latents live in (default: the bundled one); a record
        whose ``space_sha256`` is not this file's is an error.
    min_quality : ``"ok"`` meshes the records with ``quality.ok``; ``"all"`` every record.
    workers : processes (``spawn``); 1 runs in this process. The output does not depend on it.
    cfg : texturing thresholds.
    masks_dir : optional folder of ``mask_2``-format instance masks ``NNNNNN.png`` (value = label
        line + 1, ``docs/pipeline_formats.md``); where a frame has one, a car is seen only on its
        own mask's pixels (besides the depth tests). Frames without one use the depth tests alone.
    progress : show a tqdm bar.
    on_error : called with each :class:`RecordError` as it is found (the CLI prints them).
    executor : :mod:`augkit.pipeline.executors` executor (default: ``LocalExecutor(workers)``).

    Returns
    -------
    :class:`LibraryResult`.

    Raises
    ------
    MeshLibraryError : SHAPES.jsonl unreadable, no record selected, or not one mesh could be
        written (the message gives the count and the first reason; ``.errors`` lists all).
    """
    t0 = time.perf_counter()
    if min_quality not in ("ok", "all"):
        raise MeshLibraryError(f"min_quality must be 'ok' or 'all', got {min_quality!r}")
    if workers < 1:
        raise MeshLibraryError(f"workers must be >= 1, got {workers}")
    space_path = Path(bundled_space_path() if space_path is None else space_path)
    if not space_path.is_file():
        raise MeshLibraryError(f"{space_path}: no such shape space file")
    try:
        kitti_dir = resolve_root(kitti_root)
    except AugkitError as e:
        raise MeshLibraryError(str(e)) from e
    out_dir = Path(out_dir)
    index_path = out_dir / "index.jsonl"
    if masks_dir is not None:
        masks_dir = Path(masks_dir)
        if not masks_dir.is_dir():
            raise MeshLibraryError(f"{masks_dir}: no such masks folder")
    records, errors = read_shapes(shapes_path)
    report = on_error or (lambda e: None)
    for e in errors:
        report(e)
    selected = [r for r in records if min_quality == "all" or r.quality_ok]
    if not selected:
        why = (
            "no usable record"
            if not records
            else f"no record with quality ok among {len(records)} (use --min-quality all)"
        )
        err = MeshLibraryError(f"{shapes_path}: nothing to mesh: {why}")
        err.errors = errors
        raise err
    space_sha = file_sha256_16(space_path)

    by_frame: dict[str, list[ShapeRecord]] = {}
    for r in records:
        by_frame.setdefault(r.frame, []).append(r)

    clean_temporaries([out_dir / "meshes", out_dir / ".work", out_dir])
    journal = FileJournal(out_dir / ".work")
    entries: dict[int, dict] = {}
    fails: dict[int, RecordError] = {}
    jobs = []
    n_reused = 0
    sel_by_frame: dict[str, list[tuple[int, ShapeRecord]]] = {}
    for pos, r in enumerate(selected):
        sel_by_frame.setdefault(r.frame, []).append((pos, r))
    for fid, items in sel_by_frame.items():
        files = _frame_files(kitti_dir, fid, masks_dir)
        todo = []
        for pos, r in items:
            key = _input_key(r, by_frame[fid], files, space_sha, cfg)
            done = _reusable(out_dir, journal, r, key)
            if done is not None:
                entries[pos] = done
                n_reused += 1
            else:
                todo.append((pos, r, key))
        if todo:
            jobs.append(
                {
                    "frame": fid,
                    "targets": todo,
                    "frame_records": by_frame[fid],
                    "kitti_dir": str(kitti_dir),
                    "out_dir": str(out_dir),
                    "space_path": str(space_path),
                    "space_sha": space_sha,
                    "cfg": cfg,
                    "masks_dir": None if masks_dir is None else str(masks_dir),
                }
            )

    def collect(d) -> None:
        pos, out = d.value
        if isinstance(out, RecordError):
            from tqdm import tqdm

            fails[pos] = out
            with tqdm.external_write_mode():
                report(out)
        else:
            entries[pos] = out

    run_items(
        _mesh_frame,
        jobs,
        journal=journal,
        executor=executor or LocalExecutor(workers),
        on_done=collect,
        desc="extract-meshes",
        unit="mesh",
        total=len(selected),
        initial=n_reused,
        progress=progress,
        shared=out_dir,
    )

    ordered = [entries[p] for p in sorted(entries)]
    all_errors = errors + [fails[p] for p in sorted(fails)]
    if not ordered:
        first = all_errors[0] if all_errors else "unknown reason"
        err = MeshLibraryError(
            f"{out_dir}: no mesh could be written: {len(all_errors)} record(s) failed; first: {first}"
        )
        err.errors = all_errors
        raise err
    write_index(index_path, ordered)
    return LibraryResult(out_dir, index_path, ordered, all_errors, len(selected), n_reused, time.perf_counter() - t0)


def read_index(path: str | os.PathLike) -> list[dict]:
    """The records of ``MESHLIB/index.jsonl`` (``path``: the file or the library folder) as their
    JSON objects, read and checked by :func:`augkit.formats.meshlib.read_index`
    (:class:`~augkit.formats.meshlib.MeshlibFormatError` naming ``path:line`` if malformed)."""
    return [r.raw for r in meshlib_format.read_index(path)]
