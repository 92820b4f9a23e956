"""No foreign pixels in a texture (issue 16, item 2): a known two-coloured car behind a green
occluder whose fitted box is smaller than the occluder really is, on a white background, imaged
with anti-aliased edges (3 x 3 supersampling, so the car's outline pixels are blends with the
white behind it, as in a real camera).

The car is red in front (x > 0) and blue behind, colours far from green and from white; any
texel of the occluder or of the background shows up as a greenish or whitish rendered pixel.

Controls that fail on the old code: ``TextureConfig.legacy()`` is the texel selection of
library format 1 (byte-identical GLBs on the bundled frames), and with it the same checks find
green and white pixels (``test_legacy_selection_takes_foreign_pixels``). Run against the old
``augkit/texture/texturing.py`` itself (commit f83e0e4) the two clean tests failed the same way
(green texels from the occluder's true edge, white ones from the outline). Planted bugs that
``test_occluder_and_background_colours_stay_out`` caught: the occluder margin set to 0 px
(``foreign_margin_px=0, foreign_margin_m=0``: green) and the outline erosion left out
(``silhouette_rim_px=0``: white).
"""

import numpy as np
import pytest

from augkit.geometry import box_to_corners, project
from augkit.texture import SEEN, TextureConfig, texture_mesh
from augkit.texture.cpu_render import render_textured
from augkit.texture.raster import rasterize
from augkit.texture.texturing import object_to_camera
from augkit.texture.visibility import BOX_TRIANGLES, box_depth
from tests.texture.synthetic import P2, H, W, ellipsoid_car

RED, BLUE, GREEN, WHITE = (210, 30, 30), (30, 30, 210), (0, 255, 0), (255, 255, 255)
SS = 3  # supersampling factor of the source image


def _supersampled_P():
    # Pixel centres at integers: low-res pixel c covers high-res pixels SS*c .. SS*c + SS-1,
    # whose centre is SS*c + (SS-1)/2.
    S = np.array([[SS, 0, (SS - 1) / 2], [0, SS, (SS - 1) / 2], [0, 0, 1.0]])
    return S @ P2


def _image(V, F, box, occ_box):
    """(H, W, 3) uint8: the car (front red, rear blue) and the green occluder box over white,
    rendered at SS x SS samples per pixel and averaged."""
    Ps = _supersampled_P()
    Wh, Hh = W * SS, H * SS
    img = np.empty((Hh, Wh, 3), np.float64)
    img[:] = WHITE
    uv, d = project(object_to_camera(V, box), Ps)
    rc = rasterize(uv, d, F, (0, 0, Wh, Hh))
    m = rc.mask
    p = (rc.bary[m][:, :, None] * V[F[rc.face[m]]]).sum(1)
    img[m] = np.where((p[:, 0] > 0)[:, None], RED, BLUE)
    uo, do = project(box_to_corners(np.asarray(occ_box, np.float64)), Ps)
    ro = rasterize(uo, do, BOX_TRIANGLES, (0, 0, Wh, Hh))
    front = ro.mask & (ro.depth < rc.depth)
    img[front] = GREEN
    return np.rint(img.reshape(H, SS, W, SS, 3).mean((1, 3))).astype(np.uint8)


def _foreign(rgb: np.ndarray) -> np.ndarray:
    """Pixels with the occluder's colour in them (greenish) or the background's (whitish)."""
    c = rgb.astype(np.int64)
    greenish = c[..., 1] > np.maximum(c[..., 0], c[..., 2]) + 25
    whitish = c.min(-1) > 75
    return greenish | whitish


@pytest.fixture(scope="module")
def scene():
    V, F = ellipsoid_car(5)
    # A three-quarter view at 12 m; the occluder stands 4 m nearer and hides part of its side.
    box = np.array([0.8, 1.6, 12.0, 1.5, 1.7, 4.0, 0.6])
    occ_box = np.array([0.0, 1.6, 8.0, 1.2, 0.5, 0.5, 0.0])
    img = _image(V, F, box, occ_box)
    assert (img == GREEN).all(-1).sum() > 1500  # the occluder really stands in front of the car
    # The occluder's fitted box is 5 cm smaller on every side than the true one (about 4.5 px
    # at 8 m): what a fitted mesh or box gives, not the occluder's true outline.
    fitted = occ_box + np.array([0, -0.05, 0, -0.10, -0.10, -0.10, 0])
    occ = np.full((H, W), np.inf)
    r = box_depth(fitted, P2, (W, H))
    x0, y0, x1, y1 = r.window
    occ[y0:y1, x0:x1] = r.depth
    return V, F, box, img, occ


def _views(tm, box):
    """The textured mesh rendered at the source pose and turned by +-10 deg."""
    out = []
    for dyaw in (0.0, -np.radians(10), np.radians(10)):
        b = box.copy()
        b[6] += dyaw
        rgb, ras = render_textured(tm.vertices, tm.faces, tm.uv, tm.texture, b, P2, (W, H))
        out.append((rgb, ras.mask))
    return out


