"""The compiled filter steps (:mod:`vertex_suspension.estimation.fastukf`) against the numpy
reference they replace, on the same inputs: sigma points, predictions, updates (gated, frozen,
two-dimensional), the corner's fused step, posterior outputs and the nowcast frames; and the
failures (NaN, a covariance that is not positive definite, an unreachable actuator length) that
must be detected, counted and recovered from by re-initialisation, never propagated."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints

from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.estimation import fastukf as fk
from vertex_suspension.estimation import frames
from vertex_suspension.estimation.corner import CornerEstimator, EstimatorSettings, NumpyCorner
from vertex_suspension.estimation.margins import MarginSettings, margin_limits
from vertex_suspension.estimation.pipeline import (ACTUATOR, LOAD_CELL, CornerPipeline, PipelineSettings,
                                                   recording_events)
from vertex_suspension.estimation.ukf import UnscentedFilter
from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator
from vertex_suspension.sim.synthetic import SensorModel, impulse_scenario, record, sweep_scenario

ROOT = Path(__file__).resolve().parents[2]
ATTRS = ("x", "P", "sigmas_f", "x_prior", "P_prior", "x_post", "P_post", "K", "y", "S", "SI")


def _agree(a, b, rtol, scale=0.0):
    """|a - b| <= rtol (|b| + scale) elementwise (scale: the quantity's natural magnitude, for
    entries that come out of a cancellation), NaN where the other is NaN."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    scale = np.broadcast_to(np.asarray(scale, float), b.shape)
    ok = np.isfinite(b)
    err = np.abs(a[ok] - b[ok])
    bound = rtol * (np.abs(b[ok]) + scale[ok])
    assert np.all(err <= bound), float(np.max(err / np.maximum(np.abs(b[ok]) + scale[ok], 1e-300)))


def _scales(f) -> dict[str, np.ndarray]:
    """The natural magnitude of each filter attribute, from the (reference) filter's own P, S."""
    sd = np.sqrt(np.abs(np.diag(f.P)))
    s_z = np.sqrt(np.abs(np.diag(np.atleast_2d(f.S))))
    return {"x": sd, "x_prior": sd, "x_post": sd, "P": np.outer(sd, sd), "P_prior": np.outer(sd, sd),
            "P_post": np.outer(sd, sd), "sigmas_f": np.abs(f.x) + 3 * sd,
            "K": np.outer(sd, 1.0 / np.maximum(s_z, 1e-300)), "y": s_z, "S": np.outer(s_z, s_z),
            "SI": 1.0 / np.maximum(np.outer(s_z, s_z), 1e-300)}


def _attrs_agree(fast, ref, rtol):
    sc = _scales(ref)
    for name in ATTRS:
        _agree(getattr(fast, name), getattr(ref, name), rtol, sc[name])


def _random_pd(rng, n=4):
    a = rng.normal(size=(n, n)) * rng.uniform(1e-4, 1e2, n)
    P = a @ a.T + np.diag(rng.uniform(1e-10, 1.0, n))
    return 0.5 * (P + P.T)


# ---------------------------------------------------------------------------------------------
# generic kernels
# ---------------------------------------------------------------------------------------------
def test_sigma_points_equal_filterpys_and_report_bad_covariances(rng):
    ref = MerweScaledSigmaPoints(4, 1.0, 2.0, 0.0)
    for _ in range(300):
        P = _random_pd(rng)
        x = rng.normal(size=4)
        st, sig = fk.sigma_points(x, P, 4.0)
        assert st == fk.OK
        _agree(sig, ref.sigma_points(x, P), 1e-13, np.abs(x) + 2 * np.sqrt(np.diag(P)))
    assert fk.sigma_points(np.zeros(4), -np.eye(4), 4.0)[0] == fk.SIGMA_NOT_PD
    assert fk.sigma_points(np.zeros(4), np.full((4, 4), np.nan), 4.0)[0] == fk.SIGMA_NONFINITE
    semi = np.diag([1.0, 1.0, 0.0, 1.0])
    assert fk.sigma_points(np.zeros(4), semi, 4.0)[0] == fk.SIGMA_NOT_PD


