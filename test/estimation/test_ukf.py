"""The hardened UKF: analytic Kalman filter oracle, gating, covariance hygiene, recovery; each
on both backends of its steps."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.stats import chi2

from vertex_suspension.estimation.ukf import OK, UnscentedFilter

#: a gate that a consistent sample fails with probability 1e-12 per step (the filter has no ungated update)
WIDE = 1.0 - 1e-12


def _linear_corner(dt=0.01, k=4.0e5, m=80.0, c=900.0):
    """A linear spring-mass corner (rotational): theta'' = -(k theta + c theta') / m + w."""
    a = np.array([[0.0, 1.0], [-k / m, -c / m]])
    return expm(a * dt)


def test_matches_the_analytic_kalman_filter_on_a_linear_corner(rng, backend):
    F = _linear_corner()
    H = np.array([[1.0, 0.0]])
    Q = np.diag([1e-9, 4e-6])
    R = np.array([[(2 * np.pi / 8192) ** 2 / 12]])
    x0, P0 = np.array([0.01, 0.0]), np.diag([1e-4, 1e-3])
    ukf = UnscentedFilter(2, lambda s, dt: s @ F.T, x0, P0, Q, gate=WIDE, backend=backend)
    x, P = x0.copy(), P0.copy()
    truth = rng.multivariate_normal(x0, P0)          # drawn from the prior: the oracle's own assumptions
    for _ in range(300):
        truth = F @ truth + rng.multivariate_normal([0, 0], Q)
        z = H @ truth + rng.normal(0, np.sqrt(R[0, 0]), 1)
        # analytic KF
        x, P = F @ x, F @ P @ F.T + Q
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        x, P = x + K @ (z - H @ x), (np.eye(2) - K @ H) @ P
        # UKF
        ukf.predict(0.01)
        assert ukf.update_with(z, R, lambda s: s @ H.T).accepted
        np.testing.assert_allclose(ukf.x, x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(ukf.P, P, rtol=1e-8, atol=1e-15)


def test_gate_rejects_and_counts_an_outlier(backend):
    ukf = UnscentedFilter(1, lambda s, dt: s, np.array([0.0]), np.eye(1) * 1e-4, np.eye(1) * 1e-8, gate=0.999,
                          backend=backend)
    ukf.predict(0.01)
    res = ukf.update_with(np.array([1.0]), np.eye(1) * 1e-4, lambda s: s)   # 70 sigma away
    assert not res.accepted and res.nis > chi2.ppf(0.999, 1)
    assert ukf.counts["rejected:innovation gate"] == 1
    assert ukf.x[0] == 0.0
    ok = ukf.update_with(np.array([0.005]), np.eye(1) * 1e-4, lambda s: s)
    assert ok.accepted


def test_nan_from_the_process_model_reinitialises_instead_of_propagating(backend):
    ukf = UnscentedFilter(2, lambda s, dt: s * np.nan, np.array([1.0, 2.0]), np.eye(2), np.eye(2) * 1e-6,
                          backend=backend)
    assert not ukf.predict(0.01)
    assert np.all(np.isfinite(ukf.x)) and np.allclose(ukf.x, [1.0, 2.0])
    assert any(k.startswith("reinit") for k in ukf.counts)
    res = ukf.update_with(np.array([np.nan]), np.eye(1), lambda s: s[:, :1])
    assert not res.accepted and ukf.counts["rejected:non-finite measurement"] == 1


def test_covariance_stays_symmetric_positive_definite(rng, backend):
    F = _linear_corner()
    ukf = UnscentedFilter(2, lambda s, dt: s @ F.T, np.zeros(2), np.diag([1e-2, 1.0]), np.diag([1e-12, 1e-9]),
                          gate=WIDE, backend=backend)
    for _ in range(500):
        ukf.predict(0.01)
        ukf.update_with(rng.normal(0, 1e-6, 1), np.eye(1) * 1e-12, lambda s: s[:, :1])
        assert np.allclose(ukf.P, ukf.P.T, atol=0)
        np.linalg.cholesky(ukf.P)


def test_fast_sigma_points_equal_filterpys(rng):
    from filterpy.kalman import MerweScaledSigmaPoints

    from vertex_suspension.estimation.ukf import sigma_points
    a = rng.normal(size=(4, 4))
    P = a @ a.T + 4 * np.eye(4)
    x = rng.normal(size=4)
    ref = MerweScaledSigmaPoints(4, alpha=1.0, beta=2.0, kappa=0.0)
    np.testing.assert_allclose(sigma_points(4).sigma_points(x, P), ref.sigma_points(x, P), rtol=1e-12, atol=1e-12)


def test_no_public_method_takes_a_sample_past_the_gate(config, backend):
    """A corner's filter: a 1000 rad encoder sample is rejected and counted by every update
    there is (filterpy's ungated update, batch_filter and rts_smoother do not exist), a
    compiled step that reports an acceptance past the gate is overruled, and a filter
    without a gate cannot be built."""
    from vertex_suspension.estimation.corner import CornerEstimator
    from vertex_suspension.estimation.ukf import GATED
    from vertex_suspension.model.dynamics import CornerModel
    from vertex_suspension.model.kinematics import Geometry

    p = config.corner("fl")
    est = CornerEstimator(CornerModel(p), backend=backend)
    d = float(Geometry.from_params(p).actuator_length(0.26, 0.0)[0])
    for k in range(5):
        est.add_actuator(0.01 * k, d, 0.0)
        assert est.add_encoder(0.01 * k, 0.26)
    f = est.ufilter
    for name in ("update", "batch_filter", "rts_smoother"):
        assert not hasattr(f, name)
    x = f.x.copy()
    R = np.eye(1) * 1e-6
    results = [f.update_with(np.array([1000.0]), R, lambda X: X[:, :1]), f.update_states(np.array([1000.0]), R, 1),
               f.update_states(np.array([1000.0]), R, 1, recover=True)]

    # a kernel that claims the sample was taken (status OK) with its NIS past the gate
    def lying_kernel(sigmas_f, x, P, Wm, Wc, c, thr, fthr, frozen, fidx, z, R):
        return OK, 2.0 * thr, x + 1.0, P, sigmas_f, np.zeros(4 + 1 + 2)
    results.append(f.update_by(lying_kernel, np.array([1000.0]), R))
    assert all(not r.accepted and r.reason == "innovation gate" for r in results)
    np.testing.assert_array_equal(f.x, x)
    assert not est.add_encoder(0.05, 1000.0)
    assert f.counts["rejected:innovation gate"] == 5 and f.counts["gate recovery: covariance inflated"] == 0
    assert GATED != OK
    for gate in (1.0, 0.0, 1.5):
        with pytest.raises(ValueError):
            UnscentedFilter(1, lambda s, dt: s, np.zeros(1), np.eye(1), np.eye(1), gate=gate, backend=backend)
