"""Model-side landmarks of the as-built FR corner beside their published values (landmarks.md).

The text table is :mod:`.report`, the command line :mod:`.cli`."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import brentq

from ...model import units as u
from ...model.dynamics import CornerModel
from ...model.elements import dual_rate_force
from ...model.params import CornerParams
from ...model.statics import quasi_static, sum_of_moments

SWEEP_RANGE_DEG = (-10.63, 35.90)   #: FR range in the 5-cycle sweep (L12)


@dataclass(frozen=True)
class Landmark:
    id: str
    quantity: str
    model: Any
    published: Any
    tolerance: str
    ok: bool


def _root(f, lo: float, hi: float, n: int = 400) -> float:
    x = np.linspace(lo, hi, n)
    y = f(x)
    idx = np.where(np.sign(y[:-1]) != np.sign(y[1:]))[0]
    if idx.size == 0:
        return float("nan")
    i = idx[0]
    return float(brentq(lambda s: float(f(np.array([s]))[0]), x[i], x[i + 1], xtol=1e-12))


def compute(p: CornerParams) -> dict[str, Any]:
    """Every model-side landmark as one JSON-ready mapping (dissertation units)."""
    model = CornerModel(p)
    g = model.geometry
    lo, hi = p.rover.swingarm_range
    go = p.go
    theta = np.linspace(lo, hi, 1001)
    length, _ = g.go_length(theta)
    defl = (go.uncompressed_length - length)
    cross = _root(lambda t: (go.uncompressed_length - g.go_length(t)[0]) - go.crossover_deflection, lo, hi)
    qs = lambda t: quasi_static(model, t).member_force  # noqa: E731
    zero = _root(qs, lo, hi, 200)
    sweep = np.radians(np.linspace(*SWEEP_RANGE_DEG, 400))
    q_sweep = quasi_static(model, sweep)
    act = quasi_static(model, np.radians([35.90])).actuator_force[0]
    eps = 1e-6
    xc = go.crossover_deflection
    rate_below = (dual_rate_force(xc - eps, go) - dual_rate_force(xc - 2 * eps, go)) / eps
    rate_above = (dual_rate_force(xc + 2 * eps, go) - dual_rate_force(xc + eps, go)) / eps
    ms = sum_of_moments(model, theta)
    d0, _, _ = g.actuator_length(np.array([lo, hi]), np.zeros(2))
    height = g.pivot_height(np.array([lo, hi]))
    return {
        "corner": p.corner,
        "load_cell": p.load_cell,
        "planet_g": p.rover.planet_g,
        "travel_deg": [round(float(np.degrees(lo)), 4), round(float(np.degrees(hi)), 4)],
        "actuator_length_over_travel_in": [round(float(d0.max() / u.IN), 4), round(float(d0.min() / u.IN), 4)],
        "actuator_stroke_in": round(p.sea.stroke / u.IN, 4),
        "crossover_deg": None if np.isnan(cross) else round(float(np.degrees(cross)), 4),
        "go_crossover_deflection_in": round(xc / u.IN, 6),
        "see_zero_force_deg": None if np.isnan(zero) else round(float(np.degrees(zero)), 4),
        "go_rate_below_lbf_per_in": round(float(rate_below / u.LBF_PER_IN), 4),
        "go_rate_above_lbf_per_in": round(float(rate_above / u.LBF_PER_IN), 4),
        "go_min_deflection_in": round(float(defl.min() / u.IN), 4),
        "go_max_deflection_in": round(float(defl.max() / u.IN), 4),
        "go_travel_in": round(go.travel / u.IN, 4),
        "actuator_force_at_35_90_deg_lbf": round(float(act / u.LBF), 2),
        "see_force_range_lbf": [round(float(q_sweep.member_force.min() / u.LBF), 2),
                                round(float(q_sweep.member_force.max() / u.LBF), 2)],
        "see_compression_threshold_lbf": round(p.sea.preload_force / u.LBF, 2),
        "weights_lbf": {"total": round(p.rover.total_mass / u.LB_MASS, 2),
                        "sprung": round(p.rover.sprung_mass / u.LB_MASS, 2),
                        "unsprung_per_wheel": round(p.rover.unsprung_mass / u.LB_MASS, 2),
                        "swingarm": round(p.rover.swingarm_mass / u.LB_MASS, 2)},
        "lengths_in": {"swingarm": round(p.rover.swingarm_length / u.IN, 4),
                       "over_wheel": round(p.rover.over_wheel_steering_length / u.IN, 4),
                       "caster_deg": round(float(np.degrees(p.rover.caster_angle)), 4),
                       "caster_reference_deg": round(float(np.degrees(p.rover.caster_reference_angle)), 4)},
        "chassis_height_change_in": round(float((height[0] - height[1]) / u.IN), 3),
        "moment_margin_min_in_lbf": round(float(ms.m_total.min() / u.IN_LBF), 1),
        "stable": ms.stable,
        "moment_margin_min_kinematic_in_lbf": round(float(ms.m_total_kinematic.min() / u.IN_LBF), 1),
        "stable_kinematic": ms.stable_kinematic,
    }


def table(v: dict[str, Any]) -> list[Landmark]:
    """Each landmark with its published value and whether the model is within tolerance."""
    def near(x: float | None, ref: float, tol: float) -> bool:
        return x is not None and bool(abs(x - ref) <= tol)

    lo, hi = v["see_force_range_lbf"]
    return [
        Landmark("L1", "swingarm travel [deg]", v["travel_deg"], [-13.8, 45.0], "+-0.05 deg",
                 near(v["travel_deg"][0], -13.8, 0.05) and near(v["travel_deg"][1], 45.0, 0.05)),
        Landmark("L2", "GO deflection over travel [in] (stroke 14)", [v["go_min_deflection_in"], v["go_max_deflection_in"]],
                 "0 < x < 14", "inside", v["go_min_deflection_in"] > 0 and v["go_max_deflection_in"] < v["go_travel_in"]),
        Landmark("L4", "GO crossover angle [deg]", v["crossover_deg"], 27.29, "+-0.5 deg", near(v["crossover_deg"], 27.29, 0.5)),
        Landmark("L4", "GO crossover deflection [in]", v["go_crossover_deflection_in"], 9.3125, "+-0.001 in",
                 near(v["go_crossover_deflection_in"], 9.3125, 1e-3)),
        Landmark("L5", "GO rate below crossover [lbf/in]", v["go_rate_below_lbf_per_in"], 133.33, "+-0.01",
                 near(v["go_rate_below_lbf_per_in"], 133.333, 0.01)),
        Landmark("L5", "GO rate above crossover [lbf/in]", v["go_rate_above_lbf_per_in"], 400.0, "+-0.01",
                 near(v["go_rate_above_lbf_per_in"], 400.0, 0.01)),
        Landmark("L6", "SEE zero-force angle [deg]", v["see_zero_force_deg"], 9.23, "+-0.5 deg", near(v["see_zero_force_deg"], 9.23, 0.5)),
        Landmark("L7", "actuator force at 35.90 deg [lbf, tension +]", v["actuator_force_at_35_90_deg_lbf"], 2000.0,
                 "+-10 %", near(v["actuator_force_at_35_90_deg_lbf"], 2000.0, 200.0)),
        Landmark("L7", "actuator stroke [in]", v["actuator_stroke_in"], 8.0, "exact", near(v["actuator_stroke_in"], 8.0, 1e-9)),
        Landmark("L8", "SEE compresses above [lbf]", v["see_compression_threshold_lbf"], 550.0, "+-1", near(v["see_compression_threshold_lbf"], 550.0, 1.0)),
        Landmark("L9", "weights total/sprung/unsprung/swingarm [lbf]",
                 [v["weights_lbf"][k] for k in ("total", "sprung", "unsprung_per_wheel", "swingarm")],
                 [2600.0, 1400.0, 250.0, 50.0], "exact",
                 [v["weights_lbf"][k] for k in ("total", "sprung", "unsprung_per_wheel", "swingarm")] == [2600.0, 1400.0, 250.0, 50.0]),
        Landmark("L10", "swingarm / over-wheel length [in], caster [deg]",
                 [v["lengths_in"]["swingarm"], v["lengths_in"]["over_wheel"], v["lengths_in"]["caster_deg"]],
                 [34.5, 28.0, 0.0], "exact; caster about 0",
                 [v["lengths_in"]["swingarm"], v["lengths_in"]["over_wheel"]] == [34.5, 28.0]
                 and abs(v["lengths_in"]["caster_deg"]) <= 2.0),
        Landmark("L11", "quasi-static SEE force over -10.63..35.90 deg [lbf]", [lo, hi], [-337.81, 935.78], "+-25 %",
                 near(lo, -337.81, 0.25 * 337.81) and near(hi, 935.78, 0.25 * 935.78)),
        Landmark("ch2", "sum of moments min, eq. 2.6 wheel moment [in lbf]", v["moment_margin_min_in_lbf"],
                 "stable if >= 0", "verdict", v["stable"]),
        Landmark("ch2", "sum of moments min, kinematic wheel moment [in lbf]", v["moment_margin_min_kinematic_in_lbf"],
                 "stable if >= 0", "verdict", v["stable_kinematic"]),
    ]
