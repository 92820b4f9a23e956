r"""A CPU ray caster for known-answer scenes: an HDL-64E scan and a pinhole depth / instance render.

Scenes are triangle meshes in the rectified camera frame plus a horizontal ground plane
``y = ground_y`` (y down). Rays are cast on a regular 2-D ray grid (beam x azimuth for the
scanner, row x column for the camera); each triangle is binned to the ray-grid cells its
projection can touch, and the exact Moller-Trumbore test runs only on those (triangle, ray)
pairs — a software z-buffer, fast enough for a few cars of 20k faces without embree.

HDL-64E model (:class:`Hdl64e`): 64 beams evenly from +2 deg to -24.9 deg elevation, one
return every 0.18 deg of azimuth, Gaussian range noise of 2 cm, mounted 1.73 m above the
ground. Beam directions live in the velodyne frame (x forward, y left, z up) and are taken
to the camera frame by the calib's ``R0_rect @ Tr_velo_to_cam``; the sensor sits at the
velodyne origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from augkit.geometry.camera import split_P
from augkit.geometry.rays import keep_nearest


@dataclass(frozen=True)
class Hdl64e:
    """The simulated scanner."""

    elev_top_deg: float = 2.0
    elev_bottom_deg: float = -24.9
    n_beams: int = 64
    azimuth_step_deg: float = 0.18
    azimuth_range_deg: tuple[float, float] = (-50.0, 50.0)
    """Azimuths scanned (0 = velodyne forward; the camera sees about +-41 deg)."""
    range_noise_m: float = 0.02
    mount_height_m: float = 1.73
    max_range_m: float = 120.0

    def elevations(self) -> np.ndarray:
        return np.radians(np.linspace(self.elev_top_deg, self.elev_bottom_deg, self.n_beams))

    def azimuths(self) -> np.ndarray:
        a0, a1 = self.azimuth_range_deg
        n = int(np.floor((a1 - a0) / self.azimuth_step_deg)) + 1
        return np.radians(a0 + self.azimuth_step_deg * np.arange(n))


def _moller_trumbore(orig: np.ndarray, d: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Ray parameters t (M,) of rays ``orig + t d`` (orig (3,) or (M, 3)) with triangles; inf on a miss."""
    e1, e2 = b - a, c - a
    p = np.cross(d, e2)
    det = (e1 * p).sum(1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = orig - a
    u = (s * p).sum(1) * inv
    q = np.cross(s, e1)
    v = (d * q).sum(1) * inv
    t = (e2 * q).sum(1) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6)
    return np.where(hit, t, np.inf)


def _cast_binned(
    tris: np.ndarray,
    tri_ids: np.ndarray,
    coords: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    ray_dir,
    origin: np.ndarray,
    chunk: int = 2_000_000,
):
    """Nearest hit per ray of a ray grid.

    Parameters
    ----------
    tris : (F, 3, 3) triangles; tri_ids : (F,) int object id of each.
    coords : (F, 3, 2) each vertex's continuous ray-grid coordinate (row, col).
    rows, cols : ray-grid sizes; ray_dir(r, c) -> (M, 3) directions of rays (r, c).
    origin : (3,) ray origin.

    Returns
    -------
    t : (rows, cols) nearest ray parameter (inf: no hit); obj : (rows, cols) int id (-1: none).
    """
    t_best = np.full(rows * cols, np.inf)
    id_best = np.full(rows * cols, -1, np.int64)
    lo = np.ceil(coords.min(1)).astype(np.int64)
    hi = np.floor(coords.max(1)).astype(np.int64)
    lo[:, 0] = np.maximum(lo[:, 0], 0)
    lo[:, 1] = np.maximum(lo[:, 1], 0)
    hi[:, 0] = np.minimum(hi[:, 0], rows - 1)
    hi[:, 1] = np.minimum(hi[:, 1], cols - 1)
    nr, nc = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    keep = (nr > 0) & (nc > 0)
    f_idx = np.flatnonzero(keep)
    cnt = (nr * nc)[keep]
    start = 0
    while start < len(f_idx):
        # Chunks of triangles whose pairs fit the budget.
        cs = np.cumsum(cnt[start:])
        stop = start + max(1, int(np.searchsorted(cs, chunk)))
        fi = f_idx[start:stop]
        c = cnt[start:stop]
        pf = np.repeat(fi, c)
        off = np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c)
        ncf = nc[pf]
        r = lo[pf, 0] + off // ncf
        col = lo[pf, 1] + off % ncf
        d = ray_dir(r, col)
        t = _moller_trumbore(origin, d, tris[pf, 0], tris[pf, 1], tris[pf, 2])
        hit = np.isfinite(t)
        ray = (r * cols + col)[hit]
        # Nearest per ray (pf, so tri_ids[pf], is non-decreasing here: ties go to the lowest
        # triangle, as the stable (ray, t) sort this replaces did).
        keep_nearest(ray, t[hit], tri_ids[pf[hit]], t_best, id_best)
        start = stop
    return t_best.reshape(rows, cols), id_best.reshape(rows, cols)


def _scene_tris(meshes) -> tuple[np.ndarray, np.ndarray]:
    tris = [np.asarray(m.triangles, np.float64) for m in meshes]
    ids = [np.full(len(t), i, np.int64) for i, t in enumerate(tris)]
    return (np.concatenate(tris) if tris else np.zeros((0, 3, 3))), (
        np.concatenate(ids) if ids else np.zeros(0, np.int64)
    )


