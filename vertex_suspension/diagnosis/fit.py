"""Bounded least squares for many problems at once (lockstep Levenberg-Marquardt).

Each problem (a candidate combination on one dataset) has its own parameter vector, bounds,
damping factor and acceptance; all problems' trial points and finite-difference Jacobians are
evaluated together in one batched call of :class:`~.model.Evaluator` per iteration. Bounds are
kept by projection with an active-set re-solve. The Jacobian is block-sparse: a parameter of
one impulse run (its excitation, or an event parameter) only needs that run simulated.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from scipy.optimize import lsq_linear

from .model import Evaluator, Item, Problem, evaluate_many


def assemble(ev: Evaluator, parts: dict, base: list[np.ndarray] | None = None) -> list[np.ndarray]:
    """Residual blocks [sweeps..., runs..., drive channels...] of one item; missing blocks from ``base``."""
    blocks: list[np.ndarray] = []
    i = 0
    qs = parts.get("qs")
    for s in ev.data.sweeps:
        if qs is not None:
            blocks.append(qs[i:i + s.n])
        else:
            blocks.append(base[len(blocks)] if base is not None else np.zeros(s.n))
        i += s.n
    ns = len(ev.data.sweeps)
    for r, run in enumerate(ev.data.impulses):
        if r in parts["runs"]:
            blocks.append(parts["runs"][r])
        else:
            blocks.append(base[ns + r] if base is not None else np.zeros(run.n))
    drive = parts.get("drive")                   # the drive channel's blocks, after the runs
    i = 0
    for j in ev.drive_sweeps:
        n = ev.data.sweeps[j].n
        if drive is not None:
            blocks.append(drive[i:i + n])
        else:
            blocks.append(base[len(blocks)] if base is not None else np.zeros(n))
        i += n
    return blocks


@dataclass
class FitState:
    problem: Problem
    x: np.ndarray
    free: np.ndarray                       #: bool mask of the fitted parameters
    blocks: list[np.ndarray] = field(default_factory=list)
    J: np.ndarray | None = None
    lam: float = 1e-2
    cost: float = np.inf
    done: bool = False
    iterations: int = 0
    checked: np.ndarray | None = field(default=None, repr=False)   #: the J last found not converged

    @property
    def r(self) -> np.ndarray:
        return np.concatenate(self.blocks) if self.blocks else np.zeros(0)


def _steps(problem: Problem, x: np.ndarray, free: np.ndarray) -> np.ndarray:
    h = 1e-4 * (problem.hi - problem.lo)
    return np.where(x + h > problem.hi, -h, h) * free


def _per_state(ev: "Evaluator | Sequence[Evaluator]", n: int) -> list[Evaluator]:
    """The evaluator of each of n states: one for all, or one each."""
    return list(ev) if isinstance(ev, (list, tuple)) else [ev] * n


def eval_with_jacobian(ev: "Evaluator | Sequence[Evaluator]", states: Sequence[FitState], xs: Sequence[np.ndarray],
                       need_jac: Sequence[bool]) -> list[tuple[list[np.ndarray], np.ndarray | None]]:
    """Residual blocks (and finite-difference Jacobians) of every state at its x. ``ev``: the
    evaluator of all states, or a list with each state's (states of several datasets are then
    evaluated in one batched integration, :func:`~.model.evaluate_many`)."""
    evs = _per_state(ev, len(states))
    requests: dict[int, tuple[Evaluator, list[Item], list[tuple[int, int]]]] = {}
    for s_i, (st, x, nj) in enumerate(zip(states, xs, need_jac)):
        e = evs[s_i]
        _, items, index = requests.setdefault(id(e), (e, [], []))
        allruns = list(range(e.R))
        items.append(Item(st.problem, x, True, allruns))
        index.append((s_i, -1))
        if nj:
            h = _steps(st.problem, x, st.free)
            for j in np.nonzero(st.free)[0]:
                xj = x.copy()
                xj[j] += h[j]
                k = st.problem.kind[j]
                items.append(Item(st.problem, xj, bool(k == -1), allruns if k == -1 else [int(k)]))
                index.append((s_i, int(j)))
    reqs = list(requests.values())
    results = evaluate_many([(e, items) for e, items, _ in reqs])
    index = [ij for _, _, idx in reqs for ij in idx]
    parts = [pr for res in results for pr in res]
    out: list[list] = [[None, None] for _ in states]
    for (s_i, j), pr in zip(index, parts):
        if j == -1:
            out[s_i][0] = assemble(evs[s_i], pr)
    for s_i, (st, x, nj) in enumerate(zip(states, xs, need_jac)):
        if nj:
            out[s_i][1] = np.zeros((sum(b.size for b in out[s_i][0]), st.problem.lo.size))
    for (s_i, j), pr in zip(index, parts):
        if j >= 0:
            st, x = states[s_i], xs[s_i]
            base = out[s_i][0]
            h = _steps(st.problem, x, st.free)[j]
            col = np.concatenate(assemble(evs[s_i], pr, base)) - np.concatenate(base)
            out[s_i][1][:, j] = col / h
    return [(a, b) for a, b in out]


def _cost(blocks: list[np.ndarray]) -> float:
    r = np.concatenate(blocks) if blocks else np.zeros(0)
    return float(np.dot(r, r)) if np.all(np.isfinite(r)) else np.inf


def _step(st: FitState) -> np.ndarray:
    p, x, J, r = st.problem, st.x, st.J, st.r
    F = np.nonzero(st.free)[0]
    fixed = np.zeros(p.lo.size, bool)
    for _ in range(3):
        idx = np.array([j for j in F if not fixed[j]], int)
        delta = np.zeros_like(x)
        if idx.size == 0:
            return x
        Jf = J[:, idx]
        A = Jf.T @ Jf
        g = Jf.T @ r
        dA = np.diag(A).copy()
        dA[dA <= 0] = 1.0
        try:
            delta[idx] = np.linalg.solve(A + st.lam * np.diag(dA) + 1e-12 * np.eye(idx.size), -g)
        except np.linalg.LinAlgError:
            delta[idx] = -g / (dA * (1 + st.lam))
        xn = x + delta
        hit = ((xn < p.lo) | (xn > p.hi)) & ~fixed & st.free
        if not hit.any():
            return np.clip(xn, p.lo, p.hi)
        fixed |= hit & (((x <= p.lo + 1e-12) & (delta < 0)) | ((x >= p.hi - 1e-12) & (delta > 0)))
        if not (hit & ~fixed).any():
            continue
        return np.clip(xn, p.lo, p.hi)
    return np.clip(x + delta, p.lo, p.hi)


def converged(st: FitState, rtol: float) -> bool:
    """True when even the undamped Gauss-Newton step, which the linear model at the current
    point expects to gain the most, would lower the cost by less than ``rtol`` of it: the
    Levenberg-Marquardt iterations that would follow could only be refused steps (with the
    damping raised until it gives up) or steps gaining less than ``rtol``, which end the fit
    anyway. Bounds are ignored, so the expected gain is never too small."""
    if st.J is None or not np.isfinite(st.cost) or st.cost <= 0:
        return False
    F = np.nonzero(st.free)[0]
    if F.size == 0:
        return True
    J, r = st.J[:, F], st.r
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(r))):
        return False
    sc = np.linalg.norm(J, axis=0)
    sc[sc <= 0] = 1.0
    step, *_ = np.linalg.lstsq(J / sc, -r, rcond=1e-10)
    gain = float(np.sum((J / sc @ step) ** 2))
    return gain < rtol * st.cost


def lockstep_lm(ev: "Evaluator | Sequence[Evaluator]", states: list[FitState], max_iter: int = 12,
                rtol: float = 3e-4, progress: Callable[[], None] | None = None) -> list[FitState]:
    """Fit every state's free parameters (in place). ``ev``: the evaluator of all states, or a
    list with each state's (the states of the training and the held-out data then share each
    iteration's batched integration; every state keeps its own damping and acceptance, so each
    follows the iterations it would alone)."""
    if not states:
        return states
    evs = _per_state(ev, len(states))
    first = eval_with_jacobian(evs, states, [s.x for s in states], [True] * len(states))
    for st, (blocks, J) in zip(states, first):
        st.blocks, st.J, st.cost = blocks, J, _cost(blocks)
        if not np.isfinite(st.cost):
            st.done = True
    for _ in range(max_iter):
        for s in states:
            # a state whose step was refused keeps its J and r: its test would say the same
            if not s.done and s.J is not s.checked:
                s.checked = s.J
                if converged(s, rtol):
                    s.done = True
        act = [i for i, s in enumerate(states) if not s.done]
        if not act:
            break
        active = [states[i] for i in act]
        trial = [_step(s) for s in active]
        res = eval_with_jacobian([evs[i] for i in act], active, trial, [True] * len(active))
        for st, xt, (blocks, J) in zip(active, trial, res):
            st.iterations += 1
            c = _cost(blocks)
            if c < st.cost:
                gain = (st.cost - c) / max(st.cost, 1e-300)
                st.x, st.blocks, st.J, st.cost = xt, blocks, J, c
                st.lam = max(st.lam / 3.0, 1e-7)
                if gain < rtol:
                    st.done = True
            else:
                st.lam *= 8.0
                if st.lam > 1e6:
                    st.done = True
        if progress:
            progress()
    return states


def linear_starts(ev: Evaluator, union: Problem, x0: np.ndarray, blocks0: list[np.ndarray], J: np.ndarray,
                  problems: Sequence[Problem]) -> list[np.ndarray]:
    """Start of each single-candidate problem from the union's Jacobian at the null (bounded
    linear least squares over the candidate's and the nuisance columns)."""
    r0 = np.concatenate(blocks0)
    starts = []
    for pr in problems:
        cols = [union.names.index(n) for n in pr.names]
        A = J[:, cols]
        xc = x0[cols]
        lo, hi = pr.lo - xc, pr.hi - xc
        lo = np.minimum(lo, -1e-12)
        hi = np.maximum(hi, 1e-12)
        scale = np.maximum(np.linalg.norm(A, axis=0), 1e-12)
        sol = lsq_linear(A / scale, -r0, bounds=(lo * scale, hi * scale), method="bvls", max_iter=200)
        starts.append(np.clip(xc + sol.x / scale, pr.lo, pr.hi))
    return starts


