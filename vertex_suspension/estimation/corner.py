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
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..model import units as u
from ..model.dynamics import CornerModel, member_outputs
from .backend import choose
from .glitch import ENCODER_LSB
from .margins import MarginSettings, margin_values
from .ukf import GateRecovery, UnscentedFilter, UpdateResult, moments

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
    recover_lockout: int = 12                             #: ... or, where the refused samples disagree, after this many
    max_predict: float = 1.0                              #: s; a longer gap re-initialises
    maneuver_nis: float = 0.999                           #: encoder NIS quantile that flags an impulse ...
    maneuver_boost: float = 4.0                           #: ... then Q on tau is multiplied by this ...
    maneuver_steps: int = 10                              #: ... for this many predictions
    offset_freeze: float = 0.5                            #: s after a detected impulse without offset learning
    #: lost motion in the actuator's lever pin [m] (0: none modelled). The pin bears on the end
    #: of its slot that the member force pushes it to, so the drive's effective offset jumps by
    #: up to the gap each time the member force changes sign; the filter's offset state then
    #: gets the variance of a jump uniform in +-``pin_gap`` at each such reversal
    #: (:meth:`CornerEstimator.member_force`), and nowhere else.
    pin_gap: float = 0.0
    pin_gap_band: float = 50.0                            #: N; |force| below max(this, 2 sigma): no sign
    #: s; a reversal counts once the new sign has lasted this long (every clear reading of the
    #: force since of the new sign). The ringing after an impulse reverses the force for a few
    #: tenths of a second and brings the pin back to the end the offset was learned at; a load
    #: that has moved the pin for good stays reversed. 0 (default): every reversal counts at
    #: once. Measured, not the default: 0.5 s narrows the clean FL impulse but uncovers the GO
    #: rates and the load share there, which the raise at each reversal happens to cover
    #: (docs/estimator_robustness.md, section 4.5).
    pin_gap_hold: float = 0.0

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


class CornerBackend(Protocol):
    """The numeric steps of one corner's filter, in one implementation: :class:`NumpyCorner`
    (the reference) or :class:`~.fastukf.NumbaCorner` (compiled), picked once per estimator by
    :func:`corner_backend`. Every method is a function of the times, the actuator input and the
    state it is given; the filter state it changes is the estimator's ``ufilter``."""

    name: str

    def predict(self, t0: float, dt: float, boost: float) -> bool:
        """The filter's prediction from t0 by dt (process noise on tau scaled by ``boost``)."""

    def encoder_step(self, t0: float, dt: float, boost: float, z: Array, R: Array, m: int,
                     frozen: tuple[int, ...], freeze_above: tuple[float, tuple[int, ...]]) -> UpdateResult | None:
        """:meth:`predict` then the gated encoder update (the first m states; ``frozen``;
        ``freeze_above`` = (nis, states) frozen too above that NIS; gate recovery on). None: the
        prediction failed."""

    def load_cell_update(self, t: float, force: float) -> UpdateResult:
        """The gated update with a load-cell force at the filter time t."""

    def evaluate(self, t: float, X: Array, strap: float = math.nan) -> Array:
        """The row (:data:`~.frames.ROW`: outputs, margins, regime) at states X (N, 4) at t."""

    def predicted(self, t0: float, t: float, x: Array, P: Array) -> tuple[Array, Array] | None:
        """(x, P) at t0 predicted to t >= t0; None where the process model fails."""

    def summary(self, t: float, x: Array, P: Array, strap: float = math.nan) -> tuple[Array, Array]:
        """Means and one-sigma values of the row over the sigma points of (x, P) at t."""

    def nowcast_row(self, t0: float, t: float, x: Array, P: Array, strap: float, mset: Array, ok: bool,
                    dest: Array, V: Array, SG: Array, VALID: Array) -> bool:
        """:meth:`predicted` and :meth:`summary`, written into the frame buffers
        (:func:`~.frames.write_row`); False where there is no prediction."""


