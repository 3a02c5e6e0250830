"""Configuration loading: SI conversion once at load, and clear errors naming the key."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from vertex_suspension.model import units as u
from vertex_suspension.model.params import ConfigError, default_config_path, parse_config


@pytest.fixture
def raw():
    return yaml.safe_load(default_config_path().read_text())


def test_loads_in_si(fr):
    assert fr.rover.swingarm_length == pytest.approx(34.5 * 0.0254)
    assert fr.rover.sprung_mass == pytest.approx(1400 * 0.45359237)      # weight in lbs -> kg
    assert fr.go.k_upper == pytest.approx(200 * 4.4482216152605 / 0.0254)
    assert fr.sea.preload_force == pytest.approx(550 * u.LBF)            # L8
    assert fr.go.crossover_deflection == pytest.approx(9.3125 * u.IN)    # errata 2
    assert fr.load_cell and fr.rover.planet_g == 1.0


def test_nonlinear_damping_unit_depends_on_exponent(raw):
    raw = copy.deepcopy(raw)
    raw["Gravity_Offset_Spring"]["GO_damping_coefficient_pos"] = 10.0
    raw["Gravity_Offset_Spring"]["GO_damping_exponent_pos"] = 0.5
    go = parse_config(raw).corner("fl").go
    # F = c |v|^(1.5): at v = 1 in/s the force must be 10 lbf
    v = 1.0 * u.IN
    assert go.damping_coeff_pos * v**1.5 == pytest.approx(10.0 * u.LBF)
    assert u.damping_coeff_from_si(go.damping_coeff_pos, 0.5) == pytest.approx(10.0)


@pytest.mark.parametrize("section,key,value,needle", [
    ("Rover", "swingarm_mass", -50.0, "Rover.swingarm_mass"),
    ("Rover", "sprung_mass", float("nan"), "Rover.sprung_mass"),
    ("Rover", "wheel_radius", float("inf"), "Rover.wheel_radius"),
    ("Prismatic_SEA", "spring_constant", -400.0, "Prismatic_SEA.spring_constant"),
    ("Gravity_Offset_Spring", "spring_constants", [200.0, -400.0], "Gravity_Offset_Spring.spring_constants"),
    ("Gravity_Offset_Spring", "GO_damping_exponent_neg", -1.0, "GO_damping_exponent_neg"),
    ("Rover", "planet_g", 0.0, "Rover.planet_g"),
    ("Rover", "swingarm_range", [0.5, 0.1], "swingarm_range"),
    ("Rover", "caster_angle", "zero", "Rover.caster_angle"),
])
def test_bad_values_name_the_key(raw, section, key, value, needle):
    raw = copy.deepcopy(raw)
    raw[section][key] = value
    with pytest.raises(ConfigError, match=needle.replace(".", r"\.")):
        parse_config(raw)


def test_unknown_and_missing_keys(raw):
    bad = copy.deepcopy(raw)
    bad["Rover"]["swingarm_lenght"] = 34.5
    with pytest.raises(ConfigError, match="unknown key.*swingarm_lenght"):
        parse_config(bad)
    bad = copy.deepcopy(raw)
    del bad["Prismatic_SEA"]["SEA_bushing_rate"]
    with pytest.raises(ConfigError, match="missing key.*SEA_bushing_rate"):
        parse_config(bad)
    bad = copy.deepcopy(raw)
    bad["Corners"]["xx"] = {}
    with pytest.raises(ConfigError, match="unknown corner 'xx'"):
        parse_config(bad)
    bad = copy.deepcopy(raw)
    del bad["Gravity_Offset_Spring"]
    with pytest.raises(ConfigError, match="missing section"):
        parse_config(bad)


@pytest.mark.parametrize("section, key, value, needle", [
    ("Gravity_Offset_Spring", "chassis_mounting_point", [-1.8, 45.0], "cannot reach its mounts"),
    ("Prismatic_SEA", "min_length", None, "actuator stroke cannot produce"),        # a 3 in stroke
    ("Prismatic_SEA", "uncompressed_length", 18.0, "uncompressed_length"),
    ("Gravity_Offset_Spring", "rate_changeover", 30.0, "rate_changeover"),          # rings beyond reach
])
def test_inconsistent_geometry_is_refused(raw, section, key, value, needle):
    bad = copy.deepcopy(raw)
    bad[section][key] = bad["Prismatic_SEA"]["max_length"] - 3.0 if value is None else value
    with pytest.raises(ConfigError, match=needle):
        parse_config(bad)


def test_frozen(fr):
    import dataclasses
    with pytest.raises(dataclasses.FrozenInstanceError):
        fr.rover.swingarm_length = 1.0  # type: ignore[misc]


def test_eq_3_20_both_ways(fr, rng):
    """Eq. 3.20 solved for x_c and for the ring distance are inverses, over arrays of settings,
    and the damper's own crossover deflection is the first at its settings."""
    from vertex_suspension.model.params import crossover_deflection, rate_changeover_for
    go = fr.go
    assert crossover_deflection(go, go.k_upper, go.k_lower, go.preload, go.rate_changeover) == go.crossover_deflection
    k1, k2 = rng.uniform(100, 500, (2, 50)) * u.LBF_PER_IN
    xp, ring = rng.uniform(0, 6, (2, 50)) * u.IN
    xc = crossover_deflection(go, k1, k2, xp, ring)
    np.testing.assert_allclose(rate_changeover_for(go, k1, k2, xp, xc), ring, rtol=1e-12, atol=1e-15)
    # x_c grows with the preload and shrinks as the rings move down the thread
    assert np.all(crossover_deflection(go, k1, k2, xp + 0.01, ring) > xc)
    assert np.all(crossover_deflection(go, k1, k2, xp, ring + 0.01) < xc)
