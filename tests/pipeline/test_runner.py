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
  never rendered): test_render_killed_mid_run_resumes_to_the_same_bytes (no 000008 outputs,
  "0 done before" is not "1 done before");
* ``LineJournal.start`` dropping the kept lines (``kept_text`` ignored, the file truncated): the
  killed annotate run's record is refitted, not kept:
  test_annotate_killed_mid_frame_resumes_to_the_same_records (the kept record's marker is gone);
* ``settings_mismatch`` without the flattening of nested settings (it names ``config``, with the
  whole config dict twice): test_resume_with_other_settings_is_refused_naming_the_key;
* ``shard_frames`` off by one (``sorted(frames)[k::n]``):
  test_shards_and_workers_give_the_bytes_of_one_run (shard 2/2 empty, frame 000001 never done);
* render's in-process overlap journaling the record it had before the writes completed it
  (the resimulated scan's fields missing): test_shards_and_workers_give_the_bytes_of_one_run
  (``--workers 2`` differs from ``--workers 1`` in the records).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import KITTI_ROOT, REPO
from tests.render.conftest import renderer  # noqa: F401  (skips without offscreen GL)

FRAMES = "000001,000008"


def _cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "cli.main", *args], cwd=REPO, capture_output=True, text=True,
                          env={**os.environ, **(env or {})})


def _tree(out) -> dict:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(Path(out).rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def meshlib(tmp_path_factory):
    from augkit.lab.toy_meshlib import make_test_library

    return make_test_library(tmp_path_factory.mktemp("meshlib"), 3, alphas=(-2.0, 1.4, 2.0))


def _render(meshlib, out, *extra, env=None):
    return _cli("render", "--kitti", str(KITTI_ROOT), "--meshes", str(meshlib), "--out", str(out), "--seed", "5",
                "--frames", FRAMES, *extra, env=env)


@pytest.fixture(scope="module")
def reference(tmp_path_factory, meshlib, renderer):  # noqa: F811
    out = tmp_path_factory.mktemp("ref") / "out"
    r = _render(meshlib, out)
    assert r.returncode == 0, r.stderr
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
    for needle in (str(out / "render_config.json"), "made with other settings", "config.num_cars was 3, now 2",
                   "use another --out"):
        assert needle in err[0], err[0]
    assert _tree(out) == before  # nothing written, nothing removed


@pytest.mark.render
def test_shards_and_workers_give_the_bytes_of_one_run(reference, meshlib, tmp_path):
    ref = _tree(reference)
    out = tmp_path / "shards"
    r = _render(meshlib, out, "--shard", "2/2")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (out / ".render").iterdir()) == ["000008.json"]
    assert not (out / "manifest.jsonl").exists()  # the manifest waits for every shard
    r = _render(meshlib, out, "--shard", "1/2")
    assert r.returncode == 0, r.stderr
    assert _tree(out) == ref
    out2 = tmp_path / "w2"
    r = _render(meshlib, out2, "--workers", "2")
    assert r.returncode == 0, r.stderr
    assert _tree(out2) == ref


@pytest.mark.slow
def test_annotate_killed_mid_frame_resumes_to_the_same_records(tmp_path):
    """Frame 000004 has two cars, fitted by one job: the kill after the first record's journal
    line leaves that line (and only it); the resume keeps it and fits the second car alone."""
    def without_seconds(rec):
        return {k: v for k, v in rec.items() if k != "seconds"}

    def run(out, env=None):
        return _cli("annotate-shapes", "--kitti", str(KITTI_ROOT), "--out", str(out), "--frames", "000004", env=env)

    ref = tmp_path / "ref.jsonl"
    assert run(ref).returncode == 0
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
