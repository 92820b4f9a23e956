"""``augkit experiment ablation``: ROI-10D's ablation (Table 3 and the recall figure) by one call.

Stages, in order (each a progress line; the runs' lines carry an ETA)::

    check     the split against ROOT (every frame present), the output folder, the settings of a resume
    hash      content digests of ROOT's split frames (image_2, calib, label_2, velodyne)
    build     the augmented set ONCE from the train frames only: annotate-shapes -> extract-meshes
              -> render (augkit.build.build_dataset with frames = the train ids), so the mesh
              library's sources are train frames; checked after the build (a val frame in
              MESHLIB/index.jsonl or SHAPES.jsonl stops the experiment)
    runs      for every arm x seed: train (augkit.train) -> predict on val -> evaluate (augkit.eval)
    table     EXP/table.json, EXP/table.md, EXP/recall.png

Layout of ``EXP``::

    experiment.json          settings + input digests (a --resume must match them)
    data/train/training/     links to ROOT's train frames (the trainer reads whole roots)
    aug/                     build-dataset output (SHAPES.jsonl, MESHLIB/, training/, manifest.jsonl)
    build.json               the build's summary and output digests (present = build done)
    runs/ARM/seed_S/train/   the trainer's run folder (checkpoint.pt, metrics.jsonl, loss_curve.png)
    runs/ARM/seed_S/pred/    predictions on the val frames (16-column KITTI files)
    runs/ARM/seed_S/eval.json  AP (augkit.eval.evaluate_labels) and recall bins of the run
    runs.jsonl               one line per finished run: arm, seed, config, commit, input digests, seconds
    table.json, table.md, recall.png

Resume: a run is done when runs.jsonl has its line and its eval.json exists; a run killed while
training continues from its last checkpoint (``augkit train --resume``: the same batches, the
same numbers on the same device and thread count); a killed build continues with each stage's
own resume. The table depends on the runs' numbers only, so a killed + resumed experiment
writes the same table.json as an uninterrupted one.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from augkit.experiment.arms import ARMS, arm_config, scaled_preset, uses_synthetic
from augkit.experiment.errors import ExperimentError
from augkit.experiment.splits import (
    Split,
    check_frames_present,
    resolve_split,
    velodyne_note,
)
from augkit.io import atomic_write_text, check_writable, sha256_file

__all__ = ["AblationSummary", "library_sources", "run_ablation"]

FORMAT_VERSION = 1
#: Seed of the augmented set's build (one set for every arm and seed; the paper builds one).
BUILD_SEED = 0
#: Ground truth of the recall figure: every labelled car of the class (the paper's figure names no
#: difficulty); the AP table follows the official difficulties.
RECALL_DIFFICULTY = None
FRAME_FILES = (("image_2", "png"), ("calib", "txt"), ("label_2", "txt"), ("velodyne", "bin"))


@dataclass(frozen=True)
class AblationSummary:
    out: Path
    runs_done_before: int
    runs_done_now: int
    seconds: float
    table: dict


def _fmt_s(s: float) -> str:
    s = max(0.0, float(s))
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


def _eta(spent: list[float], left: int, elapsed: float = 0.0) -> str:
    """The ETA of the ``left`` runs (the current one included, ``elapsed`` into it): the mean time of
    the runs finished in this session times ``left``."""
    if not spent:
        return "ETA after the first run"
    return f"ETA {_fmt_s(sum(spent) / len(spent) * left - elapsed)} for {left} run(s)"


def hash_frames(kitti_dir: Path, ids, *, progress: bool = False, desc: str = "hash") -> str:
    """sha256 (16 hex) over every present file of :data:`FRAME_FILES` of the frames, in id order."""
    from tqdm import tqdm

    h = hashlib.sha256()
    for i in tqdm(ids, disable=not progress, unit="frame", desc=desc, leave=False):
        for sub, ext in FRAME_FILES:
            p = kitti_dir / sub / f"{i}.{ext}"
            h.update(f"{i} {sub} {sha256_file(p) if p.is_file() else '-'}\n".encode())
    return h.hexdigest()[:16]


def git_commit() -> dict:
    """``{"commit": sha or None, "dirty": bool or None}`` of the checkout augkit is imported from."""
    import augkit

    here = Path(augkit.__file__).resolve().parents[1]
    if not (here / ".git").exists():
        return {"commit": None, "dirty": None}
    try:
        sha = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"], check=False, capture_output=True, text=True, timeout=20
        )
        st = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            check=False,
            capture_output=True,
            text=True,
            timeout=20,
        )
    except (OSError, subprocess.TimeoutExpired):
        return {"commit": None, "dirty": None}
    if sha.returncode != 0:
        return {"commit": None, "dirty": None}
    return {"commit": sha.stdout.strip(), "dirty": bool(st.stdout.strip()) if st.returncode == 0 else None}


def library_sources(aug_dir: Path) -> dict[str, list[str]]:
    """Source frames of the build's annotation (SHAPES.jsonl) and mesh library (MESHLIB/index.jsonl),
    read through the contracts' readers (augkit.formats)."""
    from augkit.formats.meshlib import read_index
    from augkit.formats.shapes import read_shapes

    shapes = {r.frame for r in read_shapes(aug_dir / "SHAPES.jsonl")}
    meshes = set()
    for r in read_index(aug_dir / "MESHLIB"):
        if not isinstance(r.raw.get("frame"), str):
            raise ExperimentError(f"{r.where}: mesh record names no source frame ('frame')")
        meshes.add(r.raw["frame"])
    return {"shapes": sorted(shapes), "meshlib": sorted(meshes)}


