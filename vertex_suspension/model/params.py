"""Typed, frozen, validated parameters of one VERTEX corner, in SI.

The configuration file (``config/vertex.yaml``) is organised by the dissertation's classes
``Rover``, ``Prismatic_SEA`` and ``Gravity_Offset_Spring`` (Appendix A.1) and uses their names
and units (lbs for weights, in, lbf, lbf/in, lbf s/in, rad). :func:`load_config` converts every
value to SI exactly once, here, and checks it: unknown and missing keys, non-finite values and
physically impossible values are refused with a :class:`ConfigError` that names the key.
Geometric feasibility (mounts that a damper cannot reach, a travel the actuator stroke cannot
produce) needs the kinematics and is checked in :mod:`vertex_suspension.model.kinematics`.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import yaml

from ..interfaces import CORNER_NAMES  # noqa: F401  (re-exported: the corner names)
from . import units as u
from .errors import ConfigError  # noqa: F401  (re-exported)
from .kinematics import check_feasible


# ---------------------------------------------------------------------------------------------
# Parameter objects (SI)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RoverParams:
    """``Rover`` class (Appendix A.1, Table 1), SI. Masses in kg (converted from weights)."""

    name: str
    sprung_mass: float                      #: whole-rover sprung mass [kg]
    sprung_mass_xy: tuple[float, float]     #: sprung CG offset from the swingarm pivot [m]
    unsprung_mass: float                    #: per wheel [kg]
    chassis_size: tuple[float, float]       #: wheel track (width) and wheelbase (length) [m]
    swingarm_length: float                  #: pivot to steering bolt point [m]
    swingarm_dia: float                     #: tube outer diameter [m]
    swingarm_id: float                      #: tube inner diameter [m]
    swingarm_mass: float                    #: [kg]
    swingarm_range: tuple[float, float]     #: kinematic travel [rad]; upper = rubber hard stop
    over_wheel_steering_length: float       #: steering bolt point to wheel centre [m]
    caster_angle: float                     #: steering-axis tilt from vertical at the reference angle [rad]
    caster_reference_angle: float           #: swingarm angle at which caster_angle holds [rad]
    upper_bushing_rate: float               #: hard-stop rubber rate [N/m] at upper_hard_stop_radius
    upper_bushing_damp_pos: float           #: [N s/m]
    upper_bushing_damp_neg: float           #: [N s/m]
    upper_hard_stop_radius: float           #: contact radius of the hard stop from the pivot [m]
    planet_g: float                         #: gravity as a fraction of standard Earth gravity
    wheel_radius: float                     #: [m]
    pivot_friction_radius: float            #: radius at which the friction forces act [m]
    pivot_friction_Fs_pos: float            #: static friction force [N]
    pivot_friction_Fc_pos: float            #: Coulomb friction force [N]
    pivot_friction_vs_pos: float            #: Stribeck velocity [rad/s]
    pivot_friction_sigma_pos: float         #: viscous coefficient [N s/rad] at the radius
    pivot_friction_delta_pos: float         #: Stribeck shape exponent [-]
    pivot_friction_Fs_neg: float
    pivot_friction_Fc_neg: float
    pivot_friction_vs_neg: float
    pivot_friction_sigma_neg: float
    pivot_friction_delta_neg: float
    friction_velocity_scale: float          #: sign regularisation: sgn(v) ~ tanh(v / scale) [rad/s]
    wheels_in_contact: int                  #: n of eq. 2.6
    wheel_moment_margin: float              #: lever-arm factor of eq. 2.6 (1.3 in chapter 2)

    @property
    def g(self) -> float:
        """Gravitational acceleration on this planet [m/s^2]."""
        return self.planet_g * u.G0

    @property
    def total_mass(self) -> float:
        """Gross vehicle mass: sprung plus four wheels and four swingarms [kg]."""
        return self.sprung_mass + 4.0 * (self.unsprung_mass + self.swingarm_mass)

    @property
    def swingarm_inertia_cm(self) -> float:
        """Hollow-cylinder moment of inertia about the tube's centre (eq. 3.5) [kg m^2]."""
        ro, ri = self.swingarm_dia / 2.0, self.swingarm_id / 2.0
        return self.swingarm_mass / 12.0 * (3.0 * (ro**2 + ri**2) + self.swingarm_length**2)


