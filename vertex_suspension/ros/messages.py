"""ROS message <-> estimator conversion, shared by the live node and the offline replay.

No rclpy here. Messages are duck-typed: an rclpy message and a message deserialised by
``rosbags`` have the same field names (``header.stamp.sec``, ``name``, ``position``,
``wrench.force.x``, ``orientation.x`` ...), so :class:`MessageAdapter`'s callbacks are called
with either, and hand the fields to one :class:`~.estimation.vehicle_estimator.VehicleEstimator`.
The node's subscription callbacks *are* these methods, and the replay calls the same methods
with the bag's messages, so both run one code path.

Output layout (``docs/node_replay.md`` has the table): every output is a ``sensor_msgs/JointState``
stamped with the measurement time of the swingarm message that produced it, with
``name = "<corner>/<quantity>"`` (or ``vehicle/...``), ``position`` = value (SI),
``velocity`` = one-sigma, ``effort`` = validity (1.0 valid, 0.0 invalid). Health goes to
``/diagnostics`` (``diagnostic_msgs/DiagnosticArray``), one status per corner plus the vehicle.

Message classes are passed in a :class:`MessageTypes` (the node builds one from the rclpy
classes, :func:`vertex_suspension.ros.bags.rosbags_types` from the rosbags typestore), so building
an output message is the same function for the live topic and for the output bag.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping, Sequence

from ..estimation.vehicle_estimator import Frame, VehicleEstimator
from ..interfaces import (ACTUATOR_TOPIC, CORNER_NAMES, DIAGNOSTIC_ARRAY, DIAGNOSTICS_TOPIC, IMU, IMU_TOPIC,  # noqa: F401
                          JOINT_STATE, LOAD_CELL_PREFIX, OUTPUT_NAMESPACE, OUTPUT_TOPICS, RESET_SERVICE,
                          SWINGARM_TOPIC, TOPICS, TRUTH_TOPICS, WRENCH_STAMPED, MessageTypes, StampError,
                          input_topics, load_cell_topic, split_ns, stamp_ns)

# -- inputs ---------------------------------------------------------------------------------------
class MessageAdapter:
    """The input callbacks of the node and the replay, around one VehicleEstimator.

    Each callback converts a message's fields and calls the estimator; the swingarm callback
    returns the frames to publish. A message the conversion cannot read (a broken stamp, a
    field of the wrong kind) is counted under ``<stream>:rejected:<reason>`` in the estimator's
    counts, like the estimator's own rejections; an exception inside the estimator is counted
    (``<stream>:rejected:internal error (<type>)``) and the estimator reset, so no message can
    stop the node.
    """

    def __init__(self, estimator: VehicleEstimator):
        self.estimator = estimator

    @property
    def counts(self) -> Counter[str]:
        return self.estimator.counts

    def _guard(self, stream: str, fn: Callable[[], Any], default: Any) -> Any:
        # the message's one outcome in the estimator's ledger: the estimator records it; a
        # message that fails before or inside the estimator gets the failure as its outcome
        led = self.estimator.ledger
        received, decided = led.received[stream], led.decided(stream)
        why = ""
        try:
            return fn()
        except StampError:
            why = "invalid stamp"
        except (TypeError, AttributeError, OverflowError) as exc:
            why = f"malformed message ({type(exc).__name__})"
        except Exception as exc:  # noqa: BLE001 - the node must not die of one message
            why = f"internal error ({type(exc).__name__})"
            self.estimator.reset(why)
            led = self.estimator.ledger
        finally:
            if why:
                self.counts[f"{stream}:rejected:{why}"] += 1
                if led.received[stream] == received:
                    led.receive(stream)
                if led.decided(stream) == decided:
                    led.decide(stream, f"rejected: {why}")
        return default

    def swingarm(self, msg: Any) -> list[Frame]:
        """``/vertex/swingarm/joint_states``: theta [rad], optional velocity [rad/s]."""
        return self._guard("swingarm", lambda: self.estimator.swingarm(
            stamp_ns(msg.header), list(msg.name), msg.position, msg.velocity), [])

    def actuator(self, msg: Any) -> None:
        """``/vertex/actuator/joint_states``: d [m], optional velocity [m/s] and effort [N]."""
        self._guard("actuator", lambda: self.estimator.actuator(
            stamp_ns(msg.header), list(msg.name), msg.position, msg.velocity, msg.effort), None)

    def load_cell(self, corner: str, msg: Any) -> None:
        """``/vertex/load_cell/<corner>``: ``wrench.force.x`` axial force [N], tension positive."""
        self._guard("load_cell", lambda: self.estimator.load_cell(
            corner, stamp_ns(msg.header), float(msg.wrench.force.x)), None)

    def imu(self, msg: Any) -> None:
        """``/vertex/imu``: chassis attitude quaternion."""
        def call() -> None:
            q = msg.orientation
            self.estimator.imu(stamp_ns(msg.header), float(q.x), float(q.y), float(q.z), float(q.w))
        self._guard("imu", call, None)

    def dispatch(self, topic: str, msg: Any) -> list[Frame]:
        """Route a message by its input topic; frames where a swingarm message produced them."""
        if topic == SWINGARM_TOPIC:
            return self.swingarm(msg)
        if topic == ACTUATOR_TOPIC:
            self.actuator(msg)
        elif topic.startswith(LOAD_CELL_PREFIX):
            self.load_cell(topic[len(LOAD_CELL_PREFIX):], msg)
        elif topic == IMU_TOPIC:
            self.imu(msg)
        return []


# -- outputs --------------------------------------------------------------------------------------
LEVELS = {"OK": 0, "WARN": 1, "ERROR": 2, "STALE": 3}


def frame_fields(frame: Frame) -> dict[str, Any]:
    """The JointState field values of a frame (lists of Python floats)."""
    return {"name": list(frame.names), "position": [float(v) for v in frame.values],
            "velocity": [float(s) for s in frame.sigmas],
            "effort": [1.0 if v else 0.0 for v in frame.valid]}


def header(types: MessageTypes, ns: int, frame_id: str = "") -> Any:
    sec, nsec = split_ns(ns)
    return types.Header(stamp=types.Time(sec=sec, nanosec=nsec), frame_id=frame_id)


def joint_state(types: MessageTypes, frame: Frame) -> Any:
    f = frame_fields(frame)
    return types.JointState(header=header(types, frame.stamp_ns), name=f["name"],
                            position=types.array(f["position"]), velocity=types.array(f["velocity"]),
                            effort=types.array(f["effort"]))


def truth_frame(topic: str, stamp: int, names: Sequence[str], values: Sequence[float]) -> Frame:
    """A ground-truth frame in the output layout: sigma 0, valid."""
    return Frame(topic, int(stamp), list(names), [float(v) for v in values], [0.0] * len(names),
                 [True] * len(names))


def diagnostic_statuses(health: Mapping[str, Mapping[str, str]]) -> list[dict[str, Any]]:
    """``VehicleEstimator.health()`` as status dicts: name, level, message, hardware_id, values."""
    out = []
    for part, info in health.items():
        values = [(k, str(v)) for k, v in info.items() if k not in ("level", "message")]
        out.append({"name": f"vertex_suspension: {part}", "hardware_id": f"vertex/{part}",
                    "level": LEVELS.get(str(info.get("level", "OK")), 0),
                    "message": str(info.get("message", "")), "values": values})
    return out


def diagnostic_array(types: MessageTypes, ns: int, health: Mapping[str, Mapping[str, str]]) -> Any:
    status = [types.DiagnosticStatus(level=types.level(s["level"]), name=s["name"], message=s["message"],
                                     hardware_id=s["hardware_id"],
                                     values=[types.KeyValue(key=k, value=v) for k, v in s["values"]])
              for s in diagnostic_statuses(health)]
    return types.DiagnosticArray(header=header(types, ns), status=status)


def joint_state_fields(msg: Any) -> tuple[int, list[str], list[float], list[float], list[bool]]:
    """Read an output JointState back: stamp, names, values, sigmas, valid."""
    return (stamp_ns(msg.header), list(msg.name), _floats(msg.position), _floats(msg.velocity),
            [e >= 0.5 for e in _floats(msg.effort)])


def _floats(a: Any) -> list[float]:
    """``[float(v) for v in a]`` (a float64 array's ``tolist`` gives the same floats, faster)."""
    if getattr(a, "dtype", None) == "float64" and getattr(a, "ndim", 0) == 1:
        return a.tolist()
    return [float(v) for v in a]


def finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


# -- the leveling controller's rule (example consumer) ---------------------------------------------
#: smallest acceptable value of each margin before the leveling controller holds [SI]
DEFAULT_LEVELING_THRESHOLDS = {"sag_margin": 0.0, "actuator_margin": 500.0, "tension_margin": 500.0,
                               "travel_margin_low": 0.02, "travel_margin_high": 0.02}


def leveling_decision(names: Sequence[str], values: Sequence[float], valid: Sequence[bool],
                      thresholds: Mapping[str, float] = DEFAULT_LEVELING_THRESHOLDS,
                      corners: Iterable[str] = CORNER_NAMES) -> tuple[bool, list[str]]:
    """Act only on valid margins: hold when a needed margin is invalid, missing or below its
    threshold. ``sag_margin`` is not defined on a load-cell corner (always invalid there) and is
    judged only where it is finite. Returns (hold, reasons)."""
    got = {n: (float(v), bool(ok)) for n, v, ok in zip(names, values, valid)}
    reasons = []
    for c in corners:
        for q, lim in thresholds.items():
            name = f"{c}/{q}"
            if name not in got:
                reasons.append(f"{name} missing")
                continue
            v, ok = got[name]
            if q == "sag_margin" and not math.isfinite(v) and not ok:
                continue            # load cell fitted: no sag margin on this corner
            if not ok:
                reasons.append(f"{name} invalid")
            elif v < lim:
                reasons.append(f"{name} {v:.4g} below {lim:.4g}")
    return bool(reasons), reasons
