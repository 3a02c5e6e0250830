"""Choose the mount coordinates the dissertation does not give, from its landmarks.

The dissertation publishes no mount coordinates. This fit starts from a hand sketch of the
corner (Figure 2.7/3.4 proportions) and moves the GO damper mounts, the actuator's swingarm
mount, the transfer-lever pivot and arms and the SEE lower mount, by bounded least squares,
until the quasi-static model reproduces the model-side landmarks of ``landmarks.md``:

* L4: the GO damper deflects 9.3125 in (errata 2) at theta = 27.29 deg;
* L6: the SEE force is zero at 9.23 deg;
* L7: the actuator carries 2000 lbf of tension at 35.90 deg;
* L11: the SEE force is -337.81 lbf at -10.63 deg and +935.78 lbf at 35.90 deg;
* L2: the GO damper stays compressed, within its 14 in stroke, over the whole travel;
* L1: the actuator's full extension sets the lower limit -13.8 deg, and its 8 in stroke
  reaches the hard stop at 45 deg;

with a weak pull towards the sketch so that the solution stays a plausible layout (the
problem is under-determined) and penalties that keep the lever out of toggle. Masses, rates,
lengths and settings (L3, L5, L8, L9, L10) are inputs, not fitted. The SEE strap length and
the actuator's length range follow from the fitted mounts.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from ...model import units as u
from ...model.dynamics import CornerModel
from ...model.elements import GOSpring, GravityLoad
from ...model.params import parse_config

#: (section, key, index) of every fitted coordinate, inches
FREE = [
    ("Gravity_Offset_Spring", "chassis_mounting_point", 0), ("Gravity_Offset_Spring", "chassis_mounting_point", 1),
    ("Gravity_Offset_Spring", "swingarm_mounting_point", 0), ("Gravity_Offset_Spring", "swingarm_mounting_point", 1),
    ("Prismatic_SEA", "actuator_mounting_point", 0), ("Prismatic_SEA", "actuator_mounting_point", 1),
    ("Prismatic_SEA", "pivot_mount", 0), ("Prismatic_SEA", "pivot_mount", 1),
    ("Prismatic_SEA", "pivot_actSide", 0), ("Prismatic_SEA", "pivot_actSide", 1),
    ("Prismatic_SEA", "pivot_springSide", 0), ("Prismatic_SEA", "pivot_springSide", 1),
    ("Prismatic_SEA", "lower_spring_mount_xy", 0), ("Prismatic_SEA", "lower_spring_mount_xy", 1),
]

TARGETS = {
    "crossover_deg": 27.29, "see_zero_deg": 9.23, "actuator_35_90_lbf": 2000.0,
    "see_min_lbf": -337.81, "see_max_lbf": 935.78,
}


@dataclass(frozen=True)
class CalibrationResult:
    raw: dict[str, Any]         #: configuration mapping with the fitted coordinates
    cost: float
    residuals: np.ndarray
    start: np.ndarray
    solution: np.ndarray


def _apply(raw: dict[str, Any], x: np.ndarray) -> dict[str, Any]:
    out = copy.deepcopy(raw)
    for (sec, key, i), v in zip(FREE, x):
        pair = list(out[sec][key])
        pair[i] = float(v)
        out[sec][key] = pair
    return out


def _finish(raw: dict[str, Any]) -> dict[str, Any]:
    """Set the SEE strap length and the actuator range implied by the mounts."""
    cfg = parse_config(raw, check_geometry=False)
    cp = next(iter(cfg.corners.values()))
    model = CornerModel(cp)
    g = model.geometry
    lo, _ = cp.rover.swingarm_range
    d_max, _, _ = g.actuator_length(np.array(lo), np.array(0.0))
    out = copy.deepcopy(raw)
    out["Prismatic_SEA"]["uncompressed_length"] = round(float(g.see_length0 / u.IN), 4)
    stroke = out["Prismatic_SEA"]["max_length"] - out["Prismatic_SEA"]["min_length"]
    out["Prismatic_SEA"]["max_length"] = round(float(d_max / u.IN), 4)
    out["Prismatic_SEA"]["min_length"] = round(float(d_max / u.IN) - stroke, 4)
    return out


def _residuals(x: np.ndarray, raw: dict[str, Any], x0: np.ndarray) -> np.ndarray:
    cand = _finish(_apply(raw, x))
    cfg = parse_config(cand, check_geometry=False)
    cp = next(iter(cfg.corners.values()))
    model = CornerModel(cp)
    g = model.geometry
    lo, hi = cp.rover.swingarm_range
    th = np.radians([27.29, 9.23, -10.63, 35.90])
    d0, d_theta, d_phi = g.actuator_length(th, np.zeros_like(th))
    k = model.snapshot(th, 0.0, d0, 0.0)
    q_rest = GravityLoad(cp).generalized_force(k) + GOSpring(cp).generalized_force(k)
    compression = q_rest / k.delta_theta          # strap-held SEE (phi = 0)
    see_t = -compression / u.LBF
    act_t = q_rest / d_theta / u.LBF
    res = [
        (k.go_deflection[0] - cp.go.crossover_deflection) / u.IN * 20.0,
        see_t[1] / 20.0,
        (see_t[2] - TARGETS["see_min_lbf"]) / 20.0,
        (see_t[3] - TARGETS["see_max_lbf"]) / 20.0,
        (act_t[3] - TARGETS["actuator_35_90_lbf"]) / 40.0,
    ]
    tt = np.linspace(lo, hi, 60)
    dt, dtt, dtp = g.actuator_length(tt, np.zeros_like(tt))
    lg, _ = g.go_length(tt)
    defl = (cp.go.uncompressed_length - lg) / u.IN
    res += list(np.maximum(0.5 - defl, 0.0) * 10.0) + list(np.maximum(defl - 13.5, 0.0) * 10.0)
    stroke = (cp.sea.max_length - cp.sea.min_length) / u.IN
    res.append(max(0.0, (dt.max() - dt.min()) / u.IN - stroke + 0.25) * 10.0)
    r_a = np.hypot(*cp.sea.pivot_act_side) / u.IN
    res += list(np.maximum(0.35 * r_a - np.abs(dtp) / u.IN, 0.0) * 10.0)   # away from toggle
    res += list(np.maximum(2.0 - np.abs(dtt) / u.IN, 0.0) * 10.0)          # actuator moment arm
    res += list((x - x0) * 0.02)
    return np.asarray(res, float)


def calibrate(raw: dict[str, Any]) -> CalibrationResult:
    """Fit :data:`FREE` to the landmarks, starting from the coordinates in ``raw``."""
    x0 = np.array([raw[s][k][i] for s, k, i in FREE], float)
    sol = least_squares(_residuals, x0, args=(raw, x0), x_scale=1.0, max_nfev=4000,
                        bounds=(x0 - 12.0, x0 + 12.0))
    fitted = _finish(_apply(raw, np.round(sol.x, 3)))
    return CalibrationResult(fitted, float(sol.cost), sol.fun, x0, np.round(sol.x, 3))
