"""Training samples: exact horizontal flips, resizing, depth supervision, bad input."""

import dataclasses
import shutil

import numpy as np
import pytest

from augkit.depth import sparse_depth
from augkit.errors import KittiFormatError
from augkit.geometry import box_to_corners, corners_to_box2d, project, quat_to_matrix
from augkit.train import data as D
from augkit.train.config import cpu_smoke
from augkit.train.lifting import box_to_allo_targets


def test_flip_is_exact_on_a_bundled_frame(frames):
    f = frames["000008"]  # six cars, some truncated at both image borders
    W, H = f.image_size
    P2f = D.flip_calib_P2(f.calib.P2, W)
    lab = f.labels.select(f.labels.type == "Car")
    flab = D.flip_labels(lab, f.calib.P2, W)
    flipped_image = f.image[:, ::-1]
    # 1. The flipped labels' 3D boxes, projected with the flipped camera, land on the flipped
    #    objects: every projected corner is the mirror (u -> W - 1 - u) of the original one.
    # A mirror swaps the car's left and right: corner i of the flipped box is corner
    # i ^ 1 of the original (0 <-> 1, 2 <-> 3, ...; the order diagram of conventions.py).
    uv, z = project(box_to_corners(lab.boxes)[:, [1, 0, 3, 2, 5, 4, 7, 6]].reshape(-1, 3), f.calib.P2)
    uvf, zf = project(box_to_corners(flab.boxes).reshape(-1, 3), P2f)
    np.testing.assert_allclose(zf, z, atol=1e-9)
    np.testing.assert_allclose(uvf[:, 0], W - 1 - uv[:, 0], atol=1e-6)
    np.testing.assert_allclose(uvf[:, 1], uv[:, 1], atol=1e-6)
    # ... and their 2D boxes are the flipped label boxes (within KITTI's rounding of the labels).
    b2 = corners_to_box2d(box_to_corners(flab.boxes), P2f, (W, H))[0]
    b2o = corners_to_box2d(box_to_corners(lab.boxes), f.calib.P2, (W, H))[0]
    np.testing.assert_allclose(b2[:, [0, 2]], W - 1 - b2o[:, [2, 0]], atol=1e-6)
    np.testing.assert_allclose(flab.bbox[:, [0, 2]], W - 1 - lab.bbox[:, [2, 0]])
    # 2. The pixels under a flipped car are the car's pixels mirrored.
    for b in flab.bbox.astype(int):
        x1, y1, x2, y2 = b
        np.testing.assert_array_equal(
            flipped_image[y1:y2, x1:x2], f.image[y1:y2, W - 1 - x2 + 1 : W - x1][:, ::-1][:, : x2 - x1]
        )
    # 3. The LIDAR mirrored with the labels projects onto the flipped depth image.
    pts = f.calib.velo_to_rect(f.points_velo)
    d = sparse_depth(pts, f.calib.P2, (W, H))
    df = sparse_depth(D.mirror_points(pts, f.calib.P2), P2f, (W, H))
    agree = (df > 0) & (d[:, ::-1] > 0)
    assert agree.sum() > 0.99 * (df > 0).sum()  # pixel rounding at u = .5 differs only
    np.testing.assert_allclose(df[agree], d[:, ::-1][agree], rtol=0.05)
    # 4. rotation_y, alpha and the allocentric quaternion are mirrored.
    np.testing.assert_allclose(np.cos(flab.rotation_y), -np.cos(lab.rotation_y), atol=1e-12)
    np.testing.assert_allclose(np.sin(flab.rotation_y), np.sin(lab.rotation_y), atol=1e-12)
    from augkit.geometry import wrap_angle, yaw_ego_to_allo

    np.testing.assert_allclose(flab.alpha, yaw_ego_to_allo(flab.rotation_y, flab.location[:, 0], flab.location[:, 2]))
    # = pi - alpha, up to the ray's shift by the 2 t_x (12 cm) of the mirror plane
    alpha = yaw_ego_to_allo(lab.rotation_y, lab.location[:, 0], lab.location[:, 2])
    tol = 2 * abs(np.linalg.solve(f.calib.P2[:, :3], f.calib.P2[:, 3])[0]) / lab.location[:, 2]
    assert (np.abs(wrap_angle(flab.alpha - (np.pi - alpha))) < tol).all()
    qa, qf = box_to_allo_targets(lab.boxes, f.calib.P2)["q_allo"], box_to_allo_targets(flab.boxes, P2f)["q_allo"]
    M = np.diag([-1.0, 1.0, 1.0])  # camera mirror; the car's width axis (paper x) mirrors with it
    # exact up to the same ray shift (the ray is taken from the rectified frame's origin, the
    # mirror plane is camera 2's): at most 2 t_x / z = 0.033 rad for the car 3.7 m away.
    err = np.abs(quat_to_matrix(qf) - M @ quat_to_matrix(qa) @ M).max((1, 2))
    assert (err < tol + 1e-6).all()
    # 5. Flipping twice is the identity.
    back = D.flip_labels(flab, P2f, W)
    np.testing.assert_allclose(back.location, lab.location, atol=1e-9)
    np.testing.assert_allclose(np.cos(back.rotation_y - lab.rotation_y), 1, atol=1e-12)
    np.testing.assert_allclose(D.flip_calib_P2(P2f, W), f.calib.P2, atol=1e-9)


