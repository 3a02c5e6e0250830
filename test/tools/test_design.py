"""Chapter 2.3.5 component search: geometric checks, constraints, the vectorised sum of moments
against the physics core, and the command end to end on a small grid."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from vertex_suspension.tools.design import compute as D
from vertex_suspension.tools.design import report as DR
from vertex_suspension.model import units as u
from vertex_suspension.cli import build_parser
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.model.elements import GOSpring
from vertex_suspension.model.kinematics import check_feasible
from vertex_suspension.model.params import ConfigError
from vertex_suspension.model.statics import quasi_static, sum_of_moments

AS_BUILT = D.DesignSpace(n_theta=41, act_offsets_in=(0.0,), act_heights_in=(0.0,), spring_offsets_in=(0.0,),
                         spring_heights_in=(0.0,))


@pytest.fixture(scope="module")
def corner(fr):
    return fr.replace(load_cell=False)


def as_built_spring(p) -> D.SpringGrid:
    """The configured dual-rate spring as a one-element spring grid."""
    go = p.go
    one = lambda v: np.array([float(v)])  # noqa: E731
    return D.SpringGrid("dual", one(go.k_upper), one(go.k_lower), one(go.k_eq), one(go.preload),
                        one(go.crossover_deflection), one(go.rate_changeover), np.array([True]))


def with_weight(p, weight_lbf):
    return p.replace(rover=dataclasses.replace(p.rover, sprung_mass=D.sprung_mass_for_weight(p, weight_lbf)))


# --- the vectorised sum of moments is the physics core's ------------------------------------
@pytest.mark.parametrize("mode", D.WHEEL_MOMENTS)
def test_grid_moments_equal_sum_of_moments(corner, mode):
    space = dataclasses.replace(D.DesignSpace.small(), act_offsets_in=(-1.0, 1.0), spring_offsets_in=(-2.0, 3.0),
                                spring_heights_in=(-1.0, 1.0))
    theta = D.travel(corner, 25)
    lever = D.lever_grid(corner, space)
    geo = D.evaluate_geometry(corner, lever, theta, space)
    springs = D.spring_grid(corner, "dual", space)
    single = D.spring_grid(corner, "single", space)
    m_ps, m_ps1 = D.spring_moments(corner, springs, theta), D.spring_moments(corner, single, theta)
    rng = np.random.default_rng(3)
    for gi in rng.choice(np.flatnonzero(geo.ok), 3, replace=False):
        for grid, mps in ((springs, m_ps), (single, m_ps1)):
            si = int(rng.choice(np.flatnonzero(grid.ok)))
            q = with_weight(grid.go_params(lever.params(corner, gi), si), 3100.0)
            ms = sum_of_moments(CornerModel(q), theta)
            np.testing.assert_allclose(geo.m_sea[gi], ms.m_sea, rtol=1e-9)
            np.testing.assert_allclose(mps[si], ms.m_ps, rtol=1e-9)
            a, b = D.wheel_moment_coefficients(q, theta, mode)
            ref = ms.m_mass if mode == "conservative" else ms.m_mass_kinematic
            np.testing.assert_allclose(a + b * q.rover.sprung_mass, ref, rtol=1e-12)


def test_lever_pose_keeps_the_strap_length(corner):
    lever = D.lever_grid(corner, D.DesignSpace.small())
    assert lever.see_fits.all()
    np.testing.assert_allclose(lever.see_length0, corner.sea.uncompressed_length, atol=1e-9)
    # the arm lengths are the bracket positions: as-built length plus the linear offset
    r_a0 = np.hypot(*corner.sea.pivot_act_side)
    np.testing.assert_allclose(np.hypot(lever.p2a[:, 0], lever.p2a[:, 1]), r_a0 + lever.act_offset, atol=1e-12)
    # the as-built bracket is the as-built lever
    i = np.flatnonzero((lever.act_offset == 0) & (lever.spring_offset == 0))[0]
    np.testing.assert_allclose(lever.p2a[i], corner.sea.pivot_act_side, atol=1e-4 * u.IN)


def test_single_rate_is_one_spring_of_rate_k(corner):
    grid = D.spring_grid(corner, "single", D.DesignSpace.small())
    theta = D.travel(corner, 30)
    g = CornerModel(corner).geometry
    length, dl = g.go_length(theta)
    x = corner.go.uncompressed_length - length
    i = int(np.flatnonzero((grid.k_eq == 300 * u.LBF_PER_IN) & (grid.preload == 2 * u.IN))[0])
    np.testing.assert_allclose(D.spring_moments(corner, grid, theta)[i], -300 * u.LBF_PER_IN * (2 * u.IN + x) * dl)
    q = grid.go_params(corner, i)             # the same spring as GO parameters (2k + 2k in series)
    assert q.go.crossover_deflection > q.go.travel
    k = CornerModel(q).snapshot_at_phi(theta, np.zeros_like(theta))
    np.testing.assert_allclose(GOSpring(q).forces(k)["go_force"], 300 * u.LBF_PER_IN * (2 * u.IN + x))


# --- geometric checks on hand-built cases ---------------------------------------------------
def test_go_mount_the_damper_cannot_reach(corner):
    theta = D.travel(corner, 41)
    ok, lo, hi = D.go_stroke_check(corner, theta)
    assert ok and 0 < lo < hi < corner.go.travel
    far = corner.with_values(**{"go.chassis_mounting_point": (corner.go.chassis_mounting_point[0],
                                                                corner.go.chassis_mounting_point[1] + 6 * u.IN)})
    ok, lo, hi = D.go_stroke_check(far, theta)
    assert not ok and lo < 0                       # longer than the damper at full extension
    with pytest.raises(ConfigError, match="cannot reach its mounts"):
        check_feasible(far)                        # the core agrees
    res = D.search(far, D.DesignSpace.small(), [2600.0])
    assert res.counts["geometries_ok"] == 0
    assert res.counts["geometry_checks_failed"]["go_stroke"] == res.counts["geometries"]
    assert all(b.geometry < 0 for bl in res.best.values() for b in bl)


def test_actuator_stroke_check_agrees_with_the_core(corner):
    space = dataclasses.replace(AS_BUILT, act_heights_in=(0.0, 1.0))
    theta = D.travel(corner, 41)
    lever = D.lever_grid(corner, space)
    geo = D.evaluate_geometry(corner, lever, theta, space)
    assert geo.checks["actuator_stroke"].tolist() == [True, False]
    assert geo.actuator_range[1, 1] > corner.sea.max_length           # needs more than full extension
    check_feasible(lever.params(corner, 0))
    with pytest.raises(ConfigError, match="actuator stroke"):
        check_feasible(lever.params(corner, 1))


def test_segment_distance_hand_cases():
    p = lambda x, y: (np.array(float(x)), np.array(float(y)))  # noqa: E731
    assert D.segment_distance(p(0, 0), p(2, 2), p(0, 2), p(2, 0)) == 0.0          # an X
    assert D.segment_distance(p(0, 0), p(2, 0), p(0, 1), p(2, 1)) == pytest.approx(1.0)
    assert D.segment_distance(p(0, 0), p(1, 0), p(3, 4), p(3, 9)) == pytest.approx(np.hypot(2, 4))


def test_mirrored_rear_sea_interference(corner):
    theta = D.travel(corner, 25)
    lever = D.lever_grid(corner, AS_BUILT)
    geo = D.evaluate_geometry(corner, lever, theta, AS_BUILT)
    assert geo.checks["no_interference"][0]
    # as built: the nearest points are the two SEE chassis mounts, mirrored about the mid-plane
    xm = D.mid_plane_x(corner)
    assert geo.clearance[0] == pytest.approx(2 * (corner.sea.lower_spring_mount_xy[0] - xm), rel=1e-9)
    # a shorter wheelbase brings the rear corner's SEE across this one's
    wheel_x = D.mid_plane_x(corner) + 0.5 * corner.rover.chassis_size[1]
    wb = 2 * (wheel_x - corner.sea.lower_spring_mount_xy[0]) - 2 * u.IN
    short = corner.replace(rover=dataclasses.replace(corner.rover, chassis_size=(corner.rover.chassis_size[0], wb)))
    g2 = D.evaluate_geometry(short, D.lever_grid(short, AS_BUILT), theta, AS_BUILT)
    assert not g2.checks["no_interference"][0]
    assert g2.clearance[0] < AS_BUILT.clearance_in * u.IN


def test_chassis_bay_bounds(corner):
    theta = D.travel(corner, 25)
    tight = dataclasses.replace(AS_BUILT, bay_y_in=(12.0, 28.0))       # below the as-built spring arm
    for space, ok in ((AS_BUILT, True), (tight, False)):
        geo = D.evaluate_geometry(corner, D.lever_grid(corner, space), theta, space)
        assert bool(geo.checks["chassis_bay"][0]) is ok


def test_dual_rate_interlocks(corner):
    go = corner.go
    arr = lambda v: np.array([float(v)])  # noqa: E731
    k1, k2 = arr(go.k_upper), arr(go.k_lower)
    # eq. 3.20 both ways: the ring distance for the as-built crossover deflection is d_CRs
    ring = D.ring_distance(go, k1, k2, arr(go.preload), arr(go.crossover_deflection))
    assert ring[0] == pytest.approx(go.rate_changeover, abs=1e-12)
    assert all(v[0] for v in D.dual_rate_interlocks(go, k1, k2, arr(go.preload), ring).values())
    cases = {  # (preload, ring distance) [in] -> the interlock that refuses it
        (1.0, 16.0): "crossover_positive",                     # rings below the slider's rest position
        (1.0, -0.5): "rings_on_thread",                        # above the connector base
        (-0.5, 9.0): "preload_nonnegative",
    }
    for (xp, d), name in cases.items():
        locks = D.dual_rate_interlocks(go, k1, k2, arr(xp * u.IN), arr(d * u.IN))
        assert not locks[name][0], name
    # admissible, reported by the notes: a crossover beyond the stroke (the rings never reached)
    # and rings above the preload rings
    for (xp, d), note in {(1.0, 2.6): "crossover_in_stroke", (6.0, 8.0): "rings_below_preload_rings"}.items():
        args = (go, k1, k2, arr(xp * u.IN), arr(d * u.IN))
        assert all(v[0] for v in D.dual_rate_interlocks(*args).values())
        assert not D.dual_rate_notes(*args)[note][0]
    grid = D.spring_grid(corner, "dual", D.DesignSpace.small())
    assert grid.ok.all()          # the grid runs over crossover deflections 0 < x_c <= 10 in
    assert np.all(D.gravity_offset_crossover_deflection(go, grid.k_upper, grid.k_lower, grid.preload,
                                                        grid.rate_changeover)[grid.ok] > 0)


def _raw_with(settings):
    import copy

    import yaml

    from vertex_suspension.model.params import default_config_path
    raw = yaml.safe_load(default_config_path().read_text())
    out = copy.deepcopy(raw)
    go = out["Gravity_Offset_Spring"]
    go["spring_constants"] = [settings["k_upper"], settings["k_lower"]]
    go["preload"], go["rate_changeover"] = settings["preload"], settings["crossover"]
    return out


def test_tool_interlocks_agree_with_the_configuration_checks():
    """A setting the tools refuse is one parse_config (with check_feasible) refuses, and the other
    way round: 400 random settings around and across every boundary, plus the inverted springs."""
    from vertex_suspension.model.params import ConfigError, parse_config
    from vertex_suspension.tools.tune import compute as T

    rng = np.random.default_rng(13)
    base = parse_config(_raw_with({"k_upper": 200.0, "k_lower": 400.0, "preload": 1.0, "crossover": 9.125}))
    p = base.corner("fr")
    cases = [{"k_upper": 400.0, "k_lower": 200.0, "preload": 1.0, "crossover": 9.125}]
    for _ in range(400):
        cases.append({"k_upper": float(rng.choice([-50.0, 100.0, 250.0, 500.0])),
                      "k_lower": float(rng.choice([100.0, 300.0, 500.0])),
                      "preload": float(rng.uniform(-0.5, 6.0)), "crossover": float(rng.uniform(-1.0, 22.0))})
    agree = both_ok = 0
    for c in cases:
        try:
            parse_config(_raw_with(c))
            cfg_ok = True
        except ConfigError:
            cfg_ok = False
        tool_ok = not T.interlock_violations(p, c)
        agree += cfg_ok == tool_ok
        both_ok += cfg_ok and tool_ok
    assert agree == len(cases)
    assert 50 < both_ok < len(cases) - 50                    # both sides of the boundary were drawn
    assert not T.interlock_violations(p, cases[0])           # the inverted springs of section 4.1.4


# --- the actuator constraint is the exact quasi-static force --------------------------------
def test_actuator_limit_is_the_exact_quasi_static_force(corner):
    """The admissible sprung-mass interval of a lever and spring ends exactly where
    quasi_static's actuator force reaches the 2000 lbf rating."""
    theta = D.travel(corner, 41)
    lever = D.lever_grid(corner, AS_BUILT)
    geo = D.evaluate_geometry(corner, lever, theta, AS_BUILT)
    sg = as_built_spring(corner)
    loads = D.Loads.of(corner, theta, "conservative")
    red = D.reductions(geo.m_sea, geo.q_lo, geo.q_hi, D.spring_moments(corner, sg, theta), loads)
    lo = red["ms_act_lo"][0, 0]
    assert lo > corner.rover.sprung_mass      # as built, 2600 lbf: over the rating at the top of the travel
    rating = corner.sea.actuator_force_rating
    fitted = lever.params(corner, 0)          # the grid's lever (posed to the strap length)
    for factor, within in ((1.001, True), (0.999, False)):
        q = fitted.replace(rover=dataclasses.replace(corner.rover, sprung_mass=lo * factor))
        t = quasi_static(CornerModel(q), theta).actuator_force
        assert bool(np.abs(t).max() <= rating) is within
    q = fitted.replace(rover=dataclasses.replace(corner.rover, sprung_mass=lo))
    assert np.abs(quasi_static(CornerModel(q), theta).actuator_force).max() == pytest.approx(rating, rel=1e-9)
    # and as built, 2600 lbf: 3040 lbf of tension at 45 deg
    assert D.assess(corner, theta, "conservative")["max_actuator_tension_lbf"] > 3000


