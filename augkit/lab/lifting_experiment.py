"""The paper's controlled lifting experiment (section 3.2, its figure of the lifting loss).

A fixed 2D RoI and a fixed ground-truth box; only the lifting components are free: the
allocentric quaternion ``q`` (4, normalised in the lifting), the RoI-relative centroid
``c`` (2, in RoI widths / heights from the RoI centre), the depth ``z`` (metres) and the
extents as a deviation ``e`` (3, metres) from the KITTI car mean, the quantities of eq. 1.
One unit of each moves the corners by a different, box-dependent distance
(:func:`jacobian_weights`: for a car 58 m away about 2.8 m per quaternion unit, 2.3 m per
RoI size of centroid, 1.0 m per metre of depth, 0.5 m per metre of extent); the lifting loss
applies these weights by itself, separate terms have to be given them. From random starts they are
optimised by SGD with momentum under one of three objectives:

``lifting``      eq. 2, the mean corner distance of the lifted box (eq. 1) to the GT corners;
``separate``     the sum of one L1 term per component, unit weights (the warm-up losses);
``weighted``     the same terms, each weighted by how far one unit of it moves the corners
                 at the ground truth (the mean corner displacement per unit, a Jacobian
                 norm) — the weighting the lifting loss applies by itself.

All seeds run as one batch (the objective is a sum over seeds, so their gradients do not
mix). :func:`run_lifting_experiment` returns the per-step corner errors and per-component
gradient norms; :func:`plot_lifting_experiment` draws them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from augkit.io import atomic_path
from augkit.train.config import TrainConfig
from augkit.train.lifting import box_to_allo_targets, lift_allocentric, lifting_loss, quat_distance

#: KITTI car mean extents (w, h, l), metres: the base the extent head deviates from (the trainer's).
CAR_MEAN_WHL = TrainConfig.class_mean_whl

Objective = Literal["lifting", "separate", "weighted"]
COMPONENTS = ("quaternion", "centroid", "depth", "extents")


@dataclass(frozen=True)
class LiftingExperimentConfig:
    """Settings of one run."""

    steps: int = 3000
    """SGD iterations."""
    lr: float = 0.02
    """Learning rate (decayed x0.1 at 60 % and 85 % of the steps, as the paper's schedule)."""
    momentum: float = 0.9
    """SGD momentum."""
    depth_start_range: tuple[float, float] = (0.5, 1.5)
    """Start depth = GT depth x U(range)."""
    centroid_start_range: float = 0.5
    """Start centroid offset ~ U(-r, r) RoI sizes from the GT centroid."""
    extent_start_sigma: float = 0.3
    """Start extents = class mean + N(0, sigma) metres."""


@dataclass(frozen=True)
class LiftingExperimentResult:
    """``corner_error`` (steps + 1, seeds) metres (mean corner distance, entry 0 = start);
    ``grad_norm`` {component: (steps, seeds)} gradient norm of the objective per component."""

    objective: str
    corner_error: np.ndarray
    grad_norm: dict


def _roi_params(roi):
    x1, y1, x2, y2 = roi
    return np.array([(x1 + x2) / 2, (y1 + y2) / 2]), np.array([x2 - x1, y2 - y1])


def run_lifting_experiment(
    box,
    P2,
    roi,
    objective: Objective,
    seeds,
    cfg: LiftingExperimentConfig = LiftingExperimentConfig(),
    weights: dict | None = None,
) -> LiftingExperimentResult:
    """Optimise the lifting components of one box from ``len(seeds)`` random starts.

    Parameters
    ----------
    box : (7,) KITTI box ``x, y, z, h, w, l, ry``. P2 : (3, 4). roi : (4,) ``x1 y1 x2 y2`` px.
    objective : ``lifting`` / ``separate`` / ``weighted``.
    seeds : sequence of int — one ``np.random.Generator`` start per seed.
    weights : per-component weights for ``weighted`` (default :func:`jacobian_weights`).
    """
    tg = box_to_allo_targets(np.asarray(box)[None], P2)
    centre, size = _roi_params(roi)
    mean = np.asarray(CAR_MEAN_WHL)
    starts = []
    for s in seeds:
        rng = np.random.default_rng(s)
        q = rng.normal(size=4)
        starts.append(
            np.concatenate(
                [
                    q / np.linalg.norm(q),
                    (tg["uv"][0] - centre) / size + rng.uniform(-cfg.centroid_start_range, cfg.centroid_start_range, 2),
                    [tg["depth"][0] * rng.uniform(*cfg.depth_start_range)],
                    rng.normal(0, cfg.extent_start_sigma, 3),
                ]
            )
        )
    x0 = torch.tensor(np.stack(starts), dtype=torch.float64)
    S = len(seeds)
    q = x0[:, :4].clone().requires_grad_(True)
    c = x0[:, 4:6].clone().requires_grad_(True)
    z = x0[:, 6].clone().requires_grad_(True)
    e = x0[:, 7:].clone().requires_grad_(True)
    P = torch.tensor(np.asarray(P2), dtype=torch.float64).expand(S, 3, 4)
    t_centre, t_size, t_mean = (torch.tensor(a, dtype=torch.float64) for a in (centre, size, mean))
    gt = {k: torch.tensor(v, dtype=torch.float64) for k, v in tg.items()}
    c_gt = (gt["uv"][0] - t_centre) / t_size
    e_gt = gt["dims_whl"][0] - t_mean
    w = weights or (jacobian_weights(box, P2, roi) if objective == "weighted" else dict.fromkeys(COMPONENTS, 1.0))

    def corners():
        return lift_allocentric(q, t_centre + c * t_size, z, t_mean + e, P)

    opt = torch.optim.SGD([q, c, z, e], lr=cfg.lr, momentum=cfg.momentum)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, [int(0.6 * cfg.steps), int(0.85 * cfg.steps)], 0.1)
    err = np.zeros((cfg.steps + 1, S))
    gnorm = {k: np.zeros((cfg.steps, S)) for k in COMPONENTS}
    for it in range(cfg.steps + 1):
        B = corners()
        per_seed = lifting_loss(B, gt["corners"][0])
        err[it] = per_seed.detach().numpy()
        if it == cfg.steps:
            break
        if objective == "lifting":
            loss = per_seed.sum()
        else:
            loss = (
                w["quaternion"] * quat_distance(q, gt["q_allo"][0])
                + w["centroid"] * (c - c_gt).abs().sum(-1)
                + w["depth"] * (z - gt["depth"][0]).abs()
                + w["extents"] * (e - e_gt).abs().sum(-1)
            ).sum()
        opt.zero_grad()
        loss.backward()
        for k, p in zip(COMPONENTS, (q, c, z, e)):
            g = p.grad if p.grad.ndim > 1 else p.grad[:, None]
            gnorm[k][it] = g.norm(dim=-1).numpy()
        opt.step()
        sched.step()
    return LiftingExperimentResult(objective, err, gnorm)


