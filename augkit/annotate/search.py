r"""Greedy search on the latent hypersphere, started from every median of the shape space.

Each start keeps a current latent ``z`` and a step ``sigma`` (radians). A round proposes
:attr:`FitConfig.candidates` points ``cos(sigma) z + sin(sigma) u`` (``u`` a random unit
tangent at ``z``) per start; **the proposals of all starts are decoded in one batch**. A
start accepts its best proposal when it lowers the objective (and grows its step), else it
shrinks its step. After :attr:`FitConfig.prune_after` rounds only the best
:attr:`FitConfig.keep_starts` starts go on. The prior of a start's proposals is measured
from that start's median. Deterministic for a given ``rng``.

An optional refinement (:func:`refine_gradient`) follows with gradient steps on the
objective, the gradient taken by central differences in the tangent space (two decodes per
latent dimension, all in one batch), so it only needs :meth:`ShapeSpace.decode_tsdf`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from augkit.annotate.objective import FitProblem


@dataclass(frozen=True)
class SearchResult:
    """Outcome of a search."""

    latent: np.ndarray
    """(d,) float64 unit latent of the best shape."""
    start: str
    """Name of the median the winning search started from."""
    objective: float
    terms: dict
    """{term: float} of the winner."""
    tsdf: np.ndarray
    """(X, Y, Z) float32 decoded TSDF of the winner."""
    start_objectives: dict
    """{median name: objective at the median itself}."""
    n_decodes: int


def _tangent_steps(z: np.ndarray, sigma: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, d) unit points at geodesic distance ``sigma`` from unit ``z`` in random directions."""
    u = rng.standard_normal((n, len(z)))
    u -= (u @ z)[:, None] * z
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    out = np.cos(sigma) * z + np.sin(sigma) * u
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def greedy_search(problem: FitProblem, space, starts: dict, rng: np.random.Generator) -> SearchResult:
    """Minimise ``problem``'s objective over the unit latents of ``space``.

    Parameters
    ----------
    problem : the instance's :class:`FitProblem`.
    space : :class:`augkit.shape.space.ShapeSpace` (only ``decode_tsdf`` is used).
    starts : {name: (d,) unit latent} — the medians to start from, in a fixed order.
    rng : drives the proposals.
    """
    c = problem.cfg
    names = list(starts)
    Z0 = np.stack([np.asarray(starts[n], np.float64) for n in names])
    Z0 /= np.linalg.norm(Z0, axis=1, keepdims=True)
    T = space.decode_tsdf(Z0)
    f, terms = problem.evaluate(T, Z0, Z0)
    n_dec = len(Z0)
    start_obj = {n: float(f[i]) for i, n in enumerate(names)}
    cur_z, cur_f, cur_T = Z0.copy(), f.copy(), T.copy()
    cur_terms = [{k: float(v[i]) for k, v in terms.items()} for i in range(len(names))]
    sigma = np.full(len(names), c.step0)
    active = np.ones(len(names), bool)
    for r in range(c.rounds):
        if r == c.prune_after and c.keep_starts < len(names):
            keep = np.argsort(cur_f, kind="stable")[:c.keep_starts]
            active[:] = False
            active[keep] = True
        active &= sigma >= c.step_min
        # Draw for every start every round, so the stream does not depend on which are active.
        props = [_tangent_steps(cur_z[i], sigma[i], c.candidates, rng) for i in range(len(names))]
        act = np.flatnonzero(active)
        if not len(act):
            break
        Zc = np.concatenate([props[i] for i in act])
        Sc = np.repeat(Z0[act], c.candidates, axis=0)
        Tc = space.decode_tsdf(Zc)
        n_dec += len(Zc)
        fc, tc = problem.evaluate(Tc, Zc, Sc)
        for j, i in enumerate(act):
            sl = slice(j * c.candidates, (j + 1) * c.candidates)
            b = sl.start + int(np.argmin(fc[sl]))
            if fc[b] < cur_f[i]:
                cur_z[i], cur_f[i], cur_T[i] = Zc[b], fc[b], Tc[b]
                cur_terms[i] = {k: float(v[b]) for k, v in tc.items()}
                sigma[i] = min(sigma[i] * c.grow, 4 * c.step0)
            else:
                sigma[i] *= c.shrink
    w = int(np.argmin(cur_f))
    return SearchResult(cur_z[w].copy(), names[w], float(cur_f[w]), cur_terms[w], cur_T[w].copy(), start_obj, n_dec)


def refine_gradient(problem: FitProblem, space, res: SearchResult, start_latent: np.ndarray, steps: int = 5,
                    h: float = 0.01, lr: float = 0.05) -> SearchResult:
    """Gradient steps from a search result (central differences in the tangent space, backtracking).

    Keeps the greedy result when no step improves it, so the objective never gets worse.
    """
    z, f, T, terms = res.latent.copy(), res.objective, res.tsdf, dict(res.terms)
    d = len(z)
    n_dec = res.n_decodes
    for _ in range(steps):
        # Orthonormal tangent basis at z.
        Q, _ = np.linalg.qr(np.c_[z, np.eye(d)])
        basis = Q[:, 1:d].T
        probes = np.concatenate([np.cos(h) * z + np.sin(h) * basis, np.cos(h) * z - np.sin(h) * basis])
        fp, _ = problem.evaluate(space.decode_tsdf(probes), probes, start_latent)
        n_dec += len(probes)
        g = (fp[:d - 1] - fp[d - 1:]) / (2 * h)
        gn = np.linalg.norm(g)
        if gn < 1e-9:
            break
        u = -(g / gn) @ basis
        angles = lr * np.array([1.0, 0.5, 0.25, 0.125])
        cand = np.cos(angles)[:, None] * z + np.sin(angles)[:, None] * u
        cand /= np.linalg.norm(cand, axis=1, keepdims=True)
        Tc = space.decode_tsdf(cand)
        n_dec += len(cand)
        fc, tc = problem.evaluate(Tc, cand, start_latent)
        b = int(np.argmin(fc))
        if fc[b] >= f:
            lr *= 0.25
            continue
        z, f, T = cand[b], float(fc[b]), Tc[b]
        terms = {k: float(v[b]) for k, v in tc.items()}
    return SearchResult(z, res.start, f, terms, T, res.start_objectives, n_dec)
