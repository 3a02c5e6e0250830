"""The member rate learned online on the load-cell corner, and the pin gap's lost motion.

SYNTHETIC data: the truths are this package's model with the member rate changed (or a
progressive bushing injected), which the nominal filter does not run; the rate regression reads
only the load cell, the encoder and the drive, and its answer is checked against the rate the
truth was made with.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from vertex_suspension.estimation.corner import EstimatorSettings
from vertex_suspension.estimation.member_rate import MemberRate, MemberRateSettings, member_deflection
from vertex_suspension.estimation.pipeline import PipelineSettings, run_recording
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.sim import robustness as R


def _learn(case: R.Case, config) -> MemberRate:
    """The regression over the whole recording, with the encoder's glitch-passed angle."""
    model = CornerModel(config.corner(case.corner))
    rec = R.recording(case)
    _, pipe = run_recording(model, rec, PipelineSettings(), log=True)
    passed = {float(t) for t, o in pipe.encoder_log if o != "rejected:glitch"}
    keep = np.array([float(t) in passed for t in rec.encoder_t])
    te, th = rec.encoder_t[keep], rec.encoder_theta[keep]
    d_in = np.interp(rec.load_cell_t + 0.05, rec.actuator_t, rec.actuator_d)
    v_in = np.interp(rec.load_cell_t + 0.05, rec.actuator_t, rec.actuator_velocity)
    mr = MemberRate(model)
    for t, f, d, v in zip(rec.load_cell_t, rec.load_cell_force, d_in, v_in):
        k = int(np.searchsorted(te, t, side="right")) - 1
        if k >= 0:
            mr.push(t, f, th[k], d, v)
    return mr


@pytest.mark.parametrize("truth, factor", [("clean", 1.0), ("bushing_rate-30%", 0.7), ("bushing_rate+30%", 1.3)])
@pytest.mark.parametrize("scenario", ["impulse", "sweep"])
def test_the_rate_of_the_truth_is_learned_from_one_impulse_or_sweep(config, truth, factor, scenario):
    mr = _learn(R.Case(truth, scenario, "fr"), config)
    u, su = mr.estimate()
    assert su < 0.05                                     # from the prior's 0.3
    assert abs(u - (1.0 / factor - 1.0)) <= 2.0 * su, (u, su)
    assert not mr.misfit


def test_a_progressive_member_is_rejected_as_not_linear(config):
    assert _learn(R.Case("compliance", "impulse", "fr"), config).misfit


def test_at_rest_the_prior_is_all_there_is(config):
    model = CornerModel(config.corner("fr"))
    mr = MemberRate(model)
    th, d = 0.3, 0.5
    for i in range(500):                                  # a force that moves by 20 N: not excited
        assert not mr.push(0.01 * i, 1000.0 + 10.0 * math.sin(i), th, d)
    assert mr.estimate() == (0.0, MemberRateSettings().prior_sigma)
    assert mr.points == 0 and not mr.misfit


def test_bad_input_is_rejected_and_counted(config):
    model = CornerModel(config.corner("fr"))
    mr = MemberRate(model)
    assert not mr.push(0.0, math.nan, 0.3, 0.5)
    assert not mr.push(0.0, 100.0, math.inf, 0.5)
    assert mr.rejected == 2
    with pytest.raises(ValueError, match="load cell"):
        MemberRate(CornerModel(config.corner("fl")))
    with pytest.raises(ValueError, match="prior_sigma"):
        MemberRateSettings(prior_sigma=0.0)
    assert np.isfinite(member_deflection(model, np.array([0.2, 0.4]), np.array([0.5, 0.5]))).all()


def test_learned_rate_restores_phi_on_a_softer_member(config):
    """The case that motivated it: FR, member 30 % softer, phi within 2 sigma 0-11 % for the
    nominal filter's posterior, 23 % in its frames (the nowcast to the message's stamp is less
    sure); the learned rate's correction in the frames brings it into the band over the valid part."""
    nominal = R.Honesty()
    learned = R.Honesty(member_rate=MemberRateSettings())
    before, after = R.run_case(R.Case("bushing_rate-30%", "sweep", "fr"), (nominal, learned))
    assert before.metrics["phi"]["coverage"] < 0.3
    assert after.metrics["phi"]["valid"] == 1.0
    assert after.metrics["phi"]["coverage"] >= 0.85
    assert after.metrics["phi"]["rmse"] < 0.3 * before.metrics["phi"]["rmse"]


