"""The encoder's outlier handling through the corner pipeline (the path the node and the replay
run): the glitch filter with the corner filter's veto, the held-value gate and the filter's
innovation gate, on glitch shapes the generator does not make.

All data are SYNTHETIC: recordings of the corner model the estimator runs (so they show how the
shapes are handled, not accuracy on a rover), corrupted here sample by sample. A sample's error is
taken against what a perfect encoder reads (the truth before quantisation); recall counts the
corrupted samples whose error exceeds 3 noise sigma (the quantisation's, LSB / sqrt 12); a false
rejection is an uncorrupted sample not used, for any reason.

The shapes of the tuning (``benchmarks/bench_robustness.py``): runs of 2 and 3, small spikes,
wrap-around, held values. ``test_untuned_shapes`` uses two shapes that were not looked at while
the gates were tuned: a spike four samples long and a ramp-shaped (tent) glitch.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from vertex_suspension.estimation.admission import AdmissionSettings, Plausibility
from vertex_suspension.estimation.glitch import ENCODER_LSB
from vertex_suspension.estimation.pipeline import PipelineSettings, encoder_rejected, run_recording
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.sim.synthetic import SensorModel, impulse_scenario, record, sweep_scenario

SIGMA = ENCODER_LSB / math.sqrt(12.0)


@pytest.fixture(scope="module")
def recordings(fr):
    """SYNTHETIC: a 6 s stretch of height cycling (fast enough for held values to show) and a
    6 s obstacle impulse, without the generator's glitches."""
    m = CornerModel(fr)
    sm = SensorModel(glitches=False)
    recs = {"sweep": record(m, sweep_scenario(m, cycles=0.5, period=12.0), sm, seed=1),
            "impulse": record(m, impulse_scenario(m, theta_deg=15.0, magnitude=6000.0, duration=0.12, t0=1.0,
                                                  t_end=6.0), sm, seed=2)}
    for r in recs.values():
        assert np.array_equal(r.encoder_t, r.truth["t"])
    return m, Plausibility(fr, AdmissionSettings()), sm, recs


def corrupt(rec, sm, shapes, seed, spacing=25, start=30):
    """The encoder series with ``shapes`` placed in turn every ``spacing`` samples; returns it,
    the mask of samples whose error exceeds 3 sigma and the mask of corrupted ones (by shape)."""
    rng = np.random.default_rng(seed)
    th = rec.encoder_theta.copy()
    ref = (1.0 + sm.encoder_scale) * rec.truth["theta"] + sm.encoder_offset
    n = th.size
    bad = np.zeros(n, bool)
    shape = np.array([""] * n, object)
    k, q = start, 0
    while k < n - 40:
        s = shapes[q % len(shapes)]
        sign = rng.choice([-1.0, 1.0])
        if s == "held":
            idx = np.arange(k, k + 11)
            th[idx] = th[k - 1]
        elif s.startswith("run"):
            idx = np.arange(k, k + int(s[3:]))
            th[idx] += sign * np.radians(rng.uniform(0.25, 2.0))
        elif s == "small":
            idx = np.array([k])
            th[idx] += sign * np.radians(rng.uniform(0.1, 0.2))
        elif s == "wrap":
            idx = np.array([k])
            th[idx] += sign * 2.0 * math.pi
        elif s == "ramp":             # up and down again over 5 samples, peak 0.3-1 deg
            idx = np.arange(k, k + 5)
            th[idx] += sign * np.radians(rng.uniform(0.3, 1.0)) * np.array([1, 2, 3, 2, 1]) / 3.0
        else:
            raise ValueError(s)
        th[idx] = np.round(th[idx] / ENCODER_LSB) * ENCODER_LSB
        bad[idx] = np.abs(th[idx] - ref[idx]) > 3.0 * SIGMA
        shape[idx] = s
        k += spacing
        q += 1
    return th, bad, shape


