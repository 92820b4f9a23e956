"""Speed of ``augkit render`` at 1242 x 375 with 3 cars: end to end vs bare pyrender.

Prints, from one run on the bundled frames:

* frames/s end to end (load, depth completion, scene preparation, placement, render,
  composite, PNG writing),
  per-stage time, and the **bare pyrender** time of the same cars at the same poses (stock
  ``OffscreenRenderer``, full frame, one flat colour + depth pass with its default 4x MSAA),
  rendered in the same process right after each frame: the overhead ratio is end-to-end time
  per frame over that bare render time;
* frames/s of ``render_dataset`` with ``--workers 1`` and ``2`` on a 40-frame root (the 5
  bundled frames under 8 ids each): with start-up (spawn, imports, mesh library, GL context)
  and steady (start-up taken out: measured as a 2-frame run's cost beyond its frames), and
  the CPU time per frame of all threads and processes (core-ms: on 2 cores the reader /
  writer threads, llvmpipe's rasteriser threads and the workers share them);
* (printed before the workers) the bare render (the fastest of 5 stock renders per frame:
  less load noise) and the render stage on **pyrender2 0.2.2** (what ``augkit[render]``
  installs) beside **pyrender 0.1.45** (what it replaced): the in-process measurement in a
  fresh subprocess per build and round, in the order A B, B A, ... (2 rounds, or
  ``AUGKIT_BENCH_PYRENDER_ROUNDS``), on the same cars and poses (the same bytes: both
  builds render identically); CPU time beside the wall time, which other load on a shared
  machine swamps. Each build is a copy under
  ``out/bench/`` installed once with ``pip install --no-deps --target`` (needs the package
  index or pip's cache; the rest of the venv is shared) and put first on ``PYTHONPATH``;
  ``AUGKIT_BENCH_PYRENDERS=0`` skips this part.

``AUGKIT_BENCH_REPS`` sets the in-process repetitions (default 3); ``AUGKIT_BENCH_ROOT`` runs
the code of another checkout (a worktree of an older commit) with this script, for before /
after figures from the same script at the same load.

The mesh library is ``$AUGKIT_BENCH_MESHLIB`` if set (e.g. an extract-meshes output),
otherwise a toy library of 4 textured cars of 26k faces each (augkit/lab/toy_meshlib.py).
Timings on a shared machine vary; the load average is printed beside them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as `augkit render` does (cli/render_cmd.py)
import numpy as np  # noqa: E402

# AUGKIT_BENCH_ROOT: another checkout (e.g. a worktree of an older commit) to measure beside this one;
# without it, the installed (editable) augkit.
if os.environ.get("AUGKIT_BENCH_ROOT"):
    sys.path.insert(0, os.environ["AUGKIT_BENCH_ROOT"])

#: The pyrender builds measured beside each other: (label, pip requirements, version).
#: 0.1.45 imports six (pyrender2 does not); its pinned PyOpenGL 3.1.0 is not installed
#: (--no-deps): both run on the venv's PyOpenGL, as `make setup` ran 0.1.45 before.
PYRENDERS = (
    ("pyrender2 0.2.2", ["pyrender2==0.2.2"], "0.2.2"),
    ("pyrender 0.1.45", ["pyrender==0.1.45", "six"], "0.1.45"),
)


def _bare_renderer(W, H):
    from augkit.render.gl import import_pyrender

    pr, _ = import_pyrender()
    return pr, pr.OffscreenRenderer(W, H)


def _bare_render(pr, off, meshes_T, P2, repeat: int = 1) -> tuple[float, float]:
    """(wall, CPU) seconds of one stock render of the scene (after a warm-up render): the
    least of ``repeat`` renders each (the least disturbed by other load). CPU = this
    process's, every thread (llvmpipe rasterises on its own threads)."""
    K = P2[:, :3]
    t2 = np.linalg.solve(K, P2[:, 3])
    scene = pr.Scene(bg_color=np.zeros(4), ambient_light=np.ones(3))
    pose = np.diag([1.0, -1.0, -1.0, 1.0])
    pose[:3, 3] = -t2
    scene.add(pr.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5, znear=0.5, zfar=300), pose=pose)
    for pm, T in meshes_T:
        scene.add(pm, pose=T)
    off.render(scene, pr.RenderFlags.FLAT)  # warm: uploads meshes / textures
    best, best_cpu = np.inf, np.inf
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        off.render(scene, pr.RenderFlags.FLAT)
        best, best_cpu = min(best, time.perf_counter() - t), min(best_cpu, time.process_time() - c)
    return best, best_cpu