def test_actuator_force_over_the_rating_is_refused(corner):
    """As built, 1800 lbf, single-rate 100 lbf/in: every preload from 3 in up holds the corner
    (eq. 2.7), but from 4 in the actuator would pull more than its rating. The search keeps 3 in."""
    space = dataclasses.replace(AS_BUILT, rates_lbf_per_in=(100.0,), preload_step_in=1.0)
    res = D.search(corner, space, [1800.0], kinds=("single",))
    sg = res.springs["single"]
    rating = corner.sea.actuator_force_rating
    verdicts = []
    for i in range(len(sg)):
        q = with_weight(sg.go_params(corner, i), 1800.0)
        stable = sum_of_moments(CornerModel(q), res.theta).stable
        t = np.abs(quasi_static(CornerModel(q), res.theta).actuator_force).max()
        verdicts.append((round(sg.preload[i] / u.IN), stable, bool(t <= rating)))
    assert verdicts == [(0, False, True), (1, False, True), (2, False, True), (3, True, True),
                        (4, True, False), (5, True, False), (6, True, False)]
    best = res.best["single"][0]
    assert (best.n_stable, best.n_feasible) == (4, 1)
    assert sg.preload[best.spring] == pytest.approx(3 * u.IN)


# --- the search ------------------------------------------------------------------------------
def test_search_matches_a_direct_evaluation(corner):
    """The mass-interval reductions pick what a direct per-weight evaluation picks."""
    space = D.DesignSpace.small()
    weights = [2000.0, 3300.0]
    for mode in D.WHEEL_MOMENTS:
        res = D.search(corner, space, weights, mode)
        theta, geo = res.theta, res.geometry
        for kind, sg in res.springs.items():
            m_ps = D.spring_moments(corner, sg, theta)
            a_k, b_k = D.gravity_coefficients(corner, theta)
            a_w, b_w = D.wheel_moment_coefficients(corner, theta, mode)
            for k, w in enumerate(weights):
                m = D.sprung_mass_for_weight(corner, w)
                total = geo.m_sea[:, None, :] + m_ps[None] - (a_w + b_w * m)           # (G, S, T)
                load = a_k + b_k * m - m_ps                                            # (S, T)
                act_ok = ((load[None] >= geo.q_lo[:, None]) & (load[None] <= geo.q_hi[:, None])).all(axis=2)
                feas = geo.ok[:, None] & sg.ok[None] & (total.min(axis=2) >= 0) & act_ok
                best = res.best[kind][k]
                assert best.n_feasible == feas.sum()
                if feas.any():
                    peak = np.where(feas, total.max(axis=2), np.inf)
                    assert best.peak == pytest.approx(peak.min(), rel=1e-12)
                    assert peak[best.geometry, best.spring] == pytest.approx(peak.min(), rel=1e-12)
                else:
                    assert best.geometry < 0


