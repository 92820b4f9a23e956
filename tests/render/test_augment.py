"""augkit render end to end on the bundled frames: exact labels, depth, masks, occlusion,
byte-reproducibility (workers, shards, kill + resume) and bad input."""

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import KITTI_PARTIAL, KITTI_ROOT, REPO
from tests.render.conftest import new_cars, shading_regions

pytestmark = pytest.mark.render


@pytest.fixture(scope="session")
def meshlib(tmp_path_factory):
    from augkit.lab.toy_meshlib import make_test_library

    # viewpoints of cars seen along a road (rear / front, +-35 deg), as KITTI's mostly are: the
    # default heading prior draws them in every bundled frame (side views fit no heading there)
    return make_test_library(tmp_path_factory.mktemp("meshlib"), 4, alphas=(-2.0, -1.4, 1.4, 2.0))


def _mask_boxes():
    """The defaults (shadow, light and sharpness matching on) with --bbox2d mask: the tests of
    the visible-mask boxes read its label lines."""
    from augkit.augment import AugmentConfig

    return AugmentConfig(bbox2d="mask")


@pytest.fixture(scope="session")
def reference(tmp_path_factory, meshlib, renderer):
    from augkit.augment import render_dataset

    out = tmp_path_factory.mktemp("ref") / "out"
    s = render_dataset(KITTI_ROOT, meshlib, out, cfg=_mask_boxes(), seed=3, preview=True, progress=False)
    assert s.complete and s.n_cars >= 6
    return out


def _records(out):
    return [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()]


def _tree(out) -> dict:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(Path(out).rglob("*")) if p.is_file()}


def test_layout_and_manifest(reference):
    tr = reference / "training"
    ids = (reference / "ImageSets" / "train.txt").read_text().split()
    assert ids == ["000000", "000001", "000002", "000004", "000008"]
    for sub, ext in (
        ("image_2", "png"),
        ("label_2", "txt"),
        ("calib", "txt"),
        ("velodyne", "bin"),
        ("depth_2", "png"),
        ("mask_2", "png"),
    ):
        assert sorted(p.stem for p in (tr / sub).glob(f"*.{ext}")) == ids, sub
    recs = _records(reference)
    for i, r in zip(ids, recs):
        src = KITTI_ROOT / "training"
        assert (tr / "calib" / f"{i}.txt").read_bytes() == (src / "calib" / f"{i}.txt").read_bytes()
        # --lidar resim (default): frames with new cars get a new scan (tests/render/test_lidar_aug.py)
        same = (tr / "velodyne" / f"{i}.bin").read_bytes() == (src / "velodyne" / f"{i}.bin").read_bytes()
        assert same == (not r["cars"]), i
    assert [r["frame"] for r in recs] == ids
    for r in recs:
        assert r["seed"] == 3 and r["ground"]["source"] == "lidar"
        for c in r["cars"]:
            assert abs(c["perturb_deg"]) <= 10.0 and {"mesh", "box", "alpha", "alpha_source"} <= set(c)
        assert all(c["reason"] for c in r["rejected"])
    assert (reference / "preview" / "histogram.png").stat().st_size < 300_000
    assert all((reference / "preview" / f"{i}.png").is_file() for i in ids)


def test_mask_box_matches_projected_box(reference, meshlib):
    """Label 2D box = box of the visible mask; unoccluded and untruncated it equals the
    projected extent of the placed mesh's vertices (to a pixel) and has IoU > 0.9 with
    the projected 3D label box."""
    import trimesh

    from augkit.geometry import box_to_corners, corners_to_box2d, iou_2d, project

    n = 0
    for rec, f, lab, mask, _ in new_cars(reference):
        for c in rec["cars"]:
            k = c["label_index"]
            m = mask == k + 1
            assert m.sum() == c["visible_px"] > 0
            # the label's 2D box is the visible mask's box
            ys, xs = np.nonzero(m)
            np.testing.assert_allclose(
                lab.bbox[k],
                [
                    max(0, xs.min() - 0.5),
                    max(0, ys.min() - 0.5),
                    min(f.image_size[0] - 1, xs.max() + 0.5),
                    min(f.image_size[1] - 1, ys.max() + 0.5),
                ],
                atol=0.006,
            )
            if c["truncated"] == 0 and c["occluded_fraction"] == 0:
                mesh = trimesh.load(meshlib / c["mesh"], force="mesh")
                T = np.vstack([np.array(c["T_cam_from_obj"]), [0, 0, 0, 1]])
                uv, _ = project(mesh.vertices @ T[:3, :3].T + T[:3, 3], f.calib.P2)
                extent = np.r_[uv.min(0), uv.max(0)]
                # a vertex tip may cover no pixel centre of its last row: up to 1 px
                assert np.abs(extent - lab.bbox[k]).max() <= 1.0 + 0.01, (extent, lab.bbox[k])
                proj, _ = corners_to_box2d(box_to_corners(lab.boxes[k]), f.calib.P2, f.image_size)
                iou = iou_2d(proj[None], lab.bbox[k][None])[0, 0]
                assert iou > 0.9, (rec["frame"], k, iou, proj, lab.bbox[k])
                n += 1
    assert n >= 3


