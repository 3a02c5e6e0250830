"""The compiled frames (every corner's nowcast row, the plausibility check and the offset floor
in one call, :mod:`vertex_suspension.estimation.fastframes`) against the corner-by-corner path
of the same estimator: the same frames, bit for bit, the same counts, and the same error where
a corner's covariance breaks. SYNTHETIC recordings (the model the estimator runs): this checks
that two implementations of the frames agree, not that the estimates are right."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from vertex_suspension.estimation.backend import numba_available
from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.sim.synthetic import SensorModel, impulse_scenario, record

from vehicle_feed import NAMES, feed  # noqa: E402

pytestmark = pytest.mark.skipif(not numba_available(), reason="numba is not installed")


@pytest.fixture(scope="module")
def recs(config):
    out = {}
    for i, c in enumerate(NAMES):
        m = CornerModel(config.corner(c))
        out[c] = record(m, impulse_scenario(m, theta_deg=12.0, magnitude=3000.0, t0=0.5, t_end=1.6),
                        SensorModel(), seed=40 + i)
    return out


def _by_corner(ve: VehicleEstimator) -> VehicleEstimator:
    ve._compiled_frames = lambda: False          # the corner-by-corner path (any backend)
    return ve


def _same(fa, fb):
    assert len(fa) == len(fb)
    for a, b in zip(fa, fb):
        assert (a.topic, a.stamp_ns, a.names, a.valid) == (b.topic, b.stamp_ns, b.names, b.valid)
        np.testing.assert_array_equal(np.array(a.values), np.array(b.values))    # NaN where NaN
        np.testing.assert_array_equal(np.array(a.sigmas), np.array(b.sigmas))


def test_the_compiled_frames_are_the_corner_by_corner_frames_bit_for_bit(config, recs):
    fast, ref = VehicleEstimator(config, backend="numba"), _by_corner(VehicleEstimator(config, backend="numba"))
    n = min(min(len(r.encoder_t), len(r.actuator_d)) for r in recs.values())
    valid_seen = 0
    for k in range(n):
        sa, fa = feed(fast, recs, k)
        sb, fb = feed(ref, recs, k)
        _same(fa, fb)
        # nowcasts further ahead (as the node's watchdog asks), inside and beyond the horizon
        _same(fast.frames(sa + 37_000_000), ref.frames(sb + 37_000_000))
        if k % 25 == 0:
            _same(fast.frames(sa + 3_000_000_000), ref.frames(sb + 3_000_000_000))
        valid_seen += all(fa[0].valid) if fa else 0
    assert fast._compiled_frames() and fast._frames_key is not None    # the compiled path ran
    assert valid_seen > n // 2                                         # not a comparison of NaNs
    assert fast.counts == ref.counts


def test_an_implausible_corner_is_flagged_and_counted_alike(config, recs):
    fast, ref = VehicleEstimator(config, backend="numba"), _by_corner(VehicleEstimator(config, backend="numba"))
    for k in range(60):
        feed(fast, recs, k)
        feed(ref, recs, k)
    st = feed(fast, recs, 60)[0] + 5_000_000
    feed(ref, recs, 60)
    j = 2                                         # one corner's wheel load must be negative: implausible
    for ve in (fast, ref):
        ve._hi = ve._hi.copy()
        ve._hi[(ve._corner_of == j) & (ve._lo > -np.inf)] = -1e9
    fa, fb = fast.frames(st), ref.frames(st)
    _same(fa, fb)
    name = f"{NAMES[j]}:outputs invalid:implausible"
    assert fast.counts[name] == ref.counts[name] == 1
    assert not any(v for n, v in zip(fa[0].names, fa[0].valid) if n.startswith(f"{NAMES[j]}/"))
    assert all(v for n, v in zip(fa[0].names, fa[0].valid) if n.startswith(f"{NAMES[0]}/"))
    assert np.isfinite(fa[-1].values[0])          # the tip-over margin from the three others


def test_a_broken_covariance_raises_as_the_reference_does(config, recs):
    fast, ref = VehicleEstimator(config, backend="numba"), _by_corner(VehicleEstimator(config, backend="numba"))
    for k in range(40):
        feed(fast, recs, k)
        feed(ref, recs, k)
    st = feed(fast, recs, 40)[0] + 5_000_000
    feed(ref, recs, 40)
    for ve in (fast, ref):
        f = ve.pipelines["rr"].estimator.ufilter
        f.P = copy.deepcopy(f.P)
        f.P[1, 1] = -1.0                          # not positive definite
    with pytest.raises(np.linalg.LinAlgError):
        ref.frames(st)
    with pytest.raises(np.linalg.LinAlgError):
        fast.frames(st)
