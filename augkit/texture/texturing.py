r"""Projective texturing of a metric car mesh at its labelled pose, with symmetry mirroring and fill.

Section 3.3 of ROI-10D ("Simple mesh texturing"): the mesh sits in the label box, surface
points that face the camera and are visible take the colour at their projection with ``P2``,
and the colours are mirrored along the car's symmetry plane for completion.

Here every triangle of the mesh gets one of three sources (``face_source``):

``SEEN`` (0)
    it wins a pixel of the car's own z-buffer with its centre and corners in the image, in the
    mask (if any) and not behind an occluder — it is what the camera saw there, whatever its
    angle — or its centre faces the camera (``cos > min_cos`` between the outward normal and the ray to
    camera 2's centre), projects into the image, passes the depth test against the car itself
    (the z-buffer of its own mesh at that pixel, within ``self_tol``) and against the occluders
    (nearest occluder depth not more than ``occluder_margin_m`` in front of it). UVs are the
    corners' projections (clamped to the image for a triangle straddling its border): the
    texture is the image's own pixels, at the image's resolution (a marching-cubes mesh with
    one colour per vertex would be a blur).
``MIRRORED`` (1)
    not seen, but its mirror image across the car's length-height plane (``z -> -z`` in the
    object frame) passes the same test (with ``mirror_tol_m`` more depth slack, the decoded
    shape being only nearly symmetric). UVs are the projections of the mirrored corners.
    Triangles left after both tests get a second round at grazing angles (``0 < cos <=
    min_cos``), own side first.
``FILLED`` (2)
    neither: its colour solves the graph Laplace equation over shared edges with the textured
    triangles' colours as boundary values (a smooth fill from its neighbours on the surface);
    a piece of the surface without any textured triangle takes ``neutral_rgb``. Stored as 2 x 2
    texels of a palette under the image crop. Never black, always counted.

No foreign pixels (the default ``TextureConfig.selection = "clean"``, library format 2): on top
of the tests above, a triangle is seen (mirrored) only when every pixel a bilinear lookup inside
its projected (mirrored) corners reads is one of the car's own *clean* pixels
(:func:`clean_pixels`): inside its silhouette eroded by ``silhouette_rim_px`` (the outline
blends the car with what lies behind it), inside the given mask eroded the same way, and
farther than a margin from every nearer object's region (a fitted occluder mesh or label box is
not the occluder's true outline: ``max(foreign_margin_px, fy * foreign_margin_m / depth)`` px).
The fill's boundary colours are means of clean pixels only. ``selection = "legacy"`` is the
selection of format 1 (centre and corner tests only; the same GLB bytes as before).

The texture is the image crop holding every seen / mirrored UV, then the palette. With the clean
selection (``atlas_fill``), every crop texel no seen / mirrored triangle reads is replaced by a
pull-push fill of the read ones: the sampler's mipmap levels, which average 2^k x 2^k texels
when a car is drawn smaller than at its source, then hold only the car's own colours. UVs follow
trimesh's convention (origin at the texture's bottom-left, ``v`` up), which trimesh writes
to glTF's top-left convention.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from augkit.geometry import project, split_P, yaw_to_matrix
from augkit.texture.raster import Raster, rasterize, sample_bilinear, window_of

SEEN, MIRRORED, FILLED = 0, 1, 2


@dataclass(frozen=True)
class TextureConfig:
    """Thresholds of the visibility tests (defaults in code; all lengths metres)."""

    min_cos: float = 0.15
    """A triangle is seen only if the cosine between its outward normal and the ray to the camera
    exceeds this (about 81 deg): grazing triangles would smear a pixel over a long strip."""
    self_tol_m: float = 0.03
    """Depth slack of the self-occlusion test, plus ``self_tol_rel`` times the depth."""
    self_tol_rel: float = 0.01
    """Relative part of the self-occlusion slack (the z-buffer is sampled at the nearest pixel)."""
    mirror_tol_m: float = 0.08
    """Extra depth slack for the mirrored point (the decoded shape is only nearly symmetric)."""
    occluder_margin_m: float = 0.2
    """A triangle is occluded when an occluder lies more than this in front of it."""
    neutral_rgb: tuple[int, int, int] = (110, 110, 115)
    """Colour of triangles that no seen or mirrored triangle can reach (a mid-grey car paint)."""
    rim_px: int = 0
    """Legacy selection only (the clean one leaves the outline out, ``silhouette_rim_px``). If > 0, pixels this close
    to the car's visible outline (background, occluders) — which blend
    the car with its surroundings — are used only for triangles nothing else can texture. Off by
    default: on the bundled frames ``rim_px=1`` lowers the re-render PSNR at the source pose from
    37.9 to 31.6 dB (all pixels pooled; ``bench_meshes.py --rim-px 1``), the mirrored colour being
    further from the outline pixel than the blend is."""
    use_lidar: bool = True
    """Test against the scene's LIDAR (besides the other labelled objects)."""
    lidar_spread_px: tuple[int, int] = (3, 5)
    """Minimum-filter size (width, height) that closes the gaps between LIDAR points."""
    selection: str = "clean"
    """``"clean"``: a triangle is seen (or mirrored) only when every pixel its projection touches
    is one of the car's own clean pixels (:func:`clean_pixels`; no foreign pixels). ``"legacy"``:
    the texel selection of library format 1 (centre and corner tests only), kept to measure
    against (``bench/bench_texture_novel.py``)."""
    foreign_margin_px: int = 2
    """Clean selection: the region of every nearer object (an occluder nearer than the car's
    surface by ``occluder_margin_m``) is grown by at least this many pixels ..."""
    foreign_margin_m: float = 0.08
    """... and by at least this length at the occluder's depth (``fy * m / depth`` px, at most
    ``foreign_margin_max_px``): a fitted occluder mesh or label box is not the occluder's true
    outline, and its error in pixels grows as the occluder comes nearer."""
    foreign_margin_max_px: int = 12
    """Upper bound of the metric margin, px."""
    silhouette_rim_px: int = 1
    """Clean selection: the car's own silhouette (and the given mask) is eroded by this many
    pixels: the outline pixels mix the car with what lies behind it."""
    atlas_fill: bool = True
    """Clean selection only: every texel of the atlas's image part that no seen / mirrored
    triangle reads (the foreign pixels around and between the clean ones, the padding) is
    replaced by a pull-push fill of the read ones (:func:`pull_push_fill`), so that the
    sampler's coarser mipmap levels (a car drawn smaller than at its source) average only the
    car's own colours. ``False`` keeps the raw crop (to measure against)."""
    exposure_px: int = 4
    """Contamination estimate: a seen texel counts as exposed when a foreign pixel lies within
    this distance (``TexturedMesh.stats['contamination']``)."""

    @classmethod
    def legacy(cls, **kw) -> "TextureConfig":
        """The texel selection of library format 1 (before the clean-pixel rule)."""
        return cls(selection="legacy", **kw)

    def __post_init__(self):
        if not -1.0 <= self.min_cos < 1.0:
            raise ValueError(f"min_cos must be in [-1, 1), got {self.min_cos}")
        if self.selection not in ("clean", "legacy"):
            raise ValueError(f"selection must be 'clean' or 'legacy', got {self.selection!r}")
        for k in (
            "self_tol_m",
            "self_tol_rel",
            "mirror_tol_m",
            "occluder_margin_m",
            "rim_px",
            "foreign_margin_px",
            "foreign_margin_m",
            "foreign_margin_max_px",
            "silhouette_rim_px",
            "exposure_px",
        ):
            if not getattr(self, k) >= 0:
                raise ValueError(f"{k} must be >= 0, got {getattr(self, k)}")
        if len(self.neutral_rgb) != 3 or not all(0 <= c <= 255 for c in self.neutral_rgb):
            raise ValueError(f"neutral_rgb must be 3 values in [0, 255], got {self.neutral_rgb}")


