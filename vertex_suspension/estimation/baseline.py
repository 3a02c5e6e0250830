"""The baseline a user has today, for comparison with the filter.

phi from the raw encoder angle and the drive's reported actuator length through the
dissertation's chord relation (eq. 3.35: the change in actuator length from its phi = 0
value treated as a chord of the lever's circle, ``phi = arccos(1 - dd^2 / (2 r^2))``), and the
SEE force from the quasi-static solution at the raw encoder angle (chapter 2/4's quasi-static
assumption). The sign of eq. 3.35 is taken in this package's convention (phi > 0 compresses
the SEE) so that only the approximation, the raw data and the drive's offset differ.
"""
from __future__ import annotations

import numpy as np

from ..model.dynamics import CornerModel
from ..model.statics import quasi_static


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
    """phi (eq. 3.35) and the quasi-static SEE force at the raw angles (tension positive)."""
    qs = quasi_static(model, np.asarray(theta_raw, float))
    return {"phi": phi_eq_3_35(model, theta_raw, d_reported), "see_force": qs.member_force}
