"""The consider term and the model-gap monitor inside the live/replay estimator (SYNTHETIC).

The FR corner's recording comes from a truth whose load-cell member is 30 % softer than the
filter's model (data the filter did not make); the other corners are clean.
"""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.estimation.consider import ConsiderSettings, ConsiderTable
from vertex_suspension.estimation.monitor import MonitorSettings
from vertex_suspension.estimation.pipeline import PipelineSettings
from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator, VehicleSettings
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.ros import node_params
from vertex_suspension.sim.robustness import PERTURBATIONS
from vertex_suspension.sim.synthetic import SensorModel, impulse_scenario, record

from vehicle_feed import NAMES, feed  # noqa: E402


@pytest.fixture(scope="module")
def recs(config):
    out = {}
    for c in NAMES:
        p = config.corner(c)
        truth = CornerModel(PERTURBATIONS["bushing_rate-30%"](p) if c == "fr" else p)
        out[c] = record(truth, impulse_scenario(truth, theta_deg=15.0, magnitude=3000.0 if c == "fr" else 0.0,
                                                t0=2.0, t_end=6.0), SensorModel(glitches=False), seed=2)
    return out


def _run(ve, recs):
    frames_at = []
    for k in range(recs["fr"].encoder_t.size):
        frames_at.append(feed(ve, recs, k))
    return frames_at


def _entry(frames, topic, name):
    f = next(f for f in frames if f.topic == topic)
    i = f.names.index(name)
    return f.values[i], f.sigmas[i], f.valid[i]


@pytest.fixture(scope="module")
def runs(config, recs):
    on = VehicleSettings(pipeline=PipelineSettings(monitor=MonitorSettings()), consider=ConsiderSettings())
    a, b = VehicleEstimator(config), VehicleEstimator(config, on)
    return _run(a, recs), _run(b, recs), b


def test_off_by_default_and_the_layout_is_unchanged(runs):
    plain, _, _ = runs
    regime = next(f for f in plain[-1][1] if f.topic == "regime")
    assert regime.names == [f"{c}/regime" for c in NAMES]


def test_model_consistency_output_and_diagnostics(runs):
    _, honest, ve = runs
    st, frames = honest[-1]
    v, s, ok = _entry(frames, "regime", "fr/model_consistency")
    assert ok and np.isfinite(v) and s == 0.0
    h = ve.health(st)
    assert h["fr"]["model consistency"] == "ERROR" and h["fr"]["level"] == "ERROR"
    assert "inconsistent" in h["fr"]["message"] and "z_nis" in h["fr"]["message"]
    assert h["fl"]["model consistency"] == "OK" and h["fl"]["level"] == "OK"


def test_inconsistent_corner_is_degraded_the_others_are_not(runs):
    _, honest, _ = runs
    _, frames = honest[-1]
    for q in ("see_force", "actuator_force"):
        assert not _entry(frames, "forces", f"fr/{q}")[2]
        assert _entry(frames, "forces", f"fl/{q}")[2]
    assert not _entry(frames, "estimates", "fr/phi")[2]
    assert _entry(frames, "estimates", "fr/theta")[2]          # the angle is still measured
    assert not _entry(frames, "margins", "fr/actuator_margin")[2]


def test_consider_term_widens_the_sigmas_by_the_table(config, runs):
    plain, honest, _ = runs
    k = 150                                         # before the impulse: same filter, same state
    table = ConsiderTable.build(CornerModel(config.corner("fl")))
    th = _entry(plain[k][1], "estimates", "fl/theta")[0]
    c = table.at(th)
    for topic, q in (("estimates", "phi"), ("forces", "see_force"), ("estimates", "actuator_offset")):
        v0, s0, _ = _entry(plain[k][1], topic, f"fl/{q}")
        v1, s1, _ = _entry(honest[k][1], topic, f"fl/{q}")
        assert v1 == v0
        assert s1 == pytest.approx(np.hypot(s0, c[q]), rel=1e-9)
        assert c[q] > 0.0


def test_node_parameters_switch_them_on(config):
    v = {**node_params.defaults(), "model_monitor": True, "consider_parameters": True}
    assert node_params.check(v) == ""
    _, settings, _ = node_params.build(v)
    assert settings.pipeline.monitor is not None and settings.consider is not None
    assert "model_monitor" in node_params.check({"model_monitor": "yes"})


def test_consider_table_is_the_quasi_static_sensitivity(config):
    """One parameter by its one-sigma: the table is |q_qs(p + sigma) - q_qs(p)| at the angle."""
    from vertex_suspension.model.statics import quasi_static
    p = config.corner("fl")
    table = ConsiderTable.build(CornerModel(p), ConsiderSettings(parameters=("sea.bushing_rate",)))
    th = np.radians(20.0)
    soft = p.with_values(**{"sea.bushing_rate": 1.3 * p.sea.bushing_rate})
    a, b = quasi_static(CornerModel(p), np.array([th])), quasi_static(CornerModel(soft), np.array([th]))
    c = table.at(th)
    assert c["phi"] == pytest.approx(abs(b.phi[0] - a.phi[0]), rel=0.02)
    assert c["actuator_offset"] == pytest.approx(abs(b.d[0] - a.d[0]), rel=0.02)
    fr = ConsiderTable.build(CornerModel(config.corner("fr")))
    assert fr.at(th)["see_force"] == 0.0             # the load cell measures it
    with pytest.raises(ValueError, match="unknown parameter"):
        ConsiderTable.build(CornerModel(p), ConsiderSettings(parameters=("sea.flux_capacitor",)))
