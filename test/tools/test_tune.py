"""Chapter 4.1.4 settings optimiser: the criteria on hand-computed profiles, the interlocks, the
fast quasi-static profiles against the physics core, and the command end to end."""
from __future__ import annotations

import json

import numpy as np
import pytest

from vertex_suspension.tools.tune import compute as T
from vertex_suspension.model import units as u
from vertex_suspension.cli import main
from vertex_suspension.model.params import ConfigError


# --- criteria --------------------------------------------------------------------------------
def test_criteria_of_a_linear_profile():
    x = np.linspace(-10.0, 30.0, 41)
    c = T.criteria(x, 10.0 * x - 50.0)
    assert c["max_tension_lbf"] == pytest.approx(250.0)
    assert c["max_compression_lbf"] == pytest.approx(150.0)
    assert c["mean_slope_lbf_per_deg"] == pytest.approx(10.0)
    assert c["slope_cv"] == pytest.approx(0.0, abs=1e-12)
    assert c["quadratic_ratio"] == pytest.approx(0.0, abs=1e-12)
    assert c["zero_crossing_deg"] == pytest.approx(5.0)
    assert c["zero_end_distance_deg"] == pytest.approx(15.0)       # 15 deg from -10, 25 from 30
    assert c["minority_fraction"] == pytest.approx(16.0 / 41.0)    # -10..5 not in tension


def test_criteria_of_a_quadratic_profile():
    x = np.arange(0.0, 21.0)                                        # 0, 1, ..., 20 deg
    c = T.criteria(x, x**2 + 10.0 * x - 100.0)
    # slopes (x_{i+1}^2 - x_i^2) + 10 = 2 i + 11, i = 0..19: mean 30, sigma = 2 sqrt((20^2 - 1) / 12)
    assert c["mean_slope_lbf_per_deg"] == pytest.approx(30.0)
    assert c["slope_cv"] == pytest.approx(2.0 * np.sqrt(399.0 / 12.0) / 30.0)
    assert c["quadratic_ratio"] == pytest.approx(0.1)               # a2 = 1, a1 = 10
    # F(6) = -4, F(7) = 19: linear between the samples
    assert c["zero_crossing_deg"] == pytest.approx(6.0 + 4.0 / 23.0)
    assert c["max_tension_lbf"] == pytest.approx(500.0) and c["max_compression_lbf"] == pytest.approx(100.0)


def test_criteria_without_a_crossing_and_vectorised():
    x = np.linspace(0.0, 10.0, 11)
    f = np.stack([5.0 + x, -(5.0 + x), 3.0 * x - 15.0])
    c = T.criteria(x, f)
    assert np.isnan(c["zero_crossing_deg"][:2]).all() and c["zero_crossing_deg"][2] == pytest.approx(5.0)
    assert c["zero_end_distance_deg"].tolist()[:2] == [0.0, 0.0]
    assert c["max_compression_lbf"][0] == 0.0 and c["max_tension_lbf"][1] == 0.0
    assert c["minority_fraction"][:2].tolist() == [0.0, 0.0]
    assert c["mean_slope_lbf_per_deg"].tolist() == pytest.approx([1.0, -1.0, 3.0])


def test_loss_prefers_meeting_every_criterion():
    x = np.linspace(-10.0, 30.0, 41)
    before = {k: float(v) for k, v in T.criteria(x, 10.0 * x - 50.0).items()}
    ms0 = float(((10.0 * x - 50.0) ** 2).mean())
    better = 4.0 * (x + 10.0)          # lower peak tension, no compression, crossing at the end
    worse = 12.0 * x - 50.0            # more tension than now
    lb, lw = (float(T.loss(T.criteria(x, f), before, ms0, float((f**2).mean()))) for f in (better, worse))
    assert lb < float(T.loss(before, before, ms0, ms0)) < lw


# --- interlocks ------------------------------------------------------------------------------
def test_interlocks_refuse_impossible_settings(fr):
    assert T.interlock_violations(fr, {}) == []
    cases = {
        (("crossover", 17.0),): "crossover_positive",
        (("crossover", -1.0),): "rings_on_thread",
        (("preload", -0.5),): "preload_nonnegative",
        (("damping", 1.0),): "not on the green list",
    }
    for settings, name in cases.items():
        bad = T.interlock_violations(fr, dict(settings))
        assert any(name in b for b in bad), (settings, bad)
        with pytest.raises(ConfigError, match="refused"):
            T.apply_settings(fr, dict(settings))
    # the configuration accepts these, so the tools do too: the crossover beyond the stroke (the
    # swapped 400/200 springs put it at 19.6 in with the rings at 9.125 in) and rings above the
    # preload rings
    for settings in ({"k_upper": 400.0, "k_lower": 200.0}, {"crossover": 2.0}, {"preload": 6.0, "crossover": 8.0}):
        assert T.interlock_violations(fr, settings) == []
    assert T.apply_settings(fr, {"k_upper": 400.0, "k_lower": 200.0}).go.crossover_deflection > fr.go.travel
    q = T.apply_settings(fr, {"preload": 2.0, "crossover": 10.0})
    assert q.go.preload == pytest.approx(2.0 * u.IN) and q.go.rate_changeover == pytest.approx(10.0 * u.IN)
    assert q.go.k_upper == fr.go.k_upper                     # not on the list: unchanged
    # the crossover deflection follows eq. 3.20 in the optimiser as in the parameters
    si = {k: np.array(getattr(q.go, T.GREEN[k][0])) for k in T.GREEN}
    assert float(T.crossover_deflection(q, si)) == pytest.approx(q.go.crossover_deflection, rel=1e-12)


