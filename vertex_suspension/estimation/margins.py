"""Stability margins the chassis-leveling controller consumes.

Per corner, from the estimated state, each with its one-sigma (unscented transform of the
filter covariance) and a validity flag:

* ``sag_margin`` [N m]: the extra moment about the pivot before the SEE compresses (chapter 2:
  the SEE preload not yet used, times the SEA transmission |d delta/d theta|). Negative: the
  SEE is compressed, the corner sags. Not defined where a load cell replaces the SEE.
* ``actuator_margin`` [N]: the PA-17 rating minus the actuator force magnitude.
* ``tension_margin`` [N]: the retention strap's tension rating minus the SEE tension.
* ``travel_margin_low`` / ``travel_margin_high`` [rad]: distance to the kinematic limits.

Vehicle level (:mod:`vertex_suspension.estimation.vehicle`): the wheel loads and a tip-over
margin (force-angle measure).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import units as u
from ..model.dynamics import CornerModel, member_outputs

MARGINS = ("sag_margin", "actuator_margin", "tension_margin", "travel_margin_low", "travel_margin_high")


@dataclass(frozen=True)
class MarginSettings:
    strap_tension_rating: float = 1500.0 * u.LBF   #: retention strap + bushings, assumed [N]
    max_theta_sigma: float = np.radians(1.0)       #: margins are invalid above this uncertainty
    max_force_sigma: float = 300.0 * u.LBF         #: ... or above this force-margin uncertainty
    max_moment_sigma: float = 3300.0 * u.IN_LBF    #: ... or above this sag-margin uncertainty


def margin_values(model: CornerModel, theta, theta_dot, d, d_dot, settings: MarginSettings = MarginSettings()):
    """The five margins for arrays of states (vectorised, so sigma points pass through)."""
    p = model.params
    k = model.snapshot(theta, theta_dot, d, d_dot)
    o = member_outputs(model, k)
    lo, hi = p.rover.swingarm_range
    compression = -o["see_force"]
    if p.load_cell:
        sag = np.full(np.shape(theta), np.nan)
    else:
        sag = (p.sea.preload_force - compression) * np.abs(k.delta_theta)
    return np.column_stack([
        sag,
        p.sea.actuator_force_rating - np.abs(o["actuator_force"]),
        settings.strap_tension_rating - o["see_force"],
        np.asarray(theta) - lo,
        hi - np.asarray(theta),
    ])


@dataclass
class CornerMargins:
    values: dict[str, float]
    sigmas: dict[str, float]
    valid: dict[str, bool]
    reasons: dict[str, str]


def corner_margins(estimator, t: float | None = None,
                   settings: MarginSettings = MarginSettings(),
                   pred: tuple[np.ndarray, np.ndarray] | None = None) -> CornerMargins | None:
    """Margins of a :class:`~vertex_suspension.estimation.corner.CornerEstimator`'s state,
    at the filter time or predicted to ``t``. ``pred``: the caller's ``estimator.predicted(t)``
    if it has it already (the same prediction, not computed twice)."""
    est = estimator
    if not est.initialised or est.t is None:
        return None
    t = est.t if t is None else t
    if pred is None:
        pred = est.predicted(t)
    if pred is None:
        return None
    x, P = pred
    model = est.model
    f = est.ufilter
    saved = est.t
    est.t = t
    try:
        sig = f.points_fn.sigma_points(x, P)
        pv = est.fast_pv() if hasattr(est, "fast_pv") else None
        if pv is not None:
            out = est._fast_eval(pv, sig, settings.strap_tension_rating)[:, 10:15]
        else:
            d, v = est._d(sig)
            with np.errstate(invalid="ignore"):
                out = margin_values(model, sig[:, 0], sig[:, 1], d, v, settings)
    finally:
        est.t = saved
    mean = f.Wm @ out
    dev = out - mean
    sig_out = np.sqrt(np.maximum(np.diag((dev.T * f.Wc) @ dev), 0.0))
    values = dict(zip(MARGINS, map(float, mean)))
    sigmas = dict(zip(MARGINS, map(float, sig_out)))
    th_sig = float(np.sqrt(P[0, 0]))
    valid, reasons = {}, {}
    for name in MARGINS:
        why = ""
        if not np.isfinite(values[name]):
            why = "load cell fitted: the corner cannot sag" if name == "sag_margin" else "not finite"
        elif th_sig > settings.max_theta_sigma:
            why = f"theta uncertainty {np.degrees(th_sig):.2f} deg above limit"
        elif name == "sag_margin" and sigmas[name] > settings.max_moment_sigma:
            why = "sag-margin uncertainty above limit"
        elif name in ("actuator_margin", "tension_margin") and sigmas[name] > settings.max_force_sigma:
            why = "force uncertainty above limit"
        valid[name] = why == ""
        reasons[name] = why
    return CornerMargins(values, sigmas, valid, reasons)
