"""The training loop: deterministic batches, checkpoints, ``--resume`` to the same numbers,
a metrics log (JSONL) and a loss-curve PNG.

Run folder::

    RUN/config.json        the full TrainConfig
    RUN/checkpoint.pt      latest checkpoint (model, optimiser, iteration, config, signature,
                           inputs: the --data roots and --shapes files it was trained on)
    RUN/metrics.jsonl      one record per ``log_every`` iterations (iter, lr, loss terms, s/iter)
    RUN/loss_curve.png     the loss terms over the iterations

Determinism: the model is initialised from ``torch.manual_seed(seed)``; iteration ``it``'s
batch and augmentation come from ``np.random.default_rng([seed, it])`` and the data order from
``np.random.default_rng([seed, epoch])``, so a resumed run sees the same batches as an
uninterrupted one and (on the same device and thread count) reaches the same numbers.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from augkit.errors import TrainConfigError, TrainingDataError
from augkit.io import atomic_path, atomic_write_text, sha256_16
from augkit.train.config import MODEL_KEYS, TrainConfig, override


@dataclass(frozen=True)
class TrainSummary:
    iters: int
    frames: int
    seconds: float
    last: dict
    checkpoint: Path


def lr_at(cfg: TrainConfig, it: int) -> float:
    """Learning rate at iteration ``it``: linear warm-up from lr/10, then x gamma at each step."""
    lr = cfg.lr * (cfg.lr_gamma ** sum(it >= s for s in cfg.lr_steps))
    if it < cfg.warmup_iters:
        lr *= 0.1 + 0.9 * it / cfg.warmup_iters
    return lr


def build_model(cfg: TrainConfig, device: str = "cpu"):
    import torch

    from augkit.train.model import ROI10D

    torch.manual_seed(cfg.seed)
    return ROI10D(cfg).to(device)


def make_optimizer(model, cfg: TrainConfig):
    import torch

    if cfg.optimizer == "sgd":
        return torch.optim.SGD(model.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    if cfg.optimizer == "adam":
        return torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    raise TrainConfigError(f"optimizer must be sgd or adam (AdamW), got {cfg.optimizer!r}")


def load_checkpoint(path: str | os.PathLike, cfg: TrainConfig | None = None, device: str = "cpu") -> dict:
    """Read a checkpoint; with ``cfg``, refuse one whose model signature differs."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise TrainConfigError(f"{path}: checkpoint not found")
    try:
        ck = torch.load(path, map_location=device, weights_only=False)
    except Exception as e:  # noqa: BLE001 - a corrupt or foreign file is the user's input
        raise TrainConfigError(f"{path}: not a readable checkpoint ({e.__class__.__name__})") from None
    if not isinstance(ck, dict) or "model" not in ck or "config" not in ck or "signature" not in ck:
        raise TrainConfigError(f"{path}: not an augkit train checkpoint (keys model/config/signature missing)")
    if cfg is not None and ck["signature"] != cfg.model_signature():
        theirs = config_from_dict(ck["config"])
        diff = [k for k in MODEL_KEYS if getattr(theirs, k) != getattr(cfg, k)]
        raise TrainConfigError(
            f"{path}: checkpoint is from another model config (differs in {', '.join(diff) or 'signature'}: "
            + "; ".join(f"{k} {getattr(theirs, k)} vs {getattr(cfg, k)}" for k in diff[:3])
            + ")"
        )
    return ck


def config_from_dict(d: dict) -> TrainConfig:
    return override(TrainConfig(), {k: v for k, v in d.items()}, "checkpoint config")


def run_inputs(data_roots, shapes_files) -> dict:
    """What a run trained on, as ``--resume`` compares it: the ``--data`` roots (resolved
    paths, in order) and the ``--shapes`` files (resolved paths and content digests)."""
    return {
        "data": [str(Path(r).resolve()) for r in data_roots],
        "shapes": [[str(Path(p).resolve()), sha256_16(p) if Path(p).is_file() else None] for p in shapes_files],
    }