def test_optimiser_input_errors(fr):
    with pytest.raises(ConfigError, match="green list"):
        T.optimise(fr, ["preload", "swingarm_length"])
    with pytest.raises(ConfigError, match="neither k_upper nor k_lower"):
        T.optimise(fr, ["preload"], springs=[150.0, 200.0])
    with pytest.raises(ConfigError, match="positive"):
        T.optimise(fr, ["k_upper"], springs=[0.0])


def test_cli_refuses_a_setting_off_the_green_list(tmp_path, capsys):
    assert main(["tune", "--adjust", "spring_constant", "--out", str(tmp_path)]) == 2
    assert "green list" in capsys.readouterr().err


# --- fast profiles = physics core -----------------------------------------------------------
def test_profile_table_equals_quasi_static(fr, fl):
    rng = np.random.default_rng(7)
    for p in (fr, fl):                       # load cell fitted, and the SEE
        theta = T.sweep(61)
        table = T.ProfileTable.build(p, theta)
        done = 0
        while done < 4:
            s = {"preload": rng.uniform(0, 6), "crossover": rng.uniform(4, 16),
                 "k_upper": rng.uniform(100, 500), "k_lower": rng.uniform(100, 500)}
            if T.interlock_violations(p, s):
                continue
            q = T.apply_settings(p, s)
            si = {k: np.array([v * T.GREEN[k][1]]) for k, v in s.items()}
            si["x_c"] = np.array([q.go.crossover_deflection])
            try:
                exact, _ = T.exact_profile(q, theta)
            except ValueError:               # no equilibrium (SEE beyond its stop): the table must say so too
                _, ok = table.tension(si)
                assert not ok[0]
                continue
            fast, ok = table.tension(si)
            assert ok[0]
            np.testing.assert_allclose(fast[0] / u.LBF, exact, atol=0.01)
            done += 1


# --- the optimiser ---------------------------------------------------------------------------
def test_shelf_springs_and_untouched_settings(fr):
    res = T.optimise(fr, ["k_upper", "k_lower"], springs=[150.0, 200.0, 400.0], rounds=1)
    assert set(res.recommended) == {"k_upper", "k_lower"}
    assert {res.recommended["k_upper"], res.recommended["k_lower"]} <= {150.0, 200.0, 400.0}
    new = T.apply_settings(fr, res.recommended)
    assert new.go.preload == fr.go.preload and new.go.rate_changeover == fr.go.rate_changeover


def test_tune_command_end_to_end(tmp_path, fr):
    out = tmp_path / "tune"
    assert main(["tune", "--adjust", "preload,crossover,k_upper,k_lower", "--springs", "150,200,400",
                 "--out", str(out)]) == 0
    doc = json.loads((out / "tune.json").read_text())
    rec = doc["recommended"]
    assert set(rec) == {"preload", "crossover", "k_upper", "k_lower"}
    assert {rec["k_upper"], rec["k_lower"]} <= {150.0, 200.0, 400.0}
    assert T.interlock_violations(fr, rec) == []
    assert doc["criteria_before"]["zero_crossing_deg"] == pytest.approx(9.23, abs=0.5)      # L6
    for key in ("criteria_before", "criteria_after"):
        assert set(T.CRITERIA) <= set(doc[key])
    # the reported criteria are those of the physics core's profile with the recommended settings
    theta = T.sweep(400)
    f, _ = T.exact_profile(T.apply_settings(fr, rec), theta)
    again = T.criteria(np.degrees(theta), f)
    for k in ("max_tension_lbf", "max_compression_lbf", "mean_slope_lbf_per_deg", "slope_cv", "quadratic_ratio"):
        assert doc["criteria_after"][k] == pytest.approx(float(again[k]), rel=1e-5, abs=1e-6)
    # each criterion the chapter asks for, recomputed from the two profiles
    b, a = doc["criteria_before"], doc["criteria_after"]
    met = {"lower_max_tension": a["max_tension_lbf"] < b["max_tension_lbf"],
           "lower_slope_cv": a["slope_cv"] < b["slope_cv"],
           "lower_quadratic_ratio": a["quadratic_ratio"] < b["quadratic_ratio"],
           "zero_crossing_towards_an_end": a["zero_end_distance_deg"] < b["zero_end_distance_deg"]}
    assert {k: doc["criteria_met"][k] for k in met} == met
    assert doc["loss"]["recommended"] < doc["loss"]["current"]
    assert (out / "tune_fig4_18.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "tune.md").stat().st_size > 0
