"""The estimator's run-time parameters: one table for the node, the replay and the YAML file.

The live node declares each entry of :data:`PARAMETERS` with a descriptor (description with
the unit, and a range), loads ``config/estimator.yaml`` (standard ``ros__parameters`` form) and
checks every change with :func:`check` in its on-set callback; the replay reads the same file
with :func:`load_yaml`. Both then build the estimator with :func:`build`, so a parameter file
means the same thing live and offline. No rclpy here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from ..model import units as u
from ..model.params import CORNER_NAMES, ConfigError, VertexConfig, load_config

NODE_NAME = "vertex_suspension"


@dataclass(frozen=True)
class Param:
    name: str
    default: Any
    unit: str
    description: str
    lo: float | None = None
    hi: float | None = None
    runtime: bool = True     #: may change while running (the estimator is rebuilt and reset)

    @property
    def kind(self) -> str:
        d = self.default
        return ("bool" if isinstance(d, bool) else "int" if isinstance(d, int) else
                "double" if isinstance(d, float) else "string_array" if isinstance(d, list) else "string")


PARAMETERS: tuple[Param, ...] = (
    Param("config_path", "", "-", "corner configuration YAML (empty: the bundled config/vertex.yaml)"),
    Param("corners", list(CORNER_NAMES), "-", "corners to estimate, a subset of fr, fl, rr, rl"),
    Param("stale_timeout", 0.25, "s", "encoder or actuator silence after which a corner's outputs are invalid",
          0.02, 10.0),
    Param("watchdog_period", 0.05, "s", "period of the staleness watchdog (publishes invalid outputs when "
          "all swingarm data stop)", 0.005, 1.0),
    Param("diagnostics_period", 1.0, "s", "period of /diagnostics", 0.05, 60.0),
    Param("time_jump", 0.5, "s", "a stamp this far behind the last one resets the estimator (looping bag, "
          "sim time); smaller steps back are rejected as out of order", 0.01, 3600.0),
    Param("max_forward_jump", 2.0, "s", "a stamp this far ahead of the newest input is rejected; "
          "confirm_forward messages in a row on the new time base reset the estimator", 0.05, 3600.0),
    Param("confirm_forward", 3, "-", "messages in a row that confirm a forward time jump", 1, 100),
    Param("travel_margin", float(np.radians(3.0)), "rad", "encoder angles beyond the swingarm travel by more "
          "than this are rejected; outputs beyond it are invalid", 0.0, 0.5),
    Param("stroke_margin", float(0.5 * u.IN), "m", "actuator lengths beyond the stroke by more than this "
          "are rejected", 0.0, 0.1),
    Param("imu_timeout", 0.5, "s", "IMU silence after which the attitude (tip-over margin, load shares) is "
          "not used", 0.01, 60.0),
    Param("imu_sigma", float(np.radians(0.3)), "rad", "attitude one-sigma used for the tip-over margin",
          0.0, 0.5),
    Param("load_share_update", 0.02, "-", "rebuild a corner model when its attitude load share moves this much",
          0.0, 0.5),
    Param("glitch_k", 6.0, "-", "spurious-sample threshold in robust standard deviations", 1.0, 100.0),
    Param("held_motion", float(1.5 * 2.0 * np.pi / 2**13), "rad", "encoder held-value gate: a repeated value is "
          "held when the filter says the arm moved more than this over the repeats (0: off)", 0.0, 0.1),
    Param("held_drive", float(1.05 * 2.0 * np.pi / 2**13), "rad", "encoder held-value gate, the drive's witness: a "
          "repeated value is held when the drive, through the kinematics, moved the arm more than this (less 15 %) "
          "since the value came (0: off)", 0.0, 0.1),
    Param("held_defer_s", 0.0, "s", "encoder held-value gate, the delayed decision: the repeats of an open run "
          "are held back from the filter up to this long and judged with the samples after the run (0.155 as "
          "measured; the outputs meanwhile are nowcasts over the held-back time); keep it below stale_timeout "
          "less 0.05 s (0: off)", 0.0, 0.5),
    Param("load_cell_repeat_held", True, "-", "a load-cell value repeating the previous one bit for bit is rejected as "
          "held (false: off, for a coarsely quantised cell)"),
    Param("glitch_veto", 9.0, "-", "a glitch-flagged encoder sample is used when within this normalised innovation "
          "squared of the filter's prediction (and 3 counts; 0: off)", 0.0, 100.0),
    Param("encoder_extra_sigma", 0.0, "rad", "encoder noise beyond 13-bit quantisation", 0.0, 0.1),
    Param("load_cell_sigma", float(3.0 * u.LBF), "N", "load-cell one-sigma", 0.01, 1.0e4),
    Param("actuator_lag", 0.05, "s", "drive report lag compensated in the actuator input", 0.0, 1.0),
    Param("tau_sigma", 500.0, "N m", "stationary one-sigma of the unknown wheel torque", 1.0, 1.0e5),
    Param("tau_corr", 0.2, "s", "correlation time of the wheel torque", 0.001, 100.0),
    Param("strap_tension_rating", float(1500.0 * u.LBF), "N",
          "retention strap + bushing tension rating (tension margin)", 1.0, 1.0e6),
    Param("max_theta_sigma", float(np.radians(1.0)), "rad", "margins invalid above this swingarm-angle "
          "uncertainty", 1e-6, 1.0),
    Param("max_force_sigma", float(300.0 * u.LBF), "N", "force margins invalid above this "
          "uncertainty", 1.0, 1.0e6),
    Param("max_moment_sigma", float(3300.0 * u.IN_LBF), "N m", "sag margin invalid above this "
          "uncertainty", 1.0, 1.0e6),
    Param("rest_prior_s", 1.0, "s", "after a (re)start, while the data say a corner is at rest (encoder "
          "within a count and the drive still over 0.5 s), the wheel torque is taken as 0 +- 200 N m for this "
          "long, so that the drive's offset is learned at once; a steady torque at rest (a slope) breaks the "
          "assumption (0: off)", 0.0, 60.0),
    Param("model_monitor", False, "-", "model-gap monitor: windowed NIS and whiteness tests of the "
          "innovations; /diagnostics and c/model_consistency; phi, forces and margins invalid while "
          "inconsistent"),
    Param("consider_parameters", False, "-", "add the uncertain-parameter (consider) term to the "
          "one-sigma of phi, the forces, the wheel load and the offset"),
    Param("pin_gap", 0.0, "m", "lost motion of the actuator's lever pin the filter allows for: at each reversal "
          "of the member force the drive's offset variance grows by gap^2/3 (0: off)", 0.0, 0.02),
    Param("member_rate", False, "-", "on the corners with a load cell, learn the member's rate online (a "
          "regression of the kinematic deflection on the measured force) and correct phi, the GO and actuator "
          "forces, the wheel load and the offset by it; outputs invalid while the member is not a linear spring"),
    Param("member_rate_prior_sigma", 0.3, "-", "one-sigma of the member rate's error before any data, as "
          "k0/k - 1 (0.3: the rate known to +-30 %)", 0.01, 3.0),
    Param("member_rate_misfit_force", 150.0, "N", "residual RMS of the member-rate regression, as a force, above "
          "which the member is not a linear spring (its corner's outputs invalid)", 1.0, 1.0e5),
    Param("qos_depth", 10, "-", "history depth of the subscriptions (sensor-data QoS: best effort, volatile) "
          "and of the reliable output publishers", 1, 1000, runtime=False),
)
BY_NAME = {p.name: p for p in PARAMETERS}


def defaults() -> dict[str, Any]:
    return {p.name: (list(p.default) if isinstance(p.default, list) else p.default) for p in PARAMETERS}


def check(values: Mapping[str, Any]) -> str:
    """'' if the whole set is acceptable, else the reason (names the parameter)."""
    for name, v in values.items():
        p = BY_NAME.get(name)
        if p is None:
            return f"{name}: unknown parameter"
        if p.kind in ("double", "int"):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
                return f"{name}: expected a finite number, got {v!r}"
            if p.kind == "int" and float(v) != int(v):
                return f"{name}: expected a whole number, got {v!r}"
            if (p.lo is not None and v < p.lo) or (p.hi is not None and v > p.hi):
                return f"{name}: {v} [{p.unit}] outside [{p.lo}, {p.hi}]"
        elif p.kind == "string_array":
            if not isinstance(v, (list, tuple)) or not v:
                return f"{name}: expected a non-empty list of corner names"
            bad = [c for c in v if c not in CORNER_NAMES]
            if bad:
                return f"{name}: unknown corner(s) {', '.join(map(str, bad))}; known: {', '.join(CORNER_NAMES)}"
            if len(set(v)) != len(v):
                return f"{name}: a corner is listed twice"
        elif p.kind == "bool" and not isinstance(v, bool):
            return f"{name}: expected true or false, got {v!r}"
        elif p.kind == "string" and not isinstance(v, str):
            return f"{name}: expected a string"
    if "watchdog_period" in values and "stale_timeout" in values \
            and values["watchdog_period"] > values["stale_timeout"]:
        return (f"watchdog_period: {values['watchdog_period']} s is longer than stale_timeout "
                f"{values['stale_timeout']} s: the watchdog could not meet the timeout")
    if "held_defer_s" in values and "stale_timeout" in values \
            and values["held_defer_s"] + 0.05 > values["stale_timeout"]:
        return (f"held_defer_s: {values['held_defer_s']} s held back (plus the samples after the run) would "
                f"leave a corner without accepted data for longer than stale_timeout {values['stale_timeout']} s")
    if "config_path" in values and values["config_path"]:
        try:
            load_config(values["config_path"])
        except ConfigError as exc:
            return f"config_path: {exc}"
    return ""


def load_yaml(path: str | Path | None, node_name: str = NODE_NAME) -> dict[str, Any]:
    """Defaults overlaid with a ``ros__parameters`` file (``/**`` or the node's name); checked."""
    values = defaults()
    if path is None:
        return values
    try:
        raw = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read parameters: {exc}") from exc
    found = False
    for key in ("/**", node_name, f"/{node_name}"):
        sec = raw.get(key) if isinstance(raw, dict) else None
        if isinstance(sec, dict) and "ros__parameters" in sec:
            values.update(sec["ros__parameters"] or {})
            found = True
    if not found:
        raise ConfigError(f"{path}: no '/**' or '{node_name}' section with ros__parameters")
    for name in ("stale_timeout", "watchdog_period"):   # the YAML may write 1 for 1.0
        if isinstance(values[name], int) and not isinstance(values[name], bool):
            values[name] = float(values[name])
    reason = check(values)
    if reason:
        raise ConfigError(f"{path}: {reason}")
    return values


def build(values: Mapping[str, Any]):
    """(VertexConfig, VehicleSettings, corners) for a checked parameter set."""
    from ..estimation.margins import MarginSettings
    from ..estimation.pipeline import PipelineSettings
    from ..estimation.vehicle_estimator import VehicleSettings
    from ..estimation.corner import EstimatorSettings
    from ..estimation.admission import AdmissionSettings

    v = {**defaults(), **values}
    cfg: VertexConfig = load_config(v["config_path"] or None)
    est = replace(EstimatorSettings(), encoder_extra_sigma=float(v["encoder_extra_sigma"]),
                  load_cell_sigma=float(v["load_cell_sigma"]), actuator_lag=float(v["actuator_lag"]),
                  tau_sigma=float(v["tau_sigma"]), tau_corr=float(v["tau_corr"]), pin_gap=float(v["pin_gap"]))
    from ..estimation.consider import ConsiderSettings
    from ..estimation.monitor import MonitorSettings
    from ..estimation.member_rate import MemberRateSettings
    pipe = replace(PipelineSettings(), estimator=est, glitch_k=float(v["glitch_k"]),
                   held_motion=float(v["held_motion"]), glitch_veto=float(v["glitch_veto"]),
                   held_drive=float(v["held_drive"]), load_cell_repeat_held=bool(v["load_cell_repeat_held"]),
                   held_defer_s=float(v["held_defer_s"]),
                   monitor=MonitorSettings() if v["model_monitor"] else None,
                   rest_prior_s=float(v["rest_prior_s"]))
    margins = replace(MarginSettings(), strap_tension_rating=float(v["strap_tension_rating"]),
                      max_theta_sigma=float(v["max_theta_sigma"]), max_force_sigma=float(v["max_force_sigma"]),
                      max_moment_sigma=float(v["max_moment_sigma"]))
    adm = replace(AdmissionSettings(), time_jump=float(v["time_jump"]), max_forward_jump=float(v["max_forward_jump"]),
                  confirm_forward=int(v["confirm_forward"]), travel_margin=float(v["travel_margin"]),
                  stroke_margin=float(v["stroke_margin"]))
    settings = replace(VehicleSettings(), admission=adm, pipeline=pipe, margins=margins, stale_timeout=float(v["stale_timeout"]),
                       time_jump=float(v["time_jump"]), imu_sigma=float(v["imu_sigma"]),
                       imu_timeout=float(v["imu_timeout"]), load_share_update=float(v["load_share_update"]),
                       consider=ConsiderSettings() if v["consider_parameters"] else None,
                       member_rate=(MemberRateSettings(prior_sigma=float(v["member_rate_prior_sigma"]),
                                                       misfit_force=float(v["member_rate_misfit_force"]))
                                    if v["member_rate"] else None))
    return cfg, settings, list(v["corners"])


def make_estimator(values: Mapping[str, Any]):
    from ..estimation.vehicle_estimator import VehicleEstimator

    cfg, settings, corners = build(values)
    return VehicleEstimator(cfg, settings, corners)
