r"""TSDF -> metric car mesh (marching cubes), and the surface measures the shape space is judged by.

Coordinates: :func:`skimage.measure.marching_cubes` returns vertices in *array index*
order ``(i, j, k)`` — the same order as ``tsdf[i, j, k]``, i.e. (x = length, y = height,
z = width) by the contract of :mod:`augkit.shape.grid`. They are mapped to the normalised
frame with :meth:`GridSpec.index_to_normalised` and to canonical-frame metres with
:func:`augkit.shape.grid.normalised_to_metric`, exactly as the grid defines them.

:func:`mesh_silhouette` projects such a mesh at a label box into the image (annotate-shapes'
mask IoU and its preview).
"""

from __future__ import annotations

import cv2
import numpy as np

from augkit.errors import EmptyIsosurfaceError
from augkit.geometry import project, yaw_to_matrix
from augkit.shape.grid import GridSpec, normalised_to_metric


def tsdf_to_mesh(tsdf: np.ndarray, grid: GridSpec, dims_lhw) -> "trimesh.Trimesh":  # noqa: F821
    """Extract the zero level set of a TSDF as a closed triangle mesh in the canonical car frame.

    Parameters
    ----------
    tsdf : (X, Y, Z) float — values of ``grid`` (negative inside), shape ``grid.shape``.
    grid : the grid the TSDF samples.
    dims_lhw : (3,) float — metric extents (length, height, width) of the car's box, metres;
        the unit cube of the normalised frame is stretched onto it.

    Returns
    -------
    trimesh.Trimesh in canonical metres (x forward, y down, z left, origin at the bottom
    centre), faces wound so normals point outwards (positive volume). The grid is padded by
    one "outside" sample first, so a shape that touches the grid border is closed there.

    Raises
    ------
    EmptyIsosurfaceError — the TSDF has no zero crossing (all outside or all inside).
    ValueError — wrong shape, non-finite values or non-positive dims.
    """
    import trimesh
    from skimage.measure import marching_cubes

    tsdf = np.asarray(tsdf, dtype=np.float32)
    if tsdf.shape != tuple(grid.shape):
        raise ValueError(f"tsdf must have the grid's shape {tuple(grid.shape)}, got {tsdf.shape}")
    if not np.isfinite(tsdf).all():
        raise ValueError("tsdf contains NaN or inf")
    dims = np.asarray(dims_lhw, dtype=np.float64)
    if dims.shape != (3,) or not (dims > 0).all():
        raise ValueError(f"dims_lhw must be 3 positive lengths (l, h, w) in metres, got {dims_lhw!r}")
    lo, hi = float(tsdf.min()), float(tsdf.max())
    if lo >= 0.0 or hi <= 0.0:
        raise EmptyIsosurfaceError(
            f"TSDF has no zero crossing (values in [{lo:.3g}, {hi:.3g}]): nothing to mesh; "
            "the latent decodes to an empty (or all-solid) volume"
        )
    padded = np.pad(tsdf, 1, mode="constant", constant_values=1.0)
    # With skimage's default "descent" winding, a field negative inside gives outward normals
    # (positive volume; tests/shape/test_mesh.py checks the sign on an ellipsoid).
    verts_ijk, faces, _, _ = marching_cubes(padded, level=0.0, gradient_direction="descent")
    verts_n = grid.index_to_normalised(verts_ijk - 1.0)
    verts_m = normalised_to_metric(verts_n, dims)
    return trimesh.Trimesh(vertices=verts_m, faces=faces.astype(np.int64), process=False)


def largest_component_fraction(mesh) -> float:
    """Share of the surface area carried by the largest edge-connected piece of a mesh, in [0, 1].

    0.0 for a mesh without faces.
    """
    import trimesh

    if len(mesh.faces) == 0:
        return 0.0
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    area = np.bincount(labels, weights=mesh.area_faces)
    total = area.sum()
    return float(area.max() / total) if total > 0 else 0.0


def chamfer_distance(mesh_a, mesh_b, n_points: int = 5000, seed: int = 0) -> float:
    """Symmetric surface chamfer distance: mean of the two mean point-to-surface distances.

    ``n_points`` points are drawn area-uniformly on each surface (fixed ``seed``) and their
    exact distance to the *other surface* (not to its samples, which would add a bias of
    about half the sample spacing) is averaged. In the meshes' units (metres for
    :func:`tsdf_to_mesh` output).
    """
    rng = np.random.default_rng(seed)
    pa, pb = sample_surface(mesh_a, n_points, rng), sample_surface(mesh_b, n_points, rng)
    return float(0.5 * (point_to_mesh_distance(pa, mesh_b).mean() + point_to_mesh_distance(pb, mesh_a).mean()))


