"""Blind test: effects and magnitudes drawn at random and hidden, SYNTHETIC training and
held-out data generated, the diagnosis run, and only then the scorer compares.

The diagnosis sees nothing but the data (:class:`~.data.Dataset`); the drawn effect stays in
this module's trial record. Reported: the confusion matrix (true effect x top-1 diagnosis,
"none" for "no significant gap"), top-1 accuracy per effect, the held-out gap reduction and
the false-alarm rate on effect-free data.

Detectability: a trial counts as *above the threshold* when the injected effect raises the
nominal model's held-out residual RMS to at least sqrt(2) times the noise, i.e. its gap (the
RMS excess over the noise, in noise units) is at least ``DETECTABLE_GAP`` = 1. The default
magnitude range of :func:`~.injected.draw` (levels 0..1) lies well above it (held-out gaps of
about 4 to 50 noise units); ``levels`` below 0 draw weaker effects, down to and below the
threshold (docs/diagnosis.md, section 5).
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..model.params import CornerParams
from . import generate as G
from ..sim import injected
from .engine import diagnose
from ..sim import sensor_effects as SE
from .report import metrics, reduction

DETECTABLE_GAP = 1.0
NONE = "none"


def all_effects() -> list[str]:
    """Every effect the blind test draws: the rover's (:mod:`injected`) and the sensor path's
    (:mod:`sensor_effects`), less those the data cannot identify (``SE.NOT_IDENTIFIABLE``: a
    persistent offset of the drive's length is profiled away with its power-cycle offset)."""
    return list(injected.INJECTABLE) + [n for n in SE.SENSOR_EFFECTS if n not in SE.NOT_IDENTIFIABLE]


def schedule(trials: int, rng: np.random.Generator, effects: Sequence[str], combos: int = 1) -> list[list[str]]:
    """The effects of each trial: about one in five effect-free, the rest ``combos`` distinct
    effects each; single effects cycle through the effects in a random order, combinations
    are drawn at random."""
    n_null = max(1, int(round(0.2 * trials))) if trials > 1 else 0
    effects = list(effects)
    if combos <= 1:
        order = list(rng.permutation(effects))
        labels = [[str(order[i % len(order)])] for i in range(trials - n_null)]
    else:
        labels = [[str(x) for x in rng.choice(effects, size=combos, replace=False)] for _ in range(trials - n_null)]
    labels += [[] for _ in range(n_null)]
    return [labels[i] for i in rng.permutation(len(labels))]


def draw(name: str, rng: np.random.Generator, level: float) -> dict[str, float]:
    return SE.draw(name, rng, level) if SE.is_sensor_effect(name) else injected.draw(name, rng, level)


def default_settings(**kw) -> dict:
    """Settings of :func:`trial` (plain data: picklable)."""
    out = {"params": None, "config": None, "train": G.TRAIN, "hold": G.HOLDOUT, "effects": None,
           "levels": (0.0, 1.0), "keep": False}
    out.update(kw)
    return out


def trial(spec: Mapping | Sequence[str], seed: int, settings: Mapping) -> dict:
    """One blind-test trial: a plain top-level function of (trial spec, seed, settings) ->
    result dict, so that trials can run in other processes. ``spec``: the effects to inject
    (a list of names, or ``{"effects": [...]}``; empty: effect-free); ``seed``: the trial's
    seed (magnitudes, recordings, the diagnosis' random starts); ``settings``: see
    :func:`default_settings` (``params`` a CornerParams, or ``config`` a configuration path).
    The diagnosis sees only the generated data; the scorer compares afterwards."""
    labels = list(spec.get("effects", []) if isinstance(spec, Mapping) else spec)
    st = default_settings(**dict(settings))
    p = st["params"]
    if p is None:
        from ..model.params import load_config
        p = load_config(st["config"]).corner("fr")
    rng = np.random.default_rng(seed)
    level = float(rng.uniform(*st["levels"]))
    truth = [(n, draw(n, rng, level)) for n in labels]
    s1, s2 = (int(x) for x in rng.integers(0, 2**31, 2))
    t0 = time.perf_counter()
    tr, ho = G.generate_many(p, truth or None, [(st["train"], s1), (st["hold"], s2)])
    t_gen = time.perf_counter() - t0
    # ---- the diagnosis sees only tr and ho -------------------------------------------------
    d = diagnose(p, tr, ho, effects=st["effects"], progress=False, seed=s1 % 1000)
    t_diag = time.perf_counter() - t0 - t_gen
    # ---- scoring ---------------------------------------------------------------------------
    from . import verdict as V
    base_h = metrics(d.ev_hold, d.base_hold.blocks)
    fin_h = metrics(d.ev_hold, d.final.holdout.blocks) if d.final else base_h
    after = V.channel_tests(d.ev_train, d.final.train.blocks, d.ev_hold, d.final.holdout.blocks) if d.final else None
    dec = V.decide(d.gap_before, after, d.selected)
    top1 = d.selected[0] if d.selected else NONE
    hits = sorted(set(d.selected) & set(labels))
    false = sorted(set(d.selected) - set(labels))
    label = "+".join(labels) if labels else NONE
    return {"truth": label, "effects": labels, "level": level, "params": {n: v for n, v in truth},
            "seed": int(seed), "predicted": top1, "selected": list(d.selected),
            "correct": (top1 == label) if len(labels) <= 1 else (set(d.selected) == set(labels)),
            "named": hits, "false_named": false, "verdict": dec["verdict"],
            "significant_channels": dec["significant_channels"],
            "baseline_holdout_gap": base_h["gap"], "final_holdout_gap": fin_h["gap"],
            "holdout_reduction": reduction(base_h, fin_h) if d.final else 0.0,
            "above_threshold": bool(not labels or base_h["gap"] >= DETECTABLE_GAP),
            "where": where_score(d, truth), "sigma": sigma_check(d, truth),
            "ranking": [(n, float(d.singles[n].score)) for n in d.ranking[:4]],
            "rounds": d.rounds, "dropped": d.dropped,
            "generate_s": t_gen, "diagnose_s": t_diag, **({"_diagnosis": d} if st["keep"] else {})}


def run_trial(p: CornerParams, label, rng: np.random.Generator, train: G.Protocol, hold: G.Protocol,
              effects: Sequence[str] | None = None, keep: bool = False,
              levels: tuple[float, float] = (0.0, 1.0)) -> dict:
    """One trial drawn from ``rng`` (kept for callers of the single-effect form)."""
    labels = [] if label in (None, NONE) else ([label] if isinstance(label, str) else list(label))
    return trial(labels, int(rng.integers(0, 2**31)),
                 default_settings(params=p, train=train, hold=hold, effects=effects, keep=keep, levels=levels))


# ---------------------------------------------------------------------------------------------
# Where: do the flagged regions contain where the injected effect acts?
# ---------------------------------------------------------------------------------------------
ACTS_SHARE = 0.25      #: a sample is where an effect acts when its signature is this share of its largest
COVER_SHARE = 0.5      #: ... and the flagged regions must hold this share of those samples


def _states(ev) -> list[tuple[str, object, np.ndarray]]:
    """Per block: channel, a kinematic snapshot of the samples (nominal model) and extra columns."""
    out = []
    for s, pre in zip(ev.data.sweeps, ev.sweeps):
        m = ev.m_lc
        _, d_th, _ = m.geometry.actuator_length(s.theta, pre["phi"])
        out.append(("sweep", m, m.snapshot_at_phi(s.theta, pre["phi"], s.theta_dot, d_th * s.theta_dot,
                                                   t=s.t - s.t[0]), s))
    for j, r in enumerate(ev.data.impulses):
        m = ev.dyn_model(r)
        w = np.convolve(np.gradient(r.theta, r.t), np.ones(5) / 5, mode="same")
        out.append(("impulse", m, m.snapshot(r.theta, w, np.full(r.n, ev.runs[j]["d0"]), np.zeros(r.n), r.t), r))
    return out


def signature(ev, name: str, params: Mapping[str, float]) -> np.ndarray:
    """How strongly effect ``name`` acts at each sample of ``ev``'s data (arbitrary units, per
    channel comparable): the injected element's torque at the sample's state for the rover's
    effects, the change of the logged quantity for the sensor path's."""
    parts = []
    for ch, m, k, blk in _states(ev):
        n = np.size(k.theta)
        if SE.is_sensor_effect(name):
            v = float(next(iter(params.values())))
            if name == "encoder_offset":
                sig = np.full(n, abs(v))
            elif name == "encoder_scale":
                sig = np.abs(v * k.theta)
            elif name.startswith("actuator_"):
                sig = np.zeros(n)                          # the drive channel has no regions
            elif ch == "impulse":
                sig = np.zeros(n)                          # the load cell is not read there
            elif name == "load_cell_offset":
                sig = np.full(n, abs(v))
            elif name == "load_cell_scale":
                sig = np.abs(v * blk.force)
            elif name == "load_cell_drift":
                sig = np.abs(v * (blk.t - blk.t[0]))
            else:                                          # time_skew
                sig = np.abs(v * k.theta_dot)
        elif name == "stiction":
            # stick-slip holds the arm where it moves slowly: the sweep (stick-slip) and the runs
            # before the impulse and while they settle
            sig = np.ones(n) if ch == "sweep" else ((blk.t < blk.onset) | (blk.t > blk.onset + 0.5)).astype(float)
        else:
            e = injected.make(name, params, m.params)
            sig = np.abs(np.asarray(e.generalized_force(k), float)) * np.ones(n)
        parts.append((ch, sig))
    out = []
    for ch, sig in parts:
        peak = max([float(np.max(x)) for c, x in parts if c == ch and x.size] + [0.0])
        out.append(sig / peak if peak > 0 else np.zeros_like(sig))
    return np.concatenate(out) if out else np.zeros(0)


def where_score(d, truth: Sequence[tuple[str, Mapping]]) -> dict | None:
    """For each injected effect: the share of the samples where it acts (training data) that
    the flagged regions of the nominal model's residual contain; ``hit`` when at least
    ``COVER_SHARE``."""
    from . import where
    if not truth:
        return None
    S = where.samples(d.ev_train, d.base_train.blocks)
    flagged = np.zeros(S["z"].size, bool)
    for reg in where.localise(S):
        if reg["significant"]:
            flagged |= where.same_region(S, reg)
    out = {}
    for n, v in truth:
        sig = signature(d.ev_train, n, v)
        acts = sig >= ACTS_SHARE
        if sig.size != flagged.size or not acts.any():
            out[n] = {"covered": None, "hit": None}
            continue
        cov = float(np.mean(flagged[acts]))
        out[n] = {"covered": cov, "hit": bool(cov >= COVER_SHARE)}
    return out


# ---------------------------------------------------------------------------------------------
# Sigma: does the fitted parameter's sigma cover the injected truth?
# ---------------------------------------------------------------------------------------------
def truth_values(p: CornerParams, name: str, params: Mapping[str, float]) -> dict[str, float]:
    """The candidate parameters an injected effect corresponds to exactly, where it has such a
    counterpart (the sensor errors, the payload's load share, the caster bar's wheel point);
    the other effects are other forms than their candidates and have none."""
    if SE.is_sensor_effect(name):
        (k, v), = params.items()
        return {f"{name}.{k}": float(v)}
    if name == "mass":
        return {"mass.delta_share": injected.make("mass", params, p)._share_mass() / p.rover.sprung_mass}
    if name == "geometry":
        w0 = injected.make("geometry", params, p).w0
        r = p.rover
        k0 = r.caster_angle - r.caster_reference_angle
        f_ow = -w0[1] / (r.over_wheel_steering_length * np.cos(k0))
        f_sw = (w0[0] - r.over_wheel_steering_length * f_ow * np.sin(k0)) / r.swingarm_length
        return {"geometry.f_swingarm": float(f_sw), "geometry.f_over_wheel": float(f_ow)}
    return {}


SIGMA_COVER = 2.0      #: the truth counts as covered within this many sigma


def sigma_check(d, truth: Sequence[tuple[str, Mapping]]) -> dict:
    """Per injected effect with a counterpart: |fitted - truth| / sigma of each parameter, from
    the final fit when the effect was selected, else from its single-candidate fit."""
    out = {}
    for n, v in truth:
        want = truth_values(d.params, n, v)
        if not want:
            continue
        f = d.final if (d.final is not None and n in d.selected) else d.singles.get(n)
        if f is None or f.cov is None:
            continue
        pr, x = f.train.problem, f.train.x
        # a parameter the pruning fixed at its null (within 2 sigma of it) is reported as "the
        # null, within 2 sigma": its sigma is the one it had when it was dropped
        pruned = {q["parameter"]: q for q in (getattr(d, "dropped", None) or [])} if f is d.final else {}
        per = {}
        for nm, tv in want.items():
            if nm not in pr.names:
                continue
            i = pr.names.index(nm)
            sd = float(np.sqrt(abs(f.cov[i, i]))) if np.isfinite(f.cov[i, i]) else None
            if nm in pruned and not f.train.free[i]:
                sd = pruned[nm]["sigma"]
            per[nm] = {"fitted": float(x[i]), "truth": tv, "sigma": sd, "pruned": nm in pruned,
                       "z": (abs(float(x[i]) - tv) / sd) if sd else None,
                       "covered": bool(sd is not None and abs(float(x[i]) - tv) <= SIGMA_COVER * sd)}
        out[n] = {"selected": n in d.selected, "parameters": per,
                  "covered": bool(per) and all(q["covered"] for q in per.values())}
    return out


# ---------------------------------------------------------------------------------------------
def summarise(results: list[dict], effects: Sequence[str]) -> dict:
    labels = list(effects) + [NONE]
    singles = [r for r in results if len(r.get("effects", [])) <= 1]
    conf = {t: {q: 0 for q in labels} for t in labels}
    for r in singles:
        if r["truth"] in conf:
            conf[r["truth"]][r["predicted"] if r["predicted"] in labels else NONE] += 1
    eff = [r for r in singles if r["truth"] != NONE and r["above_threshold"]]
    below = [r for r in singles if r["truth"] != NONE and not r["above_threshold"]]
    nulls = [r for r in results if not r.get("effects")]
    multi = [r for r in results if len(r.get("effects", [])) > 1]
    per = {}
    for e in effects:
        rs = [r for r in eff if r["truth"] == e]
        per[e] = (sum(r["correct"] for r in rs) / len(rs)) if rs else None
    scored = [r for r in results if r.get("effects") and r["above_threshold"]]
    n_true = sum(len(r["effects"]) for r in scored)
    n_hit = sum(len(r["named"]) for r in scored)
    n_named = sum(len(r["selected"]) for r in scored)
    verdicts = {v: sum(r["verdict"] == v for r in results) for v in ("no_gap", "explained", "unexplained")}
    by_kind = {}
    for kind, rs in (("effect_free", nulls), ("single", [r for r in singles if r["effects"]]), ("combined", multi)):
        if rs:
            by_kind[kind] = {v: sum(r["verdict"] == v for r in rs) for v in ("no_gap", "explained", "unexplained")}
    wh = [w for r in scored for w in (r.get("where") or {}).values() if w["hit"] is not None]
    cover: dict[str, dict] = {}
    for r in results:
        for n, c in (r.get("sigma") or {}).items():
            if not c["selected"]:              # a sigma the diagnosis reports: its selection's
                continue
            x = cover.setdefault(n, {"trials": 0, "covered": 0})
            x["trials"] += 1
            x["covered"] += int(c["covered"])
    for x in cover.values():
        x["share"] = x["covered"] / x["trials"] if x["trials"] else None
    return {
        "trials": len(results),
        "effect_trials_above_threshold": len(eff),
        "effect_trials_below_threshold": len(below),
        "combined_trials": len(multi),
        "combined_trials_above_threshold": sum(r["above_threshold"] for r in multi),
        "null_trials": len(nulls),
        "top1_accuracy": (sum(r["correct"] for r in eff) / len(eff)) if eff else None,
        "top1_accuracy_per_effect": per,
        "top1_accuracy_below_threshold": (sum(r["correct"] for r in below) / len(below)) if below else None,
        "median_holdout_reduction": float(np.median([r["holdout_reduction"] for r in eff])) if eff else None,
        "median_holdout_reduction_combined": (float(np.median([r["holdout_reduction"] for r in multi
                                                               if r["above_threshold"]]))
                                              if any(r["above_threshold"] for r in multi) else None),
        "false_alarm_rate": (sum(bool(r["selected"]) for r in nulls) / len(nulls)) if nulls else None,
        "verdict_counts": verdicts,
        "verdict_counts_by_kind": by_kind,
        "recall": (n_hit / n_true) if n_true else None,
        "precision": (n_hit / n_named) if n_named else None,
        "recall_combined": _share(sum(len(r["named"]) for r in multi if r["above_threshold"]),
                                  sum(len(r["effects"]) for r in multi if r["above_threshold"])),
        "precision_combined": _share(sum(len(r["named"]) for r in multi if r["above_threshold"]),
                                     sum(len(r["selected"]) for r in multi if r["above_threshold"])),
        "where_accuracy": (sum(w["hit"] for w in wh) / len(wh)) if wh else None,
        "where_scored_effects": len(wh),
        "sigma_coverage": cover,
        "sigma_coverage_rule": f"|fitted - truth| <= {SIGMA_COVER:g} sigma; selected effects with an exact "
                               "counterpart only (sensor errors, payload share, caster-bar wheel point)",
        "confusion": conf,
        "confusion_labels": labels,
        "detectability_threshold": {"baseline_holdout_gap_min": DETECTABLE_GAP,
                                    "meaning": "nominal model's held-out RMS residual >= sqrt(2) x noise"},
        "median_diagnose_s": float(np.median([r["diagnose_s"] for r in results])) if results else None,
        "median_trial_s": float(np.median([r["diagnose_s"] + r["generate_s"] for r in results])) if results else None,
        "synthetic_data": True,
    }


def _share(a: int, b: int) -> float | None:
    return a / b if b else None


def run(p: CornerParams, trials: int, seed: int, out: str | Path | None = None,
        train: G.Protocol = G.TRAIN, hold: G.Protocol = G.HOLDOUT, effects: Sequence[str] | None = None,
        labels: Sequence | None = None, progress: bool = True, keep: bool = False,
        levels: tuple[float, float] = (0.0, 1.0), combos: int = 1, inject: Sequence[str] | None = None) -> dict:
    """``levels``: the range the magnitude level is drawn from (:func:`~.injected.draw`; the
    default is the blind test's range, negative levels are weaker than its lower end);
    ``combos``: effects per trial; ``inject``: the effects drawn from (default: all)."""
    rng = np.random.default_rng(seed)
    effs = list(inject) if inject else all_effects()
    if labels:
        sched = [[] if x in (None, NONE) else ([x] if isinstance(x, str) else list(x)) for x in labels]
    else:
        sched = schedule(trials, rng, effs, combos)
    settings = default_settings(params=p, train=train, hold=hold, effects=effects, keep=keep, levels=levels)
    seeds = [int(rng.integers(0, 2**31)) for _ in sched]
    results = []
    try:
        from tqdm import tqdm
        it = tqdm(list(zip(sched, seeds)), desc="blind test", unit="trial") if progress else zip(sched, seeds)
    except ImportError:       # pragma: no cover
        it = zip(sched, seeds)
    for spec, sd in it:
        results.append(trial(spec, sd, settings))
        if out is not None:
            _write(out, {**summarise(results, effs), "seed": seed, "combos": combos}, results)
    summary = {**summarise(results, effs), "seed": seed, "combos": combos}
    if out is not None:
        _write(out, summary, results)
    return {**summary, "results": results}


def _write(out: str | Path, summary: dict, results: list[dict]) -> None:
    from .report import _clean
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = [{k: v for k, v in r.items() if not k.startswith("_")} for r in results]
    (out / "blindtest.json").write_text(json.dumps(_clean({**summary, "results": results}), indent=1))
    labels = summary["confusion_labels"]
    vc = summary["verdict_counts"]
    L = ["# Blind test (SYNTHETIC data)", "",
         f"Seed {summary.get('seed')}, {summary.get('combos', 1)} effect(s) per effect trial. "
         f"{summary['trials']} trials: {summary['effect_trials_above_threshold']} single-effect trials above the "
         f"detectability threshold, {summary['effect_trials_below_threshold']} below, "
         f"{summary['combined_trials']} combined ({summary['combined_trials_above_threshold']} above), "
         f"{summary['null_trials']} effect-free.", "",
         f"- verdicts: no_gap {vc['no_gap']}, explained {vc['explained']}, unexplained {vc['unexplained']} "
         f"(by kind: {summary['verdict_counts_by_kind']})",
         f"- recall (each injected effect named, trials above threshold): {_pct(summary['recall'])}; "
         f"combined trials: {_pct(summary['recall_combined'])}",
         f"- precision (named effects that are there): {_pct(summary['precision'])}; "
         f"combined trials: {_pct(summary['precision_combined'])}",
         f"- where (flagged regions hold >= {100 * COVER_SHARE:.0f} % of the samples where the effect acts): "
         f"{_pct(summary['where_accuracy'])} of {summary['where_scored_effects']} effects",
         f"- top-1 accuracy (single effects above threshold): {_pct(summary['top1_accuracy'])}",
         f"- median held-out gap reduction: single {_pct(summary['median_holdout_reduction'])}, "
         f"combined {_pct(summary['median_holdout_reduction_combined'])}",
         f"- false-alarm rate on effect-free data: {_pct(summary['false_alarm_rate'])}",
         f"- median trial (generation + diagnosis): {summary['median_trial_s'] or 0:.0f} s", "",
         "## Sigma coverage (" + summary["sigma_coverage_rule"] + ")", "", "| effect | trials | covered |", "|---|---|---|"]
    L += [f"| {n} | {c['trials']} | {_pct(c['share'])} |" for n, c in summary["sigma_coverage"].items()]
    L += ["", "## Top-1 accuracy per effect (single-effect trials)", "", "| effect | accuracy |", "|---|---|"]
    L += [f"| {e} | {_pct(a)} |" for e, a in summary["top1_accuracy_per_effect"].items()]
    L += ["", "## Confusion (single-effect trials; rows: injected, columns: top-1 diagnosis)", "",
          "| injected | " + " | ".join(labels) + " |", "|---" * (len(labels) + 1) + "|"]
    for t in labels:
        L.append(f"| {t} | " + " | ".join(str(summary["confusion"][t][q]) for q in labels) + " |")
    L += ["", "## Trials", "", "| injected | selected | verdict | held-out gap | reduction | where | s |",
          "|---|---|---|---|---|---|---|"]
    for r in results:
        wh = ", ".join(f"{n}: {_cov(w)}" for n, w in (r.get("where") or {}).items())
        L.append(f"| {r['truth']} | {' + '.join(r['selected']) or '-'} | {r['verdict']} | {r['baseline_holdout_gap']:.2f} | "
                 f"{100 * r['holdout_reduction']:.0f} % | {wh or '-'} | {r['diagnose_s'] + r['generate_s']:.0f} |")
    (out / "blindtest.md").write_text("\n".join(L) + "\n")


def _cov(w: dict) -> str:
    return "-" if w.get("covered") is None else f"{100 * w['covered']:.0f} %"


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"
