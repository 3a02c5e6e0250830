"""The load-cell member's rate learned online, where it is observable, and the outputs it corrects.

On a corner with a load cell the member's force F is measured, and its deflection x follows from
the swingarm angle and the drive's length through the kinematics, up to the drive's power-cycle
offset. So the member's compliance is a regression, x_kin(theta, d_in) = a F + c, with a = 1/k
and the intercept c absorbing the offset (dx/dd is nearly constant over the travel). At rest one
pose gives one point and a is not determined: the prior (the rate known to +-30 %) is all there
is. Once the force changes (an impulse, a sweep) the points spread and a is learned.

The nominal filter, whose member has the nominal rate, puts a rate error into its offset state
and reads phi, the offset and the actuator force through the wrong deflection. Those outputs are
corrected here, to first order in u = k0 / k - 1 (the deflection under a given force is linear
in u), with the consider table's sensitivity to the rate (:mod:`.consider`): q + c_q(theta) u /
u_ref, and their variance gets c_q(theta)^2 sigma_u^2 / u_ref^2, where u_ref is the table's
one-sigma step. At rest that is the static consider term; once the rate is learned it shrinks
to the estimate's standard error.

The regression is Bayesian (a Gaussian prior on u, ``prior_sigma``) with the noise variance
taken from its own residuals; the standard error is inflated by ``correlation`` (the residuals
of a filter-smoothed angle are correlated over about that many samples). Only samples whose
force has moved by ``excitation_force`` within ``excitation_window`` are taken: at rest the
points add nothing but the noise's weight. A residual RMS above ``misfit_force``, or a
significant quadratic term, says the member is not a linear spring (a progressive bushing, a
gap): :attr:`MemberRate.misfit`; the outputs read through it are then not valid.

Tested on SYNTHETIC data only: the matrix's truths are this package's model with the rate
changed (or an effect added).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..model.dynamics import CornerModel


@dataclass(frozen=True)
class MemberRateSettings:
    prior_sigma: float = 0.3          #: one-sigma of u = k0/k - 1 before any data (the rate to +-30 %)
    correlation: float = 10.0         #: samples over which the residuals are correlated (se x sqrt)
    excitation_window: float = 0.5    #: s
    excitation_force: float = 130.0   #: N (10 x the load cell's one-sigma)
    misfit_force: float = 150.0       #: N, residual RMS above which the linear member does not fit
    misfit_t: float = 4.0             #: |t| of a quadratic term above which it does not either
    min_points: int = 20              #: excited samples before the data count
    #: one-sigma floor of u from the data: the regression's own bias (the drive's lag
    #: compensation, the member's damping during an impulse) was measured at 0.013-0.02 on
    #: single impulses with the rate known (SYNTHETIC)
    floor: float = 0.02

    def __post_init__(self) -> None:
        for name in ("prior_sigma", "correlation", "excitation_window", "misfit_force"):
            v = getattr(self, name)
            if not (v > 0.0 and math.isfinite(v)):
                raise ValueError(f"member rate: {name} must be positive and finite, got {v!r}")


def member_deflection(model: CornerModel, theta, d_in) -> np.ndarray:
    """The member's kinematic deflection [m] at swingarm angle theta and drive length d_in (the
    drive's offset not removed)."""
    th = np.asarray(theta, float)
    return np.asarray(model.snapshot(th, np.zeros_like(th), np.asarray(d_in, float), np.zeros_like(th)).see_delta,
                      float)


