"""Trainer figures: the controlled lifting experiment, CPU speed / size / memory, the overfit demo.

    .venv/bin/python bench/bench_train.py               # lifting experiment + speed (about 2 min)
    .venv/bin/python bench/bench_train.py --overfit     # + train on the bundled frames (minutes)

Writes ``docs/train_lifting.png`` and, with ``--overfit``, ``docs/train_overfit.png``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import resource
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def lifting(steps: int = 3000, seeds: int = 10) -> None:
    import torch

    torch.set_num_threads(1)
    from augkit.kitti import list_frames, load_frame
    from augkit.lab.lifting_experiment import (
        LiftingExperimentConfig,
        jacobian_weights,
        plot_lifting_experiment,
        run_lifting_experiment,
    )
    from augkit.resources import bundled_kitti_root

    root = bundled_kitti_root()
    f = load_frame(root, "000004")
    lab = f.labels.select(f.labels.type == "Car")
    box, roi = lab.boxes[0], lab.bbox[0]
    cfg = LiftingExperimentConfig(steps=steps)
    print(
        f"== controlled lifting experiment: car 0 of 000004 (z = {box[2]:.1f} m), {seeds} random starts, "
        f"SGD momentum {cfg.momentum}, lr {cfg.lr} (x0.1 at 60 % / 85 %), {steps} steps"
    )
    results = []
    print("objective   final mean (cm)  final max (cm)  seeds < 2 cm  median it to < 2 cm   s")
    for obj in ("lifting", "separate", "weighted"):
        t = time.perf_counter()
        r = run_lifting_experiment(box, f.calib.P2, roi, obj, range(seeds), cfg)
        dt = time.perf_counter() - t
        e = r.corner_error
        first = [int(np.argmax(e[:, s] < 0.02)) if (e[:, s] < 0.02).any() else -1 for s in range(seeds)]
        ok = [x for x in first if x >= 0]
        print(
            f"{obj:10s}  {e[-1].mean() * 100:15.3f}  {e[-1].max() * 100:14.3f}  {sum(e[-1] < 0.02):7d}/{seeds}  "
            f"{np.median(ok) if ok else float('nan'):18.0f}  {dt:4.1f}"
        )
        results.append(r)
    g = results[0].grad_norm
    print("gradient norm under the lifting loss (median over seeds) at it 0 / 100 / 1000 / end:")
    for k, v in g.items():
        m = np.median(v, 1)
        print(f"  {k:10s} " + "  ".join(f"{m[i]:.3g}" for i in (0, 100, 1000, len(m) - 1)))
    # How far one unit of each component moves the corners, over every car of the bundled frames:
    # the weights separate terms would need, different for every box.
    W = []
    for fid in list_frames(root):
        fr = load_frame(root, fid)
        lb = fr.labels.select(fr.labels.type == "Car")
        W += [jacobian_weights(b, fr.calib.P2, r) for b, r in zip(lb.boxes, lb.bbox)]
    print(f"metric weight of one unit per component over the {len(W)} bundled cars (m per unit, min / median / max):")
    for k in W[0]:
        v = np.array([w[k] for w in W])
        print(f"  {k:10s} {v.min():.3f} / {np.median(v):.3f} / {v.max():.3f}   (max/min {v.max() / v.min():.1f})")
    # The same components competing for shared parameters (rank-2 codes over all bundled cars):
    # here the objective decides where the residual goes, and weighting matters.
    from augkit.lab.lifting_experiment import run_competing_experiment

    B, P, R = [], [], []
    for fid in list_frames(root):
        fr = load_frame(root, fid)
        lb = fr.labels.select(fr.labels.type == "Car")
        B += list(lb.boxes)
        R += list(lb.bbox)
        P += [fr.calib.P2] * len(lb)
    ccfg = LiftingExperimentConfig(steps=1500, lr=0.01)
    print(
        f"competing components: {len(B)} cars share a bias and a rank-2 basis, 3 seeds, lr {ccfg.lr}, {ccfg.steps} "
        "steps"
    )
    for obj in ("lifting", "separate", "weighted"):
        e = np.array([run_competing_experiment(B, P, R, obj, s, rank=2, cfg=ccfg)[-1] for s in range(3)])
        print(
            f"  {obj:10s} mean corner error over cars: per seed "
            + " / ".join(f"{v:.3f}" for v in e.mean(1))
            + f" m; median car {np.median(e):.3f} m, worst car {e.max():.2f} m"
        )
    out = REPO / "docs" / "train_lifting.png"
    plot_lifting_experiment(
        results,
        out,
        title=f"ROI-10D lifting, fixed RoI and box (000004 car 0, z = {box[2]:.1f} m), {seeds} random starts",
    )
    print(f"wrote {out.relative_to(REPO)} ({out.stat().st_size // 1024} kB)")


def _train_speed(q, threads: int, iters: int) -> None:
    import torch

    torch.set_num_threads(threads)
    import cv2

    cv2.setNumThreads(threads)
    from augkit.resources import bundled_kitti_root
    from augkit.train.config import cpu_smoke
    from augkit.train.data import collate, list_frame_refs, load_sample
    from augkit.train.losses import compute_losses
    from augkit.train.trainer import build_model, make_optimizer

    cfg = cpu_smoke()
    refs = list_frame_refs([bundled_kitti_root()])
    model = build_model(cfg)
    opt = make_optimizer(model, cfg)
    cache = {}
    times = []
    for it in range(iters + 3):
        rng = np.random.default_rng([0, it])
        t = time.perf_counter()
        samples = [
            load_sample(refs[(2 * it + b) % len(refs)], cfg, rng, train=True, cache=cache)
            for b in range(cfg.batch_size)
        ]
        loss, _ = compute_losses(model, samples, collate(samples), cfg.lift_warmup_iters, rng)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t)
    q.put(
        {
            "it_per_s": 1 / np.median(times[3:]),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "params": sum(p.numel() for p in model.parameters()),
        }
    )


def _infer_speed(q, threads: int, reps: int) -> None:
    import torch

    torch.set_num_threads(threads)
    from augkit.resources import bundled_kitti_root
    from augkit.train.config import cpu_smoke
    from augkit.train.data import list_frame_refs, load_sample
    from augkit.train.infer import detect
    from augkit.train.trainer import build_model

    cfg = cpu_smoke()
    model = build_model(cfg).eval()
    refs = list_frame_refs([bundled_kitti_root()])
    samples = [load_sample(r, cfg, None, train=False) for r in refs]
    detect(model, samples[0])
    t = time.perf_counter()
    for _ in range(reps):
        for s in samples:
            detect(model, s)
    dt = time.perf_counter() - t
    q.put(
        {
            "img_per_s": reps * len(samples) / dt,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        }
    )


def _child(fn, *args):
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=fn, args=(q, *args))
    p.start()
    out = q.get()
    p.join()
    return out


def speed() -> None:
    import torch

    from augkit.train.config import cpu_smoke, paper_gpu
    from augkit.train.model import ROI10D

    print("== speed on this CPU (cpu_smoke model, 160-pixel short side, batch 2; each in a fresh process)")
    print(
        f"   load average now: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared machine: figures vary "
        "with it)"
    )
    for th in (1, 2):
        tr = _child(_train_speed, th, 10)
        inf = _child(_infer_speed, th, 2)
        print(
            f"threads {th}: training {tr['it_per_s']:.2f} it/s ({tr['it_per_s'] * 2:.1f} img/s), peak RSS "
            f"{tr['peak_rss_mb']:.0f} MB; "
            f"inference {inf['img_per_s']:.2f} img/s, peak RSS {inf['peak_rss_mb']:.0f} MB"
        )
    for name, cfg in (("cpu_smoke", cpu_smoke()), ("paper_gpu", paper_gpu())):
        torch.manual_seed(0)
        m = ROI10D(cfg)
        n = sum(p.numel() for p in m.parameters())
        print(f"parameters {name}: {n / 1e6:.2f} M ({n * 4 / 2**20:.1f} MB float32)")


def overfit(iters: int) -> None:
    """Train on the bundled frames, predict them, score with ``augkit evaluate`` against an untrained model."""

    from augkit.resources import bundled_kitti_root
    from augkit.train.config import cpu_smoke, override
    from augkit.train.trainer import _save_checkpoint, build_model, make_optimizer, train

    root = bundled_kitti_root()
    # Overfitting is the point here: no flips, no scale jitter.
    cfg = override(
        cpu_smoke(),
        {
            "max_iters": iters,
            "lr": 3e-3,
            "lr_steps": [int(iters * 0.8), int(iters * 0.94)],
            "lift_warmup_iters": iters // 4,
            "log_every": 25,
            "flip_prob": 0.0,
            "scale_jitter": [1.0, 1.0],
        },
    )
    aug = [str(REPO / ".venv" / "bin" / "augkit")]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        untrained = tmp / "untrained.pt"
        model = build_model(cfg)
        _save_checkpoint(untrained, model, make_optimizer(model, cfg), 0, cfg)
        t = time.perf_counter()
        s = train([root], tmp / "run", cfg, threads=1)
        train_s = time.perf_counter() - t
        res = {}
        # The ceiling on 5 frames: the devkit's thresholds advance recall by at most 1/40 (R40) per
        # true positive, so with a handful of cars even the ground truth itself scores low.
        gt_dir = root / "training" / "label_2"
        ceil = tmp / "pred_ground_truth"
        ceil.mkdir()
        for p in sorted(gt_dir.glob("*.txt")):
            lines = [l for l in p.read_text().splitlines() if l.startswith("Car ")]
            (ceil / p.name).write_text("".join(f"{l} {0.99 - 0.01 * i:.2f}\n" for i, l in enumerate(lines)))
        for name, ck in (("untrained", untrained), ("trained", s.checkpoint), ("ground_truth", None)):
            pred = tmp / f"pred_{name}"
            if ck is not None:
                subprocess.run(
                    aug + ["predict", "--checkpoint", str(ck), "--data", str(root), "--out", str(pred)],
                    check=True,
                    capture_output=True,
                )
            js = tmp / f"{name}.json"
            r = subprocess.run(
                aug + ["evaluate", "--gt", str(root / "training" / "label_2"), "--pred", str(pred), "--json", str(js)],
                check=True,
                capture_output=True,
                text=True,
            )
            res[name] = json.loads(js.read_text())["Car"]
            print(f"--- {name} ---\n{r.stdout}")
        per_car = _per_car(root, tmp / "pred_trained")
        records = [json.loads(l) for l in (tmp / "run" / "metrics.jsonl").read_text().splitlines()]
    print(f"== overfit: {iters} iterations in {train_s:.0f} s on the bundled frames ({s.frames} frames)")
    for k in ("bbox", "bev", "3d"):
        for iou in ("loose", "strict"):
            print(
                f"  {k:4s} {iou:6s} R40 easy/mod/hard: "
                + "  ".join(
                    f"{n} " + "/".join(f"{v:.2f}" for v in res[n][iou]["R40"][k])
                    for n in ("untrained", "trained", "ground_truth")
                )
            )
    print(per_car)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from augkit.io import atomic_path

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.4), gridspec_kw={"width_ratios": [1.6, 1]})
    its = [r["iter"] for r in records]
    for k in ("loss", "cls", "box", "depth_map", "lift_m"):
        ax[0].plot(
            its, [r.get(k, np.nan) for r in records], label=k if k != "lift_m" else "mean corner error (m)", lw=1
        )
    ax[0].axvline(cfg.lift_warmup_iters, color="k", ls=":", lw=1)
    ax[0].text(cfg.lift_warmup_iters, ax[0].get_ylim()[1] if False else 5, " lifting loss on", fontsize=7)
    ax[0].set(
        yscale="log", xlabel="iteration", title=f"training on the 5 bundled frames ({train_s:.0f} s, 1 CPU thread)"
    )
    ax[0].legend(fontsize=7)
    labels = ["2D", "BEV", "3D"]
    x = np.arange(3)
    top = max(res["ground_truth"]["loose"]["R40"][k][1] for k in ("bbox", "bev", "3d"))
    for j, name in enumerate(("untrained", "trained", "ground_truth")):
        v = [res[name]["loose"]["R40"][k][1] for k in ("bbox", "bev", "3d")]
        ax[1].bar(
            x + (j - 1) * 0.27, v, 0.27, label=name.replace("_", " ") + (" (ceiling)" if name == "ground_truth" else "")
        )
        for xi, vi in zip(x, v):
            ax[1].text(xi + (j - 1) * 0.27, vi + top * 0.02, f"{vi:.1f}", ha="center", fontsize=7)
    ax[1].set(
        xticks=x,
        xticklabels=labels,
        ylim=(0, top * 1.3),
        ylabel="AP R40 moderate (%)",
        title="augkit evaluate, loose (0.7 2D / 0.5 BEV, 3D)",
    )
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    out = REPO / "docs" / "train_overfit.png"
    with atomic_path(out) as tmpf:
        fig.savefig(tmpf, dpi=80, format="png")
    print(f"wrote {out.relative_to(REPO)} ({out.stat().st_size // 1024} kB)")


def _per_car(root, pred_dir) -> str:
    """Per ground-truth car: best-overlapping prediction (BEV IoU), its score and 3D errors."""
    from augkit.geometry import bev_iou
    from augkit.kitti import list_frames, read_label

    rows = ["  frame  GT z (m)  height px  best BEV IoU  score   |dz| (m)  |dx| (m)"]
    for fid in list_frames(root):
        g = read_label(Path(root) / "training" / "label_2" / f"{fid}.txt", with_score=False)
        g = g.select(g.type == "Car")
        p = (
            read_label(Path(pred_dir) / f"{fid}.txt", with_score=True)
            if (Path(pred_dir) / f"{fid}.txt").stat().st_size
            else None
        )
        for i in range(len(g)):
            h = g.bbox[i, 3] - g.bbox[i, 1]
            if p is None or len(p) == 0:
                rows.append(f"  {fid}  {g.location[i, 2]:8.2f}  {h:9.1f}  {'-':>12s}")
                continue
            iou = bev_iou(g.boxes[i : i + 1], p.boxes)[0]
            j = int(np.argmax(iou))
            rows.append(
                f"  {fid}  {g.location[i, 2]:8.2f}  {h:9.1f}  {iou[j]:12.2f}  {p.score[j]:.3f}  "
                f"{abs(p.location[j, 2] - g.location[i, 2]):8.2f}  {abs(p.location[j, 0] - g.location[i, 0]):8.2f}"
            )
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--overfit", action="store_true", help="also run the overfit demonstration (minutes)")
    ap.add_argument("--overfit-only", action="store_true", help="only the overfit demonstration")
    ap.add_argument("--iters", type=int, default=500, help="overfit iterations")
    a = ap.parse_args()
    if not a.overfit_only:
        lifting()
        speed()
    if a.overfit or a.overfit_only:
        overfit(a.iters)
    else:  # `make bench` runs this without flags
        print(
            "\n(the README's 'Overfitting the bundled frames' table is not run by default: "
            "python bench/bench_train.py --overfit, several minutes on 2 cores)"
        )


if __name__ == "__main__":
    main()