def independent_share(r: np.ndarray) -> float:
    """The share of samples that are effectively independent, ``1 / tau`` with the integrated
    autocorrelation time ``tau = -1 + 2 sum_m (rho_2m + rho_2m+1)`` summed while the pair sums
    stay positive (Geyer's initial positive sequence, 1992), in [0.005, 1].

    A residual that still holds a model misfit is correlated; counting its samples as
    independent would overstate any evidence drawn from it. Unlike a lag-1 (AR(1)) estimate,
    this one sees that an oscillating misfit (an impulse run's ringing) decorrelates within
    about a quarter period, while a slowly drifting one (a sweep) does not."""
    r = np.asarray(r, float)
    n = r.size
    if n < 4 or not np.all(np.isfinite(r)):
        return 1.0
    a = r - r.mean()
    den = float(np.dot(a, a))
    if den <= 0:
        return 1.0
    spec = np.fft.rfft(a, 2 * n)
    acf = np.fft.irfft(spec * np.conj(spec), 2 * n)[:n] / den
    tau = -1.0
    for m in range(0, n - 1, 2):
        pair = acf[m] + acf[m + 1]
        if pair <= 0.0:
            break
        tau += 2.0 * pair
    return float(min(max(1.0 / max(tau, 1.0), 0.005), 1.0))


