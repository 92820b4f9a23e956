r"""annotate-shapes: fit the shape space to every labelled car of a set of KITTI frames.

Order of work per frame (one function knows it, :func:`annotate_frame`):
load frame -> LIDAR evidence of every labelled object (:mod:`augkit.annotate.instances`) ->
masks, given or derived nearest first (:mod:`augkit.annotate.segment`) -> per selected
instance: :func:`~augkit.annotate.objective.build_problem` -> greedy search from every
median (:mod:`augkit.annotate.search`) -> measures on the fitted mesh -> one record.

The library entry point for other stages is :func:`annotate_frames`.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from augkit.annotate.instances import ExtractConfig, extract_instances
from augkit.annotate.objective import FitConfig, build_problem
from augkit.annotate.preview import draw_preview
from augkit.annotate.records import record_line, space_sha256
from augkit.annotate.search import greedy_search, refine_gradient
from augkit.annotate.segment import MaskConfig, depth_order, derive_masks, occluder_pixels
from augkit.errors import AnnotateError, AugkitError, EmptyIsosurfaceError
from augkit.formats.shapes import read_shapes, write_shapes
from augkit.geometry import box_dims_lhw
from augkit.io import atomic_path
from augkit.kitti import load_frame, read_label, read_mask, resolve_root
from augkit.pipeline.executors import LocalExecutor
from augkit.pipeline.runner import Done, LineJournal, open_settings, run_items
from augkit.resources import bundled_space_path
from augkit.shape.mesh import mesh_silhouette, point_to_mesh_distance, tsdf_to_mesh
from augkit.shape.space import DECODE_THREADS, ShapeSpace, decoding_space


@dataclass(frozen=True)
class AnnotateConfig:
    """Everything annotate-shapes can be told (the CLI fills it)."""

    classes: tuple[str, ...] = ("Car",)
    """Label types to fit."""
    fit: FitConfig = field(default_factory=FitConfig)
    extract: ExtractConfig = field(default_factory=ExtractConfig)
    mask: MaskConfig = field(default_factory=MaskConfig)
    refine: bool = False
    """Follow the greedy search with gradient steps (finite differences through the decoder)."""
    min_points: int = 20
    """Fewer car points than this: ``quality.ok`` false ("too few points")."""
    max_truncation: float = 0.5
    """Label truncation above this: ``quality.ok`` false."""
    max_occlusion: int = 2
    """Label occlusion level at or above this: ``quality.ok`` false."""


# --------------------------------------------------------------------------------------
# Measures on the fitted mesh
# --------------------------------------------------------------------------------------
def masked_iou(a: np.ndarray, b: np.ndarray, ignore: np.ndarray | None) -> float | None:
    """IoU of two bool masks outside ``ignore``; None when both are empty there."""
    if ignore is not None:
        a, b = a & ~ignore, b & ~ignore
    u = int((a | b).sum())
    return None if u == 0 else float((a & b).sum() / u)


def _measures(space, latent_tsdf, dims, box, points_obj, mask, ignore, P2, image_size):
    """(points_to_surface_m or None, mask_iou or None, mesh or None) of one decoded shape."""
    try:
        mesh = tsdf_to_mesh(latent_tsdf, space.grid, dims)
    except EmptyIsosurfaceError:
        return None, None, None
    p2s = float(np.median(point_to_mesh_distance(points_obj, mesh))) if len(points_obj) else None
    iou = masked_iou(mesh_silhouette(mesh, box, P2, image_size), mask, ignore) if mask is not None else None
    return p2s, iou, mesh


def _r(x, nd=6):
    return None if x is None else round(float(x), nd)


# --------------------------------------------------------------------------------------
# One instance, one frame
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ShapeFit:
    """One fitted instance: its record and what the preview and mesh export need."""

    record: dict
    mesh: object | None
    mask: np.ndarray | None
    box: np.ndarray


@dataclass(frozen=True, eq=False)
class FitSetup:
    """What every instance fit of a run shares (:func:`fit_instance`)."""

    space: object
    """The shape space (:class:`augkit.shape.space.ShapeSpace`)."""
    cfg: AnnotateConfig
    sha: str
    """The space file's sha256, for the records."""
    mean_tsdf: np.ndarray | None = None
    """(X, Y, Z) float32 ``space.decode_tsdf(space.medians["all"])[0]``, the mean shape every
    record is compared with (the same for every instance: decode it once; None decodes it
    per instance)."""


