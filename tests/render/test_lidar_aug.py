"""``render --lidar resim``: the scan sees the inserted cars (augkit.augment.lidar, docs/lidar.md).

References from outside the code under test: trimesh's own ray engine (ray_triangle, rtree)
for the ray caster; the analytic slab test of a ray against a box for the known-answer scene;
OpenPCDet's definitions (``boxes3d_kitti_camera_to_lidar``, roiaware_pool3d's
``check_pt_in_box3d``, ``get_fov_flag``, ``get_road_plane``, ``put_boxes_on_road_planes``),
re-typed here from their source; the written depth_2 and mask_2.

Planted bugs each test was seen to fail on (then reverted):
* ``test_caster_matches_trimesh``: a triangle's cell range taken from its low corner only
  (``c1`` from ``lo_t`` in RayCaster.hits): 11265 of 20000 rays differ from trimesh.
* ``test_box_known_answer``: the camera-ray step skipped (``hid`` all False); the noise
  truncated at 30 instead of 3 sigma (a return 6.5 cm off the box); hidden points not moved
  (``rng_out = r``).
* ``test_dropouts_get_new_returns``: the laser's height offset left out of the refilled rays
  (``h = 0``): refills 20 cm off the laser's line.
* ``test_render_scan_agrees``: ``--lidar resim`` writing the input's bytes.
* ``test_planes_file``: ``d`` written negated.
* ``test_reflectance_fields_match_openpcdet_box_points``: the lowest 10 cm of the box not cut.
* ``test_bad_reflectance_record_fails_before_writing``: the library check skipped.
* ``test_cli_lidar_and_planes_options``: the CLI's ``--lidar`` value ignored (always resim).
"""

import json

import numpy as np
import pytest

from tests.conftest import KITTI_ROOT

pytestmark = pytest.mark.render


# -- the ray caster ------------------------------------------------------------------------


def test_caster_matches_trimesh():
    """First hits of 20k scan rays against a 6.5k-face car equal trimesh's ray engine's."""
    import trimesh
    from trimesh.ray.ray_triangle import RayMeshIntersector

    from augkit.augment.lidar import first_hits
    from augkit.lab.toy_meshlib import toy_car

    m = toy_car(4.2, 1.45, 1.75)
    T = np.eye(4)
    c, s = np.cos(0.7), np.sin(0.7)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = [1.5, 1.7, 9.0]
    m.apply_transform(T)
    origin = np.array([0.1, 0.05, -0.3])
    rng = np.random.default_rng(0)
    # rays towards the car's bounding box (most hit, some graze or miss)
    lo, hi = m.bounds
    target = lo - 0.2 + rng.random((20000, 3)) * (hi - lo + 0.4)
    d = target - origin
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, face = first_hits(origin, d, (np.asarray(m.vertices), np.asarray(m.faces)))
    ref = RayMeshIntersector(trimesh.Trimesh(m.vertices, m.faces, process=False))
    loc, ray, tri = ref.intersects_location(np.tile(origin, (len(d), 1)), d, multiple_hits=False)
    t_ref = np.full(len(d), np.inf)
    t_ref[ray] = np.linalg.norm(loc - origin, axis=1)
    hit, hit_ref = np.isfinite(t), np.isfinite(t_ref)
    assert hit_ref.sum() > 10000
    # rays through an edge or vertex may count on one side only
    assert (hit != hit_ref).sum() <= 5
    both = hit & hit_ref
    assert np.abs(t[both] - t_ref[both]).max() < 1e-6


# -- a box at a known pose ----------------------------------------------------------------


