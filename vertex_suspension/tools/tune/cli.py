"""``vertex-suspension tune``: the command line of the chapter 4.1.4 settings optimiser."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Sequence

from ...model.params import ConfigError, load_config
from .compute import CRITERIA, GREEN, optimise
from .report import write_outputs


def cmd_tune(config: str | None = None, adjust: Sequence[str] = ("preload", "crossover", "k_upper", "k_lower"),
             springs: Sequence[float] | None = None, out: str = "out/tune", corner: str = "fr",
             quiet: bool = False) -> int:
    """Optimise the listed GO settings against the chapter 4.1.4 criteria; write tune.json."""
    p = load_config(config).corner(corner)
    res = optimise(p, adjust, springs)
    doc = write_outputs(p, res, Path(out))
    if not quiet:
        rec = ", ".join(f"{k} {v:g} {GREEN[k][2]}" for k, v in res.recommended.items())
        print(f"tune: {', '.join(res.adjust)} -> {rec}"
              + f" ({res.evaluated} candidates, {res.seconds:.1f} s)")
        for k in CRITERIA:
            print(f"  {k:26s} {doc['criteria_before'][k]!s:>12} -> {doc['criteria_after'][k]!s:>12}")
        print(f"  all criteria met: {doc['all_criteria_met']}")
        print(f"wrote {Path(out) / 'tune.json'}")
    return 0


def _names(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _rates(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        return [float(t) for t in _names(text)]
    except ValueError:
        raise ConfigError(f"--springs: expected comma-separated rates in lbf/in, got {text!r}") from None


def add_parser(sub: argparse._SubParsersAction) -> None:
    ap = sub.add_parser("tune", help="chapter 4.1.4 settings optimiser (GO preload, crossover rings, rates)")
    ap.add_argument("--config", help="configuration YAML (default: bundled config/vertex.yaml)")
    ap.add_argument("--adjust", required=True, help=f"comma-separated green-list settings: {','.join(GREEN)}")
    ap.add_argument("--springs", help="restrict the adjusted rates to these springs on the shelf [lbf/in]")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--corner", default="fr", choices=("fr", "fl", "rr", "rl"))
    ap.set_defaults(handler=lambda a: cmd_tune(a.config, _names(a.adjust), _rates(a.springs), a.out, a.corner))
