"""Reproduction of the dissertation's quantitative results: ``vertex-suspension paper``.

One :class:`Row` per published number: the paper's value, the model's, the model's *band*
(the range the model spans over quantities the dissertation does not publish: the settings of
each experiment, the unpublished sweep timing, the height of an impulse run), whether the
result was a calibration target (in-sample) or not (out-of-sample), the tolerance, the verdict
and, for a miss, its cause as measured here. Every number is computed from the configuration
at run time; nothing is copied from a previous run.

Verdicts: ``within tolerance`` (the model's value), ``band only`` (the model's value misses but
the band reaches the paper's value: an unpublished setting explains the miss), ``miss``.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from ...model import units as u
from ...model.dynamics import CornerModel
from ...model.params import CornerParams, VertexConfig
from ...model.statics import equilibrium, quasi_static, sum_of_moments
from ...sim import synthetic as S
from ..design import compute as D
from ..landmarks.compute import SWEEP_RANGE_DEG
from ..tune import compute as T

Array = np.ndarray

#: the L15 training impulse of chapter 4 (section 4.1.3.2)
L15_TORQUE = 165000.0 * u.IN_LBF
L15_DURATION = 0.22
#: the 2.3.6 text's preload of the final configuration ("approximately 1.5 in"), against L3's 1 in
PRELOAD_236_IN = 1.5


@dataclass(frozen=True)
class PaperSettings:
    """How much of the computation to run; ``reduced()`` keeps every row, on coarser grids."""

    design_grid: str = "full"
    design_weights: tuple[float, ...] = tuple(float(w) for w in range(1800, 3601, 100))
    tune_search: int = 161
    tune_report: int = 400
    grid_step_in: float = 0.05                 #: preload / ring grid of the 4.1.4 band
    sweep_samples: int = 400
    l15_heights_deg: tuple[float, ...] = (0.0, 10.0, 20.0, 30.0)
    l15_bisections: int = 10
    hysteresis_period_s: float = 60.0
    cv: bool = True

    @staticmethod
    def reduced() -> "PaperSettings":
        return PaperSettings(design_grid="small", design_weights=(1800.0, 2600.0, 2900.0, 3600.0),
                             tune_search=41, tune_report=120, grid_step_in=0.25, sweep_samples=120,
                             l15_heights_deg=(0.0, 20.0), l15_bisections=6)


@dataclass
class Row:
    id: str
    group: str
    quantity: str
    unit: str
    paper: Any
    model: Any
    band: list[float] | None
    in_sample: bool
    tolerance: str
    verdict: str
    cause: str = ""
    details: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return _clean(dataclasses.asdict(self))


def _clean(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return None if not np.isfinite(v) else round(float(v), 4)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    return v


def verdict(model: float, lo: float, hi: float, band: Sequence[float] | None = None) -> str:
    """``within tolerance`` if lo <= model <= hi; ``band only`` if the band overlaps [lo, hi]."""
    if np.isfinite(model) and lo <= model <= hi:
        return "within tolerance"
    if band is not None and np.all(np.isfinite(band)) and band[0] <= hi and band[1] >= lo:
        return "band only"
    return "miss"


def _rel(paper: float, frac: float) -> tuple[float, float]:
    d = abs(paper) * frac
    return paper - d, paper + d


# ---------------------------------------------------------------------------------------------
# Configuration variants the dissertation leaves open
# ---------------------------------------------------------------------------------------------
def preload_keeping_crossover(p: CornerParams, preload_in: float) -> CornerParams:
    """The GO preload changed with the crossover rings moved so that the crossover deflection
    (L4) stays: the 2.3.6 text's final configuration ("approximately 1.5 in of preload and a
    crossover transition occurring at 27.3 deg")."""
    go = p.go
    xp = preload_in * u.IN
    ring = go.rate_changeover + (xp - go.preload) * go.k_eq / go.k_lower
    return p.with_values(**{"go.preload": xp, "go.rate_changeover": ring})