@dataclass(frozen=True)
class SEAParams:
    """``Prismatic_SEA`` class (Appendix A.1, Table 2), SI.

    Frame 0 is the swingarm pivot, x towards the wheel at theta = 0, y up. The lever vectors
    ``pivot_spring_side`` and ``pivot_act_side`` are given at phi = 0 (SEE held at its strap
    length). ``actuator_mounting_point`` is [length down the swingarm, height above its axis].
    """

    name: str
    min_length: float                   #: linear actuator pin-to-pin, fully retracted [m]
    max_length: float                   #: linear actuator pin-to-pin, fully extended [m]
    spring_constant: float              #: SEE spring rate [N/m]
    damping_exp_pos: float              #: SEE damping exponent n (phi_dot > 0) [-]
    damping_exp_neg: float
    damping_coeff_pos: float            #: SEE damping c [N/(m/s)^(n+1)]
    damping_coeff_neg: float
    bushing_rate: float                 #: bushing + retention-strap rate [N/m]
    bushing_damp_pos: float             #: [N s/m]
    bushing_damp_neg: float
    spring_preload: float               #: SEE spring preload deflection [m]
    strap_precompression: float         #: extra compression to fit the retention strap [m]
    uncompressed_length: float          #: SEE eye-to-eye length held by the strap (phi = 0) [m]
    pivot_spring_side: tuple[float, float]
    pivot_act_side: tuple[float, float]
    pivot_mount: tuple[float, float]
    lower_spring_mount_xy: tuple[float, float]
    actuator_mounting_point: tuple[float, float]
    phi_max: float                      #: lever rotation limit (upper bushing) [rad]
    actuator_force_rating: float        #: PA-17 rating, tension and compression [N]
    load_cell_rate: float               #: axial rate of the load cell + its bushings [N/m]

    @property
    def preload_force(self) -> float:
        """Compression the SEE carries before it moves: k (preload + strap) [N]."""
        return self.spring_constant * (self.spring_preload + self.strap_precompression)

    @property
    def stroke(self) -> float:
        return self.max_length - self.min_length


@dataclass(frozen=True)
class GOParams:
    """``Gravity_Offset_Spring`` class (Appendix A.1, Table 3), SI."""

    name: str
    k_upper: float                      #: upper spring rate k_1 [N/m]
    k_lower: float                      #: lower spring rate k_2 [N/m]
    spring_lengths: tuple[float, float]  #: free lengths [upper, lower] [m]
    preload: float                      #: preload deflection [m]
    rate_changeover: float              #: crossover ring distance d_CRs [m]
    chassis_mounting_point: tuple[float, float]
    swingarm_mounting_point: tuple[float, float]
    uncompressed_length: float          #: eye to eye at full extension [m]
    travel: float                       #: damper stroke [m]
    preload_zero_line: float            #: thread length before the preload rings touch (eq. 3.20) [m]
    connector_stickout: float           #: slider stick-out inside the spring (eq. 3.20) [m]
    damping_coeff_pos: float            #: c [N/(m/s)^(n+1)], swingarm moving up
    damping_coeff_neg: float
    damping_exp_pos: float              #: n [-]
    damping_exp_neg: float

    @property
    def k_eq(self) -> float:
        """Series rate of the two springs (eq. 3.13) [N/m]."""
        return series_rate(self.k_upper, self.k_lower)

    @property
    def preload_force(self) -> float:
        """eq. 3.14 [N]."""
        return self.k_eq * self.preload

    @property
    def crossover_deflection(self) -> float:
        """Damper deflection at which the slider meets the crossover rings (eq. 3.20, errata 2):
        :func:`crossover_deflection` of this damper's settings. With the validation settings it
        is 9.3125 in."""
        return float(crossover_deflection(self, self.k_upper, self.k_lower, self.preload, self.rate_changeover))

    @property
    def crossover_force(self) -> float:
        """Force at crossover, k_eq (x_p + x_c) (errata 1) [N]."""
        return self.k_eq * (self.preload + self.crossover_deflection)


