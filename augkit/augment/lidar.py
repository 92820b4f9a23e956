r"""The scan sees the inserted cars: resimulated velodyne returns for an augmented frame.

``augkit render --lidar resim`` (the default) rewrites a frame's ``velodyne`` scan so that it
agrees with the cars rendered into its image (``docs/lidar.md``). Everything happens in the
velodyne frame (x forward, y left, z up); a car's triangles are taken there by the exact
inverse of the calib's affine map ``X_rect = R0_rect (Tr_velo_to_cam [X, 1])``, so a point on a
triangle in one frame is on it in the other, and ray parameters are the same in both.

1. **Original rays.** Each recorded point ``p`` defines the ray from the velodyne origin
   through it. Where that ray meets an inserted car more than ``hide_tol_m`` before ``p``, the
   point moves along its ray onto the car's first surface (``moved``).
2. **New returns.** Rays of the scanner's beam pattern that had no return get one where they
   now meet a car (``added``). The pattern is estimated from the scan itself (a KITTI scan is
   stored laser by laser, each laser's points in increasing azimuth from the forward axis):
   a new laser starts where the azimuth drops; per laser a least-squares line
   ``z = h + rho (c1 + c2 cos a + c3 sin a)`` (``rho`` the horizontal range, ``a`` the
   azimuth: the laser's height offset, its elevation and a tilt term) fits every laser of
   the bundled scans to 0.008 deg (90th percentile); the azimuth step is the median spacing of successive returns
   of a laser (0.179 deg on the bundled scans). The fired rays with no return are the gaps
   between a laser's returns (spaced evenly, as the neighbouring returns were) and the wrap
   gap, kept only inside the azimuths the scan covers (a scan cropped to the camera's field
   of view gets no returns outside it). A scan whose order does not give such a pattern
   (fewer than 8 lasers, or lasers that do not fit the line to 0.05 deg) gets no new returns,
   and the manifest says why.
3. **Camera rays.** A point that projects into ``image_2`` and that an inserted car hides from
   camera 2 (the car meets the ray from the camera centre more than ``hide_tol_m`` before
   it) is removed (``removed``): a depth target from the projected scan must not lie behind a
   car the image shows. Points outside the image follow the scanner's rays only.
4. **Noise and reflectance.** Moved and new returns get range noise along their ray, Gaussian
   with the HDL-64E's published accuracy (``range_noise_m`` = 2 cm, 1 sigma; "< 2 cm" in
   Velodyne's HDL-64E S2 data sheet) truncated at ``noise_clip_sigma`` sigma, and a
   reflectance drawn from the source car's own returns: the MESHLIB record's
   ``reflectance_deciles`` (the 0, 10, ..., 100 % quantiles of the reflectance of the
   returns inside the source label box, recorded by extract-meshes beside their median
   ``reflectance_median``), by inverse-CDF sampling (KITTI car returns are bimodal: most are
   near 0, plates and lights near 0.8, so one constant would be unlike either). Records
   without them (libraries from before) use the same quantiles of the frame's own labelled
   cars' returns, else of the whole scan (:func:`frame_reflectance`).

The output keeps the input's point order with removed points left out and moved points in
place; new returns follow, car by car and, within a car, laser by laser. Ray-mesh
intersection is an exact numpy Moller-Trumbore test on (triangle, ray) pairs found by binning
rays and triangles in a gnomonic (central) projection around each car, where triangles stay
triangles: no embree, no approximation (cross-checked against trimesh's ray engine in
tests/render/test_lidar_aug.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from augkit.errors import MeshLibraryError
from augkit.geometry import split_P
from augkit.geometry.rays import keep_nearest
from augkit.kitti.reflectance import box_reflectance, deciles

MODES = ("resim", "copy")


@dataclass(frozen=True)
class LidarConfig:
    """How ``render`` writes ``velodyne/``."""

    mode: str = "resim"
    """``"resim"``: resimulated returns; ``"copy"``: the input's bytes (the cars are not in the scan)."""
    range_noise_m: float = 0.02
    """1-sigma range noise of moved and new returns, m (HDL-64E: < 2 cm)."""
    noise_clip_sigma: float = 3.0
    """The noise is truncated at this many sigma."""
    hide_tol_m: float = 0.01
    """A car surface counts as before a point along a ray when it is at least this much nearer, m."""
    new_returns: bool = True
    """Add returns for pattern rays that had none."""
    max_range_m: float = 120.0
    """New returns farther than this are not added, m (HDL-64E: 120 m)."""

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"lidar mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if not (self.range_noise_m >= 0 and self.noise_clip_sigma >= 0 and self.hide_tol_m >= 0):
            raise ValueError("range_noise_m, noise_clip_sigma and hide_tol_m must be >= 0")


