"""One corner's unscented Kalman filter on the Lagrangian model.

State ``x = [theta, theta_dot, tau, b]``:

* theta, theta_dot - swingarm angle and rate;
* tau - unknown external wheel torque about the pivot [N m], a first-order Gauss-Markov
  process (stationary sigma ``tau_sigma``, correlation time ``tau_corr``) so that obstacle
  impulses are tracked, not rejected;
* b - the drive's actuator-length offset [m]: the drive derives d from motor counts, so its
  report carries an offset that is new at every power cycle (chapter 3.3.3: nothing on the
  rover measures d, phi or the SEE length pin to pin). It is a slow random walk, observable in
  quiet periods where the strap holds the SEE (then theta follows d rigidly), and through the
  load cell where one is fitted.

Input: the reported actuator length, compensated for the drive's lag
(``d_in(t) = d_rep + v (t - t_rep + lag)``); the model sees ``d = d_in - b``.
Process: the corner's equation of motion (any :class:`CornerModel`, so an identified
configuration runs as is), integrated by RK4 with steps of at most ``max_substep``.
Measurements: the 13-bit encoder (quantisation variance LSB^2/12 plus noise), the encoder's
velocity channel, and the load cell on the SEE member where fitted. phi, the member forces,
the wheel load and every margin follow from the state through the model; their one-sigma
values come from the unscented transform of the state covariance.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..model import units as u
from ..model.dynamics import CornerModel, member_outputs
from .glitch import ENCODER_LSB
from .ukf import UnscentedFilter, _chi2_ppf

try:
    from . import fastukf as _fk
    from ..model.fastprocess import FastProcess as _FastProcess
except ImportError:          # numba unavailable: the numpy path serves
    _fk = None
    _FastProcess = None

Array = np.ndarray
STATE = ("theta", "theta_dot", "tau", "actuator_offset")


@dataclass(frozen=True)
class EstimatorSettings:
    """Noise model and tuning of one corner's filter (SI)."""

    encoder_sigma: float = ENCODER_LSB / np.sqrt(12.0)     #: rad (quantisation)
    encoder_extra_sigma: float = 0.0                      #: rad (electrical noise)
    velocity_sigma: float = np.radians(0.3)               #: rad/s
    use_velocity: bool = False                            #: fuse the encoder velocity channel (see README)
    load_cell_sigma: float = 3.0 * u.LBF                  #: N
    q_theta_dot: float = 1e-4                             #: (rad/s)^2 per s, model error
    tau_sigma: float = 500.0                              #: N m, stationary
    tau_corr: float = 0.2                                 #: s
    offset_sigma0: float = 0.25 * u.IN                    #: m, prior on the power-cycle offset
    offset_walk: float = 3e-5                             #: m / sqrt(s)
    theta_sigma0: float = ENCODER_LSB                     #: rad, beyond quantisation, at start
    theta_dot_sigma0: float = 0.05
    actuator_lag: float = 0.05                            #: s, drive report lag compensated
    max_substep: float = 0.005                            #: s, RK4 step inside a prediction
    gate: float = 0.9999                                  #: chi-square probability of the gate
    recover_after: int = 4                                #: consecutive gated encoder samples ...
    recover_inflation: float = 25.0                       #: ... then P is inflated by this and the sample used
    recover_offset_inflation: float = 4.0                 #: ... the offset's variance by this
    max_predict: float = 1.0                              #: s; a longer gap re-initialises
    maneuver_nis: float = 0.999                           #: encoder NIS quantile that flags an impulse ...
    maneuver_boost: float = 4.0                           #: ... then Q on tau is multiplied by this ...
    maneuver_steps: int = 10                              #: ... for this many predictions
    offset_freeze: float = 0.5                            #: s after a detected impulse without offset learning

    def process_noise(self, dt: float, boost: float = 1.0) -> Array:
        a = np.exp(-dt / self.tau_corr)
        return np.diag([1e-12, self.q_theta_dot * dt, boost * self.tau_sigma**2 * (1.0 - a * a),
                        self.offset_walk**2 * dt])


@dataclass
class CornerEstimate:
    """Posterior of one corner at time t, each quantity with its one-sigma (SI)."""

    t: float
    values: dict[str, float]
    sigmas: dict[str, float]
    regime: int
    valid: bool
    reason: str = ""
    x: np.ndarray | None = None         #: filter state [theta, theta_dot, tau, b]
    P: np.ndarray | None = None         #: its covariance
    nis: float = float("nan")           #: NIS of the last encoder update


