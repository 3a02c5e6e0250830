"""SYNTHETIC training and held-out data: the simulated "real" rover, with effects injected.

A *protocol* says what the rover does: a chapter 2/4 height sweep with the load cell fitted
(quasi-static) and obstacle impulses at several chassis heights with the SEE fitted
(dynamic). Each impulse is a torque pulse with 10 ms edges (magnitude and duration drawn per
run, as the chapter's unrecorded driving speeds). Rovers with a stateful friction effect start
each impulse run *stuck*: positioned by the actuator and held by friction off the equilibrium.
Everything here is simulated (``synthetic = True`` on every record); nothing is measured.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Sequence

import numpy as np

from ..model.dynamics import CornerModel, Inputs, Trajectory, simulate, stateful_elements
from ..model.params import CornerParams
from ..model.statics import equilibrium
from ..sim.synthetic import Recording, Scenario, SensorModel, record, sweep_scenario
from ..sim import injected
from .compiled import compiled as _compiled
from .data import Dataset, from_recording
from ..sim.sensor_effects import is_sensor_effect, sensor_model

EDGE = 0.01   #: s, rise and fall of the impulse torque


def pulse(magnitude, duration, t0, edge: float = EDGE):
    """Torque pulse with linear edges (vectorised over arrays of parameters)."""
    magnitude, duration, t0 = (np.asarray(a, float) for a in (magnitude, duration, t0))

    def f(t: float):
        # np.minimum / np.maximum: np.clip's result at a fraction of its call overhead (this
        # runs at every stage of every integration step)
        a = np.minimum(np.maximum((t - t0) / edge + 0.5, 0.0), 1.0)
        b = np.minimum(np.maximum((t - t0 - duration) / edge + 0.5, 0.0), 1.0)
        return magnitude * (a - b)
    return f


@dataclass
class Protocol:
    sweep_cycles: float = 1.0
    sweep_period: float = 60.0
    sweep_range_deg: tuple[float, float] = (-10.63, 35.90)
    impulse_angles_deg: Sequence[float] = (-2.0, 9.5, 22.0)
    magnitude_range: tuple[float, float] = (2200.0, 3800.0)     #: N m
    duration_range: tuple[float, float] = (0.06, 0.11)          #: s
    pre: float = 1.0                                            #: s at rest before the impulse
    post: float = 2.8                                           #: s recorded after it


TRAIN = Protocol()
HOLDOUT = Protocol(sweep_period=50.0, impulse_angles_deg=(3.0, 15.0, 28.0))
#: shorter recordings for the CI's tests
SMALL_TRAIN = Protocol(sweep_period=32.0, impulse_angles_deg=(9.5, 22.0), post=1.6)
SMALL_HOLDOUT = Protocol(sweep_period=28.0, impulse_angles_deg=(3.0, 15.0), post=1.6)
#: the benchmark's: a 300 s sweep (5 cycles) and six impulse runs
BENCH_TRAIN = Protocol(sweep_cycles=5.0, impulse_angles_deg=(-2.0, 4.0, 9.5, 15.0, 22.0, 28.0))
BENCH_HOLDOUT = Protocol(sweep_cycles=2.0, sweep_period=50.0, impulse_angles_deg=(1.0, 12.0, 25.0))


Effects = "tuple[str, Mapping[str, float]] | Sequence[tuple[str, Mapping[str, float]]] | None"


def effect_list(effect) -> list[tuple[str, dict]]:
    """One effect ``(name, params)``, a list of them, or None, as a list."""
    if effect is None:
        return []
    if isinstance(effect, tuple) and len(effect) == 2 and isinstance(effect[0], str):
        return [(effect[0], dict(effect[1] or {}))]
    return [(str(n), dict(v or {})) for n, v in effect]


def rover(p: CornerParams, effect, load_cell: bool, plugins: Sequence[Any] = ()) -> CornerModel:
    """The simulated rover's corner: the nominal model plus the injected effects (one
    ``(name, params)``, a list of them, or None); sensor and timing errors are not part of the
    corner (they act in the recording: :func:`generate`)."""
    pc = p.replace(load_cell=load_cell)
    extra = [injected.make(n, v, pc) for n, v in effect_list(effect) if not is_sensor_effect(n)]
    extra += [cls(pc, **kw) for cls, kw in plugins]
    return CornerModel(pc, extra=extra)


def compiled(model: CornerModel) -> CornerModel:
    """The model to integrate the rover with: its twin with the nominal part compiled
    (:mod:`.compiled`, the same trajectories to about 1e-12; the recording's outputs keep the
    reference model), except for a stick-slip rover (reset-integrator stiction), whose sweep is
    decided by the last bits (a breakaway earlier or later by 1e-12 moves the whole stick-slip
    pattern), so that its data stay the reference integration's exactly."""
    if any(isinstance(e, injected.ResetIntegratorStiction) for e in model.elements):
        return model
    return _compiled(model)


