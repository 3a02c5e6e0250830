"""One corner's estimation pipeline: glitch filter, time-ordered measurement queue, UKF.

This is the code path shared by the live node and the offline replay: each input message is
handed to :meth:`CornerPipeline.push_encoder`, :meth:`push_actuator` or
:meth:`push_load_cell`; the pipeline returns the estimates it can now produce. Every input
is either used or counted as rejected with a reason (:attr:`counts`).

Timing: the glitch filter needs two later encoder samples before it rules on one, so
estimates are produced for sample k when sample k+2 arrives (20 ms at 100 Hz). Load-cell
samples wait in a queue and are applied in time order with the released encoder samples, so
the filter never steps backwards.
"""
from __future__ import annotations

import heapq
import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ..model.dynamics import CornerModel
from .corner import CornerEstimate, CornerEstimator, EstimatorSettings
from .glitch import HeldWhileDriven, StuckDetector, make_channel_guard, make_glitch_filter
from .monitor import CornerMonitor, MonitorSettings


@dataclass
class PipelineSettings:
    """One corner pipeline: the filter's settings and the glitch filter's (threshold ``glitch_k``
    robust sigmas, ``glitch_lookahead`` later samples)."""

    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    glitch_k: float = 6.0
    glitch_lookahead: int = 2
    #: the model-gap monitor (:mod:`.monitor`); None: off. While it reports ERROR the corner's
    #: estimates are flagged invalid (``CornerEstimate.valid``, reason "model inconsistent")
    monitor: MonitorSettings | None = None
    #: start-up rest prior: for this long after the filter (re)starts, while the corner is
    #: quiet (|theta_dot| below ``rest_rate``), the wheel torque is also told to be
    #: 0 +- ``rest_tau_sigma`` (a pseudo-measurement), as a careful engineer assumes at rest;
    #: it lets the drive's offset be learned in a second instead of 3-8 s. An assumption: where
    #: a torque acts at rest (a slope, the Monte-Carlo truth's terrain) it makes the offset
    #: valid and wrong (measured: NEES 0 % in band), so it is off by default. 0: off
    rest_prior_s: float = 0.0
    rest_tau_sigma: float = 100.0        #: N m
    rest_rate: float = 0.02              #: rad/s


