"""A fleet manifest through the diagnosis: one task per rover and corner, and the fleet report.

Each task runs the diagnosis of one corner of one rover on its training and held-out bags
(``diagnose``'s ``report.md`` / ``report.json`` / plots) and writes the as-built
configuration ``identify`` writes (``as_built.yaml``), into ``OUT/<rover>/<corner>/``.

The fleet report (``OUT/fleet_report.json``, ``fleet_report.md``) compares the rovers'
identified parameters. Every task fits every candidate of the library on its own data, so each
candidate parameter has a value and a one-sigma from every rover and corner. For each entry i
the others are pooled (inverse-variance weighted mean m, sigma s_m) and

    z_i = (x_i - m) / sqrt(sigma_i^2 + s_m^2)

An entry is flagged when ``|z_i| > Z_FLAG`` (3): it differs from the others beyond its and
their uncertainty. Flagged entries leave the pool one at a time, the worst first, so one odd
rover does not drag the pool towards itself and flag the others. With two entries only, a
disagreement is reported for the pair: two
values cannot say which one is the odd one out. A parameter without a finite sigma is shown but
not used, and so are the parameters of a candidate with a parameter at a bound (:func:`entry`).

Each task's as-built configuration is written after its report; if the configuration writer
fails, the report stays and the failure is listed (``as_built_error``, exit code 1).
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

from ...model.params import ConfigError
from .jobs import SUMMARY, _commit, _fresh, _partial, _report, check_out_dir
from .runner import Task, run_tasks

Z_FLAG = 3.0


def diagnose_entry(config: str | None, corner: str, train: Sequence[str], holdout: Sequence[str],
                   effects: Sequence[str] | None, outdir: str, seed: int = 0) -> dict:
    """Diagnose one rover's corner into ``outdir``: the report and the as-built configuration."""
    from ...diagnosis import report
    from ...diagnosis.data import load
    from ...diagnosis.engine import diagnose
    from ...diagnosis.identify import split, write_config
    from ...model.params import load_config

    p = load_config(config).corner(corner)
    tr = load(list(train), corner)
    if holdout:
        ho = load(list(holdout), corner)
    else:
        tr, ho = split(tr)
    d = diagnose(p, tr, ho, effects=list(effects) if effects else None, progress=False, seed=seed)
    final = Path(outdir)
    tmp = _fresh(final)
    as_built_error = None
    with _partial(tmp):
        rep = report.write(d, tmp)
        try:
            _, notes = write_config(d, tmp / "as_built.yaml", config)
        except ConfigError as exc:       # the report stands; the configuration writer failed
            as_built_error, notes = str(exc), []
            (tmp / "as_built.yaml").unlink(missing_ok=True)
    _commit(tmp, final)
    return {**entry(rep), "identify_notes": notes, "as_built": None if as_built_error else "as_built.yaml",
            "as_built_error": as_built_error, "folder": str(Path(final.parent.name) / final.name)}


def _at_bound(v: dict) -> bool:
    b, x = v.get("bounds"), v.get("value")
    if not b or x is None or b[0] is None or b[1] is None:
        return False
    tol = 1e-9 * max(1.0, abs(b[1] - b[0]))
    return abs(x - b[0]) <= tol or abs(x - b[1]) <= tol


def entry(rep: dict) -> dict:
    """What the fleet report uses of one ``report.json``. A candidate's parameters are left out
    of the comparison (``comparable: false``) when one of its parameters sits at a bound: the
    Jacobian sigma then says nothing (a stiction peak at zero leaves its velocity scale
    undetermined, whatever sigma it gets). Correlated or confounded parameters stay: their
    sigma is the marginal one, correlation included."""
    params: dict[str, dict] = {}
    for c in rep["candidates"]:
        ps = {k: v for k, v in c["parameters"].items() if not v.get("per_event")}
        bound = [k for k, v in ps.items() if _at_bound(v)]
        why = [w for w in c.get("warnings") or [] if "at its bound" in w] + [f"{k} at a bound" for k in bound]
        for k, v in ps.items():
            params[k] = {"value": v["value"], "sigma": v["sigma"], "unit": v.get("unit"), "null": v.get("null"),
                         "bounds": v.get("bounds"), "comparable": not why, "why_not": why}
    return {"verdict": rep["verdict"], "selected": rep["selected"], "synthetic_data": rep["synthetic_data"],
            "holdout_reduction": rep["final"]["holdout_reduction"],
            "final_parameters": {k: {"value": v.get("value"), "sigma": v.get("sigma"), "unit": v.get("unit")}
                                 for k, v in rep["final"]["parameters"].items() if not v.get("per_event")},
            "candidate_parameters": params}


