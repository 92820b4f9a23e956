"""The scan's support of a footprint (augkit.placement.support) on the bundled KITTI frames.

Real walls: frame 000002 is a street between walls about 4 m left and right of the camera,
frame 000000 looks at a wall about 14 m ahead (the scans' returns above the road; see
docs/placement.md). Planted changes are made to a real scan (a wall of returns, a patch the
scanner returned nothing from).

Planted bugs each test was run against and failed on, then reverted:
``shadowed`` / ``evaluate`` comparing ``r < first obstacle`` (sign flip): the wall tests;
``count_ground`` slicing the returns by the box's x instead of its z: the open-road, far-footprint
and patch tests; a constant expected density (``expected_density`` returning the 10 m ring's
value everywhere): test_far_road_is_supported_where_a_constant_density_would_not;
``check_placement`` skipping the support test: test_check_placement_returns_the_reason; the
Poisson allowance dropped (every footprint below 0.35 rejected): test_real_vehicles_stand_where_the_test_accepts;
the ring area without the 1/2 of a sector, and ``count_ground``'s length and width swapped:
test_uniform_road_known_answer.
"""

import numpy as np
import pytest

from augkit.placement import PlacementConfig, check_placement, fit_ground_plane, make_placement
from augkit.placement.support import SupportMap, image_fov_deg, scanner_origin
from tests.placement.conftest import empty_scene_checks


def _scene(f, points=None):
    p = f.calib.velo_to_rect(f.points_velo) if points is None else points
    lb = f.labels.boxes[f.labels.type != "DontCare"]
    g = fit_ground_plane(f.calib.velo_to_rect(f.points_velo), rng=np.random.default_rng(0), exclude_boxes=lb)
    return SupportMap(p, g, scanner_origin(f.calib), image_fov_deg(f.calib.P2, f.image_size), labelled_boxes=lb), g, p


def _box(g, x, z, ry=-np.pi / 2):
    return np.array([x, float(g.y_at(x, z)), z, 1.5, 1.7, 4.2, ry])


@pytest.mark.parametrize("fid,x,z", [("000002", 0.0, 20.0), ("000004", 0.0, 25.0), ("000004", 3.0, 12.0)])
def test_open_road_is_supported(frames, fid, x, z):
    sm, g, _ = _scene(frames[fid])
    fig = sm.evaluate(_box(g, x, z))
    assert sm.reason(fig) == "", fig
    assert fig["observed"] == 1.0 and fig["support"] >= 0.6, fig


@pytest.mark.parametrize("fid,x,z", [("000002", 8.0, 20.0), ("000002", -9.0, 25.0), ("000000", 0.0, 25.0)])
def test_footprint_behind_a_real_wall_is_rejected(frames, fid, x, z):
    sm, g, p = _scene(frames[fid])
    fig = sm.evaluate(_box(g, x, z))
    why = sm.reason(fig)
    assert why.startswith("behind an obstacle"), (why, fig)
    # the obstacle is real: scan returns standing on the road, nearer than the footprint
    r_box = np.hypot(x - sm.origin[0], z - sm.origin[1])
    assert fig["first_obstacle_m"] < r_box - 1.0
    d = np.hypot(p[:, 0] - sm.origin[0], p[:, 2] - sm.origin[1])
    az = np.arctan2(p[:, 0] - sm.origin[0], p[:, 2] - sm.origin[1])
    ray = np.abs(az - np.arctan2(x - sm.origin[0], z - sm.origin[1])) < np.radians(1.0)
    h = g.height_of(p)
    assert ((d < r_box - 1.0) & ray & (h > 0.5) & (h < 2.5)).sum() >= 10


