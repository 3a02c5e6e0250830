"""``vertex-suspension`` command line: thin argparse shells over typed functions.

Each subcommand lives in the module that implements it, as a typed ``cmd_*(...) -> int``
function that the tests call directly, plus ``add_parser(subparsers)`` that registers its
arguments and sets ``handler`` to a function of the parsed namespace. This module only lists
those modules; adding a command never touches another command's code.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import sys
from typing import Sequence

from .model.params import ConfigError

#: optional command modules, registered when present
OPTIONAL_COMMAND_MODULES = ["vertex_suspension.tools.landmarks.cli", "vertex_suspension.tools.calibration.cli",
                            "vertex_suspension.tools.design.cli", "vertex_suspension.tools.tune.cli",
                            "vertex_suspension.tools.paper.cli",
                            "vertex_suspension.ros.simulate", "vertex_suspension.ros.replay",
                            "vertex_suspension.diagnosis.cli",
                            "vertex_suspension.tools.fleet.cli"]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vertex-suspension",
                                 description="VERTEX suspension model, estimator and diagnosis tools")
    sub = ap.add_subparsers(dest="command", required=True)
    for name in OPTIONAL_COMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and name.startswith(exc.name):
                continue          # that command is not part of this build
            raise
        mod.add_parser(sub)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a == "--workers" or a.startswith("--workers=") for a in argv):
        with contextlib.suppress(ModuleNotFoundError):       # a local Ray starts while the parser loads
            from .tools.fleet.cli import start_early
            start_early(argv)
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args))
    except ConfigError as exc:
        print(f"vertex-suspension: configuration error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