# -- rays against triangles -----------------------------------------------------------------


def _cross(a, b):
    ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
    bx, by, bz = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], 1)


def _moller_trumbore(o, d, a, e1, e2) -> np.ndarray:
    """Ray parameters (M,) of rays ``o + t d`` (o (3,) or (M, 3)) with triangles ``a, a + e1,
    a + e2`` ((M, 3) each); inf on a miss (Moller & Trumbore 1997; edges count as hits)."""
    p = _cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-15
    inv = 1.0 / np.where(ok, det, 1.0)
    s = o - a
    u = np.einsum("ij,ij->i", s, p) * inv
    q = _cross(s, e1)
    v = np.einsum("ij,ij->i", d, q) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
    return np.where(hit, t, np.inf)


def _basis(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([0.0, 0.0, 1.0]) if abs(w[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(w, a)
    u /= np.linalg.norm(u)
    return u, np.cross(w, u)


class RayCaster:
    """First hits of rays from one origin with one triangle soup (the per-soup projections are
    computed once and reused by every :meth:`hits` call).

    Rays and triangles are binned in the gnomonic projection around the triangles' mean
    direction (a central projection maps triangles to triangles), so only (triangle, ray)
    pairs that share a cell and whose projected bounds overlap are tested, exactly
    (Moller-Trumbore). Triangles that do not lie wholly in front of the origin along that
    direction (a car around the sensor) make it test every pair.
    """

    def __init__(self, origin, mesh):
        self.o = np.asarray(origin, dtype=np.float64)
        self.verts, self.faces = as_mesh(mesh)
        self.binned = False
        self.nearest = np.inf
        if len(self.faces) == 0:
            return
        V = self.verts - self.o
        #: distance from the origin to the nearest vertex (no hit is nearer)
        self.nearest = float(np.sqrt((V * V).sum(1).min())) if len(V) else np.inf
        w = V.mean(0)
        w /= np.linalg.norm(w)
        vw = V @ w
        if vw.min() <= 1e-6:
            return
        self.binned = True
        self.w = w
        self.u, self.v = _basis(w)
        q0, q1 = (V @ self.u) / vw, (V @ self.v) / vw  # per vertex, projected
        f0, f1, f2 = self.faces[:, 0], self.faces[:, 1], self.faces[:, 2]
        # per triangle: projected bounds (x and y lows / highs), elementwise (fast on 3 columns)
        self.bx = (np.minimum(np.minimum(q0[f0], q0[f1]), q0[f2]), np.maximum(np.maximum(q0[f0], q0[f1]), q0[f2]))
        self.by = (np.minimum(np.minimum(q1[f0], q1[f1]), q1[f2]), np.maximum(np.maximum(q1[f0], q1[f1]), q1[f2]))
        self.lo = np.array([q0.min(), q1.min()])
        self.hi = np.array([q0.max(), q1.max()])
        self.cos_min = float((vw / np.sqrt((V * V).sum(1))).min())  # every vertex (a bound)
        self.tri_size = float(np.mean(np.maximum(self.bx[1] - self.bx[0], self.by[1] - self.by[0])))

    def hits(self, dirs, *, pairs_per_chunk: int = 1_000_000) -> tuple[np.ndarray, np.ndarray]:
        """``(t, tri)`` (M,) of rays ``origin + t dirs`` ((M, 3); t in units of their length):
        the first hit's parameter (inf: none) and triangle (-1: none)."""
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        M, T = len(d), self.faces
        t_best = np.full(M, np.inf)
        tri_best = np.full(M, -1, np.int64)
        if M == 0 or len(T) == 0:
            return t_best, tri_best
        if not self.binned:  # every pair (no car is ever this close; kept for correctness)
            step = max(1, pairs_per_chunk // M)
            for f0 in range(0, len(T), step):
                f = np.arange(f0, min(len(T), f0 + step))
                self._keep_nearest(d, np.repeat(f, M), np.tile(np.arange(M), len(f)), t_best, tri_best)
            return t_best, tri_best
        lo, hi = self.lo, self.hi
        # rays inside the cone around w that holds every vertex, then inside the projected bounds
        dw = d @ self.w
        cand = np.flatnonzero((dw > 1e-9) & (dw >= (self.cos_min - 1e-9) * np.linalg.norm(d, axis=1)))
        dc = d[cand]
        r2 = np.stack([(dc @ self.u) / dw[cand], (dc @ self.v) / dw[cand]], -1)
        ok = (r2[:, 0] >= lo[0]) & (r2[:, 0] <= hi[0]) & (r2[:, 1] >= lo[1]) & (r2[:, 1] <= hi[1])
        rays, r2 = cand[ok], r2[ok]
        if len(rays) == 0:
            return t_best, tri_best
        # the grid spans the rays' projections; only triangles overlapping it take part
        lo, hi = r2.min(0), r2.max(0)
        (lx, hx), (ly, hy) = self.bx, self.by
        tris = np.flatnonzero((hx >= lo[0]) & (lx <= hi[0]) & (hy >= lo[1]) & (ly <= hi[1]))
        lo_t = np.stack([np.maximum(lx[tris], lo[0]), np.maximum(ly[tris], lo[1])], 1)
        hi_t = np.stack([np.minimum(hx[tris], hi[0]), np.minimum(hy[tris], hi[1])], 1)
        ext = np.maximum(hi - lo, 1e-12)
        # cells of about two rays each, not much smaller than a median triangle
        cell = max(float(np.sqrt(ext[0] * ext[1] / len(rays) * 2.0)), self.tri_size * 0.5, float(max(ext) / 2048))
        nx, ny = int(ext[0] // cell) + 1, int(ext[1] // cell) + 1
        rc = np.minimum(((r2 - lo) / cell).astype(np.int64), [nx - 1, ny - 1])
        cid = rc[:, 1] * nx + rc[:, 0]
        order = np.argsort(cid, kind="stable")
        rays_sorted, r2_sorted = rays[order], r2[order]
        counts = np.bincount(cid, minlength=nx * ny)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        c0 = np.minimum(((lo_t - lo) / cell).astype(np.int64), [nx - 1, ny - 1])
        c1 = np.minimum(((hi_t - lo) / cell).astype(np.int64), [nx - 1, ny - 1])
        ncx = c1[:, 0] - c0[:, 0] + 1
        ncell = ncx * (c1[:, 1] - c0[:, 1] + 1)
        # (triangle, cell) pairs, then (triangle, ray) pairs (ft: index into tris)
        ft = np.repeat(np.arange(len(tris)), ncell)
        off = np.arange(ncell.sum()) - np.repeat(np.cumsum(ncell) - ncell, ncell)
        cells = (c0[ft, 1] + off // ncx[ft]) * nx + c0[ft, 0] + off % ncx[ft]
        n_in = counts[cells]
        keep = n_in > 0
        ft, cells, n_in = ft[keep], cells[keep], n_in[keep]
        cum = np.cumsum(n_in)
        start = 0
        while start < len(ft):
            stop = int(np.searchsorted(cum, (cum[start - 1] if start else 0) + pairs_per_chunk, side="right"))
            stop = max(stop, start + 1)
            f, cc, nn = ft[start:stop], cells[start:stop], n_in[start:stop]
            pf = np.repeat(f, nn)
            j = np.repeat(starts[cc], nn) + np.arange(nn.sum()) - np.repeat(np.cumsum(nn) - nn, nn)
            rx, ry = r2_sorted[j, 0], r2_sorted[j, 1]
            inb = (rx >= lo_t[pf, 0]) & (rx <= hi_t[pf, 0]) & (ry >= lo_t[pf, 1]) & (ry <= hi_t[pf, 1])
            self._keep_nearest(d, tris[pf[inb]], rays_sorted[j[inb]], t_best, tri_best)
            start = stop
        return t_best, tri_best

    def _keep_nearest(self, d, pf, pr, t_best, tri_best) -> None:
        f = self.faces[pf]
        a = self.verts[f[:, 0]]
        t = _moller_trumbore(self.o, d[pr], a, self.verts[f[:, 1]] - a, self.verts[f[:, 2]] - a)
        hit = np.isfinite(t)
        pf, pr, t = pf[hit], pr[hit], t[hit]
        if len(t) == 0:
            return
        keep_nearest(pr, t, pf, t_best, tri_best)  # per ray: nearest (ties: lowest triangle)


def as_mesh(mesh) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (V, 3) float64, faces (F, 3) int)`` of a ``(vertices, faces)`` pair or of a
    triangle soup (F, 3, 3)."""
    if isinstance(mesh, tuple):
        return np.asarray(mesh[0], dtype=np.float64).reshape(-1, 3), np.asarray(mesh[1], dtype=np.int64).reshape(-1, 3)
    t = np.asarray(mesh, dtype=np.float64).reshape(-1, 3, 3)
    return t.reshape(-1, 3), np.arange(3 * len(t)).reshape(-1, 3)


def first_hits(origin, dirs, mesh) -> tuple[np.ndarray, np.ndarray]:
    """Nearest intersection of rays ``origin + t dirs`` ((M, 3)) with a mesh (``(vertices,
    faces)`` or triangles (F, 3, 3)): ``(t, face)`` (M,), inf / -1 where none (:class:`RayCaster`)."""
    return RayCaster(origin, mesh).hits(dirs)


def first_hits_cars(casters: list, dirs, reach=None) -> tuple[np.ndarray, np.ndarray]:
    """The first hit over several cars' :class:`RayCaster` (one origin): (t (M,), car index (M,),
    -1 for none). ``reach`` (M,): only hits nearer than this matter (unit ``dirs``): a ray is not
    cast at a car whose nearest vertex is beyond it."""
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    M = len(d)
    t = np.full(M, np.inf)
    car = np.full(M, -1, np.int64)
    for k, c in enumerate(casters):
        idx = np.arange(M) if reach is None else np.flatnonzero(reach > c.nearest)
        tk, _ = c.hits(d[idx])
        better = tk < t[idx]
        t[idx[better]] = tk[better]
        car[idx[better]] = k
    return t, car


# -- frames ---------------------------------------------------------------------------------


def velo_affine(calib) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` with ``X_rect = A X_velo + b`` (``R0_rect Tr_velo_to_cam``)."""
    Tr = np.asarray(calib.Tr_velo_to_cam, dtype=np.float64).reshape(3, 4)
    R0 = np.asarray(calib.R0_rect, dtype=np.float64).reshape(3, 3)
    return R0 @ Tr[:, :3], R0 @ Tr[:, 3]


def rect_to_velo_exact(points_rect, calib) -> np.ndarray:
    """Inverse of ``velo_to_rect`` (the affine map's exact inverse, not its transpose)."""
    A, b = velo_affine(calib)
    p = np.asarray(points_rect, dtype=np.float64)
    return np.linalg.solve(A, (p.reshape(-1, 3) - b).T).T.reshape(p.shape)


def car_mesh_rect(mesh, T_cam_from_obj) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices, faces)`` of a library mesh placed with ``T_cam_from_obj`` (rectified frame)."""
    Tm = np.asarray(T_cam_from_obj, dtype=np.float64)
    v = np.asarray(mesh.vertices, dtype=np.float64) @ Tm[:3, :3].T + Tm[:3, 3]
    return v, np.asarray(mesh.faces, dtype=np.int64)


# -- the scanner's beam pattern --------------------------------------------------------------


@dataclass(frozen=True)
class BeamPattern:
    """The lasers of a scan (velodyne frame): laser ``b`` fires from ``(0, 0, h[b])`` with slope
    ``tan(elevation) = c[b, 0] + c[b, 1] cos a + c[b, 2] sin a`` at azimuth ``a``."""

    h: np.ndarray  # (B,)
    c: np.ndarray  # (B, 3)
    empty_azimuth: np.ndarray
    """(E,) azimuths (rad, [0, 2 pi)) of the fired rays with no return, and (E,) their lasers."""
    empty_laser: np.ndarray
    azimuth_step: float
    fit_deg: float  # worst laser's 90th-percentile fit residual (nearest rank)

    def to_json(self) -> dict:
        return {
            "source": "scan",
            "lasers": len(self.h),
            "azimuth_step_deg": round(float(np.degrees(self.azimuth_step)), 5),
            "fit_p90_deg": round(self.fit_deg, 5),
            "empty_rays": int(len(self.empty_azimuth)),
        }


def estimate_pattern(points_velo) -> tuple[BeamPattern | None, str]:
    """The beam pattern of a scan in recorded order (module docstring, step 2): ``(pattern, "")``
    or ``(None, why not)``."""
    p = np.asarray(points_velo, dtype=np.float64)[:, :3]
    N = len(p)
    if N < 1000:
        return None, f"{N} points: too few to estimate the beam pattern"
    az = np.mod(np.arctan2(p[:, 1], p[:, 0]), 2 * np.pi)
    rho = np.hypot(p[:, 0], p[:, 1])
    # lasers: a new one where the azimuth drops by more than 1 deg; runs of < 20 points are dropped
    run = np.cumsum(np.r_[0, np.diff(az) < -np.radians(1.0)])
    size = np.bincount(run)
    keep = size[run] >= 20
    az, rho, z, run = az[keep], rho[keep], p[keep, 2], run[keep]
    laser = np.cumsum(np.r_[0, run[1:] != run[:-1]]) if len(run) else run
    B = int(laser.max()) + 1 if len(laser) else 0
    if B < 8:
        return None, f"the scan's order gives {B} lasers (< 8): not a scan in recorded order"
    # per laser least squares z = h + rho (c1 + c2 cos a + c3 sin a), by its normal equations
    A = np.stack([np.ones_like(rho), rho, rho * np.cos(az), rho * np.sin(az)], 1)
    AtA = np.zeros((B, 4, 4))
    Atz = np.zeros((B, 4))
    for i in range(4):
        Atz[:, i] = np.bincount(laser, A[:, i] * z, B)
        for j in range(i, 4):
            AtA[:, i, j] = AtA[:, j, i] = np.bincount(laser, A[:, i] * A[:, j], B)
    try:
        coef = np.linalg.solve(AtA, Atz[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return None, "a laser's line is degenerate: not a scan in recorded order"
    res = np.degrees(np.abs(z - (A * coef[laser]).sum(1)) / np.maximum(rho, 0.1))
    srt = np.sort(res + 1000.0 * laser)  # residuals < 1000 deg: sorted within each laser
    start = np.concatenate([[0], np.cumsum(np.bincount(laser, minlength=B))[:-1]])
    n_l = np.bincount(laser, minlength=B)
    worst = float((srt[start + (0.9 * (n_l - 1)).astype(np.int64)] - 1000.0 * np.arange(B)).max())
    if worst > 0.05:
        return None, f"a laser fits its line only to {worst:.3f} deg (> 0.05): not a scan in recorded order"
    same = laser[1:] == laser[:-1]
    da = np.diff(az)[same]
    st = da[(da > 0) & (da < np.radians(0.5))]
    if len(st) < 100:
        return None, "too few successive returns to estimate the azimuth step"
    step = float(np.median(st))
    # azimuths the scan covers (0.5 deg bins holding any return)
    nb = 720
    covered = np.zeros(nb, bool)
    covered[np.minimum((az / (2 * np.pi) * nb).astype(np.int64), nb - 1)] = True
    # each laser's gaps, and its wrap gap (last return -> first return + 2 pi)
    first = start
    nxt = np.empty_like(az)
    nxt[:-1] = az[1:]
    last = np.r_[~same, True]
    nxt[last] = az[first] + 2 * np.pi
    gap = nxt - az
    n = np.rint(gap / step).astype(np.int64) - 1
    n[gap < 1.5 * step] = 0
    n = np.maximum(n, 0)
    k_rep = np.repeat(np.arange(len(az)), n)
    j = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n) + 1
    ea = np.mod(az[k_rep] + j * (gap[k_rep] / (n[k_rep] + 1)), 2 * np.pi)
    ok = covered[np.minimum((ea / (2 * np.pi) * nb).astype(np.int64), nb - 1)]
    return BeamPattern(coef[:, 0], coef[:, 1:], ea[ok], laser[k_rep][ok], step, worst), ""


# -- reflectance ----------------------------------------------------------------------------


def source_reflectance(record_raw: dict) -> list | None:
    """The MESHLIB record's ``reflectance_deciles`` (None when the record has none)."""
    v = record_raw.get("reflectance_deciles")
    return None if v is None else [float(x) for x in v]


def check_record_reflectance(record_raw: dict, where: str) -> None:
    """Raise MeshLibraryError naming ``where`` when a present ``reflectance_median`` is not a
    number in [0, 1], or ``reflectance_deciles`` not 11 non-decreasing numbers in [0, 1]."""
    import math

    def num(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0.0 <= v <= 1.0

    v = record_raw.get("reflectance_median")
    if v is not None and not num(v):
        raise MeshLibraryError(f"{where}: 'reflectance_median' must be a number in [0, 1] or null, got {v!r}")
    q = record_raw.get("reflectance_deciles")
    if q is not None and not (
        isinstance(q, list) and len(q) == 11 and all(num(x) for x in q) and all(a <= b for a, b in zip(q, q[1:]))
    ):
        raise MeshLibraryError(
            f"{where}: 'reflectance_deciles' must be 11 non-decreasing numbers in [0, 1] or null, got {json_short(q)}"
        )


def json_short(v) -> str:
    import json

    t = json.dumps(v)
    return t if len(t) < 80 else t[:77] + "..."


def frame_reflectance(frame) -> tuple[list, str]:
    """Fallback reflectance quantiles of a frame's new cars: its labelled cars' returns, else the scan's."""
    pts = frame.points_velo
    lab = frame.labels
    cars = lab.boxes[lab.type == "Car"] if len(lab) else np.zeros((0, 7))
    r, _ = box_reflectance(pts, frame.calib, cars) if len(cars) else (None, 0)
    if r is not None:
        return r, "frame_cars"
    return deciles(pts[:, 3]) if len(pts) else [0.0] * 11, "scan"


# -- the resimulation -----------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ScanResult:
    """The new scan (N', 4) float32 and its manifest record."""

    points: np.ndarray
    record: dict
    car: np.ndarray
    """Per output point: the car it lies on (-1: an original point left as it was)."""


def resimulate(
    points_velo,
    calib,
    cars_rect: list,
    reflectance: list,
    *,
    P2=None,
    image_size=None,
    rng: np.random.Generator,
    cfg: LidarConfig = LidarConfig(),
    pattern=None,
) -> ScanResult:
    """The scan of a frame with the cars ``cars_rect`` (``(vertices, faces)`` or triangles (F, 3, 3)
    each, rectified frame) in it.

    ``reflectance``: per car, 11 quantiles (0, 10, ..., 100 %) its returns' reflectance is drawn from. ``P2`` and
    ``image_size``: camera 2, for the camera-ray
    test (step 3; skipped when None). ``pattern``: :func:`estimate_pattern`'s result when the
    caller has it. ``rng`` draws the range noise, then the reflectance (moved points in scan
    order, then new returns).
    """
    pts = np.asarray(points_velo, dtype=np.float32)
    p = pts[:, :3].astype(np.float64)
    N, K = len(p), len(cars_rect)
    A, b = velo_affine(calib)
    cars = []
    for m in cars_rect:
        v, f = as_mesh(m)
        cars.append((rect_to_velo_exact(v, calib), f))
    tol = cfg.hide_tol_m
    # 1. original rays from the velodyne origin
    r = np.linalg.norm(p, axis=1)
    d = p / np.maximum(r, 1e-9)[:, None]
    at0 = [RayCaster(np.zeros(3), c) for c in cars]
    t, car = first_hits_cars(at0, d, reach=r)
    moved = (car >= 0) & (t < r - tol)
    rng_out = np.where(moved, t, r)
    car_of = np.where(moved, car, -1)
    # 2. new returns on pattern rays that had none
    rec_pattern = {"source": "none", "reason": "new returns off"}
    new_dir = np.zeros((0, 3))
    new_t, new_car = np.zeros(0), np.zeros(0, np.int64)
    if cfg.new_returns and K:
        if pattern is None:
            pattern, why = estimate_pattern(pts)
        else:
            why = ""
        if pattern is None:
            rec_pattern = {"source": "none", "reason": why}
        else:
            rec_pattern = pattern.to_json()
            new_dir, new_t, new_car = _new_returns(pattern, cars, at0, cfg)
    # 3. camera rays
    n_new = len(new_t)
    all_dir = np.concatenate([d, new_dir]) if n_new else d
    all_t = np.concatenate([rng_out, new_t]) if n_new else rng_out
    all_car = np.concatenate([car_of, new_car]) if n_new else car_of
    gone = np.zeros(N + n_new, bool)
    gone_by = np.full(N + n_new, -1, np.int64)
    if P2 is not None and K:
        P2 = np.asarray(P2, dtype=np.float64)
        cam = np.linalg.solve(A, -split_P(P2)[1] - b)  # camera 2's centre
        cam_casters = [RayCaster(cam, c) for c in cars]
        # a point can be hidden only if it is farther from the camera than the nearest car
        # vertex, so farther from the origin than that minus the camera's distance to the origin
        near = min(c.nearest for c in cam_casters) - float(np.linalg.norm(cam)) - tol
        cand = np.flatnonzero(all_t > near)
        X = all_dir[cand] * all_t[cand, None]
        hv = (X @ A.T + b) @ P2[:, :3].T + P2[:, 3]
        W, H = image_size
        with np.errstate(divide="ignore", invalid="ignore"):
            uu, vv = hv[:, 0] / hv[:, 2], hv[:, 1] / hv[:, 2]
        inimg = (hv[:, 2] > 0) & (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
        cand, X = cand[inimg], X[inimg]
        v = X - cam
        dist = np.linalg.norm(v, axis=1)
        tc, cc = first_hits_cars(cam_casters, v / dist[:, None], reach=dist)
        hid = (cc >= 0) & (tc < dist - tol)
        gone[cand[hid]] = True
        gone_by[cand[hid]] = cc[hid]
    # 4. noise, reflectance
    on_car = (all_car >= 0) & ~gone
    sigma = cfg.range_noise_m
    noise = np.zeros(N + n_new)
    idx = np.flatnonzero(on_car)
    if sigma > 0 and len(idx):
        e = rng.standard_normal(len(idx))
        noise[idx] = sigma * np.clip(e, -cfg.noise_clip_sigma, cfg.noise_clip_sigma)
    out_xyz = all_dir * (all_t + noise)[:, None]
    refl = np.concatenate([pts[:, 3].astype(np.float64), np.zeros(n_new)])
    rq = np.asarray(reflectance, dtype=np.float64).reshape(K, 11)
    if len(idx):
        u = rng.random(len(idx)) * 10.0  # position on the 0..100 % quantile grid, in deciles
        lo = np.minimum(u.astype(np.int64), 9)
        q = rq[all_car[idx]]
        ar = np.arange(len(idx))
        refl[idx] = q[ar, lo] + (u - lo) * (q[ar, lo + 1] - q[ar, lo])
    keep = ~gone
    out = np.concatenate([out_xyz, refl[:, None]], 1)[keep].astype(np.float32)
    # the record
    orig = np.arange(N + n_new) < N
    per_car = []
    for k in range(K):
        per_car.append(
            {
                "moved": int((orig & on_car & (all_car == k)).sum()),
                "removed": int((orig & gone & (gone_by == k)).sum()),
                "added": int((~orig & on_car & (all_car == k)).sum()),
                "reflectance_median": round(float(rq[k, 5]), 4),
            }
        )
    rec = {
        "mode": "resim",
        "points_in": int(N),
        "points_out": int(len(out)),
        "moved": sum(c["moved"] for c in per_car),
        "removed": sum(c["removed"] for c in per_car),
        "added": sum(c["added"] for c in per_car),
        "pattern": rec_pattern,
        "range_noise_m": sigma,
        "cars": per_car,
    }
    return ScanResult(out, rec, np.where(on_car, all_car, -1)[keep])


def scan_rng(seed: int, frame_id: str) -> np.random.Generator:
    """The noise generator of a frame's scan: its own stream (``[seed, frame, 0x11DA]``), so
    the other outputs do not depend on the lidar settings."""
    return np.random.default_rng([int(seed), int(frame_id), 0x11DA])


def augment_scan(
    frame, placements, library, *, rng: np.random.Generator, cfg: LidarConfig = LidarConfig()
) -> ScanResult:
    """The resimulated scan of ``frame`` (with ``points_velo``) with the accepted ``placements``
    (:class:`augkit.placement.Placement`, meshes from ``library``) in it; the record's cars
    also say where each car's reflectance came from."""
    tris, refl, src = [], [], []
    fallback = None
    for p in placements:
        tris.append(car_mesh_rect(library.mesh(p.mesh.index), p.T_cam_from_obj))
        v = source_reflectance(library.records[p.mesh.index].raw)
        if v is None:
            if fallback is None:
                fallback = frame_reflectance(frame)
            v, s = fallback
        else:
            s = "mesh"
        refl.append(v)
        src.append(s)
    res = resimulate(
        frame.points_velo, frame.calib, tris, refl, P2=frame.calib.P2, image_size=frame.image_size, rng=rng, cfg=cfg
    )
    for c, s in zip(res.record["cars"], src):
        c["reflectance_source"] = s
    return res


def _new_returns(pattern: BeamPattern, cars: list, casters: list, cfg: LidarConfig):
    """Directions (from the velodyne origin), ranges and cars of the new returns (step 2)."""
    dirs, ts, cs = [], [], []
    for k, (V, faces) in enumerate(cars):
        ctr = V.mean(0)
        rho_c = float(np.hypot(ctr[0], ctr[1]))
        a_all = np.mod(np.arctan2(V[:, 1], V[:, 0]), 2 * np.pi)
        # azimuth interval of the car (it never surrounds the sensor), as an offset from its centre
        a_c = float(np.mod(np.arctan2(ctr[1], ctr[0]), 2 * np.pi))
        off = np.mod(a_all - a_c + np.pi, 2 * np.pi) - np.pi
        lo, hi = off.min() - pattern.azimuth_step, off.max() + pattern.azimuth_step
        o = np.mod(pattern.empty_azimuth - a_c + np.pi, 2 * np.pi) - np.pi
        sel = (o >= lo) & (o <= hi)
        lj, a = pattern.empty_laser[sel], pattern.empty_azimuth[sel]
        if len(a) == 0:
            continue

        def direction(rho):
            s = pattern.c[lj, 0] + pattern.c[lj, 1] * np.cos(a) + pattern.c[lj, 2] * np.sin(a)
            dd = np.stack([rho * np.cos(a), rho * np.sin(a), pattern.h[lj] + rho * s], 1)
            return dd / np.linalg.norm(dd, axis=1, keepdims=True)

        # The laser's line seen from the origin: the ray through its point at the car centre's
        # range, then once more through its point at the range where that ray met the car.
        dd = direction(np.full(len(a), rho_c))
        t, _ = casters[k].hits(dd)
        hit = np.isfinite(t)
        lj, a, dd, t = lj[hit], a[hit], dd[hit], t[hit]
        if len(a):
            dd = direction(np.hypot(dd[:, 0], dd[:, 1]) * t)
            t, _ = casters[k].hits(dd)
        hit = np.isfinite(t) & (t <= cfg.max_range_m)
        dirs.append(dd[hit])
        ts.append(t[hit])
        cs.append(np.full(int(hit.sum()), k, np.int64))
    if not dirs:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64)
    dirs, ts, cs = np.concatenate(dirs), np.concatenate(ts), np.concatenate(cs)
    # Another (nearer) car may meet the ray first.
    t_all, c_all = first_hits_cars(casters, dirs)
    return dirs, t_all, c_all


# -- road planes ----------------------------------------------------------------------------


def plane_text(ground) -> str:
    """``planes/NNNNNN.txt`` of a road plane: the header of KITTI's planes files, then
    ``a b c d`` with ``a x + b y + c z + d = 0`` in the rectified camera frame, the normal
    pointing up (``b < 0``) and unit, so ``d`` is the camera's height (OpenPCDet's
    ``get_road_plane`` reads line 4 and flips the sign when ``b > 0``)."""
    n = np.asarray(ground.normal, dtype=np.float64)
    dd = float(ground.offset)
    s = 1.0 / np.linalg.norm(n)
    if n[1] > 0:
        s = -s
    a, b_, c = n * s
    return f"# Matrix\nWIDTH 4\nHEIGHT 1\n{a:.6e} {b_:.6e} {c:.6e} {dd * s:.6e}\n"


def read_plane(path) -> np.ndarray:
    """(4,) ``a b c d`` of a planes file (line 4), as OpenPCDet reads it (normal up, unit)."""
    lines = open(path, encoding="ascii").read().splitlines()
    plane = np.array([float(v) for v in lines[3].split()])
    if plane[1] > 0:
        plane = -plane
    return plane / np.linalg.norm(plane[:3])


# -- the render stage's hook ----------------------------------------------------------------


def check_library(library) -> None:
    """Every record's ``reflectance_median`` is a number in [0, 1] or absent (MeshLibraryError
    naming ``index.jsonl:LINE`` otherwise), before anything is written."""
    for rec in library.records:
        check_record_reflectance(rec.raw, f"{library.index_path}:{rec.line}")


def frame_outputs(
    frame, res, ground, library, cfg: LidarConfig, planes: bool, seed: int, record: dict, timings: dict | None = None
) -> tuple[bytes | None, str | None]:
    """What ``render`` writes for a frame's ``velodyne`` and ``planes`` files: ``(scan bytes, or
    None to copy the input's bytes; planes text, or None)``. Adds ``record["lidar"]`` (and per
    new car ``record["cars"][k]["lidar"]``) and, with ``planes``, ``record["plane_written"]``."""
    import time

    t0, c0 = time.perf_counter(), time.thread_time()
    data = None
    pts = frame.points_velo
    if pts is None:
        record["lidar"] = {"mode": cfg.mode, "points_in": 0, "points_out": 0, "reason": "no velodyne scan"}
    elif cfg.mode == "copy":
        record["lidar"] = {"mode": "copy", "points_in": int(len(pts)), "points_out": int(len(pts))}
    elif not res.changed or not res.placements:
        record["lidar"] = {
            "mode": "resim",
            "points_in": int(len(pts)),
            "points_out": int(len(pts)),
            "moved": 0,
            "removed": 0,
            "added": 0,
            "cars": [],
        }
    else:
        scan = augment_scan(frame, res.placements, library, rng=scan_rng(seed, frame.frame_id), cfg=cfg)
        record["lidar"] = {k: v for k, v in scan.record.items() if k != "cars"}
        for car, c in zip(record["cars"], scan.record["cars"]):
            car["lidar"] = c
        data = np.ascontiguousarray(scan.points, dtype="<f4").tobytes()
    text = None
    if planes:
        text = None if ground is None else plane_text(ground)
        record["plane_written"] = text is not None
    if timings is not None:
        timings["lidar"] = timings.get("lidar", 0.0) + time.perf_counter() - t0
        timings["lidar_cpu"] = timings.get("lidar_cpu", 0.0) + time.thread_time() - c0
    return data, text