def test_planted_wall_rejects_what_it_hides(frames):
    f = frames["000004"]
    sm, g, p = _scene(f)
    box = _box(g, 0.0, 25.0)
    assert sm.reason(sm.evaluate(box)) == ""
    # a wall 3 m wide at 18 m across the road, returns every 5 cm from 0.3 to 2 m above it;
    # what it hides (returns beyond it within its azimuth span) is taken out, as a scanner would
    o = sm.origin
    xs, hs = np.meshgrid(np.arange(-1.5, 1.5, 0.05), np.arange(0.3, 2.0, 0.05))
    zs = np.full(xs.size, 18.0)
    wall = np.stack([xs.ravel(), g.y_at(xs.ravel(), zs) - hs.ravel(), zs], 1)
    az = np.arctan2(p[:, 0] - o[0], p[:, 2] - o[1])
    span = np.arctan2(np.array([-1.5, 1.5]) - o[0], 18.0 - o[1])
    hidden = (az > span[0]) & (az < span[1]) & (np.hypot(p[:, 0] - o[0], p[:, 2] - o[1]) > 18.3)
    planted, _, _ = _scene(f, np.concatenate([p[~hidden], wall]))
    fig = planted.evaluate(box)
    why = planted.reason(fig)
    assert why.startswith("behind an obstacle") and 17.5 < fig["first_obstacle_m"] < 18.5, (why, fig)
    # in front of the wall the road is still supported
    assert planted.reason(planted.evaluate(_box(g, 0.0, 12.0))) == ""


def test_patch_the_scan_never_saw_is_rejected(frames):
    f = frames["000004"]
    sm, g, p = _scene(f)
    box = _box(g, 0.0, 25.0)
    before = sm.evaluate(box)
    assert sm.reason(before) == "" and before["ground_returns"] >= 10
    # the scanner returned nothing from a 8 m x 8 m patch (no return: wet asphalt, a hole in the scan)
    gone = (np.abs(p[:, 0]) < 4.0) & (np.abs(p[:, 2] - 25.0) < 4.0)
    holed, _, _ = _scene(f, p[~gone])
    fig = holed.evaluate(box)
    why = holed.reason(fig)
    assert fig["ground_returns"] == 0 and why.startswith("ground support 0.00"), (why, fig)


def test_far_road_is_supported_where_a_constant_density_would_not(frames):
    sm, g, _ = _scene(frames["000004"])
    near, far = sm.evaluate(_box(g, 0.0, 10.0)), sm.evaluate(_box(g, 0.0, 40.0))
    assert sm.reason(near) == "" and sm.reason(far) == "", (near, far)
    # far rings are sparse: the same free road returns far less at 40 m than at 10 m ...
    assert far["ground_returns"] < 0.1 * near["ground_returns"], (near, far)
    # ... and the expected density falls with range about as r^-3 (beam geometry of a
    # rotating scanner: ring spacing ~ r^2 / h, spacing along a ring ~ r), between r^-2 and r^-4
    d = sm.expected_density(np.array([10.0, 20.0, 40.0]))
    for a, b in ((0, 1), (1, 2)):
        slope = np.log(d[b] / d[a]) / np.log(2.0)
        assert -4.0 < slope < -2.0, d


def test_check_placement_returns_the_reason(frames):
    from augkit.placement import MeshChoice

    f = frames["000002"]
    sm, g, _ = _scene(f)
    cfg = PlacementConfig()
    mesh = MeshChoice(0, "m.glb", np.array([4.2, 1.5, 1.7]), -1.57)
    kw = empty_scene_checks(f, cfg)
    behind = make_placement(mesh, 8.0, 20.0, -1.57 - np.arctan2(8.0, 20.0) + np.pi, g, f.calib.P2, f.image_size)
    assert check_placement(behind, **kw) == ""  # every other test passes it ...
    assert check_placement(behind, support=sm, **kw).startswith("behind an obstacle")  # ... the support test not
    free = make_placement(mesh, 0.0, 20.0, -1.57, g, f.calib.P2, f.image_size)
    assert check_placement(free, support=sm, **kw) == ""


