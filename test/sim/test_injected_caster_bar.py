"""The caster-adjustment bar injected into the simulated rover (SYNTHETIC): its own loop with pin
play and a finite bar stiffness, a mechanism the diagnosis's geometry candidate does not contain."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.model import units as u
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.model.params import ConfigError
from vertex_suspension.sim import injected as I


# --- the caster-adjustment bar: its own loop, not the geometry candidate -------------------------
def test_caster_bar_wheel_point_moves_with_the_load(fr):
    """With pin play and a finite bar stiffness the over-wheel structure turns under the weight,
    by an amount that changes with the swingarm angle; a very stiff bar without play is the rigid
    assembly pose."""
    th = np.radians(np.linspace(-13.8, 45.0, 61))
    setting = I.caster_bar_for_wheel(fr, I.l14_wheel(fr))
    bar = I.make("geometry", setting, fr)
    x, y = bar.wheel_point(th)
    moved = np.hypot(x - bar.w0[0], y - bar.w0[1])
    assert moved.max() > 2e-3 and np.ptp(x) > 5e-3           # millimetres, and not a constant offset
    tip = np.array([fr.rover.swingarm_length - setting["bolt_offset"], 0.0])
    assert np.allclose(np.hypot(x - tip[0], y - tip[1]), fr.rover.over_wheel_steering_length)   # turns about the bolt
    rigid = I.make("geometry", {**setting, "bar_stiffness": 1e12, "pin_play": 0.0}, fr)
    xr, yr = rigid.wheel_point(th)
    assert np.abs(xr - rigid.w0[0]).max() < 1e-6 and np.abs(yr - rigid.w0[1]).max() < 1e-6
    with pytest.raises(ConfigError):
        I.make("geometry", {"bar_stiffness": -1.0}, fr)


def test_caster_bar_force_is_the_gradient_of_its_potential(fr):
    bar = I.make("geometry", I.caster_bar_for_wheel(fr, I.l14_wheel(fr)), fr)
    m = CornerModel(fr, extra=[bar])
    th = np.radians(np.linspace(-12.0, 44.0, 23))
    d0, _, _ = m.geometry.actuator_length(th, np.zeros_like(th))
    h = 1e-6
    k, kp, km = (m.snapshot(t, 0.0, d0, 0.0) for t in (th, th + h, th - h))
    dv = -(bar.potential(kp) - bar.potential(km)) / (2 * h)
    assert np.abs(bar.generalized_force(k) - dv).max() < 1e-5 * np.abs(dv).max()


def test_geometry_candidate_cannot_reproduce_the_bar_loop(fr):
    """Not circular: the best pair of length factors (the candidate's model) leaves a residual on
    the bar's weight moment, while on the rigid bar it is exact."""
    from scipy.optimize import least_squares

    from vertex_suspension.diagnosis.candidates import MomentArmGeometry

    th = np.radians(np.linspace(-13.8, 45.0, 120))
    m = CornerModel(fr)
    d0, _, _ = m.geometry.actuator_length(th, np.zeros_like(th))
    k = m.snapshot(th, 0.0, d0, 0.0)
    setting = I.caster_bar_for_wheel(fr, I.l14_wheel(fr))

    def best(bar):
        target = bar.generalized_force(k)
        sol = least_squares(lambda x: MomentArmGeometry(fr, f_swingarm=x[0], f_over_wheel=x[1]).generalized_force(k)
                            - target, [1.0, 1.0], bounds=([0.85, 0.85], [1.15, 1.15]))
        return np.sqrt(np.mean(sol.fun**2)) / np.sqrt(np.mean(target**2)), sol.x

    rel_rigid, _ = best(I.make("geometry", {**setting, "bar_stiffness": 1e12, "pin_play": 0.0}, fr))
    rel_loop, x = best(I.make("geometry", setting, fr))
    assert rel_rigid < 1e-5
    assert rel_loop > 0.01
    assert abs(x[0] * fr.rover.swingarm_length / u.IN - 32.09) < 1.0       # still near L14's length