def jacobian_weights(box, P2, roi) -> dict:
    """Mean corner displacement (m) per unit of each component at the ground truth.

    Finite differences of the lifting, one unit direction at a time, averaged over the
    component's coordinates: the metric weight of an L1 term on that component.
    """
    tg = box_to_allo_targets(np.asarray(box)[None], P2)
    centre, size = _roi_params(roi)
    x = np.concatenate([tg["q_allo"][0], (tg["uv"][0] - centre) / size, tg["depth"], tg["dims_whl"][0] - CAR_MEAN_WHL])
    t = lambda a: torch.tensor(a, dtype=torch.float64)
    P = t(np.asarray(P2))

    def lift(v):
        return lift_allocentric(t(v[:4]), t(centre + v[4:6] * size), t(v[6]), t(CAR_MEAN_WHL + v[7:]), P)

    B0 = lift(x)
    h = 1e-4
    disp = []
    for i in range(10):
        d = np.zeros(10)
        d[i] = h
        disp.append(((lift(x + d) - B0).norm(dim=-1).mean() / h).item())
    slices = {"quaternion": slice(0, 4), "centroid": slice(4, 6), "depth": slice(6, 7), "extents": slice(7, 10)}
    return {k: float(np.mean(disp[s])) for k, s in slices.items()}