#: RK4 substeps per 10 ms output sample of a sweep: 2 (5 ms), and 4 (2.5 ms) for a stick-slip
#: rover. The reset integrator's switching state (4 ms) is not resolved at 5 ms: there the
#: integration chatters into a sawtooth of about 0.37 s that the converged trajectory does not
#: have (a 20 s sweep: 9.9 mrad from a 0.25 ms integration at 5 ms, 0.07 mrad at 2.5 ms; Dahl
#: friction is converged at 5 ms)
SWEEP_SUBSTEPS = 2
SWEEP_SUBSTEPS_STICK_SLIP = 4


def _sweep_substeps(model: CornerModel) -> int:
    if any(isinstance(e, injected.ResetIntegratorStiction) for e in model.elements):
        return SWEEP_SUBSTEPS_STICK_SLIP
    return SWEEP_SUBSTEPS


def _static_stiffness(model: CornerModel, theta: float, d: float) -> float:
    e = 1e-5
    q = [float(model.generalized_force(model.snapshot(np.array(theta + s), 0.0, d, 0.0))) for s in (e, -e)]
    return -(q[0] - q[1]) / (2 * e)


def _capacity(model: CornerModel) -> float:
    cap = np.inf
    for e in stateful_elements(model):
        if isinstance(e, injected.DahlFriction):
            cap = min(cap, e.level_up, e.level_down)
        elif isinstance(e, injected.ResetIntegratorStiction):
            cap = min(cap, e.breakaway)
    return float(cap)


def _impulse_starts(model: CornerModel, angles_deg: Sequence[float], rng: np.random.Generator,
                    pre: float) -> dict:
    """Actuator lengths, start angles and onsets of a protocol's impulse runs (the random draws
    in their order: the stuck offsets of a stateful rover, then the onsets)."""
    g = model.geometry
    d = np.array([float(g.actuator_length(np.radians(a), 0.0)[0]) for a in angles_deg])
    th_eq = np.array([equilibrium(model, di) for di in d])
    th0 = th_eq.copy()
    if stateful_elements(model):
        cap = _capacity(model)
        k = np.array([_static_stiffness(model, t, di) for t, di in zip(th_eq, d)])
        th0 = th_eq + rng.uniform(-0.8, 0.8, d.size) * cap / k
    onset = pre + rng.uniform(-0.05, 0.05, d.size)
    return {"d": d, "theta_eq": th_eq, "theta0": th0, "onset": onset}


def _integrate_impulses(model: CornerModel, info: dict, magnitudes, durations, t_end: float) -> Trajectory:
    d, th0, onset = info["d"], info["theta0"], info["onset"]
    stateful = stateful_elements(model)
    if stateful:
        q_other = model.generalized_force(model.snapshot(th0, np.zeros_like(th0), d, np.zeros_like(d)))
        for e in stateful:
            e.initial_torque = -q_other
    inputs = Inputs(lambda t: (d, np.zeros_like(d)), pulse(np.asarray(magnitudes), np.asarray(durations), onset))
    return simulate(compiled(model), inputs, th0, 0.0, t_end, dt_out=0.01, substeps=10 if stateful else 4)


def simulate_impulses(model: CornerModel, angles_deg: Sequence[float], magnitudes, durations,
                      rng: np.random.Generator, pre: float = 1.0, post: float = 2.8) -> tuple[Trajectory, dict]:
    """All impulse runs of a protocol in one batched integration."""
    info = _impulse_starts(model, angles_deg, rng, pre)
    return _integrate_impulses(model, info, magnitudes, durations, pre + post + 0.1), info


def _member(traj: Trajectory, i: int) -> Trajectory:
    return Trajectory(traj.t, traj.theta[:, i], traj.theta_dot[:, i], traj.d[:, i], traj.d_dot[:, i],
                      traj.tau[:, i])


def _take(traj: Trajectory, i: int, n: int) -> Trajectory:
    """Member i of a batched trajectory, its first n samples."""
    return Trajectory(traj.t[:n], traj.theta[:n, i], traj.theta_dot[:n, i], traj.d[:n, i], traj.d_dot[:n, i],
                      traj.tau[:n, i])


def _n_out(t_end: float, dt_out: float = 0.01) -> int:
    return int(round(t_end / dt_out)) + 1


