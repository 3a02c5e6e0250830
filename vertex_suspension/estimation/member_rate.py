"""The load-cell member's rate learned online, where it is observable, and the outputs it corrects.

On a corner with a load cell the member's force F is measured, and its deflection x follows from
the swingarm angle and the drive's length through the kinematics, up to the drive's power-cycle
offset. So the member's compliance is a regression, x_kin(theta, d_in) = a F + c + e v, with
a = 1/k, the intercept c absorbing the offset (dx/dd is nearly constant over the travel) and the
drive's rate v absorbing an error of its lag compensation (measured: without it, a drive 50 %
slower or faster than the filter's 50 ms lag made the fit reject the member in a sweep). At rest one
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

import bisect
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
    rate_spread: float = 0.002        #: m/s, sd of the drive's rate before it is a regressor
    min_points: int = 20              #: excited samples before the data count
    #: samples kept in the excitation window at most (bounded work per sample whatever the rate)
    window_max: int = 256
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
        # sufficient statistics of x = a F + c + e v (+ b F^2 for the curvature test) over the
        # excited samples, F centred on its first value, v the drive's rate: [F, 1, v, F^2]
        self._f0: float | None = None
        self._zz = np.zeros((4, 4))
        self._zx = np.zeros(4)
        self._xx = 0.0
        #: the excitation window's candidates for its largest and smallest force (monotonic queues)
        self._hi: deque[tuple[float, float]] = deque(maxlen=settings.window_max)
        self._lo: deque[tuple[float, float]] = deque(maxlen=settings.window_max)
        self.points = 0
        self.rejected = 0
        self._state: tuple[int, tuple[float, float, bool]] | None = None   # (points, state()) cached

    def push(self, t: float, force: float, theta: float, d_in: float, d_rate: float = 0.0) -> bool:
        """One load-cell sample with the angle, the drive's (lag-compensated) length and its
        rate at its time; returns whether it was taken (excited and finite). The rate is a
        regressor: an error in the drive's lag shifts the length by lag error x rate."""
        if not all(math.isfinite(v) for v in (t, force, theta, d_in, d_rate)):
            self.rejected += 1
            return False
        if not self.excited(t, force):
            return False
        return self.add(force, theta, d_in, d_rate)

    def excited(self, t: float, force: float) -> bool:
        """The force sample (t, force) into the excitation window; whether the force has moved
        by more than ``excitation_force`` within ``excitation_window`` (only then is a sample a
        point of the regression: at rest the points add nothing but the noise's weight)."""
        if not (math.isfinite(t) and math.isfinite(force)):
            return False
        s = self.settings
        t, force = float(t), float(force)
        # the window's largest and smallest force: monotonic queues of (t, force), O(1) amortised
        hi, lo = self._hi, self._lo
        while hi and hi[-1][1] <= force:
            hi.pop()
        hi.append((t, force))
        while lo and lo[-1][1] >= force:
            lo.pop()
        lo.append((t, force))
        start = t - s.excitation_window
        while hi[0][0] < start:
            hi.popleft()
        while lo[0][0] < start:
            lo.popleft()
        return hi[0][1] - lo[0][1] > s.excitation_force

    def add(self, force: float, theta: float, d_in: float, d_rate: float = 0.0) -> bool:
        """One excited sample into the regression (see :meth:`push`, which decides that first)."""
        if not all(math.isfinite(v) for v in (force, theta, d_in, d_rate)):
            self.rejected += 1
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
        z = np.array([fc, 1.0, float(d_rate), fc * fc])
        self._zz += np.outer(z, z)
        self._zx += z * x
        self._xx += x * x
        self.points += 1
        return True

    def add_many(self, force, theta, d_in, d_rate) -> int:
        """Excited samples into the regression at once (arrays; :meth:`add` each, with one
        vectorised kinematic snapshot and one accumulation); returns the number taken."""
        f, th, d, v = (np.asarray(a, float) for a in (force, theta, d_in, d_rate))
        ok = np.isfinite(f) & np.isfinite(th) & np.isfinite(d) & np.isfinite(v)
        x = np.full(f.shape, np.nan)
        if ok.any():
            x[ok] = member_deflection(self.model, th[ok], d[ok])
        ok &= np.isfinite(x)
        self.rejected += int(f.size - ok.sum())
        if not ok.any():
            return 0
        fx, x, v = -f[ok], x[ok], v[ok]
        if self._f0 is None:
            self._f0 = float(fx[0])
        fc = fx - self._f0
        Z = np.column_stack([fc, np.ones_like(fc), v, fc * fc])
        self._zz += Z.T @ Z
        self._zx += Z.T @ x
        self._xx += float(x @ x)
        self.points += int(x.size)
        return int(x.size)

    def _solve(self, k: int) -> tuple[np.ndarray, np.ndarray, float] | None:
        """The least-squares fit on the first k regressors: (coefficients, their covariance
        with the correlation inflation, residual variance); None where too few points or
        singular."""
        n = self._zz[1, 1]
        if n < max(self.settings.min_points, k + 1):
            return None
        A, y = self._zz[:k, :k], self._zx[:k]
        if not abs(np.linalg.det(A / np.outer(np.sqrt(np.diag(A)), np.sqrt(np.diag(A))))) > 1e-12:
            return None
        try:
            beta = np.linalg.solve(A, y)
            Ai = np.linalg.inv(A)
        except np.linalg.LinAlgError:
            return None
        rss = self._xx - 2.0 * beta @ y + beta @ A @ beta
        s2 = max(float(rss), 0.0) / (n - k)
        return beta, Ai * s2 * self.settings.correlation, s2

    def _rate_varies(self) -> bool:
        """The drive's rate has varied enough (sd above ``rate_spread``) to be a regressor."""
        n = self._zz[1, 1]
        if n < 2:
            return False
        var = self._zz[2, 2] / n - (self._zz[1, 2] / n) ** 2
        return bool(var > self.settings.rate_spread**2)

    def _fit(self) -> tuple[float, float, float]:
        """(a, sd of a, residual RMS of x) of the data alone; nan where too few points. With the
        drive's rate as a regressor where it varies, without it where it does not. (Solved once
        per new set of points.)"""
        memo = getattr(self, "_fit_memo", None)
        if memo is not None and memo[0] == self.points:
            return memo[1]
        out = self._fit_solve()
        self._fit_memo = (self.points, out)
        return out

    def _fit_solve(self) -> tuple[float, float, float]:
        fit = self._solve(3) if self._rate_varies() else None
        if fit is None:
            fit = self._solve(2)
        if fit is None:
            return math.nan, math.nan, math.nan
        beta, cov, s2 = fit
        return float(beta[0]), float(math.sqrt(cov[0, 0])), float(math.sqrt(s2))

    def curvature_t(self) -> float:
        """The t statistic of a quadratic term, x = a F + b F^2 + c + e v (its standard error
        inflated by ``correlation``): a progressive member (or a gap's kink) bends the line."""
        A = self._zz
        if self._rate_varies() and self._solve(3) is not None:
            idx = [0, 1, 2, 3]
        else:
            idx = [0, 1, 3]
        sub = self._zz[np.ix_(idx, idx)], self._zx[idx]
        n = A[1, 1]
        if n < max(self.settings.min_points, len(idx) + 1):
            return math.nan
        try:
            beta = np.linalg.solve(sub[0], sub[1])
            Ai = np.linalg.inv(sub[0])
        except np.linalg.LinAlgError:
            return math.nan
        rss = self._xx - 2.0 * beta @ sub[1] + beta @ sub[0] @ beta
        s2 = max(float(rss), 0.0) / (n - len(idx))
        var_b = s2 * Ai[-1, -1] * self.settings.correlation
        return float(beta[-1] / math.sqrt(var_b)) if var_b > 0.0 else math.nan

    @property
    def misfit(self) -> bool:
        """The member is not the linear spring the filter runs: the residuals, as a force, are
        above ``misfit_force``, or the line bends (|curvature t| above ``misfit_t``)."""
        a, _, r = self._fit()
        if not math.isfinite(a):
            return False
        t = self.curvature_t()
        return bool(abs(r / a) > self.settings.misfit_force or (math.isfinite(t) and abs(t) > self.settings.misfit_t))

    def state(self) -> tuple[float, float, bool]:
        """(u, sigma_u, misfit): :meth:`estimate` and :attr:`misfit`, computed once per new point
        (between points the regression does not change: bounded work per frame)."""
        c = self._state
        if c is not None and c[0] == self.points:
            return c[1]
        u_, su = self.estimate()
        out = (u_, su, self.misfit)
        self._state = (self.points, out)
        return out

    def estimate(self) -> tuple[float, float]:
        """(u, sigma_u), u = k0/k - 1: the prior (0, ``prior_sigma``) combined with the data."""
        p = self.settings.prior_sigma
        a, sa, _ = self._fit()
        if not (math.isfinite(a) and math.isfinite(sa) and sa > 0.0):
            return 0.0, p
        u_d, s_d = a * self.k0 - 1.0, math.hypot(sa * self.k0, self.settings.floor)
        wp, wd = 1.0 / p**2, 1.0 / s_d**2
        return float(wd * u_d / (wp + wd)), float(math.sqrt(1.0 / (wp + wd)))


