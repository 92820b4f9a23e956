"""Figures of docs/experiment.md: the whole `augkit experiment ablation` on a CPU, and the
paper_gpu iteration measured on a CPU with the estimate of its GPU time derived from it.

    .venv/bin/python bench/bench_experiment.py                 # both parts (about 8-10 min on 2 loaded cores)
    .venv/bin/python bench/bench_experiment.py --part smoke    # the whole command only
    .venv/bin/python bench/bench_experiment.py --part paper    # the paper_gpu measurement only

``smoke``: the command on the bundled frames, the tiny split of issue 19 (train 000002, 000004,
000008; val 000000, 000001), ``--preset cpu_smoke --device cpu`` with every other option at its
default (3 arms x 3 seeds, 40 iterations per run), in a fresh process; prints the wall time and
the time of each stage, writes docs/experiment_recall.png and docs/experiment_table_smoke.md.

``paper``: one paper_gpu training iteration on a CPU (1 thread), batch 1 (the paper's 8 does not
fit the shared machine's memory; the work is linear in the batch): data loading (PNG decode,
LIDAR completion, resize to the 600-pixel short side) timed apart from the forward + backward +
SGD step, and the FLOPs of that step counted by torch.utils.flop_counter (convolutions and
matrix products). The GPU time per arm and seed is then an ESTIMATE: the trainer loads batches
in its main process, so an iteration is the measured CPU loading of 8 frames plus 8 x the counted
FLOPs at an assumed sustained GPU throughput (a range, stated), times 200k iterations.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TRAIN, VAL = ("000002", "000004", "000008"), ("000000", "000001")
#: Assumed sustained throughput of the paper_gpu step on one data-centre GPU (fp32 weights, TF32
#: convolutions, GroupNorm, batch 8): a range, not a measurement.
GPU_TFLOPS_ASSUMED = (20.0, 60.0)


def smoke() -> None:
    from augkit.resources import bundled_kitti_root

    tmp = Path(tempfile.mkdtemp(prefix="bench_experiment_"))
    try:
        (tmp / "train.txt").write_text("".join(f"{i}\n" for i in TRAIN))
        (tmp / "val.txt").write_text("".join(f"{i}\n" for i in VAL))
        exp = tmp / "EXP"
        cmd = [
            sys.executable,
            "-m",
            "cli.main",
            "experiment",
            "ablation",
            "--kitti",
            str(bundled_kitti_root()),
            "--out",
            str(exp),
            "--split",
            f"{tmp / 'train.txt'},{tmp / 'val.txt'}",
            "--preset",
            "cpu_smoke",
            "--device",
            "cpu",
        ]
        print("== the whole command:", " ".join(cmd[3:]).replace(str(tmp), "TMP"))
        t = time.perf_counter()
        r = subprocess.run(
            cmd, check=False, capture_output=True, text=True, cwd=REPO, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"}
        )
        wall = time.perf_counter() - t
        if r.returncode != 0:
            sys.exit(r.stderr[-4000:])
        build = json.loads((exp / "build.json").read_text())
        runs = [json.loads(ln) for ln in (exp / "runs.jsonl").read_text().splitlines()]
        s_it = []
        for ru in runs:
            recs = [
                json.loads(ln)
                for ln in (exp / "runs" / ru["arm"] / f"seed_{ru['seed']}" / "train" / "metrics.jsonl")
                .read_text()
                .splitlines()
            ]
            s_it += [x["sec_per_iter"] for x in recs[1:]]  # the first window holds the frames' first decode
        sec = {k: [ru["seconds"][k] for ru in runs] for k in ("train", "predict", "evaluate")}
        load = os.getloadavg()[0]
        print(f"wall {wall:.0f} s ({wall / 60:.1f} min) for {len(runs)} runs, load average {load:.1f} at the end")
        print(
            f"build (annotate-shapes -> extract-meshes -> render, 3 train frames): {build['seconds']:.0f} s, "
            f"{build['n_meshes']} meshes, {build['n_cars']} new cars"
        )
        for k, v in sec.items():
            print(f"{k:9s} per run: median {sorted(v)[len(v) // 2]:.1f} s, range {min(v):.1f}-{max(v):.1f} s")
        s_it.sort()
        print(f"training s/iter (cpu_smoke, batch 2, 1 thread): median {s_it[len(s_it) // 2]:.3f}")
        shutil.copy(exp / "recall.png", REPO / "docs" / "experiment_recall.png")
        md = (exp / "table.md").read_text()
        (REPO / "docs" / "experiment_table_smoke.md").write_text(
            "<!-- written by bench/bench_experiment.py --part smoke: the tiny split, cpu_smoke, 40 iterations -->\n"
            + md
        )
        print("wrote docs/experiment_recall.png, docs/experiment_table_smoke.md")
        print(re.sub(r"(?s)\n## BEV / 3D AP at IoU 0.7, R40.*", "", md))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def paper(iters: int = 1) -> None:
    import numpy as np
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from augkit.resources import bundled_kitti_root
    from augkit.train.config import override, paper_gpu
    from augkit.train.data import collate, list_frame_refs, load_sample
    from augkit.train.losses import compute_losses
    from augkit.train.trainer import build_model, make_optimizer

    torch.set_num_threads(1)
    full = paper_gpu()
    cfg = override(full, {"batch_size": 1, "lift_warmup_iters": 0})  # the lifting loss (the longer branch)
    refs = list_frame_refs([bundled_kitti_root()])
    model = build_model(cfg)
    opt = make_optimizer(model, cfg)
    n_par = sum(p.numel() for p in model.parameters())
    print(
        f"== paper_gpu on the CPU (1 thread), batch 1: {n_par / 1e6:.1f} M parameters, short side "
        f"{cfg.train_short_side}; "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    # Loading (what the trainer does per frame in its main process), over every bundled frame twice.
    t_load = []
    for rep in range(2):
        for k, ref in enumerate(refs):
            t0 = time.perf_counter()
            load_sample(ref, cfg, np.random.default_rng([rep, k]), train=True)
            t_load.append(time.perf_counter() - t0)
    print(
        f"  loading per frame: median {np.median(t_load):.3f} s, range {min(t_load):.3f}-{max(t_load):.3f} s "
        f"({len(t_load)} loads)"
    )
    # The step: forward + backward + SGD; the first one is counted by the FLOP counter.
    t_step, flops = [], None
    for it in range(iters):
        rng = np.random.default_rng([0, it])
        samples = [load_sample(refs[(it + 2) % len(refs)], cfg, rng, train=True)]
        batch = collate(samples)
        t1 = time.perf_counter()
        with FlopCounterMode(display=False) if flops is None else contextlib.nullcontext() as fc:
            loss, _ = compute_losses(model, samples, batch, 30_000, rng)
            opt.zero_grad(set_to_none=True)
            loss.backward()
        if flops is None:
            flops = fc.get_total_flops()
        opt.step()
        t_step.append(time.perf_counter() - t1)
        print(f"  step {it}: {t_step[-1]:.1f} s ({samples[0].size[0]}x{samples[0].size[1]} input)")
    load1, step1 = float(np.median(t_load)), float(np.median(t_step))
    b = full.batch_size
    print(
        f"measured per image: load {load1:.2f} s, step {step1:.1f} s on 1 CPU thread; {flops / 1e12:.2f} TFLOP per "
        "image "
        f"(forward + backward) = {flops / step1 / 1e9:.0f} GFLOP/s on this CPU"
    )
    print(
        f"paper_gpu iteration (batch {b}) on this CPU: about {b * (load1 + step1):.0f} s "
        f"-> {full.max_iters} iterations = {full.max_iters * b * (load1 + step1) / 86400:.0f} days (extrapolated)"
    )
    lo, hi = GPU_TFLOPS_ASSUMED
    gpu = [b * flops / (t * 1e12) for t in (hi, lo)]
    it_s = [b * load1 + g for g in gpu]
    print(
        f"ESTIMATE on one GPU at an assumed {lo:.0f}-{hi:.0f} TFLOP/s sustained: compute {gpu[0]:.2f}-{gpu[1]:.2f} s "
        f"+ loading {b * load1:.2f} s (8 frames in the trainer's main process) = {it_s[0]:.2f}-{it_s[1]:.2f} "
        "s/iteration"
    )
    print(
        f"ESTIMATE per arm and seed ({full.max_iters} iterations): {full.max_iters * it_s[0] / 3600:.0f}-"
        f"{full.max_iters * it_s[1] / 3600:.0f} h (of which loading {full.max_iters * b * load1 / 3600:.0f} h)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--part", choices=["all", "smoke", "paper"], default="all")
    ap.add_argument("--iters", type=int, default=1, help="timed paper_gpu steps (about 2-3 min each on a loaded core)")
    a = ap.parse_args()
    if a.part in ("all", "smoke"):
        smoke()
    if a.part in ("all", "paper"):
        paper(a.iters)


if __name__ == "__main__":
    main()
