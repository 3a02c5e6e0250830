"""Helpers shared by the benchmark scripts (not a benchmark: ``run.py`` collects ``bench_*.py``)."""
from __future__ import annotations

import statistics
import time
from typing import Callable

CORNERS = ["fr", "fl", "rr", "rl"]


def median_seconds(fn: Callable[[], object], repeats: int = 3) -> float:
    """Median wall time of ``repeats`` calls of ``fn`` [s]."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def impulse_recordings(cfg, corners=CORNERS, seed: int = 3) -> dict:
    """SYNTHETIC 12-degree, 3000 N m impulse recordings of every corner, without glitches: the
    input of the filter-step benchmarks."""
    from vertex_suspension.model.dynamics import CornerModel
    from vertex_suspension.sim.synthetic import SensorModel, impulse_scenario, record

    recs = {}
    for c in corners:
        m = CornerModel(cfg.corner(c))
        recs[c] = record(m, impulse_scenario(m, theta_deg=12.0, magnitude=3000.0, t0=5.0, t_end=20.0),
                         SensorModel(glitches=False), seed=seed)
    return recs


def push_tick(ve, recs: dict, k: int, stamp_ns: int) -> None:
    """Sample ``k`` of every corner's recording into the vehicle estimator's pipelines (actuator,
    load cell where fitted, encoder: the pipelines mark their data fresh), without the frames."""
    tt = ve._t(stamp_ns)
    for c, r in recs.items():
        pipe = ve.pipelines[c]
        pipe.push_actuator(tt, r.actuator_d[k], r.actuator_velocity[k])
        if r.load_cell_t is not None:
            pipe.push_load_cell(tt, r.load_cell_force[k])
            mr = getattr(ve, "_member_rate", {}).get(c)
            if mr is not None:           # the learned member rate's feed (VehicleEstimator.load_cell)
                mr.load_cell(tt, r.load_cell_force[k])
        pipe.push_encoder(tt, r.encoder_theta[k])


def interleaved_tick_ms(ves: dict, recs: dict, clock: Callable[[], float] = time.perf_counter,
                        skip: int = 100) -> dict:
    """Per 100 Hz tick, the time [ms] of one tick (:func:`push_tick` and the frames) in each of
    the vehicle estimators ``ves``, the estimators stepped in turn on the same samples so that the
    machine's load hits them alike; the first ``skip`` ticks (numba, the filter's start) left out."""
    times: dict[str, list[float]] = {k: [] for k in ves}
    t0 = 1_700_000_000 * 10**9
    for k in range(len(recs["fr"].encoder_t)):
        st = t0 + int(round(recs["fr"].encoder_t[k] * 1e9))
        for name, ve in ves.items():
            a = clock()
            push_tick(ve, recs, k, st)   # (the learned member rate's feed included)
            ve.frames(st)
            if k > skip:
                times[name].append((clock() - a) * 1e3)
    return times
