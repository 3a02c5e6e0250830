"""Cross-validated calibration: calibrate on groups of the paper's results, predict the rest.

The unpublished quantities the calibration may move: the 14 mount coordinates of
:mod:`vertex_suspension.tools.calibration` and the caster reference angle (where the over-wheel
structure's tilt is zero), and, as a discrete choice, the GO preload of the validation runs (L3's
1 in, or the 2.3.6 text's "approximately 1.5 in" with the rings keeping the crossover). The
groups that a quasi-static calibration can use:

* ``landmarks``: L4 crossover, L6 zero force, L7 actuator force, L11's two extremes (today's
  calibration targets);
* ``table22``: the mean and standard deviation of Table 2.2 (constant actuator rate);
* ``l14``: chapter 4's identified equivalent lengths, 32.09 / 25.98 in (the wheel centre at
  theta = 0).

Leave one group out: calibrate on the other two, for each preload choice keep the one with the
lower training cost, then predict the held-out group and the results no calibration uses (the
chapter 2 verdict and the 4.1.4 criteria with the rings as before). The dynamic results (L13,
L15) are not part of it: the calibration does not move their parameters.
"""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from scipy.optimize import least_squares

from ...model import units as u
from ...model.dynamics import CornerModel
from ...model.elements import GOSpring, GravityLoad
from ...model.params import ConfigError, parse_config
from ...model.statics import quasi_static, sum_of_moments
from ..calibration import compute as C
from ..landmarks.compute import SWEEP_RANGE_DEG
from ..tune import compute as T
from . import compute as P

GROUPS = ("landmarks", "table22", "l14")
#: held-out predictions: (id, paper, lo, hi)
TARGET_ROWS: dict[str, list[tuple[str, float, float, float]]] = {
    "landmarks": [("L4_crossover_deg", 27.29, 26.79, 27.79), ("L6_zero_deg", 9.23, 8.73, 9.73),
                  ("L7_actuator_lbf", 2000.0, 1800.0, 2200.0), ("L11_min_lbf", -337.81, -422.26, -253.36),
                  ("L11_max_lbf", 935.78, 701.84, 1169.73)],
    "table22": [("T22_mean_lbf", 132.36, 99.27, 165.45), ("T22_std_lbf", 287.90, 215.93, 359.88)],
    "l14": [("L14_swingarm_in", 32.09, 31.09, 33.09), ("L14_over_wheel_in", 25.98, 24.98, 26.98)],
    "never_calibrated": [("ch2_min_moment_in_lbf", 0.0, 0.0, np.inf),
                         ("414_tension_pct", -15.2, -20.2, -10.2), ("414_compression_pct", -20.4, -25.4, -15.4),
                         ("414_slope_pct", -23.9, -28.9, -18.9), ("414_cv_pct", 42.2, 37.2, 47.2)],
}
PRELOADS_IN = (1.0, P.PRELOAD_236_IN)


def _set_preload(raw: Mapping[str, Any], preload_in: float) -> dict[str, Any]:
    out = copy.deepcopy(dict(raw))
    go = out["Gravity_Offset_Spring"]
    k1, k2 = go["spring_constants"]
    keq = 1.0 / (1.0 / k1 + 1.0 / k2)
    go["rate_changeover"] = float(go["rate_changeover"]) + (preload_in - float(go["preload"])) * keq / k2
    go["preload"] = float(preload_in)
    return out


def _with(raw: Mapping[str, Any], x: np.ndarray) -> dict[str, Any]:
    """Mounts (first 14, in) and the caster reference angle (last, rad) applied, strap length and
    actuator range re-derived as the calibration does."""
    out = C._apply(dict(raw), x[:-1])
    out["Rover"]["caster_reference_angle"] = float(x[-1])
    return C._finish(out)


def _fast_terms(raw: Mapping[str, Any]) -> dict[str, float]:
    """The calibration's strap-held (phi = 0) quasi-static quantities: fast, vectorised."""
    cp = next(iter(parse_config(raw, check_geometry=False).corners.values()))
    cp = cp.replace(load_cell=True)
    model = CornerModel(cp)
    g = model.geometry
    lo, hi = np.radians(SWEEP_RANGE_DEG)
    fine = np.linspace(lo, hi, 161)
    d, _, _ = g.actuator_length(fine, np.zeros_like(fine))
    order = np.argsort(d)
    th = np.interp(np.linspace(d.min(), d.max(), 60), d[order], fine[order])
    d0, _, _ = g.actuator_length(th, np.zeros_like(th))
    k = model.snapshot(th, 0.0, d0, 0.0)
    q = GravityLoad(cp).generalized_force(k) + GOSpring(cp).generalized_force(k)
    f = -(q / k.delta_theta) / u.LBF
    lsw, low = P.equivalent_lengths(cp)
    return {"mean": float(f.mean()), "std": float(f.std()), "lsw": lsw, "low": low}


