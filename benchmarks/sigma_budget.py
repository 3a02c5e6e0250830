"""Where the estimator's sigma comes from (SYNTHETIC): per case and headline output, the share of
the filter's output variance that each state's (co)variance carries, the consider term, and
the median sigma / |error| of the matrix's "after" estimator.

For each estimate (every ``--stride``-th) the output row's Jacobian J with respect to the state
[theta, theta_dot, tau, b] is taken by central differences of the corner's own output transform
(``CornerEstimator.evaluate``); the linearised variance J P J' is split into the per-state terms
J_i (P J')_i (they sum to it; a negative term is a correlation that narrows). The reported
sigma is the unscented one (``CornerEstimate.sigmas``) combined with the member-rate consider
term (:mod:`vertex_suspension.estimation.consider`) where the matrix's "after" estimator has it
(corners without a load cell). The learned member rate of the load-cell corner is not applied
here (the matrix applies it in its harness), so FR's phi and forces are the filter's alone.

Usage: ``python3 benchmarks/sigma_budget.py --cases clean:impulse:fl,clean:sweep:fr [--cache DIR]
[--set pin_gap_hold=0] [--pin-gap 0.002]``. Prints one JSON line per case.
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np

from vertex_suspension.estimation.consider import CONSIDER_OUTPUTS, ConsiderSettings, ConsiderTable
from vertex_suspension.estimation.corner import STATE, EstimatorSettings
from vertex_suspension.estimation.frames import ROW
from vertex_suspension.estimation.pipeline import PipelineSettings, run_recording
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.model.params import load_config
from vertex_suspension.sim import robustness as R

#: central-difference steps per state [rad, rad/s, N m, m]
STEPS = (1e-6, 1e-4, 1.0, 1e-6)


def budget(case: R.Case, settings: EstimatorSettings, cache: str | None = None, stride: int = 5) -> dict:
    cfg = load_config()
    rec = R.recording(case, None, cache)
    model = CornerModel(cfg.corner(case.corner))
    truth = R.physical_truth(case, rec, cfg)
    est, pipe = run_recording(model, rec, PipelineSettings(estimator=settings), log=True)
    table = None if model.params.load_cell else ConsiderTable.build(model, ConsiderSettings())
    ce = pipe.estimator
    out: dict = {"case": f"{case.truth}:{case.scenario}:{case.corner}", "counts": {
        k: v for k, v in ce.ufilter.counts.items() if "pin gap" in k or "impulse" in k or "manoeuvre" in k}}
    rows = []
    for e in est[::stride]:
        J = np.empty((len(ROW), 4))
        for i, h in enumerate(STEPS):
            xp, xm = e.x.copy(), e.x.copy()
            xp[i] += h
            xm[i] -= h
            J[:, i] = (ce.evaluate(e.t, xp[None, :])[0] - ce.evaluate(e.t, xm[None, :])[0]) / (2.0 * h)
        rows.append((e, J))
    for q in R.HEADLINE:
        k = ROW.index(q)
        err, sig, cons, terms = [], [], [], []
        for e, J in rows:
            j = J[k]
            terms.append(j * (e.P @ j))
            err.append(abs(e.values[q] - float(np.interp(e.t, truth["t"], truth[q]))))
            sig.append(e.sigmas[q])
            cons.append(table.at(e.values["theta"])[q] if table is not None and q in CONSIDER_OUTPUTS else 0.0)
        err, sig, cons, terms = (np.asarray(a, float) for a in (err, sig, cons, terms))
        lin = terms.sum(axis=1)
        tot = np.hypot(sig, cons)
        ok = np.isfinite(err) & (err > 0) & (lin > 0)
        out[q] = {"median_abs_error": float(np.median(err[ok])), "median_sigma_filter": float(np.median(sig[ok])),
                  "median_sigma_consider": float(np.median(cons[ok])),
                  "sigma_ratio": float(np.median(tot[ok] / err[ok])),
                  "sigma_ratio_filter": float(np.median(sig[ok] / err[ok])),
                  "variance_share": {s: float(np.median(terms[ok, i] / lin[ok])) for i, s in enumerate(STATE)},
                  "linear_over_unscented": float(np.median(np.sqrt(lin[ok]) / sig[ok]))}
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", default="clean:impulse:fl,clean:impulse:fr,clean:sweep:fl,clean:sweep:fr")
    ap.add_argument("--cache", default="")
    ap.add_argument("--pin-gap", type=float, default=0.002, help="the matrix's after estimator's gap [m]")
    ap.add_argument("--set", action="append", default=[], help="EstimatorSettings field=value (float)")
    ap.add_argument("--stride", type=int, default=5)
    a = ap.parse_args()
    over = {k: float(v) for k, v in (s.split("=", 1) for s in a.set)}
    settings = EstimatorSettings(pin_gap=a.pin_gap, **over)
    for c in a.cases.split(","):
        truth, scen, corner = c.split(":")
        res = budget(R.Case(truth, scen, corner, 0), settings, a.cache or None, a.stride)
        res.update({"settings": {"pin_gap": a.pin_gap, **over}, "synthetic": True})
        print(json.dumps(res, default=lambda x: None if isinstance(x, float) and not math.isfinite(x) else x),
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
