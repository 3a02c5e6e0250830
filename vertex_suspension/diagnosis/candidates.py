"""Candidate unmodelled effects: force elements of the physics core with parameters and bounds.

Every candidate follows the plugin contract (:mod:`vertex_suspension.model.plugins`): a
:class:`~vertex_suspension.model.elements.ForceElement` subclass built as ``Class(corner_params,
**params)``, with a class attribute ``parameters = {name: (null, lower, upper)}`` where
``null`` is the value at which the effect vanishes exactly. Parameters may be floats or numpy
arrays that broadcast with the snapshot (the diagnosis evaluates many parameter sets in one
call). Optional class attributes: ``units`` (for the report), ``event_parameters`` (one value
per impulse run, fitted on held-out data too, like the excitation), ``needs_onset`` (the
constructor then also receives ``onset``, the run's impulse start [s]), ``description`` and
``effect`` (the effect class it stands for).

Each candidate is deliberately the *simple engineering form* of its effect (a Coulomb level,
a length factor, a linear rate, a power-law damper ...); the injected effects in
:mod:`.injected` use other mechanisms, so finding them is not circular.
"""
from __future__ import annotations

from types import SimpleNamespace
from typing import Any, Mapping

import numpy as np

from ..model.elements import ForceElement, Snapshot, dual_rate_energy, dual_rate_force, see_member_energy, see_member_force
from ..model.loads import member_zero, moved_wheel_gravity, nominal_wheel0, sprung_mass_terms, wheel_mass_terms
from ..model.params import CornerParams
from .memory import LuGreStiction

Array = np.ndarray


class Candidate(ForceElement):
    """Base class of the built-in candidates (plugins only need ForceElement)."""

    parameters: Mapping[str, tuple[float, float, float]] = {}
    event_parameters: Mapping[str, tuple[float, float, float]] = {}
    units: Mapping[str, str] = {}
    needs_onset = False
    effect = ""
    description = ""

    def __init__(self, p: CornerParams, **params: Any):
        unknown = set(params) - set(self.parameters) - set(self.event_parameters) - {"onset"}
        if unknown:
            raise TypeError(f"{type(self).__name__}: unknown parameter(s) {sorted(unknown)}")
        self.p = p
        for name, (null, _, _) in {**self.parameters, **self.event_parameters}.items():
            setattr(self, name, params.get(name, null))


class WheelPointElement(Candidate):
    """Shared machinery: the wheel centre sits at ``self.wheel0()`` instead of the modelled
    point. Weight moment, potential and the mass matrix all follow the moved wheel."""

    def wheel0(self) -> tuple[Array, Array]:
        raise NotImplementedError

    def _w(self, theta: Array) -> tuple[Array, Array, Array, Array]:
        w0 = self.wheel0()
        n0 = nominal_wheel0(self.p)
        c, s = np.cos(theta), np.sin(theta)
        return (w0[0] * c - w0[1] * s, w0[0] * s + w0[1] * c, n0[0] * c - n0[1] * s, n0[0] * s + n0[1] * c)

    def generalized_force(self, k: Snapshot) -> Array:
        return moved_wheel_gravity(self.p, *self._w(k.theta))[0]

    def potential(self, k: Snapshot) -> Array:
        return moved_wheel_gravity(self.p, *self._w(k.theta))[1]

    def mass_correction(self, theta: Array) -> tuple[Array, Array]:
        m1, dm1 = wheel_mass_terms(self.p, theta, self.wheel0())
        m0, dm0 = wheel_mass_terms(self.p, theta, nominal_wheel0(self.p))
        return m1 - m0, dm1 - dm0


class MomentArmGeometry(WheelPointElement):
    """Moment-arm / over-wheel geometry error: factors on the swingarm and over-wheel lengths
    (chapter 4's own parametrisation, 34.5 -> 32.09 in and 28 -> 25.98 in, L14), caster kept.
    The weight moment and the inertia follow the moved wheel centre."""

    name = "cand_geometry"
    effect = "geometry"
    description = "moment arm: factors on the swingarm and over-wheel lengths"
    parameters = {"f_swingarm": (1.0, 0.85, 1.15), "f_over_wheel": (1.0, 0.85, 1.15)}
    units = {"f_swingarm": "-", "f_over_wheel": "-"}
    plausible = {"f_swingarm": (0.9, 1.1), "f_over_wheel": (0.9, 1.1)}

    def wheel0(self) -> tuple[Array, Array]:
        r = self.p.rover
        k0 = r.caster_angle - r.caster_reference_angle
        lsw = r.swingarm_length * np.asarray(self.f_swingarm, float)
        low = r.over_wheel_steering_length * np.asarray(self.f_over_wheel, float)
        return lsw + low * np.sin(k0), -low * np.cos(k0)


