"""Compiled sigma-point propagation for :class:`~vertex_suspension.estimation.corner.CornerEstimator`.

The same process model as the estimator's numpy path (RK4 substeps of the corner's equation
of motion, the actuator input sampled on the half-step grid, tau held over the interval and
decayed at its end), for all sigma points in one compiled call, using the checked fast path
of the nominal model (:mod:`vertex_suspension.model.fast`). Only for models without extra elements;
the estimator falls back to numpy otherwise. A test checks both paths agree.
"""
from __future__ import annotations

from . import fast
from .dynamics import CornerModel
from .elements import nominal_elements


@fast._jit()
def _propagate(X, pv, h, n, d_grid, v_grid, decay, out):
    for i in range(X.shape[0]):
        th, om, tau, b = X[i, 0], X[i, 1], X[i, 2], X[i, 3]
        for j in range(n):
            d0, dm, d1 = d_grid[2 * j] - b, d_grid[2 * j + 1] - b, d_grid[2 * j + 2] - b
            v0, vm, v1 = v_grid[2 * j], v_grid[2 * j + 1], v_grid[2 * j + 2]
            k1t = om
            k1o = fast.acceleration(th, om, d0, v0, tau, pv)
            k2t = om + 0.5 * h * k1o
            k2o = fast.acceleration(th + 0.5 * h * k1t, om + 0.5 * h * k1o, dm, vm, tau, pv)
            k3t = om + 0.5 * h * k2o
            k3o = fast.acceleration(th + 0.5 * h * k2t, om + 0.5 * h * k2o, dm, vm, tau, pv)
            k4t = om + h * k3o
            k4o = fast.acceleration(th + h * k3t, om + h * k3o, d1, v1, tau, pv)
            th = th + h / 6.0 * (k1t + 2 * k2t + 2 * k3t + k4t)
            om = om + h / 6.0 * (k1o + 2 * k2o + 2 * k3o + k4o)
        out[i, 0] = th
        out[i, 1] = om
        out[i, 2] = tau * decay
        out[i, 3] = b


def supports(model: CornerModel) -> bool:
    """True when the model is exactly the nominal element list (the fast path's model)."""
    nominal = [type(e) for e in nominal_elements(model.params)]
    return [type(e) for e in model.elements] == nominal
