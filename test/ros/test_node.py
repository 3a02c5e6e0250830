"""The live node with real rclpy and Fast DDS: live equals replay, end to end at 100 Hz, and the
watchdog, reset, time-jump, malformed-message and parameter behaviours.

Every test that opens DDS participants runs them with its own ROS_DOMAIN_ID and
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, set in the environment before rclpy is initialised
(subprocesses, or the in-process peer's context), so parallel runs never hear each other.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
PEER = ROOT / "test" / "ros" / "ros_peer.py"

rclpy = pytest.importorskip("rclpy")


def _domain(offset: int) -> int:
    return 1 + (os.getpid() * 5 + offset) % 200


def ros_env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONPATH=str(ROOT),
               PYTHONUNBUFFERED="1")
    return env


def start_node(env: dict[str, str], tmp: Path, *ros_args: str) -> subprocess.Popen:
    log = (tmp / f"node_{env['ROS_DOMAIN_ID']}.log").open("w")
    cmd = [sys.executable, "-m", "vertex_suspension.ros.node", "--ros-args",
           "--params-file", str(ROOT / "config" / "estimator.yaml"), *ros_args]
    return subprocess.Popen(cmd, env=env, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(2)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    from vertex_suspension.sim import scenarios as S
    from vertex_suspension.ros import simulate as RS
    from vertex_suspension.model.params import load_config

    d = tmp_path_factory.mktemp("bag") / "small"
    run = S.run_impulse(load_config(), 3, t0=1.0, t_end=3.0)
    RS.write_run(run, d, {"synthetic": "true"})
    return d


# -- live equals replay ---------------------------------------------------------------------------
def test_live_node_equals_replay(small_bag, tmp_path):
    from vertex_suspension.ros import replay

    env = ros_env(_domain(1))
    node = start_node(env, tmp_path)
    try:
        out = tmp_path / "live.json"
        r = subprocess.run([sys.executable, str(PEER), "lockstep", str(small_bag), str(out)], env=env,
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
    finally:
        stop(node)
    live = json.loads(out.read_text())
    assert live["timeouts"] == 0
    got = {(k, m["stamp"]): m for k, v in live["outputs"].items() for m in v}
    res = replay.run_replay([small_bag], progress=False, keep_frames=True)
    assert len(res.frames) > 1500                   # 5 topics x about 370 swingarm messages
    worst = 0.0
    for f in res.frames:
        m = got.get((f.topic, f.stamp_ns))
        assert m is not None, f"live node did not publish {f.topic} at {f.stamp_ns}"
        assert m["names"] == f.names
        assert m["valid"] == list(f.valid)
        a = np.array(m["values"] + m["sigmas"], float)
        b = np.array(list(f.values) + list(f.sigmas), float)
        assert np.array_equal(np.isnan(a), np.isnan(b))
        ok = np.isfinite(b)
        if ok.any():
            worst = max(worst, float(np.max(np.abs(a[ok] - b[ok]) / np.maximum(1.0, np.abs(b[ok])))))
    assert worst <= 1e-9
    assert any(all(f.valid) for f in res.frames if f.topic == "estimates")  # not a comparison of NaNs


# -- end to end at 100 Hz -------------------------------------------------------------------------
def test_end_to_end_100hz_four_corners_latency(tmp_path, record_property):
    """A publisher process (four corners at 100 Hz, stamped now), the node and a subscriber
    process: every output arrives, at the input rate, and the median latency from the input stamp
    to publication is under 5 ms. The machine is shared: a run slowed by other jobs is measured
    once more (both figures are printed); the second must pass."""
    runs = []
    for attempt in range(2):
        runs.append(_end_to_end(tmp_path / f"run{attempt}", _domain(2 + 10 * attempt)))
        print(f"\nmedian latency: stamp to publication {runs[-1][0]:.2f} ms; stamp to arrival at the "
              f"subscriber {', '.join(f'{k} {v:.2f}' for k, v in runs[-1][1].items())} ms")
        if runs[-1][0] < 5.0:
            break
    record_property("latency_to_publication_median_ms", [r[0] for r in runs])
    record_property("latency_to_arrival_median_ms", [r[1] for r in runs])
    assert runs[-1][0] < 5.0


def _end_to_end(tmp_path, domain):
    tmp_path.mkdir()
    env = ros_env(domain)
    node = start_node(env, tmp_path)
    seconds = 6.0
    n = int(seconds * 100)
    out = tmp_path / "rec.json"
    sent = tmp_path / "sent.json"
    try:
        rec = subprocess.Popen([sys.executable, str(PEER), "record", str(out), "--expect", str(n),
                                "--timeout", "60"], env=env, cwd=ROOT)
        t_end = time.monotonic() + 30
        while not Path(str(out) + ".ready").exists() and time.monotonic() < t_end:
            time.sleep(0.1)
        pub = subprocess.run([sys.executable, str(PEER), "live", str(sent), "--seconds", str(seconds)], env=env,
                             capture_output=True, text=True, timeout=120)
        assert pub.returncode == 0, pub.stderr
        rec.wait(timeout=60)
    finally:
        stop(node)
    d = json.loads(out.read_text())
    stamps_sent = set(json.loads(sent.read_text())["sent"])
    medians = {}
    # The inputs use the sensor-data QoS (best effort, by design), so on a loaded machine an
    # input sample may be lost before the node sees it; the outputs are reliable. So: every
    # input the node processed gives all five outputs, and each of them arrives (the same
    # stamps on every topic), and at most 0.5 % of the inputs may be lost on the way in.
    stamp_sets = {topic: {m["stamp"] for m in msgs if m["stamp"] in stamps_sent}
                  for topic, msgs in d["outputs"].items()}
    first = next(iter(stamp_sets.values()))
    for topic, stamps in stamp_sets.items():
        assert stamps == first, f"{topic}: outputs of {len(stamps ^ first)} processed inputs did not arrive"
    assert len(first) >= n - 3, f"{len(first)} of {n} inputs gave outputs"
    for topic, msgs in d["outputs"].items():
        by_stamp = {m["stamp"]: m for m in msgs if m["stamp"] in stamps_sent}
        st = np.array(sorted(by_stamp))
        rate = (len(st) - 1) / ((st[-1] - st[0]) * 1e-9)
        assert 95.0 <= rate <= 105.0, rate                 # at the input rate
        lat = np.array([(by_stamp[s]["recv_ns"] - s) * 1e-6 for s in st])
        medians[topic] = float(np.median(lat))
    # the node's own measurement: stamp to publication of the last output of a step
    vehicle = [s for s in d["diagnostics"] if "vertex_suspension: vehicle" in s]
    pub_median = float(vehicle[-1]["vertex_suspension: vehicle"]["latency stamp to publication, median [ms]"])
    return pub_median, medians


# -- behaviours, one node, an in-process peer ----------------------------------------------------
class Peer:
    """Publishers of the inputs, subscribers of the outputs, the reset and parameter clients."""

    def __init__(self, domain: int):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rcl_interfaces.srv import SetParameters
        from rclpy.context import Context
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Imu, JointState
        from std_srvs.srv import Trigger

        from vertex_suspension.ros import messages as M

        self.saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
        os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = Node("test_peer", context=self.ctx)
        q = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.M = M
        self.JointState, self.WrenchStamped, self.Imu = JointState, WrenchStamped, Imu
        self.p_sw = self.node.create_publisher(JointState, M.SWINGARM_TOPIC, q)
        self.p_act = self.node.create_publisher(JointState, M.ACTUATOR_TOPIC, q)
        self.p_lc = self.node.create_publisher(WrenchStamped, M.load_cell_topic("fr"), q)
        self.p_imu = self.node.create_publisher(Imu, M.IMU_TOPIC, q)
        self.frames: list[tuple[str, tuple]] = []
        self.diags: list[dict] = []
        for k, topic in M.OUTPUT_TOPICS.items():
            self.node.create_subscription(JointState, topic,
                                          lambda m, k=k: self.frames.append((k, M.joint_state_fields(m))), q)
        self.node.create_subscription(
            DiagnosticArray, M.DIAGNOSTICS_TOPIC,
            lambda m: self.diags.append({s.name: {"level": s.level, "message": s.message,
                                                   **{kv.key: kv.value for kv in s.values}} for s in m.status}), q)
        self.reset = self.node.create_client(Trigger, M.RESET_SERVICE)
        self.params = self.node.create_client(SetParameters, "/vertex_suspension/set_parameters")
        self.Trigger, self.SetParameters = Trigger, SetParameters
        from vertex_suspension.model.dynamics import CornerModel
        from vertex_suspension.model.params import load_config
        from vertex_suspension.sim.synthetic import SensorModel, record, rest_scenario
        cfg = load_config()
        self.recs = {}
        for i, c in enumerate(("fr", "fl", "rr", "rl")):
            m = CornerModel(cfg.corner(c))
            self.recs[c] = record(m, rest_scenario(m, 12.0, duration=30.0), SensorModel(glitches=False), seed=i)
        self.k = 0
        self.stamp = 1_800_000_000 * 10**9

    def spin(self, seconds: float) -> None:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            self._spin_once(min(0.005, max(0.0, t_end - time.monotonic())))

    def _spin_once(self, timeout: float) -> None:
        from rclpy.executors import SingleThreadedExecutor
        if not hasattr(self, "_ex"):
            self._ex = SingleThreadedExecutor(context=self.ctx)
            self._ex.add_node(self.node)
        self._ex.spin_once(timeout_sec=timeout)

    def wait_for(self, cond, timeout: float = 10.0) -> bool:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if cond():
                return True
            self._spin_once(0.01)
        return cond()

    def header(self, msg, ns):
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(ns), 1_000_000_000)
        return msg

    def step(self, corners=("fr", "fl", "rr", "rl"), actuator=("fr", "fl", "rr", "rl"), swingarm=True):
        """One 10 ms step of every input, stamped self.stamp."""
        k, st = self.k, self.stamp
        names = list(actuator)
        if names:
            a = self.header(self.JointState(), st)
            a.name = names
            a.position = [float(self.recs[c].actuator_d[k]) for c in names]
            self.p_act.publish(a)
        w = self.header(self.WrenchStamped(), st)
        w.wrench.force.x = float(self.recs["fr"].load_cell_force[k])
        self.p_lc.publish(w)
        imu = self.header(self.Imu(), st)
        imu.orientation.w = 1.0
        self.p_imu.publish(imu)
        if swingarm and corners:
            s = self.header(self.JointState(), st)
            s.name = list(corners)
            s.position = [float(self.recs[c].encoder_theta[k]) for c in corners]
            time.sleep(0.0005)
            self.p_sw.publish(s)
        self.k += 1
        self.stamp += 10_000_000

    def run(self, seconds: float, **kw) -> None:
        t_next = time.monotonic()
        for _ in range(int(round(seconds * 100))):
            self.step(**kw)
            t_next += 0.01
            while time.monotonic() < t_next:
                self._spin_once(max(0.0, t_next - time.monotonic()))

    def last(self, topic: str):
        for k, f in reversed(self.frames):
            if k == topic:
                return f
        return None

    def margin_valid(self, name: str, frame=None) -> bool:
        f = frame or self.last("margins")
        return f is not None and f[4][f[1].index(name)]

    def vehicle_counts(self) -> dict:
        return self.diags[-1]["vertex_suspension: vehicle"] if self.diags else {}

    def close(self) -> None:
        if hasattr(self, "_ex"):
            self._ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)
        for k, v in self.saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    domain = _domain(3)
    tmp = tmp_path_factory.mktemp("node")
    node = start_node(ros_env(domain), tmp, "-p", "diagnostics_period:=0.2")
    peer = Peer(domain)
    try:
        assert peer.wait_for(lambda: peer.p_sw.get_subscription_count() > 0 and peer.reset.service_is_ready()
                             and peer.p_imu.get_subscription_count() > 0 and peer.p_act.get_subscription_count() > 0,
                             30.0), "node did not come up"
        peer.spin(0.5)
        peer.run(1.5)
        assert peer.wait_for(lambda: peer.margin_valid("fl/travel_margin_low"), 5.0)
        yield peer
    finally:
        peer.close()
        stop(node)
        assert node.returncode is not None


def test_watchdog_invalidates_a_silent_corner_and_all_corners(live):
    p = live
    timeout = 0.25
    # fl's actuator stops; every other stream goes on
    p.run(1.0, actuator=("fr", "rr", "rl"))
    f = p.last("margins")
    assert not p.margin_valid("fl/travel_margin_low", f) and not p.margin_valid("fl/actuator_margin", f)
    assert p.margin_valid("rr/travel_margin_low", f)
    # turned invalid within the timeout (plus one 10 ms step) after fl's last actuator sample
    stop_stamp = p.stamp - 100 * 10_000_000
    inval = [fr[0] for k, fr in p.frames if k == "margins" and fr[0] > stop_stamp
             and not fr[4][fr[1].index("fl/travel_margin_low")]]
    assert inval and (inval[0] - stop_stamp) * 1e-9 <= timeout + 0.011
    assert p.wait_for(lambda: "actuator data stale" in p.diags[-1]["vertex_suspension: fl"]["message"], 2.0)
    assert p.diags[-1]["vertex_suspension: fl"]["level"] == bytes([2])
    # back
    p.run(0.5)
    assert p.margin_valid("fl/travel_margin_low")
    # everything stops: the watchdog publishes invalid outputs at the extrapolated data time
    n0 = len(p.frames)
    last_stamp = p.stamp - 10_000_000
    t_stop = time.monotonic()
    assert p.wait_for(lambda: any(k == "margins" and f[0] > last_stamp for k, f in p.frames[n0:]), 2.0)
    waited = time.monotonic() - t_stop
    f = p.last("margins")
    assert f[0] > last_stamp and not any(f[4])
    assert waited <= timeout + 0.2
    assert p.wait_for(lambda: "stale" in p.diags[-1]["vertex_suspension: rr"]["message"], 2.0)
    # data return: valid again
    p.run(0.6)
    assert p.margin_valid("fl/travel_margin_low") and p.margin_valid("rr/travel_margin_low")
    assert p.wait_for(lambda: "estimating" in p.diags[-1]["vertex_suspension: rr"]["message"], 2.0)


def test_reset_service(live):
    p = live
    fut = p.reset.call_async(p.Trigger.Request())
    assert p.wait_for(fut.done, 5.0)
    assert fut.result().success
    n0 = len(p.frames)
    p.run(0.05)
    assert p.wait_for(lambda: len(p.frames) > n0, 2.0)
    first = next(f for k, f in p.frames[n0:] if k == "margins")
    assert not any(first[4])                       # re-initialising: nothing valid at once
    p.run(1.0)
    assert p.margin_valid("fl/travel_margin_low")
    assert p.wait_for(lambda: p.vehicle_counts().get("reset:service") == "1", 3.0)


def test_time_jump_backwards_resets_and_goes_on(live):
    p = live
    p.stamp -= 30 * 10**9                          # a looping bag
    n0 = len(p.frames)
    p.run(1.2)
    assert p.wait_for(lambda: p.vehicle_counts().get("reset:time jumped backwards") == "1", 3.0)
    new = [f for k, f in p.frames[n0:] if k == "margins"]
    assert len(new) >= 100
    assert p.margin_valid("fl/travel_margin_low", new[-1])


def test_malformed_messages_are_counted_and_the_node_lives(live):
    p = live
    JS = p.JointState
    bad = []
    m = p.header(JS(), p.stamp)
    m.name, m.position = ["fr", "fl", "rr", "rl"], [0.2, math.nan, 0.2, 0.2]
    bad.append((p.p_sw, m))
    m = p.header(JS(), p.stamp + 1000)
    m.name, m.position = ["fr", "fl", "rr", "rl"], [0.2, 0.2, 0.2]
    bad.append((p.p_sw, m))
    m = p.header(JS(), p.stamp + 2000)
    m.name, m.position = ["xx"], [0.2]
    bad.append((p.p_sw, m))
    m = p.header(JS(), p.stamp - 20_000_000)     # 20 ms back: out of order (not a jump)
    m.name, m.position = ["fr"], [0.2]
    bad.append((p.p_act, m))
    w = p.header(p.WrenchStamped(), p.stamp + 3000)
    w.wrench.force.x = math.inf
    bad.append((p.p_lc, w))
    i = p.header(p.Imu(), p.stamp + 4000)
    i.orientation.w = 0.0                         # zero quaternion (the default is the identity)
    bad.append((p.p_imu, i))
    m = JS()
    m.header.stamp.sec, m.header.stamp.nanosec = 1_800_000_100, 1_500_000_000   # not a time
    m.name, m.position = ["fr"], [0.2]
    bad.append((p.p_sw, m))
    for pub, msg in bad:
        pub.publish(msg)
        p.spin(0.01)
    p.stamp += 10_000_000
    p.run(0.5)
    assert p.margin_valid("fl/travel_margin_low")        # alive and estimating
    want = ["swingarm:rejected:non-finite", "swingarm:rejected:mismatched array lengths",
            "swingarm:rejected:unknown name", "actuator:rejected:stamp out of order",
            "load_cell:rejected:non-finite", "imu:rejected:invalid quaternion", "swingarm:rejected:invalid stamp"]
    assert p.wait_for(lambda: all(k in p.vehicle_counts() for k in want), 3.0), \
        [k for k in want if k not in p.vehicle_counts()]


def test_parameters_are_validated_with_a_reason(live):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue

    p = live

    def set_(name, value, kind):
        v = ParameterValue(type=kind)
        if kind == ParameterType.PARAMETER_DOUBLE:
            v.double_value = value
        else:
            v.string_array_value = value
        fut = p.params.call_async(p.SetParameters.Request(parameters=[Parameter(name=name, value=v)]))
        assert p.wait_for(fut.done, 5.0)
        return fut.result().results[0]

    D, SA = ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_STRING_ARRAY
    r = set_("stale_timeout", -1.0, D)
    assert not r.successful and r.reason
    r = set_("watchdog_period", 0.5, D)
    assert not r.successful and "stale_timeout" in r.reason
    r = set_("corners", ["fr", "zz"], SA)
    assert not r.successful and "zz" in r.reason
    r = set_("stale_timeout", 0.3, D)
    assert r.successful
    p.run(1.0)
    assert p.margin_valid("fl/travel_margin_low")
    assert p.wait_for(lambda: p.vehicle_counts().get("reset:parameters changed") == "1", 3.0)
