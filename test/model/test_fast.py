"""The compiled fast path against the reference model (the oracle): accelerations, trajectories,
batches, quasi-statics, energy, failures that must be reported, and a read-only numba cache."""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vertex_suspension.model import fast
from vertex_suspension.model.dynamics import (CornerModel, Inputs, constant_actuator, impulse_torque, simulate,
                                        sweep_actuator)
from vertex_suspension.model.statics import equilibrium, quasi_static

from conftest import lossless

ROOT = Path(__file__).resolve().parents[2]

#: direction-split coefficients that differ by side, and nonzero (also negative) exponents
SPLIT = {
    "go.damping_exp_pos": -0.3, "go.damping_exp_neg": 0.4,
    "go.damping_coeff_neg": 2500.0,
    "sea.damping_exp_pos": 0.5, "sea.damping_exp_neg": -0.2,
    "sea.damping_coeff_pos": 4000.0, "sea.damping_coeff_neg": 1500.0,
    "sea.bushing_damp_pos": 3000.0, "sea.bushing_damp_neg": 9000.0,
    "rover.upper_bushing_damp_pos": 5000.0, "rover.upper_bushing_damp_neg": 12000.0,
    "rover.pivot_friction_Fs_neg": 150.0, "rover.pivot_friction_Fc_neg": 90.0,
    "rover.pivot_friction_vs_neg": 0.08, "rover.pivot_friction_sigma_neg": 400.0,
    "rover.pivot_friction_delta_pos": 1.5, "rover.pivot_friction_delta_neg": 0.7,
}


def _variants(p):
    return [p, p.with_values(**SPLIT)]


def _random_states(model, rng, n=300):
    """theta over the travel and past the hard stop, phi from slightly negative to past phi_max."""
    p = model.params
    lo, hi = p.rover.swingarm_range
    theta = rng.uniform(lo - 0.02, hi + 0.04, n)
    phi = rng.uniform(-0.06, p.sea.phi_max + 0.1, n)
    d = model.geometry.actuator_length(theta, phi)[0]
    return theta, rng.uniform(-3.0, 3.0, n), d, rng.uniform(-0.15, 0.15, n), rng.uniform(-4000.0, 4000.0, n)


# ---------------------------------------------------------------------------------------------
# (a) acceleration
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("corner", ["fr", "fl"])
def test_acceleration_equals_reference(config, corner, rng):
    for p in _variants(config.corner(corner)):
        model = CornerModel(p)
        pv = fast.pack(p)
        theta, om, d, dd, tau = _random_states(model, rng)
        ref = model.acceleration(0.0, theta, om, d, dd, tau)
        got = fast.acceleration_array(theta, om, d, dd, tau, pv)
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)
        # the scalar kernel itself, not only its loop
        for i in range(0, theta.size, 37):
            assert fast.acceleration(theta[i], om[i], d[i], dd[i], tau[i], pv) == pytest.approx(ref[i], rel=1e-10)
        # the sample reaches every branch of every law
        k = model.snapshot(theta, om, d, dd, 0.0, tau)
        assert k.reachable.all()
        assert (k.see_delta > 0).any() and (k.see_delta < 0).any()
        assert (k.phi > p.sea.phi_max).any() and (k.phi < 0).any()
        assert (theta > p.rover.swingarm_range[1]).any()
        xc = p.go.crossover_deflection
        assert (k.go_deflection > xc).any() and (k.go_deflection < xc).any()
        assert (om > 0).any() and (om < 0).any() and (k.phi_dot > 0).any() and (k.phi_dot < 0).any()


def test_mass_equals_reference(fl, rng):
    model = CornerModel(fl)
    pv = fast.pack(fl)
    theta = rng.uniform(-0.3, 0.9, 20)
    m_ref, dm_ref = model.mass(theta)
    got = np.array([fast.mass(t, pv) for t in theta])
    np.testing.assert_allclose(got[:, 0], m_ref, rtol=1e-13)
    np.testing.assert_allclose(got[:, 1], dm_ref, rtol=1e-12)


def test_unreachable_state_is_nan(fl):
    model = CornerModel(fl)
    theta = np.array([0.1, 0.3])
    d = np.array([5.0, 0.01])                      # far too long, far too short for the loop
    assert not model.geometry.phi(theta, d).reachable.any()
    got = fast.acceleration_array(theta, 0.0, d, 0.0, 0.0, fl)
    assert np.isnan(got).all()                     # the reference clips and returns numbers