def test_depth_and_pixels(reference, meshlib, renderer):
    """depth_2 holds the car's rendered depth on its visible pixels; no pixel outside the new
    cars' masks changes but in their recorded shadow windows and soft-edge reach
    (tests/render/test_shading.py checks those regions)."""
    import trimesh

    from augkit.kitti import load_frame

    n = 0
    for rec, f, lab, mask, depth in new_cars(reference):
        src = load_frame(KITTI_ROOT, rec["frame"])
        n_in = len(lab) - len(rec["cars"])
        new_px = (mask > n_in) | shading_regions(rec["cars"], mask)
        assert (f.image[~new_px] == src.image[~new_px]).all()
        renderer.resize(*f.image_size)
        for c in rec["cars"]:
            mesh = trimesh.load(meshlib / c["mesh"], force="mesh")
            T = np.vstack([np.array(c["T_cam_from_obj"]), [0, 0, 0, 1]])
            L = renderer.render([(mesh, T)], f.calib.P2)
            m = mask == c["label_index"] + 1
            assert (L.instance[m] == 1).all()  # visible pixels lie on the car's own silhouette
            err = np.abs(depth[m] - L.depth[m])
            # PNG rounding (1/512 m) + the 24-bit depth buffer of another crop window (< 0.5 mm)
            assert err.max() <= 0.5 / 256 + 5e-4, (rec["frame"], err.max())
            n += 1
    assert n >= 6


# The new cars' label tokens are checked against KITTI's definitions in test_label_reference.py
# (the test that stood here scored the label lines against themselves: 100 AP by construction).


def _placement_behind(f, lib, k, dz, ground):
    """A library car on the ray of labelled object k, dz metres farther (allocentric yaw 0.3)."""
    from augkit.placement import make_placement

    x, _, z = f.labels.location[k]
    s = (z + dz) / z
    return make_placement(lib.choice(0), x * s, z + dz, 0.3, ground, f.calib.P2, f.image_size)


def test_car_behind_real_object_is_hidden_by_it(meshlib, renderer):
    from augkit.augment import AugmentConfig, Augmenter, FrameInputs, augment_frame
    from augkit.augment.dataset import frame_rng, scene_depth_of
    from augkit.augment.meshlib import MeshLibrary
    from augkit.kitti import load_frame, parse_labels
    from augkit.placement import fit_ground_plane

    f = load_frame(KITTI_ROOT, "000008")
    lib = MeshLibrary(meshlib)
    depth, src = scene_depth_of(f, None)
    pts = f.calib.velo_to_rect(f.points_velo)
    g = fit_ground_plane(pts, rng=np.random.default_rng(0))
    k = 3  # a car 14 m ahead, in the middle of the image
    assert f.labels.type[k] == "Car"
    p = _placement_behind(f, lib, k, 6.0, g)
    renderer.resize(*f.image_size)
    res = augment_frame(
        FrameInputs(f, depth, src),
        Augmenter(AugmentConfig(bbox2d="mask"), lib, renderer),
        rng=frame_rng(0, "000008"),
        placements=[p],
    )
    full = renderer.render([(lib.mesh(0), p.T_cam_from_obj)], f.calib.P2).instance == 1
    car = res.record["cars"][0]
    new_id = car["label_index"] + 1
    vis = res.mask == new_id
    assert vis.sum() < full.sum() and car["occluded"] >= 1 and car["full_px"] == full.sum()
    # where the real car (its mask) covers the new car's silhouette, the real car stays in front
    front = full & (res.mask == k + 1)
    assert front.sum() > 200
    assert not vis[front].any()
    assert (res.image[front] == f.image[front]).all()
    # the hidden car's label box is the box of what is left of it
    lab = parse_labels(res.label_text)
    ys, xs = np.nonzero(vis)
    assert lab.bbox[-1][0] == pytest.approx(max(0, xs.min() - 0.5), abs=0.006)
    assert lab.bbox[-1][3] == pytest.approx(min(f.image_size[1] - 1, ys.max() + 0.5), abs=0.006)
    assert k not in [u["label_index"] for u in res.record["updated_labels"]]  # the car in front keeps its label


