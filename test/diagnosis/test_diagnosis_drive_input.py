"""The drive-input sweep channel: the drive's length in, the swingarm angle and the member force
out, friction with memory integrated sample by sample. All data here are SYNTHETIC (simulated by
the physics core the diagnosis shares: for the nominal model that shows self-consistency only);
the stiction data come from the injected reset integrator, another law than the candidate."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.diagnosis import generate as G
from vertex_suspension.diagnosis.engine import library
from vertex_suspension.diagnosis.memory import LuGreStiction
from vertex_suspension.diagnosis.model import (DI_GRID, Evaluator, Item, drive_input_sweep,
                                               supports_drive_input)
from vertex_suspension.model.dynamics import simulate
from vertex_suspension.sim.synthetic import sweep_scenario


def _rms(z) -> float:
    return float(np.sqrt(np.mean(np.square(z))))


@pytest.fixture(scope="module")
def clean(fr):
    return G.generate(fr, None, G.SMALL_TRAIN, seed=31)


@pytest.fixture(scope="module")
def stuck(fr):
    """Sweeps only (the short protocols' 32 s and 28 s): the channel reads no impulse run."""
    tr = G.Protocol(sweep_period=G.SMALL_TRAIN.sweep_period, impulse_angles_deg=())
    ho = G.Protocol(sweep_period=G.SMALL_HOLDOUT.sweep_period, impulse_angles_deg=())
    return G.generate_many(fr, ("stiction", {"breakaway": 300.0}), [(tr, 32), (ho, 33)])


def test_nominal_drive_input_channel_reproduces_the_sweep_channel_on_clean_data(fr, clean):
    """Regression: effect-free SYNTHETIC sweep, nominal model. With the drive's length as the
    input, the predicted load-cell force misfits at the sweep channel's level (that channel
    takes the measured angle as the input) and the predicted angle lies within the encoder's
    quantisation of the measured one."""
    assert clean.synthetic
    ev = Evaluator(fr, clean, library(["stiction"]))
    p0 = ev.problem([])
    sweep = ev.evaluate([Item(p0, p0.null.copy(), True, [])])[0]["qs"]
    di = ev.drive_input(p0, p0.null.copy())
    assert di is not None and len(di) == 1
    f_new, f_old = _rms(di[0]["force"]), _rms(sweep)
    assert f_old < 1.2                                          # the baseline is at the noise
    assert abs(f_new - f_old) < 0.15 * f_old, (f_new, f_old)
    assert _rms(di[0]["angle"]) < 0.5
    # the stiction candidate at its null is the nominal model, exactly
    pr = ev.problem(["stiction"])
    dn = ev.drive_input(pr, pr.null.copy())
    assert np.array_equal(dn[0]["force"], di[0]["force"]) and np.array_equal(dn[0]["angle"], di[0]["angle"])


def test_a_stuck_arm_holds_while_the_drive_moves_then_slips(fr):
    """The stateful integration on a linear balance: the equilibrium moves up and back down
    (the drive's travel, 0.25 mrad per sample); the arm is held back until the balance's
    moment reaches the friction's level (the presliding bristle gives a little), then follows
    at that level, and after the reversal stands still until the moment has swung to the
    other side: a hysteresis of width 2 peak / k about the equilibrium. The member without
    friction takes the equilibrium exactly; members are independent."""
    k = 2.0e4                                                   # N m/rad
    up = np.linspace(0.0, 0.05, 200)
    eq = np.concatenate([up, up[::-1]])[None, :].repeat(2, axis=0)
    peak = np.array([[200.0], [0.0]])
    e = LuGreStiction(fr, peak=peak, ratio=np.full((2, 1), 0.5), velocity=np.full((2, 1), 0.1))
    assert supports_drive_input([e]) and DI_GRID[-1] >= 0.5
    th = drive_input_sweep([e], eq, np.full(eq.shape, k), h=0.05)
    assert np.array_equal(th[1], eq[1])                         # no friction: the equilibrium
    hold = peak[0, 0] / k                                       # 10 mrad
    lag = (eq[0] - th[0]) / hold
    first = int(np.argmax(lag > 0.9))
    assert 0 < first < 100 and th[0, first] - th[0, 0] < 0.35 * hold     # held back at the start
    assert np.all((lag[100:200] > 0.9) & (lag[100:200] < 1.05))         # up: at the friction level
    assert np.ptp(th[0, 200:240]) < 0.1 * hold                 # reversal: stands while the drive moves a hold
    assert np.all((lag[-50:] < -0.9) & (lag[-50:] > -1.05))             # down: held back the other way


def test_stick_slip_rover_sweep_is_integrated_to_convergence(fr):
    """The generator's sweep step for a stick-slip rover (reset-integrator stiction) agrees with
    a step half as long to a fraction of an encoder count; at the 5 ms step used before, the
    switching state chattered into a sawtooth that the converged trajectory does not have."""
    m = G.rover(fr, ("stiction", {"breakaway": 300.0}), True)
    sc = sweep_scenario(m, 1.0, 32.0, (-10.63, 35.90))
    n = G._sweep_substeps(m)
    a = simulate(m, sc.inputs, sc.theta0, 0.0, 5.0, dt_out=0.01, substeps=n)
    b = simulate(m, sc.inputs, sc.theta0, 0.0, 5.0, dt_out=0.01, substeps=2 * n)
    count = 2.0 * np.pi / 2**13
    assert np.max(np.abs(np.ravel(a.theta) - np.ravel(b.theta))) < 0.2 * count
    c = simulate(m, sc.inputs, sc.theta0, 0.0, 5.0, dt_out=0.01, substeps=2)       # the 5 ms step
    assert np.max(np.abs(np.ravel(c.theta) - np.ravel(b.theta))) > 2.0 * count
    assert G._sweep_substeps(G.rover(fr, None, True)) == G.SWEEP_SUBSTEPS     # others unchanged


def test_candidate_in_the_drive_input_channel_shrinks_the_stiction_misfit(fr, stuck):
    """SYNTHETIC short sweeps of the reset-integrator rover (training 32 s, held out 28 s): the
    nominal model's drive-input channel misfits the angle (the arm held back by friction) and
    the force; the stateful candidate, its breakaway peak chosen on the training sweep from a
    coarse grid, shrinks both on the held-out sweep. (How much: docs section 5b - a share, not
    the 70 % of the target: the injected law's release of its hold is not a LuGre form.)"""
    tr, ho = stuck
    lib = library(["stiction"])
    ev_t, ev_h = Evaluator(fr, tr, lib), Evaluator(fr, ho, lib)
    pr, p0 = ev_t.problem(["stiction"]), ev_t.problem([])

    def x(peak):
        v = pr.null.copy()
        v[pr.names.index("stiction.peak")] = peak
        v[pr.names.index("stiction.ratio")] = 0.35
        v[pr.names.index("stiction.velocity")] = 0.001
        return v

    def cost(ev, pb, v):
        d = ev.drive_input(pb, v)
        return float(sum(np.sum(c["angle"] ** 2) + np.sum(c["force"] ** 2) for c in d))
    base_t = cost(ev_t, p0, p0.null.copy())
    best = min((150.0, 300.0, 450.0), key=lambda pk: cost(ev_t, pr, x(pk)))
    assert cost(ev_t, pr, x(best)) < 0.85 * base_t
    base_h = ev_h.drive_input(p0, p0.null.copy())[0]
    fit_h = ev_h.drive_input(pr, x(best))[0]
    assert _rms(base_h["angle"]) > 5.0                          # the held-back arm: a clear angle gap
    assert _rms(fit_h["angle"]) < 0.9 * _rms(base_h["angle"])
    assert _rms(fit_h["force"]) < 0.9 * _rms(base_h["force"])


def test_stateful_candidate_removes_most_of_a_slow_sweeps_stiction_gap(fr):
    """SYNTHETIC 60 s sweep (the blind test's training sweep, no impulse runs) of the
    reset-integrator rover, integrated to convergence: below the speed at which the injected law
    lets go of its hold (about 75 mrad/s at 300 N m; this sweep peaks near 41 mrad/s) it holds
    the arm back at its breakaway level, a hysteresis the LuGre candidate describes. Fitted in
    the sweep channel on the first two thirds of the sweep (in time), it removes at least 70 %
    of the gap of the last third, which it has not seen, and its peak lies near the breakaway.
    (The candidate alone against the nominal model: the selection among all candidates is the
    engine's, measured in docs section 5c.)"""
    from scipy.optimize import least_squares

    from vertex_suspension.diagnosis.data import Dataset

    d = G.generate(fr, ("stiction", {"breakaway": 280.0}), G.Protocol(impulse_angles_deg=()), seed=41)
    s = d.sweeps[0]
    assert s.synthetic and np.max(np.abs(s.theta_dot)) < 0.06
    cut = s.t[0] + 2.0 / 3.0 * (s.t[-1] - s.t[0])
    lib = library(["stiction"])
    ev_t = Evaluator(fr, Dataset([s.part(s.t <= cut, "first two thirds")], []), lib)
    ev_h = Evaluator(fr, Dataset([s.part(s.t > cut, "last third")], []), lib)
    pr, p0 = ev_t.problem(["stiction"]), ev_t.problem([])
    names = [pr.names.index(f"stiction.{k}") for k in ("peak", "ratio", "velocity")]

    def xs(v):
        x = pr.null.copy()
        x[names] = v
        return x

    def res(ev, problem, x):
        return ev.evaluate([Item(problem, x, True, [])])[0]["qs"]

    def gap(z):
        return float(np.sqrt(max(np.mean(z**2) - 1.0, 0.0)))
    lo, hi = [pr.lo[i] for i in names], [pr.hi[i] for i in names]
    best = min((least_squares(lambda v: res(ev_t, pr, xs(v)), x0, bounds=(lo, hi), diff_step=1e-3, max_nfev=30)
                for x0 in ([200.0, 0.3, 0.05], [400.0, 0.5, 0.1])), key=lambda r: r.cost)
    g0 = gap(res(ev_h, p0, p0.null.copy()))
    g1 = gap(res(ev_h, pr, xs(best.x)))
    assert g0 > 20.0                                            # a clear held-out gap to remove
    assert g1 < 0.3 * g0, (g0, g1)
    assert 200.0 < best.x[0] < 400.0


def test_stiction_holds_go_with_the_peak(fr):
    """A holding torque is capped at the peak, so at a zero peak the candidate applies no torque
    whatever its holds: the holds are declared shape parameters, so that an effect whose peak
    drops out (within 2 sigma of zero) leaves the selection instead of staying as the nominal
    model under the effect's name."""
    from vertex_suspension.diagnosis.model import Spec

    e = LuGreStiction(fr, peak=np.array([0.0, 0.0]), hold=np.array([80.0, -20.0]))
    e.advance(np.array([1e-4, -2e-4]), np.array([0.01, -0.02]))
    assert np.all(e.torque() == 0.0)
    spec = Spec.of("stiction", LuGreStiction)
    assert "hold" in spec.events and "hold" in spec.shape and "peak" not in spec.shape
