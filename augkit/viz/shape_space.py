"""``augkit shape-space show``: the class medians of a shape space and slerp paths between them.

Drawn with matplotlib (flat-shaded triangles, painter's order) so the figure needs no GL
context. Meshes are shown in the canonical car frame, turned so that up (-y) is up and the
car faces front-left.
"""

from __future__ import annotations

import numpy as np

from augkit.errors import EmptyIsosurfaceError
from augkit.io import atomic_path
from augkit.shape.mesh import ground_contact

#: Body colour per class (RGB in [0, 1]); "all" is grey.
CLASS_RGB = {
    "small_car": (0.30, 0.62, 0.86),
    "car": (0.90, 0.45, 0.20),
    "large_car": (0.40, 0.72, 0.35),
    "suv": (0.70, 0.40, 0.75),
    "all": (0.60, 0.60, 0.60),
}
_LIGHT = np.array([0.35, -0.55, 0.75])


def _draw_mesh(ax, mesh, rgb, extent: float) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    # Canonical (x fwd, y down, z left) -> display (x, z, -y): right-handed with up = +Z.
    v = np.asarray(mesh.vertices)[:, [0, 2, 1]] * np.array([1.0, 1.0, -1.0])
    faces = np.asarray(mesh.faces)
    tris = v[faces]
    # Shade by the face's mean vertex normal: marching-cubes facets then read as a smooth body.
    vn = np.asarray(mesh.vertex_normals)[:, [0, 2, 1]] * np.array([1.0, 1.0, -1.0])
    n = vn[faces].mean(axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    shade = 0.35 + 0.65 * np.clip(n @ (_LIGHT / np.linalg.norm(_LIGHT)), 0, 1)
    colors = np.clip(np.asarray(rgb)[None] * shade[:, None] + 0.08, 0, 1)
    ax.add_collection3d(Poly3DCollection(tris, facecolors=colors, edgecolors="none", linewidths=0))
    r, zc = extent / 2, 0.5 * (v[:, 2].min() + v[:, 2].max())
    ax.set_xlim(-r, r)
    ax.set_ylim(-r, r)
    ax.set_zlim(zc - r * 0.45, zc + r * 0.45)
    ax.set_box_aspect((1, 1, 0.45), zoom=1.45)
    ax.view_init(elev=18, azim=-125)
    ax.set_axis_off()


def render_shape_space_figure(space, out_png, *, steps: int = 7, pairs=None, dpi: int = 110) -> dict:
    """Write a PNG grid: row 1 the class medians (and "all"), then one row per median pair, slerped.

    Parameters
    ----------
    space : :class:`augkit.shape.space.ShapeSpace`.
    out_png : path of the PNG (written atomically).
    steps : meshes per slerp row (>= 2; the ends are the two medians).
    pairs : (name_a, name_b) median pairs for the slerp rows; default: consecutive classes and
        (first, last).

    Returns
    -------
    dict with ``n_meshes`` drawn and ``n_empty`` latents that decoded to no surface.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if steps < 2:
        raise ValueError(f"steps must be >= 2, got {steps}")
    names = list(space.medians)
    classes = [n for n in names if n != "all"]
    if pairs is None:
        pairs = list(zip(classes[:-1], classes[1:]))
        if len(classes) > 2:
            pairs.append((classes[0], classes[-1]))
    cols = max(len(names), steps)
    rows = 1 + len(pairs)
    fig = plt.figure(figsize=(2.3 * cols, 1.75 * rows + 0.5))
    extent = float(space.dims_lhw[:, 0].max()) * 1.05
    ts = np.linspace(0, 1, steps)
    cells = []
    for i, n in enumerate(names):
        dims = space.class_dims(n)
        cells.append((0, i, space.medians[n], dims, f"{n}  ({dims[0]:.1f} x {dims[1]:.1f} x {dims[2]:.1f} m)", n))
    for r, (a, b) in enumerate(pairs, start=1):
        da, db = space.class_dims(a), space.class_dims(b)
        for i, (t, z) in enumerate(zip(ts, space.slerp(a, b, ts))):
            label = a if i == 0 else b if i == steps - 1 else f"t = {t:.2f}"
            rgb = (
                np.asarray(CLASS_RGB.get(a, CLASS_RGB["all"])) * (1 - t)
                + np.asarray(CLASS_RGB.get(b, CLASS_RGB["all"])) * t
            )
            cells.append((r, i, z, (1 - t) * da + t * db, label, tuple(rgb)))
    tsdfs = space.decode_tsdf(np.stack([c[2] for c in cells]))
    n_empty = 0
    for (r, i, _, dims, label, colour), tsdf in zip(cells, tsdfs):
        ax = fig.add_subplot(rows, cols, r * cols + i + 1, projection="3d")
        rgb = CLASS_RGB.get(colour, CLASS_RGB["all"]) if isinstance(colour, str) else colour
        try:
            from augkit.shape.mesh import tsdf_to_mesh

            _draw_mesh(ax, tsdf_to_mesh(tsdf, space.grid, dims), rgb, extent)
        except EmptyIsosurfaceError:
            n_empty += 1
            ax.set_axis_off()
            label += " (empty)"
        ax.set_title(label.replace("_", " "), fontsize=9, pad=-4)
    for r, (a, b) in enumerate(pairs, start=1):
        fig.text(
            0.005,
            1 - (r + 0.5) / rows * (1.75 * rows) / (1.75 * rows + 0.5) - 0.5 / (1.75 * rows + 0.5),
            f"{a} -> {b}".replace("_", " "),
            rotation=90,
            va="center",
            fontsize=9,
            color="0.3",
        )
    fig.text(
        0.005,
        1 - 0.5 / rows * (1.75 * rows) / (1.75 * rows + 0.5) - 0.5 / (1.75 * rows + 0.5),
        "medians",
        rotation=90,
        va="center",
        fontsize=9,
        color="0.3",
    )
    n_assets = len(space.names)
    fig.suptitle(
        f"Shape space: {n_assets} training cars, {space.latent_dim}-D latent, grid "
        f"{'x'.join(map(str, space.grid.shape))}. Top: Weiszfeld medians; below: slerp between medians",
        fontsize=11,
    )
    fig.subplots_adjust(
        left=0.02, right=0.995, bottom=0.0, top=1 - 0.5 / (1.75 * rows + 0.5) - 0.01, wspace=0.0, hspace=0.05
    )
    try:
        with atomic_path(out_png) as tmp:
            fig.savefig(tmp, dpi=dpi, format="png")
    finally:
        plt.close(fig)
    return {"n_meshes": len(cells), "n_empty": n_empty}


def _draw_side(ax, mesh, rgb, dims) -> None:
    """Side view (from the car's left, +z) of a canonical mesh with its box and the ground line."""
    from matplotlib.collections import PolyCollection

    v = np.asarray(mesh.vertices)
    faces = np.asarray(mesh.faces)
    n = np.asarray(mesh.face_normals)
    keep = n[:, 2] > 0  # faces turned towards the viewer
    order = np.argsort(v[faces[keep]][:, :, 2].mean(axis=1))
    tris = v[faces[keep]][order][:, :, :2] * np.array([1.0, -1.0])  # (x, height)
    shade = 0.45 + 0.55 * np.clip(n[keep][order] @ np.array([0.25, -0.45, 0.86]), 0, 1)
    colors = np.clip(np.asarray(rgb)[None] * shade[:, None] + 0.06, 0, 1)
    ax.add_collection(PolyCollection(tris, facecolors=colors, edgecolors="none"))
    l, h, _ = dims
    ax.plot([-l / 2, l / 2, l / 2, -l / 2, -l / 2], [0, 0, h, h, 0], color="0.35", lw=0.6, ls="--")
    ax.axhline(0.0, color=(0.8, 0.1, 0.1), lw=1.0)
    ax.set_xlim(-l / 2 - 0.15, l / 2 + 0.15)
    ax.set_ylim(-0.12, h + 0.1)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    for s in ax.spines.values():
        s.set_visible(False)


def render_medians_side(space, out_png, *, dpi: int = 90) -> dict:
    """PNG of every median from the side at its class's median size, with its box (dashed) and the
    ground line (red); the title gives the lowest point's gap to the ground, the wheels found on
    it and the clearance under the body between the axles (:func:`augkit.shape.mesh.ground_contact`).

    Returns ``{median name: ground_contact dict}``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(space.medians)
    fig, axs = plt.subplots(1, len(names), figsize=(3.1 * len(names), 1.55))
    out = {}
    for ax, name in zip(np.atleast_1d(axs), names):
        dims = space.class_dims(name)
        mesh = space.decode_mesh(space.medians[name], dims)
        gc = ground_contact(mesh, dims)
        out[name] = gc
        _draw_side(ax, mesh, CLASS_RGB.get(name, CLASS_RGB["all"]), dims)
        ax.set_title(
            f"{name.replace('_', ' ')}: gap {100 * gc['gap_m']:.1f} cm, {gc['wheels']} wheels,\n"
            f"clearance {100 * gc['clearance_m']:.0f} cm",
            fontsize=8,
        )
    fig.subplots_adjust(left=0.005, right=0.995, bottom=0.02, top=0.72, wspace=0.04)
    try:
        with atomic_path(out_png) as tmp:
            fig.savefig(tmp, dpi=dpi, format="png")
    finally:
        plt.close(fig)
    return out


def render_reconstructions(rows, out_png, *, dpi: int = 80) -> None:
    """PNG with one row per car: raw CAD mesh, the mesh of its TSDF, and its decode from the space.

    Parameters
    ----------
    rows : list of ``(title, raw_mesh, tsdf_mesh, decoded_mesh, caption)`` — meshes in the
        canonical frame, metres; ``caption`` goes under the decode (e.g. its IoU).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(3 * 2.6, 1.9 * len(rows) + 0.3))
    extent = max(float(r[1].extents[0]) for r in rows) * 1.05
    for i, (title, raw, tsdf_mesh, dec, caption) in enumerate(rows):
        for j, (m, label, rgb) in enumerate(
            [
                (raw, f"{title}: raw CAD", (0.55, 0.55, 0.6)),
                (tsdf_mesh, "its TSDF (input)", (0.35, 0.6, 0.85)),
                (dec, f"decode: {caption}", (0.9, 0.5, 0.25)),
            ]
        ):
            ax = fig.add_subplot(len(rows), 3, 3 * i + j + 1, projection="3d")
            _draw_mesh(ax, m, rgb, extent)
            ax.set_title(label.replace("_", " "), fontsize=8, pad=-4)
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=0.97, wspace=0.0, hspace=0.08)
    try:
        with atomic_path(out_png) as tmp:
            fig.savefig(tmp, dpi=dpi, format="png")
    finally:
        plt.close(fig)
