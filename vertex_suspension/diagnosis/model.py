"""Batched evaluation of the nominal model plus candidate effects against the data.

One call evaluates many parameter sets: every candidate element is built once with parameter
*arrays* (one value per batch member, the null value where a member does not use it), so a
single quasi-static solve or a single RK4 integration (the numpy reference path,
:func:`vertex_suspension.model.dynamics.simulate`) serves every candidate, every start and every
finite-difference perturbation at once.

* Quasi-static (load cell fitted): at each measured block (theta, theta_dot) the lever angle
  that balances all elements is found by Newton steps from the nominal solution; the residual
  is the member force against the load cell, in units of the block noise.
* Dynamic (SEE fitted): each impulse run starts at rest at the measured pre-impulse angle
  (the actuator length is solved so that the model rests there), the excitation is a torque
  pulse with 10 ms edges whose impulse, duration and onset are fitted per run (chapter 4's
  torque_magnitude / torque_stop_time); the residual is the swingarm angle in noise units.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ..model.dynamics import CornerModel, Inputs, rk4_step, simulate
from ..model.params import CornerParams
from ..model.plugins import fit_parameters
from ..model.statics import quasi_static
from .compiled import compiled
from .data import Dataset
from .generate import EDGE, pulse

SUBSTEPS = 2          #: RK4 substeps per 10 ms output sample (5 ms step)
#: resolution of the diagnosis model itself, added in quadrature to the measurement noise:
#: the quasi-static evaluation at block-averaged angle and velocity (about 1.5 lbf) and the 5 ms
#: RK4 step (about 0.01 deg against a fine-step integration)
FORCE_FLOOR = 1.5 * 4.4482216152605      # N
ANGLE_FLOOR = float(np.radians(0.01))    # rad
#: ... and of the drive channel's actuator length from the block-mean angle and the lever balance
#: (effect-free SYNTHETIC 60 s sweep: 0.010 mm RMS after the power-cycle offset and the lag are
#: profiled out, 0.04 mm at worst; the encoder's count is 0.1 mm of actuator length)
DRIVE_FLOOR = 0.02e-3                    # m


def stateful(elements) -> list:
    """The elements that carry a state the evaluator advances in time order (``stateful =
    True``: ``reset(shape)``, ``advance(d_theta, theta_dot)``; :mod:`.memory`)."""
    return [e for e in elements if getattr(e, "stateful", False)]


@dataclass
class Spec:
    """One candidate: its class and parameter declarations."""

    name: str
    cls: type
    params: dict[str, tuple[float, float, float]]
    events: dict[str, tuple[float, float, float]]
    needs_onset: bool = False
    effect: str = ""
    description: str = ""
    units: dict[str, str] = field(default_factory=dict)
    plugin: bool = False
    sensor: bool = False          #: a sensor / timing error (maps the measurements, no force)
    shape: tuple[str, ...] = ()   #: shape parameters (not sizes: they do not drop out alone)

    @staticmethod
    def of(name: str, cls: type, plugin: bool = False) -> "Spec":
        allp = fit_parameters(cls)
        ev = dict(getattr(cls, "event_parameters", {}) or {})
        return Spec(name, cls, {k: v for k, v in allp.items() if k not in ev},
                    {k: allp[k] for k in ev}, bool(getattr(cls, "needs_onset", False)),
                    str(getattr(cls, "effect", "") or name), str(getattr(cls, "description", "") or cls.__doc__ or ""),
                    dict(getattr(cls, "units", {}) or {}), plugin, bool(getattr(cls, "sensor", False)),
                    tuple(getattr(cls, "shape_parameters", ()) or ()))

    def plausible(self, p: CornerParams) -> dict[str, tuple[float, float]]:
        """The physically plausible range of each parameter the candidate declares (class
        attribute ``plausible``: a dict ``{name: (lo, hi)}`` or a callable of the corner's
        parameters returning one); parameters it does not declare are not checked."""
        pl = getattr(self.cls, "plausible", None)
        if pl is None:
            return {}
        if callable(pl):
            pl = pl(p)
        return {str(k): (float(v[0]), float(v[1])) for k, v in dict(pl).items()}


#: per run: impulse [N m s], duration [s], onset [s], rest-angle offset [rad] (the encoder gives
#: the rest angle only to within half a count)
NUIS = ("impulse", "duration", "onset", "rest")
REST_RANGE = 0.6 * 2.0 * np.pi / 2**13


class Problem:
    """A combination of candidates and the layout of its parameter vector x:
    [globals of each spec] + [event params per spec x run] + [nuisance per run]."""

    def __init__(self, specs: Sequence[Spec], n_runs: int, onsets: Sequence[float]):
        self.specs = list(specs)
        self.R = n_runs
        names, lo, hi, null, kind = [], [], [], [], []
        for s in self.specs:
            for k, (n0, a, b) in s.params.items():
                names.append(f"{s.name}.{k}"); null.append(n0); lo.append(a); hi.append(b); kind.append(-1)
        for s in self.specs:
            for k, (n0, a, b) in s.events.items():
                for r in range(n_runs):
                    names.append(f"{s.name}.{k}[{r}]"); null.append(n0); lo.append(a); hi.append(b); kind.append(r)
        for r in range(n_runs):
            for k, n0, a, b in (("impulse", 200.0, 5.0, 3000.0), ("duration", 0.08, 0.02, 0.3),
                                ("onset", onsets[r], onsets[r] - 0.08, onsets[r] + 0.05),
                                ("rest", 0.0, -REST_RANGE, REST_RANGE)):
                names.append(f"run{r}.{k}"); null.append(n0); lo.append(a); hi.append(b); kind.append(r)
        self.names = names
        self.lo, self.hi, self.null = np.array(lo), np.array(hi), np.array(null)
        self.kind = np.array(kind)          # -1 global, r: belongs to run r
        self.n_global = int(np.sum(self.kind == -1) - 0)
        self.n_event = sum(len(s.events) for s in self.specs) * n_runs
        self.nuis0 = len(names) - len(NUIS) * n_runs

    @property
    def key(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.specs)

    def candidate_values(self, x: np.ndarray) -> dict[str, dict[str, Any]]:
        """{spec: {param: value}} with event params as arrays over runs."""
        out: dict[str, dict[str, Any]] = {}
        i = 0
        for s in self.specs:
            out[s.name] = {}
            for k in s.params:
                out[s.name][k] = x[i]; i += 1
        for s in self.specs:
            for k in s.events:
                out[s.name][k] = x[i:i + self.R].copy(); i += self.R
        return out

    def nuisance(self, x: np.ndarray) -> np.ndarray:
        return x[self.nuis0:].reshape(self.R, len(NUIS))

    def with_nuisance(self, x: np.ndarray, nuis: np.ndarray) -> np.ndarray:
        x = x.copy()
        x[self.nuis0:] = np.asarray(nuis).ravel()
        return x


@dataclass
class Item:
    """One evaluation request: a problem at x, the quasi-static part and/or some runs."""

    problem: Problem
    x: np.ndarray
    qs: bool
    runs: Sequence[int]


def member_force(model: CornerModel, k, n_extra: int) -> np.ndarray:
    """SEE / load-cell member force (compression +) of a composite model: the nominal law plus
    every extra element's change of it (several candidates may each report one)."""
    nominal = model.elements[:len(model.elements) - n_extra]
    f0 = {}
    for e in nominal:
        f0.update(e.forces(k))
    base = f0["member_force"]
    total = base
    for e in model.elements[len(model.elements) - n_extra:]:
        fe = e.forces(k)
        if "member_force" in fe:
            total = total + (fe["member_force"] - base)
    return total


