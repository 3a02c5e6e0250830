"""Start-up of the margins on the bundled (SYNTHETIC) bags.

``startup_valid_s``: over the bundled impulse bags and the four corners, the worst time from
the first frame until the corner's actuator margin is valid (and stays valid for the next
second); ``startup_coverage``: the share of those first-valid-second samples whose actuator
force lies within 2 sigma of the truth; ``fr_offset_coverage_last_s``: the load-cell corner's
offset within 2 sigma in the last second of each bag (the worst bag). The node's default
parameters unless ``--rest-prior`` (``rest_prior_s``, 0: off) or ``--honest`` (monitor and
consider term on) say otherwise; the figure in ``BENCHMARKS`` is with the defaults.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from vertex_suspension.model.params import CORNER_NAMES  # noqa: E402
from vertex_suspension.ros import node_params  # noqa: E402
from vertex_suspension.ros.replay import run_replay  # noqa: E402

BAGS = [ROOT / "bags" / f"impulse_0{i}" for i in range(8)]


def measure(params: dict, bags=BAGS) -> dict:
    worst, covs, off = 0.0, [], []
    for bag in bags:
        res = run_replay([str(bag)], params, progress=False)
        for c in CORNER_NAMES:
            st, _, _, ok = res.outputs["margins"].column(f"{c}/actuator_margin")
            t = (st - st[0]) * 1e-9
            stay = np.array([ok[i:i + 100].all() for i in range(ok.size)])
            first = float(t[np.argmax(stay)]) if stay.any() else float("inf")
            worst = max(worst, first)
            fs, fv, fsg, fok = res.outputs["forces"].column(f"{c}/actuator_force")
            ts, tv, _, _ = res.truth["forces"].column(f"{c}/actuator_force")
            if stay.any() and ts.size:
                i0 = int(np.argmax(stay))
                sel = slice(i0, i0 + 100)
                tru = np.interp(fs[sel], ts, tv)
                covs.append(float(np.mean(np.abs(fv[sel] - tru) <= 2.0 * fsg[sel])))
        os_, ov, osg, _ = res.outputs["estimates"].column("fr/actuator_offset")
        ts, tv, _, _ = res.truth["estimates"].column("fr/actuator_offset")
        last = os_ >= os_[-1] - 10**9
        off.append(float(np.mean(np.abs(ov[last] - np.interp(os_[last], ts, tv)) <= 2.0 * osg[last])))
    return {"startup_valid_s": worst, "startup_coverage": float(min(covs)) if covs else float("nan"),
            "fr_offset_coverage_last_s": float(min(off))}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--honest", action="store_true", help="model_monitor and consider_parameters on")
    ap.add_argument("--rest-prior", type=float, default=None, help="rest_prior_s [s] (default: the node's)")
    a = ap.parse_args()
    p = node_params.defaults()
    if a.honest:
        p.update(model_monitor=True, consider_parameters=True)
    if a.rest_prior is not None:
        p["rest_prior_s"] = a.rest_prior
    print(json.dumps(measure(p)))
    return 0


BENCHMARKS = {"startup_valid_s": lambda: measure(node_params.defaults())["startup_valid_s"]}

if __name__ == "__main__":
    sys.exit(main())