class MemberRate:
    """Online Bayesian regression of the member's deflection on its force (one corner)."""

    def __init__(self, model: CornerModel, settings: MemberRateSettings = MemberRateSettings()):
        if not model.params.load_cell:
            raise ValueError("member rate: only observable on a corner with a load cell")
        self.model = model
        self.settings = settings
        self.k0 = float(model.params.sea.load_cell_rate)
        # sufficient statistics of x = a F + c over the excited samples, F centred on its first value
        self._f0: float | None = None
        self._s = np.zeros(6)            # n, sum f, sum f^2, sum x, sum f x, sum x^2
        self._q = np.zeros(3)            # sum f^3, sum f^4, sum f^2 x (the quadratic test)
        self._recent: deque[tuple[float, float]] = deque()
        self.points = 0
        self.rejected = 0

    def push(self, t: float, force: float, theta: float, d_in: float) -> bool:
        """One load-cell sample with the angle and drive length at its time; returns whether it
        was taken (excited and finite)."""
        if not all(math.isfinite(v) for v in (t, force, theta, d_in)):
            self.rejected += 1
            return False
        s = self.settings
        w = self._recent
        w.append((float(t), float(force)))
        while w and w[0][0] < t - s.excitation_window:
            w.popleft()
        f = [x for _, x in w]
        if max(f) - min(f) <= s.excitation_force:
            return False
        x = float(member_deflection(self.model, theta, d_in))
        if not math.isfinite(x):
            self.rejected += 1
            return False
        # the model's member force is -k x (tension positive, deflection negative in tension)
        fx = -float(force)
        if self._f0 is None:
            self._f0 = fx
        fc = fx - self._f0
        self._s += np.array([1.0, fc, fc * fc, x, fc * x, x * x])
        self._q += np.array([fc**3, fc**4, fc * fc * x])
        self.points += 1
        return True

    def _fit(self) -> tuple[float, float, float]:
        """(a, sd of a, residual RMS of x) of the data alone; nan where too few points."""
        n, sf, sff, sx, sfx, sxx = self._s
        if n < max(self.settings.min_points, 3):
            return math.nan, math.nan, math.nan
        vf = sff - sf * sf / n
        if not vf > 0.0:
            return math.nan, math.nan, math.nan
        a = (sfx - sf * sx / n) / vf
        c = (sx - a * sf) / n
        rss = sxx - 2 * a * sfx - 2 * c * sx + a * a * sff + 2 * a * c * sf + n * c * c
        s2 = max(rss, 0.0) / (n - 2)
        return a, math.sqrt(s2 / vf * self.settings.correlation), math.sqrt(s2)

    def curvature_t(self) -> float:
        """The t statistic of a quadratic term, x = a F + b F^2 + c (its standard error inflated
        by ``correlation``): a progressive member (or a gap's kink) bends the line."""
        n, sf, sff, sx, sfx, sxx = self._s
        sf3, sf4, sffx = self._q
        if n < max(self.settings.min_points, 4):
            return math.nan
        A = np.array([[n, sf, sff], [sf, sff, sf3], [sff, sf3, sf4]])
        y = np.array([sx, sfx, sffx])
        try:
            beta = np.linalg.solve(A, y)
            Ai = np.linalg.inv(A)
        except np.linalg.LinAlgError:
            return math.nan
        rss = sxx - 2.0 * beta @ y + beta @ A @ beta
        s2 = max(float(rss), 0.0) / (n - 3)
        var_b = s2 * Ai[2, 2] * self.settings.correlation
        return float(beta[2] / math.sqrt(var_b)) if var_b > 0.0 else math.nan

    @property
    def misfit(self) -> bool:
        """The member is not the linear spring the filter runs: the residuals, as a force, are
        above ``misfit_force``, or the line bends (|curvature t| above ``misfit_t``)."""
        a, _, r = self._fit()
        if not math.isfinite(a):
            return False
        t = self.curvature_t()
        return bool(abs(r / a) > self.settings.misfit_force or (math.isfinite(t) and abs(t) > self.settings.misfit_t))

    def estimate(self) -> tuple[float, float]:
        """(u, sigma_u), u = k0/k - 1: the prior (0, ``prior_sigma``) combined with the data."""
        p = self.settings.prior_sigma
        a, sa, _ = self._fit()
        if not (math.isfinite(a) and math.isfinite(sa) and sa > 0.0):
            return 0.0, p
        u_d, s_d = a * self.k0 - 1.0, math.hypot(sa * self.k0, self.settings.floor)
        wp, wd = 1.0 / p**2, 1.0 / s_d**2
        return float(wd * u_d / (wp + wd)), float(math.sqrt(1.0 / (wp + wd)))
