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
from typing import Sequence

import numpy as np

from ..model.params import CornerParams
from . import generate as G
from ..sim import injected
from .engine import diagnose
from .report import metrics, reduction

DETECTABLE_GAP = 1.0
NONE = "none"


def schedule(trials: int, rng: np.random.Generator, effects: Sequence[str]) -> list[str]:
    """Effects of the trials: about one in five effect-free, the rest cycling through the
    effects in a random order."""
    n_null = max(1, int(round(0.2 * trials))) if trials > 1 else 0
    order = list(rng.permutation(list(effects)))
    labels = [order[i % len(order)] for i in range(trials - n_null)] + [NONE] * n_null
    return list(rng.permutation(labels))


def run_trial(p: CornerParams, label: str, rng: np.random.Generator, train: G.Protocol, hold: G.Protocol,
              effects: Sequence[str] | None = None, keep: bool = False,
              levels: tuple[float, float] = (0.0, 1.0)) -> dict:
    level = float(rng.uniform(*levels))
    params = injected.draw(label, rng, level) if label != NONE else {}
    eff = (label, params) if label != NONE else None
    s1, s2 = (int(x) for x in rng.integers(0, 2**31, 2))
    t0 = time.perf_counter()
    tr = G.generate(p, eff, train, s1)
    ho = G.generate(p, eff, hold, s2)
    t_gen = time.perf_counter() - t0
    # ---- the diagnosis sees only tr and ho -------------------------------------------------
    d = diagnose(p, tr, ho, effects=effects, progress=False, seed=s1 % 1000)
    t_diag = time.perf_counter() - t0 - t_gen
    base_h = metrics(d.ev_hold, d.base_hold.blocks)
    fin_h = metrics(d.ev_hold, d.final.holdout.blocks) if d.final else base_h
    top1 = d.selected[0] if d.selected else NONE
    return {"truth": label, "level": level, "params": params, "predicted": top1, "selected": list(d.selected),
            "correct": top1 == label, "baseline_holdout_gap": base_h["gap"], "final_holdout_gap": fin_h["gap"],
            "holdout_reduction": reduction(base_h, fin_h) if d.final else 0.0,
            "above_threshold": bool(label == NONE or base_h["gap"] >= DETECTABLE_GAP),
            "ranking": [(n, float(d.singles[n].score)) for n in d.ranking[:4]],
            "generate_s": t_gen, "diagnose_s": t_diag, **({"_diagnosis": d} if keep else {})}


def summarise(results: list[dict], effects: Sequence[str]) -> dict:
    labels = list(effects) + [NONE]
    conf = {t: {q: 0 for q in labels} for t in labels}
    for r in results:
        conf[r["truth"]][r["predicted"] if r["predicted"] in labels else NONE] += 1
    eff = [r for r in results if r["truth"] != NONE and r["above_threshold"]]
    below = [r for r in results if r["truth"] != NONE and not r["above_threshold"]]
    nulls = [r for r in results if r["truth"] == NONE]
    per = {}
    for e in effects:
        rs = [r for r in eff if r["truth"] == e]
        per[e] = (sum(r["correct"] for r in rs) / len(rs)) if rs else None
    return {
        "trials": len(results),
        "effect_trials_above_threshold": len(eff),
        "effect_trials_below_threshold": len(below),
        "null_trials": len(nulls),
        "top1_accuracy": (sum(r["correct"] for r in eff) / len(eff)) if eff else None,
        "top1_accuracy_per_effect": per,
        "top1_accuracy_below_threshold": (sum(r["correct"] for r in below) / len(below)) if below else None,
        "median_holdout_reduction": float(np.median([r["holdout_reduction"] for r in eff])) if eff else None,
        "false_alarm_rate": (sum(r["predicted"] != NONE for r in nulls) / len(nulls)) if nulls else None,
        "confusion": conf,
        "confusion_labels": labels,
        "detectability_threshold": {"baseline_holdout_gap_min": DETECTABLE_GAP,
                                    "meaning": "nominal model's held-out RMS residual >= sqrt(2) x noise"},
        "median_diagnose_s": float(np.median([r["diagnose_s"] for r in results])) if results else None,
        "synthetic_data": True,
    }


def run(p: CornerParams, trials: int, seed: int, out: str | Path | None = None,
        train: G.Protocol = G.TRAIN, hold: G.Protocol = G.HOLDOUT, effects: Sequence[str] | None = None,
        labels: Sequence[str] | None = None, progress: bool = True, keep: bool = False,
        levels: tuple[float, float] = (0.0, 1.0)) -> dict:
    """``levels``: the range the magnitude level is drawn from (:func:`~.injected.draw`; the
    default is the blind test's range, negative levels are weaker than its lower end)."""
    rng = np.random.default_rng(seed)
    effs = list(effects) if effects else list(injected.INJECTABLE)
    sched = list(labels) if labels else schedule(trials, rng, effs)
    results = []
    try:
        from tqdm import tqdm
        it = tqdm(sched, desc="blind test", unit="trial") if progress else sched
    except ImportError:       # pragma: no cover
        it = sched
    for label in it:
        results.append(run_trial(p, label, np.random.default_rng(rng.integers(0, 2**31)), train, hold, effects, keep,
                                 levels))
        if out is not None:
            _write(out, summarise(results, effs), results)
    summary = summarise(results, effs)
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
    L = ["# Blind test (SYNTHETIC data)", "",
         f"{summary['trials']} trials: {summary['effect_trials_above_threshold']} single-effect trials above the "
         f"detectability threshold, {summary['effect_trials_below_threshold']} below, {summary['null_trials']} effect-free.", "",
         f"- top-1 accuracy (above threshold): {_pct(summary['top1_accuracy'])}",
         f"- median held-out gap reduction: {_pct(summary['median_holdout_reduction'])}",
         f"- false-alarm rate on effect-free data: {_pct(summary['false_alarm_rate'])}", "",
         "## Top-1 accuracy per effect", "", "| effect | accuracy |", "|---|---|"]
    L += [f"| {e} | {_pct(a)} |" for e, a in summary["top1_accuracy_per_effect"].items()]
    L += ["", "## Confusion (rows: injected, columns: top-1 diagnosis)", "",
          "| injected | " + " | ".join(labels) + " |", "|---" * (len(labels) + 1) + "|"]
    for t in labels:
        L.append(f"| {t} | " + " | ".join(str(summary["confusion"][t][q]) for q in labels) + " |")
    (out / "blindtest.md").write_text("\n".join(L) + "\n")


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"