def _residuals(x: np.ndarray, raw: Mapping[str, Any], x0: np.ndarray, groups: Sequence[str]) -> np.ndarray:
    try:
        base = C._residuals(x[:-1], _caster(raw, x[-1]), x0[:-1])
    except (ConfigError, ValueError, FloatingPointError):
        return np.full(_n_res(raw, x0, groups), 1e3)
    res = [base[5:]]                                  # the calibration's geometric penalties
    if "landmarks" in groups:
        res.append(base[:5])
    if "table22" in groups or "l14" in groups:
        t = _fast_terms(_with(raw, x))
        if "table22" in groups:
            res.append(np.array([(t["mean"] - 132.36) / 20.0, (t["std"] - 287.90) / 20.0]))
        if "l14" in groups:
            res.append(np.array([(t["lsw"] - 32.09) / 0.25, (t["low"] - 25.98) / 0.25]))
    res.append(np.array([(x[-1] - x0[-1]) * 0.02 / 0.0254]))     # the same weak pull as the mounts (per in)
    return np.concatenate(res)


_N_CACHE: dict[tuple, int] = {}


def _n_res(raw: Mapping[str, Any], x0: np.ndarray, groups: Sequence[str]) -> int:
    key = tuple(groups)
    if key not in _N_CACHE:
        _N_CACHE[key] = _residuals(x0, raw, x0, groups).size
    return _N_CACHE[key]


def _caster(raw: Mapping[str, Any], angle: float) -> dict[str, Any]:
    out = copy.deepcopy(dict(raw))
    out["Rover"]["caster_reference_angle"] = float(angle)
    return out


@dataclass
class Fit:
    groups: tuple[str, ...]
    preload_in: float
    raw: dict[str, Any]
    cost: float
    seconds: float


def calibrate_on(raw: Mapping[str, Any], groups: Sequence[str], preload_in: float, max_nfev: int = 400) -> Fit:
    """Fit the mounts and the caster reference angle to the listed groups (bounded least squares
    from the configured values, as :func:`vertex_suspension.tools.calibration.compute.calibrate`)."""
    t0 = time.perf_counter()
    start = _set_preload(raw, preload_in)
    x0 = np.array([start[s][k][i] for s, k, i in C.FREE] + [start["Rover"]["caster_reference_angle"]], float)
    lo = np.concatenate([x0[:-1] - 12.0, [np.radians(-10.0)]])
    hi = np.concatenate([x0[:-1] + 12.0, [np.radians(35.0)]])
    sol = least_squares(_residuals, x0, args=(start, x0, tuple(groups)), bounds=(lo, hi), max_nfev=max_nfev,
                        x_scale=np.concatenate([np.ones(14), [0.05]]))
    x = np.concatenate([np.round(sol.x[:-1], 3), [round(float(sol.x[-1]), 6)]])
    return Fit(tuple(groups), preload_in, _with(start, x), float(sol.cost), time.perf_counter() - t0)


def _safe(fn: Callable[[], Any], n: int) -> Any:
    try:
        return fn()
    except (ConfigError, ValueError, FloatingPointError, ZeroDivisionError):
        return (float("nan"),) * n if n > 1 else float("nan")


