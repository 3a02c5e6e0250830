"""Monte-Carlo consistency of the corner filter (NEES and NIS), on SYNTHETIC data.

Each run simulates an obstacle-impulse scenario: a deterministic obstacle impulse the filter
does not know about, plus a wheel-torque disturbance, either

* ``disturbance="model"``: the filter's own Gauss-Markov process (stationary start), or
* ``disturbance="terrain"``: a process the filter does not run (random half-sine bumps at
  Poisson times on a slow Gauss-Markov drift, :func:`terrain_torque`), so that a consistent
  result is not just the filter agreeing with its own model;

the drive's offset is drawn from the filter's prior; the encoder is quantised. The run is
recorded through the synthetic sensors and filtered through the full pipeline (glitch filter
included). Averaged over runs, the NEES of the state and the NIS of the encoder updates should
lie inside their 95 % chi-square bands; :func:`monte_carlo` reports the fraction of steps that
do.

Random streams: the disturbance is drawn from its own stream (``default_rng([seed, 1])``),
independent of the sensor noise (``record(..., seed=seed)``). An earlier version drew both
from one seed, so that the encoder's velocity-channel noise at each sample was the very normal
deviate that drove the torque about to act: the velocity innovations then looked 3x too
small. ``shared_stream=True`` reproduces that bug (a regression test keeps it visible).
"""
from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace

import numpy as np
from scipy.stats import chi2

from ..model import units as u
from ..model.dynamics import CornerModel
from ..model.params import CornerParams
from .synthetic import SensorModel, impulse_scenario, record
from ..estimation.corner import EstimatorSettings
from ..estimation.pipeline import PipelineSettings, run_recording


@dataclass(frozen=True)
class ConsistencyResult:
    runs: int
    t: np.ndarray
    nees: np.ndarray            #: mean NEES over runs, per step (state dimension 4)
    nis: np.ndarray             #: mean NIS over runs, per step (encoder measurement)
    nees_band: tuple[float, float]
    nis_band: tuple[float, float]

    @property
    def nees_in_band(self) -> float:
        lo, hi = self.nees_band
        return float(np.mean((self.nees >= lo) & (self.nees <= hi)))

    @property
    def nis_in_band(self) -> float:
        lo, hi = self.nis_band
        return float(np.mean((self.nis >= lo) & (self.nis <= hi)))


def gauss_markov(rng: np.random.Generator, n: int, sigma: float, corr: float, dt: float = 0.01) -> np.ndarray:
    """A first-order Gauss-Markov sequence (stationary start), one value per dt."""
    a = np.exp(-dt / corr)
    out = np.empty(n)
    out[0] = rng.normal(0.0, sigma)
    w = rng.normal(0.0, sigma * np.sqrt(1.0 - a * a), n)
    for k in range(1, n):
        out[k] = a * out[k - 1] + w[k]
    return out


def terrain_torque(rng: np.random.Generator, n: int, dt: float = 0.01, rate: float = 1.0,
                   bump_sigma: float = 400.0, bump_length: tuple[float, float] = (0.05, 0.3),
                   drift_sigma: float = 150.0, drift_corr: float = 1.5) -> np.ndarray:
    """A wheel torque the filter does not model [N m], one value per dt: half-sine bumps of
    normal amplitude (sd ``bump_sigma``) and uniform length at Poisson times (``rate`` per s),
    on a slow Gauss-Markov drift (``drift_sigma``, ``drift_corr``). Neither its spectrum nor its
    distribution is the filter's Gauss-Markov process (sigma 500 N m, 0.2 s)."""
    t = dt * np.arange(n)
    out = gauss_markov(rng, n, drift_sigma, drift_corr, dt)
    n_bumps = rng.poisson(rate * n * dt)
    for start, length, amp in zip(rng.uniform(0.0, n * dt, n_bumps), rng.uniform(*bump_length, n_bumps),
                                  rng.normal(0.0, bump_sigma, n_bumps)):
        inside = (t >= start) & (t < start + length)
        out[inside] += amp * np.sin(np.pi * (t[inside] - start) / length)
    return out