def test_occluder_and_background_colours_stay_out(scene):
    V, F, box, img, occ = scene
    tm = texture_mesh(V, F, box, img, P2, occluder_depth=occ)
    assert tm.coverage["seen"] > 0.15  # it still sees the car
    for rgb, m in _views(tm, box):
        bad = _foreign(rgb) & m
        assert bad.sum() == 0, f"{int(bad.sum())} rendered pixels carry occluder / background colour"
    # The texels themselves: every pixel a seen triangle's UVs reach is red, blue or a mix.
    x0, y0, x1, y1 = tm.crop
    crop_h = y1 - y0
    xy = tm.texel_xy()[tm.faces[tm.face_source == SEEN]].reshape(-1, 2)
    c = np.clip(np.floor(xy).astype(np.int64), 0, [tm.texture.shape[1] - 2, crop_h - 2])
    for dx in (0, 1):
        for dy in (0, 1):
            assert not _foreign(tm.texture[c[:, 1] + dy, c[:, 0] + dx][None])[0].any()


def test_legacy_selection_takes_foreign_pixels(scene):
    # The control: the old texel selection on the same scene paints both colours in.
    V, F, box, img, occ = scene
    tm = texture_mesh(V, F, box, img, P2, occluder_depth=occ, cfg=TextureConfig.legacy())
    rgb, m = _views(tm, box)[0]
    c = rgb.astype(np.int64)
    greenish = (c[..., 1] > np.maximum(c[..., 0], c[..., 2]) + 25) & m
    whitish = (c.min(-1) > 75) & m
    assert greenish.sum() > 20 and whitish.sum() > 20, (int(greenish.sum()), int(whitish.sum()))


def test_given_mask_rim_is_left_out_too(scene):
    # With an exact instance mask (no occluder depth at all) the mask alone keeps both out.
    V, F, box, img, _ = scene
    # The car's visible pixels: neither greenish nor whitish (the image's own answer).
    vis = ~_foreign(img)
    tm = texture_mesh(V, F, box, img, P2, visible_mask=vis)
    assert tm.coverage["seen"] > 0.15
    for rgb, m in _views(tm, box):
        assert (_foreign(rgb) & m).sum() == 0


def test_stats_measure_occlusion_and_contamination(scene):
    V, F, box, img, occ = scene
    tm = texture_mesh(V, F, box, img, P2, occluder_depth=occ)
    old = texture_mesh(V, F, box, img, P2, occluder_depth=occ, cfg=TextureConfig.legacy())
    free = texture_mesh(V, F, box, img, P2)
    # The occluder hides part of the silhouette; without it nothing is hidden.
    assert 0.05 < tm.stats["occluded"] < 0.6 and free.stats["occluded"] == 0.0
    assert tm.stats["truncation"] == 0.0
    # The old selection keeps texels right at the outlines: a higher contamination estimate.
    assert old.stats["contamination"] > tm.stats["contamination"] + 0.05


def test_footprint_covers_every_pixel_a_bilinear_lookup_reads():
    """footprint_clean against brute force: dense points inside random triangles, each read with
    bilinear weights (the texture sampler's rule, ``sample_bilinear``); a triangle passes only if
    no pixel read with a non-zero weight is foreign, and one that reads only clean pixels passes
    whenever its bounding box is clean. (Planted: ``ceil(max)`` -> ``floor(max)``, the last
    column / row of a lookup left untested: caught.)"""
    from augkit.texture.texturing import footprint_clean

    rng = np.random.default_rng(3)
    h, w = 40, 50
    for _ in range(300):
        corners = (
            rng.uniform([5, 5], [w - 6, h - 6], (1, 3, 2))
            if rng.random() < 0.5
            else rng.uniform(0, 1.5, (1, 3, 2)) + rng.uniform([5, 5], [w - 8, h - 8])
        )
        # Pixels read with a non-zero weight by lookups at points of the triangle.
        b = rng.dirichlet([1, 1, 1], 4000)
        p = b @ corners[0]
        x0, y0 = np.floor(p[:, 0]).astype(int), np.floor(p[:, 1]).astype(int)
        fx, fy = p[:, 0] - x0, p[:, 1] - y0
        read = np.zeros((h, w), bool)
        for dx, wx in ((0, 1 - fx), (1, fx)):
            for dy, wy in ((0, 1 - fy), (1, fy)):
                nz = wx * wy > 0
                read[y0[nz] + dy, x0[nz] + dx] = True
        # One foreign pixel among those read: the triangle must fail.
        ys, xs = np.nonzero(read)
        i = rng.integers(len(ys))
        clean = np.ones((h, w), bool)
        clean[ys[i], xs[i]] = False
        assert not footprint_clean(corners, clean, (0, 0, w, h))[0]
        # Everything clean: it passes.
        assert footprint_clean(corners, np.ones((h, w), bool), (0, 0, w, h))[0]


