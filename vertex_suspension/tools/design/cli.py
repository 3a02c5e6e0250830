"""``vertex-suspension design``: the command line of the chapter 2.3.5 component search."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Sequence

import numpy as np

from ...model.params import load_config
from .compute import WHEEL_MOMENTS, DesignSpace, as_built_lever_space, search, summary
from .report import write_outputs


def _parse_weights(text: str | None) -> list[float] | None:
    if not text:
        return None
    if ":" in text:
        a, b, s = (float(x) for x in text.split(":"))
        return [float(x) for x in np.arange(a, b + 1e-9, s)]
    return [float(x) for x in text.split(",")]


def cmd_design(config: str | None = None, out: str = "out/design", corner: str = "fr",
               wheel_moment: str = "conservative", weights: Sequence[float] | None = None,
               grid: str = "full", quiet: bool = False) -> int:
    """Run the chapter 2.3.5 search and write design.json, design.csv, design.md and the figure."""
    p = load_config(config).corner(corner)
    space = DesignSpace.small() if grid == "small" else DesignSpace()
    res = search(p, space, weights, wheel_moment)
    springs_only = search(p, as_built_lever_space(space), weights, wheel_moment)
    doc = summary(p, res, springs_only)
    write_outputs(doc, Path(out))
    if not quiet:
        print(f"design: {res.counts['geometries_ok']} of {res.counts['geometries']} lever placements pass the "
              f"geometric checks; springs {res.counts['springs_ok']}; {res.seconds:.1f} s "
              f"(wheel moment: {wheel_moment})")
        for k, w in enumerate(doc["weights_lbf"]):
            s, d = doc["single_rate"][k], doc["dual_rate"][k]
            fmt = lambda c: "none stable" if c is None else f"{c['peak_moment_in_lbf']:.0f}"  # noqa: E731
            print(f"  {w:6.0f} lbf  single {fmt(s):>12}  dual {fmt(d):>12}")
        print(f"wrote {Path(out) / 'design.json'}")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    ap = sub.add_parser("design", help="chapter 2.3.5 component search (mounts and parallel spring)")
    ap.add_argument("--config", help="configuration YAML (default: bundled config/vertex.yaml)")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--corner", default="fr", choices=("fr", "fl", "rr", "rl"))
    ap.add_argument("--wheel-moment", default="conservative", choices=WHEEL_MOMENTS,
                    help="stability criterion: eq. 2.6 (conservative, the chapter's) or the exact "
                         "moment of the weight (kinematic)")
    ap.add_argument("--weights", help="total weights [lbf]: 'a:b:step' or 'w1,w2,...' (default 1800:3600:100)")
    ap.add_argument("--grid", default="full", choices=("full", "small"), help="grid resolution")
    ap.set_defaults(handler=lambda a: cmd_design(a.config, a.out, a.corner, a.wheel_moment,
                                                 _parse_weights(a.weights), a.grid))
