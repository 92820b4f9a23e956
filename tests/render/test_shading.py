"""Contact shadow, light gain, edge sharpness and KITTI's box convention (issue 16, items 4-6).

Real renders through augkit.render on the bundled frames, the test library's cars; references
from outside the code under test: a Gaussian-blurred step's known sigma, a projection written
out here from P2 and the label's parameters, the input image's own pixels.

Planted bugs each test was run against (and failed on), then reverted:

* ``test_shadow_darkens_the_road_under_the_car``: the shadow's sign flipped (``1 + s a`` in
  ``apply_shadows``); the strength forced to 0;
* ``test_pixels_outside_masks_change_only_in_recorded_regions``: the shadow window recorded
  4 rows short (``win[0].stop - 4``);
* ``test_shadow_and_edge_respect_a_real_car_in_front``: the occluder test skipped in
  ``shadow_occupancy``; the soft edge allowed everywhere (``_behind_cars`` all True: the car
  6 m behind 000008's black car bleeds onto it);
* ``test_gain_and_blur_bounded_and_recorded``, ``test_light_gain_known_answers``:
  ``light_gain`` without its ``np.clip``; ``apply_gains`` scaling every car's pixels by
  each car's gain (``vis > 0`` for ``vis == k``);
* ``test_edge_spread_known_sigma``: the contrast window 5 x 5 instead of the table's 7;
* ``test_blur_reaches_the_target_spread``: ``EDGE_KAPPA`` 0.4 instead of 1;
* ``test_contact_ratio_known_answer``: the car strip one row longer;
* ``test_default_label_boxes_are_projected_3d_boxes``: new cars written with their mask box
  (the projected branch skipped); a hidden real car's box shrunk as in mask mode.
"""

import json

import numpy as np
import pytest

from tests.conftest import KITTI_ROOT
from tests.render.conftest import shading_regions

pytestmark = pytest.mark.render

OFF = dict(shadow="none", light_match=False, sharpness_match=False)


@pytest.fixture(scope="module")
def meshlib(tmp_path_factory):
    """The test library with its records' sources moved onto real labelled cars of the bundled
    frames (the meshes stay the toy cars; what light matching reads is the source box)."""
    from augkit.lab.toy_meshlib import make_test_library

    d = make_test_library(tmp_path_factory.mktemp("shading_lib"), 4)
    from augkit.kitti import load_frame

    sources = [("000008", 4), ("000002", 1), ("000004", 0), ("000008", 5)]
    lines = []
    for line, (fid, k) in zip((d / "index.jsonl").read_text().splitlines(), sources):
        rec = json.loads(line)
        f = load_frame(KITTI_ROOT, fid)
        rec.update(frame=fid, label_index=k, box=[round(float(v), 2) for v in f.labels.boxes[k]])
        lines.append(json.dumps(rec))
    (d / "index.jsonl").write_text("\n".join(lines) + "\n")
    return d


#: Cars placed by hand on the bundled frames' roads, (x, z, allocentric yaw): near and far, in
#: the open and behind real cars (000008: 6 m behind its black car 2). Hand-placed, so the
#: tests do not depend on the placement sampler.
SPOTS = {
    "000001": [(-3.0, 20.0, 0.3), (2.0, 30.0, -1.2)],
    "000002": [(-1.0, 15.0, 0.3), (2.0, 24.0, 1.5)],
    "000004": [(-3.0, 16.0, 0.3), (1.0, 25.0, 2.0)],
    "000008": [(5.72, 10.03, 0.3), (-1.5, 25.0, 1.2)],
}


def _augment(fid, spots, renderer, meshlib, **shading):
    """augment_frame of bundled frame ``fid`` with the test cars at ``spots`` (library mesh i % 4)."""
    from augkit.augment import AugmentConfig, Augmenter, FrameInputs, augment_frame
    from augkit.augment.dataset import frame_rng, scene_depth_of
    from augkit.augment.meshlib import MeshLibrary
    from augkit.augment.shading import ShadingConfig
    from augkit.kitti import load_frame
    from augkit.placement import fit_ground_plane, make_placement

    f = load_frame(KITTI_ROOT, fid)
    lib = MeshLibrary(meshlib)
    depth, src = scene_depth_of(f, None)
    g = fit_ground_plane(f.calib.velo_to_rect(f.points_velo), rng=np.random.default_rng(0))
    ps = [make_placement(lib.choice(i % 4), x, z, a, g, f.calib.P2, f.image_size) for i, (x, z, a) in enumerate(spots)]
    renderer.resize(*f.image_size)
    res = augment_frame(
        FrameInputs(f, depth, src),
        Augmenter(AugmentConfig(shading=ShadingConfig(**shading)), lib, renderer),
        rng=frame_rng(0, fid),
        placements=ps,
    )
    return f, res


