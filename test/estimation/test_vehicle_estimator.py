"""The shared live/replay estimator: every message used or rejected with a reason."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator
from vertex_suspension.sim.synthetic import SensorModel, impulse_scenario, record

from vehicle_feed import NAMES, T0, feed  # noqa: E402


@pytest.fixture(scope="module")
def recs(config):
    out = {}
    for c in NAMES:
        m = CornerModel(config.corner(c))
        out[c] = record(m, impulse_scenario(m, theta_deg=12.0, magnitude=3000.0, t_end=2.0),
                        SensorModel(glitches=False), seed=1)
    return out


def _feed(ve, recs, k, t_shift=0):
    return feed(ve, recs, k, t_shift)[1]


def test_frames_every_message_with_every_corner(config, recs, backend):
    ve = VehicleEstimator(config, backend=backend)
    n = 150
    for k in range(n):
        frames = _feed(ve, recs, k)
        assert [f.topic for f in frames] == ["estimates", "forces", "margins", "regime", "vehicle"]
        assert all(f.stamp_ns == T0 + int(round(recs["fr"].encoder_t[k] * 1e9)) for f in frames)
    est = frames[0]
    assert len(est.names) == 4 * 6 and all(est.valid)
    theta = dict(zip(est.names, est.values))
    for c in NAMES:
        assert theta[f"{c}/theta"] == pytest.approx(recs[c].truth["theta"][n - 1], abs=np.radians(0.2))
    assert ve.counts["swingarm:used"] == 4 * n and ve.counts["actuator:used"] == 4 * n


def test_malformed_messages_are_rejected_and_counted(config, recs):
    ve = VehicleEstimator(config)
    for k in range(5):
        _feed(ve, recs, k)
    st = T0 + 10**8
    ve.swingarm(st, NAMES, [0.1, 0.2])                                  # mismatched lengths
    ve.swingarm(st + 1, ["fr", "xx"], [0.1, 0.2])                      # unknown name
    ve.swingarm(st + 2, ["fr"], [float("nan")])                        # non-finite
    ve.swingarm(st + 3, ["fr"], [float("inf")], [0.0])
    ve.swingarm(st - 5 * 10**7, ["fr"], [0.1])                         # 50 ms back: out of order
    ve.imu(st + 4, 0.0, 0.0, 0.0, 0.0)                                  # not a rotation
    c = ve.counts
    assert c["swingarm:rejected:mismatched array lengths"] == 1
    assert c["swingarm:rejected:unknown name"] == 1
    assert c["swingarm:rejected:non-finite"] == 2
    assert c["swingarm:rejected:stamp out of order"] == 1
    assert c["imu:rejected:invalid quaternion"] == 1


def test_time_jumping_backwards_resets(config, recs):
    ve = VehicleEstimator(config)
    for k in range(60):
        _feed(ve, recs, k)
    frames = _feed(ve, recs, 0)            # the bag loops: 0.6 s back
    assert ve.counts["reset:time jumped backwards"] == 1
    assert not any(frames[0].valid)        # nothing to say right after the reset
    for k in range(1, 40):
        frames = _feed(ve, recs, k)
    assert all(frames[0].valid)


def test_stale_actuator_invalidates_that_corner(config, recs, backend):
    ve = VehicleEstimator(config, backend=backend)
    for k in range(60):
        _feed(ve, recs, k)
    st = T0 + int(round(recs["fr"].encoder_t[59] * 1e9))
    for j in range(1, 40):                 # encoder keeps coming, actuator stops
        frames = ve.swingarm(st + j * 10**7, NAMES, [recs[c].encoder_theta[59] for c in NAMES])
    margins = frames[2]
    assert not any(margins.valid)
    health = ve.health(st + 39 * 10**7)
    assert health["fr"]["level"] == "ERROR" and "actuator data stale" in health["fr"]["message"]