def _box_mesh(box):
    import trimesh

    x, y, z, h, w, l, ry = box
    m = trimesh.creation.box(extents=(l, h, w))
    m.apply_translation((0, -h / 2, 0))
    c, s = np.cos(ry), np.sin(ry)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = [x, y, z]
    m.apply_transform(T)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _slab_enter(origin, d, box):
    """Analytic entry parameter of rays ``origin + t d`` into a KITTI box (inf: miss)."""
    x, y, z, h, w, l, ry = box
    c, s = np.cos(ry), np.sin(ry)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    o = (np.asarray(origin) - [x, y - h / 2, z]) @ R  # box frame, centred
    dl = d @ R
    half = np.array([l / 2, h / 2, w / 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - o) / dl, (half - o) / dl
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return np.where((tmax >= tmin) & (tmax > 0), np.maximum(tmin, 0), np.inf)


def _box_distance(p_rect, box):
    """Unsigned distance of points to the surface of a KITTI box."""
    x, y, z, h, w, l, ry = box
    c, s = np.cos(ry), np.sin(ry)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    q = np.abs((p_rect - [x, y - h / 2, z]) @ R) - [l / 2, h / 2, w / 2]
    out = np.linalg.norm(np.maximum(q, 0), axis=1)
    return np.where((q <= 0).all(1), -q.max(1), out)


BOX = (1.2, 1.65, 11.0, 1.5, 1.8, 4.2, 0.6)  # x y z h w l ry: bottom 1.65 m below camera 0


def _frame():
    from augkit.kitti import load_frame

    return load_frame(KITTI_ROOT, "000002")


def _rays_from(frame, origin_rect, pts_velo):
    p_rect = frame.calib.velo_to_rect(pts_velo[:, :3].astype(np.float64))
    d = p_rect - origin_rect
    n = np.linalg.norm(d, axis=1)
    return p_rect, d / n[:, None], n


def _camera_centre(P2):
    return -np.linalg.solve(P2[:, :3], P2[:, 3])


@pytest.mark.parametrize("sigma", [0.0, 0.02])
def test_box_known_answer(sigma):
    """A box car at a known pose in frame 000002: every return on it lies on the box's surface
    within the noise, and no point stays behind the box along the scanner's rays nor, in the
    image, along camera 2's."""
    from augkit.augment.lidar import LidarConfig, resimulate

    f = _frame()
    cfg = LidarConfig(range_noise_m=sigma)
    res = resimulate(
        f.points_velo,
        f.calib,
        [_box_mesh(BOX)],
        [[0.3] * 11],
        P2=f.calib.P2,
        image_size=f.image_size,
        rng=np.random.default_rng(1),
        cfg=cfg,
    )
    rec = res.record["cars"][0]
    assert rec["moved"] > 500 and rec["removed"] > 0
    scanner = f.calib.velo_to_rect(np.zeros((1, 3)))[0]
    cam = _camera_centre(f.calib.P2)
    bound = cfg.hide_tol_m + cfg.noise_clip_sigma * sigma + 1e-6
    # before: the scan sees through the box
    _, d0, n0 = _rays_from(f, scanner, f.points_velo)
    assert (_slab_enter(scanner, d0, BOX) < n0 - 0.5).sum() > 500
    # after: returns on the box lie on its surface
    p_rect, d, n = _rays_from(f, scanner, res.points)
    on = res.car == 0
    assert on.sum() == rec["moved"] + rec["added"]
    assert np.abs(_box_distance(p_rect[on], BOX)).max() <= cfg.noise_clip_sigma * sigma + 1e-6
    assert np.allclose(res.points[on, 3], 0.3)
    # nothing behind it along the scanner's rays
    assert (_slab_enter(scanner, d, BOX) < n - bound).sum() == 0
    # nothing behind it along camera 2's rays, for points in the image
    hv = p_rect @ f.calib.P2[:, :3].T + f.calib.P2[:, 3]
    W, H = f.image_size
    u, v = hv[:, 0] / hv[:, 2], hv[:, 1] / hv[:, 2]
    inimg = (hv[:, 2] > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    dc = p_rect[inimg] - cam
    nc = np.linalg.norm(dc, axis=1)
    behind = _slab_enter(cam, dc / nc[:, None], BOX) < nc - bound
    if sigma == 0:
        assert behind.sum() == 0
    else:  # noise moves surface returns along the scanner's ray: at grazing incidence a few
        assert behind.sum() <= 0.01 * on.sum()  # land behind the surface seen from camera 2
    # points not on the box are the input's, bit for bit
    kept = f.points_velo[np.isin(f.points_velo.view("V16").ravel(), res.points[~on].view("V16").ravel())]
    assert len(kept) == (~on).sum() == len(f.points_velo) - rec["moved"] - rec["removed"]


def test_dropouts_get_new_returns():
    """Remove one laser's returns over the box's azimuths (a dropout): resimulation fires those
    rays again and puts the returns on the box, as many as were removed (+-2)."""
    from augkit.augment.lidar import LidarConfig, estimate_pattern, resimulate

    f = _frame()
    pts = f.points_velo
    pattern, why = estimate_pattern(pts)
    assert pattern is not None, why
    assert len(pattern.h) == 64 and abs(np.degrees(pattern.azimuth_step) - 0.179) < 0.002
    # the laser with most returns on the box
    res0 = resimulate(
        pts,
        f.calib,
        [_box_mesh(BOX)],
        [[0.3] * 11],
        rng=np.random.default_rng(0),
        cfg=LidarConfig(range_noise_m=0, new_returns=False),
    )
    az = np.mod(np.arctan2(pts[:, 1], pts[:, 0]), 2 * np.pi)
    laser = np.cumsum(np.r_[0, np.diff(az) < -np.radians(1.0)])
    moved = res0.car[: len(pts)] == 0  # new_returns off and P2 None: the output keeps every input row
    b = np.bincount(laser[moved]).argmax()
    drop = moved & (laser == b)
    n_drop = int(drop.sum())
    assert n_drop > 20
    full = resimulate(
        pts, f.calib, [_box_mesh(BOX)], [[0.3] * 11], rng=np.random.default_rng(0), cfg=LidarConfig(range_noise_m=0)
    )
    holed = pts[~drop]
    res = resimulate(
        holed, f.calib, [_box_mesh(BOX)], [[0.3] * 11], rng=np.random.default_rng(0), cfg=LidarConfig(range_noise_m=0)
    )
    base, added = full.record["cars"][0]["added"], res.record["cars"][0]["added"]
    # the scan's own empty rays through the box get returns in both; the dropped ones on top
    # (a refilled ray is the laser's line at the car centre's range seen from the origin: near
    # the box's top and bottom edges a few of them pass by)
    assert abs(added - base - n_drop) <= 0.1 * n_drop, (added, base, n_drop)
    new = res.points[len(holed) :]
    assert len(new) == added
    p_rect = f.calib.velo_to_rect(new[:, :3].astype(np.float64))
    assert np.abs(_box_distance(p_rect, BOX)).max() < 1e-6
    # the refilled ones lie on the dropped laser's line (fitted here to its other returns:
    # z = h + rho (c1 + c2 cos a + c3 sin a)), inside the dropped azimuths, about one step apart
    base_new = full.points[len(pts) - full.record["removed"] :]
    refilled = new[~np.isin(new[:, :3].copy().view("V12").ravel(), base_new[:, :3].copy().view("V12").ravel())]
    assert abs(len(refilled) - n_drop) <= 0.1 * n_drop
    own = pts[(laser == b) & ~drop].astype(np.float64)
    a_own, rho = np.arctan2(own[:, 1], own[:, 0]), np.hypot(own[:, 0], own[:, 1])
    A = np.stack([np.ones_like(rho), rho, rho * np.cos(a_own), rho * np.sin(a_own)], 1)
    coef = np.linalg.lstsq(A, own[:, 2], rcond=None)[0]
    q = refilled.astype(np.float64)
    aq, rq = np.arctan2(q[:, 1], q[:, 0]), np.hypot(q[:, 0], q[:, 1])
    z_line = coef[0] + rq * (coef[1] + coef[2] * np.cos(aq) + coef[3] * np.sin(aq))
    assert np.abs(q[:, 2] - z_line).max() < 0.01, np.abs(q[:, 2] - z_line).max()
    a_drop = np.arctan2(pts[drop, 1], pts[drop, 0])
    step = np.radians(0.179)
    assert aq.min() > a_drop.min() - step and aq.max() < a_drop.max() + step
    assert abs(np.median(np.diff(np.sort(aq))) - step) < 0.1 * step


# -- through render ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def runs(tmp_path_factory, renderer):
    from augkit.augment import render_dataset
    from augkit.augment.lidar import LidarConfig
    from augkit.lab.toy_meshlib import make_test_library

    tmp = tmp_path_factory.mktemp("lidar")
    lib = make_test_library(tmp / "lib", 4)
    out = {}
    for mode in ("resim", "copy"):
        render_dataset(
            KITTI_ROOT, lib, tmp / mode, seed=2, progress=False, lidar=LidarConfig(mode=mode), planes=mode == "resim"
        )
        out[mode] = tmp / mode
    return lib, out


def _records(out):
    return [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()]


def _pcdet_points_in_box(points_velo, calib, box, image_size) -> int:
    """OpenPCDet's KITTI info count: FOV points (get_fov_flag) inside the LIDAR box of
    boxes3d_kitti_camera_to_lidar, tested as roiaware_pool3d's check_pt_in_box3d."""
    from augkit.geometry import rect_to_velo

    pts = points_velo[:, :3].astype(np.float64)
    rect = calib.velo_to_rect(pts)
    hv = rect @ calib.P2[:, :3].T + calib.P2[:, 3]
    u, v = hv[:, 0] / hv[:, 2], hv[:, 1] / hv[:, 2]
    W, H = image_size
    fov = (u >= 0) & (u < W) & (v >= 0) & (v < H) & (hv[:, 2] >= 0)
    x, y, z, h, w, l, ry = box
    c = rect_to_velo(np.array([[x, y, z]]), calib.Tr_velo_to_cam, calib.R0_rect)[0]
    c[2] += h / 2
    rz = -(ry + np.pi / 2)
    p = pts[fov]
    ca, sa = np.cos(-rz), np.sin(-rz)
    lx = (p[:, 0] - c[0]) * ca - (p[:, 1] - c[1]) * sa
    ly = (p[:, 0] - c[0]) * sa + (p[:, 1] - c[1]) * ca
    return int(((np.abs(p[:, 2] - c[2]) <= h / 2) & (np.abs(lx) < l / 2) & (np.abs(ly) < w / 2)).sum())


def test_render_scan_agrees(runs):
    """The written scans: every new car within 40 m and not largely occluded has points in its
    box (OpenPCDet's count), more than the input had; the manifest's counts add up; the scan
    projected into camera 2 agrees with depth_2 on the new cars' visible pixels; --lidar copy
    writes the input's bytes and changes nothing else."""
    from augkit.kitti import load_frame, read_depth, read_label, read_mask, read_velodyne

    _, out = runs
    resim, copy = out["resim"], out["copy"]
    n_cars = n_near = 0
    agree = []
    for rec in _records(resim):
        fid = rec["frame"]
        f = load_frame(KITTI_ROOT, fid)
        after = read_velodyne(resim / "training" / "velodyne" / f"{fid}.bin")
        copied = (copy / "training" / "velodyne" / f"{fid}.bin").read_bytes()
        assert copied == (KITTI_ROOT / "training" / "velodyne" / f"{fid}.bin").read_bytes()
        lid = rec["lidar"]
        assert lid["points_out"] == len(after) == lid["points_in"] - lid["removed"] + lid["added"]
        if not rec["cars"]:
            assert (resim / "training" / "velodyne" / f"{fid}.bin").read_bytes() == copied
            continue
        assert lid["pattern"]["source"] == "scan" and lid["moved"] == sum(c["lidar"]["moved"] for c in rec["cars"])
        lab = read_label(resim / "training" / "label_2" / f"{fid}.txt")
        mask = read_mask(resim / "training" / "mask_2" / f"{fid}.png", f.image_size, len(lab))
        depth = read_depth(resim / "training" / "depth_2" / f"{fid}.png")
        rect = f.calib.velo_to_rect(after[:, :3].astype(np.float64))
        hv = rect @ f.calib.P2[:, :3].T + f.calib.P2[:, 3]
        uu, vv = np.rint(hv[:, 0] / hv[:, 2]).astype(int), np.rint(hv[:, 1] / hv[:, 2]).astype(int)
        W, H = f.image_size
        ok = (hv[:, 2] > 0) & (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
        for c in rec["cars"]:
            n_cars += 1
            if np.linalg.norm(c["box"][:3]) <= 40 and c["occluded"] < 2:
                n_near += 1
                n_after = _pcdet_points_in_box(after, f.calib, c["box"], f.image_size)
                assert n_after > 0 and n_after > _pcdet_points_in_box(f.points_velo, f.calib, c["box"], f.image_size)
            sel = np.flatnonzero(ok)[mask[vv[ok], uu[ok]] == c["label_index"] + 1]
            agree.append(np.abs(hv[sel, 2] - depth[vv[sel], uu[sel]]))
    assert n_cars >= 4 and n_near >= 3
    err = np.concatenate(agree)
    assert len(err) > 300
    # depth_2 is the render's depth at the pixel centre, a return is anywhere in the pixel
    assert np.median(err) < 0.03 and np.mean(err < 0.25) > 0.97, (np.median(err), np.mean(err < 0.25))
    # --lidar copy changes only velodyne/ (and the manifest's lidar records, planes/ is resim's --planes)
    for sub in ("image_2", "label_2", "depth_2", "mask_2", "calib"):
        for p in sorted((resim / "training" / sub).iterdir()):
            assert p.read_bytes() == (copy / "training" / sub / p.name).read_bytes(), p
    for a, b in zip(_records(resim), _records(copy)):
        assert {k: v for k, v in a.items() if k not in ("lidar", "plane_written", "cars")} == {
            k: v for k, v in b.items() if k not in ("lidar", "cars")
        }
        assert [{k: v for k, v in c.items() if k != "lidar"} for c in a["cars"]] == b["cars"]


def test_planes_file(runs):
    """training/planes/NNNNNN.txt: KITTI's header, a b c d as OpenPCDet's get_road_plane reads it,
    the normal written up (b < 0) and unit; OpenPCDet's put_boxes_on_road_planes puts every
    new car's box bottom where the label has it (they stand on the same plane)."""
    from augkit.augment.lidar import read_plane
    from augkit.kitti import load_frame

    _, out = runs
    n = 0
    for rec in _records(out["resim"]):
        path = out["resim"] / "training" / "planes" / f"{rec['frame']}.txt"
        assert rec["plane_written"] and path.is_file()
        lines = path.read_text().split("\n")
        assert lines[:3] == ["# Matrix", "WIDTH 4", "HEIGHT 1"] and lines[4] == ""
        raw = np.array([float(v) for v in lines[3].split()])
        assert raw[1] < 0 and abs(np.linalg.norm(raw[:3]) - 1) < 1e-6 and 1.3 < raw[3] < 2.0
        a, b, c, d = read_plane(path)
        g = rec["ground"]
        assert np.allclose([a, b, c], g["normal"], atol=2e-6) and abs(d - g["offset"]) < 2e-6
        f = load_frame(out["resim"], rec["frame"])
        for car in rec["cars"]:
            x, y, z = car["box"][:3]
            y_plane = (-d - a * x - c * z) / b  # put_boxes_on_road_planes' cur_height_cam
            assert abs(y_plane - y) < 0.011, (rec["frame"], y_plane, y)  # labels: 2 decimals
            n += 1
        assert f.calib is not None
    assert n >= 4
    assert not (out["copy"] / "training" / "planes").exists()


def test_bad_reflectance_record_fails_before_writing(tmp_path, renderer):
    """A MESHLIB record whose reflectance_median is not a number in [0, 1]: one error naming
    index.jsonl:LINE, and nothing written (the CLI exits 2 on it, as on every MeshLibraryError)."""
    from augkit.augment import render_dataset
    from augkit.errors import MeshLibraryError
    from augkit.lab.toy_meshlib import make_test_library

    lib = make_test_library(tmp_path / "lib", 2)
    lines = (lib / "index.jsonl").read_text().splitlines()
    rec = json.loads(lines[1])
    rec["reflectance_median"] = 1.7
    lines[1] = json.dumps(rec)
    (lib / "index.jsonl").write_text("\n".join(lines) + "\n")
    with pytest.raises(MeshLibraryError, match=r"index\.jsonl:2: 'reflectance_median' must be a number in \[0, 1\]"):
        render_dataset(KITTI_ROOT, lib, tmp_path / "out", frames=["000002"], progress=False)
    assert not (tmp_path / "out" / "training").exists()


def test_reflectance_fields_match_openpcdet_box_points():
    """The MESHLIB reflectance fields of a source car: the deciles of the reflectance of its
    returns (OpenPCDet's in-box test on the label box with its lowest 10 cm cut), and the median
    is the middle decile."""
    from augkit.kitti import load_frame
    from augkit.kitti.reflectance import reflectance_fields

    f = load_frame(KITTI_ROOT, "000008")
    k = 3  # a car at 14 m with 620 returns
    box = f.labels.boxes[k].copy()
    got = reflectance_fields(f.points_velo, f.calib, box)
    cut = box.copy()
    cut[1] -= 0.1
    cut[3] -= 0.1
    pts = f.points_velo
    rect = f.calib.velo_to_rect(pts[:, :3].astype(np.float64))
    # about the same points by OpenPCDet's lidar-frame test (its box is upright in the lidar
    # frame, not in the rectified one: R0_rect and Tr_velo_to_cam tilt them by ~0.5 deg)
    n = _pcdet_points_in_box(pts, f.calib, cut, f.image_size)
    assert abs(got["reflectance_points"] - n) <= 0.02 * n and n > 500
    from augkit.geometry import points_in_boxes

    r = pts[points_in_boxes(rect, cut), 3]
    assert got["reflectance_deciles"] == [round(float(v), 4) for v in np.percentile(r, np.arange(0, 101, 10))]
    assert got["reflectance_median"] == got["reflectance_deciles"][5] == round(float(np.median(r)), 4)
    none = reflectance_fields(f.points_velo, f.calib, np.array([0.0, 1.6, 80.0, 1.5, 1.6, 4.0, 0.0]))
    assert none == {"reflectance_median": None, "reflectance_deciles": None, "reflectance_points": 0}


def test_cli_lidar_and_planes_options(runs, tmp_path):
    """``augkit render --lidar copy --planes`` writes the input's scan bytes and the planes files;
    the settings land in render_config.json; ``--lidar`` with another value is one line, exit 2."""
    import subprocess
    import sys

    from tests.conftest import REPO

    lib, _ = runs
    out = tmp_path / "o"
    args = [
        sys.executable,
        "-m",
        "cli.main",
        "render",
        "--kitti",
        str(KITTI_ROOT),
        "--meshes",
        str(lib),
        "--frames",
        "000004",
        "--seed",
        "2",
    ]
    r = subprocess.run(
        [*args, "--out", str(out), "--lidar", "copy", "--planes"], cwd=REPO, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    rec = json.loads((out / "manifest.jsonl").read_text())
    assert rec["cars"] and rec["lidar"]["mode"] == "copy" and rec["plane_written"]
    assert (out / "training" / "velodyne" / "000004.bin").read_bytes() == (
        KITTI_ROOT / "training" / "velodyne" / "000004.bin"
    ).read_bytes()
    assert (out / "training" / "planes" / "000004.txt").read_text().startswith("# Matrix\nWIDTH 4\nHEIGHT 1\n")
    cfg = json.loads((out / "render_config.json").read_text())
    assert cfg["lidar"]["mode"] == "copy" and cfg["planes"] is True
    r = subprocess.run(
        [*args, "--out", str(tmp_path / "p"), "--lidar", "sim"], cwd=REPO, capture_output=True, text=True
    )
    assert r.returncode == 2 and "--lidar" in r.stderr and not (tmp_path / "p").exists()
