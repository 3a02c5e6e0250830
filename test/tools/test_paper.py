"""``vertex-suspension paper``: the dissertation's results beside the model's.

The rows compare the model with *published measurements* of the real rover, which this code
did not produce; the tests check that each row is computed as it says (its verdict follows its
tolerance, its band contains what it claims, the in-sample flags mark the calibration targets)
and that the explanations are reproducible with the model's own functions.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from vertex_suspension.cli import build_parser, main
from vertex_suspension.model import units as u
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.model.params import load_config
from vertex_suspension.model.statics import quasi_static
from vertex_suspension.tools.paper import compute as P
from vertex_suspension.tools.paper import crossval as CV
from vertex_suspension.tools.tune import compute as T

REQUIRED = {"id", "quantity", "paper", "model", "band", "in_sample", "verdict"}


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    assert main(["paper", "--out", str(out), "--reduced"]) == 0
    return out, json.loads((out / "paper.json").read_text())


def test_paper_command_writes_every_row_and_the_summary(paper_run):
    out, doc = paper_run
    rows = doc["rows"]
    assert rows and all(REQUIRED <= set(r) for r in rows)
    ids = {r["id"] for r in rows}
    # one row per quantitative result: chapter 2, 2.3.5, Tables 2.2 / 2.3, L13, L14, L15, 4.1.4
    for rid in ("ch2_fig2_20", "d235_single_limit", "d235_dual_all", "d235_dual_lower", "t22_mean", "t22_std",
                "t23_min", "l13_hysteresis", "l14_swingarm_length", "l14_sprung", "l15_impulse", "414_tension",
                "414_compression", "414_slope", "414_cv", "414_q", "414_rates_shelf", "414_rates_free"):
        assert rid in ids, rid
    oos = [r for r in rows if not r["in_sample"]]
    s = doc["out_of_sample_within_tolerance"]
    assert s["count"] == sum(r["verdict"] == "within tolerance" for r in oos)
    assert s["share"] == pytest.approx(s["count"] / len(oos), abs=1e-4)
    by = {r["id"]: r for r in rows}
    # the calibration targets are in-sample, the mean / std of Table 2.2 are not
    assert by["t22_min"]["in_sample"] and by["t22_max"]["in_sample"]
    assert not by["t22_mean"]["in_sample"] and not by["t22_std"]["in_sample"]
    # every miss says why
    assert all(r["cause"] for r in rows if r["verdict"] != "within tolerance")
    for name in ("report.md", "paper_rows.png", "paper_design.png"):
        assert (out / name).stat().st_size > 0
    text = (out / "report.md").read_text()
    assert "Out-of-sample results within tolerance" in text and "leave one group out" in text
    cv = doc["cross_validation"]
    assert {f["held_out"] for f in cv["folds"]} == set(CV.GROUPS)
    assert cv["default_changes"] == (cv["cross_validated_within"] > cv["default_within"])


def test_command_registered():
    ns = build_parser().parse_args(["paper", "--out", "x", "--reduced"])
    assert ns.reduced and callable(ns.handler)


def test_verdict_rules():
    assert P.verdict(1.0, 0.0, 2.0) == "within tolerance"
    assert P.verdict(3.0, 0.0, 2.0, [1.5, 3.5]) == "band only"
    assert P.verdict(3.0, 0.0, 2.0, [2.5, 3.5]) == "miss"
    assert P.verdict(float("nan"), 0.0, 2.0) == "miss"


def test_preload_variant_keeps_the_crossover(fr):
    q = P.preload_keeping_crossover(fr, 1.5)
    assert q.go.preload == pytest.approx(1.5 * u.IN)
    assert q.go.crossover_deflection == pytest.approx(fr.go.crossover_deflection, rel=1e-12)


def test_bushing_about_phi_has_the_dissertations_rotational_stiffness(fl):
    """Section 3.2.4: V = 1/2 k_SEA (phi l_m)^2, so the stiffness about phi is k_SEA l_m^2."""
    q = P.bushing_about_phi(fl)
    _, dphi = CornerModel(q).geometry.see_deflection(np.array(0.0))
    l_m = fl.sea.actuator_mounting_point[0]
    assert q.sea.bushing_rate * float(dphi) ** 2 == pytest.approx(fl.sea.bushing_rate * l_m**2, rel=1e-12)
    assert P.stop_radius_half_mount(fl).rover.upper_hard_stop_radius == pytest.approx(0.5 * l_m)


def test_l15_training_impulse_exceeds_the_travel_and_the_largest_admissible_does_not(fl):
    top = np.degrees(fl.rover.swingarm_range[1])
    assert P.impulse_peak(fl, 20.0, P.L15_TORQUE) > top
    best = P.largest_within_travel(fl, 20.0, 6)
    assert 0.0 < best < P.L15_TORQUE
    assert P.impulse_peak(fl, 20.0, best) <= top
    assert P.impulse_peak(fl, 20.0, 1.2 * best) > top


def test_inverted_springs_band_agrees_with_the_physics_core(fr):
    """The 4.1.4 band comes from the tune tool's exact load table; its nearest setting,
    re-evaluated with quasi_static, gives the same criteria."""
    s = P.PaperSettings.reduced()
    grid = P.inverted_settings_grid(fr, s)
    i = int(np.flatnonzero(grid["eq"])[len(np.flatnonzero(grid["eq"])) // 2])
    st = grid["settings"]
    q = T.apply_settings(fr, {"k_upper": 400.0, "k_lower": 200.0, "preload": float(st["preload"][i] / u.IN),
                              "crossover": float(st["crossover"][i] / u.IN)})
    th = T.sweep(s.tune_search)
    deg = np.degrees(th)
    c0 = T.criteria(deg, quasi_static(CornerModel(fr), th).member_force / u.LBF)
    c1 = T.criteria(deg, quasi_static(CornerModel(q), th).member_force / u.LBF)
    exact = 100.0 * (c1["max_tension_lbf"] - c0["max_tension_lbf"]) / c0["max_tension_lbf"]
    assert grid["max_tension_lbf"][i] == pytest.approx(float(exact), abs=0.5)


def test_the_shelf_optimiser_picks_the_dissertations_inverted_springs(fr):
    """With the interlocks equal to the configuration's checks, the optimiser may propose the
    swapped springs, and on the shelf (150, 200, 400) it picks the dissertation's 400 / 200."""
    res = T.optimise(fr, ["k_upper", "k_lower"], [150.0, 200.0, 400.0], n_search=41, n_report=100)
    assert (res.recommended["k_upper"], res.recommended["k_lower"]) == (400.0, 200.0)


