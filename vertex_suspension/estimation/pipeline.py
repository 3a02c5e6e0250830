"""One corner's estimation pipeline: glitch filter, time-ordered measurement queue, UKF.

This is the code path shared by the live node and the offline replay: each input message is
handed to :meth:`CornerPipeline.push_encoder`, :meth:`push_actuator` or
:meth:`push_load_cell`; the pipeline returns the estimates it can now produce. Every input
is either used or counted as rejected with a reason (:attr:`counts`).

Encoder outliers, in order: the streaming glitch filter (:mod:`.glitch`), whose flag the corner
filter's prediction may overrule (``glitch_veto``); the held-value gate (:meth:`CornerPipeline._held`,
``held_motion``, with the filter's rate, the data's own trend (``held_trend``) or the drive's motion
through the kinematics (``held_drive``) as witnesses); then
the corner filter's own innovation gate. A sample that gate refuses is taken after all when it and
the next samples fit one torque step (:meth:`CornerPipeline._manoeuvre`: an impulse's onset is
motion, not an outlier). The gate recovery is consistent (:meth:`CornerPipeline._agree`): where
the samples refused in a row agree with each other (one smooth motion) the filter re-seeds on them
at once (the glitch filter re-based on them too); where they disagree (a ramp, a run) it waits,
counted, up to a bounded lock-out. Each rejection is counted with its reason
(``encoder:rejected:glitch``, ``held value``, ``innovation gate``, ``not ready``); a rejected
sample is not used and the filter predicts across it.

Timing: the glitch filter needs two later encoder samples before it rules on one, so
estimates are produced for sample k when sample k+2 arrives (20 ms at 100 Hz). A run of exact
repeats is held back further until it is judged with the samples after it where the delayed
decision is on (``held_defer_s``, off by default; :data:`HELD_DEFER_S`, 0.155 s; a run longer
than ``held_defer_run`` passes). Load-cell samples
wait in a queue and are applied in time order with the released encoder samples, so the filter
never steps backwards.
"""
from __future__ import annotations

import heapq
import math
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from ..model.dynamics import CornerModel
from .corner import CornerEstimate, CornerEstimator, EstimatorSettings
from .glitch import ENCODER_LSB, HeldWhileDriven, StuckDetector, line_fit, make_channel_guard, make_glitch_filter
from .monitor import CornerMonitor, MonitorSettings