def series_rate(k_upper: Any, k_lower: Any) -> Any:
    """Eq. 3.13: the series rate k_eq of the GO damper's two springs [N/m] (floats or arrays)."""
    return 1.0 / (1.0 / k_upper + 1.0 / k_lower)


def _eq_3_20_slider(go: GOParams, k_upper: Any, k_lower: Any, preload: Any) -> tuple[Any, Any]:
    """The terms of eq. 3.20 that do not involve the rings or the crossover: (zero line + upper
    spring length - stick-out + x_p k_eq / k_2, k_eq) [m, N/m]."""
    keq = series_rate(k_upper, k_lower)
    return (go.preload_zero_line + go.spring_lengths[0] - go.connector_stickout
            + preload * keq / k_lower), keq


def crossover_deflection(go: GOParams, k_upper: Any, k_lower: Any, preload: Any, rate_changeover: Any) -> Any:
    """Eq. 3.20 (errata 2) solved for the crossover deflection x_c [m].

    ``zero_line + L_upper - stickout + x_p k_eq / k_2 - x_c k_eq / k_1 - d_CRs = 0``, with the
    fixed lengths of ``go`` (zero line, upper spring length, stick-out) and the settings
    ``k_upper`` (k_1), ``k_lower`` (k_2), ``preload`` (x_p) and ``rate_changeover`` (the ring
    distance d_CRs) as floats or broadcastable arrays, SI. The one home of eq. 3.20:
    :attr:`GOParams.crossover_deflection` and the tools call it.
    """
    s, keq = _eq_3_20_slider(go, k_upper, k_lower, preload)
    return (s - rate_changeover) * k_upper / keq


def rate_changeover_for(go: GOParams, k_upper: Any, k_lower: Any, preload: Any, crossover: Any) -> Any:
    """Eq. 3.20 (errata 2) solved for the crossover ring distance d_CRs [m] that gives the
    crossover deflection ``crossover`` (x_c); the inverse of :func:`crossover_deflection`."""
    s, keq = _eq_3_20_slider(go, k_upper, k_lower, preload)
    return s - crossover * keq / k_upper


@dataclass(frozen=True)
class CornerParams:
    """Everything one corner model needs."""

    rover: RoverParams
    sea: SEAParams
    go: GOParams
    corner: str = "fr"
    load_cell: bool = False     #: the SEE is replaced by a load cell (validation setup)
    load_share: float = 0.25    #: fraction of the sprung mass this corner carries

    @property
    def sprung_share_mass(self) -> float:
        return self.rover.sprung_mass * self.load_share

    def replace(self, **changes: Any) -> "CornerParams":
        """A copy with top-level fields changed (``rover=``, ``load_cell=`` ...)."""
        return dataclasses.replace(self, **changes)

    def with_values(self, **dotted: float) -> "CornerParams":
        """A copy with leaf values changed, e.g. ``with_values(**{"go.k_upper": 3e4})``."""
        groups: dict[str, dict[str, Any]] = {}
        top: dict[str, Any] = {}
        for key, value in dotted.items():
            if "." in key:
                grp, leaf = key.split(".", 1)
                groups.setdefault(grp, {})[leaf] = value
            else:
                top[key] = value
        new = dict(top)
        for grp, leaves in groups.items():
            new[grp] = dataclasses.replace(getattr(self, grp), **leaves)
        return dataclasses.replace(self, **new)