def test_real_object_hidden_by_new_car_gets_new_occlusion_same_3d(meshlib, renderer):
    from augkit.augment import AugmentConfig, Augmenter, FrameInputs, augment_frame
    from augkit.augment.dataset import frame_rng, scene_depth_of
    from augkit.augment.meshlib import MeshLibrary
    from augkit.kitti import load_frame, parse_labels
    from augkit.placement import fit_ground_plane

    f = load_frame(KITTI_ROOT, "000008")
    lib = MeshLibrary(meshlib)
    depth, src = scene_depth_of(f, None)
    g = fit_ground_plane(f.calib.velo_to_rect(f.points_velo), rng=np.random.default_rng(0))
    k = 3
    p = _placement_behind(f, lib, k, -6.0, g)  # in front of it
    renderer.resize(*f.image_size)
    res = augment_frame(
        FrameInputs(f, depth, src),
        Augmenter(AugmentConfig(), lib, renderer),
        rng=frame_rng(0, "000008"),
        placements=[p],
    )
    upd = {u["label_index"]: u for u in res.record["updated_labels"]}
    assert k in upd and upd[k]["occluded"][1] > upd[k]["occluded"][0]
    before = f.path("label_2").read_text().split("\n")[k].split()
    after = res.label_text.split("\n")[k].split()
    assert after[8:] == before[8:] and after[0] == before[0] and after[3] == before[3]  # 3D tokens as written
    assert int(after[2]) == upd[k]["occluded"][1]
    assert parse_labels(res.label_text).occluded[k] == upd[k]["occluded"][1]
    # nothing of the real car is left under the new car in mask_2
    assert not ((res.mask == k + 1) & (res.mask == res.record["cars"][0]["label_index"] + 1)).any()


def test_projected_bbox_convention_is_kittis(meshlib, renderer):
    """--bbox2d projected: new cars' 2D boxes are their written 3D boxes projected and clipped
    (as KITTI's labels are), they contain the visible mask; a real object a new car hides keeps
    its 2D box tokens and gets the same occlusion level as in mask mode; everything else of the
    frame (image, depth, mask, manifest) equals the mask-mode result."""
    from augkit.augment import AugmentConfig, Augmenter, FrameInputs, augment_frame
    from augkit.augment.dataset import frame_rng, scene_depth_of
    from augkit.augment.meshlib import MeshLibrary
    from augkit.geometry import box_to_corners, corners_to_box2d
    from augkit.kitti import load_frame, parse_labels
    from augkit.placement import fit_ground_plane

    with pytest.raises(ValueError, match="bbox2d"):
        AugmentConfig(bbox2d="tight")
    f = load_frame(KITTI_ROOT, "000008")
    lib = MeshLibrary(meshlib)
    depth, src = scene_depth_of(f, None)
    g = fit_ground_plane(f.calib.velo_to_rect(f.points_velo), rng=np.random.default_rng(0))
    k = 3
    p = _placement_behind(f, lib, k, -6.0, g)  # in front of real car 3: hides part of it
    renderer.resize(*f.image_size)
    runs = {}
    for mode in ("mask", "projected"):
        runs[mode] = augment_frame(
            FrameInputs(f, depth, src),
            Augmenter(AugmentConfig(bbox2d=mode), lib, renderer),
            rng=frame_rng(0, "000008"),
            placements=[p],
        )
    a, b = runs["mask"], runs["projected"]
    assert np.array_equal(a.image, b.image) and np.array_equal(a.depth, b.depth) and np.array_equal(a.mask, b.mask)
    assert json.dumps(a.record["cars"]) == json.dumps(b.record["cars"])  # (NaN fields: compare as text)
    lines_a, lines_b = a.label_text.splitlines(), b.label_text.splitlines()
    src_lines = f.path("label_2").read_text().splitlines()
    lab_b = parse_labels(b.label_text)
    assert k in {u["label_index"] for u in b.record["updated_labels"]}
    assert lines_b[k].split()[4:8] == src_lines[k].split()[4:8]  # the real car keeps its 2D box as written
    assert lines_a[k].split()[4:8] != src_lines[k].split()[4:8]  # (mask mode shrinks it: the test can fail)
    assert lines_b[k].split()[2] == lines_a[k].split()[2] != src_lines[k].split()[2]
    for c in b.record["cars"]:
        j = c["label_index"]
        proj = corners_to_box2d(box_to_corners(lab_b.boxes[j]), f.calib.P2, f.image_size)[0]
        assert np.abs(lab_b.bbox[j] - proj).max() <= 0.005 + 1e-9  # %.2f of the written box's projection
        vis = np.array(c["bbox"])  # the visible mask's box, recorded in either mode
        assert (vis[:2] >= proj[:2] - 0.51).all() and (vis[2:] <= proj[2:] + 0.51).all(), (vis, proj)
        ta, tb = lines_a[j].split(), lines_b[j].split()
        assert ta[:4] == tb[:4] and ta[8:] == tb[8:] and ta[4:8] != tb[4:8]


