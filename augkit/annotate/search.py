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


_START_CACHE: dict = {}


def start_models(space, starts: dict, probe: float):
    """Decoded TSDFs of the starts and of their finite-difference probes, cached per process.

    They do not depend on the instance, so every instance after the first reuses them.
    Returns (names, Z0 (S, d), T0 (S, X, Y, Z), bases [(d-1, d)], probe TSDFs [(d-1, X, Y, Z)]).
    """
    key = (id(space), tuple(starts), tuple(np.asarray(starts[n], np.float64).tobytes() for n in starts), probe)
    hit = _START_CACHE.get(key)
    if hit is not None and hit[0] is space:
        return hit[1]
    names = list(starts)
    Z0 = np.stack([np.asarray(starts[n], np.float64) for n in names])
    Z0 /= np.linalg.norm(Z0, axis=1, keepdims=True)
    bases = [_tangent_basis(z) for z in Z0]
    probes = np.concatenate([_exp(z, probe * b) for z, b in zip(Z0, bases)])
    T = space.decode_tsdf(np.concatenate([Z0, probes]))
    S, m = len(names), len(bases[0])
    out = (names, Z0, T[:S], bases, [T[S + i * m : S + (i + 1) * m] for i in range(S)])
    _START_CACHE.clear()  # one space per process at a time
    _START_CACHE[key] = (space, out)
    return out


def linearised_search(problem: FitProblem, space, starts: dict, rng: np.random.Generator) -> SearchResult:
    """Greedy search on a first-order model of the decoder, each move verified by a true decode.

    Every start keeps a chart of the sphere (its exponential map at a centre ``c`` with an
    orthonormal tangent basis) and a linear model of the values the objective samples,
    ``v(delta) = v_cur + J (delta - delta_cur)`` with ``J`` from forward differences (``d - 1``
    decodes when a chart is built). An outer iteration runs a greedy search on the model
    (random proposals at step ``sigma`` inside a trust radius, accept improving, shrink
    otherwise; no decode), then decodes the end point (one decode per start, all starts in
    one batch): the move is accepted only if the *true* objective improves. ``J`` gets a
    Broyden rank-one update from every verified decode, the trust radius grows or halves,
    and a chart is rebuilt when the current point is more than :attr:`FitConfig.rebuild`
    from its centre. The starts' charts (the medians and their probes) do not depend on the
    instance and are decoded once per process (:func:`start_models`). After the first outer
    iteration only the best :attr:`FitConfig.keep_starts` starts go on.
    """
    c = problem.cfg
    names, Z0, T0, bases, probeT = start_models(space, starts, c.probe)
    S = len(names)
    vals = problem.sample(T0)
    f, terms = problem.score(vals, Z0, Z0)
    n_dec = 0
    start_obj = {n: float(f[i]) for i, n in enumerate(names)}
    st = []
    for i in range(S):
        v0 = {k: v[i].astype(np.float32) for k, v in vals.items()}
        pv = problem.sample(probeT[i])
        J = {k: (pv[k] - v0[k][None]) / c.probe for k in pv}
        st.append(
            {
                "c": Z0[i],
                "B": bases[i],
                "J": J,
                "d": np.zeros(len(bases[i])),
                "v": v0,
                "z": Z0[i].copy(),
                "f": float(f[i]),
                "T": T0[i],
                "terms": {k: float(t[i]) for k, t in terms.items()},
                "trust": c.step0,
            }
        )
    active = np.ones(S, bool)
    for it in range(c.outer):
        if it == 1 and c.keep_starts < S:
            keep = np.argsort([s["f"] for s in st], kind="stable")[: c.keep_starts]
            active[:] = False
            active[keep] = True
        for i in range(S):
            active[i] &= st[i]["trust"] >= c.step_min
        act = np.flatnonzero(active)
        if not len(act):
            break
        # Rebuild the charts that drifted too far, in one batch.
        need = [i for i in act if np.linalg.norm(st[i]["d"]) > c.rebuild]
        if need:
            nb = [_tangent_basis(st[i]["z"]) for i in need]
            probes = np.concatenate([_exp(st[i]["z"], c.probe * b) for i, b in zip(need, nb)])
            pv = problem.sample(space.decode_tsdf(probes))
            n_dec += len(probes)
            m = len(nb[0])
            for j, (i, b) in enumerate(zip(need, nb)):
                s = st[i]
                s["c"], s["B"], s["d"] = s["z"].copy(), b, np.zeros(m)
                s["J"] = {k: (pv[k][j * m : (j + 1) * m] - s["v"][k][None]) / c.probe for k in pv}
        ends = []
        for i in act:
            s = st[i]
            delta, f_model, sigma = s["d"].copy(), s["f"], s["trust"] / 2
            for _ in range(c.inner_rounds):
                u = rng.standard_normal((c.candidates, len(delta)))
                u /= np.linalg.norm(u, axis=1, keepdims=True)
                step = sigma * u
                nrm = np.linalg.norm(step, axis=1, keepdims=True)
                step = np.where(nrm > s["trust"], step * (s["trust"] / np.maximum(nrm, 1e-12)), step)
                cand = delta + step
                dd = cand - s["d"]
                dd32 = dd.astype(np.float32)
                lv = {k: s["v"][k][None] + dd32 @ s["J"][k] for k in s["v"]}
                zc = _exp(s["c"], cand @ s["B"])
                fc, _ = problem.score(lv, zc, Z0[i])
                b = int(np.argmin(fc))
                if fc[b] < f_model:
                    delta, f_model = cand[b], fc[b]
                else:
                    sigma *= c.shrink
                    if sigma < c.step_min / 4:
                        break
            ends.append(delta)
        Zv = np.stack([_exp(st[i]["c"], (dl @ st[i]["B"])[None])[0] for i, dl in zip(act, ends)])
        Tv = space.decode_tsdf(Zv)
        n_dec += len(Zv)
        vv = problem.sample(Tv)
        fv, tv = problem.score(vv, Zv, Z0[act])
        for j, i in enumerate(act):
            s = st[i]
            dd = ends[j] - s["d"]
            step = float(np.linalg.norm(dd))
            if step <= 0:
                s["trust"] *= 0.5
                continue
            vt = {k: v[j].astype(np.float32) for k, v in vv.items()}
            # Broyden: make the model exact at the verified point.
            for k in s["J"]:
                pred = s["v"][k] + dd.astype(np.float32) @ s["J"][k]
                s["J"][k] = (s["J"][k] + np.outer(dd / (dd @ dd), vt[k] - pred)).astype(np.float32)
            if fv[j] < s["f"]:
                s.update(
                    d=ends[j], v=vt, z=Zv[j], f=float(fv[j]), T=Tv[j], terms={k: float(t[j]) for k, t in tv.items()}
                )
                s["trust"] = min(max(s["trust"], 2 * step), 4 * c.step0)
            else:
                s["trust"] = 0.5 * step
    w = int(np.argmin([s["f"] for s in st]))
    return SearchResult(st[w]["z"].copy(), names[w], st[w]["f"], st[w]["terms"], st[w]["T"].copy(), start_obj, n_dec)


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
            keep = np.argsort(cur_f, kind="stable")[: c.keep_starts]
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


def refine_gradient(
    problem: FitProblem,
    space,
    res: SearchResult,
    start_latent: np.ndarray,
    steps: int = 5,
    h: float = 0.01,
    lr: float = 0.05,
) -> SearchResult:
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
        g = (fp[: d - 1] - fp[d - 1 :]) / (2 * h)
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