@dataclass(frozen=True)
class VertexConfig:
    """The four corners, sharing one geometry, each with its own fitted sensors."""

    corners: Mapping[str, CornerParams] = field(default_factory=dict)
    source: str = ""

    def corner(self, name: str) -> CornerParams:
        try:
            return self.corners[name]
        except KeyError:
            raise ConfigError(f"unknown corner {name!r}; known: {sorted(self.corners)}") from None


# ---------------------------------------------------------------------------------------------
# Schema: YAML key, field, unit, shape, check
# ---------------------------------------------------------------------------------------------
_UNIT = {
    "lbs": u.LB_MASS, "in": u.IN, "lbf": u.LBF, "lbf/in": u.LBF_PER_IN,
    "lbf*s/in": u.LBF / u.IN, "lbf*s/rad": u.LBF, "rad": 1.0, "rad/s": 1.0, "-": 1.0,
}


def _pos(v: float) -> bool:
    return v > 0.0


def _nonneg(v: float) -> bool:
    return v >= 0.0


def _exponent(v: float) -> bool:
    return -1.0 < v <= 1.0


def _fraction(v: float) -> bool:
    return 0.0 < v <= 10.0


def _any(v: float) -> bool:
    return True


_CHECK_TEXT = {_pos: "must be > 0", _nonneg: "must be >= 0", _exponent: "must lie in (-1, 1]",
               _fraction: "must lie in (0, 10]", _any: ""}


@dataclass(frozen=True)
class _Key:
    yaml: str
    field: str
    unit: str
    shape: int = 0                      # 0 scalar, 2 pair, -1 string, -2 int
    check: Callable[[float], bool] = _any


_ROVER = [
    _Key("name", "name", "-", -1),
    _Key("sprung_mass", "sprung_mass", "lbs", 0, _pos),
    _Key("sprung_mass_xy", "sprung_mass_xy", "in", 2),
    _Key("unsprung_mass", "unsprung_mass", "lbs", 0, _pos),
    _Key("chassis_size", "chassis_size", "in", 2, _pos),
    _Key("swingarm_length", "swingarm_length", "in", 0, _pos),
    _Key("swingarm_dia", "swingarm_dia", "in", 0, _pos),
    _Key("swingarm_ID", "swingarm_id", "in", 0, _nonneg),
    _Key("swingarm_mass", "swingarm_mass", "lbs", 0, _pos),
    _Key("swingarm_range", "swingarm_range", "rad", 2),
    _Key("over_wheel_steering_length", "over_wheel_steering_length", "in", 0, _pos),
    _Key("caster_angle", "caster_angle", "rad"),
    _Key("caster_reference_angle", "caster_reference_angle", "rad"),
    _Key("upper_bushing_rate", "upper_bushing_rate", "lbf/in", 0, _pos),
    _Key("upper_bushing_damp_pos", "upper_bushing_damp_pos", "lbf*s/in", 0, _nonneg),
    _Key("upper_bushing_damp_neg", "upper_bushing_damp_neg", "lbf*s/in", 0, _nonneg),
    _Key("upper_hard_stop_radius", "upper_hard_stop_radius", "in", 0, _pos),
    _Key("planet_g", "planet_g", "-", 0, _fraction),
    _Key("wheel_radius", "wheel_radius", "in", 0, _pos),
    _Key("pivot_friction_radius", "pivot_friction_radius", "in", 0, _pos),
    *[_Key(f"pivot_friction_{p}_{s}", f"pivot_friction_{p}_{s}", un, 0, ck)
      for s in ("pos", "neg")
      for p, un, ck in (("Fs", "lbf", _nonneg), ("Fc", "lbf", _nonneg), ("vs", "rad/s", _pos),
                        ("sigma", "lbf*s/rad", _nonneg), ("delta", "-", _pos))],
    _Key("friction_velocity_scale", "friction_velocity_scale", "rad/s", 0, _pos),
    _Key("wheels_in_contact", "wheels_in_contact", "-", -2),
    _Key("wheel_moment_margin", "wheel_moment_margin", "-", 0, _pos),
]

