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

import math
from dataclasses import dataclass

import numpy as np

from ..model import units as u
from ..model.dynamics import CornerModel, member_outputs

MARGINS = ("sag_margin", "actuator_margin", "tension_margin", "travel_margin_low", "travel_margin_high")


@dataclass(frozen=True)
class MarginSettings:
    """The strap's rating and the uncertainties above which a margin is not valid (SI)."""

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


#: why a margin is not valid (:func:`margin_fault`): none, not finite, the swingarm angle too
#: uncertain, the margin itself too uncertain
MARGIN_OK, MARGIN_NOT_FINITE, MARGIN_THETA_SIGMA, MARGIN_SIGMA = 0, 1, 2, 3
#: for each margin, the entry of :func:`margin_limits` that bounds its one-sigma (-1: none)
_SIGMA_LIMIT = (2, 1, 1, -1, -1)


def margin_limits(settings: MarginSettings) -> np.ndarray:
    """The validity limits as :func:`margin_fault` reads them: (max_theta_sigma,
    max_force_sigma, max_moment_sigma)."""
    return np.array([settings.max_theta_sigma, settings.max_force_sigma, settings.max_moment_sigma], float)


def margin_fault(k, value, sigma, theta_sigma, limits):
    """Why margin k (:data:`MARGINS` order) with ``value`` and one-sigma ``sigma`` is not valid
    at a swingarm-angle one-sigma ``theta_sigma``: :data:`MARGIN_OK` (valid) or the first fault
    found. The one home of margin validity: plain Python that numba also compiles (the
    compiled frames run it, :func:`~.frames.write_row`)."""
    if not math.isfinite(value):
        return MARGIN_NOT_FINITE
    if theta_sigma > limits[0]:
        return MARGIN_THETA_SIGMA
    lim = _SIGMA_LIMIT[k]
    if lim >= 0 and sigma > limits[lim]:
        return MARGIN_SIGMA
    return MARGIN_OK


def _reason(k: int, fault: int, theta_sigma: float) -> str:
    if fault == MARGIN_NOT_FINITE:
        return "load cell fitted: the corner cannot sag" if k == 0 else "not finite"
    if fault == MARGIN_THETA_SIGMA:
        return f"theta uncertainty {np.degrees(theta_sigma):.2f} deg above limit"
    if fault == MARGIN_SIGMA:
        return "sag-margin uncertainty above limit" if k == 0 else "force uncertainty above limit"
    return ""


@dataclass
class CornerMargins:
    """The five margins of one corner, each with its one-sigma, validity and the reason it is
    not valid ("" where valid)."""

    values: dict[str, float]
    sigmas: dict[str, float]
    valid: dict[str, bool]
    reasons: dict[str, str]


def margins_from(values: np.ndarray, sigmas: np.ndarray, theta_sigma: float,
                 settings: MarginSettings = MarginSettings()) -> CornerMargins:
    """:class:`CornerMargins` of the margins' means and one-sigma values (:data:`MARGINS`
    order) at a swingarm-angle one-sigma ``theta_sigma``."""
    lim = margin_limits(settings)
    vals = [float(v) for v in values]
    sigs = [float(v) for v in sigmas]
    reasons = {name: _reason(k, margin_fault(k, vals[k], sigs[k], theta_sigma, lim), theta_sigma)
               for k, name in enumerate(MARGINS)}
    return CornerMargins(dict(zip(MARGINS, vals)), dict(zip(MARGINS, sigs)),
                         {k: r == "" for k, r in reasons.items()}, reasons)


def corner_margins(estimator, t: float | None = None,
                   settings: MarginSettings = MarginSettings(),
                   pred: tuple[np.ndarray, np.ndarray] | None = None) -> CornerMargins | None:
    """Margins of a :class:`~vertex_suspension.estimation.corner.CornerEstimator`'s state,
    at the filter time or predicted to ``t``: the unscented transform of the state (x, P) at t
    through the margin laws (:meth:`~.corner.CornerEstimator.summary`). ``pred``: the caller's
    ``estimator.predicted(t)`` if it has it already (the same prediction, not computed twice)."""
    est = estimator
    if not est.initialised or est.t is None:
        return None
    t = est.t if t is None else t
    if pred is None:
        pred = est.predicted(t)
    if pred is None:
        return None
    x, P = pred
    mean, sd = est.summary(t, x, P, settings.strap_tension_rating)
    a = len(mean) - 1 - len(MARGINS)          # the margins' place in the row (frames.ROW)
    return margins_from(mean[a:a + len(MARGINS)], sd[a:a + len(MARGINS)], float(np.sqrt(P[0, 0])), settings)
