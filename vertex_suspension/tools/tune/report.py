"""Outputs of ``vertex-suspension tune``: ``tune.json``, ``tune.md`` and the Figure 4.18 comparison."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ...model.params import CornerParams
from .compute import CRITERIA, GREEN, TuneResult, document


def plot(res: TuneResult, path: Path, title: str) -> None:
    """Figure 4.18: the predicted profile with the recommended settings against the current one."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    ax.plot(res.theta_deg, res.force_before, color="0.4", label="current settings")
    ax.plot(res.theta_deg, res.force_after, color="tab:blue", lw=2, label="recommended settings")
    for v, lab in ((res.before["max_tension_lbf"], "current max tension"),
                   (-res.before["max_compression_lbf"], "current max compression")):
        ax.axhline(v, color="tab:red", ls="--", lw=1)
        ax.annotate(lab, (res.theta_deg[0], v), fontsize=7, color="tab:red", va="bottom")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("swingarm angle [deg]")
    ax.set_ylabel("quasi-static SEE / load-cell force [lbf, tension +]")
    ax.set_title(title, fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_outputs(p: CornerParams, res: TuneResult, out: Path) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    doc = document(p, res)
    (out / "tune.json").write_text(json.dumps(doc, indent=2))
    rec = ", ".join(f"{k} {v:g} {GREEN[k][2]}" for k, v in res.recommended.items())
    plot(res, out / "tune_fig4_18.png", f"Settings optimiser: {rec}")
    lines = ["# Settings optimiser (chapter 4.1.4)", "",
             f"Adjusted: {', '.join(res.adjust)}; springs on the shelf: {res.springs or 'any rate 100-500 lbf/in'}", "",
             "| setting | current | recommended |", "|---|---:|---:|"]
    for k in res.adjust:
        lines.append(f"| {k} [{GREEN[k][2]}] | {res.current[k]:g} | {res.recommended[k]:g} |")
    lines += ["", "| criterion | current | recommended | change |", "|---|---:|---:|---:|"]
    for k in (*CRITERIA, "zero_end_distance_deg"):
        b, a = doc["criteria_before"][k], doc["criteria_after"][k]
        ch = doc["change_percent"].get(k)
        lines.append(f"| {k} | {b} | {a} | {'' if ch is None else f'{ch:+.1f} %'} |")
    lines += ["", f"All criteria met: {doc['all_criteria_met']} ({doc['criteria_met']})"]
    (out / "tune.md").write_text("\n".join(lines) + "\n")
    return doc