def generate_many(p: CornerParams, effect, jobs: Sequence[tuple[Protocol, int]],
                  sensors: SensorModel = SensorModel(), plugins: Sequence[Any] = ()) -> list[Dataset]:
    """SYNTHETIC data of several protocols of the same rover (e.g. the training and the held-out
    one), each ``(protocol, seed)`` as :func:`generate` makes it, with the same random draws
    in the same order: the sweeps of all protocols are integrated as one batch, and so are
    their impulse runs, so the rover is simulated twice instead of twice per protocol (the
    integration is member-wise: a member of a batch follows the same steps as alone)."""
    rngs = [np.random.default_rng(sd) for _, sd in jobs]
    sens = sensor_model(effect_list(effect), sensors)
    outs = [Dataset() for _ in jobs]
    sw = [j for j, (pr, _) in enumerate(jobs) if pr.sweep_cycles > 0]
    if sw:
        m_lc = rover(p, effect, True, plugins)
        scs = {j: sweep_scenario(m_lc, jobs[j][0].sweep_cycles, jobs[j][0].sweep_period,
                                 jobs[j][0].sweep_range_deg) for j in sw}
        acts = [scs[j].inputs.actuator for j in sw]

        def actuator(t: float):
            v = [a(t) for a in acts]
            return np.array([float(x[0]) for x in v]), np.array([float(x[1]) for x in v])
        t_end = max(scs[j].duration for j in sw)
        traj = simulate(compiled(m_lc), Inputs(actuator), np.array([scs[j].theta0 for j in sw]), 0.0, t_end,
                        dt_out=0.01, substeps=_sweep_substeps(m_lc))
        for i, j in enumerate(sw):
            pr = jobs[j][0]
            rec = record(m_lc, scs[j], sens, seed=int(rngs[j].integers(1 << 31)),
                         traj=_take(traj, i, _n_out(scs[j].duration)))
            outs[j] = outs[j] + from_recording(rec, name=f"sweep-{pr.sweep_period:.0f}s")
    im = [j for j, (pr, _) in enumerate(jobs) if len(pr.impulse_angles_deg)]
    if im:
        m_see = rover(p, effect, False, plugins)
        mags, durs, infos = [], [], []
        for j in im:
            pr, n = jobs[j][0], len(jobs[j][0].impulse_angles_deg)
            mags.append(rngs[j].uniform(*pr.magnitude_range, n))
            durs.append(rngs[j].uniform(*pr.duration_range, n))
            infos.append(_impulse_starts(m_see, pr.impulse_angles_deg, rngs[j], pr.pre))
        info = {k: np.concatenate([x[k] for x in infos]) for k in ("d", "theta_eq", "theta0", "onset")}
        t_end = max(jobs[j][0].pre + jobs[j][0].post + 0.1 for j in im)
        traj = _integrate_impulses(m_see, info, np.concatenate(mags), np.concatenate(durs), t_end)
        col = 0
        for j, inf in zip(im, infos):
            pr = jobs[j][0]
            n_out = _n_out(pr.pre + pr.post + 0.1)
            for i, a in enumerate(pr.impulse_angles_deg):
                tj = _take(traj, col + i, n_out)
                sc = Scenario("impulse", tj.t[-1], Inputs(lambda t: (0.0, 0.0)), float(inf["theta0"][i]),
                              description=f"SYNTHETIC obstacle impulse at {a} deg", params={"theta_deg": a})
                rec = record(m_see, sc, sens, seed=int(rngs[j].integers(1 << 31)), traj=tj)
                outs[j] = outs[j] + from_recording(rec, name=f"impulse-{a:g}deg", post=pr.post - 0.3)
            col += len(pr.impulse_angles_deg)
    return outs


def generate(p: CornerParams, effect, protocol: Protocol,
             seed: int, sensors: SensorModel = SensorModel(), plugins: Sequence[Any] = (),
             recordings: list | None = None) -> Dataset:
    """SYNTHETIC data of one protocol. ``effect`` = (injected effect name, parameters), a list of
    them, or None; sensor and timing errors (:mod:`sensor_effects`) go into ``sensors``.
    The returned data carry no label of the effect; ``recordings`` (if a list) receives the raw
    :class:`Recording` objects (for writing bags). Several protocols of one rover:
    :func:`generate_many` (one batched simulation for all of them)."""
    rng = np.random.default_rng(seed)
    sensors = sensor_model(effect_list(effect), sensors)
    out = Dataset()
    if protocol.sweep_cycles > 0:
        m_lc = rover(p, effect, True, plugins)
        sc = sweep_scenario(m_lc, protocol.sweep_cycles, protocol.sweep_period, protocol.sweep_range_deg)
        traj = simulate(compiled(m_lc), sc.inputs, sc.theta0, 0.0, sc.duration, dt_out=0.01,
                        substeps=_sweep_substeps(m_lc))
        rec = record(m_lc, sc, sensors, seed=int(rng.integers(1 << 31)), traj=traj)
        if recordings is not None:
            recordings.append(rec)
        out = out + from_recording(rec, name=f"sweep-{protocol.sweep_period:.0f}s")
    if len(protocol.impulse_angles_deg):
        m_see = rover(p, effect, False, plugins)
        n = len(protocol.impulse_angles_deg)
        mags = rng.uniform(*protocol.magnitude_range, n)
        durs = rng.uniform(*protocol.duration_range, n)
        traj, info = simulate_impulses(m_see, protocol.impulse_angles_deg, mags, durs, rng,
                                       protocol.pre, protocol.post)
        for i, a in enumerate(protocol.impulse_angles_deg):
            sc = Scenario("impulse", traj.t[-1], Inputs(lambda t: (0.0, 0.0)), float(info["theta0"][i]),
                          description=f"SYNTHETIC obstacle impulse at {a} deg",
                          params={"theta_deg": a})
            rec = record(m_see, sc, sensors, seed=int(rng.integers(1 << 31)), traj=_member(traj, i))
            if recordings is not None:
                recordings.append(rec)
            out = out + from_recording(rec, name=f"impulse-{a:g}deg", post=protocol.post - 0.3)
    return out