def test_design_command_end_to_end(tmp_path, fr):
    out = tmp_path / "design"
    args = build_parser().parse_args(["design", "--out", str(out), "--grid", "small", "--weights", "1800,2600,3600"])
    assert args.handler(args) == 0
    doc = json.loads((out / "design.json").read_text())
    assert doc["weights_lbf"] == [1800.0, 2600.0, 3600.0] and doc["wheel_moment"] == "conservative"
    assert len(doc["single_rate"]) == len(doc["dual_rate"]) == 3
    for c in doc["single_rate"] + doc["dual_rate"]:
        if c is None:
            continue
        assert c["verified"]["consistent"], c["verified"]        # the physics core agrees
        assert c["verified"]["min_moment_in_lbf"] >= 0
        assert c["verified"]["max_actuator_tension_lbf"] <= 2000 + 1e-6
    # as built, eq. 2.6: not stable at 2600 lbf (the README's landmark)
    assert doc["as_built"][1]["stable"] is False
    assert doc["as_built"][1]["min_moment_in_lbf"] == pytest.approx(-9806.0, abs=1.0)
    for name in ("design.csv", "design.md", "design_fig2_23.png"):
        assert (out / name).stat().st_size > 0
    assert (out / "design_fig2_23.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_no_stable_configuration_is_null_and_plotted(tmp_path, corner):
    res = D.search(corner, dataclasses.replace(AS_BUILT, rates_lbf_per_in=(100.0,)), [3600.0])
    doc = D.summary(corner, res)
    assert doc["single_rate"] == [None] and doc["dual_rate"] == [None]
    DR.write_outputs(doc, tmp_path)
    assert (tmp_path / "design_fig2_23.png").stat().st_size > 0
    assert "none stable" in (tmp_path / "design.md").read_text()


def test_kinematic_wheel_moment_is_less_demanding(corner):
    space = D.DesignSpace.small()
    cons = D.search(corner, space, [2600.0], "conservative")
    kin = D.search(corner, space, [2600.0], "kinematic")
    for kind in D.KINDS:
        assert kin.best[kind][0].n_stable > cons.best[kind][0].n_stable
        q = D.configuration(corner, kin, kind, 0)
        assert q is not None
        assert sum_of_moments(CornerModel(q), kin.theta).stable_kinematic


def test_commands_registered():
    ap = build_parser()
    for argv in (["design", "--out", "x"], ["tune", "--adjust", "preload", "--out", "x"]):
        assert callable(ap.parse_args(argv).handler)
    assert ap.parse_args(["design", "--out", "x", "--wheel-moment", "kinematic"]).wheel_moment == "kinematic"
