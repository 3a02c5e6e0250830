"""Test helper processes around the live node (real rclpy, Fast DDS).

    python test/ros/ros_peer.py publish BAG [--speed X]                        # inputs of a bag, paced by log time
    python test/ros/ros_peer.py record OUT.json --expect N [--timeout S]        # the node's outputs
    python test/ros/ros_peer.py live OUT.json --seconds S                      # 100 Hz, four corners, stamped now

The caller sets ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST in the environment,
so parallel runs never hear each other. ``publish`` sends the bag's CDR bytes as they are
(rclpy publishes serialised messages), so the node sees exactly the replay's input.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from vertex_suspension.ros import messages as M  # noqa: E402

RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def msg_classes():
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import Imu, JointState
    return {M.JOINT_STATE: JointState, M.WRENCH_STAMPED: WrenchStamped, M.IMU: Imu}


def wait_for_subscribers(node: Node, pubs, timeout: float = 20.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if all(p.get_subscription_count() > 0 for p in pubs):
            return
        rclpy.spin_once(node, timeout_sec=0.05)
    raise SystemExit("no subscriber appeared")


def publish(args) -> int:
    from vertex_suspension.ros import bags

    rclpy.init()
    node = Node("test_bag_publisher")
    classes = msg_classes()
    inputs = M.input_topics()
    pubs = {t: node.create_publisher(classes[mt], t, RELIABLE) for t, mt in inputs.items()}
    wait_for_subscribers(node, list(pubs.values()))
    time.sleep(1.0)
    n = 0
    t_start = time.monotonic()
    log0 = None
    for bm in bags.read_messages([args.bag], topics=list(inputs)):
        # paced by log time (the bag's own timing, times --speed): bursts would overflow the
        # node's best-effort queues, as they would on the rover
        log0 = bm.log_ns if log0 is None else log0
        due = t_start + (bm.log_ns - log0) * 1e-9 / args.speed
        now = time.monotonic()
        if due > now:
            time.sleep(due - now)
        pubs[bm.topic].publish(bm.raw)
        n += 1
    time.sleep(0.5)
    print(json.dumps({"published": n}))
    node.destroy_node()
    rclpy.shutdown()
    return 0


def lockstep(args) -> int:
    """Publish a bag's inputs one swingarm step at a time, waiting for that step's outputs.

    The executor of the node takes ready messages of different topics in subscription order,
    not in arrival order, so a node that falls behind could see a later IMU message before an
    earlier swingarm one. Waiting for each step's outputs makes the sequence the node sees the
    bag's, whatever the load on the machine: the test of live against replay needs exactly that.
    """
    from sensor_msgs.msg import JointState

    from vertex_suspension.ros import bags

    rclpy.init()
    node = Node("test_lockstep")
    classes = msg_classes()
    inputs = M.input_topics()
    pubs = {t: node.create_publisher(classes[mt], t, RELIABLE) for t, mt in inputs.items()}
    got: dict[str, list] = {k: [] for k in M.OUTPUT_TOPICS}
    seen: dict[int, int] = {}

    def cb(topic):
        def f(msg):
            st, names, values, sigmas, valid = M.joint_state_fields(msg)
            got[topic].append({"stamp": st, "names": names, "values": values, "sigmas": sigmas, "valid": valid})
            seen[st] = seen.get(st, 0) + 1
        return f

    for k, topic in M.OUTPUT_TOPICS.items():
        node.create_subscription(JointState, topic, cb(k), RELIABLE)
    wait_for_subscribers(node, list(pubs.values()))
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:          # the node's output publishers matched as well
        rclpy.spin_once(node, timeout_sec=0.05)
    timeouts = 0
    n = 0
    for bm in bags.read_messages([args.bag], topics=list(inputs)):
        if bm.topic == M.SWINGARM_TOPIC:
            time.sleep(0.001)
            st = M.stamp_ns(bm.msg.header)
            pubs[bm.topic].publish(bm.raw)
            deadline = time.monotonic() + 5.0
            while seen.get(st, 0) < len(M.OUTPUT_TOPICS) and time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.01)
            timeouts += seen.get(st, 0) < len(M.OUTPUT_TOPICS)
        else:
            pubs[bm.topic].publish(bm.raw)
            time.sleep(0.001)       # a run of inputs without a swingarm message (a dropout) must
                                    # not overflow the node's best-effort queues
        n += 1
    t_end = time.monotonic() + 0.3
    while time.monotonic() < t_end:
        rclpy.spin_once(node, timeout_sec=0.05)
    Path(args.out).write_text(json.dumps({"outputs": got, "published": n, "timeouts": timeouts}))
    node.destroy_node()
    rclpy.shutdown()
    return 0


def record(args) -> int:
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = Node("test_recorder")
    got: dict[str, list] = {k: [] for k in M.OUTPUT_TOPICS}
    diags: list = []

    def cb(topic):
        def f(msg):
            st, names, values, sigmas, valid = M.joint_state_fields(msg)
            got[topic].append({"stamp": st, "recv_ns": time.time_ns(), "names": names, "values": values,
                               "sigmas": sigmas, "valid": valid})
        return f

    for k, topic in M.OUTPUT_TOPICS.items():
        node.create_subscription(JointState, topic, cb(k), RELIABLE)

    def dcb(msg):
        diags.append({s.name: {kv.key: kv.value for kv in s.values} | {"_message": s.message} for s in msg.status})
    node.create_subscription(DiagnosticArray, M.DIAGNOSTICS_TOPIC, dcb, RELIABLE)
    Path(args.out + ".ready").write_text("ready")
    t_end = time.monotonic() + args.timeout
    quiet_since = None
    while time.monotonic() < t_end:
        rclpy.spin_once(node, timeout_sec=0.05)
        if args.expect and all(len(v) >= args.expect for v in got.values()):
            if quiet_since is None:
                quiet_since = time.monotonic()
            if time.monotonic() - quiet_since > 0.5:
                break
    Path(args.out).write_text(json.dumps({"outputs": got, "diagnostics": diags[-3:]}, allow_nan=True))
    node.destroy_node()
    rclpy.shutdown()
    return 0


def live(args) -> int:
    """Four corners at 100 Hz, stamped with the current time: the latency test's publisher."""
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import Imu, JointState

    from vertex_suspension.model.dynamics import CornerModel
    from vertex_suspension.model.params import CORNER_NAMES, load_config
    from vertex_suspension.sim.synthetic import SensorModel, record as record_corner, sweep_scenario

    cfg = load_config()
    n = int(args.seconds * 100)
    recs = {}
    for i, c in enumerate(CORNER_NAMES):
        m = CornerModel(cfg.corner(c))
        recs[c] = record_corner(m, sweep_scenario(m, cycles=1, period=max(args.seconds, 2.0)),
                                SensorModel(glitches=False), seed=i)
    rclpy.init()
    node = Node("test_live_publisher")
    sensor = rclpy.qos.qos_profile_sensor_data
    p_sw = node.create_publisher(JointState, M.SWINGARM_TOPIC, sensor)
    p_act = node.create_publisher(JointState, M.ACTUATOR_TOPIC, sensor)
    p_lc = node.create_publisher(WrenchStamped, M.load_cell_topic("fr"), sensor)
    p_imu = node.create_publisher(Imu, M.IMU_TOPIC, sensor)
    wait_for_subscribers(node, [p_sw, p_act, p_lc, p_imu])
    time.sleep(1.0)
    names = list(CORNER_NAMES)
    sent = []
    t_next = time.monotonic()
    for k in range(n):
        now = time.monotonic()
        if t_next > now:
            time.sleep(t_next - now)
        t_next += 0.01
        st = time.time_ns()
        sec, nsec = divmod(st, 1_000_000_000)
        a = JointState()
        a.header.stamp.sec, a.header.stamp.nanosec = sec, nsec
        a.name = names
        a.position = [float(recs[c].actuator_d[k]) for c in names]
        a.velocity = [float(recs[c].actuator_velocity[k]) for c in names]
        p_act.publish(a)
        w = WrenchStamped()
        w.header.stamp = a.header.stamp
        w.wrench.force.x = float(recs["fr"].load_cell_force[k])
        p_lc.publish(w)
        imu = Imu()
        imu.header.stamp = a.header.stamp
        imu.orientation.w = 1.0
        p_imu.publish(imu)
        s = JointState()
        s.header.stamp = a.header.stamp
        s.name = names
        s.position = [float(recs[c].encoder_theta[k]) for c in names]
        p_sw.publish(s)
        sent.append(st)
    time.sleep(0.5)
    Path(args.out).write_text(json.dumps({"sent": sent, "t_first": sent[0], "t_last": sent[-1]}))
    node.destroy_node()
    rclpy.shutdown()
    return 0


