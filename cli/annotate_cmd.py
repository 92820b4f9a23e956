"""``augkit annotate-shapes``: fit the shape space to every KITTI car from its LIDAR and mask."""

from __future__ import annotations

import click

from cli.options import cli_executor, executor_options, kitti_option


@click.command("annotate-shapes")
@kitti_option("root")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="SHAPES.jsonl to write.")
@click.option(
    "--shape-space",
    "space_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Shape space .npz (default: the bundled one).",
)
@click.option(
    "--masks",
    "masks_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="mask_2-format PNGs NNNNNN.png (value = label line + 1); frames without one derive masks.",
)
@click.option("--frames", default=None, help="Comma-separated frame ids or a split file (default: every frame).")
@click.option("--classes", default="Car", show_default=True, help="Comma-separated label types to fit.")
@click.option("--workers", default=1, show_default=True, type=click.IntRange(1, 64), help="Spawned worker processes.")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of the searches.")
@click.option(
    "--export-meshes",
    "export_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Write the fitted meshes DIR/NNNNNN_K.ply (canonical object frame, metres).",
)
@click.option(
    "--preview",
    "preview_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Write a preview PNG per frame (silhouettes over masks, bird's-eye view).",
)
@click.option("--refine", is_flag=True, help="Follow the greedy search with gradient steps.")
@executor_options
def annotate_shapes(
    root, out_path, space_path, masks_dir, frames, classes, workers, seed, export_dir, preview_dir, refine
) -> None:
    """Fit a shape latent to every labelled car (greedy search from every median; LIDAR + mask)."""
    import time

    from augkit.io import check_writable

    for p in (out_path, export_dir, preview_dir):  # before seconds of imports and fitting
        if p is not None:
            check_writable(p)

    from augkit.annotate.pipeline import AnnotateConfig, annotate_frames
    from augkit.errors import AnnotateError
    from augkit.kitti import parse_frame_ids

    names = tuple(c.strip() for c in classes.split(",") if c.strip())
    if not names:
        raise AnnotateError(f"--classes names no class, got {classes!r}")
    t0 = time.perf_counter()
    ids = parse_frame_ids(frames, root)
    cfg = AnnotateConfig(classes=names, refine=refine)
    recs = annotate_frames(
        root,
        ids,
        out_path,
        space_path=space_path,
        cfg=cfg,
        seed=seed,
        workers=workers,
        masks_dir=masks_dir,
        export_dir=export_dir,
        preview_dir=preview_dir,
        executor=cli_executor(workers),
    )
    ok = sum(r["quality"]["ok"] for r in recs)
    dt = time.perf_counter() - t0
    click.echo(f"{len(recs)} instances from {len(ids)} frames ({ok} ok) in {dt:.1f} s; wrote {out_path}")


def register(group: click.Group) -> None:
    """Add ``annotate-shapes`` to the ``augkit`` group."""
    group.add_command(annotate_shapes)
