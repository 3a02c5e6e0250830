"""Candidates with memory (stateful friction): the law, its evaluation in both channels, and
its independence from the injected stiction. All data here are SYNTHETIC."""
from __future__ import annotations

import math

import numpy as np
import pytest

from vertex_suspension.diagnosis import candidates as C
from vertex_suspension.diagnosis import generate as G
from vertex_suspension.diagnosis.data import Dataset, ImpulseRun, SweepData
from vertex_suspension.diagnosis.engine import _initial_nuisance, library
from vertex_suspension.diagnosis.fit import FitState, lockstep_lm
from vertex_suspension.diagnosis.memory import LuGreStiction
from vertex_suspension.diagnosis.model import Evaluator, Item
from vertex_suspension.sim import injected as I


def _drive(e, path, dt=0.005):
    """Advance a stateful candidate along an angle path; its torque after each step."""
    out = []
    for a, b in zip(path[:-1], path[1:]):
        e.advance(np.array(b - a), np.array((b - a) / dt))
        out.append(float(np.ravel(e.torque())[0]))
    return np.array(out)


def test_stiction_candidate_carries_a_state_and_the_null_is_exact(fr):
    assert C.CANDIDATES["stiction"] is LuGreStiction and LuGreStiction.stateful
    e = LuGreStiction(fr)                        # at the null: no torque, whatever the path
    path = np.radians(np.concatenate([np.linspace(0, 5, 200), np.linspace(5, 2, 100)]))
    assert np.all(_drive(e, path) == 0.0)


def test_memory_same_angle_other_torque_by_history(fr):
    """Rate-independent hysteresis: at the same angle and rate magnitude the torque opposes
    the direction it came from; standing still, the torque is held (the stuck bristle)."""
    e = LuGreStiction(fr, peak=np.array(200.0), ratio=np.array(0.2), velocity=np.array(0.02))
    up = np.radians(np.linspace(0.0, 4.0, 400))
    q_up = _drive(e, up, dt=0.001)                                     # 0.17 rad/s
    assert q_up[-1] == pytest.approx(-0.2 * 200.0, rel=0.05)          # sliding up: the running level
    held = _drive(e, np.full(50, up[-1]))
    assert np.allclose(held, q_up[-1])                                # stuck: the torque stays
    small = _drive(e, up[-1] - np.radians(np.linspace(0.0, 0.02, 5)), dt=10.0)     # 0.35 mrad back
    assert small[-1] > q_up[-1] + 40.0                                # presliding: a stiff spring back
    e2 = LuGreStiction(fr, peak=np.array(200.0), ratio=np.array(0.2), velocity=np.array(0.02))
    q_down = _drive(e2, up[::-1], dt=0.001)
    assert q_down[-1] == pytest.approx(+0.2 * 200.0, rel=0.05)
    # slow reversal: the breakaway peak is reached before the running level
    e3 = LuGreStiction(fr, peak=np.array(200.0), ratio=np.array(0.2), velocity=np.array(0.02))
    q_slow = _drive(e3, np.radians(np.linspace(0.0, 0.5, 200)), dt=1.0)
    assert -q_slow.min() > 0.9 * 200.0


def _injected_torque(inj, theta, w, dt):
    """The injected stateful law's torque along an angle path (its own fine explicit integration)."""
    k0 = type("K", (), {"theta": theta[:1], "theta_dot": w[:1]})()
    z = np.asarray(inj.initial_state(k0), float)[:, 0]
    q = np.empty(theta.size)
    for i in range(theta.size):
        k = type("K", (), {"theta": np.array([theta[i]]), "theta_dot": np.array([w[i]])})()
        q[i] = float(np.ravel(inj.generalized_force_state(k, z[:, None]))[0])
        z = z + dt * np.asarray(inj.state_derivative(k, z[:, None]), float)[:, 0]
    return q