def test_sample_resizing_keeps_projection(kitti_root):
    cfg = dataclasses.replace(cpu_smoke(), flip_prob=1.0)
    ref = D.list_frame_refs([kitti_root], frames=["000004"])[0]
    s = D.load_sample(ref, cfg, np.random.default_rng(0), train=True)
    assert s.flipped and s.image.shape[0] % 32 == 0 and s.image.shape[1] % 32 == 0
    assert abs(min(s.size) - cfg.train_short_side * 1.0) <= cfg.train_short_side * 0.11
    # The lifted targets project into the resized 2D boxes.
    b2 = corners_to_box2d(s.targets["corners"].astype(np.float64), s.P2, s.size)[0]
    np.testing.assert_allclose(b2, s.boxes2d, atol=3.0)
    # The depth supervision is the completed LIDAR, resized; cars have depth near their label.
    uv = s.targets["uv"].astype(int)
    assert s.depth is not None
    np.testing.assert_allclose(s.depth[uv[:, 1], uv[:, 0]], s.targets["depth"], rtol=0.1)


def test_bad_roots_one_clear_line(tmp_path, kitti_root):
    root = tmp_path / "nolabels" / "training"
    for sub in ("image_2", "calib"):
        shutil.copytree(kitti_root / "training" / sub, root / sub)
    with pytest.raises(KittiFormatError, match="no label_2/ folder"):
        D.list_frame_refs([tmp_path / "nolabels"])
    assert len(D.list_frame_refs([tmp_path / "nolabels"], need_labels=False)) == 5  # predict needs no labels
    # An image that is not this calib's: the size check names the image.
    bad = tmp_path / "bad" / "training"
    for sub in ("image_2", "calib", "label_2"):
        shutil.copytree(kitti_root / "training" / sub, bad / sub)
    import cv2

    img = cv2.imread(str(bad / "image_2" / "000004.png"))
    cv2.imwrite(str(bad / "image_2" / "000004.png"), img[:, :600])
    ref = D.list_frame_refs([tmp_path / "bad"], frames=["000004"])[0]
    with pytest.raises(KittiFormatError, match=r"000004.png: image is 600x375 but calib"):
        D.load_sample(ref, cpu_smoke(), None, train=False)


def test_shape_latents_from_two_spaces_are_refused(tmp_path):
    """Latents are coordinates of one shape space: records of two spaces (by space_sha256)
    are one clear error naming a record of each; one space passes."""
    import json

    from augkit.errors import TrainingDataError

    def shapes(name, sha):
        p = tmp_path / name
        p.write_text(
            json.dumps({"frame": "000004", "label_index": 0, "latent": [1, 0, 0, 0, 0, 0], "space_sha256": sha}) + "\n"
        )
        return p

    a, b, c = shapes("a.jsonl", "aaaa"), shapes("b.jsonl", "aaaa"), shapes("c.jsonl", "cccc")
    spaces = {}
    D.read_shapes(a, spaces)
    D.read_shapes(b, spaces)
    D.check_one_space(spaces)
    D.read_shapes(c, spaces)
    with pytest.raises(TrainingDataError, match=r"a\.jsonl:1 has space_sha256 aaaa, .*c\.jsonl:1 has cccc"):
        D.check_one_space(spaces)


def test_bad_shapes_line_names_its_line(tmp_path):
    """A SHAPES.jsonl with a blank line and a bad latent: the error names the file's line."""
    import json

    from augkit.errors import AugkitError

    good = {"frame": "000004", "label_index": 0, "latent": [1, 0, 0, 0, 0, 0], "space_sha256": "aaaa"}
    p = tmp_path / "SHAPES.jsonl"
    p.write_text(json.dumps(good) + "\n\n" + json.dumps({**good, "label_index": 1, "latent": [0, "x"]}) + "\n")
    with pytest.raises(AugkitError, match=r"SHAPES\.jsonl:3: .*latent"):
        D.read_shapes(p)
    p.write_text(json.dumps(good) + "\n" + json.dumps({k: v for k, v in good.items() if k != "space_sha256"}) + "\n")
    with pytest.raises(AugkitError, match=r"SHAPES\.jsonl:2: .*missing space_sha256"):
        D.read_shapes(p)
    p.write_text(json.dumps(good) + "\n")
    z = D.read_shapes(p)[("000004", 0)]
    assert z.dtype == np.float32 and abs(float(np.linalg.norm(z)) - 1) < 1e-6
