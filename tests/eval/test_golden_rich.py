"""The rich golden set (all classes, every difficulty, truncation 0-0.9, DontCare) against the
KITTI devkit's C++ numbers (``golden_rich/README.md``), and the protocol's edges tested *at*
the edge: heights of exactly 40 / 25 px, overlaps of exactly 0.7 / 0.5."""

import ast
import json
from pathlib import Path

import numpy as np
import pytest

import augkit.eval.kitti_eval as ke
from augkit.eval import evaluate_labels, read_eval_labels, recall_by_bins
from augkit.kitti import Labels, read_split
from tests.eval import devkit_reference as ref

RICH = Path(__file__).parent / "golden_rich"
CLASSES = ("Car", "Pedestrian", "Cyclist")
#: Achieved: 2.3e-5 AP (the devkit prints 6 decimals after summing in float32).
TOL = 1e-3


@pytest.fixture(scope="module")
def rich():
    gt, pred, missing = read_eval_labels(RICH / "gt", RICH / "pred", read_split(RICH / "ids.txt"))
    assert missing == [] and len(gt) == 80
    return gt, pred


@pytest.fixture(scope="module")
def expected():
    return json.loads((RICH / "expected.json").read_text())["results"]


def _deviations(res: dict, expected: dict, classes=CLASSES):
    """(class, set, recall, metric, difficulty, got, want) of every expected number."""
    out = []
    for c in classes:
        for e in expected[c].values():
            s = e["set"]
            for r in ("R11", "R40"):
                for m, want in e[r].items():
                    for k, (got, w) in enumerate(zip(res[c][s][r][m], want)):
                        out.append((c, s, r, m, k, got, w))
    return out


def test_rich_set_every_number_matches_devkit(rich, expected):
    rows = _deviations(evaluate_labels(*rich, CLASSES), expected)
    # 3 classes x 2 sets x (R11: 4 metrics, R40: 4 + bev_ahs + 3d_ahs) x 3 difficulties
    assert len(rows) == 180
    bad = [r for r in rows if abs(r[5] - r[6]) > TOL]
    assert not bad, bad[:5]
    # the overlap sets really differ for Pedestrian / Cyclist (loose 0.25 vs strict 0.5)
    for c in ("Pedestrian", "Cyclist"):
        assert expected[c]["iou_0.50_0.25_0.25"]["R40"]["3d"] != expected[c]["iou_0.50_0.50_0.50"]["R40"]["3d"]


def test_loop_reference_matches_devkit_with_its_own_limits(rich, expected):
    # The loop port states the devkit's limits itself (it imports none from augkit.eval).
    tree = ast.parse(Path(ref.__file__).read_text())
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not any(m.startswith("augkit.eval") for m in imported if m), imported
    for c in CLASSES:
        res = {c: ref.evaluate_reference(*rich, c)}
        bad = [r for r in _deviations(res, expected, (c,)) if abs(r[5] - r[6]) > TOL]
        assert not bad, bad[:5]


@pytest.mark.parametrize(
    "plant, moved",
    [
        # the two errors the Car-only golden set could not see
        (("MAX_TRUNCATION", (0.15, 0.3, 0.4)), "hard"),
        (
            ("MIN_OVERLAP", {**ke.MIN_OVERLAP, "Pedestrian": {"strict": (0.5, 0.5, 0.5), "loose": (0.5, 0.3, 0.3)}}),
            "Pedestrian loose",
        ),
        (("MAX_OCCLUSION", (0, 1, 3)), "hard"),
        (("MIN_HEIGHT", (40, 20, 20)), "moderate"),
        (("NEIGHBOUR", {"Car": "Van"}), "Pedestrian"),
    ],
)
def test_planted_protocol_errors_are_caught(rich, expected, monkeypatch, plant, moved):
    # The comparison above is only worth something if it fails for a wrong limit: plant one in
    # the evaluator and check that numbers leave the tolerance.
    monkeypatch.setattr(ke, *plant)
    rows = _deviations(evaluate_labels(*rich, CLASSES), expected)
    bad = [r for r in rows if abs(r[5] - r[6]) > TOL]
    assert len(bad) > 0, plant
    if moved == "hard":
        assert {r[4] for r in bad} == {2}
    elif moved == "Pedestrian loose":
        assert {(r[0], r[1]) for r in bad} == {("Pedestrian", "loose")}
    elif moved == "Pedestrian":
        assert {r[0] for r in bad} == {"Pedestrian"}


# ---- edges, at the edge ----------------------------------------------------------------------


def _car(y1, y2, z=20.0, x=1.0, w=1.6, l=3.9, score=None, typ="Car"):
    return Labels(
        np.array([typ]),
        np.array([0.0 if score is None else -1.0]),
        np.array([0 if score is None else -1]),
        np.array([0.3]),
        np.array([[100.0, y1, 200.0, y2]]),
        np.array([[1.5, w, l]]),
        np.array([[x, 1.6, z]]),
        np.array([0.0]),
        None if score is None else np.array([score]),
    )


