"""Glitch filter on SYNTHETIC logs: >= 99 % of spurious samples removed, <= 0.5 % of good ones,
at rest, in slow sweeps and during obstacle impulses."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.estimation.glitch import ENCODER_LSB, StreamingGlitchFilter, offline_filter, stream_filter
from vertex_suspension.sim.synthetic import SensorModel, impulse_scenario, record, rest_scenario, sweep_scenario


def _recordings(fl, condition):
    m = CornerModel(fl)
    if condition == "rest":
        scs = [rest_scenario(m, theta_deg=th, duration=60.0) for th in (-8.0, 9.0, 30.0)]
    elif condition == "sweep":
        scs = [sweep_scenario(m, cycles=2.0, period=60.0)]
    else:
        scs = [impulse_scenario(m, theta_deg=th, magnitude=mag, duration=dur, t0=1.0, t_end=8.0)
               for th, mag, dur in ((0.0, 4000.0, 0.1), (15.0, 6000.0, 0.15), (25.0, 3000.0, 0.2),
                                    (5.0, 8000.0, 0.08), (20.0, 5000.0, 0.12), (10.0, 4000.0, 0.25),
                                    (-5.0, 6000.0, 0.1), (30.0, 4000.0, 0.1))]
    return [record(m, sc, SensorModel(), seed=i) for i, sc in enumerate(scs)]


@pytest.mark.parametrize("condition", ["rest", "sweep", "impulse"])
def test_streaming_filter_removes_glitches_not_data(fl, condition):
    hit = miss = false = good = 0
    for r in _recordings(fl, condition):
        mask = stream_filter(r.encoder_t, r.encoder_theta, r.encoder_velocity)
        g = r.encoder_glitch
        hit += int(mask[g].sum())
        miss += int((~mask[g]).sum())
        false += int(mask[~g].sum())
        good += int((~g).sum())
    assert hit + miss > 150                           # enough glitches to measure 99 %
    assert hit / (hit + miss) >= 0.99
    assert false / good <= 0.005


def test_offline_rule_on_a_hand_built_series():
    x = np.array([0.0, 0.01, 0.02, 0.35, 0.04, 0.05, 0.06, 0.07])
    mask = offline_filter(x)
    assert mask.tolist() == [False, False, False, True, False, False, False, False]
    assert not offline_filter(np.linspace(0, 1, 50)).any()      # a clean ramp keeps every point


def test_offline_rule_at_rest(fl):
    r = _recordings(fl, "rest")[0]
    mask = offline_filter(r.encoder_theta)
    g = r.encoder_glitch
    assert mask[g].mean() >= 0.99 and mask[~g].mean() <= 0.005


def test_lookahead_is_bounded_and_dropouts_are_bridged(fl):
    m = CornerModel(fl)
    r = record(m, rest_scenario(m, duration=5.0), SensorModel(dropouts=((2.0, 0.5),)), seed=4)
    f = StreamingGlitchFilter(lookahead=2)
    released_per_push = []
    out = []
    for t, x in zip(r.encoder_t, r.encoder_theta):
        rel = f.push(t, x)
        released_per_push.append(len(rel))
        out += rel
    assert f.delay_samples == 2 and len(out) == len(r.encoder_t) - 2     # two samples held back
    out += f.flush()
    assert len(out) == len(r.encoder_t)                                 # nothing lost
    mask = np.array([o.glitch for o in out])
    after = r.encoder_t > 2.5
    assert mask[after & r.encoder_glitch].all() and not mask[after & ~r.encoder_glitch].any()


def test_irregular_sample_times(fl, rng):
    t = np.cumsum(rng.uniform(0.006, 0.014, 2000))
    x = 0.2 * np.sin(0.5 * t)
    x = np.round(x / ENCODER_LSB) * ENCODER_LSB
    bad = np.zeros(t.size, bool)
    bad[50::11] = True
    x = np.where(bad, x + np.radians(0.6), x)
    mask = stream_filter(t, x)
    assert mask[bad].mean() >= 0.99 and mask[~bad].mean() <= 0.005


def test_rejects_bad_input_loudly():
    f = StreamingGlitchFilter()
    f.push(0.0, 0.1)
    with pytest.raises(ValueError, match="does not increase"):
        f.push(0.0, 0.1)
    with pytest.raises(ValueError, match="non-finite"):
        f.push(0.01, float("nan"))


class _Reference(StreamingGlitchFilter):
    """The filter as first written: per-fit calls and ``np.median`` of the residuals."""
    _decide = StreamingGlitchFilter._decide_reference


@pytest.mark.parametrize("kw", [{}, {"lookahead": 1}, {"history": 7, "k": 3.0}, {"max_gap": 0.015}])
def test_compiled_filters_decide_exactly_as_the_reference(fl, rng, kw):
    """The compiled window decision and the compiled state machine release the same samples
    with the same verdicts and residuals, bit for bit, through rest, sweep, impulses, a
    dropout, irregular stamps, a re-base, a reset and the final flush."""
    from vertex_suspension.estimation.glitch import CompiledGlitchFilter, make_glitch_filter

    recs = _recordings(fl, "rest")[:1] + _recordings(fl, "sweep") + _recordings(fl, "impulse")[:3]
    m = CornerModel(fl)
    recs.append(record(m, rest_scenario(m, duration=5.0), SensorModel(dropouts=((2.0, 0.5),)), seed=4))
    t = np.cumsum(rng.uniform(0.006, 0.014, 900))
    x = np.round(0.2 * np.sin(0.5 * t) / ENCODER_LSB) * ENCODER_LSB
    x[50::11] += np.radians(0.6)
    cases = [(r.encoder_t, r.encoder_theta, r.encoder_velocity) for r in recs] + [(t, x, None)]
    assert isinstance(make_glitch_filter(), CompiledGlitchFilter)
    for ts, xs, vs in cases:
        runs = []
        for cls in (_Reference, StreamingGlitchFilter, CompiledGlitchFilter):
            f = cls(**kw)
            assert cls is _Reference or cls is CompiledGlitchFilter or f.compiled
            out = []
            for i in range(len(ts)):
                out += f.push(ts[i], xs[i], None if vs is None else vs[i])
                if i == len(ts) // 2:
                    out += f.flush()
                    f.reset()
                if i == len(ts) // 3:         # re-based on samples the caller trusts
                    f.rebase([(ts[i - 3], xs[i - 3] + ENCODER_LSB), (ts[i - 2], xs[i - 2] + ENCODER_LSB)])
            out += f.flush()
            runs.append((out, f.n_glitch, f.n_in))
        assert runs[0] == runs[1] == runs[2]
        assert sum(r.glitch for r in runs[0][0]) > 0


def test_compiled_filter_rejects_bad_input_loudly():
    from vertex_suspension.estimation.glitch import CompiledGlitchFilter
    f = CompiledGlitchFilter()
    f.push(0.0, 0.1)
    with pytest.raises(ValueError, match="does not increase"):
        f.push(0.0, 0.1)
    with pytest.raises(ValueError, match="non-finite"):
        f.push(0.01, float("nan"))
    with pytest.raises(ValueError, match="non-finite"):
        f.push(0.01, 0.1, float("inf"))
    assert [r.t for r in f.flush()] == [0.0]