@dataclass(frozen=True, eq=False)
class TexturedMesh:
    """A textured car mesh in the canonical object frame (x forward, y down, z left, metres).

    ``vertices`` (V, 3) float64; ``faces`` (F, 3) int64; ``uv`` (V, 2) float64 in [0, 1],
    origin at the texture's bottom-left (trimesh's convention); ``texture`` (Ht, Wt, 3) uint8
    RGB; ``face_source`` (F,) int8 of :data:`SEEN` / :data:`MIRRORED` / :data:`FILLED`;
    ``coverage`` the area fractions of the three (sum 1); ``crop`` (x0, y0, x1, y1) the image
    window the texture's upper part was cut from; ``stats`` what the source view says about the
    texture's quality (:func:`source_stats`: ``occluded``, ``truncation``, ``contamination``,
    ``silhouette_px``, ``seen_px``).
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    texture: np.ndarray
    face_source: np.ndarray
    coverage: dict = field(default_factory=dict)
    crop: tuple[int, int, int, int] = (0, 0, 0, 0)
    stats: dict = field(default_factory=dict)

    def to_trimesh(self):
        """A ``trimesh.Trimesh`` with a ``TextureVisuals`` (base-colour texture, no lighting terms)."""
        import trimesh
        from PIL import Image

        mat = trimesh.visual.material.PBRMaterial(
            name="car", baseColorTexture=Image.fromarray(self.texture, "RGB"), metallicFactor=0.0, roughnessFactor=1.0
        )
        vis = trimesh.visual.TextureVisuals(uv=self.uv, material=mat)
        return trimesh.Trimesh(self.vertices, self.faces, visual=vis, process=False)

    def texel_xy(self) -> np.ndarray:
        """(V, 2) float — each vertex's UV as pixel coordinates of :attr:`texture` (centres at integers)."""
        Ht, Wt = self.texture.shape[:2]
        return np.stack([self.uv[:, 0] * Wt - 0.5, (1.0 - self.uv[:, 1]) * Ht - 0.5], 1)


def object_to_camera(verts_obj: np.ndarray, box: np.ndarray) -> np.ndarray:
    """(V, 3) object frame -> rectified camera frame for the label box ``(x, y, z, h, w, l, ry)``."""
    b = np.asarray(box, dtype=np.float64)
    return np.asarray(verts_obj, dtype=np.float64) @ yaw_to_matrix(b[6]).T + b[:3]