def _in_process(root, lib, cfg, frames, tmp, bare_repeat: int = 1):
    """End-to-end, bare-render and per-stage times of ``process_frame`` on every frame,
    ``AUGKIT_BENCH_REPS`` times (after one warm-up pass): (e2e, bare, n_cars, stages, pyrender,
    the bare OffscreenRenderer). Keep the last alive: deleting an EGL OffscreenRenderer
    terminates the display that the process renderer shares (EGL_BAD_DISPLAY after)."""
    from augkit.augment import dataset as D
    from augkit.kitti import load_frame, read_calib, resolve_root

    out = tmp / "out"
    out.mkdir()
    D._init_worker(lib, cfg, str(resolve_root(root)), str(out), 0, None, False, None)
    pr = off = None
    stages: dict = {}
    e2e, bare, bare_cpu, n_cars = [], [], [], []
    reps = int(os.environ.get("AUGKIT_BENCH_REPS", "3"))
    for rep in range(reps + 1):  # rep 0 warms up (GL context, mesh uploads)
        D._STATE["seed"] = rep
        for fid in frames:
            t = {}
            t0 = time.perf_counter()
            rec = D.process_frame(fid, timings=t)
            dt = time.perf_counter() - t0
            if not rec["cars"]:
                continue
            if off is None:
                W, H = load_frame(root, fid).image_size
                pr, off = _bare_renderer(W, H)
            P2 = read_calib(resolve_root(root) / "calib" / f"{fid}.txt").P2
            items = []
            for c in rec["cars"]:
                T = np.vstack([np.array(c["T_cam_from_obj"]), [0, 0, 0, 1]])
                items.append((pr.Mesh.from_trimesh(lib.mesh(c["mesh_index"]), smooth=False), T))
            b, b_cpu = _bare_render(pr, off, items, P2, bare_repeat)
            if rep == 0:
                continue
            e2e.append(dt)
            bare.append(b)
            bare_cpu.append(b_cpu)
            n_cars.append(len(rec["cars"]))
            for k, v in t.items():
                stages[k] = stages.get(k, 0.0) + v
            # As in a fresh run, the next rep writes new files (renaming over an existing file
            # makes ext4 flush it first: 1-3 ms a file that a real run does not pay).
            for sub, ext in D._OUTPUTS:
                (out / "training" / sub / f"{fid}.{ext}").unlink(missing_ok=True)
    return e2e, (bare, bare_cpu), n_cars, stages, pr, off


def _pyrender_copy(label, reqs, version) -> Path | None:
    """A folder holding only this pyrender build (``pip install --no-deps --target``), made
    once under out/bench/; None (with the reason printed) if pip cannot get it."""
    repo = Path(os.environ.get("AUGKIT_BENCH_ROOT", Path(__file__).resolve().parents[1]))
    dest = repo / "out" / "bench" / reqs[0].replace("==", "-")
    if (dest / "pyrender" / "version.py").exists():
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    part = Path(tempfile.mkdtemp(prefix=dest.name + ".", dir=dest.parent))  # renamed when complete
    r = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(part), *reqs],
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        print(f"  {label}: not measured, pip could not install {' '.join(reqs)}: {r.stderr.strip().splitlines()[-1:]}")
        return None
    part.rename(dest)
    return dest


