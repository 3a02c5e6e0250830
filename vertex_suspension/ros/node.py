"""The live rclpy nodes: the suspension estimator and an example leveling-controller consumer.

This is the only module of the package that imports rclpy. Everything the estimator node does
with a message is :class:`~vertex_suspension.ros.messages.MessageAdapter`'s (shared with the offline
replay); this module adds the ROS plumbing:

* parameters from :data:`~vertex_suspension.ros.node_params.PARAMETERS`, declared with descriptors
  (unit in the description, ranges), loadable from ``config/estimator.yaml``, every change
  checked in the on-set callback (a refusal carries the reason); an accepted change rebuilds
  and resets the estimator;
* subscriptions with the sensor-data QoS (best effort), outputs reliable;
* a staleness watchdog: when every swingarm message stops, it publishes the outputs at the
  extrapolated data time, invalid once the data are older than ``stale_timeout`` (a corner whose
  encoder or actuator alone stops turns invalid in the next swingarm message already), and
  ``/diagnostics`` says which stream is stale and for how long; valid again when data return;
* ``/vertex/suspension/reset`` (``std_srvs/Trigger``), and the estimator's own reset on stamps that
  jump backwards (a looping bag, sim time);
* malformed messages counted by reason in ``/diagnostics``; no message can stop the node.

Console scripts: ``suspension_node`` / ``vertex-suspension-node`` and ``leveling_example``
(``ros2 run vertex_suspension suspension_node --ros-args --params-file config/estimator.yaml``).
"""
from __future__ import annotations

import math
import signal
import sys
import threading
import time
from collections import deque
from typing import Any, Sequence

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from builtin_interfaces.msg import Time
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Header, String
from std_srvs.srv import Trigger

from . import messages as M
from . import node_params as P
from .warmup import warm_up
from ..estimation.vehicle_estimator import Frame

RCLPY_TYPES = M.MessageTypes(JointState=JointState, Header=Header, Time=Time, DiagnosticArray=DiagnosticArray,
                             DiagnosticStatus=DiagnosticStatus, KeyValue=KeyValue, array=lambda v: v,
                             level=lambda n: bytes([int(n)]))


def reliable(depth: int) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _descriptor(p: P.Param) -> ParameterDescriptor:
    d = ParameterDescriptor(name=p.name, description=f"{p.description} [{p.unit}]", read_only=not p.runtime)
    if p.kind == "double" and p.lo is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(p.lo), to_value=float(p.hi), step=0.0)]
    elif p.kind == "int" and p.lo is not None:
        d.integer_range = [IntegerRange(from_value=int(p.lo), to_value=int(p.hi), step=1)]
    if p.name == "corners":
        d.additional_constraints = "a non-empty subset of fr, fl, rr, rl"
    return d