def bushing_about_phi(p: CornerParams) -> CornerParams:
    """Section 3.2.4's reading of the strap and bushing rate: V = 1/2 k_SEA (phi l_m)^2 about the
    lever angle, l_m the actuator mounting length, instead of k_SEA along the SEE axis. Applied
    as the SEE-axis rate with the same stiffness about phi at the strap-held pose."""
    g = CornerModel(p).geometry
    _, dphi = g.see_deflection(np.array(0.0))
    l_m = p.sea.actuator_mounting_point[0]
    return p.with_values(**{"sea.bushing_rate": p.sea.bushing_rate * (l_m / float(dphi)) ** 2})


def stop_radius_half_mount(p: CornerParams) -> CornerParams:
    """Section 3.3.6.1's hard-stop radius: half the actuator mounting length, l_swA / 2."""
    return p.with_values(**{"rover.upper_hard_stop_radius": 0.5 * p.sea.actuator_mounting_point[0]})


# ---------------------------------------------------------------------------------------------
# Chapter 2: stability verdict (Fig. 2.20) and the design limits of 2.3.5
# ---------------------------------------------------------------------------------------------
def rows_chapter2(cfg: VertexConfig, s: PaperSettings) -> list[Row]:
    p = cfg.corner("fr").replace(load_cell=False)
    theta = D.travel(p, 121)

    def m_min(q: CornerParams) -> float:
        return float(sum_of_moments(CornerModel(q), theta).m_total.min() / u.IN_LBF)

    base = m_min(p)
    alt = m_min(preload_keeping_crossover(p, PRELOAD_236_IN))
    band = [min(base, alt), max(base, alt)]
    ms = sum_of_moments(CornerModel(p), theta)
    need = float(-(ms.m_total.min()) / u.IN_LBF)
    return [Row("ch2_fig2_20", "ch2", "as-built corner under eq. 2.6 at 2600 lbf: min M_total over the travel",
                "in lbf", "stable (>= 0)", base, band, False, ">= 0",
                "within tolerance" if base >= 0 else ("band only" if band[1] >= 0 else "miss"),
                ("the SEA's full-contribution moment (eq. 2.1) is fixed by L11's measured forces with L4 and L6; "
                 f"eq. 2.6's constant 1.3 l_sw arm then needs {need:.0f} in lbf more at the bottom of the travel; "
                 "with the exact (kinematic) wheel moment the corner is stable"),
                {"preload_1_5_in": alt,
                 "kinematic_wheel_moment_min": float(ms.m_total_kinematic.min() / u.IN_LBF),
                 "theta_of_min_deg": float(np.degrees(theta[np.argmin(ms.m_total)]))})]


