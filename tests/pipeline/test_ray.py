"""The Ray executor (``--executor ray``, extra ``[cluster]``) on a local Ray of 2 CPUs.

One Ray session for the module (started here, ~5 s); the CLI runs join it with ``--ray-address``,
so a killed driver is a Ray job dying on a cluster that stays up, as on a real cluster.

Planted bugs, each run once and seen to fail the test named (then reverted):

* ``init`` run before every job instead of once per actor (``_Worker.run`` calling it):
  test_init_runs_once_per_worker_process (a count above 1);
* ``map_unordered`` used when ``ordered``: test_results_in_item_order_and_errors_as_the_job_raised
  (the calibrations come back in finishing order; 40 items of unequal cost);
* the job's exception left to Ray (``_Worker.run`` catching nothing but ZeroDivisionError):
  test_results_in_item_order_and_errors_as_the_job_raised (a RayExecutorError, not the
  KittiFormatError) and test_job_error_is_one_line_at_the_cli (one line, but Ray's
  ``RayTaskError(KittiFormatError): ray::_Worker.run() (pid=...)`` instead of ``calib/000004.txt:3``);
* the token check skipped (``_check_token`` returning at once):
  test_output_folder_not_visible_from_the_workers_is_one_line;
* OPENBLAS_NUM_THREADS left out of the forwarded environment: test_workers_get_the_thread_settings;
* the executor skipping an item (``items[1:]`` into the actor pool):
  test_build_dataset_same_bytes_as_local_workers (the Ray build fails: annotate-shapes misses a record);
* render ignoring its journal on a rerun (``done_before = []`` in ``render_dataset``):
  test_kill_driver_mid_run_then_rerun_same_bytes ("0 done before"; the bytes alone would not
  tell, a rerun of every frame writes the same files).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

ray = pytest.importorskip("ray", reason="the [cluster] extra (Ray) is not installed")

pytestmark = pytest.mark.slow  # two build-dataset runs and a killed one (~100 s on 2 cores)

from augkit.errors import KittiFormatError  # noqa: E402
from augkit.lab.output_tree import output_tree, tree_differences  # noqa: E402
from augkit.pipeline.ray_executor import RayExecutor, RayExecutorError  # noqa: E402
from tests.conftest import KITTI_ROOT, REPO  # noqa: E402

#: The frames of the build-dataset runs: the three with fewest cars (4), for time.
FRAMES = "000001,000002,000004"


@pytest.fixture(scope="module")
def ray_address():
    RayExecutor(2)  # starts the local Ray (num_cpus=2) in this process
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


# -- the executor itself ---------------------------------------------------------------------

_INITS = {"n": 0}


def count_init(tag: str) -> None:
    """Worker init of the tests: counts its calls in this process."""
    _INITS["n"] += 1
    _INITS["tag"] = tag


def pid_and_inits(item):
    return item, os.getpid(), _INITS["n"], _INITS.get("tag")


def env_of(name):
    return os.environ.get(name)


def test_init_runs_once_per_worker_process(ray_address):
    ex = RayExecutor(2)
    out = list(ex.map(pid_and_inits, range(12), init=count_init, init_args=("gl",), ordered=True))
    assert [o[0] for o in out] == list(range(12))
    pids = {o[1] for o in out}
    assert len(pids) == 2 and os.getpid() not in pids  # two actor processes, not this one
    assert {o[2] for o in out} == {1} and {o[3] for o in out} == {"gl"}  # init once in each, before any job
    # Each map has its own actors (new processes): the init of the next stage runs in a fresh one.
    again = list(ex.map(pid_and_inits, range(4), init=count_init, init_args=("space",)))
    assert not {o[1] for o in again} & pids and {o[2] for o in again} == {1}


def _calibs(tmp_path, n):
    """n calibration files: copies of the bundled frames' (of unequal length: some padded)."""
    src = sorted((KITTI_ROOT / "training" / "calib").glob("*.txt"))
    paths = []
    for i in range(n):
        text = src[i % len(src)].read_text()
        p = tmp_path / f"{i:06d}.txt"
        p.write_text(text + "\n" * (20000 * ((i * 7) % 5)))  # unequal work per item
        paths.append(p)
    return paths


