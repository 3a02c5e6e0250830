"""Speed of the honesty options, before and after in one run.

``step_ms_median_nominal`` / ``step_ms_median_honest``: per 100 Hz tick, the four corners'
samples through their pipelines plus the output frames (as ``bench_ukf``'s tick + frame), over
the same 20 s SYNTHETIC impulse recording, with the default settings and with the model-gap
monitor, the consider term and the start-up rest prior on, and with the pin gap's lost motion
(``EstimatorSettings.pin_gap``, one summary of the posterior per used encoder sample). The
estimators are stepped
alternately, tick by tick, so that the machine's load hits both alike.
"""
from __future__ import annotations

import time

import numpy as np

from vertex_suspension.estimation.consider import ConsiderSettings
from vertex_suspension.estimation.corner import EstimatorSettings
from vertex_suspension.estimation.monitor import MonitorSettings
from vertex_suspension.estimation.pipeline import PipelineSettings
from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator, VehicleSettings
from vertex_suspension.model.params import load_config

from _common import CORNERS as NAMES, impulse_recordings, push_tick  # noqa: E402
_CACHE: dict = {}


def _step(ve, recs, k, st):
    a = time.perf_counter()
    push_tick(ve, recs, k, st)
    ve.frames(st)
    return time.perf_counter() - a


def _measure():
    if _CACHE:
        return _CACHE
    cfg = load_config()
    recs = impulse_recordings(cfg, NAMES)
    honest = VehicleSettings(pipeline=PipelineSettings(monitor=MonitorSettings(), rest_prior_s=1.0),
                             consider=ConsiderSettings())
    gap = VehicleSettings(pipeline=PipelineSettings(estimator=EstimatorSettings(pin_gap=0.002)))
    ves = {"nominal": VehicleEstimator(cfg), "honest": VehicleEstimator(cfg, honest),
           "pin_gap": VehicleEstimator(cfg, gap)}
    times: dict[str, list[float]] = {k: [] for k in ves}
    t0 = 1_700_000_000 * 10**9
    for k in range(len(recs["fr"].encoder_t)):
        st = t0 + int(round(recs["fr"].encoder_t[k] * 1e9))
        for name, ve in ves.items():
            dt = _step(ve, recs, k, st)
            if k > 100:                  # warm-up: numba compilation, filter start
                times[name].append(dt * 1e3)
    _CACHE.update({k: np.array(v) for k, v in times.items()})
    return _CACHE


BENCHMARKS = {
    "step_ms_median_nominal": lambda: float(np.median(_measure()["nominal"])),
    "step_ms_median_honest": lambda: float(np.median(_measure()["honest"])),
    "step_ms_median_pin_gap": lambda: float(np.median(_measure()["pin_gap"])),
}

if __name__ == "__main__":
    for name, f in BENCHMARKS.items():
        print(f"{name:28s} {f():.4g}")