def _compare_pyrenders(lib_dir, rounds: int = 2) -> None:
    """The in-process measurement (bare render, render stage, end to end) once per pyrender
    build and round, each in a fresh process with that build first on PYTHONPATH; the order
    turns every round (A B, B A, ...) so that a drift of machine load hits both alike."""
    copies = [(label, _pyrender_copy(label, reqs, v), v) for label, reqs, v in PYRENDERS]
    copies = [c for c in copies if c[1] is not None]
    if len(copies) < 2:
        return
    got: dict = {label: [] for label, _, _ in copies}
    for i in range(rounds):
        for label, path, version in copies if i % 2 == 0 else copies[::-1]:
            env = dict(
                os.environ,
                _AUGKIT_BENCH_CHILD="1",
                AUGKIT_BENCH_MESHLIB=str(lib_dir),
                PYTHONPATH=os.pathsep.join([str(path), *filter(None, [os.environ.get("PYTHONPATH")])]),
            )
            r = subprocess.run([sys.executable, __file__], env=env, capture_output=True, text=True)
            if r.returncode != 0:
                raise RuntimeError(f"{label}: the bench subprocess failed:\n{r.stderr[-2000:]}")
            res = json.loads(r.stdout.strip().splitlines()[-1])
            if res["version"] != version or not res["file"].startswith(str(path)):
                raise RuntimeError(f"{label}: the subprocess imported pyrender {res['version']} from {res['file']}")
            got[label].append(res)
    load = os.getloadavg()[0]
    print(
        f"pyrender builds, same cars and poses ({rounds} rounds, order A B / B A, {got[copies[0][0]][0]['n']} frames "
        f"each, a fresh process each; load average {load:.1f}), ms/frame; bare render = the fastest of 5 stock "
        f"renders per frame (CPU: all its threads)):"
    )
    keys = ("bare", "bare_cpu", "render", "e2e")
    mean = {label: {k: np.mean([r[k] for r in rs]) for k in keys} for label, rs in got.items()}
    for label, m in mean.items():
        rounds_bare = " / ".join(f"{r['bare'] * 1e3:.1f}" for r in got[label])
        print(
            f"  {label:16s} bare render {m['bare'] * 1e3:6.1f} (rounds {rounds_bare}; CPU {m['bare_cpu'] * 1e3:.1f})   "
            f"render stage {m['render'] * 1e3:6.1f}   end to end {m['e2e'] * 1e3:6.1f}"
        )
    (a, ma), (b, mb) = list(mean.items())[:2]
    per_round = " / ".join(f"{x['bare'] / y['bare']:.2f}" for x, y in zip(got[a], got[b]))
    print(
        f"  {a} / {b}: bare render x{ma['bare'] / mb['bare']:.3f} (rounds {per_round}; CPU "
        f"x{ma['bare_cpu'] / mb['bare_cpu']:.3f}), render stage x{ma['render'] / mb['render']:.3f}, "
        f"end to end x{ma['e2e'] / mb['e2e']:.3f}"
    )