# -- the pin gap's lost motion -------------------------------------------------------------------
def _pipeline(config, gap: float, backend: str | None = None, hold: float = 0.0):
    from vertex_suspension.estimation.pipeline import CornerPipeline
    return CornerPipeline(CornerModel(config.corner("fl")),
                          PipelineSettings(estimator=EstimatorSettings(pin_gap=gap, pin_gap_hold=hold)), backend)


def test_the_offset_opens_once_per_member_force_reversal(config):
    rec = R.recording(R.Case("clean", "impulse", "fl"))
    pipe = _pipeline(config, 0.002)
    est = pipe.estimator
    for t, d, v in zip(rec.actuator_t[:50], rec.actuator_d[:50], rec.actuator_velocity[:50]):
        pipe.push_actuator(t, d, v)
    for t, th in zip(rec.encoder_t[:40], rec.encoder_theta[:40]):
        pipe.push_encoder(t, th, None, estimates=False)
    p0 = float(est.ufilter.P[3, 3])
    assert not est.member_force(2000.0, 100.0)          # the first clear sign: no reversal yet
    assert not est.member_force(30.0, 10.0)             # inside the band: no sign
    assert not est.member_force(1500.0, 100.0)
    assert est.member_force(-1500.0, 100.0)             # reversed
    assert float(est.ufilter.P[3, 3]) == pytest.approx(p0 + 0.002**2 / 3.0)
    assert not est.member_force(-900.0, 100.0)
    assert est.ufilter.counts["pin gap: member force reversed, offset variance raised"] == 1
    off = _pipeline(config, 0.0).estimator
    assert not off.member_force(2000.0, 1.0) and not off.member_force(-2000.0, 1.0)


def test_a_reversal_counts_only_once_it_has_lasted(config):
    """The pin has two ends: a reversal undone within ``pin_gap_hold`` (an impulse's ringing)
    leaves the offset's variance alone; one whose every clear reading has the new sign for the
    hold raises it once."""
    rec = R.recording(R.Case("clean", "impulse", "fl"))
    pipe = _pipeline(config, 0.002, hold=0.5)
    est = pipe.estimator
    for t, d, v in zip(rec.actuator_t[:50], rec.actuator_d[:50], rec.actuator_velocity[:50]):
        pipe.push_actuator(t, d, v)
    for t, th in zip(rec.encoder_t[:40], rec.encoder_theta[:40]):
        pipe.push_encoder(t, th, None, estimates=False)
    p0 = float(est.ufilter.P[3, 3])
    t0 = float(est.t)

    def force(dt: float, f: float) -> bool:
        est.t = t0 + dt                                 # the filter time the reading is taken at
        return est.member_force(f, 100.0)
    assert not force(0.0, 2000.0)                       # the first clear sign
    assert not force(0.1, -1500.0)                      # reversed ...
    assert not force(0.4, -1500.0)                      # ... for less than the hold
    assert not force(0.5, 1500.0)                       # back: the pin is where it was
    assert not force(0.65, -30.0)                       # inside the band: no sign, no verdict
    assert not force(0.7, -1500.0)                      # reversed again, the hold starts again
    assert not force(1.1, -1500.0)
    assert float(est.ufilter.P[3, 3]) == p0
    assert force(1.2, -1500.0)                          # lasted 0.5 s: counted once
    assert float(est.ufilter.P[3, 3]) == pytest.approx(p0 + 0.002**2 / 3.0)
    assert not force(2.0, -1500.0)
    assert est.ufilter.counts["pin gap: member force reversed, offset variance raised"] == 1


