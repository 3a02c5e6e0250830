"""``vertex-suspension`` command line: thin argparse shells over typed functions.

Each subcommand lives in the module that implements it, as a typed ``cmd_*(...) -> int``
function that the tests call directly, plus ``add_parser(subparsers)`` that registers its
arguments and sets ``handler`` to a function of the parsed namespace. This module only lists
those modules; adding a command never touches another command's code.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path
from typing import Sequence

from .model.params import ConfigError, load_config

#: optional command modules, registered when present
OPTIONAL_COMMAND_MODULES = ["vertex_suspension.tools.design", "vertex_suspension.tools.tune",
                            "vertex_suspension.ros.simulate", "vertex_suspension.ros.replay",
                            "vertex_suspension.diagnosis.cli"]


def cmd_landmarks(config: str | None = None, corner: str = "fr", as_json: bool = False) -> int:
    """Print each model-side landmark beside the published value."""
    from .tools import landmarks

    cp = load_config(config).corner(corner)
    values = landmarks.compute(cp)
    print(json.dumps(values, indent=2) if as_json else landmarks.render(values))
    return 0


def cmd_calibrate(config: str | None = None, out: str | None = None) -> int:
    """Re-fit the mount coordinates to the landmarks; write the configuration to ``out``."""
    import yaml

    from .model.yamledit import update_values
    from .tools.calibration import FREE, calibrate
    from .model.params import default_config_path

    src = Path(config) if config else default_config_path()
    raw = yaml.safe_load(src.read_text())
    result = calibrate(raw)
    values: dict[str, dict[str, object]] = {}
    for sec, key, _ in FREE:
        values.setdefault(sec, {})[key] = result.raw[sec][key]
    for key in ("uncompressed_length", "min_length", "max_length"):
        values["Prismatic_SEA"][key] = result.raw["Prismatic_SEA"][key]
    text = update_values(src.read_text(), values)
    if out:
        Path(out).write_text(text)
        print(f"wrote {out} (cost {result.cost:.3g})")
    else:
        sys.stdout.write(text)
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    lm = sub.add_parser("landmarks", help="model-side landmarks beside the published values")
    lm.add_argument("--config", help="configuration YAML (default: bundled config/vertex.yaml)")
    lm.add_argument("--corner", default="fr", choices=("fr", "fl", "rr", "rl"))
    lm.add_argument("--json", action="store_true", help="one JSON object")
    lm.set_defaults(handler=lambda a: cmd_landmarks(a.config, a.corner, a.json))
    ca = sub.add_parser("calibrate", help="fit the unpublished mount coordinates to the landmarks")
    ca.add_argument("--config")
    ca.add_argument("--out", help="write the fitted configuration here (default: stdout)")
    ca.set_defaults(handler=lambda a: cmd_calibrate(a.config, a.out))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vertex-suspension",
                                 description="VERTEX suspension model, estimator and diagnosis tools")
    sub = ap.add_subparsers(dest="command", required=True)
    add_parser(sub)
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
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args))
    except ConfigError as exc:
        print(f"vertex-suspension: configuration error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
