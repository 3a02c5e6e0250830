"""Benchmarks of the compiled physics fast path (vertex_suspension.model.fast).

Each figure is a median over a few repeats, measured after a warm-up call that triggers (or
loads from the cache) the numba compilation, so JIT time is never in a figure. Setup that is
not part of the measured operation (loading the configuration, finding the rest angles) is
done once, outside the timings. The repeats are kept small: the machine is shared.

* ``impulse_10s_ms``: one 10 s obstacle-impulse run (FL corner, SEE fitted, 3000 N m for 0.1 s),
  100 Hz output, RK4 at 1 ms, from rest at the equilibrium for the actuator length that holds
  15 deg. Includes sampling the input callables on the half-step grid.
* ``sweep_1000_ms``: the quasi-static solution at 1000 swingarm angles over the travel.
* ``batch_256_s``: 256 parameter sets (GO and SEE damping, SEE and GO spring rates perturbed)
  over the same 10 s impulse, each from its own equilibrium, parallel over the sets.
"""
from __future__ import annotations

import functools

import numpy as np

from vertex_suspension.model import fast
from vertex_suspension.model.dynamics import CornerModel, constant_actuator, impulse_torque
from vertex_suspension.model.params import load_config
from vertex_suspension.model.statics import equilibrium

from _common import median_seconds  # noqa: E402

CORNER = "fl"
T_END = 10.0
DT_OUT = 0.01
SUBSTEPS = 10
IMPULSE = dict(magnitude=3000.0, duration=0.1, t0=0.2)   # N m, s, s
REST_ANGLE_DEG = 15.0
N_SWEEP = 1000
N_BATCH = 256


@functools.lru_cache(maxsize=None)
def _setup() -> tuple:
    p = load_config().corner(CORNER)
    model = CornerModel(p)
    d = float(model.geometry.actuator_length(np.radians(REST_ANGLE_DEG), 0.0)[0])
    return p, d, equilibrium(model, d)


def _inputs(d: float) -> tuple:
    return constant_actuator(d), impulse_torque(**IMPULSE)


def impulse_10s_ms(repeats: int = 15) -> float:
    p, d, th0 = _setup()
    act, tau = _inputs(d)
    fast.simulate_fast(p, th0, 0.0, 0.1, DT_OUT, SUBSTEPS, actuator=act, torque=tau)     # warm-up / JIT
    traj = fast.simulate_fast(p, th0, 0.0, T_END, DT_OUT, SUBSTEPS, actuator=act, torque=tau)
    if not np.degrees(np.ptp(traj.theta)) > 1.0:
        raise RuntimeError("impulse benchmark: the corner did not move; the run is not representative")
    return 1e3 * median_seconds(
        lambda: fast.simulate_fast(p, th0, 0.0, T_END, DT_OUT, SUBSTEPS, actuator=act, torque=tau), repeats)


def sweep_1000_ms(repeats: int = 25) -> float:
    p, _, _ = _setup()
    lo, hi = p.rover.swingarm_range
    theta = np.linspace(lo, hi, N_SWEEP)
    fast.quasi_static_fast(p, theta[:4])                                                # warm-up / JIT
    return 1e3 * median_seconds(lambda: fast.quasi_static_fast(p, theta), repeats)


@functools.lru_cache(maxsize=None)
def _batch_setup() -> tuple:
    p, d, _ = _setup()
    rng = np.random.default_rng(2024)
    damp = ("go.damping_coeff_pos", "go.damping_coeff_neg", "sea.damping_coeff_pos", "sea.damping_coeff_neg",
            "sea.bushing_damp_pos", "sea.bushing_damp_neg")
    rates = ("sea.spring_constant", "go.k_upper", "go.k_lower")
    pvecs, th0 = [], []
    for _ in range(N_BATCH):
        changes = {k: _get(p, k) * rng.uniform(0.7, 1.3) for k in damp}
        changes.update({k: _get(p, k) * rng.uniform(0.85, 1.15) for k in rates})
        q = p.with_values(**changes)
        pvecs.append(fast.pack(q))
        th0.append(equilibrium(CornerModel(q), d))
    return np.stack(pvecs), np.array(th0), d


def _get(p, dotted: str) -> float:
    grp, leaf = dotted.split(".")
    return getattr(getattr(p, grp), leaf)


def batch_256_s(repeats: int = 3) -> float:
    pvecs, th0, d = _batch_setup()
    act, tau = _inputs(d)
    fast.simulate_batch(pvecs[:2], th0[:2], 0.0, 0.1, DT_OUT, SUBSTEPS, actuator=act, torque=tau)  # warm-up / JIT
    res = fast.simulate_batch(pvecs, th0, 0.0, T_END, DT_OUT, SUBSTEPS, actuator=act, torque=tau)
    if res.diverged.size:
        raise RuntimeError(f"batch benchmark: runs {res.diverged.tolist()} stopped")
    if not np.ptp(res.trajectory.theta[-1]) > 0.0:
        raise RuntimeError("batch benchmark: all parameter sets gave the same run")
    return median_seconds(
        lambda: fast.simulate_batch(pvecs, th0, 0.0, T_END, DT_OUT, SUBSTEPS, actuator=act, torque=tau), repeats)


BENCHMARKS = {"impulse_10s_ms": impulse_10s_ms, "sweep_1000_ms": sweep_1000_ms, "batch_256_s": batch_256_s}
