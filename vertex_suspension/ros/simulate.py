"""``vertex-suspension simulate``: a SYNTHETIC run of :mod:`vertex_suspension.sim.scenarios`
written as a rosbag2 bag (MCAP), inputs and ground truth in the node's topic layout.

The bag's metadata says ``synthetic: "true"``; what was injected is in ``custom_data["injected"]``
for scoring (a diagnosis must not read it).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..interfaces import CORNER_NAMES, FORCE_QUANTITIES, STATE_QUANTITIES
from ..model.params import ConfigError, load_config
from ..sim.scenarios import IMPULSE_RUNS, LOG_DELAY_NS, SCENARIOS, T0_NS, Effect, Run, parse_effects, simulate
from ..sim.synthetic import SensorModel
from . import messages as M


def _ns(t: float | np.ndarray) -> np.ndarray:
    return T0_NS + np.round(np.asarray(t) * 1e9).astype(np.int64)


def quaternion(roll: float, pitch: float, yaw: float = 0.0) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a ZYX (yaw-pitch-roll) attitude."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def run_events(run: Run) -> list[tuple[int, str, str, Any]]:
    """(log_ns, topic, msgtype, message) of a run in log-time order (rosbags messages)."""
    from .bags import msg_class, rosbags_types

    T = rosbags_types()
    JointState = msg_class(M.JOINT_STATE)
    Wrench, WrenchStamped, Vector3 = (msg_class("geometry_msgs/msg/Wrench"), msg_class(M.WRENCH_STAMPED),
                                      msg_class("geometry_msgs/msg/Vector3"))
    Imu, Quaternion = msg_class(M.IMU), msg_class("geometry_msgs/msg/Quaternion")
    recs = run.recordings
    corners = [c for c in CORNER_NAMES if c in recs]      # a run may simulate some corners only
    ev: list[tuple[int, int, str, str, Any]] = []

    def grouped(stream: str, times: dict[str, np.ndarray]) -> dict[int, list[tuple[str, int]]]:
        out: dict[int, list[tuple[str, int]]] = {}
        for c in corners:
            for i, ns in enumerate(_ns(times[c])):
                out.setdefault(int(ns), []).append((c, i))
        return out

    order = {"actuator": 0, "load_cell": 1, "imu": 2, "swingarm": 3, "truth": 4}
    for ns, items in grouped("actuator", {c: r.actuator_t for c, r in recs.items()}).items():
        msg = JointState(header=M.header(T, ns), name=[c for c, _ in items],
                         position=np.array([recs[c].actuator_d[i] for c, i in items]),
                         velocity=np.array([recs[c].actuator_velocity[i] for c, i in items]),
                         effort=np.zeros(0))
        ev.append((ns + LOG_DELAY_NS["actuator"], order["actuator"], M.ACTUATOR_TOPIC, M.JOINT_STATE, msg))
    for ns, items in grouped("swingarm", {c: r.encoder_t for c, r in recs.items()}).items():
        msg = JointState(header=M.header(T, ns), name=[c for c, _ in items],
                         position=np.array([recs[c].encoder_theta[i] for c, i in items]),
                         velocity=np.array([recs[c].encoder_velocity[i] for c, i in items], np.float32).astype(float),
                         effort=np.zeros(0))
        ev.append((ns + LOG_DELAY_NS["swingarm"], order["swingarm"], M.SWINGARM_TOPIC, M.JOINT_STATE, msg))
    for c, r in recs.items():
        if r.load_cell_t is None:
            continue
        topic = M.load_cell_topic(c)
        for ns, f in zip(_ns(r.load_cell_t), r.load_cell_force):
            msg = WrenchStamped(header=M.header(T, int(ns), f"{c}_see"),
                                wrench=Wrench(force=Vector3(x=float(f), y=0.0, z=0.0), torque=Vector3(x=0.0, y=0.0, z=0.0)))
            ev.append((int(ns) + LOG_DELAY_NS["load_cell"], order["load_cell"], topic, M.WRENCH_STAMPED, msg))
    cov = np.zeros(9)
    var = SensorModel().imu_noise ** 2
    cov[0] = cov[4] = cov[8] = var
    unknown = np.zeros(9)
    unknown[0] = -1.0                 # sensor_msgs/Imu: "not provided"
    for ns, roll, pitch in zip(_ns(run.imu_t), run.imu_roll, run.imu_pitch):
        x, y, z, w = quaternion(float(roll), float(pitch))
        msg = Imu(header=M.header(T, int(ns), "base_link"), orientation=Quaternion(x=x, y=y, z=z, w=w),
                  orientation_covariance=cov, angular_velocity=Vector3(x=0.0, y=0.0, z=0.0),
                  angular_velocity_covariance=unknown, linear_acceleration=Vector3(x=0.0, y=0.0, z=0.0),
                  linear_acceleration_covariance=unknown)
        ev.append((int(ns) + LOG_DELAY_NS["imu"], order["imu"], M.IMU_TOPIC, M.IMU, msg))
    # ground truth in the output layout
    tt = recs[corners[0]].truth["t"]
    for topic, qs in (("estimates", STATE_QUANTITIES), ("forces", FORCE_QUANTITIES)):
        names = [f"{c}/{q}" for c in corners for q in qs]
        # stored at float32 precision (7 significant digits, far below any estimation error):
        # full float64 noise would not compress and would triple the bags
        cols = np.column_stack([recs[c].truth[q] for c in corners for q in qs]).astype(np.float32).astype(float)
        for ns, row in zip(_ns(tt), cols):
            f = M.truth_frame(topic, int(ns), names, row)
            ev.append((int(ns) + LOG_DELAY_NS["truth"], order["truth"], M.TRUTH_TOPICS[topic], M.JOINT_STATE,
                       M.joint_state(T, f)))
    ev.sort(key=lambda e: (e[0], e[1]))
    return [(a, topic, mt, msg) for a, _, topic, mt, msg in ev]


def bag_metadata(run: Run, seed: int, config_text: str, config_name: str, effects: Sequence[Effect]
                 ) -> dict[str, str]:
    r0 = run.recordings["fr"]
    desc = {"sweep": "height sweep, 5 cycles of 60 s, all four corners, FR load cell fitted",
            "impulses": "chapter 4 obstacle impulse on one corner at a chassis height",
            "slope": "terrain roll/pitch ramps with leveling actuators (IMU attitude changes)"}[run.scenario]
    return {
        "synthetic": "true",
        "description": f"SYNTHETIC data, not a rover log: {desc}. Simulated by the vertex_suspension "
                       "physics core with the sensor artifacts of the real logs; ground truth on /vertex/truth/*.",
        "generator": "vertex_suspension.sim.scenarios (vertex-suspension simulate)",
        "scenario": run.scenario,
        "scenario_params": json.dumps(run.meta, sort_keys=True),
        "seed": str(seed),
        "config": config_name,
        "config_sha256": hashlib.sha256(config_text.encode()).hexdigest(),
        "corners": ",".join(c for c in CORNER_NAMES if c in run.recordings),
        "load_cells": ",".join(c for c, r in run.recordings.items() if r.load_cell_t is not None),
        "sensors": json.dumps(r0.meta["sensors"], sort_keys=True),
        "t0_ns": str(T0_NS),
        "injected": json.dumps([e.as_dict() for e in effects], sort_keys=True),
    }


def write_run(run: Run, out: str | Path, custom: dict[str, str]) -> int:
    from .bags import BagWriter

    n = 0
    with BagWriter(out, custom) as w:
        for log_ns, topic, msgtype, msg in run_events(run):
            w.write(topic, msgtype, log_ns, msg)
            n += 1
    return n


def cmd_simulate(scenario: str, out: str, seed: int = 0, config: str | None = None,
                 injects: Sequence[str] = (), plugins: Sequence[str] = (), effect_corners: str | None = None,
                 height: float | None = None, magnitude: float | None = None, index: int | None = None,
                 corner: str = "fr") -> int:
    from .bags import bag_size
    from ..model.params import default_config_path

    cfg = load_config(config)
    src = Path(config) if config else default_config_path()
    corners = [c.strip() for c in effect_corners.split(",")] if effect_corners else list(CORNER_NAMES)
    bad = [c for c in corners if c not in CORNER_NAMES]
    if bad:
        raise ConfigError(f"--effect-corners: unknown corner(s) {', '.join(bad)}")
    effects = parse_effects(injects, plugins, corners)
    if Path(out).exists():
        raise ConfigError(f"--out {out}: exists already (a bag is never overwritten)")
    run = simulate(scenario, cfg, seed, effects, height, magnitude, index, corner)
    custom = bag_metadata(run, seed, src.read_text(), src.name, effects)
    n = write_run(run, out, custom)
    print(f"wrote SYNTHETIC bag {out}: {scenario}, {n} messages, {bag_size(out) / 1e6:.2f} MB")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    sp = sub.add_parser("simulate", help="write a SYNTHETIC rosbag2 bag (MCAP) of a scenario, with ground truth")
    sp.add_argument("scenario", choices=SCENARIOS)
    sp.add_argument("--out", required=True, help="bag directory to create")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--config", help="configuration YAML (default: bundled config/vertex.yaml)")
    sp.add_argument("--inject", action="append", default=[], metavar="NAME[:k=v,...]",
                    help="injected effect from vertex_suspension.sim.injected (repeatable)")
    sp.add_argument("--plugin", action="append", default=[], metavar="module:Class[:k=v,...]",
                    help="a ForceElement class, built as Class(corner_params, **kwargs) (repeatable)")
    sp.add_argument("--effect-corners", help="corners that get the effects, e.g. fr,fl (default: all)")
    sp.add_argument("--index", type=int, help=f"impulses: run 0..{len(IMPULSE_RUNS) - 1} of the table (see bags/README.md)")
    sp.add_argument("--height", type=float, help="impulses: chassis height as the swingarm angle [deg]")
    sp.add_argument("--magnitude", type=float, help="impulses: torque [N m] for 0.1 s")
    sp.add_argument("--corner", default="fr", choices=CORNER_NAMES, help="impulses: the corner hit (default fr)")
    sp.set_defaults(handler=lambda a: cmd_simulate(a.scenario, a.out, a.seed, a.config, a.inject, a.plugin,
                                                   a.effect_corners, a.height, a.magnitude, a.index, a.corner))
