"""Baselines to compare the filter with.

* :func:`baseline` - the naive one a user has today: phi from the *raw* encoder angle and the
  drive's reported actuator length through the dissertation's chord relation (eq. 3.35: the
  change in actuator length from its phi = 0 value treated as a chord of the lever's circle,
  ``phi = arccos(1 - dd^2 / (2 r^2))``), and the SEE force from the quasi-static solution at
  the raw encoder angle. The sign of eq. 3.35 is taken in this package's convention (phi > 0
  compresses the SEE). It ignores the glitches, the drive's offset and its lag: a strawman,
  kept only to show what each ingredient of :func:`strong_baseline` is worth.
* :func:`strong_baseline` - what a careful engineer builds without a filter, from the same
  data and the same model:

  1. the encoder through the same streaming glitch filter as the estimator;
  2. the drive's reported length compensated for its lag, ``d_in(t) = d_rep(t + lag)``;
  3. the drive's offset estimated at rest: over a quiet start (``rest`` seconds, swingarm
     still), the median of ``d_in - d_qs(theta)``, ``d_qs`` the quasi-static actuator length at
     the measured angle (the exact statics, no wheel torque);
  4. phi from the exact loop closure at (theta, d_in - offset);
  5. the member forces quasi-static at the measured angle plus the inertia term: the SEA's
     moment carries M(theta) theta'' + M'(theta) theta'^2 / 2 beyond its rest value, with
     theta' and theta'' from a centred local quadratic over ``smooth`` samples (so this
     baseline is offline, it looks ``smooth // 2`` samples ahead);
  6. the wheel load from the member outputs with that acceleration.
"""
from __future__ import annotations

import numpy as np

from ..model.dynamics import CornerModel, member_outputs
from ..model.statics import quasi_static
from .glitch import stream_filter


def phi_eq_3_35(model: CornerModel, theta: np.ndarray, d: np.ndarray) -> np.ndarray:
    """phi [rad] at swingarm angles ``theta`` [rad] and actuator lengths ``d`` [m] by eq. 3.35's
    chord relation (this package's sign convention)."""
    g = model.geometry
    theta = np.asarray(theta, float)
    d0, _, d_phi = g.actuator_length(theta, np.zeros_like(theta))   # R(theta) of eq. 3.35
    dd = np.asarray(d, float) - d0
    r = np.hypot(*g.p2a)
    mag = np.arccos(np.clip(1.0 - dd**2 / (2.0 * r**2), -1.0, 1.0))
    return np.sign(dd) * np.sign(d_phi) * mag


def baseline(model: CornerModel, theta_raw: np.ndarray, d_reported: np.ndarray) -> dict[str, np.ndarray]:
    """The naive baseline: phi (eq. 3.35) and the quasi-static SEE force at the raw angles
    (tension positive)."""
    qs = quasi_static(model, np.asarray(theta_raw, float))
    return {"phi": phi_eq_3_35(model, theta_raw, d_reported), "see_force": qs.member_force}


def _local_derivatives(t: np.ndarray, x: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Value, first and second derivative of a centred least-squares quadratic in time over
    2 half + 1 samples (fewer at the ends)."""
    n = t.size
    val, d1, d2 = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        lo, hi = max(0, i - half), min(n, i + half + 1)
        tt = t[lo:hi] - t[i]
        if tt.size < 3:
            val[i], d1[i], d2[i] = x[i], 0.0, 0.0
            continue
        c = np.polyfit(tt, x[lo:hi], 2)
        val[i], d1[i], d2[i] = c[2], c[1], 2.0 * c[0]
    return val, d1, d2


def strong_baseline(model: CornerModel, encoder_t: np.ndarray, encoder_theta: np.ndarray,
                    actuator_t: np.ndarray, actuator_d: np.ndarray, lag: float = 0.05, rest: float = 1.0,
                    smooth: int = 9, rest_rate: float = 0.02, glitch_k: float = 6.0) -> dict[str, np.ndarray]:
    """The strong baseline (module docstring) at the accepted encoder samples. Returns ``t``,
    ``theta``, ``theta_dot``, ``phi``, ``see_force``, ``actuator_force``, ``go_force``,
    ``wheel_load`` and the estimated ``actuator_offset`` (a constant); raises ValueError when
    the first ``rest`` seconds hold no quiet sample to learn the offset from."""
    et = np.asarray(encoder_t, float)
    eth = np.asarray(encoder_theta, float)
    at = np.asarray(actuator_t, float)
    ad = np.asarray(actuator_d, float)
    if et.size < 3 or at.size < 2:
        raise ValueError("strong baseline: too few encoder or actuator samples")
    glitch = stream_filter(et, eth, k=glitch_k, lookahead=2)
    t, theta_raw = et[~glitch], eth[~glitch]
    theta, theta_dot, theta_ddot = _local_derivatives(t, theta_raw, smooth // 2)
    d_in = np.interp(t + lag, at, ad)
    d_dot = np.gradient(d_in, t)
    qs = quasi_static(model, theta)
    quiet = (t - t[0] <= rest) & (np.abs(theta_dot) < rest_rate)
    if not np.any(quiet):
        raise ValueError(f"strong baseline: no quiet sample in the first {rest} s to learn the drive's offset")
    offset = float(np.median(d_in[quiet] - qs.d[quiet]))
    d = d_in - offset
    k_dyn = model.snapshot(theta, theta_dot, d, d_dot)
    # the inertia term on top of the rest balance, carried by the SEA (massless lever)
    m, dm = model.mass(theta)
    dq = m * theta_ddot + 0.5 * dm * theta_dot**2
    k_qs = model.snapshot_at_phi(theta, qs.phi)
    with np.errstate(divide="ignore", invalid="ignore"):
        see = qs.member_force + dq / k_qs.delta_theta
        act = qs.actuator_force - dq / k_qs.act_dtheta
    wheel = member_outputs(model, k_dyn, theta_ddot)["wheel_load"]
    return {"t": t, "theta": theta, "theta_dot": theta_dot, "phi": k_dyn.phi, "see_force": see,
            "actuator_force": act, "go_force": qs.go_force, "wheel_load": wheel,
            "actuator_offset": np.full(t.size, offset)}
