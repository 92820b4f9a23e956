"""Making an inserted car belong to its frame: contact shadow, light gain, edge sharpness.

Three image-only steps of ``augkit render`` (labels, depth and masks are not touched), each
calibrated on the frame's own real cars and each with an off switch (:class:`ShadingConfig`).
The measurements are plain functions of an image and a box, so a bench can score real and
inserted cars with the same definitions (``bench/bench_realism.py``):

* :func:`contact_ratio` — the **contact-shadow statistic** of a car: mean luma of the strip at
  the bottom of its projected 3D box over the mean luma of the road strip just below it. On
  a sunny KITTI road a real car's is about 0.2–0.5 (tyres, the dark underbody, its shadow;
  0.93 on 000004's dark tram-track road), a car pasted without a shadow about 1.
* :func:`road_rgb` — the **road brightness** around a box's footprint (median RGB of the road
  pixels 0.3–1.5 m from it, objects excluded): the light a car at that spot stands in.
* :func:`edge_spread` — the **edge spread** in pixels of the strong edges of a region: the
  sigma of the Gaussian blur that gives a straight step edge the same contrast-to-peak-
  gradient ratio (KITTI's edges read about 1 px, a rendered silhouette with augkit's
  one-pixel soft edge 0.6–0.8).

From these, :func:`calibrate_frame` reads per frame the real cars' contact ratio (their
median; :data:`DEFAULT_CONTACT_RATIO` when a frame has no usable real car) and the scene's
edge spread; then per inserted car

* :func:`shadow_occupancy` / :func:`apply_shadows` darken the road under and around its
  footprint: the road is multiplied by ``1 - s a`` with ``a`` an ambient-occlusion-like
  occupancy of the footprint rectangle on the road plane (1 deep under the car, 0.5 at the
  footprint's edge, falling off outside with an exponential tail, so the penumbra widens
  with the distance from the body), only on pixels that show the road at the shadow's depth
  (the occluder map: real objects in front of the road patch are not darkened). The
  strength ``s`` is the one at which a bare road under this shadow would show the frame's
  real contact ratio in the car's bottom strip: ``s = (1 - r) / mean(a over the strip)``,
  bounded by ``max_shadow_strength``;
* :func:`light_gain` multiplies its colour by the square root of the road brightness at the
  new spot over that around its source box in its source frame (bounded);
* :func:`blend_blurred` blurs its soft edge by ``sqrt(target^2 - before^2)`` (Gaussian
  widths add in quadrature; bounded) so its border's edge spread matches the scene's; the
  edge may reach ``ceil(3 sigma)`` px onto background the car stands in front of (never onto
  a nearer object).

All of it is numpy + OpenCV, deterministic (no random numbers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from augkit.augment.composite import _rays, add_object_occluders, blend_window, grow_window, rect_slices
from augkit.errors import KittiFormatError
from augkit.geometry import box_to_corners, corners_to_box2d, project
from augkit.kitti import read_calib, read_image, read_label

#: Luma weights (ITU-R BT.601) of the statistics: ``Y = 0.299 R + 0.587 G + 0.114 B``.
LUMA = np.array([0.299, 0.587, 0.114])

#: Contact ratio assumed for a frame without a usable real car (in-sample: the median of the
#: three real cars of the five bundled frames that qualify, 0.16, 0.34 and 0.93;
#: bench/bench_shading.py prints them).
DEFAULT_CONTACT_RATIO = 0.34

#: Edge spread (px) assumed for a frame without strong edges (in-sample: the bundled frames
#: measure 0.96-1.08, bench/bench_shading.py).
DEFAULT_EDGE_SPREAD = 1.05

#: The strips of :func:`contact_ratio`, as fractions of the box's height ``h`` and width ``w``.
STRIP_HEIGHT = 0.10
STRIP_GAP = 0.05
STRIP_SIDE_MARGIN = 0.25


@dataclass(frozen=True)
class ShadingConfig:
    """The image-only realism steps of render (all on by default; issue 16, items 4-5)."""

    shadow: str = "calibrated"
    """``"calibrated"``: contact shadows with the strength measured on the frame's real cars
    (``default_contact_ratio`` where it has none); ``"default"``: always
    ``default_contact_ratio``; ``"none"``: no shadow (the output of earlier versions)."""
    light_match: bool = True
    """Multiply each car's colour by the road brightness at its new spot over that at its source."""
    sharpness_match: bool = True
    """Blur each car's soft edge so its border's edge spread matches the scene's."""
    default_contact_ratio: float = DEFAULT_CONTACT_RATIO
    """Contact ratio of frames without a usable real car (see :func:`contact_ratio`)."""
    default_weight: float = 1.0
    """Weight of the default against a frame's real cars: the frame's ratio is ``(n median +
    w default) / (n + w)`` over its ``n`` usable real cars (one car's strip can lie on a
    dark tram track or a white marking: 000004's only usable car reads 0.93 in sun)."""
    max_shadow_strength: float = 0.85
    """Bound of the shadow strength ``s`` (the road under the car keeps ``1 - s`` of its light)."""
    shadow_inner_m: float = 0.15
    """Occupancy fall-off inside the footprint (m): ``a = 1 - exp(d / inner_m) / 2`` at depth ``-d``."""
    shadow_outer_m: float = 0.1
    """Occupancy fall-off outside the footprint (m): ``a = exp(-d / outer_m) / 2`` at distance ``d``."""
    footprint_inset_m: float = -0.05
    """The footprint rectangle is the car's box shrunk by this on each side (m; negative:
    grown): -0.05, since the body hides the sky a little beyond its footprint (a real car's
    contact band reaches past its bumper)."""
    gain_exponent: float = 0.5
    """Exponent of the road-brightness ratio in :func:`light_gain` (1: the whole ratio; less:
    part of it, since road albedo differs between places as well as light)."""
    gain_bounds: tuple[float, float] = (0.75, 1.33)
    """Bounds of the luma gain of :func:`light_gain` (low, high)."""
    colour_bound: float = 0.05
    """Bound of each channel's colour correction relative to the luma gain (+-)."""
    max_blur_px: float = 1.5
    """Bound of the extra edge blur (Gaussian sigma, px)."""

    def __post_init__(self):
        if self.shadow not in ("calibrated", "default", "none"):
            raise ValueError(f"shadow must be 'calibrated', 'default' or 'none', got {self.shadow!r}")
        if not 0.0 < self.default_contact_ratio <= 1.0:
            raise ValueError(f"default_contact_ratio must lie in (0, 1], got {self.default_contact_ratio}")
        if self.default_weight < 0:
            raise ValueError(f"default_weight must be >= 0, got {self.default_weight}")
        if not 0.0 <= self.max_shadow_strength < 1.0:
            raise ValueError(f"max_shadow_strength must lie in [0, 1), got {self.max_shadow_strength}")
        lo, hi = self.gain_bounds
        if not 0.0 < lo <= 1.0 <= hi:
            raise ValueError(f"gain_bounds must satisfy 0 < low <= 1 <= high, got {self.gain_bounds}")
        if self.max_blur_px < 0 or self.colour_bound < 0 or not 0 <= self.gain_exponent <= 1:
            raise ValueError(
                f"max_blur_px, colour_bound must be >= 0 and gain_exponent in [0, 1], got "
                f"{self.max_blur_px}, {self.colour_bound}, {self.gain_exponent}"
            )

    @property
    def active(self) -> bool:
        return self.shadow != "none" or self.light_match or self.sharpness_match


