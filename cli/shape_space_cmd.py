"""``augkit shape-space build | show | decode``: learn the TSDF shape space of ROI-10D, look at it, get a car out."""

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


def _records(models):
    """Manifest records for the ``--models`` values (see the option's help)."""
    from pathlib import Path

    from augkit.errors import ShapeSpaceError
    from augkit.shape import assets

    out = []
    for m in models or (BUNDLED,):
        p = Path(m)
        if m == BUNDLED:
            out += assets.bundled_manifest()
        elif p.is_file():
            out += assets.read_manifest(p)
        elif p.is_dir():
            manifests = [q for q in (p / "manifest.csv", p / "MANIFEST.csv") if q.is_file()]
            if manifests:
                out += assets.read_manifest(manifests[0])
            elif any(p.glob("*.json")):
                out += assets.apolloscape_manifest(p)
            else:
                raise ShapeSpaceError(f"{p}: folder has no manifest.csv and no ApolloScape .json cars")
        else:
            raise ShapeSpaceError(f"{m}: no such manifest or folder (or use '{BUNDLED}')")
    return out


@shape_space.command("build")
@click.option(
    "--models",
    "models",
    multiple=True,
    metavar="MANIFEST_OR_DIR",
    help=f"Asset manifest CSV, or a folder holding manifest.csv (or ApolloScape .json cars); "
    f"repeatable. Default '{BUNDLED}': the 8 bundled CC0 cars + 100 parametric cars.",
)
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="Shape space .npz to write.")
@click.option(
    "--grid",
    "grid_text",
    default="64x32x32",
    show_default=True,
    help="TSDF samples along x (length) x y (height) x z (width); multiples of 16.",
)
@click.option("--latent-dim", type=click.IntRange(min=1), default=6, show_default=True)
@click.option("--steps", type=click.IntRange(min=1), default=1600, show_default=True, help="Adam steps.")
@click.option("--batch-size", type=click.IntRange(min=1), default=16, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True, help="Training seed.")
@click.option(
    "--threads",
    type=click.IntRange(min=1),
    default=2,
    show_default=True,
    help="torch threads; fixed so that a seed gives the same weights.",
)
@click.option(
    "--real-weight",
    type=click.FloatRange(min=0, min_open=True),
    default=3.0,
    show_default=True,
    help="Weight of each CAD (file) asset against 1 for a generated parametric car, in the loss and the medians.",
)
def build(models, out_path, grid_text, latent_dim, steps, batch_size, seed, threads, real_weight) -> None:
    """Compute TSDFs of the assets, train the autoencoder, write one .npz shape space."""
    import time

    from augkit.io import check_writable

    check_writable(out_path)  # before minutes of TSDFs and training

    import numpy as np
    from tqdm import tqdm

    from augkit.errors import ShapeSpaceError
    from augkit.shape.assets import load_asset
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
    records = _records(models)
    names = [r.name for r in records]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ShapeSpaceError(f"asset names must be unique, repeated: {', '.join(dup)}")
    if len(records) < 2:
        raise ShapeSpaceError(f"need at least 2 assets to learn a shape space, got {len(records)}")
    tsdfs = np.empty((len(records), *grid.shape), np.float32)
    for i, rec in enumerate(tqdm(records, desc="TSDF", unit="asset")):
        tsdfs[i] = mesh_to_tsdf(load_asset(rec), grid, np.asarray(rec.dims_lhw, dtype=np.float64))
    cfg = AutoencoderConfig(latent_dim=latent_dim, steps=steps, batch_size=batch_size, threads=threads)
    weights = np.array([1.0 if r.path.startswith("parametric:") else real_weight for r in records])
    space = build_space(
        tsdfs,
        names,
        [r.car_class for r in records],
        np.array([r.dims_lhw for r in records]),
        grid,
        cfg,
        seed=seed,
        progress=True,
        weights=weights,
    )
    space.save(out_path)
    counts = ", ".join(f"{(np.array(space.classes) == c).sum()} {c}" for c in space.medians if c != "all")
    click.echo(
        f"{out_path}: {len(records)} assets ({counts}), {latent_dim}-D latent, grid {grid_text}, "
        f"loss {space.meta['final_loss']:.4f} (rec {space.meta['final_terms']['rec']:.4f}), "
        f"{time.perf_counter() - t0:.0f} s"
    )


