"""The backend chosen once: the picker, and one bag replayed through the all-numpy and the
all-numba path (the corner filters, their outputs, margins and nowcasts, the vehicle
geometry), every output compared. SYNTHETIC data: the bag is simulated by the model the
estimator runs, so this proves that the two implementations agree, not that either is right
(the reference tests of each step and the estimator's accuracy tests do that)."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.estimation import backend as B
from vertex_suspension.estimation.backend import ENV_VAR, choose, numba_available
from vertex_suspension.model.params import load_config

needs_numba = pytest.mark.skipif(not numba_available(), reason="numba is not installed")


def test_choose_picks_once_and_never_falls_back_silently(monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    assert choose() == ("numba" if numba_available() else "numpy")
    assert choose("numpy") == "numpy"
    monkeypatch.setenv(ENV_VAR, "numpy")
    assert choose() == "numpy"
    assert choose("numba" if numba_available() else "numpy") in B.BACKENDS   # an argument beats the variable
    with pytest.raises(ValueError, match="unknown backend"):
        choose("cupy")
    monkeypatch.setenv(ENV_VAR, "fortran")
    with pytest.raises(ValueError, match="unknown backend"):
        choose()
    monkeypatch.setattr(B, "numba_available", lambda: False)
    monkeypatch.delenv(ENV_VAR)
    assert choose() == "numpy"
    with pytest.raises(ImportError):
        choose("numba")


def test_every_component_takes_the_one_choice(config, backend):
    from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator
    ve = VehicleEstimator(config, backend=backend)
    assert ve.vehicle_geometry.backend == backend
    for p in ve.pipelines.values():
        assert p.estimator.backend.name == p.estimator.ufilter.backend == backend


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    from vertex_suspension.ros import simulate as RS
    from vertex_suspension.sim import scenarios as S
    d = tmp_path_factory.mktemp("bag") / "impulse"
    RS.write_run(S.run_impulse(load_config(), 3, t0=1.0, t_end=3.0), d, {"synthetic": "true"})
    return d


@pytest.mark.slow
@needs_numba
def test_a_bag_replays_the_same_on_the_numpy_and_the_numba_path(small_bag, monkeypatch):
    """Every frame of a replay (about 370 swingarm messages, 5 topics each): the same topics,
    stamps, names and validity flags, and every value and one-sigma value to 1e-9 (relative,
    or absolute below 1)."""
    from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator
    from vertex_suspension.ros import replay
    res = {}
    for name in ("numba", "numpy"):
        monkeypatch.setenv(ENV_VAR, name)
        ve = VehicleEstimator(load_config())
        assert ve.vehicle_geometry.backend == name
        assert all(p.estimator.backend.name == name for p in ve.pipelines.values())
        res[name] = replay.run_replay([small_bag], progress=False, keep_frames=True)
    a, b = res["numba"].frames, res["numpy"].frames
    assert len(a) == len(b) > 1500
    worst = 0.0
    for fa, fb in zip(a, b):
        assert (fa.topic, fa.stamp_ns, fa.names, list(fa.valid)) == (fb.topic, fb.stamp_ns, fb.names, list(fb.valid))
        va = np.array(list(fa.values) + list(fa.sigmas), float)
        vb = np.array(list(fb.values) + list(fb.sigmas), float)
        np.testing.assert_array_equal(np.isnan(va), np.isnan(vb))
        ok = np.isfinite(vb)
        if ok.any():
            worst = max(worst, float(np.max(np.abs(va[ok] - vb[ok]) / np.maximum(1.0, np.abs(vb[ok])))))
    print(f"worst relative difference numba vs numpy over {len(a)} frames: {worst:.2e}")
    assert worst <= 1e-9, worst
    assert any(all(f.valid) for f in a if f.topic == "estimates")           # not a comparison of NaNs
    # every message used or rejected alike, and the same filter counts of every corner
    assert res["numba"].summary["counts"] == res["numpy"].summary["counts"]
    assert res["numba"].summary["corners"] == res["numpy"].summary["corners"]
