"""Per-frame overhead of ``--executor ray`` against the local spawn pool, ``--workers 2``.

The same render stage (``render_dataset``, 3 cars a frame) on a 40-frame root (the 5 bundled
frames under 8 ids each), once on :class:`~augkit.pipeline.executors.LocalExecutor` (spawned
processes) and once on :class:`~augkit.pipeline.ray_executor.RayExecutor` (Ray actors on a local
Ray of 2 CPUs started once in this process, as a cluster is up before a job joins it). The runs
are paired (local ray, ray local, ... for ``AUGKIT_BENCH_PAIRS`` pairs, default 2) so that
the load of a shared machine falls on both alike. Each figure has two parts, as in
bench_render.py: **with start-up** (the run's wall time over its frames: spawn / actor start,
imports, mesh library, GL context) and **steady** (start-up taken out: the 40-frame run's time
beyond a 2-frame run's, over its 38 extra frames). Printed: ms/frame of each, the ratio
ray / local, the overhead in ms/frame, the start-up difference, the time to start Ray, and
whether both executors wrote the same bytes (every file; timing keys of JSON left out).

Needs the ``[cluster]`` extra (``make setup`` installs it). The mesh library is
``$AUGKIT_BENCH_MESHLIB`` if set (e.g. ``out/demo/augmented/MESHLIB``), otherwise the toy
library of augkit/lab/toy_meshlib.py (4 textured cars). 75 s on 2 free cores (several times that on a loaded machine).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as `augkit render` does (cli/render_cmd.py)

from augkit.lab.output_tree import output_tree  # noqa: E402


def main() -> None:
    try:
        import ray  # noqa: F401
    except ImportError:
        raise SystemExit("bench_executors: needs the [cluster] extra (pip install 'augkit[cluster]')") from None
    from augkit.augment import AugmentConfig
    from augkit.augment import dataset as D
    from augkit.kitti import list_frames, resolve_root
    from augkit.pipeline.executors import LocalExecutor
    from augkit.pipeline.ray_executor import RayExecutor
    from augkit.resources import bundled_kitti_root

    workers = 2
    pairs = int(os.environ.get("AUGKIT_BENCH_PAIRS", "2"))
    root = resolve_root(bundled_kitti_root())
    tmp = Path(tempfile.mkdtemp(prefix="bench_executors_"))
    lib_dir = os.environ.get("AUGKIT_BENCH_MESHLIB")
    if lib_dir is None:
        from augkit.lab.toy_meshlib import make_test_library

        lib_dir = make_test_library(tmp / "meshlib", 4, subdivisions=3)
        lib_note = "toy library (4 cars of augkit/lab/toy_meshlib.py)"
    else:
        lib_note = f"library {lib_dir}"
    frames = list_frames(root)
    big = tmp / "kitti40" / "training"
    for sub, ext in (("image_2", "png"), ("label_2", "txt"), ("calib", "txt"), ("velodyne", "bin")):
        (big / sub).mkdir(parents=True)
        for j in range(8):
            for fid in frames:
                os.symlink(root / sub / f"{fid}.{ext}", big / sub / f"{j}{fid[1:]}.{ext}")
    few = sorted(p.stem for p in (big / "image_2").glob("*.png"))[:2]
    cfg = AugmentConfig(num_cars=3)

    t0 = time.perf_counter()
    RayExecutor(workers)  # the local Ray, started once
    ray_start = time.perf_counter() - t0
    make = {"local": lambda: LocalExecutor(workers), "ray": lambda: RayExecutor(workers)}

    def run(kind: str, i: int):
        a = time.perf_counter()
        D.render_dataset(
            big.parent,
            lib_dir,
            tmp / f"{kind}_few_{i}",
            cfg=cfg,
            workers=workers,
            progress=False,
            frames=few,
            executor=make[kind](),
        )
        b = time.perf_counter()
        s = D.render_dataset(
            big.parent, lib_dir, tmp / f"{kind}_{i}", cfg=cfg, workers=workers, progress=False, executor=make[kind]()
        )
        c = time.perf_counter()
        n = s.n_frames
        return (c - b) / n, (c - b - (b - a)) / (n - len(few)), (c - b) - n * (c - b - (b - a)) / (n - len(few)), n

    def dispatch(kind: str) -> tuple[float, float]:
        """(start-up s, ms per item) of a job that does nothing (``abs``): the executor's own cost."""
        ex = make[kind]()
        a = time.perf_counter()
        list(ex.map(abs, range(workers), ordered=True))
        b = time.perf_counter()
        list(ex.map(abs, range(workers + 1000), ordered=True))
        c = time.perf_counter()
        return (b - a), (c - b - (b - a)) / 1000 * 1e3

    noop = {k: dispatch(k) for k in ("local", "ray")}
    rows: dict[str, list] = {"local": [], "ray": []}
    for i in range(pairs):  # local ray, ray local, ...
        for kind in ("local", "ray") if i % 2 == 0 else ("ray", "local"):
            rows[kind].append(run(kind, i))
    same = output_tree(tmp / "local_0") == output_tree(tmp / "ray_0")
    load = os.getloadavg()[0]
    import numpy as np

    med = {k: np.median(np.array([r[:3] for r in v]), axis=0) for k, v in rows.items()}
    n = rows["local"][0][3]
    print(
        f"render stage, --workers {workers}, {n} frames (5 bundled frames under 8 ids), 3 cars/frame, {lib_note}; "
        f"{pairs} runs per executor (paired, median); load average {load:.1f} on {os.cpu_count()} cores"
    )
    for k in ("local", "ray"):
        whole, steady, start = med[k]
        print(
            f"  {k:5s}: {whole * 1e3:6.1f} ms/frame with start-up, {steady * 1e3:6.1f} ms/frame steady, "
            f"start-up {start:5.2f} s"
        )
    (wl, sl, ul), (wr, sr, ur) = med["local"], med["ray"]
    print(
        f"  ray / local: x{wr / wl:.3f} with start-up, x{sr / sl:.3f} steady; overhead "
        f"{(sr - sl) * 1e3:+.1f} ms/frame steady, {(wr - wl) * 1e3:+.1f} ms/frame with start-up, "
        f"start-up {ur - ul:+.2f} s"
    )
    print(
        f"  a job that does nothing (abs), 1000 items: local {noop['local'][1]:.3f} ms/item (start-up "
        f"{noop['local'][0]:.2f} s), ray {noop['ray'][1]:.3f} ms/item (start-up {noop['ray'][0]:.2f} s)"
    )
    print(f"  starting the local Ray (once, ray.init num_cpus={workers}): {ray_start:.2f} s")
    print(f"  same bytes, local vs ray (every file, timing keys left out): {'yes' if same else 'NO'}")
    shutil.rmtree(tmp, ignore_errors=True)
    if not same:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