def _filters(n, fx, x0, P0, Q, **kw):
    fast = UnscentedFilter(n, fx, x0, P0, Q, backend="numba", **kw)
    ref = UnscentedFilter(n, fx, x0, P0, Q, backend="numpy", **kw)
    assert (fast.backend, ref.backend) == ("numba", "numpy")
    return fast, ref


def test_linear_filter_steps_equal_the_reference(rng):
    """A random linear model (exact for the unscented transform), two-dimensional and gated
    updates, frozen states and freeze_above included: every filterpy attribute agrees."""
    n = 4
    # a stable system (an unstable one amplifies any rounding difference, the reference's own too)
    U, _ = np.linalg.qr(rng.normal(size=(n, n)))
    F = U @ np.diag([0.99, 0.97, 0.95, 0.9]) @ U.T
    Q = np.diag([1e-6, 1e-4, 1e-3, 1e-8])
    fast, ref = _filters(n, lambda s, dt: s @ F.T, np.zeros(n), np.eye(n) * 0.1, Q)
    H2 = lambda X: X[:, :2]  # noqa: E731
    truth = np.zeros(n)
    for k in range(300):
        truth = F @ truth + rng.normal(0, np.sqrt(np.diag(Q)))
        assert fast.predict(0.01) and ref.predict(0.01)
        m = 1 + k % 2
        R = np.diag([1e-4, 4e-4][:m])
        z = truth[:m] + rng.normal(0, 1e-2, m) + (0.5 if k % 37 == 5 else 0.0)     # now and then gated
        frozen = (3,) if k % 5 == 0 else ()
        surprise = (3.0, (2,)) if k % 3 == 0 else None
        if k % 4 == 0:       # the generic update with a measurement function
            a = fast.update_with(z, R, H2 if m == 2 else (lambda X: X[:, :1]), frozen=frozen, freeze_above=surprise)
            b = ref.update_with(z, R, H2 if m == 2 else (lambda X: X[:, :1]), frozen=frozen, freeze_above=surprise)
        else:
            a = fast.update_states(z, R, m, frozen=frozen, freeze_above=surprise)
            b = ref.update_states(z, R, m, frozen=frozen, freeze_above=surprise)
        assert a.accepted == b.accepted and a.reason == b.reason
        assert a.nis == pytest.approx(b.nis, rel=1e-9, abs=1e-9)          # chi-square: scale 1
        _attrs_agree(fast, ref, 1e-9)
    assert fast.counts == ref.counts
    assert fast.counts["rejected:innovation gate"] > 0 and fast.counts["accepted"] > 200


def test_failures_are_counted_and_recovered_like_the_reference():
    """NaN from the process model, a process noise that makes P indefinite (repaired), a NaN Q
    (re-initialised), a singular innovation covariance, NaN measurements: the same counts,
    reasons and state as the reference, and nothing non-finite left in the filter."""
    x0, P0 = np.array([1.0, 2.0]), np.eye(2)
    for fx, Q, expect in [
        (lambda s, dt: s * np.nan, None, "reinit:process model returned non-finite values"),
        (lambda s, dt: s, np.diag([-5.0, 1e-6]), "repaired covariance"),
        (lambda s, dt: s, np.diag([np.nan, 1e-6]), "reinit:non-finite state or covariance"),
    ]:
        fast, ref = _filters(2, fx, x0, P0, np.eye(2) * 1e-6)
        ok = [f.predict(0.01, Q=Q) for f in (fast, ref)]
        assert ok[0] == ok[1]
        assert fast.counts == ref.counts and fast.counts[expect] == 1
        for name in ("x", "P", "sigmas_f", "x_prior", "P_prior"):
            np.testing.assert_allclose(getattr(fast, name), getattr(ref, name), rtol=1e-12, atol=1e-15)
            assert np.all(np.isfinite(getattr(fast, name)))
        np.linalg.cholesky(fast.P)
    fast, ref = _filters(2, lambda s, dt: s, x0, P0, np.eye(2) * 1e-6)
    for f in (fast, ref):
        f.predict(0.01)
        r1 = f.update_with(np.array([1.0]), np.array([[-10.0]]), lambda X: X[:, :1])
        r2 = f.update_with(np.array([1.0]), np.eye(1), lambda X: X[:, :1] * np.nan)
        r3 = f.update_states(np.array([np.nan]), np.eye(1), 1)
        assert (r1.reason, r2.reason, r3.reason) == ("singular innovation covariance",
                                                     "measurement model non-finite", "non-finite measurement")
    assert fast.counts == ref.counts
    np.testing.assert_array_equal(fast.x, ref.x)