def _mip(texture: np.ndarray, k: int) -> np.ndarray:
    """Level ``k`` of the texture's mipmap chain: ``k`` 2 x 2 box-filter halvings (sizes floored,
    as ``glGenerateMipmap`` does for the GLB sampler's ``LINEAR_MIPMAP_LINEAR`` min filter)."""
    t = texture.astype(np.float64)
    for _ in range(k):
        h, w = max(t.shape[0] // 2, 1), max(t.shape[1] // 2, 1)
        t = t[: 2 * h, : 2 * w].reshape(h, 2, w, 2, 3).mean((1, 3)) if t.shape[0] > 1 and t.shape[1] > 1 else t
    return np.clip(np.rint(t), 0, 255).astype(np.uint8)


def _minified_foreign(tm, box):
    """Greenish pixels of the mesh drawn with mip levels 1-3 (what a car 2-8x smaller than at its
    source reads: the sampler's min filter averages 2^k x 2^k texels), and whitish / greenish
    ones among the pixels of seen and mirrored triangles; at the source pose (many pixels) and
    moved x3 along its ray (the level such a view reads, trilinear between 1 and 2)."""
    greens, others = [], []
    far = box.copy()
    far[[0, 2]] *= 3.0
    for b, levels in ((box, (1, 2, 3)), (far, (1, 2))):
        for k in levels:
            rgb, ras = render_textured(tm.vertices, tm.faces, tm.uv, _mip(tm.texture, k), b, P2, (W, H))
            m = ras.mask
            c = rgb.astype(np.int64)
            greens.append(int(((c[..., 1] > np.maximum(c[..., 0], c[..., 2]) + 25) & m).sum()))
            tex = np.zeros_like(m)
            tex[m] = tm.face_source[ras.face[m]] != 2
            others.append(int((_foreign(rgb) & tex).sum()))
    return greens, others


def test_no_foreign_colour_at_coarser_mipmap_levels(scene):
    """The atlas fill (``TextureConfig.atlas_fill``): no mip level of the texture holds the
    occluder's green or the background's white, though the crop around the car holds both.

    Fails on the code before the fill (commit 8a23292's texturing.py, or ``atlas_fill=False``):
    green at levels 1-3 and white along the car's outline texels (figures in the assertion
    message of ``test_raw_crop_bleeds_into_coarser_levels``). Planted bug caught: the fill's
    known pixels taken as the crop's non-green pixels instead of the read ones (whitish pixels
    bleed in)."""
    V, F, box, img, occ = scene
    tm = texture_mesh(V, F, box, img, P2, occluder_depth=occ)
    x0, y0, x1, y1 = tm.crop
    raw = img[y0:y1, x0:x1]
    assert _foreign(raw).sum() > 1000  # the crop itself holds green and white
    greens, others = _minified_foreign(tm, box)
    assert max(greens) == 0 and max(others) == 0, (greens, others)


def test_raw_crop_bleeds_into_coarser_levels(scene):
    # The control: the same clean texel selection with the raw crop as its atlas.
    V, F, box, img, occ = scene
    tm = texture_mesh(V, F, box, img, P2, occluder_depth=occ, cfg=TextureConfig(atlas_fill=False))
    greens, others = _minified_foreign(tm, box)
    assert max(greens) > 20 and max(others) > 20, (greens, others)


def test_legacy_keeps_the_raw_crop(scene):
    V, F, box, img, occ = scene
    tm = texture_mesh(V, F, box, img, P2, occluder_depth=occ, cfg=TextureConfig.legacy())
    x0, y0, x1, y1 = tm.crop
    assert np.array_equal(tm.texture[: y1 - y0, : x1 - x0], img[y0:y1, x0:x1])


def test_pull_push_fill_takes_the_nearest_known_colours():
    """Against a known answer: two known halves (red left, blue right, a gap between) fill the
    gap's left part red and its right part blue; known pixels are kept exactly; every output is
    a mean of known colours (no colour of the unknown pixels leaks in)."""
    from augkit.texture.texturing import pull_push_fill

    img = np.zeros((16, 32, 3))
    img[:] = GREEN
    known = np.zeros((16, 32), bool)
    img[:, :8], known[:, :8] = RED, True
    img[:, 24:], known[:, 24:] = BLUE, True
    out = pull_push_fill(img, known)
    assert np.array_equal(out[known], img[known])
    assert np.allclose(out[:, 8:12], RED) and np.allclose(out[:, 20:24], BLUE)
    assert (out[..., 1] < 31).all()  # green of unknown pixels: none (mix of red and blue has g = 30)
