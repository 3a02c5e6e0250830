"""SYNTHETIC data: the physics core plus the sensor artifacts of the rover's real logs.

Nothing here is measured. One generator serves the estimator tests, the sample bags and the
diagnosis' blind tests: it integrates a corner (any :class:`CornerModel`, so injected
effects are simulated too) and then records it the way the rover's logger does:

* swingarm encoder at 100 Hz, 13-bit quantisation, a velocity channel with noise;
* spurious samples inserted about every 0.11 s, near the true values and trending with them
  (dissertation 4.1.3.1), labelled in the truth so filters can be scored;
* dropouts (no encoder or actuator samples for a while);
* the drive's actuator length: derived from motor counts, so it carries an offset that is
  new at each power cycle, a limited resolution and a lag;
* the load cell on the SEE where one is fitted, with noise.

Every :class:`Recording` carries ``meta["synthetic"] = True``.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np

from ..model import units as u
from ..model.dynamics import CornerModel, Inputs, Trajectory, constant_actuator, member_outputs, simulate, sweep_actuator
from ..model.params import CornerParams
from ..model.statics import equilibrium


#: the SensorModel fields that are sensor / timing errors (zero: none)
SENSOR_ERROR_FIELDS = ("encoder_offset", "encoder_scale", "load_cell_offset", "load_cell_scale",
                       "load_cell_drift", "load_cell_delay", "actuator_offset_error", "actuator_scale")


@dataclass(frozen=True)
class SensorModel:
    """Artifacts of the rover's logs (defaults documented in the README)."""

    rate: float = 100.0                     #: Hz
    encoder_bits: int = 13
    velocity_noise: float = np.radians(0.3)  #: rad/s, encoder velocity channel
    glitch_period: float = 0.11             #: s between spurious samples
    glitch_jitter: float = 0.003            #: s
    glitch_size: tuple[float, float] = (np.radians(0.25), np.radians(2.0))   #: rad, offset range
    glitch_velocity_size: tuple[float, float] = (np.radians(1.0), np.radians(6.0))  #: rad/s
    glitches: bool = True
    dropouts: tuple[tuple[float, float], ...] = ()   #: (start, duration) [s]
    actuator_offset: float | None = None    #: m; None: drawn N(0, actuator_offset_sigma)
    actuator_offset_sigma: float = 0.1 * u.IN
    actuator_resolution: float = 0.001 * u.IN
    actuator_lag: float = 0.05              #: s
    load_cell_noise: float = 3.0 * u.LBF    #: N
    # sensor and timing errors (SYNTHETIC faults of the sensor path; all zero by default,
    # see sim/sensor_effects.py): the physics is not touched, only what is logged
    encoder_offset: float = 0.0             #: rad added to the logged angle (zero error)
    encoder_scale: float = 0.0              #: logged angle (1 + scale) x true (gain error)
    load_cell_offset: float = 0.0           #: N added to every load-cell sample
    load_cell_scale: float = 0.0            #: logged force (1 + scale) x true
    load_cell_drift: float = 0.0            #: N/s, an offset growing from the recording's start
    load_cell_delay: float = 0.0            #: s the load cell is stamped late against the encoder
    actuator_offset_error: float = 0.0      #: m, a persistent zero error of the drive's length (on top
    #                                         of the offset new at each power cycle)
    actuator_scale: float = 0.0             #: the drive reports (1 + scale) x the true length (counts
    #                                         to length, e.g. a lead-screw pitch error)
    imu_noise: float = np.radians(0.2)      #: rad

    @property
    def encoder_lsb(self) -> float:
        return 2.0 * np.pi / 2**self.encoder_bits

    def clean(self) -> "SensorModel":
        """The same sensors without spurious samples and dropouts."""
        return replace(self, glitches=False, dropouts=())


@dataclass
class Scenario:
    """What the simulated rover does (inputs and initial state)."""

    name: str
    duration: float
    inputs: Inputs
    theta0: float
    theta_dot0: float = 0.0
    description: str = ""
    params: dict[str, Any] = field(default_factory=dict)


def rest_scenario(model: CornerModel, theta_deg: float = 9.0, duration: float = 20.0) -> Scenario:
    d = float(model.geometry.actuator_length(np.radians(theta_deg), 0.0)[0])
    return Scenario("rest", duration, Inputs(constant_actuator(d)), equilibrium(model, d),
                    description=f"standing still at {theta_deg} deg", params={"theta_deg": theta_deg})


