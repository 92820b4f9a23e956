import numpy as np
import pytest

from augkit.eval import EvaluationError, plot_recall, recall_by_bins
from augkit.kitti import Labels
from augkit.lab.synthetic_eval import make_detections, make_ground_truth


@pytest.fixture(scope="module")
def gt():
    return make_ground_truth(80, np.random.default_rng(11))


def _as_pred(labs):
    return [
        Labels(g.type, g.truncated, g.occluded, g.alpha, g.bbox, g.dims_hwl, g.location, g.rotation_y, np.ones(len(g)))
        for g in labs
    ]


def test_ground_truth_as_prediction_recalls_everything(gt):
    bins = recall_by_bins(gt, _as_pred(gt), difficulty=None)
    n_cars = sum(int((g.type == "Car").sum()) for g in gt)
    for rb in bins.values():
        assert rb.n_gt.sum() == n_cars
        assert np.array_equal(rb.n_recalled, rb.n_gt)
        assert np.all((rb.recall == 1) | np.isnan(rb.recall))


def test_recall_per_bin_counts_the_matched_ground_truth(gt):
    # Keep the predictions of cars nearer than 30 m only: depth bins below 30 m are fully
    # recalled, those beyond not at all.
    pred = [p.select(p.location[:, 2] < 30) for p in _as_pred(gt)]
    d = recall_by_bins(gt, pred, difficulty=None, depth_edges_m=(0, 10, 20, 30, 40, np.inf))["depth"]
    assert d.labels == ["0\u202610", "10\u202620", "20\u202630", "30\u202640", "40+"]
    assert np.array_equal(d.n_recalled[:3], d.n_gt[:3]) and d.n_gt[:3].sum() > 0
    assert np.all(d.n_recalled[3:] == 0)
    # detections far from every car recall nothing
    shifted = [
        Labels(
            p.type,
            p.truncated,
            p.occluded,
            p.alpha,
            p.bbox,
            p.dims_hwl,
            p.location + [500.0, 0, 0],
            p.rotation_y,
            p.score,
        )
        for p in _as_pred(gt)
    ]
    assert recall_by_bins(gt, shifted)["orientation"].n_recalled.sum() == 0


def test_difficulty_filter_and_score_threshold(gt):
    pred = make_detections(gt, np.random.default_rng(0))
    all_ = recall_by_bins(gt, pred, difficulty=None)["depth"]
    mod = recall_by_bins(gt, pred, difficulty="moderate")["depth"]
    easy = recall_by_bins(gt, pred, difficulty="easy")["depth"]
    assert all_.n_gt.sum() > mod.n_gt.sum() > easy.n_gt.sum() > 0
    strict = recall_by_bins(gt, pred, difficulty=None, min_score=0.6)["depth"]
    assert strict.n_recalled.sum() < all_.n_recalled.sum()


def test_orientation_bins_follow_kitti_rotation_y():
    # One car per orientation, ry = -170 .. 170 deg: each 30 deg bin gets what falls in it.
    ry = np.radians(np.arange(-170, 180, 20))
    n = len(ry)
    lab = Labels(
        np.full(n, "Car"),
        np.zeros(n),
        np.zeros(n, np.int64),
        np.zeros(n),
        np.tile([100.0, 100, 200, 200], (n, 1)),
        np.tile([1.5, 1.6, 3.9], (n, 1)),
        np.c_[np.arange(n) * 10.0, np.full(n, 1.6), np.full(n, 20.0)],
        ry,
    )
    o = recall_by_bins([lab], _as_pred([lab]), difficulty=None)["orientation"]
    want = np.histogram(np.degrees(ry), bins=np.arange(-180, 181, 30))[0]
    assert np.array_equal(o.n_gt, want) and np.array_equal(o.n_recalled, want)


def test_bad_arguments(gt):
    with pytest.raises(EvaluationError, match="unknown class 'Bus'"):
        recall_by_bins(gt, gt, cls="Bus")
    with pytest.raises(EvaluationError, match="unknown difficulty 'medium'"):
        recall_by_bins(gt, gt, difficulty="medium")
    with pytest.raises(EvaluationError, match="depth bin edges must increase"):
        recall_by_bins(gt, _as_pred(gt), depth_edges_m=(0, 20, 10))


def test_plot_writes_a_png(gt, tmp_path):
    pred = make_detections(gt, np.random.default_rng(0))
    out = tmp_path / "sub" / "recall.png"
    plot_recall(recall_by_bins(gt, pred), out, title="test")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20000
    assert list(out.parent.iterdir()) == [out]  # no temporary file left behind


def test_bev_iou_threshold_is_strict_at_half():
    # Shift a 4 m long car along its length: IoU = (4 - s) / (4 + s); s = 4/3 gives exactly 0.5.
    def one(s):
        base = Labels(
            np.array(["Car"]),
            np.zeros(1),
            np.zeros(1, np.int64),
            np.zeros(1),
            np.array([[100.0, 100, 200, 200]]),
            np.array([[1.5, 2.0, 4.0]]),
            np.array([[0.0, 1.6, 20.0]]),
            np.zeros(1),
        )
        det = Labels(
            base.type,
            base.truncated,
            base.occluded,
            base.alpha,
            base.bbox,
            base.dims_hwl,
            base.location + [s, 0, 0],
            base.rotation_y,
            np.ones(1),
        )
        return int(recall_by_bins([base], [det], difficulty=None)["depth"].n_recalled.sum())

    assert one(1.0) == 1 and one(1.5) == 0
