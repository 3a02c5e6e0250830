"""The actuator channel's outlier gate and the stuck-channel detectors, on hand-built series
(not the generator's shapes): spikes and runs of two or three bad samples rejected, a real step
taken after it is confirmed, a held load cell and a held encoder (while the actuator moves)
reported in the health that /diagnostics publishes."""
from __future__ import annotations

import numpy as np

from vertex_suspension.estimation.glitch import CausalOutlierGate, HeldWhileDriven, StuckDetector
from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator
from vertex_suspension.model import units as u


def test_gate_rejects_spikes_and_runs_keeps_a_ramp():
    rng = np.random.default_rng(3)
    t = np.arange(600) * 0.01
    x = 0.5 + 0.01 * t + np.round(rng.normal(0, 2e-5, t.size) / (0.001 * u.IN)) * 0.001 * u.IN
    bad = np.zeros(t.size, bool)
    for k, ln in ((50, 1), (120, 2), (200, 3), (330, 1), (420, 3)):
        x[k:k + ln] += 0.25 * u.IN
        bad[k:k + ln] = True
    g = CausalOutlierGate(floor=0.02 * u.IN)
    rej = np.array([not g.accept(a, b) for a, b in zip(t, x)])
    assert rej[bad].all() and not rej[~bad].any()
    assert g.n_rejected == bad.sum() and g.n_rebased == 0


def test_gate_takes_a_real_step_after_confirming_it():
    t = np.arange(200) * 0.01
    x = np.where(t < 1.0, 0.50, 0.52)
    g = CausalOutlierGate(floor=0.02 * u.IN, confirm=4)
    acc = np.array([g.accept(a, b) for a, b in zip(t, x)])
    step = int(np.argmax(t >= 1.0))
    assert not acc[step:step + 4].any() and acc[step + 4:].all() and g.n_rebased == 1


def test_stuck_detectors():
    s = StuckDetector(0.1)
    for k in range(30):
        s.push(k * 0.01, 100.0)
    assert s.stuck_for > 0.1 and s.episodes == 1
    s.push(0.31, 101.0)
    assert s.stuck_for == 0.0
    h = HeldWhileDriven(after=0.5, drive=0.002)
    for k in range(100):                       # at rest: the encoder may hold one count for long
        h.push_actuator(k * 0.01, 0.5)
        h.push_encoder(k * 0.01, 0.2)
    assert h.stuck_for == 0.0
    for k in range(100, 200):                  # the actuator moves 5 mm, the encoder does not
        h.push_actuator(k * 0.01, 0.5 + 5e-5 * (k - 100))
        h.push_encoder(k * 0.01, 0.2)
    assert h.stuck_for >= 0.5 and h.episodes == 1


def test_a_stuck_load_cell_is_reported(config):
    from vertex_suspension.model.kinematics import Geometry
    ve = VehicleEstimator(config)
    names = ["fr", "fl", "rr", "rl"]
    d = [float(Geometry.from_params(config.corner(c)).actuator_length(0.26, 0.0)[0]) for c in names]
    t0 = 1_700_000_000 * 10**9
    for k in range(40):
        st = t0 + k * 10_000_000
        ve.actuator(st, names, d)
        ve.load_cell("fr", st, 1234.5)          # exactly the same value every sample
        ve.swingarm(st, names, [0.26 + 1e-4 * (k % 2)] * 4)
    h = ve.health(st)
    assert "load_cell stuck" in h["fr"]["message"] and h["fr"]["level"] in ("WARN", "ERROR")
    assert "load_cell stuck" not in h["fl"]["message"]


def _held_series(x: np.ndarray, every: int = 25, length: int = 11, start: int = 17) -> np.ndarray:
    """``x`` with values held: ``length`` samples repeating the one before, every ``every``."""
    x = x.copy()
    for k in range(start, x.size - 30, every):
        x[k:k + length] = x[k - 1]
    return x