#: the delayed decision's window as measured (``PipelineSettings.held_defer_s``): holds up to
#: 0.11 s with the five samples after them, at 100 Hz
HELD_DEFER_S = 0.155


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
    #: start-up rest prior: for ``rest_prior_s`` after the filter (re)starts, while the data
    #: say the corner is at rest, the wheel torque is also told to be 0 +- ``rest_tau_sigma``
    #: (a gated pseudo-measurement), so that the drive's offset is learned in a fraction of a
    #: second instead of 3-8 s (at rest the torque prior and the offset explain the same angle).
    #: "At rest" is read from the data, not assumed: the last ``rest_window`` of accepted encoder
    #: samples span at most ``rest_span`` (in encoder counts), the drive's reports over that
    #: window do not move by more than ``rest_stroke``, and the filter's rate is below
    #: ``rest_rate``. A fluctuating torque moves the arm by tens of counts in that window
    #: (the Monte-Carlo truth), so the prior is not applied there; a *steady* torque at rest
    #: (standing on a slope) cannot be told from none by the data, and is the assumption's
    #: limit (documented). Once the window is over the filter goes on from the posterior the
    #: pseudo-measurements left (the torque's variance grows back by its process noise). 0: off
    rest_prior_s: float = 1.0
    rest_tau_sigma: float = 200.0        #: N m
    rest_rate: float = 0.02              #: rad/s
    rest_window: float = 0.5             #: s of stillness before the prior is applied
    rest_span: float = 1.0               #: encoder counts (LSB) the still window may span
    rest_stroke: float = 0.0005          #: m the drive's reported length may move in that window
    #: held-value gate (:meth:`CornerPipeline._held`): an encoder value that repeats while the
    #: corner filter says the arm moved more than this over the repeats (its rate less two
    #: sigmas, and its prediction from before the value came) is a held value: it and its
    #: repeats are rejected. 0: off
    held_motion: float = 1.5 * ENCODER_LSB     #: rad
    #: lock-out guard of the held-value gate: after this many repeats rejected in a row, the value
    #: is taken as real (the arm did stop; counted) and goes to the filter again
    held_max: int = 15
    #: the held-value gate decides on a run of repeats no later than this many repeats into it
    held_within: int = 3
    #: ... and only after this many encoder samples in a row were used
    held_quiet: int = 10
    #: the held-value gate's second witness, the data's own trend: a straight line through the last
    #: ``held_fit`` encoder samples used in a row before the value came, extrapolated to the newest
    #: sample, leaves the value by more than ``held_trend`` plus two of the extrapolation's sigmas
    #: (the fit's residual scale, at least the quantisation's), and the corner filter's prediction
    #: from then leaves it by more than ``held_trend`` too. A genuine reading is within half a count
    #: of the truth; this is that with room for the line's error. The filter's rate alone is too
    #: uncertain for a slow arm (its torque model lets the rate wander); ``held_fit`` quantised
    #: samples fix the slope to a few hundredths of a count per sample. 0: this witness off
    held_trend: float = 0.6 * ENCODER_LSB      #: rad
    #: ... where the drive, through the kinematics, has not moved the arm the line's way by more
    #: than this over the run, the line must leave the value by this instead of ``held_trend`` (a
    #: free arm, settling after an impulse, decelerates: a line through it overshoots)
    held_trend_free: float = 1.0 * ENCODER_LSB  #: rad
    held_fit: int = 12
    #: ... or, where fewer were used in a row when the value came (e.g. soon after an earlier
    #: rejection) and the drive moves the arm the line's way, through those, from this many on
    #: (the line's sigma grows with fewer)
    held_fit_min: int = 8
    #: where the filter's prediction does not itself leave the value by ``held_trend``, the line
    #: alone decides only when the samples it was fitted to lie on it within this residual scale
    #: (a steady arm) and the prediction, within two of its sigmas, does not contradict it
    held_straight: float = 0.45 * ENCODER_LSB  #: rad
    #: ... deciding no later than this many repeats into the run (the filter's and the data's
    #: witnesses both from before the value came)
    held_trend_within: int = 8
    #: the held-value gate's third witness, the drive: a value repeated while the drive's input,
    #: through the kinematics (the arm following the drive), has moved the arm by more than
    #: ``held_drive`` from the value's first sample to this one, less ``held_drive_rel`` of that motion (the SEE's
    #: compliance; measured on SYNTHETIC sweeps the drive's motion exceeds the arm's by up to 12 %),
    #: and neither the data's line nor the filter's prediction contradicts it; deciding no later than
    #: ``held_drive_within`` repeats into the run. A genuine reading is within half a count of the
    #: truth. It assumes the arm follows the drive (a wheel blocked while the drive moves would be
    #: taken for a held value, up to the lock-out guard). 0: off
    held_drive: float = 1.05 * ENCODER_LSB     #: rad
    held_drive_rel: float = 0.15
    held_drive_within: int = 14
    #: after a value the drive (or the data's line where the drive moves the arm) called held was
    #: taken as real by the lock-out guard (the arm did stay while the drive moved: held by a
    #: load the model does not carry, stiction, a pin gap, an obstacle), the drive's witness and
    #: the driven line's smaller margin are off for this long [s], the arm not being seen to
    #: follow the drive (measured on SYNTHETIC truths with stick-slip and a pin gap, no
    #: glitches: without it a stuck arm loses a lock-out's samples at every stick). 0: off
    held_drive_backoff: float = 3.0      #: s
    #: the drive is a witness only where the data's line before the value moved the arm the
    #: drive's way by at least this share of what the drive, through the kinematics, implied over
    #: the line's span (the arm seen following the drive; an arm stuck at rest or at a reversal is
    #: not; one that stops while it was following, as in a pin gap, still is). 0: off
    held_drive_follow: float = 0.5
    #: the delayed decision on runs of repeats (:meth:`CornerPipeline._drain`): a run of exact
    #: repeats is the only place a held value can hide, so while one is open its samples, and
    #: every sample after them, are held back from the filter (the load-cell samples after them
    #: wait too: the filter takes every channel in stamp order), which meanwhile predicts from the
    #: last sample it used, as it would across rejected ones. When the value changes and
    #: ``held_after_n`` samples after the run are in, the run is judged with them
    #: (:meth:`CornerPipeline._run_moved`): the arm moved during it when they all leave the run's
    #: value the same way by at least ``held_after_jump`` (two counts: a genuine run ends with a
    #: one-count step), lie on one parabola within ``held_after_res`` (no spike or short bad run
    #: among them) and the line through the first three, back at the run's last sample, is still
    #: off the value that way by more than ``held_after_back`` (the arm was already there; a
    #: genuine run just before an impulse's onset is not, the arm accelerating away); then the
    #: run's held-back samples are rejected as held. The arm stayed when the first sample after
    #: the run and that line back at its end are within ``held_after_stay`` of the value (a
    #: one-count step): the run is genuine and a rejection of its samples by the witnesses from
    #: before the value is overruled (counted). Otherwise the witnesses from before the value
    #: decide alone. A run's oldest repeat is released as it is (late) once it is
    #: ``held_defer_s`` behind the newest sample (holds up to 0.11 s with the five samples after
    #: them, at 100 Hz), or when more than ``held_defer`` samples are held back; a run longer than
    #: ``held_defer_run`` (an arm at rest) is genuine and its later repeats pass at once. Bounds:
    #: ``held_defer_s`` plus the lookahead stays below the stale limit (``stale_timeout``,
    #: 0.25 s) and within the drive's report history the filter reads (16 reports). Off by
    #: default (``held_defer_s`` 0; :data:`HELD_DEFER_S` is the setting measured): while a run is
    #: held back the outputs are nowcasts over up to 0.175 s, and their cost grows with the span
    #: (measured on the 300 s four-corner sweep replay: the frames' compiled nowcast 4.1 -> 6.8 s
    #: of CPU, the swingarm messages 14.2 -> 17.3 s)
    held_defer: int = 32
    held_defer_s: float = 0.0            #: s (0: off; on: :data:`HELD_DEFER_S`)
    held_defer_run: float = 0.3          #: s
    held_after_n: int = 5
    held_after_jump: float = 1.5 * ENCODER_LSB     #: rad
    held_after_back: float = 1.5 * ENCODER_LSB     #: rad
    held_after_res: float = 1.0 * ENCODER_LSB      #: rad
    held_after_stay: float = 1.5 * ENCODER_LSB     #: rad
    #: the corner filter's veto of the glitch filter: a sample the glitch filter flags is used
    #: after all when the filter's prediction (state and covariance predicted to its time) has it
    #: within ``glitch_veto`` in normalised innovation squared and within ``glitch_veto_max`` of
    #: the predicted angle (the glitch filter's fit is thrown off by a bad neighbour, the
    #: model is not); 0: off. The sample still meets the filter's own gate
    glitch_veto: float = 9.0
    glitch_veto_max: float = 3.0 * ENCODER_LSB     #: rad
    #: a sample the corner filter's gate refuses is taken after all when it and the next
    #: ``glitch_lookahead`` samples agree with one smooth motion under a torque step of this
    #: one-sigma (:meth:`CornerPipeline._manoeuvre`): an impulse's onset is motion, not an
    #: outlier. 0: off
    manoeuvre_tau_sigma: float = 10000.0           #: N m
    #: consistent gate recovery: the samples refused in a row (by the glitch filter or the corner
    #: filter's gate) with the next ``glitch_lookahead`` raw ones agree with each other when a
    #: quadratic in time fits them all within ``agree_tol`` plus ``agree_rel`` of their range; from
    #: ``agree_min`` refused samples on, the filter then re-seeds on them at once (a real new
    #: level or motion, e.g. after a held value it took), and where they disagree (a ramp, a run)
    #: its gate recovery waits, up to its bounded lock-out (``EstimatorSettings.recover_lockout``).
    #: 0: off (the recovery as before: the 4th refused sample)
    agree_min: int = 4
    #: a load-cell value that repeats the previous one bit for bit is a held value and is rejected
    #: (``load_cell:rejected:held value``): the cell's noise (3 lbf) is far above the resolution
    #: of its reading, so a genuine reading does not repeat a float (the stuck report,
    #: ``/diagnostics``, says the same after 0.1 s). False: off (a coarsely quantised cell)
    load_cell_repeat_held: bool = True
    agree_tol: float = 1.0 * ENCODER_LSB           #: rad
    agree_rel: float = 0.01