def test_same_bytes_for_workers_and_shards(reference, meshlib, tmp_path):
    from augkit.augment import render_dataset

    ref = _tree(reference)
    a = tmp_path / "w2"
    render_dataset(KITTI_ROOT, meshlib, a, cfg=_mask_boxes(), seed=3, preview=True, workers=2, progress=False)
    assert _tree(a) == ref
    b = tmp_path / "shards"
    s2 = render_dataset(KITTI_ROOT, meshlib, b, cfg=_mask_boxes(), seed=3, preview=True, shard=(2, 2), progress=False)
    assert not s2.complete and not (b / "manifest.jsonl").exists()
    s1 = render_dataset(KITTI_ROOT, meshlib, b, cfg=_mask_boxes(), seed=3, preview=True, shard=(1, 2), progress=False)
    assert s1.complete
    assert _tree(b) == ref


def test_kill_and_resume_same_bytes(reference, meshlib, tmp_path):
    out = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "cli.main",
        "render",
        "--kitti",
        str(KITTI_ROOT),
        "--meshes",
        str(meshlib),
        "--out",
        str(out),
        "--seed",
        "3",
        "--preview",
        "--bbox2d",
        "mask",
    ]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    while time.time() - t0 < 120 and len(list((out / ".render").glob("[0-9]*.json"))) < 2 and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_done = len(list((out / ".render").glob("[0-9]*.json")))
    assert 0 < n_done < 5, n_done
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert f"{n_done} done before" in r.stdout
    assert _tree(out) == _tree(reference)


def _cli(args):
    return subprocess.run([sys.executable, "-m", "cli.main", *args], cwd=REPO, capture_output=True, text=True)


def test_bad_mesh_entry_fails_before_writing(meshlib, tmp_path):
    bad = tmp_path / "lib"
    shutil.copytree(meshlib, bad)
    (bad / "meshes" / "000000_2.glb").write_bytes(b"glTF not really")
    out = tmp_path / "out"
    r = _cli(["render", "--kitti", str(KITTI_ROOT), "--meshes", str(bad), "--out", str(out)])
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "index.jsonl:3" in r.stderr and "does not load" in r.stderr
    assert not out.exists()


@pytest.mark.parametrize(
    "args,msg",
    [
        (["--out", str(KITTI_ROOT / "training" / "aug")], "inside the input dataset"),
        (["--out", "{tmp}/o", "--shard", "3/2"], "1 <= K <= N"),
        (["--out", "{tmp}/o", "--shard", "x"], "K/N"),
    ],
)
def test_bad_arguments_one_line(meshlib, tmp_path, args, msg):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    r = _cli(["render", "--kitti", str(KITTI_ROOT), "--meshes", str(meshlib), *args])
    assert r.returncode == 2 and msg in r.stderr and r.stderr.strip().count("\n") == 0, r.stderr
    assert not (KITTI_ROOT / "training" / "aug").exists() and not (tmp_path / "o").exists()