def corner_backend(estimator: "CornerEstimator", name: str | None = None) -> CornerBackend:
    """The backend :func:`~.backend.choose` picks, where it covers the estimator's model (the
    compiled one covers the nominal element list only)."""
    if choose(name) == "numba":
        from ..model.fastprocess import supports
        if supports(estimator.model):
            from .fastukf import NumbaCorner
            return NumbaCorner(estimator)
    return NumpyCorner(estimator)


class NumpyCorner:
    """The corner filter's steps in numpy: the reference of :class:`CornerBackend`."""

    name = "numpy"

    def __init__(self, estimator: "CornerEstimator"):
        self.est = estimator

    def predict(self, t0: float, dt: float, boost: float) -> bool:
        e = self.est
        return e.ufilter.predict(dt, Q=e.settings.process_noise(dt, boost), t0=t0)

    def encoder_step(self, t0, dt, boost, z, R, m, frozen, freeze_above) -> UpdateResult | None:
        if not self.predict(t0, dt, boost):
            return None
        return self.est.ufilter.update_states(z, R, m, frozen=frozen, freeze_above=freeze_above, recover=True)

    def load_cell_update(self, t: float, force: float) -> UpdateResult:
        e = self.est
        return e.ufilter.update_with(np.array([force]), np.array([[e.settings.load_cell_sigma**2]]),
                                     lambda X: self.see_force(t, X)[:, None])

    def see_force(self, t: float, X: Array) -> Array:
        """The SEE (or load-cell) member force, tension positive, at states X at t."""
        m = self.est.model
        d_in, v = self.est.actuator.at(t)
        k = m.snapshot(X[:, 0], X[:, 1], d_in - X[:, 3], v)
        return -m.element_forces(k)["member_force"]

    def evaluate(self, t: float, X: Array, strap: float = math.nan) -> Array:
        m = self.est.model
        X = np.asarray(X, float)
        d_in, v = self.est.actuator.at(t)
        d = d_in - X[:, 3]
        acc = m.acceleration(t, X[:, 0], X[:, 1], d, v, X[:, 2])
        k = m.snapshot(X[:, 0], X[:, 1], d, v, t, X[:, 2])
        o = member_outputs(m, k, acc)
        with np.errstate(invalid="ignore"):
            mg = margin_values(m, X[:, 0], X[:, 1], d, v, MarginSettings(strap_tension_rating=strap))
        return np.column_stack([X[:, 0], X[:, 1], o["phi"], o["phi_dot"], o["see_force"], o["go_force"],
                                o["actuator_force"], o["wheel_load"], X[:, 2], X[:, 3], mg, m.regime(k)])

    def predicted(self, t0: float, t: float, x: Array, P: Array) -> tuple[Array, Array] | None:
        if t == t0:
            return x.copy(), P.copy()
        e, f = self.est, self.est.ufilter
        prop = e.process(f.points.sigma_points(x, P), t0, t)
        if not np.all(np.isfinite(prop)):
            return None
        xm, Pm = moments(prop, f.Wm, f.Wc)
        Pm = Pm + e.settings.process_noise(t - t0)
        return xm, 0.5 * (Pm + Pm.T)

    def summary(self, t: float, x: Array, P: Array, strap: float = math.nan) -> tuple[Array, Array]:
        f = self.est.ufilter
        out = self.evaluate(t, f.points.sigma_points(x, P), strap)
        mean, cov = moments(out[:, :-1], f.Wm, f.Wc)
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        regime = self.evaluate(t, np.asarray(x, float)[None, :], strap)[0, -1]
        return np.append(mean, regime), np.append(sd, 0.0)

    def nowcast_row(self, t0, t, x, P, strap, mset, ok, dest, V, SG, VALID) -> bool:
        from .frames import write_row
        pred = self.predicted(t0, t, x, P)
        if pred is None:
            return False
        mean, sd = self.summary(t, *pred, strap)
        write_row(mean, sd, float(np.sqrt(pred[1][0, 0])), mset, ok, dest, V, SG, VALID)
        return True