@pytest.mark.parametrize("flip_sense,flip_branch", [(True, False), (False, True), (True, True)])
def test_lever_sense_and_branch_conventions(fl, rng, flip_sense, flip_branch):
    """The bundled geometry has sense = branch = +1; the other signs of both conventions
    (a mirrored lever, the other circle intersection) must follow the reference too."""
    model = CornerModel(fl)
    g = model.geometry
    assert g.sense == 1.0 and g.branch == 1.0
    model.geometry = dataclasses.replace(g, sense=-g.sense if flip_sense else g.sense,
                                         branch=-g.branch if flip_branch else g.branch)
    pv = fast.pack(fl)
    pv[fast.I_SENSE], pv[fast.I_BRANCH] = model.geometry.sense, model.geometry.branch
    theta, om, d, dd, tau = _random_states(model, rng)
    assert model.geometry.phi(theta, d).reachable.all()
    np.testing.assert_allclose(fast.acceleration_array(theta, om, d, dd, tau, pv),
                               model.acceleration(0.0, theta, om, d, dd, tau), rtol=1e-10, atol=1e-10)
    th = np.linspace(*fl.rover.swingarm_range, 40)
    np.testing.assert_allclose(fast.quasi_static_fast(pv, th).phi, quasi_static(model, th).phi, rtol=0, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# (b) trajectories
# ---------------------------------------------------------------------------------------------
def test_simulate_fast_equals_reference_impulse(fl):
    model = CornerModel(fl)
    d = float(model.geometry.actuator_length(np.radians(15.0), 0.0)[0])
    th0 = equilibrium(model, d)
    inputs = Inputs(constant_actuator(d), impulse_torque(3000.0, 0.1, 0.2))
    ref = simulate(model, inputs, th0, 0.0, 1.0)
    got = fast.simulate_fast(fl, th0, 0.0, 1.0, actuator=inputs.actuator, torque=inputs.wheel_torque)
    assert np.degrees(np.ptp(ref.theta)) > 1.0                     # the impulse moves the corner
    np.testing.assert_array_equal(got.t, ref.t)
    np.testing.assert_allclose(got.theta, ref.theta, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.theta_dot, ref.theta_dot, rtol=0, atol=1e-9)
    for name in ("d", "d_dot", "tau"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name))


