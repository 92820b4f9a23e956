"""Real objects a new car hides, checked exactly against a given mask_2, and --occlusion avoid.

A copy of the bundled frames gets an input mask_2 built here (each labelled object's
projected 3D box, nearest first, inside its 2D box), so the pixels every real object shows
are known without augkit's estimate. Then, for each real object (README, "Real objects a
new car hides"):
  hidden_px    = its input-mask pixels now showing a new car (output mask_2), exactly;
  occluded     = max(before, level(1 - (1 - f0) (1 - hidden / visible))), f0 = 0, 0.3, 0.65
                 for input levels 0, 1, 2 (level 3 "unknown" stays), thresholds 5 % / 50 %;
  2D box       (``--bbox2d mask``) moves a side inwards only when new cars cover that
                 whole edge of the box, to the first uncovered pixel's outer edge;
  every other token as written.
``--occlusion avoid`` (the paper's occlusion-free placement): no new car's box meets a
labelled object's or another new car's, no real label changes, every new car shows its whole
silhouette (rendered alone here) but for 2 %.

Planted bugs these catch (each run once through a pytest plugin patching augkit, then
dropped): a real object's visible pixels counted as its whole 2D box (``Region.count`` =
box area: visible_px_before 1920 where the mask has 1889); ``--occlusion avoid`` not applied
before or after the render (a real car's label updated). Not caught here: a wrong weight of
the input level in the combination (no level-1 or level-2 car of 000004 is hidden by these
seeds; the rule is checked on level-0 cars only).
"""

import json
import shutil

import numpy as np
import pytest

from tests.conftest import KITTI_ROOT

pytestmark = pytest.mark.render

_F0 = {0: 0.0, 1: 0.3, 2: 0.65}


def _level(frac):
    return 0 if frac <= 0.05 else 1 if frac <= 0.5 else 2


@pytest.fixture(scope="module")
def meshlib(tmp_path_factory):
    from augkit.lab.toy_meshlib import make_test_library

    return make_test_library(tmp_path_factory.mktemp("meshlib"), 4)


def _hull_mask(box, P2, W, H):
    import cv2

    from tests.render.test_label_reference import _corners

    X = np.c_[_corners(box), np.ones(8)] @ P2.T
    if (X[:, 2] < 0.5).any():
        return None
    uv = X[:, :2] / X[:, 2:]
    m = np.zeros((H, W), np.uint8)
    cv2.fillConvexPoly(m, cv2.convexHull(np.round(uv).astype(np.int32)), 1)
    return m.astype(bool)


@pytest.fixture(scope="module")
def masked_root(tmp_path_factory):
    """The bundled frames plus a mask_2 per frame (value = label line + 1)."""
    from augkit.kitti import list_frames, load_frame, write_mask

    root = tmp_path_factory.mktemp("masked") / "kitti"
    shutil.copytree(KITTI_ROOT / "training", root / "training", ignore=shutil.ignore_patterns("partial"))
    (root / "training" / "mask_2").mkdir()
    for fid in list_frames(root):
        f = load_frame(root, fid)
        W, H = f.image_size
        mask = np.zeros((H, W), np.uint16)
        real = [k for k in range(len(f.labels)) if f.labels.type[k] != "DontCare"]
        for k in sorted(real, key=lambda k: f.labels.location[k][2]):  # nearest first keeps its pixels
            m = _hull_mask(f.labels.boxes[k], f.calib.P2, W, H)
            if m is None:
                continue
            x1, y1, x2, y2 = f.labels.bbox[k]
            inbox = np.zeros_like(m)
            inbox[int(np.ceil(y1)) : int(np.floor(y2)) + 1, int(np.ceil(x1)) : int(np.floor(x2)) + 1] = True
            mask[m & inbox & (mask == 0)] = k + 1
        write_mask(root / "training" / "mask_2" / f"{fid}.png", mask)
    return root


def _render(root, meshlib, out, seed=3, frames=None, **cfg):
    from augkit.augment import AugmentConfig, render_dataset
    from augkit.placement import PlacementConfig

    occlusion = cfg.pop("occlusion", "allow")
    c = AugmentConfig(placement=PlacementConfig(occlusion=occlusion), **cfg)
    s = render_dataset(root, meshlib, out, seed=seed, cfg=c, frames=frames, progress=False)
    assert s.complete
    return [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()]


