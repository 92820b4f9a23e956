"""The new cars' label tokens against KITTI's definitions, computed here from the rendered
layers (mask_2, depth_2) and the written 3D tokens -- not through the functions that wrote
them -- on the bundled frames, for both 2D box conventions (replaces a test that scored the
label lines against themselves: 100 AP by construction).

KITTI object devkit (readme.txt) definitions used:
  truncated  "from 0 (non-truncated) to 1 (truncated), where truncated refers to the object
             leaving image boundaries": here 1 - (area of the projected 3D box clipped to
             the image) / (its unclipped area), the 8 corners projected with P2 in this file;
  occluded   0 fully visible, 1 partly occluded, 2 largely occluded: here the hidden share
             of the car's full silhouette (rendered alone, at its recorded pose), <= 5 %
             -> 0, <= 50 % -> 1, else 2 (the README's thresholds);
  alpha      observation angle, ry - atan2(x, z), wrapped to [-pi, pi];
  bbox       left, top, right, bottom: the visible mask's pixel extent (``--bbox2d mask``,
             pixel outer edges) or the projected 3D box clipped to the image (``projected``).
depth_2 of a new car's pixel back-projects into its written 3D box; elsewhere depth_2 is the
input's completed scan unchanged, and within 3 cm (median) of the nearest LIDAR point's depth
at each point's pixel (projected in this file).

Planted bugs these tests catch (each run once through a pytest plugin that patches
augkit.augment.frame, then dropped): alpha written as ry + atan2(x, z) (sign flip: car 1 of
the first frame -1.55 vs -0.85); truncation of the unclipped box only (0 for the border
car, 0.03 expected); the occluded level never raised (level 0 for a car 76 % hidden); the
mask box's right edge one pixel out (off by one); the projected box's top edge one pixel off.
"""

import numpy as np
import pytest

from tests.conftest import KITTI_ROOT
from tests.render.conftest import new_cars

pytestmark = pytest.mark.render


@pytest.fixture(scope="module")
def meshlib(tmp_path_factory):
    from augkit.lab.toy_meshlib import make_test_library

    return make_test_library(tmp_path_factory.mktemp("meshlib"), 4)


@pytest.fixture(scope="module", params=["mask", "projected"])
def run(request, tmp_path_factory, meshlib, renderer):
    from augkit.augment import AugmentConfig, render_dataset

    out = tmp_path_factory.mktemp(f"ref_{request.param}") / "out"
    # the options passed explicitly: a default that changes does not change what is tested
    s = render_dataset(
        KITTI_ROOT, meshlib, out, seed=3, cfg=AugmentConfig(bbox2d=request.param, num_cars=6), progress=False
    )
    assert s.complete and s.n_cars >= 6
    return request.param, out


def _corners(box):
    """The 8 corners of a KITTI box (x, y, z bottom centre; h, w, l; ry about the camera y axis)."""
    x, y, z, h, w, l, ry = box
    xs = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * l / 2
    ys = np.array([0, 0, 0, 0, -1, -1, -1, -1]) * h
    zs = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * w / 2
    c, s = np.cos(ry), np.sin(ry)
    return np.stack([c * xs + s * zs + x, ys + y, -s * xs + c * zs + z], 1)


def _projected_box(box, P, W, H):
    X = np.c_[_corners(box), np.ones(8)] @ P.T
    u, v = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]
    raw = np.array([u.min(), v.min(), u.max(), v.max()])
    clip = np.array([max(raw[0], 0), max(raw[1], 0), min(raw[2], W - 1), min(raw[3], H - 1)])
    return raw, clip


def _level(frac):
    return 0 if frac <= 0.05 else 1 if frac <= 0.5 else 2