@pytest.fixture(scope="module")
def reference(meshlib, renderer):
    """``(input frame, AugmentedFrame)`` with the defaults (shadow, gain, blur on; --bbox2d
    projected) for every frame of :data:`SPOTS`."""
    return [_augment(fid, spots, renderer, meshlib) for fid, spots in SPOTS.items()]


def _one_car(fid, x, z, renderer, meshlib, **shading):
    return _augment(fid, [(x, z, 0.3)], renderer, meshlib, **shading)


def _luma(img):
    return img.astype(np.float64) @ [0.299, 0.587, 0.114]


def test_shadow_darkens_the_road_under_the_car(meshlib, renderer):
    """A car on the open road of 000002: with the shadow, the road pixels just under and
    around it are darker than the same pixels of the input (and than the road beside the
    shadow); with --shadow none, not one pixel outside the car's mask and soft edge changes."""
    f, on = _one_car("000002", -1.0, 15.0, renderer, meshlib)
    _, none = _one_car("000002", -1.0, 15.0, renderer, meshlib, shadow="none")
    _, off = _one_car("000002", -1.0, 15.0, renderer, meshlib, **OFF)
    car = on.record["cars"][0]
    sh = car["shading"]
    m = on.mask == car["label_index"] + 1
    assert sh["shadow_strength"] > 0.3 and sh["shadow_px"] > 500, sh
    x1, y1, x2, y2 = sh["shadow_window"]
    win = np.zeros(m.shape, bool)
    win[y1:y2, x1:x2] = True
    import cv2

    r = sh["edge_reach_px"]
    near = cv2.dilate(m.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
    road = win & ~near & (np.abs(_luma(on.image) - _luma(f.image)) >= 1)
    # the changed road (beyond the car's soft edge) is darker than it was, by a clear margin
    assert road.sum() > 500
    assert (_luma(on.image)[road] <= _luma(f.image)[road] + 0.5).all()
    assert _luma(on.image)[road].mean() < 0.8 * _luma(f.image)[road].mean()
    # the strip under the box bottom against the road beside the shadow (the contact statistic
    # of augkit.augment.shading, the one bench_realism reports): lower with the shadow
    from augkit.augment.shading import contact_ratio, luma

    b = np.array(car["bbox"])
    assert contact_ratio(luma(on.image), b) < contact_ratio(luma(none.image), b) - 0.1
    # --shadow none: outside the mask only the soft edge's reach may change
    assert "shadow_strength" not in none.record["cars"][0]["shading"]
    assert (none.image[~near] == f.image[~near]).all()
    # every step off: no pixel outside the mask changes (the old output)
    assert (off.image[~m] == f.image[~m]).all() and "shading" not in off.record["cars"][0]
    # and labels, depth, masks are the same with and without shading
    assert on.label_text == off.label_text
    assert np.array_equal(on.mask, off.mask) and np.array_equal(on.depth, off.depth)


def test_pixels_outside_masks_change_only_in_recorded_regions(reference):
    """On every frame: a pixel outside the new cars' masks differs from the input only inside
    a recorded shadow window or within a car's recorded soft-edge reach of its mask, and no
    more pixels changed than the recorded counts say."""
    n = 0
    for f, res in reference:
        rec, mask = res.record, res.mask
        n_in = len(f.labels)
        cars = mask > n_in
        allowed = shading_regions(rec["cars"], mask)
        changed = (res.image != f.image).any(-1) & ~cars
        assert not (changed & ~allowed).any(), (rec["frame"], int((changed & ~allowed).sum()))
        total = sum(c["shading"]["shadow_px"] + c["shading"]["edge_px_outside"] for c in rec["cars"])
        assert 0 < changed.sum() <= total  # (overlapping regions may count a pixel twice)
        n += 1
    assert n == len(SPOTS)


def test_shadow_and_edge_respect_a_real_car_in_front(meshlib, renderer):
    """A car 6 m behind the black real car 2 of 000008: its shadow and soft edge reach the real
    car's box in the image, but not one pixel of the real car (where its box hides the road
    at the shadow's depth) changes; the shadow is drawn on the open road beside it."""
    from augkit.augment.composite import box_entry_depth, rect_slices
    from augkit.kitti import load_frame

    f = load_frame(KITTI_ROOT, "000008")
    f, res = _one_car("000008", 5.72, 10.03, renderer, meshlib)
    k = 2
    rs, cs = rect_slices(f.labels.bbox[k], f.image_size)
    vs, us = np.mgrid[rs, cs]
    inside = np.isfinite(box_entry_depth(f.labels.boxes[k], us.ravel(), vs.ravel(), f.calib.P2)).reshape(vs.shape)
    sh = res.record["cars"][0]["shading"]
    x1, y1, x2, y2 = sh["shadow_window"]
    win = np.zeros(f.image.shape[:2], bool)
    win[y1:y2, x1:x2] = True
    assert (win[rs, cs] & inside).sum() > 200  # the shadow's window overlaps the real car
    assert (res.image[rs, cs][inside] == f.image[rs, cs][inside]).all()
    assert sh["shadow_px"] > 100


def test_gain_and_blur_bounded_and_recorded(reference):
    """Every car records its gain, the road brightness it came from, its blur; the luma gain
    lies within the bounds and each channel within the colour bound of it; sources that are
    bundled frames are found there."""
    from augkit.augment.shading import LUMA, ShadingConfig

    cfg = ShadingConfig()
    lo, hi = cfg.gain_bounds
    n_src = 0
    for f, res in reference:
        rec = res.record
        assert rec["shading"]["contact_source"] in ("real cars", "default")
        for c in rec["cars"]:
            sh = c["shading"]
            g = np.array(sh["gain"])
            if sh["gain_source"] == "none":
                assert (g == 1).all()
                continue
            n_src += 1
            assert sh["gain_source"] == "source frame" and sh["road_rgb_source"] and sh["road_rgb_target"]
            gl = float(g @ LUMA)
            assert lo - 0.06 <= gl <= hi + 0.06, g  # (the colour factors move the luma a little)
            base = (np.array(sh["road_rgb_target"]) @ LUMA / (np.array(sh["road_rgb_source"]) @ LUMA)) ** 0.5
            rel = g / np.clip(base, lo, hi)
            assert (np.abs(rel - 1) <= cfg.colour_bound + 1e-3).all(), (g, base)
            assert 0 <= sh["blur_sigma_px"] <= cfg.max_blur_px
            assert 0 <= sh["shadow_strength"] <= cfg.max_shadow_strength
    assert n_src >= 4


def test_light_gain_known_answers():
    from augkit.augment.shading import ShadingConfig, light_gain

    cfg = ShadingConfig()
    assert np.allclose(light_gain([100, 100, 100], [100, 100, 100], cfg), 1.0)
    assert np.allclose(light_gain([121, 121, 121], [100, 100, 100], cfg), 1.1)  # sqrt(1.21)
    assert np.allclose(light_gain([400, 400, 400], [100, 100, 100], cfg), 1.33)  # sqrt(4) = 2, bounded
    assert np.allclose(light_gain([10, 10, 10], [100, 100, 100], cfg), 0.75)
    g = light_gain([200, 100, 100], [100, 100, 100], cfg)  # a red cast: bounded to +5 %
    assert g[0] / g[1] == pytest.approx(1.05 / 0.95, rel=1e-6)
    assert np.allclose(light_gain(None, [1, 2, 3], cfg), 1.0)
    # apply_gains scales exactly the car's pixels, as rint(pixel x gain) would
    from augkit.augment.shading import apply_gains

    rng = np.random.default_rng(0)
    col = rng.integers(0, 256, (50, 60, 3), dtype=np.uint8)
    vis = np.zeros((50, 60), np.int32)
    vis[10:40, 5:50] = 1
    vis[20:30, 20:30] = 2
    g = np.array([0.91, 1.07, 1.3])
    out = apply_gains(
        col, vis, {1: g, 2: np.ones(3)}, {1: (slice(10, 40), slice(5, 50)), 2: (slice(20, 30), slice(20, 30))}
    )
    ref = col.copy()
    sel = vis == 1
    ref[sel] = np.clip(np.rint(col[sel].astype(np.float32) * g.astype(np.float32)), 0, 255).astype(np.uint8)
    assert np.array_equal(out, ref)


def test_edge_spread_known_sigma():
    """edge_spread of straight step edges blurred by a Gaussian of known sigma (written here
    with math.erf, at 0, 10 and 30 degrees and two sub-pixel positions) is that sigma within
    10 % for 0.6-1.5 px (the range of KITTI's and the cars' edges); a step sharper than the
    pixel grid reads the table's floor 0.25; a flat image has no edge."""
    from math import erf, sqrt

    from augkit.augment.shading import edge_spread

    yy, xx = np.mgrid[:80, :80].astype(np.float64)
    Phi = np.vectorize(lambda v: 0.5 * (1 + erf(v / sqrt(2))))
    for ang in (0, 10, 30):
        for ph in (0.0, 0.3):
            a = np.deg2rad(ang)
            d = (xx - 40 - ph) * np.cos(a) + (yy - 40.1) * np.sin(a)
            for s in (0.6, 1.0, 1.5):
                img = (50 + 150 * Phi(d / s)).astype(np.float32)
                assert edge_spread(img, min_edges=5) == pytest.approx(s, rel=0.1), (ang, ph, s)
    step = np.zeros((40, 40), np.float32)
    step[:, 20:] = 200
    assert edge_spread(step, min_edges=5) == pytest.approx(0.25)
    assert edge_spread(np.full((40, 40), 7, np.float32)) is None


def test_blur_reaches_the_target_spread():
    """blur_sigma + blend_blurred bring a composited car's border spread to the target (± 0.08
    px) from the unblurred 3 x 3 soft edge, and leave pixels with alpha 1 as they were."""
    from augkit.augment.composite import blend_window
    from augkit.augment.shading import ShadingConfig, blend_blurred, blur_sigma, border_band, edge_spread, luma

    H, W = 160, 240
    yy, xx = np.mgrid[:H, :W]
    mask = (yy - 80) ** 2 / 50**2 + (xx - 120) ** 2 / 90**2 < 1
    bg = np.full((H, W, 3), 90, np.uint8)
    color = np.zeros((H, W, 3), np.uint8)
    color[mask] = 200
    win = (slice(0, H), slice(0, W))
    first = blend_window(bg, color, mask, win)
    band = border_band(mask)
    before = edge_spread(luma(first), band)
    for target in (0.9, 1.1, 1.3):
        s = blur_sigma(target, before, ShadingConfig())
        out, counts = blend_blurred(first.copy(), bg, color, mask, {1: win}, s, np.ones((H, W), bool))
        assert edge_spread(luma(out), band) == pytest.approx(target, rel=0.08), (target, s)
        inner = ~(np.abs(np.hypot((yy - 80) / 50, (xx - 120) / 90) - 1) < 0.2)
        assert (out[inner & mask] == first[inner & mask]).all()
        assert counts[1] == ((out != bg).any(-1) & ~mask).sum() > 0  # the edge reaches outside the mask
    assert blur_sigma(0.9, 1.0, ShadingConfig()) == 0.0 and blur_sigma(9.0, 0.8, ShadingConfig()) == 1.5


def test_contact_ratio_known_answer():
    from augkit.augment.shading import contact_ratio, contact_strips

    lum = np.full((300, 400), 150.0, np.float32)
    b = (100.0, 100.0, 300.0, 200.0)  # h 100: car strip rows 190-200, road strip 205-215
    (rc, cc), (rr, cr) = contact_strips(b, (400, 300))
    assert (rc.start, rc.stop, rr.start, rr.stop, cc.start, cc.stop) == (190, 201, 205, 216, 150, 251)
    lum[rc, cc] = 60.0
    assert contact_ratio(lum, b) == pytest.approx(0.4)
    assert contact_ratio(lum, (100.0, 100.0, 300.0, 290.0)) is None  # the road strip leaves the image


def test_default_label_boxes_are_projected_3d_boxes(reference):
    """With the defaults, every new Car line's 2D box is its 3D box projected with P2 and
    clipped to the image (computed here from the label's own numbers), and real objects keep
    their 2D box tokens as written (only their occlusion may change)."""
    n = 0
    for f, res in reference:
        P2 = f.calib.P2
        W, H = f.image_size
        lines = res.label_text.splitlines()
        src_lines = f.path("label_2").read_text().splitlines()
        for k, line in enumerate(src_lines):
            t, u = lines[k].split(), line.split()
            assert t[:2] == u[:2] and t[3:] == u[3:], (f.frame_id, k)
        for c in res.record["cars"]:
            t = lines[c["label_index"]].split()
            x1, y1, x2, y2, h, w, l, x, y, z, ry = (float(v) for v in t[4:15])
            pts = []
            for sx in (-0.5, 0.5):
                for sz in (-0.5, 0.5):
                    for dy in (0.0, -h):
                        ox, oz = sx * l, sz * w
                        # R_y(ry) (ox, 0, oz) = (cos ox + sin oz, 0, -sin ox + cos oz)
                        pts.append(
                            [x + np.cos(ry) * ox + np.sin(ry) * oz, y + dy, z - np.sin(ry) * ox + np.cos(ry) * oz, 1.0]
                        )
            q = np.array(pts) @ np.asarray(P2).T
            assert (q[:, 2] > 0.1).all()
            u, v = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
            ref = [max(u.min(), 0), max(v.min(), 0), min(u.max(), W - 1), min(v.max(), H - 1)]
            assert np.abs(np.array([x1, y1, x2, y2]) - ref).max() <= 0.005 + 1e-9, (f.frame_id, t, ref)
            n += 1
    assert n == sum(len(v) for v in SPOTS.values())
    assert any(u["label_index"] < len(f.labels) for f, res in reference for u in res.record["updated_labels"])
