"""The fleet manifest: rovers, each with its training and held-out bags and its corners.

```yaml
config: config/vertex.yaml          # optional: the configuration of every rover (default: bundled)
rovers:
  - name: rover_a                   # unique; names the output folder
    config: rover_a.yaml            # optional, this rover's configuration
    corners: [fr]                   # corners to diagnose (fr, fl, rr, rl)
    train: [bags/sweep, bags/impulse_00, bags/impulse_01]
    holdout: [bags/impulse_04]      # optional: without it the training data is split
```

Relative paths are relative to the manifest's folder. Every problem (unknown key, missing bag,
unknown corner, a name used twice) is a :class:`~vertex_suspension.model.params.ConfigError`
that names the rover and the key. A configuration file's content is checked by the rover's own
tasks: a bad one fails those tasks, reported in the fleet summary, and not the other rovers'.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import yaml

from ...model.params import ConfigError

CORNERS = ("fr", "fl", "rr", "rl")
ROVER_KEYS = {"name", "config", "corners", "train", "holdout"}
TOP_KEYS = {"config", "rovers"}
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class Rover:
    name: str
    config: str | None
    corners: tuple[str, ...]
    train: tuple[str, ...]
    holdout: tuple[str, ...]


@dataclass(frozen=True)
class Manifest:
    path: str
    rovers: tuple[Rover, ...]

    def entries(self) -> list[tuple[Rover, str]]:
        """(rover, corner), one per task."""
        return [(r, c) for r in self.rovers for c in r.corners]


def _paths(base: Path, where: str, v, required: bool) -> tuple[str, ...]:
    if v is None:
        if required:
            raise ConfigError(f"{where}: missing (a list of bag folders)")
        return ()
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
        raise ConfigError(f"{where}: expected a list of bag folders, got {v!r}")
    if required and not v:
        raise ConfigError(f"{where}: empty")
    out = [str((base / x).resolve()) if not Path(x).is_absolute() else x for x in v]
    missing = [x for x, o in zip(v, out) if not Path(o).exists()]
    if missing:
        raise ConfigError(f"{where}: no such bag: {', '.join(missing)}")
    return tuple(out)


def load(path: str | Path) -> Manifest:
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"manifest {path}: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"manifest {path}: not YAML ({exc})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"manifest {path}: expected a mapping with 'rovers'")
    extra = set(raw) - TOP_KEYS
    if extra:
        raise ConfigError(f"manifest {path}: unknown key(s) {', '.join(sorted(map(str, extra)))}; "
                          "known: config, rovers")
    base = path.resolve().parent
    default_cfg = raw.get("config")
    if default_cfg is not None:
        default_cfg = _config(base, f"manifest {path}: config", default_cfg)
    rovers = raw.get("rovers")
    if not isinstance(rovers, list) or not rovers:
        raise ConfigError(f"manifest {path}: 'rovers' must be a non-empty list")
    out, seen = [], set()
    for i, r in enumerate(rovers):
        if not isinstance(r, dict):
            raise ConfigError(f"manifest {path}: rovers[{i}]: expected a mapping, got {r!r}")
        name = r.get("name")
        where = f"manifest {path}: rover {name!r}" if name else f"manifest {path}: rovers[{i}]"
        if not isinstance(name, str) or not NAME.match(name):
            raise ConfigError(f"{where}: 'name' must be letters, digits, '_', '-' or '.' (got {name!r})")
        if name in seen:
            raise ConfigError(f"{where}: the name is used twice")
        seen.add(name)
        extra = set(r) - ROVER_KEYS
        if extra:
            raise ConfigError(f"{where}: unknown key(s) {', '.join(sorted(map(str, extra)))}; "
                              f"known: {', '.join(sorted(ROVER_KEYS))}")
        corners = r.get("corners", ["fr"])
        if isinstance(corners, str):
            corners = [corners]
        if not isinstance(corners, list) or not corners or any(c not in CORNERS for c in corners):
            raise ConfigError(f"{where}: corners: expected a list of {', '.join(CORNERS)}, got {corners!r}")
        if len(set(corners)) != len(corners):
            raise ConfigError(f"{where}: corners: a corner is listed twice")
        cfg = _config(base, f"{where}: config", r["config"]) if r.get("config") is not None else default_cfg
        out.append(Rover(name, cfg, tuple(corners), _paths(base, f"{where}: train", r.get("train"), True),
                         _paths(base, f"{where}: holdout", r.get("holdout"), False)))
    return Manifest(str(path.resolve()), tuple(out))


def _config(base: Path, where: str, v) -> str:
    """The configuration file must exist; its content is checked by the rover's tasks, so a
    configuration error fails that rover's tasks (reported) and not the whole fleet."""
    if not isinstance(v, str) or not v:
        raise ConfigError(f"{where}: expected a file name, got {v!r}")
    p = (base / v).resolve() if not Path(v).is_absolute() else Path(v)
    if not p.exists():
        raise ConfigError(f"{where}: no such file {v}")
    return str(p)