@shape_space.command("show")
@click.argument("space_path", required=False, type=click.Path(dir_okay=False))
@click.option("--out", "out_png", required=True, type=click.Path(dir_okay=False), help="PNG to write.")
@click.option("--steps", type=click.IntRange(min=2), default=7, show_default=True, help="Meshes per slerp row.")
def show(space_path, out_png, steps) -> None:
    """Render the medians of SPACE (default: the bundled space) and slerps between them."""
    from augkit.io import check_writable

    check_writable(out_png)
    from augkit.shape.space import ShapeSpace
    from augkit.viz.shape_space import render_shape_space_figure

    space = ShapeSpace.load(space_path)
    info = render_shape_space_figure(space, out_png, steps=steps)
    empty = f", {info['n_empty']} empty" if info["n_empty"] else ""
    click.echo(
        f"{out_png}: {len(space.medians)} medians and {info['n_meshes'] - len(space.medians)} "
        f"interpolated shapes{empty}"
    )


def _floats(text: str, what: str) -> list[float]:
    from augkit.errors import ShapeSpaceError

    try:
        vals = [float(t) for t in text.split(",")]
    except ValueError:
        raise ShapeSpaceError(f"{what} must be comma-separated numbers, got {text!r}") from None
    return vals


_MESH_FORMATS = ("ply", "obj", "glb", "stl", "off")


@shape_space.command("decode")
@click.argument("space_path", required=False, type=click.Path(dir_okay=False))
@click.option(
    "--latent",
    "latent_text",
    default=None,
    metavar="Z1,...,ZD",
    help="Latent vector, comma-separated (projected onto the unit sphere).",
)
@click.option(
    "--median",
    "median_name",
    default=None,
    metavar="CLASS",
    help="A class median instead: small_car, car, large_car, suv or all.",
)
@click.option(
    "--dims",
    "dims_text",
    required=True,
    metavar="L,H,W",
    help="Box length, height and width in metres (KITTI's l, h, w).",
)
@click.option(
    "--out",
    "out_path",
    required=True,
    type=click.Path(dir_okay=False),
    help=f"Mesh file to write ({', '.join('.' + f for f in _MESH_FORMATS)}).",
)
def decode(space_path, latent_text, median_name, dims_text, out_path) -> None:
    """Decode one shape of SPACE (default: the bundled space) to a metric mesh in the canonical object frame.

    The mesh is the decoded TSDF's zero level set, scaled so that the label box (l, h, w) is
    [-l/2, l/2] x [-h, 0] x [-w/2, w/2]: x forward, y down, z left, origin at the bottom
    centre, metres (assets_spec/README.md); side mirrors may stick out in z.
    """
    from pathlib import Path

    import numpy as np

    from augkit.errors import ShapeSpaceError
    from augkit.io import atomic_write_bytes
    from augkit.shape.space import ShapeSpace

    if (latent_text is None) == (median_name is None):
        raise ShapeSpaceError("give exactly one of --latent Z1,...,ZD and --median CLASS")
    fmt = Path(out_path).suffix.lower().lstrip(".")
    if fmt not in _MESH_FORMATS:
        raise ShapeSpaceError(f"{out_path}: unknown mesh format {fmt!r}; use one of {', '.join(_MESH_FORMATS)}")
    dims = np.array(_floats(dims_text, "--dims"))
    if dims.shape != (3,) or not np.isfinite(dims).all() or (dims <= 0).any() or (dims > 30).any():
        raise ShapeSpaceError(f"--dims must be 3 positive lengths L,H,W in metres (each <= 30), got {dims_text!r}")
    space = ShapeSpace.load(space_path)
    if median_name is not None:
        z = space.median(median_name)
        what = f"median {median_name!r}"
    else:
        z = np.array(_floats(latent_text, "--latent"))
        if z.shape != (space.latent_dim,):
            raise ShapeSpaceError(f"--latent has {len(z)} values, this shape space's latents have {space.latent_dim}")
        if not np.isfinite(z).all():
            raise ShapeSpaceError(f"--latent has a non-finite value: {latent_text!r}")
        norm = float(np.linalg.norm(z))
        if norm == 0.0:
            raise ShapeSpaceError("--latent is the zero vector: it has no direction on the latent sphere")
        z = z / norm
        what = "latent" + (f" (norm {norm:.3g}, projected onto the unit sphere)" if abs(norm - 1) > 1e-6 else "")
    mesh = space.decode_mesh(z, dims)
    data = mesh.export(file_type=fmt)
    atomic_write_bytes(out_path, data.encode() if isinstance(data, str) else data)
    lo, hi = mesh.bounds
    click.echo(
        f"{out_path}: {what}, {len(mesh.faces)} faces, box l {dims[0]:.3f} h {dims[1]:.3f} w {dims[2]:.3f} m; "
        f"mesh x [{lo[0]:.3f}, {hi[0]:.3f}] y [{lo[1]:.3f}, {hi[1]:.3f}] z [{lo[2]:.3f}, {hi[2]:.3f}] m"
    )
