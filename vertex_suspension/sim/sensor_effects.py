"""Sensor and timing errors put into the SYNTHETIC recording (the sensor path), not into the
physics: the simulated rover moves exactly as without them, only what its logger writes is off.

Each error is applied by :func:`vertex_suspension.sim.synthetic.record` through the fields of
:class:`~vertex_suspension.sim.synthetic.SensorModel` - a mechanism of its own, independent of
the diagnosis candidates that look for it:

===================  ===================================================  =====================================
effect               injected (the recording)                              candidate (the diagnosis)
===================  ===================================================  =====================================
encoder_offset       encoder zero off: the logged angle (and each spurious  angle map theta_true = theta_meas - o
                     sample) is shifted before the 13-bit quantisation
encoder_scale        encoder gain off: logged angle (1 + s) theta, then     angle map theta_true = theta_meas / (1+s)
                     quantised; the velocity channel likewise
load_cell_offset     an offset added to every 100 Hz load-cell sample       offset on the block-mean force
load_cell_scale      a gain error on every load-cell sample                 gain on the modelled block-mean force
load_cell_drift      an offset growing linearly with the recording's time   offset rate on the block times
time_skew            the load-cell samples stamped ``delay`` late: the      the force taken at the angle the
                     logged value at t is the member force at t - delay      encoder had ``delay`` earlier,
                     (interpolated from the 100 Hz truth)                   theta - delay theta_dot (first order)
actuator_scale       the drive reports (1 + s) x its (lagged) length, then   gain on the modelled drive length in
                     the power-cycle offset and the resolution              the drive channel
actuator_offset      a persistent zero error added to the drive's length    none: not identifiable (below)
                     (on top of the offset new at each power cycle)
===================  ===================================================  =====================================

The drive's length is read in the sweeps only (the drive channel, docs/diagnosis.md section
4), with the offset that is new at each power cycle and the drive's lag profiled out per
sweep. A persistent offset of the drive (``actuator_offset``) is therefore not identifiable:
it adds to the power-cycle offset of every recording and is profiled away with it; it can be
injected (to show that), but it is not a candidate and not drawn by the blind test
(``NOT_IDENTIFIABLE``). Everything is SI.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Mapping, Sequence

import numpy as np

from ..model import units as u
from ..model.params import ConfigError
from .synthetic import SensorModel

#: effect -> {parameter: default}, SI (rad, fraction, N, N/s, s)
SENSOR_EFFECTS: dict[str, dict[str, float]] = {
    "encoder_offset": {"offset": float(np.radians(0.5))},
    "encoder_scale": {"scale": 0.02},
    "load_cell_offset": {"offset": 8.0 * u.LBF},
    "load_cell_scale": {"scale": 0.04},
    "load_cell_drift": {"rate": 0.15 * u.LBF},
    "time_skew": {"delay": 0.25},
    "actuator_scale": {"scale": 0.01},
    "actuator_offset": {"offset": 0.005},
}
#: injectable, but not identifiable from the data the diagnosis reads (see above): neither a
#: candidate nor drawn by the blind test
NOT_IDENTIFIABLE = frozenset({"actuator_offset"})
#: the SensorModel field each effect's parameter sets
_FIELD = {"encoder_offset": "encoder_offset", "encoder_scale": "encoder_scale",
          "load_cell_offset": "load_cell_offset", "load_cell_scale": "load_cell_scale",
          "load_cell_drift": "load_cell_drift", "time_skew": "load_cell_delay",
          "actuator_scale": "actuator_scale", "actuator_offset": "actuator_offset_error"}
MAGNITUDE_NULLS: dict[str, dict[str, float]] = {n: {k: 0.0 for k in d} for n, d in SENSOR_EFFECTS.items()}


def is_sensor_effect(name: str) -> bool:
    return name in SENSOR_EFFECTS


def sensor_model(effects: Sequence[tuple[str, Mapping[str, float]]], base: SensorModel | None = None) -> SensorModel:
    """``base`` (default: the nominal sensors) with the sensor errors of ``effects`` (other effects are ignored)."""
    base = SensorModel() if base is None else base
    fields: dict[str, float] = {}
    for name, params in effects:
        if name not in SENSOR_EFFECTS:
            continue
        unknown = set(params) - set(SENSOR_EFFECTS[name])
        if unknown:
            raise ConfigError(f"sensor effect {name}: unknown parameter(s) {', '.join(sorted(unknown))}; "
                              f"known: {', '.join(SENSOR_EFFECTS[name])}")
        value = float({**SENSOR_EFFECTS[name], **dict(params)}[next(iter(SENSOR_EFFECTS[name]))])
        if not np.isfinite(value):
            raise ConfigError(f"sensor effect {name}: parameter must be finite")
        fields[_FIELD[name]] = fields.get(_FIELD[name], 0.0) + value
    return replace(base, **fields) if fields else base


def draw(name: str, rng: np.random.Generator, level: float) -> dict[str, float]:
    """Random size of sensor error ``name`` at magnitude ``level`` (0: the lower end of the
    blind test's range, 1: the largest; below 0: 10**level of the lower end)."""
    s = min(max(float(level), 0.0), 1.0)
    sgn = float(rng.choice([-1.0, 1.0]))
    lo_hi = {"encoder_offset": (np.radians(0.3), np.radians(1.2)), "encoder_scale": (0.015, 0.05),
             "load_cell_offset": (4.0 * u.LBF, 15.0 * u.LBF), "load_cell_scale": (0.02, 0.08),
             "load_cell_drift": (0.08 * u.LBF, 0.3 * u.LBF), "time_skew": (0.15, 0.5),
             "actuator_scale": (0.003, 0.02), "actuator_offset": (0.002, 0.01)}
    if name not in lo_hi:
        raise KeyError(name)
    a, b = lo_hi[name]
    v = sgn * (a + (b - a) * s)
    if level < 0:
        v *= 10.0 ** float(level)
    return {next(iter(SENSOR_EFFECTS[name])): float(v)}
