"""The live node under stress, real rclpy and Fast DDS (own ROS_DOMAIN_ID, localhost only):
a 1 kHz burst on four corners loses nothing silently, SIGINT and SIGTERM end it cleanly in 20
of 20 runs, and while its kernels compile it says so in /diagnostics.

The inputs are SYNTHETIC (a corner at rest, or the rest recordings of the corner model)."""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PEER = ROOT / "test" / "ros" / "ros_peer.py"

rclpy = pytest.importorskip("rclpy")


def _env(offset: int, **extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(1 + (os.getpid() * 7 + offset) % 200 + 20), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1", **extra)
    return env


def _node(env: dict[str, str], log: Path, *ros_args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "vertex_suspension.ros.node", "--ros-args",
           "--params-file", str(ROOT / "config" / "estimator.yaml"), *ros_args]
    return subprocess.Popen(cmd, env=env, cwd=ROOT, stdout=log.open("w"), stderr=subprocess.STDOUT)


def _wait_log(log: Path, text: str, timeout: float) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if log.exists() and text in log.read_text(errors="replace"):
            return True
        time.sleep(0.05)
    return False


def _end(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_burst_at_1khz_four_corners_loses_nothing_silently(tmp_path):
    """3 s at 1 kHz (10x the nominal rate): every swingarm and actuator message sent is either
    received by the estimator (and given an outcome) or counted dropped with its reason."""
    env = _env(1)
    node = _node(env, tmp_path / "node.log", "-p", "diagnostics_period:=0.2")
    out = tmp_path / "burst.json"
    try:
        r = subprocess.run([sys.executable, str(PEER), "burst", str(out), "--seconds", "3", "--rate", "1000"],
                           env=env, capture_output=True, text=True, timeout=240)
        assert r.returncode == 0, r.stderr
    finally:
        _end(node)
    d = json.loads(out.read_text())
    v = d["vehicle"]
    assert v, "no /diagnostics from the node"
    for stream in ("swingarm", "actuator"):
        received = int(v.get(f"messages {stream} received", 0))
        dropped = sum(int(x) for k, x in v.items() if k.startswith(f"messages {stream} dropped: "))
        decided = int(v.get(f"messages {stream} admitted", 0)) + int(v.get(f"messages {stream} reset", 0)) + \
            sum(int(x) for k, x in v.items() if k.startswith(f"messages {stream} rejected: "))
        print(f"\n{stream}: sent {d['sent'][stream]}, received {received}, dropped (counted) {dropped}")
        assert received + dropped == d["sent"][stream], (stream, received, dropped, d["sent"][stream])
        assert decided == received


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_shutdown_is_clean_every_time(tmp_path, sig):
    """10 runs per signal (20 in all; five nodes at a time), each while inputs arrive at 100 Hz,
    the signal at a random moment after the inputs opened: exit 0, no traceback."""
    env = _env(2 if sig == signal.SIGINT else 3)
    pub = subprocess.Popen([sys.executable, str(PEER), "live", str(tmp_path / "sent.json"), "--seconds", "600"],
                           env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rng = random.Random(7)
    results = []
    try:
        for wave in (range(0, 5), range(5, 10)):
            nodes = {run: _node(env, tmp_path / f"node{run}.log") for run in wave}
            try:
                for run, node in nodes.items():
                    log = tmp_path / f"node{run}.log"
                    assert _wait_log(log, "estimating corners", 120.0), log.read_text()
                    time.sleep(rng.uniform(0.0, 0.3))
                    node.send_signal(sig)
                for run, node in nodes.items():
                    results.append((run, node.wait(timeout=30), (tmp_path / f"node{run}.log").read_text(errors="replace")))
            finally:
                for node in nodes.values():
                    if node.poll() is None:
                        node.kill()
                        node.wait()
    finally:
        pub.kill()
        pub.wait()
    assert len(results) == 10
    for run, code, text in results:
        assert code == 0 and "Traceback" not in text, (run, code, text[-2000:])


def test_diagnostics_say_the_node_is_compiling(tmp_path):
    """With an empty kernel cache the node compiles at start; /diagnostics says so meanwhile."""
    env = _env(4, NUMBA_CACHE_DIR=str(tmp_path / "empty_cache"))
    log = tmp_path / "node.log"
    node = _node(env, log, "-p", "diagnostics_period:=0.2")
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.node import Node

    saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    os.environ.update(ROS_DOMAIN_ID=env["ROS_DOMAIN_ID"], ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        peer = Node("test_compiling_peer", context=ctx)
        got = []
        peer.create_subscription(DiagnosticArray, "/diagnostics",
                                 lambda m: got.append({s.name: (s.message, {kv.key: kv.value for kv in s.values})
                                                       for s in m.status}), 10)
        from rclpy.executors import SingleThreadedExecutor
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(peer)
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end and not got:
            ex.spin_once(timeout_sec=0.05)
        assert got, "no /diagnostics while compiling"
        msg, values = got[0]["vertex_suspension: vehicle"]
        assert "compiling" in msg and values.get("compiling") == "true"
        ex.shutdown()
        peer.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        _end(node)
    assert node.returncode == 0