@dataclass(frozen=True, eq=False)
class FitInstance:
    """One labelled instance and what its frame shows of it (:func:`fit_instance`)."""

    frame_id: str
    k: int
    """Its label line, in ``labels`` (:class:`augkit.kitti.Labels` of the frame)."""
    labels: object
    lidar: object
    """Its LIDAR evidence (:class:`augkit.annotate.instances.InstanceEvidence`)."""
    mask: np.ndarray | None
    """(H, W) bool mask (None: none) and where it came from (``"given"``, ``"derived"``, ``"none"``)."""
    mask_source: str
    ignore: np.ndarray | None
    """(H, W) bool pixels other (nearer) objects hide, left out of the mask IoU; or None."""
    P2: np.ndarray
    image_size: tuple
    has_scan: bool
    """Whether the frame has a velodyne scan."""


@dataclass(frozen=True, eq=False)
class _Fitted:
    """The search's result for one instance (:func:`_search`)."""

    latent: np.ndarray
    start: str
    objective: float
    terms: dict
    tsdf: np.ndarray
    mean_objective: float
    decodes: int


def fit_instance(setup: FitSetup, inst: FitInstance, rng: np.random.Generator) -> ShapeFit:
    """Fit one labelled instance and build its SHAPES record: the objective from its evidence
    (:func:`~augkit.annotate.objective.build_problem`) -> the search (:func:`_search`) ->
    measures of the fitted and the mean shape (:func:`_measures`) -> quality
    (:func:`_quality_reasons`) -> the record."""
    t0 = time.perf_counter()
    space, cfg = setup.space, setup.cfg
    box = inst.labels.boxes[inst.k]
    dims = box_dims_lhw(box)
    ev = inst.lidar
    prob = build_problem(
        box,
        ev.points_obj,
        ev.origin_obj,
        ev.through_obj,
        inst.mask,
        inst.ignore,
        inst.P2,
        inst.labels.bbox[inst.k],
        space.grid,
        cfg.fit,
    )
    fit = _search(prob, space, cfg, inst, rng)
    measure = (dims, box, ev.points_obj, inst.mask, inst.ignore, inst.P2, inst.image_size)
    p2s, iou, mesh = _measures(space, fit.tsdf, *measure)
    mean_tsdf = setup.mean_tsdf
    if mean_tsdf is None:
        mean_tsdf = space.decode_tsdf(space.medians["all"])[0]
    m_p2s, m_iou, _ = _measures(space, mean_tsdf, *measure)
    reasons = _quality_reasons(cfg, inst, fit, mesh)
    labels, k = inst.labels, inst.k
    rec = {
        "frame": inst.frame_id,
        "label_index": int(k),
        "class": str(labels.type[k]),
        "box": [float(x) for x in box],
        "dims_lhw": [float(x) for x in dims],
        "latent": [float(x) for x in fit.latent / np.linalg.norm(fit.latent)],
        "space_sha256": setup.sha,
        "start_median": fit.start,
        "objective": _r(fit.objective, 8),
        "terms": {t: _r(v, 8) for t, v in fit.terms.items()},
        "n_points": len(ev.points_obj),
        "mask_source": inst.mask_source,
        "mask_iou": _r(iou, 4),
        "points_to_surface_m": _r(p2s, 4),
        "quality": {"ok": not reasons, "reason": "; ".join(reasons)},
        "mean_shape": {
            "objective": _r(fit.mean_objective, 8),
            "mask_iou": _r(m_iou, 4),
            "points_to_surface_m": _r(m_p2s, 4),
        },
        "decodes": int(fit.decodes),
        "seconds": round(time.perf_counter() - t0, 3),
    }
    return ShapeFit(rec, mesh, inst.mask, box)


def _search(prob, space, cfg: AnnotateConfig, inst: FitInstance, rng: np.random.Generator) -> _Fitted:
    """The greedy search from every median (then gradient steps with ``cfg.refine``); with no
    LIDAR point and no mask, the mean shape as it is (one decode)."""
    starts = dict(space.medians)
    if len(inst.lidar.points_obj) or inst.mask is not None:
        res = greedy_search(prob, space, starts, rng)
        if cfg.refine:
            res = refine_gradient(prob, space, res, starts[res.start])
        return _Fitted(
            res.latent, res.start, res.objective, res.terms, res.tsdf, res.start_objectives["all"], res.n_decodes
        )
    latent = starts["all"] / np.linalg.norm(starts["all"])
    tsdf = space.decode_tsdf(latent)[0]
    obj_a, terms_a = prob.evaluate(tsdf[None], latent[None], latent)
    obj = float(obj_a[0])
    return _Fitted(latent, "all", obj, {t: float(v[0]) for t, v in terms_a.items()}, tsdf, obj, 1)