def rows_design(cfg: VertexConfig, s: PaperSettings) -> tuple[list[Row], dict[str, Any]]:
    p = cfg.corner("fr")
    space = D.DesignSpace.small() if s.design_grid == "small" else D.DesignSpace()
    weights = list(s.design_weights)
    res = D.search(p, space, weights, "conservative")
    lever_fixed = D.search(p, D.as_built_lever_space(space), weights, "conservative")

    def max_weight(r: D.SearchResult, kind: str) -> float:
        ok = [w for w, b in zip(r.weights_lbf, r.best[kind]) if b.geometry >= 0]
        return max(ok) if ok else float("nan")

    def peaks(r: D.SearchResult, kind: str) -> Array:
        return np.array([b.peak / u.IN_LBF if b.geometry >= 0 else np.nan for b in r.best[kind]])

    single, single_fixed = max_weight(res, "single"), max_weight(lever_fixed, "single")
    dual, dual_fixed = max_weight(res, "dual"), max_weight(lever_fixed, "dual")
    ps, pd = peaks(res, "single"), peaks(res, "dual")
    both = np.isfinite(ps) & np.isfinite(pd)
    lower = float(np.mean(pd[both] < ps[both])) if both.any() else float("nan")
    # the 50 lbf/in single-rate spring outside the chapter's 100-500 grid
    soft = dataclasses.replace(space, rates_lbf_per_in=(50.0, *space.rates_lbf_per_in))
    res50 = D.search(p, soft, weights, "conservative", kinds=("single",))
    ps50 = peaks(res50, "single")
    both50 = np.isfinite(ps50) & np.isfinite(pd)
    lower50 = float(np.mean(pd[both50] < ps50[both50])) if both50.any() else float("nan")
    band_s = sorted([single_fixed, single])
    rows = [
        Row("d235_single_limit", "d235", "heaviest rover with a stable single-rate replacement", "lbf", 2900.0,
            single, band_s, False, "2800..3000 (about 2900)", verdict(single, 2800.0, 3000.0, band_s),
            ("the placement grid is unpublished: with the lever as built the limit is "
             f"{single_fixed:.0f} lbf, with every bracket of the grid {single:.0f} lbf; "
             "the chapter's grid lies between"),
            {"lever_as_built": single_fixed, "bracket_grid": single, "grid": s.design_grid}),
        Row("d235_dual_all", "d235", "heaviest rover with a stable dual-rate replacement", "lbf", 3600.0,
            dual, sorted([dual_fixed, dual]), False, ">= 3600 (every weight)",
            verdict(dual, 3600.0, np.inf, sorted([dual_fixed, dual])),
            "" if dual >= 3600 else "with the lever as built the dual-rate spring alone does not reach every weight",
            {"lever_as_built": dual_fixed}),
        Row("d235_dual_lower", "d235", "share of weights where the best dual-rate peak is below the single-rate",
            "-", 1.0, lower, sorted([lower50, lower]), False, ">= 0.9 (\"consistently lower\")",
            verdict(lower, 0.9, 1.0, sorted([lower50, lower])),
            ("holds on the chapter's 100-500 lbf/in grid; a 50 lbf/in single-rate spring (outside the grid) "
             f"brings the share to {lower50:.2f}") if lower50 < 0.9 else "",
            {"with_50_lbf_per_in_single": lower50, "weights": weights}),
    ]
    figs = {"weights": weights, "single": ps.tolist(), "dual": pd.tolist(), "single_50": ps50.tolist()}
    return rows, figs


# ---------------------------------------------------------------------------------------------
# Tables 2.2 and 2.3: the load-cell sweep
# ---------------------------------------------------------------------------------------------
def sweep_profile(p: CornerParams, n: int, timing: str = "actuator") -> tuple[Array, Array]:
    """Quasi-static member tension [lbf] over the FR sweep, sampled uniformly in time.

    ``timing='actuator'``: the actuator length moves at a constant rate (a triangle in d);
    ``'angle'``: the swingarm angle moves at a constant rate. The dissertation gives only the
    peak rates (Table 2.3), so the two bracket the time weighting."""
    model = CornerModel(p)
    g = model.geometry
    lo, hi = np.radians(SWEEP_RANGE_DEG)
    if timing == "angle":
        th = np.linspace(lo, hi, n)
    else:
        fine = np.linspace(lo, hi, 4 * n)
        d, _, _ = g.actuator_length(fine, np.zeros_like(fine))
        dd = np.linspace(d.min(), d.max(), n)
        order = np.argsort(d)
        th = np.interp(dd, d[order], fine[order])
    return np.degrees(th), quasi_static(model, th).member_force / u.LBF


