"""The compiled output/margin kernels and the faster sigma points against their references."""
from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints

from vertex_suspension.model import fast
from vertex_suspension.model.dynamics import CornerModel, member_outputs
from vertex_suspension.estimation import fastoutputs
from vertex_suspension.estimation.margins import MarginSettings, margin_values
from vertex_suspension.estimation.ukf import sigma_points


@pytest.mark.parametrize("corner", ["fr", "fl"])
def test_kernel_equals_the_numpy_outputs_margins_and_regime(config, corner, rng):
    m = CornerModel(config.corner(corner))
    lo, hi = m.params.rover.swingarm_range
    n = 400
    theta = rng.uniform(lo, hi + 0.02, n)
    # both sides of the strap (phi = 0, where the SEE damping law switches) and past phi_max;
    # not exactly at phi = 0, where the switch is decided by the last ulp of delta
    phi = rng.uniform(-0.05, m.params.sea.phi_max + 0.02, n)
    phi = np.where(np.abs(phi) < 1e-6, 1e-6, phi)
    d = np.asarray(m.geometry.actuator_length(theta, phi)[0])
    X = np.column_stack([theta, rng.uniform(-3, 3, n), rng.uniform(-3000, 3000, n), np.zeros(n)])
    vdot = 0.013
    out = fastoutputs.evaluate(fast.pack(m.params), X, d, vdot, m.params.sea.actuator_force_rating,
                               MarginSettings().strap_tension_rating, lo)
    acc = m.acceleration(0.0, X[:, 0], X[:, 1], d, vdot, X[:, 2])
    k = m.snapshot(X[:, 0], X[:, 1], d, vdot, 0.0, X[:, 2])
    o = member_outputs(m, k, acc)
    ref = np.column_stack([X[:, 0], X[:, 1], o["phi"], o["phi_dot"], o["see_force"], o["go_force"],
                           o["actuator_force"], o["wheel_load"], X[:, 2], X[:, 3]])
    scale = np.maximum(1.0, np.abs(ref))
    assert np.max(np.abs(out[:, :10] - ref) / scale) < 1e-9
    with np.errstate(invalid="ignore"):
        mref = margin_values(m, X[:, 0], X[:, 1], d, vdot)
    np.testing.assert_array_equal(np.isnan(out[:, 10:15]), np.isnan(mref))
    ok = np.isfinite(mref)
    assert np.max(np.abs(out[:, 10:15][ok] - mref[ok]) / np.maximum(1.0, np.abs(mref[ok]))) < 1e-9
    np.testing.assert_array_equal(out[:, 15], m.regime(k))


def test_sigma_points_are_filterpys_bit_for_bit(rng):
    ref = MerweScaledSigmaPoints(4, 1.0, 2.0, 0.0)
    mine = sigma_points(4)
    for _ in range(500):
        a = rng.normal(size=(4, 4)) * rng.uniform(1e-6, 1e3, 4)
        P = a @ a.T + np.diag(rng.uniform(1e-12, 1.0, 4))
        P = 0.5 * (P + P.T)
        x = rng.normal(size=4)
        np.testing.assert_array_equal(mine.sigma_points(x, P), ref.sigma_points(x, P))
    with pytest.raises(np.linalg.LinAlgError):
        mine.sigma_points(np.zeros(4), -np.eye(4))
    with pytest.raises(ValueError):
        mine.sigma_points(np.zeros(4), np.full((4, 4), np.nan))


@pytest.mark.slow
def test_vehicle_estimator_fast_and_reference_paths_agree(config):
    from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator
    from vertex_suspension.sim.synthetic import SensorModel, impulse_scenario, record

    names = ["fr", "fl", "rr", "rl"]
    recs = {}
    for i, c in enumerate(names):
        m = CornerModel(config.corner(c))
        recs[c] = record(m, impulse_scenario(m, theta_deg=12.0, magnitude=3000.0 if c == "fr" else 0.0,
                                             t0=0.5, t_end=1.5), SensorModel(glitches=False), seed=i)
    outs = []
    for name in ("numba", "numpy"):
        ve = VehicleEstimator(config, backend=name)
        frames = []
        for k in range(recs["fr"].encoder_t.size):
            st = 10**18 + int(round(recs["fr"].encoder_t[k] * 1e9))
            ve.actuator(st, names, [recs[c].actuator_d[k] for c in names])
            ve.load_cell("fr", st, recs["fr"].load_cell_force[k])
            frames += ve.swingarm(st, names, [recs[c].encoder_theta[k] for c in names])
        outs.append((np.concatenate([f.values + f.sigmas for f in frames]),
                     [v for f in frames for v in f.valid], dict(ve.counts)))
    (a, va, ca), (b, vb, cb) = outs
    assert va == vb and ca == cb
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    ok = np.isfinite(a)
    assert np.max(np.abs(a[ok] - b[ok]) / np.maximum(1.0, np.abs(b[ok]))) < 1e-6