class SuspensionNode(Node):
    """The estimator on live topics (see the module docstring)."""

    def __init__(self, **kwargs: Any):
        super().__init__(P.NODE_NAME, **kwargs)
        for p in P.PARAMETERS:
            self.declare_parameter(p.name, p.default, _descriptor(p))
        values = {p.name: self.get_parameter(p.name).value for p in P.PARAMETERS}
        values["corners"] = list(values["corners"])
        reason = P.check(values)
        if reason:
            self.get_logger().error(f"parameters refused at start ({reason}); using the defaults")
            values = P.defaults()
        self._values = values
        self.estimator = P.make_estimator(values)
        self.adapter = M.MessageAdapter(self.estimator)
        #: compiling the filter kernels (first start after installing, or an empty cache): the
        #: warm-up runs in a thread, /diagnostics and the reset service answer meanwhile, and the
        #: input subscriptions open when it is done (so no input waits behind the compiler)
        self.compiling = True
        self._warm_error = ""
        self._warm_started = time.monotonic()
        self._warm = threading.Thread(target=self._warm_up, args=(values,), daemon=True)
        self._seq: dict[str, int] = {}            # input topic -> last publication sequence number
        self.add_on_set_parameters_callback(self._on_set_parameters)
        depth = int(values["qos_depth"])
        self._pubs = {k: self.create_publisher(JointState, topic, reliable(depth))
                      for k, topic in M.OUTPUT_TOPICS.items()}
        self._diag_pub = self.create_publisher(DiagnosticArray, M.DIAGNOSTICS_TOPIC, reliable(depth))
        self._depth = depth
        self.create_service(Trigger, M.RESET_SERVICE, self._on_reset)
        self.latencies: deque[float] = deque(maxlen=1000)   # ms, stamp to publication
        self._last_stamp: int | None = None       # newest input stamp seen [ns]
        self._last_wall = 0                       # monotonic time it arrived [ns]
        self._last_publish_wall = 0
        self._stale_reported = False
        self._timers: list[Any] = []
        self._make_timers()
        self._warm_timer = self.create_timer(0.02, self._warm_done)
        self._warm.start()
        self._publish_diagnostics()

    # -- start: compiled kernels, then the inputs ------------------------------------------------
    def _warm_up(self, values: dict[str, Any]) -> None:
        try:
            warm_up(values, thorough=False)
        except Exception as exc:  # noqa: BLE001 - the node runs uncompiled-warm rather than not at all
            self._warm_error = f"{type(exc).__name__}: {exc}"

    def _warm_done(self) -> None:
        if self._warm.is_alive():
            return
        self.destroy_timer(self._warm_timer)
        self.compiling = False
        if self._warm_error:
            self.get_logger().error(f"warm-up of the compiled kernels failed ({self._warm_error})")
        self._open_inputs()
        self.get_logger().info(f"estimating corners {', '.join(self._values['corners'])}; outputs under "
                               f"{M.OUTPUT_NAMESPACE}, health on {M.DIAGNOSTICS_TOPIC} (kernels ready after "
                               f"{time.monotonic() - self._warm_started:.1f} s)")
        self._publish_diagnostics()

    def _open_inputs(self) -> None:
        # the sensor-data QoS (best effort, volatile, keep last), with the configured depth
        depth = self._depth
        sensor = QoSProfile(history=qos_profile_sensor_data.history, depth=depth,
                            reliability=qos_profile_sensor_data.reliability,
                            durability=qos_profile_sensor_data.durability)
        # created in this order so that, when several are ready at once, the swingarm message
        # (which produces the outputs) is handled after the other inputs of the same instant.
        # Each callback takes the message info: a gap in the publisher's sequence numbers is a
        # message lost before the node (a full queue in a burst, the transport), counted dropped.
        self.create_subscription(JointState, M.ACTUATOR_TOPIC,
                                 lambda msg, info: self._input(M.ACTUATOR_TOPIC, "actuator", info,
                                                               self.adapter.actuator, msg), sensor)
        for c in P.CORNER_NAMES:
            topic = M.load_cell_topic(c)
            self.create_subscription(WrenchStamped, topic,
                                     lambda msg, info, c=c, topic=topic: self._input(
                                         topic, "load_cell", info, lambda m: self.adapter.load_cell(c, m), msg),
                                     sensor)
        self.create_subscription(Imu, M.IMU_TOPIC,
                                 lambda msg, info: self._input(M.IMU_TOPIC, "imu", info, self.adapter.imu, msg),
                                 sensor)
        self.create_subscription(JointState, M.SWINGARM_TOPIC,
                                 lambda msg, info: self._input(M.SWINGARM_TOPIC, "swingarm", info,
                                                               self._on_swingarm, msg), sensor)

    def _input(self, topic: str, stream: str, info: Any, fn: Any, msg: Any) -> None:
        try:
            seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
            if seq is not None:
                last = self._seq.get(topic)
                if last is not None and seq > last + 1:
                    self.estimator.ledger.drop(stream, "lost before the node (publisher sequence gap)",
                                               seq - last - 1)
                elif last is not None and seq <= last:
                    self.estimator.counts[f"{stream}:sequence restarted (new or several publishers)"] += 1
                self._seq[topic] = seq
        except Exception:  # noqa: BLE001 - the count is best effort, the message is not
            pass
        fn(msg)

    # -- timers ------------------------------------------------------------------------------
    def _make_timers(self) -> None:
        for t in self._timers:
            self.destroy_timer(t)
        self._timers = [self.create_timer(float(self._values["watchdog_period"]), self._watchdog),
                        self.create_timer(float(self._values["diagnostics_period"]), self._publish_diagnostics)]

    def _data_now(self) -> int | None:
        """The data clock now: the newest input stamp plus the time since it arrived."""
        if self._last_stamp is None:
            return None
        return self._last_stamp + (time.monotonic_ns() - self._last_wall)

    def _watchdog(self) -> None:
        try:
            if self._last_stamp is None:
                return
            now = time.monotonic_ns()
            timeout_ns = int(float(self._values["stale_timeout"]) * 1e9)
            if now - self._last_publish_wall < timeout_ns:
                return
            stamp = self._data_now()
            assert stamp is not None
            stamp = max(stamp, self._last_stamp + timeout_ns + 1)   # past the timeout, by construction
            gap = (stamp - self._last_stamp) * 1e-9
            # past the filter's prediction horizon there is nothing to predict: all invalid
            frames = self.estimator.frames(stamp) if gap <= 1.0 else self._invalid(stamp)
            self._publish(frames)
            self._last_publish_wall = now
            if not self._stale_reported:
                self._stale_reported = True
                self.estimator.counts["watchdog: all swingarm data stopped"] += 1
                self._publish_diagnostics()
        except Exception as exc:  # noqa: BLE001 - the node stays up
            self.estimator.counts[f"watchdog:error ({type(exc).__name__})"] += 1

    def _invalid(self, stamp: int) -> list[Frame]:
        out = []
        for f in self.estimator.frames(self._last_stamp or stamp):
            n = len(f.names)
            out.append(Frame(f.topic, stamp, f.names, [math.nan] * n, [math.nan] * n, [False] * n))
        return out

    # -- inputs and outputs ------------------------------------------------------------------
    def _seen(self, msg: Any) -> None:
        # the data clock follows admitted stamps only (a stray stamp an hour off moves nothing)
        st = self.estimator.data_clock
        if st is None or st == self._last_stamp:
            return
        self._last_stamp = st
        self._last_wall = time.monotonic_ns()

    def _on_swingarm(self, msg: JointState) -> None:
        frames = self.adapter.swingarm(msg)
        self._seen(msg)
        if frames:
            self._publish(frames)
            # latency from the measurement stamp to the last output's publication (system clock)
            self.latencies.append((time.time_ns() - frames[0].stamp_ns) * 1e-6)
            self._last_publish_wall = time.monotonic_ns()
            self._stale_reported = False

    def _publish(self, frames: Sequence[Frame]) -> None:
        for f in frames:
            self._pubs[f.topic].publish(M.joint_state(RCLPY_TYPES, f))

    def _publish_diagnostics(self) -> None:
        try:
            stamp = self._data_now()
            if stamp is None:
                stamp = self.get_clock().now().nanoseconds
            health = self.estimator.health(stamp)
            if self.compiling:
                waited = f"{time.monotonic() - self._warm_started:.1f}"
                for part in health.values():
                    part["level"] = "WARN"
                    part["message"] = f"compiling the filter kernels ({waited} s so far); inputs open when done"
                health["vehicle"]["compiling"] = "true"
            if self.latencies:
                lat = sorted(self.latencies)
                health["vehicle"]["latency stamp to publication, median [ms]"] = f"{lat[len(lat) // 2]:.3f}"
                health["vehicle"]["latency stamp to publication, max [ms]"] = f"{lat[-1]:.3f}"
                health["vehicle"]["latency samples"] = str(len(lat))
            self._diag_pub.publish(M.diagnostic_array(RCLPY_TYPES, stamp, health))
        except Exception as exc:  # noqa: BLE001
            self.estimator.counts[f"diagnostics:error ({type(exc).__name__})"] += 1

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.estimator.reset("service")
        response.success = True
        response.message = "estimator reset; the corners re-initialise from the next samples"
        self.get_logger().info("reset by service")
        self._publish_diagnostics()
        return response

    # -- parameters --------------------------------------------------------------------------
    def _on_set_parameters(self, params: Sequence[Any]) -> SetParametersResult:
        new = dict(self._values)
        for p in params:
            if p.name not in P.BY_NAME:
                return SetParametersResult(successful=False, reason=f"{p.name}: unknown parameter")
            new[p.name] = list(p.value) if p.name == "corners" else p.value
        reason = P.check(new)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        try:
            estimator = P.make_estimator(new)
        except Exception as exc:  # noqa: BLE001
            return SetParametersResult(successful=False, reason=f"cannot build the estimator: {exc}")
        estimator.counts.update(self.estimator.counts)
        estimator.ledger = self.estimator.ledger
        estimator.counts["reset:parameters changed"] += 1
        timers = any(new[k] != self._values[k] for k in ("watchdog_period", "diagnostics_period"))
        self._values = new
        self.estimator = estimator
        self.adapter.estimator = estimator
        if timers:
            self._make_timers()
        return SetParametersResult(successful=True)