def test_simulate_fast_equals_reference_sweep_split_laws(fr):
    """Moving actuator (d_dot != 0), direction-split laws, coarser output and substeps."""
    p = fr.with_values(**SPLIT)
    model = CornerModel(p)
    g = model.geometry
    d_lo, d_hi = (float(g.actuator_length(np.radians(a), 0.0)[0]) for a in (5.0, 30.0))
    d_lo, d_hi = min(d_lo, d_hi), max(d_lo, d_hi)
    th0 = equilibrium(model, d_hi)
    inputs = Inputs(sweep_actuator(d_lo, d_hi, 1.6, t0=0.1), impulse_torque(-2500.0, 0.05, 0.5))
    ref = simulate(model, inputs, th0, 0.5, 1.0, dt_out=0.02, substeps=20)
    got = fast.simulate_fast(p, th0, 0.5, 1.0, dt_out=0.02, substeps=20, inputs=inputs)
    assert np.ptp(ref.d) > 0.5 * (d_hi - d_lo)
    np.testing.assert_allclose(got.theta, ref.theta, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.theta_dot, ref.theta_dot, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(got.d_dot, ref.d_dot)


def test_fast_conserves_energy_over_10s(fl):
    """The reference's energy oracle, applied to a 10 s fast run (dissipation off)."""
    p = lossless(fl)
    model = CornerModel(p)
    d = float(model.geometry.actuator_length(np.radians(22.0), 0.0)[0])
    th0 = equilibrium(model, d)
    traj = fast.simulate_fast(p, th0, 2.0, 10.0, actuator=d)
    e = model.energy(traj.theta, traj.theta_dot, traj.d)
    ke = 0.5 * model.mass(traj.theta)[0] * traj.theta_dot**2
    regimes = set(model.regime(traj.snapshots(model)).tolist())
    assert {1, 2} <= regimes and (5 in regimes or 6 in regimes)
    assert np.ptp(e) < 1e-4 * np.ptp(ke)


# ---------------------------------------------------------------------------------------------
# (c) batches
# ---------------------------------------------------------------------------------------------
def test_batch_equals_one_by_one(fr, fl):
    params = [fl, fr, fl.with_values(**SPLIT), fl.with_values(**{"sea.spring_constant": 1.2 * fl.sea.spring_constant}),
              fr.with_values(**{"go.damping_coeff_pos": 0.5 * fr.go.damping_coeff_pos})]
    d = float(CornerModel(fl).geometry.actuator_length(np.radians(15.0), 0.0)[0])
    th0 = np.array([equilibrium(CornerModel(p), d) for p in params]) + np.linspace(-0.01, 0.01, len(params))
    pvecs = np.stack([fast.pack(p) for p in params])
    act, tau = constant_actuator(d), impulse_torque(3000.0, 0.1, 0.2)
    res = fast.simulate_batch(pvecs, th0, 0.3, 1.5, actuator=act, torque=tau)
    assert res.ok.all() and res.diverged.size == 0 and np.isnan(res.t_fail).all()
    assert res.trajectory.theta.shape == (151, len(params))
    for b, p in enumerate(params):
        one = fast.simulate_fast(p, th0[b], 0.3, 1.5, actuator=act, torque=tau)
        np.testing.assert_allclose(res.trajectory.theta[:, b], one.theta, rtol=0, atol=1e-13)
        np.testing.assert_allclose(res.trajectory.theta_dot[:, b], one.theta_dot, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(res.trajectory.tau[:, b], one.tau)
    # the runs really differ: the batch does not reuse one parameter set
    assert np.ptp(res.trajectory.theta[-1]) > 1e-3
    # CornerParams are accepted directly
    res2 = fast.simulate_batch(params, th0, 0.3, 1.5, actuator=act, torque=tau)
    np.testing.assert_array_equal(res2.trajectory.theta, res.trajectory.theta)


# ---------------------------------------------------------------------------------------------
# (d) failures are reported, never silent
# ---------------------------------------------------------------------------------------------
def test_unreachable_actuator_stops_the_run(fl):
    model = CornerModel(fl)
    d0 = float(model.geometry.actuator_length(np.radians(15.0), 0.0)[0])
    th0 = equilibrium(model, d0)
    t = fast.half_step_times(1.0)
    d = np.where(t < 0.5, d0, d0 + 1.0)             # the actuator 'extends' by 1 m at t = 0.5 s
    assert not model.geometry.phi(th0, d0 + 1.0).reachable
    with pytest.raises(fast.DivergenceError) as err:
        fast.simulate_fast(fl, th0, 0.0, 1.0, actuator=(d, np.zeros_like(d)))
    e = err.value
    assert e.status == fast.STATUS_UNREACHABLE
    assert 0.5 - 0.001 - 1e-12 <= e.t_fail < 0.5     # the substep whose last stage reads t = 0.5
    tr = e.trajectory
    good = tr.t < 0.5 - 1e-9
    assert np.isfinite(tr.theta[good]).all() and np.isnan(tr.theta[~good]).all()
    assert np.isnan(tr.theta_dot[~good]).all()


def test_batch_reports_diverged_runs(fl):
    model = CornerModel(fl)
    d = float(model.geometry.actuator_length(np.radians(15.0), 0.0)[0])
    th0 = equilibrium(model, d)
    pv = fast.pack(fl)
    bad = pv.copy()
    bad[fast.I_FRIC_EPS] = 0.0                      # tanh(0 / 0) at rest: NaN
    pvecs = np.stack([pv, bad, pv])
    th = np.array([th0, th0, th0 + 0.01])
    t = fast.half_step_times(1.0)
    torque = np.where(t < 0.3, 0.0, 100.0)
    with pytest.warns(RuntimeWarning, match=r"1 of 3 runs stopped \(indices \[1\]"):
        res = fast.simulate_batch(pvecs, th, 0.0, 1.0, actuator=d, torque=torque)
    assert res.status.tolist() == [fast.STATUS_OK, fast.STATUS_NONFINITE, fast.STATUS_OK]
    assert res.diverged.tolist() == [1]
    assert res.t_fail[1] == 0.0 and np.isnan(res.t_fail[[0, 2]]).all()
    assert np.isnan(res.trajectory.theta[1:, 1]).all()
    assert np.isfinite(res.trajectory.theta[:, [0, 2]]).all()
    one = fast.simulate_fast(pv, th0 + 0.01, 0.0, 1.0, actuator=d, torque=torque)
    np.testing.assert_allclose(res.trajectory.theta[:, 2], one.theta, rtol=0, atol=1e-13)
    # a non-finite input sample mid-run stops that run there, with the earlier part kept
    torque_nan = torque.copy()
    torque_nan[np.searchsorted(t, 0.6)] = np.nan
    with pytest.raises(fast.DivergenceError) as err:
        fast.simulate_fast(pv, th0, 0.0, 1.0, actuator=d, torque=torque_nan)
    assert err.value.status == fast.STATUS_NONFINITE
    assert 0.6 - 0.001 - 1e-12 <= err.value.t_fail <= 0.6 + 1e-12
    assert np.isfinite(err.value.trajectory.theta[:60]).all()
    assert np.isnan(err.value.trajectory.theta[61:]).all()


def test_input_arrays_must_match_the_grid(fl):
    with pytest.raises(ValueError, match="half-step samples"):
        fast.simulate_fast(fl, 0.2, 0.0, 1.0, actuator=(np.zeros(10), np.zeros(10)))
    with pytest.raises(ValueError, match="shape"):
        fast.simulate_fast(np.zeros(3), 0.2, 0.0, 1.0, actuator=0.5)


# ---------------------------------------------------------------------------------------------
# quasi-static sweep
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("corner,changes", [
    ("fl", {}), ("fr", {}), ("fl", {"load_share": 0.42}),
    ("fl", {"load_share": 0.42, "sea.spring_constant": 7000.0})])   # soft SEE: the lever passes phi_max
def test_quasi_static_fast_equals_bisection(config, corner, changes):
    p = config.corner(corner).with_values(**changes)
    model = CornerModel(p)
    lo, hi = p.rover.swingarm_range
    theta = np.linspace(lo, hi + 0.02, 200)
    ref = quasi_static(model, theta)
    got = fast.quasi_static_fast(p, theta)
    np.testing.assert_allclose(got.phi, ref.phi, rtol=0, atol=1e-9)
    # the bisection stops at a 2.3e-10 rad bracket; the regula falsi inside it must land on
    # the reference's root to rounding, not just somewhere in the bracket
    np.testing.assert_allclose(got.phi, ref.phi, rtol=0, atol=1e-11)
    np.testing.assert_allclose(got.d, ref.d, rtol=0, atol=1e-9)
    scale = np.max(np.abs(ref.member_force))
    np.testing.assert_allclose(got.member_force, ref.member_force, rtol=1e-9, atol=1e-9 * scale)
    np.testing.assert_allclose(got.actuator_force, ref.actuator_force, rtol=1e-9)
    np.testing.assert_allclose(got.go_force, ref.go_force, rtol=1e-12)
    np.testing.assert_allclose(got.sea_moment, ref.sea_moment, rtol=1e-12)
    np.testing.assert_array_equal(got.regime, ref.regime)
    if changes:                                     # the SEE compresses: phi > 0 branch is exercised
        assert np.isin(got.regime, (1, 2)).any()
    if "sea.spring_constant" in changes:            # and the bushing stop beyond phi_max
        assert (got.phi > p.sea.phi_max).any()


def test_quasi_static_fast_refuses_without_equilibrium(fl):
    p = fl.with_values(**{"sea.spring_constant": 1e-6, "sea.bushing_rate": 1e-6})
    with pytest.raises(ValueError, match="no quasi-static equilibrium"):
        quasi_static(CornerModel(p), np.radians([20.0]))
    with pytest.raises(ValueError, match="no quasi-static equilibrium"):
        fast.quasi_static_fast(p, np.radians([20.0]))


# ---------------------------------------------------------------------------------------------
# numba cache
# ---------------------------------------------------------------------------------------------
def test_works_without_a_writable_cache(fl):
    """No usable cache directory: the decorators fall back to plain JIT, the numbers are the same."""
    code = ("import numpy as np; from vertex_suspension.model import fast; "
            "from vertex_suspension.model.params import load_config; "
            "p = load_config().corner('fl'); "
            "assert type(fast.acceleration._cache).__name__ == 'NullCache'; "
            "print(repr(fast.acceleration(0.2, 0.7, 0.5, 0.01, 100.0, fast.pack(p))))")
    env = dict(os.environ, NUMBA_CACHE_LOCATOR_CLASSES="UserProvidedCacheLocator",
               NUMBA_CACHE_DIR=os.devnull + "/no-cache-here", PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    model = CornerModel(fl)
    d = 0.5
    assert model.geometry.phi(np.array(0.2), d).reachable
    ref = float(model.acceleration(0.0, np.array(0.2), np.array(0.7), d, 0.01, 100.0))
    assert float(out.stdout.strip()) == pytest.approx(ref, rel=1e-10)


@pytest.mark.parametrize("corner", ["fr", "fl"])
def test_compiled_force_laws_equal_the_elements(config, corner, rng):
    """The compiled twins of the GO spring and SEE member laws that every kernel shares
    (dynamics, outputs, quasi-static) against the elements' numpy laws, on random deflections
    both sides of each kink, to 1e-10 relative."""
    from vertex_suspension.model.elements import dual_rate_force, see_member_force
    p = config.corner(corner)
    pv = fast.pack(p)
    go_x = rng.uniform(-0.05, 0.3, 2000)
    delta = rng.uniform(-0.01, 0.03, 2000)
    got_go = np.array([fast.go_spring_force(x, pv) for x in go_x])
    got_m = np.array([fast.see_member_law(x, pv) for x in delta])
    ref_m = p.sea.load_cell_rate * delta if p.load_cell else see_member_force(delta, p.sea)
    np.testing.assert_allclose(got_go, dual_rate_force(go_x, p.go), rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(got_m, ref_m, rtol=1e-10, atol=1e-9)
    assert (go_x > p.go.crossover_deflection).any() and (go_x < p.go.crossover_deflection).any()
    assert (delta > 0).any() and (delta < 0).any()


@pytest.mark.parametrize("corner", ["fr", "fl"])
def test_the_lever_angle_is_left_out_only_where_the_force_laws_do_not_need_it(config, corner, rng):
    """The dynamics kernel's snapshot (``exact_phi=False``) leaves the atan2 out where the slope
    test shows the lever short of phi_max: there, and only there, phi is -inf, every other entry
    and the generalized force are the exact snapshot's bit for bit, including states within
    1e-12..1e-6 (relative) of phi_max on either side."""
    for p in _variants(config.corner(corner)):
        model = CornerModel(p)
        pv = fast.pack(p)
        phi_max = p.sea.phi_max
        n = 300
        near = phi_max * (1.0 + rng.choice([-1.0, 1.0], 60) * 10.0 ** rng.uniform(-12, -6, 60))
        phi = np.concatenate([rng.uniform(-0.06, phi_max + 0.1, n - 60), near])
        theta = rng.uniform(*p.rover.swingarm_range, n)
        d = model.geometry.actuator_length(theta, phi)[0]
        om, dd, tau = rng.uniform(-3.0, 3.0, n), rng.uniform(-0.15, 0.15, n), rng.uniform(-4000.0, 4000.0, n)
        skipped = 0
        for i in range(n):
            exact = fast._kinematics_of(theta[i], om[i], d[i], dd[i], pv, True)
            lean = fast._kinematics_of(theta[i], om[i], d[i], dd[i], pv, False)
            assert exact == fast._kinematics(theta[i], om[i], d[i], dd[i], pv)
            if lean[8] == -np.inf:
                skipped += 1
                assert exact[8] < phi_max
            else:
                assert lean[8] == exact[8]
            assert lean[:8] == exact[:8] and lean[9:] == exact[9:]
            assert (fast._forces(theta[i], om[i], tau[i], lean, pv)
                    == fast._forces(theta[i], om[i], tau[i], exact, pv))
        assert skipped > n // 2              # the common case is the cheap one
        assert fast.tan_phi_cut(phi_max) == pytest.approx(np.tan(phi_max), rel=2e-9)
    assert fast.tan_phi_cut(0.0) == 0.0 and fast.tan_phi_cut(1.6) == 0.0