def test_results_in_item_order_and_errors_as_the_job_raised(ray_address, tmp_path):
    from augkit.kitti import read_calib

    paths = _calibs(tmp_path, 40)
    ex = RayExecutor(2)
    got = list(ex.map(read_calib, paths, ordered=True))
    want = [read_calib(p) for p in paths]  # the reference: the same reader in this process
    assert [c.P2.tobytes() for c in got] == [c.P2.tobytes() for c in want]
    assert sorted(c.P2.tobytes() for c in ex.map(read_calib, paths)) == sorted(c.P2.tobytes() for c in want)

    bad = tmp_path / "bad.txt"
    bad.write_text(paths[0].read_text().replace("P2:", "P2: 1 2 3\nXX:", 1))
    with pytest.raises(KittiFormatError) as e:
        list(ex.map(read_calib, [*paths[:3], bad], ordered=True))
    with pytest.raises(KittiFormatError) as here:
        read_calib(bad)
    assert str(e.value) == str(here.value) and "\n" not in str(e.value) and str(bad) in str(e.value)
    assert "read_calib" in str(e.value.__cause__)  # the worker's traceback, kept as the cause


def test_workers_get_the_thread_settings(ray_address, monkeypatch):
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "1")
    monkeypatch.setenv("AUGKIT_DATA", str(REPO / "data"))
    ex = RayExecutor(2)
    assert list(ex.map(env_of, ["OPENBLAS_NUM_THREADS", "AUGKIT_DATA"], ordered=True)) == ["1", str(REPO / "data")]


def test_output_folder_not_visible_from_the_workers_is_one_line(ray_address, tmp_path, monkeypatch):
    ex = RayExecutor(2)
    ex.check_shared(tmp_path)
    assert list(ex.map(env_of, ["HOME"])) == [os.environ.get("HOME")]  # visible: runs
    assert not list(tmp_path.iterdir())  # and the token is gone

    # A folder the workers do not see. On one machine every process sees every folder, so the
    # other node's view is made here: the token goes where this process wrote it, then is gone
    # before the workers look (what a worker on a node without the mount finds).
    import augkit.pipeline.ray_executor as rx

    real = rx._write_token

    def write_then_lose(folder):
        path, tok = real(folder)
        os.unlink(path)
        return path, tok

    monkeypatch.setattr(rx, "_write_token", write_then_lose)
    ex = RayExecutor(2)
    ex.check_shared(tmp_path)
    with pytest.raises(RayExecutorError) as e:
        list(ex.map(env_of, ["HOME"]))
    msg = str(e.value)
    assert "\n" not in msg and str(tmp_path) in msg and "filesystem every node mounts" in msg, msg


# -- build-dataset through the CLI -----------------------------------------------------------


def _cli(*args, ray_address=None):
    extra = ["--executor", "ray", "--ray-address", ray_address] if ray_address else []
    cmd = [
        sys.executable,
        "-m",
        "cli.main",
        "build-dataset",
        "--kitti",
        str(KITTI_ROOT),
        "--frames",
        FRAMES,
        "--num-cars",
        "2",
        "--workers",
        "2",
        *extra,
        *args,
    ]
    return cmd