class CornerPipeline:
    """One corner's glitch filter, measurement queue and filter. ``backend``: "numpy",
    "numba" or None (:func:`~.backend.choose`) for the corner filter."""

    def __init__(self, model: CornerModel, settings: PipelineSettings | None = None, backend: str | None = None):
        self.model = model
        self.settings = settings or PipelineSettings()
        self.backend = backend
        self.counts: Counter[str] = Counter()
        #: when a list: every encoder sample's outcome is appended as ``(t, outcome)`` ("used" or
        #: the rejection reason, as in :attr:`counts`), in the order the samples are ruled on
        #: (the glitch filter's lookahead delays the ruling); for measuring recall per sample
        self.encoder_log: list[tuple[float, str]] | None = None
        #: the same for the load-cell samples the filter ruled on (``run_recording(..., log=True)``)
        self.load_cell_log: list[tuple[float, str]] | None = None
        self._why = ""
        self._new()

    def _new(self) -> None:
        s = self.settings
        self.estimator = CornerEstimator(self.model, s.estimator, backend=self.backend)
        self.glitch = make_glitch_filter(lookahead=s.glitch_lookahead, k=s.glitch_k)
        self.monitor = CornerMonitor(s.monitor) if s.monitor is not None else None
        self._queue: list[tuple[float, int, float]] = []      # (t, seq, force)
        self._seq = 0
        #: the newest raw encoder samples (t, x) as pushed, for the held-value gate's lookahead
        self._raw: deque[tuple[float, float]] = deque(maxlen=64)
        #: the held-back samples of the open run of repeats (released sample, the held-value
        #: gate's verdict at its own time) and the run's value (``held_defer``)
        self._pend: list = []
        self._run_free_x: float | None = None  # a run longer than the window: its repeats pass
        self._hold: float | None = None        # the value being rejected as held
        self._hold_n = 0
        self._hold_free: float | None = None   # a value the lock-out guard let through
        self._hold_driven = False              # the drive was a witness of the current hold
        self._drive_off_until = -math.inf      # the drive's witness off until then (held_drive_backoff)
        self._run_rate = 0.0                   # _rate_low() when the current value first came
        self._run_state: tuple | None = None   # the filter's (t, x, P) then
        self._used_run = 0                     # encoder samples used in a row
        self._refused: list[tuple[float, float]] = []   # samples refused in a row (glitch, gate)
        self._agree_fit: tuple[float, float, float] = (0.0, 0.0, ENCODER_LSB)   # angle, rate, residual
        self._used: deque[tuple[float, float]] = deque(maxlen=max(self.settings.held_fit, 2))
        self._run_trend: tuple[float, float, float, float, float, int] | None = None   # the line then
        self._run_used: tuple = ()             # the samples it is fitted to (fitted when first needed)
        self._driven_memo: tuple = (None, False)
        self._last = {"encoder": -np.inf, "actuator": -np.inf, "load_cell": -np.inf}
        #: the newest encoder samples ruled on, (t, theta, passed the glitch filter), oldest first
        #: (the learned member rate reads the angle from them: :class:`.member_rate.LiveMemberRate`)
        self.released: deque[tuple[float, float, bool]] = deque(maxlen=64)
        self._lc_last: float | None = None       # the previous load-cell value (held-value test)
        #: time of the newest sample each stream had accepted (past the checks and the glitch
        #: filter): staleness follows these, never a sample that was rejected
        self.accepted_t: dict[str, float | None] = {"encoder": None, "actuator": None, "load_cell": None}
        #: outliers of the actuator channel, and stuck channels (:mod:`.glitch`); the load cell's
        #: outliers are the filter's innovation gate's (it follows the fast force changes of an
        #: impulse, which no extrapolation of the channel alone does)
        self.guards = {"actuator": make_channel_guard("actuator")}
        self.stuck = {"encoder": HeldWhileDriven(), "load_cell": StuckDetector(0.1)}
        #: the start-up rest detector: the accepted encoder samples of the last rest_window
        self._rest: deque[tuple[float, float]] = deque()
        self._rest_start: float | None = None     #: time the filter (re)started
        self._rest_gaps = 0                       #: the filter's gap re-initialisations seen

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
            self._why = "rejected:non-finite"
            return False
        if t <= self._last[stream]:
            self.counts[f"{stream}:rejected:out of order"] += 1
            self._why = "rejected:out of order"
            return False
        self._last[stream] = t
        return True

    def push_actuator(self, t: float, d: float, v: float | None = None) -> None:
        if self._check("actuator", t, d, v):
            g = self.guards["actuator"]
            if not g.accept(t, d):
                self.counts["actuator:rejected:held value" if g.last_held else "actuator:rejected:outlier"] += 1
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
            repeat, self._lc_last = force == self._lc_last, force
            if repeat and self.settings.load_cell_repeat_held:
                self.counts["load_cell:rejected:held value"] += 1
                if self.load_cell_log is not None:
                    self.load_cell_log.append((t, "rejected:held value"))
                return
            heapq.heappush(self._queue, (t, self._seq, force))
            self._seq += 1

    def push_encoder(self, t: float, theta: float, velocity: float | None = None,
                     estimates: bool = True) -> list[CornerEstimate]:
        """``estimates=False``: filter only, return nothing (a caller that reads the filter
        itself, as :class:`~.vehicle_estimator.VehicleEstimator` does, skips the posterior's
        output transform)."""
        if not self._check("encoder", t, theta, velocity):
            if self.encoder_log is not None:
                self.encoder_log.append((t, self._why))
            return []
        self.stuck["encoder"].push_encoder(t, theta)
        self._raw.append((float(t), float(theta)))
        return self._process(self.glitch.push(t, theta, velocity), estimates)

    def flush(self) -> list[CornerEstimate]:
        out = self._process(self.glitch.flush())
        self._drain(out, True, final=True)      # no samples after the run: released as they came
        while self._queue:
            self._apply_load_cell(heapq.heappop(self._queue))
        return out

    def _apply_load_cell(self, item: tuple[float, int, float]) -> None:
        t, _, f = item
        if t < (self.estimator.t if self.estimator.t is not None else -np.inf):
            self.counts["load_cell:rejected:older than the filter"] += 1
            if self.load_cell_log is not None:
                self.load_cell_log.append((t, "rejected:older than the filter"))
            return
        used = self.estimator.add_load_cell(t, f)
        if used:                 # staleness follows the samples the filter took, not the rest
            self.accepted_t["load_cell"] = t
        if self.monitor is not None:
            self.monitor.observe(self.estimator, "load_cell", t, used)
        outcome = "used" if used else "rejected:gate or not ready"
        self.counts[f"load_cell:{outcome}"] += 1
        if self.load_cell_log is not None:
            self.load_cell_log.append((t, outcome))

    def still(self, t: float) -> bool:
        """The data say the corner is at rest at t (see :class:`PipelineSettings`): the accepted
        encoder samples of the last ``rest_window`` span at most ``rest_span`` counts, the
        drive's reports over it move at most ``rest_stroke``, and the filter's rate is small."""
        s, w = self.settings, self._rest
        if not w or t - w[0][0] < s.rest_window - 1e-9 or abs(float(self.estimator.ufilter.x[1])) > s.rest_rate:
            return False
        th = [x for _, x in w]
        if max(th) - min(th) > (s.rest_span + 0.5) * ENCODER_LSB:
            return False
        ts, ds, _ = self.estimator.actuator.reports()
        recent = [d for tt, d in zip(ts, ds) if tt >= w[0][0] - 0.05]
        return bool(recent) and max(recent) - min(recent) <= s.rest_stroke

    def _rest_prior(self, t: float, theta: float) -> None:
        """The start-up rest pseudo-measurement tau = 0 (see :class:`PipelineSettings`)."""
        s, est = self.settings, self.estimator
        f = est.ufilter
        gaps = f.counts.get("reinit:gap", 0)
        if self._rest_start is None or gaps != self._rest_gaps:
            self._rest_start, self._rest_gaps = t, gaps
            self._rest.clear()
        if t - self._rest_start > s.rest_prior_s + s.rest_window:
            return
        w = self._rest
        w.append((t, theta))
        while t - w[0][0] > s.rest_window + 1e-9:
            w.popleft()
        if not self.still(t):
            return
        res = f.update_with(np.zeros(1), np.array([[s.rest_tau_sigma**2]]), lambda X: X[:, 2:3])
        self.counts["encoder:rest prior applied" if res.accepted else "encoder:rest prior rejected"] += 1

    def _held(self, t: float, x: float) -> str:
        """The held-value gate on a released encoder sample: '' (not held) or the outcome.

        A value held by the logger or a driver repeats exactly while the arm moves on; quantised
        samples of an arm that moves more than a count must change. At release the glitch
        filter's lookahead has the next samples. The sample is held when it repeats the sample
        before it and every later one pushed so far (at least ``glitch_lookahead``) repeats it
        too, and, over the whole run of that value, both the corner filter's rate when the value
        first came (less two of its sigmas) times the run's span and the filter's prediction from
        then to the newest sample leave the value by more than ``held_motion``; or the data's line
        from before the value (``held_trend``) or the drive's motion through the kinematics
        (``held_drive``) says this sample's own reading must have changed, and the filter does not
        contradict it (see :class:`PipelineSettings`). Guards: the
        decision is taken no later than ``held_within`` repeats into the run (a value the data
        have held for long while the filter says the arm moves is the filter's error) and only
        after ``held_quiet`` samples in a row were used (a filter pulled by a glitch it took
        would call the samples that follow held). Once held, every repeat is rejected until the
        value changes or ``held_max`` repeats were rejected in a row: the lock-out guard, then
        the arm did stop, the value goes to the filter again (counted)."""
        s = self.settings
        if s.held_motion <= 0.0:
            return ""
        if self._hold is not None:
            if x == self._hold:
                if self._hold_n < s.held_max:
                    self._hold_n += 1
                    return "rejected:held value"
                self.counts["encoder:held value taken as real (lock-out guard)"] += 1
                if self._hold_driven and s.held_drive_backoff > 0.0:
                    # the arm stayed while the drive moved: held by a load; the drive is no witness now
                    self._drive_off_until = t + s.held_drive_backoff
                    self.counts["encoder:drive's witness off (arm held while the drive moved)"] += 1
                self._hold_free, self._hold = self._hold, None
                return ""
            self._hold = None
        est = self.estimator
        raw = self._raw
        i = len(raw) - 1
        while i >= 0 and raw[i][0] != t:
            i -= 1
        # the newest raw sample there was at its release (later ones arrived while it was held
        # back, ``held_defer``: it is judged on what there was then)
        end = min(i + s.glitch_lookahead, len(raw) - 1)
        if i < 1 or raw[i - 1][1] != x:
            # a new value: the filter's rate before it takes any repeat of it (a held value
            # ingested drags the filter's rate down with it)
            self._run_rate = self._rate_low()
            nfit = min(self._used_run, s.held_fit)
            self._run_used = tuple(self._used)[-nfit:] if s.held_trend > 0.0 and nfit >= max(s.held_fit_min, 3) else ()
            self._run_trend = None
            f = est.ufilter
            self._run_state = (est.t, f.x.copy(), f.P.copy()) if est.initialised and est.t is not None else None
            self._hold_free = None
            return ""
        if x == self._hold_free:
            return ""
        self._hold_free = None
        if not est.initialised or est.t is None or self._used_run < s.held_quiet:
            # the filter's rate is trusted only while it has taken every sample for a while
            # (one pulled by a glitch it took would call the data that follow held)
            return ""
        if end - i < s.glitch_lookahead:
            return ""
        for j in range(i + 1, end + 1):
            if raw[j][1] != x:
                return ""
        first = i - 1
        while first > 0 and raw[first - 1][1] == x:
            first -= 1
        rep = i - first
        if rep > max(s.held_within, s.held_trend_within if s.held_trend > 0.0 else 0,
                     s.held_drive_within if s.held_drive > 0.0 else 0):
            # the data have held this value for long and the filter says the arm moves: the
            # filter is wrong (pulled by something it took), not the data
            return ""
        t_new = raw[end][0]
        by_rate = rep <= s.held_within and self._run_rate * (t_new - raw[first][0]) > s.held_motion
        by_trend = False
        # the drive as a witness (its own, or the line's smaller margin) unless an arm held while
        # the drive moved was seen lately (``held_drive_backoff``)
        drive_ok = t >= self._drive_off_until
        driven = False                       # the decision rests on the arm following the drive
        if not by_rate and self._run_trend is None and self._run_used:
            self._run_trend = self._trend(self._run_used)     # fitted once per run, when first needed
            self._run_used = ()
        tr = self._run_trend
        if rep > max(s.held_within, s.held_trend_within if s.held_trend > 0.0 else 0):
            tr = None                        # past the filter's and the line's windows: the drive's only
        if not by_rate and s.held_trend > 0.0 and tr is not None:
            tm, xm, slope, sxx, scale, n = tr
            line = xm + slope * (t_new - tm)
            # this sample's own reading must be off: the line at its time, not at the newest's
            sd = scale * math.sqrt(1.0 / n + (t - tm) ** 2 / sxx)
            dev = abs(xm + slope * (t - tm) - x) - 2.0 * sd
            # the smaller margin and the shorter line only where the drive moves the arm the line's
            # way (a driven arm keeps moving; a free one, settling after an impulse, may stop or
            # turn at any sample)
            free = dev > max(s.held_trend_free, s.held_trend) and n >= s.held_fit
            by_trend = dev > s.held_trend and (
                free or (drive_ok and self._driven_run(raw[first][0], t_new, x, line - x)))
            driven = by_trend and not free
        by_drive, drive = False, 0.0
        if not (by_rate or by_trend) and s.held_drive > 0.0 and rep <= s.held_drive_within and drive_ok:
            # the drive's witness: through the kinematics, the drive has moved the arm by more
            # than ``held_drive`` (less ``held_drive_rel`` of it) from the value's first sample to
            # this one (not to the newest: this sample's own reading must be off), so the reading
            # (within half a count of the truth then) must have changed by now
            moved = self._drive_motion(raw[first][0], t, x)
            by_drive = abs(moved) / (1.0 + s.held_drive_rel) > s.held_drive
            drive = self._drive_motion(raw[first][0], t_new, x) if by_drive else 0.0
            if by_drive and tr is not None:
                tm, xm, slope, sxx, scale, n = tr
                line = xm + slope * (t_new - tm)
                by_drive = (line - x) * drive > 0.0      # the data's line does not say otherwise
                if by_drive and s.held_drive_follow > 0.0:
                    # and the arm was seen following the drive the same way before the value came
                    # (the line's motion over its span at least held_drive_follow of the drive's
                    # there): an arm held by a load (stuck at rest, stuck at a reversal) is not
                    half = math.sqrt(3.0 * sxx / n)
                    before = self._drive_motion(tm - half, tm + half, x)
                    seen = slope * 2.0 * half
                    by_drive = (before * drive > 0.0 and seen * before > 0.0
                                and abs(seen) >= s.held_drive_follow * abs(before))
            elif by_drive and s.held_drive_follow > 0.0:
                by_drive = False                 # no line before the value: the arm not seen following
            driven = by_drive
        if not (by_rate or by_trend or by_drive):
            return ""
        # and the filter as it was before the value came, predicted to the newest sample (its
        # model knows a decelerating arm), has left the value by more than ``held_motion`` too
        rs = self._run_state
        try:
            pred = est.backend.predicted(rs[0], t_new, rs[1], rs[2]) if rs is not None else None
        except (ValueError, np.linalg.LinAlgError):
            pred = None
        if pred is None:
            return ""
        px = float(pred[0][0])
        if by_rate:
            if abs(px - x) <= s.held_motion:
                return ""
        elif by_drive:
            # the model does not contradict the drive (its prediction within two of its sigmas of
            # where the drive has moved the arm)
            if abs(px - (x + drive)) > 2.0 * math.sqrt(max(float(pred[1][0, 0]), 0.0)):
                return ""
        elif (px - x) * (line - x) <= 0.0 or abs(px - x) <= s.held_motion:
            # the model does not see the arm leave the value the line's way by so much (its torque
            # model leaves a slow arm's rate loose; after a hold it took, its rate is off): the line
            # decides alone only where the data before the value lie on it to within the
            # quantisation (a steady arm; a curving one, as after an impulse, is the model's to
            # judge), the drive, through the kinematics, has moved the arm the same way by more than
            # ``held_trend`` over the run (a driven arm), and the model's prediction is within two
            # of its sigmas of the line (no contradiction)
            psd = math.sqrt(max(float(pred[1][0, 0]), 0.0))
            if (scale > s.held_straight or abs(px - line) > 2.0 * psd or not drive_ok
                    or not self._driven_run(raw[first][0], t_new, x, line - x)):
                return ""
            driven = True
        self._hold, self._hold_n, self._hold_driven = x, 1, driven
        self.counts["encoder:held value found by " + (
            "the filter's rate" if by_rate else "the data's trend" if by_trend else "the drive's motion")] += 1
        return "rejected:held value"

    def _driven_run(self, t0: float, t1: float, x: float, direction: float) -> bool:
        """:meth:`_driven`, asked at most once per decision (the same arguments give the same answer)."""
        key = (t0, t1, x, direction > 0.0)
        if self._driven_memo[0] != key:
            self._driven_memo = (key, self._driven(t0, t1, x, direction))
        return self._driven_memo[1]

    def _driven(self, t0: float, t1: float, x: float, direction: float) -> bool:
        """The drive's input from t0 to t1, mapped to the swingarm angle through the kinematics
        at x (the arm following the drive rigidly), moves it by more than ``held_trend_free`` in
        the sign of ``direction``."""
        moved = self._drive_motion(t0, t1, x)
        return moved * direction > 0.0 and abs(moved) > max(self.settings.held_trend_free, self.settings.held_trend)

    def _drive_motion(self, t0: float, t1: float, x: float) -> float:
        """The swingarm's motion from t0 to t1 [rad] that the drive's (lag-compensated) input
        implies through the kinematics at x, the arm following the drive rigidly (0 without
        actuator data)."""
        act = self.estimator.actuator
        if not act.ready:
            return 0.0
        h = 1e-4
        g = self.model.geometry
        dd = (float(np.asarray(g.actuator_length(x + h, 0.0)[0]))
              - float(np.asarray(g.actuator_length(x - h, 0.0)[0]))) / (2 * h)
        if not dd or not math.isfinite(dd):
            return 0.0
        moved = (act.at(t1)[0] - act.at(t0)[0]) / dd
        return moved if math.isfinite(moved) else 0.0

    def _trend(self, used) -> tuple[float, float, float, float, float, int] | None:
        """The straight line through ``used``, the last ``held_fit`` encoder samples used in a row
        when the value came (none across a gap of more than 0.06 s): (mean time, mean angle, slope,
        sum of squared time deviations, residual scale (at least the quantisation's), count); None
        if there are fewer."""
        s = self.settings
        n = len(used)
        if s.held_trend <= 0.0 or n < max(min(s.held_fit_min, s.held_fit), 3):
            return None
        fit = line_fit(used, 0.06, ENCODER_LSB / math.sqrt(12.0))
        return None if fit is None else (*fit, n)

    def _veto(self, t: float, x: float, v: float | None = None) -> bool:
        """The corner filter overrules the glitch filter on the sample (t, x) (counted); where the
        filter fuses the velocity channel, its rate ``v`` must be within ``glitch_veto`` too."""
        s, est = self.settings, self.estimator
        if s.glitch_veto <= 0.0 or not est.initialised or est.t is None or not t > est.t:
            return False
        try:
            pred = est.predicted(t)
        except (ValueError, np.linalg.LinAlgError):
            pred = None
        if pred is None:
            return False
        y = x - float(pred[0][0])
        S = float(pred[1][0, 0]) + est.settings.encoder_sigma**2 + est.settings.encoder_extra_sigma**2
        es = est.settings
        if es.use_velocity and v is not None:
            if not math.isfinite(v):
                return False
            yv = v - float(pred[0][1])
            if yv * yv > s.glitch_veto * (float(pred[1][1, 1]) + es.velocity_sigma**2):
                return False
        if abs(y) <= s.glitch_veto_max and y * y <= s.glitch_veto * S:
            self.counts["encoder:glitch overruled by the filter's prediction"] += 1
            return True
        return False

    def _manoeuvre(self, before: tuple, r) -> bool:
        """A sample the filter's gate refused is a genuine fast motion (an impulse's onset or end,
        a torque step the torque model did not expect) when it and the next ``glitch_lookahead``
        raw samples are all inside the gate under the torque-step hypothesis
        (:meth:`~.corner.CornerEstimator.manoeuvre_prior`, torque sigma ``manoeuvre_tau_sigma``):
        the arm's angle and rate stay continuous, the samples follow one smooth motion. A spike, a
        run, a ramp or a held value does not (the next samples leave the motion it implies);
        then the sample stays rejected. The filter then takes it from that hypothesis's prior."""
        s, est = self.settings, self.estimator
        if s.manoeuvre_tau_sigma <= 0.0 or (est.settings.use_velocity and r.v is not None):
            return False
        nxt = self._lookahead(r.t)
        if len(nxt) < s.glitch_lookahead or s.glitch_lookahead < 1:
            return False
        t0, x0, P0 = before
        prior = est.manoeuvre_prior(t0, x0, P0, [(r.t, r.x)] + nxt, s.manoeuvre_tau_sigma)
        if prior is None and len(nxt) > 1:
            # a later sample out of the stream's cadence (the logger's spurious inserted sample, which
            # the glitch filter has not ruled on yet) may be left out
            times = [a for a, _ in self._raw]
            step = float(np.median(np.diff(times))) if len(times) > 2 else 0.0
            prev = r.t
            for q, (tq, _) in enumerate(nxt):
                if tq - prev < 0.6 * step:
                    prior = est.manoeuvre_prior(t0, x0, P0, [(r.t, r.x)] + nxt[:q] + nxt[q + 1:],
                                                s.manoeuvre_tau_sigma)
                    break
                prev = tq
        if prior is None:
            return False
        return est.take_manoeuvre(r.t, r.x, *prior)

    def _rate_low(self) -> float:
        """|theta_dot| less two of its sigmas, of the corner filter now (0 before it starts)."""
        est = self.estimator
        if not est.initialised:
            return 0.0
        f = est.ufilter
        return max(abs(float(f.x[1])) - 2.0 * math.sqrt(max(float(f.P[1, 1]), 0.0)), 0.0)

    def _encoder_outcome(self, t: float, outcome: str, x: float = math.nan) -> None:
        self.counts[f"encoder:{outcome}"] += 1
        if outcome == "used":
            self._used_run += 1
            self._used.append((t, x))
            self._refused.clear()
        else:
            self._used_run = 0
            if outcome in ("rejected:glitch", "rejected:innovation gate"):
                self._refused.append((t, x))
                del self._refused[:-32]
            else:
                self._refused.clear()
        if self.encoder_log is not None:
            self.encoder_log.append((t, outcome))

    def _lookahead(self, t: float) -> list:
        """The (up to ``glitch_lookahead``) raw samples that arrived after the one stamped ``t``;
        empty when that sample is no longer in the raw buffer."""
        raw = self._raw
        i = len(raw) - 1
        while i >= 0 and raw[i][0] != t:
            i -= 1
        return list(raw)[i + 1:i + 1 + self.settings.glitch_lookahead] if i >= 0 else []

    def _agree(self, t: float, x: float) -> bool | None:
        """Whether the samples refused in a row, the sample (t, x) and the next
        ``glitch_lookahead`` raw ones agree with each other (see ``agree_min``): None where there
        are fewer than ``agree_min`` refused ones with it, or no lookahead (no opinion)."""
        s = self.settings
        if s.agree_min <= 0 or len(self._refused) + 1 < s.agree_min:
            return None
        nxt = self._lookahead(t)
        if len(nxt) < s.glitch_lookahead:
            return None
        pts = self._refused[-(s.agree_min - 1):] + [(t, x)] + nxt
        ts = np.array([p[0] for p in pts])
        xs = np.array([p[1] for p in pts])
        if ts.size < 4 or np.any(np.diff(ts) > 0.06):
            return False
        if ts.size - np.unique(xs).size >= 2:
            return False          # a value repeated: a held one agrees with itself, proving nothing
        u_ = ts - ts[-1]
        a = np.vander(u_ / max(float(np.max(np.abs(u_))), 1e-9), 3)
        tol = s.agree_tol + s.agree_rel * float(np.ptp(xs))
        coef, *_ = np.linalg.lstsq(a, xs, rcond=None)
        res = float(np.max(np.abs(xs - a @ coef)))
        ok = res <= tol
        if ok:
            # the fit's angle and rate at t (for the re-seed), in the scaled time of the fit
            sc = max(float(np.max(np.abs(u_))), 1e-9)
            ut = (t - ts[-1]) / sc
            self._agree_fit = (float(coef[0] * ut * ut + coef[1] * ut + coef[2]),
                               float((2.0 * coef[0] * ut + coef[1]) / sc), max(res, ENCODER_LSB))
        return ok

    def _process(self, released, estimates: bool = True) -> list[CornerEstimate]:
        out: list[CornerEstimate] = []
        for r in released:
            if self._pend or (self._repeat(r) and self._deferrable(r)):
                # a repeat (or anything after one held back): in order, after its run's decision
                self._pend.append(r)
            else:
                self._step(r, "", out, estimates)
        if self._pend:
            self._drain(out, estimates)
        return out

    def _index(self, t: float) -> int:
        """The index of the raw sample stamped ``t`` in the raw buffer (-1 if it left it)."""
        raw = self._raw
        i = len(raw) - 1
        while i >= 0 and raw[i][0] != t:
            i -= 1
        return i

    def _repeat(self, r) -> bool:
        """The released sample repeats the raw sample before it exactly."""
        i = self._index(r.t)
        return i >= 1 and self._raw[i - 1][1] == r.x and r.x != self._run_free_x

    def _deferrable(self, r) -> bool:
        """The delayed decision is on (``held_defer``; the held-value gate, ``held_motion``, off
        turns it off too) and the filter runs."""
        s, est = self.settings, self.estimator
        return (s.held_defer > 0 and s.held_defer_s > 0.0 and s.held_motion > 0.0 and est.initialised
                and est.t is not None)

    def _drain(self, out: list, estimates: bool, final: bool = False) -> None:
        """Process the held-back samples whose turn has come (see ``held_defer``): a sample that
        does not repeat the one before it; the samples of a run of repeats once the run has been
        judged with the ``held_after_n`` samples after it (:meth:`_run_moved`); a run's oldest
        repeat once it is ``held_defer_s`` behind the newest sample or more than ``held_defer``
        are held back (released as it is), the whole run once it has lasted ``held_defer_run``
        (an arm at rest: its later repeats then pass at once). ``final``: everything (the end of
        the stream), with the witnesses from before the values alone."""
        s = self.settings
        pend, raw = self._pend, self._raw
        while pend:
            h = pend[0]
            i = self._index(h.t)
            if final or i < 1 or raw[i - 1][1] != h.x or h.x == self._run_free_x:
                self._step(pend.pop(0), "", out, estimates)
                continue
            x = h.x
            n = 1                                   # the run's samples held back
            while n < len(pend) and pend[n].x == x:
                n += 1
            e = i
            while e + 1 < len(raw) and raw[e + 1][1] == x:
                e += 1
            after = [raw[q] for q in range(e + 1, min(e + 1 + s.held_after_n, len(raw)))]
            if raw[-1][0] - h.t > s.held_defer_s or len(pend) > s.held_defer:
                j = i
                while j > 0 and raw[j - 1][1] == x:
                    j -= 1
                if raw[-1][0] - raw[j][0] > s.held_defer_run:
                    # longer than any hold the gate looks for (an arm at rest): genuine, its
                    # later repeats pass at once
                    self._run_free_x = x
                    for _ in range(n):
                        self._step(pend.pop(0), "", out, estimates)
                else:
                    self._step(pend.pop(0), "", out, estimates)    # the oldest leaves the window
                continue
            if len(after) < s.held_after_n:
                return                              # the run goes on, or too few samples after it yet
            moved = self._run_moved(x, raw[e][0], after)
            if moved is None:
                verdict = ""
            else:
                verdict = "rejected:held value" if moved else "genuine"
            if moved:
                self.counts["encoder:held value in a run the samples after it judged moved"] += n
                # the samples after it are the arm's (checked): the glitch filter's past was the
                # held value; it goes on from them
                done = {a for a, _ in after}
                for q in range(n, len(pend)):
                    if pend[q].t in done and pend[q].glitch:
                        self.counts["encoder:glitch overruled: a sample after a held run"] += 1
                        pend[q] = pend[q]._replace(glitch=False)
                self.glitch.rebase([(a, b) for a, b in after if any(p.t == a for p in pend[n:])] or after[:1])
            for _ in range(n):
                self._step(pend.pop(0), verdict, out, estimates)

    def _run_moved(self, x: float, t_last: float, after: list) -> bool | None:
        """The delayed decision on a run of repeats of ``x`` ending at ``t_last``: the arm moved
        during it when the ``held_after_n`` samples ``after`` it all leave ``x`` the same way by at
        least ``held_after_jump``, lie on one parabola within ``held_after_res`` (no spike or
        short run of bad samples among them), and the line through the first three, back at
        ``t_last``, is still off ``x`` that way by more than ``held_after_back``."""
        s = self.settings
        ts = [t_last] + [a for a, _ in after]
        if any(b - a > 0.06 for a, b in zip(ts, ts[1:])):
            return None
        fit = line_fit(after[:3], 0.06, 0.0)
        if fit is None:
            return None
        tm, xm, slope, _, _ = fit
        back = xm + slope * (t_last - tm) - x         # the line after the run, at its last sample
        if s.held_after_stay > 0.0 and abs(after[0][1] - x) <= s.held_after_stay and abs(back) <= s.held_after_stay:
            return False                     # the arm was at the value when the run ended
        sgn = 1.0 if after[0][1] > x else -1.0
        if min((b - x) * sgn for _, b in after) < s.held_after_jump:
            return None
        ta = np.array([a - t_last for a, _ in after])
        xa = np.array([b for _, b in after])
        if ta.size >= 4:
            sc = float(ta[-1])
            coef = np.polyfit(ta / sc, xa, 2)
            if float(np.max(np.abs(np.polyval(coef, ta / sc) - xa))) > s.held_after_res:
                return None
        return True if back * sgn > s.held_after_back else None

    def _step(self, r, held: str, out: list, estimates: bool) -> None:
        """One released encoder sample, in stamp order: the load-cell samples before it, the
        held-value gate (``held``: the delayed decision's verdict, if it found the sample's run
        held), the glitch filter's flag and its veto, the corner filter."""
        while self._queue and self._queue[0][0] < r.t:
            self._apply_load_cell(heapq.heappop(self._queue))
        if r.x != self._run_free_x:
            self._run_free_x = None
        own = self._held(r.t, r.x)
        if held == "genuine":
            if own:
                self.counts["encoder:held value overruled: the samples after the run stay at it"] += 1
            held = ""
        else:
            if held and not own:
                self.counts["encoder:held value found by the samples after the run"] += 1
            held = own or held
        agree = self._agree(r.t, r.x) if not held else None
        if r.glitch and not self._veto(r.t, r.x, r.v):
            if agree:
                # a real new level or motion the glitch filter's past (e.g. a held value it
                # took) does not fit: it goes on from these samples
                self.counts["encoder:glitch overruled: the refused samples agree with each other"] += 1
                self.glitch.rebase(self._refused + [(r.t, r.x)])
            else:
                self.released.append((r.t, r.x, False))
                self._encoder_outcome(r.t, "rejected:glitch", r.x)
                return
        self.released.append((r.t, r.x, True))
        if held:
            self._encoder_outcome(r.t, held)
            return
        if self.estimator.t is not None and r.t <= self.estimator.t:
            self._encoder_outcome(r.t, "rejected:older than the filter")
            return
        est = self.estimator
        f = est.ufilter
        gated = f.counts.get("rejected:innovation gate", 0)
        before = (est.t, f.x.copy(), f.P.copy()) if est.initialised and est.t is not None else None
        f.recovery_agree = agree
        recovered = f.counts.get("gate recovery: covariance inflated", 0)
        used = est.add_encoder(r.t, r.x, r.v)
        f.recovery_agree = None
        if agree and used and f.counts.get("gate recovery: covariance inflated", 0) > recovered:
            # re-seeded on samples that agree: the rate too is theirs (the inflated covariance
            # alone leaves the filter's old rate, and it refuses the next samples again)
            est.reseed_rate(self._agree_fit[1], (self._agree_fit[2] / 0.02) ** 2)
            self.counts["encoder:filter re-seeded on the refused samples"] += 1
        gated = not used and f.counts.get("rejected:innovation gate", 0) > gated
        if gated and before is not None and self._manoeuvre(before, r):
            used, gated = True, False
            self.counts["encoder:gated sample taken as an impulse (the next samples agree)"] += 1
        if used:
            self.accepted_t["encoder"] = r.t
        if used:
            self._encoder_outcome(r.t, "used", r.x)
        elif gated:
            self._encoder_outcome(r.t, "rejected:innovation gate", r.x)
        else:
            self._encoder_outcome(r.t, "rejected:not ready")
        if self.monitor is not None:
            self.monitor.observe(self.estimator, "encoder", r.t, used)
        if self.settings.rest_prior_s > 0.0 and used:
            self._rest_prior(r.t, r.x)
        if used and self.estimator.settings.pin_gap > 0.0:
            self.estimator.member_reversal()
        if not estimates:
            return
        est = self.estimator.estimate()
        if est is not None:
            if self.monitor is not None and not self.monitor.consistent:
                est.valid, est.reason = False, self.monitor.message()
            out.append(est)


