r"""Mesh -> truncated signed distance grid in the normalised car frame.

Frames follow :mod:`augkit.shape.grid` exactly: the canonical mesh (x forward, y down,
z left, origin at the bottom centre of its AABB, metres) is mapped anisotropically onto
the unit cube, ``n = (X - (0, -h/2, 0)) / (l, h, w)``, and ``tsdf[i, j, k]`` samples
``n = lo + (i, j, k) * spacing`` (axis 0 = x/length, 1 = y/height, 2 = z/width).

**Distances are computed in the normalised frame**, after the anisotropic scaling: the
value at a voxel is its Euclidean distance (normalised units) to the scaled surface,
clipped to ``+-truncation`` and divided by it, negative inside.

How it is computed (numpy + scipy only, no ray-tracing library):

* **Unsigned distance.** The triangles are sampled on a regular barycentric lattice whose
  spacing ``s`` is half the smallest voxel spacing; a KD-tree of the samples gives, for every
  voxel within the truncation band, its ``k`` nearest samples, and the exact point-triangle
  distance to their triangles is taken (so the error is zero where the nearest triangle is
  among them, and at most the lattice's covering radius ``0.58 s`` elsewhere).
* **Sign by ray voting.** CAD shells are open, made of several overlapping parts and have
  mixed winding, so neither parity nor the winding number nor pseudo-normals are reliable.
  A voxel is *inside* when almost every ray it casts hits the surface: rays over the horizon
  ring and the upper hemisphere (up is -y), never downwards (car bodies are often open
  underneath). For each ray direction ``d`` the surface samples are splatted into an
  orthographic *far-depth map* (per pixel, the largest ``t = p . d`` of any sample); a ray
  from voxel ``p`` along ``d`` escapes iff ``p . d`` is at or beyond the far depth of its
  pixel. The pixel size (1.5 ``s``) is above twice the lattice's covering radius, so a
  projected surface leaves no hole. The horizon ring is voted separately so that the thin
  space under the car body (open to the sides, closed above) counts as outside.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from augkit.errors import ShapeSpaceError
from augkit.shape.grid import GridSpec, metric_to_normalised

__all__ = [
    "mesh_to_tsdf",
    "ray_directions",
    "ray_vote_occupancy",
    "surface_samples",
    "unsigned_distance",
    "winding_number",
    "closest_point_on_triangles",
]

#: Largest number of surface samples; beyond it the lattice is coarsened (paper-size grids).
MAX_SAMPLES = 1_500_000


def _check_mesh(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(mesh, trimesh.Trimesh):
        raise ShapeSpaceError(f"expected a trimesh.Trimesh, got {type(mesh).__name__}")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    if len(f) == 0 or v.ndim != 2 or v.shape[1] != 3:
        raise ShapeSpaceError(f"mesh has no triangles (vertices {v.shape}, faces {f.shape})")
    if not np.isfinite(v).all():
        raise ShapeSpaceError("mesh has non-finite vertices")
    return v, f


def closest_point_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest point on triangle ``(a, b, c)`` to ``p``, row by row.

    Parameters
    ----------
    p, a, b, c : (N, 3) float64
        Query points and triangle corners, any common frame.

    Returns
    -------
    (N, 3) float64
        Closest points (Ericson, *Real-Time Collision Detection*, 5.1.5, vectorised).
    """
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)

    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(denom != 0, 1.0 / denom, 0.0)
        v_in = vb * inv
        w_in = vc * inv
        out = a + ab * v_in[:, None] + ac * w_in[:, None]  # interior (face region)

        # Edge regions, then vertex regions (vertex tests win, so they are applied last).
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        out = np.where(m[:, None], b + (c - b) * np.nan_to_num(t_bc)[:, None], out)
        t_ac = d2 / (d2 - d6)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out = np.where(m[:, None], a + ac * np.nan_to_num(t_ac)[:, None], out)
        t_ab = d1 / (d1 - d3)
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out = np.where(m[:, None], a + ab * np.nan_to_num(t_ab)[:, None], out)
    out = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)
    return out


