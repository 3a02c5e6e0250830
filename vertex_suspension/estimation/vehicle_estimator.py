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
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from ..model.dynamics import CornerModel
from ..interfaces import CORNER_NAMES, FORCE_QUANTITIES, STATE_QUANTITIES, TOPICS
from ..model.params import VertexConfig
from .corner import OUTPUTS
from .margins import MARGINS, MarginSettings, corner_margins
from .pipeline import CornerPipeline, PipelineSettings
from .vehicle import VehicleGeometry



_N_EST, _N_FORCE, _N_MARGIN = len(STATE_QUANTITIES), len(FORCE_QUANTITIES), len(MARGINS)
_PER_CORNER = _N_EST + _N_FORCE + _N_MARGIN + 1


def _corner_reference(est, t: float, ok: bool, j: int, nc: int, V: np.ndarray, SG: np.ndarray,
                      VALID: np.ndarray, settings: MarginSettings) -> bool:
    """Corner j's entries of the frame buffers by the numpy reference: ``predicted(t)``,
    ``_estimate`` and ``corner_margins`` on that one prediction. False: no estimate."""
    pred = est.predicted(t)
    if pred is None:
        return False
    e = est._estimate(t, *pred)
    e0, f0 = _N_EST * j, _N_EST * nc + _N_FORCE * j
    m0, r0 = (_N_EST + _N_FORCE) * nc + _N_MARGIN * j, (_N_EST + _N_FORCE + _N_MARGIN) * nc + j
    for base, qs in ((e0, STATE_QUANTITIES), (f0, FORCE_QUANTITIES)):
        for k, q in enumerate(qs):
            V[base + k], SG[base + k], VALID[base + k] = e.values[q], e.sigmas[q], ok
    V[r0], VALID[r0] = float(e.regime), ok
    m = corner_margins(est, t, settings, pred=pred)
    if m is not None:
        for k, q in enumerate(MARGINS):
            V[m0 + k], SG[m0 + k], VALID[m0 + k] = m.values[q], m.sigmas[q], ok and m.valid[q]
    return True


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
    pipeline: PipelineSettings = field(default_factory=PipelineSettings)
    margins: MarginSettings = field(default_factory=MarginSettings)
    stale_timeout: float = 0.25          #: s without encoder or actuator data: margins invalid
    time_jump: float = 0.5               #: s backwards: reset (smaller: rejected as out of order)
    imu_sigma: float = np.radians(0.3)   #: attitude uncertainty used for the tip-over margin
    imu_timeout: float = 0.5             #: s
    load_share_update: float = 0.02      #: rebuild a corner model when its share moves this much


