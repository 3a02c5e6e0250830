"""Force laws against hand-computed values, both sides of every breakpoint, and F = -dV/dx."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.model import units as u
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.model.elements import (GODamper, GOSpring, GravityLoad, LoadCellMember, PivotFriction,
                                        SEEDamping, SEESpring, UpperHardStop, dual_rate_energy,
                                        dual_rate_force, see_member_energy, see_member_force)

IN, LBF = u.IN, u.LBF


def test_dual_rate_hand_values(fl):
    go = fl.go
    xc = 9.3125 * IN
    # below crossover: k_eq (x_p + x) = 133.33 * (1 + 5) = 800 lbf
    assert dual_rate_force(5.0 * IN, go) / LBF == pytest.approx(800.0)
    # above: 133.33 * (1 + 9.3125) + 400 * 1 = 1775 lbf
    assert dual_rate_force(xc + 1.0 * IN, go) / LBF == pytest.approx(1775.0)
    # continuous at crossover, rate changes from 133.33 to 400 lbf/in
    e = 1e-7
    assert dual_rate_force(xc - e, go) == pytest.approx(dual_rate_force(xc + e, go), abs=0.05)
    lo = (dual_rate_force(xc - e, go) - dual_rate_force(xc - 2 * e, go)) / e
    hi = (dual_rate_force(xc + 2 * e, go) - dual_rate_force(xc + e, go)) / e
    assert lo / u.LBF_PER_IN == pytest.approx(133.3333, rel=1e-4)
    assert hi / u.LBF_PER_IN == pytest.approx(400.0, rel=1e-4)
    # preload force at zero deflection: 133.33 lbf (eq. 3.14)
    assert dual_rate_force(0.0, go) / LBF == pytest.approx(133.3333, rel=1e-5)


def test_dual_rate_energy_is_the_force_potential(fl):
    """Errata 1: with the cross term, F = dV/dx on both sides of crossover."""
    x = np.linspace(0.0, 13.0 * IN, 400)
    h = 1e-7
    fd = (dual_rate_energy(x + h, fl.go) - dual_rate_energy(x - h, fl.go)) / (2 * h)
    np.testing.assert_allclose(fd, dual_rate_force(x, fl.go), rtol=1e-6)
    # the printed eq. 3.17 form (no cross term) is not a potential of eq. 3.16
    printed = 0.5 * fl.go.k_eq * x**2
    fd_printed = np.gradient(printed, x)
    assert np.max(np.abs(fd_printed - dual_rate_force(x, fl.go))) > 100.0


def test_see_member_hand_values_and_potential(fl):
    sea = fl.sea
    assert see_member_force(0.0, sea) / LBF == pytest.approx(550.0)                 # strap-held preload
    assert see_member_force(0.1 * IN, sea) / LBF == pytest.approx(550.0 + 40.0)    # spring moves: 400 lbf/in
    assert see_member_force(-0.1 * IN, sea) / LBF == pytest.approx(550.0 - 380.0)  # bushing side 3800 lbf/in
    assert see_member_force(-0.2 * IN, sea) / LBF == pytest.approx(-210.0)         # into tension
    d = np.linspace(-0.5 * IN, 2.0 * IN, 301)
    h = 1e-8
    fd = (see_member_energy(d + h, sea) - see_member_energy(d - h, sea)) / (2 * h)
    np.testing.assert_allclose(fd, see_member_force(d, sea), rtol=1e-6, atol=1e-3)


def _snap(model, theta, theta_dot=0.0, phi=0.05, d_dot=0.0):
    return model.snapshot_at_phi(np.asarray(theta, float), np.full(np.shape(theta), phi), theta_dot, d_dot)


@pytest.mark.parametrize("cls", [GravityLoad, GOSpring, SEESpring, LoadCellMember, UpperHardStop])
def test_conservative_forces_are_minus_the_potential_gradient(fl, cls):
    model = CornerModel(fl)
    el = cls(fl)
    lo, hi = fl.rover.swingarm_range
    theta = np.linspace(lo, hi + 0.05, 40)
    d, _, _ = model.geometry.actuator_length(theta, np.full_like(theta, 0.05))
    h = 1e-7
    v_p = el.potential(model.snapshot(theta + h, 0.0, d, 0.0))
    v_m = el.potential(model.snapshot(theta - h, 0.0, d, 0.0))
    q = el.generalized_force(model.snapshot(theta, 0.0, d, 0.0))
    np.testing.assert_allclose(q, -(v_p - v_m) / (2 * h), rtol=1e-5, atol=1e-4)


def test_see_lever_limit_beyond_phi_max(fl):
    model = CornerModel(fl)
    el = SEESpring(fl)
    below = el.potential(_snap(model, 0.3, phi=fl.sea.phi_max - 1e-3))
    k_over = _snap(model, 0.3, phi=fl.sea.phi_max + 0.01)
    k_at = _snap(model, 0.3, phi=fl.sea.phi_max)
    stop = el.potential(k_over) - see_member_energy(k_over.see_delta, fl.sea)
    r = np.hypot(*fl.sea.pivot_spring_side)
    assert stop == pytest.approx(0.5 * fl.sea.bushing_rate * (r * 0.01) ** 2)
    assert el.potential(k_at) - see_member_energy(k_at.see_delta, fl.sea) == 0.0
    assert below > 0


def test_stribeck_hand_value(fl):
    model = CornerModel(fl)
    el = PivotFriction(fl)
    w = 0.05  # = v_s
    q = el.generalized_force(_snap(model, 0.2, theta_dot=w))
    expect = -2.0 * (150.0 * w + np.tanh(w / 0.005) * (40.0 + 20.0 * np.exp(-1.0)))  # in lbf
    assert q / u.IN_LBF == pytest.approx(expect, rel=1e-9)
    assert el.generalized_force(_snap(model, 0.2, theta_dot=-w)) == pytest.approx(-q)
    assert el.generalized_force(_snap(model, 0.2, theta_dot=0.0)) == 0.0


def test_direction_split_uses_each_sides_exponent(fl):
    """Errata 5: the negative direction uses n_neg, not n_pos."""
    p = fl.with_values(**{"go.damping_coeff_pos": 100.0, "go.damping_coeff_neg": 300.0,
                          "go.damping_exp_pos": 0.0, "go.damping_exp_neg": 0.5})
    model = CornerModel(p)
    el = GODamper(p)
    up = _snap(model, 0.2, theta_dot=0.4)
    down = _snap(model, 0.2, theta_dot=-0.4)
    v_up, v_down = up.go_velocity, down.go_velocity
    assert el.damper_force(up) == pytest.approx(100.0 * abs(v_up) * np.sign(v_up))
    assert el.damper_force(down) == pytest.approx(300.0 * abs(v_down) ** 1.5 * np.sign(v_down))
    # dissipative: power Q * theta_dot <= 0
    assert el.generalized_force(up) * 0.4 < 0 and el.generalized_force(down) * -0.4 < 0


def test_see_damping_switches_from_bushing_to_damper(fl):
    p = fl.with_values(**{"sea.damping_coeff_pos": 1000.0, "sea.bushing_damp_pos": 10.0})
    model = CornerModel(p)
    el = SEEDamping(p)
    comp = _snap(model, 0.2, theta_dot=0.0, phi=0.1, d_dot=0.01)   # SEE compressed
    strap = _snap(model, 0.2, theta_dot=0.0, phi=-0.01, d_dot=0.01)
    assert comp.see_delta > 0 > strap.see_delta
    assert np.sign(comp.phi_dot) == np.sign(strap.phi_dot) == 1.0
    assert el.member_damping_force(comp) == pytest.approx(1000.0 * comp.delta_dot)
    assert el.member_damping_force(strap) == pytest.approx(10.0 * strap.delta_dot)


def test_hard_stop_only_above_the_limit(fl):
    model = CornerModel(fl)
    el = UpperHardStop(fl)
    top = fl.rover.swingarm_range[1]
    assert el.generalized_force(_snap(model, top - 0.01)) == 0.0
    k = 6000.0 * u.LBF_PER_IN * (17.25 * IN) ** 2
    assert el.generalized_force(_snap(model, top + 0.01)) == pytest.approx(-k * 0.01)
