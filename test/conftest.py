"""Shared fixtures: the bundled configuration and lossless variants of it."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.model.params import CornerParams, load_config


@pytest.fixture(scope="session")
def config():
    return load_config()


@pytest.fixture(scope="session")
def fr(config) -> CornerParams:
    """Front right, load cell fitted (validation setup)."""
    return config.corner("fr")


@pytest.fixture(scope="session")
def fl(config) -> CornerParams:
    """Front left, series-elastic element fitted."""
    return config.corner("fl")


LOSSLESS = {
    **{f"rover.pivot_friction_{a}_{s}": 0.0 for a in ("Fs", "Fc", "sigma") for s in ("pos", "neg")},
    "go.damping_coeff_pos": 0.0, "go.damping_coeff_neg": 0.0,
    "sea.damping_coeff_pos": 0.0, "sea.damping_coeff_neg": 0.0,
    "sea.bushing_damp_pos": 0.0, "sea.bushing_damp_neg": 0.0,
    "rover.upper_bushing_damp_pos": 0.0, "rover.upper_bushing_damp_neg": 0.0,
}


def lossless(p: CornerParams) -> CornerParams:
    """Every dissipative coefficient set to zero."""
    return p.with_values(**LOSSLESS)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


#: the backends of the estimator's numeric steps, the compiled one skipped where numba is missing
def _backends():
    from vertex_suspension.estimation.backend import numba_available
    return [pytest.param("numpy", id="numpy"),
            pytest.param("numba", id="numba", marks=pytest.mark.skipif(not numba_available(),
                                                                       reason="numba is not installed"))]


@pytest.fixture(params=_backends())
def backend(request) -> str:
    """The name of a backend (:func:`vertex_suspension.estimation.backend.choose`)."""
    return request.param