def test_frame_without_velodyne_skipped_or_ground_height(meshlib, tmp_path):
    from augkit.augment import AugmentConfig, render_dataset

    out = tmp_path / "skip"
    s = render_dataset(KITTI_PARTIAL, meshlib, out, progress=False)
    rec = _records(out)[0]
    assert s.n_unchanged == 1 and rec["status"] == "unchanged" and "--ground-height" in rec["reason"]
    src = KITTI_PARTIAL / "training"
    assert (out / "training" / "image_2" / "000007.png").read_bytes() == (src / "image_2" / "000007.png").read_bytes()
    assert (out / "training" / "label_2" / "000007.txt").read_bytes() == (src / "label_2" / "000007.txt").read_bytes()
    assert not (out / "training" / "velodyne").exists()
    out2 = tmp_path / "height"
    s = render_dataset(KITTI_PARTIAL, meshlib, out2, cfg=AugmentConfig(ground_height=1.65), progress=False)
    rec = _records(out2)[0]
    assert s.n_augmented == 1 and rec["ground"]["source"] == "height" and rec["depth_source"] == "none"


def test_other_settings_into_same_out(meshlib, tmp_path):
    from augkit.augment import render_dataset
    from augkit.errors import RenderError

    out = tmp_path / "o"
    render_dataset(KITTI_ROOT, meshlib, out, seed=1, frames=["000001", "000004"], progress=False)
    with pytest.raises(RenderError, match="other settings .*seed"):
        render_dataset(KITTI_ROOT, meshlib, out, seed=2, frames=["000001", "000004"], progress=False)
    # build-dataset's mode: start over; outputs of frames no longer asked for go
    s = render_dataset(KITTI_ROOT, meshlib, out, seed=2, frames=["000004"], progress=False, redo_if_changed=True)
    assert s.complete and s.n_done_before == 0
    assert sorted(p.name for p in (out / "training" / "image_2").iterdir()) == ["000004.png"]
    assert (out / "ImageSets" / "train.txt").read_text() == "000004\n"
    assert _records(out)[0]["seed"] == 2


@pytest.mark.slow
def test_build_dataset_real_pipeline(tmp_path):
    """annotate-shapes -> extract-meshes -> render on one bundled frame with the bundled shape
    space; the real GLBs obey the same exactness checks; a second run reuses everything."""
    import trimesh

    from augkit.augment import AugmentConfig
    from augkit.build import build_dataset
    from augkit.geometry import project

    out = tmp_path / "b"
    # Both cars of 000004 are 41-54 m away: below the default mesh-quality gate (18.9 and 14.1
    # texels per metre < 20, docs/texture.md), so this exactness check draws every mesh. The
    # mask-box convention, since the check below compares the label box with the mesh's
    # projected extent (the default, projected 3D boxes, is checked in test_shading.py).
    cfg = AugmentConfig(min_mesh_quality=0.0, bbox2d="mask")
    s = build_dataset(KITTI_ROOT, out, cfg=cfg, frames=["000004"], progress=False, echo=lambda m: None)
    assert (out / "MESHLIB" / "index.jsonl").is_file() and s.complete
    rec = _records(out)[0]
    assert rec["cars"], rec["rejected"][:5]
    index = [json.loads(line) for line in (out / "MESHLIB" / "index.jsonl").read_text().splitlines()]
    for rec, f, lab, mask, depth in new_cars(out):
        for c in rec["cars"]:
            k = c["label_index"]
            assert (mask == k + 1).sum() == c["visible_px"]
            # default max_magnification 2: never nearer than half the depth the texture was seen at
            assert c["box"][2] >= index[c["mesh_index"]]["box"][2] / 2.0 - 0.005, (c["box"], c["mesh"])
            if c["truncated"] == 0 and c["occluded_fraction"] == 0:
                mesh = trimesh.load(out / "MESHLIB" / c["mesh"], force="mesh")
                T = np.vstack([np.array(c["T_cam_from_obj"]), [0, 0, 0, 1]])
                uv, _ = project(mesh.vertices @ T[:3, :3].T + T[:3, 3], f.calib.P2)
                assert np.abs(np.r_[uv.min(0), uv.max(0)] - lab.bbox[k]).max() <= 1.01
                # The label box (the mesh's tight box) fits the car's mask box at least as well
                # as the source label's box placed at the same pose would. IoU > 0.9 holds for
                # no car shape: decoded cars median 0.83, real ApolloScape CAD cars stretched
                # into the same boxes median 0.86 (bench_render_labels; README, "Label dims").
                from augkit.geometry import box_to_corners, corners_to_box2d, iou_2d

                P2, size = f.calib.P2, f.image_size
                l, h, w = index[c["mesh_index"]]["dims_lhw"]
                src = np.array([[x, y, z] for x in (-l / 2, l / 2) for y in (-h, 0.0) for z in (-w / 2, w / 2)])
                R = T[:3, :3] / np.linalg.norm(T[:3, :3], axis=0)
                src_2d = corners_to_box2d(src @ R.T + T[:3, 3], P2, size)[0]
                lab_2d = corners_to_box2d(box_to_corners(lab.boxes[k]), P2, size)[0]
                iou_label = iou_2d(lab_2d[None], lab.bbox[k][None])[0, 0]
                iou_src = iou_2d(src_2d[None], lab.bbox[k][None])[0, 0]
                assert iou_label >= iou_src - 1e-9 and iou_label > 0.65, (c["mesh"], iou_label, iou_src)
    before = _tree(out)
    s2 = build_dataset(KITTI_ROOT, out, cfg=cfg, frames=["000004"], progress=False, echo=lambda m: None)
    assert s2.n_done_before == 1
    after = _tree(out)
    assert {k: v for k, v in after.items() if "SHAPES" not in k} == {
        k: v for k, v in before.items() if "SHAPES" not in k
    }


