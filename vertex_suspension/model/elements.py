"""Force elements of one corner, behind one contract.

Every element maps a kinematic snapshot (:class:`Snapshot`) to its generalized force on the
swingarm angle theta, ``Q`` [N m, positive = swingarm up], by virtual work, and reports the
potential energy of its conservative part [J] (zero for purely dissipative laws). Conservative
forces are the exact negative theta-derivatives of their potentials, so the energy test can
prove them. :class:`~vertex_suspension.model.dynamics.CornerModel` sums any list of elements; the
diagnosis adds candidate effects by appending elements, without touching these.

Sign conventions: axial member forces are positive in *compression* inside this module (they
push their mounts apart); public outputs report the SEE / load-cell and actuator forces with
tension positive, as the landmarks do. Direction-split coefficients (``*_pos``/``*_neg``) are
chosen by the sign of the velocity named in each law (errata 5: the negative side uses its own
exponent). Nonlinear damping is ``F = c |v|^(n+1) sgn(v)`` with n in (-1, 1] (errata 10).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .params import CornerParams, GOParams, RoverParams, SEAParams

Array = np.ndarray


@dataclass
class Snapshot:
    """Kinematic state of a corner at one instant, shared by all elements (SI, broadcastable)."""

    t: Any
    theta: Array
    theta_dot: Array
    d: Array
    d_dot: Array
    tau_ext: Array          #: external torque about the pivot from the wheel (obstacle) [N m]
    wheel_x: Array          #: wheel centre in frame 0 [m]
    wheel_y: Array
    com_x: Array            #: swingarm centre of mass [m]
    com_y: Array
    go_length: Array
    go_dlength: Array       #: d L_GO / d theta [m/rad]
    go_deflection: Array    #: uncompressed length - L_GO [m]
    go_velocity: Array      #: d L_GO / dt [m/s]
    phi: Array              #: transfer-lever angle [rad]
    reachable: Array        #: the actuator closes the loop
    phi_theta: Array        #: d phi / d theta at constant d
    phi_d: Array            #: d phi / d d at constant theta [rad/m]
    phi_dot: Array
    see_delta: Array        #: SEE (or load-cell) compression from its strap length [m]
    delta_phi: Array        #: d delta / d phi [m/rad]
    delta_theta: Array      #: d delta / d theta at constant d [m/rad]
    delta_dot: Array        #: d delta / dt [m/s]
    act_dtheta: Array       #: d d / d theta at constant phi [m/rad] (actuator moment arm)


def _split(v: Array, pos: Any, neg: Any) -> Array:
    return np.where(v > 0.0, pos, neg)


def _power_damping(v: Array, c_pos: Any, c_neg: Any, n_pos: Any, n_neg: Any, split_by: Array) -> Array:
    """``c |v|^(n+1) sgn(v)`` with (c, n) chosen by the sign of ``split_by``."""
    c = _split(split_by, c_pos, c_neg)
    n = _split(split_by, n_pos, n_neg)
    return c * np.abs(v) ** (n + 1.0) * np.sign(v)


class ForceElement(ABC):
    """One force law acting on the corner.

    Subclasses set ``name`` and implement :meth:`generalized_force`; conservative ones also
    :meth:`potential`. ``forces`` may report named axial forces or torques for outputs.
    """

    name: str = "element"
    #: equation / section of the dissertation the law comes from
    reference: str = ""

    @abstractmethod
    def generalized_force(self, k: Snapshot) -> Array:
        """Generalized force on theta [N m]."""

    def potential(self, k: Snapshot) -> Array:
        """Potential energy of the conservative part [J]; 0 for dissipative laws."""
        return np.zeros_like(np.asarray(k.theta, float))

    def forces(self, k: Snapshot) -> Mapping[str, Array]:
        return {}


# ---------------------------------------------------------------------------------------------
class GravityLoad(ForceElement):
    """Weight of the sprung quarter, swingarm and unsprung masses, wheel on the ground.

    Quarter-car description (errata 7): the wheel stays on flat ground (a holonomic constraint
    with a free-rolling wheel); the sprung quarter-mass ``load_share * sprung_mass`` moves only
    vertically with the chassis, whose pivot height is h(theta) = r_wheel - W_y(theta). Weight
    enters once, as potential energy; the ground reaction is the constraint force and does no
    work. V = g [m_s h + m_sw (h + c_y) + m_us r_wheel], so
    Q = -dV/dtheta = g [m_s W_x + m_sw (W_x - c_x)] (dW_y/dtheta = W_x). This replaces eqs.
    3.29-3.30 and 3.38-3.40, which count the weight twice.
    """

    name = "gravity"
    reference = "eqs. 3.12, 3.29-3.33, 3.38-3.40 (errata 6, 7)"

    def __init__(self, p: CornerParams):
        r: RoverParams = p.rover
        self.g = r.g
        self.m_s = p.sprung_share_mass
        self.m_sw = r.swingarm_mass
        self.m_us = r.unsprung_mass
        self.r_wheel = r.wheel_radius

    def generalized_force(self, k: Snapshot) -> Array:
        return self.g * (self.m_s * k.wheel_x + self.m_sw * (k.wheel_x - k.com_x))

    def potential(self, k: Snapshot) -> Array:
        h = self.r_wheel - k.wheel_y
        return self.g * (self.m_s * h + self.m_sw * (h + k.com_y) + self.m_us * self.r_wheel)

    def forces(self, k: Snapshot) -> Mapping[str, Array]:
        return {"wheel_load_static": np.broadcast_to(self.g * (self.m_s + self.m_sw + self.m_us),
                                                     np.shape(k.theta))}


# ---------------------------------------------------------------------------------------------
def dual_rate_force(x: Array, go: GOParams | Any) -> Array:
    """GO spring compression force at damper deflection x (eq. 2.4, 3.16, 3.18) [N].

    Below crossover the springs act in series at k_eq on top of the preload,
    F = k_eq (x_p + x); above, only the lower spring deflects,
    F = k_eq (x_p + x_c) + k_2 (x - x_c).
    """
    keq, xp, xc, k2 = go.k_eq, go.preload, go.crossover_deflection, go.k_lower
    return np.where(x < xc, keq * (xp + x), keq * (xp + xc) + k2 * (x - xc))


def dual_rate_energy(x: Array, go: GOParams | Any) -> Array:
    """Potential of :func:`dual_rate_force`, zero at x = 0 (errata 1: keeps the cross term)."""
    keq, xp, xc, k2 = go.k_eq, go.preload, go.crossover_deflection, go.k_lower
    below = 0.5 * keq * (xp + x) ** 2
    fc = keq * (xp + xc)
    above = 0.5 * keq * (xp + xc) ** 2 + fc * (x - xc) + 0.5 * k2 * (x - xc) ** 2
    return np.where(x < xc, below, above) - 0.5 * keq * xp**2


class GOSpring(ForceElement):
    """Dual-rate gravity-offset spring with preload and crossover; Q = F dL/dtheta."""

    name = "go_spring"
    reference = "eqs. 2.4-2.5, 3.13-3.21 (errata 1, 2)"

    def __init__(self, p: CornerParams):
        self.go = p.go

    def generalized_force(self, k: Snapshot) -> Array:
        return dual_rate_force(k.go_deflection, self.go) * k.go_dlength

    def potential(self, k: Snapshot) -> Array:
        return dual_rate_energy(k.go_deflection, self.go)

    def forces(self, k: Snapshot) -> Mapping[str, Array]:
        return {"go_force": dual_rate_force(k.go_deflection, self.go)}


class GODamper(ForceElement):
    """Exponential GO damper, split by swingarm direction; F opposes the damper velocity."""

    name = "go_damper"
    reference = "section 3.2.2.1 (2), eq. 3.42"

    def __init__(self, p: CornerParams):
        go = p.go
        self.c_pos, self.c_neg = go.damping_coeff_pos, go.damping_coeff_neg
        self.n_pos, self.n_neg = go.damping_exp_pos, go.damping_exp_neg

    def damper_force(self, k: Snapshot) -> Array:
        """Damper force resisting extension, positive when the damper extends [N]."""
        return _power_damping(k.go_velocity, self.c_pos, self.c_neg, self.n_pos, self.n_neg, k.theta_dot)

    def generalized_force(self, k: Snapshot) -> Array:
        return -self.damper_force(k) * k.go_dlength


# ---------------------------------------------------------------------------------------------
def see_member_force(delta: Array, sea: SEAParams | Any) -> Array:
    """SEE assembly compression force at compression delta from the strap length [N].

    At delta = 0 the preloaded spring (spring_preload + strap_precompression) is held by the
    retention strap. Compressed (delta > 0) the spring moves: F = F_pre + k delta. Pulled
    (delta < 0) the strap and rubber bushings stretch: F = F_pre + k_bushing delta, which
    passes through zero and on into tension. Continuous at delta = 0 (no force jump).
    """
    fpre = sea.preload_force
    return np.where(delta > 0.0, fpre + sea.spring_constant * delta, fpre + sea.bushing_rate * delta)


def see_member_energy(delta: Array, sea: SEAParams | Any) -> Array:
    fpre = sea.preload_force
    k = np.where(delta > 0.0, sea.spring_constant, sea.bushing_rate)
    return fpre * delta + 0.5 * k * delta**2


class SEESpring(ForceElement):
    """Series-elastic element: preload, retention strap, one-sided compression, bushings.

    Also the lever's upper limit: beyond phi_max the rubber bushing resists with the bushing
    rate at the spring-side arm radius (section 3.2.4, case 2). Q = -F d delta/d theta at
    constant actuator length.
    """

    name = "see_spring"
    reference = "eqs. 2.2, 3.24-3.26 (errata 3), 3.37, section 3.2.4"

    def __init__(self, p: CornerParams):
        self.sea = p.sea
        self.r_spring = float(np.hypot(*p.sea.pivot_spring_side))

    def member_force(self, k: Snapshot) -> Array:
        return see_member_force(k.see_delta, self.sea)

    def _over(self, k: Snapshot) -> Array:
        return np.maximum(k.phi - self.sea.phi_max, 0.0)

    def generalized_force(self, k: Snapshot) -> Array:
        stop = self.sea.bushing_rate * self.r_spring**2 * self._over(k)
        return -self.member_force(k) * k.delta_theta - stop * k.phi_theta

    def potential(self, k: Snapshot) -> Array:
        return (see_member_energy(k.see_delta, self.sea)
                + 0.5 * self.sea.bushing_rate * (self.r_spring * self._over(k)) ** 2)

    def forces(self, k: Snapshot) -> Mapping[str, Array]:
        return {"member_force": self.member_force(k)}


class LoadCellMember(ForceElement):
    """Load cell replacing the SEE (validation setup): a stiff two-way member, rigidising the corner."""

    name = "load_cell"
    reference = "sections 2.4.1, 4.1.1"

    def __init__(self, p: CornerParams):
        self.k = p.sea.load_cell_rate

    def member_force(self, k: Snapshot) -> Array:
        return self.k * k.see_delta

    def generalized_force(self, k: Snapshot) -> Array:
        return -self.member_force(k) * k.delta_theta

    def potential(self, k: Snapshot) -> Array:
        return 0.5 * self.k * k.see_delta**2

    def forces(self, k: Snapshot) -> Mapping[str, Array]:
        return {"member_force": self.member_force(k)}


class SEEDamping(ForceElement):
    """SEE damper (compressed side) and bushing damping (strap side and beyond phi_max).

    The split follows the lever rate phi_dot (section 3.3.5.3 with errata 5; 3.3.6.2). The
    SEE damper acts along the member, F = c |delta_dot|^(n+1) sgn(delta_dot), while delta > 0;
    the bushings add a linear c_bush delta_dot while delta <= 0 (with a load cell fitted, always)
    and c_bush r^2 (phi - phi_max) rate beyond the lever limit.
    """

    name = "see_damping"
    reference = "sections 3.2.2.1 (3), 3.3.5.3, 3.3.6.2"

    def __init__(self, p: CornerParams):
        s = p.sea
        self.s = s
        self.load_cell = p.load_cell
        self.r_spring = float(np.hypot(*s.pivot_spring_side))

    def member_damping_force(self, k: Snapshot) -> Array:
        s = self.s
        bush = _split(k.phi_dot, s.bushing_damp_pos, s.bushing_damp_neg) * k.delta_dot
        if self.load_cell:
            return bush
        see = _power_damping(k.delta_dot, s.damping_coeff_pos, s.damping_coeff_neg,
                             s.damping_exp_pos, s.damping_exp_neg, k.phi_dot)
        return np.where(k.see_delta > 0.0, see, bush)

    def generalized_force(self, k: Snapshot) -> Array:
        s = self.s
        q = -self.member_damping_force(k) * k.delta_theta
        over = k.phi > s.phi_max
        c = _split(k.phi_dot, s.bushing_damp_pos, s.bushing_damp_neg)
        return q - np.where(over, c * self.r_spring**2 * k.phi_dot * k.phi_theta, 0.0)


# ---------------------------------------------------------------------------------------------
class UpperHardStop(ForceElement):
    """Rubber hard stop at the top of the travel: linear spring-damper at a contact radius."""

    name = "hard_stop"
    reference = "section 3.2.4 case 3, 3.3.6"

    def __init__(self, p: CornerParams):
        r = p.rover
        self.theta_max = r.swingarm_range[1]
        self.k = r.upper_bushing_rate * r.upper_hard_stop_radius**2
        self.c_pos = r.upper_bushing_damp_pos * r.upper_hard_stop_radius**2
        self.c_neg = r.upper_bushing_damp_neg * r.upper_hard_stop_radius**2

    def generalized_force(self, k: Snapshot) -> Array:
        over = np.maximum(k.theta - self.theta_max, 0.0)
        damp = np.where(over > 0.0, _split(k.theta_dot, self.c_pos, self.c_neg) * k.theta_dot, 0.0)
        return -self.k * over - damp

    def potential(self, k: Snapshot) -> Array:
        return 0.5 * self.k * np.maximum(k.theta - self.theta_max, 0.0) ** 2


class PivotFriction(ForceElement):
    """Stribeck friction in the swingarm pivot bearings, split by direction (eqs. 3.10, 3.41).

    T = -r [sigma w + s(w) (F_c + (F_s - F_c) exp(-(|w|/v_s)^delta))], with the sign
    regularised as s(w) = tanh(w / friction_velocity_scale) so the law is continuous.
    """

    name = "pivot_friction"
    reference = "eqs. 3.7, 3.10, 3.41"

    def __init__(self, p: CornerParams):
        r = p.rover
        self.r = r.pivot_friction_radius
        self.eps = r.friction_velocity_scale
        self.pos = (r.pivot_friction_Fs_pos, r.pivot_friction_Fc_pos, r.pivot_friction_vs_pos,
                    r.pivot_friction_sigma_pos, r.pivot_friction_delta_pos)
        self.neg = (r.pivot_friction_Fs_neg, r.pivot_friction_Fc_neg, r.pivot_friction_vs_neg,
                    r.pivot_friction_sigma_neg, r.pivot_friction_delta_neg)

    def generalized_force(self, k: Snapshot) -> Array:
        w = k.theta_dot
        fs, fc, vs, sigma, delta = (_split(w, a, b) for a, b in zip(self.pos, self.neg))
        stribeck = fc + (fs - fc) * np.exp(-((np.abs(w) / vs) ** delta))
        return -self.r * (sigma * w + np.tanh(w / self.eps) * stribeck)


class WheelInput(ForceElement):
    """External torque from the wheel about the pivot (an obstacle impulse, chapter 4)."""

    name = "wheel_input"
    reference = "section 4.1.3.2 (torque_magnitude, torque_stop_time)"

    def __init__(self, p: CornerParams):
        pass

    def generalized_force(self, k: Snapshot) -> Array:
        return k.tau_ext * np.ones_like(np.asarray(k.theta, float))


def nominal_elements(p: CornerParams) -> list[ForceElement]:
    """The nominal model of chapter 3: every element, with the load cell where one is fitted."""
    member: ForceElement = LoadCellMember(p) if p.load_cell else SEESpring(p)
    return [GravityLoad(p), GOSpring(p), GODamper(p), member, SEEDamping(p),
            UpperHardStop(p), PivotFriction(p), WheelInput(p)]