class SprungLoadShare(Candidate):
    """Sprung load-share / mass offset: the corner carries ``delta_share`` more of the sprung
    mass (weight moment and inertia of the vertically moving quarter)."""

    name = "cand_mass"
    effect = "mass"
    description = "sprung load share offset (fraction of the whole sprung mass)"
    parameters = {"delta_share": (0.0, -0.08, 0.08)}
    units = {"delta_share": "-"}

    def _dm(self) -> Array:
        return np.asarray(self.delta_share, float) * self.p.rover.sprung_mass

    def generalized_force(self, k: Snapshot) -> Array:
        return self.p.rover.g * self._dm() * k.wheel_x

    def potential(self, k: Snapshot) -> Array:
        return self.p.rover.g * self._dm() * (self.p.rover.wheel_radius - k.wheel_y)

    def mass_correction(self, theta: Array) -> tuple[Array, Array]:
        return sprung_mass_terms(self.p, theta, self._dm())


class DirectionalFriction(Candidate):
    """Direction-dependent pivot friction (hysteresis): extra Coulomb torque for each swingarm
    direction, sign regularised as in the nominal Stribeck law (tanh(w / scale))."""

    name = "cand_friction"
    effect = "friction"
    description = "extra Coulomb pivot friction torque, one level per direction"
    parameters = {"torque_up": (0.0, -9.0, 400.0), "torque_down": (0.0, -9.0, 400.0)}
    units = {"torque_up": "N m", "torque_down": "N m"}
    plausible = {"torque_up": (-9.0, 300.0), "torque_down": (-9.0, 300.0)}

    def generalized_force(self, k: Snapshot) -> Array:
        w = k.theta_dot
        eps = self.p.rover.friction_velocity_scale
        level = np.where(w > 0.0, self.torque_up, self.torque_down)
        return -level * np.tanh(w / eps)


class StictionHold(Candidate):
    """Stiction: a static-friction (Stribeck) peak that acts only at low speed - no Coulomb
    level - and, as the settling offset, a static torque that held the swingarm away from its
    equilibrium before each impulse (one value per run), released by the impulse."""

    name = "cand_stiction"
    effect = "stiction"
    description = "low-speed static-friction peak + holding torque before each impulse"
    parameters = {"peak": (0.0, 0.0, 600.0), "velocity": (0.01, 0.001, 0.1)}   #: up to the sweep's block speeds
    event_parameters = {"hold": (0.0, -600.0, 600.0)}
    units = {"peak": "N m", "velocity": "rad/s", "hold": "N m"}
    shape_parameters = ("velocity",)
    plausible = {"peak": (0.0, 500.0)}
    needs_onset = True
    release = 0.02      #: s, the hold fades over this time after the impulse starts

    def __init__(self, p: CornerParams, **params: Any):
        super().__init__(p, **params)
        self.onset = params.get("onset", np.inf)

    def generalized_force(self, k: Snapshot) -> Array:
        w = k.theta_dot
        eps = self.p.rover.friction_velocity_scale
        peak = -np.asarray(self.peak, float) * np.tanh(w / eps) * np.exp(-(w / np.asarray(self.velocity, float)) ** 2)
        x = np.clip((np.asarray(k.t, float) - self.onset) / self.release, 0.0, 1.0)
        return peak + np.asarray(self.hold, float) * (1.0 - x)


def _member_law(p: CornerParams, delta: Array, rate_factor: Any = 1.0) -> Array:
    """Nominal member law (compression positive) with the bushing/strap rate scaled."""
    if p.load_cell:
        return p.sea.load_cell_rate * rate_factor * delta
    sea = SimpleNamespace(preload_force=p.sea.preload_force, spring_constant=p.sea.spring_constant,
                          bushing_rate=p.sea.bushing_rate * np.asarray(rate_factor, float))
    return see_member_force(delta, sea)