def _quality_reasons(cfg: AnnotateConfig, inst: FitInstance, fit: _Fitted, mesh) -> list[str]:
    """Why a record is not ``quality.ok`` (empty: it is), in the order the record lists them."""
    n_pts = len(inst.lidar.points_obj)
    labels, k = inst.labels, inst.k
    reasons = []
    if not inst.has_scan:
        reasons.append("no velodyne scan: fit from the mask alone" if inst.mask is not None else "no velodyne scan")
    if n_pts == 0 and inst.mask is None:
        reasons.append("no LIDAR points and no mask: not fitted, mean shape recorded")
    if 0 < n_pts < cfg.min_points:
        reasons.append(f"too few points ({n_pts} < {cfg.min_points})")
    if labels.truncated[k] > cfg.max_truncation:
        reasons.append(f"heavily truncated ({labels.truncated[k]:.2f})")
    if labels.occluded[k] >= cfg.max_occlusion:
        reasons.append(f"heavily occluded (level {int(labels.occluded[k])})")
    if (n_pts or inst.mask is not None) and not fit.objective < fit.mean_objective - 1e-9:
        reasons.append("fit no better than the mean shape")
    if mesh is None:
        reasons.append("fitted shape has no surface")
    return reasons


def frame_masks(frame, evidence, cfg: AnnotateConfig, masks_dir: Path | None):
    """{label_index: (mask or None, source)} for every labelled object, and the depth order."""
    labels = frame.labels
    real = [i for i in range(len(labels)) if labels.type[i] != "DontCare"]
    order = depth_order(labels, real)
    path = None if masks_dir is None else masks_dir / f"{frame.frame_id}.png"
    if path is not None and path.is_file():
        m = read_mask(path, frame.image_size, len(labels))
        out = {}
        for k in real:
            mk = m == k + 1
            out[k] = (mk, "given") if mk.any() else (None, "none")
        return out, order
    return derive_masks(frame.image, frame.calib, labels, evidence, order, cfg.mask), order


def instance_rng(seed: int, frame_id: str, k: int) -> np.random.Generator:
    """The generator of one instance: a function of the seed, frame and label line only, so any
    number of workers and any resume give the same numbers."""
    fid = int(frame_id) if frame_id.isdigit() else int.from_bytes(frame_id.encode()[:8], "little")
    return np.random.default_rng([seed, fid, k])


def annotate_frame(
    space,
    root,
    frame_id: str,
    cfg: AnnotateConfig,
    *,
    seed: int,
    sha: str,
    masks_dir: Path | None = None,
    skip: frozenset = frozenset(),
) -> list[ShapeFit]:
    """Fit every selected instance of one frame (label lines in ``skip`` are left out)."""
    frame = load_frame(root, frame_id)
    labels = frame.labels
    sel = [i for i in range(len(labels)) if labels.type[i] in cfg.classes]
    real = [i for i in range(len(labels)) if labels.type[i] != "DontCare"]
    evidence = extract_instances(frame.points_velo, frame.calib, labels, frame.image_size, real, cfg.extract)
    masks, order = frame_masks(frame, evidence, cfg, masks_dir)
    mean_tsdf = space.decode_tsdf(space.medians["all"])[0] if set(sel) - set(skip) else None
    setup = FitSetup(space, cfg, sha, mean_tsdf)
    fits = []
    for k in sel:
        if k in skip:
            continue
        mask, src = masks.get(k, (None, "none"))
        ignore = occluder_pixels(masks, order, k, frame.image.shape[:2])
        inst = FitInstance(
            frame.frame_id,
            k,
            labels,
            evidence[k],
            mask,
            src,
            ignore,
            frame.calib.P2,
            frame.image_size,
            frame.points_velo is not None,
        )
        fits.append(fit_instance(setup, inst, instance_rng(seed, frame.frame_id, k)))
    return fits


# --------------------------------------------------------------------------------------
# Workers
# --------------------------------------------------------------------------------------
_WORKER: dict = {}


def _worker_init(space):
    """``space``: the shape space's path (a worker process loads it) or, in this process, the
    space already loaded."""
    if isinstance(space, (str, os.PathLike)):
        import torch

        torch.set_num_threads(DECODE_THREADS)

        space = decoding_space(ShapeSpace.load(space))
    _WORKER["space"] = space


