import json
import shutil
import subprocess
import sys
from pathlib import Path

from tests.conftest import REPO

GOLDEN = Path(__file__).parent / "golden"
AUGKIT = [sys.executable, "-m", "cli.main"]


def run(*args):
    return subprocess.run([*AUGKIT, *map(str, args)], capture_output=True, text=True, cwd=REPO)


def test_evaluate_prints_table_writes_json_and_plot(tmp_path):
    out, png = tmp_path / "res" / "ap.json", tmp_path / "recall.png"
    r = run(
        "evaluate",
        "--gt",
        GOLDEN / "gt",
        "--pred",
        GOLDEN / "pred",
        "--split",
        GOLDEN / "ids.txt",
        "--json",
        out,
        "--plot",
        png,
    )
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split()[:3] == ["class", "iou", "metric"]
    row = next(ln for ln in lines if ln.split()[:3] == ["Car", "strict", "3d"])
    assert row.split()[3:] == ["58.42", "47.34", "50.47", "58.70", "47.09", "50.00"]
    assert lines[-1].startswith("60 frames (0 without predictions)") and str(out) in lines[-1]
    res = json.loads(out.read_text())
    exp = json.loads((GOLDEN / "expected.json").read_text())["results"]["Car"]
    assert abs(res["Car"]["loose"]["R40"]["3d"][1] - exp["iou_0.70_0.50_0.50"]["R40"]["3d"][1]) < 1e-3
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in out.parent.iterdir()) == ["ap.json"]


def test_bad_prediction_one_line_exit_2_no_json(tmp_path):
    shutil.copytree(GOLDEN / "pred", tmp_path / "pred")
    bad = tmp_path / "pred" / "000002.txt"
    bad.write_text(bad.read_text() + "Car 0 0 0 1 2 3 4 1 1 1 1 1 1 0\n")
    out = tmp_path / "ap.json"
    r = run("evaluate", "--gt", GOLDEN / "gt", "--pred", tmp_path / "pred", "--json", out, "--plot", tmp_path / "r.png")
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert "000002.txt:" in r.stderr and "expected 16 columns, got 15" in r.stderr
    assert not out.exists() and not (tmp_path / "r.png").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pred"]


def test_existing_json_is_untouched_on_error(tmp_path):
    out = tmp_path / "ap.json"
    out.write_text("old\n")
    r = run("evaluate", "--gt", GOLDEN / "gt", "--pred", tmp_path / "missing", "--json", out)
    assert r.returncode == 2 and "prediction directory not found" in r.stderr
    assert out.read_text() == "old\n"
    r = run("evaluate", "--gt", GOLDEN / "gt", "--pred", GOLDEN / "pred", "--classes", "Car,Bus")
    assert (
        r.returncode == 2 and r.stderr.strip() == "augkit: error: unknown class 'Bus'; valid: Car, Pedestrian, Cyclist"
    )
    r = run("evaluate", "--gt", GOLDEN / "gt", "--pred", GOLDEN / "pred", "--classes", ",")
    assert r.returncode == 2 and "--classes names no class" in r.stderr


def test_help_lists_evaluate():
    r = run("evaluate", "--help")
    assert r.returncode == 0 and "--plot" in r.stdout and "--split" in r.stdout


def test_prediction_folder_without_any_file_is_refused_unless_allowed(tmp_path):
    (tmp_path / "pred").mkdir()
    r = run("evaluate", "--gt", GOLDEN / "gt", "--pred", tmp_path / "pred")
    assert r.returncode == 2 and "Traceback" not in r.stderr and r.stderr.count("\n") == 1
    assert "no prediction file for any of the 60 frames" in r.stderr and "--allow-no-predictions" in r.stderr
    r = run("evaluate", "--gt", GOLDEN / "gt", "--pred", tmp_path / "pred", "--allow-no-predictions")
    assert r.returncode == 0 and r.stdout.splitlines()[-1].startswith("60 frames (60 without predictions)")