def point_to_mesh_distance(points: np.ndarray, mesh, k: int = 16) -> np.ndarray:
    """(N,) distance of (N, 3) points to the surface of a triangle mesh.

    Exact point-triangle distances to the ``k`` triangles with the nearest centroids; exact
    for meshes of small, even triangles such as marching-cubes output (a brute-force
    reference over all triangles is in the tests).
    """
    from scipy.spatial import cKDTree

    from augkit.shape.tsdf import closest_point_on_triangles

    p = np.asarray(points, dtype=np.float64)
    tris = np.asarray(mesh.triangles, dtype=np.float64)
    k = min(k, len(tris))
    _, idx = cKDTree(tris.mean(axis=1)).query(p, k=k)
    idx = idx.reshape(len(p), k)
    q, t = np.repeat(p, k, axis=0), tris[idx.ravel()]
    d = np.linalg.norm(q - closest_point_on_triangles(q, t[:, 0], t[:, 1], t[:, 2]), axis=1)
    return d.reshape(len(p), k).min(axis=1)


def sample_surface(mesh, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) points drawn area-uniformly on a triangle mesh."""
    tris = np.asarray(mesh.triangles)
    area = np.asarray(mesh.area_faces)
    if len(tris) == 0 or area.sum() <= 0:
        raise ValueError("cannot sample a mesh without surface area")
    face = rng.choice(len(tris), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tris[face]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def tsdf_iou(tsdf_a: np.ndarray, tsdf_b: np.ndarray) -> float:
    """Volumetric IoU of the inside (``tsdf < 0``) voxels of two TSDFs on one grid.

    1.0 when both are empty.
    """
    a, b = np.asarray(tsdf_a) < 0, np.asarray(tsdf_b) < 0
    if a.shape != b.shape:
        raise ValueError(f"TSDFs must share a grid, got {a.shape} and {b.shape}")
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def ground_contact(mesh, dims_lhw, *, touch: float = 0.02, wheel_touch: float = 0.05) -> dict:
    """How a car mesh stands on the ground of its box: lowest point, four wheels, the gap under the body.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        In the canonical frame (y down, the box bottom at ``y = 0``), metres.
    dims_lhw : (3,) float
        The box (l, h, w), metres.
    touch : float
        The lowest point must be within this height of the ground, metres.
    wheel_touch : float
        A wheel is present in a quadrant when the quadrant's lowest point is within this height
        of the ground (a decoded tyre is rounded by the grid: 5.8 cm between height samples on
        a 1.5 m tall car at 64 x 32 x 32), metres.

    Returns
    -------
    dict
        ``gap_m``: height of the lowest surface point above the box bottom (negative: below);
        ``quadrant_low_m``: (4,) lowest point of front-left, front-right, rear-left, rear-right
        (outside the middle 30 % of the length); ``wheels``: how many are within
        ``wheel_touch``; ``clearance_m``: height of the lowest surface point over the middle of
        the underbody (``|x| < 0.15 l``, ``|z| < 0.3 w``), i.e. the gap under the body between
        the axles; ``standing``: ``gap_m <= touch``, four wheels, and a clearance more than
        twice ``wheel_touch`` (the wheels stick out below the body).
    """
    l, h, w = np.asarray(dims_lhw, dtype=np.float64)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if len(v) == 0:
        raise ValueError("mesh has no vertices")
    height = -v[:, 1]
    gap = float(height.min())
    x, z = v[:, 0], v[:, 2]
    outer = np.abs(x) > 0.15 * l
    quad = []
    for sx, sz in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        sel = outer & (np.sign(x) == sx) & (np.sign(z) == sz)
        quad.append(float(height[sel].min()) if sel.any() else float(h))
    wheels = int(sum(q <= wheel_touch for q in quad))
    mid = (np.abs(x) < 0.15 * l) & (np.abs(z) < 0.3 * w)
    clearance = float(height[mid].min()) if mid.any() else float(h)
    return {
        "gap_m": gap,
        "quadrant_low_m": quad,
        "wheels": wheels,
        "clearance_m": clearance,
        "standing": bool(gap <= touch and wheels == 4 and clearance > 2 * wheel_touch),
    }


def mesh_silhouette(mesh, box: np.ndarray, P2: np.ndarray, image_size) -> np.ndarray:
    """(H, W) bool silhouette of a canonical-frame mesh placed at a label box, projected with P2.

    Exact polygon fill of every triangle (sub-pixel fixed point); triangles with a vertex
    closer than 0.1 m to the camera plane are skipped.
    """
    W, H = image_size
    v = np.asarray(mesh.vertices) @ yaw_to_matrix(box[6]).T + box[:3]
    uv, depth = project(v, P2)
    f = np.asarray(mesh.faces)
    ok = (depth[f] > 0.1).all(1)
    tri = uv[f[ok]]
    sil = np.zeros((H, W), np.uint8)
    if len(tri):
        shift = 4
        pts = np.rint(tri * (1 << shift)).astype(np.int32)
        # Limit coordinates so cv2's fixed point arithmetic cannot overflow.
        pts = np.clip(pts, -(1 << 24), 1 << 24)
        cv2.fillPoly(sil, list(pts), 1, lineType=cv2.LINE_8, shift=shift)
    return sil.astype(bool)
