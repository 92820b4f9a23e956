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
    """Minimise the objective from every median: :func:`linearised_search` or :func:`plain_search`
    as :attr:`FitConfig.search` says."""
    if problem.cfg.search == "plain":
        return plain_search(problem, space, starts, rng)
    if problem.cfg.search == "linearised":
        return linearised_search(problem, space, starts, rng)
    raise ValueError(f"FitConfig.search must be 'plain' or 'linearised', got {problem.cfg.search!r}")


def _tangent_basis(z: np.ndarray) -> np.ndarray:
    """(d-1, d) orthonormal basis of the tangent space of the unit sphere at unit ``z``."""
    d = len(z)
    Q, _ = np.linalg.qr(np.c_[z, np.eye(d)])
    B = Q[:, 1:d].T
    return B


def _exp(z: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Exponential map of the sphere at unit ``z`` of tangent vectors ``v`` (n, d) -> (n, d)."""
    n = np.linalg.norm(v, axis=1, keepdims=True)
    safe = np.where(n > 1e-12, n, 1.0)
    out = np.cos(n) * z + np.sin(n) * v / safe
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def linearised_search(problem: FitProblem, space, starts: dict, rng: np.random.Generator) -> SearchResult:
    """Greedy search on a first-order model of the decoder, verified by true decodes.

    Per start and outer iteration: the decoder is linearised at the current latent ``z``
    by forward differences along an orthonormal tangent basis (``d - 1`` decodes, all
    starts in one batch); the sampled values the objective reads are then linear in the
    tangent step, so a greedy search (random proposals at step ``sigma`` inside a trust
    radius, accept improving, shrink otherwise) costs no decode. Its end point is decoded
    (one decode per start, batched) and accepted only if the *true* objective improves;
    otherwise the trust radius halves and the same model is searched again. After the first
    outer iteration only the best :attr:`FitConfig.keep_starts` starts go on.
    """
    c = problem.cfg
    names = list(starts)
    S = len(names)
    Z0 = np.stack([np.asarray(starts[n], np.float64) for n in names])
    Z0 /= np.linalg.norm(Z0, axis=1, keepdims=True)
    T = space.decode_tsdf(Z0)
    vals = problem.sample(T)
    f, terms = problem.score(vals, Z0, Z0)
    n_dec = S
    start_obj = {n: float(f[i]) for i, n in enumerate(names)}
    cur_z, cur_f, cur_T = Z0.copy(), f.copy(), T.copy()
    cur_vals = [{k: v[i] for k, v in vals.items()} for i in range(S)]
    cur_terms = [{k: float(v[i]) for k, v in terms.items()} for i in range(S)]
    trust = np.full(S, c.step0)
    active = np.ones(S, bool)
    model = [None] * S  # (basis, {key: (d-1, P) slopes}) at cur_z
    for it in range(c.outer):
        if it == 1 and c.keep_starts < S:
            keep = np.argsort(cur_f, kind="stable")[:c.keep_starts]
            active[:] = False
            active[keep] = True
        active &= trust >= c.step_min
        act = np.flatnonzero(active)
        if not len(act):
            break
        # (Re)build the models that are missing, in one batch.
        need = [i for i in act if model[i] is None]
        if need:
            bases = [_tangent_basis(cur_z[i]) for i in need]
            probes = np.concatenate([_exp(cur_z[i], c.probe * b) for i, b in zip(need, bases)])
            pv = problem.sample(space.decode_tsdf(probes))
            n_dec += len(probes)
            m = len(bases[0])
            for j, (i, b) in enumerate(zip(need, bases)):
                sl = slice(j * m, (j + 1) * m)
                model[i] = (b, {k: (pv[k][sl] - cur_vals[i][k][None]) / c.probe for k in pv})
        # Greedy on each model (no decodes).
        ends = []
        for i in act:
            basis, slope = model[i]
            base = cur_vals[i]
            delta = np.zeros(len(basis))
            f_model = cur_f[i]
            sigma = trust[i] / 2
            for _ in range(c.inner_rounds):
                u = rng.standard_normal((c.candidates * 2, len(basis)))
                u /= np.linalg.norm(u, axis=1, keepdims=True)
                cand = delta + sigma * u
                nrm = np.linalg.norm(cand, axis=1, keepdims=True)
                cand = np.where(nrm > trust[i], cand * (trust[i] / np.maximum(nrm, 1e-12)), cand)
                lv = {k: base[k][None] + cand @ slope[k] for k in base}
                zc = _exp(cur_z[i], cand @ basis)
                fc, _ = problem.score(lv, zc, Z0[i])
                b = int(np.argmin(fc))
                if fc[b] < f_model:
                    delta, f_model = cand[b], fc[b]
                else:
                    sigma *= c.shrink
                    if sigma < c.step_min / 4:
                        break
            ends.append(delta)
        Zv = np.stack([_exp(cur_z[i], (dl @ model[i][0])[None])[0] for i, dl in zip(act, ends)])
        Tv = space.decode_tsdf(Zv)
        n_dec += len(Zv)
        vv = problem.sample(Tv)
        fv, tv = problem.score(vv, Zv, Z0[act])
        for j, i in enumerate(act):
            step = float(np.linalg.norm(ends[j]))
            if fv[j] < cur_f[i] and step > 0:
                cur_z[i], cur_f[i], cur_T[i] = Zv[j], fv[j], Tv[j]
                cur_vals[i] = {k: v[j] for k, v in vv.items()}
                cur_terms[i] = {k: float(v[j]) for k, v in tv.items()}
                trust[i] = min(max(trust[i], 2 * step), 4 * c.step0)
                model[i] = None
            else:
                trust[i] = 0.5 * (step if step > 0 else trust[i])
    w = int(np.argmin(cur_f))
    return SearchResult(cur_z[w].copy(), names[w], float(cur_f[w]), cur_terms[w], cur_T[w].copy(), start_obj, n_dec)


def plain_search(problem: FitProblem, space, starts: dict, rng: np.random.Generator) -> SearchResult:
    """Plain batched greedy search: every proposal is decoded.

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