@pytest.fixture(scope="module")
def local_build(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "out"
    r = subprocess.run(_cli("--out", str(out)), cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return output_tree(out)


@pytest.fixture(scope="module")
def ray_build(ray_address, tmp_path_factory):
    """build-dataset --executor ray: the three stages on Ray actors (joining the module's Ray)."""
    out = tmp_path_factory.mktemp("ray") / "out"
    r = subprocess.run(_cli("--out", str(out), ray_address=ray_address), cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out, r


#: Seen once (stop 16, the first clean-clone CI run, full suite): the Ray build's depth_2 and
#: mask_2 of two frames differed from --workers 2 local (image_2, labels, scan and records
#: identical); not reproduced since (stop 17: 4 runs of this module, 4 full-suite runs, 12 render
#: runs on Ray and local, 25 fresh single-process renders, all the same bytes). Only that
#: signature is tolerated, and reported as XFAIL with the pixels that differ (``-rxX``); any other
#: difference (images, labels, scans, records, a missing file) fails. Issue 18 notes it.
_INTERMITTENT = ("training/depth_2/", "training/mask_2/")


def _on_new_cars(ray_tree: dict, local_tree: dict, path: str) -> str:
    """Where the pixels of ``path`` (a depth_2 or mask_2 PNG) that differ lie: on the new cars'
    pixels or elsewhere (the scene's depth, the labelled objects' regions), by either build's
    mask_2 (new cars take the values after the input's label lines): the diagnosis the
    intermittent difference needs."""
    import cv2
    import numpy as np

    frame = path.rsplit("/", 1)[-1].split(".")[0]
    mask_key = f"training/mask_2/{frame}.png"
    n_in = len((KITTI_ROOT / "training" / "label_2" / f"{frame}.txt").read_text().splitlines())
    dec = [cv2.imdecode(np.frombuffer(t[path], np.uint8), cv2.IMREAD_UNCHANGED) for t in (ray_tree, local_tree)]
    masks = [cv2.imdecode(np.frombuffer(t[mask_key], np.uint8), cv2.IMREAD_UNCHANGED) for t in (ray_tree, local_tree)]
    diff = dec[0] != dec[1]
    car = (masks[0] > n_in) | (masks[1] > n_in)
    return f"{path}: {int(diff.sum())} px differ, {int((diff & car).sum())} of them on new-car pixels"


def _same_bytes(ray_tree: dict, local_tree: dict) -> None:
    diff = tree_differences(ray_tree, local_tree)
    both = set(ray_tree) & set(local_tree)
    if diff and all(d.startswith(_INTERMITTENT) and d.split(" ", 1)[0] in both for d in diff):
        where = [_on_new_cars(ray_tree, local_tree, d.split(" ", 1)[0]) for d in diff]
        pytest.xfail(f"the intermittent depth_2/mask_2 difference (issue 18): {diff}; {where}")
    assert not diff, diff


def test_build_dataset_same_bytes_as_local_workers(ray_build, local_build):
    out, r = ray_build
    n_images = sum(k.startswith("training/image_2/") for k in local_build)
    assert len(local_build) > 20 and n_images == len(FRAMES.split(","))
    assert sum(len(c["cars"]) for c in local_build["manifest.jsonl"]) > 0  # cars were inserted
    assert not list(out.rglob(".augkit-ray-token-*"))  # the shared-folder tokens are gone
    _same_bytes(output_tree(out), local_build)


def test_kill_driver_mid_run_then_rerun_same_bytes(ray_address, ray_build, local_build, tmp_path):
    # The first two stages' outputs of the Ray build are kept (build-dataset reuses them), so
    # the driver is killed in the render stage, after its first frame record.
    out = tmp_path / "killed"
    out.mkdir()
    src = ray_build[0]
    for f in ("SHAPES.jsonl", "SHAPES.jsonl.settings.json"):
        shutil.copy2(src / f, out / f)
    shutil.copytree(src / "MESHLIB", out / "MESHLIB")
    cmd = _cli("--out", str(out), ray_address=ray_address)
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    records = out / ".render"
    while time.time() - t0 < 300 and proc.poll() is None and not list(records.glob("[0-9]*.json")):
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_done = len(list(records.glob("[0-9]*.json")))
    assert 0 < n_done < len(FRAMES.split(",")), n_done  # killed mid-run, not before nor after
    assert not (out / "manifest.jsonl").exists()
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert f"{n_done} done before" in r.stdout + r.stderr, r.stdout + r.stderr
    _same_bytes(output_tree(out), local_build)


def test_job_error_is_one_line_at_the_cli(ray_address, ray_build, tmp_path):
    # The bundled frames with 000004's calibration broken on line 3 (P2), rendered with the Ray
    # build's library: the frame is read in a worker, so the error crosses from a Ray actor.
    root = tmp_path / "kitti"
    shutil.copytree(KITTI_ROOT, root)
    calib = root / "training" / "calib" / "000004.txt"
    lines = calib.read_text().splitlines()
    lines[2] = "P2: 1 2 3"
    calib.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "cli.main",
        "render",
        "--kitti",
        str(root),
        "--meshes",
        str(ray_build[0] / "MESHLIB"),
        "--out",
        str(out),
        "--frames",
        FRAMES,
        "--workers",
        "2",
        "--executor",
        "ray",
        "--ray-address",
        ray_address,
    ]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    err = [ln for ln in r.stderr.strip().splitlines() if "|" not in ln]  # (a progress bar aside)
    assert r.returncode == 2 and len(err) == 1, r.stderr
    assert err[0].startswith("augkit: error: ") and f"{calib}:3" in err[0], err
