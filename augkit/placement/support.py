"""Does the scan support a car standing here? Free, observed road under its footprint.

A placement passes :func:`check_placement`'s geometric tests when its box meets no labelled
object and holds no LIDAR point; that alone put cars in roadside bushes, behind guard rails
and walls, wherever a ray met the fitted plane in a region the scanner never saw (nothing seen
there means nothing inside the box). :class:`SupportMap` (built once per frame from the scan
and its road plane) adds what the scan can say positively:

* **observed**: the footprint lies in the region the LIDAR saw. From the scanner's origin
  (the velodyne origin in the rectified frame) every azimuth bin of ``az_bin_deg`` has a
  *first obstacle*: the range of its second-nearest return standing ``obstacle_band_m``
  above the road (the second, so one stray return does not cast a shadow). The ground behind
  it is unseen. A footprint is sampled on a grid of ``sample_grid`` points; a point is
  *shadowed* when it lies more than ``shadow_margin_m`` beyond the first obstacle of its bin.
  Fewer than ``min_observed`` of the points unshadowed: rejected (``behind an obstacle``:
  walls, vegetation, guard rails, parked cars).
* **ground support**: road returns (``|height| < ground_tol_m`` above the plane) under and
  around the footprint (its rectangle grown by ``grow_m``), against the number a free road
  would return there. The expected density is measured **on the scan itself**, not taken from
  a sensor model: returns per m^2 fall with range (for an HDL-64E roughly as 1 / r^3: ring
  spacing grows as r^2 / h, the spacing of returns along a ring as r), so the camera's field of
  view is cut into range rings (``ring_edges_m``) and azimuth sectors (``sector_deg``); the
  density of a ring is the ``density_quantile`` of its sectors' road-return densities, over
  the sectors whose first obstacle lies beyond the ring (observed free space: a sector
  shadowed by a wall does not lower the road's density). Between ring centres the density is
  interpolated in log-log (a power law), beyond the last ring with data extrapolated as
  r^-3. ``support = returns / expected``; below ``min_support``, and that few returns unlikely
  for a free road (Poisson: ``P(N <= returns) < min_p_value``), rejected (``ground support``;
  a region the scan never saw -- beyond the last returns, off the plane, under foliage --
  has few or no road returns).

Frames without a scan (``--ground-height``) have no support map: the test cannot run; the
manifest records ``"support": null`` and the frame's ``placement.support`` says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from augkit.geometry import points_in_boxes
from augkit.placement.ground import GroundPlane


@dataclass(frozen=True)
class SupportConfig:
    """Thresholds of the support test (see the module docstring)."""

    mode: str = "scan"
    """``scan``: the test runs where a scan exists; ``none``: off (the paper's placement)."""
    ground_tol_m: float = 0.15
    """A return this close to the road plane (m, either side) is road."""
    obstacle_band_m: tuple[float, float] = (0.3, 2.5)
    """Returns at these heights above the road (m) block the view and the way."""
    az_bin_deg: float = 0.5
    """Azimuth bins of the first-obstacle profile, degrees."""
    shadow_margin_m: float = 0.5
    """A footprint point this far (m) beyond its bin's first obstacle is behind it."""
    min_observed: float = 0.8
    """Smallest share of the footprint's sample points that must be observed (not shadowed)."""
    sample_grid: tuple[int, int] = (5, 3)
    """Footprint samples along the length and the width."""
    ring_edges_m: tuple[float, ...] = (
        3.0,
        5.0,
        7.0,
        9.0,
        11.0,
        13.0,
        16.0,
        19.0,
        23.0,
        27.0,
        32.0,
        38.0,
        45.0,
        55.0,
        70.0,
    )
    """Range rings (m from the scanner) for the expected road-return density."""
    sector_deg: float = 2.0
    """Azimuth sectors of the density estimate, degrees; only those inside the image's field of view."""
    density_quantile: float = 0.5
    """The ring's density: this quantile of its observed sectors' densities."""
    grow_m: float = 0.5
    """Footprint grown by this on every side for the count ("under and around"), m."""
    min_support: float = 0.35
    """Smallest ``returns / expected`` under and around the footprint ..."""
    min_p_value: float = 0.05
    """... unless that few returns are not unlikely for a free road: a Poisson count with the
    expected mean gives at most that many with at least this probability (far footprints
    expect a handful of returns: 1 where 4 are expected is chance, 2 where 16 are is not)."""

    def __post_init__(self):
        if self.mode not in ("scan", "none"):
            raise ValueError(f"support must be 'scan' or 'none', got {self.mode!r}")
        if not 0 <= self.min_observed <= 1:
            raise ValueError(f"min_observed must lie in [0, 1], got {self.min_observed}")
        if self.min_support < 0:
            raise ValueError(f"min_support must be >= 0, got {self.min_support}")


def _in_boxes(pts, boxes, margin) -> np.ndarray:
    """(N,) bool: points inside any of ``boxes`` (B, 7) grown by ``margin`` (bird's-eye
    circumcircle prefilter, then :func:`augkit.geometry.points_in_boxes`)."""
    out = np.zeros(len(pts), bool)
    rad = 0.5 * np.hypot(boxes[:, 4] + 2 * margin, boxes[:, 5] + 2 * margin) + 1e-6
    for j in range(len(boxes)):
        near = np.flatnonzero((np.abs(pts[:, 0] - boxes[j, 0]) <= rad[j]) & (np.abs(pts[:, 2] - boxes[j, 2]) <= rad[j]))
        if len(near):
            out[near[np.atleast_2d(points_in_boxes(pts[near], boxes[j], margin=margin)).any(0)]] = True
    return out


def footprint_points(box, grid: tuple[int, int], grow_m: float = 0.0) -> np.ndarray:
    """(n_l * n_w, 2) ``(x, z)`` sample points of box ``(x, y, z, h, w, l, ry)``'s bird's-eye
    rectangle (grown by ``grow_m``), cell centres of an ``n_l x n_w`` grid."""
    nl, nw = grid
    b = np.asarray(box, dtype=np.float64)
    l, w = b[5] + 2 * grow_m, b[4] + 2 * grow_m
    sl = (np.arange(nl) + 0.5) / nl - 0.5
    sw = (np.arange(nw) + 0.5) / nw - 0.5
    u, v = np.meshgrid(sl * l, sw * w, indexing="ij")
    c, s = math.cos(b[6]), math.sin(b[6])
    # object x (length) -> (cos ry, -sin ry) in (x, z); object z (width) -> (sin ry, cos ry)
    x = b[0] + u * c + v * s
    z = b[2] - u * s + v * c
    return np.stack([x.ravel(), z.ravel()], 1)


class SupportMap:
    """The scan's view of the road, for :meth:`evaluate` (built once per frame).

    Parameters
    ----------
    points_rect : (N, 3) the scan in the rectified camera frame.
    ground : the frame's fitted road plane.
    origin_rect : (3,) the scanner's origin in the rectified frame.
    fov_deg : (lo, hi) azimuth ``atan2(x, z)`` range of the image's field of view, degrees.
    cfg : thresholds.
    """

    def __init__(
        self,
        points_rect,
        ground: GroundPlane,
        origin_rect,
        fov_deg: tuple[float, float],
        cfg: SupportConfig = SupportConfig(),
        labelled_boxes=None,
    ):
        self.cfg = cfg
        o = np.asarray(origin_rect, dtype=np.float64)
        self.origin = (float(o[0]), float(o[2]))
        edges = np.asarray(cfg.ring_edges_m, dtype=np.float64)
        p = np.asarray(points_rect, dtype=np.float64)
        # Only what a footprint in the image can be tested against: in front of the scanner,
        # within 25 deg of the image's side edges and the last ring (cheap tests first).
        dx, dz = p[:, 0] - o[0], p[:, 2] - o[2]
        half = math.radians(max(abs(fov_deg[0]), abs(fov_deg[1])) + 25.0)
        keep = (dz > 0.5) & (np.abs(dx) < math.tan(half) * dz) & (dz < edges[-1])
        p, dx, dz = p[keep], dx[keep], dz[keep]
        h = ground.height_of(p)
        r = np.hypot(dx, dz)
        az = np.degrees(np.arctan2(dx, dz))
        nb = int(round(360.0 / cfg.az_bin_deg))
        self._nb = nb
        lo, hi = cfg.obstacle_band_m
        obs = np.flatnonzero((h >= lo) & (h <= hi) & (r > 1.0))
        inside = np.zeros(len(obs), bool)
        if labelled_boxes is not None and len(labelled_boxes) and len(obs):
            inside = _in_boxes(p[obs], np.atleast_2d(np.asarray(labelled_boxes, dtype=np.float64)), 0.3)
        # First obstacle per azimuth bin: scene returns (walls, vegetation, rails, unlabelled
        # things); labelled objects' own returns make a second profile (what they hide is
        # still road, and their occlusion is rendered exactly).
        self.first_obstacle = self._first(az[obs[~inside]], r[obs[~inside]])
        self.first_object = self._first(az[obs[inside]], r[obs[inside]])
        # -- road returns, sorted by x for slicing
        gmask = np.abs(h) < cfg.ground_tol_m
        g = np.stack([p[gmask, 0], p[gmask, 2]], 1)
        self._ground_xz = g[np.argsort(g[:, 0])]  # (only counts are read: any order of ties)
        self.n_ground = int(gmask.sum())
        # -- expected road-return density per ring, from the observed sectors of the image's view
        s_lo, s_hi = fov_deg
        n_sec = max(1, int(math.floor((s_hi - s_lo) / cfg.sector_deg)))
        gr, ga = r[gmask], az[gmask]
        ring = np.searchsorted(edges, gr, side="right") - 1
        sec = np.floor((ga - s_lo) / cfg.sector_deg).astype(np.int64)
        ok = (ring >= 0) & (ring < len(edges) - 1) & (sec >= 0) & (sec < n_sec)
        counts = np.bincount(ring[ok] * n_sec + sec[ok], minlength=(len(edges) - 1) * n_sec).reshape(-1, n_sec)
        area = 0.5 * np.radians(cfg.sector_deg) * (edges[1:] ** 2 - edges[:-1] ** 2)  # per ring
        dens = counts / area[:, None]
        # a sector is observed out to a ring's outer edge when the first obstacle (scene or
        # labelled object) of every azimuth bin in it lies beyond that edge
        bins_per_sec = max(1, int(round(cfg.sector_deg / cfg.az_bin_deg)))
        b0 = np.round((s_lo + cfg.sector_deg * np.arange(n_sec) + 180.0) / cfg.az_bin_deg).astype(np.int64)
        both = np.minimum(self.first_obstacle, self.first_object)
        sec_first = both[(b0[:, None] + np.arange(bins_per_sec)[None, :]) % nb].min(1)
        observed = sec_first[None, :] > edges[1:, None]
        # the quantile of each ring's observed sectors (numpy's default linear interpolation)
        srt = np.sort(np.where(observed, dens, np.inf), axis=1)
        n_obs = observed.sum(1)
        pos = cfg.density_quantile * np.maximum(n_obs - 1, 0)
        i0 = np.floor(pos).astype(np.int64)
        i1 = np.minimum(i0 + 1, np.maximum(n_obs - 1, 0))
        rows = np.arange(len(srt))
        with np.errstate(invalid="ignore"):
            q = srt[rows, i0] + (pos - i0) * (srt[rows, i1] - srt[rows, i0])
        ring_d = np.where(n_obs >= 3, q, np.nan)
        self.ring_centres = np.sqrt(edges[1:] * edges[:-1])
        self.ring_density = ring_d
        good = np.isfinite(ring_d) & (ring_d > 0)
        self._lr, self._ld = np.log(self.ring_centres[good]), np.log(ring_d[good])

    def _first(self, az, r) -> np.ndarray:
        """(n_bins,) range of the second-nearest return of each azimuth bin (inf: fewer than two)."""
        first = np.full(self._nb, np.inf)
        if len(r) < 2:
            return first
        b = ((az + 180.0) / self.cfg.az_bin_deg).astype(np.int64) % self._nb
        order = np.argsort(b * 1000.0 + np.minimum(r, 999.0))
        bs, rs = b[order], r[order]
        starts = np.flatnonzero(np.r_[True, bs[1:] != bs[:-1]])
        ends = np.r_[starts[1:], len(bs)]
        two = ends - starts >= 2
        first[bs[starts[two]]] = rs[starts[two] + 1]
        return first

    # -- queries -------------------------------------------------------------------------------

    def expected_density(self, r) -> np.ndarray:
        """Road returns per m^2 a free, observed road gives at range ``r`` (m) in this scan."""
        r = np.asarray(r, dtype=np.float64)
        if not len(self._lr):
            return np.zeros_like(r)
        lr = np.log(np.maximum(r, 1e-3))
        out = np.interp(lr, self._lr, self._ld)
        far = lr > self._lr[-1]
        out = np.where(far, self._ld[-1] - 3.0 * (lr - self._lr[-1]), out)
        return np.exp(out)

    def _bins(self, xz):
        dx, dz = xz[:, 0] - self.origin[0], xz[:, 1] - self.origin[1]
        b = ((np.degrees(np.arctan2(dx, dz)) + 180.0) / self.cfg.az_bin_deg).astype(np.int64) % self._nb
        return np.hypot(dx, dz), b

    def shadowed(self, xz) -> np.ndarray:
        """(N,) bool: points ``(x, z)`` farther than the first scene obstacle of their azimuth bin (+ margin)."""
        r, b = self._bins(np.atleast_2d(np.asarray(xz, dtype=np.float64)))
        return r > self.first_obstacle[b] + self.cfg.shadow_margin_m

    def count_ground(self, box, grow_m: float) -> int:
        """Road returns inside box's bird's-eye rectangle grown by ``grow_m``."""
        b = np.asarray(box, dtype=np.float64)
        hl, hw = b[5] / 2 + grow_m, b[4] / 2 + grow_m
        rad = math.hypot(hl, hw)
        g = self._ground_xz
        i, j = np.searchsorted(g[:, 0], [b[0] - rad, b[0] + rad])
        c = g[i:j]
        c = c[np.abs(c[:, 1] - b[2]) <= rad]
        if not len(c):
            return 0
        cs, sn = math.cos(b[6]), math.sin(b[6])
        dx, dz = c[:, 0] - b[0], c[:, 1] - b[2]
        u = dx * cs - dz * sn  # along the length axis (cos ry, -sin ry)
        v = dx * sn + dz * cs  # along the width axis (sin ry, cos ry)
        return int(((np.abs(u) <= hl) & (np.abs(v) <= hw)).sum())

    def evaluate(self, box) -> dict:
        """The support figures of a footprint: ``observed`` (share of its sample points not
        shadowed by a scene obstacle), ``first_obstacle_m`` (the nearest first obstacle over
        the shadowed points, or None), ``ground_returns`` and ``expected`` under and around it
        (the expected count leaves out the share ``behind_object`` that labelled objects
        hide), ``support`` (their ratio; None when labelled objects hide nearly all of it or
        nothing is expected) and ``range_m`` of its centre."""
        cfg = self.cfg
        b = np.asarray(box, dtype=np.float64)
        pts = footprint_points(b, cfg.sample_grid)
        r_pts, bins = self._bins(pts)
        sh = r_pts > self.first_obstacle[bins] + cfg.shadow_margin_m
        first = float(self.first_obstacle[bins[sh]].min()) if sh.any() else None
        grown = footprint_points(b, cfg.sample_grid, cfg.grow_m)
        r_g, b_g = self._bins(grown)
        hid = float((r_g > self.first_object[b_g] + cfg.shadow_margin_m).mean())
        r = math.hypot(b[0] - self.origin[0], b[2] - self.origin[1])
        n = self.count_ground(b, cfg.grow_m)
        area = (b[5] + 2 * cfg.grow_m) * (b[4] + 2 * cfg.grow_m)
        exp = float(self.expected_density(r)) * area * (1.0 - hid)
        measurable = exp > 0 and hid <= 0.75
        return {
            "observed": round(1.0 - float(sh.mean()), 4),
            "first_obstacle_m": None if first is None else round(first, 2),
            "behind_object": round(hid, 4),
            "ground_returns": n,
            "expected": round(exp, 2),
            "support": round(n / exp, 4) if measurable else None,
            "range_m": round(r, 2),
        }

    def reason(self, figures: dict) -> str:
        """Why a footprint with these :meth:`evaluate` figures is rejected, or ``""``."""
        cfg = self.cfg
        if figures["observed"] < cfg.min_observed:
            return (
                f"behind an obstacle: {1 - figures['observed']:.0%} of the footprint lies beyond the first "
                f"return at {figures['first_obstacle_m']:.1f} m"
            )
        s = figures["support"]
        if s is None:
            if figures["behind_object"] > 0.75:  # hidden by labelled objects: the exact tests decide
                return ""
            return f"ground support unknown: no road density measured near {figures['range_m']:.0f} m"
        if s < cfg.min_support:
            p = poisson_cdf(figures["ground_returns"], figures["expected"])
            if p < cfg.min_p_value:
                return (
                    f"ground support {s:.2f} < {cfg.min_support:g} ({figures['ground_returns']} road returns, "
                    f"{figures['expected']:.1f} expected at {figures['range_m']:.0f} m; P = {p:.2g})"
                )
        return ""

    def summary(self) -> dict:
        """Frame-level figures for the manifest."""
        return {
            "road_returns": self.n_ground,
            "ring_density_per_m2": [
                [round(float(c), 2), None if not np.isfinite(d) else round(float(d), 3)]
                for c, d in zip(self.ring_centres, self.ring_density)
            ],
        }


def poisson_cdf(n: int, mean: float) -> float:
    """P(N <= n) for a Poisson count N of the given mean."""
    if mean <= 0:
        return 1.0
    term = total = math.exp(-mean)
    for k in range(1, int(n) + 1):
        term *= mean / k
        total += term
    return min(1.0, total)


def image_fov_deg(P2, image_size) -> tuple[float, float]:
    """Azimuth ``atan2(x, z)`` (degrees) of the image's left and right edges (columns -0.5, W - 0.5)."""
    P2 = np.asarray(P2, dtype=np.float64)
    fx, cx = P2[0, 0], P2[0, 2]
    W = image_size[0]
    return (float(np.degrees(np.arctan((-0.5 - cx) / fx))), float(np.degrees(np.arctan((W - 0.5 - cx) / fx))))


def scanner_origin(calib) -> np.ndarray:
    """(3,) the velodyne's origin in the rectified camera frame."""
    return calib.velo_to_rect(np.zeros((1, 3)))[0]