def test_real_objects_hidden_by_new_cars_exactly(masked_root, meshlib, renderer, tmp_path):
    from augkit.kitti import read_label, read_mask

    n_upd = n_raised = n_shrunk = 0
    runs = []
    for seed in (3, 6):  # on 000004, where these seeds hide real cars (3 updates, measured)
        out = tmp_path / f"out{seed}"
        runs += [
            (out, rec)
            for rec in _render(masked_root, meshlib, out, seed=seed, frames=["000004"], bbox2d="mask", num_cars=6)
        ]
    for out, rec in runs:
        if not rec["cars"]:
            continue
        fid = rec["frame"]
        src = read_label(masked_root / "training" / "label_2" / f"{fid}.txt")
        lab = read_label(out / "training" / "label_2" / f"{fid}.txt")
        given = read_mask(masked_root / "training" / "mask_2" / f"{fid}.png", None, len(src))
        H, W = given.shape
        outm = read_mask(out / "training" / "mask_2" / f"{fid}.png", (W, H), len(lab))
        covered = outm > len(src)
        src_lines = (masked_root / "training" / "label_2" / f"{fid}.txt").read_text().splitlines()
        out_lines = (out / "training" / "label_2" / f"{fid}.txt").read_text().splitlines()
        upd = {u["label_index"]: u for u in rec["updated_labels"]}
        for j in range(len(src)):
            if src.type[j] == "DontCare":
                assert out_lines[j] == src_lines[j]
                continue
            vis = given == j + 1
            hid = vis & covered
            if not hid.any():
                assert j not in upd and out_lines[j] == src_lines[j], j
                continue
            u = upd[j]
            assert u["hidden_px"] == int(hid.sum()) and u["visible_px_before"] == int(vis.sum())
            L0 = int(src.occluded[j])
            want = L0 if L0 not in _F0 else max(L0, _level(1 - (1 - _F0[L0]) * (1 - hid.sum() / vis.sum())))
            assert lab.occluded[j] == want and u["occluded"] == [L0, want], (fid, j, L0, hid.sum() / vis.sum())
            n_raised += want > L0
            # the 2D box: a side moves only when its whole edge is covered
            x1, y1, x2, y2 = src.bbox[j]
            c0, c1 = int(np.ceil(x1 - 0.5)), int(np.floor(x2 + 0.5))
            r0, r1 = int(np.ceil(y1 - 0.5)), int(np.floor(y2 + 0.5))
            c0, c1, r0, r1 = max(c0, 0), min(c1, W - 1), max(r0, 0), min(r1, H - 1)
            win = covered[r0 : r1 + 1, c0 : c1 + 1]
            b = lab.bbox[j]
            if win.all():
                assert np.allclose(b, src.bbox[j], atol=0.005)
                continue
            free_c = np.nonzero(~win.all(0))[0]
            free_r = np.nonzero(~win.all(1))[0]
            want_box = np.array(src.bbox[j], dtype=float)
            if free_c[0] > 0:
                want_box[0] = c0 + free_c[0] - 0.5
            if free_c[-1] < win.shape[1] - 1:
                want_box[2] = c0 + free_c[-1] + 0.5
            if free_r[0] > 0:
                want_box[1] = r0 + free_r[0] - 0.5
            if free_r[-1] < win.shape[0] - 1:
                want_box[3] = r0 + free_r[-1] + 0.5
            assert np.abs(b - want_box).max() <= 0.0051, (fid, j, b, want_box)
            n_shrunk += bool(np.abs(b - src.bbox[j]).max() > 0.01)
            # every other token as written
            a, s = out_lines[j].split(), src_lines[j].split()
            assert a[:2] == s[:2] and a[3] == s[3] and a[8:] == s[8:]
            n_upd += 1
    assert n_upd >= 3 and n_raised >= 3, (n_upd, n_raised, n_shrunk)  # measured 3, 3 (1 box shrunk)


def test_occlusion_avoid_places_cars_free_of_every_box(masked_root, meshlib, renderer, tmp_path):
    from augkit.augment.meshlib import MeshLibrary
    from augkit.kitti import load_frame, read_label, read_mask

    def overlap(a, b):
        return min(a[2], b[2]) > max(a[0], b[0]) and min(a[3], b[3]) > max(a[1], b[1])

    lib = MeshLibrary(meshlib)
    n = 0
    for occlusion in ("allow", "avoid"):
        out = tmp_path / occlusion
        recs = _render(KITTI_ROOT, meshlib, out, bbox2d="projected", num_cars=6, occlusion=occlusion)
        n_overlap = 0
        for rec in recs:
            if not rec["cars"]:
                continue
            fid = rec["frame"]
            src = read_label(KITTI_ROOT / "training" / "label_2" / f"{fid}.txt")
            lab = read_label(out / "training" / "label_2" / f"{fid}.txt")
            real = [k for k in range(len(src)) if src.type[k] != "DontCare"]
            news = list(range(len(src), len(lab)))
            for j in news:
                others = [src.bbox[k] for k in real] + [lab.bbox[i] for i in news if i != j]
                n_overlap += any(overlap(lab.bbox[j], o) for o in others)
            if occlusion == "avoid":
                assert rec["updated_labels"] == []
                assert (out / "training" / "label_2" / f"{fid}.txt").read_text().splitlines()[: len(src)] == (
                    KITTI_ROOT / "training" / "label_2" / f"{fid}.txt"
                ).read_text().splitlines()
                f = load_frame(out, fid)
                mask = read_mask(out / "training" / "mask_2" / f"{fid}.png", f.image_size, len(lab))
                renderer.resize(*f.image_size)
                for c in rec["cars"]:
                    T = np.eye(4)
                    T[:3] = np.array(c["T_cam_from_obj"])
                    full = renderer.render([(lib.mesh(c["mesh_index"]), T)], f.calib.P2).instance == 1
                    vis = mask == c["label_index"] + 1
                    assert vis.sum() >= 0.98 * full.sum() - 2, (fid, c["label_index"], vis.sum(), full.sum())
                    assert lab.occluded[c["label_index"]] == 0
                    n += 1
        if occlusion == "allow":
            assert n_overlap >= 1  # without avoid, boxes do meet: the check below can fail
        else:
            assert n_overlap == 0
    assert n >= 3