def test_given_depth_maps_and_bad_size(meshlib, tmp_path):
    from augkit.augment import render_dataset
    from augkit.depth import complete_depth
    from augkit.errors import KittiFormatError
    from augkit.kitti import load_frame, write_depth

    dd = tmp_path / "depth"
    f = load_frame(KITTI_ROOT, "000004")
    write_depth(dd / "000004.png", complete_depth(f.calib.velo_to_rect(f.points_velo), f.calib.P2, f.image_size))
    out = tmp_path / "o"
    render_dataset(KITTI_ROOT, meshlib, out, frames=["000004"], depth_dir=dd, progress=False)
    rec = _records(out)[0]
    assert rec["depth_source"] == "given" and rec["cars"]
    write_depth(dd / "000004.png", np.zeros((10, 20), np.float32))
    with pytest.raises(KittiFormatError, match="000004.png.*20 x 10"):
        render_dataset(KITTI_ROOT, meshlib, tmp_path / "o2", frames=["000004"], depth_dir=dd, progress=False)
    # Every frame's map is checked before anything is written: a bad map of the later frame
    # stops the run before the earlier one is rendered (the old code wrote 000002 first), and
    # a missing one is named the same way.
    f2 = load_frame(KITTI_ROOT, "000002")
    write_depth(dd / "000002.png", complete_depth(f2.calib.velo_to_rect(f2.points_velo), f2.calib.P2, f2.image_size))
    o3 = tmp_path / "o3"
    with pytest.raises(KittiFormatError, match="000004.png.*depth map is 20 x 10, the image is 1242 x 375"):
        render_dataset(KITTI_ROOT, meshlib, o3, frames=["000002", "000004"], depth_dir=dd, progress=False)
    assert not o3.exists() or not [p for p in o3.rglob("*") if p.is_file()], sorted(o3.rglob("*"))
    (dd / "000004.png").unlink()
    with pytest.raises(KittiFormatError, match="000004.png.*--depth has no depth map for this frame"):
        render_dataset(KITTI_ROOT, meshlib, o3, frames=["000002", "000004"], depth_dir=dd, progress=False)
    assert not o3.exists() or not [p for p in o3.rglob("*") if p.is_file()]


