"""Cost of the model-gap monitor's statistics and of a second model in parallel (SYNTHETIC data).

``monitor_step_ms_median_before`` / ``_after`` / ``_cusum``: per 100 Hz tick, the four corners'
samples through their pipelines plus the output frames (as ``bench_honesty_speed``), with the
monitor as it was (every load-cell sample in every test), as it is by default (the load cell's
manoeuvre-window samples in the NIS test only) and with the optional innovation-mean CUSUM on
the load cell as well, stepped alternately tick by tick over the same 20 s impulse recording so
that the machine's load hits them alike; ``monitor_step_ratio`` = after / before,
``monitor_cusum_step_ratio`` = cusum / before.

``parallel_model_ms_per_update`` / ``parallel_model_step_ratio``: the price of "several models
in parallel" for one corner. The alternative models a likelihood comparison would need (the
progressive bushing, the blow-off damper) are injected elements, which only the numpy backend
runs; the figure is the CPU time per encoder update of a numpy-backend corner pipeline on the
FL corner with the injected progressive bushing, and its ratio to the default (numba) pipeline
on the nominal model, over the same 8 s recording (CPU time, ``time.process_time``).
"""
from __future__ import annotations

import time

import numpy as np

from vertex_suspension.estimation.monitor import MonitorSettings
from vertex_suspension.estimation.pipeline import CornerPipeline, PipelineSettings, feed_recording
from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator, VehicleSettings
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.model.params import load_config
from vertex_suspension.sim import injected

from _common import CORNERS as NAMES, impulse_recordings, interleaved_tick_ms  # noqa: E402

MONITOR_BEFORE = MonitorSettings(nis_only_manoeuvre=(), cusum_streams=())
MONITOR_AFTER = MonitorSettings()
MONITOR_CUSUM = MonitorSettings(cusum_streams=("load_cell",))

_CACHE: dict = {}



def _monitor() -> dict:
    if "before" in _CACHE:
        return _CACHE
    cfg = load_config()
    recs = impulse_recordings(cfg, NAMES)
    ves = {"before": VehicleEstimator(cfg, VehicleSettings(pipeline=PipelineSettings(monitor=MONITOR_BEFORE))),
           "after": VehicleEstimator(cfg, VehicleSettings(pipeline=PipelineSettings(monitor=MONITOR_AFTER))),
           "cusum": VehicleEstimator(cfg, VehicleSettings(pipeline=PipelineSettings(monitor=MONITOR_CUSUM)))}
    times = interleaved_tick_ms(ves, recs)
    _CACHE.update({k: np.array(v) for k, v in times.items()})
    return _CACHE


def _run_cpu(model, rec, backend: str) -> tuple[float, int]:
    pipe = CornerPipeline(model, PipelineSettings(), backend=backend)
    a = time.process_time()
    n = feed_recording(pipe, rec)
    return time.process_time() - a, n


def _parallel() -> dict:
    if "parallel" in _CACHE:
        return _CACHE["parallel"]
    from vertex_suspension.sim.synthetic import SensorModel, impulse_scenario, record
    cfg = load_config()
    p = cfg.corner("fl")
    nominal = CornerModel(p)
    alt = CornerModel(p, extra=[injected.make("compliance", None, p)])
    rec = record(nominal, impulse_scenario(nominal, theta_deg=15.0, magnitude=3000.0, t0=2.0, t_end=8.0),
                 SensorModel(), seed=5)
    _run_cpu(nominal, rec, "numba")                      # compile / load the kernels
    base, n = _run_cpu(nominal, rec, "numba")
    par, m = _run_cpu(alt, rec, "numpy")
    _CACHE["parallel"] = {"ms": 1e3 * par / m, "ratio": (par / m) / (base / n), "base_ms": 1e3 * base / n}
    return _CACHE["parallel"]


BENCHMARKS = {
    "monitor_step_ms_median_before": lambda: float(np.median(_monitor()["before"])),
    "monitor_step_ms_median_after": lambda: float(np.median(_monitor()["after"])),
    "monitor_step_ms_median_cusum": lambda: float(np.median(_monitor()["cusum"])),
    "monitor_step_ratio": lambda: float(np.median(_monitor()["after"]) / np.median(_monitor()["before"])),
    "monitor_cusum_step_ratio": lambda: float(np.median(_monitor()["cusum"]) / np.median(_monitor()["before"])),
    "parallel_model_ms_per_update": lambda: float(_parallel()["ms"]),
    "parallel_model_step_ratio": lambda: float(_parallel()["ratio"]),
}

if __name__ == "__main__":
    for name, f in BENCHMARKS.items():
        print(f"{name:32s} {f():.4g}")