#: the kinds of :func:`recording_events`
ACTUATOR, LOAD_CELL, ENCODER = 0, 1, 2


def recording_events(rec, t_max: float = math.inf) -> list[tuple[float, int, int]]:
    """The samples of a (synthetic) recording in arrival order, up to ``t_max``: (t, kind, index)
    with kind :data:`ACTUATOR`, :data:`LOAD_CELL` or :data:`ENCODER` (at one time: the drive's
    report first, the encoder's last, as the node receives them)."""
    ev = [(t, ACTUATOR, i) for i, t in enumerate(rec.actuator_t) if t <= t_max]
    if rec.load_cell_t is not None:
        ev += [(t, LOAD_CELL, i) for i, t in enumerate(rec.load_cell_t) if t <= t_max]
    ev += [(t, ENCODER, i) for i, t in enumerate(rec.encoder_t) if t <= t_max]
    ev.sort()
    return ev


def feed_recording(pipe: "CornerPipeline", rec, t_max: float = math.inf) -> int:
    """Push a (synthetic) recording's samples, up to ``t_max``, into ``pipe`` in arrival order
    (:func:`recording_events`; the encoder's with its velocity, no estimates returned), then
    flush it; return how many encoder samples were pushed."""
    n = 0
    for t, kind, i in recording_events(rec, t_max):
        if kind == ACTUATOR:
            pipe.push_actuator(t, rec.actuator_d[i], rec.actuator_velocity[i])
        elif kind == LOAD_CELL:
            pipe.push_load_cell(t, rec.load_cell_force[i])
        else:
            pipe.push_encoder(t, rec.encoder_theta[i], rec.encoder_velocity[i], estimates=False)
            n += 1
    pipe.flush()
    return n