def surface_samples(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic samples on a barycentric lattice of every triangle.

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int
    spacing : float
        Largest lattice edge, in the units of ``vertices``. Every triangle with longest edge
        ``L`` is cut into ``ceil(L / spacing)`` steps per edge.

    Returns
    -------
    points : (S, 3) float64
        Samples (all corners and edge points included; shared ones repeat).
    face_index : (S,) int64
        The triangle each sample lies on.
    """
    tri = vertices[faces]
    edges = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)
    n_div = np.maximum(1, np.ceil(edges.max(axis=1) / spacing)).astype(np.int64)
    pts, idx = [], []
    for n in np.unique(n_div):
        sel = np.nonzero(n_div == n)[0]
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = (i + j) <= n
        bary = np.stack([n - i[keep] - j[keep], i[keep], j[keep]], axis=1).astype(np.float64) / n  # (B, 3)
        p = np.einsum("bk,fkd->fbd", bary, tri[sel]).reshape(-1, 3)
        pts.append(p)
        idx.append(np.repeat(sel, len(bary)))
    return np.concatenate(pts), np.concatenate(idx)


def unsigned_distance(
    points: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    samples: np.ndarray,
    sample_face: np.ndarray,
    max_distance: float,
    k: int = 4,
) -> np.ndarray:
    """Distance from each point to the triangle surface, exact up to the lattice covering radius.

    Parameters
    ----------
    points : (N, 3) float64
        Query points, same frame as ``vertices``.
    vertices, faces : (V, 3) float64, (F, 3) int
    samples, sample_face : (S, 3) float64, (S,) int
        From :func:`surface_samples`.
    max_distance : float
        Points farther than this from every sample get ``inf`` (they are truncated anyway).
    k : int
        Nearest samples whose triangles are tested exactly.

    Returns
    -------
    (N,) float64
        Distances; ``inf`` beyond ``max_distance``.
    """
    tree = cKDTree(samples)
    d_s, i_s = tree.query(points, k=k, distance_upper_bound=max_distance)
    d_s = d_s.reshape(len(points), k)
    i_s = i_s.reshape(len(points), k)
    dist = np.full(len(points), np.inf)
    near = np.isfinite(d_s[:, 0])
    if not near.any():
        return dist
    p = points[near]
    best = d_s[near, 0].copy()
    tri = vertices[faces]
    for col in range(k):
        ok = np.isfinite(d_s[near, col])
        fi = sample_face[np.where(ok, i_s[near, col], 0)]
        a, b, c = tri[fi, 0], tri[fi, 1], tri[fi, 2]
        q = closest_point_on_triangles(p, a, b, c)
        d = np.linalg.norm(p - q, axis=1)
        best = np.where(ok, np.minimum(best, d), best)
    dist[near] = best
    return dist


def ray_directions(n_horizon: int = 16, n_upper: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """Fixed ray directions for the inside vote, in the (normalised) car frame, y down.

    Returns
    -------
    horizon : (n_horizon, 3) float64
        Unit vectors in the ``y = 0`` plane, equally spaced in azimuth (half a step off the axes).
    upper : (n_upper, 3) float64
        Unit vectors with ``y < 0`` (upwards), a Fibonacci spiral uniform in solid angle.
    """
    phi = (np.arange(n_horizon) + 0.5) * 2.0 * np.pi / n_horizon
    horizon = np.stack([np.cos(phi), np.zeros_like(phi), np.sin(phi)], axis=1)
    k = np.arange(n_upper)
    up = (k + 0.5) / n_upper  # uniform in solid angle over the hemisphere
    az = k * np.pi * (3.0 - np.sqrt(5.0))
    r = np.sqrt(1.0 - up**2)
    upper = np.stack([r * np.cos(az), -up, r * np.sin(az)], axis=1)
    return horizon, upper


def _escapes(points: np.ndarray, samples: np.ndarray, directions: np.ndarray, pixel: float) -> np.ndarray:
    """(N,) int: how many of ``directions`` let a ray from each point leave the surface."""
    count = np.zeros(len(points), dtype=np.int64)
    lo_all = np.minimum(points.min(axis=0), samples.min(axis=0))
    hi_all = np.maximum(points.max(axis=0), samples.max(axis=0))
    radius = 0.5 * np.linalg.norm(hi_all - lo_all) + pixel
    centre = 0.5 * (lo_all + hi_all)
    size = int(np.ceil(2.0 * radius / pixel)) + 1
    s0 = samples - centre
    p0 = points - centre
    for d in directions:
        helper = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        a = np.cross(d, helper)
        a /= np.linalg.norm(a)
        b = np.cross(d, a)
        basis = np.stack([a, b, d], axis=1)  # (3, 3): columns u, v, t
        suvt = s0 @ basis
        puvt = p0 @ basis
        su = np.clip(((suvt[:, 0] + radius) / pixel).astype(np.int64), 0, size - 1)
        sv = np.clip(((suvt[:, 1] + radius) / pixel).astype(np.int64), 0, size - 1)
        far = np.full(size * size, -np.inf)
        np.maximum.at(far, su * size + sv, suvt[:, 2])
        pu = np.clip(((puvt[:, 0] + radius) / pixel).astype(np.int64), 0, size - 1)
        pv = np.clip(((puvt[:, 1] + radius) / pixel).astype(np.int64), 0, size - 1)
        count += puvt[:, 2] >= far[pu * size + pv]
    return count


def ray_vote_occupancy(
    points: np.ndarray,
    samples: np.ndarray,
    pixel: float,
    *,
    max_horizon_escapes: int = 2,
    max_upper_escapes: int = 6,
    n_horizon: int = 16,
    n_upper: int = 48,
) -> np.ndarray:
    """Inside test by ray voting against a sampled surface.

    Parameters
    ----------
    points : (N, 3) float64
        Query points in the frame of ``samples`` (normalised car frame, y down).
    samples : (S, 3) float64
        Dense surface samples (:func:`surface_samples`) with covering radius below ``pixel / 2``.
    pixel : float
        Side of a far-depth-map pixel, same units.
    max_horizon_escapes, max_upper_escapes : int
        A point is inside when at most this many horizon / upper-hemisphere rays escape.

    Returns
    -------
    (N,) bool
        True inside.
    """
    horizon, upper = ray_directions(n_horizon, n_upper)
    inside = np.zeros(len(points), dtype=bool)
    # Points outside the surface's bounding box are outside; skip them.
    lo, hi = samples.min(axis=0), samples.max(axis=0)
    cand = np.nonzero(np.all((points >= lo) & (points <= hi), axis=1))[0]
    if len(cand) == 0:
        return inside
    p = points[cand]
    ok = _escapes(p, samples, horizon, pixel) <= max_horizon_escapes
    idx = np.nonzero(ok)[0]
    if len(idx):
        ok_up = _escapes(p[idx], samples, upper, pixel) <= max_upper_escapes
        inside[cand[idx[ok_up]]] = True
    return inside


def _default_dims(vertices: np.ndarray) -> np.ndarray:
    ext = vertices.max(axis=0) - vertices.min(axis=0)
    return np.array([ext[0], ext[1], ext[2]])  # (l, h, w): x, y, z extents


def mesh_to_tsdf(
    mesh_canonical: trimesh.Trimesh,
    grid: GridSpec = GridSpec(),
    dims_lhw: np.ndarray | None = None,
    *,
    sample_factor: float = 0.5,
) -> np.ndarray:
    """Truncated signed distance grid of a car mesh, robust to open multi-part meshes.

    Parameters
    ----------
    mesh_canonical : trimesh.Trimesh
        The car in the canonical car frame (x forward, y down, z left, origin at the bottom
        centre of its AABB, metres); see :mod:`augkit.shape.grid`. May be open, made of
        several (overlapping) parts and of mixed winding.
    grid : GridSpec
        Resolution, padding and truncation.
    dims_lhw : (3,) float, optional
        Box extents ``(l, h, w)`` in metres used for the normalisation. Default: the mesh's
        own AABB extents along (x, y, z).
    sample_factor : float
        Surface lattice spacing as a fraction of the smallest voxel spacing.

    Returns
    -------
    tsdf : (X, Y, Z) float32, ``grid.shape``
        Signed distance in normalised units divided by ``grid.truncation``, clipped to
        ``[-1, 1]``, negative inside. Axis 0 = x (length), 1 = y (height, down), 2 = z (width).

    Raises
    ------
    ShapeSpaceError
        Empty mesh, non-finite vertices or non-positive ``dims_lhw``.
    """
    v, f = _check_mesh(mesh_canonical)
    dims = _default_dims(v) if dims_lhw is None else np.asarray(dims_lhw, dtype=np.float64).reshape(-1)
    if dims.shape != (3,) or not np.all(dims > 0):
        raise ShapeSpaceError(f"dims_lhw must be 3 positive extents (l, h, w) in metres, got {dims}")
    vn = metric_to_normalised(v, dims)
    pts = grid.points()

    tri = vn[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    s = sample_factor * float(grid.spacing.min())
    # Lattice density is about 1.15 / s^2 per unit area (plus edge overhead): cap the count.
    s = max(s, float(np.sqrt(2.0 * area / MAX_SAMPLES)))
    samples, sample_face = surface_samples(vn, f, s)

    trunc = grid.truncation
    dist = unsigned_distance(pts, vn, f, samples, sample_face, max_distance=trunc + s)
    inside = ray_vote_occupancy(pts, samples, pixel=1.5 * s)
    sdf = np.where(inside, -dist, dist)
    tsdf = np.clip(sdf, -trunc, trunc) / trunc
    return tsdf.reshape(grid.shape).astype(np.float32)


def winding_number(mesh: trimesh.Trimesh, points: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """Generalised winding number (Jacobson et al. 2013), naive O(N F) numpy reference.

    The sign libigl's ``winding_number`` gives: about 1 inside a closed, consistently wound
    mesh, 0 outside; fractional for open shells and off for mixed winding. Kept as the
    reference the ray vote is compared with (tests, ``bench/bench_tsdf.py``).

    Parameters
    ----------
    mesh : trimesh.Trimesh
    points : (N, 3) float64
        Same frame as the mesh.

    Returns
    -------
    (N,) float64
    """
    v, f = _check_mesh(mesh)
    tri = v[f]
    pts = np.asarray(points, dtype=np.float64)
    out = np.empty(len(pts))
    for s in range(0, len(pts), chunk):
        p = pts[s : s + chunk]
        a = tri[None, :, 0] - p[:, None]
        b = tri[None, :, 1] - p[:, None]
        c = tri[None, :, 2] - p[:, None]
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        den = (
            la * lb * lc
            + np.einsum("pfi,pfi->pf", a, b) * lc
            + np.einsum("pfi,pfi->pf", b, c) * la
            + np.einsum("pfi,pfi->pf", c, a) * lb
        )
        out[s : s + chunk] = np.arctan2(det, den).sum(axis=1) / (2.0 * np.pi)
    return out