def scan(meshes_cam, calib, ground_y: float, rng: np.random.Generator, sensor: Hdl64e = Hdl64e()):
    """Simulated HDL-64E scan of meshes (camera frame) over the ground plane ``y = ground_y``.

    Returns
    -------
    points_velo : (P, 4) float32 ``x, y, z`` (velodyne frame, metres) and reflectance (0.5 on
        cars, 0.2 on the ground).
    hit_id : (P,) int — index of the mesh each point hit, -1 for the ground.
    """
    R = calib.R0_rect @ calib.Tr_velo_to_cam[:, :3]  # velo -> rect rotation
    origin = calib.velo_to_rect(np.zeros((1, 3)))[0]
    el, az = sensor.elevations(), sensor.azimuths()
    tris, ids = _scene_tris(meshes_cam)
    # Triangle vertices -> (beam, azimuth) grid coordinates (continuous).
    v_velo = (tris - origin) @ R  # rect -> velo (R orthonormal)
    x, y, z = v_velo[..., 0], v_velo[..., 1], v_velo[..., 2]
    a = np.arctan2(y, x)
    e = np.arctan2(z, np.hypot(x, y))
    step_e = (el[-1] - el[0]) / (len(el) - 1)  # negative: beam 0 is the top one
    coords = np.stack([(e - el[0]) / step_e, (a - az[0]) / np.radians(sensor.azimuth_step_deg)], -1)
    # A triangle wrapping round behind the sensor would span everything: drop it (none is there).
    span = a.max(1) - a.min(1)
    ok = span < np.pi / 2
    tris, ids, coords = tris[ok], ids[ok], coords[ok]

    def dirs_velo(r, c):
        ce = np.cos(el[r])
        return np.stack([ce * np.cos(az[c]), ce * np.sin(az[c]), np.sin(el[r])], -1)

    def dirs_rect(r, c):
        return dirs_velo(r, c) @ R.T

    t, hid = _cast_binned(tris, ids, coords, len(el), len(az), dirs_rect, origin)
    rr, cc = np.meshgrid(np.arange(len(el)), np.arange(len(az)), indexing="ij")
    d = dirs_rect(rr.ravel(), cc.ravel()).reshape(len(el), len(az), 3)
    # Ground: y = ground_y in the rect frame.
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = np.where(d[..., 1] > 1e-6, (ground_y - origin[1]) / d[..., 1], np.inf)
    ground = tg < t
    t = np.where(ground, tg, t)
    hid = np.where(ground, -1, hid)
    valid = np.isfinite(t) & (t < sensor.max_range_m)
    t = t + rng.normal(0.0, sensor.range_noise_m, t.shape)
    dv = dirs_velo(rr.ravel(), cc.ravel()).reshape(len(el), len(az), 3)
    p = dv[valid] * t[valid][:, None]
    refl = np.where(hid[valid] >= 0, 0.5, 0.2)
    return np.c_[p, refl].astype(np.float32), hid[valid]


def render(meshes_cam, P2: np.ndarray, image_size, ground_y: float | None = None):
    """Pinhole render of meshes (camera frame) with P2: depth and instance id per pixel.

    Pixel centres at integer coordinates (the convention of :mod:`augkit.geometry`).

    Returns
    -------
    depth : (H, W) float64 — third row of ``P2 [X, 1]`` (inf: nothing; the ground when given).
    obj : (H, W) int — mesh index per pixel, -1 for ground / nothing.
    shade : (H, W) float in [0, 1] — |cos| between the hit face's normal and the ray (0: no mesh).
    """
    W, H = image_size
    K, t2 = split_P(P2)
    cam = -t2  # camera-2 centre in the rect frame
    tris, ids = _scene_tris(meshes_cam)
    hv = tris @ K.T + P2[:, 3]
    front = (hv[..., 2] > 0.05).all(1)
    tris, ids, hv = tris[front], ids[front], hv[front]
    uv = hv[..., :2] / hv[..., 2:3]
    coords = np.stack([uv[..., 1], uv[..., 0]], -1)
    Kinv = np.linalg.inv(K)

    def dirs(r, c):
        return np.stack([c, r, np.ones_like(r)], -1).astype(np.float64) @ Kinv.T

    t, tri = _cast_binned(tris, np.arange(len(tris)), coords, H, W, dirs, cam)
    obj = np.where(tri >= 0, ids[np.maximum(tri, 0)], -1)
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    rr, cc = np.mgrid[0:H, 0:W]
    d = dirs(rr.ravel(), cc.ravel()).reshape(H, W, 3)
    dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
    shade = np.where(tri >= 0, np.abs((n[np.maximum(tri, 0)] * dn).sum(-1)), 0.0)
    # With dirs of unit z-component, t is the depth measured from camera 2 (= z + t2_z).
    if ground_y is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            tg = np.where(d[..., 1] > 1e-9, (ground_y - cam[1]) / d[..., 1], np.inf)
        g = tg < t
        t = np.where(g, tg, t)
        obj = np.where(g, -1, obj)
        shade = np.where(g, 0.0, shade)
    return t, obj, shade