def _frame_job(args):
    """One frame: fit its instances still to do, write their meshes / preview, return their records."""
    root, fid, cfg, seed, sha, masks_dir, skip, export_dir, preview_dir = args
    try:
        fits = annotate_frame(_WORKER["space"], root, fid, cfg, seed=seed, sha=sha, masks_dir=masks_dir, skip=skip)
        _write_outputs(root, fid, fits, export_dir, preview_dir)
    except AugkitError as e:
        raise AnnotateError(str(e)) from None  # (one picklable class for the parent)
    return [Done(f"{fid}_{f.record['label_index']}", record_line(f.record), f.record) for f in fits]


def _write_outputs(root, fid, fits, export_dir, preview_dir):
    if export_dir is not None:
        for f in fits:
            if f.mesh is not None:
                with atomic_path(Path(export_dir) / f"{fid}_{f.record['label_index']}.ply") as tmp:
                    f.mesh.export(tmp, file_type="ply")
    if preview_dir is not None:
        draw_preview(root, fid, fits, Path(preview_dir) / f"{fid}.png")


def _check_masks(r: Path, frame_ids, masks_dir: Path) -> None:
    """Read every given mask once before any fitting, so a bad one fails the run up front
    (``r``: the resolved KITTI root)."""
    import cv2

    for fid in frame_ids:
        p = masks_dir / f"{fid}.png"
        if not p.is_file():
            continue
        img = cv2.imread(str(r / "image_2" / f"{fid}.png"), cv2.IMREAD_UNCHANGED)
        size = None if img is None else (img.shape[1], img.shape[0])
        read_mask(p, size, len(read_label(r / "label_2" / f"{fid}.txt", with_score=False)))


def _selected_instances(r: Path, frame_ids, classes) -> dict[str, list[int]]:
    out = {}
    for fid in frame_ids:
        labels = read_label(r / "label_2" / f"{fid}.txt", with_score=False)
        out[fid] = [i for i in range(len(labels)) if labels.type[i] in classes]
    return out