def _save_checkpoint(path: Path, model, opt, it: int, cfg: TrainConfig, inputs: dict | None = None) -> None:
    import torch

    state = {
        "iter": it,
        "model": model.state_dict(),
        "optim": opt.state_dict(),
        "config": cfg.to_dict(),
        "signature": cfg.model_signature(),
        "torch": torch.__version__,
        "inputs": inputs,
    }
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def plot_loss_curve(records: list[dict], path, title: str = "") -> None:
    """PNG of every loss term (log scale) over the iterations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6))
    its = [r["iter"] for r in records]
    keys = [k for k in records[0] if k not in ("iter", "lr", "sec_per_iter")] if records else []
    for k in keys:
        v = [r.get(k, np.nan) for r in records]
        ax.plot(its, v, label=k, lw=1.2 if k in ("loss", "lift_m") else 0.8, ls="--" if k == "lift_m" else "-")
    ax.set(
        yscale="log", xlabel="iteration", ylabel="loss (lift_m: mean corner error, m)", title=title or "training losses"
    )
    ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)


def train(
    data_roots,
    out_dir,
    cfg: TrainConfig,
    *,
    device: str = "cpu",
    resume: bool = False,
    shapes_files=(),
    progress: bool = True,
    threads: int | None = None,
) -> TrainSummary:
    """Train ``cfg.max_iters`` iterations on the frames of ``data_roots`` into ``out_dir``.

    ``shapes_files`` are SHAPES.jsonl paths (frame ids are matched within every root);
    ``<root>/SHAPES.jsonl`` and a build-dataset root's manifest + MESHLIB latents apply to
    their own root. Raises :class:`TrainConfigError` for a
    run folder holding another config's checkpoint, :class:`TrainingDataError` for data
    without a single trainable car.
    """
    import torch
    from tqdm import tqdm

    from augkit.train.data import (
        check_frames,
        check_one_space,
        collate,
        list_frame_refs,
        load_sample,
        read_render_shapes,
        read_shapes,
        resolve_image_root,
    )
    from augkit.train.losses import compute_losses

    if threads:
        import cv2

        torch.set_num_threads(threads)
        cv2.setNumThreads(threads)
    out = Path(out_dir)
    refs = list_frame_refs(data_roots, need_labels=True)
    n_cars = sum(int(np.isin(labels.type, cfg.classes).sum()) for labels in check_frames(refs, need_labels=True))
    if n_cars == 0:
        raise TrainingDataError(
            f"no {'/'.join(cfg.classes)} label in the {len(refs)} frames of {', '.join(map(str, data_roots))}: "
            "nothing to train"
        )
    # Shape latents per root: --shapes files (every root, by frame id and label line),
    # ROOT/SHAPES.jsonl (that root: build-dataset's annotation of the originals, whose label
    # lines an augmented copy keeps) and, for build-dataset output, the inserted cars' mesh
    # latents (ROOT/manifest.jsonl + ROOT/MESHLIB/index.jsonl).
    common, spaces = {}, {}
    for p in shapes_files:
        common.update(read_shapes(p, spaces))
    shapes_by_root = {}
    for r in data_roots:
        own = read_shapes(Path(r) / "SHAPES.jsonl", spaces) if (Path(r) / "SHAPES.jsonl").is_file() else {}
        shapes_by_root[resolve_image_root(r, need_labels=True)] = {**common, **own, **read_render_shapes(r, spaces)}
    check_one_space(spaces)
    ck_path = out / "checkpoint.pt"
    inputs = run_inputs(data_roots, shapes_files)
    if ck_path.exists() and not resume:
        raise TrainConfigError(
            f"{out}: holds a checkpoint already; pass --resume to continue it or choose another --out"
        )
    model = build_model(cfg, device)
    opt = make_optimizer(model, cfg)
    start, records = 0, []
    if resume and ck_path.exists():
        ck = load_checkpoint(ck_path, cfg, device)
        theirs = config_from_dict(ck["config"]).to_dict()
        mine = cfg.to_dict()
        diff = [k for k in mine if k != "max_iters" and mine[k] != theirs[k]]
        if diff:
            raise TrainConfigError(
                f"{ck_path}: checkpoint was trained with another config ({', '.join(diff[:5])} differ); resume with "
                "the same --config"
            )
        theirs_in = ck.get("inputs")  # None: a checkpoint written before inputs were recorded
        if theirs_in is not None:
            flags = {"data": "--data", "shapes": "--shapes"}
            differ = [k for k in flags if theirs_in.get(k) != inputs[k]]
            if differ:

                def paths(v):  # shapes entries are [path, digest]
                    return ", ".join(x if isinstance(x, str) else x[0] for x in v) or "none"

                def change(k):
                    was, now = paths(theirs_in.get(k, [])), paths(inputs[k])
                    return f"{flags[k]} {now} changed since" if was == now else f"{flags[k]} was {was}, now {now}"

                what = "; ".join(change(k) for k in differ)
                raise TrainConfigError(
                    f"{ck_path}: checkpoint was trained on other inputs ({what}); "
                    "resume with the same ones or choose another --out"
                )
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optim"])
        start = int(ck["iter"])
        mpath = out / "metrics.jsonl"
        if mpath.is_file():
            records = [json.loads(l) for l in mpath.read_text().splitlines() if l.strip()]
            records = [r for r in records if r["iter"] <= start]
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "config.json", json.dumps(cfg.to_dict(), indent=1, sort_keys=True) + "\n")
    n = len(refs)
    perms: dict[int, np.ndarray] = {}

    def ref_at(k: int):
        e = k // n
        if e not in perms:
            perms.clear()
            perms[e] = np.random.default_rng([cfg.seed, e]).permutation(n)
        return refs[perms[e][k % n]]

    # Decoded frames stay in memory for small sets (about 3 MB each: image + completed depth).
    cache = {} if n <= 256 else None
    model.train()
    t0 = time.perf_counter()
    last = {}
    window = time.perf_counter()
    acc: dict[str, float] = {}
    cnt: dict[str, int] = {}
    bar = tqdm(
        range(start, cfg.max_iters), initial=start, total=cfg.max_iters, disable=not progress, unit="it", desc="train"
    )
    for it in bar:
        rng = np.random.default_rng([cfg.seed, it])
        batch_refs = [ref_at(it * cfg.batch_size + b) for b in range(cfg.batch_size)]
        samples = [
            load_sample(r, cfg, rng, train=True, shapes=shapes_by_root.get(r.root), cache=cache) for r in batch_refs
        ]
        batch = [t.to(device) for t in collate(samples)]
        for g in opt.param_groups:
            g["lr"] = lr_at(cfg, it)
        loss, terms = compute_losses(model, samples, batch, it, rng)
        if not torch.isfinite(loss):
            raise TrainingDataError(f"loss is not finite at iteration {it} (terms {terms}); lower the learning rate")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.clip_grad_norm)
        opt.step()
        last = {"loss": float(loss.detach()), **terms}
        for k, v in last.items():
            acc[k] = acc.get(k, 0.0) + v
            cnt[k] = cnt.get(k, 0) + 1
        bar.set_postfix(loss=f"{last['loss']:.3f}", lift_m=f"{terms.get('lift_m', float('nan')):.2f}")
        done = it + 1
        if done % cfg.log_every == 0 or done == cfg.max_iters:
            now = time.perf_counter()
            span = done - (records[-1]["iter"] if records else start)
            # Means over the iterations since the last record (single batches are noisy).
            records.append(
                {
                    "iter": done,
                    "lr": lr_at(cfg, it),
                    **{k: round(acc[k] / cnt[k], 6) for k in sorted(acc)},
                    "sec_per_iter": round((now - window) / max(1, span), 4),
                }
            )
            window = now
            acc, cnt = {}, {}
            atomic_write_text(out / "metrics.jsonl", "".join(json.dumps(r, sort_keys=True) + "\n" for r in records))
        if done % cfg.checkpoint_every == 0 or done == cfg.max_iters:
            _save_checkpoint(ck_path, model, opt, done, cfg, inputs)
    if records:
        plot_loss_curve(records, out / "loss_curve.png", title=f"{cfg.preset}: {n} frames, batch {cfg.batch_size}")
    return TrainSummary(cfg.max_iters, n, time.perf_counter() - t0, last, ck_path)
