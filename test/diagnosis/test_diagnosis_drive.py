"""The drive channel and the drive's length errors. All data here are SYNTHETIC (simulated by
the physics core); the errors are injected in the recording (``sim.synthetic.record``: the
drive's reported length), a mechanism the candidates (maps on the modelled length) do not
share. The drive channel's model is the diagnosis' own lever balance: that it sits at the
noise on effect-free data shows only that it agrees with the simulator it shares the
kinematics with, not with a real drive."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.diagnosis import blindtest as B
from vertex_suspension.diagnosis import candidates as C
from vertex_suspension.diagnosis import generate as G
from vertex_suspension.diagnosis.data import hold_out_sweep_tail
from vertex_suspension.diagnosis.engine import library
from vertex_suspension.diagnosis.fit import FitState, assemble, covariance, lockstep_lm
from vertex_suspension.diagnosis.model import Evaluator, Item, Spec
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.sim import sensor_effects as SE
from vertex_suspension.sim.synthetic import SensorModel, record, sweep_scenario

SWEEP = G.Protocol(sweep_period=16.0, impulse_angles_deg=())


@pytest.fixture(scope="module")
def clean_sweep(fr):
    """An effect-free SYNTHETIC sweep (the generator draws its drive's power-cycle offset)."""
    return G.generate(fr, None, SWEEP, seed=5)


def _drive_block(ev: Evaluator, names=(), values=None) -> np.ndarray:
    pr = ev.problem(list(names))
    x = pr.null.copy()
    for k, v in (values or {}).items():
        x[pr.names.index(k)] = v
    blocks = assemble(ev, ev.evaluate([Item(pr, x, True, [])])[0])
    kinds = [k for k, _ in ev.blocks()]
    return np.concatenate([b for k, b in zip(kinds, blocks) if k == "drive"])


def test_actuator_errors_change_only_the_drive_stream(fr):
    m = CornerModel(fr.replace(load_cell=True))
    sc = sweep_scenario(m, 0.5, 8.0)
    clean = SensorModel(glitches=False)
    base = record(m, sc, clean, seed=3)
    bad = record(m, sc, SE.sensor_model([("actuator_scale", {"scale": 0.01}),
                                         ("actuator_offset", {"offset": 0.004})], clean), seed=3)
    for k in ("theta", "see_force", "d"):
        assert np.array_equal(base.truth[k], bad.truth[k])            # the physics is untouched
    assert np.array_equal(base.encoder_theta, bad.encoder_theta)
    assert np.array_equal(base.load_cell_force, bad.load_cell_force)
    lag = np.interp(base.actuator_t - clean.actuator_lag, base.truth["t"], base.truth["d"])
    want = 0.01 * lag + 0.004                                          # the gain acts on the length
    assert np.allclose(bad.actuator_d - base.actuator_d, want, atol=1.01 * clean.actuator_resolution)
    assert bad.meta["sensors"]["errors"] == {"actuator_offset_error": 0.004, "actuator_scale": 0.01}


def test_drive_channel_is_at_the_noise_on_effect_free_data_and_splits_with_the_sweep(fr, clean_sweep):
    import copy
    data = clean_sweep
    s = data.sweeps[0]
    assert s.drive is not None and np.isfinite(s.drive).all() and s.drive_sigma > 0
    ev = Evaluator(fr, data, library(["actuator_scale"]))
    assert [k for k, _ in ev.blocks()] == ["sweep", "drive"]
    z = _drive_block(ev)
    assert 0.1 < np.sqrt(np.mean(z**2)) < 1.0          # the power-cycle offset and lag profiled out
    # the nuisances are profiled: another power-cycle offset changes nothing, a longer lag
    # of the drive leaves the channel at the noise
    s2 = copy.deepcopy(s)
    s2.drive = s2.drive + 0.003
    from vertex_suspension.diagnosis.data import Dataset
    z2 = _drive_block(Evaluator(fr, Dataset([s2], []), library(["actuator_scale"])))
    assert np.allclose(z2, z, atol=1e-6)
    slow = G.generate(fr, None, SWEEP, seed=5, sensors=SensorModel(actuator_lag=0.15))
    z3 = _drive_block(Evaluator(fr, slow, library(["actuator_scale"])))
    assert np.sqrt(np.mean(z3**2)) < 1.0
    tr, ho, note = hold_out_sweep_tail(data, Dataset())
    assert note and tr.sweeps[0].drive.size + ho.sweeps[0].drive.size == s.n


def test_actuator_offset_is_not_identifiable(fr, clean_sweep):
    """A persistent offset of the drive adds to the power-cycle offset of every recording; the
    drive channel profiles that out, so the injected offset leaves the residual unchanged (to
    the drive's resolution) and its candidate's Jacobian column is zero. Hence neither a
    library candidate nor a blind-test draw."""
    z0 = _drive_block(Evaluator(fr, clean_sweep, library([])))
    data = G.generate(fr, ("actuator_offset", {"offset": 0.008}), SWEEP, seed=5)
    ev = Evaluator(fr, data, {**library([]), "actuator_offset": Spec.of("actuator_offset", C.ActuatorOffset)})
    z1 = _drive_block(ev)
    sig = ev.sweeps[0]["drive"]["sigma"]
    assert np.max(np.abs(z1 - z0)) * sig < 1.01 * SensorModel().actuator_resolution
    col = _drive_block(ev, ["actuator_offset"], {"actuator_offset.offset": 0.005}) - z1
    assert np.max(np.abs(col)) < 1e-8
    assert "actuator_offset" not in C.CANDIDATES and "actuator_offset" not in B.all_effects()
    assert "actuator_scale" in C.CANDIDATES and "actuator_scale" in B.all_effects()


def test_actuator_scale_is_found_and_covered_by_its_sigma_and_not_taken_for_the_encoder(fr):
    """The drive channel alone cannot tell an actuator scale error from an encoder scale error
    (their columns there are collinear, cosine < -0.99): the force channel, which the encoder
    error also moves, separates them. The candidate's map is a gain on the modelled length; the
    recording scales the lagged length before the power-cycle offset and the resolution."""
    truth = -0.006
    data = G.generate(fr, ("actuator_scale", {"scale": truth}), SWEEP, seed=8)
    names = ["actuator_scale", "encoder_scale"]
    ev = Evaluator(fr, data, library(names))
    z = _drive_block(ev)
    assert np.sqrt(np.mean(z**2)) > 3.0                # a gap the drive channel shows
    ca = _drive_block(ev, ["actuator_scale"], {"actuator_scale.scale": 1e-3}) - z
    ce = _drive_block(ev, ["encoder_scale"], {"encoder_scale.scale": 1e-3}) - z
    assert np.dot(ca, ce) / np.linalg.norm(ca) / np.linalg.norm(ce) < -0.99
    states = []
    for n in names:
        pr = ev.problem([n])
        states.append(FitState(pr, pr.null.copy(), np.ones(pr.lo.size, bool)))
    p0 = ev.problem([])
    base = FitState(p0, p0.null.copy(), np.ones(0, bool))
    lockstep_lm(ev, states + [base], max_iter=10)
    act, enc = states
    assert act.cost < 0.1 * base.cost                   # the actuator candidate removes the gap ...
    assert enc.cost > 3.0 * act.cost                    # ... the encoder's cannot without the force
    i = act.problem.names.index("actuator_scale.scale")
    sd = float(np.sqrt(covariance(act)[i, i]))
    assert abs(act.x[i] - truth) <= 2.0 * sd and sd < 0.1 * abs(truth)


def test_an_encoder_scale_error_is_not_fitted_by_the_actuator_scale(fr):
    data = G.generate(fr, ("encoder_scale", {"scale": 0.02}), SWEEP, seed=9)
    names = ["actuator_scale", "encoder_scale"]
    ev = Evaluator(fr, data, library(names))
    states = []
    for n in names:
        pr = ev.problem([n])
        states.append(FitState(pr, pr.null.copy(), np.ones(pr.lo.size, bool)))
    lockstep_lm(ev, states, max_iter=10)
    act, enc = states
    assert enc.cost < 0.2 * act.cost


@pytest.mark.parametrize("name", ["actuator_scale"])
def test_blind_test_signature_of_a_drive_error_has_no_region(fr, clean_sweep, name):
    """The drive channel has no "where" regions: a drive error is not scored there (None)."""
    ev = Evaluator(fr, clean_sweep, library([]))
    assert not np.any(B.signature(ev, name, {"scale": 0.01}))


def test_a_pin_clearance_is_not_taken_for_an_actuator_scale_error(fr):
    """A gap in the actuator pin (the injected backlash) moves the drive's length by the gap
    where the member force changes sign: the drive channel profiles that step out as the
    drive path's lost motion, so the actuator scale candidate does not fit it (without the
    step it fitted 0.063, beyond the plausible range, and was named in a blind-test trial)."""
    data = G.generate(fr, ("backlash", {"gap": 0.0054}), SWEEP, seed=12)
    ev = Evaluator(fr, data, library(["actuator_scale"]))
    pr = ev.problem(["actuator_scale"])
    st = FitState(pr, pr.null.copy(), np.ones(1, bool))
    lockstep_lm(ev, [st], max_iter=10)
    sd = float(np.sqrt(covariance(st)[0, 0]))
    assert abs(st.x[0]) < max(2.0 * sd, 1e-3)


def test_a_load_cell_time_skew_is_taken_up_in_the_drive_channel(fr):
    """A late-stamped load cell makes the drive channel, which predicts the length from the
    logged force, see the force of another time; the time-skew candidate gives the force at the
    block's time (first order), so at the truth it removes most of that misfit."""
    data = G.generate(fr, ("time_skew", {"delay": 0.5}), G.Protocol(sweep_period=32.0, impulse_angles_deg=()),
                      seed=4)
    ev = Evaluator(fr, data, library(["time_skew"]))
    z0 = _drive_block(ev)
    z1 = _drive_block(ev, ["time_skew"], {"time_skew.delay": 0.5})
    rms0, rms1 = np.sqrt(np.mean(z0**2)), np.sqrt(np.mean(z1**2))
    assert rms0 > 2.0 and rms1 < 0.5 * rms0