def test_frame_without_scan_records_that_support_was_not_tested(tmp_path):
    """--ground-height on a frame without velodyne: no scan to test against; recorded as such
    (and the cars of a frame with a scan carry their support figures)."""
    import json

    from augkit.augment import AugmentConfig, render_dataset
    from augkit.lab.toy_meshlib import make_test_library
    from tests.conftest import KITTI_PARTIAL, KITTI_ROOT

    lib = make_test_library(tmp_path / "lib", 4, alphas=(-2.0, -1.4, 1.4, 2.0))
    render_dataset(KITTI_PARTIAL, lib, tmp_path / "p", cfg=AugmentConfig(ground_height=1.65), seed=0, progress=False)
    rec = json.loads((tmp_path / "p" / "manifest.jsonl").read_text())
    assert rec["placement"]["support"] == "not tested: no velodyne scan"
    assert rec["cars"] and all(c["support"] is None for c in rec["cars"])
    render_dataset(KITTI_ROOT, lib, tmp_path / "s", seed=0, frames=["000004"], progress=False)
    rec = json.loads((tmp_path / "s" / "manifest.jsonl").read_text())
    assert rec["placement"]["support"] == "scan" and rec["cars"]
    for c in rec["cars"]:
        s = c["support"]
        assert s["observed"] >= 0.8 and (s["support"] is None or s["support"] >= 0.35), s


def test_real_vehicles_stand_where_the_test_accepts(frames):
    """Where the labelled vehicles of the bundled frames stand (their own returns count as a
    labelled object's, not as an obstacle) the test accepts 10 of 11; the one it rejects is
    000008's car 3.7 m ahead, truncated, over ground below that scan's field of view (no
    returns nearer than ~5 m). Far ones pass on chance-level counts (000004's car at 54 m: 1
    return where 4 are expected, P = 0.09)."""
    ok, rejected = 0, []
    for fid in ("000001", "000002", "000004", "000008"):
        f = frames[fid]
        sm, _, _ = _scene(f)
        for k in np.flatnonzero(np.isin(f.labels.type, ["Car", "Van", "Truck"])):
            why = sm.reason(sm.evaluate(f.labels.boxes[k]))
            ok += why == ""
            if why:
                rejected.append((fid, k, why))
    assert ok == 10 and [(r[0], r[1]) for r in rejected] == [("000008", 0)], rejected


def test_poisson_cdf_is_scipys():
    from scipy.stats import poisson

    from augkit.placement.support import poisson_cdf

    for n, m in [(0, 3.0), (1, 4.0), (2, 16.5), (7, 5.2), (0, 0.0), (30, 12.0)]:
        assert abs(poisson_cdf(n, m) - poisson.cdf(n, m)) < 1e-12


def test_uniform_road_known_answer():
    """A synthetic scan with a known answer: road returns on a 10 cm grid (100 per m^2
    everywhere) over a level plane. Every ring's density is 100 / m^2 (to the grid's edge
    effects, 1 %), every footprint's support is 1 (3 %: a 10 cm grid in a rectangle) whatever its yaw, and its road
    count
    is what ``augkit.geometry.points_in_boxes`` (an independent test) finds in the grown box.
    A ring area without the 1/2 of a sector's area, and the count's length and width swapped,
    each fail it (planted, then reverted)."""
    from augkit.geometry import points_in_boxes
    from augkit.placement import GroundPlane

    xs, zs = np.meshgrid(np.arange(-40, 40, 0.1), np.arange(1, 69, 0.1))
    pts = np.stack([xs.ravel(), np.full(xs.size, 1.65), zs.ravel()], 1)
    g = GroundPlane((0.0, -1.0, 0.0), 1.65, "height")
    sm = SupportMap(pts, g, np.array([0.0, 0.0, -0.27]), (-40.0, 41.0))
    assert np.allclose(sm.ring_density, 100.0, rtol=0.01), sm.ring_density
    rng = np.random.default_rng(0)
    for _ in range(100):
        box = np.array(
            [
                rng.uniform(-8, 8),
                1.65,
                rng.uniform(6, 44),
                1.5,
                rng.uniform(1.5, 2.0),
                rng.uniform(3.5, 5.0),
                rng.uniform(-np.pi, np.pi),
            ]
        )
        fig = sm.evaluate(box)
        assert fig["observed"] == 1.0 and abs(fig["support"] - 1.0) < 0.03, (box, fig)  # grid aliasing: 1.4 %
        grown = box + np.array([0, 1.0, 0, 1.5, 1.0, 1.0, 0])  # 0.5 m on every side, tall enough
        assert fig["ground_returns"] == int(points_in_boxes(pts, grown).sum()), box
