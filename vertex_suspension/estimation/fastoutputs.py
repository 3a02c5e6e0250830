"""Compiled output and margin transforms of the nominal corner model (numba).

The estimator's outputs (phi, member forces, wheel load) and the margins are functions of the
state that the unscented transform evaluates at every sigma point, at every step, for every
corner. In numpy (``CornerEstimator._outputs``, ``margins.margin_values``, ``CornerModel.regime``)
that is most of a replay's time; this module evaluates the same expressions for all sigma
points in one compiled call, for the nominal model only (the estimator uses it exactly where its
process model is the compiled :class:`~.fastprocess.FastProcess`; models with extra elements keep
the numpy path).

The kinematics are those of :func:`vertex_suspension.model.fast._generalized_force` (the loop closure
composed from the triangle, ``sqrt(x*x + y*y)`` lengths), the acceleration is that kernel's with
the reference's behaviour where the loop cannot close (clipped, not NaN), and the force laws are
the elements' (``see_member_force``, ``dual_rate_force``, ``SEEDamping``, ``member_outputs``,
``margin_values``). ``test/estimation/test_fastoutputs.py`` checks both against the numpy reference on random
states of the load-cell and the SEE corner (agreement to a few 1e-12 relative).
"""
from __future__ import annotations

import math

import numpy as np

from ..model import fast
from ..model.fast import (I_ACT_ARM_X, I_ACT_ARM_Y, I_BRANCH, I_BUSH_C_NEG, I_BUSH_C_POS, I_COM0_X, I_COM0_Y,
                    I_COS_ALPHA_ACT_ARM, I_G, I_GO_ARM_X, I_GO_ARM_Y, I_GO_CHASSIS_X, I_GO_CHASSIS_Y,
                    I_GO_CROSSOVER, I_GO_K_EQ, I_GO_K_LOWER, I_GO_PRELOAD, I_GO_UNCOMPRESSED,
                    I_LEVER_PIVOT_X, I_LEVER_PIVOT_Y, I_LOAD_CELL, I_LOAD_CELL_RATE, I_M_S, I_M_SW, I_M_US,
                    I_P2A_X, I_P2A_Y, I_P2S_X, I_P2S_Y, I_PHI_MAX, I_R_ACT_ARM, I_R_SPRING_SQ, I_SEE_BUSHING_RATE,
                    I_SEE_C_NEG, I_SEE_C_POS, I_SEE_K, I_SEE_LENGTH0, I_SEE_LOWER_X, I_SEE_LOWER_Y,
                    I_SEE_N_NEG, I_SEE_N_POS, I_SEE_PRELOAD_FORCE, I_SEE_STOP_RATE, I_SENSE,
                    I_SIN_ALPHA_ACT_ARM, I_WHEEL0_X, I_WHEEL0_Y, I_THETA_MAX)

#: columns of :func:`evaluate`'s output: the estimator's OUTPUTS, then the five MARGINS, then the regime
N_OUT = 10
N_MARGIN = 5


@fast._jit()
def _point(theta, theta_dot, d, d_dot, tau, pv, rating, strap, theta_lo, out, i):
    (wx, wy, cx, cy, s, go_dl, go_v, go_x, phi, phi_dot, phi_theta, d_theta, delta, delta_theta,
     delta_dot, reachable) = fast._kinematics(theta, theta_dot, d, d_dot, pv)

    # GO spring force (compression positive)
    keq = pv[I_GO_K_EQ]
    xp = pv[I_GO_PRELOAD]
    xc = pv[I_GO_CROSSOVER]
    if go_x < xc:
        f_go = keq * (xp + go_x)
    else:
        f_go = keq * (xp + xc) + pv[I_GO_K_LOWER] * (go_x - xc)
    # member (SEE spring or load cell) and its generalized force; SEE damping
    load_cell = pv[I_LOAD_CELL] != 0.0
    if load_cell:
        f_m = pv[I_LOAD_CELL_RATE] * delta
        q_member = -f_m * delta_theta
    else:
        if delta > 0.0:
            f_m = pv[I_SEE_PRELOAD_FORCE] + pv[I_SEE_K] * delta
        else:
            f_m = pv[I_SEE_PRELOAD_FORCE] + pv[I_SEE_BUSHING_RATE] * delta
        stop = pv[I_SEE_STOP_RATE] * max(phi - pv[I_PHI_MAX], 0.0)
        q_member = -f_m * delta_theta - stop * phi_theta
    c_bush = pv[I_BUSH_C_POS] if phi_dot > 0.0 else pv[I_BUSH_C_NEG]
    bush = c_bush * delta_dot
    if load_cell or not delta > 0.0:
        f_sd = bush
    else:
        f_sd = fast._power_damping(delta_dot, pv[I_SEE_C_POS], pv[I_SEE_C_NEG], pv[I_SEE_N_POS],
                                   pv[I_SEE_N_NEG], phi_dot)
    q_sd = -f_sd * delta_theta
    if phi > pv[I_PHI_MAX]:
        q_sd = q_sd - c_bush * pv[I_R_SPRING_SQ] * phi_dot * phi_theta
    q_sea = q_member + q_sd
    # acceleration (the reference clips the loop closure: no NaN where unreachable)
    q, m, dm, _ = fast._generalized_force(theta, theta_dot, d, d_dot, tau, pv)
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
    crossover = go_x > xc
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