def burst(args) -> int:
    """Four corners at ``--rate`` Hz for ``--seconds`` (actuator and swingarm, sensor-data QoS),
    then a few messages at 10 Hz (so a loss at the end of the burst shows as a sequence gap),
    then the node's last /diagnostics: written with the counts sent."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from vertex_suspension.model.kinematics import Geometry
    from vertex_suspension.model.params import CORNER_NAMES, load_config

    cfg = load_config()
    names = list(CORNER_NAMES)
    theta = 0.26
    d = [float(Geometry.from_params(cfg.corner(c)).actuator_length(theta, 0.0)[0]) for c in names]
    rclpy.init()
    node = Node("test_burst_publisher")
    sensor = rclpy.qos.qos_profile_sensor_data
    p_sw = node.create_publisher(JointState, M.SWINGARM_TOPIC, sensor)
    p_act = node.create_publisher(JointState, M.ACTUATOR_TOPIC, sensor)
    diags: list = []
    node.create_subscription(DiagnosticArray, M.DIAGNOSTICS_TOPIC,
                             lambda m: diags.append({s.name: {kv.key: kv.value for kv in s.values}
                                                     for s in m.status}), RELIABLE)
    wait_for_subscribers(node, [p_sw, p_act], timeout=90.0)
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:
        rclpy.spin_once(node, timeout_sec=0.05)
    sent = 0
    st = time.time_ns()
    period = 1.0 / args.rate
    n = int(args.seconds * args.rate)
    t_next = time.monotonic()

    def one(stamp: int) -> None:
        a = JointState()
        a.header.stamp.sec, a.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        a.name = names
        a.position = d
        p_act.publish(a)
        s = JointState()
        s.header.stamp = a.header.stamp
        s.name = names
        s.position = [theta + 1e-4 * math.sin(stamp * 1e-9)] * len(names)
        p_sw.publish(s)

    for k in range(n):
        now = time.monotonic()
        if t_next > now:
            time.sleep(t_next - now)
        t_next += period
        one(st + int(k * period * 1e9))
        sent += 1
    for k in range(5):
        time.sleep(0.1)
        one(st + int((n + k) * period * 1e9) + (k + 1) * 100_000_000)
        sent += 1
    t_end = time.monotonic() + args.settle
    while time.monotonic() < t_end:
        rclpy.spin_once(node, timeout_sec=0.05)
    vehicle = [x["vertex_suspension: vehicle"] for x in diags if "vertex_suspension: vehicle" in x]
    Path(args.out).write_text(json.dumps({"sent": {"swingarm": sent, "actuator": sent},
                                          "vehicle": vehicle[-1] if vehicle else {}}))
    node.destroy_node()
    rclpy.shutdown()
    return 0


def main() -> int:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("publish")
    a.add_argument("bag")
    a.add_argument("--speed", type=float, default=1.0, help="times real time")
    a.set_defaults(fn=publish)
    b = sub.add_parser("record")
    b.add_argument("out")
    b.add_argument("--expect", type=int, default=0)
    b.add_argument("--timeout", type=float, default=60.0)
    b.set_defaults(fn=record)
    d = sub.add_parser("lockstep")
    d.add_argument("bag")
    d.add_argument("out")
    d.set_defaults(fn=lockstep)
    c = sub.add_parser("live")
    c.add_argument("out")
    c.add_argument("--seconds", type=float, default=10.0)
    c.set_defaults(fn=live)
    e = sub.add_parser("burst")
    e.add_argument("out")
    e.add_argument("--seconds", type=float, default=3.0)
    e.add_argument("--rate", type=float, default=1000.0)
    e.add_argument("--settle", type=float, default=3.0, help="s to wait for the last diagnostics")
    e.set_defaults(fn=burst)
    args = ap.parse_args()
    return args.fn(args)


if __name__ == "__main__":
    sys.exit(main())
