r"""Mesh -> truncated signed distance grid in the normalised car frame.

Frames follow :mod:`augkit.shape.grid` exactly: the canonical mesh (x forward, y down,
z left, origin at the bottom centre of its AABB, metres) is mapped anisotropically onto
the unit cube, ``n = (X - (0, -h/2, 0)) / (l, h, w)``, and ``tsdf[i, j, k]`` samples
``n = lo + (i, j, k) * spacing`` (axis 0 = x/length, 1 = y/height, 2 = z/width).

**Distances are computed in the normalised frame**, after the anisotropic scaling: the
value at a voxel is its Euclidean distance (normalised units) to the scaled surface,
clipped to ``+-truncation`` and divided by it, negative inside.

How it is computed (numpy + scipy only, no ray-tracing library; ``bench/bench_tsdf.py`` times
it at the default 64 x 32 x 32 and at the paper's 256 x 128 x 128):

* **Surface samples.** Each triangle is sampled in rows parallel to its longest edge
  (:func:`surface_samples`), so the count follows the area, not the longest edge.
* **Unsigned distance.** A KD-tree of samples at the smallest voxel spacing gives, for
  every voxel that an EDT bound puts within the truncation band, its 4 nearest samples; the
  exact point-triangle distance to their triangles is kept (exact wherever the closest
  triangle is among them; measured 99th-percentile error 2e-5, worst 2e-3 normalised units).
* **Sign by ray voting.** CAD shells are open, made of many overlapping parts and of mixed
  winding, so parity, the winding number and pseudo-normals all fail on them. A voxel is
  *inside* when at most 2 of 16 rays along the horizon and at most 6 of 48 rays over the
  upper hemisphere (up is -y) escape; rays never go down, since car bodies are often open
  underneath, and the horizon ring is voted on its own so that the thin space under the body
  (closed above, open to the sides) stays outside. For each direction the samples (at half
  the smallest voxel spacing) are splatted into an orthographic *far-depth map*
  (:class:`FarDepthMaps`: per pixel the largest ``t = p . d``); a ray escapes iff its start
  is at or beyond the far depth of its pixel. Pixels are 1.7 sample spacings, above twice
  the samples' covering radius, so a surface leaves no holes in its map.
* **Near-surface refinement.** A ray passing within half a pixel of a surface counts as
  blocked, which dilates the solid by up to half a pixel (grazing rays along floors and
  roofs). A voxel closer than a pixel to the surface therefore takes the vote of the point
  1.25 pixels beyond its closest surface point on its own side, whenever the points on the
  two sides vote differently (:func:`_refine_near_surface`).

Accuracy (``bench/bench_tsdf.py``): occupancy IoU vs exact parity on watertight parametric
cars 0.99; the same cars with 5 % of the faces removed and half of the rest flipped 0.99,
where the winding number gives 0.002. The vote fills cavities open only downwards (the
wheel-well pockets inboard of the tyres); that is the known difference to exact occupancy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.ndimage import distance_transform_edt
from scipy.spatial import cKDTree

from augkit.errors import ShapeSpaceError
from augkit.shape.grid import GridSpec, metric_to_normalised

__all__ = [
    "mesh_to_tsdf",
    "ray_directions",
    "ray_vote_occupancy",
    "vote_maps",
    "far_depth_maps",
    "count_escapes",
    "FarDepthMaps",
    "surface_samples",
    "unsigned_distance",
    "winding_number",
    "closest_point_on_triangles",
    "parity_occupancy",
]

#: Largest number of surface samples per set; beyond it the sampling is coarsened (paper-size grids).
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
    """Deterministic samples of every triangle, in rows parallel to its longest edge.

    A triangle with longest edge ``a -> b`` and apex ``c`` at height ``h`` above it gets
    ``ceil(h / spacing) + 1`` rows (from the edge up to the apex), each sampled every
    ``<= spacing`` from side to side, ends included. The count grows with the area
    (about ``area / spacing^2`` plus the perimeter), so skinny triangles are not
    over-sampled. A surface point is within about ``0.7 spacing`` of a sample (at most
    ``1.12 spacing`` beside a very sharp corner).

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int
    spacing : float
        Largest step between rows and along a row, in the units of ``vertices``.

    Returns
    -------
    points : (S, 3) float64
        Samples (corners shared by triangles repeat).
    face_index : (S,) int64
        The triangle each sample lies on.
    """
    tri = vertices[faces]
    edge_len = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)  # edge k runs from corner k to k + 1
    k = np.argmax(edge_len, axis=1)
    order = np.stack([k, (k + 1) % 3, (k + 2) % 3], axis=1)
    t = np.take_along_axis(tri, order[:, :, None], axis=1)
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    base = np.linalg.norm(b - a, axis=1)
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    height = np.where(base > 0, area2 / np.maximum(base, 1e-300), 0.0)
    n_rows = np.maximum(1, np.ceil(height / spacing)).astype(np.int64) + 1  # rows 0 .. n_rows - 1
    row_tri = np.repeat(np.arange(len(tri)), n_rows)
    first = np.cumsum(n_rows) - n_rows
    row_k = np.arange(len(row_tri)) - np.repeat(first, n_rows)
    row_t = row_k / (n_rows[row_tri] - 1)  # 0 at the base, 1 at the apex
    p0 = a[row_tri] + row_t[:, None] * (c[row_tri] - a[row_tri])
    p1 = b[row_tri] + row_t[:, None] * (c[row_tri] - b[row_tri])
    n_seg = np.maximum(1, np.ceil((1.0 - row_t) * base[row_tri] / spacing)).astype(np.int64)
    n_seg[row_t >= 1.0] = 0  # the apex row is one point
    n_pts = n_seg + 1
    pt_row = np.repeat(np.arange(len(row_tri)), n_pts)
    first = np.cumsum(n_pts) - n_pts
    j = np.arange(len(pt_row)) - np.repeat(first, n_pts)
    u = j / np.maximum(n_seg[pt_row], 1)
    pts = p0[pt_row] + u[:, None] * (p1[pt_row] - p0[pt_row])
    return pts, row_tri[pt_row]


def unsigned_distance(
    points: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    samples: np.ndarray,
    sample_face: np.ndarray,
    max_distance: float,
    k: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """Distance from each point to the triangle surface, and the closest surface point.

    Exact where the closest triangle owns one of the ``k`` nearest samples, otherwise over
    by at most the sampling's covering radius.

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
    dist : (N,) float64
        Distances; ``inf`` beyond ``max_distance``.
    closest : (N, 3) float64
        Closest surface points (NaN where ``dist`` is ``inf``).
    """
    # Samples lie on a 2-D surface: median splits and shrunk node boxes (the defaults) made
    # the queries slower. Querying far from the surface is slow too; callers pre-filter
    # with a band mask.
    tree = cKDTree(samples, balanced_tree=False, compact_nodes=False)
    d_s, i_s = tree.query(points, k=k, distance_upper_bound=max_distance)
    d_s = d_s.reshape(len(points), k)
    i_s = i_s.reshape(len(points), k)
    dist = np.full(len(points), np.inf)
    closest = np.full((len(points), 3), np.nan)
    near = np.isfinite(d_s[:, 0])
    if not near.any():
        return dist, closest
    p = points[near]
    best = np.full(len(p), np.inf)
    best_q = np.zeros_like(p)
    tri = vertices[faces]
    for col in range(k):
        ok = np.isfinite(d_s[near, col])
        fi = sample_face[np.where(ok, i_s[near, col], 0)]
        q = closest_point_on_triangles(p, tri[fi, 0], tri[fi, 1], tri[fi, 2])
        d = np.linalg.norm(p - q, axis=1)
        better = ok & (d < best)
        best = np.where(better, d, best)
        best_q[better] = q[better]
    dist[near] = best
    closest[near] = best_q
    return dist, closest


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


@dataclass(frozen=True)
class FarDepthMaps:
    """Orthographic far-depth maps of a sampled surface, one per ray direction.

    ``maps[d, u * size + v]`` is the largest ``t = (x - centre) . directions[d]`` of the
    samples that fall in pixel ``(u, v)`` of the plane ``(bases[d, :, 0], bases[d, :, 1])``
    (``-inf`` where none fall). A ray from ``p`` along ``directions[d]`` escapes iff its own
    ``t`` is at or beyond the far depth of its pixel.
    """

    directions: np.ndarray
    """(D, 3) unit ray directions."""
    bases: np.ndarray
    """(D, 3, 3) columns ``u, v, t`` of each map's frame."""
    maps: np.ndarray
    """(D, size * size) float64 far depths."""
    centre: np.ndarray
    """(3,) centre of the samples' bounding box (map origin)."""
    radius: float
    """Half-width of every map, covering the samples' bounding sphere."""
    pixel: float
    """Pixel side."""
    size: int
    """Pixels per map side."""
    lo: np.ndarray
    """(3,) samples' bounding box: points outside it are outside the surface."""
    hi: np.ndarray
    """(3,) see ``lo``."""


