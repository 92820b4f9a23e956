"""table.json / table.md / recall.png from runs' evaluations with non-zero AP (the golden set of
tests/eval: 60 frames with predictions, the devkit's known answers).

References: every cell is recomputed here from :func:`augkit.eval.evaluate_labels` run directly
on each "seed"'s predictions (two prediction sets: the golden one and the golden one with the
last 20 frames' detections dropped), the mean and sample standard deviation by the textbook
formula, and the Markdown layout read back as ROI-10D Table 3's (rows = arms; BEV easy /
moderate / hard, then 3D easy / moderate / hard, IoU 0.7).

Planted bugs, each made a test here fail, then reverted: the spread as the population standard
deviation (ddof 0), the paper table reading the loose IoU set, the BEV and 3D columns swapped,
R40 written under the R11 heading, the recall mean taken over the first seed only.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from augkit.eval import evaluate_labels, read_eval_labels, recall_by_bins
from augkit.experiment.table import (
    aggregate,
    plot_arms_recall,
    table_markdown,
    write_table,
)
from augkit.kitti import Labels
from tests.conftest import REPO

GOLDEN = REPO / "tests" / "eval" / "golden"


def _recall_dict(bins):
    return {
        k: {
            "edges": [None if np.isinf(e) else float(e) for e in b.edges],
            "labels": b.labels,
            "quantity": b.quantity,
            "n_gt": [int(x) for x in b.n_gt],
            "n_recalled": [int(x) for x in b.n_recalled],
            "recall": [None if np.isnan(x) else float(x) for x in b.recall],
        }
        for k, b in bins.items()
    }


@pytest.fixture(scope="module")
def runs():
    gt, pred, _ = read_eval_labels(GOLDEN / "gt", GOLDEN / "pred")
    fewer = pred[:40] + [Labels.empty(with_score=True)] * (len(pred) - 40)
    out = {}
    for s, p in ((0, pred), (1, fewer)):
        out[s] = {
            "ap": evaluate_labels(gt, p, ["Car"])["Car"],
            "recall": _recall_dict(recall_by_bins(gt, p, difficulty=None)),
        }
    return out


@pytest.fixture(scope="module")
def table(runs):
    # two arms: "lifting" = both seeds, "baseline" = seed 0 twice (zero spread)
    evals = {"baseline": {0: runs[0], 1: runs[0]}, "lifting": {0: runs[0], 1: runs[1]}}
    ap, rec = aggregate(evals)
    return {
        "class": "Car",
        "settings": {
            "split": {"name": "golden", "n_train": 0, "n_val": 60},
            "preset": "cpu_smoke",
            "max_iters": 1,
            "device": "cpu",
            "num_cars": 3,
        },
        "arms": ["baseline", "lifting"],
        "seeds": [0, 1],
        "ap": ap,
        "recall": rec,
    }


def test_every_cell_is_mean_and_sample_std_of_the_runs(runs, table):
    a0, a1 = runs[0]["ap"], runs[1]["ap"]
    assert a0["strict"]["R40"]["3d"][1] > a1["strict"]["R40"]["3d"][1] > 0  # the two seeds differ, not zero
    n = 0
    for iou in ("strict", "loose"):
        for r in ("R11", "R40"):
            for m in ("bbox", "aos", "bev", "3d"):
                for k, d in enumerate(("easy", "moderate", "hard")):
                    v = [a0[iou][r][m][k], a1[iou][r][m][k]]
                    cell = table["ap"]["lifting"][iou][r][m][d]
                    assert cell["per_seed"] == pytest.approx(v, abs=1e-4)
                    assert cell["mean"] == pytest.approx((v[0] + v[1]) / 2, abs=1e-4)
                    assert cell["spread"] == pytest.approx(abs(v[0] - v[1]) / np.sqrt(2), abs=1e-4)  # ddof 1, n = 2
                    assert table["ap"]["baseline"][iou][r][m][d]["spread"] == 0.0
                    n += 1
    assert n == 48


def test_markdown_leads_with_the_papers_layout(runs, table):
    md = table_markdown(table)
    lines = md.splitlines()
    i = lines.index("## BEV / 3D AP at IoU 0.7, R11 (the layout of ROI-10D Table 3)")
    assert lines[i + 2] == "| Arm | BEV Easy | BEV Moderate | BEV Hard | 3D Easy | 3D Moderate | 3D Hard |"
    row = lines[i + 5]
    assert row.startswith("| lifting | ")
    cells = [c.strip() for c in row.strip("|").split("|")][1:]
    a0, a1 = runs[0]["ap"]["strict"]["R11"], runs[1]["ap"]["strict"]["R11"]
    want = [(a0[m][k] + a1[m][k]) / 2 for m in ("bev", "3d") for k in range(3)]
    got = [float(re.match(r"([\d.]+) ± ([\d.]+)", c).group(1)) for c in cells]
    assert got == pytest.approx(want, abs=0.006)
    j = lines.index("## BEV / 3D AP at IoU 0.7, R40")
    r40 = [float(c.split("±")[0]) for c in lines[j + 5].strip("|").split("|")[1:]]
    b0, b1 = runs[0]["ap"]["strict"]["R40"], runs[1]["ap"]["strict"]["R40"]
    assert r40 == pytest.approx([(b0[m][k] + b1[m][k]) / 2 for m in ("bev", "3d") for k in range(3)], abs=0.006)
    assert "mean ± sample standard deviation over 2 seeds" in md
    assert sum(1 for ln in lines if ln.startswith("## All metrics")) == 4


def test_json_and_figure_are_written(tmp_path, runs, table):
    write_table(tmp_path, table)
    back = json.loads((tmp_path / "table.json").read_text())
    assert back == json.loads(json.dumps(table))
    rec = back["recall"]["lifting"]["depth"]
    n_gt = np.array(rec["n_gt"])
    per = [runs[s]["recall"]["depth"]["recall"] for s in (0, 1)]
    for b in np.flatnonzero(n_gt):
        assert rec["recall_mean"][b] == pytest.approx((per[0][b] + per[1][b]) / 2, abs=1e-4)
    plot_arms_recall(back["recall"], tmp_path / "recall.png", title="golden")
    data = (tmp_path / "recall.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