def test_dontcare_noise_changes_only_dontcare_and_cars(meshlib, renderer, tmp_path):
    from augkit.augment import AugmentConfig, Augmenter, FrameInputs, augment_frame
    from augkit.augment.composite import rect_slices
    from augkit.augment.dataset import frame_rng, scene_depth_of
    from augkit.augment.meshlib import MeshLibrary
    from augkit.kitti import load_frame

    f = load_frame(KITTI_ROOT, "000001")
    dc = np.nonzero(f.labels.type == "DontCare")[0]
    assert len(dc)
    lib = MeshLibrary(meshlib)
    renderer.resize(*f.image_size)
    from augkit.augment.shading import ShadingConfig

    off = ShadingConfig(shadow="none", light_match=False, sharpness_match=False)  # (outside the cars: noise only)
    res = augment_frame(
        FrameInputs(f, scene_depth_of(f, None)[0]),
        Augmenter(AugmentConfig(dontcare_noise=True, shading=off), lib, renderer),
        rng=frame_rng(0, f.frame_id),
    )
    inside = np.zeros(f.image.shape[:2], bool)
    for k in dc:
        rs, cs = rect_slices(f.labels.bbox[k], f.image_size)
        inside[rs, cs] = True
    cars = res.mask > len(f.labels)
    changed = (res.image != f.image).any(2)
    assert changed[inside & ~cars].mean() > 0.9
    assert not changed[~inside & ~cars].any()


def test_bad_frame_in_a_worker_is_one_line(meshlib, tmp_path):
    """A truncated scan met in a spawned worker comes back as the one-line error naming it."""
    root = tmp_path / "kitti" / "training"
    for sub in ("image_2", "label_2", "calib", "velodyne"):
        shutil.copytree(KITTI_ROOT / "training" / sub, root / sub)
    v = root / "velodyne" / "000002.bin"
    v.write_bytes(v.read_bytes()[:-6])
    r = _cli(
        [
            "render",
            "--kitti",
            str(root.parent),
            "--meshes",
            str(meshlib),
            "--out",
            str(tmp_path / "o"),
            "--workers",
            "2",
        ]
    )
    assert r.returncode == 2, r.stderr
    err = [ln for ln in r.stderr.splitlines() if ln.startswith("augkit:")]  # (the rest is the progress bar)
    assert len(err) == 1 and "000002.bin" in err[0] and "truncated" in err[0] and "Traceback" not in r.stderr


def test_car_behind_dark_real_car_is_hidden_on_its_whole_box(meshlib, renderer):
    """Car 2 of 000008 is a black car 6 m away: LIDAR gets few returns from its paint and sees
    through its windows, so its depth has holes. A car behind it must still not show through
    anywhere in its 2D box where the pixel's ray meets its 3D box."""
    from augkit.augment import AugmentConfig, Augmenter, FrameInputs, augment_frame
    from augkit.augment.composite import box_entry_depth, rect_slices
    from augkit.augment.dataset import frame_rng, scene_depth_of
    from augkit.augment.meshlib import MeshLibrary
    from augkit.kitti import load_frame
    from augkit.placement import fit_ground_plane

    f = load_frame(KITTI_ROOT, "000008")
    lib = MeshLibrary(meshlib)
    depth, src = scene_depth_of(f, None)
    g = fit_ground_plane(f.calib.velo_to_rect(f.points_velo), rng=np.random.default_rng(0))
    k = 2
    assert f.labels.type[k] == "Car" and f.labels.location[k][2] < 7
    rs, cs = rect_slices(f.labels.bbox[k], f.image_size)
    vs, us = np.mgrid[rs, cs]
    inside = np.isfinite(box_entry_depth(f.labels.boxes[k], us.ravel(), vs.ravel(), f.calib.P2)).reshape(vs.shape)
    assert (depth[rs, cs][inside] == 0).mean() > 0.05  # the holes this test is about
    from augkit.placement import make_placement

    p = make_placement(lib.choice(0), 5.72, 10.03, 0.3, g, f.calib.P2, f.image_size)  # seen in a demo run
    renderer.resize(*f.image_size)
    full = renderer.render([(lib.mesh(0), p.T_cam_from_obj)], f.calib.P2).instance == 1
    assert (full[rs, cs] & inside).sum() > 500  # the new car is behind the real one in the image
    res = augment_frame(
        FrameInputs(f, depth, src),
        Augmenter(AugmentConfig(), lib, renderer),
        rng=frame_rng(0, "000008"),
        placements=[p],
    )
    new_id = res.record["cars"][0]["label_index"] + 1
    assert not (res.mask[rs, cs] == new_id)[inside].any()
    assert (res.image[rs, cs][inside] == f.image[rs, cs][inside]).all()
