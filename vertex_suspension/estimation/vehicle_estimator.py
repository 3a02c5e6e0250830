"""The whole rover's estimator: four corner pipelines, the IMU, margins and health.

This is the single code path behind the live node and the offline replay. Its inputs are the
fields of the ROS messages (stamps in integer nanoseconds, name lists and value arrays), so
it never imports rclpy; its outputs are :class:`Frame` objects that the node publishes and
the replay writes, field for field the same.

Every input message is used or counted as rejected with a reason (:attr:`counts`):
non-finite values, mismatched array lengths, unknown joint names, stamps out of order, and
time jumping backwards (a looping bag, sim time: the estimator resets itself and counts it).

Timing: each swingarm message at stamp t produces one set of frames stamped t. The glitch
filter rules on a sample two samples later, so the corner filters hold their posterior at
t - 20 ms; the frames carry the state *predicted* to t (a nowcast, with the prediction's
larger uncertainty), so that a message is stamped with the time it describes.
"""
from __future__ import annotations

import math
from collections import Counter
from itertools import repeat
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from ..model.dynamics import CornerModel
from ..interfaces import CORNER_NAMES, FORCE_QUANTITIES, TOPICS
from ..model.params import VertexConfig
from . import admission as A
from . import frames as F
from .consider import CONSIDER_OUTPUTS, ConsiderSettings, ConsiderTable
from .corner import offset_quantisation_sigma
from .margins import MARGINS, MarginSettings, margin_limits
from .member_rate import RATE_CORRECTED, LiveMemberRate, MemberRateSettings, interp_row, rate_sensitivity
from .pipeline import CornerPipeline, PipelineSettings
from .vehicle import VehicleGeometry



#: the consider tables and the member rate's sensitivity, per corner model and settings: built once
#: per process (0.15 s each), not at every (re)start of the estimator
_TABLES: dict = {}


def _cached(key: tuple, model: CornerModel, build):
    """``build()``, kept in :data:`_TABLES` under ``key``; a model with injected elements
    (``extra``) is not keyed by its parameters alone, so it is built every time."""
    if getattr(model, "extra", None):
        return build()
    if key not in _TABLES:
        _TABLES[key] = build()
    return _TABLES[key]


def _table(model: CornerModel, settings: ConsiderSettings) -> ConsiderTable:
    return _cached(("consider", model.params, settings), model, lambda: ConsiderTable.build(model, settings))


def _sensitivity(model: CornerModel):
    return _cached(("rate", model.params), model, lambda: rate_sensitivity(model))


@dataclass
class Frame:
    """One output message: ``names[i]`` has ``values[i]`` with one-sigma ``sigmas[i]``."""

    topic: str
    stamp_ns: int
    names: list[str]
    values: list[float]
    sigmas: list[float]
    valid: list[bool]


@dataclass
class VehicleSettings:
    """The rover estimator's settings: the corner pipelines', the margins', and its own (SI)."""

    pipeline: PipelineSettings = field(default_factory=PipelineSettings)
    margins: MarginSettings = field(default_factory=MarginSettings)
    stale_timeout: float = 0.25          #: s without encoder or actuator data: margins invalid
    time_jump: float = 0.5               #: s backwards: reset (smaller: rejected as out of order)
    imu_sigma: float = np.radians(0.3)   #: attitude uncertainty used for the tip-over margin
    imu_timeout: float = 0.5             #: s
    load_share_update: float = 0.02      #: rebuild a corner model when its share moves this much
    #: stamp admission and plausibility (:mod:`.admission`); its ``time_jump`` is this one's
    admission: A.AdmissionSettings = field(default_factory=A.AdmissionSettings)
    #: consider term for uncertain parameters (:mod:`.consider`): added to the one-sigma of
    #: phi, the forces, the wheel load, the offset and the force margins; None: off
    consider: ConsiderSettings | None = None
    #: the load-cell member's rate learned online on the corners with a load cell
    #: (:class:`.member_rate.LiveMemberRate`): phi, the GO and actuator forces, the wheel load and
    #: the offset corrected by it, their one-sigma widened by its uncertainty, and the corner's
    #: outputs invalid while the linear member does not fit the data; there it replaces the
    #: consider term's member rate. None: off (the default: on the sweep bag it costs about 9 % of
    #: the replay's CPU time, over its budget; docs/estimator_robustness.md, section 9)
    member_rate: MemberRateSettings | None = None


