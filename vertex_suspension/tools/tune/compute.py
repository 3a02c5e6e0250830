"""Chapter 4.1.4 settings optimiser: the computation of ``vertex-suspension tune``.

Files and the figure are written by :mod:`.report`, the command line is :mod:`.cli`.

Changes only the settings on a green list, the easily tuned ones of the gravity-offset (GO)
damper (section 4.1.4: "preload, crossover, and spring rates ... unlike re-welding structural
pivots"):

=============  ==============================  ==========
name           configuration key               unit
=============  ==============================  ==========
``preload``    Gravity_Offset_Spring.preload   in
``crossover``  ... rate_changeover (d_CRs)     in
``k_upper``    ... spring_constants[0]         lbf/in
``k_lower``    ... spring_constants[1]         lbf/in
=============  ==============================  ==========

Spring rates can be restricted to the springs on the shelf (``--springs 150,200,400``). The
settings are tied by the damper's interlocks (eqs. 3.20-3.21, errata 2,
:func:`vertex_suspension.tools.design.compute.dual_rate_interlocks`): the crossover deflection follows from
the ring distance, the preload and both rates and must stay positive, the rings sit on the
thread; these are the configuration's own checks, so the tools and a configuration file accept
the same settings. A crossover beyond the stroke is admissible (the rings are never reached).
Settings that break an interlock are refused (:func:`apply_settings`) and never proposed.

The criteria are those of section 4.1.4, on the quasi-static force in the SEE (the load cell in
the validation setup) over the FR sweep range of L12, -10.63 to 35.90 deg
(:func:`criteria`): lower maximum tension and maximum compression, a more linear profile (the
coefficient of variation of the slope and the ratio |a2/a1| of a quadratic fit over the angle in
degrees), and the zero-force crossing moved towards one end of the sweep. The search minimises
a loss built from them (:func:`loss`) over a grid of the adjusted settings, then refines the best
candidates on finer grids, all vectorised over candidates. The quasi-static force of a
candidate comes from an exact table of the member's load-to-force relation at each angle (the
GO settings change only the load the member carries, not the geometry); the recommended
settings are re-evaluated with :func:`vertex_suspension.model.statics.quasi_static`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Mapping, Sequence

import numpy as np

from ...model import units as u
from ..design.compute import dual_rate_interlocks
from ...model.dynamics import CornerModel
from ...model.elements import GravityLoad, dual_rate_force
from ..landmarks.compute import SWEEP_RANGE_DEG
from ...model.params import ConfigError, CornerParams
from ...model.params import crossover_deflection as gravity_offset_crossover_deflection
from ...model.statics import quasi_static

Array = np.ndarray

#: green list: setting name -> (GOParams field, config unit factor, unit text)
GREEN = {
    "preload": ("preload", u.IN, "in"),
    "crossover": ("rate_changeover", u.IN, "in"),
    "k_upper": ("k_upper", u.LBF_PER_IN, "lbf/in"),
    "k_lower": ("k_lower", u.LBF_PER_IN, "lbf/in"),
}
#: search ranges in the configuration's units: preload and rates as in chapter 2.3.5; the
#: crossover ring range is set per configuration (:func:`search_ranges`) and cut further by the
#: interlocks for each preload and pair of rates
RANGES = {"preload": (0.0, 6.0), "crossover": (0.0, 10.0), "k_upper": (100.0, 500.0), "k_lower": (100.0, 500.0)}
STEPS = {"preload": 0.25, "crossover": 0.25, "k_upper": 25.0, "k_lower": 25.0}
CRITERIA = ("max_tension_lbf", "max_compression_lbf", "mean_slope_lbf_per_deg", "slope_cv", "quadratic_ratio",
            "zero_crossing_deg")


# ---------------------------------------------------------------------------------------------
# Criteria of section 4.1.4
# ---------------------------------------------------------------------------------------------
def criteria(theta_deg: Array, force_lbf: Array, eps: float = 1e-9) -> dict[str, Array]:
    """Criteria of a force profile (tension +) sampled at ``theta_deg``; last axis = samples.

    * ``max_tension_lbf``, ``max_compression_lbf``: the largest tension and compression (0 if
      the profile never reaches that side);
    * ``mean_slope_lbf_per_deg``, ``slope_cv``: s_i = dF_i / dtheta_i over consecutive samples
      with |dtheta_i| > eps; CV = sigma_s / |mean s| (population standard deviation);
    * ``quadratic_ratio``: Q = |a2 / a1| of the least-squares fit F = a2 x^2 + a1 x + a0, x the
      angle in degrees;
    * ``zero_crossing_deg``: the first angle where the force changes sign (linear between
      samples), NaN if it keeps one sign; ``zero_end_distance_deg``: its distance from the
      nearer end of the sweep (0 without a crossing); ``minority_fraction``: the share of the
      samples on the less populated side: in tension (F > 0) or not.
    """
    x = np.asarray(theta_deg, float)
    f = np.asarray(force_lbf, float)
    dx, dy = np.diff(x), np.diff(f, axis=-1)
    valid = np.abs(dx) > eps
    s = dy[..., valid] / dx[valid]
    mean = s.mean(axis=-1)
    sigma = np.sqrt(((s - mean[..., None]) ** 2).mean(axis=-1))
    with np.errstate(divide="ignore", invalid="ignore"):
        cv = sigma / np.abs(mean)
    vander = np.stack([x**2, x, np.ones_like(x)], axis=1)
    coef = f @ np.linalg.pinv(vander).T                       # (..., 3): a2, a1, a0
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.abs(coef[..., 0] / coef[..., 1])
    sign = np.sign(f)
    change = (sign[..., :-1] * sign[..., 1:] < 0) | ((sign[..., :-1] != 0) & (sign[..., 1:] == 0))
    has = change.any(axis=-1)
    j = np.argmax(change, axis=-1)
    f0 = np.take_along_axis(f, j[..., None], -1)[..., 0]
    f1 = np.take_along_axis(f, (j + 1)[..., None], -1)[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        zc = x[j] + (x[j + 1] - x[j]) * f0 / (f0 - f1)
    zc = np.where(has, zc, np.nan)
    end = np.where(has, np.minimum(zc - x.min(), x.max() - zc), 0.0)
    pos = (f > 0).mean(axis=-1)
    return {"max_tension_lbf": np.maximum(f.max(axis=-1), 0.0),
            "max_compression_lbf": np.maximum(-f.min(axis=-1), 0.0),
            "mean_slope_lbf_per_deg": mean, "slope_cv": cv, "quadratic_ratio": q,
            "zero_crossing_deg": zc, "zero_end_distance_deg": end,
            "minority_fraction": np.minimum(pos, 1.0 - pos)}


#: the criteria that must not get worse, with the quantity that measures each
_JUDGED = ("max_tension_lbf", "max_compression_lbf", "slope_cv", "quadratic_ratio", "zero_end_distance_deg")


def loss(c: Mapping[str, Array], before: Mapping[str, float], ms_before: float, ms: Array) -> Array:
    """Section 4.1.4's loss, each criterion relative to the current settings.

    Heavy penalties for a higher maximum tension or compression than now (the chapter's bounds
    at the existing maxima and minima) and for a less linear profile or a crossing further from
    the ends than now; plus the mean square force about zero, the two linearity measures, the
    crossing's distance from the nearer end and the share of the profile on the minority side
    of zero (the chapter's bias penalty).
    """
    total = np.asarray(ms, float) / ms_before
    for name in _JUDGED:
        ref = max(float(before[name]), 1e-9)
        r = np.nan_to_num(np.asarray(c[name], float) / ref, nan=1e3, posinf=1e3)
        total = total + r + 100.0 * np.maximum(r - 1.0, 0.0)
    return total + np.asarray(c["minority_fraction"], float) / max(float(before["minority_fraction"]), 1e-3)


# ---------------------------------------------------------------------------------------------
# Settings and interlocks
# ---------------------------------------------------------------------------------------------
def current_settings(p: CornerParams) -> dict[str, float]:
    """The green-list settings of a corner, in the configuration's units."""
    return {name: getattr(p.go, fld) / f for name, (fld, f, _) in GREEN.items()}


def interlock_violations(p: CornerParams, settings: Mapping[str, float]) -> list[str]:
    """Names of the interlocks a set of settings (config units, missing = current) breaks."""
    cur = current_settings(p)
    unknown = sorted(set(settings) - set(GREEN))
    if unknown:
        return [f"not on the green list: {', '.join(unknown)}"]
    s = {**cur, **settings}
    locks = dual_rate_interlocks(p.go, np.asarray(s["k_upper"] * u.LBF_PER_IN), np.asarray(s["k_lower"] * u.LBF_PER_IN),
                                 np.asarray(s["preload"] * u.IN), np.asarray(s["crossover"] * u.IN))
    return [k for k, v in locks.items() if not bool(v)]


def apply_settings(p: CornerParams, settings: Mapping[str, float]) -> CornerParams:
    """The corner with the settings (config units) applied; refuses interlock violations."""
    bad = interlock_violations(p, settings)
    if bad:
        raise ConfigError(f"settings {dict(settings)} refused: interlock(s) {', '.join(bad)}")
    return p.with_values(**{f"go.{GREEN[k][0]}": float(v) * GREEN[k][1] for k, v in settings.items()})


def search_ranges(p: CornerParams) -> dict[str, tuple[float, float]]:
    """Ranges searched, config units. The crossover rings can sit anywhere on the thread from the
    connector base down to the slider's rest position at the largest preload (beyond it the
    crossover deflection would be negative): 0 to zero line + upper spring - stick-out + max preload."""
    go = p.go
    top = (go.preload_zero_line + go.spring_lengths[0] - go.connector_stickout) / u.IN + RANGES["preload"][1]
    return {**RANGES, "crossover": (0.0, float(top))}


def crossover_deflection(p: CornerParams, s: Mapping[str, Array]) -> Array:
    """eq. 3.20 solved for the crossover deflection (errata 2), settings in SI arrays."""
    return gravity_offset_crossover_deflection(p.go, s["k_upper"], s["k_lower"], s["preload"], s["crossover"])


def admissible(p: CornerParams, s: Mapping[str, Array]) -> Array:
    """Which settings (SI arrays: ``k_upper``, ``k_lower``, ``preload``, ``crossover``) pass the
    interlocks: the configuration's own checks (:func:`vertex_suspension.tools.design.compute.dual_rate_interlocks`)."""
    locks = dual_rate_interlocks(p.go, s["k_upper"], s["k_lower"], s["preload"], s["crossover"])
    return np.all(np.broadcast_arrays(*locks.values()), axis=0)


# ---------------------------------------------------------------------------------------------
# Fast, exact quasi-static profiles for many settings
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ProfileTable:
    """At each sweep angle, the member force as a function of the load it carries.

    At rest the member (SEE or load cell) holds everything else: the weight and the GO spring,
    q = Q_gravity + Q_GO. For a fixed geometry, q -> member force is one smooth monotone
    relation per angle (through the lever angle phi), tabulated here once from the model's own
    elements; the GO settings only change q.
    """

    theta: Array        #: (T,)
    q_gravity: Array    #: (T,) generalized force of the weight [N m]
    go_defl: Array      #: (T,) GO deflection [m]
    go_dl: Array        #: (T,) d L_GO / d theta [m]
    q_tab: Array        #: (T, P) load, increasing along P [N m]
    f_tab: Array        #: (T, P) member tension [N]

    @staticmethod
    def build(p: CornerParams, theta: Array, phi_half: float = 0.35, n_phi: int = 1401) -> "ProfileTable":
        model = CornerModel(p)
        phis = np.linspace(-phi_half, phi_half, n_phi)
        th2, ph2 = np.meshgrid(theta, phis, indexing="ij")
        k = model.snapshot_at_phi(th2, ph2)
        sea_side = {"see_spring", "load_cell", "see_damping"}
        q_member = sum((e.generalized_force(k) for e in model.elements if e.name in sea_side), np.zeros_like(th2))
        q_load = -q_member                                   # the load the member holds at rest
        tension = -model.element_forces(k)["member_force"]
        # keep the monotone branch around phi = 0 (the root quasi_static picks)
        i0 = n_phi // 2
        dq = np.sign(np.diff(q_load, axis=1))
        s0 = dq[:, i0:i0 + 1]
        bad = dq != s0
        j = np.arange(n_phi - 1)
        hi = np.where(bad & (j >= i0), j, n_phi - 1).min(axis=1)          # last good sample index
        lo = np.where(bad & (j < i0), j + 1, 0).max(axis=1)
        keep = (np.arange(n_phi)[None, :] >= lo[:, None]) & (np.arange(n_phi)[None, :] <= hi[:, None])
        # outside the branch: extend flat with +-inf loads so that interp flags them
        q_tab = np.where(keep, q_load, np.nan)
        f_tab = np.where(keep, tension, np.nan)
        flip = s0[:, 0] < 0
        q_tab[flip] = q_tab[flip, ::-1]
        f_tab[flip] = f_tab[flip, ::-1]
        g = model.geometry
        length, dl = g.go_length(theta)
        kk = model.snapshot_at_phi(theta, np.zeros_like(theta))
        return ProfileTable(theta, GravityLoad(p).generalized_force(kk), p.go.uncompressed_length - length, dl,
                            q_tab, f_tab)

    def tension(self, settings: Mapping[str, Array]) -> tuple[Array, Array]:
        """Member tension [N] for settings (SI arrays (N,)), and whether each has an equilibrium."""
        law = SimpleNamespace(k_eq=(1.0 / (1.0 / settings["k_upper"] + 1.0 / settings["k_lower"]))[:, None],
                              preload=settings["preload"][:, None], k_lower=settings["k_lower"][:, None],
                              crossover_deflection=settings["x_c"][:, None])
        q = self.q_gravity[None, :] + dual_rate_force(self.go_defl[None, :], law) * self.go_dl[None, :]
        out = np.empty_like(q)
        ok = np.ones(q.shape[0], bool)
        for j in range(self.theta.size):
            qt, ft = self.q_tab[j], self.f_tab[j]
            m = np.isfinite(qt)
            qt, ft = qt[m], ft[m]
            out[:, j] = np.interp(q[:, j], qt, ft)
            ok &= (q[:, j] >= qt[0]) & (q[:, j] <= qt[-1])
        return out, ok


def sweep(n: int) -> Array:
    return np.radians(np.linspace(*SWEEP_RANGE_DEG, n))


def exact_profile(p: CornerParams, theta: Array) -> tuple[Array, Array]:
    """Quasi-static member tension and actuator force [lbf] from the physics core."""
    qs = quasi_static(CornerModel(p), theta)
    return qs.member_force / u.LBF, qs.actuator_force / u.LBF


# ---------------------------------------------------------------------------------------------
# The search
# ---------------------------------------------------------------------------------------------
@dataclass
class TuneResult:
    adjust: list[str]
    springs: list[float] | None
    current: dict[str, float]
    recommended: dict[str, float]
    before: dict[str, Any]
    after: dict[str, Any]
    theta_deg: Array
    force_before: Array
    force_after: Array
    actuator_before: Array
    actuator_after: Array
    loss_before: float
    loss_after: float
    evaluated: int
    seconds: float
    travel_zero_deg: tuple[float, float] = (np.nan, np.nan)   #: zero crossing over the whole travel, before / after


def _candidates(adjust: Sequence[str], axes: Mapping[str, Array], cur: Mapping[str, float]) -> dict[str, Array]:
    grids = np.meshgrid(*[axes[a] for a in adjust], indexing="ij")
    out = {k: np.full(grids[0].size, v) for k, v in cur.items()}
    for a, gr in zip(adjust, grids):
        out[a] = gr.ravel().astype(float)
    return out


def _evaluate(p: CornerParams, table: ProfileTable, cand: Mapping[str, Array], before: Mapping[str, float],
              ms_before: float, chunk: int = 20000) -> tuple[Array, Array]:
    """Loss of every candidate (config units in, refused ones get +inf) and the interlock mask."""
    n = cand["preload"].size
    si = {k: np.asarray(cand[k], float) * GREEN[k][1] for k in GREEN}
    ok = admissible(p, si)
    si["x_c"] = crossover_deflection(p, si)
    out = np.full(n, np.inf)
    deg = np.degrees(table.theta)
    idx = np.flatnonzero(ok)
    for c0 in range(0, idx.size, chunk):
        sel = idx[c0:c0 + chunk]
        f, eq = table.tension({k: v[sel] for k, v in si.items()})
        f_lbf = f / u.LBF
        c = criteria(deg, f_lbf)
        val = loss(c, before, ms_before, (f_lbf**2).mean(axis=1))
        out[sel] = np.where(eq, val, np.inf)
    return out, ok


def optimise(p: CornerParams, adjust: Sequence[str], springs: Sequence[float] | None = None,
             n_search: int = 161, n_report: int = 400, rounds: int = 6, top: int = 4) -> TuneResult:
    """Find the green-list settings that best meet the chapter 4.1.4 criteria."""
    t0 = time.perf_counter()
    adjust = list(dict.fromkeys(adjust))
    unknown = [a for a in adjust if a not in GREEN]
    if not adjust or unknown:
        raise ConfigError(f"--adjust: {', '.join(unknown) or 'nothing'} not on the green list "
                          f"({', '.join(GREEN)})")
    rates_adjusted = [a for a in adjust if a in ("k_upper", "k_lower")]
    if springs is not None:
        springs = sorted({float(s) for s in springs})
        if not springs or min(springs) <= 0:
            raise ConfigError("--springs: spring rates must be positive numbers [lbf/in]")
        if not rates_adjusted:
            raise ConfigError("--springs restricts the spring rates, but neither k_upper nor k_lower is in --adjust")
    cur = current_settings(p)
    bad = interlock_violations(p, {})
    if bad:
        raise ConfigError(f"the current settings already break interlock(s) {', '.join(bad)}")
    theta = sweep(n_search)
    table = ProfileTable.build(p, theta)
    deg = np.degrees(theta)
    f0, _ = table.tension({k: np.array([v * GREEN[k][1]]) for k, v in cur.items()}
                          | {"x_c": np.array([p.go.crossover_deflection])})
    f0 = f0[0] / u.LBF
    c_before = {k: float(v) for k, v in criteria(deg, f0).items()}
    ms_before = float((f0**2).mean())
    discrete = {a: np.asarray(springs) for a in rates_adjusted} if springs is not None else {}

    ranges = search_ranges(p)

    def axis(a: str, centre: float | None, step: float) -> Array:
        if a in discrete:
            return discrete[a]
        lo, hi = ranges[a]
        if centre is None:
            return np.arange(lo, hi + 1e-9, step)
        return np.clip(centre + step * np.arange(-2, 3), lo, hi)

    axes = {a: axis(a, None, STEPS[a]) for a in adjust}
    cand = _candidates(adjust, axes, cur)
    vals, _ = _evaluate(p, table, cand, c_before, ms_before)
    evaluated = vals.size
    best = {k: v[np.argsort(vals)[:top]] for k, v in cand.items()}
    best_val = np.sort(vals)[:top]
    for r in range(1, rounds + 1):
        pool = {k: [v] for k, v in best.items()}
        for i in range(best["preload"].size):
            if not np.isfinite(best_val[i]):
                continue
            ax = {a: np.unique(axis(a, float(best[a][i]), STEPS[a] / 2**r)) for a in adjust}
            cc = _candidates(adjust, ax, {k: float(best[k][i]) for k in cur})
            for k in pool:
                pool[k].append(cc[k])
        merged = {k: np.concatenate(v) for k, v in pool.items()}
        vals, _ = _evaluate(p, table, merged, c_before, ms_before)
        evaluated += vals.size
        order = np.argsort(vals)
        # keep distinct candidates only
        keys = np.round(np.stack([merged[k] for k in GREEN], axis=1), 9)
        _, first = np.unique(keys[order], axis=0, return_index=True)
        order = order[np.sort(first)][:top]
        best = {k: v[order] for k, v in merged.items()}
        best_val = vals[order]
    if not np.isfinite(best_val[0]):
        raise ConfigError("no admissible settings: every candidate breaks an interlock or loses equilibrium")
    rec = {a: float(best[a][0]) for a in adjust}
    # practical resolution: 0.01 in on the rings, 0.1 lbf/in on the rates, if the interlocks allow
    rounded = {a: (round(v, 2) if GREEN[a][2] == "in" else round(v, 1)) for a, v in rec.items()}
    if not interlock_violations(p, rounded):
        rec = rounded
    new = apply_settings(p, rec)
    th_r = sweep(n_report)
    deg_r = np.degrees(th_r)
    fb, ab = exact_profile(p, th_r)
    fa, aa = exact_profile(new, th_r)
    before = {k: float(v) for k, v in criteria(deg_r, fb).items()}
    after = {k: float(v) for k, v in criteria(deg_r, fa).items()}
    l_before = float(loss(before, before, float((fb**2).mean()), float((fb**2).mean())))
    l_after = float(loss(after, before, float((fb**2).mean()), float((fa**2).mean())))
    th_t = np.linspace(*p.rover.swingarm_range, 240)
    zt = tuple(float(criteria(np.degrees(th_t), exact_profile(q, th_t)[0])["zero_crossing_deg"]) for q in (p, new))
    return TuneResult(adjust, springs, {a: cur[a] for a in GREEN}, rec, before, after, deg_r, fb, fa, ab, aa,
                      l_before, l_after, evaluated, time.perf_counter() - t0, zt)


# ---------------------------------------------------------------------------------------------
# The result document
# ---------------------------------------------------------------------------------------------
def _met(before: Mapping[str, float], after: Mapping[str, float]) -> dict[str, bool]:
    return {"lower_max_tension": after["max_tension_lbf"] < before["max_tension_lbf"],
            "lower_max_compression": after["max_compression_lbf"] < before["max_compression_lbf"]
            or before["max_compression_lbf"] == after["max_compression_lbf"] == 0.0,
            "lower_slope_cv": after["slope_cv"] < before["slope_cv"],
            "lower_quadratic_ratio": after["quadratic_ratio"] < before["quadratic_ratio"],
            "zero_crossing_towards_an_end": after["zero_end_distance_deg"] < before["zero_end_distance_deg"]
            or before["zero_end_distance_deg"] == after["zero_end_distance_deg"] == 0.0}


def document(p: CornerParams, res: TuneResult) -> dict[str, Any]:
    def clean(c: Mapping[str, float]) -> dict[str, float | None]:
        return {k: (None if not np.isfinite(v) else round(float(v), 6)) for k, v in c.items()}

    new = apply_settings(p, res.recommended)
    rec_full = {**res.current, **res.recommended}
    met = _met(res.before, res.after)

    def change(k: str) -> float | None:
        b, a = res.before[k], res.after[k]
        if not (np.isfinite(a) and np.isfinite(b)) or b == 0:
            return None
        return round(100.0 * (a - b) / abs(b), 2)

    units = {name: unit for name, (_, _, unit) in GREEN.items()}
    return {
        "corner": p.corner, "load_cell": p.load_cell,
        "sweep_deg": list(SWEEP_RANGE_DEG),
        "adjusted": res.adjust, "springs_on_shelf_lbf_per_in": res.springs,
        "units": units,
        "current": {k: round(v, 6) for k, v in res.current.items()},
        "recommended": {k: round(v, 6) for k, v in res.recommended.items()},
        "recommended_all": {k: round(v, 6) for k, v in rec_full.items()},
        "crossover_deflection_in": {"current": round(p.go.crossover_deflection / u.IN, 4),
                                    "recommended": round(new.go.crossover_deflection / u.IN, 4)},
        "crossover_in_stroke": {"current": bool(p.go.crossover_deflection <= p.go.travel),
                                "recommended": bool(new.go.crossover_deflection <= new.go.travel)},
        "criteria_before": clean(res.before),
        "criteria_after": clean(res.after),
        "change_percent": {k: change(k) for k in CRITERIA if k != "zero_crossing_deg"},
        "criteria_met": met,
        "all_criteria_met": all(met.values()),
        "zero_crossing_over_travel_deg": {"current": None if not np.isfinite(res.travel_zero_deg[0])
                                          else round(res.travel_zero_deg[0], 3),
                                          "recommended": None if not np.isfinite(res.travel_zero_deg[1])
                                          else round(res.travel_zero_deg[1], 3)},
        "max_actuator_tension_lbf": {"current": round(float(res.actuator_before.max()), 2),
                                     "recommended": round(float(res.actuator_after.max()), 2)},
        "loss": {"current": round(res.loss_before, 6), "recommended": round(res.loss_after, 6)},
        "candidates_evaluated": res.evaluated,
        "seconds": round(res.seconds, 2),
    }