@pytest.mark.slow
def test_the_pin_gap_is_the_same_on_both_backends(config):
    from vertex_suspension.estimation.backend import numba_available
    if not numba_available():
        pytest.skip("numba is not installed")
    rec = R.recording(R.Case("clean", "impulse", "fl"))
    out = {}
    for b in ("numpy", "numba"):
        pipe = _pipeline(config, 0.002, b)           # every reversal counts (hold 0): the raise exercised
        est = []
        from vertex_suspension.estimation.pipeline import ACTUATOR, LOAD_CELL, recording_events
        for t, kind, i in recording_events(rec, 3.0):
            if kind == ACTUATOR:
                pipe.push_actuator(t, rec.actuator_d[i], rec.actuator_velocity[i])
            elif kind != LOAD_CELL:
                est.extend(pipe.push_encoder(t, rec.encoder_theta[i], None))
        out[b] = (est, pipe.estimator.ufilter.counts["pin gap: member force reversed, offset variance raised"])
    (a, na), (b, nb) = out["numpy"], out["numba"]
    assert na == nb >= 2                                  # the impulse reverses the member force
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for q in ("phi", "see_force", "actuator_offset"):
            assert x.values[q] == pytest.approx(y.values[q], rel=1e-9, abs=1e-9)
            assert x.sigmas[q] == pytest.approx(y.sigmas[q], rel=1e-9, abs=1e-9)


# -- the learned rate in the rover's estimator (the node's and the replay's frames) ---------------
def test_a_load_cell_sample_waits_until_its_drive_length_is_known(config):
    """Causal: a sample at t_i goes into the regression only once a drive report at or after
    t_i + lag has come and the frame's time is past it, with the newest encoder sample at or
    before t_i that the glitch filter passed."""
    from vertex_suspension.estimation.corner import ActuatorInput
    from vertex_suspension.estimation.member_rate import LiveMemberRate
    lr = LiveMemberRate(CornerModel(config.corner("fr")), batch=1)
    act = ActuatorInput(0.05)
    pushed = []
    lr.rate.add_many = lambda f, th, d, v: pushed.extend(zip(f, th, d, v)) or len(f)
    released = [(0.98, 0.30, True), (0.99, 9.9, False), (1.00, 0.31, False)]   # the glitch's are not read
    act.push(1.00, 0.500, 0.0)
    assert not lr.rate.excited(0.9, 0.0)                  # the force was 0 N 0.1 s before: excited
    lr.load_cell(1.0, 2000.0)
    lr.update(1.04, act, released)
    assert pushed == [] and len(lr.pending) == 1          # t_i + lag = 1.05 is later than the frame
    lr.update(1.06, act, released)
    assert pushed == []                                   # ... and than the newest drive report
    act.push(1.06, 0.506, 0.1)
    lr.update(1.06, act, released)
    assert len(pushed) == 1 and not lr.pending
    f, th, d, v = pushed[0]
    assert (f, th) == (2000.0, 0.30)
    assert d == pytest.approx(0.5 + 0.006 * (0.05 / 0.06))   # the report interpolated at t_i + lag
    for k in range(600):                                  # bounded: the oldest waiting samples dropped
        lr.load_cell(2.0 + 0.001 * k, 1.0)
    assert len(lr.pending) == lr.pending_max and lr.dropped == 600 - lr.pending_max


@pytest.fixture(scope="module")
def softer_impulse():
    return R.recording(R.Case("bushing_rate-30%", "impulse", "fr"))


def test_a_batch_of_samples_is_the_same_regression_as_one_by_one(config):
    model = CornerModel(config.corner("fr"))
    rng = np.random.default_rng(3)
    f = rng.normal(-3000.0, 2000.0, 40)
    th = 0.25 + 1e-5 * f / 100.0 + rng.normal(0.0, 1e-4, 40)
    d = rng.normal(0.546, 1e-3, 40)
    v = rng.normal(0.0, 0.01, 40)
    one, many = MemberRate(model), MemberRate(model)
    for x in zip(f, th, d, v):
        assert one.add(*x)
    assert many.add_many(f[:25], th[:25], d[:25], v[:25]) == 25
    assert many.add_many(np.r_[f[25:], np.nan], np.r_[th[25:], 0.3], np.r_[d[25:], 0.5], np.r_[v[25:], 0.0]) == 15
    assert many.points == one.points == 40 and many.rejected == 1
    np.testing.assert_allclose(many._zz, one._zz, rtol=1e-12)
    np.testing.assert_allclose(many._zx, one._zx, rtol=1e-12)
    assert many.estimate() == pytest.approx(one.estimate(), rel=1e-9)


