"""The encoder's held-value gate on a truth the filter does not model: genuine repeated readings of
an arm held by a load while the drive moves must not be rejected as held values.

SYNTHETIC: the corner model with stick-slip friction injected (``sim.injected``, the reset-integrator
stiction at a high breakaway, 1500 N m: an independent mechanism, not in the filter's model),
recorded through the synthetic sensors without the generator's glitches, so every encoder sample
is genuine. The first 2 s of the slow height cycle: the drive starts to move while the stuck arm
stays, until the member's deflection breaks it away. The drive's witness (the drive, through the
nominal kinematics, has moved the arm more than a count) assumes the arm follows the drive; here it
does not.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from vertex_suspension.estimation.pipeline import PipelineSettings, encoder_rejected, run_recording
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.sim import injected
from vertex_suspension.sim.synthetic import SensorModel, record, sweep_scenario

#: the issue's bound on good samples rejected
GOOD_LOST_MAX = 0.005


@pytest.fixture(scope="module")
def stuck(fl):
    p = fl
    truth = CornerModel(p, extra=[injected.make("stiction", {"breakaway": 1500.0}, p)])
    sc = sweep_scenario(truth, cycles=2.0 / 30.0, period=30.0)
    rec = record(truth, sc, SensorModel(glitches=False), seed=17)
    return CornerModel(p), rec


def _lost(nominal, rec, settings):
    est, pipe = run_recording(nominal, rec, settings, log=True)
    return float(np.mean(encoder_rejected(pipe, rec.encoder_t))), pipe


def test_stuck_arm_readings_are_not_rejected_as_held(stuck):
    nominal, rec = stuck
    # the truth does hold the arm while the drive moves it, by more than a count through the kinematics
    tr = rec.truth
    g = nominal.geometry
    dd = float(np.asarray(g.actuator_length(tr["theta"][0] + 1e-4, 0.0)[0])
               - np.asarray(g.actuator_length(tr["theta"][0] - 1e-4, 0.0)[0])) / 2e-4
    w = tr["t"] <= 1.0
    assert abs(np.ptp(tr["d"][w]) / dd) > 3.0 * np.ptp(tr["theta"][w])
    lost, pipe = _lost(nominal, rec, PipelineSettings())
    assert lost <= GOOD_LOST_MAX, (lost, dict(pipe.counts))
    assert pipe.counts["encoder:rejected:held value"] == 0


def test_without_the_follow_check_the_drive_calls_the_stuck_arm_held(stuck):
    """The same data with the drive's witness as it was (no check that the arm was seen following
    the drive, no back-off): the test above can fail, and does on this truth."""
    nominal, rec = stuck
    lost, pipe = _lost(nominal, rec, replace(PipelineSettings(), held_drive_follow=0.0, held_drive_backoff=0.0))
    assert pipe.counts["encoder:held value found by the drive's motion"] >= 1
    assert lost > GOOD_LOST_MAX