@pytest.mark.parametrize(
    "height, valid",
    [
        (40.0, (False, True, True)),  # exactly the easy limit: ignored for easy (devkit: height <= 40)
        (40.01, (True, True, True)),
        (25.0, (False, False, False)),  # exactly the moderate / hard limit
        (25.01, (False, True, True)),
    ],
)
def test_ground_truth_height_limit_is_inclusive(height, valid):
    # 41 frames with one perfectly detected car: AP 100 where it counts, 0 where it is ignored.
    y1 = 100.0
    gt = [_car(y1, y1 + height)] * 41
    pred = [_car(y1, y1 + height, score=0.9)] * 41
    assert gt[0].bbox[0, 3] - gt[0].bbox[0, 1] == pytest.approx(height, abs=1e-12)
    res = evaluate_labels(gt, pred)["Car"]["strict"]["R40"]["3d"]
    assert res == [100.0 if v else 0.0 for v in valid]
    assert ref.evaluate_reference(gt, pred, "Car")["strict"]["R40"]["3d"] == pytest.approx(res)


def test_detection_height_limit_stays_exclusive():
    # The devkit ignores a *detection* only below the limit (`<`): a false positive of exactly
    # 25 px counts at moderate (precision 1/2), one of 24.99 px is ignored.
    gt = [_car(100.0, 200.0)] * 41
    pred = [Labels.concatenate([_car(100.0, 200.0, score=0.9), _car(300.0, 325.0, x=-8.0, score=0.95)])] * 41
    assert evaluate_labels(gt, pred)["Car"]["strict"]["R40"]["3d"][1] == pytest.approx(50.0)
    pred = [Labels.concatenate([_car(100.0, 200.0, score=0.9), _car(300.0, 324.99, x=-8.0, score=0.95)])] * 41
    assert evaluate_labels(gt, pred)["Car"]["strict"]["R40"]["3d"][1] == 100.0


def _bbox_pair_iou(x2_det):
    # a 17 px wide, 40.01 px high detection whose right edge is at x2_det (the gt spans x 100..117)
    return Labels(
        np.array(["Car"]),
        np.array([-1.0]),
        np.array([-1]),
        np.array([0.3]),
        np.array([[x2_det - 17.0, 100.0, x2_det, 140.01]]),
        np.array([[1.5, 1.6, 3.9]]),
        np.array([[1.0, 1.6, 20.0]]),
        np.array([0.0]),
        np.array([0.9]),
    )


def test_bbox_overlap_of_exactly_min_overlap_is_not_a_match():
    gt = Labels(
        np.array(["Car"]),
        np.array([0.0]),
        np.array([0]),
        np.array([0.3]),
        np.array([[100.0, 100.0, 117.0, 140.01]]),
        np.array([[1.5, 1.6, 3.9]]),
        np.array([[1.0, 1.6, 20.0]]),
        np.array([0.0]),
    )
    # shift 3 px: intersection 14 x h, union 20 x h -> IoU exactly 0.7 (560 / 800 in binary too)
    exact = _bbox_pair_iou(120.0)
    assert ke._box_overlap_pairs(exact.bbox, gt.bbox, -1)[0] == 0.7
    assert evaluate_labels([gt] * 41, [exact] * 41)["Car"]["strict"]["R40"]["bbox"] == [0.0] * 3
    nearly = _bbox_pair_iou(119.99)
    assert evaluate_labels([gt] * 41, [nearly] * 41)["Car"]["strict"]["R40"]["bbox"] == [100.0] * 3


def test_bev_overlap_of_exactly_half_is_not_recalled_nor_a_loose_match():
    # Footprints 4 m x 3 m (ry = 0: l along x, w along z) 1 m apart in z: IoU 8 / 16 = 0.5 exactly.
    gt = [_car(100.0, 200.0, z=20.0, w=3.0, l=4.0)]
    at = [_car(100.0, 200.0, z=21.0, w=3.0, l=4.0, score=0.9)]
    inside = [_car(100.0, 200.0, z=20.999, w=3.0, l=4.0, score=0.9)]
    assert ke.bev_iou_pairs(gt[0].boxes, at[0].boxes)[0] == 0.5
    assert recall_by_bins(gt, at, difficulty=None)["depth"].n_recalled.sum() == 0
    assert recall_by_bins(gt, inside, difficulty=None)["depth"].n_recalled.sum() == 1
    # Car loose BEV minimum overlap is 0.5: exactly 0.5 is a false positive plus a miss.
    assert evaluate_labels(gt * 41, at * 41)["Car"]["loose"]["R40"]["bev"] == [0.0] * 3
    assert evaluate_labels(gt * 41, inside * 41)["Car"]["loose"]["R40"]["bev"] == [100.0] * 3