def test_a_covariance_that_is_not_positive_definite_is_never_propagated():
    fast, ref = _filters(2, lambda s, dt: s, np.array([1.0, 2.0]), np.eye(2), np.eye(2) * 1e-6)
    for f in (fast, ref):
        f.P = np.array([[1.0, 2.0], [2.0, 1.0]])          # indefinite, set from outside
        assert not f.predict(0.01)
        np.testing.assert_array_equal(f.x, [1.0, 2.0])
        np.testing.assert_array_equal(f.P, np.eye(2))
        f.P = np.full((2, 2), np.nan)
        with pytest.raises(ValueError):                   # the reference's sigma points raise too
            f.predict(0.01)
    assert fast.counts == ref.counts
    assert fast.counts["reinit:sigma points: covariance not positive definite"] == 1


# ---------------------------------------------------------------------------------------------
# the corner filter
# ---------------------------------------------------------------------------------------------
def _recording(config, corner, kind="impulse", seed=3, **kw):
    m = CornerModel(config.corner(corner))
    sc = (impulse_scenario(m, theta_deg=12.0, magnitude=kw.pop("magnitude", 4000.0), t0=0.5, t_end=kw.pop("t_end", 3.0))
          if kind == "impulse" else sweep_scenario(m, cycles=0.5, period=8.0))
    return m, record(m, sc, SensorModel(**kw), seed=seed)


def _run_pipeline(model, rec, fast_on, settings=None, velocity=False):
    pipe = CornerPipeline(model, PipelineSettings(estimator=settings) if settings else None,
                          backend="numba" if fast_on else "numpy")
    assert pipe.estimator.backend.name == ("numba" if fast_on else "numpy")
    out, states = [], []
    for t, kind, i in recording_events(rec):
        if kind == ACTUATOR:
            pipe.push_actuator(t, rec.actuator_d[i], rec.actuator_velocity[i])
        elif kind == LOAD_CELL:
            pipe.push_load_cell(t, rec.load_cell_force[i])
        else:
            out += pipe.push_encoder(t, rec.encoder_theta[i], rec.encoder_velocity[i] if velocity else None)
            f = pipe.estimator.ufilter
            states.append({name: np.array(getattr(f, name), float) for name in ATTRS})
    out += pipe.flush()
    return out, states, pipe


@pytest.mark.parametrize("corner", ["fr", "fl"])
def test_corner_filter_equals_the_numpy_reference(config, corner):
    """A whole obstacle-impulse recording (glitches, a dropout, the FR load cell): every
    estimate, one-sigma, regime and NIS, every filter attribute after every sample, and every
    count agree with the numpy reference."""
    model, rec = _recording(config, corner, dropouts=((1.5, 0.3),))
    a, sa, pa = _run_pipeline(model, rec, True)
    b, sb, pb = _run_pipeline(model, rec, False)
    assert pa.counts == pb.counts
    assert pa.estimator.ufilter.counts == pb.estimator.ufilter.counts
    assert pa.estimator.ufilter.counts["impulse detected: process noise raised"] > 0
    assert len(a) == len(b) > 200
    for ea, eb in zip(a, b):
        assert ea.t == eb.t and ea.regime == eb.regime and ea.valid == eb.valid
        sig = np.array(list(eb.sigmas.values()))
        _agree(list(ea.values.values()), list(eb.values.values()), 1e-9, sig)
        _agree(list(ea.sigmas.values()), list(eb.sigmas.values()), 1e-7, 1e-9 * np.abs(list(eb.values.values())))
        assert ea.nis == pytest.approx(eb.nis, rel=1e-7, abs=1e-9, nan_ok=True)
    for xa, xb in zip(sa, sb):
        sc = _scales_of(xb)
        for name in ATTRS:
            _agree(xa[name], xb[name], 1e-8, sc[name])


