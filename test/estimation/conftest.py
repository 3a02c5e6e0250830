"""Fixtures of the estimation tests: the two backends of the numeric steps."""
from __future__ import annotations

import pytest

from vertex_suspension.estimation.backend import numba_available

#: every backend, the compiled one skipped where numba is not installed
BACKENDS = [pytest.param("numpy", id="numpy"),
            pytest.param("numba", id="numba", marks=pytest.mark.skipif(not numba_available(),
                                                                       reason="numba is not installed"))]


@pytest.fixture(params=BACKENDS)
def backend(request) -> str:
    """The name of a backend (:func:`vertex_suspension.estimation.backend.choose`)."""
    return request.param
