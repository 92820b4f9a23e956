"""``augkit extract-meshes``: a library of textured, metric car meshes from annotated KITTI cars."""

from __future__ import annotations

import click

from cli.options import cli_executor, executor_options, kitti_option


@click.command("extract-meshes")
@kitti_option()
@click.option(
    "--shapes",
    "shapes_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="SHAPES.jsonl written by `augkit annotate-shapes`.",
)
@click.option(
    "--out",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False),
    help="Library folder: index.jsonl + meshes/NNNNNN_K.glb (an earlier run's meshes are reused).",
)
@click.option(
    "--shape-space",
    "space_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Shape space the latents live in (default: the bundled one).",
)
@click.option(
    "--space",
    "old_space_path",
    type=click.Path(dir_okay=False),
    default=None,
    hidden=True,
    help="Deprecated spelling of --shape-space.",
)
@click.option(
    "--min-quality",
    type=click.Choice(["ok", "all"]),
    default="ok",
    show_default=True,
    help="ok: only records annotate-shapes marked ok; all: every record.",
)
@click.option(
    "--masks",
    "masks_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="mask_2-format instance masks NNNNNN.png (value = label line + 1): where a frame has one, "
    "a car takes colours only from its own mask's pixels.",
)
@click.option(
    "--workers", type=click.IntRange(min=1), default=1, show_default=True, help="Processes (frames in parallel)."
)
@click.option(
    "--contact-sheet",
    "sheet_png",
    type=click.Path(dir_okay=False),
    default=None,
    help="PNG: every mesh re-rendered at its source viewpoint beside its image crop; meshes render's "
    "default quality gate leaves out are framed in red, with the reason.",
)
@executor_options
def extract_meshes(
    kitti_root, shapes_path, out_dir, space_path, old_space_path, min_quality, masks_dir, workers, sheet_png
) -> None:
    """Texture every selected car of SHAPES.jsonl from its image and write the mesh library."""
    if old_space_path is not None:
        if space_path is not None:
            raise click.UsageError("give --shape-space once (--space is its deprecated spelling)")
        click.echo("augkit: extract-meshes: --space is deprecated, use --shape-space", err=True)
        space_path = old_space_path
    from augkit.io import check_writable

    for p in (out_dir, sheet_png):  # before the torch import and the first decodes
        if p is not None:
            check_writable(p)
    from augkit.texture import extract_library

    def report(e):
        click.echo(f"augkit: skipped {e}", err=True)

    res = extract_library(
        kitti_root,
        shapes_path,
        out_dir,
        space_path=space_path,
        min_quality=min_quality,
        workers=workers,
        masks_dir=masks_dir,
        on_error=report,
        executor=cli_executor(workers),
    )
    cov = {k: sum(e["coverage"][k] for e in res.entries) / len(res.entries) for k in ("seen", "mirrored", "filled")}
    from augkit.formats.quality import DEFAULT_GATE

    low = sum(e["quality"]["score"] < DEFAULT_GATE for e in res.entries)
    wrote = ""
    if sheet_png:
        from augkit.texture import contact_sheet

        contact_sheet(out_dir, kitti_root, sheet_png, masks_dir=masks_dir)
        wrote = f"; wrote {sheet_png}"
    click.echo(
        f"{len(res.entries)} meshes in {res.index_path} ({res.n_reused} reused, {len(res.errors)} records skipped) "
        f"in {res.seconds:.1f} s; mean coverage seen {cov['seen']:.2f} / mirrored {cov['mirrored']:.2f} / "
        f"filled {cov['filled']:.2f}; {low} below render's default --min-mesh-quality {DEFAULT_GATE}{wrote}"
    )


def register(group: click.Group) -> None:
    """Add ``extract-meshes`` to the ``augkit`` group."""
    group.add_command(extract_meshes)
