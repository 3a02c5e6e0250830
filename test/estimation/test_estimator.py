"""The corner filter on SYNTHETIC data from the physics core plus the logging artifacts.

Oracles and claims (issue: estimator core):
* consistency: over 50 Monte-Carlo obstacle-impulse runs the average NEES and NIS lie in
  their 95 % chi-square bands for >= 90 % of steps; with the filter's process noise divided by
  10 (negative control) they do not;
* accuracy: slow sweep SEE force RMSE <= 3 % of its range; during obstacle impulses phi and
  SEE force RMSE >= 3x smaller than the baseline a user has today;
* glitches left in the raw data change the RMSE by < 10 %.
"""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.estimation.baseline import baseline
from vertex_suspension.sim.consistency import monte_carlo
from vertex_suspension.estimation.pipeline import run_recording
from vertex_suspension.sim.synthetic import SensorModel, record, sweep_scenario

from vehicle_feed import offset_impulse_runs  # noqa: E402


def _rmse(est, rec, q, window=None):
    te = np.array([e.t for e in est])
    v = np.array([e.values[q] for e in est])
    tr = np.interp(te, rec.truth["t"], rec.truth[q])
    sel = np.ones(te.size, bool) if window is None else (te >= window[0]) & (te < window[1])
    return float(np.sqrt(np.mean((v[sel] - tr[sel]) ** 2)))


@pytest.fixture(scope="module")
def consistency(fl):
    return monte_carlo(fl, runs=50), monte_carlo(fl, runs=50, q_scale=0.1)


@pytest.mark.slow
def test_nees_and_nis_are_consistent_over_50_impulse_runs(consistency):
    nominal, _ = consistency
    assert nominal.runs == 50
    assert nominal.nees_in_band >= 0.90, nominal.nees_in_band
    assert nominal.nis_in_band >= 0.90, nominal.nis_in_band


@pytest.mark.slow
def test_negative_control_with_a_tenth_of_the_process_noise_fails(consistency):
    _, starved = consistency
    assert starved.nees_in_band < 0.90 and starved.nis_in_band < 0.90


@pytest.mark.slow
@pytest.mark.parametrize("corner", ["fl", "fr"])
def test_slow_sweep_see_force_within_3_percent_of_range(config, corner):
    model = CornerModel(config.corner(corner))
    rec = record(model, sweep_scenario(model, cycles=2.0, period=60.0),
                 SensorModel(dropouts=((50.0, 0.5),)), seed=5)
    est, pipe = run_recording(model, rec)
    span = float(np.ptp(rec.truth["see_force"]))
    assert _rmse(est, rec, "see_force") <= 0.03 * span
    assert pipe.counts["encoder:rejected:glitch"] > 0


@pytest.fixture(scope="module")
def impulses(fl):
    model = CornerModel(fl)
    out = []
    # the drive's power-cycle offset, drawn from the sensor model's distribution (the same
    # value in the glitched and the clean recording)
    for sc, sensors, _, seed in offset_impulse_runs(model):
        rec = record(model, sc, sensors, seed=seed)
        clean = record(model, sc, sensors.clean(), seed=seed)
        out.append((model, rec, clean))
    return out


@pytest.mark.parametrize("quantity", ["phi", "see_force"])
def test_impulses_beat_the_baseline_three_times(impulses, quantity):
    """Pooled over the impulse runs, from the impulse to 2 s after it."""
    err_est, err_base = [], []
    for model, rec, _ in impulses:
        est, _ = run_recording(model, rec)
        d_rep = np.interp(rec.encoder_t, rec.actuator_t, rec.actuator_d)
        base = baseline(model, rec.encoder_theta, d_rep)[quantity]
        truth = np.interp(rec.encoder_t, rec.truth["t"], rec.truth[quantity])
        win = (rec.encoder_t >= 1.0) & (rec.encoder_t < 3.0)
        err_base.append(base[win] - truth[win])
        te = np.array([e.t for e in est])
        v = np.array([e.values[quantity] for e in est])
        sel = (te >= 1.0) & (te < 3.0)
        err_est.append(v[sel] - np.interp(te[sel], rec.truth["t"], rec.truth[quantity]))
    rmse = lambda e: float(np.sqrt(np.mean(np.concatenate(e) ** 2)))  # noqa: E731
    assert 3.0 * rmse(err_est) <= rmse(err_base)


def test_glitches_left_in_the_raw_data_cost_under_10_percent(impulses):
    for model, rec, clean in impulses:
        with_glitches, _ = run_recording(model, rec)
        without, _ = run_recording(model, clean)
        for q in ("theta", "phi", "see_force"):
            assert _rmse(with_glitches, rec, q) <= 1.10 * _rmse(without, clean, q), q
