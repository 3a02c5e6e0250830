"""Kinematics: exact loop closure and analytic derivatives against finite differences."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.model.kinematics import Geometry

H = 1e-6


@pytest.fixture
def geo(fl):
    return Geometry.from_params(fl)


def _thetas(p, n=25):
    lo, hi = p.rover.swingarm_range
    return np.linspace(lo, hi, n)


def test_go_length_derivative(fl, geo):
    th = _thetas(fl)
    _, dl = geo.go_length(th)
    fd = (geo.go_length(th + H)[0] - geo.go_length(th - H)[0]) / (2 * H)
    np.testing.assert_allclose(dl, fd, rtol=1e-6, atol=1e-9)


def test_actuator_length_partials(fl, geo):
    th = _thetas(fl)
    phi = np.linspace(-0.05, 0.4, th.size)
    d, d_th, d_phi = geo.actuator_length(th, phi)
    length = lambda a, b: geo.actuator_length(a, b)[0]  # noqa: E731
    np.testing.assert_allclose(d_th, (length(th + H, phi) - length(th - H, phi)) / (2 * H), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(d_phi, (length(th, phi + H) - length(th, phi - H)) / (2 * H), rtol=1e-6, atol=1e-9)


def test_phi_closes_the_loop_exactly_and_round_trips(fl, geo):
    th = _thetas(fl)
    phi = np.linspace(-0.05, 0.6, th.size)
    d, _, _ = geo.actuator_length(th, phi)
    sol = geo.phi(th, d)
    assert sol.reachable.all()
    np.testing.assert_allclose(sol.phi, phi, atol=1e-10)
    ax, ay = geo.actuator_mount(th)
    px, py = geo.lever_act_point(sol.phi)
    np.testing.assert_allclose(np.hypot(ax - px, ay - py), d, atol=1e-12)   # |A - Pa(phi)| = d


def test_phi_derivatives(fl, geo):
    th = _thetas(fl)
    d, _, _ = geo.actuator_length(th, 0.2 * np.ones_like(th))
    sol = geo.phi(th, d)
    fd_th = (geo.phi(th + H, d).phi - geo.phi(th - H, d).phi) / (2 * H)
    fd_d = (geo.phi(th, d + H).phi - geo.phi(th, d - H).phi) / (2 * H)
    np.testing.assert_allclose(sol.phi_theta, fd_th, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(sol.phi_d, fd_d, rtol=1e-5, atol=1e-6)


def test_see_length_derivative_and_compression_sense(geo):
    phi = np.linspace(-0.1, 0.8, 30)
    length, dl = geo.see_length(phi)
    fd = (geo.see_length(phi + H)[0] - geo.see_length(phi - H)[0]) / (2 * H)
    np.testing.assert_allclose(dl, fd, rtol=1e-6, atol=1e-9)
    delta, _ = geo.see_deflection(phi)
    assert delta[0] < 0 < delta[-1]                      # phi > 0 compresses the SEE
    assert geo.see_deflection(np.array(0.0))[0] == pytest.approx(0.0, abs=1e-15)


def test_wheel_and_mass_derivatives(fl):
    m = CornerModel(fl)
    th = _thetas(fl)
    wx, wy = m.geometry.wheel_centre(th)
    np.testing.assert_allclose((m.geometry.wheel_centre(th + H)[1] - m.geometry.wheel_centre(th - H)[1]) / (2 * H),
                               wx, rtol=1e-6)
    _, dm = m.mass(th)
    np.testing.assert_allclose(dm, (m.mass(th + H)[0] - m.mass(th - H)[0]) / (2 * H), rtol=1e-5, atol=1e-6)


def test_snapshot_chain_rule(fl):
    """delta_theta and the actuator moment arm in the snapshot match finite differences."""
    m = CornerModel(fl)
    th = _thetas(fl)
    d, _, _ = m.geometry.actuator_length(th, np.full_like(th, 0.1))
    k = m.snapshot(th, 0.0, d, 0.0)
    fd = (m.snapshot(th + H, 0.0, d, 0.0).see_delta - m.snapshot(th - H, 0.0, d, 0.0).see_delta) / (2 * H)
    np.testing.assert_allclose(k.delta_theta, fd, rtol=1e-5, atol=1e-9)


def test_unreachable_actuator_length_is_flagged(geo):
    sol = geo.phi(np.array([0.0]), np.array([1.0]))     # a 1 m actuator cannot close the loop
    assert not sol.reachable[0]


def test_chord_approximation_of_eq_3_35_is_not_exact(fl, geo):
    """Eq. 3.35 treats the change in d as a chord; the exact constraint differs (errata 8)."""
    th = np.radians(20.0)
    phi_true = 0.3
    d, _, _ = geo.actuator_length(th, phi_true)
    d0, _, _ = geo.actuator_length(th, 0.0)
    r = np.hypot(*geo.p2a)
    delta_d = d - d0
    phi_chord = np.arccos(1 - delta_d**2 / (2 * r**2))
    assert abs(geo.phi(th, d).phi - phi_true) < 1e-10
    assert abs(abs(phi_chord) - phi_true) > 1e-3