def rates(recordings, cond, shapes, seed=0, settings=None):
    m, plaus, sm, recs = recordings
    r = recs[cond]
    th, bad, shape = corrupt(r, sm, shapes, seed)
    _, pipe = run_recording(m, replace(r, encoder_theta=th), settings, plausibility=plaus, log=True)
    rej = encoder_rejected(pipe, r.encoder_t)
    recall = {s: float(rej[bad & (shape == s)].mean()) for s in shapes if (bad & (shape == s)).any()}
    good = shape == ""
    return recall, float(rej[good].mean()), pipe


@pytest.mark.parametrize("cond", ["sweep", "impulse"])
def test_runs_small_spikes_and_wrap_are_all_caught(recordings, cond):
    """SYNTHETIC. Runs of two and three, 0.1-0.2 deg spikes and 2 pi wrap-around: every sample
    beyond 3 sigma rejected, few good ones (measured: 0 % sweep, 1.1 % impulse, nearly all at
    the impulse's onset, which the filter rejects without any corruption too: 1.0 %)."""
    recall, false, pipe = rates(recordings, cond, ["run2", "run3", "small", "wrap"])
    assert recall == {"run2": 1.0, "run3": 1.0, "small": 1.0, "wrap": 1.0}
    assert false <= 0.015
    assert pipe.counts["encoder:rejected:outside the travel"] > 0          # the wrapped ones


def test_held_values_are_rejected_while_the_arm_moves(recordings):
    """SYNTHETIC. Values held for 0.11 s, every 0.25 s, while the arm cycles: most held samples
    beyond 3 sigma are rejected (measured 96.7 %, good samples lost 1.4 %; the target of 99 %
    and 0.5 % is not met: the first repeats of a slow arm are within a count or two of the truth).
    With the held-value gate off the filter follows the held values and then rejects the good
    samples after them (measured: recall 33 %, good samples lost 48 %)."""
    recall, false, pipe = rates(recordings, "sweep", ["held"])
    assert recall["held"] >= 0.9
    assert false <= 0.02
    assert pipe.counts["encoder:rejected:held value"] > 0
    off = replace(PipelineSettings(), held_motion=0.0)
    recall_off, false_off, pipe_off = rates(recordings, "sweep", ["held"], settings=off)
    assert pipe_off.counts["encoder:rejected:held value"] == 0
    assert recall["held"] > recall_off["held"] + 0.2 and false < false_off


@pytest.mark.parametrize("cond", ["sweep", "impulse"])
def test_clean_data_are_not_called_held_or_overruled(recordings, cond):
    """SYNTHETIC, no corruption: an encoder that legitimately repeats a count (at rest, at the
    turning points of an impulse) is never called held."""
    m, plaus, _, recs = recordings
    _, pipe = run_recording(m, recs[cond], plausibility=plaus, log=True)
    assert pipe.counts["encoder:rejected:held value"] == 0
    assert pipe.counts["encoder:rejected:glitch"] == 0
    assert encoder_rejected(pipe, recs[cond].encoder_t).mean() <= 0.01


def test_the_filter_overrules_the_glitch_filter_next_to_a_bad_run(recordings):
    """SYNTHETIC. Next to a run of bad samples the glitch filter's local fit flags good
    neighbours; the corner filter's prediction has them in place and overrules it: fewer good
    samples are lost than with the veto off."""
    shapes = ["run2", "run3"]
    _, false_on, pipe = rates(recordings, "sweep", shapes)
    _, false_off, pipe_off = rates(recordings, "sweep", shapes, settings=replace(PipelineSettings(), glitch_veto=0.0))
    assert pipe.counts["encoder:glitch overruled by the filter's prediction"] > 0
    assert pipe_off.counts["encoder:glitch overruled by the filter's prediction"] == 0
    assert false_on < false_off


