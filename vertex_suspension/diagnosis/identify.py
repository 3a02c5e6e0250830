"""``identify``: the as-built configuration the diagnosis found, written as a commented YAML
(the bundled file's comments and layout kept, ``_yamledit.update_values``) that the estimator
loads like any other configuration.

Mapping of the selected candidates to configuration keys:

* geometry -> ``Rover.swingarm_length``, ``Rover.over_wheel_steering_length``
* mass -> ``Corners.<corner>.load_share``
* compliance -> ``Prismatic_SEA.SEA_bushing_rate`` (and ``load_cell_rate``)
* spring -> ``Gravity_Offset_Spring.spring_constants``, ``preload``, ``rate_changeover``
* friction -> ``Rover.pivot_friction_Fc_*`` and ``_Fs_*`` (the extra Coulomb level added)
* damping -> ``GO_damping_coefficient_*`` / ``GO_damping_exponent_*`` (one power law per
  direction matching the nominal plus the candidate at the reference velocity)

Stiction (per-run holding torques), backlash (a dead zone) and angle-dependent damping have no
configuration key; they are listed in the summary and left out of the file.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..model import units as u
from ..model.yamledit import update_values
from ..model.params import default_config_path, load_config
from .data import Dataset, ImpulseRun
from .engine import Diagnosis

NOT_IN_CONFIG = {"stiction": "per-run static holding torque (stiction) has no configuration key",
                 "backlash": "the member dead zone (backlash) has no configuration key",
                 "damping_angle": "angle-dependent damping has no configuration key"}


def split(ds: Dataset) -> tuple[Dataset, Dataset]:
    """Training and held-out halves of one dataset: each sweep cut in time at its middle,
    impulse runs alternately (a single run serves both)."""
    tr, ho = Dataset(), Dataset()
    for s in ds.sweeps:
        mid = s.t[0] + 0.5 * (s.t[-1] - s.t[0])
        for part, m in ((tr, s.t < mid), (ho, s.t >= mid)):
            part.sweeps.append(s.part(m, s.name + ("/1" if part is tr else "/2")))
    for i, r in enumerate(ds.impulses):
        (tr if i % 2 == 0 else ho).impulses.append(r)
    if ds.impulses and not ho.impulses:
        ho.impulses.append(ds.impulses[0])
    return tr, ho


def as_built_values(d: Diagnosis, raw: dict) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """YAML values {section: {key: value}} in the configuration's units, and notes."""
    values: dict[str, dict[str, Any]] = {}
    notes: list[str] = []
    if d.final is None:
        return values, ["no significant gap: the configuration is unchanged"]
    vals = d.final.train.problem.candidate_values(d.final.train.x)
    p = d.params
    r = p.rover
    rov, sea, go = raw["Rover"], raw["Prismatic_SEA"], raw["Gravity_Offset_Spring"]
    for name, v in vals.items():
        eff = d.lib[name].effect
        if name not in d.selected:            # dropped within 2 sigma: at its null
            continue
        if d.lib[name].sensor:
            val = ", ".join(f"{k} = {x:.4g} {d.lib[name].units.get(k, '')}".rstrip() for k, x in v.items())
            notes.append(f"{name} ({val}): a sensor or timing error, not a model parameter - "
                         "recalibrate the sensor or its time stamps; the configuration is not changed for it")
        elif name.startswith("plugin:"):
            notes.append(f"{name}: a plugin effect has no configuration key")
        elif eff in NOT_IN_CONFIG:
            notes.append(NOT_IN_CONFIG[eff])
        elif eff == "geometry":
            values.setdefault("Rover", {})["swingarm_length"] = float(rov["swingarm_length"] * v["f_swingarm"])
            values["Rover"]["over_wheel_steering_length"] = float(rov["over_wheel_steering_length"] * v["f_over_wheel"])
        elif eff == "mass":
            share = float(np.clip(p.load_share + v["delta_share"], 0.01, 0.99))
            spec = dict(raw["Corners"].get(p.corner) or {})
            spec["load_share"] = round(share, 6)
            flow = "{" + ", ".join(f"{k}: {str(x).lower() if isinstance(x, bool) else x}" for k, x in spec.items()) + "}"
            values.setdefault("Corners", {})[p.corner] = flow
        elif eff == "compliance":
            values.setdefault("Prismatic_SEA", {})["SEA_bushing_rate"] = float(sea["SEA_bushing_rate"] * v["rate_factor"])
            values["Prismatic_SEA"]["load_cell_rate"] = float(sea["load_cell_rate"] * v["rate_factor"])
        elif eff == "spring":
            k1, k2 = go["spring_constants"]
            values.setdefault("Gravity_Offset_Spring", {})["spring_constants"] = [float(k1 * v["f_upper"]), float(k2 * v["f_lower"])]
            values["Gravity_Offset_Spring"]["preload"] = float(go["preload"] + v["d_preload"] / u.IN)
            values["Gravity_Offset_Spring"]["rate_changeover"] = float(go["rate_changeover"] + v["d_rings"] / u.IN)
        elif eff == "friction":
            for side, key in (("pos", "torque_up"), ("neg", "torque_down")):
                add = v[key] / r.pivot_friction_radius / u.LBF
                fc = max(float(rov[f"pivot_friction_Fc_{side}"]) + add, 0.0)
                fs = max(float(rov[f"pivot_friction_Fs_{side}"]) + add, fc)
                values.setdefault("Rover", {})[f"pivot_friction_Fc_{side}"] = fc
                values["Rover"][f"pivot_friction_Fs_{side}"] = fs
        elif eff == "damping":
            n = float(v["exponent"])
            vref = d.lib[name].cls.v_ref
            for side, key in (("pos", "c_up"), ("neg", "c_down")):
                c_nom = p.go.damping_coeff_pos if side == "pos" else p.go.damping_coeff_neg
                n_nom = p.go.damping_exp_pos if side == "pos" else p.go.damping_exp_neg
                f_ref = c_nom * vref ** (n_nom + 1) + v[key] * vref          # total force at v_ref [N]
                c_si = max(f_ref, 0.0) / vref ** (n + 1)
                values.setdefault("Gravity_Offset_Spring", {})[f"GO_damping_coefficient_{side}"] = float(
                    u.damping_coeff_from_si(c_si, n))
                values["Gravity_Offset_Spring"][f"GO_damping_exponent_{side}"] = n
    return values, notes


def write_config(d: Diagnosis, out: str | Path, config: str | Path | None = None) -> tuple[Path, list[str]]:
    src = Path(config) if config else default_config_path()
    text = src.read_text()
    raw = yaml.safe_load(text)
    values, notes = as_built_values(d, raw)
    new = update_values(text, values)
    header = ("# As-built configuration identified by `vertex-suspension identify`"
              + (" from SYNTHETIC data" if d.ev_train.data.synthetic else "") + ".\n"
              + "".join(f"# note: {n}\n" for n in notes)
              + "# selected effects: " + (", ".join(d.selected) or "none (no significant gap)") + "\n")
    out = Path(out)
    out.write_text(header + new)
    load_config(out)          # refuse to leave a file the estimator cannot load
    return out, notes