def offset_quantisation_sigma(model: CornerModel, n: int = 25) -> tuple[Array, Array]:
    """The one-sigma the drive's offset cannot get below at rest, tabulated over the travel:
    (angles [rad], sigma [m]).

    At rest the offset is read from the swingarm angle (the strap holds the SEE, so the arm
    follows the drive's length, or the load cell fixes the member's length): b = d - d(theta).
    The encoder's quantisation error is then the *same* at every sample, a bias that the
    filter's white-noise model of it (LSB^2/12 per sample) averages away. The offset's reported
    one-sigma therefore includes |dd/dtheta| LSB / sqrt(12), the angle's quantisation mapped
    through the kinematics (a Schmidt consider term for a static error nobody estimates;
    while the arm moves it is pessimistic). Measured on the bundled bags: without it the load-cell
    corner's offset was 4.8 sigma off (0 % within 2 sigma in the last second of impulse_02)."""
    lo, hi = model.params.rover.swingarm_range
    th = np.linspace(lo, hi, n)
    h = 1e-4
    dd = (np.asarray(model.geometry.actuator_length(th + h, 0.0)[0], float)
          - np.asarray(model.geometry.actuator_length(th - h, 0.0)[0], float)) / (2.0 * h)
    return th, np.abs(dd) * ENCODER_LSB / math.sqrt(12.0)