_SEA = [
    _Key("name", "name", "-", -1),
    _Key("min_length", "min_length", "in", 0, _pos),
    _Key("max_length", "max_length", "in", 0, _pos),
    _Key("spring_constant", "spring_constant", "lbf/in", 0, _pos),
    _Key("damping_coeff_SEA_exp_pos", "damping_exp_pos", "-", 0, _exponent),
    _Key("damping_coeff_SEA_exp_neg", "damping_exp_neg", "-", 0, _exponent),
    _Key("damping_coefficient_SEA_pos", "damping_coeff_pos", "lbf*s/in", 0, _nonneg),
    _Key("damping_coefficient_SEA_neg", "damping_coeff_neg", "lbf*s/in", 0, _nonneg),
    _Key("SEA_bushing_rate", "bushing_rate", "lbf/in", 0, _pos),
    _Key("SEA_bushing_damp_pos", "bushing_damp_pos", "lbf*s/in", 0, _nonneg),
    _Key("SEA_bushing_damp_neg", "bushing_damp_neg", "lbf*s/in", 0, _nonneg),
    _Key("spring_preload", "spring_preload", "in", 0, _nonneg),
    _Key("strap_precompression", "strap_precompression", "in", 0, _nonneg),
    _Key("uncompressed_length", "uncompressed_length", "in", 0, _pos),
    _Key("pivot_springSide", "pivot_spring_side", "in", 2),
    _Key("pivot_actSide", "pivot_act_side", "in", 2),
    _Key("pivot_mount", "pivot_mount", "in", 2),
    _Key("lower_spring_mount_xy", "lower_spring_mount_xy", "in", 2),
    _Key("actuator_mounting_point", "actuator_mounting_point", "in", 2),
    _Key("phi_max", "phi_max", "rad", 0, _pos),
    _Key("actuator_force_rating", "actuator_force_rating", "lbf", 0, _pos),
    _Key("load_cell_rate", "load_cell_rate", "lbf/in", 0, _pos),
]

_GO = [
    _Key("name", "name", "-", -1),
    _Key("spring_constants", "k_upper,k_lower", "lbf/in", 2, _pos),
    _Key("spring_lengths", "spring_lengths", "in", 2, _pos),
    _Key("preload", "preload", "in", 0, _nonneg),
    _Key("rate_changeover", "rate_changeover", "in", 0, _nonneg),
    _Key("chassis_mounting_point", "chassis_mounting_point", "in", 2),
    _Key("swingarm_mounting_point", "swingarm_mounting_point", "in", 2),
    _Key("uncompressed_length", "uncompressed_length", "in", 0, _pos),
    _Key("travel", "travel", "in", 0, _pos),
    _Key("preload_zero_line", "preload_zero_line", "in", 0, _nonneg),
    _Key("connector_stickout", "connector_stickout", "in", 0, _nonneg),
    _Key("GO_damping_coefficient_pos", "damping_coeff_pos", "lbf*s/in", 0, _nonneg),
    _Key("GO_damping_coefficient_neg", "damping_coeff_neg", "lbf*s/in", 0, _nonneg),
    _Key("GO_damping_exponent_pos", "damping_exp_pos", "-", 0, _exponent),
    _Key("GO_damping_exponent_neg", "damping_exp_neg", "-", 0, _exponent),
]

_SECTIONS = {"Rover": _ROVER, "Prismatic_SEA": _SEA, "Gravity_Offset_Spring": _GO}
_CORNER_KEYS = {"load_cell", "load_share"}


