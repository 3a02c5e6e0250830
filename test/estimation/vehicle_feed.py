"""Test helpers of the estimation tests: SYNTHETIC recordings fed into a vehicle estimator."""
from __future__ import annotations

import numpy as np

from vertex_suspension.sim.synthetic import SensorModel, impulse_scenario

NAMES = ["fr", "fl", "rr", "rl"]
T0 = 1_700_000_000 * 10**9


def feed(ve, recs, k: int, t_shift: int = 0):
    """Sample ``k`` of every corner (actuator, the FR load cell, a level IMU, then the encoder)
    into ``ve`` as the node would; returns (stamp, frames of the swingarm message)."""
    st = T0 + int(round(recs["fr"].encoder_t[k] * 1e9)) + t_shift
    ve.actuator(st, NAMES, [recs[c].actuator_d[k] for c in NAMES], [recs[c].actuator_velocity[k] for c in NAMES])
    # the load cell at its own time: the encoder stream carries extra spurious samples, so its
    # index k is not the load cell's (the learned member rate needs the cell's stamps)
    ve.load_cell("fr", T0 + int(round(recs["fr"].load_cell_t[k] * 1e9)) + t_shift, recs["fr"].load_cell_force[k])
    ve.imu(st, 0.0, 0.0, 0.0, 1.0)
    return st, ve.swingarm(st, NAMES, [recs[c].encoder_theta[k] for c in NAMES])


def offset_impulse_runs(model):
    """Three impulse runs (5, 15, 25 deg; 4000, 5000, 3000 N m) whose drive carries a power-cycle
    offset drawn from the sensor model's distribution: (scenario, sensors, offset, seed) each."""
    out = []
    for i, (theta, mag) in enumerate(((5.0, 4000.0), (15.0, 5000.0), (25.0, 3000.0))):
        sc = impulse_scenario(model, theta_deg=theta, magnitude=mag, duration=0.15, t0=1.0, t_end=4.0)
        offset = float(np.random.default_rng(100 + i).normal(0.0, SensorModel().actuator_offset_sigma))
        out.append((sc, SensorModel(actuator_offset=offset), offset, 10 + i))
    return out