def _member_energy(p: CornerParams, delta: Array, rate_factor: Any = 1.0) -> Array:
    if p.load_cell:
        return 0.5 * p.sea.load_cell_rate * rate_factor * delta**2
    sea = SimpleNamespace(preload_force=p.sea.preload_force, spring_constant=p.sea.spring_constant,
                          bushing_rate=p.sea.bushing_rate * np.asarray(rate_factor, float))
    return see_member_energy(delta, sea)


class BushingCompliance(Candidate):
    """Bushing and strap compliance: a linear rate factor on the strap/bushing side of the SEE
    (and on the load cell's bushings when one is fitted)."""

    name = "cand_compliance"
    rough = True          #: the rate enters nonlinearly through the dynamics: grid starts too
    effect = "compliance"
    description = "factor on the bushing + strap (or load-cell bushing) rate"
    parameters = {"rate_factor": (1.0, 0.2, 5.0)}
    units = {"rate_factor": "-"}
    plausible = {"rate_factor": (0.3, 3.0)}

    def member_force(self, k: Snapshot) -> Array:
        return _member_law(self.p, k.see_delta, self.rate_factor)

    def generalized_force(self, k: Snapshot) -> Array:
        return -(self.member_force(k) - _member_law(self.p, k.see_delta)) * k.delta_theta

    def potential(self, k: Snapshot) -> Array:
        return _member_energy(self.p, k.see_delta, self.rate_factor) - _member_energy(self.p, k.see_delta)

    def forces(self, k: Snapshot) -> Mapping[str, Array]:
        return {"member_force": self.member_force(k)}


class MemberDeadband(Candidate):
    """Backlash / deadband: a dead zone of ``width`` in the member's deflection around its
    zero-force point (the force law is shifted out by half the width on each side)."""

    name = "cand_backlash"
    rough = True          #: many local minima: the fit uses more starts
    effect = "backlash"
    description = "dead zone in the SEA member deflection at its zero-force point"
    parameters = {"width": (0.0, 0.0, 0.02)}
    #: where the member sits inside the dead zone when a run rests in it (the rest pose is
    #: not determined by the angle there), as a fraction of the half width, per run
    event_parameters = {"centre": (0.0, -1.0, 1.0)}
    units = {"width": "m", "centre": "-"}
    shape_parameters = ("centre",)
    plausible = {"width": (0.0, 0.01)}

    def __init__(self, p: CornerParams, **params: Any):
        super().__init__(p, **params)
        from ..model.elements import SEEDamping
        self._damping = SEEDamping(p)

    def _shifted(self, k: Snapshot) -> tuple[Array, Array, float]:
        """Deflection relative to the (shifted) zone, the half width, the zero-force point."""
        h = 0.5 * np.asarray(self.width, float)
        return k.see_delta - np.asarray(self.centre, float) * h, h, member_zero(self.p)

    def _inside(self, k: Snapshot) -> Array:
        x, h, z0 = self._shifted(k)
        return (x <= z0 + h) & (x >= z0 - h)

    def member_force(self, k: Snapshot) -> Array:
        x, h, z0 = self._shifted(k)
        return np.where(x > z0 + h, _member_law(self.p, x - h),
                        np.where(x < z0 - h, _member_law(self.p, x + h), 0.0))

    def generalized_force(self, k: Snapshot) -> Array:
        # inside the dead zone the member carries nothing: neither its spring nor its damping
        spring = -(self.member_force(k) - _member_law(self.p, k.see_delta)) * k.delta_theta
        return spring - np.where(self._inside(k), self._damping.generalized_force(k), 0.0)

    def potential(self, k: Snapshot) -> Array:
        x, h, z0 = self._shifted(k)
        e0 = _member_energy(self.p, np.asarray(z0))
        e = np.where(x > z0 + h, _member_energy(self.p, x - h) - e0,
                     np.where(x < z0 - h, _member_energy(self.p, x + h) - e0, 0.0))
        return e - (_member_energy(self.p, k.see_delta) - e0)

    def forces(self, k: Snapshot) -> Mapping[str, Array]:
        return {"member_force": self.member_force(k)}


