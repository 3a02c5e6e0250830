"""Message conversion shared by the node and the replay: the same calls with rclpy messages and
with rosbags-deserialised ones, the output layout, diagnostics and the leveling rule."""
from __future__ import annotations

import math

import numpy as np
import pytest

from vertex_suspension.ros import bags

from vertex_suspension.ros import messages as M
from vertex_suspension.estimation.vehicle_estimator import TOPICS, Frame, VehicleEstimator


def _rosbags_inputs(k: int, st: int):
    T = bags.typestore().types
    hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=st // 10**9, nanosec=st % 10**9),
                                   frame_id="")
    js = T["sensor_msgs/msg/JointState"]
    names = ["fr", "fl", "rr", "rl"]
    d = 0.5 + 1e-4 * k
    act = js(header=hdr, name=names, position=np.full(4, d), velocity=np.zeros(0), effort=np.zeros(0))
    sw = js(header=hdr, name=names, position=np.full(4, 0.25 + 1e-4 * k), velocity=np.zeros(0), effort=np.zeros(0))
    return act, sw


def _rclpy_copy(msg):
    from sensor_msgs.msg import JointState
    out = JointState()
    out.header.stamp.sec, out.header.stamp.nanosec = int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)
    out.name = list(msg.name)
    out.position = [float(x) for x in msg.position]
    return out


def test_rclpy_and_rosbags_messages_drive_the_estimator_identically(config):
    pytest.importorskip("sensor_msgs")
    a = M.MessageAdapter(VehicleEstimator(config))
    b = M.MessageAdapter(VehicleEstimator(config))
    out_a, out_b = [], []
    for k in range(40):
        st = 10**18 + k * 10**7
        act, sw = _rosbags_inputs(k, st)
        a.actuator(act)
        out_a += a.swingarm(sw)
        b.actuator(_rclpy_copy(act))
        out_b += b.swingarm(_rclpy_copy(sw))
    assert len(out_a) == len(out_b) == 40 * len(TOPICS)
    for fa, fb in zip(out_a, out_b):
        assert fa.names == fb.names and fa.valid == fb.valid and fa.stamp_ns == fb.stamp_ns
        np.testing.assert_array_equal(fa.values, fb.values)
    assert a.counts == b.counts
    assert a.counts["swingarm:used"] == 160


def test_output_layout_round_trip_and_diagnostics():
    f = Frame("margins", 1_700_000_000_123_456_789, ["fr/sag_margin", "fl/actuator_margin"], [math.nan, 2.5],
              [math.nan, 0.1], [False, True])
    for types in (bags.rosbags_types(),):
        msg = M.joint_state(types, f)
        raw = bags.typestore().serialize_cdr(msg, M.JOINT_STATE)
        back = bags.typestore().deserialize_cdr(raw, M.JOINT_STATE)
        st, names, values, sigmas, valid = M.joint_state_fields(back)
        assert st == f.stamp_ns and names == f.names and valid == [False, True]
        assert math.isnan(values[0]) and values[1] == 2.5 and sigmas[1] == 0.1
        assert list(back.effort) == [0.0, 1.0]         # effort carries the validity
    health = {"fr": {"level": "ERROR", "message": "encoder data stale for 0.30 s", "filter accepted": "3"},
              "vehicle": {"level": "OK", "message": "", "swingarm:rejected:non-finite": "2"}}
    arr = M.diagnostic_array(bags.rosbags_types(), 5, health)
    assert [s.level for s in arr.status] == [2, 0]
    assert arr.status[0].message.startswith("encoder data stale")
    assert {kv.key: kv.value for kv in arr.status[1].values} == {"swingarm:rejected:non-finite": "2"}


def test_a_broken_stamp_is_counted_not_raised(config):
    class Stamp:
        sec, nanosec = 5, 2_000_000_000

    class Header:
        stamp = Stamp()

    class Msg:
        header = Header()
        name = ["fr"]
        position = [0.2]
        velocity = []
        effort = []

    a = M.MessageAdapter(VehicleEstimator(config))
    assert a.swingarm(Msg()) == []
    a.actuator(Msg())
    assert a.counts["swingarm:rejected:invalid stamp"] == 1
    assert a.counts["actuator:rejected:invalid stamp"] == 1

    class NoHeader:
        name = ["fr"]

    a.imu(NoHeader())
    assert a.counts["imu:rejected:malformed message (AttributeError)"] == 1


def test_leveling_acts_only_on_valid_margins():
    names = [f"{c}/{q}" for c in ("fr", "fl") for q in M.DEFAULT_LEVELING_THRESHOLDS]
    values = [math.nan, 5000.0, 5000.0, 0.3, 0.3] + [100.0, 5000.0, 5000.0, 0.3, 0.3]
    valid = [False, True, True, True, True] + [True] * 5
    hold, why = M.leveling_decision(names, values, valid, corners=("fr", "fl"))
    assert not hold and why == []                       # fr's sag margin: load cell, not defined
    valid[6] = False
    hold, why = M.leveling_decision(names, values, valid, corners=("fr", "fl"))
    assert hold and why == ["fl/actuator_margin invalid"]
    valid[6] = True
    values[8] = 0.01
    hold, why = M.leveling_decision(names, values, valid, corners=("fr", "fl"))
    assert hold and "fl/travel_margin_low" in why[0]
    hold, why = M.leveling_decision(names[:5], values[:5], valid[:5], corners=("fr", "fl"))
    assert hold and any("missing" in w for w in why)