def test_new_car_tokens_follow_kittis_definitions(run, meshlib, renderer):
    from augkit.augment.meshlib import MeshLibrary

    mode, out = run
    lib = MeshLibrary(meshlib)
    n = n_trunc = n_occ = 0
    for rec, f, lab, mask, _ in new_cars(out):
        W, H = f.image_size
        P2 = f.calib.P2
        renderer.resize(W, H)
        n_new = len(rec["cars"])
        for j in range(len(lab) - n_new, len(lab)):
            car = next(c for c in rec["cars"] if c["label_index"] == j)
            box = lab.boxes[j]
            # alpha
            a = box[6] - np.arctan2(box[0], box[2])
            a = (a + np.pi) % (2 * np.pi) - np.pi
            d = abs(lab.alpha[j] - a)
            assert min(d, 2 * np.pi - d) <= 0.011, (j, lab.alpha[j], a)
            # truncation
            raw, clip = _projected_box(box, P2, W, H)
            area = lambda b: max(b[2] - b[0], 0) * max(b[3] - b[1], 0)  # noqa: E731
            trunc = 1 - area(clip) / area(raw)
            assert lab.truncated[j] == pytest.approx(trunc, abs=0.011), (j, lab.truncated[j], trunc)
            n_trunc += trunc > 0.02
            # occlusion: visible pixels (mask_2) / the car's full silhouette rendered alone
            vis = mask == j + 1
            T = np.eye(4)
            T[:3] = np.array(car["T_cam_from_obj"])
            full = renderer.render([(lib.mesh(car["mesh_index"]), T)], P2).instance == 1
            assert vis.sum() > 0 and (vis & ~full).sum() <= 0.01 * full.sum()  # visible is part of the silhouette
            frac = 1 - vis.sum() / full.sum()
            if min(abs(frac - 0.05), abs(frac - 0.5)) > 0.01:  # not on a threshold (pose rounding)
                assert lab.occluded[j] == _level(frac), (j, lab.occluded[j], frac)
            n_occ += frac > 0.06
            # 2D box
            if mode == "mask":
                ys, xs = np.nonzero(vis)
                want = np.array(
                    [
                        max(xs.min() - 0.5, 0),
                        max(ys.min() - 0.5, 0),
                        min(xs.max() + 0.5, W - 1),
                        min(ys.max() + 0.5, H - 1),
                    ]
                )
                assert np.abs(lab.bbox[j] - want).max() <= 0.0051, (j, lab.bbox[j], want)
            else:
                assert np.abs(lab.bbox[j] - clip).max() <= 0.011, (j, lab.bbox[j], clip)
                ys, xs = np.nonzero(vis)
                assert lab.bbox[j][0] <= xs.min() + 0.51 and lab.bbox[j][2] >= xs.max() - 0.51
            n += 1
    assert n >= 6 and n_trunc >= 1 and n_occ >= 1, (n, n_trunc, n_occ)  # measured 7, 2, 3


def test_depth_2_of_new_cars_lies_in_their_box_and_elsewhere_is_the_scan(run):
    mode, out = run
    if mode != "mask":
        pytest.skip("depth_2 does not depend on the 2D box convention (checked once)")
    n_car = n_scan = 0
    for rec, f, lab, mask, depth in new_cars(out):
        W, H = f.image_size
        P2 = f.calib.P2
        K, t = P2[:, :3], P2[:, 3]
        n_new = len(rec["cars"])
        new = mask > len(lab) - n_new
        # new cars: every pixel's depth back-projects into the car's written 3D box (grown 5 cm)
        for j in range(len(lab) - n_new, len(lab)):
            vs, us = np.nonzero(mask == j + 1)
            dd = depth[vs, us].astype(np.float64)
            assert (dd > 0).all()
            X = (np.linalg.solve(K, np.stack([us * dd, vs * dd, dd])) - np.linalg.solve(K, t)[:, None]).T
            x, y, z, h, w, l, ry = lab.boxes[j]
            c, s = np.cos(ry), np.sin(ry)
            lx = c * (X[:, 0] - x) - s * (X[:, 2] - z)
            lz = s * (X[:, 0] - x) + c * (X[:, 2] - z)
            inside = (
                (np.abs(lx) <= l / 2 + 0.05)
                & (np.abs(lz) <= w / 2 + 0.05)
                & (X[:, 1] <= y + 0.05)
                & (X[:, 1] >= y - h - 0.05)
            )
            assert inside.mean() > 0.99, (j, inside.mean())
            n_car += len(vs)
        # elsewhere: the input's depth, untouched -- the scan completed by augkit.depth (its own
        # tests hold it to IP-Basic), written and read back as a KITTI depth PNG ...
        from augkit.depth import complete_depth
        from augkit.kitti import load_frame, read_depth, write_depth

        src = load_frame(KITTI_ROOT, rec["frame"])  # the input scan (the output's may hold new cars' points)
        write_depth(out / "_in.png", complete_depth(src.calib.velo_to_rect(src.points_velo), P2, f.image_size))
        assert np.array_equal(depth[~new], read_depth(out / "_in.png")[~new])
        (out / "_in.png").unlink()
        # ... and near the scan's own depth at each LIDAR point's pixel (projected here with
        # R0_rect Tr_velo_to_cam and P2; pixel centres at integers; the nearest point wins)
        v = src.points_velo[:, :3]
        Xc = (f.calib.R0_rect @ (f.calib.Tr_velo_to_cam @ np.c_[v, np.ones(len(v))].T)).T
        uvw = np.c_[Xc, np.ones(len(Xc))] @ P2.T
        uvw = uvw[uvw[:, 2] > 0.5]
        u = np.round(uvw[:, 0] / uvw[:, 2]).astype(int)
        vv = np.round(uvw[:, 1] / uvw[:, 2]).astype(int)
        ok = (u >= 0) & (u < W) & (vv >= 0) & (vv < H)
        near = np.full((H, W), np.inf)
        np.minimum.at(near, (vv[ok], u[ok]), uvw[ok, 2])
        px = np.isfinite(near) & ~new
        err = np.abs(depth[px] - near[px])
        assert np.median(err) < 0.03 and (err < 0.5).mean() > 0.9, (np.median(err), (err < 0.5).mean())
        n_scan += int(px.sum())
    assert n_car > 1000 and n_scan > 10000
