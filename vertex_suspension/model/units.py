"""Unit conversions, done once at the configuration boundary.

Everything inside the package is SI (m, kg, s, N, rad), as on every ROS topic (REP-103).
The dissertation quotes masses as *weights* in lbs (errata 9): a weight of W lbf is a mass of
W * LB_MASS kg (one pound-mass weighs one pound-force in standard Earth gravity), whatever
``planet_g`` is; gravity is applied separately as ``planet_g * G0``.
"""
from __future__ import annotations

import math

IN = 0.0254                    #: metres per inch
LBF = 4.4482216152605          #: newtons per pound-force
LB_MASS = 0.45359237           #: kilograms per pound-mass (weight in lbf on Earth)
G0 = 9.80665                   #: standard gravity, m/s^2
IN_LBF = IN * LBF              #: newton-metres per inch-pound-force
LBF_PER_IN = LBF / IN          #: N/m per lbf/in
DEG = math.pi / 180.0          #: radians per degree


def damping_coeff_to_si(c_imperial: float, exponent: float) -> float:
    """Convert c of ``F = c |v|^(n+1) sgn v`` from lbf/(in/s)^(n+1) to N/(m/s)^(n+1).

    The unit of a nonlinear damping coefficient depends on its exponent n (errata 10), so
    the conversion needs n: F_N = LBF * c * (v_m / IN)^(n+1).
    """
    return c_imperial * LBF / IN ** (exponent + 1.0)


def damping_coeff_from_si(c_si: float, exponent: float) -> float:
    """Inverse of :func:`damping_coeff_to_si`."""
    return c_si * IN ** (exponent + 1.0) / LBF