def run_recording(model: CornerModel, rec, settings: PipelineSettings | None = None,
                  use_velocity: bool = True, plausibility=None, log: bool = False, backend: str | None = None):
    """Feed a (synthetic) :class:`~vertex_suspension.sim.synthetic.Recording` through the pipeline
    in arrival order; return the estimates and the pipeline (its counts).

    ``plausibility``: an :class:`~.admission.Plausibility` the encoder samples meet first, as the
    vehicle estimator's are (rejected ones are logged as ``rejected:<reason>``); ``log``: keep
    every encoder sample's outcome in ``pipe.encoder_log`` (see :func:`encoder_rejected`) and every
    load-cell sample's the filter ruled on in ``pipe.load_cell_log``."""
    pipe = CornerPipeline(model, settings, backend)
    if log:
        pipe.encoder_log = []
        pipe.load_cell_log = []
    out: list[CornerEstimate] = []
    for t, kind, i in recording_events(rec):
        if kind == ACTUATOR:
            pipe.push_actuator(t, rec.actuator_d[i], rec.actuator_velocity[i])
        elif kind == LOAD_CELL:
            pipe.push_load_cell(t, rec.load_cell_force[i])
        else:
            v = rec.encoder_velocity[i] if use_velocity else None
            if plausibility is not None:
                why = plausibility.encoder(float(rec.encoder_theta[i]), v)
                if why:
                    pipe.counts[f"encoder:rejected:{why}"] += 1
                    if pipe.encoder_log is not None:
                        pipe.encoder_log.append((t, f"rejected:{why}"))
                    continue
            out.extend(pipe.push_encoder(t, rec.encoder_theta[i], v))
    out.extend(pipe.flush())
    return out, pipe


def encoder_rejected(pipe: CornerPipeline, t: np.ndarray) -> np.ndarray:
    """From a pipeline's ``encoder_log``: True for each encoder time in ``t`` whose sample was not
    used (rejected for any reason, or never ruled on)."""
    if pipe.encoder_log is None:
        raise ValueError("the pipeline kept no encoder log (run_recording(..., log=True))")
    used = {tt for tt, o in pipe.encoder_log if o == "used"}
    return np.array([float(tt) not in used for tt in t], bool)
