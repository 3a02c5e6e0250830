"""The Monte-Carlo harness (SYNTHETIC data): independent random streams, the velocity channel.

The truth's wheel torque is either drawn from the filter's own process model ("model": this
proves only self-consistency) or from a terrain process the filter does not run ("terrain").
"""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.estimation.corner import EstimatorSettings
from vertex_suspension.model import units as u
from vertex_suspension.sim.consistency import monte_carlo, terrain_torque

RUNS = 20


def _settings(velocity: bool) -> EstimatorSettings:
    return EstimatorSettings(offset_sigma0=0.1 * u.IN, use_velocity=velocity)


@pytest.fixture(scope="module")
def velocity_runs(fl):
    s = _settings(True)
    return {"independent": monte_carlo(fl, runs=RUNS, settings=s),
            "shared": monte_carlo(fl, runs=RUNS, settings=s, shared_stream=True),
            "terrain": monte_carlo(fl, runs=RUNS, settings=s, disturbance="terrain")}


def test_velocity_channel_nis_is_consistent_with_independent_streams(velocity_runs):
    r = velocity_runs["independent"]
    assert r.nis_in_band >= 0.90, r.nis_in_band
    assert r.nees_in_band >= 0.85, r.nees_in_band
    assert 1.8 <= float(np.nanmean(r.nis)) <= 2.3          # two measured channels


def test_the_shared_stream_bug_makes_the_velocity_innovations_too_small(velocity_runs):
    """The old harness (one seed for torque and sensor noise): the velocity sample carries the
    torque about to act, so the innovations are smaller than the filter predicts."""
    r = velocity_runs["shared"]
    assert float(np.nanmean(r.nis)) < 1.7
    assert r.nis_in_band < 0.80


def test_on_terrain_the_filter_does_not_run_it_is_not_overconfident(velocity_runs):
    """A torque process the filter does not model (smaller in variance than its own): mean
    NEES and NIS below their dimensions (pessimistic), never above the 95 % band."""
    r = velocity_runs["terrain"]
    assert float(np.mean(r.nees)) <= r.nees_band[1]
    assert float(np.nanmean(r.nis)) <= r.nis_band[1]
    assert np.mean(r.nees > r.nees_band[1]) < 0.05


def test_terrain_torque_is_not_the_filters_process():
    rng = np.random.default_rng(3)
    x = terrain_torque(rng, 100_000)
    assert np.all(np.isfinite(x))
    # heavier tails than a Gauss-Markov process: kurtosis well above 3
    k = float(np.mean((x - x.mean()) ** 4) / np.var(x) ** 2)
    assert k > 3.5, k


def test_unknown_disturbance_is_rejected(fl):
    with pytest.raises(ValueError, match="disturbance"):
        monte_carlo(fl, runs=1, disturbance="nonsense", workers=1)