def _link_train_view(kitti_dir: Path, view: Path, ids) -> None:
    """``view/training/SUB/ID.EXT`` -> ROOT's file, for every train frame (the trainer reads whole roots)."""
    for sub, ext in FRAME_FILES:
        d = view / "training" / sub
        d.mkdir(parents=True, exist_ok=True)
        for i in ids:
            src, dst = (kitti_dir / sub / f"{i}.{ext}").resolve(), d / f"{i}.{ext}"
            if not src.is_file():
                continue  # a frame without velodyne: see velodyne_note
            if dst.is_symlink() or dst.exists():
                if dst.is_symlink() and Path(os.readlink(dst)) == src:
                    continue
                dst.unlink()
            os.symlink(src, dst)


def _read_runs(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    out = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if line.strip():
            try:
                out.append(json.loads(line))
            except ValueError:
                raise ExperimentError(f"{path}:{n}: not a JSON line (edited by hand?)") from None
    return out


def _settings_diff(mine: dict, theirs: dict) -> list[str]:
    def show(v):
        if isinstance(v, (list, tuple)):
            return ",".join(map(str, v))
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} {show(x)}" for k, x in v.items()) + "}"
        return str(v)

    keys = sorted(set(mine) | set(theirs))
    return [f"{k} {show(theirs.get(k))} before, {show(mine.get(k))} now" for k in keys if mine.get(k) != theirs.get(k)]


def _check_device(device: str) -> None:
    if device not in ("cpu", "cuda"):
        raise ExperimentError(f"--device must be cpu or cuda, got {device!r}")
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise ExperimentError(
                f"--device cuda: torch {torch.__version__} sees no CUDA device; "
                "use --device cpu (with --preset cpu_smoke on a CPU)"
            )


def _evaluate_run(kitti_dir: Path, pred_dir: Path, val_ids) -> dict:
    from augkit.eval import evaluate_labels, read_eval_labels, recall_by_bins

    gt, pred, missing = read_eval_labels(kitti_dir / "label_2", pred_dir, list(val_ids))
    if missing:
        raise ExperimentError(f"{pred_dir}: no prediction for {len(missing)} val frames ({', '.join(missing[:5])})")
    ap = evaluate_labels(gt, pred, ["Car"])["Car"]
    bins = recall_by_bins(gt, pred, cls="Car", difficulty=RECALL_DIFFICULTY, min_iou=0.5)
    rec = {
        k: {
            "edges": [None if math.isinf(e) else float(e) for e in b.edges],
            "labels": b.labels,
            "quantity": b.quantity,
            "n_gt": [int(x) for x in b.n_gt],
            "n_recalled": [int(x) for x in b.n_recalled],
            "recall": [None if math.isnan(x) else round(float(x), 6) for x in b.recall],
        }
        for k, b in bins.items()
    }
    return {"ap": ap, "recall": rec, "n_val": len(val_ids)}