class CornerEstimator:
    """Filter one corner from its encoder, actuator and (optional) load-cell samples.

    ``backend``: "numpy", "numba" or None (:func:`~.backend.choose`), for the filter's steps
    and the corner's (:func:`corner_backend`)."""

    def __init__(self, model: CornerModel, settings: EstimatorSettings = EstimatorSettings(),
                 backend: str | None = None):
        self.model = model
        self.settings = settings
        self.actuator = ActuatorInput(settings.actuator_lag)
        self.t: float | None = None
        s = settings
        p0 = np.diag([s.theta_sigma0**2, s.theta_dot_sigma0**2, s.tau_sigma**2, s.offset_sigma0**2])
        # the encoder has disagreed for several samples in a row: the filter has lost the corner
        # (an impulse larger than its torque model), not met an outlier. Reopen the covariance;
        # the offset keeps its value (frozen) and its uncertainty grows less, so that it
        # re-learns once the corner is quiet again
        recovery = GateRecovery(s.recover_after, (s.recover_inflation,) * 3 + (s.recover_offset_inflation,), (3,),
                                s.recover_lockout)
        self.ufilter = UnscentedFilter(4, self._fx, np.zeros(4), p0, s.process_noise(0.01), gate=s.gate,
                                       recovery=recovery, backend=backend)
        self._backend_name = backend
        #: the corner's numeric steps (:class:`CornerBackend`)
        self.backend: CornerBackend = corner_backend(self, backend)
        self._r1 = np.array([[s.encoder_sigma**2 + s.encoder_extra_sigma**2]])    # the angle's R
        self.initialised = False
        self._boost_left = 0
        self._freeze_until = -np.inf
        self._member_sign = 0
        self._member_new = (0, 0.0)     # a reversal not yet lasted: its sign and since when
        from scipy.stats import chi2
        self._maneuver_threshold = {1: float(chi2.ppf(settings.maneuver_nis, 1)),
                                    2: float(chi2.ppf(settings.maneuver_nis, 2))}
        #: the encoder update's freeze_above: the offset frozen too above the impulse threshold
        self._surprise = {m: (thr, (3,)) for m, thr in self._maneuver_threshold.items()}
        self.last_nis: dict[str, float] = {}

    # -- process model ------------------------------------------------------------------------
    def process(self, X: Array, t0: float, t1: float) -> Array:
        """The process model: states X (N, 4) at t0 propagated to t1 by RK4 substeps of the
        corner's equation of motion under the lag-compensated actuator input; tau is held over
        the interval and decays at its end (discrete Gauss-Markov)."""
        s = self.settings
        n = max(1, int(np.ceil((t1 - t0) / s.max_substep - 1e-9)))
        h = (t1 - t0) / n
        th, om, tau, b = X[:, 0].copy(), X[:, 1].copy(), X[:, 2], X[:, 3]
        m = self.model

        def acc(t: float, th: Array, om: Array) -> Array:
            d_in, v = self.actuator.at(t)
            return m.acceleration(t, th, om, d_in - b, v, tau)

        # a state the loop cannot close goes non-finite here: the filter counts it and
        # re-initialises (never propagated), so the floating-point warnings are not needed
        with np.errstate(over="ignore", invalid="ignore"):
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
        return self.process(sigmas, t0, t0 + dt)

    # -- steps ----------------------------------------------------------------------------------
    def add_actuator(self, t: float, d: float, v: float | None = None) -> None:
        self.actuator.push(t, d, v)

    def _take_boost(self) -> float:
        boost = self.settings.maneuver_boost if self._boost_left > 0 else 1.0
        self._boost_left = max(self._boost_left - 1, 0)
        return boost

    def _frozen(self, t: float) -> tuple[int, ...]:
        # during a detected impulse the offset is not corrected from the encoder: the motion
        # is the impulse's, and the SEE's kink makes the unscented correlations unreliable
        return (3,) if (self._boost_left > 0 or t < self._freeze_until) else ()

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
            if not self.backend.predict(self.t, dt, self._take_boost()):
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
        self._boost_left = 0
        self._freeze_until = -np.inf
        self._member_sign = 0
        self._member_new = (0, 0.0)

    def add_encoder(self, t: float, theta: float, velocity: float | None = None) -> bool:
        """Update with an accepted (glitch-filtered) encoder sample; returns whether used."""
        s = self.settings
        use_v = s.use_velocity and velocity is not None and np.isfinite(velocity)
        r_th = s.encoder_sigma**2 + s.encoder_extra_sigma**2
        if use_v:
            z = np.array([theta, velocity])
            R = np.diag([r_th, s.velocity_sigma**2])
        else:
            z = np.array([theta])
            R = self._r1 if self._r1[0, 0] == r_th else np.array([[r_th]])
        m = z.size                      # the measurement is the first m states: X[:, :m]
        surprise = self._surprise[m]
        if (self.initialised and self.t is not None and 0.0 < t - self.t <= s.max_predict
                and self.actuator.ready and math.isfinite(theta) and (not use_v or math.isfinite(velocity))):
            # the prediction and the update as one backend step
            t0 = self.t
            boost = s.maneuver_boost if self._boost_left > 0 else 1.0        # as _take_boost, _frozen
            self._boost_left = left = max(self._boost_left - 1, 0)
            frozen = (3,) if (left > 0 or t < self._freeze_until) else ()
            res = self.backend.encoder_step(t0, t - t0, boost, z, R, m, frozen, surprise)
            self.t = t
            if res is None:             # the prediction failed: start again from this sample
                self.initialised = False
                self._initialise(t, theta, velocity)
                return True
        else:
            if not self._advance(t):
                return False
            if not self.initialised:
                self._initialise(t, theta, velocity)
                return True
            res = self.ufilter.update_states(z, R, m, frozen=self._frozen(t), freeze_above=surprise, recover=True)
        if math.isfinite(res.nis) and res.nis > self._maneuver_threshold[m]:
            # an impulse the torque model did not expect: open up tau and b for a few steps
            # (adaptive process noise, "manoeuvre detection")
            self._boost_left = s.maneuver_steps
            self._freeze_until = t + s.offset_freeze
            self.ufilter.counts["impulse detected: process noise raised"] += 1
        self.last_nis["encoder"] = res.nis
        return res.accepted

    def manoeuvre_prior(self, t0: float, x0: Array, P0: Array, samples: list[tuple[float, float]],
                        tau_sigma: float) -> tuple[Array, Array] | None:
        """The torque-step hypothesis on encoder samples the gate refused: from the filter's
        posterior (x0, P0) at t0, with the torque's variance raised by ``tau_sigma**2`` (an
        impulse began: the arm's angle and rate are continuous, only the torque jumps), the
        encoder ``samples`` [(t, theta), ...] are taken one by one (predicted, then the linear
        update of the angle). Returns the hypothesis's prior at the first sample when every
        sample is inside the filter's gate and the sum of their NIS inside the gate's quantile of
        chi-square with as many degrees of freedom, else None (the samples are not one smooth motion
        under some torque: a glitch, a run, a ramp)."""
        from .ukf import gate_threshold
        s = self.settings
        thr = gate_threshold(s.gate, 1)
        r = s.encoder_sigma**2 + s.encoder_extra_sigma**2
        x, P = np.array(x0, float), np.array(P0, float)
        P[2, 2] += tau_sigma**2
        tc = t0
        first = None
        total = 0.0
        for tk, zk in samples:
            if not tk > tc or tk - tc > s.max_predict:
                return None
            try:
                pred = self.backend.predicted(tc, tk, x, P)
            except (ValueError, np.linalg.LinAlgError):
                return None
            if pred is None:
                return None
            xp, Pp = pred
            S = float(Pp[0, 0]) + r
            y = zk - float(xp[0])
            if not (S > 0.0 and y * y <= thr * S):
                return None
            total += y * y / S
            if first is None:
                first = (xp.copy(), Pp.copy())
            K = Pp[:, 0] / S
            x = xp + K * y
            P = Pp - np.outer(K, Pp[0, :])
            P = 0.5 * (P + P.T)
            tc = tk
        # and jointly: the samples' NIS sum inside the gate's quantile of their number
        return first if total <= gate_threshold(s.gate, len(samples)) else None

    def take_manoeuvre(self, t: float, theta: float, x_prior: Array, P_prior: Array) -> bool:
        """Use the encoder sample (t, theta) the gate refused, from the prior a confirmed
        torque-step hypothesis gives at t (:meth:`manoeuvre_prior`); the offset is not corrected
        by it (an impulse). Returns whether used."""
        if not self.initialised or self.t != t:
            return False
        f = self.ufilter
        try:
            f.set_prior(x_prior, P_prior)
        except (ValueError, np.linalg.LinAlgError):
            return False
        res = f.update_states(np.array([theta]), self._r1, 1, frozen=(3,))
        if res.accepted:
            f.counts["manoeuvre: gated sample taken under the torque-step hypothesis"] += 1
            self._boost_left = self.settings.maneuver_steps
            self._freeze_until = t + self.settings.offset_freeze
            self.last_nis["encoder"] = res.nis
        return res.accepted

    def reseed_rate(self, rate: float, var: float) -> None:
        """After a re-seed on samples that agree with each other: the arm's rate is theirs
        (``rate`` with variance ``var``), uncorrelated with the rest; the torque open again."""
        if not self.initialised or not (math.isfinite(rate) and math.isfinite(var) and var > 0.0):
            return
        f = self.ufilter
        x, P = f.x.copy(), f.P.copy()
        x[1] = rate
        P[1, :] = 0.0
        P[:, 1] = 0.0
        P[1, 1] = var
        P[2, 2] = max(float(P[2, 2]), self.settings.tau_sigma**2)
        try:
            f.set_prior(x, P)
        except (ValueError, np.linalg.LinAlgError):
            return
        f.counts["re-seeded: rate from the samples that agree"] += 1

    def member_reversal(self) -> bool:
        """:meth:`member_force` with the member force's mean and one-sigma at the filter's
        posterior (the backend's summary of the outputs: the same numbers on either backend).
        For the pipeline, after each used encoder sample, where ``pin_gap`` > 0."""
        if self.settings.pin_gap <= 0.0 or not self.initialised or self.t is None:
            return False
        from .frames import ROW
        f = self.ufilter
        try:
            mean, sd = self.backend.summary(self.t, f.x, f.P)
        except (np.linalg.LinAlgError, ValueError):
            return False
        i = ROW.index("see_force")
        return self.member_force(float(mean[i]), float(sd[i]))

    def member_force(self, force: float, sigma: float) -> bool:
        """The lost-motion model of the actuator pin (``EstimatorSettings.pin_gap``): given the
        member force's estimate and its one-sigma, raise the offset's variance by pin_gap^2 / 3
        when the force has changed sign since it was last clearly of one sign (|force| above
        max(``pin_gap_band``, 2 sigma)) and every clear reading for ``pin_gap_hold`` since has
        the new sign. Returns whether it did. A no-op without a gap."""
        s = self.settings
        if s.pin_gap <= 0.0 or not self.initialised or not (math.isfinite(force) and math.isfinite(sigma)):
            return False
        if abs(force) <= max(s.pin_gap_band, 2.0 * sigma):
            return False
        sign = 1 if force > 0.0 else -1
        if sign == self._member_sign or self._member_sign == 0:
            self._member_sign = sign
            self._member_new = (0, 0.0)          # back before the reversal lasted: the pin is where it was
            return False
        t = float(self.t) if self.t is not None else 0.0
        if self._member_new[0] != sign:
            self._member_new = (sign, t)
        if t - self._member_new[1] < s.pin_gap_hold:
            return False
        self._member_sign = sign
        self._member_new = (0, 0.0)
        f = self.ufilter
        P = np.array(f.P, float)
        P[3, 3] += s.pin_gap**2 / 3.0
        f.P = P
        f.counts["pin gap: member force reversed, offset variance raised"] += 1
        return True

    def add_load_cell(self, t: float, force: float) -> bool:
        """Update with a load-cell force sample; returns whether used."""
        if not self.model.params.load_cell:
            self.ufilter.counts["rejected:no load cell on this corner"] += 1
            return False
        if not self._advance(t) or not self.initialised:
            return False
        res = self.backend.load_cell_update(t, force)
        self.last_nis["load_cell"] = res.nis
        return res.accepted

    # -- outputs: functions of (time, input, state) ------------------------------------------------
    def evaluate(self, t: float, X: Array, strap: float = math.nan) -> Array:
        """The row (:data:`~.frames.ROW`: outputs, margins with strap rating ``strap``, regime)
        at states X (N, 4) at time t."""
        return self.backend.evaluate(t, X, strap)

    def summary(self, t: float, x: Array, P: Array, strap: float = math.nan) -> tuple[Array, Array]:
        """Means and one-sigma values of the row over the sigma points of (x, P) at time t (the
        regime at x, its one-sigma 0). Raises LinAlgError where P is not positive definite."""
        return self.backend.summary(t, np.asarray(x, float), np.asarray(P, float), strap)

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
        return self.backend.predicted(self.t, t, self.ufilter.x, self.ufilter.P)

    def nowcast(self, t: float) -> CornerEstimate | None:
        """The estimate predicted to time t >= the filter time."""
        pred = self.predicted(t)
        if pred is None:
            return None
        return self._estimate(t, *pred)

    def nowcast_row(self, t: float, ok: bool, dest: Array, V: Array, SG: Array, VALID: Array,
                    strap: float, mset: Array) -> bool:
        """This corner's output frames at t (:meth:`predicted`, :meth:`summary` and the margins'
        validity, tension rating ``strap``, limits ``mset``, :func:`~.margins.margin_limits`)
        written into the frame buffers at ``dest`` (:func:`~.frames.destinations`); ``ok``: the
        corner's data are not stale. False where there is no estimate (the entries stay invalid)."""
        if not self.initialised or self.t is None or t < self.t:
            return False
        return self.backend.nowcast_row(self.t, t, self.ufilter.x, self.ufilter.P, strap, mset, ok, dest, V, SG,
                                        VALID)

    def _estimate(self, t: float, x: Array, P: Array) -> CornerEstimate:
        mean, sd = self.backend.summary(t, x, P, math.nan)
        v, s = mean.tolist(), sd.tolist()
        n = len(OUTPUTS)
        return CornerEstimate(t, dict(zip(OUTPUTS, v[:n])), dict(zip(OUTPUTS, s[:n])), int(v[-1]), True, "",
                              x.copy(), P.copy(), self.last_nis.get("encoder", float("nan")))

    def set_model(self, model: CornerModel) -> None:
        """Use another model (same corner, e.g. a new load share) from the next step on."""
        self.model = model
        self.backend = corner_backend(self, self._backend_name)

    def reset(self) -> None:
        self.initialised = False
        self.t = None
        self.actuator = ActuatorInput(self.settings.actuator_lag)