def covariance(st: FitState) -> np.ndarray:
    """Parameter covariance from the Jacobian: a block-wise sandwich
    ``A^-1 (sum_b s2_b / f_b J_b' J_b) A^-1`` with ``A = J'J``, where each block's residual
    variance ``s2_b`` (at least 1: the noise) and its share of effectively independent samples
    ``f_b`` inflate only that block's information. A strongly correlated misfit left in one
    block (a sweep's) then widens the sigma of the parameters that block determines, instead
    of being averaged away with the other blocks' shares (as a single factor, the mean share,
    did before: a payload share came out 3 sigma from the truth)."""
    n = st.problem.lo.size
    cov = np.full((n, n), np.nan)
    F = np.nonzero(st.free)[0]
    if st.J is None or F.size == 0:
        return cov
    J = st.J[:, F]
    try:
        Ainv = np.linalg.pinv(J.T @ J)
    except np.linalg.LinAlgError:
        return cov
    B = np.zeros((F.size, F.size))
    i = 0
    for b in st.blocks:
        m = b.size
        if m == 0:
            continue
        Jb = J[i:i + m]
        i += m
        s2 = max(float(np.dot(b, b)) / max(m - F.size / max(len(st.blocks), 1), 1.0), 1.0)
        B += (s2 / independent_share(b)) * (Jb.T @ Jb)
    cov[np.ix_(F, F)] = Ainv @ B @ Ainv
    return cov