def _one_run(args) -> tuple[np.ndarray, np.ndarray]:
    (p, truth_settings, filter_settings, duration, magnitude, pulse, t0, theta_deg, seed, n_steps, glitches,
     disturbance, shared_stream) = args
    dt = 0.01
    # the disturbance's own stream, independent of the sensor noise drawn by record(seed=seed)
    rng = np.random.default_rng(seed if shared_stream else [seed, 1])
    n = int(duration / dt) + 2
    if disturbance == "model":
        dist = gauss_markov(rng, n, truth_settings.tau_sigma, truth_settings.tau_corr, dt)
        if shared_stream:      # the old harness: one normal per step, the same as the sensors' first draws
            rng = np.random.default_rng(seed)
            a = np.exp(-dt / truth_settings.tau_corr)
            dist[0] = rng.normal(0.0, truth_settings.tau_sigma)
            for k in range(1, n):
                dist[k] = a * dist[k - 1] + rng.normal(0.0, truth_settings.tau_sigma * np.sqrt(1.0 - a * a))
    elif disturbance == "terrain":
        dist = terrain_torque(rng, n, dt)
    else:
        raise ValueError(f"disturbance must be 'model' or 'terrain', not {disturbance!r}")
    model = CornerModel(p)
    sc = impulse_scenario(model, theta_deg=theta_deg, magnitude=magnitude, duration=pulse, t0=t0,
                          t_end=duration, disturbance=dist)
    sensors = SensorModel(actuator_offset_sigma=truth_settings.offset_sigma0, glitches=glitches)
    rec = record(model, sc, sensors, seed=seed)
    est, _ = run_recording(model, rec, PipelineSettings(estimator=filter_settings))
    tr = rec.truth
    te = np.array([e.t for e in est])
    xt = np.column_stack([np.interp(te, tr["t"], tr[k]) for k in ("theta", "theta_dot", "tau", "actuator_offset")])
    nees = np.array([(e.x - x) @ np.linalg.solve(e.P, e.x - x) for e, x in zip(est, xt)])
    nis = np.array([e.nis for e in est])
    return nees[1:n_steps + 1], nis[1:n_steps + 1]


def monte_carlo(p: CornerParams, runs: int = 50, duration: float = 10.0, magnitude: float = 1500.0,
                pulse: float = 0.1, t0: float = 2.0, theta_deg: float = 15.0,
                settings: EstimatorSettings | None = None, q_scale: float = 1.0, seed: int = 0,
                workers: int = 2, glitches: bool = True, disturbance: str = "model",
                shared_stream: bool = False) -> ConsistencyResult:
    """NEES/NIS over ``runs`` seeded runs. ``q_scale`` scales the *filter's* process noise
    only (the truth keeps the nominal model): ``q_scale = 0.1`` is the negative control.
    ``disturbance``: "model" (the filter's torque process) or "terrain" (one it does not run);
    ``shared_stream``: reproduce the old harness bug (one random stream for the disturbance and
    the sensors; only with "model")."""
    if disturbance not in ("model", "terrain"):
        raise ValueError(f"disturbance must be 'model' or 'terrain', not {disturbance!r}")
    truth = settings or EstimatorSettings(offset_sigma0=0.1 * u.IN)
    filt = replace(truth, tau_sigma=truth.tau_sigma * np.sqrt(q_scale),
                   q_theta_dot=truth.q_theta_dot * q_scale, offset_walk=truth.offset_walk * np.sqrt(q_scale))
    n_steps = int(round(duration / 0.01)) - 5
    jobs = [(p, truth, filt, duration, magnitude, pulse, t0, theta_deg, seed + i, n_steps, glitches,
             disturbance, shared_stream)
            for i in range(runs)]
    if workers > 1:
        with ProcessPoolExecutor(workers) as ex:
            res = list(ex.map(_one_run, jobs))
    else:
        res = [_one_run(j) for j in jobs]
    nees = np.mean([r[0] for r in res], axis=0)
    nis = np.nanmean([r[1] for r in res], axis=0)
    nb = tuple(chi2.ppf([0.025, 0.975], 4 * runs) / runs)
    m = 2 if filt.use_velocity else 1          # encoder angle (and its velocity channel)
    zb = tuple(chi2.ppf([0.025, 0.975], m * runs) / runs)
    return ConsistencyResult(runs, 0.01 * np.arange(1, n_steps + 1), nees, nis, nb, zb)  # type: ignore[arg-type]
