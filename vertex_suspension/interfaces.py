"""The bottom layer: names every other layer agrees on. Imports nothing of this package.

* topic names and message type names of the node's and the replay's inputs and outputs;
* the corner names and the quantity names of the output frames;
* stamp helpers: time is integer nanoseconds at the edges (``builtin_interfaces/Time``) and
  float seconds inside the estimator; the conversion lives here.
* :class:`MessageTypes`, the message classes an output is built with (rclpy's or the rosbags
  typestore's), so that the I/O layer builds one message the same way for a topic and a bag.

SI units on every topic (REP-103).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

#: the four corners, front right / front left / rear right / rear left
CORNER_NAMES = ("fr", "fl", "rr", "rl")

# -- output quantities -----------------------------------------------------------------------------
#: per-corner state outputs (``<corner>/<quantity>`` on the estimates topic) [rad, rad/s, N m, m]
STATE_QUANTITIES = ("theta", "theta_dot", "phi", "phi_dot", "tau", "actuator_offset")
#: per-corner member forces on the forces topic [N]
FORCE_QUANTITIES = ("see_force", "go_force", "actuator_force", "wheel_load")
#: the output groups, one topic each under :data:`OUTPUT_NAMESPACE`
TOPICS = ("estimates", "forces", "margins", "regime", "vehicle")

# -- topics -----------------------------------------------------------------------------------------
SWINGARM_TOPIC = "/vertex/swingarm/joint_states"
ACTUATOR_TOPIC = "/vertex/actuator/joint_states"
LOAD_CELL_PREFIX = "/vertex/load_cell/"
IMU_TOPIC = "/vertex/imu"
OUTPUT_NAMESPACE = "/vertex/suspension"
OUTPUT_TOPICS: dict[str, str] = {k: f"{OUTPUT_NAMESPACE}/{k}" for k in TOPICS}
DIAGNOSTICS_TOPIC = "/diagnostics"
RESET_SERVICE = f"{OUTPUT_NAMESPACE}/reset"
#: SYNTHETIC truth recorded by the simulator beside the inputs (never on a rover)
TRUTH_TOPICS: dict[str, str] = {"estimates": "/vertex/truth/estimates", "forces": "/vertex/truth/forces"}

# -- message type names -----------------------------------------------------------------------------
JOINT_STATE = "sensor_msgs/msg/JointState"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
IMU = "sensor_msgs/msg/Imu"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"


def load_cell_topic(corner: str) -> str:
    """The load-cell input topic of ``corner``."""
    return f"{LOAD_CELL_PREFIX}{corner}"


def input_topics(corners: Iterable[str] = CORNER_NAMES) -> dict[str, str]:
    """Input topic -> message type name."""
    out = {SWINGARM_TOPIC: JOINT_STATE, ACTUATOR_TOPIC: JOINT_STATE, IMU_TOPIC: IMU}
    out.update({load_cell_topic(c): WRENCH_STAMPED for c in corners})
    return out


# -- stamps -----------------------------------------------------------------------------------------
NS_PER_S = 1_000_000_000


class StampError(ValueError):
    """A header stamp that is not a time (nanosec outside [0, 1e9), negative seconds)."""


def stamp_ns(header: Any) -> int:
    """Integer nanoseconds of ``header.stamp`` (``builtin_interfaces/Time``)."""
    st = header.stamp
    sec, nsec = int(st.sec), int(st.nanosec)
    if not 0 <= nsec < NS_PER_S or sec < 0:
        raise StampError(f"invalid stamp {sec} s {nsec} ns")
    return sec * NS_PER_S + nsec


def split_ns(ns: int) -> tuple[int, int]:
    """(sec, nanosec) of integer nanoseconds."""
    return int(ns) // NS_PER_S, int(ns) % NS_PER_S


def ns_to_s(ns: int) -> float:
    """Float seconds of integer nanoseconds (the one conversion into the estimator's time)."""
    return int(ns) * 1e-9


def s_to_ns(t: float) -> int:
    """Integer nanoseconds of float seconds, rounded to the nearest nanosecond."""
    return int(round(float(t) * NS_PER_S))


# -- message classes --------------------------------------------------------------------------------
@dataclass(frozen=True)
class MessageTypes:
    """The message classes to build outputs with (rclpy's or the rosbags typestore's)."""

    JointState: Any
    Header: Any
    Time: Any
    DiagnosticArray: Any
    DiagnosticStatus: Any
    KeyValue: Any
    array: Callable[[Sequence[float]], Any]     #: float64[] field value
    level: Callable[[int], Any]                 #: ``byte`` field value (bytes in rclpy, int in rosbags)
