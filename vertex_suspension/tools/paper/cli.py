"""``vertex-suspension paper --out DIR``: the dissertation's results beside the model's."""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import yaml

from ...model.params import ConfigError, default_config_path, load_config
from . import compute as P
from . import crossval as CV
from . import report as R


def cmd_paper(config: str | None = None, out: str = "out/paper", reduced: bool = False, cv: bool = True,
              quiet: bool = False) -> int:
    """Compute every row, the cross-validation, and write paper.json, report.md and the figures."""
    src = Path(config) if config else default_config_path()
    cfg = load_config(src)
    settings = P.PaperSettings.reduced() if reduced else P.PaperSettings()
    say = (lambda m: None) if quiet else (lambda m: print(f"paper: {m}", file=sys.stderr))
    rows, extra = P.fidelity_rows(cfg, settings, say)
    cv_doc = None
    if cv:
        try:
            raw = yaml.safe_load(src.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise ConfigError(f"cannot read {src}: {exc}") from exc
        cv_doc = CV.cross_validate(raw, max_nfev=60 if reduced else 400,
                                   groups=CV.GROUPS, preloads=CV.PRELOADS_IN[:1] if reduced else CV.PRELOADS_IN,
                                   progress=say)
    doc = R.document(rows, extra, cv_doc, dataclasses.asdict(settings) | {"reduced": reduced},
                     src.name)
    R.write_outputs(doc, extra, Path(out))
    if not quiet:
        oos = doc["out_of_sample_within_tolerance"]
        print(f"paper: {oos['count']} of {oos['of']} out-of-sample results within tolerance "
              f"({oos['band_only']} more inside the band); wrote {Path(out) / 'paper.json'}")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    ap = sub.add_parser("paper", help="the dissertation's quantitative results beside the model's (in/out of sample)")
    ap.add_argument("--config", help="configuration YAML (default: bundled config/vertex.yaml)")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--reduced", action="store_true",
                    help="coarser grids (every row kept; for tests and quick looks)")
    ap.add_argument("--no-cv", action="store_true", help="skip the cross-validated calibration")
    ap.set_defaults(handler=lambda a: cmd_paper(a.config, a.out, a.reduced, not a.no_cv))
