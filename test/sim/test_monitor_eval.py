"""The monitor's rates from logged innovations (sim/monitor_eval.py) are the live monitor's.

SYNTHETIC: the FR corner's truth has a load-cell member 30 % softer than the filter's model
(data the filter did not make), so the live monitor raises ERROR on it.
"""
from __future__ import annotations

import math

import pytest

from vertex_suspension.estimation.corner import EstimatorSettings
from vertex_suspension.estimation.monitor import MonitorSettings
from vertex_suspension.estimation.pipeline import PipelineSettings, run_recording
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.sim import monitor_eval as M
from vertex_suspension.sim.robustness import PERTURBATIONS, Case
from vertex_suspension.sim.synthetic import SensorModel, impulse_scenario, record


@pytest.fixture(scope="module")
def soft(config):
    p = config.corner("fr")
    truth = CornerModel(PERTURBATIONS["bushing_rate-30%"](p))
    rec = record(truth, impulse_scenario(truth, theta_deg=15.0, magnitude=3000.0, t0=2.0, t_end=5.0),
                 SensorModel(), seed=4)
    return CornerModel(p), rec


@pytest.mark.parametrize("settings", [MonitorSettings(),
                                      MonitorSettings(cusum_streams=("load_cell",), cusum_h=6.0)])
def test_replay_of_the_logged_innovations_is_the_live_monitor(soft, settings):
    model, rec = soft
    _, pipe = run_recording(model, rec, PipelineSettings(monitor=settings, estimator=EstimatorSettings(pin_gap=0.002)))
    live = pipe.monitor
    log = M.innovation_log(Case("bushing_rate-30%", "impulse", "fr"), rec=rec, model=model)
    again = M.replay(log, settings)
    assert live.alarms >= 1
    assert again.alarms == live.alarms and again.first_alarm == live.first_alarm
    for name in live.streams:
        a, b = live.streams[name], again.streams[name]
        assert (b.z_nis, b.z_white, b.z_mean, b.level) == (a.z_nis, a.z_white, a.z_mean, a.level)
    assert math.isfinite(M.seconds_to_error(log, again)) and M.detected(log, again)
