"""``--workers N`` / ``--ray ADDRESS`` on ``replay``, ``blindtest``, ``design``, and
``--manifest FILE`` on ``diagnose`` / ``identify``.

The commands' own modules keep their parsers and handlers; this module adds the fleet flags to
the registered subparsers and wraps their handlers: without a fleet flag the command's own
handler runs, exactly as before (in-process, serial; ``replay`` of several bags merged in
log-time order).
"""
from __future__ import annotations

import argparse
import atexit
import contextlib
from typing import Any, Callable, Sequence

from ...model.params import ConfigError

ENGINE_COMMANDS = ("replay", "blindtest", "design", "diagnose", "identify")


def _engine_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("fleet (Ray)")
    x = g.add_mutually_exclusive_group()
    x.add_argument("--workers", type=int, metavar="N",
                   help="run the independent tasks on a local Ray with N workers (summary.json under --out)")
    x.add_argument("--ray", metavar="ADDRESS",
                   help="run the tasks on a running Ray cluster (ray start --head; 'auto' for the local one)")


#: what the workers of a command's tasks import as they start (before they take work)
PRELOAD = {"replay": ("vertex_suspension.tools.fleet.jobs", "vertex_suspension.ros.replay"),
           "blindtest": ("vertex_suspension.tools.fleet.jobs", "vertex_suspension.diagnosis.blindtest"),
           "design": ("vertex_suspension.tools.fleet.jobs", "vertex_suspension.tools.design.compute"),
           "diagnose": ("vertex_suspension.tools.fleet.compare", "vertex_suspension.diagnosis.engine"),
           "identify": ("vertex_suspension.tools.fleet.compare", "vertex_suspension.diagnosis.engine")}


def _task_count(a: argparse.Namespace) -> int | None:
    """The number of tasks when the arguments give it (a local Ray starts no more workers)."""
    if a.command == "replay":
        return len(a.bags) or None
    if a.command == "blindtest":
        return a.trials if a.trials and a.trials > 0 else None
    return None


#: a local Ray started by :func:`start_early` for this command line, until its command takes it
_EARLY: dict[str, Any] = {}


def _option_int(argv: list[str], name: str) -> int | None:
    for i, tok in enumerate(argv):
        val = tok[len(name) + 1:] if tok.startswith(name + "=") else (
            argv[i + 1] if tok == name and i + 1 < len(argv) else None)
        if val is not None:
            try:
                return int(val)
            except ValueError:
                return None
    return None


def _bags_named(argv: list[str]) -> int:
    """How many words of the command line are bags (a rosbag2 folder, or its storage file)."""
    from pathlib import Path
    n = 0
    for tok in argv[1:]:
        if tok.startswith("-"):
            continue
        p = Path(tok)
        with contextlib.suppress(OSError):
            if (p / "metadata.yaml").is_file() or (p.suffix in (".mcap", ".db3") and p.is_file()):
                n += 1
    return n


def start_early(argv: Sequence[str]) -> None:
    """Start the local Ray of a ``COMMAND ... --workers N`` command line in the background, before
    the command-line parser loads the commands' modules: Ray's start (seconds) then overlaps
    that loading and the command's own preparation. The command's handler takes the session
    (:func:`_executor`); a command line that does not reach it (a parse error, ``--help``)
    stops the session at exit. Anything unusual (no such command, ``--ray``, a Ray already
    running in this process) starts nothing here: the command then starts its engine itself."""
    argv = list(argv)
    if not argv or argv[0] not in ENGINE_COMMANDS or _EARLY or any(t in ("-h", "--help") for t in argv):
        return
    workers = _option_int(argv, "--workers")
    if workers is None or workers < 1 or any(t == "--ray" or t.startswith("--ray=") for t in argv):
        return
    if argv[0] in ("diagnose", "identify") and not any(t.startswith("--manifest") for t in argv):
        return
    tasks = {"replay": lambda: _bags_named(argv) or None,
             "blindtest": lambda: _option_int(argv, "--trials")}.get(argv[0], lambda: None)()
    try:
        import ray
        if ray.is_initialized():
            return
        from .runner import RayExecutor
        ex = RayExecutor(workers=workers, tasks=tasks, preload=PRELOAD.get(argv[0], ()), background=True)
    except Exception:  # noqa: BLE001 - the command starts (and reports) its engine itself
        return
    _EARLY.update(executor=ex, command=argv[0], workers=workers)
    atexit.register(_discard_early)


def _discard_early() -> None:
    ex = _EARLY.pop("executor", None)
    _EARLY.clear()
    if ex is not None:
        with contextlib.suppress(Exception):
            ex.close()


def _executor(a: argparse.Namespace):
    """The engine: the session :func:`start_early` started for this command line, else a new one
    (a local Ray starts in the background while the command reads its inputs)."""
    from .runner import FleetError, make_executor
    early = _EARLY.get("executor")
    if early is not None:
        if _EARLY.get("command") == a.command and _EARLY.get("workers") == a.workers and not a.ray:
            _EARLY.clear()
            return early
        _discard_early()
    try:
        return make_executor(a.workers, a.ray, tasks=_task_count(a), preload=PRELOAD.get(a.command, ()),
                             background=True)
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