def annotate_frames(
    root,
    frame_ids,
    out_path,
    *,
    space_path=None,
    cfg: AnnotateConfig = AnnotateConfig(),
    seed: int = 0,
    workers: int = 1,
    masks_dir=None,
    export_dir=None,
    preview_dir=None,
    progress: bool = True,
    executor=None,
) -> list[dict]:
    """Fit every selected instance of ``frame_ids`` and write SHAPES.jsonl to ``out_path``.

    Resumable: records already in ``out_path`` (or in its ``.partial`` journal) are kept and
    their instances not refitted when they were made with the same shape space and the same
    settings (:func:`run_settings`, recorded in ``<out>.settings.json``); other settings are an
    :class:`AnnotateError` naming the keys that differ. ``workers > 1`` uses spawned
    processes; records are the same bytes (but ``seconds``) for any ``workers``.

    Parameters
    ----------
    root : KITTI object root (holds ``training/``, or is it).
    frame_ids : iterable of 6-digit frame ids, fitted in sorted order.
    out_path : the SHAPES.jsonl to write.
    space_path : shape-space ``.npz`` (None: the bundled one).
    cfg : :class:`AnnotateConfig`.
    seed : seeds every instance's search (with its frame and label line).
    masks_dir : folder of ``mask_2``-format PNGs (``NNNNNN.png``); frames without one derive masks.
    export_dir : write ``NNNNNN_K.ply`` fitted meshes (canonical object frame, metres) there.
    preview_dir : write ``NNNNNN.png`` previews there.
    executor : :mod:`augkit.pipeline.executors` executor (default: ``LocalExecutor(workers)``).

    Returns
    -------
    list of records (dicts), in file order.
    """
    root = resolve_root(root)
    space_path = Path(bundled_space_path() if space_path is None else space_path)
    space = decoding_space(ShapeSpace.load(space_path))
    # Fail now, not in a worker, when the weights do not fit the latent size.
    try:
        space.decode_tsdf(space.medians["all"])
    except ValueError as e:
        raise AnnotateError(f"{space_path}: cannot decode its own median: {e}") from e
    sha = space_sha256(space_path)
    out_path = Path(out_path)
    journal = out_path.with_name(out_path.name + ".partial")
    frame_ids = sorted(dict.fromkeys(str(f) for f in frame_ids))
    if not frame_ids:
        raise AnnotateError("no frames to annotate")
    masks_dir = None if masks_dir is None else Path(masks_dir)
    if masks_dir is not None and not masks_dir.is_dir():
        raise AnnotateError(f"{masks_dir}: --masks is not a directory")
    wanted = _selected_instances(root, frame_ids, set(cfg.classes))
    if masks_dir is not None:
        _check_masks(root, frame_ids, masks_dir)
    settings = run_settings(cfg, seed=seed, space_sha=sha, masks_dir=masks_dir)
    spath = settings_path(out_path)
    done: dict[tuple[str, int], dict] = {}
    for src in (out_path, journal):
        if src.is_file():
            for rec in read_shapes(src, allow_partial_tail=src == journal):
                if rec.space_sha256 != sha:
                    raise AnnotateError(
                        f"{rec.where}: record made with shape space {rec.space_sha256}, this run uses {sha} "
                        f"({space_path}, latent size {space.latent_dim}); use another --out or the same --shape-space"
                    )
                if len(rec.latent) != space.latent_dim:
                    raise AnnotateError(
                        f"{rec.where}: latent of size {len(rec.latent)}, the space has {space.latent_dim}"
                    )
                done[rec.key] = rec.raw
    # Records kept from an earlier run must have been made as this run would make them.
    wrote_settings = open_settings(spath, settings, prior=out_path.is_file() or journal.is_file(), error=AnnotateError)
    # Rewrite the journal with only complete lines, then append as frames finish.
    write_shapes(journal, (done[k] for k in sorted(done)))
    jobs = []
    for fid in frame_ids:
        todo = [k for k in wanted[fid] if (fid, k) not in done]
        if todo:
            skip = frozenset(k for k in wanted[fid] if (fid, k) in done)
            jobs.append((str(root), fid, cfg, seed, sha, masks_dir, skip, export_dir, preview_dir))
    n_all = sum(len(v) for v in wanted.values())
    n_todo = sum(len(wanted[j[1]]) - len(j[6]) for j in jobs)

    def keep(d) -> None:
        done[(d.value["frame"], d.value["label_index"])] = d.value

    lines = LineJournal(journal)
    lines.start()
    try:
        run_items(
            _frame_job,
            jobs,
            journal=lines,
            executor=executor or LocalExecutor(workers),
            init=_worker_init,
            init_args=(str(space_path),),
            local_init_args=(space,),
            on_done=keep,
            ordered=True,
            desc="annotate-shapes",
            unit="inst",
            total=n_all,
            initial=n_all - n_todo,
            progress=progress,
            shared=[p for p in (out_path.parent, export_dir, preview_dir) if p is not None],
        )
    except BaseException:
        lines.close()
        if lines.is_empty():
            lines.remove()  # nothing finished: leave nothing behind
            if wrote_settings and not out_path.exists():
                spath.unlink(missing_ok=True)
        raise
    lines.close()
    keys = [(fid, k) for fid in frame_ids for k in wanted[fid]]
    recs = [done[k] for k in keys]
    write_shapes(out_path, recs)
    journal.unlink(missing_ok=True)
    return recs


SETTINGS_VERSION = 1


def run_settings(cfg: AnnotateConfig, *, seed: int, space_sha: str, masks_dir) -> dict:
    """Everything a SHAPES.jsonl's records depend on (but the frames), flat: ``fit.w_lidar``,
    ``mask.grabcut``, ``seed``, ``masks`` (the resolved ``--masks`` folder or null), ...
    Written beside the records as ``<out>.settings.json``; a resume must match it."""
    from dataclasses import asdict

    out = {
        "version": SETTINGS_VERSION,
        "space_sha256": space_sha,
        "seed": int(seed),
        "classes": list(cfg.classes),
        "refine": cfg.refine,
        "min_points": cfg.min_points,
        "max_truncation": cfg.max_truncation,
        "max_occlusion": cfg.max_occlusion,
        "masks": None if masks_dir is None else str(Path(masks_dir).resolve()),
    }
    for part in ("fit", "extract", "mask"):
        for k, v in asdict(getattr(cfg, part)).items():
            out[f"{part}.{k}"] = list(v) if isinstance(v, tuple) else v
    return out


def settings_path(out_path) -> Path:
    """``<out>.settings.json``: the settings of the records in ``<out>`` (and its journal)."""
    out_path = Path(out_path)
    return out_path.with_name(out_path.name + ".settings.json")


def with_weights(cfg: AnnotateConfig, **fit_overrides) -> AnnotateConfig:
    """A copy of ``cfg`` with some :class:`FitConfig` fields replaced."""
    return replace(cfg, fit=replace(cfg.fit, **fit_overrides))