class PowerLawDamping(Candidate):
    """Nonlinear, direction-split damping: an extra GO damper force c_ref v_ref (|v|/v_ref)^(n+1)
    sgn v with its own coefficient per swingarm direction (section 3.2.2.1, errata 10)."""

    name = "cand_damping"
    effect = "damping"
    description = "extra power-law GO damping, one coefficient per direction, shared exponent"
    parameters = {"c_up": (0.0, -1500.0, 30000.0), "c_down": (0.0, -1500.0, 30000.0),
                  "exponent": (0.0, -0.5, 0.8)}
    units = {"c_up": "N s/m at 0.1 m/s", "c_down": "N s/m at 0.1 m/s", "exponent": "-"}
    shape_parameters = ("exponent",)
    plausible = {"c_up": (-1500.0, 20000.0), "c_down": (-1500.0, 20000.0)}
    v_ref = 0.1

    def generalized_force(self, k: Snapshot) -> Array:
        v = k.go_velocity
        c = np.where(k.theta_dot > 0.0, self.c_up, self.c_down)
        f = c * self.v_ref * (np.abs(v) / self.v_ref) ** (np.asarray(self.exponent, float) + 1.0) * np.sign(v)
        return -f * k.go_dlength


class AngleDamping(Candidate):
    """Angle-dependent damping: extra viscous pivot damping whose coefficient varies with the
    swingarm angle, piecewise linear between knots at -10, 5, 20 and 35 deg (held beyond)."""

    name = "cand_damping_angle"
    effect = "damping_angle"
    description = "extra viscous pivot damping, piecewise linear in the angle (knots -10/5/20/35 deg)"
    knots = tuple(float(np.radians(a)) for a in (-10.0, 5.0, 20.0, 35.0))
    parameters = {f"c{i}": (0.0, -150.0, 4000.0) for i in range(4)}
    units = {f"c{i}": "N m s/rad" for i in range(4)}
    plausible = {f"c{i}": (-150.0, 3000.0) for i in range(4)}

    def generalized_force(self, k: Snapshot) -> Array:
        th = np.clip(k.theta, self.knots[0], self.knots[-1])
        c = np.zeros(np.broadcast(th, self.c0).shape)
        cs = [np.asarray(getattr(self, f"c{i}"), float) for i in range(4)]
        for i in range(3):
            a, b = self.knots[i], self.knots[i + 1]
            w = np.clip((th - a) / (b - a), 0.0, 1.0)
            inside = (th >= a) & (th <= b) if i == 0 else (th > a) & (th <= b)
            c = c + np.where(inside, (1 - w) * cs[i] + w * cs[i + 1], 0.0)
        return -c * k.theta_dot


class DualRateError(Candidate):
    """Spring rate, preload or crossover error: the dual-rate GO law with changed rates,
    preload and crossover-ring distance (eqs. 3.13-3.21, errata 1-2)."""

    name = "cand_spring"
    effect = "spring"
    description = "GO dual-rate law with rate factors, preload and crossover-ring offsets"
    parameters = {"f_upper": (1.0, 0.6, 1.4), "f_lower": (1.0, 0.6, 1.4),
                  "d_preload": (0.0, -0.04, 0.04), "d_rings": (0.0, -0.04, 0.04)}
    units = {"f_upper": "-", "f_lower": "-", "d_preload": "m", "d_rings": "m"}

    @staticmethod
    def plausible(p: CornerParams) -> dict[str, tuple[float, float]]:
        """Coil rates within 25 % of the datasheet's; the preload changed by at most half of
        itself; the crossover rings moved by at most 25 mm."""
        return {"f_upper": (0.75, 1.25), "f_lower": (0.75, 1.25),
                "d_preload": (-0.5 * p.go.preload, 0.5 * p.go.preload), "d_rings": (-0.025, 0.025)}

    def _go(self) -> SimpleNamespace:
        go = self.p.go
        k1 = go.k_upper * np.asarray(self.f_upper, float)
        k2 = go.k_lower * np.asarray(self.f_lower, float)
        keq = 1.0 / (1.0 / k1 + 1.0 / k2)
        xp = go.preload + np.asarray(self.d_preload, float)
        rings = go.rate_changeover + np.asarray(self.d_rings, float)
        s = go.preload_zero_line + go.spring_lengths[0] - go.connector_stickout + xp * keq / k2 - rings
        return SimpleNamespace(k_eq=keq, preload=xp, crossover_deflection=s * k1 / keq, k_lower=k2)

    def generalized_force(self, k: Snapshot) -> Array:
        x = k.go_deflection
        return (dual_rate_force(x, self._go()) - dual_rate_force(x, self.p.go)) * k.go_dlength

    def potential(self, k: Snapshot) -> Array:
        x = k.go_deflection
        return dual_rate_energy(x, self._go()) - dual_rate_energy(x, self.p.go)


