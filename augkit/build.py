"""``augkit build-dataset``: annotate-shapes -> extract-meshes -> render, in one go.

Layout::

    OUT/SHAPES.jsonl        annotate-shapes output (its resume journal beside it)
    OUT/MESHLIB/            extract-meshes output (index.jsonl + meshes/)
    OUT/training/, OUT/ImageSets/, OUT/manifest.jsonl, ...   the augmented set (augkit render)

Each stage resumes from what OUT already holds (:mod:`augkit.pipeline.runner`), so running
the command again after an interruption, or with more frames, redoes only the missing work.
This module is the one place that knows the order of the stages; it resolves the KITTI root,
checks OUT and lists the frames once, and gives the stages one executor.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from augkit.annotate.pipeline import annotate_frames
from augkit.augment.dataset import RenderSummary, check_render_inputs, render_dataset
from augkit.augment.frame import AugmentConfig
from augkit.io import check_writable
from augkit.pipeline.executors import LocalExecutor
from augkit.texture import extract_library


def build_dataset(
    kitti_root,
    out,
    *,
    cfg: AugmentConfig = AugmentConfig(),
    seed: int = 0,
    workers: int = 1,
    frames: list[str] | None = None,
    space_path=None,
    preview: bool = False,
    progress: bool = True,
    echo: Callable[[str], None] = print,
    lidar=None,
    planes: bool = False,
    executor=None,
) -> RenderSummary:
    """Run the three stages on ``frames`` of ``kitti_root`` into ``out`` (see the module docstring).

    The mesh library is built from the same frames that are augmented (the paper textures its
    140 meshes from the training split it augments). ``executor``
    (:mod:`augkit.pipeline.executors`, default ``LocalExecutor(workers)``) runs every stage.
    """
    # The root, OUT, the frames and render's road masks: checked here, once, before the (long)
    # first two stages; render_dataset gets them checked (``checked``).
    inputs = check_render_inputs(kitti_root, out, cfg=cfg, frames=frames)
    root, ids = inputs.root, inputs.frames
    out = Path(out)
    check_writable(out)
    executor = executor or LocalExecutor(workers)
    shapes = out / "SHAPES.jsonl"
    meshlib = out / "MESHLIB"
    recs = annotate_frames(root, ids, shapes, space_path=space_path, seed=seed, progress=progress, executor=executor)
    echo(f"build-dataset: annotate-shapes: {len(recs)} records in {shapes}")
    res = extract_library(
        root,
        shapes,
        meshlib,
        space_path=space_path,
        progress=progress,
        executor=executor,
        on_error=lambda e: echo(f"build-dataset: extract-meshes skipped {e}"),
    )
    echo(f"build-dataset: extract-meshes: {len(res.entries)} meshes in {res.index_path} ({res.n_reused} reused)")
    # A library that changed (more frames, another space) makes every rendered frame stale.
    return render_dataset(
        root,
        meshlib,
        out,
        cfg=cfg,
        seed=seed,
        frames=ids,
        preview=preview,
        progress=progress,
        redo_if_changed=True,
        lidar=lidar,
        planes=planes,
        executor=executor,
        checked=inputs,
    )