#: the outputs the learned member rate corrects (the load cell measures the member force itself)
RATE_CORRECTED = ("phi", "go_force", "actuator_force", "wheel_load", "actuator_offset")


def rate_sensitivity(model: CornerModel) -> tuple[np.ndarray, np.ndarray]:
    """(theta grid, (grid, :data:`RATE_CORRECTED`) array): each output's change per unit of
    u = k0/k - 1, from the consider table's quasi-static sensitivity to the member rate
    (:mod:`.consider`, one step of ``bushing_rate_rel``). The drive's offset is learned against
    the quasi-static length (b = d_in - d), so its column is the table's negated."""
    from .consider import CONSIDER_OUTPUTS, ConsiderSettings, ConsiderTable
    cs = ConsiderSettings(parameters=("sea.bushing_rate",))
    table = ConsiderTable.build(model, cs)
    c = table.contributions["sea.bushing_rate"]
    u_ref = 1.0 / (1.0 + cs.bushing_rate_rel) - 1.0
    cols = np.column_stack([(-1.0 if q == "actuator_offset" else 1.0) * c[:, CONSIDER_OUTPUTS.index(q)] / u_ref
                            for q in RATE_CORRECTED])
    return np.asarray(table.theta, float), cols


class LiveMemberRate:
    """The learned member rate of one load-cell corner in the live estimator and the replay.

    Fed with the load-cell samples the corner's pipeline queued (:meth:`load_cell`); at each
    frame (:meth:`update`, time t) the samples whose drive length is known by t (a drive report
    at or after t_i + lag has arrived, and t_i + lag <= t) go into the regression, each with the
    newest encoder sample at or before t_i that the glitch filter passed (the pipeline's
    ``released`` record) and the lag-compensated drive length and rate at t_i
    (:meth:`~.corner.ActuatorInput.at`): causal, and the same inputs on every back-end (raw
    samples and the pipeline's rulings, never the filter's state). Bounded: at most
    ``pending_max`` samples wait (the oldest dropped, counted); the excited ones go into the
    regression ``batch`` at a time (one vectorised kinematic snapshot and one accumulation, then
    one re-solve: up to ``batch`` samples, 0.1 s at 100 Hz, later than one by one), and a batch
    is closed at once when the excitation ends.

    :meth:`correction` gives the corner's outputs' change and added one-sigma at an angle."""

    def __init__(self, model: CornerModel, settings: MemberRateSettings = MemberRateSettings(),
                 pending_max: int = 512, sensitivity: tuple[np.ndarray, np.ndarray] | None = None,
                 batch: int = 10):
        self.rate = MemberRate(model, settings)
        self.batch = batch
        self._batch: list[tuple[float, float, float, float]] = []
        self.theta, self.sens = sensitivity if sensitivity is not None else rate_sensitivity(model)
        self._grid = self.theta.tolist()
        self._rows = self.sens.tolist()
        self.pending: deque[tuple[float, float]] = deque()
        self.pending_max = pending_max
        self.dropped = 0
        self.no_encoder = 0

    def load_cell(self, t: float, force: float) -> None:
        if len(self.pending) >= self.pending_max:
            self.pending.popleft()
            self.dropped += 1
        self.pending.append((float(t), float(force)))

    def update(self, t: float, actuator, released) -> None:
        """Push the pending samples whose inputs are known by ``t`` (see the class docstring).
        ``actuator``: the corner filter's :class:`~.corner.ActuatorInput`; ``released``: the
        pipeline's (t, theta, passed) records of the encoder samples it ruled on, oldest first."""
        p = self.pending
        if not p or not actuator.ready:
            return
        lag = actuator.lag
        newest = actuator.latest_time
        while p:
            ti, f = p[0]
            if ti + lag > t or ti + lag > newest:
                return
            p.popleft()
            if not self.rate.excited(ti, f):
                if self._batch:                # the excitation ended: its last points count now
                    self._flush()
                continue                       # at rest: not a point (nothing else to compute)
            th = None
            for tr, x, ok in reversed(released):
                if tr <= ti and ok:
                    th = x
                    break
            if th is None:
                self.no_encoder += 1
                continue
            d, v = _drive_at(actuator, ti)
            self._batch.append((f, th, d, v))
            if len(self._batch) >= self.batch:
                self._flush()

    def _flush(self) -> None:
        b = self._batch
        self.rate.add_many(*zip(*b))
        b.clear()

    def correction(self, theta: float) -> tuple[list[float], list[float], bool]:
        """At swingarm angle ``theta``: per :data:`RATE_CORRECTED` output the change of its value
        (sensitivity x u) and the one-sigma to add in quadrature (sensitivity x sigma_u), and
        whether the linear member is rejected (misfit)."""
        u_, su, misfit = self.rate.state()
        g = interp_row(self._grid, self._rows, theta)
        return [x * u_ for x in g], [abs(x) * su for x in g], misfit