def sweep_scenario(model: CornerModel, cycles: float = 5.0, period: float = 60.0,
                   range_deg: tuple[float, float] = (-10.63, 35.90)) -> Scenario:
    """Chapter 2/4 height cycling: the actuator moves the swingarm over ``range_deg``."""
    g = model.geometry
    d_lo = float(g.actuator_length(np.radians(range_deg[1]), 0.0)[0])
    d_hi = float(g.actuator_length(np.radians(range_deg[0]), 0.0)[0])
    d0 = max(d_lo, d_hi)
    return Scenario("sweep", cycles * period, Inputs(sweep_actuator(min(d_lo, d_hi), d0, period)),
                    equilibrium(model, d0), description=f"{cycles} height cycles of {period} s",
                    params={"cycles": cycles, "period": period, "range_deg": list(range_deg)})


def impulse_scenario(model: CornerModel, theta_deg: float = 15.0, magnitude: float = 3000.0,
                     duration: float = 0.1, t0: float = 1.0, t_end: float = 6.0,
                     disturbance: np.ndarray | None = None, dt: float = 0.01) -> Scenario:
    """Chapter 4 obstacle: constant actuator length, a torque step of ``magnitude`` [N m].

    ``disturbance`` (optional) is a piecewise-constant extra wheel torque, one value per
    ``dt`` (terrain roughness; the filter's consistency tests draw it from the filter's own
    process model).
    """
    d = float(model.geometry.actuator_length(np.radians(theta_deg), 0.0)[0])

    def torque(t: float) -> float:
        tau = magnitude if t0 <= t < t0 + duration else 0.0
        if disturbance is not None:
            i = min(int(t / dt + 1e-9), len(disturbance) - 1)
            tau += float(disturbance[i])
        return tau

    return Scenario("impulse", t_end, Inputs(constant_actuator(d), torque), equilibrium(model, d),
                    description=f"{magnitude:.0f} N m for {duration} s at {theta_deg} deg",
                    params={"theta_deg": theta_deg, "magnitude": magnitude, "duration": duration, "t0": t0})


# ---------------------------------------------------------------------------------------------
@dataclass
class Recording:
    """One corner's SYNTHETIC log: sensor streams as the rover records them, plus truth."""

    corner: str
    encoder_t: np.ndarray
    encoder_theta: np.ndarray
    encoder_velocity: np.ndarray
    encoder_glitch: np.ndarray          #: truth label: True for an inserted spurious sample
    actuator_t: np.ndarray
    actuator_d: np.ndarray              #: as the drive reports it (offset, resolution, lag)
    actuator_velocity: np.ndarray
    load_cell_t: np.ndarray | None
    load_cell_force: np.ndarray | None  #: tension positive [N]
    truth: dict[str, np.ndarray]        #: at the regular sample times
    meta: dict[str, Any]


def _integrate(model: CornerModel, sc: Scenario, dt_out: float) -> Trajectory:
    """The compiled fast path for the nominal model (checked equal to the reference), the
    reference integrator for models with extra elements (injected effects)."""
    try:
        from ..model import fast
        from ..model.fastprocess import supports
    except ImportError:       # numba unavailable
        fast = None  # type: ignore[assignment]
    if fast is not None and supports(model):
        return fast.simulate_fast(model.params, sc.theta0, sc.theta_dot0, sc.duration, dt_out=dt_out,
                                  actuator=sc.inputs.actuator, torque=sc.inputs.wheel_torque)
    return simulate(model, sc.inputs, sc.theta0, sc.theta_dot0, sc.duration, dt_out=dt_out)


def truth_of(model: CornerModel, traj: Trajectory) -> dict[str, np.ndarray]:
    k = traj.snapshots(model)
    acc = model.acceleration(traj.t, traj.theta, traj.theta_dot, traj.d, traj.d_dot, traj.tau)
    out = member_outputs(model, k, acc)
    return {"t": traj.t, "theta": traj.theta, "theta_dot": traj.theta_dot, "theta_ddot": acc,
            "d": traj.d, "tau": traj.tau, **out}