def _finite(section: str, key: str, raw: Any) -> float:
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise ConfigError(f"{section}.{key}: expected a number, got {raw!r}")
    value = float(raw)
    if not math.isfinite(value):
        raise ConfigError(f"{section}.{key}: value {raw!r} is not finite")
    return value


def _convert_section(section: str, raw: Mapping[str, Any]) -> dict[str, Any]:
    schema = _SECTIONS[section]
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{section}: expected a mapping of keys, got {type(raw).__name__}")
    known = {k.yaml for k in schema}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ConfigError(f"{section}: unknown key(s) {', '.join(unknown)}")
    missing = [k.yaml for k in schema if k.yaml not in raw]
    if missing:
        raise ConfigError(f"{section}: missing key(s) {', '.join(missing)}")
    out: dict[str, Any] = {}
    for key in schema:
        value = raw[key.yaml]
        if key.shape == -1:
            out[key.field] = str(value)
            continue
        if key.shape == -2:
            n = _finite(section, key.yaml, value)
            if n != int(n) or not 1 <= n <= 4:
                raise ConfigError(f"{section}.{key.yaml}: must be a whole number from 1 to 4")
            out[key.field] = int(n)
            continue
        factor = _UNIT[key.unit]
        if key.shape == 2:
            if not isinstance(value, (list, tuple)) or len(value) != 2:
                raise ConfigError(f"{section}.{key.yaml}: expected a list of two numbers")
            pair = tuple(_finite(section, key.yaml, v) for v in value)
            for v in pair:
                if not key.check(v):
                    raise ConfigError(f"{section}.{key.yaml}: {v!r} {_CHECK_TEXT[key.check]}")
            si = (pair[0] * factor, pair[1] * factor)
            if "," in key.field:
                a, b = key.field.split(",")
                out[a], out[b] = si
            else:
                out[key.field] = si
        else:
            v = _finite(section, key.yaml, value)
            if not key.check(v):
                raise ConfigError(f"{section}.{key.yaml}: {v!r} {_CHECK_TEXT[key.check]}")
            out[key.field] = v * factor
    return out


def _nonlinear_damping(section: str, fields: dict[str, Any], pairs: list[tuple[str, str, str]]) -> None:
    """Re-convert exponent-dependent damping coefficients (errata 10)."""
    for coeff, exp, _yaml_key in pairs:
        c_imp = fields[coeff] / (u.LBF / u.IN)
        fields[coeff] = u.damping_coeff_to_si(c_imp, fields[exp])


def _build(raw: Mapping[str, Any]) -> tuple[RoverParams, SEAParams, GOParams]:
    rover_f = _convert_section("Rover", raw["Rover"])
    sea_f = _convert_section("Prismatic_SEA", raw["Prismatic_SEA"])
    go_f = _convert_section("Gravity_Offset_Spring", raw["Gravity_Offset_Spring"])
    _nonlinear_damping("Prismatic_SEA", sea_f, [
        ("damping_coeff_pos", "damping_exp_pos", "damping_coefficient_SEA_pos"),
        ("damping_coeff_neg", "damping_exp_neg", "damping_coefficient_SEA_neg")])
    _nonlinear_damping("Gravity_Offset_Spring", go_f, [
        ("damping_coeff_pos", "damping_exp_pos", "GO_damping_coefficient_pos"),
        ("damping_coeff_neg", "damping_exp_neg", "GO_damping_coefficient_neg")])
    rover, sea, go = RoverParams(**rover_f), SEAParams(**sea_f), GOParams(**go_f)
    _check_consistency(rover, sea, go)
    return rover, sea, go