OUTPUTS = ("theta", "theta_dot", "phi", "phi_dot", "see_force", "go_force", "actuator_force",
           "wheel_load", "tau", "actuator_offset")


class ActuatorInput:
    """Recent drive reports; the lag-compensated model input d_in(t) = d_rep(t + lag).

    Reports bracketing t + lag are interpolated; past the newest report the length is
    extrapolated with the reported (or differenced) rate.

    The last ``history`` reports are ``buf[:, lo:hi]`` (rows: time, length, rate), a window
    sliding over a buffer of twice that size, so that the compiled steps
    (:func:`.fastukf.actuator_at`) read it as it is.
    """

    def __init__(self, lag: float, history: int = 16):
        self.lag = lag
        self.history = history
        self.buf = np.zeros((3, 2 * history))
        self.lo = 0
        self.hi = 0

    def push(self, t: float, d: float, v: float | None) -> None:
        buf, hi = self.buf, self.hi
        if v is None or not math.isfinite(v):
            v = 0.0 if hi == self.lo else (d - float(buf[1, hi - 1])) / max(t - float(buf[0, hi - 1]), 1e-6)
        if hi == buf.shape[1]:                   # slide the window back to the start
            keep = self.history - 1
            buf[:, :keep] = buf[:, hi - keep:hi]
            self.lo, hi = 0, keep
        buf[0, hi] = t
        buf[1, hi] = d
        buf[2, hi] = v
        hi += 1
        self.hi = hi
        if hi - self.lo > self.history:
            self.lo = hi - self.history

    @property
    def ready(self) -> bool:
        return self.hi > self.lo

    @property
    def latest_time(self) -> float:
        return float(self.buf[0, self.hi - 1]) if self.hi > self.lo else -np.inf

    def reports(self) -> tuple[list[float], list[float], list[float]]:
        """The reports held: times, lengths, rates (oldest first)."""
        w = self.buf[:, self.lo:self.hi]
        return w[0].tolist(), w[1].tolist(), w[2].tolist()

    def at(self, t: float) -> tuple[float, float]:
        tq = t + self.lag
        ts, ds, vs = self.reports()
        if tq >= ts[-1] or len(ts) == 1:
            return ds[-1] + vs[-1] * (tq - ts[-1]), vs[-1]
        i = int(np.searchsorted(np.asarray(ts), tq, side="right"))
        if i == 0:
            return ds[0] + vs[0] * (tq - ts[0]), vs[0]
        t0, t1 = ts[i - 1], ts[i]
        w = (tq - t0) / (t1 - t0)
        return (1 - w) * ds[i - 1] + w * ds[i], (1 - w) * vs[i - 1] + w * vs[i]


