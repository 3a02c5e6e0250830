"""Sim-to-real gap diagnosis (issue 5).

* ``diagnose_s``: the diagnosis (full candidate library) of the bundled bags (``bags/``,
  SYNTHETIC): training = the 300 s sweep and the four training impulse runs
  (``impulse_00`` .. ``impulse_03``), held out = the four test runs (``impulse_04`` ..
  ``impulse_07``). Reading the bags is not timed. One run (it takes a minute or more);
  target <= 300 s.
* ``diagnose_l14_s``: the same for chapter 4's case generated in memory (SYNTHETIC): a 300 s
  sweep plus six impulse runs for training, a 100 s sweep plus three runs held out, the L14
  caster-bar geometry injected.
* ``blindtest_trial_s_median``: one blind-test trial (generation + diagnosis, default protocol,
  SYNTHETIC), the median over fixed trials; target <= 60 s. ``blindtest_answers_before_speedups.json``
  holds the answers of trials 2 and 4 (``BENCH_BLINDTEST_TRIALS=2,4``) as the version before the
  speed-ups (commit a2e07a8) gave them: ``BENCH_BLINDTEST_REF`` compares a run with it (trials
  matched by effects and seed; a trial the reference does not hold is reported as such). Each
  trial's process CPU time is printed beside its wall time: on a shared machine it moves far
  less with the other jobs than the wall time does.
"""
from __future__ import annotations

import time
from pathlib import Path

from vertex_suspension.model.params import load_config

HERE = Path(__file__).resolve().parent


def _bundled():
    from vertex_suspension.diagnosis import data as D
    p = load_config().corner("fr")
    bags = HERE.parent / "bags"
    train = D.load([bags / "sweep", *[bags / f"impulse_0{i}" for i in range(4)]])
    hold = D.load([bags / f"impulse_0{i}" for i in range(4, 8)])
    return p, train, hold


def _l14():
    from vertex_suspension.diagnosis import generate as G
    from vertex_suspension.sim import injected as I
    p = load_config().corner("fr")
    eff = ("geometry", I.caster_bar_for_wheel(p, I.l14_wheel(p)))
    return p, G.generate(p, eff, G.BENCH_TRAIN, 11), G.generate(p, eff, G.BENCH_HOLDOUT, 12)


def _time(make) -> float:
    from vertex_suspension.diagnosis.engine import diagnose
    p, train, hold = make()
    t0 = time.perf_counter()
    diagnose(p, train, hold, progress=False)
    return time.perf_counter() - t0


def diagnose_s() -> float:
    return _time(_bundled)


def diagnose_l14_s() -> float:
    return _time(_l14)


BENCHMARKS = {"diagnose_s": diagnose_s, "diagnose_l14_s": diagnose_l14_s}


# ---------------------------------------------------------------------------------------------
# A blind-test trial (issue 14): the speed target and the answers it must not change
# ---------------------------------------------------------------------------------------------
#: fixed trials of the default protocol (60 s + 50 s sweeps, 3 + 3 impulse runs; SYNTHETIC):
#: single effects, a pair and an effect-free one, with their seeds
FIXED_TRIALS = ((["friction"], 101), (["encoder_scale"], 102), (["spring", "friction"], 103), ([], 104),
                (["mass", "time_skew"], 105))


def trial_answers(trials=FIXED_TRIALS, small: bool = False) -> list[dict]:
    """Run the fixed trials; per trial its wall time and its answers (selection, verdict,
    held-out reduction, the final fit's global parameters and sigma, the top single scores),
    read from the diagnosis itself so that any version of the code can be compared."""
    import numpy as np
    from vertex_suspension.diagnosis import blindtest as B
    from vertex_suspension.diagnosis import generate as G
    p = load_config().corner("fr")
    out = []
    for spec, seed in trials:
        t0, c0 = time.perf_counter(), time.process_time()
        proto = {"train": G.SMALL_TRAIN, "hold": G.SMALL_HOLDOUT} if small else {}
        r = B.trial(list(spec), seed, B.default_settings(params=p, keep=True, **proto))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        d = r["_diagnosis"]
        par, sd = {}, {}
        if d.final is not None:
            pr, x = d.final.train.problem, d.final.train.x
            for i, nm in enumerate(pr.names):
                if pr.kind[i] == -1:
                    par[nm] = float(x[i])
                    if d.final.cov is not None and np.isfinite(d.final.cov[i, i]):
                        sd[nm] = float(np.sqrt(abs(d.final.cov[i, i])))
        out.append({"effects": list(spec), "seed": seed, "wall_s": wall, "cpu_s": cpu, "generate_s": r["generate_s"],
                    "selected": r["selected"], "verdict": r["verdict"],
                    "holdout_reduction": r["holdout_reduction"], "parameters": par, "sigma": sd,
                    "scores": {n: float(f.score) for n, f in d.singles.items() if f.holdout is not None},
                    "timing": dict(d.timing)})
    return out