class VehicleEstimator:
    def __init__(self, config: VertexConfig, settings: VehicleSettings | None = None,
                 corners: Sequence[str] | None = None):
        self.config = config
        self.settings = settings or VehicleSettings()
        self.corner_names = [c for c in (corners or CORNER_NAMES) if c in config.corners]
        self.counts: Counter[str] = Counter()
        self.resets: list[str] = []
        self._known = frozenset(self.corner_names)
        self._build()

    # -- lifecycle -------------------------------------------------------------------------------
    def _build(self) -> None:
        s = self.settings
        self.pipelines = {c: CornerPipeline(CornerModel(self.config.corner(c)), s.pipeline)
                          for c in self.corner_names}
        self._epoch: int | None = None
        self._last_stamp: dict[str, int] = {}
        self._last_data = {c: {"encoder": None, "actuator": None} for c in self.corner_names}
        self._attitude: tuple[float, float] | None = None
        self._attitude_stamp: int | None = None
        self._layout()

    def _layout(self) -> None:
        """The constant parts of the frames: names, buffer spans, margin limits."""
        cs = self.corner_names
        nc = len(cs)
        self._names = {"estimates": [f"{c}/{q}" for c in cs for q in STATE_QUANTITIES],
                       "forces": [f"{c}/{q}" for c in cs for q in FORCE_QUANTITIES],
                       "margins": [f"{c}/{q}" for c in cs for q in MARGINS],
                       "regime": [f"{c}/regime" for c in cs]}
        ends = np.cumsum([0, _N_EST * nc, _N_FORCE * nc, _N_MARGIN * nc, nc])
        self._spans = [(int(ends[k]), int(ends[k + 1])) for k in range(4)]
        self._sg_template = np.full(_PER_CORNER * nc, np.nan)
        self._sg_template[self._spans[3][0]:] = 0.0          # the regime's sigma is 0
        self._mset_of = None                                   # margin limits, from settings.margins
        #: the corners' constant vehicle geometry (tip-over margin, load shares)
        self.vehicle_geometry = VehicleGeometry({c: self.config.corner(c) for c in cs})
        self._vehicle_names = ["vehicle/tipover_margin"] + [f"vehicle/load_share/{c}" for c in cs]
        self._theta_mid = {c: float(np.mean(self.config.corner(c).rover.swingarm_range)) for c in cs}

    def reset(self, reason: str = "requested") -> None:
        self.counts[f"reset:{reason}"] += 1
        self.resets.append(reason)
        self._build()

    def _t(self, stamp_ns: int) -> float:
        if self._epoch is None:
            self._epoch = int(stamp_ns)
        return (int(stamp_ns) - self._epoch) * 1e-9

    def _admit(self, stream: str, stamp_ns: int) -> bool:
        """Order check per stream; a large backwards jump resets the estimator."""
        last = self._last_stamp.get(stream)
        if last is not None and stamp_ns <= last:
            if (last - stamp_ns) * 1e-9 > self.settings.time_jump:
                self.reset("time jumped backwards")
                self._last_stamp[stream] = stamp_ns
                return True
            self.counts[f"{stream}:rejected:stamp out of order"] += 1
            return False
        self._last_stamp[stream] = stamp_ns
        return True

    def _corner_arrays(self, stream: str, names: Sequence[str], *arrays: Sequence[float] | None
                       ) -> list[tuple[str, tuple[float | None, ...]]] | None:
        n = len(names)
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
    def actuator(self, stamp_ns: int, names: Sequence[str], positions: Sequence[float],
                 velocities: Sequence[float] | None = None, efforts: Sequence[float] | None = None) -> None:
        if not self._admit("actuator", stamp_ns):
            return
        rows = self._corner_arrays("actuator", names, positions, velocities, efforts)
        if rows is None:
            return
        t = self._t(stamp_ns)
        for c, (d, v, _) in rows:
            self.pipelines[c].push_actuator(t, d, v)
            self._last_data[c]["actuator"] = stamp_ns
            self.counts["actuator:used"] += 1

    def load_cell(self, corner: str, stamp_ns: int, force: float) -> None:
        if corner not in self.pipelines:
            self.counts["load_cell:rejected:unknown name"] += 1
            return
        if not self._admit(f"load_cell/{corner}", stamp_ns):
            return
        if not np.isfinite(force):
            self.counts["load_cell:rejected:non-finite"] += 1
            return
        self.pipelines[corner].push_load_cell(self._t(stamp_ns), float(force))
        self.counts["load_cell:received"] += 1

    def imu(self, stamp_ns: int, qx: float, qy: float, qz: float, qw: float) -> None:
        if not self._admit("imu", stamp_ns):
            return
        try:
            self._attitude = self.vehicle_geometry.roll_pitch(qx, qy, qz, qw)
        except ValueError:
            self.counts["imu:rejected:invalid quaternion"] += 1
            return
        self._attitude_stamp = stamp_ns
        self.counts["imu:used"] += 1
        self._update_load_shares()

    def swingarm(self, stamp_ns: int, names: Sequence[str], positions: Sequence[float],
                 velocities: Sequence[float] | None = None) -> list[Frame]:
        """An encoder message: filter each corner, return the frames stamped ``stamp_ns``."""
        if not self._admit("swingarm", stamp_ns):
            return []
        rows = self._corner_arrays("swingarm", names, positions, velocities)
        if rows is None:
            return []
        t = self._t(stamp_ns)
        for c, (theta, v) in rows:
            self.pipelines[c].push_encoder(t, theta, v, estimates=False)
            self._last_data[c]["encoder"] = stamp_ns
            self.counts["swingarm:used"] += 1
        return self.frames(stamp_ns)

    # -- outputs ----------------------------------------------------------------------------------
    def _stale(self, c: str, stamp_ns: int) -> str:
        for stream in ("encoder", "actuator"):
            last = self._last_data[c][stream]
            if last is None:
                return f"no {stream} data yet"
            age = (stamp_ns - last) * 1e-9
            if age > self.settings.stale_timeout:
                return f"{stream} data stale for {age:.2f} s"
        return ""

    def frames(self, stamp_ns: int) -> list[Frame]:
        """The output frames at ``stamp_ns`` (every corner; invalid where it cannot say).

        The values, one-sigma values and validity flags of the corner topics are filled into
        three flat buffers (topic by topic: estimates, forces, margins, regime; corner by corner
        inside each), by the compiled :meth:`~.corner.CornerEstimator.nowcast_into` or, where
        that does not serve, by the numpy reference (:func:`_corner_reference`); the frames'
        lists are slices of those buffers."""
        t = self._t(stamp_ns)
        nc = len(self.corner_names)
        V = np.full(_PER_CORNER * nc, np.nan)
        SG = self._sg_template.copy()
        VALID = np.zeros(_PER_CORNER * nc, np.bool_)
        ms = self.settings.margins
        if self._mset_of is not ms:
            self._mset = np.array([ms.max_theta_sigma, ms.max_force_sigma, ms.max_moment_sigma], float)
            self._mset_of = ms
        mset = self._mset
        has = []
        for j, c in enumerate(self.corner_names):
            est = self.pipelines[c].estimator
            ok = not self._stale(c, stamp_ns)
            # one prediction to t serves the nowcast and the margins
            if not (est.initialised and est.t is not None and t >= est.t):
                continue
            got = est.nowcast_into(t, ok, j, nc, V, SG, VALID, ms.strap_tension_rating, mset)
            if got is None:
                got = _corner_reference(est, t, ok, j, nc, V, SG, VALID, ms)
            if got and ok:
                has.append((c, j))
        vals, sigs, valid = V.tolist(), SG.tolist(), VALID.tolist()
        thetas = {c: vals[_N_EST * j] for c, j in has}
        out = []
        for topic, (a, b) in zip(TOPICS, self._spans):
            out.append(Frame(topic, stamp_ns, list(self._names[topic]), vals[a:b], sigs[a:b], valid[a:b]))
        veh = Frame("vehicle", stamp_ns, [], [], [], [])
        self._vehicle_frame(veh, stamp_ns, thetas)
        out.append(veh)
        return out

    def _vehicle_frame(self, frame: Frame, stamp_ns: int, thetas: dict[str, float]) -> None:
        att_ok = (self._attitude is not None and self._attitude_stamp is not None
                  and (stamp_ns - self._attitude_stamp) * 1e-9 <= self.settings.imu_timeout)
        value, ok = float("nan"), False
        if att_ok and len(thetas) >= 3:
            r0 = self.config.corner(self.corner_names[0]).rover
            value = self.vehicle_geometry.tipover_margin(thetas, *self._attitude, r0.g, r0.total_mass)  # type: ignore[misc]
            ok = True
        att_ok = bool(att_ok)
        frame.names.extend(self._vehicle_names)
        frame.values.append(value)
        frame.values.extend([self.pipelines[c].model.params.load_share for c in self.corner_names])
        frame.sigmas.append(self.settings.imu_sigma if ok else float("nan"))
        frame.sigmas.extend([0.0] * len(self.corner_names))
        frame.valid.append(ok)
        frame.valid.extend([att_ok] * len(self.corner_names))

    def _update_load_shares(self) -> None:
        """Attitude-dependent load share of each corner (rebuilds a corner model if it moved)."""
        if self._attitude is None or len(self.corner_names) < 3:
            return
        thetas = {}
        for c in self.corner_names:
            est = self.pipelines[c].estimator
            thetas[c] = float(est.ufilter.x[0]) if est.initialised else self._theta_mid[c]
        r = self.config.corner(self.corner_names[0]).rover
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
            out[c] = {"level": level, "message": msg, **counts}
        out["vehicle"] = {"level": "OK", "message": "", **{k: str(v) for k, v in self.counts.items()}}
        return out
