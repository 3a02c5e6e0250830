"""``vertex-suspension diagnose | identify | blindtest``."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from ..model.params import ConfigError, load_config


def _plugins(specs: Sequence[str]) -> list[type]:
    from ..model.plugins import PluginError, fit_parameters, load_class
    out = []
    for s in specs:
        try:
            cls = load_class(s)
            fit_parameters(cls)
        except PluginError as exc:
            raise ConfigError(str(exc)) from None
        out.append(cls)
    return out


def _effects(text: str | None) -> list[str] | None:
    if not text:
        return None
    from .candidates import CANDIDATES
    names = [x.strip() for x in text.split(",") if x.strip()]
    bad = [n for n in names if n not in CANDIDATES]
    if bad:
        raise ConfigError(f"--effects: unknown effect(s) {', '.join(bad)}; known: {', '.join(CANDIDATES)}")
    return names


def _load(paths: Sequence[str], corner: str):
    from .data import load
    missing = [p for p in paths if not Path(p).exists()]
    if missing:
        raise ConfigError(f"no such bag: {', '.join(missing)}")
    return load(paths, corner)


def cmd_diagnose(bags: Sequence[str], holdout: Sequence[str], out: str, config: str | None = None,
                 effects: str | None = None, plugins: Sequence[str] = (), corner: str = "fr",
                 progress: bool = True, sweep_holdout: float = 1.0 / 3.0) -> int:
    from . import report
    from .data import hold_out_sweep_tail
    from .engine import diagnose
    if not 0.0 <= sweep_holdout < 1.0:
        raise ConfigError(f"--sweep-holdout must lie in [0, 1), got {sweep_holdout}")
    p = load_config(config).corner(corner)
    plug = _plugins(plugins)
    names = _effects(effects)
    train, hold = _load(bags, corner), _load(holdout, corner)
    train, hold, note = hold_out_sweep_tail(train, hold, sweep_holdout)
    if note:
        print(f"note: {note}", file=sys.stderr)
    print(f"training: {train.describe()}; held-out: {hold.describe()}", file=sys.stderr)
    d = diagnose(p, train, hold, effects=names, plugins=plug, progress=progress)
    if note:
        d.design.insert(0, note)
    rep = report.write(d, out)
    print(f"{rep['verdict_text']} (held-out gap reduction {100 * rep['final']['holdout_reduction']:.1f} %); "
          f"wrote {Path(out) / 'report.md'} in {d.timing['total_s']:.0f} s")
    return 0


def cmd_identify(bags: Sequence[str], out: str, holdout: Sequence[str] = (), config: str | None = None,
                 effects: str | None = None, corner: str = "fr", progress: bool = True) -> int:
    from .engine import diagnose
    from .identify import split, write_config
    p = load_config(config).corner(corner)
    data = _load(bags, corner)
    if holdout:
        from .data import hold_out_sweep_tail
        train, hold, note = hold_out_sweep_tail(data, _load(holdout, corner))
        if note:
            print(f"note: {note}", file=sys.stderr)
    else:
        train, hold = split(data)
    d = diagnose(p, train, hold, effects=_effects(effects), progress=progress)
    path, notes = write_config(d, out, config)
    print(f"selected: {', '.join(d.selected) or 'none (no significant gap)'}; wrote {path}")
    for n in notes:
        print(f"note: {n}")
    return 0


def parse_levels(levels: str) -> tuple[float, float]:
    """``--levels LO,HI``: the range the blind test draws effect magnitudes from."""
    try:
        lo, hi = (float(x) for x in levels.split(","))
    except ValueError:
        raise ConfigError(f"--levels must be two numbers LO,HI (got {levels!r})") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi <= 1.0 and lo >= -3.0):
        raise ConfigError(f"--levels {levels}: need -3 <= LO <= HI <= 1")
    return lo, hi


def cmd_blindtest(trials: int, seed: int, out: str, config: str | None = None, small: bool = False,
                  progress: bool = True, levels: str = "0,1", combos: int = 1, inject: str | None = None) -> int:
    from . import blindtest
    from . import generate as G
    lo, hi = parse_levels(levels)
    known = blindtest.all_effects()
    pool = [x.strip() for x in inject.split(",") if x.strip()] if inject else known
    bad = [x for x in pool if x not in known]
    if bad:
        raise ConfigError(f"--inject: unknown effect(s) {', '.join(bad)}; known: {', '.join(known)}")
    if not 1 <= combos <= min(3, len(pool)):
        raise ConfigError(f"--combos must lie in 1..{min(3, len(pool))}, got {combos}")
    p = load_config(config).corner("fr")
    tr, ho = (G.SMALL_TRAIN, G.SMALL_HOLDOUT) if small else (G.TRAIN, G.HOLDOUT)
    res = blindtest.run(p, trials, seed, out, train=tr, hold=ho, progress=progress, levels=(lo, hi),
                        combos=combos, inject=pool)
    keys = ("trials", "top1_accuracy", "median_holdout_reduction", "false_alarm_rate", "verdict_counts",
            "recall", "precision", "where_accuracy")
    print(json.dumps({k: res[k] for k in keys}))
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    dg = sub.add_parser("diagnose", help="sim-to-real gap: where, which effect, how far")
    dg.add_argument("bags", nargs="+", help="training bags (rosbag2 directories)")
    dg.add_argument("--holdout", nargs="+", required=True, help="held-out bags")
    dg.add_argument("--out", required=True, help="output directory (report.md, report.json, plots)")
    dg.add_argument("--config", help="configuration YAML (default: bundled config/vertex.yaml)")
    dg.add_argument("--effects", help="comma-separated candidate effects (default: the whole library)")
    dg.add_argument("--plugin", action="append", default=[], metavar="module:Class",
                    help="a candidate effect of your own (see docs/diagnosis.md)")
    dg.add_argument("--corner", default="fr", choices=("fr", "fl", "rr", "rl"))
    dg.add_argument("--sweep-holdout", type=float, default=1.0 / 3.0, metavar="SHARE",
                    help="when the held-out bags hold no sweep, hold out this last share of each training "
                         "sweep (default 1/3; 0: do not, and the report says quasi-static effects are not scored)")
    dg.add_argument("--no-progress", action="store_true")
    dg.set_defaults(handler=lambda a: cmd_diagnose(a.bags, a.holdout, a.out, a.config, a.effects, a.plugin,
                                                   a.corner, not a.no_progress, a.sweep_holdout))
    idf = sub.add_parser("identify", help="write the as-built configuration the diagnosis finds")
    idf.add_argument("bags", nargs="+")
    idf.add_argument("--out", required=True, help="configuration YAML to write")
    idf.add_argument("--holdout", nargs="*", default=[], help="held-out bags (default: split the data)")
    idf.add_argument("--config")
    idf.add_argument("--effects")
    idf.add_argument("--corner", default="fr", choices=("fr", "fl", "rr", "rl"))
    idf.add_argument("--no-progress", action="store_true")
    idf.set_defaults(handler=lambda a: cmd_identify(a.bags, a.out, a.holdout, a.config, a.effects, a.corner,
                                                    not a.no_progress))
    bt = sub.add_parser("blindtest", help="hidden effects on SYNTHETIC data: confusion, accuracy, false alarms")
    bt.add_argument("--trials", type=int, default=20)
    bt.add_argument("--seed", type=int, default=0)
    bt.add_argument("--out", required=True)
    bt.add_argument("--config")
    bt.add_argument("--small", action="store_true", help="shorter recordings (the CI's)")
    bt.add_argument("--levels", default="0,1", metavar="LO,HI",
                    help="magnitude levels drawn (0..1: the blind test's range; below 0: weaker, 10**level "
                         "of its lower end, to probe detectability)")
    bt.add_argument("--combos", type=int, default=1, metavar="K",
                    help="effects injected together in each effect trial (default 1)")
    bt.add_argument("--inject", metavar="NAME,...", help="the effects drawn from (default: all)")
    bt.add_argument("--no-progress", action="store_true")
    bt.set_defaults(handler=lambda a: cmd_blindtest(a.trials, a.seed, a.out, a.config, a.small, not a.no_progress,
                                                    a.levels, a.combos, a.inject))