def _drive_at(actuator, t: float) -> tuple[float, float]:
    """``actuator.at(t)`` (:meth:`~.corner.ActuatorInput.at`: the reports bracketing t + lag
    interpolated, past the newest extrapolated with its rate) read on plain lists of the
    ring buffer's window, without building arrays."""
    buf, lo, hi = actuator.buf, actuator.lo, actuator.hi
    ts = buf[0, lo:hi].tolist()
    tq = t + actuator.lag
    n = len(ts)
    if tq >= ts[-1] or n == 1:
        return float(buf[1, hi - 1]) + float(buf[2, hi - 1]) * (tq - ts[-1]), float(buf[2, hi - 1])
    i = bisect.bisect_right(ts, tq)
    if i == 0:
        return float(buf[1, lo]) + float(buf[2, lo]) * (tq - ts[0]), float(buf[2, lo])
    t0, t1 = ts[i - 1], ts[i]
    w = (tq - t0) / (t1 - t0)
    a, b = lo + i - 1, lo + i
    return (1 - w) * float(buf[1, a]) + w * float(buf[1, b]), (1 - w) * float(buf[2, a]) + w * float(buf[2, b])


def interp_row(grid: list[float], rows: list[list[float]], theta: float) -> list[float]:
    """The row of a table over the travel at ``theta``, interpolated linearly and clamped to the
    grid's ends (as ``np.interp``, on plain lists: the frames read it at every message)."""
    th = float(theta)
    if th <= grid[0]:
        return rows[0]
    if th >= grid[-1]:
        return rows[-1]
    i = bisect.bisect_right(grid, th)
    w = (th - grid[i - 1]) / (grid[i] - grid[i - 1])
    return [(1.0 - w) * a + w * b for a, b in zip(rows[i - 1], rows[i])]
