"""``augkit shape-space build | show``: learn the TSDF shape space of ROI-10D, and look at it."""

from __future__ import annotations

import click

BUNDLED = "bundled"


def _parse_grid(text: str) -> tuple[int, int, int]:
    try:
        shape = tuple(int(s) for s in text.lower().split("x"))
    except ValueError:
        shape = ()
    if len(shape) != 3:
        raise click.BadParameter(f"expected X x Y x Z like 64x32x32, got {text!r}")
    return shape


def register(group: click.Group) -> None:
    group.add_command(shape_space)


@click.group("shape-space")
def shape_space() -> None:
    """Build the TSDF autoencoder shape space from car assets, or render one."""


@shape_space.command("build")
@click.option("--models", "models", multiple=True, metavar="MANIFEST_OR_DIR",
              help=f"Asset manifest, or a folder holding one; repeatable. '{BUNDLED}' = the bundled CC0 cars.")
@click.option("--parametric", "n_parametric", type=click.IntRange(min=0), default=0, show_default=True,
              help="Also add this many parametric cars per class (4 classes).")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="Shape space .npz to write.")
@click.option("--grid", "grid_text", default="64x32x32", show_default=True,
              help="TSDF samples along x (length) x y (height) x z (width); multiples of 16.")
@click.option("--latent-dim", type=click.IntRange(min=1), default=6, show_default=True)
@click.option("--steps", type=click.IntRange(min=1), default=1500, show_default=True, help="Adam steps.")
@click.option("--batch-size", type=click.IntRange(min=1), default=32, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True, help="Training seed (and parametric family seed).")
@click.option("--threads", type=click.IntRange(min=1), default=2, show_default=True,
              help="torch threads; fixed so that a seed gives the same weights.")
def build(models, n_parametric, out_path, grid_text, latent_dim, steps, batch_size, seed, threads) -> None:
    """Compute TSDFs of the assets, train the autoencoder, write one .npz shape space."""
    import time

    import numpy as np
    from tqdm import tqdm

    from augkit.errors import ShapeSpaceError
    from augkit.shape import assets as assets_mod
    from augkit.shape.autoencoder import AutoencoderConfig, check_grid_shape
    from augkit.shape.grid import GridSpec
    from augkit.shape.space import build_space
    from augkit.shape.tsdf import mesh_to_tsdf

    t0 = time.perf_counter()
    grid_shape = _parse_grid(grid_text)
    try:
        check_grid_shape(grid_shape)
        grid = GridSpec(grid_shape)
    except ValueError as e:
        raise click.BadParameter(str(e), param_hint="--grid") from e
    if not models and n_parametric == 0:
        raise click.UsageError("nothing to train on: give --models and/or --parametric")
    # (record, mesh loader) pairs: meshes are loaded one at a time inside the progress loop.
    items = []
    for m in models:
        records = assets_mod.bundled_manifest() if m == BUNDLED else assets_mod.read_manifest(m)
        items += [(r, (lambda r=r: assets_mod.load_asset(r))) for r in records]
    if n_parametric:
        from augkit.shape.parametric import sample_family

        items += [(r, (lambda mesh=mesh: mesh)) for r, mesh in sample_family(n_parametric, seed=seed)]
    names = [r.name for r, _ in items]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ShapeSpaceError(f"asset names must be unique, repeated: {', '.join(dup)}")
    if len(items) < 2:
        raise ShapeSpaceError(f"need at least 2 assets to learn a shape space, got {len(items)}")
    tsdfs = np.empty((len(items), *grid.shape), np.float32)
    for i, (rec, load) in enumerate(tqdm(items, desc="TSDF", unit="asset")):
        tsdfs[i] = mesh_to_tsdf(load(), grid, np.asarray(rec.dims_lhw, dtype=np.float64))
    cfg = AutoencoderConfig(latent_dim=latent_dim, steps=steps, batch_size=batch_size, threads=threads)
    space = build_space(tsdfs, names, [r.car_class for r, _ in items], np.array([r.dims_lhw for r, _ in items]),
                        grid, cfg, seed=seed, progress=True)
    space.save(out_path)
    counts = ", ".join(f"{(np.array(space.classes) == c).sum()} {c}" for c in space.medians if c != "all")
    click.echo(f"{out_path}: {len(items)} assets ({counts}), {latent_dim}-D latent, grid {grid_text}, "
               f"loss {space.meta['final_loss']:.4f} (rec {space.meta['final_terms']['rec']:.4f}), "
               f"{time.perf_counter() - t0:.0f} s")


@shape_space.command("show")
@click.argument("space_path", required=False, type=click.Path(dir_okay=False))
@click.option("--out", "out_png", required=True, type=click.Path(dir_okay=False), help="PNG to write.")
@click.option("--steps", type=click.IntRange(min=2), default=7, show_default=True, help="Meshes per slerp row.")
def show(space_path, out_png, steps) -> None:
    """Render the medians of SPACE (default: the bundled space) and slerps between them."""
    from augkit.shape.space import ShapeSpace
    from augkit.viz.shape_space import render_shape_space_figure

    space = ShapeSpace.load(space_path)
    info = render_shape_space_figure(space, out_png, steps=steps)
    empty = f", {info['n_empty']} empty" if info["n_empty"] else ""
    click.echo(f"{out_png}: {len(space.medians)} medians and {info['n_meshes'] - len(space.medians)} "
               f"interpolated shapes{empty}")
