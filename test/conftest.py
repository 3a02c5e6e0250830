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


def pytest_terminal_summary(terminalreporter):
    """How many compiled kernels this test process compiled instead of loading them from the
    cache the set-up builds (``bash .ci/setup``: ``vertex_suspension.tools.prebuild``): 0 on a
    set-up machine; more after a kernel module changed (its caches are dropped) or where a test
    needs a kernel or a signature the set-up's warm-up does not build."""
    import gc
    import sys

    if "numba" not in sys.modules:
        return
    from numba.core.dispatcher import Dispatcher

    compiled, names = 0, set()
    for obj in gc.get_objects():
        if isinstance(obj, Dispatcher) and getattr(obj.py_func, "__module__", "").startswith("vertex_suspension"):
            try:
                misses = sum(obj.stats.cache_misses.values())
            except Exception:  # noqa: BLE001 - a kernel without a cache
                continue
            if misses:
                compiled += misses
                names.add(f"{obj.py_func.__module__}.{obj.py_func.__name__}")
    terminalreporter.write_line(f"compiled kernels: {compiled} compiled in this run, not loaded from the cache"
                                + (f" ({', '.join(sorted(names))})" if names else ""))