def test_the_frames_carry_the_rate_learned_from_the_recording(config, softer_impulse):
    """The rover estimator's learned rate (fed as the node is) ends where the whole-recording
    regression of the harness ends, on FR with the member 30 % softer: the same inputs, causally."""
    case = R.Case("bushing_rate-30%", "impulse", "fr")
    ref = _learn(case, config)
    settings = R.vehicle_settings(R.Honesty(member_rate=MemberRateSettings()), True)
    frames, ve = R.run_frames(config, "fr", softer_impulse, settings)
    live = ve._member_rate["fr"].rate
    u_l, s_l = live.estimate()
    u_r, s_r = ref.estimate()
    # the last 50 ms of load-cell samples wait for their drive length (causal) and the harness's
    # first excited sample may differ by the window's start: a few points
    assert abs(live.points - ref.points) <= 8, (live.points, ref.points)
    assert u_l == pytest.approx(u_r, abs=0.2 * s_r) and s_l == pytest.approx(s_r, rel=0.1)
    assert abs(u_l - (1.0 / 0.7 - 1.0)) <= 2.0 * s_l
    # the outputs are corrected by it: phi within 2 sigma over the frames after the impulse
    late = [f for f in frames if f.t > 4.0 and f.valid["phi"]]
    truth = R.physical_truth(case, softer_impulse, config)
    err = np.array([f.values["phi"] - np.interp(f.t, truth["t"], truth["phi"]) for f in late])
    sg = np.array([f.sigmas["phi"] for f in late])
    assert late and np.mean(np.abs(err) <= 2.0 * sg) >= 0.85


def test_a_misfit_member_makes_the_corner_invalid_in_the_frames_and_diagnostics(config, softer_impulse):
    """While the regression rejects the linear member, phi, the offset, the forces and the margins
    of that corner are not valid (the angle is), and /diagnostics says why."""
    from vertex_suspension.estimation.pipeline import ACTUATOR, LOAD_CELL, recording_events
    from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator
    rec = softer_impulse
    ve = VehicleEstimator(config, R.vehicle_settings(R.Honesty(member_rate=MemberRateSettings()), True),
                          corners=["fr", "fl"])
    assert set(ve._member_rate) == {"fr"}                  # only where a load cell measures the force
    fr = []
    for t, kind, i in recording_events(rec, 5.0):
        st = 10**18 + int(round(t * 1e9))
        if kind == ACTUATOR:
            ve.actuator(st, ["fr", "fl"], [rec.actuator_d[i]] * 2, [rec.actuator_velocity[i]] * 2)
        elif kind == LOAD_CELL:
            ve.load_cell("fr", st, rec.load_cell_force[i])
        else:
            fr = ve.swingarm(st, ["fr", "fl"], [rec.encoder_theta[i]] * 2)
    flags = {n_: v for f in fr[:3] for n_, v in zip(f.names, f.valid)}
    assert flags["fr/phi"] and flags["fr/actuator_offset"]
    assert ve._member_rate["fr"].rate.points > 20            # the impulse excited the regression
    ve._member_rate["fr"].rate.state = lambda: (0.0, 0.3, True)
    fr = ve.frames(st)
    flags = {n_: v for f in fr[:3] for n_, v in zip(f.names, f.valid)}
    assert flags["fr/theta"]
    for q in ("phi", "actuator_offset", "see_force", "actuator_force", "wheel_load", "actuator_margin"):
        assert not flags[f"fr/{q}"], q
        assert flags[f"fl/{q}"], q                            # the other corner is untouched
    h = ve.health(st)["fr"]
    assert h["level"] == "ERROR" and "not the linear spring" in h["message"]
    assert h["member rate misfit"] == "true"


def test_node_parameters_set_the_pin_gap_and_the_member_rate():
    from vertex_suspension.ros import node_params
    v = {**node_params.defaults(), "pin_gap": 0.003, "member_rate": True, "member_rate_prior_sigma": 0.2,
         "member_rate_misfit_force": 200.0}
    assert node_params.check(v) == ""
    _, settings, _ = node_params.build(v)
    assert settings.pipeline.estimator.pin_gap == 0.003
    assert settings.member_rate == MemberRateSettings(prior_sigma=0.2, misfit_force=200.0)
    _, off, _ = node_params.build({**v, "member_rate": False, "pin_gap": 0.0})
    assert off.member_rate is None and off.pipeline.estimator.pin_gap == 0.0
    assert "pin_gap" in node_params.check({"pin_gap": -0.001})
    assert "pin_gap" in node_params.check({"pin_gap": 0.5})
    assert "member_rate_prior_sigma" in node_params.check({"member_rate_prior_sigma": 0.0})
    assert "member_rate" in node_params.check({"member_rate": 1})