def rows_sweep(cfg: VertexConfig, s: PaperSettings) -> list[Row]:
    p = cfg.corner("fr")
    stats = {}
    for name, q in (("base", p), ("preload", preload_keeping_crossover(p, PRELOAD_236_IN))):
        for timing in ("actuator", "angle"):
            _, f = sweep_profile(q, s.sweep_samples, timing)
            stats[(name, timing)] = (f.min(), f.max(), f.mean(), f.std())
    rows = []
    spec = [("t22_min", "minimum", -337.81, 0, True), ("t22_max", "maximum", 935.78, 1, True),
            ("t22_mean", "mean", 132.36, 2, False), ("t22_std", "standard deviation", 287.90, 3, False)]
    for rid, what, paper, i, ins in spec:
        model = float(stats[("base", "actuator")][i])
        vals = [float(v[i]) for v in stats.values()]
        band = [min(vals), max(vals)]
        lo, hi = _rel(paper, 0.25)
        cause = ""
        if not ins and verdict(model, lo, hi) != "within tolerance":
            cause = "sweep timing and GO preload (1.0 or 1.5 in) move it over the band"
        rows.append(Row(rid, "t22", f"Table 2.2: load-cell force {what}", "lbf", paper, model, band, ins,
                        "+-25 % (L11's tolerance)", verdict(model, lo, hi, band), cause,
                        {"angle_timing": float(stats[("base", "angle")][i]),
                         "preload_1_5_in": float(stats[("preload", "actuator")][i])}))
    # Table 2.3: the SEE-fitted corners at the FR sweep's actuator extremes
    fl = cfg.corner("fl")
    g_fr = CornerModel(p).geometry
    lo, hi = np.radians(SWEEP_RANGE_DEG)
    d_ends, _, _ = g_fr.actuator_length(np.array([lo, hi]), np.zeros(2))
    m_fl = CornerModel(fl)
    th_fl = [float(np.degrees(equilibrium(m_fl, float(d)))) for d in d_ends]
    other = {"min": (-7.11, -8.06, -6.41), "max": (38.14, 35.90, 38.58)}
    for j, key in enumerate(("min", "max")):
        paper = float(np.mean(other[key]))
        rows.append(Row(f"t23_{key}", "t23", f"Table 2.3: {key} angle of the SEE-fitted corners (FL/RR/RL mean) "
                        "at the FR sweep's actuator lengths", "deg", paper, th_fl[j],
                        None, False, "+-1 deg",
                        verdict(th_fl[j], paper - 1.0, paper + 1.0),
                        ("at FR's actuator lengths the model's SEE corners sit lower than the rigidised FR corner "
                         "(their strap side must stretch by its preload, 550 lbf at 3800 lbf/in, before it carries "
                         "tension, where the load cell carries it from zero); measured, they reach higher, so the "
                         "load cell's rigidisation, the dissertation's explanation, moves them the other way in the "
                         "model, and the per-corner commands and payload it would need are unpublished")
                        if abs(th_fl[j] - paper) > 1.0 else "",
                        {"fr_deg": float(np.degrees([lo, hi][j])), "corners_fl_rr_rl": list(other[key])}))
    return rows