def plot_lifting_experiment(results: list[LiftingExperimentResult], path, *, title: str = "") -> None:
    """PNG: corner error per objective (median and range over seeds) and the lifting run's gradient norms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    colours = {"lifting": "C0", "separate": "C3", "weighted": "C2"}
    for r in results:
        e = r.corner_error
        x = np.arange(len(e))
        ax[0].plot(
            x,
            np.median(e, 1),
            color=colours.get(r.objective),
            label=f"{r.objective}: final mean {e[-1].mean() * 100:.2f} cm",
        )
        ax[0].fill_between(x, e.min(1), e.max(1), color=colours.get(r.objective), alpha=0.2, lw=0)
    ax[0].axhline(0.02, color="k", ls=":", lw=1, label="2 cm")
    ax[0].set(
        yscale="log",
        xlabel="SGD iteration",
        ylabel="mean corner error (m)",
        title="corner error, median and range over seeds",
    )
    ax[0].legend(fontsize=8)
    lift = next((r for r in results if r.objective == "lifting"), results[0])
    for k, g in lift.grad_norm.items():
        ax[1].plot(np.median(g, 1), label=k, lw=1)
    ax[1].set(
        yscale="log",
        xlabel="SGD iteration",
        ylabel="|dL/d component|",
        title=f"gradient norms under the {lift.objective} loss (median)",
    )
    ax[1].legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)


def run_competing_experiment(
    boxes,
    P2s,
    rois,
    objective: Objective,
    seed: int,
    *,
    rank: int = 2,
    cfg: LiftingExperimentConfig = LiftingExperimentConfig(),
) -> np.ndarray:
    """The same components for several boxes, *competing* for shared parameters.

    The 10 lifting components of box ``i`` are ``b + A_i @ B`` (a shared bias ``b`` (10,),
    a per-box code ``A_i`` (rank,) and a shared basis ``B`` (rank, 10)): with ``rank`` below
    what the boxes need, no objective can fit all of them, and the objective decides where the
    residual error goes — as the shared features of a network do. Returns the (steps + 1, N)
    mean corner errors (metres).
    """
    tg = [box_to_allo_targets(np.asarray(b)[None], P) for b, P in zip(boxes, P2s)]
    N = len(tg)
    cs, ss = zip(*[_roi_params(r) for r in rois])
    t = lambda a: torch.tensor(np.asarray(a), dtype=torch.float64)
    centre, size, P = t(np.stack(cs)), t(np.stack(ss)), t(np.stack(P2s))
    mean = t(CAR_MEAN_WHL)
    gt_x = t(
        np.stack(
            [
                np.concatenate([g["q_allo"][0], (g["uv"][0] - c) / s, g["depth"], g["dims_whl"][0] - CAR_MEAN_WHL])
                for g, c, s in zip(tg, cs, ss)
            ]
        )
    )
    gt_c = t(np.stack([g["corners"][0] for g in tg]))
    g = torch.Generator().manual_seed(seed)
    b = torch.tensor([1.0, 0, 0, 0, 0, 0, 20.0, 0, 0, 0], dtype=torch.float64).requires_grad_(True)
    A = (0.1 * torch.randn(N, rank, generator=g, dtype=torch.float64)).requires_grad_(True)
    B = (0.1 * torch.randn(rank, 10, generator=g, dtype=torch.float64)).requires_grad_(True)
    W = [jacobian_weights(bx, Pi, r) for bx, Pi, r in zip(boxes, P2s, rois)]
    wq, wc, wz, we = (
        t([w[k] for w in W]) if objective == "weighted" else torch.ones(N, dtype=torch.float64) for k in COMPONENTS
    )
    opt = torch.optim.SGD([b, A, B], lr=cfg.lr, momentum=cfg.momentum)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, [int(0.6 * cfg.steps), int(0.85 * cfg.steps)], 0.1)
    err = np.zeros((cfg.steps + 1, N))
    for it in range(cfg.steps + 1):
        x = b + A @ B
        q, c, z, e = x[:, :4], x[:, 4:6], x[:, 6], x[:, 7:]
        corners = lift_allocentric(q, centre + c * size, z.clamp_min(1.0), mean + e, P)
        per = lifting_loss(corners, gt_c)
        err[it] = per.detach().numpy()
        if it == cfg.steps:
            break
        if objective == "lifting":
            loss = per.sum()
        else:
            loss = (
                wq * quat_distance(q, gt_x[:, :4])
                + wc * (c - gt_x[:, 4:6]).abs().sum(-1)
                + wz * (z - gt_x[:, 6]).abs()
                + we * (e - gt_x[:, 7:]).abs().sum(-1)
            ).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    return err