def test_a_long_hold_is_taken_as_real_after_the_lock_out_guard(recordings):
    """SYNTHETIC. A value held for 0.4 s while the arm moves: the held-value gate rejects
    ``held_max`` repeats, then the lock-out guard takes the value as real (counted) and the
    filter goes on (its gate recovery re-seeds it) instead of rejecting the channel for ever."""
    m, plaus, _, recs = recordings
    r = recs["sweep"]
    th = r.encoder_theta.copy()
    k = 300
    th[k:k + 40] = th[k - 1]
    _, pipe = run_recording(m, replace(r, encoder_theta=th), plausibility=plaus, log=True)
    s = PipelineSettings()
    assert pipe.counts["encoder:rejected:held value"] == s.held_max
    assert pipe.counts["encoder:held value taken as real (lock-out guard)"] == 1
    rej = encoder_rejected(pipe, r.encoder_t)
    assert not rej[k + 60:].any()                  # tracking again once the hold is over


@pytest.mark.parametrize("cond", ["sweep", "impulse"])
def test_untuned_shapes(recordings, cond):
    """SYNTHETIC, shapes not used while tuning, every 0.25 s. A spike four samples long is caught
    (measured: recall 100 %; good samples lost 0 % sweep, 1.4 % impulse). A ramp-shaped glitch
    (five samples up and down, peak 0.3-1 deg) is not handled well: its first and last samples
    pass, pull the filter, and the filter's innovation gate then rejects the good samples after
    it until its gate recovery re-seeds it (measured: recall 82 % sweep, 81 % impulse; good
    samples lost 15 % and 20 %). The bounds are those measurements with a margin: a regression
    guard, and the record that the target (99 %, 0.5 %) is not met for this shape."""
    recall4, false4, _ = rates(recordings, cond, ["run4"], seed=7)
    assert recall4["run4"] == 1.0
    assert false4 <= 0.02
    recall, false, _ = rates(recordings, cond, ["ramp"], seed=7)
    assert recall["ramp"] >= 0.75
    assert false <= 0.25


def test_a_stuck_encoder_is_reported_in_the_health(config):
    """The stuck-channel report (``/diagnostics``) still sees every encoder sample: the held-value
    gate rejecting the repeats does not hide a stuck encoder."""
    from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator
    from vertex_suspension.model.kinematics import Geometry
    ve = VehicleEstimator(config)
    names = ["fr", "fl", "rr", "rl"]
    geo = {c: Geometry.from_params(config.corner(c)) for c in names}
    t0 = 1_700_000_000 * 10**9
    for k in range(150):
        st = t0 + k * 10_000_000
        theta = 0.26 + 0.002 * k if k < 50 else 0.26 + 0.002 * 49      # stuck from 0.5 s on
        d = [float(geo[c].actuator_length(0.26 + 0.002 * k, 0.0)[0]) for c in names]
        ve.actuator(st, names, d)
        ve.swingarm(st, names, [theta] * 4)
    h = ve.health(st)
    assert "encoder stuck" in h["fr"]["message"]


def test_every_encoder_sample_gets_one_outcome(recordings):
    """SYNTHETIC, all shapes and a NaN and an out-of-order sample: every encoder sample has
    exactly one logged outcome, and the counts are the log's."""
    from collections import Counter
    m, plaus, sm, recs = recordings
    r = recs["impulse"]
    th, _, _ = corrupt(r, sm, ["held", "run2", "run3", "small", "wrap", "ramp"], seed=3)
    th[100] = np.nan
    t = r.encoder_t.copy()
    t[200] = t[198]
    _, pipe = run_recording(m, replace(r, encoder_theta=th, encoder_t=t), plausibility=plaus, log=True)
    assert len(pipe.encoder_log) == t.size
    logged = Counter(f"encoder:{o}" for _, o in pipe.encoder_log)
    counted = {k: v for k, v in pipe.counts.items() if k == "encoder:used" or k.startswith("encoder:rejected:")}
    assert logged == Counter(counted)
    assert logged["encoder:rejected:out of order"] == 1
    assert dict(pipe.encoder_log)[t[100]] == "rejected:outside the travel"      # NaN: the plausibility check's