# ---------------------------------------------------------------------------------------------
# L13: hysteresis between the two directions of the sweep
# ---------------------------------------------------------------------------------------------
def sweep_hysteresis(p: CornerParams, period: float) -> tuple[Array, Array, Array]:
    """One dynamic height cycle (the model's friction and damping): per angle bin, the tension
    moving up minus moving down [lbf], and the mean |d delta / d theta| [m/rad] of the bin."""
    model = CornerModel(p)
    sc = S.sweep_scenario(model, cycles=1.0, period=period)
    traj = S._integrate(model, sc, 0.01)
    tr = S.truth_of(model, traj)
    th = np.degrees(tr["theta"])
    w = tr["theta_dot"]
    f = tr["see_force"] / u.LBF
    k = traj.snapshots(model)
    arm = np.abs(k.delta_theta)
    edges = np.linspace(SWEEP_RANGE_DEG[0] + 3.0, SWEEP_RANGE_DEG[1] - 3.0, 28)
    up, dn = w > 1e-3, w < -1e-3
    h, a, c = [], [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        iu, idn = up & (th >= lo) & (th < hi), dn & (th >= lo) & (th < hi)
        if iu.sum() < 3 or idn.sum() < 3:
            continue
        fu, fd = f[iu].mean(), f[idn].mean()
        if min(abs(fu), abs(fd)) < 60.0:          # leave out the tension/compression transition
            continue
        h.append(fu - fd)
        a.append(arm[iu | idn].mean())
        c.append(0.5 * (lo + hi))
    return np.array(c), np.array(h), np.array(a)


def rows_hysteresis(cfg: VertexConfig, s: PaperSettings) -> list[Row]:
    p = cfg.corner("fr")
    c, h, arm = sweep_hysteresis(p, s.hysteresis_period_s)
    med = float(np.median(np.abs(h)))
    band = [float(np.abs(h).min()), float(np.abs(h).max())]
    # closed form for the friction candidate (one extra Coulomb torque, both directions): at rest
    # the member carries the extra torque through |d delta/d theta|, so the up-down gap grows by
    # 2 T / |d delta / d theta|
    target = 185.0 * u.LBF
    need = float(np.median((target - np.abs(h) * u.LBF) * arm / 2.0))
    return [Row("l13_hysteresis", "l13", "L13: force hysteresis between the sweep directions (median over angle bins)",
                "lbf", [150.0, 220.0], med, band, False, "150..220", verdict(med, 150.0, 220.0, band),
                ("the configured pivot friction and damping (unpublished) give too little; an extra Coulomb pivot "
                 f"torque of about {need:.0f} N m per direction ({need / u.IN_LBF:.0f} in lbf; "
                 "the diagnosis's friction "
                 "candidate) brings the median to 185 lbf") if med < 150.0 else "",
                {"extra_coulomb_torque_Nm": need, "bins_deg": c.tolist(), "gap_lbf": h.tolist()})]


# ---------------------------------------------------------------------------------------------
# L14: the identified as-built values
# ---------------------------------------------------------------------------------------------
def equivalent_lengths(p: CornerParams) -> tuple[float, float]:
    """The wheel point as chapter 4 parametrises it (caster 0 at theta = 0): the wheel centre's
    distance along the swingarm and below it at theta = 0 [in]."""
    g = CornerModel(p).geometry
    wx, wy = g.wheel_centre(np.array(0.0))
    return float(wx / u.IN), float(-wy / u.IN)


def rows_l14(cfg: VertexConfig, s: PaperSettings) -> list[Row]:
    p = cfg.corner("fr")
    r = p.rover
    lsw, low = equivalent_lengths(p)
    rows = []
    for rid, what, paper, model, unit in (
            ("l14_sprung", "sprung weight", 1397.79, r.sprung_mass / u.LB_MASS, "lbf"),
            ("l14_swingarm_mass", "swingarm weight", 47.78, r.swingarm_mass / u.LB_MASS, "lbf"),
            ("l14_k_upper", "GO upper rate", 201.76, p.go.k_upper / u.LBF_PER_IN, "lbf/in"),
            ("l14_k_lower", "GO lower rate", 401.89, p.go.k_lower / u.LBF_PER_IN, "lbf/in")):
        lo, hi = _rel(paper, 0.05)
        rows.append(Row(rid, "l14_inputs", f"L14: identified {what}", unit, paper, float(model), None, True,
                        "+-5 %", verdict(float(model), lo, hi),
                        "", {"note": "a configuration input (the nominal value), not a prediction"}))
    for rid, what, paper, model in (("l14_swingarm_length", "swingarm length", 32.09, lsw),
                                    ("l14_over_wheel", "over-wheel steering length", 25.98, low)):
        band = None
        lo, hi = paper - 1.0, paper + 1.0
        rows.append(Row(rid, "l14", f"L14: identified equivalent {what} (wheel centre at theta = 0)", "in", paper,
                        model, band, False, "+-1 in", verdict(model, lo, hi),
                        ("the configuration's caster reference angle (20 deg, chosen so that L4 and L6 hold together) "
                         "puts the wheel inboard of the 34.5 in tip at theta = 0") if abs(model - paper) > 1.0 else "",
                        {"configured_lengths_in": [r.swingarm_length / u.IN, r.over_wheel_steering_length / u.IN],
                         "caster_reference_deg": float(np.degrees(r.caster_reference_angle))}))
    return rows


# ---------------------------------------------------------------------------------------------
# L15: the training impulse
# ---------------------------------------------------------------------------------------------
def impulse_peak(p: CornerParams, height_deg: float, torque: float, duration: float = L15_DURATION) -> float:
    """Peak swingarm angle [deg] of an obstacle impulse on the SEE-fitted corner."""
    model = CornerModel(p.replace(load_cell=False))
    sc = S.impulse_scenario(model, theta_deg=height_deg, magnitude=torque, duration=duration, t0=0.2,
                            t_end=0.2 + duration + 1.0)
    traj = S._integrate(model, sc, 0.005)
    return float(np.degrees(traj.theta.max()))


def largest_within_travel(p: CornerParams, height_deg: float, bisections: int,
                          duration: float = L15_DURATION) -> float:
    """The largest impulse torque [N m] (for ``duration``) that keeps the swingarm below its stop."""
    top = float(np.degrees(p.rover.swingarm_range[1]))
    lo, hi = 0.0, L15_TORQUE
    if impulse_peak(p, height_deg, hi, duration) <= top:
        return hi
    for _ in range(bisections):
        mid = 0.5 * (lo + hi)
        if impulse_peak(p, height_deg, mid, duration) <= top:
            lo = mid
        else:
            hi = mid
    return lo


def rows_l15(cfg: VertexConfig, s: PaperSettings) -> list[Row]:
    p = cfg.corner("fl")                          # the dynamic runs: load cell removed, SEE fitted
    top = float(np.degrees(p.rover.swingarm_range[1]))
    peaks = {h: impulse_peak(p, h, L15_TORQUE) for h in s.l15_heights_deg}
    mid = 20.0 if 20.0 in peaks else list(peaks)[len(peaks) // 2]
    band = [min(peaks.values()), max(peaks.values())]
    largest = {h: largest_within_travel(p, h, s.l15_bisections) for h in s.l15_heights_deg}
    variants = {"hard stop radius l_swA/2": impulse_peak(stop_radius_half_mount(p), mid, L15_TORQUE),
                "bushing k_SEA about phi times l_m": impulse_peak(bushing_about_phi(p), mid, L15_TORQUE)}
    model = CornerModel(p)
    m_eff, _ = model.mass(np.radians(mid))
    omega = L15_TORQUE * L15_DURATION / float(m_eff)
    best = max(largest.values())
    return [Row("l15_impulse", "l15", "L15: peak swingarm angle under the training impulse (165,000 in lbf, 0.22 s)",
                "deg", f"within the travel (<= {top:g})", peaks[mid], band, False, f"<= {top:g}",
                verdict(peaks[mid], -np.inf, top, band),
                (f"an angular impulse of {L15_TORQUE * L15_DURATION:.0f} N m s on the model's "
                 f"{float(m_eff):.0f} kg m^2 "
                 f"corner starts the swingarm at about {omega:.1f} rad/s; the rubber stop cannot hold that. "
                 "The largest "
                 f"impulse the model keeps within its travel is {best:.0f} N m for 0.22 s ({best / L15_TORQUE:.0%} of "
                 "L15) at the most favourable height; section 3.3.6.1's stop radius and bushing reading "
                 "make it worse, not better") if peaks[mid] > top else "",
                {"peak_by_height_deg": {str(h): v for h, v in peaks.items()},
                 "largest_torque_within_travel_Nm": {str(h): v for h, v in largest.items()},
                 "variants_peak_deg_at_mid_height": variants, "mid_height_deg": mid,
                 "effective_inertia_kg_m2": float(m_eff)})]


# ---------------------------------------------------------------------------------------------
# 4.1.4: inverted GO springs, and the optimiser's choice
# ---------------------------------------------------------------------------------------------
CRIT_414 = (("414_tension", "max SEE tension change", "max_tension_lbf", -15.2),
            ("414_compression", "max compression change", "max_compression_lbf", -20.4),
            ("414_slope", "mean slope change", "mean_slope_lbf_per_deg", -23.9))


def inverted_settings_grid(p: CornerParams, s: PaperSettings) -> dict[str, Any]:
    """Criteria of the 400 / 200 lbf/in inverted springs over every admissible preload and ring
    setting (the experiment's settings are unpublished), relative to the as-built profile."""
    th = T.sweep(s.tune_search)
    deg = np.degrees(th)
    tab = T.ProfileTable.build(p, th)
    cur = T.current_settings(p)
    si0 = {k: np.array([v * T.GREEN[k][1]]) for k, v in cur.items()}
    si0["x_c"] = np.array([p.go.crossover_deflection])
    f0, _ = tab.tension(si0)
    c0 = {k: float(np.asarray(v).ravel()[0]) for k, v in T.criteria(deg, f0 / u.LBF).items()}
    step = s.grid_step_in
    top = T.search_ranges(p)["crossover"][1]
    pre, ring = np.meshgrid(np.arange(0.0, 6.0 + 1e-9, step), np.arange(0.0, top + 1e-9, step), indexing="ij")
    n = pre.size
    si = {"preload": pre.ravel() * u.IN, "crossover": ring.ravel() * u.IN,
          "k_upper": np.full(n, 400.0 * u.LBF_PER_IN), "k_lower": np.full(n, 200.0 * u.LBF_PER_IN)}
    ok = T.admissible(p, si)
    si = {k: v[ok] for k, v in si.items()}
    si["x_c"] = T.crossover_deflection(p, si)
    f, eq = tab.tension(si)
    c = T.criteria(deg, f / u.LBF)
    out = {"before": c0, "eq": eq, "settings": si}
    for _, _, key, _ in CRIT_414:
        out[key] = 100.0 * (c[key] - c0[key]) / abs(c0[key])
    out["cv_ratio"] = 100.0 * c["slope_cv"] / c0["slope_cv"]
    out["q_ratio"] = c["quadratic_ratio"] / c0["quadratic_ratio"]
    return out


def rows_414(cfg: VertexConfig, s: PaperSettings) -> list[Row]:
    p = cfg.corner("fr")
    grid = inverted_settings_grid(p, s)
    eq = grid["eq"]
    swapped = T.apply_settings(p, {"k_upper": 400.0, "k_lower": 200.0})
    th = T.sweep(s.tune_report)
    deg = np.degrees(th)
    fb, _ = T.exact_profile(p, th)
    fa, _ = T.exact_profile(swapped, th)
    cb, ca = T.criteria(deg, fb), T.criteria(deg, fa)
    point = {key: float(100.0 * (ca[key] - cb[key]) / abs(cb[key])) for _, _, key, _ in CRIT_414}
    point["cv_ratio"] = float(100.0 * ca["slope_cv"] / cb["slope_cv"])
    point["q_ratio"] = float(ca["quadratic_ratio"] / cb["quadratic_ratio"])
    target = np.array([v for *_, v in CRIT_414] + [42.2])
    keys = [k for _, _, k, _ in CRIT_414] + ["cv_ratio"]
    dist = np.sqrt(sum((grid[k] - t) ** 2 for k, t in zip(keys, target)))
    dist = np.where(eq, dist, np.inf)
    i = int(np.argmin(dist))
    nearest = {"preload_in": float(grid["settings"]["preload"][i] / u.IN),
               "rings_in": float(grid["settings"]["crossover"][i] / u.IN),
               "crossover_deflection_in": float(grid["settings"]["x_c"][i] / u.IN),
               **{k: float(grid[k][i]) for k in (*keys, "q_ratio")}}
    joint = (np.abs(grid["max_tension_lbf"] + 15.2) <= 5) & (np.abs(grid["max_compression_lbf"] + 20.4) <= 5) \
        & (np.abs(grid["mean_slope_lbf_per_deg"] + 23.9) <= 5) & (np.abs(grid["cv_ratio"] - 42.2) <= 5) & eq
    cause = ("with the rings and preload left as before, swapping the rates keeps k_eq and the preload force, so "
             "the compression side cannot move; the re-assembly's ring and preload settings are unpublished: "
             f"preload {nearest['preload_in']:.2f} in with the rings at {nearest['rings_in']:.2f} in gives "
             f"{nearest['max_tension_lbf']:+.1f} / {nearest['max_compression_lbf']:+.1f} / "
             f"{nearest['mean_slope_lbf_per_deg']:+.1f} % and CV {nearest['cv_ratio']:.1f} %")
    rows = []
    for rid, what, key, paper in CRIT_414:
        v = grid[key][eq]
        band = [float(np.nanmin(v)), float(np.nanmax(v))]
        vd = verdict(point[key], paper - 5.0, paper + 5.0, band)
        rows.append(Row(rid, "414", f"4.1.4 inverted springs (400/200): {what}", "%", paper, point[key], band, False,
                        "+-5 points", vd, cause if vd != "within tolerance" else "",
                        {"nearest_setting": nearest}))
    v = grid["cv_ratio"][eq]
    band = [float(np.nanmin(v)), float(np.nanmax(v))]
    vd = verdict(point["cv_ratio"], 37.2, 47.2, band)
    rows.append(Row("414_cv", "414", "4.1.4 inverted springs: slope CV as a share of the original", "%", 42.2,
                    point["cv_ratio"], band, False, "+-5 points", vd, cause if vd != "within tolerance" else "",
                    {"nearest_setting": nearest}))
    v = grid["q_ratio"][eq]
    band = [float(np.nanmin(v)), float(np.nanmax(v))]
    rows.append(Row("414_q", "414", "4.1.4 inverted springs: quadratic ratio Q as a share of the original", "-",
                    0.1, point["q_ratio"], band, False, "1/30..1/3 (\"an order of magnitude\")",
                    verdict(point["q_ratio"], 1 / 30, 1 / 3, band), "", {"nearest_setting": nearest}))
    rows.append(Row("414_joint", "414", "4.1.4: admissible settings meeting the four criteria together", "count",
                    ">= 1", int(joint.sum()), None, False, ">= 1", "within tolerance" if joint.any() else "miss",
                    "" if joint.any() else "no admissible ring and preload setting meets all four within 5 points",
                    {"grid_step_in": s.grid_step_in, "admissible_settings": int(eq.sum())}))
    # the optimiser with the rates free (the network's choice: inverted, 377 top / 207 bottom)
    for rid, adjust, shelf in (("414_rates_shelf", ["k_upper", "k_lower"], [150.0, 200.0, 400.0]),
                               ("414_rates_free", ["k_upper", "k_lower"], None),
                               ("414_all_free", ["preload", "crossover", "k_upper", "k_lower"], None)):
        res = T.optimise(p, adjust, shelf, n_search=s.tune_search, n_report=s.tune_report)
        rec = {**res.current, **res.recommended}
        inverted = rec["k_upper"] > rec["k_lower"]
        what = "the shelf's springs (150, 200, 400)" if shelf else "any rate 100-500"
        rows.append(Row(rid, "414_tune", f"4.1.4: optimiser's rates with {', '.join(adjust)} free, {what} "
                        "(upper > lower?)", "lbf/in",
                        "inverted: 400 top / 200 bottom (shelf)" if shelf else "inverted: 377 top / 207 bottom",
                        f"{rec['k_upper']:.1f} / {rec['k_lower']:.1f}", None, False, "upper > lower",
                        "within tolerance" if inverted else "miss",
                        "" if inverted else ("with preload and rings fixed the criteria prefer a stiffer lower spring; "
                                             "the inversion appears once preload and rings move with the rates"),
                        {"recommended": rec, "all_criteria_met": bool(T.document(p, res)["all_criteria_met"])}))
    return rows


# ---------------------------------------------------------------------------------------------
def fidelity_rows(cfg: VertexConfig, s: PaperSettings,
                  progress: Callable[[str], None] | None = None) -> tuple[list[Row], dict[str, Any]]:
    """Every row, with the design search's curves for the figure."""
    rows: list[Row] = []
    extra: dict[str, Any] = {}
    steps: list[tuple[str, Callable[[], Any]]] = [
        ("chapter 2", lambda: rows_chapter2(cfg, s)), ("Tables 2.2 / 2.3", lambda: rows_sweep(cfg, s)),
        ("L13", lambda: rows_hysteresis(cfg, s)), ("L14", lambda: rows_l14(cfg, s)),
        ("L15", lambda: rows_l15(cfg, s)), ("4.1.4", lambda: rows_414(cfg, s))]
    timings = {}
    for name, fn in steps:
        t0 = time.perf_counter()
        rows += fn()
        timings[name] = time.perf_counter() - t0
        if progress:
            progress(f"{name}: {timings[name]:.1f} s")
    t0 = time.perf_counter()
    drows, figs = rows_design(cfg, s)
    rows += drows
    timings["2.3.5"] = time.perf_counter() - t0
    if progress:
        progress(f"2.3.5: {timings['2.3.5']:.1f} s")
    extra["design_curves"] = figs
    extra["timings_s"] = timings
    return rows, extra


def out_of_sample_summary(rows: Sequence[Row]) -> dict[str, Any]:
    oos = [r for r in rows if not r.in_sample]
    ok = [r for r in oos if r.verdict == "within tolerance"]
    return {"count": len(ok), "of": len(oos), "share": round(len(ok) / len(oos), 4) if oos else None,
            "band_only": sum(r.verdict == "band only" for r in oos)}
