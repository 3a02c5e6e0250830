"""Outputs of ``vertex-suspension paper``: ``paper.json``, ``report.md`` and the figures."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .compute import Row, out_of_sample_summary


def document(rows: Sequence[Row], extra: Mapping[str, Any], cv: Mapping[str, Any] | None,
             settings: Mapping[str, Any], config: str) -> dict[str, Any]:
    """The JSON document of ``paper.json``."""
    doc: dict[str, Any] = {
        "config": config,
        "settings": dict(settings),
        "rows": [r.as_dict() for r in rows],
        "out_of_sample_within_tolerance": out_of_sample_summary(rows),
        "in_sample_within_tolerance": {
            "count": sum(r.in_sample and r.verdict == "within tolerance" for r in rows),
            "of": sum(r.in_sample for r in rows)},
        "timings_s": {k: round(float(v), 2) for k, v in extra.get("timings_s", {}).items()},
    }
    if cv is not None:
        doc["cross_validation"] = _json(cv)
    return doc


def _json(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _json(x) for k, x in v.items() if k != "raw"}
    if isinstance(v, (list, tuple)):
        return [_json(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return None if not np.isfinite(v) else round(float(v), 4)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.0f}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def markdown(doc: Mapping[str, Any]) -> str:
    oos = doc["out_of_sample_within_tolerance"]
    lines = ["# Reproduction of the dissertation's results", "",
             f"Configuration: `{doc['config']}`. Every model value is computed by this run. "
             "**In-sample** rows were calibration targets (or configuration inputs taken from the same "
             "dissertation); their agreement is by construction. **Out-of-sample** rows were not used "
             "anywhere in the calibration: they are the test.", "",
             f"Out-of-sample results within tolerance: **{oos['count']} of {oos['of']}** "
             f"(share {oos['share']}); {oos['band_only']} more are reached only inside the band of unpublished "
             "settings.", "",
             "| id | quantity | paper | model | band | sample | tolerance | verdict |",
             "|---|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        lines.append(f"| {r['id']} | {r['quantity']} [{r['unit']}] | {_fmt(r['paper'])} | {_fmt(r['model'])} | "
                     f"{_fmt(r['band'])} | {'in' if r['in_sample'] else 'out'} | {r['tolerance']} | {r['verdict']} |")
    lines += ["", "## Causes of the misses", ""]
    for r in doc["rows"]:
        if r["verdict"] != "within tolerance" and r["cause"]:
            lines.append(f"- **{r['id']}** ({r['verdict']}): {r['cause']}.")
    cv = doc.get("cross_validation")
    if cv:
        lines += ["", "## Cross-validated calibration (leave one group out)", "",
                  "| held out | trained on | preload [in] | caster ref. [deg] | training cost | held out within "
                  "(calibrated) | (default) |", "|---|---|---:|---:|---:|---:|---:|"]
        for f in cv["folds"]:
            n = len(f["held_out_rows"])
            lines.append(f"| {f['held_out']} | {', '.join(f['trained_on'])} | {f['preload_in']:g} | "
                         f"{_fmt(f['caster_reference_deg'])} | {_fmt(f['training_cost'])} | {f['within']} of {n} | "
                         f"{f['default_within']} of {n} |")
        lines += ["", f"Held-out results within tolerance: cross-validated calibration "
                  f"{cv['cross_validated_within']} of {cv['held_out_total']}, today's default "
                  f"{cv['default_within']} of {cv['held_out_total']}. Default: {cv['default']}."]
    lines += ["", "Figures: `paper_rows.png` (each out-of-sample row: the model and its band against the "
              "paper's tolerance), `paper_design.png` (2.3.5: best peak moments over weight)."]
    return "\n".join(lines) + "\n"


def plot_rows(doc: Mapping[str, Any], path: Path) -> None:
    """Each numeric out-of-sample row, normalised to its tolerance: 0 = the paper's value."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in doc["rows"] if not r["in_sample"] and isinstance(r["paper"], (int, float))
            and isinstance(r["model"], (int, float)) and r["paper"] not in (0,)]
    fig, ax = plt.subplots(figsize=(8.0, 0.35 * max(len(rows), 4) + 1.2))
    for i, r in enumerate(rows):
        scale = abs(r["paper"]) or 1.0
        m = 100.0 * (r["model"] - r["paper"]) / scale
        colour = {"within tolerance": "tab:green", "band only": "tab:orange"}.get(r["verdict"], "tab:red")
        if r["band"]:
            lo, hi = (100.0 * (b - r["paper"]) / scale for b in r["band"])
            ax.plot([lo, hi], [i, i], color=colour, lw=4, alpha=0.35)
        ax.plot([m], [i], "o", color=colour)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([r["id"] for r in rows], fontsize=7)
    ax.set_xlabel("model - paper, % of the paper's value (bar: band over unpublished settings)")
    ax.set_xscale("symlog", linthresh=10.0)
    ax.set_title("Out-of-sample rows: green within tolerance, orange band only, red miss", fontsize=9)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_design(curves: Mapping[str, Any], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = np.asarray(curves["weights"], float)
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    for key, label, colour in (("single", "single-rate (100-500 lbf/in)", "tab:orange"),
                               ("single_50", "single-rate with 50 lbf/in", "tab:gray"),
                               ("dual", "dual-rate", "tab:blue")):
        ax.plot(w, np.asarray(curves[key], float), "o-", color=colour, label=label)
    ax.axvline(2900.0, color="tab:red", ls="--", lw=1, label="paper: single-rate limit (about 2900 lbf)")
    ax.set_xlabel("total vehicle weight [lbf]")
    ax.set_ylabel("best peak M_total [in lbf]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_outputs(doc: Mapping[str, Any], extra: Mapping[str, Any], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "paper.json").write_text(json.dumps(doc, indent=2))
    (out / "report.md").write_text(markdown(doc))
    plot_rows(doc, out / "paper_rows.png")
    if "design_curves" in extra:
        plot_design(extra["design_curves"], out / "paper_design.png")
