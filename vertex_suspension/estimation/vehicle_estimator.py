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

from collections import Counter
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from ..dynamics import CornerModel
from ..params import CORNER_NAMES, VertexConfig
from .corner import OUTPUTS
from .margins import MARGINS, MarginSettings, corner_margins
from .pipeline import CornerPipeline, PipelineSettings
from .vehicle import centre_of_mass, contact_point, force_angle, gravity_in_body, load_shares, roll_pitch_from_quaternion

STATE_QUANTITIES = ("theta", "theta_dot", "phi", "phi_dot", "tau", "actuator_offset")
FORCE_QUANTITIES = ("see_force", "go_force", "actuator_force", "wheel_load")
TOPICS = ("estimates", "forces", "margins", "regime", "vehicle")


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
        out = []
        for i, name in enumerate(names):
            if name not in self.pipelines:
                self.counts[f"{stream}:rejected:unknown name"] += 1
                continue
            vals = tuple(None if (a is None or len(a) == 0) else float(a[i]) for a in arrays)
            if any(v is not None and not np.isfinite(v) for v in vals):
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
            self._attitude = roll_pitch_from_quaternion(qx, qy, qz, qw)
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
        """The output frames at ``stamp_ns`` (every corner; invalid where it cannot say)."""
        t = self._t(stamp_ns)
        f = {k: Frame(k, stamp_ns, [], [], [], []) for k in TOPICS}
        thetas: dict[str, float] = {}
        for c in self.corner_names:
            est = self.pipelines[c].estimator
            stale = self._stale(c, stamp_ns)
            # one prediction to t serves the nowcast and the margins
            pred = est.predicted(t) if est.initialised and est.t is not None and t >= est.t else None
            e = est._estimate(t, *pred) if pred is not None else None
            ok = e is not None and not stale
            for topic, qs in (("estimates", STATE_QUANTITIES), ("forces", FORCE_QUANTITIES)):
                for q in qs:
                    f[topic].names.append(f"{c}/{q}")
                    f[topic].values.append(e.values[q] if e else float("nan"))
                    f[topic].sigmas.append(e.sigmas[q] if e else float("nan"))
                    f[topic].valid.append(bool(ok))
            f["regime"].names.append(f"{c}/regime")
            f["regime"].values.append(float(e.regime) if e else float("nan"))
            f["regime"].sigmas.append(0.0)
            f["regime"].valid.append(bool(ok))
            m = corner_margins(est, t, self.settings.margins, pred=pred) if e is not None else None
            for q in MARGINS:
                f["margins"].names.append(f"{c}/{q}")
                f["margins"].values.append(m.values[q] if m else float("nan"))
                f["margins"].sigmas.append(m.sigmas[q] if m else float("nan"))
                f["margins"].valid.append(bool(ok and m is not None and m.valid[q]))
            if ok and e is not None:
                thetas[c] = e.values["theta"]
        self._vehicle_frame(f["vehicle"], stamp_ns, thetas)
        return [f[k] for k in TOPICS]

    def _vehicle_frame(self, frame: Frame, stamp_ns: int, thetas: dict[str, float]) -> None:
        att_ok = (self._attitude is not None and self._attitude_stamp is not None
                  and (stamp_ns - self._attitude_stamp) * 1e-9 <= self.settings.imu_timeout)
        value, ok = float("nan"), False
        if att_ok and len(thetas) >= 3:
            p0 = self.config.corner(self.corner_names[0])
            contacts = {c: contact_point(self.config.corner(c), c, th) for c, th in thetas.items()}
            g = gravity_in_body(*self._attitude, p0.rover.g)  # type: ignore[misc]
            tip = force_angle(contacts, centre_of_mass(p0), g * p0.rover.total_mass)
            value, ok = tip.margin, True
        frame.names.append("vehicle/tipover_margin")
        frame.values.append(value)
        frame.sigmas.append(self.settings.imu_sigma if ok else float("nan"))
        frame.valid.append(ok)
        for c in self.corner_names:
            frame.names.append(f"vehicle/load_share/{c}")
            frame.values.append(self.pipelines[c].model.params.load_share)
            frame.sigmas.append(0.0)
            frame.valid.append(bool(att_ok))

    def _update_load_shares(self) -> None:
        """Attitude-dependent load share of each corner (rebuilds a corner model if it moved)."""
        if self._attitude is None or len(self.corner_names) < 3:
            return
        thetas = {}
        for c in self.corner_names:
            est = self.pipelines[c].estimator
            thetas[c] = float(est.ufilter.x[0]) if est.initialised else float(np.mean(self.config.corner(c).rover.swingarm_range))
        p0 = self.config.corner(self.corner_names[0])
        contacts = {c: contact_point(self.config.corner(c), c, th) for c, th in thetas.items()}
        shares = load_shares(contacts, centre_of_mass(p0), gravity_in_body(*self._attitude, p0.rover.g))
        r = p0.rover
        total = r.total_mass
        for c, share in shares.items():
            # the wheel's share of the whole weight, less its own unsprung and swingarm mass
            sprung = (share * total - r.unsprung_mass - r.swingarm_mass) / r.sprung_mass
            sprung = float(np.clip(sprung, 0.02, 0.98))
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