def compare_answers(ref: list[dict], new: list[dict], rel: float = 0.05) -> list[str]:
    """Where two runs of the fixed trials disagree: another selection or verdict, a final
    parameter moved by more than ``rel`` of its reference value or more than one reference
    sigma (whichever is larger), a held-out reduction changed by more than 0.03."""
    diffs = []
    # trials are matched by their effects and seed (not by position: a reference may hold only
    # some of the fixed trials, as the committed one holds trials 2 and 4)
    by_key = {(tuple(r["effects"]), r["seed"]): r for r in ref}
    pairs = []
    for b in new:
        a = by_key.get((tuple(b["effects"]), b["seed"]))
        if a is None:
            diffs.append(f"{'+'.join(b['effects']) or 'none'} (seed {b['seed']}): not in the reference")
        else:
            pairs.append((a, b))
    for a, b in pairs:
        tag = f"{'+'.join(a['effects']) or 'none'} (seed {a['seed']})"
        if sorted(a["selected"]) != sorted(b["selected"]) or a["verdict"] != b["verdict"]:
            diffs.append(f"{tag}: {a['selected']} / {a['verdict']} -> {b['selected']} / {b['verdict']}")
            continue
        if abs(a["holdout_reduction"] - b["holdout_reduction"]) > 0.03:
            diffs.append(f"{tag}: held-out reduction {a['holdout_reduction']:.3f} -> {b['holdout_reduction']:.3f}")
        for nm, v in a["parameters"].items():
            w = b["parameters"].get(nm)
            tol = max(rel * abs(v), a["sigma"].get(nm, 0.0))
            if w is None or abs(w - v) > tol:
                diffs.append(f"{tag}: {nm} {v:.5g} -> {w if w is None else f'{w:.5g}'} (tolerance {tol:.3g})")
    return diffs


def blindtest_trial_s_median() -> float:
    """Median wall time [s] of one blind-test trial (generation + diagnosis), default protocol,
    over the fixed trials. With ``BENCH_BLINDTEST_OUT`` set, the answers are written there (JSON),
    and with ``BENCH_BLINDTEST_REF`` set they are compared with that file's and the
    differences printed. ``BENCH_BLINDTEST_TRIALS=i,j,...`` runs only those of the fixed trials,
    ``BENCH_BLINDTEST_SMALL=1`` the short protocol (for a quick comparison on a loaded machine)."""
    import json
    import os
    import statistics
    pick = os.environ.get("BENCH_BLINDTEST_TRIALS")
    trials = [FIXED_TRIALS[int(i)] for i in pick.split(",")] if pick else FIXED_TRIALS
    res = trial_answers(trials, small=os.environ.get("BENCH_BLINDTEST_SMALL") == "1")
    if os.environ.get("BENCH_BLINDTEST_OUT"):
        Path(os.environ["BENCH_BLINDTEST_OUT"]).write_text(json.dumps(res, indent=1))
    if os.environ.get("BENCH_BLINDTEST_REF"):
        ref = json.loads(Path(os.environ["BENCH_BLINDTEST_REF"]).read_text())
        diffs = compare_answers(ref, res)
        print(f"answers against {os.environ['BENCH_BLINDTEST_REF']}: "
              + ("the same within tolerance" if not diffs else "; ".join(diffs)), flush=True)
    walls = ", ".join(f"{r['wall_s']:.0f}" for r in res)
    cpus = ", ".join(f"{r['cpu_s']:.0f}" for r in res)
    cpu_med = statistics.median(r["cpu_s"] for r in res)
    print(f"per trial: wall {walls} s, process CPU {cpus} s (median {cpu_med:.0f} s; "
          "the CPU time is less sensitive than the wall time to other jobs on the machine)", flush=True)
    return statistics.median(r["wall_s"] for r in res)


BENCHMARKS["blindtest_trial_s_median"] = blindtest_trial_s_median
