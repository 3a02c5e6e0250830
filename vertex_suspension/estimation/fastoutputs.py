"""Compiled output and margin transforms of the nominal corner model (numba).

The estimator's outputs (phi, member forces, wheel load) and the margins are functions of the
state that the unscented transform evaluates at every sigma point, at every step, for every
corner. In numpy (``NumpyCorner.evaluate``: ``member_outputs``, ``margins.margin_values``,
``CornerModel.regime``) that is most of a replay's time; this module evaluates the same
expressions for all sigma points in one compiled call, for the nominal model only (the numba
corner backend, :class:`~.fastukf.NumbaCorner`; models with extra elements keep the numpy
backend).

The kinematics are those of :func:`vertex_suspension.model.fast._generalized_force` (the loop
closure composed from the triangle, ``sqrt(x*x + y*y)`` lengths), the acceleration is that
kernel's with the reference's behaviour where the loop cannot close (clipped, not NaN), and the
force laws are that kernel's own compiled laws (``go_spring_force``, ``see_member_law``,
``_see_damping_q``), the compiled twins of the elements (``dual_rate_force``,
``see_member_force``, ``SEEDamping``), with ``member_outputs`` and ``margin_values`` here.
``test/estimation/test_fastoutputs.py`` checks both against the numpy reference on random states
of the load-cell and the SEE corner (agreement to a few 1e-12 relative).
"""
from __future__ import annotations

import numpy as np

from ..model import fast
from ..model.fast import I_G, I_GO_CROSSOVER, I_LOAD_CELL, I_M_S, I_M_SW, I_M_US, I_SEE_PRELOAD_FORCE, I_THETA_MAX

#: columns of :func:`evaluate`'s output: the estimator's OUTPUTS, then the five MARGINS, then the regime
N_OUT = 10
N_MARGIN = 5


@fast._jit()
def _point(theta, theta_dot, d, d_dot, tau, pv, rating, strap, theta_lo, out, i):
    kin = fast._kinematics(theta, theta_dot, d, d_dot, pv)
    (wx, wy, cx, cy, s, go_dl, go_v, go_x, phi, phi_dot, phi_theta, d_theta, delta, delta_theta,
     delta_dot, reachable) = kin

    # GO spring force (compression positive); member (SEE spring or load cell) and its
    # generalized force; SEE damping: the dynamics kernel's laws
    f_go = fast.go_spring_force(go_x, pv)
    load_cell = pv[I_LOAD_CELL] != 0.0
    q_member, f_m = fast._member_q(delta, delta_theta, phi, phi_theta, pv)
    q_sea = q_member + fast._see_damping_q(phi, phi_dot, delta, delta_dot, delta_theta, phi_theta, pv)
    # acceleration (the reference clips the loop closure: no NaN where unreachable), from the
    # same kinematic snapshot (computed once per point)
    q, m, dm = fast._forces(theta, theta_dot, tau, kin, pv)
    acc = (q - 0.5 * dm * theta_dot**2) / m
    h_dd = -wx * acc + wy * theta_dot**2
    com_dd = h_dd + cx * acc - cy * theta_dot**2
    g = pv[I_G]
    wheel = pv[I_M_S] * (g + h_dd) + pv[I_M_SW] * (g + com_dd) + pv[I_M_US] * g
    see_force = -f_m
    act_force = -q_sea / d_theta
    out[i, 0] = theta
    out[i, 1] = theta_dot
    out[i, 2] = phi
    out[i, 3] = phi_dot
    out[i, 4] = see_force
    out[i, 5] = f_go
    out[i, 6] = act_force
    out[i, 7] = wheel
    out[i, 8] = tau
    # out[i, 9]: actuator offset, set by the caller's loop
    # margins (margin_values): sag, actuator, tension, travel low / high
    if load_cell:
        out[i, 10] = np.nan
    else:
        out[i, 10] = (pv[I_SEE_PRELOAD_FORCE] - f_m) * abs(delta_theta)
    out[i, 11] = rating - abs(act_force)
    out[i, 12] = strap - see_force
    out[i, 13] = theta - theta_lo
    out[i, 14] = pv[I_THETA_MAX] - theta
    # regime (CornerModel.regime / regime_number)
    pivot_moved = (not load_cell) and delta > 0.0
    crossover = go_x > pv[I_GO_CROSSOVER]
    tension = f_m < 0.0 and not pivot_moved
    if pivot_moved:
        reg = 1.0 if crossover else 2.0
    elif crossover:
        reg = 3.0 if tension else 4.0
    else:
        reg = 5.0 if tension else 6.0
    out[i, 15] = reg


@fast._jit()
def _evaluate(X, d, d_dot, pv, rating, strap, theta_lo, out):
    for i in range(X.shape[0]):
        _point(X[i, 0], X[i, 1], d[i], d_dot, X[i, 2], pv, rating, strap, theta_lo, out, i)
        out[i, 9] = X[i, 3]


def evaluate(pv: np.ndarray, X: np.ndarray, d: np.ndarray, d_dot: float, rating: float,
             strap: float, theta_lo: float) -> np.ndarray:
    """Rows of states ``X = [theta, theta_dot, tau, b]`` with actuator lengths ``d`` (already
    less the offset) and rate ``d_dot``: an (N, 16) array of the 10 outputs
    (:data:`~.corner.OUTPUTS` order), the 5 margins (:data:`~.margins.MARGINS` order) and the
    Table 3.2 regime number."""
    X = np.ascontiguousarray(X, dtype=np.float64)
    d = np.ascontiguousarray(np.broadcast_to(np.asarray(d, np.float64), (X.shape[0],)))
    out = np.empty((X.shape[0], 16))
    _evaluate(X, d, float(d_dot), pv, float(rating), float(strap), float(theta_lo), out)
    return out
