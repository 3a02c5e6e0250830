"""The estimator's robustness matrix (SYNTHETIC), before and after, and the monitor's figures.

Every truth of :data:`vertex_suspension.sim.robustness.TRUTHS` (clean, the nine injected
effects at their default range, the parameter perturbations, the actuator lag) x impulse and
sweep x the corners (default FR and FL: in the bundled configuration RL and RR have FL's
parameters exactly, so their cases would repeat FL's); each recording is filtered by the nominal
estimator ("before") and
with the static consider term and the monitor ("previous"), with the pin's lost motion, the
member rate learned online on the load-cell corner, the consider term elsewhere and the monitor
("after"), and that with the static parameters also considered on the corners without a load
cell ("wide"). The truth of
the SEA-side effects is the physical lever's (:func:`~vertex_suspension.sim.robustness.physical_truth`).
Each variant runs the rover's estimator on the recording and is scored on the frames it publishes
(:func:`~vertex_suspension.sim.robustness.run_frames`), and "shipped" is the node's default
parameters. Prints one JSON object:
``coverage_min``, ``sigma_ratio_median`` (shipped; ``*_before``, ``*_after`` likewise), the monitor's
``monitor_detection_rate`` (injected effects: a first ERROR within 10 s of the excitation; the
excitation is the impulse at 2 s or the start of the sweep) and ``monitor_false_alarms_per_hour``
(clean runs of ``--clean-minutes`` of sweeps and impulses). ``--markdown FILE`` writes both
matrices. Long: run it once, in the background (``--quick`` runs a subset).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path


from vertex_suspension.estimation.member_rate import MemberRateSettings
from vertex_suspension.model.params import CORNER_NAMES
from vertex_suspension.sim import injected
from vertex_suspension.sim.monitor_eval import clean_cases
from vertex_suspension.sim import robustness as R

BEFORE = R.Honesty()
#: the estimator as it was: the static consider term on the member rate and the monitor
PREVIOUS = R.Honesty(consider=True, monitor=True)
#: the lost motion the filter allows for in the "after" estimator (an assumption: the dissertation
#: gives no clearance for the actuator's lever pin; 2 mm is the injected effect's default gap)
PIN_GAP = 0.002
#: after: the pin's lost motion, the member rate learned online where a load cell measures it
#: (the consider term's member rate elsewhere), the monitor
AFTER = R.Honesty(consider=True, monitor=True, pin_gap=PIN_GAP, member_rate=MemberRateSettings())
#: after, wide: also the GO rates, the masses and the load share considered on the corners
#: without a load cell (their member forces are read through the statics)
WIDE = R.Honesty(consider=True, monitor=True, pin_gap=PIN_GAP, member_rate=MemberRateSettings(),
                 consider_unmeasured=("go.k_upper", "go.k_lower", "sprung_mass", "swingarm_mass", "load_share"))
#: what ships: the node's default parameters (the estimator as the node and the replay run it)
SHIPPED = R.shipped()
#: the learned member rate alone (what shipped for part of the round that measured it)
MEMBER_RATE = R.Honesty(member_rate=MemberRateSettings())
ALL_VARIANTS = {"before": BEFORE, "previous": PREVIOUS, "after": AFTER, "wide": WIDE, "member_rate": MEMBER_RATE,
                "shipped": SHIPPED}
#: the variants run (``--variants``; "shipped" is always run: the headline figures are its)
VARIANTS = {k: ALL_VARIANTS[k] for k in ("before", "after", "shipped")}
EXCITATION_S = {"impulse": 2.0, "sweep": 0.0}


def detected(r) -> bool:
    """A first ERROR within 10 s of the excitation (the impulse at 2 s, the sweep's start)."""
    return bool(math.isfinite(r.first_alarm) and r.first_alarm - EXCITATION_S[r.case.scenario] <= 10.0)


def detection(results) -> tuple[float, int, int]:
    hit = n = 0
    for r in results:
        if r.case.truth not in injected.INJECTABLE:
            continue
        n += 1
        hit += detected(r)
    return (hit / n if n else math.nan), hit, n


def detection_table(results) -> dict[str, dict[str, str]]:
    """Per injected effect and per corner: ``detected / runs``."""
    out: dict[str, dict[str, list[int]]] = {}
    for r in results:
        if r.case.truth not in injected.INJECTABLE:
            continue
        cell = out.setdefault(r.case.truth, {}).setdefault(r.case.corner, [0, 0])
        cell[0] += detected(r)
        cell[1] += 1
    return {e: {c: f"{h}/{n}" for c, (h, n) in row.items()} for e, row in out.items()}


def false_alarms(minutes: float, workers: int, corners=CORNER_NAMES, honesty: R.Honesty | None = None,
                 first_seed: int = 1, scenarios: tuple[str, ...] = R.SCENARIOS + R.TERRAIN_SCENARIOS
                 ) -> tuple[float, float, int, dict]:
    """Clean-model runs until ``minutes`` of data, each corner, new seeds: impulses and sweeps,
    with and without a terrain torque the filter does not run (``*_terrain``, the harder
    half). Returns the rate per hour, the hours, the alarms and the alarms per scenario."""
    scen = tuple(scenarios)
    if honesty is None:                  # what ships, with the monitor on (its false alarms are the figure)
        from dataclasses import replace as _replace
        honesty = _replace(SHIPPED, monitor=True)
    cases = clean_cases(minutes, corners, first_seed, scen)
    total = sum(R.DURATION[c.scenario] for c in cases)
    res = R.run_matrix(cases, honesty, workers)
    alarms = sum(r.alarms for r in res)
    per = {s: sum(r.alarms for r in res if r.case.scenario == s) for s in scen}
    # the learned member rate's rejections of the linear member on clean data (its corner invalid)
    per["member_rate_misfit_runs"] = sum(1 for r in res if math.isfinite(r.first_misfit))
    per["clean_valid_min"] = min(min(r.metrics[q]["valid"] for q in R.HEADLINE) for r in res) if res else math.nan
    return alarms / (total / 3600.0), total / 3600.0, alarms, per


def _oracle_job(case: R.Case) -> tuple[R.Case, dict]:
    return case, R.oracle_log_lr(case, cache=_ORACLE_CACHE[0])


_ORACLE_CACHE: list = [None]


def oracle(corners, workers: int, cache: str | None, stream: str = "") -> list[dict]:
    """The Neyman-Pearson bound on detection (:func:`~vertex_suspension.sim.robustness.oracle_log_lr`)
    for every stateless injected effect, both scenarios, ``corners``; each result appended to
    ``stream`` (JSON lines) as it is done. Slow (the numpy filter, twice per case)."""
    from concurrent.futures import ProcessPoolExecutor
    _ORACLE_CACHE[0] = cache
    todo = [c for c in R.cases([e for e in injected.INJECTABLE if e not in R.STATEFUL], corners=corners)]
    out = []
    with ProcessPoolExecutor(workers) as ex:
        for case, res in ex.map(_oracle_job, todo):
            row = {"truth": case.truth, "scenario": case.scenario, "corner": case.corner, **res}
            out.append(row)
            if stream:
                with open(stream, "a") as fh:
                    fh.write(json.dumps(row) + "\n")
    return out


def _result(d: dict) -> R.CaseResult:
    case = R.Case(d["truth"], d["scenario"], d["corner"], d["seed"])
    return R.CaseResult(case, d["metrics"], d["alarms"], d["first_alarm_s"], d.get("first_misfit_s", math.nan))


def _run_streaming(cases, workers: int, stream: str, cache: str | None = None) -> list:
    """Every case as one result per :data:`VARIANTS`, in the order of ``cases``; each appended to ``stream``
    (JSON lines) as soon as it is done."""
    from concurrent.futures import ProcessPoolExecutor, as_completed
    done = {}
    with ProcessPoolExecutor(workers) as ex:
        # the quick truths (compiled simulation) first, the injected effects (reference
        # integrator) after them: a run cut short still holds every parameter case
        todo = sorted(cases, key=lambda c: c.truth in injected.INJECTABLE)
        futures = {ex.submit(R.run_case, c, tuple(VARIANTS.values()), None, cache): c for c in todo}
        for f in as_completed(futures):
            pair = f.result()
            done[futures[f]] = pair
            if stream:
                with open(stream, "a") as fh:
                    fh.write(json.dumps([r.as_dict() for r in pair]) + "\n")
    return [done[c] for c in cases]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="a subset: FL and FR, a few truths")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--clean-minutes", type=float, default=60.0)
    ap.add_argument("--corners", type=str, default="fr,fl",
                    help="corners (the bundled rl and rr are FL's parameters exactly: duplicates)")
    ap.add_argument("--markdown", type=str, default="")
    ap.add_argument("--json-out", type=str, default="")
    ap.add_argument("--stream", type=str, default="",
                    help="append each finished case to this JSON-lines file (a long run's partial results)")
    ap.add_argument("--from-stream", type=str, default="",
                    help="summarise the cases of a --stream file instead of running them")
    ap.add_argument("--cache", type=str, default="",
                    help="keep the recordings (pickles) in this directory: a second run skips the simulations")
    ap.add_argument("--oracle", action="store_true",
                    help="only the Neyman-Pearson bound per stateless effect (--corners, --stream)")
    ap.add_argument("--false-alarms-only", action="store_true",
                    help="only the false-alarm rate: --clean-minutes of terrain data from --first-seed")
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--variants", type=str, default="before,after,shipped",
                    help=f"estimators to run, of {', '.join(ALL_VARIANTS)} (shipped always)")
    a = ap.parse_args()
    names = list(dict.fromkeys([*a.variants.split(","), "shipped"]))
    bad = [n for n in names if n not in ALL_VARIANTS]
    if bad:
        ap.error(f"unknown variant(s) {', '.join(bad)}")
    VARIANTS.clear()
    VARIANTS.update({k: ALL_VARIANTS[k] for k in names})
    cache = a.cache or None
    if a.false_alarms_only:
        fa, hours, alarms, per = false_alarms(a.clean_minutes, a.workers, tuple(a.corners.split(",")),
                                              first_seed=a.first_seed, scenarios=R.TERRAIN_SCENARIOS)
        print(json.dumps({"monitor_false_alarms_per_hour": fa, "monitor_clean_hours": hours,
                          "monitor_clean_alarms": alarms, "per_scenario": per, "first_seed": a.first_seed,
                          "synthetic": True}))
        return 0
    if a.oracle:
        print(json.dumps(oracle(tuple(a.corners.split(",")), a.workers, cache, a.stream)))
        return 0
    t0 = time.perf_counter()
    if a.quick:
        cases = R.cases(("clean", "compliance", "geometry", "bushing_rate-30%"), corners=("fl", "fr"))
    else:
        cases = R.cases(corners=tuple(a.corners.split(",")))
    if a.from_stream:
        both = [tuple(_result(d) for d in json.loads(line)) for line in Path(a.from_stream).read_text().splitlines()]
        order = {c: i for i, c in enumerate(cases)}
        both.sort(key=lambda pair: order.get(pair[0].case, len(order)))
    else:
        both = _run_streaming(cases, a.workers, a.stream, cache)
    per = {name: [row[i] for row in both] for i, name in enumerate(VARIANTS)}
    after = per["shipped"]              # the headline figures: the estimator as it ships
    sums = {name: R.summary(rs) for name, rs in per.items()}
    sums.update({f"{name}_{c}": R.summary([r for r in rs if r.case.corner == c])
                 for name, rs in per.items() for c in ("fr", "fl")})
    sa = sums["shipped"]
    rate, hit, n = detection(after)
    fa, hours, alarms, fa_per = (false_alarms(1.0 if a.quick else a.clean_minutes, a.workers,
                                              ("fl", "fr") if a.quick else tuple(a.corners.split(",")))
                                 if a.clean_minutes > 0 else (math.nan, 0.0, 0, {}))
    out = {"cases": len(both), "cases_planned": len(cases), "coverage_min": sa["coverage_min"],
           "coverage_max": sa["coverage_max"],
           "coverage_in_band": sa["in_band"], "sigma_ratio_median": sa["sigma_ratio_median"],
           "valid_mean": sa["valid_mean"], "cases_sigma_ratio_le_3": sa["cases_sigma_ratio_le_3"],
           **{f"{k}_{name}": v for name, sm in sums.items() if name != "shipped" for k, v in
              (("coverage_min", sm["coverage_min"]), ("coverage_in_band", sm["in_band"]),
               ("sigma_ratio_median", sm["sigma_ratio_median"]), ("valid_mean", sm["valid_mean"]),
               ("cases_sigma_ratio_le_3", sm["cases_sigma_ratio_le_3"]))},
           "monitor_detection_rate": rate, "monitor_detected": hit, "monitor_effect_runs": n,
           "monitor_false_alarms_per_hour": fa, "monitor_clean_hours": hours, "monitor_clean_alarms": alarms,
           "monitor_clean_alarms_per_scenario": fa_per, "monitor_detection_per_effect": detection_table(after),
           "matrix_s": time.perf_counter() - t0, "synthetic": True}
    print(json.dumps(out, default=float))
    if a.markdown:
        titles = {"before": "before (nominal filter)", "previous": "previous (static consider term + monitor)",
                  "after": "after (pin gap + learned member rate + consider term + monitor)",
                  "member_rate": "the learned member rate alone",
                  "shipped": "shipped (the node's default parameters)",
                  "wide": "after, wide (also the static parameters considered on the corners without a load cell)"}
        Path(a.markdown).write_text("".join(f"## {titles[name]}\n\n{R.markdown(rs)}\n\n" for name, rs in per.items()))
    if a.json_out:
        Path(a.json_out).write_text(json.dumps({"summary": out, **{name: [r.as_dict() for r in rs]
                                                                   for name, rs in per.items()}}, indent=1))
    return 0



_CACHE: dict = {}


def _full() -> dict:
    """The full matrix, once per process (about half an hour on two cores)."""
    if not _CACHE:
        import contextlib
        import io
        buf = io.StringIO()
        argv, sys.argv = sys.argv, [sys.argv[0]]
        try:
            with contextlib.redirect_stdout(buf):
                main()
        finally:
            sys.argv = argv
        _CACHE.update(json.loads(buf.getvalue().strip().splitlines()[-1]))
    return _CACHE


BENCHMARKS = {k: (lambda k=k: float(_full()[k])) for k in
              ("coverage_min", "sigma_ratio_median", "monitor_detection_rate", "monitor_false_alarms_per_hour")}


if __name__ == "__main__":
    sys.exit(main())