def run_ablation(
    kitti_root,
    out,
    *,
    split: str = "chen",
    preset: str = "paper_gpu",
    arms=ARMS,
    seeds=(0, 1, 2),
    device: str = "cuda",
    num_cars: int = 3,
    max_iters: int | None = None,
    resume: bool = False,
    threads: int = 1,
    workers: int = 1,
    progress: bool = True,
    echo: Callable[[str], None] = print,
) -> AblationSummary:
    """Run the ablation into ``out`` (see the module docstring). Raises :class:`ExperimentError`
    (one line) for a bad split, missing frames, an output folder of something else, or a resume
    with other settings or changed inputs; nothing is written before those checks pass."""
    from augkit.kitti import resolve_root

    t_start = time.perf_counter()
    say = lambda m: echo(f"ablation: {m}")
    arms, seeds = tuple(arms), tuple(int(s) for s in seeds)
    if not arms or not seeds:
        raise ExperimentError("ablation needs at least one arm and one seed")
    if len(set(seeds)) != len(seeds):
        raise ExperimentError(f"--seeds: a seed is named twice in {','.join(map(str, seeds))}")
    for a in arms:
        if a not in ARMS:
            raise ExperimentError(f"unknown arm {a!r}; valid: {', '.join(ARMS)}")
    if num_cars < 1:
        raise ExperimentError(f"--num-cars must be at least 1 (the synthetic arm's cars), got {num_cars}")
    kitti_dir = resolve_root(kitti_root)
    sp: Split = resolve_split(split)
    check_frames_present(kitti_dir, sp)
    base = scaled_preset(preset, max_iters)
    _check_device(device)
    out = Path(out)
    if (
        out.resolve() == kitti_dir.resolve()
        or kitti_dir.resolve() in out.resolve().parents
        or out.resolve() in kitti_dir.resolve().parents
    ):
        raise ExperimentError(f"--out {out} and --kitti {kitti_root} must not contain each other")
    settings = {
        "version": FORMAT_VERSION,
        "kitti": str(kitti_dir.resolve()),
        "split": sp.digest(),
        "preset": preset,
        "max_iters": base.max_iters,
        "arms": list(arms),
        "seeds": list(seeds),
        "device": device,
        "num_cars": num_cars,
        "threads": threads,
        "build_seed": BUILD_SEED,
    }
    exp_json = out / "experiment.json"
    before = None
    if exp_json.is_file():
        if not resume:
            raise ExperimentError(
                f"{out}: holds an experiment already; pass --resume to continue it or choose another --out"
            )
        try:
            before = json.loads(exp_json.read_text(encoding="utf-8"))
        except ValueError:
            raise ExperimentError(f"{exp_json}: not valid JSON (edited by hand?)") from None
        diff = _settings_diff(settings, before.get("settings", {}))
        if diff:
            raise ExperimentError(
                f"{exp_json}: --resume with other settings ({'; '.join(diff[:4])}); "
                "resume with the same options or choose another --out"
            )
    elif out.is_dir() and any(out.iterdir()):
        raise ExperimentError(f"{out}: not empty and holds no experiment.json; choose an empty or new --out")
    check_writable(out)
    say(
        f"{sp.name} split, {len(sp.train)} train / {len(sp.val)} val frames of {kitti_dir}; arms {', '.join(arms)}; "
        f"seeds {', '.join(map(str, seeds))}; preset {preset}, {base.max_iters} iterations per run on {device}"
    )
    note = velodyne_note(kitti_dir, sp.train)
    if note:
        say(note)

    # ---- hash: what the runs are computed from -------------------------------------------------
    t = time.perf_counter()
    inputs = {
        "train_frames_sha256": hash_frames(kitti_dir, sp.train, progress=progress, desc="hash train"),
        "val_frames_sha256": hash_frames(kitti_dir, sp.val, progress=progress, desc="hash val"),
    }
    if before is not None and before.get("inputs") != inputs:
        what = [k.split("_")[0] for k in inputs if before.get("inputs", {}).get(k) != inputs[k]]
        raise ExperimentError(
            f"{exp_json}: ROOT's {' and '.join(what)} frames changed since the experiment began "
            f"(content digests differ); resume on the same data or choose another --out"
        )
    atomic_write_text(exp_json, json.dumps({"settings": settings, "inputs": inputs}, indent=1, sort_keys=True) + "\n")
    say(f"hash: {len(sp.train) + len(sp.val)} frames in {time.perf_counter() - t:.1f} s")

    # ---- build: the augmented set, once, from the train frames only ---------------------------------
    aug = out / "aug"
    view = out / "data" / "train"
    _link_train_view(kitti_dir, view, sp.train)
    build_json = out / "build.json"
    if build_json.is_file():
        build = json.loads(build_json.read_text(encoding="utf-8"))
        say(
            f"build: done before ({build['n_frames']} train frames, {build['n_meshes']} meshes, {build['n_cars']} "
            "new cars)"
        )
    else:
        from augkit.augment.frame import AugmentConfig
        from augkit.build import build_dataset

        say(
            f"build: the augmented set of the {len(sp.train)} train frames (annotate-shapes -> extract-meshes -> "
            "render)"
        )
        t = time.perf_counter()
        s = build_dataset(
            kitti_dir,
            aug,
            cfg=AugmentConfig(num_cars=num_cars),
            seed=BUILD_SEED,
            workers=workers,
            frames=list(sp.train),
            progress=progress,
            echo=lambda m: say(m),
        )
        src = library_sources(aug)
        train_set = set(sp.train)
        for key, frames in src.items():
            leak = [f for f in frames if f not in train_set]
            if leak:  # a guard: build_dataset was given the train ids only
                raise ExperimentError(
                    f"{aug}: the {key} sources include {len(leak)} frame(s) outside the train split "
                    f"({', '.join(leak[:5])}); the augmented set must come from train frames only"
                )
        n_meshes = sum(1 for ln in (aug / "MESHLIB" / "index.jsonl").read_text().splitlines() if ln.strip())
        build = {
            "seconds": round(time.perf_counter() - t, 1),
            "n_frames": s.n_frames,
            "n_augmented": s.n_augmented,
            "n_cars": s.n_cars,
            "n_meshes": n_meshes,
            "sources": src,
            "sha256": {p: sha256_file(aug / p)[:16] for p in ("SHAPES.jsonl", "MESHLIB/index.jsonl", "manifest.jsonl")},
        }
        atomic_write_text(build_json, json.dumps(build, indent=1, sort_keys=True) + "\n")
        say(
            f"build: {s.n_frames} frames ({s.n_augmented} augmented, {s.n_cars} new cars), {n_meshes} meshes from "
            f"{len(src['meshlib'])} train frames, in {_fmt_s(build['seconds'])}"
        )

    # ---- runs: every arm x seed ---------------------------------------------------------------------
    import torch

    from augkit.train.infer import predict
    from augkit.train.trainer import train

    runs_path = out / "runs.jsonl"
    records = _read_runs(runs_path)
    jobs = [(a, s) for a in arms for s in seeds]

    def run_dir(a, s):
        return out / "runs" / a / f"seed_{s}"

    done = {(r["arm"], r["seed"]) for r in records if (run_dir(r["arm"], r["seed"]) / "eval.json").is_file()}
    records = [r for r in records if (r["arm"], r["seed"]) in done]
    n_before = sum(1 for j in jobs if j in done)
    commit = git_commit()
    spent: list[float] = []
    for k, (a, s) in enumerate(jobs, 1):
        tag = f"[{k}/{len(jobs)}] {a} seed {s}"
        if (a, s) in done:
            say(f"{tag}: done before")
            continue
        left = sum(1 for j in jobs[k - 1 :] if j not in done)
        cfg = arm_config(base, a, s)
        rd = run_dir(a, s)
        data = [view] + ([aug] if uses_synthetic(a) else [])
        shapes = [aug / "SHAPES.jsonl"]
        loss = "per-term losses" if a == "baseline" else f"lifting loss from iteration {cfg.lift_warmup_iters}"
        say(
            f"{tag}: train {cfg.max_iters} iterations on {'train + augmented' if uses_synthetic(a) else 'train'} "
            f"frames ({loss}); {_eta(spent, left)}"
        )
        t0 = time.perf_counter()
        ts = train(
            data, rd / "train", cfg, device=device, resume=True, shapes_files=shapes, progress=progress, threads=threads
        )
        t1 = time.perf_counter()
        say(f"{tag}: predict {len(sp.val)} val frames; {_eta(spent, left, t1 - t0)}")
        ps = predict(ts.checkpoint, kitti_dir, rd / "pred", frames=list(sp.val), device=device, progress=progress)
        t2 = time.perf_counter()
        ev = _evaluate_run(kitti_dir, rd / "pred", sp.val)
        atomic_write_text(rd / "eval.json", json.dumps(ev, indent=1, sort_keys=True) + "\n")
        t3 = time.perf_counter()
        spent.append(t3 - t0)
        m = ev["ap"]["strict"]["R40"]
        records.append(
            {
                "arm": a,
                "seed": s,
                "config": cfg.to_dict(),
                "device": device,
                "threads": threads,
                "torch": torch.__version__,
                **commit,
                "data": [str(p) for p in data],
                "shapes": [str(p) for p in shapes],
                "inputs": {**inputs, "split": sp.digest(), "aug": build["sha256"]},
                "iters": ts.iters,
                "frames": ts.frames,
                "detections": ps.detections,
                "seconds": {"train": round(t1 - t0, 2), "predict": round(t2 - t1, 2), "evaluate": round(t3 - t2, 2)},
                "ap_moderate_r40": {"bev": m["bev"][1], "3d": m["3d"][1]},
            }
        )
        atomic_write_text(runs_path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in records))
        say(
            f"{tag}: done in {_fmt_s(t3 - t0)} (train {t1 - t0:.1f} s, predict {t2 - t1:.1f} s, evaluate "
            f"{t3 - t2:.1f} s); "
            f"moderate R40 BEV {m['bev'][1]:.2f} / 3D {m['3d'][1]:.2f} AP"
        )

    # ---- table ----------------------------------------------------------------------------------------
    from augkit.experiment.table import aggregate, plot_arms_recall, write_table

    evals = {a: {s: json.loads((run_dir(a, s) / "eval.json").read_text(encoding="utf-8")) for s in seeds} for a in arms}
    ap, rec = aggregate(evals)
    table = {
        "class": "Car",
        "settings": {k: settings[k] for k in ("split", "preset", "max_iters", "device", "num_cars")},
        "arms": list(arms),
        "seeds": list(seeds),
        "ap": ap,
        "recall": rec,
    }
    write_table(out, table)
    plot_arms_recall(
        rec,
        out / "recall.png",
        title=f"Recall per bin, {sp.name} val ({len(sp.val)} frames), {preset}, {base.max_iters} iterations",
    )
    say(
        f"table: wrote {out / 'table.md'}, {out / 'table.json'}, {out / 'recall.png'} "
        f"in {_fmt_s(time.perf_counter() - t_start)} ({len(jobs) - n_before} run(s) now, {n_before} before)"
    )
    return AblationSummary(out, n_before, len(jobs) - n_before, time.perf_counter() - t_start, table)