class CornerEstimator:
    """Filter one corner from its encoder, actuator and (optional) load-cell samples."""

    def __init__(self, model: CornerModel, settings: EstimatorSettings = EstimatorSettings(),
                 process: Callable[..., Array] | None = None):
        self.model = model
        self.settings = settings
        self.actuator = ActuatorInput(settings.actuator_lag)
        self.t: float | None = None
        if process is None:
            try:
                from ..model.fastprocess import FastProcess, supports
                process = FastProcess(self) if supports(model) else None
            except ImportError:       # numba unavailable: the numpy path serves
                process = None
        self._process = process or self._numpy_process
        #: evaluate outputs, margins and regime with the compiled kernels where the process
        #: model is the compiled nominal one (:mod:`.fastoutputs`, and the output frames in one
        #: call, :func:`.fastukf.nowcast_corner`); False: the numpy reference
        self.fast_outputs = True
        s = settings
        p0 = np.diag([s.theta_sigma0**2, s.theta_dot_sigma0**2, s.tau_sigma**2, s.offset_sigma0**2])
        self.ufilter = UnscentedFilter(4, self._fx, np.zeros(4), p0, s.process_noise(0.01), gate=s.gate)
        #: run the filter's steps through the compiled kernels (:mod:`.fastukf`): the whole
        #: prediction in one call where the process model is the compiled nominal one;
        #: False: the numpy reference (filterpy-based ``UnscentedFilter`` methods)
        self.fast_filter = True
        self._r1 = np.array([[s.encoder_sigma**2 + s.encoder_extra_sigma**2]])    # the angle's R
        self._qpar_of: EstimatorSettings | None = None
        self.initialised = False
        self._gated = 0
        self._boost_left = 0
        self._freeze_until = -np.inf
        from scipy.stats import chi2
        self._maneuver_threshold = {1: chi2.ppf(settings.maneuver_nis, 1), 2: chi2.ppf(settings.maneuver_nis, 2)}
        self.last_nis: dict[str, float] = {}

    @property
    def fast_filter(self) -> bool:
        return self.ufilter.compiled

    @fast_filter.setter
    def fast_filter(self, on: bool) -> None:
        from . import ukf
        self.ufilter.compiled = bool(on) and ukf.COMPILED

    @property
    def _qpar(self) -> Array:
        """The process-noise parameters of the compiled steps (q_theta_dot, tau_sigma,
        tau_corr, offset_walk), following ``settings``."""
        s = self.settings
        if self._qpar_of is not s:
            self._qpar_arr = np.array([s.q_theta_dot, s.tau_sigma, s.tau_corr, s.offset_walk], float)
            self._qpar_of = s
        return self._qpar_arr

    def _fused(self) -> bool:
        """The whole prediction (and the frames) can run as one compiled call."""
        return _fk is not None and isinstance(self._process, _FastProcess)

    # -- process model ------------------------------------------------------------------------
    def _numpy_process(self, X: Array, t0: float, t1: float) -> Array:
        s = self.settings
        n = max(1, int(np.ceil((t1 - t0) / s.max_substep - 1e-9)))
        h = (t1 - t0) / n
        th, om, tau, b = X[:, 0].copy(), X[:, 1].copy(), X[:, 2], X[:, 3]
        m = self.model

        def acc(t: float, th: Array, om: Array) -> Array:
            d_in, v = self.actuator.at(t)
            return m.acceleration(t, th, om, d_in - b, v, tau)

        # tau is held over the interval and decays at its end (discrete Gauss-Markov)
        for j in range(n):
            tj = t0 + j * h
            k1t, k1o = om, acc(tj, th, om)
            k2t, k2o = om + 0.5 * h * k1o, acc(tj + 0.5 * h, th + 0.5 * h * k1t, om + 0.5 * h * k1o)
            k3t, k3o = om + 0.5 * h * k2o, acc(tj + 0.5 * h, th + 0.5 * h * k2t, om + 0.5 * h * k2o)
            k4t, k4o = om + h * k3o, acc(tj + h, th + h * k3t, om + h * k3o)
            th = th + h / 6.0 * (k1t + 2 * k2t + 2 * k3t + k4t)
            om = om + h / 6.0 * (k1o + 2 * k2o + 2 * k3o + k4o)
        tau = tau * np.exp(-(t1 - t0) / s.tau_corr)
        return np.column_stack([th, om, tau, b])

    def _fx(self, sigmas: Array, dt: float, t0: float = 0.0) -> Array:
        return self._process(sigmas, t0, t0 + dt)

    # -- measurement models -------------------------------------------------------------------
    def _d(self, X: Array) -> tuple[Array, float]:
        d_in, v = self.actuator.at(self.t if self.t is not None else 0.0)
        return d_in - X[:, 3], v

    def _see_force(self, X: Array) -> Array:
        pv = self.fast_pv()
        if pv is not None:             # the same member law, compiled (see fastoutputs)
            return self._fast_eval(pv, X)[:, 4]
        d, v = self._d(X)
        k = self.model.snapshot(X[:, 0], X[:, 1], d, v)
        return -self.model.element_forces(k)["member_force"]

    # -- steps ----------------------------------------------------------------------------------
    def add_actuator(self, t: float, d: float, v: float | None = None) -> None:
        self.actuator.push(t, d, v)

    def _advance(self, t: float) -> bool:
        """Predict to time t. Returns False when not possible yet (no actuator data)."""
        if not self.actuator.ready:
            self.ufilter.counts["waiting for actuator"] += 1
            return False
        if not self.initialised:
            return True
        assert self.t is not None
        dt = t - self.t
        if dt < 0:
            raise ValueError("time went backwards; reset the estimator first")
        if dt > self.settings.max_predict:
            self.ufilter.counts["reinit:gap"] += 1
            self.initialised = False
            return True
        if dt > 0:
            boost = self.settings.maneuver_boost if self._boost_left > 0 else 1.0
            self._boost_left = max(self._boost_left - 1, 0)
            f = self.ufilter
            if f.compiled and self._fused():
                a = self.actuator
                ok = f.finish_predict(*_fk.predict_corner(
                    f.x, f.P, f.Wm, f.Wc, f.scale_sq, f.c_redraw, self._process.pv, self.t, dt, boost,
                    self.settings.max_substep, self._qpar, a.buf, a.lo, a.hi, a.lag))
            else:
                ok = f.predict(dt, Q=self.settings.process_noise(dt, boost), t0=self.t)
            if not ok:
                self.initialised = False
        self.t = t
        return True

    def _initialise(self, t: float, theta: float, velocity: float | None) -> None:
        """Start from the first accepted encoder sample (angle, and rate if it has one)."""
        s = self.settings
        has_v = s.use_velocity and velocity is not None and np.isfinite(velocity)
        x0 = np.array([theta, velocity if has_v else 0.0, 0.0, 0.0])
        p0 = np.diag([s.theta_sigma0**2 + s.encoder_sigma**2,
                      s.velocity_sigma**2 if has_v else s.theta_dot_sigma0**2,
                      s.tau_sigma**2, s.offset_sigma0**2])
        self.ufilter.x0, self.ufilter.P0 = x0, p0
        self.ufilter.reset(x0, p0)
        self.t = t
        self.initialised = True
        self._gated = 0
        self._boost_left = 0
        self._freeze_until = -np.inf

    def add_encoder(self, t: float, theta: float, velocity: float | None = None) -> bool:
        """Update with an accepted (glitch-filtered) encoder sample; returns whether used."""
        s = self.settings
        f = self.ufilter
        use_v = s.use_velocity and velocity is not None and np.isfinite(velocity)
        r_th = s.encoder_sigma**2 + s.encoder_extra_sigma**2
        if use_v:
            z = np.array([theta, velocity])
            R = np.diag([r_th, s.velocity_sigma**2])
        else:
            z = np.array([theta])
            R = self._r1 if self._r1[0, 0] == r_th else np.array([[r_th]])
        m = z.size                      # the measurement is the first m states: X[:, :m]
        if (f.compiled and self.initialised and self.t is not None and 0.0 < t - self.t <= s.max_predict
                and self.actuator.ready and self._fused() and math.isfinite(theta)
                and (not use_v or math.isfinite(velocity))):
            # prediction and update in one compiled call (the same steps as below)
            res = self._step(t, z, R, m)
            if res is None:             # the prediction failed: start again from this sample
                self._initialise(t, theta, velocity)
                return True
        else:
            if not self._advance(t):
                return False
            if not self.initialised:
                self._initialise(t, theta, velocity)
                return True
            # during a detected impulse the offset is not corrected from the encoder: the motion
            # is the impulse's, and the SEE's kink makes the unscented correlations unreliable
            frozen = (3,) if (self._boost_left > 0 or t < self._freeze_until) else ()
            surprise = (self._maneuver_threshold[m], (3,))
            res = f.update_states(z, R, m, frozen=frozen, freeze_above=surprise)
        if not res.accepted and res.reason == "innovation gate":
            self._gated += 1
            if self._gated >= s.recover_after:
                # The encoder has disagreed for several samples in a row: the filter has lost
                # the corner (an impulse larger than its torque model), not met an outlier.
                self.ufilter.counts["gate recovery: covariance inflated"] += 1
                # reopen the covariance; the offset keeps its value (frozen below) and its
                # uncertainty grows less, so that it re-learns once the corner is quiet again
                scale = np.sqrt(np.array([s.recover_inflation] * 3 + [s.recover_offset_inflation]))
                self.ufilter.P = self.ufilter.P * np.outer(scale, scale)
                self.ufilter.sigmas_f = self.ufilter.draw_sigmas()
                res = self.ufilter.update_states(z, R, m, gate=False, frozen=(3,))
        if res.accepted:
            self._gated = 0
        if math.isfinite(res.nis) and res.nis > self._maneuver_threshold[m]:
            # an impulse the torque model did not expect: open up tau and b for a few steps
            # (adaptive process noise, "manoeuvre detection")
            self._boost_left = s.maneuver_steps
            self._freeze_until = t + s.offset_freeze
            self.ufilter.counts["impulse detected: process noise raised"] += 1
        self.last_nis["encoder"] = res.nis
        return res.accepted

    def _step(self, t: float, z: Array, R: Array, m: int):
        """``_advance(t)`` and the encoder update of :meth:`add_encoder` as one compiled call
        (:func:`.fastukf.step_corner`); None where the prediction failed (the filter was
        re-initialised, as by ``_advance``)."""
        s, f, a = self.settings, self.ufilter, self.actuator
        dt = t - self.t
        boost = s.maneuver_boost if self._boost_left > 0 else 1.0
        self._boost_left = max(self._boost_left - 1, 0)
        frozen = (3,) if (self._boost_left > 0 or t < self._freeze_until) else ()
        surprise = float(self._maneuver_threshold[m])
        pst, ust, nis, x, P, sig, pack = _fk.step_corner(
            f.x, f.P, f.Wm, f.Wc, f.scale_sq, f.c_redraw, self._process.pv, self.t, dt, boost, s.max_substep,
            self._qpar, a.buf, a.lo, a.hi, a.lag, m, z, R, _chi2_ppf(f.gate, m), surprise,
            f._mask(frozen), f._mask((3,)))
        self.t = t
        if pst != _fk.OK:
            if not f.finish_predict(pst, x, P, sig):
                self.initialised = False
                return None
            return f.update_states(z, R, m, frozen=frozen, freeze_above=(surprise, (3,)))   # repaired P
        return f.finish_step(z, ust, nis, x, P, sig, pack)

    def add_load_cell(self, t: float, force: float) -> bool:
        if not self.model.params.load_cell:
            self.ufilter.counts["rejected:no load cell on this corner"] += 1
            return False
        if not self._advance(t) or not self.initialised:
            return False
        s = self.settings
        f = self.ufilter
        pv = self.fast_pv()
        if f.compiled and pv is not None and math.isfinite(force):
            # the member force at the sigma points and the update in one compiled call
            z, a = np.array([float(force)]), self.actuator
            res = f.finish_update(z, *_fk.update_member_force(
                f.sigmas_f, f.x, f.P, f.Wm, f.Wc, pv, self.t, a.buf, a.lo, a.hi, a.lag, z,
                np.array([[s.load_cell_sigma**2]]), _chi2_ppf(f.gate, 1), f.c_redraw, f._mask(())))
        else:
            res = f.update_with(np.array([force]), np.array([[s.load_cell_sigma**2]]),
                                lambda X: self._see_force(X)[:, None])
        self.last_nis["load_cell"] = res.nis
        return res.accepted

    # -- outputs ----------------------------------------------------------------------------------
    def fast_pv(self) -> Array | None:
        """The packed parameters of the compiled path, or None where the numpy path serves."""
        if not self.fast_outputs or _FastProcess is None:     # numba unavailable: no compiled path
            return None
        return self._process.pv if isinstance(self._process, _FastProcess) else None

    def _fast_eval(self, pv: Array, X: Array, strap: float = np.nan) -> Array:
        from .fastoutputs import evaluate
        d, v = self._d(X)
        p = self.model.params
        return evaluate(pv, X, d, v, p.sea.actuator_force_rating, strap, p.rover.swingarm_range[0])

    def _outputs(self, X: Array) -> Array:
        pv = self.fast_pv()
        if pv is not None:
            return self._fast_eval(pv, X)[:, :10]
        d, v = self._d(X)
        m = self.model
        acc = m.acceleration(self.t, X[:, 0], X[:, 1], d, v, X[:, 2])
        k = m.snapshot(X[:, 0], X[:, 1], d, v, self.t or 0.0, X[:, 2])
        o = member_outputs(m, k, acc)
        return np.column_stack([X[:, 0], X[:, 1], o["phi"], o["phi_dot"], o["see_force"], o["go_force"],
                                o["actuator_force"], o["wheel_load"], X[:, 2], X[:, 3]])

    def estimate(self) -> CornerEstimate | None:
        """The posterior at the filter time, with the outputs and their one-sigma values."""
        if not self.initialised or self.t is None:
            return None
        return self._estimate(self.t, self.ufilter.x, self.ufilter.P)

    def predicted(self, t: float) -> tuple[Array, Array] | None:
        """State mean and covariance predicted to time t >= the filter time, without
        changing the filter (the glitch filter's lookahead makes the posterior 20 ms old)."""
        if not self.initialised or self.t is None or t < self.t:
            return None
        if t == self.t:
            return self.ufilter.x.copy(), self.ufilter.P.copy()
        f = self.ufilter
        sig = f.points_fn.sigma_points(f.x, f.P)
        prop = self._process(sig, self.t, t)
        if not np.all(np.isfinite(prop)):
            return None
        x = f.Wm @ prop
        d = prop - x
        P = (d.T * f.Wc) @ d + self.settings.process_noise(t - self.t)
        return x, 0.5 * (P + P.T)

    def nowcast_into(self, t: float, ok: bool, j: int, nc: int, V: Array, SG: Array, VALID: Array,
                     strap: float, mset: Array) -> bool | None:
        """The compiled output frames of this corner at t: :meth:`predicted`, :meth:`_estimate`
        and :func:`~.margins.corner_margins` (tension rating ``strap``; ``mset`` =
        (max_theta_sigma, max_force_sigma, max_moment_sigma)) in one call
        (:func:`.fastukf.nowcast_corner`), written as corner j of nc into the frame buffers of
        :meth:`~.vehicle_estimator.VehicleEstimator.frames`; ``ok``: the corner's data are not
        stale. Returns whether there is an estimate (False: the entries stay invalid), or None
        where the compiled path does not serve (``fast_outputs`` off, or a model the compiled
        path does not cover): the caller then uses the numpy reference."""
        if not (self.fast_outputs and self._fused()):
            return None
        if not self.initialised or self.t is None or t < self.t:
            return False
        f, a, p = self.ufilter, self.actuator, self.model.params
        st = _fk.nowcast_corner(f.x, f.P, f.Wm, f.Wc, f.scale_sq, self._process.pv, self.t, t,
                                self.settings.max_substep, self._qpar, a.buf, a.lo, a.hi, a.lag,
                                p.sea.actuator_force_rating, strap, p.rover.swingarm_range[0], mset,
                                ok, j, nc, V, SG, VALID)
        if st == _fk.OK:
            return True
        if st == _fk.PROCESS_NONFINITE:          # predicted() returns None
            return False
        if st == _fk.SIGMA_NOT_PD:               # the reference's sigma points raise these
            raise np.linalg.LinAlgError("covariance is not positive definite")
        raise ValueError("array must not contain infs or NaNs")

    def nowcast(self, t: float) -> CornerEstimate | None:
        pred = self.predicted(t)
        if pred is None:
            return None
        return self._estimate(t, *pred)

    def _estimate(self, t: float, x: Array, P: Array) -> CornerEstimate:
        f = self.ufilter
        pv = self.fast_pv()
        if pv is not None and _fk is not None:
            # sigma points, outputs, their means and one-sigma values, regime: one compiled call
            a, p = self.actuator, self.model.params
            st, out = _fk.estimate_corner(np.asarray(x, float), np.asarray(P, float), f.Wm, f.Wc, f.scale_sq, pv,
                                          t, a.buf, a.lo, a.hi, a.lag, p.sea.actuator_force_rating,
                                          p.rover.swingarm_range[0])
            if st == _fk.SIGMA_NOT_PD:           # the reference's sigma points raise these
                raise np.linalg.LinAlgError("covariance is not positive definite")
            if st != _fk.OK:
                raise ValueError("array must not contain infs or NaNs")
            v = out.tolist()
            return CornerEstimate(t, dict(zip(OUTPUTS, v[:10])), dict(zip(OUTPUTS, v[10:20])), int(v[20]), True, "",
                                  x.copy(), P.copy(), self.last_nis.get("encoder", float("nan")))
        saved = self.t
        self.t = t                      # the outputs read the actuator input at t
        try:
            sig = f.points_fn.sigma_points(x, P)
            out = self._outputs(sig)
            mean = f.Wm @ out
            dev = out - mean
            cov = (dev.T * f.Wc) @ dev
            pv = self.fast_pv()
            if pv is not None:
                regime = int(self._fast_eval(pv, x[None, :])[0, 15])
            else:
                d, v = self._d(x[None, :])
                k = self.model.snapshot(x[:1], x[1:2], d, v)
                regime = int(self.model.regime(k)[0])
        finally:
            self.t = saved
        sig_out = np.sqrt(np.maximum(np.diag(cov), 0.0))
        return CornerEstimate(t, dict(zip(OUTPUTS, map(float, mean))), dict(zip(OUTPUTS, map(float, sig_out))),
                              regime, True, "", x.copy(), P.copy(), self.last_nis.get("encoder", float("nan")))

    def set_model(self, model: CornerModel) -> None:
        """Use another model (same corner, e.g. a new load share) from the next step on."""
        self.model = model
        if hasattr(self._process, "pv"):
            from ..model import fast
            self._process.pv = fast.pack(model.params)  # type: ignore[attr-defined]

    def reset(self) -> None:
        self.initialised = False
        self.t = None
        self.actuator = ActuatorInput(self.settings.actuator_lag)
