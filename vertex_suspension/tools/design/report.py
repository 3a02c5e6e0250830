"""Outputs of ``vertex-suspension design``: ``design.json``, ``design.csv``, ``design.md`` and
Figure 2.23 (the document itself is built by :func:`.compute.summary`)."""
from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np


def _spring_text(c: dict[str, Any] | None) -> str:
    if c is None:
        return "none stable"
    if c["kind"] == "single":
        return f"k {c['rate_lbf_per_in']:g}, preload {c['preload_in']:g}"
    return (f"{c['k_upper_lbf_per_in']:g}/{c['k_lower_lbf_per_in']:g}, preload {c['preload_in']:g}, "
            f"x_c {c['crossover_deflection_in']:g} (rings {c['rate_changeover_in']:.3f})")


def _cfg_text(c: dict[str, Any] | None) -> str:
    if c is None:
        return "none stable"
    lv = c["lever"]
    spring = _spring_text(c)
    return (f"{spring}; act arm {lv['act_arm_offset_in']:+g}/{lv['act_bracket_height_in']:+g}, "
            f"spring arm {lv['spring_arm_offset_in']:+g}/{lv['spring_bracket_height_in']:+g}")


def write_outputs(doc: dict[str, Any], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "design.json").write_text(json.dumps(doc, indent=2))
    rows = []
    for k, w in enumerate(doc["weights_lbf"]):
        s, d = doc["single_rate"][k], doc["dual_rate"][k]
        ab = doc["as_built"][k]
        rows.append({"weight_lbf": w,
                     "single_peak_in_lbf": "" if s is None else s["peak_moment_in_lbf"],
                     "single_config": _cfg_text(s),
                     "dual_peak_in_lbf": "" if d is None else d["peak_moment_in_lbf"],
                     "dual_config": _cfg_text(d),
                     "as_built_min_in_lbf": ab["min_moment_in_lbf"],
                     "as_built_ok": ab["stable"] and ab.get("actuator_within_rating", False)})
    with open(out / "design.csv", "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=list(rows[0]))
        wr.writeheader()
        wr.writerows(rows)
    lines = [f"# Component search (chapter 2.3.5), wheel moment: {doc['wheel_moment']}", "",
             "| weight [lbf] | best single-rate peak [in lbf] | single-rate configuration "
             "| best dual-rate peak [in lbf] | dual-rate configuration | as built: min M_total [in lbf] |",
             "|---:|---:|---|---:|---|---:|"]
    for r in rows:
        lines.append(f"| {r['weight_lbf']:g} | {r['single_peak_in_lbf'] or '-'} | {r['single_config']} "
                     f"| {r['dual_peak_in_lbf'] or '-'} | {r['dual_config']} | {r['as_built_min_in_lbf']} |")
    lines += ["", "Arms: offset/bracket height [in] of the actuator and spring arm points; "
              "springs: rates [lbf/in], preload and crossover deflection [in], crossover ring distance [in]."]
    if "as_built_lever" in doc:
        al = doc["as_built_lever"]
        lines += ["", "## Spring replacement only (lever as built)", "",
                  "| weight [lbf] | best single-rate peak [in lbf] | spring | best dual-rate peak [in lbf] | spring |",
                  "|---:|---:|---|---:|---|"]
        for k, w in enumerate(doc["weights_lbf"]):
            s, d = al["single_rate"][k], al["dual_rate"][k]
            lines.append(f"| {w:g} | {'-' if s is None else s['peak_moment_in_lbf']} | {_spring_text(s)} "
                         f"| {'-' if d is None else d['peak_moment_in_lbf']} | {_spring_text(d)} |")
    (out / "design.md").write_text("\n".join(lines) + "\n")
    plot(doc, out / "design_fig2_23.png")
    if "as_built_lever" in doc:
        plot({**doc, **doc["as_built_lever"]}, out / "design_fig2_23_as_built_lever.png",
             "spring replacement only, lever as built")


def plot(doc: dict[str, Any], path: Path, note: str = "") -> None:
    """Figure 2.23: best single-rate against best dual-rate peak moment over weight."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = np.array(doc["weights_lbf"])
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for key, label, colour, y0 in (("single_rate", "single-rate", "tab:orange", 0.02),
                                   ("dual_rate", "dual-rate", "tab:blue", 0.06)):
        pk = np.array([np.nan if c is None else c["peak_moment_in_lbf"] for c in doc[key]], float)
        ax.plot(w, pk, "o-", color=colour, label=f"best {label}")
        none = np.isnan(pk)
        if none.any():
            ax.plot(w[none], np.full(none.sum(), y0), "x", color=colour, markersize=9, mew=2,
                    transform=ax.get_xaxis_transform(), clip_on=False,
                    label=f"no stable {label} configuration")
    ax.set_xlabel("total vehicle weight [lbf]")
    ax.set_ylabel("peak moment sum M_total [in lbf]")
    ax.set_title(f"Best spring replacement per weight (wheel moment: {doc['wheel_moment']})"
                 + (f"\n{note}" if note else ""), fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