#: the built-in library: name -> class
CANDIDATES: dict[str, type[ForceElement]] = {
    "friction": DirectionalFriction,
    "stiction": StictionHold,
    "geometry": MomentArmGeometry,
    "mass": SprungLoadShare,
    "backlash": MemberDeadband,
    "compliance": BushingCompliance,
    "damping": PowerLawDamping,
    "damping_angle": AngleDamping,
    "spring": DualRateError,
}


# ---------------------------------------------------------------------------------------------
# Sensor and timing errors: they change what is measured, not how the corner moves
# ---------------------------------------------------------------------------------------------
class SensorCandidate(Candidate):
    """Base of the sensor and timing candidates (``sensor = True``). They add no force; the
    evaluator applies their maps: ``force_sample_angle`` (which angle the logged force sample
    belongs to), ``true_angle`` (measured -> true angle and rate), ``measured_angle`` (true ->
    logged angle) and ``measured_force`` (true -> logged load-cell force, with the block time
    ``t`` [s from the sweep's first block]). Every map is the identity at the null."""

    sensor = True

    def generalized_force(self, k: Snapshot) -> Array:
        return np.zeros(np.shape(k.theta))

    def force_sample_angle(self, theta: Array, theta_dot: Array) -> tuple[Array, Array]:
        return theta, theta_dot

    def true_angle(self, theta: Array, theta_dot: Array) -> tuple[Array, Array]:
        return theta, theta_dot

    def measured_angle(self, theta: Array) -> Array:
        return theta

    def measured_force(self, force: Array, t: Array) -> Array:
        return force

    def measured_length(self, d: Array) -> Array:
        """True -> drive-reported actuator length [m] (the drive channel)."""
        return d

    def true_force(self, force: Array, force_rate: Array, t: Array) -> Array:
        """Logged -> true load-cell force at the block's time (the drive channel; first order:
        the inverse of ``measured_force`` about the logged value; ``force_rate`` [N/s] the
        logged force's rate)."""
        return force - (self.measured_force(force, t) - force)


class EncoderOffset(SensorCandidate):
    """Swingarm encoder zero error: the logged angle is the true one plus ``offset``."""

    name = "cand_encoder_offset"
    effect = "encoder_offset"
    description = "swingarm encoder offset (zero error)"
    parameters = {"offset": (0.0, -np.radians(3.0), np.radians(3.0))}
    units = {"offset": "rad"}
    plausible = {"offset": (-np.radians(2.0), np.radians(2.0))}

    def true_angle(self, theta, theta_dot):
        return theta - np.asarray(self.offset, float), theta_dot

    def measured_angle(self, theta):
        return theta + np.asarray(self.offset, float)


class EncoderScale(SensorCandidate):
    """Swingarm encoder gain error: the logged angle is ``(1 + scale)`` times the true one."""

    name = "cand_encoder_scale"
    effect = "encoder_scale"
    description = "swingarm encoder scale (gain) error"
    parameters = {"scale": (0.0, -0.1, 0.1)}
    units = {"scale": "-"}
    plausible = {"scale": (-0.06, 0.06)}

    def true_angle(self, theta, theta_dot):
        f = 1.0 + np.asarray(self.scale, float)
        return theta / f, theta_dot / f

    def measured_angle(self, theta):
        return theta * (1.0 + np.asarray(self.scale, float))


class LoadCellOffset(SensorCandidate):
    """Load-cell zero error: ``offset`` [N] added to every logged force."""

    name = "cand_load_cell_offset"
    effect = "load_cell_offset"
    description = "load-cell offset (zero error)"
    parameters = {"offset": (0.0, -250.0, 250.0)}
    units = {"offset": "N"}
    plausible = {"offset": (-180.0, 180.0)}

    def measured_force(self, force, t):
        return force + np.asarray(self.offset, float)


