"""Genuine encoder samples the held-value gate rejects on truths the filter does not model.

SYNTHETIC: the corner model with an effect the filter does not carry (injected effects of
``sim.injected``, parameter perturbations of ``sim.robustness``, and a wheel wedged against an
obstacle, a stiff damped torsion spring holding the arm for 2 s of a sweep while the drive moves
on), recorded through the synthetic sensors; the generator's inserted glitch samples are removed,
so every encoder sample is genuine. Per recording: the share of encoder samples not used and by
which reason, the longest run of held-value rejections, and the swingarm estimate's RMSE and
worst error. Not collected by ``benchmarks/run.py``: the simulations take 20-300 s each (cache
them with ``--cache``). Compare two versions of the code by running it with each on the path.

    python benchmarks/held_truths.py --cache /tmp/held_truths            # the default cases
    python benchmarks/held_truths.py --cache DIR stiction:sweep:fl wall:sweep:fl
"""
from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import os
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vertex_suspension.estimation.pipeline import PipelineSettings, run_recording  # noqa: E402
from vertex_suspension.model.dynamics import CornerModel  # noqa: E402
from vertex_suspension.model.params import load_config  # noqa: E402
from vertex_suspension.sim import injected  # noqa: E402
from vertex_suspension.sim import robustness as R  # noqa: E402
from vertex_suspension.sim.synthetic import SensorModel, record  # noqa: E402

DEFAULT = ("clean:sweep:fl", "stiction:sweep:fl", "stiction:impulse:fl", "stiction1500:sweep:fl",
           "stiction1500:impulse:fl", "friction:sweep:fr", "backlash:sweep:fl", "backlash10mm:sweep:fl",
           "compliance:sweep:fr", "bushing_rate-30%:sweep:fl", "bushing_rate+30%:impulse:fr", "wall:sweep:fl")
#: truths with other parameters than the injected effect's defaults
CUSTOM = {"stiction1500": ("stiction", {"breakaway": 1500.0}), "backlash10mm": ("backlash", {"gap": 0.01})}


class Wall(injected.Injected):
    """The wheel wedged against an obstacle from ``t_on`` to ``t_off``: a stiff damped torsion
    spring holds the swingarm at ``theta_w`` (the arm's angle at ``t_on`` on the clean sweep)."""

    name = "inj_wall"
    description = "wheel wedged against an obstacle"
    defaults = {"t_on": 9.0, "t_off": 11.0, "theta_w": 0.0, "k": 1.0e6, "c": 4000.0}

    def generalized_force(self, k):
        th = np.asarray(k.theta, float)
        t = np.asarray(k.t, float)
        on = (t >= self.t_on) & (t < self.t_off)
        return np.where(on, -self.k * (th - self.theta_w) - self.c * np.asarray(k.theta_dot, float), 0.0)


def recording(truth: str, scen: str, corner: str, cache: str | None):
    if truth not in CUSTOM and truth != "wall":
        return R.recording(R.Case(truth, scen, corner), cache=cache)
    path = os.path.join(cache, f"{truth}_{scen}_{corner}_0.pkl") if cache else None
    if path and os.path.exists(path):
        with open(path, "rb") as fh:
            return pickle.load(fh)
    p = load_config().corner(corner)
    if truth == "wall":
        clean = R.recording(R.Case("clean", scen, corner), cache=cache)
        th_w = float(np.interp(9.0, clean.truth["t"], clean.truth["theta"]))
        extra = Wall(p, theta_w=th_w)
    else:
        name, par = CUSTOM[truth]
        extra = injected.make(name, par, p)
    m = CornerModel(p, extra=[extra])
    rec = record(m, R.scenario(m, scen, 0), SensorModel(), seed=17)
    if path:
        os.makedirs(cache, exist_ok=True)
        with open(path + ".tmp", "wb") as fh:
            pickle.dump(rec, fh)
        os.replace(path + ".tmp", path)
    return rec


def measure(rec, corner: str) -> dict:
    g = ~np.asarray(rec.encoder_glitch, bool)       # the generator's inserted samples removed
    rec = dataclasses.replace(rec, encoder_t=rec.encoder_t[g], encoder_theta=rec.encoder_theta[g],
                              encoder_velocity=rec.encoder_velocity[g], encoder_glitch=rec.encoder_glitch[g])
    est, pipe = run_recording(CornerModel(load_config().corner(corner)), rec, PipelineSettings(), log=True)
    reasons = collections.Counter(o for _, o in pipe.encoder_log)
    n = len(rec.encoder_t)
    runs, cur = [0], 0
    for _, o in pipe.encoder_log:
        cur = cur + 1 if o == "rejected:held value" else 0
        runs.append(cur)
    te = np.array([e.t for e in est])
    err = np.array([e.values["phi"] for e in est]) - np.interp(te, rec.truth["t"], rec.truth["phi"])
    ok = np.array([e.valid for e in est], bool) & np.isfinite(err)
    return {"encoder_samples": n, "rejected_share": round(1.0 - reasons.get("used", 0) / max(n, 1), 5),
            "held_share": round(reasons.get("rejected:held value", 0) / max(n, 1), 5),
            "held_run_max": max(runs), "reasons": {k: v for k, v in reasons.items() if k != "used"},
            "held_counts": {k: v for k, v in pipe.counts.items() if "held" in k or "drive's witness" in k},
            "phi_rmse_mrad": round(1e3 * float(np.sqrt(np.mean(err[ok] ** 2))), 2),
            "phi_max_error_mrad": round(1e3 * float(np.max(np.abs(err[ok]))), 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", default=list(DEFAULT), help="truth:scenario:corner")
    ap.add_argument("--cache", default="", help="a directory for the recordings (pickles)")
    a = ap.parse_args(argv)
    out = {}
    for spec in a.cases:
        truth, scen, corner = spec.split(":")
        out[spec] = measure(recording(truth, scen, corner, a.cache or None), corner)
        print(spec, json.dumps(out[spec]), file=sys.stderr, flush=True)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
