"""Speed of the honesty options, before and after in one run.

``step_ms_median_<name>``: per 100 Hz tick, the four corners' samples through their pipelines
plus the output frames (as ``bench_ukf``'s tick + frame), over the same 20 s SYNTHETIC impulse
recording, for each of these estimators:

- ``nominal``: every honesty option off (the ``VehicleSettings()`` dataclass defaults);
- ``honest``: the model-gap monitor and the consider term on (with the start-up rest prior);
- ``pin_gap``: the pin gap's lost motion alone (``EstimatorSettings.pin_gap``, one summary of the
  posterior per used encoder sample);
- ``member_rate``: the learned member rate alone (``VehicleSettings.member_rate``: the FR load
  cell's samples into the regression, its correction in the frames);
- ``all``: the four of them;
- ``shipped``: the node's default parameters (``node_params.defaults()``), what the node and the
  replay run.

The estimators are stepped alternately, tick by tick, so that the machine's load hits all alike.
``--cpu`` times with ``time.process_time`` (the machine's other jobs count less).
"""
from __future__ import annotations

import time

import numpy as np

from vertex_suspension.estimation.consider import ConsiderSettings
from vertex_suspension.estimation.corner import EstimatorSettings
from vertex_suspension.estimation.monitor import MonitorSettings
from vertex_suspension.estimation.pipeline import PipelineSettings
from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator, VehicleSettings
from vertex_suspension.estimation.member_rate import MemberRateSettings
from vertex_suspension.model.params import load_config
from vertex_suspension.ros import node_params

from _common import CORNERS as NAMES, impulse_recordings, interleaved_tick_ms  # noqa: E402
_CACHE: dict = {}


CLOCK = [time.perf_counter]



def _measure():
    if _CACHE:
        return _CACHE
    cfg = load_config()
    recs = impulse_recordings(cfg, NAMES)
    honest = VehicleSettings(pipeline=PipelineSettings(monitor=MonitorSettings(), rest_prior_s=1.0),
                             consider=ConsiderSettings())
    gap = VehicleSettings(pipeline=PipelineSettings(estimator=EstimatorSettings(pin_gap=0.002)))
    rate = VehicleSettings(member_rate=MemberRateSettings())
    every = VehicleSettings(pipeline=PipelineSettings(monitor=MonitorSettings(), rest_prior_s=1.0,
                                                      estimator=EstimatorSettings(pin_gap=0.002)),
                            consider=ConsiderSettings(), member_rate=MemberRateSettings())
    ves = {"nominal": VehicleEstimator(cfg), "honest": VehicleEstimator(cfg, honest),
           "pin_gap": VehicleEstimator(cfg, gap), "member_rate": VehicleEstimator(cfg, rate),
           "all": VehicleEstimator(cfg, every), "shipped": node_params.make_estimator(node_params.defaults())}
    times = interleaved_tick_ms(ves, recs, clock=CLOCK[0])
    _CACHE.update({k: np.array(v) for k, v in times.items()})
    return _CACHE


BENCHMARKS = {f"step_ms_median_{k}": (lambda k=k: float(np.median(_measure()[k])))
              for k in ("nominal", "honest", "pin_gap", "member_rate", "all", "shipped")}

if __name__ == "__main__":
    import sys
    if "--cpu" in sys.argv:
        CLOCK[0] = time.process_time
    for name, f in BENCHMARKS.items():
        print(f"{name:28s} {f():.4g}")
    m = _measure()
    print(f"{'ratio_all_to_nominal':28s} {np.median(m['all']) / np.median(m['nominal']):.3f}")
    print(f"{'ratio_shipped_to_nominal':28s} {np.median(m['shipped']) / np.median(m['nominal']):.3f}")
