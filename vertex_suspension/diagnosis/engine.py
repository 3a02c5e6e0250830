"""The diagnosis: baseline, candidate fits, held-out scores, forward selection, uncertainty.

Steps (see docs/diagnosis.md):

1. **Baseline.** The nominal model with only the excitation of each impulse run fitted
   (impulse, duration, onset), on the training and the held-out data.
2. **Candidates.** Every candidate is started from a bounded *linear* least-squares solution
   (one batched Jacobian of all candidates at the null) and from a random start, then fitted
   by bounded Levenberg-Marquardt on the training data, all candidates in lockstep.
3. **Held-out score.** With the candidate's parameters frozen, only the per-run excitation
   (and event parameters) are re-fitted on the held-out data. The score is a held-out BIC
   gain: ``sum_b f_b (chi2_0,b - chi2_c,b) - k ln N_eff`` where ``f_b`` is the share of
   effectively independent residual samples in block b (``fit.independent_share``), so correlated
   misfit counts for less than white noise; ``k`` counts the candidate's parameters.
4. **Forward selection.** The best candidate is taken if its score exceeds ``THRESHOLD``
   (25: beyond "very strong" evidence, 10, on the Kass-Raftery scale); further candidates are added while
   the held-out score of the addition exceeds it too. No candidate above it: "no significant
   gap".
5. **Pairs.** A candidate refused ahead of the first one selected may be half of the truth:
   the best refused singles are tried again jointly with the best of a re-screen on their
   residual, the pair judged by the same rules and each member by what it explains beside the
   other alone (:func:`_pair_screen`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..model import units as u
from ..model.params import CornerParams
from .candidates import CANDIDATES
from .data import Dataset
from .fit import FitState, independent_share, covariance, eval_with_jacobian, linear_starts, lockstep_lm
from .model import Evaluator, Problem, Spec

THRESHOLD = 25.0          #: held-out BIC gain that counts as a significant improvement
MIN_SHARE = 0.25          #: an added effect must remove this share of the remaining held-out misfit
MAX_SELECTED = 3
WORSE_SHARE = 0.05        #: a held-out channel is made worse when its weighted chi-square rises by
                          #: more than THRESHOLD and by more than this share of the reference's
REMAINING_GAP = 0.5       #: no further effect is sought once every channel's held-out gap is below this
ROUGH_STARTS = 1          #: random starts (besides the grid's, for candidates that declare
                          #: ``rough = True``)


def library(effects: Sequence[str] | None = None, plugins: Sequence[type] = ()) -> dict[str, Spec]:
    names = list(effects) if effects else list(CANDIDATES)
    unknown = [n for n in names if n not in CANDIDATES]
    if unknown:
        raise KeyError(f"unknown effect(s) {unknown}; known: {', '.join(CANDIDATES)}")
    lib = {n: Spec.of(n, CANDIDATES[n]) for n in names}
    for cls in plugins:
        lib[f"plugin:{cls.__name__}"] = Spec.of(f"plugin:{cls.__name__}", cls, plugin=True)
    return lib


def _initial_nuisance(ev: Evaluator) -> np.ndarray:
    out = []
    for r in ev.data.impulses:
        after = (r.t > r.onset) & (r.t < r.onset + 0.5)
        amp = float(np.max(np.abs(r.theta[after] - r.theta0))) if after.any() else 0.02
        out.append((max(amp * 2800.0, 10.0), 0.08, r.onset, 0.0))
    return np.array(out).reshape(-1)


#: the excitation grid each run's fit starts from: impulse magnitudes [N m] x durations [s]
SCAN_IMPULSES = (40.0, 80.0, 150.0, 250.0, 400.0, 600.0, 900.0, 1400.0, 2000.0, 2800.0)
SCAN_DURATIONS = (0.04, 0.08, 0.15)


def _scan_nuisance(ev: Evaluator, pr: Problem, x: np.ndarray) -> np.ndarray:
    """The best grid point of each run's impulse and duration, from one batched evaluation
    (every run integrated at every grid point). The swingarm's response to the impulse is far
    from linear in it (the travel limits, the SEE's kink, stiction), so a least-squares fit of
    the excitation from a single guess can stall in a local minimum that a candidate effect
    then "explains"; the grid start removes that."""
    return _scan_nuisance_many([(ev, pr, x)])[0]


def _scan_nuisance_many(jobs: Sequence[tuple[Evaluator, Problem, np.ndarray]]) -> list[np.ndarray]:
    """:func:`_scan_nuisance` of several datasets (training and held-out) in one batched
    integration."""
    from .model import Item, evaluate_many
    grid = [(a, b) for a in SCAN_IMPULSES for b in SCAN_DURATIONS]
    reqs, meta = [], []
    for ev, pr, x in jobs:
        if not ev.R:
            continue
        cols = [(pr.names.index(f"run{r}.impulse"), pr.names.index(f"run{r}.duration")) for r in range(ev.R)]
        xs = [x]                                   # the guess itself competes with the grid
        for a, b in grid:
            xg = x.copy()
            for ia, ib in cols:
                xg[ia], xg[ib] = a, b
            xs.append(np.clip(xg, pr.lo, pr.hi))
        reqs.append((ev, [Item(pr, xg, False, list(range(ev.R))) for xg in xs]))
        meta.append((cols, xs))
    results = iter(zip(evaluate_many(reqs), meta))
    outs = []
    for ev, pr, x in jobs:
        if not ev.R:
            outs.append(x)
            continue
        parts, (cols, xs) = next(results)
        out = x.copy()
        for r, (ia, ib) in enumerate(cols):
            cost = np.array([float(np.sum(np.asarray(q["runs"][r], float) ** 2)) for q in parts])
            cost[~np.isfinite(cost)] = np.inf
            j = int(np.argmin(cost))
            out[ia], out[ib] = xs[j][ia], xs[j][ib]
        outs.append(out)
    return outs


def _gap(blocks: Sequence[np.ndarray]) -> float:
    """RMS of the standardised residual in excess of the noise (noise units)."""
    z = np.concatenate(blocks)
    return float(np.sqrt(max(np.mean(z**2) - 1.0, 0.0)))


def remaining_gaps(ev: Evaluator, blocks: Sequence[np.ndarray]) -> dict[str, float]:
    """The gap of each channel (noise units), never pooled: a channel that sits below the noise
    (the drive channel's effect-free RMS is about 0.45) would otherwise hide another's gap."""
    from .verdict import split_channels
    return {ch: _gap(bs) for ch, bs in split_channels(ev, blocks).items()}


def chi2_blocks(blocks: Sequence[np.ndarray]) -> np.ndarray:
    return np.array([float(np.dot(b, b)) for b in blocks])


def reference_shares(blocks_ref: Sequence[np.ndarray]) -> np.ndarray:
    """One effective-sample weighting per block, fixed by the reference model's residual: every
    candidate compared against that reference is weighted alike, so a better held-out fit never
    scores lower."""
    return np.array([independent_share(b) for b in blocks_ref])


def bic_gain(blocks0: Sequence[np.ndarray], blocks1: Sequence[np.ndarray], k: int,
             shares: np.ndarray | None = None) -> tuple[float, float]:
    """Held-out BIC gain of blocks1 over the reference blocks0 with k extra parameters, and
    N_eff. ``shares``: the per-block effective-sample shares (default: the reference's)."""
    f = reference_shares(blocks0) if shares is None else np.asarray(shares, float)
    n = np.array([b.size for b in blocks0])
    n_eff = float(max(np.sum(f * n), 2.0))
    d = float(np.sum(f * (chi2_blocks(blocks0) - chi2_blocks(blocks1))))
    return d - k * np.log(n_eff), n_eff


def channel_gains(ev: Evaluator, blocks0: Sequence[np.ndarray], blocks1: Sequence[np.ndarray],
                  shares: np.ndarray) -> dict[str, float]:
    """Weighted chi-square gain per channel (positive: blocks1 fits that channel better)."""
    from .verdict import channel_of
    out: dict[str, float] = {}
    d = shares * (chi2_blocks(blocks0) - chi2_blocks(blocks1))
    for (kind, _), x in zip(ev.blocks(), d):
        ch = channel_of(kind)
        out[ch] = out.get(ch, 0.0) + float(x)
    return out


@dataclass
class Fit:
    key: tuple[str, ...]
    train: FitState
    holdout: FitState | None = None
    score: float = -np.inf
    n_eff: float = 0.0
    k: int = 0
    cov: np.ndarray | None = None
    warnings: list[str] = field(default_factory=list)
    channel_gain: dict[str, float] = field(default_factory=dict)   #: held-out, per channel
    refused: str | None = None          #: why it may not explain the gap (a held-out channel worse)
    implausible: list[str] = field(default_factory=list)


@dataclass
class Diagnosis:
    params: CornerParams
    lib: dict[str, Spec]
    ev_train: Evaluator
    ev_hold: Evaluator
    base_train: FitState
    base_hold: FitState
    singles: dict[str, Fit]
    ranking: list[str]
    selected: list[str]
    final: Fit | None
    rounds: list[dict]
    timing: dict[str, float]
    gap_before: dict = field(default_factory=dict)     #: per-channel tests of the nominal model
    design: list[str] = field(default_factory=list)    #: notes on the held-out design
    dropped: list[dict] = field(default_factory=list)  #: parameters / effects within 2 sigma of null

    @property
    def significant(self) -> bool:
        return bool(self.selected)


def _progress(total: int, enabled: bool):
    try:
        from tqdm import tqdm
    except ImportError:       # pragma: no cover
        tqdm = None
    if not enabled or tqdm is None:
        class _N:
            def update(self, n=1): pass
            def set_description(self, s): pass
            def close(self): pass
        return _N()
    return tqdm(total=total, desc="diagnose", unit="step", leave=False)


def _grid_starts(ev: Evaluator, pr: Problem, x0: np.ndarray, ev_cols: np.ndarray, n: int = 3) -> list[np.ndarray]:
    """Starts for a rough loss from a coarse grid (one batched evaluation): each global
    parameter over 7 levels of its range (up to two globals), the event parameters at three
    common levels; the best point at each level of the first global is kept."""
    from itertools import product
    from .model import Item
    g = np.nonzero(pr.kind == -1)[0][:2]
    levels = [pr.lo[i] + (pr.hi[i] - pr.lo[i]) * np.array([0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.75]) for i in g]
    evl = [0.5, 0.0, -0.5]
    xs = []
    for combo in product(*levels):
        for e in evl:
            x = x0.copy()
            x[g] = combo
            x[ev_cols] = pr.lo[ev_cols] + (pr.hi[ev_cols] - pr.lo[ev_cols]) * (0.5 + 0.5 * e)
            xs.append(np.clip(x, pr.lo, pr.hi))
    parts = ev.evaluate([Item(pr, x, True, list(range(ev.R))) for x in xs])
    from .fit import assemble
    costs = [float(np.sum(np.concatenate(assemble(ev, q)) ** 2)) for q in parts]
    costs = np.array([c if np.isfinite(c) else np.inf for c in costs])
    # the best point at each level of the first global parameter: the starting cost says little
    # while the excitation is still the nominal model's, so keep the spread of levels
    first = np.array([x[g[0]] for x in xs])
    out = []
    for lv in np.unique(first):
        sel = np.nonzero(first == lv)[0]
        out.append(xs[sel[np.argmin(costs[sel])]])
    return out


def _fit_nuisance(ev: Evaluator | Sequence[Evaluator], problems_x: list[tuple[Problem, np.ndarray]],
                  global_free: bool, bar, max_iter: int = 12) -> list[FitState]:
    states = []
    for pr, x in problems_x:
        free = np.ones(pr.lo.size, bool) if global_free else (pr.kind >= 0)
        states.append(FitState(pr, np.clip(x, pr.lo, pr.hi), free))
    return lockstep_lm(ev, states, max_iter=max_iter, progress=bar.update)


def diagnose(p: CornerParams, train: Dataset, holdout: Dataset, effects: Sequence[str] | None = None,
             plugins: Sequence[type] = (), progress: bool = True, seed: int = 0,
             max_iter: int = 10) -> Diagnosis:
    t_start = time.perf_counter()
    timing: dict[str, float] = {}
    if not train.sweeps and not train.impulses:
        raise ValueError("no training data")
    if not holdout.sweeps and not holdout.impulses:
        raise ValueError("no held-out data")
    lib = library(effects, plugins)
    rng = np.random.default_rng(seed)
    bar = _progress(32 + 2 * max_iter + 10 + 2 * (max_iter + 6), progress)
    ev_t = Evaluator(p, train, lib)
    ev_h = Evaluator(p, holdout, lib)
    # 1. baseline -------------------------------------------------------------------------
    bar.set_description("baseline")
    pt0, ph0 = ev_t.problem([]), ev_h.problem([])
    # the training and the held-out baselines are independent fits, run in lockstep: each
    # iteration integrates both datasets' runs in one batch
    xt0, xh0 = _scan_nuisance_many([(ev_t, pt0, pt0.with_nuisance(pt0.null, _initial_nuisance(ev_t))),
                                    (ev_h, ph0, ph0.with_nuisance(ph0.null, _initial_nuisance(ev_h)))])
    base_t, base_h = _fit_nuisance([ev_t, ev_h], [(pt0, xt0), (ph0, xh0)], True, bar, 6)
    if ev_t.despike(base_t.blocks) + ev_h.despike(base_h.blocks):
        pass
    base_t, base_h = _fit_nuisance([ev_t, ev_h], [(pt0, base_t.x), (ph0, base_h.x)], True, bar, 10)
    timing["baseline_s"] = time.perf_counter() - t_start
    # 2. linear screening at the null, then the nonlinear fits ------------------------------
    bar.set_description("screening")
    names = list(lib)
    union = ev_t.problem(names)
    xu = union.with_nuisance(union.null, pt0.nuisance(base_t.x))
    ust = FitState(union, xu, np.ones(union.lo.size, bool))
    (blocks0, J), = eval_with_jacobian(ev_t, [ust], [xu], [True])
    singles_p = [ev_t.problem([n]) for n in names]
    starts = linear_starts(ev_t, union, xu, blocks0, J, singles_p)
    states, owners = [], []
    for n, pr, x_lin in zip(names, singles_p, starts):
        states.append(FitState(pr, x_lin, np.ones(pr.lo.size, bool)))
        owners.append(n)
        g = pr.kind == -1
        ev_cols = np.array([not nm.startswith("run") and pr.kind[i] >= 0 for i, nm in enumerate(pr.names)])
        rough = bool(getattr(lib[n].cls, "rough", False))
        if rough and g.any():
            x_base = pr.with_nuisance(pr.null, pt0.nuisance(base_t.x))
            for xg in _grid_starts(ev_t, pr, x_base, ev_cols):
                states.append(FitState(pr, xg, np.ones(pr.lo.size, bool)))
                owners.append(n)
        n_starts = ROUGH_STARTS if rough else 1
        for _ in range(n_starts if g.any() else 0):
            xr = x_lin.copy()
            span = pr.hi - pr.lo
            xr[g] = pr.lo[g] + span[g] * rng.uniform(0.1, 0.5, g.sum())
            xr[ev_cols] = pr.lo[ev_cols] + span[ev_cols] * rng.uniform(0.2, 0.8, ev_cols.sum())
            states.append(FitState(pr, xr, np.ones(pr.lo.size, bool)))
            owners.append(n)
    timing["screening_s"] = time.perf_counter() - t_start
    bar.set_description("fitting candidates")
    lockstep_lm(ev_t, states, max_iter=max_iter, progress=bar.update)
    best: dict[str, FitState] = {}
    for n, st in zip(owners, states):
        if n not in best or st.cost < best[n].cost:
            best[n] = st
    timing["fit_s"] = time.perf_counter() - t_start
    # 3. held-out ---------------------------------------------------------------------------
    bar.set_description("held-out scoring")
    singles = {n: Fit((n,), best[n]) for n in names}
    base_h = _holdout(ev_t, ev_h, base_h, list(singles.values()), bar)
    for f in singles.values():
        f.cov = covariance(f.train)
    ranking = sorted(names, key=lambda n: -singles[n].score)
    timing["holdout_s"] = time.perf_counter() - t_start
    # 4. is there a gap at all? decided per channel on the nominal model, before any candidate
    from . import verdict as V
    gap_before = V.channel_tests(ev_t, base_t.blocks, ev_h, base_h.blocks)
    design = _design_notes(train, holdout)
    significant = V.significant_channels(gap_before)
    # plausibility of every fit
    for f in singles.values():
        _plausibility(p, lib, f)
    # 5. forward selection ------------------------------------------------------------------
    bar.set_description("forward selection")
    selected: list[str] = []
    rounds: list[dict] = []
    current: Fit | None = None
    if not significant:
        rounds.append({"stopped": "no channel has a significant gap (nominal model, training and held-out)"})
    else:
        refused: list[str] = []
        for n in ranking:
            f = singles[n]
            if f.score <= THRESHOLD:
                break
            if f.refused:
                rounds.append({"refused": n, "score": float(f.score), "why": f.refused})
                refused.append(n)
                continue
            share = 1.0 - f.holdout.cost / max(base_h.cost, 1e-300)
            if share < MIN_SHARE:
                # as for an added effect (rule c): a first effect that removes a trace of the
                # held-out misfit names a compensator of a gap that lies elsewhere
                rounds.append({"rejected": n, "score": float(f.score), "share_of_misfit": float(share),
                               "why": f"removes only {100 * share:.0f} % of the held-out misfit"})
                continue
            selected = [n]
            current = f
            rounds.append({"added": n, "score": float(f.score)})
            break
        if refused:
            # a refused single may be half of the truth: with the other effect unmodelled it
            # makes a held-out channel worse; tried again in pairs, the pair judged by the same
            # rules (section 3, step 7a)
            acts0 = acting_channels(ev_t, union, blocks0, J, names)
            pair, entry = _pair_screen(ev_t, ev_h, base_h, singles, ranking, refused, current, acts0, bar,
                                       max_iter)
            rounds.append(entry)
            if pair is not None:
                if current is not None:
                    entry["replaces"] = current.key[0]
                pair.cov = covariance(pair.train)
                selected, current = list(pair.key), pair
    while current is not None and len(selected) < MAX_SELECTED:
        left = remaining_gaps(ev_h, current.holdout.blocks)
        if max(left.values(), default=0.0) < REMAINING_GAP:
            rounds.append({"stopped": "the remaining held-out gap is within the noise in every channel",
                           "gap": _gap(current.holdout.blocks), "gap_per_channel": left})
            break
        rest = [n for n in ranking if n not in selected and not singles[n].refused]
        order, acts, linear = _rescreen(ev_t, current, rest, footprint=True)
        cands = order[:4]
        if not cands:
            break
        combos, alts, frozen = [], [], []
        for n in cands:
            key = tuple(selected + [n])
            pr = ev_t.problem(key)
            x = pr.null.copy()
            for sub in (current, singles[n]):
                for i, nm in enumerate(sub.train.problem.names):
                    if nm in pr.names and not nm.startswith("run"):
                        x[pr.names.index(nm)] = sub.train.x[i]
            x = pr.with_nuisance(x, current.train.problem.nuisance(current.train.x))
            combos.append(Fit(key, FitState(pr, x, np.ones(pr.lo.size, bool))))
            # a second start: the new effect at its linear solution on the current residual (its
            # single fit took up the whole gap, the first effect's share too); the better
            # training cost of the two starts is kept
            x_lin = x.copy()
            for nm, v in linear.get(n, {}).items():
                if nm in pr.names:
                    x_lin[pr.names.index(nm)] = v
            alts.append(Fit(key, FitState(pr, x_lin, np.ones(pr.lo.size, bool))))
            # the same addition with the selection held at its fit (the added-variable test):
            # what the new effect explains by itself, beside the selection as it stands
            held = np.array([nm.split(".", 1)[0] in selected and pr.kind[i] == -1 for i, nm in enumerate(pr.names)])
            frozen.append(Fit(key, FitState(pr, x_lin.copy(), ~held)))
        lockstep_lm(ev_t, [c.train for c in combos + alts + frozen], max_iter=max(4, max_iter - 4),
                    progress=bar.update)
        combos = [a if a.train.cost < c.train.cost else c for c, a in zip(combos, alts)]
        ref = _holdout(ev_t, ev_h, current.holdout, combos + frozen, bar, reference=current)
        if ref is not current.holdout:
            current.holdout = ref
        shares = reference_shares(ref.blocks)
        info = []
        for c, fz in zip(combos, frozen):
            n = c.key[-1]
            held_score, _ = bic_gain(ref.blocks, fz.holdout.blocks, c.k - current.k, shares)
            # the effects already selected must stay significant beside the new one: the joint
            # model against the new effect alone (its single fit)
            alone = singles[n]
            kept, _ = bic_gain(alone.holdout.blocks, c.holdout.blocks, c.k - alone.k, shares)
            share = 1.0 - c.holdout.cost / max(current.holdout.cost, 1e-300)
            own = own_channel_score(ev_h, ref.blocks, c, acts.get(n, ()), c.k - current.k, shares)
            why = []
            if c.score <= THRESHOLD:
                why.append("not significant on its own in the joint fit")
            elif held_score <= THRESHOLD:
                why.append(f"not significant beside {' + '.join(selected)} as fitted ({held_score:.0f}): the joint "
                           f"fit's gain comes from re-fitting {' + '.join(selected)}")
            elif own <= THRESHOLD:
                why.append(f"not significant in the channels it acts on ({', '.join(sorted(acts.get(n, ()))) or 'none'}: "
                           f"{own:.0f}); the joint fit's gain elsewhere comes from re-fitting {' + '.join(selected)}")
            if share < MIN_SHARE:
                why.append(f"removes only {100 * share:.0f} % of the remaining held-out misfit")
            if c.refused:
                why.append(c.refused)
            if kept <= THRESHOLD and len(selected) == 1:
                why.append(f"{' + '.join(selected)} no longer significant beside it ({kept:.0f})")
            info.append({"candidate": n, "score": float(c.score), "acts_on": sorted(acts.get(n, ())),
                         "score_where_it_acts": float(own), "score_beside_the_selection_held": float(held_score),
                         "channel_gain": dict(c.channel_gain),
                         "share_of_remaining_misfit": float(share),
                         "selected_still_significant": float(kept), "rejected": why})
        ok = [c for c, i in zip(combos, info) if not i["rejected"]]
        top = max(ok, key=lambda c: c.score) if ok else None
        # the addition must be identifiable: no other significant addition (one that worsens
        # no held-out channel) explains the held-out data as well, within the threshold
        rivals = [c for c in combos if c is not top and c.score > THRESHOLD and not c.refused]
        close = [c for c in rivals if top is not None and c.score > top.score - THRESHOLD]
        entry = {"tried": info, "added": top.key[-1] if top is not None and not close else None}
        if top is not None and close:
            entry["ambiguous"] = [top.key[-1]] + [c.key[-1] for c in sorted(close, key=lambda c: -c.score)]
            entry["why"] = (f"{top.key[-1]} ({top.score:.0f}) is not told apart from "
                            + ", ".join(f"{c.key[-1]} ({c.score:.0f})" for c in close)
                            + f" by more than {THRESHOLD:.0f}: no further effect is named")
            top = None
        rounds.append(entry)
        if top is None:
            break
        top.cov = covariance(top.train)
        selected.append(top.key[-1])
        current = top
    dropped: list[dict] = []
    if current is not None:
        current, selected, dropped = _prune(ev_t, ev_h, base_h, current, selected, bar)
    if current is not None:
        current.cov = covariance(current.train)
        _plausibility(p, lib, current)
    bar.close()
    timing["total_s"] = time.perf_counter() - t_start
    d = Diagnosis(p, lib, ev_t, ev_h, base_t, base_h, singles, ranking, selected, current, rounds, timing,
                  gap_before, design, dropped)
    _warnings(d)
    return d


ACTS_SHARE = 0.01   #: a candidate acts on a channel holding this share of one of its columns' energy


def own_channel_score(ev_h: Evaluator, ref_blocks: Sequence[np.ndarray], c: Fit, channels, k_new: int,
                      shares: np.ndarray) -> float:
    """The held-out BIC gain of an addition counted in the channels the added effect acts on
    only (its Jacobian reaches them): ``sum_{channels} gain - k_new ln N_eff(channels)``. In a
    joint fit the effects already selected are re-fitted beside the new one, so the joint
    model can gain in a channel the new effect never reaches (a load-cell offset letting a
    caster geometry fit the impulse runs better while the offset takes up the sweep's share
    of that change); that gain is evidence of a trade between the selected effects' channels,
    not of the new effect."""
    from .verdict import channel_of
    channels = set(channels)
    if not channels:
        return -np.inf
    gain = sum(v for ch, v in c.channel_gain.items() if ch in channels)
    n_eff = sum(f * b.size for (kind, _), b, f in zip(ev_h.blocks(), ref_blocks, shares)
                if channel_of(kind) in channels)
    return float(gain - k_new * np.log(max(n_eff, 2.0)))


def _rescreen(ev: Evaluator, current: Fit, names: list[str], footprint: bool = False):
    """The remaining candidates ordered by how much of the *current* selection's training
    residual each removes in a bounded linear fit (one batched Jacobian at the current fit):
    the next effect is sought in what is left, not in the nominal model's residual, where a
    second effect's single fit is masked by the first. ``footprint``: also return, per
    candidate, the channels it acts on (those holding at least ``ACTS_SHARE`` of the energy
    of one of its Jacobian columns, parameters and event parameters), and its parameters'
    bounded linear solution on that residual (a start for the joint fit)."""
    if not names:
        return ([], {}, {}) if footprint else []
    from scipy.optimize import lsq_linear
    key = list(current.key) + names
    union = ev.problem(key)
    x = union.null.copy()
    cur = current.train
    for i, nm in enumerate(cur.problem.names):
        if nm in union.names:
            x[union.names.index(nm)] = cur.x[i]
    mine = np.array([nm.split(".", 1)[0] in current.key and not nm.startswith("run") for nm in union.names])
    free = ~mine
    st = FitState(union, x, free)
    (blocks0, J), = eval_with_jacobian(ev, [st], [x], [True])
    r0 = np.concatenate(blocks0)
    c0 = float(np.dot(r0, r0))
    gains, linear = {}, {}
    for n in names:
        cols = [i for i, nm in enumerate(union.names) if nm.startswith(n + ".") or nm.startswith("run")]
        A = J[:, cols]
        lo, hi = np.minimum(union.lo[cols] - x[cols], -1e-12), np.maximum(union.hi[cols] - x[cols], 1e-12)
        sc = np.maximum(np.linalg.norm(A, axis=0), 1e-12)
        if not np.all(np.isfinite(A)):
            gains[n] = -np.inf
            continue
        sol = lsq_linear(A / sc, -r0, bounds=(lo * sc, hi * sc), method="bvls", max_iter=200)
        gains[n] = c0 - 2.0 * float(sol.cost)
        step = sol.x / sc
        linear[n] = {union.names[c]: float(np.clip(x[c] + d, union.lo[c], union.hi[c]))
                     for c, d in zip(cols, step) if union.names[c].startswith(n + ".")}
    order = sorted(names, key=lambda n: -gains[n])
    if not footprint:
        return order
    return order, acting_channels(ev, union, blocks0, J, names), linear


def acting_channels(ev: Evaluator, union: Problem, blocks0: Sequence[np.ndarray], J: np.ndarray,
              names: Sequence[str]) -> dict[str, set[str]]:
    """Per candidate, the channels it acts on: those holding at least ``ACTS_SHARE`` of the
    energy of one of its Jacobian columns (``J`` of the problem ``union``, rows as ``blocks0``)."""
    from .verdict import channel_of
    row_ch = np.concatenate([np.full(b.size, channel_of(kind), dtype=object)
                             for (kind, _), b in zip(ev.blocks(), blocks0)])
    acts: dict[str, set[str]] = {}
    for n in names:
        own = [i for i, nm in enumerate(union.names) if nm.startswith(n + ".")]
        found: set[str] = set()
        for i in own:
            e = J[:, i] ** 2
            tot = float(np.sum(e))
            if not np.isfinite(tot) or tot <= 0:
                continue
            for ch in set(row_ch):
                if float(np.sum(e[row_ch == ch])) >= ACTS_SHARE * tot:
                    found.add(ch)
        acts[n] = found
    return acts


PAIR_SINGLES = 2      #: refused singles (the best ranked) tried again in pairs
PAIR_PARTNERS = 4     #: partners of each: the best of the re-screen on its residual


def member_contribution(ev_h: Evaluator, pair: Fit, alone: Fit, channels, shares: np.ndarray) -> tuple[float, float]:
    """What one member of a jointly fitted pair explains by itself: the pair's held-out BIC gain
    over the *other* member alone (its single fit), counted everywhere and counted only in the
    channels the member acts on (:func:`own_channel_score`). Both must exceed the threshold,
    as for an addition (section 3, step 7): a member whose gain comes from letting the other one
    trade one channel against another is not evidence of itself."""
    k = pair.k - alone.k
    total, _ = bic_gain(alone.holdout.blocks, pair.holdout.blocks, k, shares)
    rel = Fit(pair.key, pair.train, channel_gain=channel_gains(ev_h, alone.holdout.blocks, pair.holdout.blocks, shares))
    return float(total), own_channel_score(ev_h, alone.holdout.blocks, rel, channels, k, shares)


def pair_rejections(ev_h: Evaluator, pair: Fit, singles: Mapping[str, Fit], acts: Mapping[str, set],
                    shares: np.ndarray, single: Fit | None = None) -> tuple[list[str], dict]:
    """Why a jointly fitted pair may not explain the gap (empty: it may), and the figures: the
    pair's own score against the nominal model must exceed ``THRESHOLD`` and no held-out channel
    may get worse (the refusal rule of a single); each member must be significant beside the
    other alone (:func:`member_contribution`, everywhere and where it acts) and remove at least
    ``MIN_SHARE`` of the held-out misfit the other leaves alone (as an addition must, rule c);
    and the pair must explain significantly more than the best single that is not refused
    (``single``)."""
    why: list[str] = []
    figs: dict = {"score": float(pair.score), "channel_gain": dict(pair.channel_gain), "members": {}}
    if pair.score <= THRESHOLD:
        why.append("not significant")
    if pair.refused:
        why.append(pair.refused)
    for m, other in ((pair.key[0], pair.key[1]), (pair.key[1], pair.key[0])):
        alone = singles[other]
        total, own = member_contribution(ev_h, pair, alone, acts.get(m, ()), shares)
        share = 1.0 - pair.holdout.cost / max(alone.holdout.cost, 1e-300)
        figs["members"][m] = {"beside_the_other_alone": total, "where_it_acts": own, "acts_on": sorted(acts.get(m, ())),
                              "share_of_the_others_misfit": float(share)}
        if total <= THRESHOLD:
            why.append(f"{m} not significant beside {other} in the joint fit ({total:.0f})")
        elif own <= THRESHOLD:
            why.append(f"{m} not significant in the channels it acts on "
                       f"({', '.join(sorted(acts.get(m, ()))) or 'none'}: {own:.0f})")
        if share < MIN_SHARE:
            why.append(f"{m} removes only {100 * share:.0f} % of the held-out misfit {other} leaves alone")
    if single is not None and single.key[0] not in pair.key:
        over, _ = bic_gain(single.holdout.blocks, pair.holdout.blocks, pair.k - single.k, shares)
        figs["over_" + single.key[0]] = float(over)
        if over <= THRESHOLD:
            why.append(f"explains no more than {single.key[0]} alone ({over:.0f})")
    return why, figs


def outscored_by_refused(score: float, refused_scores: Mapping[str, float]) -> tuple[str, float] | None:
    """The refused explanation (name, score) that scores more than ``THRESHOLD`` above
    ``score``, the best such, or None."""
    better = [(k, float(v)) for k, v in refused_scores.items() if v > score + THRESHOLD]
    return max(better, key=lambda kv: kv[1]) if better else None


def _pair_screen(ev_t: Evaluator, ev_h: Evaluator, base_h: FitState, singles: dict[str, Fit], ranking: list[str],
                 refused: list[str], single: Fit | None, acts: Mapping[str, set], bar,
                 max_iter: int) -> tuple[Fit | None, dict]:
    """Refused singles tried again as half of a pair. Two effects that each explain part of a
    residual: with the other unmodelled, the true first one can make a held-out channel worse
    and is refused, and the greedy selection then takes a compensating effect or nothing. The
    best ranked refused singles (``PAIR_SINGLES``) are each paired with the best candidates of
    a re-screen on their own residual (``PAIR_PARTNERS``), the pairs fitted jointly (two starts:
    both single fits; the refused one's fit and the partner's linear solution on its residual)
    and judged by :func:`pair_rejections`. The best pair that passes is named unless another
    that passes comes within ``THRESHOLD`` of its score (ambiguous), or a refused single or pair
    scores more than ``THRESHOLD`` above it (the pair then compensates for a structure it does
    not describe); then no pair is named."""
    keys: dict[frozenset, tuple[str, str, dict]] = {}
    for a in refused[:PAIR_SINGLES]:
        order, _, linear = _rescreen(ev_t, singles[a], [n for n in ranking if n != a], footprint=True)
        for b in order[:PAIR_PARTNERS]:
            keys.setdefault(frozenset((a, b)), (a, b, linear.get(b, {})))
    entry: dict = {"pairs": [], "added": None}
    if not keys:
        return None, entry
    starts = []
    for a, b, lin in keys.values():
        pr = ev_t.problem((a, b))
        x = pr.null.copy()
        for sub in (singles[a], singles[b]):
            for i, nm in enumerate(sub.train.problem.names):
                if nm in pr.names and not nm.startswith("run"):
                    x[pr.names.index(nm)] = sub.train.x[i]
        x = pr.with_nuisance(x, singles[a].train.problem.nuisance(singles[a].train.x))
        x_lin = x.copy()
        for nm, v in lin.items():
            if nm in pr.names:
                x_lin[pr.names.index(nm)] = v
        starts += [FitState(pr, x, np.ones(pr.lo.size, bool)), FitState(pr, x_lin, np.ones(pr.lo.size, bool))]
    lockstep_lm(ev_t, starts, max_iter=max(4, max_iter - 4), progress=bar.update)
    fits = [Fit((a, b), s2 if s2.cost < s1.cost else s1)
            for (a, b, _), s1, s2 in zip(keys.values(), starts[0::2], starts[1::2])]
    ref = _holdout(ev_t, ev_h, base_h, fits, bar)
    shares = reference_shares(ref.blocks)
    ok = []
    for f in fits:
        why, figs = pair_rejections(ev_h, f, singles, acts, shares, single)
        entry["pairs"].append({"pair": list(f.key), **figs, "rejected": why})
        if not why:
            ok.append(f)
    if not ok:
        return None, entry
    top = max(ok, key=lambda f: f.score)
    # a refused explanation (a single or a pair) that explains the held-out data far better
    # says the residual's main structure is one the candidates describe only with a channel
    # made worse; a pair that passes beside it while explaining much less compensates
    beaten = outscored_by_refused(top.score, {**{" + ".join(f.key): f.score for f in fits if f.refused},
                                              **{n: singles[n].score for n in refused}})
    if beaten is not None:
        k, v = beaten
        entry["why"] = (f"{' + '.join(top.key)} ({top.score:.0f}) explains far less than {k} ({v:.0f}), which "
                        "is refused: no pair is named")
        return None, entry
    close = [f for f in ok if f is not top and f.score > top.score - THRESHOLD]
    if close:
        entry["ambiguous"] = [list(top.key)] + [list(f.key) for f in close]
        entry["why"] = (f"{' + '.join(top.key)} ({top.score:.0f}) is not told apart from "
                        + ", ".join(f"{' + '.join(f.key)} ({f.score:.0f})" for f in close)
                        + f" by more than {THRESHOLD:.0f}: no pair is named")
        return None, entry
    entry["added"] = list(top.key)
    return top, entry


def _design_notes(train: Dataset, holdout: Dataset) -> list[str]:
    notes = []
    if train.sweeps and not holdout.sweeps:
        notes.append("the training data hold a sweep, the held-out data none: quasi-static effects cannot be "
                     "scored on held-out data (the sweep channel is judged on the training data only)")
    if train.impulses and not holdout.impulses:
        notes.append("the training data hold impulse runs, the held-out data none: dynamic effects cannot be "
                     "scored on held-out data (the impulse channel is judged on the training data only)")
    return notes


def _plausibility(p: CornerParams, lib: dict[str, Spec], f: Fit) -> None:
    """Flag fitted parameters outside the ranges their candidate declares plausible."""
    pr, x = f.train.problem, f.train.x
    f.implausible = []
    for s in pr.specs:
        rng = lib[s.name].plausible(p) if s.name in lib else {}
        for par, (lo, hi) in rng.items():
            nm = f"{s.name}.{par}"
            if nm in pr.names:
                v = float(x[pr.names.index(nm)])
                if not lo <= v <= hi:
                    f.implausible.append(f"implausible: {nm} = {v:.4g} outside the plausible range "
                                         f"[{lo:.4g}, {hi:.4g}]")
    for w in f.implausible:
        if w not in f.warnings:
            f.warnings.append(w)


PRUNE_SIGMA = 2.0   #: a size parameter within this many sigma of its null drops out


def _vanishes(ev: Evaluator, st: FitState, idx_events: list[int]) -> bool:
    """Whether an effect whose size parameters sit at their null changes nothing with its event
    parameters as fitted (one batched evaluation: events as fitted against events at the null).
    A stiction whose peak is at the null holds no torque whatever its per-run hold says."""
    from .model import Item
    from .fit import assemble
    pr = st.problem
    x0 = st.x.copy()
    x0[idx_events] = pr.null[idx_events]
    parts = ev.evaluate([Item(pr, st.x, True, list(range(ev.R))), Item(pr, x0, True, list(range(ev.R)))])
    r1, r0 = (np.concatenate(assemble(ev, q)) for q in parts)
    scale = max(float(np.dot(r1, r1)), 1.0)
    return bool(np.all(np.isfinite(r1)) and float(np.dot(r1 - r0, r1 - r0)) <= 1e-12 * scale)


def _jointly_null(st: FitState, cov: np.ndarray, idx: list[int]) -> bool:
    """Whether the parameters ``idx`` are jointly at their null within ``PRUNE_SIGMA`` sigma:
    the Wald statistic ``d' C^-1 d`` below the chi-square quantile (len(idx) degrees of freedom)
    of the two-sided ``PRUNE_SIGMA`` level (95.45 % at 2 sigma)."""
    from scipy import stats
    d = st.x[idx] - st.problem.null[idx]
    c = cov[np.ix_(idx, idx)]
    if not np.all(np.isfinite(c)):
        return True
    w = float(d @ np.linalg.pinv(c) @ d)
    level = float(stats.chi2.cdf(PRUNE_SIGMA ** 2, 1))
    return w < float(stats.chi2.ppf(level, len(idx)))


def _prune(ev_t: Evaluator, ev_h: Evaluator, base_h: FitState, current: Fit, selected: list[str], bar,
           rounds: int = 3) -> tuple[Fit | None, list[str], list[dict]]:
    """Parameters of the selection that are zero (at their null) within ``PRUNE_SIGMA`` sigma
    drop out: fixed at the null, the rest re-fitted and re-scored against the nominal model.
    Backward elimination, one effect at a time: when the size parameters of several effects
    are all within ``PRUNE_SIGMA`` sigma (two confounded effects inflate each other's sigma: a
    Coulomb friction beside a stiction), only the least significant effect (the smallest
    largest |value - null| / sigma) leaves in a round and the others are judged again after
    the re-fit; otherwise every small size parameter is fixed. An effect whose size parameters
    all drop out leaves the selection, with its event parameters when they then change
    nothing (``_vanishes``). Shape parameters (``shape_parameters``) only go with their effect."""
    import dataclasses
    dropped: list[dict] = []
    current = dataclasses.replace(current, train=dataclasses.replace(current.train), warnings=list(current.warnings))
    for _ in range(rounds):
        st, pr = current.train, current.train.problem
        cov = covariance(st)

        def sd_of(i, cov=cov):
            return float(np.sqrt(abs(cov[i, i]))) if np.isfinite(cov[i, i]) else np.inf

        wholes, partial = [], []
        for sp in pr.specs:
            idx = [pr.names.index(f"{sp.name}.{k}") for k in sp.params]
            size = [i for i in idx if pr.names[i].split(".", 1)[1] not in sp.shape and st.free[i]]
            z = {i: abs(st.x[i] - pr.null[i]) / max(sd_of(i), 1e-300) for i in size}
            small = [i for i in size if z[i] < PRUNE_SIGMA]
            if not small:
                continue
            sized = [i for i in idx if pr.names[i].split(".", 1)[1] not in sp.shape]
            if len(small) == len(sized) and len(size) > 1 and not _jointly_null(st, cov, size):
                # each size within 2 sigma, but not all of them together (a Wald test at the
                # same level): the least significant one goes first, the rest are judged again
                partial.append([min(small, key=lambda i: z[i])])
                continue
            if len(small) == len(sized):
                ev_idx = [i for i, nm in enumerate(pr.names)
                          if nm.startswith(sp.name + ".") and pr.kind[i] >= 0 and st.free[i]]
                sized_events = [k for k in sp.events if k not in sp.shape]
                wholes.append((max(z[i] for i in small), sp, idx, ev_idx, bool(sized_events)))
            else:
                partial.append(small)
        fix: list[int] = []
        if wholes:
            _, sp, idx, ev_idx, sized_events = min(wholes, key=lambda w: w[0])
            fix = [i for i in idx if st.free[i]]
            whole = True
            if sized_events and ev_idx:
                trial = st.x.copy()
                trial[fix] = pr.null[fix]
                probe = FitState(pr, trial, st.free.copy())
                whole = _vanishes(ev_t, probe, ev_idx)
            if whole:
                fix += ev_idx
            else:                      # its events still act: only its small sizes are fixed
                fix = [i for i in fix if pr.names[i].split(".", 1)[1] not in sp.shape]
            for i in fix:
                dropped.append({"parameter": pr.names[i], "value": float(st.x[i]),
                                "sigma": sd_of(i) if np.isfinite(sd_of(i)) else None,
                                "effect_dropped": bool(whole)})
        else:
            for small in partial:
                for i in small:
                    dropped.append({"parameter": pr.names[i], "value": float(st.x[i]),
                                    "sigma": sd_of(i) if np.isfinite(sd_of(i)) else None, "effect_dropped": False})
                    fix.append(i)
        if not fix:
            break
        st.x = st.x.copy()
        st.x[fix] = pr.null[fix]
        st.free = st.free.copy()
        st.free[fix] = False
        st.done, st.lam = False, 1e-2
        lockstep_lm(ev_t, [st], max_iter=6, progress=bar.update)
        _holdout(ev_t, ev_h, base_h, [current], bar)
    pr, st = current.train.problem, current.train
    keep = []
    for sp in pr.specs:
        idx = [i for i, nm in enumerate(pr.names) if nm.startswith(sp.name + ".")
               and nm.split(".", 1)[1].split("[", 1)[0] not in sp.shape]
        if any(st.free[i] for i in idx):
            keep.append(sp.name)
    selected = [n for n in selected if n in keep]
    return (current if selected else None), selected, dropped


def _holdout(ev_t: Evaluator, ev_h: Evaluator, base_h: FitState, fits: list[Fit], bar,
             reference: Fit | None = None) -> FitState:
    """Freeze each fit's globals, re-fit the held-out excitation (and event parameters). The
    reference (the nominal model, or the current selection) is re-fitted in the same call with
    the same iterations, so every score compares equally converged excitations. Returns the
    re-fitted reference state."""
    ref_state = reference.holdout if reference is not None and reference.holdout is not None else base_h
    pairs = []
    for f in fits:
        ph = ev_h.problem(f.key)
        x = ph.null.copy()
        for i, nm in enumerate(f.train.problem.names):
            if f.train.problem.kind[i] == -1:
                x[ph.names.index(nm)] = f.train.x[i]
        x = ph.with_nuisance(x, ref_state.problem.nuisance(ref_state.x))
        rp = ref_state.problem
        for i, nm in enumerate(rp.names):
            if nm in ph.names and rp.kind[i] >= 0 and not nm.startswith("run"):
                x[ph.names.index(nm)] = ref_state.x[i]
        pairs.append((ph, x))
    pairs.append((ref_state.problem, ref_state.x.copy()))
    states = _fit_nuisance(ev_h, pairs, False, bar, 10)
    ref = states[-1]
    if ref.cost > ref_state.cost:
        ref = ref_state
    k_ref = reference.k if reference is not None else 0
    shares = reference_shares(ref.blocks)
    for f, st in zip(fits, states[:-1]):
        f.holdout = st
        f.k = n_parameters(f, ev_h.R)
        f.score, f.n_eff = bic_gain(ref.blocks, st.blocks, f.k - k_ref, shares)
        f.channel_gain = channel_gains(ev_h, ref.blocks, st.blocks, shares)
        ref_chi2 = channel_gains(ev_h, ref.blocks, [np.zeros_like(b) for b in ref.blocks], shares)
        worse = worse_channels(f.channel_gain, ref_chi2)
        f.refused = (f"makes the held-out {' and '.join(worse)} channel worse "
                     f"({', '.join(f'{f.channel_gain[c]:.0f}' for c in worse)} weighted chi-square)") if worse else None
    return ref


def worse_channels(gain: dict[str, float], ref_chi2: dict[str, float]) -> list[str]:
    """The held-out channels a candidate makes worse: its weighted chi-square gain there is
    below -THRESHOLD and below -WORSE_SHARE of the reference's weighted chi-square."""
    return [ch for ch, g in gain.items() if g < -THRESHOLD and g < -WORSE_SHARE * ref_chi2.get(ch, 0.0)]


def n_parameters(f: Fit, n_runs: int) -> int:
    """Free global parameters (those fixed at their null do not count) plus event parameters."""
    pr, st = f.train.problem, f.train
    g = int(np.sum((pr.kind == -1) & st.free))
    return g + n_runs * sum(len(s.events) for s in pr.specs)


# ---------------------------------------------------------------------------------------------
def _warnings(d: Diagnosis) -> None:
    """Identifiability: at a bound, ill-conditioned, confounded with another candidate."""
    r0 = np.concatenate(d.base_train.blocks)
    effect_vec = {}
    for n, f in d.singles.items():
        effect_vec[n] = np.concatenate(f.train.blocks) - r0
    extra = [("final", d.final)] if d.final is not None and all(d.final is not f for f in d.singles.values()) else []
    for n, f in list(d.singles.items()) + extra:
        pr, x = f.train.problem, f.train.x
        g = np.nonzero(pr.kind == -1)[0]
        span = pr.hi - pr.lo
        for i in g:
            if x[i] - pr.lo[i] < 1e-3 * span[i] and pr.null[i] != pr.lo[i] or pr.hi[i] - x[i] < 1e-3 * span[i]:
                f.warnings.append(f"{pr.names[i]} at its bound")
        if f.cov is not None and g.size > 1:
            c = f.cov[np.ix_(g, g)]
            sd = np.sqrt(np.abs(np.diag(c)))
            if np.all(np.isfinite(sd)) and np.all(sd > 0):
                corr = c / np.outer(sd, sd)
                for a in range(g.size):
                    for b in range(a + 1, g.size):
                        if abs(corr[a, b]) > 0.98:
                            f.warnings.append(f"ill-conditioned: {pr.names[g[a]]} and {pr.names[g[b]]} "
                                              f"correlated {corr[a, b]:+.3f}")
    top = [n for n in d.ranking if d.singles[n].score > 0][:5]
    for i, a in enumerate(top):
        for b in top[i + 1:]:
            va, vb = effect_vec[a], effect_vec[b]
            den = np.linalg.norm(va) * np.linalg.norm(vb)
            if den > 0:
                cos = float(np.dot(va, vb) / den)
                if cos > 0.9:
                    msg = f"confounded with {b} on the training data (effect vectors cos {cos:.3f})"
                    d.singles[a].warnings.append(msg)
                    d.singles[b].warnings.append(f"confounded with {a} on the training data (cos {cos:.3f})")
