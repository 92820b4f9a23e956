"""The KITTI evaluator against the devkit's C++ numbers (the bundled golden set) and a loop
port of the devkit, plus its input checks.

Planted bug these tests catch (run once, reverted): R40 averaged over the sample points 0..39
instead of 1..40 (``curve[:-1]``, an off-by-one): test_golden_every_number_matches_devkit
and the crowded-frame comparisons with the loop port fail (see also test_golden_rich.py)."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from augkit.errors import AugkitError, KittiFormatError
from augkit.eval import EvaluationError, evaluate, evaluate_labels, read_eval_labels, thresholds_from_scores
from augkit.eval.kitti_eval import AHS_METRICS, METRICS
from augkit.kitti import Labels, format_labels, read_split
from augkit.lab.synthetic_eval import make_detections, make_ground_truth, write_dirs
from tests.eval.devkit_reference import evaluate_reference, get_thresholds
from tests.eval.stress import stress_frames

GOLDEN = Path(__file__).parent / "golden"
SETS = {"strict": "iou_0.70_0.70_0.70", "loose": "iou_0.70_0.50_0.50"}


def _max_diff(a: dict, b: dict) -> float:
    return max(abs(x - y) for s in a for r in a[s] for m in a[s][r] for x, y in zip(a[s][r][m], b[s][r][m]))


@pytest.fixture(scope="module")
def golden():
    gt, pred, missing = read_eval_labels(GOLDEN / "gt", GOLDEN / "pred", read_split(GOLDEN / "ids.txt"))
    assert missing == []
    return gt, pred


# ---- known answers ------------------------------------------------------------------------


def test_golden_every_number_matches_devkit(golden):
    res = evaluate_labels(*golden, ["Car"])["Car"]
    exp = json.loads((GOLDEN / "expected.json").read_text())["results"]["Car"]
    n = 0
    for s, key in SETS.items():
        for r in ("R11", "R40"):
            for m, want in exp[key][r].items():
                got = res[s][r][m]
                # achieved 2e-5 (the devkit prints 6 decimals after float32 sums)
                assert np.allclose(got, want, atol=1e-3, rtol=0), (s, r, m, got, want)
                n += 3
    assert n == 2 * (4 + 6) * 3  # per IoU set: R11 4 metrics, R40 4 + bev_ahs + 3d_ahs


def test_golden_through_files_same_as_in_memory(golden):
    a = evaluate(GOLDEN / "gt", GOLDEN / "pred", read_split(GOLDEN / "ids.txt"))["Car"]
    b = evaluate_labels(*golden)["Car"]
    assert a == b


def test_reference_port_matches_golden(golden):
    # The loop port used below as the oracle is itself checked against the C++ numbers.
    ref = evaluate_reference(*golden, "Car")
    exp = json.loads((GOLDEN / "expected.json").read_text())["results"]["Car"]
    for s, key in SETS.items():
        for m in ("bbox", "aos", "bev", "3d"):
            assert np.allclose(ref[s]["R40"][m], exp[key]["R40"][m], atol=1e-3, rtol=0)


@pytest.mark.parametrize("cls", ["Car", "Pedestrian", "Cyclist"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_devkit_loops_on_crowded_frames(seed, cls):
    # Shared candidates (sequential matching), exact duplicates, tied scores, heights on the
    # limits, small detections of other classes, DontCare: the vectorised matcher must give
    # the devkit's numbers.
    gts, dets = stress_frames(np.random.default_rng(seed), 40, cls)
    fast = evaluate_labels(gts, dets, [cls])[cls]
    ref = evaluate_reference(gts, dets, cls)
    assert _max_diff(fast, ref) < 1e-9


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), cls=st.sampled_from(["Car", "Pedestrian", "Cyclist"]))
def test_matches_devkit_loops_property(seed, cls):
    gts, dets = stress_frames(np.random.default_rng(seed), 8, cls)
    assert _max_diff(evaluate_labels(gts, dets, [cls])[cls], evaluate_reference(gts, dets, cls)) < 1e-9


def test_ground_truth_as_prediction_scores_100(tmp_path):
    gt = make_ground_truth(60, np.random.default_rng(7))
    pred = [lab.select(lab.type != "DontCare") for lab in gt]
    pred = [
        Labels(
            p.type,
            p.truncated,
            p.occluded,
            p.alpha,
            p.bbox,
            p.dims_hwl,
            p.location,
            p.rotation_y,
            np.linspace(0.9, 0.1, len(p)),
        )
        for p in pred
    ]
    write_dirs(tmp_path, gt, pred)
    gl, _, _ = read_eval_labels(tmp_path / "gt", tmp_path / "pred")
    # every difficulty has at least 40 valid cars, so the R40 cap does not bite
    from augkit.eval.kitti_eval import MAX_OCCLUSION, MAX_TRUNCATION, MIN_HEIGHT

    for k in range(3):
        n = sum(
            int(
                (
                    (g.type == "Car")
                    & (g.occluded <= MAX_OCCLUSION[k])
                    & (g.truncated <= MAX_TRUNCATION[k])
                    & (g.bbox[:, 3] - g.bbox[:, 1] >= MIN_HEIGHT[k])
                ).sum()
            )
            for g in gl
        )
        assert n > 40, (k, n)
    res = evaluate(tmp_path / "gt", tmp_path / "pred")["Car"]
    for s in ("strict", "loose"):
        for r in ("R11", "R40"):
            for m in METRICS + AHS_METRICS:
                assert res[s][r][m] == [100.0, 100.0, 100.0], (s, r, m, res[s][r][m])


def _one_car_frames(n):
    gt = Labels(
        np.array(["Car"]),
        np.array([0.0]),
        np.array([0]),
        np.array([0.3]),
        np.array([[100.0, 100, 200, 180]]),
        np.array([[1.5, 1.6, 3.9]]),
        np.array([[1.0, 1.6, 20.0]]),
        np.array([0.35]),
    )
    pred = Labels(
        gt.type, gt.truncated, gt.occluded, gt.alpha, gt.bbox, gt.dims_hwl, gt.location, gt.rotation_y, np.array([0.5])
    )
    return [gt] * n, [pred] * n


def test_below_40_cars_r40_is_capped():
    # n <= 40 ground-truth objects give n thresholds (getThresholds takes one per TP), so even
    # perfect detections reach R40 = (n - 1) / 40 and R11 = ceil(n / 4) / 11 (for n < 41); 41 reach 100.
    res = evaluate_labels(*_one_car_frames(10))["Car"]["strict"]
    assert res["R40"]["3d"] == pytest.approx([22.5] * 3)
    assert res["R11"]["3d"] == pytest.approx([300 / 11] * 3)
    res = evaluate_labels(*_one_car_frames(40))["Car"]["strict"]
    assert res["R40"]["3d"] == pytest.approx([97.5] * 3) and res["R11"]["3d"] == pytest.approx([1000 / 11] * 3)
    res = evaluate_labels(*_one_car_frames(41))["Car"]["strict"]
    assert res["R40"]["3d"] == [100.0] * 3


def test_thresholds_match_devkit_loop():
    rng = np.random.default_rng(3)
    for _ in range(200):
        n_gt = int(rng.integers(1, 300))
        m = int(rng.integers(0, n_gt + 1))
        scores = rng.choice(rng.random(max(m // 3, 1)), m) if rng.random() < 0.5 else rng.random(m)
        assert thresholds_from_scores(scores, n_gt).tolist() == get_thresholds(list(scores), n_gt)


def test_dontcare_removes_false_positives_in_the_image_plane_only():
    gt, pred = _one_car_frames(41)
    # One extra detection per frame, far from the car, inside a DontCare region in 2D.
    dc = Labels(
        np.array(["DontCare"]),
        np.array([-1.0]),
        np.array([-1]),
        np.array([-10.0]),
        np.array([[500.0, 100, 600, 200]]),
        -np.ones((1, 3)),
        np.full((1, 3), -1000.0),
        np.array([-10.0]),
    )
    fp = Labels(
        np.array(["Car"]),
        np.array([-1.0]),
        np.array([-1]),
        np.array([0.0]),
        np.array([[510.0, 110, 590, 190]]),
        np.array([[1.5, 1.6, 3.9]]),
        np.array([[8.0, 1.6, 30.0]]),
        np.array([0.0]),
        np.array([0.9]),
    )
    gt2 = [Labels.concatenate([g, dc]) for g in gt]
    pred2 = [Labels.concatenate([p, fp]) for p in pred]
    with_dc = evaluate_labels(gt2, pred2)["Car"]["strict"]["R40"]
    assert with_dc["bbox"] == [100.0] * 3 and with_dc["aos"][0] == pytest.approx(100 * (1 + np.cos(0.0)) / 2)
    assert with_dc["bev"][0] == pytest.approx(50.0) and with_dc["3d"][0] == pytest.approx(50.0)
    without = evaluate_labels(gt, pred2)["Car"]["strict"]["R40"]
    assert without["bbox"][0] == pytest.approx(50.0)


def test_neighbour_class_and_small_detections_are_ignored_not_false():
    gt, pred = _one_car_frames(41)
    van = Labels(
        np.array(["Van"]),
        np.array([0.0]),
        np.array([0]),
        np.array([0.0]),
        np.array([[700.0, 100, 800, 200]]),
        np.array([[2.0, 1.9, 5.0]]),
        np.array([[-6.0, 1.6, 25.0]]),
        np.array([0.0]),
    )
    as_car = Labels(
        np.array(["Car"]),
        np.array([-1.0]),
        np.array([-1]),
        van.alpha,
        van.bbox,
        van.dims_hwl,
        van.location,
        van.rotation_y,
        np.array([0.9]),
    )
    tiny = Labels(
        np.array(["Car"]),
        np.array([-1.0]),
        np.array([-1]),
        np.array([0.0]),
        np.array([[900.0, 100, 920, 120]]),
        np.array([[1.5, 1.6, 3.9]]),
        np.array([[12.0, 1.6, 60.0]]),
        np.array([0.0]),
        np.array([0.95]),
    )
    res = evaluate_labels(
        [Labels.concatenate([g, van]) for g in gt], [Labels.concatenate([p, as_car, tiny]) for p in pred]
    )["Car"]["strict"]["R40"]
    assert res["3d"] == [100.0] * 3


def test_aos_is_none_without_orientations():
    gt, pred = _one_car_frames(41)
    pred = [
        Labels(
            p.type, p.truncated, p.occluded, np.array([-10.0]), p.bbox, p.dims_hwl, p.location, p.rotation_y, p.score
        )
        for p in pred
    ]
    res = evaluate_labels(gt, pred)["Car"]["strict"]["R40"]
    assert res["aos"] == [None] * 3 and res["bbox"] == [100.0] * 3


def test_result_layout(golden):
    res = evaluate_labels(*golden, ["Car", "Pedestrian"])
    assert set(res) == {"Car", "Pedestrian"}
    for per_set in res.values():
        assert set(per_set) == {"strict", "loose"}
        for per_r in per_set.values():
            assert set(per_r) == {"R11", "R40"}
            for per_m in per_r.values():
                assert set(per_m) == set(METRICS + AHS_METRICS)
                assert all(len(v) == 3 for v in per_m.values())
    # no pedestrian is predicted: AP 0, not an error
    assert res["Pedestrian"]["loose"]["R40"]["3d"] == [0.0, 0.0, 0.0]
    json.dumps(res)


def test_synthetic_set_is_deterministic():
    a = make_ground_truth(20, np.random.default_rng(1))
    b = make_ground_truth(20, np.random.default_rng(1))
    assert [format_labels(x) for x in a] == [format_labels(x) for x in b]
    pa = make_detections(a, np.random.default_rng(2))
    pb = make_detections(b, np.random.default_rng(2))
    assert [format_labels(x) for x in pa] == [format_labels(x) for x in pb]


# ---- input handling -----------------------------------------------------------------------


@pytest.fixture
def golden_copy(tmp_path):
    shutil.copytree(GOLDEN / "gt", tmp_path / "gt")
    shutil.copytree(GOLDEN / "pred", tmp_path / "pred")
    shutil.copy(GOLDEN / "ids.txt", tmp_path / "ids.txt")
    return tmp_path


def test_missing_prediction_file_means_no_detections(golden_copy):
    victim = golden_copy / "pred" / "000003.txt"
    victim.unlink()
    gt, pred, missing = read_eval_labels(golden_copy / "gt", golden_copy / "pred")
    assert missing == ["000003"]
    a = evaluate_labels(gt, pred)
    victim.write_text("")
    b = evaluate(golden_copy / "gt", golden_copy / "pred")
    assert a == b
    full = evaluate(GOLDEN / "gt", GOLDEN / "pred")
    assert a != full


def test_prediction_without_score_is_an_error(golden_copy):
    p = golden_copy / "pred" / "000005.txt"
    lines = p.read_text().splitlines()
    lines[1] = " ".join(lines[1].split()[:15])
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(KittiFormatError, match=r"pred/000005\.txt:2: expected 16 columns, got 15"):
        evaluate(golden_copy / "gt", golden_copy / "pred")


def test_ground_truth_with_scores_is_an_error(golden_copy):
    with pytest.raises(KittiFormatError, match=r"pred/000000\.txt:1: expected 15 columns, got 16"):
        evaluate(golden_copy / "pred", golden_copy / "pred")


def test_no_prediction_file_for_any_frame_is_refused_unless_allowed(golden_copy, tmp_path):
    empty = tmp_path / "empty_pred"
    empty.mkdir()
    with pytest.raises(
        EvaluationError,
        match=r"empty_pred: no prediction file for any of the 60 frames "
        r"\(expected e\.g\. .*empty_pred/000000\.txt\)",
    ):
        evaluate(golden_copy / "gt", empty)
    res = evaluate(golden_copy / "gt", empty, allow_no_predictions=True)["Car"]
    assert res["strict"]["R40"]["3d"] == [0.0, 0.0, 0.0]
    # one file is enough to be a real prediction folder
    shutil.copy(golden_copy / "pred" / "000000.txt", empty / "000000.txt")
    assert len(read_eval_labels(golden_copy / "gt", empty)[2]) == 59


def test_unknown_object_type_in_a_prediction_is_a_line_error(golden_copy):
    p = golden_copy / "pred" / "000004.txt"
    lines = p.read_text().splitlines()
    lines[2] = "Cars " + lines[2].split(" ", 1)[1]
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(
        KittiFormatError,
        match=r"pred/000004\.txt:3: column 'type': expected an object type "
        r"\(Car, Van, .*DontCare\), got 'Cars'",
    ):
        evaluate(golden_copy / "gt", golden_copy / "pred")


def test_bad_inputs_name_the_problem(golden_copy):
    with pytest.raises(EvaluationError, match="unknown class 'Truck'; valid: Car, Pedestrian, Cyclist"):
        evaluate(golden_copy / "gt", golden_copy / "pred", classes=["Truck"])
    with pytest.raises(EvaluationError, match="prediction directory not found"):
        evaluate(golden_copy / "gt", golden_copy / "nope")
    with pytest.raises(EvaluationError, match="no frames to evaluate"):
        evaluate(golden_copy / "gt", golden_copy / "pred", ids=[])
    with pytest.raises(KittiFormatError, match="999999.txt: label file not found"):
        evaluate(golden_copy / "gt", golden_copy / "pred", ids=["000000", "999999"])
    assert issubclass(EvaluationError, AugkitError)


def test_eval_imports_no_heavy_or_gpu_module():
    import subprocess
    import sys

    from tests.conftest import REPO

    code = (
        "import sys\n"
        "for m in ('torch', 'pyrender', 'OpenGL', 'trimesh', 'numba', 'shapely'):\n"
        "    sys.modules[m] = None  # any import of these now raises ImportError\n"
        "from augkit.eval import evaluate\n"
        f"r = evaluate({str(GOLDEN / 'gt')!r}, {str(GOLDEN / 'pred')!r})\n"
        "print('matplotlib' in sys.modules, round(r['Car']['strict']['R40']['3d'][1], 2))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0 and r.stdout.split() == ["False", "47.09"], r.stderr