def predictions(raw: Mapping[str, Any], n: int = 200) -> dict[str, float]:
    """Every quantity of :data:`TARGET_ROWS` from the exact model of a configuration (NaN where
    the configuration has no answer, e.g. no quasi-static equilibrium: counted as a miss)."""
    from ..landmarks import compute as L

    try:
        cfg = parse_config(raw, check_geometry=False)
    except ConfigError:
        return {rid: float("nan") for rows in TARGET_ROWS.values() for rid, *_ in rows}
    fr = cfg.corner("fr")

    def landmark_values() -> tuple[float, ...]:
        v = L.compute(fr)
        return (v["crossover_deg"], v["see_zero_force_deg"], v["actuator_force_at_35_90_deg_lbf"],
                v["see_force_range_lbf"][0], v["see_force_range_lbf"][1])

    out: dict[str, float] = dict(zip(("L4_crossover_deg", "L6_zero_deg", "L7_actuator_lbf", "L11_min_lbf",
                                      "L11_max_lbf"), _safe(landmark_values, 5)))

    def stats() -> tuple[float, float]:
        _, f = P.sweep_profile(fr, n, "actuator")
        return float(f.mean()), float(f.std())

    out["T22_mean_lbf"], out["T22_std_lbf"] = _safe(stats, 2)
    out["L14_swingarm_in"], out["L14_over_wheel_in"] = _safe(lambda: P.equivalent_lengths(fr), 2)
    see = fr.replace(load_cell=False)
    theta = np.linspace(*see.rover.swingarm_range, 121)
    out["ch2_min_moment_in_lbf"] = _safe(
        lambda: float(sum_of_moments(CornerModel(see), theta).m_total.min() / u.IN_LBF), 1)
    th = T.sweep(n)
    deg = np.degrees(th)

    def inverted() -> tuple[float, ...]:
        swapped = T.apply_settings(fr, {"k_upper": 400.0, "k_lower": 200.0})
        cb = T.criteria(deg, quasi_static(CornerModel(fr), th).member_force / u.LBF)
        ca = T.criteria(deg, quasi_static(CornerModel(swapped), th).member_force / u.LBF)
        ch = [float(100.0 * (ca[k] - cb[k]) / abs(cb[k])) if cb[k] else float("nan")
              for k in ("max_tension_lbf", "max_compression_lbf", "mean_slope_lbf_per_deg")]
        return (*ch, float(100.0 * ca["slope_cv"] / cb["slope_cv"]))

    vals = _safe(inverted, 4)
    for name, v in zip(("414_tension_pct", "414_compression_pct", "414_slope_pct", "414_cv_pct"), vals):
        out[name] = v
    return out


def score(pred: Mapping[str, float], group: str) -> list[dict[str, Any]]:
    rows = []
    for rid, paper, lo, hi in TARGET_ROWS[group]:
        val = pred.get(rid)
        ok = val is not None and np.isfinite(val) and lo <= val <= hi
        rows.append({"id": rid, "paper": paper, "model": val, "tolerance": [lo, hi], "within": bool(ok)})
    return rows


def cross_validate(raw: Mapping[str, Any], groups: Sequence[str] = GROUPS, preloads: Sequence[float] = PRELOADS_IN,
                   max_nfev: int = 400, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Leave one group out; returns the folds, the held-out counts of the chosen calibration and of
    today's default configuration, and which one to use as the default."""
    default_pred = predictions(raw)
    folds = []
    cv_within = default_within = total = 0
    for held in groups:
        train = [g for g in groups if g != held]
        fits = []
        for pre in preloads:
            try:
                fits.append(calibrate_on(raw, train, pre, max_nfev))
            except (ConfigError, ValueError) as exc:
                if progress:
                    progress(f"fold {held}, preload {pre}: refused ({exc})")
        best = min(fits, key=lambda f: f.cost)
        try:
            parse_config(best.raw)                       # the chosen configuration must be feasible
            feasible = True
        except ConfigError:
            feasible = False
        pred = predictions(best.raw)
        held_rows = score(pred, held) + score(pred, "never_calibrated")
        base_rows = score(default_pred, held) + score(default_pred, "never_calibrated")
        n_cv = sum(r["within"] for r in held_rows) if feasible else 0
        n_def = sum(r["within"] for r in base_rows)
        cv_within += n_cv
        default_within += n_def
        total += len(held_rows)
        folds.append({"held_out": held, "trained_on": train, "preload_in": best.preload_in,
                      "training_cost": best.cost, "costs": {f"{f.preload_in:g}": f.cost for f in fits},
                      "feasible": feasible,
                      "caster_reference_deg": float(np.degrees(best.raw["Rover"]["caster_reference_angle"])),
                      "held_out_rows": held_rows, "default_rows": base_rows,
                      "within": n_cv, "default_within": n_def, "seconds": sum(f.seconds for f in fits)})
        if progress:
            progress(f"fold {held}: calibrated {n_cv} / default {n_def} of {len(held_rows)} held out")
    change = cv_within > default_within
    return {"folds": folds, "held_out_total": total, "cross_validated_within": cv_within,
            "default_within": default_within, "default_changes": change,
            "default": ("the cross-validated calibration predicts more held-out results" if change else
                        "config/vertex.yaml as it is: no cross-validated calibration predicts more held-out results")}