def luma(image) -> np.ndarray:
    """(H, W) float32 luma of an (H, W, 3) uint8 RGB image (:data:`LUMA` weights)."""
    import cv2

    img = np.asarray(image)
    if img.size == 0:
        return np.zeros(img.shape[:2], np.float32)
    out = cv2.transform(img.astype(np.float32), LUMA.astype(np.float32)[None, :])
    return out.reshape(img.shape[:2])


# -- statistics (shared with bench/bench_realism.py) -------------------------------------------


def contact_strips(box2d, image_size) -> tuple[tuple[slice, slice], tuple[slice, slice]] | None:
    """The two strips of :func:`contact_ratio` for a 2D box ``x1 y1 x2 y2`` (the projected 3D
    box, clipped): the **car strip**, rows ``[y2 - 0.10 h, y2]``, and the **road strip**, rows
    ``[y2 + 0.05 h, y2 + 0.15 h]``, both over the central half of the columns
    ``[x1 + w / 4, x2 - w / 4]`` (pixel centres inside). None when the road strip leaves the
    image or a strip is empty."""
    W, H = image_size
    x1, y1, x2, y2 = (float(v) for v in box2d)
    h, w = y2 - y1, x2 - x1
    if not (h > 0 and w > 0):
        return None
    c0, c1 = int(np.ceil(x1 + STRIP_SIDE_MARGIN * w)), int(np.floor(x2 - STRIP_SIDE_MARGIN * w))
    r0, r1 = int(np.ceil(y2 - STRIP_HEIGHT * h)), int(np.floor(y2))
    q0, q1 = int(np.ceil(y2 + STRIP_GAP * h)), int(np.floor(y2 + (STRIP_GAP + STRIP_HEIGHT) * h))
    if c1 < c0 or r1 < r0 or q1 < q0 or c0 < 0 or c1 > W - 1 or r0 < 0 or q1 > H - 1:
        return None
    cs = slice(c0, c1 + 1)
    return (slice(r0, r1 + 1), cs), (slice(q0, q1 + 1), cs)


def contact_ratio(lum, box2d) -> float | None:
    """Contact-shadow statistic of a car: mean luma of its car strip over that of its road
    strip (:func:`contact_strips`; ``lum`` from :func:`luma`). None where the strips do not
    fit in the image or the road strip is black."""
    H, W = lum.shape
    s = contact_strips(box2d, (W, H))
    if s is None:
        return None
    car, road = s
    ref = float(lum[road].mean())
    return float(lum[car].mean()) / ref if ref > 1.0 else None


def _step_ratio(sigma) -> np.ndarray:
    """Contrast / peak gradient of a straight step edge blurred by a Gaussian of ``sigma`` px and
    sampled at pixel centres, as :func:`edge_spread` measures it (the 7-pixel range over the
    central difference at the steepest pixel), the median over 16 sub-pixel positions of the edge."""
    from scipy.special import erf

    s = np.atleast_1d(np.asarray(sigma, dtype=np.float64))[:, None, None]
    x = np.arange(-8, 9, dtype=np.float64)[None, None, :]
    p = ((np.arange(16) + 0.5) / 16)[None, :, None]
    f = 0.5 * (1.0 + erf((x - p) / (s * np.sqrt(2.0))))  # (sigma, phase, x)
    g = (f[..., 2:] - f[..., :-2]) / 2.0
    c = g.argmax(-1) + 1  # the steepest pixel: x index 8 or 9 (the edge lies in [0, 1))
    i = np.arange(f.shape[-1])
    win = np.abs(i[None, None, :] - c[..., None]) <= 3
    hi = np.where(win, f, -np.inf).max(-1)
    lo = np.where(win, f, np.inf).min(-1)
    peak = np.take_along_axis(g, (c - 1)[..., None], -1)[..., 0]
    return np.median((hi - lo) / peak, 1)


#: (ratio, sigma) table inverting :func:`_step_ratio` (monotone), sigma 0.25 .. 4 px.
_SIGMAS = np.linspace(0.25, 4.0, 151)
_RATIOS = _step_ratio(_SIGMAS)


