"""The encoder's outlier handling through the corner pipeline (the path the node and the replay
run): the glitch filter with the corner filter's veto, the held-value gate and the filter's
innovation gate, on glitch shapes the generator does not make.

All data are SYNTHETIC: recordings of the corner model the estimator runs (so they show how the
shapes are handled, not accuracy on a rover), corrupted here sample by sample. A sample's error is
taken against what a perfect encoder reads (the truth before quantisation); recall counts the
corrupted samples whose error exceeds 3 noise sigma (the quantisation's, LSB / sqrt 12); a false
rejection is an uncorrupted sample not used, for any reason.

The shapes of the tuning (``benchmarks/bench_robustness.py``): runs of 2 and 3, small spikes,
wrap-around, held values; the spike four samples long and the ramp-shaped (tent) glitch were
looked at too when the gate recovery was made consistent. ``test_untuned_shapes`` adds two shapes
that were not looked at while tuning (measured once, the bounds set from that): a doublet (one
sample off one way, the next the other way) and a burst of five samples off at random.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from vertex_suspension.estimation.admission import AdmissionSettings, Plausibility
from vertex_suspension.estimation.glitch import ENCODER_LSB
from vertex_suspension.estimation.pipeline import HELD_DEFER_S, PipelineSettings, encoder_rejected, run_recording
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.sim.synthetic import SensorModel, impulse_scenario, record, sweep_scenario

SIGMA = ENCODER_LSB / math.sqrt(12.0)
#: the delayed decision on runs of repeats on (off by default in the node and the replay)
DEFER = replace(PipelineSettings(), held_defer_s=HELD_DEFER_S)


@pytest.fixture(scope="module")
def recordings(fr):
    """SYNTHETIC: a 6 s stretch of height cycling (fast enough for held values to show), the first
    6 s of a slow one (30 s period) and a 6 s obstacle impulse, without the generator's glitches."""
    m = CornerModel(fr)
    sm = SensorModel(glitches=False)
    recs = {"sweep": record(m, sweep_scenario(m, cycles=0.5, period=12.0), sm, seed=1),
            "slow sweep": record(m, sweep_scenario(m, cycles=0.2, period=30.0), sm, seed=3),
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
        elif s == "doublet":          # one sample off one way, the next the other way, 0.3-1.5 deg
            idx = np.arange(k, k + 2)
            th[idx] += sign * np.radians(rng.uniform(0.3, 1.5)) * np.array([1.0, -1.0])
        elif s == "burst":            # five samples each off by 0.3-1 deg, either way at random
            idx = np.arange(k, k + 5)
            th[idx] += rng.choice([-1.0, 1.0], 5) * np.radians(rng.uniform(0.3, 1.0, 5))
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
    beyond 3 sigma rejected, few good ones (measured: 0 % sweep, 0.53 % impulse; before the
    impulse's onset was taken as motion 1.1 %)."""
    recall, false, pipe = rates(recordings, cond, ["run2", "run3", "small", "wrap"])
    assert recall == {"run2": 1.0, "run3": 1.0, "small": 1.0, "wrap": 1.0}
    assert false <= 0.008
    assert pipe.counts["encoder:rejected:outside the travel"] > 0          # the wrapped ones


def test_held_values_are_rejected_while_the_arm_moves(recordings):
    """SYNTHETIC. Values held for 0.11 s, every 0.25 s, while the arm cycles: the held samples
    beyond 3 sigma are rejected (measured 100 %, good samples lost 0 %; before the drive's witness
    and the line judged at the sample's own time 100 % and 0.28 %; before the data's trend 96.7 %
    and 1.4 %). With the held-value gate off the filter follows the held values and then rejects
    the good samples after them (measured: recall 33 %, lost 48 %)."""
    recall, false, pipe = rates(recordings, "sweep", ["held"])
    assert recall["held"] >= 0.98
    assert false <= 0.005
    off = replace(PipelineSettings(), held_motion=0.0)
    recall_off, false_off, pipe_off = rates(recordings, "sweep", ["held"], settings=off)
    assert pipe_off.counts["encoder:rejected:held value"] == 0
    assert recall["held"] > recall_off["held"] + 0.2 and false < false_off


def test_held_values_on_a_slow_arm_need_the_drive_and_the_data_trend(recordings):
    """SYNTHETIC, the first 6 s of a slow sweep (the arm speeding up from rest, a fraction of a
    count per sample): the filter's rate is too uncertain to call a value held there; the drive's
    motion through the kinematics and the data's own trend find them (counted). Measured: recall
    97.1 % and good samples lost 0 % with both; without the drive's witness 85.9 % and 0.28 %;
    without the trend 96.6 % and 0.56 %; with neither 34 % and 15.6 % (the holds the gate misses
    are taken, and the filter then refuses the good samples after them). Before the drive's
    witness: 54 % and 11.7 %. These are the witnesses at the sample's own time (the delayed
    decision off, its default: measured again with it, 95.6 % and 0 %); with the delayed decision
    on as well: 97.1 % and 0 %."""
    recall_all, false_all, _ = rates(recordings, "slow sweep", ["held"], settings=DEFER)
    assert recall_all["held"] >= 0.95 and false_all <= 0.005
    causal = PipelineSettings()
    recall, false, pipe = rates(recordings, "slow sweep", ["held"], settings=causal)
    assert pipe.counts["encoder:held value found by the drive's motion"] > 0
    assert pipe.counts["encoder:held value found by the data's trend"] > 0
    assert recall["held"] >= 0.95 and false <= 0.005
    assert recall_all["held"] >= recall["held"]
    no_drive = replace(causal, held_drive=0.0)
    recall_nd, false_nd, pipe_nd = rates(recordings, "slow sweep", ["held"], settings=no_drive)
    assert pipe_nd.counts["encoder:held value found by the drive's motion"] == 0
    assert recall["held"] >= recall_nd["held"] + 0.05
    neither = replace(causal, held_drive=0.0, held_trend=0.0)
    recall_0, false_0, pipe_0 = rates(recordings, "slow sweep", ["held"], settings=neither)
    assert pipe_0.counts["encoder:held value found by the data's trend"] == 0
    assert recall["held"] >= recall_0["held"] + 0.3 and false < false_0


def test_the_reading_before_a_hold_is_judged_at_its_own_time(recordings):
    """SYNTHETIC, the slow sweep with held values: the genuine reading just before each hold (the
    value the hold then repeats) is followed by repeats of itself, so a witness asked at the newest
    sample would call it held already; judged at its own time (the drive's motion and the line to
    that sample, within half a count of the truth) every one is used. Measured with the line asked
    at the newest sample: 3 of the 22 rejected."""
    m, plaus, sm, recs = recordings
    r = recs["slow sweep"]
    th, bad, shape = corrupt(r, sm, ["held"], 0)
    _, pipe = run_recording(m, replace(r, encoder_theta=th), plausibility=plaus, log=True)
    rej = encoder_rejected(pipe, r.encoder_t)
    starts = np.flatnonzero((shape == "held") & (np.roll(shape, 1) != "held"))
    assert starts.size >= 20
    assert not rej[starts - 1].any()
    assert pipe.counts["encoder:rejected:held value"] > 0


def test_held_values_during_an_impulse(recordings):
    """SYNTHETIC. The same held values on the impulse recording: while the arm swings fast they
    are found; a hold that begins at rest just before the onset, or while the arm settles slowly
    and the filter's model disagrees with the data's trend, is not (the witnesses come from
    before the value, and the drive, the third one, stands still). Measured: recall 85.5 %, good
    samples lost 2.5 % (two genuine repeats of a count just before a hold of that same value, which
    the filter's rate calls held, three after the hold at the onset and a few after a hold the
    filter took); unchanged by the drive's witness. That was before the delayed decision on runs of
    repeats (``held_defer_s``, the samples after the run as witnesses, off by default): with it
    92.1 % and 1.4 %. The target (99 %, 0.5 %) is not met here: a regression guard with a margin."""
    recall, false, pipe = rates(recordings, "impulse", ["held"])
    assert recall["held"] >= 0.8
    assert false <= 0.04
    recall, false, pipe = rates(recordings, "impulse", ["held"], settings=DEFER)
    assert recall["held"] >= 0.88
    assert false <= 0.02
    assert pipe.counts["encoder:rejected:held value"] > 0


@pytest.mark.parametrize("cond", ["sweep", "slow sweep", "impulse"])
def test_clean_data_are_not_called_held_or_overruled(recordings, cond):
    """SYNTHETIC, no corruption: an encoder that legitimately repeats a count (at rest, at the
    turning points of an impulse) is never called held, and at most 0.5 % of the samples of a
    clean sweep or impulse are rejected for any reason (measured: 0, 0 and 0)."""
    m, plaus, _, recs = recordings
    _, pipe = run_recording(m, recs[cond], plausibility=plaus, log=True)
    assert pipe.counts["encoder:rejected:held value"] == 0
    assert pipe.counts["encoder:rejected:glitch"] == 0
    assert encoder_rejected(pipe, recs[cond].encoder_t).mean() <= 0.005


def test_the_impulse_onset_is_taken_as_motion(recordings):
    """SYNTHETIC, no corruption. A real impulse is a fast genuine motion: the onset samples the
    filter's gate refuses fit one torque step together with the next samples, so they are taken
    (counted); none of the impulse's samples is lost. With that hypothesis off the gate rejects
    the onset and the end of the torque (measured: 6 samples, until its recovery)."""
    m, plaus, _, recs = recordings
    r = recs["impulse"]
    window = (r.encoder_t >= 0.95) & (r.encoder_t <= 1.3)
    _, pipe = run_recording(m, r, plausibility=plaus, log=True)
    assert pipe.counts["encoder:gated sample taken as an impulse (the next samples agree)"] > 0
    assert not encoder_rejected(pipe, r.encoder_t)[window].any()
    off = replace(PipelineSettings(), manoeuvre_tau_sigma=0.0)
    _, pipe_off = run_recording(m, r, off, plausibility=plaus, log=True)
    assert pipe_off.counts["encoder:gated sample taken as an impulse (the next samples agree)"] == 0
    assert encoder_rejected(pipe_off, r.encoder_t)[window].sum() >= 3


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
    """SYNTHETIC, every 0.25 s. A spike four samples long, a doublet and a burst of five random
    ones (the last two not looked at while tuning) are all caught (measured: recall 100 %; good
    samples lost 0 %). A ramp-shaped glitch (five samples up and down, peak 0.3-1 deg): its small
    first samples pull the filter less since its gate recovery waits while the refused samples
    disagree (measured: recall 95.5 % sweep, 100 % impulse; good samples lost 0.8 % and 0.6 %;
    before: 82 % / 81 % and 15 % / 20 %). The ramp's bounds are those
    measurements with a margin: a regression guard, and the record that the target (99 %, 0.5 %)
    is not met for this shape on the sweep."""
    recall, false, _ = rates(recordings, cond, ["run4", "doublet", "burst"], seed=11)
    assert recall == {"run4": 1.0, "doublet": 1.0, "burst": 1.0}
    assert false <= 0.015
    recall, false, _ = rates(recordings, cond, ["ramp"], seed=7)
    assert recall["ramp"] >= 0.93
    assert false <= 0.03


def test_the_gate_recovery_waits_while_the_refused_samples_disagree(recordings):
    """SYNTHETIC, the ramp-shaped glitch on the sweep. The gate recovery no longer re-seeds the
    filter on the 4th refused sample whatever it is: where the refused samples (with the next
    ones) do not agree with one smooth motion it waits, counted, up to its bounded lock-out. With
    the agreement test off (the recovery as before) more good samples are lost."""
    recall, false, pipe = rates(recordings, "sweep", ["ramp"], seed=7)
    assert pipe.estimator.ufilter.counts["gate recovery: withheld (the refused samples disagree)"] > 0
    off = replace(PipelineSettings(), agree_min=0)
    recall_off, false_off, pipe_off = rates(recordings, "sweep", ["ramp"], seed=7, settings=off)
    assert pipe_off.estimator.ufilter.counts["gate recovery: withheld (the refused samples disagree)"] == 0
    assert false < false_off and recall["ramp"] >= recall_off["ramp"]


def test_a_new_level_after_a_hold_across_the_onset_is_taken_at_once(recordings):
    """SYNTHETIC. A value held from just before an impulse's onset until the arm swings: the
    filter took the hold (nothing before it said the arm would move); when it ends, the samples
    jump to where the arm is. They agree with each other (one smooth motion), so the glitch
    filter is overruled and re-based and the filter re-seeds at once, its rate from those samples
    (counted): few good samples are lost after the hold, fewer than with the agreement test off."""
    m, plaus, _, recs = recordings
    r = recs["impulse"]
    th = r.encoder_theta.copy()
    k = int(np.searchsorted(r.encoder_t, 0.96))
    th[k:k + 11] = th[k - 1]
    after = (r.encoder_t > r.encoder_t[k + 10]) & (r.encoder_t <= r.encoder_t[k + 10] + 0.5)
    _, pipe = run_recording(m, replace(r, encoder_theta=th), plausibility=plaus, log=True)
    lost = int(encoder_rejected(pipe, r.encoder_t)[after].sum())
    _, pipe_off = run_recording(m, replace(r, encoder_theta=th), replace(PipelineSettings(), agree_min=0),
                                plausibility=plaus, log=True)
    lost_off = int(encoder_rejected(pipe_off, r.encoder_t)[after].sum())
    assert pipe.counts["encoder:filter re-seeded on the refused samples"] > 0
    assert lost <= 6 and lost < lost_off              # measured: 6 and 16


def test_the_gate_recovery_lock_out_is_bounded():
    """The recovery policy itself (no data): refused samples that agree re-seed at once; with no
    opinion at the 4th refusal; that disagree only at the lock-out, every wait counted."""
    from vertex_suspension.estimation.ukf import GateRecovery, UnscentedFilter

    def run(agree):
        f = UnscentedFilter(1, lambda s, dt: s, np.array([0.0]), np.eye(1) * 1e-4, np.eye(1) * 1e-8, gate=0.999,
                            recovery=GateRecovery(4, (25.0,), (), lockout=9), backend="numpy")
        for n in range(1, 20):
            f.predict(0.01)
            f.recovery_agree = agree
            if f.update_states(np.array([1.0]), np.eye(1) * 1e-4, 1, recover=True).accepted:
                return n, f.counts
        return None, f.counts

    assert run(True)[0] == 1
    assert run(None)[0] == 4
    n, counts = run(False)
    assert n == 9
    assert counts["gate recovery: withheld (the refused samples disagree)"] == 5
    assert counts["gate recovery: forced after the lock-out (the refused samples disagree)"] == 1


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


# -- the delayed decision on runs of repeats (``held_defer``) -----------------------------------------
def _hold(r, k, n=11):
    th = r.encoder_theta.copy()
    th[k:k + n] = th[k - 1]
    return th


def test_a_hold_in_an_impulse_settling_is_rejected_at_the_run_end(recordings):
    """SYNTHETIC. A value held for 0.11 s while the free arm settles after the impulse (the drive
    stands still; the arm, at a turning point when the value came, moves 4 counts over the hold):
    no witness from before the value finds it, the samples after it do (the arm is already off the
    value when the run ends). With the delayed decision off, the same hold reaches the filter, and
    the filter then refuses good samples after it (measured: 10 of 10 bad samples rejected, none
    good; off: 0 of 10, 3 good lost)."""
    m, plaus, sm, recs = recordings
    r = recs["impulse"]
    k = 260
    th = _hold(r, k)
    ref = (1.0 + sm.encoder_scale) * r.truth["theta"] + sm.encoder_offset
    bad = np.zeros(th.size, bool)
    bad[k:k + 11] = np.abs(th[k:k + 11] - ref[k:k + 11]) > 3.0 * SIGMA
    assert bad.sum() >= 4
    _, pipe = run_recording(m, replace(r, encoder_theta=th), DEFER, plausibility=plaus, log=True)
    rej = encoder_rejected(pipe, r.encoder_t)
    assert rej[bad].all()
    assert pipe.counts["encoder:held value found by the samples after the run"] > 0
    good = np.ones(th.size, bool)
    good[k:k + 11] = False
    assert rej[good].sum() == 0
    _, off = run_recording(m, replace(r, encoder_theta=th), plausibility=plaus, log=True)
    assert not encoder_rejected(off, r.encoder_t)[bad].all()


def test_a_genuine_run_is_held_back_then_released_and_used(recordings):
    """SYNTHETIC, no corruption: the slow sweep's genuine runs of repeats (a slow arm, the value
    changing by one count at a time) are held back while open (the filter's newest sample then
    lags the newest input by more than the glitch filter's lookahead, never by more than the
    window) and released in order when the value steps by a count: every sample is used, and the
    estimates come out in stamp order, one per sample."""
    m, plaus, _, recs = recordings
    r = recs["slow sweep"]
    s = DEFER
    from vertex_suspension.estimation.pipeline import CornerPipeline, recording_events
    pipe = CornerPipeline(m, s)
    pipe.encoder_log = []
    times, lag = [], []
    for t, kind, i in recording_events(r):
        if kind == 0:
            pipe.push_actuator(t, r.actuator_d[i], r.actuator_velocity[i])
        elif kind == 1:
            pipe.push_load_cell(t, r.load_cell_force[i])
        else:
            times += [e.t for e in pipe.push_encoder(t, r.encoder_theta[i], r.encoder_velocity[i])]
            if pipe.estimator.t is not None:
                lag.append(t - pipe.estimator.t)
    times += [e.t for e in pipe.flush()]
    assert encoder_rejected(pipe, r.encoder_t).mean() == 0.0
    assert np.all(np.diff(times) > 0.0) and len(times) == pipe.counts["encoder:used"]
    step = float(np.median(np.diff(r.encoder_t)))
    assert max(lag) > (s.glitch_lookahead + 2) * step          # runs were held back
    assert max(lag) <= s.held_defer_s + (s.glitch_lookahead + 1) * step + 1e-9


def test_the_held_back_run_keeps_stamp_order_across_channels(recordings):
    """SYNTHETIC, held values on the impulse recording with the load cell: while a run is held
    back the load-cell samples after it wait, so the filter takes every encoder and load-cell
    sample in stamp order; the corner never goes stale (its newest accepted encoder sample
    stays within the stale limit of the newest input)."""
    from vertex_suspension.estimation.pipeline import CornerPipeline, recording_events
    from vertex_suspension.estimation.vehicle_estimator import VehicleSettings
    m, plaus, sm, recs = recordings
    r = recs["impulse"]
    th, _, _ = corrupt(r, sm, ["held"], seed=4)
    pipe = CornerPipeline(m, DEFER)
    est = pipe.estimator
    fed = []
    add_e, add_l = est.add_encoder, est.add_load_cell
    est.add_encoder = lambda t, *a, **k: (fed.append(t), add_e(t, *a, **k))[1]
    est.add_load_cell = lambda t, *a, **k: (fed.append(t), add_l(t, *a, **k))[1]
    age = []
    for t, kind, i in recording_events(r):
        if kind == 0:
            pipe.push_actuator(t, r.actuator_d[i], r.actuator_velocity[i])
        elif kind == 1:
            pipe.push_load_cell(t, r.load_cell_force[i])
        else:
            pipe.push_encoder(t, th[i], r.encoder_velocity[i], estimates=False)
            if pipe.accepted_t["encoder"] is not None:
                age.append(t - pipe.accepted_t["encoder"])
    pipe.flush()
    assert pipe.counts["encoder:held value found by the samples after the run"] > 0
    assert pipe.counts["load_cell:used"] > 0
    assert np.all(np.diff(fed) >= 0.0)
    assert max(age) < VehicleSettings().stale_timeout