def _scales_of(state: dict) -> dict:
    class _F:
        pass
    f = _F()
    f.P, f.S, f.x = state["P"], state["S"], state["x"]
    return _scales(f)


def test_gate_recovery_and_velocity_channel_agree(config):
    """Lock-out recovery (a torque far beyond the model) and the two-dimensional encoder update."""
    model, rec = _recording(config, "fl", magnitude=9000.0, glitches=False)
    settings = EstimatorSettings(use_velocity=True)
    a, _, pa = _run_pipeline(model, rec, True, settings, velocity=True)
    b, _, pb = _run_pipeline(model, rec, False, settings, velocity=True)
    assert pa.counts == pb.counts
    assert pa.estimator.ufilter.counts == pb.estimator.ufilter.counts
    assert pa.estimator.ufilter.counts["gate recovery: covariance inflated"] > 0
    assert len(a) == len(b)
    for ea, eb in zip(a, b):
        _agree(list(ea.values.values()), list(eb.values.values()), 1e-8, list(eb.sigmas.values()))


def test_unreachable_actuator_length_reinitialises_and_recovers(config):
    """An actuator report the loop cannot close makes the process model NaN: counted,
    re-initialised from the next sample, estimating again afterwards - on both paths."""
    model, rec = _recording(config, "fl", glitches=False, t_end=2.0)
    counts = []
    for on in (True, False):
        est = CornerEstimator(model, backend="numba" if on else "numpy")
        out = []
        for k in range(rec.encoder_t.size):
            d = rec.actuator_d[k] + (1.0 if k == 60 else 0.0)          # one absurd report
            est.add_actuator(rec.actuator_t[k], d, rec.actuator_velocity[k])
            est.add_encoder(rec.encoder_t[k], rec.encoder_theta[k])
            e = est.estimate()
            out.append(e)
            if e is not None:
                assert np.all(np.isfinite(e.x)) and np.all(np.isfinite(e.P))
        assert est.ufilter.counts["reinit:process model returned non-finite values"] >= 1
        assert out[-1] is not None and abs(out[-1].values["theta"] - rec.truth["theta"][-1]) < np.radians(0.5)
        counts.append(dict(est.ufilter.counts))
    assert counts[0] == counts[1]


