"""Corner filter speed: one filter step for all four corners (glitch filter, predict, update).

``ukf_tick_ms_median`` / ``ukf_tick_ms_p99``: per 100 Hz tick, the four corners' actuator and
encoder samples through their pipelines (the load cell too on FR), over a 20 s SYNTHETIC
impulse recording, after a warm-up that excludes numba compilation. ``push_encoder`` is called
with its default ``estimates=True``, so each corner's posterior estimate (outputs and their
one-sigma values) is included, as in ``run_recording``.
``frame_ms_median``: the output frames of one tick (nowcasts, member forces, margins and the
vehicle frame with their unscented uncertainties), measured separately.

Both run the default, compiled path (``docs/fast_path.md``, "Compiled estimator step");
``VERTEX_SUSPENSION_BACKEND=numpy`` measures the numpy reference.
"""
from __future__ import annotations

import time

import numpy as np

from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator
from vertex_suspension.model.params import load_config

from _common import CORNERS as NAMES, impulse_recordings, push_tick  # noqa: E402
_CACHE: dict = {}


def _measure():
    if _CACHE:
        return _CACHE
    cfg = load_config()
    recs = impulse_recordings(cfg, NAMES)
    ve = VehicleEstimator(cfg)
    ticks, frames = [], []
    t0 = 1_700_000_000 * 10**9
    n = len(recs["fr"].encoder_t)
    for k in range(n):
        st = t0 + int(round(recs["fr"].encoder_t[k] * 1e9))
        a = time.perf_counter()
        push_tick(ve, recs, k, st)
        b = time.perf_counter()
        ve.frames(st)
        c2 = time.perf_counter()
        if k > 100:                      # warm-up: numba compilation, filter start
            ticks.append(b - a)
            frames.append(c2 - b)
    _CACHE.update(tick=np.array(ticks) * 1e3, frame=np.array(frames) * 1e3)
    return _CACHE


BENCHMARKS = {
    "ukf_tick_ms_median": lambda: float(np.median(_measure()["tick"])),
    "ukf_tick_ms_p99": lambda: float(np.percentile(_measure()["tick"], 99)),
    "frame_ms_median": lambda: float(np.median(_measure()["frame"])),
}
