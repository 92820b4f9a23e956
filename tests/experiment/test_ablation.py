"""`augkit experiment ablation` end to end on the bundled frames, the issue's tiny split (train
000002, 000004, 000008; val 000000, 000001), cpu_smoke: real build (annotate-shapes ->
extract-meshes -> render through augkit.render), real training, prediction and evaluation.
Two arms (baseline, lifting+synthetic: the two ends of the ablation), one seed and 3 iterations
keep it to about a minute.

* the whole command writes table.md, table.json, recall.png and runs.jsonl, with a progress
  line per stage; the table's numbers are those of `augkit evaluate` run on each run's
  predictions (the product's evaluation command, called separately);
* the mesh library's and the annotation's source frames (MESHLIB/index.jsonl and SHAPES.jsonl
  records name their frame; read here with json alone) are train frames, never val ones;
* a run killed with SIGKILL after its first arm finished and resumed ends with the same
  table.json bytes as the uninterrupted run, without redoing the finished arm;
* a resume with other settings, a second run without --resume and a split naming frames ROOT
  lacks are refused in one line, writing nothing.

Planted bugs, each made a test here fail, then reverted: the build given every frame of ROOT
(``frames=None``) with the leak guard removed (val frame 000001 in SHAPES.jsonl:
test_val_frames_never_reach_the_mesh_library), the settings comparison skipped on --resume
(test_resume_with_other_settings_is_refused), finished runs redone on resume (a runs.jsonl of
one line rewritten: test_kill_and_resume...), the lifting+synthetic arm trained without the
augmented root (test_whole_command...: its runs.jsonl data has one root).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
from click.testing import CliRunner

from cli.main import augkit
from tests.conftest import KITTI_ROOT, REPO

pytestmark = [pytest.mark.render, pytest.mark.slow]

TRAIN, VAL = ("000002", "000004", "000008"), ("000000", "000001")
ARGS = (
    "--preset",
    "cpu_smoke",
    "--device",
    "cpu",
    "--arms",
    "baseline,lifting+synthetic",
    "--seeds",
    "0",
    "--max-iters",
    "3",
)
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    d = tmp_path_factory.mktemp("split")
    (d / "train.txt").write_text("".join(f"{i}\n" for i in TRAIN))
    (d / "val.txt").write_text("".join(f"{i}\n" for i in VAL))
    return f"{d / 'train.txt'},{d / 'val.txt'}"


def _cmd(exp, split, *extra):
    return [
        sys.executable,
        "-m",
        "cli.main",
        "experiment",
        "ablation",
        "--kitti",
        str(KITTI_ROOT),
        "--out",
        str(exp),
        "--split",
        split,
        *ARGS,
        *extra,
    ]


@pytest.fixture(scope="module")
def reference(split, tmp_path_factory):
    exp = tmp_path_factory.mktemp("ref") / "EXP"
    t = time.perf_counter()
    r = subprocess.run(_cmd(exp, split), check=False, capture_output=True, text=True, cwd=REPO, env=ENV, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return exp, r.stderr, time.perf_counter() - t


def test_whole_command_writes_table_figure_and_runs(reference, split, tmp_path):
    exp, err, _ = reference
    for stage in (
        "ablation: hash:",
        "ablation: build:",
        "ablation: [1/2] baseline seed 0: train",
        "ablation: [2/2] lifting+synthetic seed 0: train",
        "ablation: table: wrote",
    ):
        assert stage in err, stage
    assert "ETA" in err.split("[2/2] lifting+synthetic seed 0: train", 1)[1].splitlines()[0]
    table = json.loads((exp / "table.json").read_text())
    assert table["arms"] == ["baseline", "lifting+synthetic"] and table["seeds"] == [0]
    md = (exp / "table.md").read_text()
    assert "| Arm | BEV Easy | BEV Moderate | BEV Hard | 3D Easy | 3D Moderate | 3D Hard |" in md
    assert (exp / "recall.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    runs = [json.loads(ln) for ln in (exp / "runs.jsonl").read_text().splitlines()]
    assert [(r["arm"], r["seed"]) for r in runs] == [("baseline", 0), ("lifting+synthetic", 0)]
    base, syn = runs
    assert base["config"]["lift_warmup_iters"] == 3 and 0 < syn["config"]["lift_warmup_iters"] < 3
    assert len(base["data"]) == 1 and len(syn["data"]) == 2 and syn["data"][1].endswith("aug")
    assert syn["frames"] == 2 * base["frames"] == 6  # the train frames + their augmented copies
    for r in runs:
        assert "commit" in r and len(r["inputs"]["train_frames_sha256"]) == 16
        assert set(r["inputs"]["aug"]) == {"SHAPES.jsonl", "MESHLIB/index.jsonl", "manifest.jsonl"}
    # the table's numbers are augkit evaluate's on each run's predictions
    val_file = split.split(",")[1]
    for arm in table["arms"]:
        j = tmp_path / f"{arm}.json"
        r = CliRunner().invoke(
            augkit,
            [
                "evaluate",
                "--gt",
                str(KITTI_ROOT / "training" / "label_2"),
                "--pred",
                str(exp / "runs" / arm / "seed_0" / "pred"),
                "--split",
                val_file,
                "--json",
                str(j),
            ],
        )
        assert r.exit_code == 0, r.output
        want = json.loads(j.read_text())["Car"]
        for iou in ("strict", "loose"):
            for rs in ("R11", "R40"):
                for m in ("bbox", "aos", "bev", "3d"):
                    got = [table["ap"][arm][iou][rs][m][d]["mean"] for d in ("easy", "moderate", "hard")]
                    assert got == pytest.approx(want[iou][rs][m], abs=1e-4), (arm, iou, rs, m)


def test_val_frames_never_reach_the_mesh_library(reference):
    exp, _, _ = reference
    for path in (exp / "aug" / "MESHLIB" / "index.jsonl", exp / "aug" / "SHAPES.jsonl"):
        frames = [json.loads(ln)["frame"] for ln in path.read_text().splitlines() if ln.strip()]
        assert frames, path  # a library to check: 7 meshes of the train frames
        assert set(frames) <= set(TRAIN) and not set(frames) & set(VAL), (path, sorted(set(frames)))
    # the rendered set is the train frames' only
    assert sorted(p.stem for p in (exp / "aug" / "training" / "image_2").glob("*.png")) == list(TRAIN)


def test_kill_and_resume_gives_the_same_table(reference, split, tmp_path):
    ref, _, _ = reference
    exp = tmp_path / "EXP"
    # Start from the state of an experiment killed after its build (the build is the slow part and
    # is the same bytes for the same seed): its settings, build.json and augmented set.
    exp.mkdir()
    for name in ("experiment.json", "build.json"):
        shutil.copy(ref / name, exp / name)
    for name in ("aug", "data"):
        shutil.copytree(ref / name, exp / name, symlinks=True)
    p = subprocess.Popen(
        _cmd(exp, split, "--resume"), cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    runs = exp / "runs.jsonl"
    try:
        t0 = time.perf_counter()
        while not (runs.is_file() and runs.read_text().count("\n") >= 1):
            assert p.poll() is None, "the experiment ended before it could be killed"
            assert time.perf_counter() - t0 < 300
            time.sleep(0.05)
        p.send_signal(signal.SIGKILL)
    finally:
        p.wait()
    assert p.returncode == -signal.SIGKILL
    assert not (exp / "table.json").exists() and runs.read_text().count("\n") == 1
    first = runs.read_text()
    r = subprocess.run(
        _cmd(exp, split, "--resume"), check=False, capture_output=True, text=True, cwd=REPO, env=ENV, timeout=600
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "[1/2] baseline seed 0: done before" in r.stderr and "build: done before" in r.stderr
    assert runs.read_text().startswith(first)  # the finished run was not redone
    assert (exp / "table.json").read_bytes() == (ref / "table.json").read_bytes()


def _one_line_refusal(args):
    r = CliRunner().invoke(augkit, args)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("augkit: error: "), r.stderr
    return lines[0]


def _tree(d):
    return sorted((str(p.relative_to(d)), p.stat().st_mtime_ns) for p in d.rglob("*") if not p.is_symlink())


def test_resume_with_other_settings_is_refused(reference, split):
    exp, _, _ = reference
    before = _tree(exp)
    base = ["experiment", "ablation", "--kitti", str(KITTI_ROOT), "--out", str(exp), "--split", split]
    line = _one_line_refusal([*base, *ARGS[:-4], "--seeds", "0,1", "--max-iters", "3", "--resume"])
    assert "--resume with other settings" in line and "seeds 0 before, 0,1 now" in line
    line = _one_line_refusal([*base, *ARGS[:-2], "--max-iters", "4", "--resume"])
    assert "max_iters 3 before, 4 now" in line
    line = _one_line_refusal([*base, *ARGS])
    assert "holds an experiment already; pass --resume" in line
    assert _tree(exp) == before


def test_split_frames_missing_from_root_are_one_error(tmp_path):
    (tmp_path / "t.txt").write_text("000002\n000003\n000005\n")
    (tmp_path / "v.txt").write_text("000001\n")
    exp = tmp_path / "EXP"
    line = _one_line_refusal(
        [
            "experiment",
            "ablation",
            "--kitti",
            str(KITTI_ROOT),
            "--out",
            str(exp),
            "--split",
            f"{tmp_path / 't.txt'},{tmp_path / 'v.txt'}",
            *ARGS,
        ]
    )
    assert "2 of the split's 4 frames are missing (2 train, 0 val" in line and "first: 000003, 000005" in line
    assert not exp.exists()


def test_cuda_without_a_gpu_is_one_line(tmp_path, split):
    import torch

    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    line = _one_line_refusal(
        [
            "experiment",
            "ablation",
            "--kitti",
            str(KITTI_ROOT),
            "--out",
            str(tmp_path / "E"),
            "--split",
            split,
            "--preset",
            "cpu_smoke",
            "--device",
            "cuda",
        ]
    )
    assert "--device cuda" in line and "no CUDA device" in line and not (tmp_path / "E").exists()
