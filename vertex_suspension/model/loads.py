"""Shared load laws of the corner with a moved wheel point or an extra sprung mass.

These are model-level helpers used by the diagnosis candidates (``diagnosis/candidates.py``)
and by the effects injected into the simulated rover (``sim/injected.py``): one home for the
gravity of a moved wheel centre, the mass terms of the sprung, unsprung and swingarm masses for
a given wheel point, and the nominal wheel point. SI units.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .params import CornerParams

Array = np.ndarray


def grav_wheel(p: CornerParams, wx: Array, wy: Array) -> tuple[Array, Array]:
    """Generalized force and potential of the sprung quarter + swingarm weight for a wheel
    centre (wx, wy) (the swingarm's own centre of mass does not move)."""
    g = p.rover.g
    m = p.sprung_share_mass + p.rover.swingarm_mass
    return g * m * wx, -g * m * wy


def moved_wheel_gravity(p: CornerParams, wx: Array, wy: Array, nx: Array, ny: Array) -> tuple[Array, Array]:
    """Change of the weight's generalized force and potential when the wheel centre sits at
    (wx, wy) instead of the nominal (nx, ny)."""
    q1, v1 = grav_wheel(p, wx, wy)
    q0, v0 = grav_wheel(p, nx, ny)
    return q1 - q0, v1 - v0


def wheel_mass_terms(p: CornerParams, theta: Array, wheel0: tuple[Array, Array]) -> tuple[Array, Array]:
    """M and dM/dtheta of the sprung, unsprung and swingarm masses for a wheel at ``wheel0``
    (swingarm frame); the swingarm inertia about its centre is left out (it cancels)."""
    r = p.rover
    c, s = np.cos(theta), np.sin(theta)
    wx, wy = wheel0[0] * c - wheel0[1] * s, wheel0[0] * s + wheel0[1] * c
    cx, cy = r.swingarm_length / 2 * c, r.swingarm_length / 2 * s
    m_s, m_us, m_sw = p.sprung_share_mass, r.unsprung_mass, r.swingarm_mass
    m = m_s * wx**2 + m_us * wy**2 + m_sw * ((cx - wx) ** 2 + cy**2)
    dm = -2 * m_s * wx * wy + 2 * m_us * wy * wx + m_sw * (2 * (cx - wx) * (wy - cy) + 2 * cy * cx)
    return m, dm


def sprung_mass_terms(p: CornerParams, theta: Array, mass: Array) -> tuple[Array, Array]:
    """M and dM/dtheta of an extra sprung mass (it follows the wheel centre horizontally, as
    the sprung quarter does) for the nominal wheel point."""
    n0 = nominal_wheel0(p)
    c, s = np.cos(theta), np.sin(theta)
    wx, wy = n0[0] * c - n0[1] * s, n0[0] * s + n0[1] * c
    return mass * wx**2, -2.0 * mass * wx * wy


def nominal_wheel0(p: CornerParams) -> tuple[float, float]:
    """The nominal wheel centre in the swingarm frame [m] (caster at its reference angle)."""
    r = p.rover
    k0 = r.caster_angle - r.caster_reference_angle
    return (r.swingarm_length + r.over_wheel_steering_length * np.sin(k0),
            -r.over_wheel_steering_length * np.cos(k0))


def member_zero(p: CornerParams) -> float:
    """Member deflection at which the nominal member law passes through zero force."""
    return 0.0 if p.load_cell else -p.sea.preload_force / p.sea.bushing_rate