class LoadCellScale(SensorCandidate):
    """Load-cell gain error: the logged force is ``(1 + scale)`` times the true one."""

    name = "cand_load_cell_scale"
    effect = "load_cell_scale"
    description = "load-cell scale (gain) error"
    parameters = {"scale": (0.0, -0.2, 0.2)}
    units = {"scale": "-"}
    plausible = {"scale": (-0.12, 0.12)}

    def measured_force(self, force, t):
        return force * (1.0 + np.asarray(self.scale, float))


class LoadCellDrift(SensorCandidate):
    """Load-cell drift: an offset growing at ``rate`` [N/s] from the sweep's start."""

    name = "cand_load_cell_drift"
    effect = "load_cell_drift"
    description = "load-cell drift (offset growing linearly in time)"
    parameters = {"rate": (0.0, -5.0, 5.0)}
    units = {"rate": "N/s"}
    plausible = {"rate": (-2.5, 2.5)}

    def measured_force(self, force, t):
        return force + np.asarray(self.rate, float) * t


class TimeSkew(SensorCandidate):
    """Time skew between the streams: the load cell stamped ``delay`` [s] late against the
    encoder, so a logged force belongs to the angle the encoder read ``delay`` earlier
    (first order: ``theta - delay theta_dot``)."""

    name = "cand_time_skew"
    effect = "time_skew"
    description = "time skew between the load-cell and encoder streams"
    parameters = {"delay": (0.0, -1.0, 1.0)}
    units = {"delay": "s"}
    plausible = {"delay": (-0.6, 0.6)}

    def force_sample_angle(self, theta, theta_dot):
        return theta - np.asarray(self.delay, float) * theta_dot, theta_dot

    def true_force(self, force, force_rate, t):
        return force + np.asarray(self.delay, float) * force_rate      # the force ``delay`` later


class ActuatorScale(SensorCandidate):
    """Drive length gain error: the drive reports ``(1 + scale)`` times the true actuator length
    (its counts-to-length factor off, e.g. a lead-screw pitch error). Acts only in the drive
    channel; the drive's power-cycle offset and lag are profiled out there, so only the
    length's variation over a sweep carries it."""

    name = "cand_actuator_scale"
    effect = "actuator_scale"
    description = "drive-reported actuator length scale (gain) error"
    parameters = {"scale": (0.0, -0.1, 0.1)}
    units = {"scale": "-"}
    plausible = {"scale": (-0.05, 0.05)}

    def measured_length(self, d):
        return d * (1.0 + np.asarray(self.scale, float))


class ActuatorOffset(SensorCandidate):
    """Drive length zero error: ``offset`` [m] added to the reported length. **Not in the
    library**: the drive's offset is new at each power cycle, so the drive channel profiles an
    offset out of every sweep, and a persistent one goes with it: its column of the Jacobian is
    zero (``test_actuator_offset_is_not_identifiable``). Kept to say so, and for a rover whose
    offset is known to persist (``--effects`` does not offer it)."""

    name = "cand_actuator_offset"
    effect = "actuator_offset"
    description = "drive-reported actuator length offset (zero error)"
    parameters = {"offset": (0.0, -0.02, 0.02)}
    units = {"offset": "m"}
    plausible = {"offset": (-0.015, 0.015)}

    def measured_length(self, d):
        return d + np.asarray(self.offset, float)


#: the sensor and timing candidates
SENSOR_CANDIDATES: dict[str, type[ForceElement]] = {
    "encoder_offset": EncoderOffset,
    "encoder_scale": EncoderScale,
    "load_cell_offset": LoadCellOffset,
    "load_cell_scale": LoadCellScale,
    "load_cell_drift": LoadCellDrift,
    "time_skew": TimeSkew,
    "actuator_scale": ActuatorScale,
}
CANDIDATES.update(SENSOR_CANDIDATES)

# stiction with memory (a stateful candidate, :mod:`.memory`) replaces the memoryless
# StictionHold in the library; StictionHold stays importable for comparison
CANDIDATES["stiction"] = LuGreStiction