def _check_consistency(rover: RoverParams, sea: SEAParams, go: GOParams) -> None:
    lo, hi = rover.swingarm_range
    if not lo < hi:
        raise ConfigError("Rover.swingarm_range: minimum must be below maximum")
    if rover.swingarm_id >= rover.swingarm_dia:
        raise ConfigError("Rover.swingarm_ID: must be smaller than swingarm_dia")
    if sea.min_length >= sea.max_length:
        raise ConfigError("Prismatic_SEA.min_length: must be shorter than max_length")
    if go.crossover_deflection <= 0.0:
        raise ConfigError(
            "Gravity_Offset_Spring.rate_changeover: crossover rings set so far down that the "
            f"crossover deflection is {go.crossover_deflection / u.IN:.3f} in (must be > 0)")
    if sum(go.spring_lengths) < go.travel:
        raise ConfigError("Gravity_Offset_Spring.spring_lengths: springs shorter than the travel")
    if go.uncompressed_length <= go.travel:
        raise ConfigError("Gravity_Offset_Spring.uncompressed_length: must exceed the travel")


def parse_config(raw: Mapping[str, Any], source: str = "<mapping>", check_geometry: bool = True) -> VertexConfig:
    """Build and validate a :class:`VertexConfig` from an already-parsed YAML mapping.

    ``check_geometry=False`` skips the kinematic feasibility checks (used while calibrating).
    """
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{source}: the top level must be a mapping")
    allowed = set(_SECTIONS) | {"Corners"}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise ConfigError(f"{source}: unknown section(s) {', '.join(unknown)}")
    missing = [s for s in (*_SECTIONS, "Corners") if s not in raw]
    if missing:
        raise ConfigError(f"{source}: missing section(s) {', '.join(missing)}")
    rover, sea, go = _build(raw)
    corners_raw = raw["Corners"]
    if not isinstance(corners_raw, Mapping) or not corners_raw:
        raise ConfigError("Corners: expected a mapping of corner names (fr, fl, rr, rl)")
    corners: dict[str, CornerParams] = {}
    for name, spec in corners_raw.items():
        if name not in CORNER_NAMES:
            raise ConfigError(f"Corners: unknown corner {name!r}; known: {', '.join(CORNER_NAMES)}")
        spec = spec or {}
        if not isinstance(spec, Mapping):
            raise ConfigError(f"Corners.{name}: expected a mapping")
        bad = sorted(set(spec) - _CORNER_KEYS)
        if bad:
            raise ConfigError(f"Corners.{name}: unknown key(s) {', '.join(bad)}")
        load_cell = spec.get("load_cell", False)
        if not isinstance(load_cell, bool):
            raise ConfigError(f"Corners.{name}.load_cell: expected true or false")
        share = _finite(f"Corners.{name}", "load_share", spec.get("load_share", 0.25))
        if not 0.0 < share < 1.0:
            raise ConfigError(f"Corners.{name}.load_share: {share} must lie in (0, 1)")
        corners[name] = CornerParams(rover=rover, sea=sea, go=go, corner=name,
                                     load_cell=load_cell, load_share=share)
    cfg = VertexConfig(corners=corners, source=source)
    if check_geometry:
        for cp in corners.values():
            check_feasible(cp)
    return cfg


def default_config_path() -> Path:
    """The bundled ``config/vertex.yaml`` (source tree or ament share directory)."""
    here = Path(__file__).resolve().parent.parent   # the package directory
    candidates = [here.parent / "config" / "vertex.yaml"]
    try:  # installed with colcon: share/vertex_suspension/config
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory("vertex_suspension")) / "config" / "vertex.yaml")
    except Exception:  # noqa: BLE001 - ament index absent or package not installed
        pass
    candidates.append(here / "data" / "vertex.yaml")
    for c in candidates:
        if c.is_file():
            return c
    raise ConfigError("cannot find the bundled config/vertex.yaml; pass --config PATH")


def load_config(path: str | Path | None = None) -> VertexConfig:
    """Load and validate a configuration file (default: the bundled ``config/vertex.yaml``)."""
    p = Path(path) if path is not None else default_config_path()
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read configuration {p}: {exc}") from exc
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from exc
    return parse_config(raw, source=str(p))

