"""Outputs of a diagnosis: report.md (read first), PNG plots and report.json."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..model import units as u
from . import where
from .engine import THRESHOLD, Diagnosis, Fit
from .fit import FitState
from .model import Evaluator

NO_GAP = "no significant gap"       #: the verdict's text when there is none (``verdict`` = "no_gap")


def _clean(o: Any) -> Any:
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (np.floating, float)):
        return None if not np.isfinite(o) else float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return _clean(o.tolist())
    return o


def metrics(ev: Evaluator, blocks) -> dict:
    """RMSE and fit % per channel, standardised RMSE and the gap (RMS excess over noise)."""
    z = np.concatenate(blocks) if len(blocks) else np.zeros(0)
    ms = float(np.mean(z**2)) if z.size else 0.0
    out: dict[str, Any] = {"standardised_rmse": np.sqrt(ms), "gap": np.sqrt(max(ms - 1.0, 0.0)), "n": int(z.size)}
    ns = len(ev.data.sweeps)
    if ns:
        res = np.concatenate([blocks[i] * s.sigma for i, s in enumerate(ev.data.sweeps)])
        y = np.concatenate([s.force for s in ev.data.sweeps])
        out["sweep_force_rmse_lbf"] = float(np.sqrt(np.mean(res**2)) / u.LBF)
        out["sweep_force_fit_percent"] = float(100 * (1 - np.linalg.norm(res) / np.linalg.norm(y - y.mean())))
    if ev.data.impulses:
        res = np.concatenate([blocks[ns + j] * r.sigma for j, r in enumerate(ev.data.impulses)])
        y = np.concatenate([r.theta - r.theta0 for r in ev.data.impulses])
        out["impulse_angle_rmse_deg"] = float(np.degrees(np.sqrt(np.mean(res**2))))
        out["impulse_angle_fit_percent"] = float(100 * (1 - np.linalg.norm(res) / np.linalg.norm(y - y.mean())))
    return out


def reduction(before: dict, after: dict) -> float:
    g0, g1 = before["gap"], after["gap"]
    return float(1.0 - g1 / g0) if g0 > 0 else 0.0


def _params(f: Fit, which: FitState) -> dict:
    pr, x = which.problem, which.x
    cov = f.cov if f.cov is not None else np.full((x.size, x.size), np.nan)
    out: dict[str, Any] = {}
    for i, nm in enumerate(pr.names):
        if pr.kind[i] != -1:
            continue
        spec_name, par = nm.split(".", 1)
        spec = next(s for s in pr.specs if s.name == spec_name)
        out[nm] = {"value": x[i], "sigma": float(np.sqrt(abs(cov[i, i]))) if np.isfinite(cov[i, i]) else None,
                   "null": pr.null[i], "bounds": [pr.lo[i], pr.hi[i]], "unit": spec.units.get(par, "SI")}
    for s in pr.specs:
        for par in s.events:
            idx = [i for i, nm in enumerate(pr.names) if nm.startswith(f"{s.name}.{par}[")]
            out[f"{s.name}.{par}"] = {"value_per_run": x[idx], "sigma_per_run":
                                      [float(np.sqrt(abs(cov[i, i]))) if np.isfinite(cov[i, i]) else None for i in idx],
                                      "unit": s.units.get(par, "SI"), "per_event": True}
    return out


def equivalents(d: Diagnosis, f: Fit) -> dict:
    """Physical readings of some fitted parameters (the chapter's units)."""
    out = {}
    vals = f.train.problem.candidate_values(f.train.x)
    r = d.params.rover
    if "geometry" in vals:
        v = vals["geometry"]
        out["swingarm_length_in"] = r.swingarm_length * v["f_swingarm"] / u.IN
        out["over_wheel_steering_length_in"] = r.over_wheel_steering_length * v["f_over_wheel"] / u.IN
    if "mass" in vals:
        out["corner_sprung_weight_lbf"] = (d.params.load_share + vals["mass"]["delta_share"]) * r.sprung_mass / u.LB_MASS
    if "compliance" in vals:
        out["bushing_rate_lbf_per_in"] = d.params.sea.bushing_rate * vals["compliance"]["rate_factor"] / u.LBF_PER_IN
    if "spring" in vals:
        v = vals["spring"]
        out["go_rates_lbf_per_in"] = [d.params.go.k_upper * v["f_upper"] / u.LBF_PER_IN,
                                      d.params.go.k_lower * v["f_lower"] / u.LBF_PER_IN]
        out["go_preload_in"] = (d.params.go.preload + v["d_preload"]) / u.IN
        out["go_rate_changeover_in"] = (d.params.go.rate_changeover + v["d_rings"]) / u.IN
    if "encoder_offset" in vals:
        out["encoder_offset_deg"] = float(np.degrees(vals["encoder_offset"]["offset"]))
    if "load_cell_offset" in vals:
        out["load_cell_offset_lbf"] = vals["load_cell_offset"]["offset"] / u.LBF
    if "load_cell_drift" in vals:
        out["load_cell_drift_lbf_per_s"] = vals["load_cell_drift"]["rate"] / u.LBF
    if "friction" in vals:
        rad = r.pivot_friction_radius
        out["extra_friction_at_radius_lbf"] = [vals["friction"]["torque_up"] / rad / u.LBF,
                                               vals["friction"]["torque_down"] / rad / u.LBF]
    return out


def build(d: Diagnosis) -> dict:
    et, eh = d.ev_train, d.ev_hold
    base_t, base_h = metrics(et, d.base_train.blocks), metrics(eh, d.base_hold.blocks)
    final = d.final
    fin_t = metrics(et, final.train.blocks) if final else base_t
    fin_h = metrics(eh, final.holdout.blocks) if final else base_h
    S0t, S0h = where.samples(et, d.base_train.blocks), where.samples(eh, d.base_hold.blocks)
    S1t = where.samples(et, final.train.blocks) if final else S0t
    S1h = where.samples(eh, final.holdout.blocks) if final else S0h
    regions = where.localise(S0t)
    for reg in regions:
        for tag, S in (("train_after", S1t), ("holdout_before", S0h), ("holdout_after", S1h)):
            m = where.same_region(S, reg)
            reg[tag] = where.region_stats(S, m) if m.sum() >= 5 else None
        if reg["significant"] and reg["train_after"]:
            reg["rmse_reduction"] = 1.0 - reg["train_after"]["rms"] / reg["rms"] if reg["rms"] > 0 else 0.0
    cands = []
    for n in d.ranking:
        f = d.singles[n]
        mt, mh = metrics(et, f.train.blocks), metrics(eh, f.holdout.blocks)
        spec = d.lib[n]
        cands.append({"name": n, "effect": spec.effect, "description": spec.description, "plugin": spec.plugin,
                      "parameters": _params(f, f.train), "equivalent": equivalents(d, f),
                      "train_rmse": mt["standardised_rmse"], "holdout_rmse": mh["standardised_rmse"],
                      "train": mt, "holdout": mh, "holdout_reduction": reduction(base_h, mh),
                      "score": f.score, "bic_gain_holdout": f.score, "k": f.k, "n_eff": f.n_eff,
                      "train_cost": f.train.cost, "holdout_cost": f.holdout.cost,
                      "aicc_gain_holdout": _aicc(f, d), "warnings": f.warnings,
                      "holdout_gain_per_channel": f.channel_gain, "refused": f.refused,
                      "implausible": f.implausible})
    from . import verdict as V
    after = V.channel_tests(et, final.train.blocks, eh, final.holdout.blocks) if final else None
    dec = V.decide(d.gap_before, after, d.selected)
    unexplained = [ch for ch, v in dec["channels"].items() if not v["explained"]]
    channels = {}
    for ch, t in d.gap_before.items():
        channels[ch] = {split: ({"before": t[split], "after": (after[ch][split] if after else t[split])}
                                if t[split] is not None else None) for split in ("train", "holdout")}
        channels[ch]["decision"] = dec["channels"].get(ch)
    conf_reasons = []
    if final:
        conf_reasons += [w for w in final.warnings if w.startswith("implausible")]
        conf_reasons += [w for w in final.warnings if "at its bound" in w or "ill-conditioned" in w]
    conf_reasons += d.design if dec["verdict"] != V.NO_GAP else []
    out = {
        "synthetic_data": bool(et.data.synthetic or eh.data.synthetic),
        "data": {"train": et.data.describe(), "holdout": eh.data.describe()},
        "verdict": dec["verdict"],
        "verdict_text": V.text(dec["verdict"], d.selected, unexplained),
        "significant_gap": bool(dec["significant_channels"]),
        "significant_channels": dec["significant_channels"],
        "channels": channels,
        "design": list(d.design),
        "confidence": {"level": "low" if conf_reasons else "high", "reasons": conf_reasons},
        "dropped_parameters": list(d.dropped),
        "threshold_bic_gain": THRESHOLD,
        "selected": list(d.selected),
        "selection_rounds": d.rounds,
        "baseline": {"train": base_t, "holdout": base_h},
        "final": {"train": fin_t, "holdout": fin_h, "holdout_reduction": reduction(base_h, fin_h),
                  "train_reduction": reduction(base_t, fin_t),
                  "parameters": _params(final, final.train) if final else {},
                  "equivalent": equivalents(d, final) if final else {},
                  "warnings": final.warnings if final else []},
        "regions": regions,
        "flagged_regions": [r for r in regions if r["significant"]],
        "candidates": cands,
        "residual_tests": {"baseline_train": where.residual_tests(et, d.base_train.blocks,
                                                                  d.base_train.problem.nuisance(d.base_train.x)),
                           "final_train": where.residual_tests(et, final.train.blocks,
                                                               final.train.problem.nuisance(final.train.x))
                           if final else None},
        "excitation_train": _excitation(d.base_train if not final else final.train, et),
        "excitation_holdout": _excitation(d.base_hold if not final else final.holdout, eh),
        "timing_s": d.timing,
    }
    if dec["verdict"] == V.UNEXPLAINED:
        out["unexplained"] = _unexplained(d, dec, unexplained, S1t, S1h, cands)
    return _clean(out)


def _unexplained(d: Diagnosis, dec: dict, channels: list[str], S1t, S1h, cands: list[dict]) -> dict:
    """Where the gap that is left lies, and what share of it the best candidates remove."""
    from . import verdict as V
    regs = []
    for tag, S in (("train", S1t), ("holdout", S1h)):
        for r in where.localise(S):
            if r["significant"] and r["channel"] in channels:
                regs.append(dict(r, data=tag))
    regs.sort(key=lambda r: -r["chi2_per_sample"])
    best = []
    for c in cands[:3]:
        f = d.singles[c["name"]]
        per = {}
        for ch in channels:
            b = V.split_channels(d.ev_hold, d.base_hold.blocks).get(ch)
            a = V.split_channels(d.ev_hold, f.holdout.blocks).get(ch)
            if b and a:
                g0, g1 = V.channel_test(b)["gap"], V.channel_test(a)["gap"]
                per[ch] = float(1.0 - g1 / g0) if g0 else 0.0
        best.append({"candidate": c["name"], "score": c["score"], "holdout_reduction_per_channel": per,
                     "refused": d.singles[c["name"]].refused})
    return {"channels": channels,
            "share_removed_by_selection": {ch: dec["channels"][ch]["reduction"] for ch in channels},
            "best_candidates": best, "regions": regs[:30]}


def _aicc(f: Fit, d: Diagnosis) -> float:
    from .fit import independent_share
    blocks0, blocks1 = d.base_hold.blocks, f.holdout.blocks
    fac = np.array([independent_share(b) for b in blocks1])
    n = float(max(np.sum(fac * np.array([b.size for b in blocks1])), f.k + 3))
    dchi = float(np.sum(fac * (np.array([b @ b for b in blocks0]) - np.array([b @ b for b in blocks1]))))
    k = f.k
    return dchi - (2 * k + 2 * k * (k + 1) / max(n - k - 1, 1))


def _excitation(st: FitState, ev: Evaluator) -> list[dict]:
    nu = st.problem.nuisance(st.x)
    return [{"run": r.name, "torque_magnitude_Nm": nu[j, 0] / nu[j, 1], "torque_magnitude_in_lbf":
             nu[j, 0] / nu[j, 1] / (u.LBF * u.IN), "duration_s": nu[j, 1], "onset_s": nu[j, 2],
             "impulse_Nms": nu[j, 0], "rest_offset_deg": float(np.degrees(nu[j, 3]))}
            for j, r in enumerate(ev.data.impulses)]


# ---------------------------------------------------------------------------------------------
def plots(d: Diagnosis, out: Path) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    et, eh = d.ev_train, d.ev_hold
    final = d.final
    tag = " (SYNTHETIC data)" if et.data.synthetic else ""
    if et.data.sweeps:
        S0 = where.samples(et, d.base_train.blocks)
        S1 = where.samples(et, final.train.blocks) if final else None
        fig, axes = plt.subplots(1, 2 if S1 is not None else 1, figsize=(12 if S1 is not None else 7, 4.5),
                                 squeeze=False, sharey=True)
        for ax, S, title in zip(axes[0], [S0, S1], ["nominal model", "with " + " + ".join(d.selected)]):
            if S is None:
                continue
            m = S["channel"] == "sweep"
            for dv, col, lab in ((1, "tab:red", "swingarm up"), (-1, "tab:blue", "swingarm down"),
                                 (0, "0.6", "turning")):
                mm = m & (S["direction"] == dv)
                ax.plot(S["angle"][mm], S["resid"][mm], ".", ms=2, color=col, label=lab)
            ax.axhline(0, color="k", lw=0.5)
            ax.set_xlabel("swingarm angle [deg]")
            ax.set_title(f"load-cell residual, {title}{tag}", fontsize=9)
        axes[0][0].set_ylabel("measured - model [lbf]")
        axes[0][0].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "residual_map.png", dpi=110)
        plt.close(fig)
        files.append("residual_map.png")
        fig, ax = plt.subplots(figsize=(7, 4.5))
        s = et.data.sweeps[0]
        ax.plot(np.degrees(s.theta), s.force / u.LBF, ".", ms=2, color="0.5", label="measured")
        f0 = et.qs_force(d.base_train.problem, d.base_train.x)[0]
        ax.plot(np.degrees(s.theta), f0 / u.LBF, ".", ms=1.5, color="tab:orange", label="nominal model")
        if final:
            f1 = et.qs_force(final.train.problem, final.train.x)[0]
            ax.plot(np.degrees(s.theta), f1 / u.LBF, ".", ms=1.5, color="tab:green", label="with " + " + ".join(d.selected))
        ax.set_xlabel("swingarm angle [deg]")
        ax.set_ylabel("load cell force, tension + [lbf]")
        ax.set_title(f"quasi-static sweep, before and after{tag}", fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "sweep_overlay.png", dpi=110)
        plt.close(fig)
        files.append("sweep_overlay.png")
    for ev, base, fin, name in ((et, d.base_train, final.train if final else None, "train"),
                                (eh, d.base_hold, final.holdout if final else None, "holdout")):
        R = ev.R
        if not R:
            continue
        fig, axes = plt.subplots(R, 1, figsize=(8, 2.2 * R), squeeze=False)
        for j, r in enumerate(ev.data.impulses):
            ax = axes[j][0]
            ax.plot(r.t, np.degrees(r.theta), ".", ms=2, color="0.4", label="measured (cleaned)")
            ax.plot(r.t, np.degrees(ev.simulate_run(base.problem, base.x, j)), color="tab:orange", lw=1,
                    label="nominal, excitation fitted")
            if fin is not None:
                ax.plot(r.t, np.degrees(ev.simulate_run(fin.problem, fin.x, j)), color="tab:green", lw=1,
                        label="with " + " + ".join(d.selected))
            ax.set_ylabel("theta [deg]")
            ax.set_title(f"{name}: {r.name}{tag}", fontsize=8)
        axes[-1][0].set_xlabel("time [s]")
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / f"impulse_fits_{name}.png", dpi=100)
        plt.close(fig)
        files.append(f"impulse_fits_{name}.png")
    return files


