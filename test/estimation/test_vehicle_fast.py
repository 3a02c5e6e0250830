"""The estimator's cached, compiled vehicle geometry against the numpy reference functions."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.estimation.vehicle import (ORDER, VehicleGeometry, centre_of_mass, contact_point, force_angle,
                                                  gravity_in_body, load_shares, roll_pitch_from_quaternion)


@pytest.fixture(scope="module")
def geometry(config):
    return VehicleGeometry({c: config.corner(c) for c in ("fr", "fl", "rr", "rl")}, backend="numba")


def test_tipover_and_load_shares_equal_the_reference(config, geometry, rng):
    assert geometry.backend == "numba"
    p0 = config.corner("fr")
    com = centre_of_mass(p0)
    lo, hi = p0.rover.swingarm_range
    for trial in range(300):
        corners = list(ORDER) if trial % 3 else [c for c in ORDER if c != ORDER[trial % 4]]   # 3 or 4 contacts
        thetas = {c: float(rng.uniform(lo, hi)) for c in corners}
        roll, pitch = rng.uniform(-0.6, 0.6, 2) if trial % 5 else rng.uniform(-1.5, 1.5, 2)   # past tipping too
        contacts = {c: contact_point(config.corner(c), c, th) for c, th in thetas.items()}
        g = gravity_in_body(roll, pitch, p0.rover.g)
        ref = force_angle(contacts, com, g * p0.rover.total_mass).margin
        got = geometry.tipover_margin(thetas, roll, pitch, p0.rover.g, p0.rover.total_mass)
        assert got == pytest.approx(ref, rel=1e-12, abs=1e-12)
        ref_s = load_shares(contacts, com, g)
        got_s = geometry.load_shares(thetas, roll, pitch, p0.rover.g)
        assert list(got_s) == list(ref_s)
        np.testing.assert_allclose(list(got_s.values()), list(ref_s.values()), rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError):
        geometry.tipover_margin({"fr": 0.1, "fl": 0.1}, 0.0, 0.0, 9.81, 1000.0)


def test_reference_mode_and_quaternions(config, geometry, rng):
    ref = VehicleGeometry({c: config.corner(c) for c in ("fr", "fl", "rr", "rl")}, backend="numpy")
    thetas = {c: 0.2 for c in ORDER}
    assert ref.tipover_margin(thetas, 0.1, -0.2, 9.81, 1000.0) == pytest.approx(
        geometry.tipover_margin(thetas, 0.1, -0.2, 9.81, 1000.0), rel=1e-12)
    from scipy.spatial.transform import Rotation
    for _ in range(500):         # against scipy's ZYX Euler angles of the normalised quaternion
        q = rng.normal(size=4) * rng.uniform(0.1, 10.0)
        _, pitch, roll = Rotation.from_quat(q / np.linalg.norm(q)).as_euler("ZYX")
        np.testing.assert_allclose(geometry.roll_pitch(*q), (roll, pitch), rtol=1e-9, atol=1e-9)
        assert roll_pitch_from_quaternion(*q) == geometry.roll_pitch(*q)
    for bad in ((0.0, 0.0, 0.0, 0.0), (np.nan, 0.0, 0.0, 1.0), (np.inf, 0.0, 0.0, 1.0)):
        for g in (geometry, ref):
            with pytest.raises(ValueError):
                g.roll_pitch(*bad)