def test_the_actuator_gate_rejects_held_values_while_the_drive_moves(config):
    """SYNTHETIC (a 30 s height sweep of the corner model, the drive's reports quantised to 0.001
    in): the drive's length held for 0.11 s, every 0.25 s. Held samples more than 3 sigma of the
    resolution off the uncorrupted report are rejected as held (measured 95.0 %, the misses where
    the drive turns and moves less than a step per sample), no good ones (0 %); without the
    held-value test the held values pass and the gate then refuses the true reports after each hold
    until its re-base (measured: 0 % and 21 %)."""
    from vertex_suspension.estimation.glitch import make_channel_guard
    from vertex_suspension.model.dynamics import CornerModel
    from vertex_suspension.sim.synthetic import SensorModel, record, sweep_scenario

    m = CornerModel(config.corner("fr"))
    r = record(m, sweep_scenario(m, cycles=1.0, period=30.0), SensorModel(glitches=False), seed=0)
    res = SensorModel().actuator_resolution
    x = _held_series(r.actuator_d)
    bad = np.abs(x - r.actuator_d) > 3.0 * res / np.sqrt(12.0)
    good = x == r.actuator_d
    rates = {}
    for held in (res, 0.0):
        g = make_channel_guard("actuator", held=held)
        rej = np.array([not g.accept(float(a), float(b)) for a, b in zip(r.actuator_t, x)])
        rates[held] = (rej[bad].mean(), rej[good].mean(), g.n_held)
    assert rates[res][0] >= 0.9 and rates[res][1] <= 0.008 and rates[res][2] > 0
    assert rates[0.0][2] == 0 and rates[0.0][0] < 0.1 and rates[0.0][1] > 0.1


def test_a_step_is_not_taken_for_a_held_value():
    """A real step of the drive's length and a rest on the new level: the repeats of the new level
    start off the line the gate had, so they are not held values; the step is taken after it is
    confirmed, as without the held-value test."""
    from vertex_suspension.estimation.glitch import make_channel_guard

    t = np.arange(200) * 0.01
    x = np.where(t < 1.0, 0.50 + 0.002 * t, 0.52)
    g = make_channel_guard("actuator")
    acc = np.array([g.accept(a, b) for a, b in zip(t, x)])
    step = int(np.argmax(t >= 1.0))
    assert not acc[step:step + 4].any() and acc[step + 4:].all() and g.n_rebased == 1 and g.n_held == 0


def test_held_load_cell_values_are_rejected_through_the_pipeline(config):
    """SYNTHETIC (an impulse on the FR corner, which has the load cell): the load cell's force held
    for 0.11 s, every 0.25 s. A bit-exact repeat of a noisy reading is a held value: rejected and
    counted (``load_cell:rejected:held value``), every repeat; the uncorrupted samples are used as
    without the holds. Off (``load_cell_repeat_held``): the repeats go to the filter."""
    from dataclasses import replace

    from vertex_suspension.estimation.pipeline import PipelineSettings, run_recording
    from vertex_suspension.model.dynamics import CornerModel
    from vertex_suspension.sim.synthetic import SensorModel, impulse_scenario, record

    m = CornerModel(config.corner("fr"))
    r = record(m, impulse_scenario(m, theta_deg=15.0, magnitude=6000.0, duration=0.12, t0=1.0, t_end=4.0),
               SensorModel(glitches=False), seed=2)
    x = _held_series(r.load_cell_force)
    held = x != r.load_cell_force
    _, pipe = run_recording(m, replace(r, load_cell_force=x), log=True)
    log = dict(pipe.load_cell_log)
    assert pipe.counts["load_cell:rejected:held value"] == held.sum()
    assert all(log[float(tt)] == "rejected:held value" for tt in r.load_cell_t[held])
    _, pipe0 = run_recording(m, r, log=True)
    used0 = {tt for tt, o in pipe0.load_cell_log if o == "used"}
    used = {tt for tt, o in pipe.load_cell_log if o == "used"}
    lost = [tt for tt in r.load_cell_t[~held] if tt in used0 and tt not in used]
    assert len(lost) <= 0.005 * (~held).sum()
    off = replace(PipelineSettings(), load_cell_repeat_held=False)
    _, pipe_off = run_recording(m, replace(r, load_cell_force=x), off, log=True)
    assert pipe_off.counts["load_cell:rejected:held value"] == 0