def far_depth_maps(samples: np.ndarray, directions: np.ndarray, pixel: float) -> FarDepthMaps:
    """Splat surface samples into one far-depth map per direction (see :class:`FarDepthMaps`)."""
    lo, hi = samples.min(axis=0), samples.max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo)) + pixel
    size = int(np.ceil(2.0 * radius / pixel)) + 1
    cols = [np.ascontiguousarray(samples[:, k] - centre[k]) for k in range(3)]
    bases = np.empty((len(directions), 3, 3))
    maps = np.full((len(directions), size * size), -np.inf)
    for i, d in enumerate(directions):
        helper = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        a = np.cross(d, helper)
        a /= np.linalg.norm(a)
        bases[i] = np.stack([a, np.cross(d, a), d], axis=1)
        u, v, t = _project(cols, bases[i])
        np.maximum.at(maps[i], _pixel_index(u, v, radius, pixel, size), t)
    return FarDepthMaps(np.asarray(directions, dtype=np.float64), bases, maps, centre, radius, pixel, size, lo, hi)


def count_escapes(maps: FarDepthMaps, points: np.ndarray, which: np.ndarray | None = None) -> np.ndarray:
    """(N,) int64: how many rays (of directions ``which``, default all) escape from each point.

    ``points`` must lie inside the maps' bounding box (``maps.lo`` .. ``maps.hi``).
    """
    which = np.arange(len(maps.directions)) if which is None else np.asarray(which)
    count = np.zeros(len(points), dtype=np.int64)
    cols = [np.ascontiguousarray(points[:, k] - maps.centre[k]) for k in range(3)]
    for i in which:
        u, v, t = _project(cols, maps.bases[i])
        count += t >= maps.maps[i][_pixel_index(u, v, maps.radius, maps.pixel, maps.size)]
    return count