def _fmt(v: Any, nd: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{nd}g}"
    return str(v)


def markdown(rep: dict, files: list[str]) -> str:
    L = ["# Sim-to-real gap diagnosis", ""]
    if rep["synthetic_data"]:
        L += ["**The data are SYNTHETIC (simulated, not measured).**", ""]
    L += [f"Training data: {rep['data']['train']}. Held-out data: {rep['data']['holdout']}.", "",
          f"## Verdict: {rep['verdict_text']}", ""]
    for n in rep["design"]:
        L.append(f"- **held-out design:** {n}")
    if rep["confidence"]["level"] == "low" and rep["verdict"] != "no_gap":
        L.append("- **low confidence:** " + "; ".join(rep["confidence"]["reasons"]))
    L += ["", "| channel | data | gap before / noise | significant | gap after / noise | significant after |",
          "|---|---|---|---|---|---|"]
    for ch, t in rep["channels"].items():
        for split in ("train", "holdout"):
            x = t.get(split)
            if x is None:
                L.append(f"| {ch} | {split} | (no data) | | | |")
                continue
            b, a = x["before"], x["after"]
            L.append(f"| {ch} | {split} | {_fmt(b['gap'])} | {'yes' if b['significant'] else 'no'} | "
                     f"{_fmt(a['gap'])} | {'yes' if a['significant'] else 'no'} |")
    L.append("")
    if rep.get("unexplained"):
        ux = rep["unexplained"]
        L += [f"Not explained in the {', '.join(ux['channels'])} channel(s). Share of the gap the selection "
              "removes: " + ", ".join(f"{ch} {100 * v:.0f} %" for ch, v in ux["share_removed_by_selection"].items()), ""]
        for b in ux["best_candidates"]:
            L.append(f"- {b['candidate']} (score {_fmt(b['score'], 4)}): held-out reduction "
                     + ", ".join(f"{ch} {100 * v:.0f} %" for ch, v in b["holdout_reduction_per_channel"].items())
                     + (f"; refused: {b['refused']}" if b["refused"] else ""))
        L.append("")
    b, f = rep["baseline"], rep["final"]

    def row(name, m):
        return (f"| {name} | {_fmt(m.get('sweep_force_rmse_lbf'))} | {_fmt(m.get('sweep_force_fit_percent'))} | "
                f"{_fmt(m.get('impulse_angle_rmse_deg'))} | {_fmt(m.get('impulse_angle_fit_percent'))} | "
                f"{_fmt(m['standardised_rmse'])} | {_fmt(m['gap'])} |")
    L += ["## How far", "",
          "| model, data | sweep force RMSE [lbf] | fit % | impulse angle RMSE [deg] | fit % | RMSE / noise | gap / noise |",
          "|---|---|---|---|---|---|---|",
          row("nominal, training", b["train"]), row("final, training", f["train"]),
          row("nominal, held-out", b["holdout"]), row("final, held-out", f["holdout"]), "",
          f"Held-out gap reduction: {100 * f['holdout_reduction']:.1f} % (the gap is the RMS of the "
          "standardised residual in excess of the measurement noise).", ""]
    if rep["selected"]:
        L += ["### Selected effects and fitted parameters", ""]
        for k, v in f["parameters"].items():
            if v.get("per_event"):
                L.append(f"- `{k}` per run: {', '.join(_fmt(x) for x in v['value_per_run'])} [{v['unit']}]")
            else:
                L.append(f"- `{k}` = {_fmt(v['value'], 5)} ± {_fmt(v['sigma'], 2)} [{v['unit']}] (null {_fmt(v['null'])})")
        for k, v in f["equivalent"].items():
            L.append(f"- {k}: {_fmt(v, 5) if not isinstance(v, list) else ', '.join(_fmt(x, 5) for x in v)}")
        for w in f["warnings"]:
            L.append(f"- warning: {w}")
        L.append("")
    L += ["## Where", "", "Regions whose nominal-model residual is significant against the measurement noise "
          "(training data; chi-square with effective samples, Bonferroni 1 %):", "",
          "| channel | region | n | mean [unit] | RMS | noise RMS | confidence | RMS after |", "|---|---|---|---|---|---|---|---|"]
    for r in rep["flagged_regions"][:40]:
        desc = (f"{r['angle_deg'][0]:.0f}..{r['angle_deg'][1]:.0f} deg, {r['direction']}" if r["by"] == "angle x direction"
                else (f"regime {r['regime']} ({r['regime_text']})" if r["by"] == "regime" else
                      f"{r['t_s'][0]:.2f}..{r['t_s'][1]:.2f} s after impulse"))
        after = r.get("train_after") or {}
        L.append(f"| {r['channel']} | {desc} | {r['n']} | {_fmt(r['mean'])} {r['unit']} | {_fmt(r['rms'])} | "
                 f"{_fmt(r['noise_rms'])} | {_fmt(r['confidence'], 4)} | {_fmt(after.get('rms'))} |")
    if not rep["flagged_regions"]:
        L.append("| - | none flagged | | | | | | |")
    L += ["", "## Which: candidates ranked by held-out score", "",
          f"Score = held-out BIC gain over the nominal model (significant above {rep['threshold_bic_gain']:.0f}).", "",
          "| rank | candidate | score | held-out reduction | train RMSE/noise | held-out RMSE/noise | warnings |",
          "|---|---|---|---|---|---|---|"]
    for i, c in enumerate(rep["candidates"]):
        L.append(f"| {i + 1} | {c['name']} | {_fmt(c['score'], 4)} | {100 * c['holdout_reduction']:.1f} % | "
                 f"{_fmt(c['train_rmse'])} | {_fmt(c['holdout_rmse'])} | {'; '.join(c['warnings']) or '-'} |")
    L += ["", "## Residual tests (training)", ""]
    for tag in ("baseline_train", "final_train"):
        tests = rep["residual_tests"].get(tag)
        if not tests:
            continue
        white = sum(t["whiteness"]["white"] for t in tests)
        L.append(f"- {tag.replace('_', ' ')}: {white}/{len(tests)} blocks white (Ljung-Box, 1 %); "
                 + ", ".join(f"{t['block']}: rho1 {t['whiteness'].get('rho1', 0):.2f}" for t in tests))
    L += ["", "## Plots", ""] + [f"![{x}]({x})" for x in files] + [""]
    return "\n".join(L)


def write(d: Diagnosis, out: str | Path) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rep = build(d)
    files = plots(d, out)
    (out / "report.json").write_text(json.dumps(rep, indent=1))
    (out / "report.md").write_text(markdown(rep, files))
    return rep
