"""``vertex-suspension landmarks``: each model-side landmark beside the published value."""
from __future__ import annotations

import argparse
import json

from ...model.params import load_config
from .compute import compute
from .report import render


def cmd_landmarks(config: str | None = None, corner: str = "fr", as_json: bool = False) -> int:
    """Print each model-side landmark beside the published value."""
    cp = load_config(config).corner(corner)
    values = compute(cp)
    print(json.dumps(values, indent=2) if as_json else render(values))
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    lm = sub.add_parser("landmarks", help="model-side landmarks beside the published values")
    lm.add_argument("--config", help="configuration YAML (default: bundled config/vertex.yaml)")
    lm.add_argument("--corner", default="fr", choices=("fr", "fl", "rr", "rl"))
    lm.add_argument("--json", action="store_true", help="one JSON object")
    lm.set_defaults(handler=lambda a: cmd_landmarks(a.config, a.corner, a.json))
