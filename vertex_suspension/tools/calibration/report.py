"""The written result of ``vertex-suspension calibrate``: the configuration file with the fitted
coordinates put in, its comments and layout kept."""
from __future__ import annotations

from ...model.yamledit import update_values
from .compute import FREE, CalibrationResult


def fitted_config_text(source_text: str, result: CalibrationResult) -> str:
    """``source_text`` (a configuration YAML) with the fitted mounts, the SEE strap length and the
    actuator range of ``result``."""
    values: dict[str, dict[str, object]] = {}
    for sec, key, _ in FREE:
        values.setdefault(sec, {})[key] = result.raw[sec][key]
    for key in ("uncompressed_length", "min_length", "max_length"):
        values["Prismatic_SEA"][key] = result.raw["Prismatic_SEA"][key]
    return update_values(source_text, values)
