"""The model-gap monitor's detection and false-alarm rates from logged innovations (SYNTHETIC).

The monitor (:mod:`..estimation.monitor`) reads the filter's innovations and only flags
outputs; it never feeds back into the filter. So a run's innovation sequence, logged once per
recording (:func:`innovation_log`), replayed through a monitor (:func:`replay`) gives exactly
the alarms that monitor raises live on that run: candidate statistics and thresholds are
compared on the same data without re-running the filter. The detection runs are the
robustness matrix's injected effects (:mod:`.robustness`), the clean runs its terrain data
(a wheel torque the filter does not run); both are SYNTHETIC.
"""
from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..estimation.corner import EstimatorSettings
from ..estimation.monitor import CornerMonitor, MonitorSettings
from ..estimation.pipeline import CornerPipeline, PipelineSettings, feed_recording
from ..model.dynamics import CornerModel
from ..model.params import load_config
from . import injected
from . import robustness as R

#: the excitation of each scenario: the impulse at 2 s, the sweep's start
EXCITATION_S = {"impulse": 2.0, "sweep": 0.0, "impulse_terrain": 2.0, "sweep_terrain": 0.0}
#: a detection is a first ERROR within this many seconds of the excitation
DETECT_WITHIN_S = 10.0


class _LoggingMonitor(CornerMonitor):
    """A :class:`CornerMonitor` that also keeps every observation it is fed."""

    def __init__(self, settings: MonitorSettings):
        super().__init__(settings)
        self.log: dict[str, list[tuple[float, float, bool, float]]] = {s: [] for s in self.STREAMS}

    def observe(self, estimator, stream: str, t: float, accepted: bool) -> None:
        e, manoeuvre = self.normalised(estimator, stream, t, accepted)
        if e is None:
            return
        self.log[stream].append((t, e, manoeuvre, float(np.ravel(estimator.ufilter.x)[1])))


@dataclass
class InnovationLog:
    """One run's monitor input per stream: times, normalised innovations, whether the update
    fell in the filter's manoeuvre window, the filter's swingarm rate at each update [rad/s]."""

    case: R.Case
    streams: dict[str, dict[str, np.ndarray]]

    @property
    def hours(self) -> float:
        return R.DURATION[self.case.scenario] / 3600.0


def innovation_log(case: R.Case, pin_gap: float = 0.002, cache: str | None = None, rec=None,
                   model: CornerModel | None = None) -> InnovationLog:
    """Run the nominal estimator (the matrix's "after" filter: the pin gap, default 2 mm) on the
    case's recording (or ``rec``, filtered by ``model``) and keep the monitor's input."""
    rec = R.recording(case, cache=cache) if rec is None else rec
    model = CornerModel(load_config().corner(case.corner)) if model is None else model
    pipe = CornerPipeline(model, PipelineSettings(monitor=MonitorSettings(),
                                                  estimator=EstimatorSettings(pin_gap=pin_gap)))
    mon = _LoggingMonitor(MonitorSettings())
    pipe.monitor = mon
    feed_recording(pipe, rec)
    streams = {}
    for s, rows in mon.log.items():
        a = np.array(rows, float).reshape(-1, 4)
        streams[s] = {"t": a[:, 0], "e": a[:, 1], "manoeuvre": a[:, 2] > 0.5, "rate": a[:, 3]}
    return InnovationLog(case, streams)


def replay(log: InnovationLog, settings: MonitorSettings) -> CornerMonitor:
    """The monitor with ``settings`` fed the logged run, stream by stream (the streams' monitors
    are independent; the corner's level is the worse of them)."""
    mon = CornerMonitor(settings)
    for s, d in log.streams.items():
        m = mon.streams[s]
        none = np.zeros(d["t"].size, bool)
        skips = (d["manoeuvre"] if s in settings.skip_manoeuvre else none).tolist()
        only = (d["manoeuvre"] if s in settings.nis_only_manoeuvre else none).tolist()
        for t, e, skip, rate, o in zip(d["t"].tolist(), d["e"].tolist(), skips, d["rate"].tolist(), only):
            m.push(e, skip, t, rate, o)
    return mon