def record(model: CornerModel, sc: Scenario, sensors: SensorModel = SensorModel(), seed: int = 0,
           traj: Trajectory | None = None) -> Recording:
    """Simulate ``sc`` on ``model`` and record it through ``sensors`` (deterministic in seed)."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / sensors.rate
    if traj is None:
        traj = _integrate(model, sc, dt)
    truth = truth_of(model, traj)
    t = traj.t
    lsb = sensors.encoder_lsb
    gain = 1.0 + sensors.encoder_scale

    def enc(x):                          # what the encoder reads for a true angle x
        return gain * x + sensors.encoder_offset
    theta_q = np.round(enc(traj.theta) / lsb) * lsb
    vel = gain * traj.theta_dot + rng.normal(0.0, sensors.velocity_noise, t.size)
    glitch = np.zeros(t.size, bool)
    et, eth, ev = t.copy(), theta_q, vel
    if sensors.glitches:
        tg = np.arange(t[0] + sensors.glitch_period * rng.uniform(0.2, 1.0), t[-1], sensors.glitch_period)
        tg = tg + rng.uniform(-sensors.glitch_jitter, sensors.glitch_jitter, tg.size)
        frac = (tg - t[0]) / dt - np.floor((tg - t[0]) / dt)
        tg = tg + np.where(frac < 0.2, 0.3 * dt, 0.0) - np.where(frac > 0.8, 0.3 * dt, 0.0)
        tg = tg[(tg > t[0]) & (tg < t[-1])]
        th_true = np.interp(tg, t, traj.theta)
        om_true = np.interp(tg, t, traj.theta_dot)
        sign = np.where(np.abs(om_true) > 0.005, np.sign(om_true), rng.choice([-1.0, 1.0], tg.size))
        gth = np.round(enc(th_true + sign * rng.uniform(*sensors.glitch_size, tg.size)) / lsb) * lsb
        gv = gain * om_true + sign * rng.uniform(*sensors.glitch_velocity_size, tg.size)
        et = np.concatenate([t, tg])
        order = np.argsort(et, kind="stable")
        et = et[order]
        eth = np.concatenate([theta_q, gth])[order]
        ev = np.concatenate([vel, gv])[order]
        glitch = np.concatenate([np.zeros(t.size, bool), np.ones(tg.size, bool)])[order]
    keep = np.ones(et.size, bool)
    akeep = np.ones(t.size, bool)
    for start, length in sensors.dropouts:
        keep &= ~((et >= start) & (et < start + length))
        akeep &= ~((t >= start) & (t < start + length))
    offset = (sensors.actuator_offset if sensors.actuator_offset is not None
              else float(rng.normal(0.0, sensors.actuator_offset_sigma)))
    d_lag = np.interp(t - sensors.actuator_lag, t, traj.d)
    dd_lag = np.interp(t - sensors.actuator_lag, t, traj.d_dot)
    res = sensors.actuator_resolution
    # what the drive reports: its own reading of the (lagged) length, with its gain error, the
    # power-cycle offset and a persistent zero error, to its resolution
    d_read = (1.0 + sensors.actuator_scale) * d_lag + sensors.actuator_offset_error
    d_rep = np.round((d_read + offset) / res) * res
    lc_t = lc_f = None
    if model.params.load_cell:
        lc_t = t[akeep]
        f_true = truth["see_force"]
        if sensors.load_cell_delay:
            # stamped late: the value logged at t is the member force at t - delay
            f_true = np.interp(t - sensors.load_cell_delay, t, f_true)
        f_log = ((1.0 + sensors.load_cell_scale) * f_true + sensors.load_cell_offset
                 + sensors.load_cell_drift * (t - t[0]))
        lc_f = f_log[akeep] + rng.normal(0.0, sensors.load_cell_noise, lc_t.size)
    # what the drive's report is off by at each sample: the power-cycle offset plus its
    # resolution error (the lag is compensated separately, so it is not part of it)
    truth["actuator_offset"] = d_rep - d_lag
    truth["actuator_offset_power_cycle"] = np.full(t.size, offset)
    meta = {"synthetic": True, "generator": "vertex_suspension.sim.synthetic", "scenario": sc.name,
            "scenario_params": sc.params, "description": sc.description, "seed": seed,
            "corner": model.params.corner, "load_cell": model.params.load_cell,
            "elements": [e.name for e in model.elements],
            "sensors": {"rate_hz": sensors.rate, "encoder_bits": sensors.encoder_bits,
                        "glitch_period_s": sensors.glitch_period if sensors.glitches else None,
                        "dropouts": [list(x) for x in sensors.dropouts],
                        "actuator_offset_m": offset, "actuator_lag_s": sensors.actuator_lag,
                        "actuator_resolution_m": res,
                        "errors": {k: getattr(sensors, k) for k in SENSOR_ERROR_FIELDS if getattr(sensors, k)}}}
    return Recording(model.params.corner, et[keep], eth[keep], ev[keep], glitch[keep],
                     t[akeep], d_rep[akeep], dd_lag[akeep], lc_t, lc_f, truth, meta)