class VehicleEstimator:
    """The rover's estimator (see the module docstring). ``backend``: "numpy", "numba" or None
    (:func:`~.backend.choose`), for every corner filter and the vehicle geometry."""

    def __init__(self, config: VertexConfig, settings: VehicleSettings | None = None,
                 corners: Sequence[str] | None = None, backend: str | None = None):
        self.config = config
        self.backend = backend
        self.settings = settings or VehicleSettings()
        self.corner_names = [c for c in (corners or CORNER_NAMES) if c in config.corners]
        self.counts: Counter[str] = Counter()
        #: one outcome per input message (:class:`.admission.Ledger`)
        self.ledger = A.Ledger()
        self.resets: list[str] = []
        self._known = frozenset(self.corner_names)
        self._build()

    # -- lifecycle -------------------------------------------------------------------------------
    def _build(self) -> None:
        s = self.settings
        self.pipelines = {c: CornerPipeline(CornerModel(self.config.corner(c)), s.pipeline, self.backend)
                          for c in self.corner_names}
        self._epoch: int | None = None
        adm = s.admission if s.admission.time_jump == s.time_jump else \
            A.AdmissionSettings(**{**vars(s.admission), "time_jump": s.time_jump})
        self._stamps = A.StampAdmission(adm)
        self._plaus = {c: A.Plausibility(self.config.corner(c), adm) for c in self.corner_names}
        self._attitude: tuple[float, float] | None = None
        self._attitude_stamp: int | None = None
        self._layout()

    def _layout(self) -> None:
        """The constant parts of the frames: names, buffer spans, margin limits."""
        cs = self.corner_names
        nc = len(cs)
        self._names = F.names(cs)
        self._spans = F.spans(nc)
        self._dest = F.destinations(nc)
        self._dest_rows = [np.ascontiguousarray(row) for row in self._dest]
        self._size = self._spans[-1][1]
        self._theta_at = self._dest[:, F.ROW.index("theta")].tolist()
        self._sg_template = np.full(self._size, np.nan)
        self._sg_template[self._dest[:, F.REGIME]] = 0.0          # the regime's sigma is 0
        self._mset_of = None                                   # margin limits, from settings.margins
        #: the corners' constant vehicle geometry (tip-over margin, load shares)
        self.vehicle_geometry = VehicleGeometry({c: self.config.corner(c) for c in cs}, self.backend)
        self._vehicle_names = ["vehicle/tipover_margin"] + [f"vehicle/load_share/{c}" for c in cs]
        self._theta_mid = {c: float(np.mean(self.config.corner(c).rover.swingarm_range)) for c in cs}
        # each buffer entry's corner and quantity: the physical range an output must lie in to
        # be valid (:class:`.admission.Plausibility`)
        layout = [(j, q) for qs in F.TOPIC_QUANTITIES.values() for j in range(nc) for q in qs]
        self._lo, self._hi, self._corner_of = A.bounds_table(self._plaus, cs, layout)
        mrs = self.settings.member_rate
        #: the learned member rate, per corner with a load cell (None: off)
        self._member_rate = ({c: LiveMemberRate(self.pipelines[c].model, mrs, sensitivity=_sensitivity(
                              self.pipelines[c].model)) for c in cs
                              if self.pipelines[c].model.params.load_cell} if mrs is not None else {})
        self._consider = None
        if self.settings.consider is not None:
            self._consider = {}
            for c in cs:
                csc = self.settings.consider
                if c in self._member_rate:          # the learned rate carries the member's uncertainty
                    csc = replace(csc, parameters=tuple(q for q in csc.parameters if q != "sea.bushing_rate"))
                self._consider[c] = _table(self.pipelines[c].model, csc) if csc.parameters else None
        self._consider_rows = [(t.theta.tolist(), t.sigma.tolist()) if t is not None else None
                               for t in (self._consider.get(c) for c in cs)] if self._consider is not None else []
        self._honesty_layout()
        #: the offset's floor from the rest angle's quantisation (:func:`.corner.offset_quantisation_sigma`)
        self._offset_floor = [offset_quantisation_sigma(self.pipelines[c].model) for c in cs]
        self._offset_at = self._dest[:, F.ROW.index("actuator_offset")].tolist()
        # the compiled frames' (:meth:`_rows_compiled`) arguments: its cached per-corner constants
        self._name_lists = [self._names[topic] for topic, _ in zip(TOPICS, self._spans)]
        self._theta_at_a = np.array(self._theta_at, np.int64)
        self._frames_key: list | None = None
        self._pipeline_list = [self.pipelines[c] for c in cs]
        #: the rover's constants of the vehicle quantities (the first corner's, as the corners share them)
        self._rover = self.config.corner(cs[0]).rover if cs else None
        self._rover_g_mass = (self._rover.g, self._rover.total_mass) if cs else (math.nan, math.nan)
        from .ukf import PROCESS_NONFINITE
        self._nonfinite = PROCESS_NONFINITE

    def reset(self, reason: str = "requested") -> None:
        self.counts[f"reset:{reason}"] += 1
        self.resets.append(reason)
        self._build()

    def _t(self, stamp_ns: int) -> float:
        if self._epoch is None:
            self._epoch = int(stamp_ns)
        return (int(stamp_ns) - self._epoch) * 1e-9

    @property
    def data_clock(self) -> int | None:
        """The newest admitted input stamp [ns] (None before the first one, and after a reset)."""
        return self._stamps.clock

    def _admit(self, stream: str, stamp_ns: int) -> str:
        """Stamp admission (:class:`.admission.StampAdmission`): '' when the message goes on
        (a time jump resets the estimator first), else the rejection reason (counted)."""
        outcome, reason = self._stamps.admit(stream, stamp_ns)
        if outcome == A.ADMITTED:
            return ""
        if outcome == A.RESET:
            self.reset(reason)
            self._stamps.record(stream, stamp_ns)
            self._jumped = True
            return ""
        self.counts[f"{stream}:rejected:{outcome}"] += 1
        return outcome

    def _decide(self, stream: str, rejected: str = "") -> None:
        """The message's one outcome in the ledger."""
        if rejected:
            self.ledger.decide(stream, f"rejected: {rejected}")
        elif getattr(self, "_jumped", False):
            self._jumped = False
            self.ledger.decide(stream, A.RESET)
        else:
            self.ledger.decide(stream, A.ADMITTED)

    def _corner_arrays(self, stream: str, names: Sequence[str], *arrays: Sequence[float] | None
                       ) -> list[tuple[str, tuple[float | None, ...]]] | None:
        n = len(names)
        if n > self.settings.admission.max_entries:
            self.counts[f"{stream}:rejected:too many entries"] += 1
            return None
        for a in arrays[:1]:
            if a is None or len(a) != n:
                self.counts[f"{stream}:rejected:mismatched array lengths"] += 1
                return None
        for a in arrays[1:]:
            if a is not None and len(a) not in (0, n):
                self.counts[f"{stream}:rejected:mismatched array lengths"] += 1
                return None
        if self._known.issuperset(names):
            # every name known (the usual message): the same rows, column by column
            cols = [repeat(None, n) if (a is None or len(a) == 0) else
                    (a.tolist() if type(a) is np.ndarray and a.dtype == np.float64 and a.ndim == 1
                     else [float(v) for v in a]) for a in arrays]
            out = []
            for name, *vals in zip(names, *cols):
                for v in vals:
                    if v is not None and not math.isfinite(v):
                        self.counts[f"{stream}:rejected:non-finite"] += 1
                        break
                else:
                    out.append((name, tuple(vals)))
            return out
        out = []
        for i, name in enumerate(names):
            if name not in self.pipelines:
                self.counts[f"{stream}:rejected:unknown name"] += 1
                continue
            vals = tuple(None if (a is None or len(a) == 0) else float(a[i]) for a in arrays)
            if any(v is not None and not math.isfinite(v) for v in vals):
                self.counts[f"{stream}:rejected:non-finite"] += 1
                continue
            out.append((name, vals))
        return out

    # -- inputs ---------------------------------------------------------------------------------
    # Each input method ends in exactly one ledger outcome for its message (_decide); rows of an
    # admitted message that fail a check are counted by reason (counts) and left out.
    def actuator(self, stamp_ns: int, names: Sequence[str], positions: Sequence[float],
                 velocities: Sequence[float] | None = None, efforts: Sequence[float] | None = None) -> None:
        self.ledger.receive("actuator")
        why = self._admit("actuator", stamp_ns)
        rows = None if why else self._corner_arrays("actuator", names, positions, velocities, efforts)
        if rows is None:
            self._decide("actuator", why or "malformed arrays")
            return
        t = self._t(stamp_ns)
        for c, (d, v, _) in rows:
            bad = self._plaus[c].actuator(d)
            if bad:
                self.counts[f"actuator:rejected:{bad}"] += 1
                continue
            self.pipelines[c].push_actuator(t, d, v)
            self.counts["actuator:used"] += 1
        self._decide("actuator")

    def load_cell(self, corner: str, stamp_ns: int, force: float) -> None:
        self.ledger.receive("load_cell")
        if corner not in self.pipelines:
            self.counts["load_cell:rejected:unknown name"] += 1
            self._decide("load_cell", "unknown name")
            return
        why = self._admit(f"load_cell/{corner}", stamp_ns)
        if not why and not np.isfinite(force):
            self.counts["load_cell:rejected:non-finite"] += 1
            why = "non-finite"
        if not why:
            why = self._plaus[corner].load_cell(float(force))
            if why:
                self.counts[f"load_cell:rejected:{why}"] += 1
        if why:
            self._decide("load_cell", why)
            return
        pipe = self.pipelines[corner]
        seq = pipe._seq
        t = self._t(stamp_ns)
        pipe.push_load_cell(t, float(force))
        mr = self._member_rate.get(corner)
        if mr is not None and pipe._seq != seq:           # queued for the filter: the regression's too
            mr.load_cell(t, float(force))
        self.counts["load_cell:received"] += 1
        self._decide("load_cell")

    def imu(self, stamp_ns: int, qx: float, qy: float, qz: float, qw: float) -> None:
        self.ledger.receive("imu")
        why = self._admit("imu", stamp_ns)
        if why:
            self._decide("imu", why)
            return
        try:
            self._attitude = self.vehicle_geometry.roll_pitch(qx, qy, qz, qw)
        except ValueError:
            self.counts["imu:rejected:invalid quaternion"] += 1
            self._decide("imu", "invalid quaternion")
            return
        self._attitude_stamp = stamp_ns
        self.counts["imu:used"] += 1
        self._update_load_shares()
        self._decide("imu")

    def swingarm(self, stamp_ns: int, names: Sequence[str], positions: Sequence[float],
                 velocities: Sequence[float] | None = None) -> list[Frame]:
        """An encoder message: filter each corner, return the frames stamped ``stamp_ns``."""
        self.ledger.receive("swingarm")
        why = self._admit("swingarm", stamp_ns)
        rows = None if why else self._corner_arrays("swingarm", names, positions, velocities)
        if rows is None:
            self._decide("swingarm", why or "malformed arrays")
            return []
        t = self._t(stamp_ns)
        for c, (theta, v) in rows:
            bad = self._plaus[c].encoder(theta, v)
            if bad:
                self.counts[f"swingarm:rejected:{bad}"] += 1
                continue
            self.pipelines[c].push_encoder(t, theta, v, estimates=False)
            self.counts["swingarm:used"] += 1
        self._decide("swingarm")
        return self.frames(stamp_ns)

    # -- outputs ----------------------------------------------------------------------------------
    def _stale(self, c: str, stamp_ns: int) -> str:
        """Why corner c's data are stale at stamp_ns ('' if they are not): the age of the newest
        *accepted* sample of each stream (a rejected sample keeps nothing fresh)."""
        acc = self.pipelines[c].accepted_t
        # (never sets the time origin: health() may be asked at any stamp, before any data)
        t = None if self._epoch is None else (int(stamp_ns) - self._epoch) * 1e-9
        for stream in ("encoder", "actuator"):
            last = acc[stream]
            if last is None or t is None:
                return f"no accepted {stream} data yet"
            age = t - last
            if age > self.settings.stale_timeout:
                return f"{stream} data stale for {age:.2f} s"
        return ""

    def frames(self, stamp_ns: int) -> list[Frame]:
        """The output frames at ``stamp_ns`` (every corner; invalid where it cannot say).

        The values, one-sigma values and validity flags of the corner topics are filled into
        three flat buffers laid out by :mod:`.frames` (topic by topic: estimates, forces,
        margins, regime; corner by corner inside each), each corner's row by its
        :meth:`~.corner.CornerEstimator.nowcast_row`; the frames' lists are slices of those
        buffers. With every corner on the compiled backend the rows, the plausibility check
        and the offset floor's table are one compiled call (:mod:`.fastframes`), the same
        numbers as the corner-by-corner path."""
        t = self._t(stamp_ns)
        ms = self.settings.margins
        if self._mset_of is not ms:
            self._mset = margin_limits(ms)
            self._mset_of = ms
        mset = self._mset
        if self._compiled_frames():
            V, SG, VALID, has, floor = self._rows_compiled(t, stamp_ns, ms.strap_tension_rating, mset)
        else:
            V, SG, VALID, has, floor = self._rows_by_corner(t, stamp_ns, ms.strap_tension_rating, mset)
        for j, fl in enumerate(floor):
            if fl == fl:                                  # finite theta: the offset's floor at it
                k = self._offset_at[j]
                SG[k] = math.hypot(SG[k], fl)
        monitored = self.settings.pipeline.monitor is not None
        if self._consider is not None or monitored or self._member_rate:
            self._honesty(t, V, SG, VALID)
        vals, sigs, valid = V.tolist(), SG.tolist(), VALID.tolist()
        thetas = {c: vals[self._theta_at[j]] for c, j in has}
        out = []
        for topic, names, (a, b) in zip(TOPICS, self._name_lists, self._spans):
            out.append(Frame(topic, stamp_ns, names.copy(), vals[a:b], sigs[a:b], valid[a:b]))
        if monitored:
            self._consistency_entries(out[3], stamp_ns)
        veh = Frame("vehicle", stamp_ns, [], [], [], [])
        self._vehicle_frame(veh, stamp_ns, thetas)
        out.append(veh)
        return out

    def _implausible(self, VALID: np.ndarray, j: int) -> None:
        """An output of corner j outside its physical range: all its outputs invalid (counted)."""
        VALID[self._corner_of == j] = False
        self.counts[f"{self.corner_names[j]}:outputs invalid:implausible"] += 1

    def _rows_by_corner(self, t: float, stamp_ns: int, strap: float, mset: np.ndarray):
        """The corner rows, corner after corner (any backend): the buffers, the corners with a
        valid estimate, and the offset floor's table value at each corner's theta (NaN: none)."""
        V = np.full(self._size, np.nan)
        SG = self._sg_template.copy()
        VALID = np.zeros(self._size, np.bool_)
        has = []
        for j, c in enumerate(self.corner_names):
            est = self.pipelines[c].estimator
            ok = not self._stale(c, stamp_ns)
            # one prediction to t serves the nowcast and the margins; never beyond the filter's
            # prediction horizon (bounded work per message, whatever the stamp)
            if not (est.initialised and A.nowcast_span_ok(t, est.t, est.settings.max_predict)):
                continue
            got = est.nowcast_row(t, ok, self._dest_rows[j], V, SG, VALID, strap, mset)
            if got and ok:
                has.append((c, j))
        # an output outside its physical range (or not finite) is never valid: such a corner has
        # all its outputs invalid (:class:`.admission.Plausibility`)
        bad = VALID & ~((V >= self._lo) & (V <= self._hi))
        if bad.any():
            for j in np.unique(self._corner_of[bad]).tolist():
                self._implausible(VALID, j)
            has = [(c, j) for c, j in has if VALID[self._theta_at[j]]]
        floor = []
        for j, (th_grid, fl) in enumerate(self._offset_floor):
            th = V[self._theta_at[j]]
            floor.append(float(np.interp(th, th_grid, fl)) if th == th else math.nan)
        return V, SG, VALID, has, floor

    def _compiled_frames(self) -> bool:
        """Every corner's filter on the compiled backend (:class:`~.fastukf.NumbaCorner`); the
        constant per-corner arguments of :func:`~.fastframes.nowcast_frames` cached for them
        (while every corner keeps its filter and backend: a reset or a new model rebuilds them)."""
        ests = [self.pipelines[c].estimator for c in self.corner_names]
        key = self._frames_key
        if key is not None and all(a is e.backend and b is e.ufilter for (a, b), e in zip(key, ests)):
            return True
        self._frames_key = None
        if not ests or any(e.backend.name != "numba" for e in ests):
            return False
        from . import fastframes as FF
        const = np.zeros((len(ests), 3))
        for j, e in enumerate(ests):
            const[j, FF.C_SCALE_SQ] = e.ufilter.scale_sq
            const[j, FF.C_RATING] = e.backend.rating
            const[j, FF.C_THETA_LO] = e.backend.theta_lo
        self._frames_const = (tuple(e.ufilter.Wm for e in ests), tuple(e.ufilter.Wc for e in ests),
                              tuple(e.backend.pv for e in ests),
                              tuple(np.ascontiguousarray(g, np.float64) for g, _ in self._offset_floor),
                              tuple(np.ascontiguousarray(f, np.float64) for _, f in self._offset_floor), const)
        self._frames_ests = ests
        self._frames_key = [(e.backend, e.ufilter) for e in ests]
        self._frames_kernel = FF.nowcast_frames
        return True

    def _rows_compiled(self, t: float, stamp_ns: int, strap: float, mset: np.ndarray):
        """:meth:`_rows_by_corner` in one call of :func:`~.fastframes.nowcast_frames`."""
        ests = self._frames_ests
        timeout = self.settings.stale_timeout
        dyn, xs, Ps, bufs, qpars = [], [], [], [], []
        for est, pipe in zip(ests, self._pipeline_list):
            a, s, f = est.actuator, est.settings, est.ufilter
            # not stale (:meth:`_stale`, the same ages: t is its (stamp - epoch) * 1e-9)
            acc = pipe.accepted_t
            enc, act = acc["encoder"], acc["actuator"]
            ok = enc is not None and act is not None and not t - enc > timeout and not t - act > timeout
            t_f = est.t
            active = est.initialised and A.nowcast_span_ok(t, t_f, s.max_predict)
            dyn.append((t_f if active else 0.0, a.lo, a.hi, ok, active, s.max_substep, a.lag))
            xs.append(f.x)
            Ps.append(f.P)
            bufs.append(a.buf)
            qpars.append(est.backend.qpar)
        Wms, Wcs, pvs, grids, floors, const = self._frames_const
        # fresh buffers per call (the kernel fills them): nothing shared between two callers
        nc, size = len(ests), self._size
        V, SG, VALID = np.empty(size), np.empty(size), np.empty(size, np.bool_)
        status, bad, floor = np.empty(nc, np.int64), np.empty(nc, np.bool_), np.empty(nc)
        self._frames_kernel(tuple(xs), tuple(Ps), tuple(bufs), Wms, Wcs, pvs, tuple(qpars), grids, floors, const,
                            np.array(dyn, np.float64), t, strap, mset, self._dest, self._sg_template, self._lo,
                            self._hi, self._corner_of, self._theta_at_a, V, SG, VALID, status, bad, floor)
        codes = status.tolist()
        for st in codes:
            if st != 0 and st != -1 and st != self._nonfinite:
                from .fastukf import _raise_sigma
                _raise_sigma(st)            # the reference's error, at the first corner that has it
        has = []
        if bad.any():
            implausible = bad.tolist()
            for j, c in enumerate(self.corner_names):
                if implausible[j]:
                    self.counts[f"{c}:outputs invalid:implausible"] += 1
                elif codes[j] == 0 and dyn[j][3]:
                    has.append((c, j))
        else:
            has = [(c, j) for j, c in enumerate(self.corner_names) if codes[j] == 0 and dyn[j][3]]
        return V, SG, VALID, has, floor.tolist()

    # -- estimator honesty (consider term, model-gap monitor): post-processing of the buffers ------
    #: the force margins the consider term widens, and the force each is the margin of
    _MARGIN_OF = {"actuator_margin": "actuator_force", "tension_margin": "see_force"}
    #: the row entries flagged invalid while a corner's model is inconsistent
    _DEGRADED = ("phi", "actuator_offset", *FORCE_QUANTITIES, *MARGINS)
    _row_at = {q: k for k, q in enumerate(F.ROW)}
    _MR_ACT = RATE_CORRECTED.index("actuator_force")

    def _honesty(self, t: float, V: np.ndarray, SG: np.ndarray, VALID: np.ndarray) -> None:
        """The learned member rate's correction (:class:`.member_rate.LiveMemberRate`: values
        and one-sigma values; the actuator margin with the force; the corner degraded while the
        linear member does not fit), the consider term added to the one-sigma values (force
        margins re-checked against their uncertainty limit), and a corner whose monitor reports
        the model inconsistent degraded: phi, the offset, the forces and the margins flagged
        invalid. Plain floats and precomputed buffer positions (:meth:`_honesty_layout`): it runs
        at every message."""
        limit = self.settings.margins.max_force_sigma
        hypot = math.hypot
        for j, c in self._honest_corners:
            th, mr_at, act, margin, cons_at, marg_at, degraded = self._hpos[j]
            theta = float(V[th])
            finite = theta == theta and abs(theta) != math.inf
            mr = self._member_rate.get(c)
            if mr is not None:
                pipe = self._pipeline_list[j]
                mr.update(t, pipe.estimator.actuator, pipe.released)
                if finite:
                    dv, ds, misfit = mr.correction(theta)
                    f_old = float(V[act])
                    for k, a, b in zip(mr_at, dv, ds):
                        V[k] = float(V[k]) + a
                        SG[k] = hypot(float(SG[k]), b)
                    # rating - |F|: the actuator margin moves with the force
                    V[margin] = float(V[margin]) + abs(f_old) - abs(float(V[act]))
                    SG[margin] = sg = hypot(float(SG[margin]), ds[self._MR_ACT])
                    if sg > limit:
                        VALID[margin] = False
                    if misfit:
                        for k in degraded:
                            VALID[k] = False
            table = self._consider[c] if self._consider is not None else None
            if table is not None and finite:
                row = interp_row(*self._consider_rows[j], theta)
                for k, x in zip(cons_at, row):
                    SG[k] = hypot(float(SG[k]), x)
                for k, i in marg_at:
                    SG[k] = sg = hypot(float(SG[k]), row[i])
                    if sg > limit:
                        VALID[k] = False
            mon = self._pipeline_list[j].monitor
            if mon is not None and not mon.consistent:
                for k in degraded:
                    VALID[k] = False

    def _honesty_layout(self) -> None:
        """Per corner the buffer positions :meth:`_honesty` writes, as Python ints."""
        at = self._row_at
        out = []
        for j in range(len(self.corner_names)):
            d = [int(x) for x in self._dest[j]]
            out.append((d[at["theta"]], [d[at[q]] for q in RATE_CORRECTED], d[at["actuator_force"]],
                        d[at["actuator_margin"]], [d[at[q]] for q in CONSIDER_OUTPUTS],
                        [(d[at[name]], CONSIDER_OUTPUTS.index(q)) for name, q in self._MARGIN_OF.items()],
                        [d[at[q]] for q in self._DEGRADED]))
        self._hpos = out
        #: the corners with something to do (a learned rate, a consider table or a monitor)
        mon = self.settings.pipeline.monitor is not None
        self._honest_corners = [(j, c) for j, c in enumerate(self.corner_names)
                                if c in self._member_rate or mon
                                or (self._consider is not None and self._consider.get(c) is not None)]

    def _consistency_entries(self, frame: Frame, stamp_ns: int) -> None:
        """``c/model_consistency`` on the regime topic: the monitor's largest standardised
        statistic (value), valid once its window holds enough samples and the data are fresh."""
        for c in self.corner_names:
            mon = self.pipelines[c].monitor
            enc = mon.streams["encoder"]
            frame.names.append(f"{c}/model_consistency")
            frame.values.append(float(mon.value()))
            frame.sigmas.append(0.0)
            frame.valid.append(bool(enc._n >= mon.settings.min_samples and not self._stale(c, stamp_ns)))

    def _vehicle_frame(self, frame: Frame, stamp_ns: int, thetas: dict[str, float]) -> None:
        att_ok = (self._attitude is not None and self._attitude_stamp is not None
                  and (stamp_ns - self._attitude_stamp) * 1e-9 <= self.settings.imu_timeout)
        value, ok = float("nan"), False
        if att_ok and len(thetas) >= 3:
            g, total_mass = self._rover_g_mass
            value = self.vehicle_geometry.tipover_margin(thetas, *self._attitude, g, total_mass)  # type: ignore[misc]
            ok = math.isfinite(value)
        att_ok = bool(att_ok)
        nc = len(self._pipeline_list)
        frame.names.extend(self._vehicle_names)
        frame.values.append(value)
        frame.values.extend([p.model.params.load_share for p in self._pipeline_list])
        frame.sigmas.append(self.settings.imu_sigma if ok else float("nan"))
        frame.sigmas.extend([0.0] * nc)
        frame.valid.append(ok)
        frame.valid.extend([att_ok] * nc)

    def _update_load_shares(self) -> None:
        """Attitude-dependent load share of each corner (rebuilds a corner model if it moved)."""
        if self._attitude is None or len(self.corner_names) < 3:
            return
        thetas = {}
        for c, pipe in zip(self.corner_names, self._pipeline_list):
            est = pipe.estimator
            thetas[c] = float(est.ufilter.x[0]) if est.initialised else self._theta_mid[c]
        r = self._rover
        shares = self.vehicle_geometry.load_shares(thetas, *self._attitude, r.g)
        total = r.total_mass
        for c, share in shares.items():
            # the wheel's share of the whole weight, less its own unsprung and swingarm mass
            sprung = (share * total - r.unsprung_mass - r.swingarm_mass) / r.sprung_mass
            sprung = min(max(sprung, 0.02), 0.98)          # np.clip (NaN passes)
            pipe = self.pipelines[c]
            if abs(sprung - pipe.model.params.load_share) > self.settings.load_share_update:
                pipe.set_model(CornerModel(pipe.model.params.replace(load_share=sprung)))
                self.counts["load share updated"] += 1

    def health(self, stamp_ns: int) -> dict[str, dict[str, str]]:
        """Per-corner status for ``/diagnostics``: level (OK/WARN/ERROR), message, counts."""
        out = {}
        for c in self.corner_names:
            pipe = self.pipelines[c]
            stale = self._stale(c, stamp_ns)
            counts = {**{f"pipeline {k}": str(v) for k, v in pipe.counts.items()},
                      **{f"filter {k}": str(v) for k, v in pipe.estimator.ufilter.counts.items()}}
            level = "ERROR" if stale else ("OK" if pipe.estimator.initialised else "WARN")
            msg = stale or ("estimating" if pipe.estimator.initialised else "waiting for data")
            for ch, det in pipe.stuck.items():
                if det.episodes:
                    counts[f"{ch} stuck episodes"] = str(det.episodes)
                if det.stuck_for > 0.0:
                    counts[f"{ch} stuck for [s]"] = f"{det.stuck_for:.2f}"
                    level = "ERROR" if level == "ERROR" else "WARN"
                    msg = f"{msg}; {ch} stuck (same value for {det.stuck_for:.2f} s)"
            mr = self._member_rate.get(c)
            if mr is not None:
                u_, su, misfit = mr.rate.state()
                counts.update({"member rate k0/k - 1": f"{u_:.4f}", "member rate sigma": f"{su:.4f}",
                               "member rate points": str(mr.rate.points),
                               "member rate misfit": str(misfit).lower()})
                if mr.dropped or mr.no_encoder or mr.rate.rejected:
                    counts["member rate samples dropped"] = str(mr.dropped + mr.no_encoder + mr.rate.rejected)
                if misfit and not stale:
                    level = "ERROR"
                    msg = f"{msg}; the member is not the linear spring the filter runs: phi, forces and margins invalid"
            mon = pipe.monitor
            if mon is not None:
                counts.update({f"model {k}": f"{v:.2f}" for k, v in mon.statistic().items()})
                counts["model consistency"] = mon.status
                counts["model inconsistency alarms"] = str(mon.alarms)
                if not stale and mon.level > 0:
                    level = max(level, mon.status, key=("OK", "WARN", "ERROR").index)
                    msg = f"{msg}; {mon.message()}" + ("" if mon.consistent else ": phi, forces and margins invalid")
            out[c] = {"level": level, "message": msg, **counts}
        out["vehicle"] = {"level": "OK", "message": "", **{k: str(v) for k, v in self.counts.items()},
                          **self.ledger.flat()}
        return out
