"""Dynamics oracles: energy conservation, statics equal dynamics at rest, regimes, gravity."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.model import units as u
from vertex_suspension.model.dynamics import CornerModel, Inputs, constant_actuator, impulse_torque, simulate
from vertex_suspension.model.statics import equilibrium, quasi_static

from conftest import lossless


@pytest.mark.slow
def test_energy_is_conserved_through_both_spring_regimes(fl):
    model = CornerModel(lossless(fl))
    d = float(model.geometry.actuator_length(np.radians(22.0), 0.0)[0])
    th0 = equilibrium(model, d)
    traj = simulate(model, Inputs(constant_actuator(d)), th0, 2.0, 10.0, dt_out=0.01, substeps=10)
    e = model.energy(traj.theta, traj.theta_dot, traj.d)
    ke = 0.5 * model.mass(traj.theta)[0] * traj.theta_dot**2
    regimes = set(model.regime(traj.snapshots(model)).tolist())
    assert {1, 2} <= regimes and (5 in regimes or 6 in regimes)   # SEE compressed, crossover both sides
    assert np.ptp(e) < 1e-4 * np.ptp(ke)


def test_non_potential_force_shows_as_drift(fl):
    """A printed-style GO law without the preload cross term (errata 1) breaks conservation."""
    from vertex_suspension.model.elements import GOSpring

    class PrintedGO(GOSpring):
        def potential(self, k):                      # eq. 3.17 as printed: no cross term
            return 0.5 * self.go.k_eq * k.go_deflection**2

    p = lossless(fl)
    model = CornerModel(p)
    model.elements = [PrintedGO(p) if e.name == "go_spring" else e for e in model.elements]
    d = float(model.geometry.actuator_length(np.radians(22.0), 0.0)[0])
    th0 = equilibrium(model, d)
    traj = simulate(model, Inputs(constant_actuator(d)), th0, 2.0, 2.0, dt_out=0.01, substeps=10)
    e = model.energy(traj.theta, traj.theta_dot, traj.d)
    ke = 0.5 * model.mass(traj.theta)[0] * traj.theta_dot**2
    assert np.ptp(e) > 1e-2 * np.ptp(ke)


@pytest.mark.slow
def test_statics_equal_dynamics_at_rest(fl):
    """A damped corner released off equilibrium settles where the quasi-static solution says."""
    p = fl.with_values(**{"rover.pivot_friction_Fs_pos": 0.0, "rover.pivot_friction_Fs_neg": 0.0,
                          "rover.pivot_friction_Fc_pos": 0.0, "rover.pivot_friction_Fc_neg": 0.0})
    model = CornerModel(p)
    lo, hi = p.rover.swingarm_range
    targets = np.radians([-8.0, 5.0, 20.0, 38.0])
    d = model.geometry.actuator_length(targets, np.zeros(4))[0]
    eq = np.array([equilibrium(model, di) for di in d])
    traj = simulate(model, Inputs(lambda t: (d, np.zeros(4))), eq + np.radians(1.5), 0.0, 8.0,
                    dt_out=0.01, substeps=10)
    settled = traj.theta[-1]
    np.testing.assert_allclose(np.degrees(settled), np.degrees(eq), atol=0.01)
    qs = quasi_static(model, settled)
    np.testing.assert_allclose(qs.d, d, atol=1e-5)         # the static solution needs this very d
    assert np.all(np.abs(traj.theta_dot[-1]) < 1e-3)


def test_impulse_excites_and_decays(fl):
    model = CornerModel(fl)
    d = float(model.geometry.actuator_length(np.radians(15.0), 0.0)[0])
    th0 = equilibrium(model, d)
    traj = simulate(model, Inputs(constant_actuator(d), impulse_torque(3000.0, 0.1, 0.2)), th0, 0.0, 4.0)
    dev = np.degrees(traj.theta - th0)
    assert dev.max() > 1.0                                   # the wheel is pushed up
    assert abs(dev[-1]) < 0.2 * dev.max()                    # and the corner settles back
    assert np.all(dev[traj.t < 0.2] == 0.0)                  # nothing moves before the impulse


def test_planet_g_moves_the_zero_force_angle(fr):
    """Under lunar gravity the GO spring overwhelms the weight: the SEE is in tension at 9.23 deg."""
    earth = quasi_static(CornerModel(fr), np.radians([9.23])).member_force[0]
    moon_p = fr.replace(rover=fr.rover.__class__(**{**fr.rover.__dict__, "planet_g": 0.1654}))
    moon = quasi_static(CornerModel(moon_p), np.radians([9.23])).member_force[0]
    assert abs(earth) < 5.0 * u.LBF
    assert moon > 300.0 * u.LBF