def detected(log: InnovationLog, mon: CornerMonitor) -> bool:
    return bool(math.isfinite(mon.first_alarm)
                and mon.first_alarm - EXCITATION_S[log.case.scenario] <= DETECT_WITHIN_S)


def seconds_to_error(log: InnovationLog, mon: CornerMonitor) -> float:
    """From the excitation to the first ERROR (nan: none)."""
    return float(mon.first_alarm - EXCITATION_S[log.case.scenario]) if math.isfinite(mon.first_alarm) else math.nan


def effect_cases(corners=("fr", "fl")) -> list[R.Case]:
    """The 36 effect runs: every injected effect at its default range, impulse and sweep."""
    return R.cases(injected.INJECTABLE, corners=corners)


def clean_cases(minutes: float, corners=("fr", "fl"), first_seed: int = 1,
                scenarios=R.TERRAIN_SCENARIOS) -> list[R.Case]:
    """Clean-model terrain runs until ``minutes`` of data (the benchmark's false-alarm data)."""
    out, total, seed = [], 0.0, first_seed
    while total < minutes * 60.0:
        for c in corners:
            for s in scenarios:
                out.append(R.Case("clean", s, c, seed))
                total += R.DURATION[s]
        seed += 1
    return out


def _log_job(args) -> InnovationLog:
    case, cache = args
    return innovation_log(case, cache=cache)


def logs(cases: list[R.Case], workers: int = 2, cache: str | None = None) -> list[InnovationLog]:
    jobs = [(c, cache) for c in cases]
    if workers > 1:
        with ProcessPoolExecutor(workers) as ex:
            return list(ex.map(_log_job, jobs))
    return [_log_job(j) for j in jobs]


def rates(effect_logs: list[InnovationLog], clean_logs: list[InnovationLog], settings: MonitorSettings) -> dict:
    """``monitor_detection_rate`` and ``monitor_false_alarms_per_hour`` of ``settings`` on the
    logged runs, with the detections per effect and corner and the seconds to the first ERROR."""
    per: dict[str, dict[str, list]] = {}
    hit = 0
    for lg in effect_logs:
        mon = replay(lg, settings)
        d = detected(lg, mon)
        hit += d
        per.setdefault(lg.case.truth, {}).setdefault(lg.case.corner, []).append(
            (lg.case.scenario, d, seconds_to_error(lg, mon)))
    alarms = sum(replay(lg, settings).alarms for lg in clean_logs)
    hours = sum(lg.hours for lg in clean_logs)
    return {"monitor_detection_rate": hit / len(effect_logs) if effect_logs else math.nan,
            "monitor_detected": hit, "monitor_effect_runs": len(effect_logs),
            "monitor_false_alarms_per_hour": alarms / hours if hours else math.nan,
            "monitor_clean_alarms": alarms, "monitor_clean_hours": hours, "per_effect": per, "synthetic": True}


def matrix_detection(honesty: R.Honesty, cases: list[R.Case] | None = None, workers: int = 1,
                     cache: str | None = None) -> list[dict]:
    """The monitor's alarms on the effect runs through the matrix's own path
    (:func:`..robustness.run_case`: the live pipeline with the monitor, not a replay): per case
    the alarms, the first ERROR and whether it is a detection."""
    cases = effect_cases() if cases is None else cases
    res = R.run_matrix(cases, honesty, workers, cache)
    out = []
    for r in res:
        dt = r.first_alarm - EXCITATION_S[r.case.scenario] if math.isfinite(r.first_alarm) else math.nan
        out.append({"truth": r.case.truth, "scenario": r.case.scenario, "corner": r.case.corner,
                    "alarms": r.alarms, "first_alarm_s": r.first_alarm, "seconds_to_error": dt,
                    "detected": bool(math.isfinite(dt) and dt <= DETECT_WITHIN_S)})
    return out