class LevelingConsumer(Node):
    """Example leveling-controller consumer: acts on valid margins only.

    Subscribes ``/vertex/suspension/margins``; publishes ``/vertex/leveling/hold`` (``std_msgs/Bool``,
    True = hold the leveling motion) and ``/vertex/leveling/reason`` (``std_msgs/String``) for each
    margins message, and logs when the decision changes. It holds when any margin it needs is
    invalid, missing, or below its threshold (parameters ``<margin>_min``, SI).
    """

    def __init__(self, **kwargs: Any):
        super().__init__("leveling_example", **kwargs)
        self.thresholds = {}
        for q, v in M.DEFAULT_LEVELING_THRESHOLDS.items():
            self.declare_parameter(f"{q}_min", float(v), ParameterDescriptor(
                description=f"hold below this {q} [SI: N m, N or rad]"))
            self.thresholds[q] = float(self.get_parameter(f"{q}_min").value)
        self.declare_parameter("corners", list(P.CORNER_NAMES))
        self.corners = list(self.get_parameter("corners").value)
        self.hold_pub = self.create_publisher(Bool, "/vertex/leveling/hold", reliable(10))
        self.reason_pub = self.create_publisher(String, "/vertex/leveling/reason", reliable(10))
        self.create_subscription(JointState, M.OUTPUT_TOPICS["margins"], self._on_margins, reliable(10))
        self.hold: bool | None = None
        self.decisions = 0

    def _on_margins(self, msg: JointState) -> None:
        _, names, values, _, valid = M.joint_state_fields(msg)
        hold, reasons = M.leveling_decision(names, values, valid, self.thresholds, self.corners)
        self.decisions += 1
        self.hold_pub.publish(Bool(data=hold))
        self.reason_pub.publish(String(data="; ".join(reasons) if hold else "ok"))
        if hold != self.hold:
            if hold:
                self.get_logger().warn(f"HOLD leveling: {'; '.join(reasons[:4])}")
            else:
                self.get_logger().info("margins valid and above thresholds: leveling may move")
            self.hold = hold