def _best_lugre_misfit(fr, theta, w, q_inj, sel, every: int = 2) -> float:
    """The best LuGre fit's RMS misfit (in units of the injected torque's scatter); the
    candidate is advanced on every ``every``-th sample (its update is exact for any step)."""
    from scipy.optimize import least_squares
    theta, w, q_inj = theta[::every], w[::every], q_inj[::every]
    sel = slice(sel.start // every, None, max(sel.step // every, 1))

    def res(x):
        e = LuGreStiction(fr, peak=np.array(x[0]), ratio=np.array(x[1]), velocity=np.array(x[2]))
        q = [0.0]
        for i in range(1, theta.size):
            e.advance(np.array(theta[i] - theta[i - 1]), np.array(w[i]))
            q.append(float(np.ravel(e.torque())[0]))
        return (np.array(q)[sel] - q_inj[sel]) / np.std(q_inj[sel])
    starts = ([250.0, 0.1, 0.01], [100.0, 0.5, 0.05])
    best = min((least_squares(res, x0, bounds=([0.0, 0.0, 0.001], [600.0, 0.5, 0.1])) for x0 in starts),
               key=lambda r: r.cost)
    return float(np.sqrt(np.mean(best.fun**2)))


def _path(dt):
    t = np.arange(0.0, 4.0, dt)
    theta = np.radians(2.0 * np.sin(2 * np.pi * t / 3.0) + 0.3 * np.sin(2 * np.pi * t * 1.7))
    return theta, np.gradient(theta, t)


def test_candidate_is_not_the_injected_reset_integrator(fr):
    """Driven along the same angle path (creep, slow-downs, reversals), the best LuGre fit to
    the injected reset-integrator torque leaves a clear residual: another mechanism."""
    dt = 0.001
    theta, w = _path(dt)
    q_inj = _injected_torque(I.make("stiction", {"breakaway": 300.0}, fr), theta, w, dt)
    sel = slice(1000, None, 10)
    assert np.std(q_inj[sel]) > 50.0
    assert _best_lugre_misfit(fr, theta, w, q_inj, sel) > 0.05


def test_candidate_cannot_take_the_injected_dahl_form(fr):
    """The injected friction effect is Dahl friction, i.e. the LuGre law with the running level
    equal to the breakaway level; the candidate's running level is bounded at half of it, so
    its best fit to the Dahl torque along the same path leaves a clear residual."""
    assert LuGreStiction.parameters["ratio"][2] <= 0.5
    dt = 0.001
    theta, w = _path(dt)
    q_inj = _injected_torque(I.make("friction", {"level_up": 120.0, "level_down": 80.0}, fr), theta, w, dt)
    sel = slice(1000, None, 10)
    assert np.std(q_inj[sel]) > 30.0
    assert _best_lugre_misfit(fr, theta, w, q_inj, sel) > 0.05


def _sweep_up_down(fr) -> Dataset:
    th = np.radians(np.concatenate([np.linspace(0.0, 20.0, 60), np.linspace(20.0, 0.0, 60)]))
    t = np.arange(th.size) * 0.2
    w = np.gradient(th, t)
    return Dataset([SweepData("SYNTHETIC up-down", t, th, w, np.zeros(th.size), 5.0, synthetic=True)], [])


def test_sweep_channel_advances_the_state_in_time_order(fr):
    """At the same block angle the stiction torque changes the modelled load-cell force one
    way on the way up and the other way on the way down; the null is the nominal model."""
    ev = Evaluator(fr, _sweep_up_down(fr), library(["stiction"]))
    p0, pr = ev.problem([]), ev.problem(["stiction"])
    x0 = p0.null.copy()
    xs = pr.null.copy()
    xs[pr.names.index("stiction.peak")] = 200.0
    xs[pr.names.index("stiction.ratio")] = 0.3
    f0 = ev.qs_force(p0, x0)[0]
    fn = ev.qs_force(pr, pr.null.copy())[0]
    fs = ev.qs_force(pr, xs)[0]
    assert np.allclose(fn, f0)
    d = fs - f0
    up, down = d[5:55], d[65:115]
    assert np.sign(np.median(up)) == -np.sign(np.median(down))
    assert min(abs(np.median(up)), abs(np.median(down))) > 10.0
    # batched with other members: the same answer (no state shared between members)
    both = ev.evaluate([Item(pr, xs, True, []), Item(pr, pr.null.copy(), True, [])])
    alone = ev.evaluate([Item(pr, xs, True, [])])
    assert np.allclose(both[0]["qs"], alone[0]["qs"])


def _run(fr, theta0: float = math.radians(10.0)) -> Dataset:
    t = np.arange(0.0, 2.5, 0.01)
    return Dataset([], [ImpulseRun("SYNTHETIC run", t, np.full(t.size, theta0), theta0, 0.3, 1e-3,
                                   synthetic=True)])


def test_impulse_channel_integrates_the_state(fr):
    """The held torque sets where the run rests before the impulse (the actuator length is
    solved with it); after the impulse the swingarm stops where friction holds it, away from
    where the memoryless model settles; batching does not mix the members' states."""
    ev = Evaluator(fr, _run(fr), library(["stiction"]))
    p0, pr = ev.problem([]), ev.problem(["stiction"])
    x0 = p0.null.copy()
    xs = pr.null.copy()
    xs[pr.names.index("stiction.peak")] = 300.0
    xs[pr.names.index("stiction.hold[0]")] = 150.0
    th0 = ev.simulate_run(p0, x0, 0)
    thn = ev.simulate_run(pr, pr.null.copy(), 0)
    ths = ev.simulate_run(pr, xs, 0)
    assert np.allclose(thn, th0)
    r = ev.data.impulses[0]
    pre = r.t < 0.25
    assert np.allclose(ths[pre], r.theta0, atol=1e-6)                 # rests where it is held
    assert np.all(np.isfinite(ths))
    tail = r.t > 2.0
    assert np.ptp(ths[tail]) < 0.5 * np.ptp(th0[tail])                 # held: it no longer creeps back
    assert abs(np.mean(ths[tail]) - np.mean(th0[tail])) > np.radians(0.01)
    both = ev.evaluate([Item(pr, xs, False, [0]), Item(p0, x0, False, [0])])
    alone = ev.evaluate([Item(pr, xs, False, [0])])
    assert np.allclose(both[0]["runs"][0], alone[0]["runs"][0])


@pytest.mark.slow
def test_memory_candidate_reduces_the_stiction_misfit_of_impulse_runs(fr):
    """SYNTHETIC impulse runs of the reset-integrator rover (another mechanism than the
    candidate): the stateful candidate, fitted with the per-run holding torques, removes a
    clear share of the nominal model's misfit. (On impulse runs alone the memoryless form does
    about as well: measured 20 % against 27 %; memory helps most beside a sweep, docs section 5b.)"""
    data = G.generate(fr, ("stiction", {"breakaway": 350.0}),
                      G.Protocol(sweep_cycles=0.0, impulse_angles_deg=(9.5, 22.0), post=1.8), seed=8)
    assert data.synthetic
    ev = Evaluator(fr, data, library(["stiction"]))
    p0 = ev.problem([])
    base = FitState(p0, p0.with_nuisance(p0.null, _initial_nuisance(ev)), np.ones(p0.lo.size, bool))
    lockstep_lm(ev, [base], max_iter=8)
    pr = ev.problem(["stiction"])
    starts = []
    for sgn in (-1.0, 1.0):
        x = pr.with_nuisance(pr.null, p0.nuisance(base.x))
        x[pr.names.index("stiction.peak")] = 150.0
        for r in range(ev.R):
            x[pr.names.index(f"stiction.hold[{r}]")] = sgn * 75.0 * (-1) ** r
        starts.append(x)
    fits = lockstep_lm(ev, [FitState(pr, x, np.ones(pr.lo.size, bool)) for x in starts], max_iter=12)
    best = min(fits, key=lambda f: f.cost)
    assert best.cost < 0.85 * base.cost, (best.cost, base.cost)
    v = pr.candidate_values(best.x)["stiction"]
    assert 50.0 < v["peak"] < 600.0 and np.max(np.abs(v["hold"])) > 30.0