@pytest.mark.parametrize("corner", ["fr", "fl"])
def test_nowcast_kernel_equals_the_reference_frames(config, corner, rng):
    """Random posteriors (also with a large covariance that invalidates margins) predicted
    0 to 40 ms ahead: values, one-sigma values and validity of every frame entry."""
    model, rec = _recording(config, corner, glitches=False, t_end=1.0)
    est = CornerEstimator(model)
    for k in range(45):                  # before the impulse (at 0.5 s)
        est.add_actuator(rec.actuator_t[k], rec.actuator_d[k], rec.actuator_velocity[k])
        est.add_encoder(rec.encoder_t[k], rec.encoder_theta[k])
    ms = MarginSettings()
    mset = margin_limits(ms)
    dest = frames.destinations(2)[1]          # corner 1 of 2
    ref = NumpyCorner(est)
    f = est.ufilter
    x0, P0 = f.x.copy(), f.P.copy()
    nc, n_valid_differ, n_pred = 2, 0, 0
    for trial in range(40):
        scale = 10.0 ** rng.uniform(-1, 1.5) if trial % 2 else 1.0   # large: margins invalid
        a = np.sqrt(np.diag(P0))[:, None] * rng.normal(size=(4, 4)) * 0.1
        f.x = x0 + 0.3 * rng.normal(size=4) * np.sqrt(np.diag(P0))
        f.P = P0 * scale + a @ a.T
        t = est.t + rng.choice([0.0, 0.005, 0.02, 0.04])
        bufs = []
        for compiled in (True, False):
            V = np.full(16 * nc, np.nan)
            SG = np.full(16 * nc, np.nan)
            SG[15 * nc:] = 0.0
            VALID = np.zeros(16 * nc, bool)
            ok = trial % 7 != 3
            backend = est.backend if compiled else ref
            got = backend.nowcast_row(est.t, t, f.x, f.P, ms.strap_tension_rating, mset, ok, dest, V, SG, VALID)
            bufs.append((V, SG, VALID, got))
        (Va, Sa, Oa, ga), (Vb, Sb, Ob, gb) = bufs
        assert ga == gb                  # no prediction (a sigma point the loop cannot close) on both
        n_pred += int(ga)
        _agree(Va, Vb, 1e-10, np.nan_to_num(Sb))
        _agree(Sa, Sb, 1e-7, 1e-9 * np.nan_to_num(np.abs(Vb)))
        n_valid_differ += int(np.sum(Oa != Ob))
    assert n_valid_differ == 0 and n_pred >= 30


def test_posterior_estimate_kernel_equals_the_reference(config, rng):
    model, rec = _recording(config, "fl", glitches=False, t_end=1.0)
    est = CornerEstimator(model)
    for k in range(50):
        est.add_actuator(rec.actuator_t[k], rec.actuator_d[k], rec.actuator_velocity[k])
        est.add_encoder(rec.encoder_t[k], rec.encoder_theta[k])
    a = est.estimate()
    compiled, est.backend = est.backend, NumpyCorner(est)
    b = est.estimate()
    assert compiled.name == "numba" and a.regime == b.regime
    _agree(list(a.values.values()), list(b.values.values()), 1e-12, list(b.sigmas.values()))
    _agree(list(a.sigmas.values()), list(b.sigmas.values()), 1e-9, 1e-9 * np.abs(list(b.values.values())))
    est.backend = compiled
    est.ufilter.P = -np.eye(4)
    with pytest.raises(np.linalg.LinAlgError):
        est.estimate()


@pytest.mark.slow
def test_vehicle_estimator_compiled_and_reference_paths_agree(config):
    """The live estimator's frames and counts, both corner paths, over an impulse on FR with the
    load cell and an IMU attitude (load shares, tip-over margin)."""
    names = ["fr", "fl", "rr", "rl"]
    recs = {c: _recording(config, c, seed=i, magnitude=3000.0 if c == "fr" else 0.0, t_end=2.0,
                          glitches=False)[1] for i, c in enumerate(names)}
    outs = []
    for on in (True, False):
        ve = VehicleEstimator(config, backend="numba" if on else "numpy")
        frames = []
        for k in range(recs["fr"].encoder_t.size):
            st = 10**18 + int(round(recs["fr"].encoder_t[k] * 1e9))
            ve.actuator(st, names, [recs[c].actuator_d[k] for c in names])
            ve.load_cell("fr", st, recs["fr"].load_cell_force[k])
            ve.imu(st, 0.01, 0.02, 0.0, 1.0)
            frames += ve.swingarm(st, names, [recs[c].encoder_theta[k] for c in names])
        outs.append((frames, dict(ve.counts), {c: dict(ve.pipelines[c].counts) for c in names}))
    (fa, ca, pa), (fb, cb, pb) = outs
    assert ca == cb and pa == pb
    assert len(fa) == len(fb)
    for a, b in zip(fa, fb):
        assert (a.topic, a.stamp_ns, a.names, a.valid) == (b.topic, b.stamp_ns, b.names, b.valid)
        assert all(isinstance(v, float) for v in a.values + a.sigmas) and all(type(v) is bool for v in a.valid)
        _agree(a.values, b.values, 1e-8, np.nan_to_num(b.sigmas))
        _agree(a.sigmas, b.sigmas, 1e-6, 1e-9 * np.nan_to_num(np.abs(b.values)))