def face_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) unit normals (right-hand rule over the corners; outward for marching-cubes meshes)."""
    t = verts[faces]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(ln > 0, ln, 1.0)


def camera_centre(P: np.ndarray) -> np.ndarray:
    """(3,) centre of the camera of a 3 x 4 projection ``P = M [I | -C]`` (rectified frame)."""
    return -split_P(P)[1]


def _visible(
    points_cam,
    normals_cam,
    cam_c,
    P2,
    image_size,
    self_raster: Raster,
    occ: np.ndarray | None,
    cfg: TextureConfig,
    extra_tol: float,
    min_cos: float,
    vis_mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Which surface points a camera pixel shows (see the module docstring); also their pixels (N, 2)."""
    W, H = image_size
    ray = cam_c - points_cam
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    front = (normals_cam * ray).sum(1) > min_cos
    uv, d = project(points_cam, P2)
    inside = (d > 0.05) & np.isfinite(uv).all(1)
    inside &= (uv[:, 0] >= -0.5) & (uv[:, 0] < W - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < H - 0.5)
    z_self = self_raster.sample(uv)
    tol = cfg.self_tol_m + cfg.self_tol_rel * d + extra_tol
    ok = front & inside & np.isfinite(z_self) & (np.abs(d - z_self) <= tol)
    if occ is not None and ok.any():
        c = np.clip(np.floor(uv[ok, 0] + 0.5).astype(np.int64), 0, W - 1)
        r = np.clip(np.floor(uv[ok, 1] + 0.5).astype(np.int64), 0, H - 1)
        ok[np.flatnonzero(ok)] = occ[r, c] > d[ok] - cfg.occluder_margin_m
    if vis_mask is not None and ok.any():
        c = np.clip(np.floor(uv[ok, 0] + 0.5).astype(np.int64), 0, W - 1)
        r = np.clip(np.floor(uv[ok, 1] + 0.5).astype(np.int64), 0, H - 1)
        ok[np.flatnonzero(ok)] = vis_mask[r, c]
    return ok, uv


def _unhidden(
    uv: np.ndarray, d: np.ndarray, occ: np.ndarray | None, vis_mask: np.ndarray | None, image_size, cfg: TextureConfig
) -> np.ndarray:
    """(N,) bool: points at pixels ``uv`` and depths ``d`` lie in the image, in ``vis_mask`` and
    not behind an occluder (nearest-pixel tests, as :func:`_visible`)."""
    W, H = image_size
    ok = np.isfinite(uv).all(1) & (d > 0.05)
    ok &= (uv[:, 0] >= -0.5) & (uv[:, 0] < W - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < H - 0.5)
    c = np.clip(np.floor(np.nan_to_num(uv[:, 0]) + 0.5).astype(np.int64), 0, W - 1)
    r = np.clip(np.floor(np.nan_to_num(uv[:, 1]) + 0.5).astype(np.int64), 0, H - 1)
    if occ is not None:
        ok &= occ[r, c] > d - cfg.occluder_margin_m
    if vis_mask is not None:
        ok &= vis_mask[r, c]
    return ok


