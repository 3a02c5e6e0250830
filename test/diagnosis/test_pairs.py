"""Two effects that each explain part of a residual: a refused single tried again in a pair,
the pair judged by the single's rules and each member by what it explains beside the other.
Cheap residual blocks made up here (no model evaluation): the rule, not a fit."""
from __future__ import annotations

import numpy as np

from vertex_suspension.diagnosis.engine import (Fit, bic_gain, channel_gains, outscored_by_refused, pair_rejections,
                                                reference_shares, worse_channels)
from vertex_suspension.diagnosis.fit import FitState


class _Ev:
    """Two channels: a sweep block and an impulse run, white residuals (every sample independent)."""
    def blocks(self):
        return [("sweep", 400), ("run", 400)]


RNG = np.random.default_rng(7)
NOISE = [RNG.normal(size=400), RNG.normal(size=400)]
SHAPE = [RNG.choice([-1.0, 1.0], 400), RNG.choice([-1.0, 1.0], 400)]   # a white misfit: every sample counts


def _fit(key, gap_sweep, gap_run, ref=None, k=1):
    """A held-out fit whose residual is noise plus a misfit of the given size per channel."""
    blocks = [NOISE[0] + gap_sweep * SHAPE[0], NOISE[1] + gap_run * SHAPE[1]]
    st = FitState(None, np.zeros(0), np.zeros(0, bool), blocks=blocks, cost=float(sum(b @ b for b in blocks)))
    f = Fit(tuple(key), st, st, k=k)
    if ref is not None:                     # scored against the nominal model, as _holdout does
        shares = reference_shares(ref)
        f.score, _ = bic_gain(ref, blocks, k, shares)
        f.channel_gain = channel_gains(_Ev(), ref, blocks, shares)
        zero = channel_gains(_Ev(), ref, [np.zeros_like(b) for b in ref], shares)
        worse = worse_channels(f.channel_gain, zero)
        f.refused = f"makes {worse} worse" if worse else None
    return f


def test_a_refused_half_of_the_truth_is_named_in_a_pair_and_a_trading_member_is_not():
    ev = _Ev()
    nominal = _fit(["nominal"], 1.0, 2.0).holdout.blocks      # both channels misfit
    shares = reference_shares(nominal)
    # a: the true effect that removes the run's misfit but, with b unmodelled, takes up part of
    # the sweep's misfit the wrong way: refused alone (the held-out sweep gets worse)
    a = _fit(["a"], 1.6, 0.3, nominal)
    b = _fit(["b"], 0.2, 2.0, nominal)                 # b alone: the sweep only
    assert a.refused and not b.refused and a.score > b.score
    pair = _fit(["a", "b"], 0.0, 0.0, nominal, k=2)
    singles = {"a": a, "b": b}
    acts = {"a": {"sweep", "impulse"}, "b": {"sweep"}}
    why, figs = pair_rejections(ev, pair, singles, acts, shares, single=b)
    assert why == [], why
    assert figs["members"]["a"]["beside_the_other_alone"] > 25.0
    assert figs["members"]["b"]["where_it_acts"] > 25.0
    # a partner that acts on the sweep only but whose pair gains in the runs alone: its gain is
    # a's re-fit, not its own, and it is rejected where it acts
    a2 = _fit(["a"], 1.0, 0.6, nominal)                # a's fit leaves a share of the run
    c = _fit(["c"], 1.0, 2.0, nominal)                 # c alone changes nothing
    trade = _fit(["a", "c"], 1.0, 0.0, nominal, k=2)   # beside c, a fits the run better
    why, figs = pair_rejections(ev, trade, {"a": a2, "c": c}, {"a": {"sweep", "impulse"}, "c": {"sweep"}}, shares)
    assert any(w.startswith("c not significant in the channels it acts on") for w in why), why
    assert figs["members"]["c"]["beside_the_other_alone"] > 25.0   # everywhere it would have passed
    # a partner significant beside the other, where it acts, but removing a trace of what the
    # other leaves (rule c of an addition): not named
    e = _fit(["e"], 0.9, 2.0, nominal)
    small = _fit(["a", "e"], 0.85, 0.6, nominal, k=2)
    why, figs = pair_rejections(ev, small, {"a": a2, "e": e}, {"a": {"sweep", "impulse"}, "e": {"sweep"}}, shares)
    assert figs["members"]["e"]["where_it_acts"] > 25.0 and not small.refused
    assert 0.0 < figs["members"]["e"]["share_of_the_others_misfit"] < 0.25
    assert [w.split(" % ")[1] for w in why if w.startswith("e ")] == ["of the held-out misfit a leaves alone"], why
    # a pair that makes a held-out channel worse is refused, as a single is
    worse = _fit(["a", "b"], 1.3, 0.0, nominal, k=2)
    why, _ = pair_rejections(ev, worse, singles, acts, shares)
    assert any("worse" in w for w in why)
    # and a pair that explains no more than the best single that was not refused is not named
    same = _fit(["a", "d"], 0.2, 2.0, nominal, k=2)
    d = _fit(["d"], 1.0, 2.0, nominal)
    why, _ = pair_rejections(ev, same, {"a": a, "d": d}, {"a": {"sweep", "impulse"}, "d": {"sweep"}}, shares, single=b)
    assert any(w.startswith("explains no more than b alone") for w in why), why


def test_a_pair_far_below_a_refused_explanation_is_not_named():
    """An encoder offset + backlash (SYNTHETIC, section 5a of the diagnosis notes): the true pair
    scored 49,873 but made the held-out drive channel worse (refused); a caster geometry + GO
    spring passed every rule at 23,316. A pair that explains far less than a refused
    explanation compensates for a structure it does not describe; within the threshold it may
    stand."""
    refused = {"backlash + encoder_offset": 49873.0, "backlash": 44067.0, "geometry": 10509.0}
    assert outscored_by_refused(23316.0, refused) == ("backlash + encoder_offset", 49873.0)
    assert outscored_by_refused(49860.0, refused) is None
    assert outscored_by_refused(35487.0, {"spring": 26024.0, "spring + backlash": 30686.0}) is None
