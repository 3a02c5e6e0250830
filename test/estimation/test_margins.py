"""Stability margins and vehicle quantities against hand calculations."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.model import units as u
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.estimation.margins import margin_values
from vertex_suspension.estimation.vehicle import (ORDER, centre_of_mass, contact_point, force_angle,
                                                  gravity_in_body, load_shares, roll_pitch_from_quaternion)
from vertex_suspension.model.statics import quasi_static


def test_margins_at_quasi_static_states(fl):
    model = CornerModel(fl)
    th = np.radians([-10.0, 9.23, 30.0])
    qs = quasi_static(model, th)
    m = margin_values(model, th, np.zeros(3), qs.d, np.zeros(3))
    sag, act, ten, lo, hi = m.T
    np.testing.assert_allclose(act, fl.sea.actuator_force_rating - np.abs(qs.actuator_force), rtol=1e-9)
    np.testing.assert_allclose(ten, 1500.0 * u.LBF - qs.member_force, rtol=1e-9)
    np.testing.assert_allclose(lo, th - fl.rover.swingarm_range[0])
    np.testing.assert_allclose(hi, fl.rover.swingarm_range[1] - th)
    # sag margin: unused preload times the SEA transmission; smallest where the SEE is most compressed
    k = model.snapshot(th, 0.0, qs.d, 0.0)
    np.testing.assert_allclose(sag, (fl.sea.preload_force + qs.member_force) * np.abs(k.delta_theta), rtol=1e-6)
    assert sag[0] < sag[1] < sag[2]


def test_sag_margin_turns_negative_when_the_see_is_compressed(fl):
    heavy = fl.with_values(load_share=0.42)
    model = CornerModel(heavy)
    th = np.radians([-12.0])
    qs = quasi_static(model, th)
    assert qs.regime[0] in (1, 2)
    sag = margin_values(model, th, np.zeros(1), qs.d, np.zeros(1))[0, 0]
    assert sag < 0


def test_sag_margin_is_undefined_with_a_load_cell(fr):
    model = CornerModel(fr)
    th = np.radians([10.0])
    qs = quasi_static(model, th)
    assert np.isnan(margin_values(model, th, np.zeros(1), qs.d, np.zeros(1))[0, 0])


def _contacts(config, theta_deg=15.0):
    return {c: contact_point(config.corner(c), c, np.radians(theta_deg)) for c in ORDER}


def test_force_angle_on_level_ground_is_the_geometric_tip_angle(config):
    p = config.corner("fr")
    c = _contacts(config)
    com = centre_of_mass(p)
    tip = force_angle(c, com, gravity_in_body(0.0, 0.0, 9.81))
    half_track = abs(c["fr"][1])
    height = com[2] - c["fr"][2]
    assert tip.margin == pytest.approx(np.arctan2(half_track, height), rel=1e-9)


def test_tilting_to_the_tip_angle_removes_the_margin(config):
    p = config.corner("fr")
    c = _contacts(config)
    com = centre_of_mass(p)
    crit = np.arctan2(abs(c["fr"][1]), com[2] - c["fr"][2])
    assert force_angle(c, com, gravity_in_body(crit - 0.05, 0.0, 9.81)).margin == pytest.approx(0.05, abs=1e-9)
    t = force_angle(c, com, gravity_in_body(crit + 0.05, 0.0, 9.81))
    assert t.margin < 0 and t.axis == "rr-fr"                  # REP-103: +roll lowers the right side
    assert force_angle(c, com, gravity_in_body(0.0, 0.4, 9.81)).axis == "fr-fl"   # +pitch: nose down


def test_load_shares_level_and_on_a_slope(config):
    c = _contacts(config)
    com = centre_of_mass(config.corner("fr"))
    level = load_shares(c, com, gravity_in_body(0.0, 0.0, 9.81))
    assert all(v == pytest.approx(0.25, abs=1e-4) for v in level.values())
    nose_down = load_shares(c, com, gravity_in_body(0.0, 0.2, 9.81))
    assert nose_down["fr"] > 0.25 > nose_down["rr"]
    assert sum(nose_down.values()) == pytest.approx(1.0)


def test_quaternion_to_roll_pitch():
    r, p = 0.2, -0.3
    cy, sy, cp, sp, cr, sr = 1.0, 0.0, np.cos(p / 2), np.sin(p / 2), np.cos(r / 2), np.sin(r / 2)
    q = (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)
    assert roll_pitch_from_quaternion(*q) == pytest.approx((r, p))
    with pytest.raises(ValueError):
        roll_pitch_from_quaternion(0, 0, 0, 0)