def _inner_pixels(
    self_raster: Raster, occ: np.ndarray | None, visible_mask: np.ndarray | None, image_size, cfg: TextureConfig
) -> np.ndarray:
    """(H, W) bool: the car's visible pixels eroded by ``cfg.rim_px`` (its outline and the edges
    of what hides it left out)."""
    import cv2

    W, H = image_size
    x0, y0, x1, y1 = self_raster.window
    vis = self_raster.mask.copy()
    if occ is not None:
        vis &= ~(occ[y0:y1, x0:x1] <= self_raster.depth - cfg.occluder_margin_m)
    if visible_mask is not None:
        vis &= visible_mask[y0:y1, x0:x1]
    k = 2 * cfg.rim_px + 1
    inner = cv2.erode(vis.astype(np.uint8), np.ones((k, k), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    out = np.zeros((H, W), bool)
    out[y0:y1, x0:x1] = inner.astype(bool)
    return out


def _disk(r: int) -> np.ndarray:
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    return (x * x + y * y <= r * r + r).astype(np.uint8)


def nearer_region(self_raster: Raster, occ: np.ndarray | None, cfg: TextureConfig) -> np.ndarray:
    """(h, w) bool over the self raster's window: pixels where an occluder stands in front of the
    car — inside its silhouette nearer than its surface by ``occluder_margin_m``; outside it
    (an occluder beside the outline that the fit may have drawn too small) nearer than the
    car's nearest surface within ``foreign_margin_max_px``."""
    import cv2

    x0, y0, x1, y1 = self_raster.window
    sil = self_raster.mask
    if occ is None or not sil.any():
        return np.zeros(sil.shape, bool)
    o = occ[y0:y1, x0:x1]
    r = max(int(cfg.foreign_margin_max_px), int(cfg.foreign_margin_px), 1)
    d = np.where(sil, self_raster.depth, 1e9).astype(np.float32)
    local = cv2.erode(d, np.ones((2 * r + 1, 2 * r + 1), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=1e9)
    ref = np.where(sil, self_raster.depth, local.astype(np.float64))
    return o < ref - cfg.occluder_margin_m


def clean_pixels(
    self_raster: Raster, occ: np.ndarray | None, visible_mask: np.ndarray | None, fy: float, cfg: TextureConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The car's own clean pixels over the self raster's window, and the raw foreign ones.

    A pixel is *clean* when it lies inside the car's silhouette eroded by ``silhouette_rim_px``,
    inside the given visible mask (if any) eroded the same way, and farther than the margin
    from every nearer object's region (:func:`nearer_region`, grown per occluder pixel by
    ``max(foreign_margin_px, ceil(fy * foreign_margin_m / depth))`` px, at most
    ``foreign_margin_max_px``). *Foreign* (raw, no margins) is the complement of the
    silhouette, the nearer region and the outside of the mask.

    Returns
    -------
    clean, foreign : (h, w) bool each.
    """
    import cv2

    x0, y0, x1, y1 = self_raster.window
    sil = self_raster.mask
    near = nearer_region(self_raster, occ, cfg)
    foreign = ~sil | near
    r = int(cfg.silhouette_rim_px)
    own = sil.astype(np.uint8)
    if visible_mask is not None:
        vm = np.asarray(visible_mask[y0:y1, x0:x1], bool)
        foreign |= ~vm
        own &= vm.astype(np.uint8)
    if r > 0:
        own = cv2.erode(own, np.ones((2 * r + 1, 2 * r + 1), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    clean = own.astype(bool)
    if near.any():
        # Grow each nearer pixel by its own radius: a few dilations, one per radius in use.
        d = occ[y0:y1, x0:x1][near]
        rad = np.clip(
            np.ceil(fy * cfg.foreign_margin_m / np.maximum(d, 1e-3)),
            cfg.foreign_margin_px,
            max(cfg.foreign_margin_max_px, cfg.foreign_margin_px),
        ).astype(np.int64)
        grown = np.zeros(sil.shape, np.uint8)
        rr, cc = np.nonzero(near)
        for rv in np.unique(rad):
            seed = np.zeros(sil.shape, np.uint8)
            sel = rad == rv
            seed[rr[sel], cc[sel]] = 1
            grown |= cv2.dilate(seed, _disk(int(rv)), borderType=cv2.BORDER_CONSTANT, borderValue=0) if rv > 0 else seed
        clean &= ~grown.astype(bool)
    return clean, foreign


def footprint_clean(corners_px: np.ndarray, clean: np.ndarray, window: tuple[int, int, int, int]) -> np.ndarray:
    """(F,) bool: every pixel a triangle's texels can be read from is clean.

    ``corners_px`` (F, 3, 2) are the triangle's corners in image pixels; the pixels tested are
    its bounding box from ``floor(min)`` to ``ceil(max)`` in each axis (every pixel a bilinear
    lookup at a point of the triangle reads with a non-zero weight). A box reaching outside the
    window (or a corner that is not finite) fails.
    """
    x0, y0, x1, y1 = window
    h, w = clean.shape
    c = np.nan_to_num(np.asarray(corners_px, dtype=np.float64), nan=-1e9, posinf=-1e9, neginf=-1e9)
    lo = np.floor(c.min(1)).astype(np.int64) - (x0, y0)
    hi = np.ceil(c.max(1)).astype(np.int64) - (x0, y0)
    ok = (lo[:, 0] >= 0) & (lo[:, 1] >= 0) & (hi[:, 0] < w) & (hi[:, 1] < h)
    sat = np.zeros((h + 1, w + 1), np.int64)
    sat[1:, 1:] = np.cumsum(np.cumsum(~clean, 0), 1)
    c0, r0 = np.clip(lo[:, 0], 0, w), np.clip(lo[:, 1], 0, h)
    c1, r1 = np.clip(hi[:, 0] + 1, 0, w), np.clip(hi[:, 1] + 1, 0, h)
    bad = sat[r1, c1] - sat[r0, c1] - sat[r1, c0] + sat[r0, c0]
    return ok & (bad == 0)


def read_pixels(corners_px: np.ndarray, shape: tuple[int, int], origin: tuple[int, int]) -> np.ndarray:
    """(h, w) bool over a window at ``origin`` (x0, y0): the union of the triangles' lookup
    footprints (bounding box ``floor(min)`` .. ``ceil(max)``, the pixels :func:`footprint_clean`
    tests), clipped to the window. ``corners_px`` (F, 3, 2) image pixels."""
    h, w = shape
    if len(corners_px) == 0 or h == 0 or w == 0:
        return np.zeros((h, w), bool)
    c = np.asarray(corners_px, dtype=np.float64)
    lo = np.floor(c.min(1)).astype(np.int64) - origin
    hi = np.ceil(c.max(1)).astype(np.int64) - origin + 1
    c0, r0 = np.clip(lo[:, 0], 0, w), np.clip(lo[:, 1], 0, h)
    c1, r1 = np.clip(hi[:, 0], 0, w), np.clip(hi[:, 1], 0, h)
    diff = np.zeros((h + 1, w + 1), np.int64)
    np.add.at(diff, (r0, c0), 1)
    np.add.at(diff, (r0, c1), -1)
    np.add.at(diff, (r1, c0), -1)
    np.add.at(diff, (r1, c1), 1)
    return np.cumsum(np.cumsum(diff, 0), 1)[:h, :w] > 0


def pull_push_fill(image: np.ndarray, known: np.ndarray) -> np.ndarray:
    """(h, w, 3) float: ``image`` where ``known``, elsewhere a colour pulled from the nearest
    known pixels (pull-push, Gortler et al. 1996, "The Lumigraph", sec. 3.3).

    Pull: 2 x 2 box sums of (colour x weight, weight) down to one pixel (edges padded with zero
    weight). Push: from the coarsest level up, a pixel with no known pixel under it takes its
    parent's colour. Every output colour is a weighted mean of known colours. With no known
    pixel at all, the image is returned unchanged.
    """
    img = np.asarray(image, np.float64)
    w0 = np.asarray(known, np.float64)
    if not w0.any():
        return img.copy()
    levels = [(img * w0[..., None], w0)]
    while max(levels[-1][1].shape) > 1:
        cw, wt = levels[-1]
        h, w = wt.shape
        ph, pw = h % 2, w % 2
        cw = np.pad(cw, ((0, ph), (0, pw), (0, 0)))
        wt = np.pad(wt, ((0, ph), (0, pw)))
        cw = cw[0::2, 0::2] + cw[1::2, 0::2] + cw[0::2, 1::2] + cw[1::2, 1::2]
        wt = wt[0::2, 0::2] + wt[1::2, 0::2] + wt[0::2, 1::2] + wt[1::2, 1::2]
        levels.append((cw, wt))
    cw, wt = levels[-1]
    col = cw / np.maximum(wt, 1e-12)[..., None]
    for cw, wt in reversed(levels[:-1]):
        h, w = wt.shape
        up = np.repeat(np.repeat(col, 2, 0), 2, 1)[:h, :w]
        own = cw / np.maximum(wt, 1e-12)[..., None]
        col = np.where((wt > 0)[..., None], own, up)
    return np.where(np.asarray(known, bool)[..., None], img, col)


def source_stats(
    self_raster: Raster,
    foreign: np.ndarray,
    seen_front: np.ndarray,
    uv_front: np.ndarray,
    image_size,
    cfg: TextureConfig,
) -> dict:
    """What the source view says about a texture (the ``stats`` of :class:`TexturedMesh`).

    ``silhouette_px``: pixels of the car's silhouette in the image; ``occluded``: the fraction
    of them that are foreign (a nearer object, outside the given mask); ``truncation``: the
    fraction of the projected mesh's bounding box outside the image; ``seen_px``: pixels where
    a seen triangle is the nearest surface (the seen texels at the source view);
    ``contamination``: the fraction of those within ``exposure_px`` of a foreign pixel (the
    texels whose colour is right only if the occluders' and the car's outlines are right
    to within that distance: an estimate of how much of the texture may be someone else's).
    """
    import cv2

    W, H = image_size
    sil = self_raster.mask
    n_sil = int(sil.sum())
    occl = float((sil & foreign).sum() / n_sil) if n_sil else 1.0
    trunc = 1.0
    if len(uv_front):
        a0, b0 = uv_front.min(0)
        a1, b1 = uv_front.max(0)
        area = max(a1 - a0, 1e-9) * max(b1 - b0, 1e-9)
        inter = max(min(a1, W - 0.5) - max(a0, -0.5), 0.0) * max(min(b1, H - 0.5) - max(b0, -0.5), 0.0)
        trunc = float(np.clip(1.0 - inter / area, 0.0, 1.0))
    n_seen = int(seen_front.sum())
    cont = 0.0
    if n_seen:
        src = np.pad((~foreign).astype(np.uint8), 1, constant_values=0)
        dist = cv2.distanceTransform(src, cv2.DIST_L2, 5)[1:-1, 1:-1]
        cont = float((dist[seen_front] <= cfg.exposure_px).sum() / n_seen)
    return {
        "silhouette_px": n_sil,
        "occluded": round(occl, 6),
        "truncation": round(trunc, 6),
        "seen_px": n_seen,
        "contamination": round(cont, 6),
    }


def face_adjacency(faces: np.ndarray) -> "scipy.sparse.csr_matrix":  # noqa: F821
    """(F, F) symmetric 0/1 sparse matrix: faces that share an edge."""
    from scipy.sparse import coo_matrix

    F = len(faces)
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    fid = np.tile(np.arange(F), 3)
    key = e[:, 0] * (int(faces.max()) + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    k, f = key[order], fid[order]
    same = np.flatnonzero(k[1:] == k[:-1])
    a, b = f[same], f[same + 1]
    m = coo_matrix((np.ones(2 * len(a)), (np.r_[a, b], np.r_[b, a])), shape=(F, F)).tocsr()
    m.data[:] = 1.0
    return m


def _harmonic_fill(
    faces: np.ndarray,
    known: np.ndarray,
    image: np.ndarray,
    centre_px: np.ndarray,
    neutral_rgb,
    blurred: np.ndarray | None = None,
) -> np.ndarray:
    """(F, 3) float colours: textured faces keep their (3 x 3 blurred) centre colour, the others solve
    the graph Laplace equation over shared edges with those as boundary values."""
    import cv2
    from scipy.sparse import diags
    from scipy.sparse.csgraph import connected_components
    from scipy.sparse.linalg import splu

    F = len(faces)
    col = np.zeros((F, 3))
    col[:] = np.asarray(neutral_rgb, dtype=np.float64)
    if known.any():
        col[known] = sample_bilinear(cv2.blur(image, (3, 3)) if blurred is None else blurred, centre_px[known])
    unknown = ~known
    if not unknown.any() or not known.any():
        return col
    adj = face_adjacency(faces)
    n_comp, lab = connected_components(adj, directed=False)
    reach = np.bincount(lab, weights=known.astype(np.float64), minlength=n_comp) > 0
    u = np.flatnonzero(unknown & reach[lab])
    if len(u) == 0:
        return col
    k = np.flatnonzero(known)
    deg = np.asarray(adj.sum(1)).ravel()
    A_uu = (diags(deg[u]) - adj[u][:, u]).tocsc()
    rhs = adj[u][:, k] @ col[k]
    # One factorisation for the three channels (A_uu is the SPD Dirichlet Laplacian).
    col[u] = splu(A_uu).solve(np.ascontiguousarray(rhs))
    return np.clip(col, 0, 255)


def texture_mesh(
    verts_obj: np.ndarray,
    faces: np.ndarray,
    box: np.ndarray,
    image: np.ndarray,
    P2: np.ndarray,
    *,
    occluder_depth: np.ndarray | None = None,
    visible_mask: np.ndarray | None = None,
    cfg: TextureConfig = TextureConfig(),
) -> TexturedMesh:
    """Texture a car mesh from the image it was seen in.

    Parameters
    ----------
    verts_obj : (V, 3) float — mesh vertices in the canonical object frame, metres (already
        scaled to the label's ``l, h, w``).
    faces : (F, 3) int — triangles, wound so that normals point outwards.
    box : (7,) float — the label box ``x, y, z, h, w, l, ry`` placing the mesh in the camera frame.
    image : (H, W, 3) uint8 RGB — the frame's ``image_2``.
    P2 : (3, 4) float — projection into ``image_2``.
    occluder_depth : (H, W) float, optional — nearest depth (metres) of anything in front of the
        car (other objects, LIDAR); ``inf`` or 0 where nothing is known. See
        :mod:`augkit.texture.visibility`.
    visible_mask : (H, W) bool, optional — the car's visible pixels (an instance mask, e.g. from
        ``mask_2``); when given, a surface point is seen only where it projects into the mask.
    cfg : thresholds.

    Returns
    -------
    :class:`TexturedMesh` in the object frame. Its vertices are the input's, duplicated where a
    vertex needs more than one UV (a seen and a mirrored triangle meeting there).

    The steps: the views of the mesh and of its mirror image (:func:`_views`) -> each
    triangle's source, seen / mirrored / filled (:func:`_face_sources`, the visibility tests)
    -> the filled triangles' colours (:func:`_fill_colours`) -> the texture atlas
    (:func:`_atlas`) -> the UVs and the output mesh (:func:`_uv_mesh`).
    """
    verts_obj, faces, image, occ, visible_mask = _checked_inputs(verts_obj, faces, image, occluder_depth, visible_mask)
    H, W = image.shape[:2]
    image_size = (W, H)
    views = _views(verts_obj, faces, box, P2, image_size, cfg)
    source, centre_px, clean, foreign = _face_sources(views, faces, occ, visible_mask, P2, image_size, cfg)
    fill_rgb = _fill_colours(faces, source, centre_px, image, clean, views.self_raster.window, cfg)
    atlas = _atlas(image, views, faces, source, fill_rgb, cfg)
    new_verts, new_faces, uv = _uv_mesh(verts_obj, faces, views, source, atlas, image_size)
    raster = views.self_raster
    seen_front = raster.mask & (
        np.where(raster.mask, source[views.towards_idx[np.maximum(raster.face, 0)]], FILLED) == SEEN
    )
    stats = source_stats(raster, foreign, seen_front, views.uv_v[views.front], image_size, cfg)
    return TexturedMesh(
        new_verts, new_faces, uv, atlas.texture, source, _coverage(verts_obj, faces, source), atlas.window, stats
    )


def _checked_inputs(verts_obj, faces, image, occluder_depth, visible_mask) -> tuple:
    """:func:`texture_mesh`'s inputs as arrays, checked (ValueError naming the bad one):
    ``(verts_obj, faces, image, occ, visible_mask)``, with ``occ`` the occluder depth as float64
    and ``inf`` where nothing is known (or None)."""
    verts_obj = np.asarray(verts_obj, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    image = np.asarray(image)
    if verts_obj.ndim != 2 or verts_obj.shape[1] != 3 or not np.isfinite(verts_obj).all():
        raise ValueError(f"verts_obj must be finite (V, 3), got {verts_obj.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0 or faces.min() < 0 or faces.max() >= len(verts_obj):
        raise ValueError(f"faces must be a non-empty (F, 3) index array into {len(verts_obj)} vertices")
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    H, W = image.shape[:2]
    occ = None
    if occluder_depth is not None:
        occ = np.asarray(occluder_depth, dtype=np.float64)
        if occ.shape != (H, W):
            raise ValueError(f"occluder_depth must be the image's size {(H, W)}, got {occ.shape}")
        occ = np.where(occ > 0, occ, np.inf)
    if visible_mask is not None:
        visible_mask = np.asarray(visible_mask, dtype=bool)
        if visible_mask.shape != (H, W):
            raise ValueError(f"visible_mask must be the image's size {(H, W)}, got {visible_mask.shape}")
    return verts_obj, faces, image, occ, visible_mask


@dataclass(frozen=True, eq=False)
class _Views:
    """The mesh and its mirror image seen from camera 2 (:func:`_views`)."""

    uv_v: np.ndarray
    """(V, 2) pixels and (V,) depths of the vertices; (V, 2) pixels of the mirrored vertices."""
    d_v: np.ndarray
    uv_vm: np.ndarray
    front: np.ndarray
    """(V,) bool: vertices in front of the camera."""
    cam_c: np.ndarray
    """(3,) camera 2's centre."""
    self_raster: Raster
    """The car's own z-buffer (of its camera-facing triangles) and the indices of those triangles."""
    towards_idx: np.ndarray
    tests: tuple
    """The two visibility tests, own side first: ``(centres_cam, normals_cam, extra_tol, source)``."""
    uv_own: np.ndarray
    """(F, 2) pixels and (F,) depths of the triangles' centres."""
    d_own: np.ndarray


def _views(verts_obj, faces, box, P2, image_size, cfg: TextureConfig) -> _Views:
    """Project the mesh and its mirror image (``z -> -z`` in the object frame: the car's
    symmetry plane) and rasterise the car's own z-buffer."""
    R = yaw_to_matrix(float(box[6]))
    mirror = np.array([1.0, 1.0, -1.0])
    uv_v, d_v = project(object_to_camera(verts_obj, box), P2)
    uv_vm, _ = project(object_to_camera(verts_obj * mirror, box), P2)
    front = d_v > 0.05
    win = window_of(uv_v[front], image_size, margin=1) if front.any() else (0, 0, 0, 0)
    cam_c = camera_centre(P2)
    n_obj = face_normals(verts_obj, faces)
    c_obj = verts_obj[faces].mean(1)
    # The nearest surface of a closed mesh seen from outside is front-facing: the self z-buffer
    # needs only the triangles facing the camera (half the work).
    towards = ((n_obj @ R.T) * (cam_c - object_to_camera(c_obj, box))).sum(1) > 0
    self_raster = rasterize(uv_v, d_v, faces[towards], win)
    tests = (
        (object_to_camera(c_obj, box), n_obj @ R.T, 0.0, SEEN),
        (object_to_camera(c_obj * mirror, box), (n_obj * mirror) @ R.T, cfg.mirror_tol_m, MIRRORED),
    )
    uv_own, d_own = project(tests[0][0], P2)
    return _Views(uv_v, d_v, uv_vm, front, cam_c, self_raster, np.flatnonzero(towards), tests, uv_own, d_own)


def _face_sources(views: _Views, faces, occ, visible_mask, P2, image_size, cfg: TextureConfig) -> tuple:
    """The visibility step: each triangle's source (SEEN, MIRRORED or FILLED) and the pixel its
    colour comes from; also the car's clean and foreign pixels (:func:`clean_pixels`). Returns
    ``(source (F,) int8, centre_px (F, 2), clean, foreign)``."""
    source = np.full(len(faces), FILLED, dtype=np.int8)
    centre_px = np.zeros((len(faces), 2))
    raster = views.self_raster
    clean, foreign = clean_pixels(raster, occ, visible_mask, float(P2[1, 1]), cfg)
    if cfg.selection == "clean":
        _select_clean(views, faces, clean, source, centre_px, occ, P2, image_size, cfg)
        return source, centre_px, clean, foreign
    # Rounds, best first: pixels away from the car's visible outline (which blend the car with
    # what lies beside or in front of it), then the outline itself; within each, frontal views
    # before grazing ones, own side before the mirror side.
    masks = [visible_mask]
    if cfg.rim_px > 0:
        masks.insert(0, _inner_pixels(raster, occ, visible_mask, image_size, cfg))
    x0w, y0w, x1w, y1w = raster.window
    for vmask in masks:
        # A triangle that wins an unoccluded pixel of the car's own z-buffer is what the camera
        # saw there: it keeps its own pixels, whatever its angle (the render stage keeps the
        # source viewpoint within 10 deg, so these are the triangles that show).
        won = raster.mask.copy()
        if occ is not None:
            won &= occ[y0w:y1w, x0w:x1w] > raster.depth - cfg.occluder_margin_m
        if vmask is not None:
            won &= vmask[y0w:y1w, x0w:x1w]
        owner = np.zeros(len(faces), bool)
        owner[views.towards_idx[np.unique(raster.face[won])]] = True
        # ... provided no part of it is hidden: its centre and corners are not behind an occluder
        # and lie in the mask (a triangle straddling an occluder's edge would carry its colours).
        owner &= (source == FILLED) & _unhidden(views.uv_own, views.d_own, occ, vmask, image_size, cfg)
        owner &= _unhidden(views.uv_v, views.d_v, occ, vmask, image_size, cfg)[faces].all(1)
        source[owner] = SEEN
        centre_px[owner] = views.uv_own[owner]
        for min_cos in dict.fromkeys((cfg.min_cos, min(cfg.min_cos, 0.0))):
            for points, normals, tol, label in views.tests:
                ok, uv_c = _visible(points, normals, views.cam_c, P2, image_size, raster, occ, cfg, tol, min_cos, vmask)
                ok &= source == FILLED
                source[ok] = label
                centre_px[ok] = uv_c[ok]
    return source, centre_px, clean, foreign


def _select_clean(views: _Views, faces, clean, source, centre_px, occ, P2, image_size, cfg: TextureConfig) -> None:
    """The clean selection (into ``source`` / ``centre_px``): only the car's own clean pixels; a
    triangle is seen (mirrored) when the whole footprint of its (mirrored) corners is clean and
    it wins a clean pixel of the z-buffer or passes the visibility test (frontal, then
    grazing; own side, then the mirror side); what fails is filled."""
    raster = views.self_raster
    fp_own = footprint_clean(views.uv_v[faces], clean, raster.window)
    fp_mir = footprint_clean(views.uv_vm[faces], clean, raster.window)
    won = raster.mask & clean
    owner = np.zeros(len(faces), bool)
    owner[views.towards_idx[np.unique(raster.face[won])]] = True
    owner &= fp_own
    source[owner] = SEEN
    centre_px[owner] = views.uv_own[owner]
    for min_cos in dict.fromkeys((cfg.min_cos, min(cfg.min_cos, 0.0))):
        for (points, normals, tol, label), fp in zip(views.tests, (fp_own, fp_mir)):
            ok, uv_c = _visible(points, normals, views.cam_c, P2, image_size, raster, occ, cfg, tol, min_cos, None)
            ok &= (source == FILLED) & fp
            source[ok] = label
            centre_px[ok] = uv_c[ok]


def _fill_colours(faces, source, centre_px, image, clean, window, cfg: TextureConfig) -> np.ndarray:
    """The fill step: (F, 3) float colours; the filled triangles' by a harmonic (smooth)
    interpolation over the surface of the textured ones' (a piece of the surface with no
    textured triangle takes the neutral colour); with the clean selection its boundary colours
    are 3 x 3 means of clean pixels only."""
    blurred = None
    if cfg.selection == "clean":
        import cv2

        H, W = image.shape[:2]
        x0w, y0w, x1w, y1w = window
        cm = np.zeros((H, W), np.float32)
        cm[y0w:y1w, x0w:x1w] = clean
        num = cv2.blur(image.astype(np.float32) * cm[..., None], (3, 3))
        den = cv2.blur(cm, (3, 3))[..., None]
        blurred = np.where(den > 1e-6, num / np.maximum(den, 1e-6), image.astype(np.float32))
    return _harmonic_fill(faces, source != FILLED, image, centre_px, cfg.neutral_rgb, blurred)


@dataclass(frozen=True, eq=False)
class _Atlas:
    """The texture (:func:`_atlas`): the image crop at ``window`` ``(x0, y0, x1, y1)`` (``Hc``
    rows) and under it the palette, ``per_row`` 2 x 2 blocks a row; ``pal_idx`` the palette
    entry of each filled triangle."""

    texture: np.ndarray
    window: tuple
    Hc: int
    per_row: int
    pal_idx: np.ndarray


def _atlas(image, views: _Views, faces, source, fill_rgb, cfg: TextureConfig) -> _Atlas:
    """The atlas step: the image crop holding every UV used, then a palette of the fill colours
    (2 x 2 texels each, so that the first mipmap level keeps them)."""
    seen, mir, filled = source == SEEN, source == MIRRORED, source == FILLED
    H, W = image.shape[:2]
    used = np.concatenate([views.uv_v[faces[seen]].reshape(-1, 2), views.uv_vm[faces[mir]].reshape(-1, 2)])
    x0, y0, x1, y1 = window_of(used, (W, H), margin=1) if len(used) else (0, 0, 0, 0)
    crop = image[y0:y1, x0:x1]
    Hc, Wc = crop.shape[:2]
    q = np.clip(np.rint(fill_rgb[filled]), 0, 255).astype(np.uint8)
    palette, pal_idx = (
        np.unique(q, axis=0, return_inverse=True) if len(q) else (np.zeros((0, 3), np.uint8), np.zeros(0, np.int64))
    )
    pal_idx = pal_idx.reshape(-1)
    Wt = max(Wc + Wc % 2, 64)
    per_row = Wt // 2
    pal_rows = 2 * (-(-len(palette) // per_row))
    texture = np.empty((Hc + pal_rows, Wt, 3), np.uint8)
    texture[:] = np.asarray(cfg.neutral_rgb, np.uint8)
    texture[:Hc, :Wc] = crop
    if cfg.selection == "clean" and cfg.atlas_fill and Hc > 0:
        # No foreign texel at any mipmap level: what no seen / mirrored triangle reads (the
        # pixels around and between them, the padding on the right) takes the read ones' colours.
        read = read_pixels(np.concatenate([views.uv_v[faces[seen]], views.uv_vm[faces[mir]]]), (Hc, Wt), (x0, y0))
        texture[:Hc] = np.clip(np.rint(pull_push_fill(texture[:Hc], read)), 0, 255).astype(np.uint8)
    if len(palette):
        bi = np.arange(len(palette))
        rows, cols = Hc + 2 * (bi // per_row), 2 * (bi % per_row)
        for dy in (0, 1):
            for dx in (0, 1):
                texture[rows + dy, cols + dx] = palette
    return _Atlas(texture, (x0, y0, x1, y1), Hc, per_row, pal_idx)


def _uv_mesh(verts_obj, faces, views: _Views, source, atlas: _Atlas, image_size) -> tuple:
    """The UV step: per corner (original vertex, UV). Seen corners take their vertex's
    projection, mirrored ones the mirrored vertex's (clamped to the image: a face straddling
    its border), filled ones their palette block's centre; equal (vertex, UV) pairs share one
    output vertex. Returns ``(verts (V', 3), faces (F, 3), uv (V', 2))``."""
    W, H = image_size
    seen, mir, filled = source == SEEN, source == MIRRORED, source == FILLED
    x0, y0 = atlas.window[:2]
    Ht, Wt = atlas.texture.shape[:2]
    per_row, pal_idx = atlas.per_row, atlas.pal_idx
    lim = np.array([W - 0.5, H - 0.5])
    corner_px = np.where(seen[:, None, None], views.uv_v[faces], np.where(mir[:, None, None], views.uv_vm[faces], 0.0))
    corner_px = np.clip(np.nan_to_num(corner_px), -0.5, lim)
    if filled.any():
        fi = np.flatnonzero(filled)
        corner_px[fi] = np.stack(
            [x0 + 2 * (pal_idx % per_row) + 0.5, y0 + atlas.Hc + 2 * (pal_idx // per_row) + 0.5], 1
        )[:, None, :]
    corner_px = corner_px.reshape(-1, 2)
    code = np.repeat(source.astype(np.int64), 3)
    if filled.any():
        code[np.repeat(filled, 3)] = 2 + np.repeat(pal_idx, 3)
    key = faces.reshape(-1) * (int(code.max()) + 1) + code
    _, first, inv = np.unique(key, return_index=True, return_inverse=True)
    new_faces = inv.reshape(-1, 3)
    new_verts = verts_obj[faces.reshape(-1)[first]]
    px = corner_px[first]
    uv = np.stack([(px[:, 0] - x0 + 0.5) / Wt, 1.0 - (px[:, 1] - y0 + 0.5) / Ht], 1)
    return new_verts, new_faces, uv


def _coverage(verts_obj, faces, source) -> dict:
    """Fractions of the surface area that are seen, mirrored and filled."""
    area = 0.5 * np.linalg.norm(
        np.cross(verts_obj[faces[:, 1]] - verts_obj[faces[:, 0]], verts_obj[faces[:, 2]] - verts_obj[faces[:, 0]]),
        axis=1,
    )
    tot = area.sum()
    return {
        name: float(area[source == s].sum() / tot) if tot > 0 else 0.0
        for name, s in (("seen", SEEN), ("mirrored", MIRRORED), ("filled", FILLED))
    }