def compare(entries: dict[str, dict], z_flag: float = Z_FLAG) -> dict:
    """The fleet comparison of per-entry candidate parameters (``entries``: name -> task result)."""
    names = sorted({k for e in entries.values() for k in e.get("candidate_parameters", {})})
    table: dict[str, Any] = {}
    flags: list[dict] = []
    for par in names:
        rows = {}
        for en, e in entries.items():
            v = e.get("candidate_parameters", {}).get(par)
            if v is None:
                continue
            x, s = v.get("value"), v.get("sigma")
            usable = (x is not None and s is not None and math.isfinite(x) and math.isfinite(s) and s > 0
                      and v.get("comparable", True))
            rows[en] = {"value": x, "sigma": s, "unit": v.get("unit"), "usable": usable, "z": None,
                        "flagged": False, "why_not": v.get("why_not") or ([] if usable else ["no finite sigma"])}
        use = [k for k, r in rows.items() if r["usable"]]
        pair = None
        if len(use) == 2:
            for k, j in (use, use[::-1]):
                _against(rows, k, [j])
            z = abs(rows[use[0]]["z"])
            pair = {"entries": use, "z": z, "disagree": z > z_flag}
            if pair["disagree"]:
                flags.append({"parameter": par, "entries": use, "z": z,
                              "note": "two entries disagree; two values cannot say which one is off"})
        elif len(use) >= 3:
            pool = list(use)
            while len(pool) >= 3:               # the worst outlier out of the pool, one at a time
                z = {k: _against(rows, k, [j for j in pool if j != k]) for k in pool}
                worst = max(pool, key=lambda k: abs(z[k]))
                if abs(z[worst]) <= z_flag:
                    break
                rows[worst]["flagged"] = True
                pool.remove(worst)
            for k in use:                      # every entry against the unflagged others
                _against(rows, k, [j for j in pool if j != k])
            for k in use:
                if rows[k]["flagged"]:
                    r = rows[k]
                    flags.append({"parameter": par, "entry": k, "z": r["z"], "value": r["value"],
                                  "sigma": r["sigma"], "others_mean": r["others_mean"],
                                  "others_sigma": r["others_sigma"], "unit": r["unit"]})
        table[par] = {"entries": rows, "pair": pair}
    flags.sort(key=lambda f: -abs(f["z"]))
    return {"z_flag": z_flag, "parameters": table, "flags": flags,
            "flagged_entries": sorted({f["entry"] for f in flags if "entry" in f}),
            "selected": {en: e.get("selected", []) for en, e in entries.items()},
            "synthetic_data": any(e.get("synthetic_data") for e in entries.values())}


def _against(rows: dict, k: str, others: list[str]) -> float:
    """z of entry ``k`` against the inverse-variance pool of ``others`` (stored in its row)."""
    w = [1.0 / rows[j]["sigma"] ** 2 for j in others]
    m = sum(wi * rows[j]["value"] for wi, j in zip(w, others)) / sum(w)
    sm = 1.0 / math.sqrt(sum(w))
    z = (rows[k]["value"] - m) / math.sqrt(rows[k]["sigma"] ** 2 + sm**2)
    rows[k].update({"z": z, "others_mean": m, "others_sigma": sm})
    return z


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"