def edge_spread(lum, region=None, *, min_contrast: float = 24.0, min_edges: int = 20, ratios_only: bool = False):
    """Median edge spread (px) of the strong edges of ``lum`` in ``region``: the sigma of the
    Gaussian blur that would give a step edge the same contrast-to-gradient ratio.

    At each pixel whose gradient magnitude ``G`` (Sobel / 8: grey levels per pixel) is the
    largest of its 3 x 3 neighbourhood and whose 7 x 7 contrast ``R`` (max - min) is at least
    ``min_contrast``, ``R / G`` is converted to a sigma by inverting the same ratio computed
    for a straight Gaussian-blurred step sampled at pixel centres (``R / G = sqrt(2 pi) sigma``
    for wide edges); a step sharper than the pixel grid reads 0.25 (the table's floor). Returns
    the median over those pixels, None with fewer than ``min_edges`` of them.

    Parameters
    ----------
    lum : (H, W) float32 luma (a window of the image is enough; with ``region``, anything sliced
        as ``lum[rows, cols]`` into one, such as :class:`_Luma`).
    region : (H, W) bool, where to look (default: everywhere but the one-pixel border).
    ratios_only : return the edges' contrast / gradient ratios instead (to pool several
        regions: :func:`spread_of_ratios`).
    """
    import cv2

    L = lum
    if region is not None:
        # the filters reach 3 px: a window 4 px around the region gives the same values in it
        # (cut before the conversion, so a lazy luma (calibrate_frame's) is computed on it only)
        region = np.asarray(region, bool)
        ys, xs = np.nonzero(region.any(1))[0], np.nonzero(region.any(0))[0]
        if not len(ys):
            return np.zeros(0) if ratios_only else None
        H, W = L.shape
        rs = slice(max(0, ys[0] - 4), min(H, ys[-1] + 5))
        cs = slice(max(0, xs[0] - 4), min(W, xs[-1] + 5))
        L, region = L[rs, cs], region[rs, cs]
    L = np.asarray(L, dtype=np.float32)
    if region is not None and min(L.shape) < 3:
        return np.zeros(0) if ratios_only else None
    gx = cv2.Sobel(L, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gy = cv2.Sobel(L, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    g = cv2.magnitude(gx, gy)
    k7 = np.ones((7, 7), np.uint8)
    rng = cv2.dilate(L, k7) - cv2.erode(L, k7)
    peak = g >= cv2.dilate(g, np.ones((3, 3), np.uint8))
    sel = peak & (rng >= min_contrast) & (g > 0)
    sel[[0, -1], :] = False
    sel[:, [0, -1]] = False
    if region is not None:
        sel &= region
    ratios = rng[sel] / g[sel]
    return ratios if ratios_only else spread_of_ratios(ratios, min_edges)


def spread_of_ratios(ratios, min_edges: int = 20) -> float | None:
    """The edge spread (px) of pooled contrast / gradient ratios (:func:`edge_spread`'s last step)."""
    ratios = np.asarray(ratios, dtype=np.float64)
    if len(ratios) < min_edges:
        return None
    return float(np.interp(float(np.median(ratios)), _RATIOS, _SIGMAS))


def border_band(mask) -> np.ndarray:
    """(H, W) bool: pixels within one pixel (8-neighbourhood) of the boundary of ``mask``, both sides."""
    import cv2

    m = np.asarray(mask, np.uint8)
    k = np.ones((3, 3), np.uint8)
    return (cv2.dilate(m, k) > 0) & (cv2.erode(m, k) == 0)


def _box2d(box, P2, image_size):
    return corners_to_box2d(box_to_corners(np.asarray(box, dtype=np.float64)), P2, image_size)[0]


def real_car_boxes(labels, P2, image_size, *, min_height_px: float = 25.0) -> list[int]:
    """Label indices of the real cars the calibration uses: ``Car``, untruncated, fully
    visible (occluded 0), projected box at least ``min_height_px`` tall, whose contact strips
    fit in the image and whose road strip lies on no other labelled object's 2D box."""
    out = []
    for k in range(len(labels)):
        if labels.type[k] != "Car" or labels.truncated[k] > 0 or labels.occluded[k] != 0:
            continue
        b = _box2d(labels.boxes[k], P2, image_size)
        if not np.isfinite(b).all() or b[3] - b[1] < min_height_px:
            continue
        s = contact_strips(b, image_size)
        if s is None:
            continue
        (rs, cs) = s[1]
        clash = False
        for j in range(len(labels)):
            if j == k:
                continue
            sl = rect_slices(labels.bbox[j], image_size)
            if (
                sl is not None
                and sl[0].start < rs.stop
                and rs.start < sl[0].stop
                and sl[1].start < cs.stop
                and cs.start < sl[1].stop
            ):
                clash = True
                break
        if not clash:
            out.append(k)
    return out


@dataclass(frozen=True)
class FrameCalibration:
    """What :func:`calibrate_frame` measured on a frame's real cars."""

    contact_ratio: float
    """Contact ratio the shadows aim at (the real cars' median shrunk towards the default, or the default)."""
    contact_source: str
    """``"real cars"`` or ``"default"``."""
    contact_ratios: dict
    """The real cars' label indices and ratios."""
    edge_spread: float
    """Edge spread (px) of the scene, and where it was measured (``"real cars"``,
    ``"image"`` or ``"default"``)."""
    edge_source: str

    def to_json(self) -> dict:
        return {
            "contact_ratio": round(self.contact_ratio, 4),
            "contact_source": self.contact_source,
            "real_contact_ratios": {str(k): round(v, 4) for k, v in self.contact_ratios.items()},
            "edge_spread_px": round(self.edge_spread, 4),
            "edge_source": self.edge_source,
        }


def calibrate_frame(image, labels, P2, cfg: ShadingConfig, lum=None) -> FrameCalibration:
    """The frame's contact ratio (the median over :func:`real_car_boxes`, shrunk towards the
    default by ``cfg.default_weight``; with ``cfg.shadow == "default"`` or no usable real car,
    ``cfg.default_contact_ratio``) and its edge spread
    (:func:`edge_spread` inside the 2D boxes, 25-150 px tall (the sizes of inserted cars),
    of its untruncated real cars and vans of occlusion <= 1,
    else over the 48 image rows from 8 below the principal point's (what stands on the road
    10-40 m ahead), else :data:`DEFAULT_EDGE_SPREAD`). Luma is computed only on the windows looked at."""
    H, W = image.shape[:2]
    L = _Luma(image) if lum is None else lum
    ratios = {}
    for k in real_car_boxes(labels, P2, (W, H)):
        r = contact_ratio(L, _box2d(labels.boxes[k], P2, (W, H)))
        if r is not None:
            ratios[int(k)] = r
    if ratios and cfg.shadow == "calibrated":
        n, w = len(ratios), cfg.default_weight
        ratio = (n * float(np.median(list(ratios.values()))) + w * cfg.default_contact_ratio) / (n + w)
        src = "real cars"
    else:
        ratio, src = float(cfg.default_contact_ratio), "default"
    ratio = min(max(ratio, 0.05), 1.0)

    pooled = []
    for k in range(len(labels)):
        if labels.type[k] in ("Car", "Van") and labels.truncated[k] <= 0 and labels.occluded[k] <= 1:
            sl = rect_slices(labels.bbox[k], (W, H))
            if sl is not None and 25 <= sl[0].stop - sl[0].start <= 150:
                w = grow_window(sl, (H, W), 4)  # the box's edges pooled over the frame's boxes
                inside = np.zeros((w[0].stop - w[0].start, w[1].stop - w[1].start), bool)
                inside[
                    sl[0].start - w[0].start : sl[0].stop - w[0].start,
                    sl[1].start - w[1].start : sl[1].stop - w[1].start,
                ] = True
                pooled.append(edge_spread(L[w], inside, ratios_only=True))
    spread = spread_of_ratios(np.concatenate(pooled)) if pooled else None
    esrc = "real cars"
    if spread is None:
        below = np.zeros((H, W), bool)
        r0 = int(np.clip(P2[1, 2], 0, H - 1))
        below[r0 + 8 : r0 + 56] = True
        spread, esrc = edge_spread(L, below), "image"
    if spread is None:
        spread, esrc = DEFAULT_EDGE_SPREAD, "default"
    return FrameCalibration(ratio, src, ratios, float(spread), esrc)


class _Luma:
    """Luma of an image computed on the windows asked for (``L[rows, cols]``), not the whole image."""

    def __init__(self, image):
        self.image = image
        self.shape = image.shape[:2]

    def __getitem__(self, sl):
        return luma(self.image[sl])


# -- road geometry -----------------------------------------------------------------------------


def _pixel_rays(us, vs, P2):
    """Rays ``r`` and offset ``t2`` with ``X = depth r - t2`` for pixels ``(us, vs)`` (as
    ``augkit.augment.composite.pixels_to_points``)."""
    x, y, t2 = _rays(us, vs, P2)
    return x, y, np.asarray(t2)


def footprint_distance(x, z, box, inset_m: float = 0.0) -> np.ndarray:
    """Signed distance (m), shaped as ``x`` and ``z``, in the road plane's bird's-eye view
    from camera-frame points ``(x, z)`` to the footprint rectangle of ``box`` (x, y, z, h, w,
    l, ry) shrunk by ``inset_m``: negative inside."""
    b = np.asarray(box, dtype=np.float64)
    c, s = np.cos(b[6]), np.sin(b[6])
    dx, dz = x - b[0], z - b[2]
    # object frame: x forward = R_y(ry)^T (dx, dz); R_y maps (1, 0, 0) to (cos, 0, -sin)
    px = c * dx - s * dz
    pz = s * dx + c * dz
    hx, hz = max(b[5] / 2 - inset_m, 0.05), max(b[4] / 2 - inset_m, 0.05)
    qx, qz = np.abs(px) - hx, np.abs(pz) - hz
    out = _norm(np.maximum(qx, 0), np.maximum(qz, 0))
    return out + np.minimum(np.maximum(qx, qz), 0.0)


def _norm(a, b):
    """``sqrt(a^2 + b^2)``: ``np.hypot`` (overflow-safe, not needed for metres) took 9x as long on
    a 54k-pixel shadow window."""
    return np.sqrt(a * a + b * b)


def occupancy(d, cfg: ShadingConfig) -> np.ndarray:
    """Ambient-occlusion-like occupancy of a footprint at signed distance ``d`` (m): ``1 -
    exp(d / inner) / 2`` inside (1 deep under the car), 0.5 at the edge, ``exp(-d / outer) /
    2`` outside: continuous, and its slope falls with the distance from the body (the
    penumbra widens outward)."""
    d = np.asarray(d, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        e = 0.5 * np.exp(-np.abs(d) / np.where(d < 0, cfg.shadow_inner_m, cfg.shadow_outer_m))
    return np.where(d < 0, 1.0 - e, e)


def shadow_window(box, ground, P2, image_size, cfg: ShadingConfig) -> tuple[slice, slice] | None:
    """Pixel window holding the footprint grown by the reach of the occupancy (where it
    falls under 1/512: no pixel outside changes by a grey level)."""
    reach = cfg.shadow_outer_m * np.log(256.0) + max(0.0, -cfg.footprint_inset_m) + 0.05
    b = np.asarray(box, dtype=np.float64)
    c, s = np.cos(b[6]), np.sin(b[6])
    hx, hz = b[5] / 2 + reach, b[4] / 2 + reach
    corners = []
    for ox, oz in ((hx, hz), (hx, -hz), (-hx, hz), (-hx, -hz)):
        x, z = b[0] + c * ox + s * oz, b[2] - s * ox + c * oz
        corners.append([x, float(ground.y_at(x, z)), z])
    uv, z = project(np.array(corners), P2)
    W, H = image_size
    if (z < 0.5).any():
        r0, r1, c0, c1 = 0, H, 0, W
        uv = uv[z >= 0.5]
        if not len(uv):
            return None
    r0 = int(np.clip(np.floor(uv[:, 1].min()), 0, H))
    r1 = int(np.clip(np.ceil(uv[:, 1].max()) + 1, 0, H))
    c0 = int(np.clip(np.floor(uv[:, 0].min()), 0, W))
    c1 = int(np.clip(np.ceil(uv[:, 0].max()) + 1, 0, W))
    if (z < 0.5).any():  # part of the footprint behind the camera: down to the bottom row
        r1 = H
    if r1 <= r0 or c1 <= c0:
        return None
    return slice(r0, r1), slice(c0, c1)


def shadow_occupancy(box, ground, P2, image_size, cfg: ShadingConfig, occ=None, scene_depth=None):
    """The shadow of a car at ``box`` on the road plane ``ground``, in its pixel window.

    Returns
    -------
    ``(window, a, a_geo)``: ``a_geo`` (h, w) float32 the occupancy of each pixel's road point
    (:func:`occupancy`), ``a`` the same but 0 where the pixel does not show the road at that
    point: nearer than it lies an occluder (``occ`` from
    ``augkit.augment.composite.occluder_map`` + the labelled objects' boxes) or a nearer scene
    surface (``scene_depth``, more than 5 % nearer); or ``None`` when the shadow is out of
    the image.
    """
    win = shadow_window(box, ground, P2, image_size, cfg)
    if win is None:
        return None
    rs, cs = win
    # the road point of each pixel of the window, by broadcasting a row vector of columns
    # against a column vector of rows (without forming the (N, 3) points)
    x, y, t2 = _pixel_rays(
        np.arange(cs.start, cs.stop, dtype=np.float64)[None, :],
        np.arange(rs.start, rs.stop, dtype=np.float64)[:, None],
        P2,
    )
    n = np.asarray(ground.normal, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (float(n @ t2) - float(ground.offset)) / (n[0] * x + n[1] * y + n[2])
    hit = depth > 0.5
    depth = np.where(hit, depth, np.nan)
    d = footprint_distance(x * depth - t2[0], depth - t2[2], box, cfg.footprint_inset_m)
    a_geo = np.where(hit, occupancy(d, cfg), 0.0).astype(np.float32)
    ok = hit
    if occ is not None:
        ok = ok & (occ[rs, cs] > depth * 0.98)
    if scene_depth is not None:
        sd = scene_depth[rs, cs]
        ok = ok & ~((sd > 0) & (sd < depth * 0.95))
    return win, np.where(ok, a_geo, np.float32(0)), a_geo


def strip_occupancy(a, win, box2d, image_size) -> float | None:
    """Mean occupancy of the car strip of :func:`contact_strips` (0 outside ``win``)."""
    s = contact_strips(box2d, image_size)
    if s is None:
        # a box reaching the bottom row: the strip alone (the road strip is not needed here)
        W, H = image_size
        x1, y1, x2, y2 = box2d
        h, w = y2 - y1, x2 - x1
        cs = slice(int(np.ceil(x1 + w / 4)), int(np.floor(x2 - w / 4)) + 1)
        car = (slice(int(np.ceil(y2 - STRIP_HEIGHT * h)), int(np.floor(y2)) + 1), cs)
        if car[0].stop <= car[0].start or cs.stop <= cs.start:
            return None
    else:
        car = s[0]
    (rs, cs), (wr, wc) = car, win
    n = (rs.stop - rs.start) * (cs.stop - cs.start)
    if n <= 0:
        return None
    r0, r1 = max(rs.start, wr.start), min(rs.stop, wr.stop)
    c0, c1 = max(cs.start, wc.start), min(cs.stop, wc.stop)
    inside = a[r0 - wr.start : r1 - wr.start, c0 - wc.start : c1 - wc.start] if r1 > r0 and c1 > c0 else a[:0, :0]
    return float(inside.sum()) / n


def apply_shadows(image, shadows) -> np.ndarray:
    """The image with each shadow ``(window, a, strength)`` applied: ``round(pixel x prod(1 -
    s a))`` (a pixel under two shadows gets both); computed on the windows' union only, the
    rest copied. The input itself is returned when there is no shadow."""
    if not shadows:
        return image
    r0 = min(w[0].start for w, _, _ in shadows)
    r1 = max(w[0].stop for w, _, _ in shadows)
    c0 = min(w[1].start for w, _, _ in shadows)
    c1 = max(w[1].stop for w, _, _ in shadows)
    mult = np.ones((r1 - r0, c1 - c0), np.float32)
    for (rs, cs), a, s in shadows:
        mult[rs.start - r0 : rs.stop - r0, cs.start - c0 : cs.stop - c0] *= 1.0 - np.float32(s) * a
    out = image.copy()
    sub = out[r0:r1, c0:c1].astype(np.float32) * mult[..., None]
    out[r0:r1, c0:c1] = np.clip(np.rint(sub), 0, 255).astype(np.uint8)
    return out


# -- light -------------------------------------------------------------------------------------


def road_rgb(
    image,
    box,
    normal,
    offset,
    P2,
    *,
    exclude=None,
    occ=None,
    min_px: int = 30,
    ring_m: tuple[float, float] = (0.3, 1.5),
    step_m: float = 0.2,
) -> np.ndarray | None:
    """Median RGB (3,) float of the road around a box: points of the plane ``normal . X +
    offset = 0`` on a ``step_m`` grid at ``ring_m`` from its footprint, projected; a point
    counts where its pixel is in the image, outside ``exclude`` ((H, W) bool: other objects'
    boxes) and not behind an occluder (``occ``). None with fewer than ``min_px`` distinct pixels."""
    H, W = image.shape[:2]
    b = np.asarray(box, dtype=np.float64)
    lo, hi = ring_m
    ex, ez = b[5] / 2 + hi, b[4] / 2 + hi
    gx, gz = np.meshgrid(np.arange(-ex, ex + 1e-9, step_m), np.arange(-ez, ez + 1e-9, step_m))
    gx, gz = gx.ravel(), gz.ravel()
    qx, qz = np.abs(gx) - b[5] / 2, np.abs(gz) - b[4] / 2
    d = _norm(np.maximum(qx, 0), np.maximum(qz, 0)) + np.minimum(np.maximum(qx, qz), 0)
    keep = (d >= lo) & (d <= hi)
    gx, gz = gx[keep], gz[keep]
    c, s = np.cos(b[6]), np.sin(b[6])
    x, z = b[0] + c * gx + s * gz, b[2] - s * gx + c * gz
    n = np.asarray(normal, dtype=np.float64)
    y = -(n[0] * x + n[2] * z + offset) / n[1]
    P = np.asarray(P2, dtype=np.float64)
    hom = np.stack([x, y, z, np.ones_like(x)], 1) @ P.T
    ok = hom[:, 2] > 0.5
    u = np.rint(hom[ok, 0] / hom[ok, 2]).astype(np.int64)
    v = np.rint(hom[ok, 1] / hom[ok, 2]).astype(np.int64)
    dep = hom[ok, 2]
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    u, v, dep = u[inside], v[inside], dep[inside]
    if exclude is not None:
        k = ~exclude[v, u]
        u, v, dep = u[k], v[k], dep[k]
    if occ is not None:
        k = occ[v, u] > dep * 0.98
        u, v = u[k], v[k]
    if not len(u):
        return None
    flat = np.unique(v * W + u)
    if len(flat) < min_px:
        return None
    px = image.reshape(-1, 3)[flat].astype(np.float64)
    return np.median(px, 0)


def boxes_mask(box2d_list, image_size) -> np.ndarray:
    """(H, W) bool: the union of 2D boxes ``x1 y1 x2 y2``."""
    W, H = image_size
    m = np.zeros((H, W), bool)
    for b in box2d_list:
        sl = rect_slices(b, image_size)
        if sl is not None:
            m[sl] = True
    return m


def light_gain(target_rgb, source_rgb, cfg: ShadingConfig) -> np.ndarray:
    """(3,) per-channel gain: ``(target luma / source luma) ** cfg.gain_exponent`` bounded
    by ``cfg.gain_bounds``, times each channel's ratio relative to the luma ratio (to the same
    exponent) bounded by ``1 +- cfg.colour_bound``; ones when either brightness is unknown."""
    if target_rgb is None or source_rgb is None:
        return np.ones(3)
    t, s = np.asarray(target_rgb, dtype=np.float64), np.asarray(source_rgb, dtype=np.float64)
    lt, ls = float(t @ LUMA), float(s @ LUMA)
    if lt <= 1.0 or ls <= 1.0:
        return np.ones(3)
    e = cfg.gain_exponent
    g = float(np.clip((lt / ls) ** e, *cfg.gain_bounds))
    rel = ((np.maximum(t, 1.0) / np.maximum(s, 1.0)) / (lt / ls)) ** e
    return g * np.clip(rel, 1.0 - cfg.colour_bound, 1.0 + cfg.colour_bound)


#: Source road brightness per (library folder, record index): a mesh's source frame is read
#: once per process.
_SOURCE_ROAD: dict = {}


def source_road_rgb(library, index: int, kitti_root) -> tuple[np.ndarray | None, str]:
    """Road brightness around a library mesh's source box in its source frame, and where it
    came from: the record's ``source_road_rgb`` (written by extract-meshes) if it has one, else
    the source frame's image in ``kitti_root`` when that frame is there and its label line
    still holds the record's box (so a different dataset with the same frame ids is not
    used), else ``(None, "none")``: no gain for that mesh. The road there is taken as the
    level plane through the source box's bottom."""
    key = (str(library.root), int(index), str(kitti_root))
    if key in _SOURCE_ROAD:
        return _SOURCE_ROAD[key]
    rec = library.records[index].raw
    out = (None, "none")
    v = rec.get("source_road_rgb")
    if isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) for x in v):
        out = (np.asarray(v, dtype=np.float64), "library")
    else:
        out = _source_from_frame(rec, kitti_root)
    _SOURCE_ROAD[key] = out
    return out


def _source_from_frame(rec, kitti_root):
    from pathlib import Path

    fid, k, box = rec.get("frame"), rec.get("label_index"), rec.get("box")
    if not (isinstance(fid, str) and isinstance(k, int) and isinstance(box, list) and len(box) == 7):
        return None, "none"
    root = Path(kitti_root)
    paths = [root / "image_2" / f"{fid}.png", root / "label_2" / f"{fid}.txt", root / "calib" / f"{fid}.txt"]
    if not all(p.is_file() for p in paths):
        return None, "none"
    try:
        lab = read_label(paths[1])
        if not 0 <= k < len(lab) or np.abs(lab.boxes[k] - np.asarray(box, dtype=np.float64)).max() > 0.011:
            return None, "none"
        img = read_image(paths[0])
        P2 = read_calib(paths[2]).P2
    except (KittiFormatError, OSError, ValueError):
        return None, "none"
    W, H = img.shape[1], img.shape[0]
    others = [lab.bbox[j] for j in range(len(lab))]
    b = lab.boxes[k]
    rgb = road_rgb(img, b, (0.0, -1.0, 0.0), float(b[1]), P2, exclude=boxes_mask(others, (W, H)))
    return (rgb, "source frame") if rgb is not None else (None, "none")


def car_windows(vis, window) -> dict:
    """``{k: (rows, cols)}``: the bounding window of each instance id ``k > 0`` of ``vis``
    (which is 0 outside ``window``)."""
    rs, cs = window
    r0, c0 = rs.indices(vis.shape[0])[0], cs.indices(vis.shape[1])[0]
    sub = vis[window]
    ys, xs = np.nonzero(sub)
    if not len(ys):
        return {}
    ids = sub[ys, xs]
    out = {}
    for k in np.unique(ids):
        sel = ids == k
        y, x = ys[sel], xs[sel]
        out[int(k)] = (slice(r0 + int(y.min()), r0 + int(y.max()) + 1), slice(c0 + int(x.min()), c0 + int(x.max()) + 1))
    return out


def apply_gains(color, vis, gains: dict, windows: dict) -> np.ndarray:
    """``color`` (H, W, 3) uint8 with instance ``k`` 's pixels of ``vis`` multiplied by
    ``gains[k]`` (3,) (rounded, clipped), each within its window of ``windows``
    (:func:`car_windows`); a new array (``color`` itself when every gain is 1)."""
    todo = {k: g for k, g in gains.items() if k in windows and not np.allclose(g, 1.0)}
    if not todo:
        return color
    import cv2

    out = np.array(color, copy=True)
    levels = np.arange(256, dtype=np.float32)[:, None]
    for k, g in todo.items():
        win = windows[k]
        ow = out[win]
        # a lookup table per channel: the same values as rint(pixel * g), a table look-up a pixel
        lut = np.clip(np.rint(levels * np.asarray(g, np.float32)[None, :]), 0, 255).astype(np.uint8)
        scaled = cv2.LUT(np.ascontiguousarray(ow), lut[:, None, :])
        np.copyto(ow, scaled, where=(vis[win] == k)[..., None])
    return out


# -- sharpness ---------------------------------------------------------------------------------

#: Edge spread of a blurred soft edge: ``spread^2 ~ spread_0^2 + EDGE_KAPPA sigma^2`` for a
#: Gaussian blur of ``sigma`` px of an edge of spread ``spread_0`` (:func:`edge_spread` of
#: blurred steps, sigma 0.5-1.5: tests/render/test_shading.py checks it).
EDGE_KAPPA = 1.0


def blur_sigma(target: float, before: float | None, cfg: ShadingConfig) -> float:
    """Gaussian sigma (px) that brings an edge of spread ``before`` to ``target``, in ``[0,
    cfg.max_blur_px]`` (0 when the edge is already as soft, or unmeasured)."""
    if before is None or not np.isfinite(before):
        return 0.0
    return float(np.clip(np.sqrt(max(target * target - before * before, 0.0) / EDGE_KAPPA), 0.0, cfg.max_blur_px))


def blend_blurred(first, image, color, covered, windows: dict, sigma: float, allowed) -> tuple[np.ndarray, np.ndarray]:
    """The cars' soft edge blurred by a Gaussian of ``sigma`` px: ``out = image (1 - A) + A c'``
    with ``A = G * alpha0`` (``alpha0`` the 3 x 3-mean soft alpha of
    :func:`augkit.augment.composite.blend_window`, 1 inside the cars' union mask but on its
    border) and ``c'`` the car's colour on its pixels, the mask-normalised blur of it
    (``G * (alpha0 c) / A``) outside them. Only the silhouette softens: a pixel with ``A =
    1`` keeps its colour (the texture comes from the source image and is as soft as it), and
    where two new cars meet ``A`` stays 1 (no background between them). The edge reaches at
    most ``ceil(3 sigma)`` px outside the mask, only onto pixels where ``allowed`` (H, W) bool
    (background the cars stand in front of, never a nearer object). Computed in each car's
    window (:func:`car_windows`) grown by the blur's reach; ``A`` comes from the union mask,
    so where windows overlap they agree.

    Parameters
    ----------
    first : ``blend_window(image, color, covered, window)`` (the unblurred composite),
        overwritten with the result.
    image, color : (H, W, 3) uint8 — background (after shadows) and the cars' colour.
    covered : (H, W) bool — the cars' visible pixels.

    Returns
    -------
    The composite (``first``) and, per window key, the count of pixels outside ``covered`` it changed there.
    """
    import cv2

    out = first  # (shade_and_blend's own array: written in place)
    counts = {k: 0 for k in windows}
    if sigma <= 0:
        return out, counts
    r = int(np.ceil(3 * sigma))
    kernel = (2 * r + 1, 2 * r + 1)
    for key, w in windows.items():
        win = grow_window(w, covered.shape, 2 * r + 2)  # A must be exact on the car's window + reach
        m = covered[win]
        a0 = np.where(m, cv2.blur(m.astype(np.float32), (3, 3), borderType=cv2.BORDER_REPLICATE), 0.0)
        a0 = a0.astype(np.float32)
        A = cv2.GaussianBlur(a0, kernel, sigma, borderType=cv2.BORDER_REPLICATE)
        band = (A > 1.0 / 512) & (A < 1.0 - 1.0 / 512) & (m | allowed[win])
        inner = np.zeros(m.shape, bool)  # only the car's window grown by the reach is written
        rs, cs = grow_window(w, covered.shape, r + 1)
        inner[rs.start - win[0].start : rs.stop - win[0].start, cs.start - win[1].start : cs.stop - win[1].start] = True
        band &= inner
        if not band.any():
            continue
        ys, xs = np.nonzero(band)
        c = np.asarray(color[win], np.float32)
        P = cv2.GaussianBlur(a0[..., None] * c, kernel, sigma, borderType=cv2.BORDER_REPLICATE)
        a = A[ys, xs][:, None]
        cb = np.where(m[ys, xs][:, None], c[ys, xs], P[ys, xs] / np.maximum(a, 1e-6))
        src = image[win][ys, xs]
        vals = np.clip(np.rint(src.astype(np.float32) * (1.0 - a) + cb * a), 0, 255).astype(np.uint8)
        out[win][ys, xs] = vals
        counts[key] = int((~m[ys, xs] & (vals != src).any(-1)).sum())
    return out, counts


def occluders_or_boxes(occ, labels, P2, image_size) -> np.ndarray:
    """The occluder map, or where a frame has none (no depth) the labelled objects' boxes
    alone (``augkit.augment.composite.add_object_occluders`` on an empty map), so shadows and
    soft edges never reach onto a labelled object in front of them."""
    if occ is not None:
        return occ

    W, H = image_size
    m = np.full((H, W), np.inf, np.float32)
    real = [k for k in range(len(labels)) if labels.type[k] != "DontCare"]
    add_object_occluders(m, {k: None for k in real}, labels.boxes, P2, box2d=labels.bbox)
    return m


def _behind_cars(occ, depth, covered, window, reach: int) -> np.ndarray:
    """(H, W) bool: pixels within ``reach`` px of the cars whose occluder depth lies behind the
    nearest car surface within ``reach`` px (where a car's soft edge may spread: onto what
    the car stands in front of, never onto a nearer object)."""
    import cv2

    out = np.zeros(covered.shape, bool)
    if reach <= 0:
        return out
    win = grow_window(window, covered.shape, 3 * reach + 3)  # (blend_blurred's windows reach this far)
    d = np.where(covered[win], depth[win], np.float32(1e9)).astype(np.float32)
    near = cv2.erode(d, np.ones((2 * reach + 1, 2 * reach + 1), np.uint8), borderType=cv2.BORDER_REPLICATE)
    out[win] = occ[win] > near
    return out


def shade_and_blend(
    image,
    color,
    vis,
    window,
    placements,
    *,
    calibration: FrameCalibration,
    cfg: ShadingConfig,
    ground,
    P2,
    occ,
    scene_depth,
    labels,
    library,
    kitti_root,
    depth,
    timings: dict | None = None,
) -> tuple[np.ndarray, list[dict]]:
    """The composite of :func:`augkit.augment.frame.augment_frame` with the steps of ``cfg``:
    shadows on the road (:func:`shadow_occupancy`, :func:`apply_shadows`), each car's colour
    times its light gain (:func:`light_gain`), then the blend (:func:`blend_blurred` with each
    car's :func:`blur_sigma`, or ``blend_window``).

    Parameters
    ----------
    image : (H, W, 3) uint8 — the frame (after DontCare noise).
    color, vis : the cars' rendered colour and visible instance ids (1..n), (H, W).
    depth : (H, W) float32 — the cars' rendered depth (where the soft edge may spread).
    timings : dict to which the seconds of the one-pixel soft-edge blend (``blend_window``,
        the composite of earlier versions) are added as ``shading_blend``.
    window : the render's window (rows, cols).
    placements : the n placed cars (``box``, ``box2d``, ``mesh.index``).
    calibration : :func:`calibrate_frame` of the frame.

    Returns
    -------
    The composited image and one record per car (JSON-ready).
    """
    H, W = image.shape[:2]
    size = (W, H)
    occ_any = occluders_or_boxes(occ, labels, P2, size)
    recs = [{} for _ in placements]
    windows = car_windows(vis, window)
    bg = image
    if cfg.shadow != "none":
        r = calibration.contact_ratio
        shadows = []
        for k, p in enumerate(placements):
            res = shadow_occupancy(p.box, ground, P2, size, cfg, occ_any, scene_depth)
            if res is None:
                recs[k].update(shadow_strength=0.0, shadow_px=0, shadow_window=None)
                continue
            win, a, a_geo = res
            abar = strip_occupancy(a_geo, win, p.box2d, size)
            s = (1.0 - r) / abar if abar and abar > 0.05 else 1.0 - r
            s = float(np.clip(s, 0.0, cfg.max_shadow_strength))
            shadows.append((win, a, s))
            recs[k].update(
                shadow_strength=round(s, 4),
                shadow_strip_occupancy=None if abar is None else round(abar, 4),
                shadow_window=[win[1].start, win[0].start, win[1].stop, win[0].stop],
            )
            recs[k]["_shadow"] = len(shadows) - 1
        bg = apply_shadows(image, shadows)
        covered = vis > 0
        for rec in recs:
            j = rec.pop("_shadow", None)
            if j is not None:
                win, a, s = shadows[j]
                lum = luma(image[win])
                rec["shadow_px"] = int(((lum * (np.float32(s) * a) >= 0.5) & ~covered[win]).sum())
    if cfg.light_match:
        exclude = boxes_mask([labels.bbox[j] for j in range(len(labels))] + [p.box2d for p in placements], size)
        gains = {}
        for k, p in enumerate(placements):
            src, how = source_road_rgb(library, p.mesh.index, kitti_root)
            tgt = road_rgb(image, p.box, ground.normal, ground.offset, P2, exclude=exclude, occ=occ_any)
            g = light_gain(tgt, src, cfg)
            gains[k + 1] = g
            recs[k].update(
                gain=[round(float(v), 4) for v in g],
                gain_source=how if tgt is not None else "none",
                road_rgb_target=None if tgt is None else [round(float(v), 1) for v in tgt],
                road_rgb_source=None if src is None else [round(float(v), 1) for v in src],
            )
        color = apply_gains(color, vis, gains, windows)
    import time

    t0 = time.perf_counter()
    covered = vis > 0
    first = blend_window(bg, color, covered, window)
    if timings is not None:
        timings["shading_blend"] = timings.get("shading_blend", 0.0) + time.perf_counter() - t0
    if not cfg.sharpness_match:
        return first, recs

    befores = []
    for k in range(len(placements)):
        before = None
        if k + 1 in windows:
            w = grow_window(windows[k + 1], (H, W), 5)
            before = edge_spread(luma(first[w]), border_band(vis[w] == k + 1), min_edges=10)
            if before is not None:
                befores.append(before)
        recs[k]["edge_spread_before"] = None if before is None else round(before, 4)
    # one sigma for the frame's cars (where two cars meet, their edges blur as one)
    sigma = blur_sigma(calibration.edge_spread, float(np.median(befores)) if befores else None, cfg)
    reach = int(np.ceil(3 * sigma)) if sigma > 0 else 0
    out, counts = blend_blurred(
        first, bg, color, covered, windows, sigma, _behind_cars(occ_any, depth, covered, window, reach)
    )
    for k in range(len(placements)):
        recs[k].update(blur_sigma_px=round(sigma, 4), edge_reach_px=reach, edge_px_outside=counts.get(k + 1, 0))
    return out, recs
