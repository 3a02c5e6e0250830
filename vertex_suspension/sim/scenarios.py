"""SYNTHETIC runs of the whole rover, with ground truth (``vertex-suspension simulate`` writes
them as bags through :mod:`vertex_suspension.ros.simulate`).

Nothing here is measured. Each scenario simulates all four corners with the physics core
(:mod:`vertex_suspension.sim.synthetic`: 100 Hz, 13-bit encoder, the logger's spurious samples
about every 0.11 s, a dropout, the drive's actuator-length offset, resolution and lag, the load
cell where the configuration fits one, an IMU) and writes the input topics the rover logs, plus
the true states and forces on ``/vertex/truth/estimates`` and ``/vertex/truth/forces`` in the
output layout (sigma 0, valid 1). The bag's metadata says ``synthetic: "true"``.

Scenarios:

* ``sweep``: the chapter 2/4 height sweep, 5 cycles of 60 s (300 s), every corner.
* ``impulses``: one chapter 4 obstacle impulse on one corner (default FR, the load-cell corner),
  the rover standing at a chassis height; ``--index`` picks a run of :data:`IMPULSE_RUNS`
  (heights x magnitudes, labelled train or test), or ``--height``/``--magnitude`` give one.
* ``slope``: the rover on terrain whose roll and pitch change (IMU attitude ramps), with the
  leveling actuators following; the per-corner load shares follow the attitude.

Injected effects (issue 5's diagnosis is scored against them): ``--inject NAME:k=v,...`` builds
``vertex_suspension.sim.injected.make(NAME, {k: v}, corner_params)`` and
``--plugin module:Class:k=v,...`` builds ``vertex_suspension.model.plugins.load_class("module:Class")``
``(corner_params, **kwargs)``; the elements go into the *simulated* rover's
``CornerModel(params, extra=[...])`` only (``--effect-corners`` chooses the corners, default all).
What was injected is written to the bag's ``custom_data["injected"]``, for scoring: a diagnosis
must not read it.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from ..model.dynamics import CornerModel, Inputs, Trajectory
from ..model.elements import ForceElement
from ..model.params import CORNER_NAMES, ConfigError, CornerParams, VertexConfig
from ..model.statics import equilibrium
from .synthetic import Recording, Scenario, SensorModel, _integrate, impulse_scenario, record, sweep_scenario, truth_of

SCENARIOS = ("sweep", "impulses", "slope")
#: synthetic epoch of every bag (stamps are T0 + simulation time)
T0_NS = 1_700_000_000 * 10**9
#: log time after the stamp, per stream (the encoder arrives last, so it sees the same step's data)
LOG_DELAY_NS = {"actuator": 200_000, "load_cell": 300_000, "imu": 400_000, "swingarm": 500_000, "truth": 600_000}
DROPOUT = (0.3,)    #: s: the length of the one logger dropout in every run

#: chapter 4 style impulse runs: (chassis height as swingarm angle [deg], magnitude [N m], split)
IMPULSE_RUNS: tuple[tuple[float, float, str], ...] = (
    (0.0, 2000.0, "train"), (0.0, 3500.0, "train"), (20.0, 2000.0, "train"), (20.0, 3500.0, "train"),
    (10.0, 2000.0, "test"), (10.0, 3500.0, "test"), (30.0, 2000.0, "test"), (30.0, 3500.0, "test"),
)
IMPULSE_DURATION = 0.1   #: s, torque step length (chapter 4)
IMPULSE_T0 = 2.0         #: s
IMPULSE_T_END = 8.0      #: s


# -- effects ------------------------------------------------------------------------------------
def parse_kv(text: str, numeric: bool = True) -> dict[str, Any]:
    """``"k=v,k2=v2"`` -> dict; values as floats (``numeric``) or float-if-possible."""
    out: dict[str, Any] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        if "=" not in part:
            raise ConfigError(f"expected k=v, got {part!r}")
        k, v = (x.strip() for x in part.split("=", 1))
        try:
            out[k] = float(v)
        except ValueError:
            if numeric:
                raise ConfigError(f"{k}: expected a number, got {v!r}") from None
            out[k] = v
    return out


@dataclass
class Effect:
    kind: str                 #: "inject" or "plugin"
    name: str                 #: injected effect name or "module:Class"
    params: dict[str, Any]
    corners: list[str]

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "name": self.name, "params": self.params, "corners": self.corners}


def parse_effects(injects: Sequence[str], plugins: Sequence[str], corners: Sequence[str]) -> list[Effect]:
    out = []
    for spec in injects:
        name, _, kv = spec.partition(":")
        if not name:
            raise ConfigError(f"--inject {spec!r}: expected NAME[:k=v,...]")
        out.append(Effect("inject", name, parse_kv(kv), list(corners)))
    for spec in plugins:
        parts = spec.split(":", 2)
        if len(parts) < 2 or not parts[0] or not parts[1]:
            raise ConfigError(f"--plugin {spec!r}: expected module:Class[:k=v,...]")
        out.append(Effect("plugin", f"{parts[0]}:{parts[1]}", parse_kv(parts[2] if len(parts) > 2 else "",
                                                                          numeric=False), list(corners)))
    return out


def build_elements(effects: Sequence[Effect], corner: str, p: CornerParams) -> list[ForceElement]:
    """The extra elements of one simulated corner (imports the hooks only when asked)."""
    elements: list[ForceElement] = []
    for e in effects:
        if corner not in e.corners:
            continue
        if e.kind == "inject":
            try:
                injected = importlib.import_module("vertex_suspension.sim.injected")
            except ModuleNotFoundError as exc:
                if exc.name in ("vertex_suspension.diagnosis", "vertex_suspension.sim.injected"):
                    raise ConfigError("--inject needs vertex_suspension.sim.injected (the diagnosis, "
                                      "issue 5), which this build does not have") from None
                raise
            try:
                elements.append(injected.make(e.name, {k: float(v) for k, v in e.params.items()}, p))
            except (TypeError, ValueError, KeyError) as exc:
                raise ConfigError(f"--inject {e.name}: {exc}") from None
        else:
            try:
                plugins = importlib.import_module("vertex_suspension.model.plugins")
            except ModuleNotFoundError as exc:
                if exc.name == "vertex_suspension.model.plugins":
                    raise ConfigError("--plugin needs vertex_suspension.model.plugins, which this build does not have") from None
                raise
            cls = plugins.load_class(e.name)
            try:
                elements.append(cls(p, **e.params))
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"--plugin {e.name}: {exc}") from None
    return elements


# -- simulated runs -----------------------------------------------------------------------------
@dataclass
class Run:
    """All four corners of one synthetic run."""

    scenario: str
    recordings: dict[str, Recording]
    imu_t: np.ndarray
    imu_roll: np.ndarray          #: as the IMU reports them (noise included) [rad]
    imu_pitch: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)


def _sensors(duration: float, seed: int) -> SensorModel:
    rng = np.random.default_rng([seed, 7])
    start = float(np.round(rng.uniform(0.35, 0.75) * duration, 2))
    return SensorModel(dropouts=((start, DROPOUT[0]),))


def _models(cfg: VertexConfig, effects: Sequence[Effect], shares: dict[str, float] | None = None
            ) -> dict[str, CornerModel]:
    out = {}
    for c in CORNER_NAMES:
        p = cfg.corner(c)
        if shares is not None:
            p = p.replace(load_share=shares[c])
        out[c] = CornerModel(p, extra=build_elements(effects, c, p))
    return out


def _imu(t: np.ndarray, roll: np.ndarray, pitch: np.ndarray, sensors: SensorModel, seed: int
         ) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng([seed, 11])
    return (roll + rng.normal(0.0, sensors.imu_noise, t.size), pitch + rng.normal(0.0, sensors.imu_noise, t.size))


def run_sweep(cfg: VertexConfig, seed: int, effects: Sequence[Effect] = (), cycles: float = 5.0,
              period: float = 60.0) -> Run:
    models = _models(cfg, effects)
    sensors = _sensors(cycles * period, seed)
    recs = {c: record(m, sweep_scenario(m, cycles=cycles, period=period), sensors, seed=seed * 10 + i)
            for i, (c, m) in enumerate(models.items())}
    t = recs["fr"].truth["t"]
    z = np.zeros_like(t)
    roll, pitch = _imu(t, z, z, sensors, seed)
    return Run("sweep", recs, t, roll, pitch, {"cycles": cycles, "period_s": period})


def run_impulse(cfg: VertexConfig, seed: int, effects: Sequence[Effect] = (), height: float = 15.0,
                magnitude: float = 3000.0, corner: str = "fr", split: str = "", t0: float = IMPULSE_T0,
                t_end: float = IMPULSE_T_END) -> Run:
    models = _models(cfg, effects)
    # the dropout must not hide the impulse: put it in the quiet tail
    sensors = SensorModel(dropouts=((t_end - 1.5, DROPOUT[0]),))
    recs = {}
    for i, (c, m) in enumerate(models.items()):
        mag = magnitude if c == corner else 0.0
        sc = impulse_scenario(m, theta_deg=height, magnitude=mag, duration=IMPULSE_DURATION, t0=t0,
                              t_end=t_end)
        recs[c] = record(m, sc, sensors, seed=seed * 10 + i)
    t = recs["fr"].truth["t"]
    z = np.zeros_like(t)
    roll, pitch = _imu(t, z, z, sensors, seed)
    return Run("impulses", recs, t, roll, pitch,
               {"height_deg": height, "magnitude_Nm": magnitude, "impulse_corner": corner,
                "impulse_t0_s": t0, "impulse_duration_s": IMPULSE_DURATION, "split": split})


def slope_attitude(t: np.ndarray, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch [rad] of the slope run: ramps between plateaus (0 to 8 deg)."""
    knots = np.array([0.0, 0.1, 0.2, 0.35, 0.5, 0.65, 0.8, 0.9, 1.0]) * duration
    pitch = np.radians([0.0, 0.0, 6.0, 6.0, 2.0, -4.0, -4.0, 0.0, 0.0])
    roll = np.radians([0.0, 0.0, 0.0, 5.0, 8.0, 3.0, 0.0, 0.0, 0.0])
    return np.interp(t, knots, roll), np.interp(t, knots, pitch)