def _spin(node_cls: type, args: Sequence[str] | None) -> int:
    """Run a node until SIGINT or SIGTERM; exit 0 without a traceback.

    rclpy's own signal handlers shut the context down from inside the handler, which can
    land while the executor is taking a message (a traceback from ``take_message``). Here the
    handlers only set a flag; the loop sees it within 0.1 s and shuts down in order."""
    stop = threading.Event()

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    node = executor = None
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        if not stop.is_set():
            node = node_cls()
            executor = SingleThreadedExecutor()
            executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            try:
                executor.spin_once(timeout_sec=0.1)
            except (KeyboardInterrupt, ExternalShutdownException):
                break
            except Exception as exc:  # noqa: BLE001 - a failing callback is logged, the node goes on
                if stop.is_set():
                    break
                print(f"{node_cls.__name__}: callback failed ({type(exc).__name__}: {exc})", file=sys.stderr)
    except KeyboardInterrupt:
        pass
    finally:
        for s, h in old.items():
            signal.signal(s, signal.SIG_IGN)
        for step in (lambda: executor.shutdown(timeout_sec=1.0) if executor else None,
                     lambda: node.destroy_node() if node else None,
                     lambda: rclpy.shutdown() if rclpy.ok() else None):
            try:
                step()
            except Exception:  # noqa: BLE001 - shutting down: nothing left to protect
                pass
    return 0


def main(args: Sequence[str] | None = None) -> int:
    """``suspension_node``: the estimator node."""
    return _spin(SuspensionNode, args if args is not None else sys.argv)


def leveling_main(args: Sequence[str] | None = None) -> int:
    """``leveling_example``: the example consumer of the margins."""
    return _spin(LevelingConsumer, args if args is not None else sys.argv)


if __name__ == "__main__":
    sys.exit(main())