class CornerPipeline:
    """One corner's glitch filter, measurement queue and filter. ``backend``: "numpy",
    "numba" or None (:func:`~.backend.choose`) for the corner filter."""

    def __init__(self, model: CornerModel, settings: PipelineSettings | None = None, backend: str | None = None):
        self.model = model
        self.settings = settings or PipelineSettings()
        self.backend = backend
        self.counts: Counter[str] = Counter()
        self._new()

    def _new(self) -> None:
        s = self.settings
        self.estimator = CornerEstimator(self.model, s.estimator, backend=self.backend)
        self.glitch = make_glitch_filter(lookahead=s.glitch_lookahead, k=s.glitch_k)
        self.monitor = CornerMonitor(s.monitor) if s.monitor is not None else None
        self._queue: list[tuple[float, int, float]] = []      # (t, seq, force)
        self._seq = 0
        self._last = {"encoder": -np.inf, "actuator": -np.inf, "load_cell": -np.inf}
        #: time of the newest sample each stream had accepted (past the checks and the glitch
        #: filter): staleness follows these, never a sample that was rejected
        self.accepted_t: dict[str, float | None] = {"encoder": None, "actuator": None, "load_cell": None}
        #: outliers of the actuator channel, and stuck channels (:mod:`.glitch`); the load cell's
        #: outliers are the filter's innovation gate's (it follows the fast force changes of an
        #: impulse, which no extrapolation of the channel alone does)
        self.guards = {"actuator": make_channel_guard("actuator")}
        self.stuck = {"encoder": HeldWhileDriven(), "load_cell": StuckDetector(0.1)}

    def set_model(self, model: CornerModel) -> None:
        """Swap the corner model (e.g. a new load share) keeping the filter state."""
        self.model = model
        self.estimator.set_model(model)

    def reset(self, reason: str = "reset") -> None:
        self.counts[f"reset:{reason}"] += 1
        self._new()

    def _check(self, stream: str, t: float, *values: float | None) -> bool:
        finite = math.isfinite(t)
        if finite:
            for v in values:
                if v is not None and not math.isfinite(v):
                    finite = False
                    break
        if not finite:
            self.counts[f"{stream}:rejected:non-finite"] += 1
            return False
        if t <= self._last[stream]:
            self.counts[f"{stream}:rejected:out of order"] += 1
            return False
        self._last[stream] = t
        return True

    def push_actuator(self, t: float, d: float, v: float | None = None) -> None:
        if self._check("actuator", t, d, v):
            if not self.guards["actuator"].accept(t, d):
                self.counts["actuator:rejected:outlier"] += 1
                return
            self.stuck["encoder"].push_actuator(t, d)
            self.estimator.add_actuator(t, d, v)
            self.accepted_t["actuator"] = t
            self.counts["actuator:used"] += 1

    def push_load_cell(self, t: float, force: float) -> None:
        if not self.model.params.load_cell:
            self.counts["load_cell:rejected:no load cell on this corner"] += 1
            return
        if self._check("load_cell", t, force):
            self.stuck["load_cell"].push(t, force)
            heapq.heappush(self._queue, (t, self._seq, force))
            self._seq += 1

    def push_encoder(self, t: float, theta: float, velocity: float | None = None,
                     estimates: bool = True) -> list[CornerEstimate]:
        """``estimates=False``: filter only, return nothing (a caller that reads the filter
        itself, as :class:`~.vehicle_estimator.VehicleEstimator` does, skips the posterior's
        output transform)."""
        if not self._check("encoder", t, theta, velocity):
            return []
        self.stuck["encoder"].push_encoder(t, theta)
        return self._process(self.glitch.push(t, theta, velocity), estimates)

    def flush(self) -> list[CornerEstimate]:
        out = self._process(self.glitch.flush())
        while self._queue:
            self._apply_load_cell(heapq.heappop(self._queue))
        return out

    def _apply_load_cell(self, item: tuple[float, int, float]) -> None:
        t, _, f = item
        if t < (self.estimator.t if self.estimator.t is not None else -np.inf):
            self.counts["load_cell:rejected:older than the filter"] += 1
            return
        used = self.estimator.add_load_cell(t, f)
        self.accepted_t["load_cell"] = t
        if self.monitor is not None:
            self.monitor.observe(self.estimator, "load_cell", t, used)
        self.counts["load_cell:used" if used else "load_cell:rejected:gate or not ready"] += 1

    def _rest_prior(self, t: float) -> None:
        """The start-up rest pseudo-measurement tau = 0 (see :class:`PipelineSettings`)."""
        s, est = self.settings, self.estimator
        f = est.ufilter
        if getattr(est, "_started", None) is None or f.counts.get("reinit:gap", 0) != getattr(est, "_gaps", 0):
            est._started, est._gaps = t, f.counts.get("reinit:gap", 0)
        if t - est._started > s.rest_prior_s or abs(float(f.x[1])) > s.rest_rate:
            return
        res = f.update_with(np.zeros(1), np.array([[s.rest_tau_sigma**2]]), lambda X: X[:, 2:3], gate=False)
        self.counts["encoder:rest prior applied" if res.accepted else "encoder:rest prior rejected"] += 1

    def _process(self, released, estimates: bool = True) -> list[CornerEstimate]:
        out = []
        for r in released:
            while self._queue and self._queue[0][0] < r.t:
                self._apply_load_cell(heapq.heappop(self._queue))
            if r.glitch:
                self.counts["encoder:rejected:glitch"] += 1
                continue
            if self.estimator.t is not None and r.t <= self.estimator.t:
                self.counts["encoder:rejected:older than the filter"] += 1
                continue
            used = self.estimator.add_encoder(r.t, r.x, r.v)
            self.accepted_t["encoder"] = r.t
            self.counts["encoder:used" if used else "encoder:rejected:gate or not ready"] += 1
            if self.monitor is not None:
                self.monitor.observe(self.estimator, "encoder", r.t, used)
            if self.settings.rest_prior_s > 0.0 and used:
                self._rest_prior(r.t)
            if not estimates:
                continue
            est = self.estimator.estimate()
            if est is not None:
                if self.monitor is not None and not self.monitor.consistent:
                    est.valid, est.reason = False, self.monitor.message()
                out.append(est)
        return out


def run_recording(model: CornerModel, rec, settings: PipelineSettings | None = None,
                  use_velocity: bool = True):
    """Feed a (synthetic) :class:`~vertex_suspension.sim.synthetic.Recording` through the pipeline
    in arrival order; return the estimates and the counts."""
    pipe = CornerPipeline(model, settings)
    events = [(t, 0, i) for i, t in enumerate(rec.actuator_t)]
    if rec.load_cell_t is not None:
        events += [(t, 1, i) for i, t in enumerate(rec.load_cell_t)]
    events += [(t, 2, i) for i, t in enumerate(rec.encoder_t)]
    events.sort()
    out: list[CornerEstimate] = []
    for t, kind, i in events:
        if kind == 0:
            pipe.push_actuator(t, rec.actuator_d[i], rec.actuator_velocity[i])
        elif kind == 1:
            pipe.push_load_cell(t, rec.load_cell_force[i])
        else:
            out.extend(pipe.push_encoder(t, rec.encoder_theta[i],
                                         rec.encoder_velocity[i] if use_velocity else None))
    out.extend(pipe.flush())
    return out, pipe