def _sprung_shares(cfg: VertexConfig, roll: float, pitch: float, thetas: dict[str, float]) -> dict[str, float]:
    """Sprung load share of each corner on a slope (as the estimator's ``_update_load_shares``)."""
    from ..estimation.vehicle import centre_of_mass, contact_point, gravity_in_body, load_shares

    p0 = cfg.corner("fr")
    contacts = {c: contact_point(cfg.corner(c), c, th) for c, th in thetas.items()}
    shares = load_shares(contacts, centre_of_mass(p0), gravity_in_body(roll, pitch, p0.rover.g))
    r = p0.rover
    return {c: float(np.clip((s * r.total_mass - r.unsprung_mass - r.swingarm_mass) / r.sprung_mass, 0.02, 0.98))
            for c, s in shares.items()}


def run_slope(cfg: VertexConfig, seed: int, effects: Sequence[Effect] = (), duration: float = 120.0,
              segment: float = 1.0, base_deg: float = 15.0, level_gain: float = 1.5) -> Run:
    """Terrain attitude ramps; each corner's actuator levels the chassis (swingarm target
    ``base + gain * (slope under that corner)``), and the sprung load shares follow the
    attitude. The load share is a model parameter, so the run is integrated in segments of
    ``segment`` seconds, each with the shares at its mid-time, the state carried across."""
    from ..estimation.vehicle import SIGN

    sensors = _sensors(duration, seed)
    dt = 1.0 / sensors.rate
    base = {c: CornerModel(cfg.corner(c)) for c in CORNER_NAMES}

    def target(c: str, roll: np.ndarray, pitch: np.ndarray) -> np.ndarray:
        sx, sy = SIGN[c]   # nose down (pitch > 0): front corners extend (swingarm down)
        return np.radians(base_deg) - level_gain * (sx * pitch + sy * roll) * 0.5

    tf = np.arange(0.0, duration + 1e-9, 0.5 * dt)      # fine grid for the actuator command
    rf, pf = slope_attitude(tf, duration)
    d_cmd = {c: np.asarray(base[c].geometry.actuator_length(target(c, rf, pf), 0.0)[0], float)
             for c in CORNER_NAMES}
    dd_cmd = {c: np.gradient(d_cmd[c], tf) for c in CORNER_NAMES}

    def actuator(c: str, t0: float) -> Callable[[float], tuple[float, float]]:
        return lambda t: (float(np.interp(t0 + t, tf, d_cmd[c])), float(np.interp(t0 + t, tf, dd_cmd[c])))

    state = {c: (equilibrium(base[c], float(d_cmd[c][0])), 0.0) for c in CORNER_NAMES}
    n_seg = int(round(duration / segment))
    parts: dict[str, list[Trajectory]] = {c: [] for c in CORNER_NAMES}
    truths: dict[str, list[dict[str, np.ndarray]]] = {c: [] for c in CORNER_NAMES}
    for k in range(n_seg):
        t0 = k * segment
        r_mid, p_mid = slope_attitude(np.array(t0 + 0.5 * segment), duration)
        shares = _sprung_shares(cfg, float(r_mid), float(p_mid), {c: state[c][0] for c in CORNER_NAMES})
        models = _models(cfg, effects, shares)
        for c, m in models.items():
            sc = Scenario("slope", segment, Inputs(actuator(c, t0)), state[c][0], state[c][1])
            tr = _integrate(m, sc, dt)
            tr = Trajectory(tr.t + t0, tr.theta, tr.theta_dot, tr.d, tr.d_dot, tr.tau)
            tru = truth_of(m, tr)
            keep = slice(1, None) if k > 0 else slice(None)
            parts[c].append(Trajectory(*(getattr(tr, f)[keep] for f in ("t", "theta", "theta_dot", "d", "d_dot", "tau"))))
            truths[c].append({key: np.asarray(v)[keep] for key, v in tru.items()})
            state[c] = (float(tr.theta[-1]), float(tr.theta_dot[-1]))
    recs = {}
    for i, c in enumerate(CORNER_NAMES):
        traj = Trajectory(*(np.concatenate([getattr(p, f) for p in parts[c]])
                            for f in ("t", "theta", "theta_dot", "d", "d_dot", "tau")))
        m = _models(cfg, effects)[c]
        sc = Scenario("slope", duration, Inputs(actuator(c, 0.0)), traj.theta[0],
                      description=f"slope ramps over {duration:.0f} s, leveling actuators",
                      params={"duration": duration, "base_deg": base_deg, "level_gain": level_gain})
        rec = record(m, sc, sensors, seed=seed * 10 + i, traj=traj)
        # the true wheel load and acceleration use each segment's load share
        for key in truths[c][0]:
            rec.truth[key] = np.concatenate([tr[key] for tr in truths[c]])
        recs[c] = rec
    t = recs["fr"].truth["t"]
    roll_true, pitch_true = slope_attitude(t, duration)
    roll, pitch = _imu(t, roll_true, pitch_true, sensors, seed)
    run = Run("slope", recs, t, roll, pitch, {"duration_s": duration, "segment_s": segment,
                                             "base_deg": base_deg, "level_gain": level_gain})
    run.meta["true_attitude"] = "roll/pitch ramps of slope_attitude(); IMU noise added"
    return run


def simulate(scenario: str, cfg: VertexConfig, seed: int = 0, effects: Sequence[Effect] = (),
             height: float | None = None, magnitude: float | None = None, index: int | None = None,
             corner: str = "fr") -> Run:
    if scenario == "sweep":
        return run_sweep(cfg, seed, effects)
    if scenario == "slope":
        return run_slope(cfg, seed, effects)
    if scenario == "impulses":
        split = ""
        if index is not None:
            if not 0 <= index < len(IMPULSE_RUNS):
                raise ConfigError(f"--index {index}: there are {len(IMPULSE_RUNS)} impulse runs (0..{len(IMPULSE_RUNS) - 1})")
            h, mag, split = IMPULSE_RUNS[index]
            height = h if height is None else height
            magnitude = mag if magnitude is None else magnitude
        return run_impulse(cfg, seed, effects, 15.0 if height is None else height,
                           3000.0 if magnitude is None else magnitude, corner, split)
    raise ConfigError(f"unknown scenario {scenario!r}; known: {', '.join(SCENARIOS)}")
