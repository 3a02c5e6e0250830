"""``vertex-suspension calibrate``: re-fit the unpublished mount coordinates to the landmarks."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from ...model.params import default_config_path
from .compute import calibrate
from .report import fitted_config_text


def cmd_calibrate(config: str | None = None, out: str | None = None) -> int:
    """Re-fit the mount coordinates to the landmarks; write the configuration to ``out``."""
    src = Path(config) if config else default_config_path()
    raw = yaml.safe_load(src.read_text())
    result = calibrate(raw)
    text = fitted_config_text(src.read_text(), result)
    if out:
        Path(out).write_text(text)
        print(f"wrote {out} (cost {result.cost:.3g})")
    else:
        sys.stdout.write(text)
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    ca = sub.add_parser("calibrate", help="fit the unpublished mount coordinates to the landmarks")
    ca.add_argument("--config")
    ca.add_argument("--out", help="write the fitted configuration here (default: stdout)")
    ca.set_defaults(handler=lambda a: cmd_calibrate(a.config, a.out))