def main() -> None:
    import cv2

    cv2.setNumThreads(1)
    from augkit.augment import AugmentConfig
    from augkit.augment import dataset as D
    from augkit.augment.meshlib import MeshLibrary
    from augkit.kitti import list_frames, resolve_root
    from augkit.resources import bundled_kitti_root

    root = bundled_kitti_root()
    tmp = Path(tempfile.mkdtemp(prefix="bench_render_"))
    lib_dir = os.environ.get("AUGKIT_BENCH_MESHLIB")
    if lib_dir is None:
        from augkit.lab.toy_meshlib import make_test_library

        lib_dir = make_test_library(tmp / "meshlib", 4, subdivisions=3)
        print(
            "note: toy library (4 cars of augkit/lab/toy_meshlib.py); the README's render table used the 7 meshes "
            "of `make demo`: AUGKIT_BENCH_MESHLIB=out/demo/augmented/MESHLIB python bench/bench_render.py"
        )
    lib = MeshLibrary(lib_dir)
    lib.validate()
    faces = [len(lib.mesh(i).faces) for i in range(len(lib))]
    cfg = AugmentConfig(num_cars=3)
    frames = list_frames(root)

    # -- in-process, per stage -------------------------------------------------------------
    child = bool(os.environ.get("_AUGKIT_BENCH_CHILD"))  # one pyrender build's figures for _compare_pyrenders
    e2e, (bare, bare_cpu), n_cars, stages, pr, _bare_off = _in_process(root, lib, cfg, frames, tmp, 5 if child else 1)
    reps = int(os.environ.get("AUGKIT_BENCH_REPS", "3"))
    if child:
        import pyrender

        print(
            json.dumps(
                {
                    "version": pyrender.__version__,
                    "file": pyrender.__file__,
                    "n": len(e2e),
                    "bare": float(np.mean(bare)),
                    "bare_cpu": float(np.mean(bare_cpu)),
                    "render": stages.get("render", 0.0) / len(e2e),
                    "e2e": float(np.mean(e2e)),
                }
            )
        )
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
        return
    n = len(e2e)
    load = os.getloadavg()[0]
    print(
        f"meshes: {len(lib)} ({min(faces)}-{max(faces)} faces); {n} augmented frames at 1242x375 "
        f"(mean {np.mean(n_cars):.2f} cars/frame); load average {load:.1f} on {os.cpu_count()} cores"
    )
    print(f"end to end   {np.mean(e2e) * 1e3:7.1f} ms/frame  ({1 / np.mean(e2e):.2f} frames/s)")
    print(
        f"bare pyrender {np.mean(bare) * 1e3:6.1f} ms/frame  (same cars and poses, stock OffscreenRenderer, full frame)"
    )
    print(f"overhead ratio end-to-end / bare render: {np.mean(e2e) / np.mean(bare):.2f}x")
    print(
        "render stage (every GL pass of the frame: joint, re-renders, alone) "
        f"{stages.get('render', 0.0) / n * 1e3:.1f} ms "
        f"= {stages.get('render', 0.0) / n / np.mean(bare):.2f}x the bare render"
    )
    print("where the time goes (ms/frame):")
    order = [
        ("load", "load: image PNG decode, labels, calib, velodyne read + to the rectified frame"),
        ("depth_completion", "depth completion from LIDAR (augkit.depth)"),
        ("scene", "scene: road plane RANSAC, labelled objects' regions, occluder map, point sort"),
        ("placement", "placement: ray sampling and rejection tests (tries), exact tests"),
        ("render", "render: every GL pass"),
        ("composite", "composite: depth test, soft-edge blend, depth / mask / labels"),
        ("shading", "shading: contact shadow, light gain, edge blur (augkit.augment.shading)"),
        ("shading_blend", "  (of shading: the one-pixel soft-edge blend, in composite before)"),
        ("shading_calibration", "  (in scene: the frame's real-car contact ratio and edge spread)"),
        ("lidar", "lidar: --lidar resim, the scan sees the new cars (augkit.augment.lidar)"),
        ("lidar_cpu", "  (of lidar: CPU time of its thread; the rest is waiting for a core)"),
        ("write", "write: 3 PNG encodes, label, calib + velodyne copies, record"),
    ]
    for k, what in order:
        print(f"  {k:17s} {stages.get(k, 0.0) / n * 1e3:7.1f}   {what}")
    from augkit.render import get_renderer

    print(
        f"GL passes per frame: {stages.get('renders', 0) / n:.2f} joint (re-rendered after an exact test drops a car) "
        f"+ {stages.get('renders_alone', 0) / n:.2f} alone (full silhouettes of cars another new car overlaps); "
        f"{getattr(get_renderer(1242, 375), 'n_derived', 0) / (len(frames) * (reps + 1)):.2f} of them cut out of a "
        "recent render "
        f"instead (no GL pass)"
    )

    # -- pyrender2 beside pyrender 0.1.45 ---------------------------------------------------
    if os.environ.get("AUGKIT_BENCH_PYRENDERS", "1") != "0":
        _compare_pyrenders(lib_dir, int(os.environ.get("AUGKIT_BENCH_PYRENDER_ROUNDS", "2")))

    # -- workers scaling ------------------------------------------------------------------
    import resource

    big = tmp / "kitti40" / "training"
    for sub, ext in (("image_2", "png"), ("label_2", "txt"), ("calib", "txt"), ("velodyne", "bin")):
        (big / sub).mkdir(parents=True)
        for j in range(8):
            for fid in frames:
                os.symlink(resolve_root(root) / sub / f"{fid}.{ext}", big / sub / f"{j}{fid[1:]}.{ext}")
    few = sorted(p.stem for p in (big / "image_2").glob("*.png"))[:2]

    def cpu() -> float:
        a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

    rows = {}
    for w in (1, 2):
        t0, c0 = time.perf_counter(), cpu()
        D.render_dataset(big.parent, lib_dir, tmp / f"few{w}", cfg=cfg, workers=w, progress=False, frames=few)
        t1, c1 = time.perf_counter(), cpu()
        s = D.render_dataset(big.parent, lib_dir, tmp / f"w{w}", cfg=cfg, workers=w, progress=False)
        t2, c2 = time.perf_counter(), cpu()
        # start-up (spawn, imports, library, GL context) is what a 2-frame run costs beyond
        # its frames: the steady rate is the 40-frame run's extra time over its 38 extra frames
        steady = (t2 - t1 - (t1 - t0)) / (s.n_frames - len(few))
        rows[w] = ((t2 - t1) / s.n_frames, steady, (c2 - c1 - (c1 - c0)) / (s.n_frames - len(few)))
    load = os.getloadavg()[0]
    print(f"render_dataset on {s.n_frames} frames (the 5 bundled frames under 8 ids), load average {load:.1f}:")
    for w, (whole, steady, core) in rows.items():
        print(
            f"  --workers {w}: {whole * 1e3:6.1f} ms/frame with start-up ({1 / whole:.2f} frames/s), "
            f"{steady * 1e3:6.1f} ms/frame steady ({1 / steady:.2f} frames/s), {core * 1e3:6.1f} core-ms/frame steady"
        )
    print(
        f"  --workers 2 / --workers 1: x{rows[1][0] / rows[2][0]:.2f} with start-up, x{rows[1][1] / rows[2][1]:.2f} "
        "steady"
    )
    print(
        f"pipeline ratio (--workers 1, steady: reader and writer threads overlap the render) "
        f"{rows[1][1] * 1e3:.1f} ms/frame = {rows[1][1] / np.mean(bare):.2f}x the bare render"
    )
    import shutil

    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
