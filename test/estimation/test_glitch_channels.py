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
