"""The strong baseline (what a careful engineer builds without the filter), SYNTHETIC data.

The recordings come from the nominal model, so the comparison with the filter is in-model
for both; the figures are quoted in docs/estimator_robustness.md.
"""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.estimation.baseline import baseline, strong_baseline
from vertex_suspension.estimation.pipeline import run_recording
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.sim.synthetic import record

from vehicle_feed import offset_impulse_runs  # noqa: E402


@pytest.fixture(scope="module")
def runs(fl):
    model = CornerModel(fl)
    out = []
    for sc, sensors, offset, seed in offset_impulse_runs(model):
        rec = record(model, sc, sensors, seed=seed)
        sb = strong_baseline(model, rec.encoder_t, rec.encoder_theta, rec.actuator_t, rec.actuator_d, rest=0.9)
        out.append((model, rec, offset, sb))
    return out


def _errors(t, v, rec, q, win=(1.0, 3.0)):
    sel = (t >= win[0]) & (t < win[1])
    return v[sel] - np.interp(t[sel], rec.truth["t"], rec.truth[q])


def _rmse(errs):
    return float(np.sqrt(np.mean(np.concatenate(errs) ** 2)))


def test_offset_learned_at_rest_to_a_tenth_of_a_millimetre(runs):
    for _, _, offset, sb in runs:
        assert sb["actuator_offset"][0] == pytest.approx(offset, abs=1e-4)


def test_strong_baseline_beats_the_naive_one(runs):
    for q in ("phi", "see_force"):
        strong, naive = [], []
        for model, rec, _, sb in runs:
            strong.append(_errors(sb["t"], sb[q], rec, q))
            d_rep = np.interp(rec.encoder_t, rec.actuator_t, rec.actuator_d)
            naive.append(_errors(rec.encoder_t, baseline(model, rec.encoder_theta, d_rep)[q], rec, q))
        assert 1.5 * _rmse(strong) <= _rmse(naive), q


def test_filter_see_force_beats_the_strong_baseline_three_times(runs):
    est_e, base_e = [], []
    for model, rec, _, sb in runs:
        est, _ = run_recording(model, rec)
        te = np.array([e.t for e in est])
        est_e.append(_errors(te, np.array([e.values["see_force"] for e in est]), rec, "see_force"))
        base_e.append(_errors(sb["t"], sb["see_force"], rec, "see_force"))
    assert 3.0 * _rmse(est_e) <= _rmse(base_e)


def test_no_quiet_start_is_a_clear_error(fl):
    model = CornerModel(fl)
    t = np.arange(0.0, 2.0, 0.01)
    theta = 0.05 + 0.1 * t                        # moving from the first sample on
    with pytest.raises(ValueError, match="quiet"):
        strong_baseline(model, t, theta, t, np.full(t.size, 0.3))