def markdown(cmp: dict, failed: dict[str, str], no_config: dict[str, str] | None = None) -> str:
    synth = " (SYNTHETIC data)" if cmp["synthetic_data"] else ""
    L = [f"# Fleet report{synth}", "",
         f"Each rover/corner's candidate parameters (fitted one candidate at a time on its own training "
         f"bags) against the pooled value of the others: z = (x - m) / sqrt(sigma^2 + sigma_m^2); "
         f"flagged when |z| > {cmp['z_flag']:g}. Not compared: a candidate with a parameter at a bound "
         f"(its sigma says nothing), and a parameter without a finite sigma.", ""]
    if cmp["flags"]:
        L += ["## Flagged", ""]
        for f in cmp["flags"]:
            if "entry" in f:
                L.append(f"- **{f['entry']}**: `{f['parameter']}` = {_fmt(f['value'])} ± {_fmt(f['sigma'])} "
                         f"{f['unit'] or ''} against {_fmt(f['others_mean'])} ± {_fmt(f['others_sigma'])} "
                         f"for the others (z = {f['z']:.1f})")
            else:
                L.append(f"- `{f['parameter']}`: {' and '.join(f['entries'])} disagree (z = {f['z']:.1f}); "
                         f"{f['note']}")
    else:
        L += ["No rover or corner differs from the others beyond its uncertainty."]
    L += ["", "## Selected effects", "", "| rover/corner | selected |", "|---|---|"]
    L += [f"| {en} | {', '.join(s) or 'none (no significant gap)'} |" for en, s in cmp["selected"].items()]
    if failed:
        L += ["", "## Failed tasks (left out of the comparison)", ""]
        L += [f"- {k}: {v}" for k, v in failed.items()]
    if no_config:
        L += ["", "## Reports without an as-built configuration (the writer failed)", ""]
        L += [f"- {k}: {v}" for k, v in no_config.items()]
    L += ["", "## Parameters", ""]
    ents = list(cmp["selected"])
    L += ["| parameter | " + " | ".join(ents) + " |", "|---" * (len(ents) + 1) + "|"]
    for par, t in cmp["parameters"].items():
        cells = []
        for en in ents:
            r = t["entries"].get(en)
            if r is None:
                cells.append("")
                continue
            z = " (not compared)" if not r["usable"] else ("" if r["z"] is None else f" (z {r['z']:+.1f})")
            cells.append(("**" if r["flagged"] else "") + f"{_fmt(r['value'])} ± {_fmt(r['sigma'])}{z}"
                         + ("**" if r["flagged"] else ""))
        unit = next((r["unit"] for r in t["entries"].values() if r.get("unit")), "")
        L.append(f"| `{par}` [{unit}] | " + " | ".join(cells) + " |")
    return "\n".join(L) + "\n"


def cmd_manifest_fleet(manifest: str, out: str, executor, effects: str | None = None, progress: bool = True,
                       command: str = "diagnose") -> int:
    from ...diagnosis.cli import _effects
    from . import manifest as MF

    m = MF.load(manifest)
    names = _effects(effects)
    outdir = Path(out)
    check_out_dir(outdir)
    tasks = []
    for r, c in m.entries():
        key = f"{r.name}__{c}"
        folder = str(outdir / r.name / c)
        tasks.append(Task(key, diagnose_entry, (r.config, c, list(r.train), list(r.holdout), names, folder),
                          inputs={"config": r.config, "corner": c, "train": list(r.train), "holdout": list(r.holdout),
                                  "effects": names}))
    label = {f"{r.name}__{c}": f"{r.name}/{c}" for r, c in m.entries()}
    doc = run_tasks(tasks, executor, outdir / SUMMARY, "manifest", progress=progress,
                    is_done=lambda t, rec: (outdir / label[t.key] / "report.json").exists(),
                    extra={"manifest": m.path, "requested_as": command}, desc=f"{command} (rover/corner)")
    entries = {}
    for k, r in doc["tasks"].items():      # from the reports on disk: resumed tasks included
        if r["status"] == "done":
            entries[label[k]] = entry(json.loads((outdir / label[k] / "report.json").read_text()))
    failed = {label[k]: v for k, v in doc["failed"].items()}
    no_config = {label[k]: r["result"]["as_built_error"] for k, r in doc["tasks"].items()
                 if r["status"] == "done" and (r.get("result") or {}).get("as_built_error")}
    cmp = compare(entries)
    (outdir / "fleet_report.json").write_text(json.dumps({**cmp, "failed": failed, "as_built_not_written": no_config},
                                                         indent=1) + "\n")
    (outdir / "fleet_report.md").write_text(markdown(cmp, failed, no_config))
    _report(doc, outdir, no_config)
    if cmp["flags"]:
        print("flagged: " + "; ".join(f"{f.get('entry') or ' and '.join(f['entries'])} {f['parameter']} "
                                      f"(z {f['z']:.1f})" for f in cmp["flags"][:5]))
    print(f"wrote {outdir / 'fleet_report.md'}")
    return 0 if not failed and not no_config else 1
