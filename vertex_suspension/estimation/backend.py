"""The one place that picks the implementation of the estimator's numeric steps.

Two backends compute the same steps: ``"numba"`` (compiled kernels, :mod:`.fastukf`,
:mod:`.fastoutputs`, the default where numba can be imported) and ``"numpy"`` (the reference,
always available). Every component that has both (the UKF's generic steps, the corner filter's
backend, the vehicle geometry, the glitch filter) asks :func:`choose` once, when it is built,
and never branches on the choice afterwards.

The choice, in order: the ``name`` a caller passes; else the environment variable
``VERTEX_SUSPENSION_BACKEND`` (``numba`` or ``numpy``: a whole process, the node or a replay,
on one backend); else ``"numba"`` where numba imports, ``"numpy"`` where it does not.
"""
from __future__ import annotations

import functools
import os

#: the backends, fastest first
BACKENDS = ("numba", "numpy")
#: the environment variable that chooses the backend of a whole process
ENV_VAR = "VERTEX_SUSPENSION_BACKEND"


@functools.lru_cache(maxsize=None)
def numba_available() -> bool:
    """Whether numba can be imported (the compiled kernels can run)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def choose(name: str | None = None) -> str:
    """``"numba"`` or ``"numpy"``: ``name`` if given, else :data:`ENV_VAR`, else the fastest
    available. Raises ValueError for an unknown name and ImportError where ``"numba"`` is asked
    for and numba cannot be imported (never a silent fallback from an explicit request)."""
    if name is None:
        name = os.environ.get(ENV_VAR, "").strip() or None
    if name is None:
        return "numba" if numba_available() else "numpy"
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}: expected one of {', '.join(BACKENDS)}")
    if name == "numba" and not numba_available():
        raise ImportError("the numba backend was asked for, but numba cannot be imported")
    return name