def _project(cols: list[np.ndarray], basis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # Column-wise on purpose: ``points @ basis`` goes through multi-threaded BLAS, whose
    # spinning threads made this several times slower on a busy machine.
    x, y, z = cols
    return tuple(x * basis[0, k] + y * basis[1, k] + z * basis[2, k] for k in range(3))


def _pixel_index(u: np.ndarray, v: np.ndarray, radius: float, pixel: float, size: int) -> np.ndarray:
    iu = np.clip(((u + radius) * (1.0 / pixel)).astype(np.int64), 0, size - 1)
    iv = np.clip(((v + radius) * (1.0 / pixel)).astype(np.int64), 0, size - 1)
    return iu * size + iv


def ray_vote_occupancy(
    points: np.ndarray,
    samples: np.ndarray,
    pixel: float,
    *,
    max_horizon_escapes: int = 2,
    max_upper_escapes: int = 6,
    n_horizon: int = 16,
    n_upper: int = 48,
    maps: "FarDepthMaps | None" = None,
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
    n_horizon, n_upper : int
        Ray counts (:func:`ray_directions`); ignored when ``maps`` is given.
    maps : FarDepthMaps, optional
        Precomputed :func:`vote_maps` of ``samples`` (reused across calls; ``samples`` may
        then be None).

    Returns
    -------
    (N,) bool
        True inside.
    """
    if maps is None:
        maps = vote_maps(samples, pixel, n_horizon=n_horizon, n_upper=n_upper)
    n_h = int(np.sum(maps.directions[:, 1] == 0.0))
    inside = np.zeros(len(points), dtype=bool)
    # Points outside the surface's bounding box are outside; skip them.
    cand = np.nonzero(np.all((points >= maps.lo) & (points <= maps.hi), axis=1))[0]
    if len(cand) == 0:
        return inside
    p = points[cand]
    ok = count_escapes(maps, p, np.arange(n_h)) <= max_horizon_escapes
    idx = np.nonzero(ok)[0]
    if len(idx):
        ok_up = count_escapes(maps, p[idx], np.arange(n_h, len(maps.directions))) <= max_upper_escapes
        inside[cand[idx[ok_up]]] = True
    return inside


def vote_maps(samples: np.ndarray, pixel: float, *, n_horizon: int = 16, n_upper: int = 48) -> FarDepthMaps:
    """The far-depth maps of :func:`ray_vote_occupancy`: horizon directions first, then upper."""
    horizon, upper = ray_directions(n_horizon, n_upper)
    return far_depth_maps(samples, np.concatenate([horizon, upper]), pixel)


def _refine_near_surface(inside, pts, dist, closest, maps):
    """Re-decide the sign of points closer to the surface than a depth-map pixel.

    A ray passing within half a pixel of a surface counts as blocked by it, so the vote
    dilates the solid by up to half a pixel (grazing rays along floors and roofs). For such
    a point ``p`` with closest surface point ``q``, vote instead at ``q +- D n``,
    ``n = (p - q) / |p - q|``, ``D = 1.25 pixel``: if the two disagree, the surface at ``q``
    separates inside from outside and ``p`` takes the side it is on; if they agree (a thin
    sheet, or a point in a gap), the original vote stays.
    """
    near = np.nonzero(dist < maps.pixel)[0]
    if len(near) == 0:
        return inside
    p, q = pts[near], closest[near]
    n = p - q
    ln = np.linalg.norm(n, axis=1)
    ok = ln > 1e-12
    near, p, q, n = near[ok], p[ok], q[ok], n[ok] / ln[ok, None]
    D = 1.25 * maps.pixel
    both = ray_vote_occupancy(np.concatenate([q + D * n, q - D * n]), None, maps.pixel, maps=maps)
    plus, minus = both[: len(near)], both[len(near) :]
    decided = plus != minus
    out = inside.copy()
    out[near[decided]] = plus[decided]
    return out


def _band_mask(samples: np.ndarray, grid: GridSpec, max_distance: float) -> np.ndarray:
    """(X*Y*Z,) bool: voxels that may lie within ``max_distance`` of a sample (cheap EDT bound)."""
    ijk = np.rint((samples - grid.lo) / grid.spacing).astype(np.int64)
    shape = np.asarray(grid.shape)
    ok = np.all((ijk >= 0) & (ijk < shape), axis=1)
    occ = np.zeros(grid.shape, dtype=bool)
    occ[tuple(ijk[ok].T)] = True
    if not occ.any():
        return np.ones(occ.size, dtype=bool)
    # A sample lies within half a voxel diagonal of its voxel's centre.
    edt = distance_transform_edt(~occ, sampling=grid.spacing)
    return (edt <= max_distance + 0.5 * float(np.linalg.norm(grid.spacing)) + 1e-9).ravel()


def _default_dims(vertices: np.ndarray) -> np.ndarray:
    ext = vertices.max(axis=0) - vertices.min(axis=0)
    return np.array([ext[0], ext[1], ext[2]])  # (l, h, w): x, y, z extents


def mesh_to_tsdf(
    mesh_canonical: trimesh.Trimesh,
    grid: GridSpec = GridSpec(),
    dims_lhw: np.ndarray | None = None,
    *,
    sample_factor: float = 0.5,
    distance_sample_factor: float = 1.0,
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
        Spacing of the surface samples splatted for the ray vote, as a fraction of the
        smallest voxel spacing (the depth-map pixel is 1.7 times it).
    distance_sample_factor : float
        Spacing of the surface samples that pick candidate triangles for the exact distance,
        same unit. Coarser is faster; the distance stays exact wherever the closest triangle
        owns one of a voxel's 4 nearest samples (measured: 99th percentile error 2e-5,
        worst 2e-3 normalised units at 128 x 64 x 64).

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
    # About 1 / s^2 samples per unit area (plus the perimeters): cap the count for big grids.
    s_min = float(np.sqrt(2.0 * area / MAX_SAMPLES))
    s = max(sample_factor * float(grid.spacing.min()), s_min)
    s_d = max(distance_sample_factor * float(grid.spacing.min()), s_min)
    samples, _ = surface_samples(vn, f, s)
    d_samples, d_face = surface_samples(vn, f, s_d)

    trunc = grid.truncation
    dist = np.full(len(pts), np.inf)
    closest = np.full((len(pts), 3), np.nan)
    band = _band_mask(d_samples, grid, trunc + s_d)
    dist[band], closest[band] = unsigned_distance(pts[band], vn, f, d_samples, d_face, max_distance=trunc + s_d)
    pixel = 1.7 * s
    maps = vote_maps(samples, pixel)
    inside = ray_vote_occupancy(pts, samples, pixel, maps=maps)
    inside = _refine_near_surface(inside, pts, dist, closest, maps)
    sdf = np.where(inside, -dist, dist)
    tsdf = np.clip(sdf, -trunc, trunc) / trunc
    return tsdf.reshape(grid.shape).astype(np.float32)


def winding_number(mesh: trimesh.Trimesh, points: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Generalised winding number (Jacobson et al. 2013), naive O(N F) numpy reference.

    The sign libigl's ``winding_number`` gives: about 1 inside a closed, consistently wound
    mesh, 0 outside; fractional for open shells and off for mixed winding. Kept as the
    reference the ray vote is compared with (tests, ``bench/bench_tsdf.py``). Slow: its cost
    grows with points x triangles.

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
    t = [[np.ascontiguousarray(tri[:, i, k]) for k in range(3)] for i in range(3)]  # t[corner][axis]
    pts = np.asarray(points, dtype=np.float64)
    out = np.empty(len(pts))
    for s in range(0, len(pts), chunk):
        p = pts[s : s + chunk]
        # Per-coordinate (P, F) arrays: no (P, F, 3) temporaries.
        a = [t[0][k][None, :] - p[:, k, None] for k in range(3)]
        b = [t[1][k][None, :] - p[:, k, None] for k in range(3)]
        c = [t[2][k][None, :] - p[:, k, None] for k in range(3)]
        la, lb, lc = (np.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2]) for x in (a, b, c))
        det = (
            a[0] * (b[1] * c[2] - b[2] * c[1]) + a[1] * (b[2] * c[0] - b[0] * c[2]) + a[2] * (b[0] * c[1] - b[1] * c[0])
        )
        ab = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
        bc = b[0] * c[0] + b[1] * c[1] + b[2] * c[2]
        ca = c[0] * a[0] + c[1] * a[1] + c[2] * a[2]
        den = la * lb * lc + ab * lc + bc * la + ca * lb
        out[s : s + chunk] = np.arctan2(det, den).sum(axis=1) / (2.0 * np.pi)
    return out


def parity_occupancy(mesh_canonical: trimesh.Trimesh, grid: GridSpec = GridSpec(), dims_lhw=None) -> np.ndarray:
    """Exact inside test for **watertight** meshes by ray parity along +z, on the TSDF grid.

    The reference the ray vote is checked against: for every grid column ``(x_i, y_j)`` the
    crossings of the line with all triangles are found by a 2-D point-in-triangle test in
    the x-y plane (columns nudged by ~1e-7 so no line passes through an edge or vertex), and
    a sample is inside when an odd number of crossings lie beyond it. Wrong for open or
    self-overlapping meshes (that is what :func:`mesh_to_tsdf` is for).

    Returns
    -------
    (X, Y, Z) bool, ``grid.shape``
        True inside; frames and axes as :func:`mesh_to_tsdf`.
    """
    v, f = _check_mesh(mesh_canonical)
    dims = _default_dims(v) if dims_lhw is None else np.asarray(dims_lhw, dtype=np.float64)
    tri = metric_to_normalised(v, dims)[f]
    X, Y, Z = grid.shape
    xs = grid.lo[0] + np.arange(X) * grid.spacing[0] + 1.234567e-7
    ys = grid.lo[1] + np.arange(Y) * grid.spacing[1] + 7.654321e-8
    zs = grid.lo[2] + np.arange(Z) * grid.spacing[2]
    count = np.zeros((X, Y, Z), dtype=np.int64)
    lo = tri[:, :, :2].min(axis=1)
    hi = tri[:, :, :2].max(axis=1)
    i0 = np.searchsorted(xs, lo[:, 0])
    i1 = np.searchsorted(xs, hi[:, 0], side="right")
    j0 = np.searchsorted(ys, lo[:, 1])
    j1 = np.searchsorted(ys, hi[:, 1], side="right")
    for t in np.nonzero((i1 > i0) & (j1 > j0))[0]:
        gx, gy = np.meshgrid(xs[i0[t] : i1[t]], ys[j0[t] : j1[t]], indexing="ij")
        a, b, c = tri[t]
        d = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1])
        if d == 0:
            continue
        l1 = ((b[0] - gx) * (c[1] - gy) - (c[0] - gx) * (b[1] - gy)) / d
        l2 = ((c[0] - gx) * (a[1] - gy) - (a[0] - gx) * (c[1] - gy)) / d
        l3 = 1.0 - l1 - l2
        hit = (l1 > 0) & (l2 > 0) & (l3 > 0)
        if not hit.any():
            continue
        zc = l1 * a[2] + l2 * b[2] + l3 * c[2]
        ii, jj = np.nonzero(hit)
        beyond = zs[None, :] < zc[ii, jj][:, None]  # (H, Z) crossings beyond each sample
        np.add.at(count, (ii + i0[t], jj + j0[t]), beyond.astype(np.int64))
    return (count % 2) == 1