def test_runs_without_numba():
    """numba missing: the numpy path serves, the same messages used, no errors."""
    code = r"""
import sys, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "numba" or name.startswith("numba."):
            raise ImportError("numba blocked for this test")
sys.meta_path.insert(0, Block())
import numpy as np
from vertex_suspension.estimation import backend, glitch
from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator
from vertex_suspension.model.params import load_config
from vertex_suspension.model.kinematics import Geometry
assert backend.choose() == "numpy" and glitch._push_nb is None
ve = VehicleEstimator(load_config())
assert ve.vehicle_geometry.backend == "numpy"
assert all(p.estimator.backend.name == p.estimator.ufilter.backend == "numpy" for p in ve.pipelines.values())
names = list(ve.corner_names)
d = float(Geometry.from_params(ve.config.corner("fr")).actuator_length(0.26, 0.0)[0])
for k in range(12):
    st = 10**18 + k * 10**7
    ve.actuator(st, names, [d] * 4, [0.0] * 4)
    ve.load_cell("fr", st, 0.0)
    ve.imu(st, 0.0, 0.0, 0.0, 1.0)
    frames = ve.swingarm(st, names, [0.26 + 1e-4 * k] * 4)
assert all(frames[0].valid), frames[0].valid
assert not any(":rejected:" in k for k in ve.counts), dict(ve.counts)
print(repr(frames[0].values[0]))
"""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert np.isfinite(float(out.stdout.strip()))


class _DequeActuator:
    """ActuatorInput as first written (deques of the last 16 reports)."""

    def __init__(self, lag, history=16):
        from collections import deque
        self.lag = lag
        self._t, self._d, self._v = deque(maxlen=history), deque(maxlen=history), deque(maxlen=history)

    def push(self, t, d, v):
        if v is None or not np.isfinite(v):
            v = 0.0 if not self._t else (d - self._d[-1]) / max(t - self._t[-1], 1e-6)
        self._t.append(t)
        self._d.append(d)
        self._v.append(v)

    def at(self, t):
        tq = t + self.lag
        ts = self._t
        if tq >= ts[-1] or len(ts) == 1:
            return self._d[-1] + self._v[-1] * (tq - ts[-1]), self._v[-1]
        i = int(np.searchsorted(np.asarray(ts), tq, side="right"))
        if i == 0:
            return self._d[0] + self._v[0] * (tq - ts[0]), self._v[0]
        t0, t1 = ts[i - 1], ts[i]
        w = (tq - t0) / (t1 - t0)
        return (1 - w) * self._d[i - 1] + w * self._d[i], (1 - w) * self._v[i - 1] + w * self._v[i]


@pytest.mark.parametrize("history", [1, 3, 16])
def test_actuator_ring_buffer_equals_the_deques(rng, history):
    """The ring buffer the kernels read: the same reports, the same interpolation and
    extrapolation, bit for bit, from Python (``at``) and compiled (``actuator_at``)."""
    from vertex_suspension.estimation.corner import ActuatorInput
    a, ref = ActuatorInput(0.05, history), _DequeActuator(0.05, history)
    t = 0.0
    for k in range(300):
        t += float(rng.uniform(0.002, 0.03))
        v = None if k % 7 == 0 else (float("nan") if k % 11 == 0 else float(rng.normal()))
        d = float(0.3 + 0.01 * np.sin(t) + rng.normal(0, 1e-4))
        a.push(t, d, v)
        ref.push(t, d, v)
        assert a.reports() == (list(ref._t), list(ref._d), list(ref._v))
        for q in (t - 0.3, t - 0.06, t - 0.05, t - 0.051, t - 0.02, t, t + 0.1):
            want = ref.at(q)
            assert a.at(q) == want
            assert fk.actuator_at(a.buf, a.lo, a.hi, a.lag, q) == want
