"""The stage runner (augkit.pipeline.runner) through real stages on the bundled frames: a run
killed with SIGKILL mid-run and resumed ends with the bytes of an uninterrupted run (render,
whose journal is one file per frame, and annotate-shapes, whose journal is one appended JSONL
file); a resume with other settings is refused with one line naming the key; shards and
workers give the bytes of one in-process run.

The kills are planted at a known point with the runner's test hook ``AUGKIT_TEST_CRASH_AFTER=N``
(SIGKILL of the process running the items right after the N-th record is journaled), so the
tests do not race a polling loop.

Planted bugs, each run once and seen to fail the test named (then reverted):

* ``FileJournal.has`` true for every key once the journal folder exists (a resume skips frames
  never rendered): test_render_killed_mid_run_resumes_to_the_same_bytes (the resume fails,
  000008 has no record);
* ``LineJournal.add`` buffering the line instead of one ``os.write`` per record (lost at the
  kill): test_annotate_killed_mid_frame_resumes_to_the_same_records (the journal is empty);
* ``settings_mismatch`` without the flattening of nested settings (it names ``config``, with the
  whole config dict twice): test_resume_with_other_settings_is_refused_naming_the_key;
* ``shard_frames`` off by one (``sorted(frames)[k::n]``):
  test_shards_and_workers_give_the_bytes_of_one_run (even the one-shard reference misses a frame);
* render's in-process overlap journaling the record it had before the writes completed it
  (the resimulated scan's fields missing): test_shards_and_workers_give_the_bytes_of_one_run
  (``--workers 2`` differs from the in-process run in the records).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import FRAMES as FRAMES_ALL
from tests.conftest import KITTI_ROOT, REPO
from tests.render.conftest import renderer  # noqa: F401  (skips without offscreen GL)

FRAMES = "000001,000008"


def _cli(*args, env=None):
    return subprocess.run(
        [sys.executable, "-m", "cli.main", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {})},
    )


def _tree(out) -> dict:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(Path(out).rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def meshlib(tmp_path_factory):
    from augkit.lab.toy_meshlib import make_test_library

    return make_test_library(tmp_path_factory.mktemp("meshlib"), 3, alphas=(-2.0, 1.4, 2.0))


def _render(meshlib, out, *extra, env=None):
    return _cli(
        "render",
        "--kitti",
        str(KITTI_ROOT),
        "--meshes",
        str(meshlib),
        "--out",
        str(out),
        "--seed",
        "5",
        "--frames",
        FRAMES,
        *extra,
        env=env,
    )


def _render_here(meshlib, out, **kw):
    """The same run in this process (the CLI's defaults are AugmentConfig's)."""
    from augkit.augment import render_dataset

    return render_dataset(KITTI_ROOT, meshlib, out, seed=5, frames=FRAMES.split(","), progress=False, **kw)


@pytest.fixture(scope="module")
def reference(tmp_path_factory, meshlib, renderer):  # noqa: F811
    out = tmp_path_factory.mktemp("ref") / "out"
    assert _render_here(meshlib, out).complete
    recs = [json.loads(x) for x in (out / "manifest.jsonl").read_text().splitlines()]
    assert [x["frame"] for x in recs] == FRAMES.split(",") and sum(len(x["cars"]) for x in recs) > 0
    return out


@pytest.mark.render
def test_render_killed_mid_run_resumes_to_the_same_bytes(reference, meshlib, tmp_path):
    out = tmp_path / "killed"
    r = _render(meshlib, out, env={"AUGKIT_TEST_CRASH_AFTER": "1"})
    assert r.returncode == -9, (r.returncode, r.stderr)  # SIGKILL: no clean-up ran
    assert sorted(p.name for p in (out / ".render").iterdir()) == ["000001.json"]
    assert not (out / "manifest.jsonl").exists()
    r = _render(meshlib, out)
    assert r.returncode == 0, r.stderr
    assert "1 done before" in r.stdout, r.stdout
    assert _tree(out) == _tree(reference)


@pytest.mark.render
def test_resume_with_other_settings_is_refused_naming_the_key(reference, meshlib, tmp_path):
    out = tmp_path / "o"
    shutil.copytree(reference, out)
    before = _tree(out)
    r = _render(meshlib, out, "--num-cars", "2")
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("augkit: error: "), r.stderr
    for needle in (
        str(out / "render_config.json"),
        "made with other settings",
        "config.num_cars was 3, now 2",
        "use another --out",
    ):
        assert needle in err[0], err[0]
    assert _tree(out) == before  # nothing written, nothing removed


@pytest.mark.render
def test_shards_and_workers_give_the_bytes_of_one_run(reference, meshlib, tmp_path):
    from augkit.pipeline.executors import LocalExecutor
    from augkit.pipeline.runner import parse_shard

    ref = _tree(reference)
    out = tmp_path / "shards"
    assert not _render_here(meshlib, out, shard=parse_shard("2/2")).complete
    assert sorted(p.name for p in (out / ".render").iterdir()) == ["000008.json"]
    assert not (out / "manifest.jsonl").exists()  # the manifest waits for every shard
    assert _render_here(meshlib, out, shard=parse_shard("1/2")).complete
    assert _tree(out) == ref
    out2 = tmp_path / "w2"
    assert _render_here(meshlib, out2, executor=LocalExecutor(2)).complete
    assert _tree(out2) == ref


@pytest.mark.slow
def test_annotate_killed_mid_frame_resumes_to_the_same_records(tmp_path):
    """Frame 000004 has two cars, fitted by one job: the kill after the first record's journal
    line leaves that line (and only it); the resume keeps it and fits the second car alone."""

    def without_seconds(rec):
        return {k: v for k, v in rec.items() if k != "seconds"}

    def run(out, env=None):
        return _cli("annotate-shapes", "--kitti", str(KITTI_ROOT), "--out", str(out), "--frames", "000004", env=env)

    from augkit.annotate.pipeline import annotate_frames

    ref = tmp_path / "ref.jsonl"
    annotate_frames(KITTI_ROOT, ["000004"], ref, progress=False)
    out = tmp_path / "S.jsonl"
    r = run(out, env={"AUGKIT_TEST_CRASH_AFTER": "1"})
    assert r.returncode == -9, (r.returncode, r.stderr)
    journal = out.with_name(out.name + ".partial")
    kept = journal.read_text().splitlines()
    assert len(kept) == 1 and not out.exists()
    marked = json.loads(kept[0]) | {"seconds": 321.0}  # a refit would overwrite it
    journal.write_text(json.dumps(marked, sort_keys=True) + "\n")
    r = run(out)
    assert r.returncode == 0, r.stderr
    got = [json.loads(x) for x in out.read_text().splitlines()]
    want = [json.loads(x) for x in ref.read_text().splitlines()]
    assert [x["label_index"] for x in got] == [x["label_index"] for x in want] and len(got) == 2
    assert marked in got  # kept, not refitted
    assert [without_seconds(x) for x in got] == [without_seconds(x) for x in want]
    assert not journal.exists()


def _no_ray_cli(*args):
    """The CLI as on an install without the 'cluster' extra (ray cannot be imported)."""
    code = "import sys; sys.modules['ray'] = None; from cli.main import main; main()"
    return subprocess.run([sys.executable, "-c", code, *args], cwd=REPO, capture_output=True, text=True)


@pytest.mark.parametrize("command", ["annotate-shapes", "extract-meshes", "render", "build-dataset"])
def test_executor_options_bad_use_is_one_line(command, tmp_path):
    """--executor ray without Ray: the project's missing-extra line naming 'cluster', exit 2; and
    --ray-address without --executor ray: one usage line. Nothing written in either case.
    Planted bug: cli_executor without its Ray check (the executor's own ImportError message
    instead of the extra line) fails the first assertion."""
    out = tmp_path / "o"
    args = {
        "annotate-shapes": ["--out", str(out / "S.jsonl")],
        "extract-meshes": ["--shapes", str(REPO / "data" / "missing.jsonl"), "--out", str(out)],
        "render": ["--meshes", str(tmp_path), "--out", str(out)],
        "build-dataset": ["--out", str(out)],
    }[command]
    r = _no_ray_cli(command, "--kitti", str(KITTI_ROOT), *args, "--executor", "ray")
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == (
        f"augkit: error: augkit {command} needs the 'cluster' extra (no module named 'ray'): "
        "pip install 'augkit[cluster]'"
    ), r.stderr
    r = _cli(command, "--kitti", str(KITTI_ROOT), *args, "--ray-address", "localhost:6379")
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "--ray-address needs --executor ray" in err[0], r.stderr
    assert not out.exists()


def test_one_frames_parser_for_every_command(tmp_path):
    """--frames of annotate-shapes, render, build-dataset and predict: one parser
    (augkit.kitti.parse_frame_ids), one message (render's used to be annotate's AnnotateError,
    predict's its own split on commas, unpadded). Known answers: '4, 000008' is frames 000004
    and 000008, a split file is its lines. Planted bug: the ids not zero-padded
    (``return ids``) fails the first assertion."""
    from augkit.errors import OptionError
    from augkit.kitti import parse_frame_ids

    assert parse_frame_ids("4, 000008") == ["000004", "000008"]
    split = tmp_path / "val.txt"
    split.write_text("000002\n8\n")
    assert parse_frame_ids(str(split)) == ["000002", "000008"]
    assert parse_frame_ids(None) is None and parse_frame_ids(None, KITTI_ROOT) == list(FRAMES_ALL)
    with pytest.raises(OptionError):
        parse_frame_ids("4,x")
    want = "augkit: error: --frames: expected comma-separated frame ids or a split file, got '4,x'"
    out = tmp_path / "o"
    for args in (
        ["render", "--kitti", str(KITTI_ROOT), "--meshes", str(tmp_path), "--out", str(out)],
        ["predict", "--checkpoint", str(tmp_path / "c.pt"), "--data", str(KITTI_ROOT), "--out", str(out)],
    ):
        r = _cli(*args, "--frames", "4,x")
        assert r.returncode == 2 and r.stderr.strip() == want, (args[0], r.stderr)
    assert not out.exists()