def test_swapping_the_rates_alone_cannot_move_the_compression(fr):
    """The finding, by the model: with rings and preload as before, 400/200 keeps k_eq and
    the preload force, so the compression at the bottom of the sweep is unchanged."""
    q = T.apply_settings(fr, {"k_upper": 400.0, "k_lower": 200.0})
    assert q.go.k_eq == pytest.approx(fr.go.k_eq) and q.go.preload_force == pytest.approx(fr.go.preload_force)
    th = T.sweep(60)
    a = quasi_static(CornerModel(fr), th).member_force
    b = quasi_static(CornerModel(q), th).member_force
    assert a.min() == pytest.approx(b.min(), rel=1e-9)


def test_crossval_predictions_of_the_default_are_the_landmarks(fr):
    import yaml

    from vertex_suspension.model.params import default_config_path
    from vertex_suspension.tools.landmarks import compute as L

    raw = yaml.safe_load(default_config_path().read_text())
    pred = CV.predictions(raw, n=80)
    v = L.compute(load_config().corner("fr"))
    assert pred["L6_zero_deg"] == pytest.approx(v["see_zero_force_deg"])
    assert pred["L11_max_lbf"] == pytest.approx(v["see_force_range_lbf"][1])
    rows = CV.score(pred, "landmarks")
    assert all(r["within"] for r in rows)             # today's default meets its own targets


def test_crossval_calibration_fits_its_training_group():
    """Calibrated on Table 2.2 alone, the model meets Table 2.2 (in-sample for that fit)."""
    import yaml

    from vertex_suspension.model.params import default_config_path

    raw = yaml.safe_load(default_config_path().read_text())
    fit = CV.calibrate_on(raw, ["table22"], 1.0, max_nfev=60)
    pred = CV.predictions(fit.raw, n=80)
    assert all(r["within"] for r in CV.score(pred, "table22"))


def test_l15_sample_bag_is_at_the_largest_impulse_the_model_takes():
    """bags/impulse_l15 (SYNTHETIC): the FL corner, SEE fitted, at 0 deg chassis height, hit with
    16,000 N m for 0.1 s (86 % of L15's torque, the simulate command's pulse length): the
    swingarm stays below its stop, and 10 % more would not."""
    from pathlib import Path

    from vertex_suspension.ros import bags
    from vertex_suspension.ros import messages as M

    path = Path(__file__).resolve().parents[2] / "bags" / "impulse_l15"
    meta = bags.custom_data(path)
    assert bags.is_synthetic(meta) and meta["description"].startswith("SYNTHETIC")
    params = json.loads(meta["scenario_params"])
    assert params["impulse_corner"] == "fl" and params["magnitude_Nm"] >= 0.85 * P.L15_TORQUE
    theta = [vals[names.index("fl/theta")] for bm in bags.read_messages([path])
             if bm.topic == "/vertex/truth/estimates"
             for _, names, vals, _, _ in [M.joint_state_fields(bm.msg)]]
    fl = load_config().corner("fl")
    top = np.degrees(fl.rover.swingarm_range[1])
    assert np.degrees(max(theta)) <= top
    assert P.impulse_peak(fl, 0.0, 1.1 * params["magnitude_Nm"], 0.1) > top
