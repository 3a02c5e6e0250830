"""``--workers N`` / ``--ray ADDRESS`` on ``replay``, ``blindtest``, ``design``, and
``--manifest FILE`` on ``diagnose`` / ``identify``.

The commands' own modules keep their parsers and handlers; this module adds the fleet flags to
the registered subparsers and wraps their handlers: without a fleet flag the command's own
handler runs, exactly as before (in-process, serial; ``replay`` of several bags merged in
log-time order).
"""
from __future__ import annotations

import argparse
from typing import Any, Callable

from ...model.params import ConfigError

ENGINE_COMMANDS = ("replay", "blindtest", "design", "diagnose", "identify")


def _engine_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("fleet (Ray)")
    x = g.add_mutually_exclusive_group()
    x.add_argument("--workers", type=int, metavar="N",
                   help="run the independent tasks on a local Ray with N workers (summary.json under --out)")
    x.add_argument("--ray", metavar="ADDRESS",
                   help="run the tasks on a running Ray cluster (ray start --head; 'auto' for the local one)")


def _executor(a: argparse.Namespace):
    from .runner import FleetError, make_executor
    try:
        return make_executor(a.workers, a.ray)
    except FleetError as exc:
        raise ConfigError(str(exc)) from None


def _run(a: argparse.Namespace, fn: Callable[[Any], int]) -> int:
    from .runner import FleetError
    ex = _executor(a)
    try:
        return fn(ex)
    except FleetError as exc:
        raise ConfigError(str(exc)) from None
    finally:
        ex.close()


def _fleet(a: argparse.Namespace) -> bool:
    return a.workers is not None or bool(a.ray)


def _replay(old):
    def handler(a):
        if not _fleet(a):
            return old(a)
        from .jobs import cmd_replay_fleet
        return _run(a, lambda ex: cmd_replay_fleet(a.bags, a.out, a.params, ex, not a.no_progress,
                                                   not a.no_plots, not a.no_csv))
    return handler


def _blindtest(old):
    def handler(a):
        if not _fleet(a):
            return old(a)
        import json

        from ...diagnosis import generate as G
        from ...model.params import load_config
        from ...diagnosis.cli import parse_levels
        from .jobs import blindtest_fleet
        levels = parse_levels(a.levels)
        p = load_config(a.config).corner("fr")
        tr, ho = (G.SMALL_TRAIN, G.SMALL_HOLDOUT) if a.small else (G.TRAIN, G.HOLDOUT)

        def go(ex):
            inject = [x.strip() for x in (getattr(a, "inject", None) or "").split(",") if x.strip()] or None
            res = blindtest_fleet(p, a.trials, a.seed, a.out, ex, train=tr, hold=ho, levels=levels,
                                  progress=not a.no_progress, combos=getattr(a, "combos", 1), inject=inject)
            keys = ("trials", "top1_accuracy", "median_holdout_reduction", "false_alarm_rate")
            print(json.dumps({k: res[k] for k in keys}))
            return 0 if not res["fleet"]["failed"] else 1
        return _run(a, go)
    return handler


def _design(old):
    def handler(a):
        if not _fleet(a):
            return old(a)
        from ..design.cli import _parse_weights
        from .jobs import cmd_design_fleet
        return _run(a, lambda ex: cmd_design_fleet(a.config, a.out, a.corner, a.wheel_moment,
                                                   _parse_weights(a.weights), a.grid, ex))
    return handler


def _manifest(old, parser: argparse.ArgumentParser, command: str, holdout_required: bool):
    def handler(a):
        if a.manifest is None:
            if _fleet(a):
                parser.error("--workers/--ray need --manifest (one diagnosis is one task)")
            if not a.bags:
                parser.error("the following arguments are required: bags (or --manifest)")
            if holdout_required and not a.holdout:
                parser.error("the following arguments are required: --holdout (or --manifest)")
            return old(a)
        if a.bags or a.holdout:
            parser.error("--manifest lists the bags: give no bags or --holdout with it")
        if getattr(a, "plugin", None):
            parser.error("--plugin is not available with --manifest")
        if a.config or a.corner != "fr":
            parser.error("--manifest gives each rover's configuration and corners: no --config/--corner with it")
        from .compare import cmd_manifest_fleet
        return _run(a, lambda ex: cmd_manifest_fleet(a.manifest, a.out, ex, a.effects, not a.no_progress,
                                                     command))
    return handler


def _relax(parser: argparse.ArgumentParser) -> None:
    """Bags and --holdout become optional in the parser (checked by the handler instead)."""
    for act in parser._actions:
        if act.dest == "bags":
            act.nargs = "*"
        elif act.dest == "holdout":
            act.required = False


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add the fleet flags to the commands registered before this module."""
    wrap = {"replay": _replay, "blindtest": _blindtest, "design": _design}
    for name, p in sub.choices.items():
        if name not in ENGINE_COMMANDS:
            continue
        _engine_flags(p)
        old = p.get_default("handler")
        if name in wrap:
            p.set_defaults(handler=wrap[name](old))
        else:
            p.add_argument("--manifest", metavar="FILE",
                           help="fleet manifest (YAML: rovers, each with its training and held-out bags and "
                                "corners; README 'Fleet'): --out is then a folder with one report and as-built "
                                "configuration per rover and corner and fleet_report.md")
            _relax(p)
            p.set_defaults(handler=_manifest(old, p, name, holdout_required=(name == "diagnose")))