#: a batch counts as at rest before the impulse when no member's acceleration at its start
#: state exceeds this [rad/s^2] at any output time before it (over the 1 s before an impulse
#: that moves the angle by less than 1e-6 rad, 0.6 % of the angle noise floor)
REST_ACC = 2e-6


def _rest_steps(model: CornerModel, inputs: Inputs, th: np.ndarray, t_arr: np.ndarray, rest_until: float) -> int:
    """How many output samples the batch rests at its start state: 0 unless every member's
    acceleration at (theta0, 0) stays below ``REST_ACC`` at every output time before
    ``rest_until`` (then integrating that span would only reproduce theta0). Models with
    internal states are always integrated."""
    from ..model.dynamics import stateful_elements
    n = int(np.searchsorted(t_arr, rest_until, side="right")) - 1
    if n < 2 or stateful_elements(model):
        return 0
    om = np.zeros_like(th)
    with np.errstate(all="ignore"):
        for t in t_arr[:n + 1]:
            d, dd = inputs.actuator(t)
            acc = model.acceleration(t, th, om, d, dd, inputs.wheel_torque(t))
            if not np.all(np.abs(acc) < REST_ACC):
                return 0
    return n


def rk4(model: CornerModel, inputs: Inputs, theta0: np.ndarray, t_end: float, dt_out: float,
        substeps: int, rest_until: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The reference RK4 of :func:`vertex_suspension.model.dynamics.simulate` for a batch, returning
    only theta; a member that diverges becomes NaN instead of stopping the whole batch.
    Stateful candidates (:mod:`.memory`) are advanced after every step, in time order, with
    the step's change of angle and its end rate (their torque is held over the step).
    ``rest_until``: the time before which the inputs leave the batch at rest (the impulse's
    start); where every member is verified to rest there (:func:`_rest_steps`) and no candidate
    carries a state, integration starts at the last output sample before it."""
    mem = stateful(model.elements)
    n_out = int(round(t_end / dt_out)) + 1
    h = dt_out / substeps
    th = np.array(theta0, float)
    om = np.zeros_like(th)
    t_arr = np.arange(n_out) * dt_out
    out = np.empty((n_out, th.size))

    def f(t, th, om):
        d, dd = inputs.actuator(t)
        return om, model.acceleration(t, th, om, d, dd, inputs.wheel_torque(t))

    i0 = _rest_steps(model, inputs, th, t_arr, rest_until) if rest_until > 0 and not mem else 0
    out[:i0] = th
    with np.errstate(all="ignore"):
        for i in range(i0, n_out):
            out[i] = th
            if i == n_out - 1:
                break
            t = t_arr[i]
            for j in range(substeps):
                th1, om = rk4_step(f, t + j * h, h, th, om)
                for e in mem:
                    e.advance(th1 - th, om)
                th = th1
            bad = ~np.isfinite(th) | (np.abs(th) > 3.0)
            if bad.any():
                th = np.where(bad, np.nan, th)
                om = np.where(bad, np.nan, om)
    return t_arr, out


def _guarded_step(f: np.ndarray, slope: np.ndarray, slope0: np.ndarray | None, min_slope: float,
                  limit: float) -> np.ndarray:
    """Newton step f / slope, clipped to +-limit, zero where the slope is unusable; where a
    candidate's law is flat (a dead zone) a fraction of the nominal slope ``slope0`` steps out."""
    if slope0 is not None:
        slope = np.where(np.abs(slope) > 0.05 * np.abs(slope0), slope, 0.2 * slope0)
    ok = np.isfinite(slope) & (np.abs(slope) > min_slope)
    return np.clip(np.where(ok, f / np.where(ok, slope, 1.0), 0.0), -limit, limit)


def _lever_balance(model: CornerModel, th: np.ndarray, om: np.ndarray, acc: np.ndarray | None,
                   t: np.ndarray | float = 0.0):
    """q(phi): the generalized force of every element less the swingarm's inertia at (theta,
    theta_dot, theta_ddot) with the lever at angle phi, at rest relative to the swingarm."""
    g = model.geometry
    m, dm = model.mass(th)
    inertia = 0.0 if acc is None else m * acc + 0.5 * dm * om**2

    def q(ph):
        _, d_th, _ = g.actuator_length(th, ph)
        return model.generalized_force(model.snapshot_at_phi(th, ph, om, d_th * om, t=t)) - inertia
    return q


# -- the drive channel ----------------------------------------------------------------------------
def drive_nuisance(s) -> dict | None:
    """What the drive channel of sweep ``s`` needs: the blocks with a drive reading, an
    orthonormal basis of the nuisances profiled out there (the drive's offset, new at each
    power cycle, its lag and its lost motion at a reversal of the member force: a constant,
    the reported length's block slope and a step in the force's sign) and the noise of a
    block (the measured scatter and ``DRIVE_FLOOR`` in quadrature). None: no drive stream (or
    too few blocks with one). ``s.sigma`` is the force noise with the model's floor."""
    if getattr(s, "drive", None) is None:
        return None
    ok = np.isfinite(s.drive) & np.isfinite(s.drive_rate)
    if ok.sum() < 10:
        return None
    # the nuisances: the power-cycle offset (a constant), the lag (the reported rate) and the
    # lost motion of the drive path where the member force changes sign (a clearance at the
    # pin, the drive's own screw backlash: motor counts do not see it), a smooth step in the
    # measured force's sign (its width three noise units of a block)
    step = np.tanh(s.force[ok] / (3.0 * s.sigma))
    A = np.column_stack([np.ones(int(ok.sum())), s.drive_rate[ok], step])
    U, sv, _ = np.linalg.svd(A, full_matrices=False)
    Q = U[:, sv > 1e-8 * sv[0]]                    # a sweep whose force keeps its sign: no step
    sig = float(np.hypot(s.drive_sigma or 0.0, DRIVE_FLOOR))
    return {"ok": ok, "Q": Q, "A": A, "sigma": sig, "lag_term": np.zeros(int(ok.sum()))}


def drive_lag_term(s, nz: dict, d_model: np.ndarray) -> np.ndarray:
    """The lag's second-order term of the residual. The reported length is lagged,
    ``d(t - lag) = d - lag d_dot + lag^2 / 2 d_ddot``, and the profiled rate is the reported
    one, itself lagged (``d_dot - lag d_ddot``), so the residual model - reported is
    ``lag (reported rate) + lag^2 / 2 d_ddot``: the rate term is profiled, this one is
    returned. In a sinusoidal sweep ``d_ddot`` is proportional to ``d``'s distance from the
    middle, so the term would read as a scale error (2e-4 at a 16 s sweep with the drive's
    50 ms lag). The lag is taken from the nominal model's residual (``d_model``), the
    acceleration from the reported length (its block slopes differentiated, smoothed over 5
    blocks)."""
    ok = nz["ok"]
    r = d_model[ok] - s.drive[ok]
    coef = np.linalg.lstsq(nz["A"], r, rcond=None)[0]
    lag = float(np.clip(coef[1], -0.5, 0.5))        # the residual's rate term
    t = s.t[ok]
    acc = np.gradient(s.drive_rate[ok], t) if t.size > 2 else np.zeros(t.size)
    acc = np.convolve(acc, np.ones(5) / 5.0, mode="same")
    return 0.5 * lag**2 * acc


def drive_residual(s, nz: dict, d_model: np.ndarray, sensors: Sequence) -> np.ndarray:
    """Drive channel: the actuator length the model gives at each block (the lever balance at
    the block's true angle), through the drive's sensor maps, against the drive-reported block
    mean, with the offset and lag profiled out (projected out of the residual, which is the
    residual at their best values); in noise units, 0 where a block has no drive reading.
    ``d_model``: (members, blocks)."""
    d = np.asarray(d_model, float)
    for e in sensors:
        d = e.measured_length(d)
    ok, Q = nz["ok"], nz["Q"]
    r = (d[:, ok] - nz["lag_term"] - s.drive[ok]) / nz["sigma"]
    r = r - (r @ Q) @ Q.T
    out = np.zeros(d.shape)
    out[:, ok] = r
    return out


# -- the drive-input sweep channel (friction with memory) ------------------------------------------
#: sub-samples per sweep block at which the drive-input channel solves the moment balance (a
#: 0.2 s block: 50 ms, against the injected stick-slip's period of about 0.4 s)
DI_SUBSAMPLES = 4
#: the trial steps [rad] at which the drive-input channel brackets each sub-sample's balance (from
#: a tenth of a microradian, far below the bristle's presliding, to 0.5 rad, beyond any slip)
DI_GRID = np.concatenate([[0.0], np.geomspace(1e-7, 0.5, 40)])
DI_BISECT = 18         #: bisection steps inside the bracket (its width / 2^18)
#: noise of a block-mean angle in the drive-input channel: the 13-bit encoder's quantisation
#: (a stuck arm's reading does not average it down) and the model's floor in quadrature
DI_ANGLE_SIGMA = float(np.hypot(2.0 * np.pi / 2**13 / np.sqrt(12.0), ANGLE_FLOOR))


def supports_drive_input(elements) -> bool:
    """Whether the stateful elements can be integrated by the drive-input channel: each needs
    ``step_state(z, d_theta, theta_dot)`` (the state after a trial step, not committed) and
    ``torque_of(z)`` besides the stateful contract (:mod:`.memory`)."""
    mem = stateful(elements)
    return bool(mem) and all(hasattr(e, "step_state") and hasattr(e, "torque_of") for e in mem)


def drive_input_path(s, nz: dict, d_nominal: np.ndarray, m: int = DI_SUBSAMPLES) -> dict | None:
    """The drive-input channel's input for sweep ``s``: the actuator length at ``m`` sub-samples
    of every block, from the drive-reported block means and slopes, corrected by the nuisances
    the drive channel profiles out (the power-cycle offset, the lag and the lost motion at a
    reversal of the member force), fitted once to the nominal model's length ``d_nominal`` (the
    length at which the nominal member carries the measured force at the measured angle).
    Blocks without a drive reading take the line between their neighbours. None: no drive
    stream or too few blocks.

    Returns ``t`` (block time from the first block), ``d``, ``d_dot``, ``theta_dot`` (the
    block's measured slope) and ``theta_guess`` (the block's angle line), each (blocks, m)
    flattened, with ``m`` and ``h`` (the sub-sample spacing [s])."""
    if nz is None or s.n < 3:
        return None
    ok = nz["ok"]
    coef = np.linalg.lstsq(nz["A"], d_nominal[ok] - s.drive[ok], rcond=None)[0]
    d_blk = np.full(s.n, np.nan)
    d_blk[ok] = s.drive[ok] + nz["A"] @ coef
    rate = np.where(ok, s.drive_rate, np.nan)
    idx = np.flatnonzero(ok)
    d_blk = np.interp(s.t, s.t[idx], d_blk[idx])
    rate = np.interp(s.t, s.t[idx], rate[idx])
    hb = float(np.median(np.diff(s.t)))
    off = ((np.arange(m) + 0.5) / m - 0.5) * hb
    t = (s.t - s.t[0])[:, None] + off
    return {"t": t.ravel(), "d": (d_blk[:, None] + rate[:, None] * off).ravel(),
            "d_dot": np.repeat(rate, m), "theta_dot": np.repeat(s.theta_dot, m),
            "theta_guess": (s.theta[:, None] + s.theta_dot[:, None] * off).ravel(),
            "m": m, "h": hb / m, "coef": coef}


def drive_input_equilibrium(model: CornerModel, path: dict, P: int, iters: int = 6):
    """The memoryless part of the drive-input channel: at every sub-sample the swingarm angle at
    which ``model`` balances with the actuator at the input length (guarded Newton on theta,
    the measured block slope for the rate terms; inertia neglected, as in the sweep channel),
    and the balance's stiffness ``-dQ/dtheta`` there. Arrays (P, samples)."""
    K = path["t"].size
    th = np.broadcast_to(path["theta_guess"], (P, K)).copy()
    d = np.broadcast_to(path["d"], (P, K))
    dd = np.broadcast_to(path["d_dot"], (P, K))
    w = np.broadcast_to(path["theta_dot"], (P, K))
    t = np.broadcast_to(path["t"], (P, K))

    def q(x):
        return model.generalized_force(model.snapshot(x, w, d, dd, t))
    with np.errstate(all="ignore"):
        for _ in range(iters):
            q0 = q(th)
            slope = (q(th + 1e-7) - q0) / 1e-7
            th = th - _guarded_step(q0, slope, None, 1e-3, 0.05)
        q0 = q(th)
        k = -(q(th + 1e-7) - q0) / 1e-7
    return th, k


def drive_input_sweep(mem: Sequence, th_eq: np.ndarray, k: np.ndarray, h: float) -> np.ndarray:
    """The stateful part of the drive-input channel, sample by sample in time order: at each
    sub-sample the angle step from the previous angle at which the balance's memoryless part,
    linearised about its equilibrium (``-k (theta - th_eq)``), and the stateful elements' torque
    after that step (``step_state``, the rate = step / ``h``) sum to zero. A stuck arm therefore
    stays where it is (the bristle's stiff presliding spring takes the moment) while the drive
    moves, until the moment exceeds what the friction holds, then slips to the balance with the
    sliding friction. Of several balances along the way the first (smallest step) is taken: the
    step is bracketed on ``DI_GRID`` and bisected. The states start at their sweep reset
    (``reset``) at the first sub-sample's equilibrium. Returns the angles (P, samples); the
    elements' states end at the last sample."""
    P, K = th_eq.shape
    for e in mem:
        e.reset((P, 1))
    zs = [np.array(np.broadcast_to(e.z, (P, 1)), float) for e in mem]
    out = np.empty((P, K))
    th = th_eq[:, :1].copy()

    def T(step):
        tot = np.zeros(np.broadcast(th, step).shape)
        for e, z in zip(mem, zs):
            tot = tot + e.torque_of(e.step_state(z, step, step / h))
        return tot

    def H(step, i):
        return -k[:, i:i + 1] * (th + step - th_eq[:, i:i + 1]) + T(step)
    with np.errstate(all="ignore"):
        for i in range(K):
            sgn = np.sign(H(np.zeros((P, 1)), i))
            tg = T(sgn * DI_GRID[None, :])
            hg = sgn * (-k[:, i:i + 1] * (th + sgn * DI_GRID[None, :] - th_eq[:, i:i + 1]) + tg)
            # > 0 until the balance is passed; a member whose stateful torque is zero at every
            # trial step (the null) takes the memoryless equilibrium exactly
            free = np.all(tg == 0.0, axis=1, keepdims=True)
            past = hg <= 0.0
            j = np.where(past.any(axis=1), np.argmax(past, axis=1), DI_GRID.size - 1)
            lo = DI_GRID[np.maximum(j - 1, 0)][:, None]
            hi = DI_GRID[j][:, None]
            for _ in range(DI_BISECT):
                mid = 0.5 * (lo + hi)
                pos = sgn * H(sgn * mid, i) > 0.0
                lo, hi = np.where(pos, mid, lo), np.where(pos, hi, mid)
            step = sgn * 0.5 * (lo + hi)
            step = np.where(np.isfinite(step), step, 0.0)
            step = np.where(free, th_eq[:, i:i + 1] - th, step)
            zs = [e.step_state(z, step, step / h) for e, z in zip(mem, zs)]
            th = np.where(free, th_eq[:, i:i + 1], th + step)
            out[:, i] = th[:, 0]
    for e, z in zip(mem, zs):
        e.z = z
    return out


class Evaluator:
    """Residuals of the nominal model + candidates on one dataset (training or held-out)."""

    def __init__(self, p: CornerParams, data: Dataset, library: Mapping[str, Spec]):
        self.p_lc = p.replace(load_cell=True)
        self.p_see = p.replace(load_cell=False)
        data = copy.deepcopy(data)            # despiking and the noise floor act on a copy
        for s in data.sweeps:
            s.meta["sigma_measured"] = s.sigma
            s.sigma = float(np.hypot(s.sigma, FORCE_FLOOR))
        for r in data.impulses:
            r.meta["sigma_measured"] = r.sigma
            r.sigma = float(np.hypot(r.sigma, ANGLE_FLOOR))
        self.data = data
        self.library = dict(library)
        self.m_lc = CornerModel(self.p_lc)
        self.m_see = CornerModel(self.p_see)
        self.sweeps = []
        for s in data.sweeps:
            qs = quasi_static(self.m_lc, s.theta)      # at rest; the velocity enters below
            self.sweeps.append({"phi": qs.phi, "regime": qs.regime, "force0": qs.member_force})
            self.sweeps[-1]["drive"] = drive_nuisance(s)
        if data.sweeps:                                 # nominal lever angle at the measured velocity
            for s, pre in zip(data.sweeps, self.sweeps):
                pre["acc"] = np.gradient(s.theta_dot, s.t) if s.n > 2 else np.zeros(s.n)
                pre["phi"] = self._newton_phi(self.m_lc, s.theta[None], s.theta_dot[None], pre["phi"][None],
                                              acc=pre["acc"][None])[0]
                pre["slope"] = self._phi_slope(self.m_lc, s.theta, s.theta_dot, pre["phi"], pre["acc"])
                if pre["drive"] is not None:   # the nominal drive length: the lag's second-order term
                    pre["drive"]["force_rate"] = np.gradient(s.force, s.t) if s.n > 2 else np.zeros(s.n)
                    d_nom = self._drive_length(self.m_lc, 0, s.theta[None], s.theta_dot[None], s.force[None],
                                               pre["phi"][None], s.t[None] - s.t[0])[0]
                    pre["drive"]["lag_term"] = drive_lag_term(s, pre["drive"], d_nom)
                    pre["drive_input"] = drive_input_path(s, pre["drive"], d_nom)
                    pre["angle_sigma"] = DI_ANGLE_SIGMA
        self.runs = []
        for r in data.impulses:
            m = self.dyn_model(r)
            d0 = self._solve_d(m, np.array([r.theta0]),
                               m.geometry.actuator_length(np.array([r.theta0]), np.zeros(1))[0])[0]
            z = np.zeros(1)
            th = np.array([r.theta0])
            q0 = m.generalized_force(m.snapshot(th, z, np.array([d0]), z, 0.0))
            q1 = m.generalized_force(m.snapshot(th, z, np.array([d0 + 1e-7]), z, 0.0))
            self.runs.append({"d0": float(d0), "t_end": float(r.t[-1]) + 0.02,
                              "slope": float(((q1 - q0) / 1e-7)[0])})
        self.t_end = max([x["t_end"] for x in self.runs], default=0.0)
        self.m_total = sum(s.n for s in data.sweeps) + sum(r.n for r in data.impulses)

    def dyn_model(self, run) -> CornerModel:
        """The nominal corner of an impulse run: with the load cell if the run had it fitted."""
        return self.m_lc if run.load_cell else self.m_see

    # -- structure -------------------------------------------------------------------------
    @property
    def R(self) -> int:
        return len(self.data.impulses)

    def onsets(self) -> list[float]:
        return [r.onset for r in self.data.impulses]

    def problem(self, names: Sequence[str]) -> Problem:
        return Problem([self.library[n] for n in names], self.R, self.onsets())

    def blocks(self) -> list[tuple[str, int]]:
        return ([("sweep", s.n) for s in self.data.sweeps] + [("run", r.n) for r in self.data.impulses]
                + [("drive", s.n) for s, pre in zip(self.data.sweeps, self.sweeps) if pre["drive"] is not None])

    @property
    def drive_sweeps(self) -> list[int]:
        """The sweeps that have a drive channel block (after every run's block, in order)."""
        return [i for i, pre in enumerate(self.sweeps) if pre["drive"] is not None]

    # -- elements --------------------------------------------------------------------------
    def _elements(self, p: CornerParams, values: list[dict[str, dict[str, Any]]], shape: tuple,
                  onset: np.ndarray | None) -> list:
        """Composite candidate elements for a batch of members; ``values[b]`` maps spec -> params."""
        used = sorted({n for v in values for n in v})
        elems = []
        for name in used:
            spec = self.library[name]
            kw: dict[str, Any] = {}
            for k, (n0, _, _) in {**spec.params, **spec.events}.items():
                arr = np.array([v[name][k] if name in v else n0 for v in values], float)
                kw[k] = arr.reshape(shape)
            if spec.needs_onset:
                kw["onset"] = (onset if onset is not None else np.full(len(values), np.inf)).reshape(shape)
            elems.append(spec.cls(p, **kw))
        return elems

    @staticmethod
    def _split(elems: list) -> tuple[list, list]:
        """Force elements and sensor maps (``sensor = True``: they change what is measured)."""
        return ([e for e in elems if not getattr(e, "sensor", False)],
                [e for e in elems if getattr(e, "sensor", False)])

    @staticmethod
    def _solve_d(model: CornerModel, theta0: np.ndarray, d: np.ndarray, iters: int = 7,
                 slope0: np.ndarray | None = None) -> np.ndarray:
        """Actuator length at which the model rests at theta0 (guarded Newton). Where a
        candidate makes the law flat (a dead zone), the nominal slope ``slope0`` moves the
        iterate out of it."""
        d = np.array(d, float)
        z = np.zeros_like(theta0)
        with np.errstate(all="ignore"):
            for _ in range(iters):
                q0 = model.generalized_force(model.snapshot(theta0, z, d, z, 0.0))
                q1 = model.generalized_force(model.snapshot(theta0, z, d + 1e-7, z, 0.0))
                d = d - _guarded_step(q0, (q1 - q0) / 1e-7, slope0, 1e-3, 0.01)
        return d

    # -- evaluation ------------------------------------------------------------------------
    def evaluate(self, items: Sequence[Item]) -> list[dict]:
        return evaluate_many([(self, items)])[0]

    def _evaluate_qs(self, items: Sequence[Item]) -> list[dict]:
        """The quasi-static part of :meth:`evaluate` (the runs are left to the caller)."""
        out: list[dict] = [{"qs": None, "runs": {}} for _ in items]
        qs_items = [i for i, it in enumerate(items) if it.qs and self.data.sweeps]
        if qs_items:
            vals = [items[i].problem.candidate_values(items[i].x) for i in qs_items]
            # event parameters do not act on the sweep
            vals = [{n: {k: (v if np.ndim(v) == 0 else self.library[n].events[k][0]) for k, v in d.items()}
                     for n, d in vv.items()} for vv in vals]
            res, drive = self._qs(vals)
            for j, i in enumerate(qs_items):
                out[i]["qs"] = res[j]
                if self.drive_sweeps:
                    out[i]["drive"] = drive[j]
        return out

    @staticmethod
    def _newton_phi(model: CornerModel, th: np.ndarray, om: np.ndarray, phi: np.ndarray,
                    iters: int = 7, acc: np.ndarray | None = None, slope0: np.ndarray | None = None,
                    t: np.ndarray | float = 0.0) -> np.ndarray:
        """Lever angle balancing every element and the swingarm's inertia at (theta,
        theta_dot, theta_ddot), the lever at rest relative to the swingarm (d_dot =
        dd/dtheta theta_dot). Guarded Newton; where a candidate's law is flat (a dead zone)
        the nominal slope ``slope0`` moves the iterate out of it."""
        q = _lever_balance(model, th, om, acc, t)
        phi = np.array(phi, float)
        with np.errstate(all="ignore"):
            for _ in range(iters):
                f0 = q(phi)
                phi = phi - _guarded_step(f0, (q(phi + 1e-6) - f0) / 1e-6, slope0, 1e-6, 0.05)
        return phi

    @staticmethod
    def _drive_length(model: CornerModel, n_extra: int, th, om, force, phi, t, iters: int = 6) -> np.ndarray:
        """Drive channel: the actuator length at which the member, at the (true) angle ``th``,
        carries the measured (true) load-cell ``force``: the lever angle is solved from the
        member's law (Newton), not from the balance of the force laws, so the channel checks
        the drive against the kinematics and the member, whatever the force laws; candidates
        that change the member's law (``forces()`` with ``member_force``) act on it."""
        g = model.geometry
        ph = np.array(np.broadcast_to(phi, np.shape(th)), float)

        def f(p):
            _, d_th, _ = g.actuator_length(th, p)
            return -member_force(model, model.snapshot_at_phi(th, p, om, d_th * om, t=t), n_extra) - force
        with np.errstate(all="ignore"):
            for _ in range(iters):
                f0 = f(ph)
                ph = ph - _guarded_step(f0, (f(ph + 1e-6) - f0) / 1e-6, None, 1e-3, 0.05)
        return g.actuator_length(th, ph)[0]

    def _phi_slope(self, model: CornerModel, th, om, phi, acc) -> np.ndarray:
        q = _lever_balance(model, th, om, acc)
        return (q(phi + 1e-6) - q(phi)) / 1e-6

    def despike(self, blocks: Sequence[np.ndarray], limit: float = 12.0) -> int:
        """Drop isolated samples of the impulse runs whose residual jumps more than ``limit``
        noise units from the median of its neighbours' residuals: spurious samples the
        offline rule let through (model-aided). Returns how many were dropped."""
        ns = len(self.data.sweeps)
        n = 0
        for j, r in enumerate(self.data.impulses):
            z = np.asarray(blocks[ns + j])
            bad = np.zeros(z.size, bool)
            for i in range(2, z.size - 2):
                nb = np.concatenate([z[i - 2:i], z[i + 1:i + 3]])
                bad[i] = abs(z[i] - np.median(nb)) > limit
            if bad.any():
                r.t, r.theta = r.t[~bad], r.theta[~bad]
                r.meta["despiked"] = int(r.meta.get("despiked", 0)) + int(bad.sum())
                n += int(bad.sum())
        self.m_total = sum(s.n for s in self.data.sweeps) + sum(r.n for r in self.data.impulses)
        return n

    def _qs(self, vals: list[dict]) -> list[np.ndarray]:
        """Quasi-static channel. What an element sees here: ``t`` = the block's centre time [s]
        from the sweep's first block, ``theta`` and ``theta_dot`` the block's angle and slope
        (through the sensor maps of the candidates, if any), the lever angle that balances
        every element, ``d_dot = dd/dtheta theta_dot`` and no external torque."""
        P = len(vals)
        elems = self._elements(self.p_lc, vals, (P, 1), None)
        forces, sensors = self._split(elems)
        model = CornerModel(self.p_lc, extra=forces)
        g = model.geometry
        per_item = [[] for _ in range(P)]
        per_drive = [[] for _ in range(P)]
        for s, pre in zip(self.data.sweeps, self.sweeps):
            th = np.broadcast_to(s.theta, (P, s.n))
            om = np.broadcast_to(s.theta_dot, (P, s.n))
            t_rel = np.broadcast_to(s.t - s.t[0], (P, s.n))
            th_drive = th                         # the drive is read at the encoder's time (no skew)
            for e in sensors:
                th_drive, _ = e.true_angle(th_drive, om)
            for e in sensors:                     # the angle at which the force sample was taken
                th, om = e.force_sample_angle(th, om)
            for e in sensors:                     # measured -> true angle
                th, om = e.true_angle(th, om)
            for e in stateful(forces):            # memory: advanced block by block in time order
                e.reset((P, 1))
                zs = [e.z]
                for i in range(1, s.n):
                    e.advance(th[:, i:i + 1] - th[:, i - 1:i], om[:, i:i + 1])
                    zs.append(e.z)
                e.z = np.concatenate(zs, axis=1)
            phi = np.broadcast_to(pre["phi"], (P, s.n)).copy()
            if elems:
                phi = self._newton_phi(model, th, om, phi, acc=np.broadcast_to(pre["acc"], (P, s.n)),
                                       slope0=np.broadcast_to(pre["slope"], (P, s.n)), t=t_rel)
            _, d_th, _ = g.actuator_length(th, phi)
            k = model.snapshot_at_phi(th, phi, om, d_th * om, t=t_rel)
            force = -member_force(model, k, len(forces))
            for e in sensors:                     # true -> logged force
                force = e.measured_force(force, t_rel)
            r = (force - s.force) / s.sigma
            for b in range(P):
                per_item[b].append(r[b])
            if pre["drive"] is not None:
                f_true = np.broadcast_to(s.force, (P, s.n))
                for e in sensors:                 # logged -> true force at the block's time (first order)
                    f_true = e.true_force(f_true, pre["drive"]["force_rate"], t_rel)
                om_d = np.broadcast_to(s.theta_dot, (P, s.n))
                d_pred = self._drive_length(model, len(forces), th_drive, om_d, f_true, phi, t_rel)
                rd = drive_residual(s, pre["drive"], d_pred, sensors)
                for b in range(P):
                    per_drive[b].append(rd[b])
        return ([np.concatenate(x) for x in per_item],
                [np.concatenate(x) if x else np.zeros(0) for x in per_drive])

    # -- the drive-input sweep channel ------------------------------------------------------
    def drive_input(self, problem: Problem, x: np.ndarray) -> list[dict] | None:
        """The drive-input sweep channel of every sweep with a drive stream (None: none has
        one): the drive's length is the input (:func:`drive_input_path`), the swingarm angle
        and the member force are outputs, the memoryless elements balanced at each sub-sample
        (:func:`drive_input_equilibrium`) and the stateful ones integrated sample by sample in
        time order (:func:`drive_input_sweep`). Per sweep: ``angle`` = (measured - predicted
        block-mean angle) / the block's angle noise, ``force`` = (predicted - measured
        load-cell force) / the block's force noise (the sweep channel's sign), ``theta`` the
        predicted sub-sample angles. Force candidates only: sensor maps are not applied
        (a problem holding one is refused), event parameters take their null."""
        if any(s.sensor for s in problem.specs):
            raise ValueError("the drive-input channel takes no sensor candidates")
        v = problem.candidate_values(x)
        v = {n: {k: (a if np.ndim(a) == 0 else self.library[n].events[k][0]) for k, a in d.items()}
             for n, d in v.items()}
        elems = self._elements(self.p_lc, [v], (1, 1), None)
        forces, _ = self._split(elems)
        if stateful(forces) and not supports_drive_input(forces):
            raise ValueError("a stateful element without step_state / torque_of cannot be integrated here")
        mem = stateful(forces)
        model = CornerModel(self.p_lc, extra=[e for e in forces if e not in mem])
        n_extra = len(forces) - len(mem)
        out = []
        for s, pre in zip(self.data.sweeps, self.sweeps):
            if pre.get("drive_input") is None:
                continue
            path = pre["drive_input"]
            th_eq, k = drive_input_equilibrium(model, path, 1)
            th = drive_input_sweep(mem, th_eq, k, path["h"]) if mem else th_eq
            snap = model.snapshot(th, path["theta_dot"], path["d"], path["d_dot"], path["t"])
            f = -member_force(model, snap, n_extra)
            m = path["m"]
            out.append({"angle": (s.theta - th.reshape(-1, m).mean(axis=1)) / pre["angle_sigma"],
                        "force": (f.reshape(-1, m).mean(axis=1) - s.force) / s.sigma, "theta": th[0]})
        return out if out else None

    def _dyn_group(self, members: list[tuple["Evaluator", Item, int]], load_cell: bool) -> list[np.ndarray]:
        """One batched integration of impulse runs ``(evaluator, item, run)``: this evaluator's
        and any other's with the same corner and library (:func:`evaluate_many`)."""
        B = len(members)
        pc = self.p_lc if load_cell else self.p_see
        vals, nuis, th0 = [], np.empty((B, len(NUIS))), np.empty(B)
        for b, (ev, it, r) in enumerate(members):
            v = it.problem.candidate_values(it.x)
            v = {n: {k: (x[r] if np.ndim(x) else x) for k, x in d.items()} for n, d in v.items()}
            vals.append(v)
            nuis[b] = it.problem.nuisance(it.x)[r]
            th0[b] = ev.data.impulses[r].theta0
        th0 = th0 + nuis[:, 3]
        onset = nuis[:, 2]
        elems = self._elements(pc, vals, (B,), onset)
        forces, sensors = self._split(elems)
        z = np.zeros(B)
        for e in sensors:                         # measured -> true rest angle
            th0, _ = e.true_angle(th0, z)
        model = CornerModel(pc, extra=forces)
        d0 = np.array([ev.runs[r]["d0"] for ev, _, r in members])
        slope0 = np.array([ev.runs[r]["slope"] for ev, _, r in members])
        d = self._solve_d(model, th0, d0, slope0=slope0)
        mag = nuis[:, 0] / nuis[:, 1]
        inputs = Inputs(lambda t: (d, np.zeros_like(d)), pulse(mag, nuis[:, 1], onset))
        t_end = max(ev.t_end for ev, _, _ in members)
        t_out, theta = rk4(compiled(model), inputs, th0, t_end, 0.01, SUBSTEPS,
                           rest_until=float(np.min(onset)) - EDGE if B else 0.0)
        for e in sensors:                         # true -> logged angle
            theta = e.measured_angle(theta)
        out = []
        for b, (ev, _, r) in enumerate(members):
            run = ev.data.impulses[r]
            sim = np.interp(run.t, t_out, theta[:, b])
            out.append((sim - run.theta) / run.sigma)
        return out

    def simulate_run(self, problem: Problem, x: np.ndarray, r: int) -> np.ndarray:
        """Model angle at the data times of run r (for plots)."""
        res = self.evaluate([Item(problem, x, False, [r])])[0]["runs"][r]
        run = self.data.impulses[r]
        return run.theta + res * run.sigma

    def qs_force(self, problem: Problem, x: np.ndarray) -> list[np.ndarray]:
        res = self.evaluate([Item(problem, x, True, [])])[0]["qs"]
        out, i = [], 0
        for s in self.data.sweeps:
            out.append(s.force + res[i:i + s.n] * s.sigma)
            i += s.n
        return out


def _same_model(a: Evaluator, b: Evaluator) -> bool:
    return a is b or (a.p_see == b.p_see and a.library == b.library)


def evaluate_many(requests: Sequence[tuple[Evaluator, Sequence[Item]]]) -> list[list[dict]]:
    """:meth:`Evaluator.evaluate` of several evaluators (e.g. the training and the held-out
    data) at once: each one's quasi-static channel on its own, the impulse runs of all those
    with the same corner and library in one batched integration per load-cell setting (the
    integration is member-wise: a member follows the same steps in any batch; the output grid
    runs to the latest end). Fewer, larger integrations: the cost of one is mostly the per-step
    overhead, little the batch size."""
    outs = [ev._evaluate_qs(items) for ev, items in requests]
    groups: list[list[int]] = []
    for q, (ev, _) in enumerate(requests):
        for g in groups:
            if _same_model(requests[g[0]][0], ev):
                g.append(q)
                break
        else:
            groups.append([q])
    for g in groups:
        members = [(q, i, r) for q in g for i, it in enumerate(requests[q][1]) for r in it.runs]
        lib = requests[g[0]][0].library
        for lc in (False, True):
            for mem in (False, True):
                sel = [(q, i, r) for q, i, r in members if requests[q][0].data.impulses[r].load_cell == lc
                       and _has_memory(requests[q][1][i].problem, lib) == mem]
                if not sel:
                    continue
                res = requests[g[0]][0]._dyn_group([(requests[q][0], requests[q][1][i], r) for q, i, r in sel], lc)
                for (q, i, r), rr in zip(sel, res):
                    outs[q][i]["runs"][r] = rr
    return outs


def _has_memory(problem: Problem, library: Mapping[str, Spec]) -> bool:
    """Whether a problem holds a stateful candidate. Such members are integrated as a batch of
    their own: a batch with one is integrated from t = 0, the others' batch from just before
    the impulse where it rests (:func:`rk4`), and only with the elements its members use."""
    return any(getattr(library[s.name].cls, "stateful", False) for s in problem.specs)
