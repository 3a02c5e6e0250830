"""Effects injected into the simulated ("real") rover for SYNTHETIC test data.

Each effect is a :class:`~vertex_suspension.model.elements.ForceElement` appended to the nominal
model (``CornerModel(params, extra=[make(name, params, corner_params)])``). Every one is
implemented independently of the diagnosis candidate meant to find it - another mechanism or
functional form - so that finding it is not circular:

=============  ==============================================  ==========================================
effect         injected (the "real" rover)                      candidate (:mod:`.candidates`)
=============  ==============================================  ==========================================
friction       Dahl friction with memory (state), a level per   Coulomb level per direction, memoryless
               direction, presliding hysteresis                 tanh-regularised
stiction       reset-integrator stick-slip (Haessig-Friedland): LuGre friction with memory (a smooth
               stuck spring + breakaway torque, discrete stuck /  bristle, Stribeck breakaway peak, running
               slipping modes, no running friction (states)      level <= half of it) + held torque per run
geometry       caster-adjustment bar loop with pin play and a   factors on the swingarm and over-wheel
               finite bar stiffness: the over-wheel structure   lengths (a rigid wheel point)
               turns about its bolt with the load and the angle
mass           payload at a CG offset, shared by the lever rule load-share offset
backlash       geometric gap in the actuator pin: the massless  dead zone in the member deflection
               lever floats (zero force) while the gap is open
compliance     progressive (hardening) rubber bushing + strap,  linear rate factor
               softer at small stretch
damping        GO damper with blow-off valves (digressive,      power-law damper, one coefficient per
               piecewise linear), own knee per direction        direction, shared exponent
damping_angle  position-sensitive GO damper (bypass ports over  pivot viscous damping linear in angle
               part of the stroke)
spring         progressive coils, a soft crossover engagement   sharp dual-rate law with changed rates,
               (softplus) and rate / preload / ring errors       preload and rings
=============  ==============================================  ==========================================

Stateful effects (friction, stiction) carry internal states integrated by
:func:`vertex_suspension.model.dynamics.simulate` (``n_states``); they can start *stuck*, holding a
torque ``initial_torque`` [N m] (the swingarm positioned by the actuator and held by friction).
Everything here is SI.
"""
from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np

from ..model import units as u
from ..model.dynamics import CornerModel, SEA_SIDE
from ..model.elements import ForceElement, Snapshot, dual_rate_force, see_member_force
from ..model.params import ConfigError, CornerParams
from ..model.loads import grav_wheel, member_zero, moved_wheel_gravity, nominal_wheel0, sprung_mass_terms, wheel_mass_terms


class Injected(ForceElement):
    defaults: Mapping[str, float] = {}
    description = ""

    def __init__(self, p: CornerParams, **params: float):
        unknown = set(params) - set(self.defaults)
        if unknown:
            raise ConfigError(f"injected effect {type(self).__name__}: unknown parameter(s) "
                              f"{', '.join(sorted(unknown))}; known: {', '.join(sorted(self.defaults))}")
        self.p = p
        self.values = {**self.defaults, **{k: float(v) for k, v in params.items()}}
        for k, v in self.values.items():
            setattr(self, k, v)


# ---------------------------------------------------------------------------------------------
class DahlFriction(Injected):
    """Dahl friction at the pivot with a level per direction: dT/dt = s0 w (1 - T sgn(w)/T_max),
    s0 = level / presliding. Rate-independent hysteresis with memory (state T)."""

    name = "inj_friction"
    description = "Dahl pivot friction, level per direction"
    defaults = {"level_up": 90.0, "level_down": 60.0, "presliding": 0.004, "initial_torque": 0.0}
    n_states = 1

    def _tmax(self, w: Array) -> Array:
        return np.where(w > 0.0, self.level_up, self.level_down)

    def initial_state(self, k: Snapshot) -> np.ndarray:
        cap = min(self.level_up, self.level_down)       # z is the friction torque; Q = -z
        return -np.clip(np.asarray(self.initial_torque, float), -cap, cap)[None] * np.ones((1, *np.shape(k.theta)))

    def state_derivative(self, k: Snapshot, z: np.ndarray) -> list:
        w = k.theta_dot
        tmax = self._tmax(w)
        s0 = 0.5 * (self.level_up + self.level_down) / self.presliding
        return s0 * w * (1.0 - z[0] * np.sign(w) / tmax)[None]

    def generalized_force_state(self, k: Snapshot, z: np.ndarray) -> Array:
        return -z[0]

    def generalized_force(self, k: Snapshot) -> Array:     # steady sliding (no state)
        w = k.theta_dot
        return -self._tmax(w) * np.tanh(w / self.p.rover.friction_velocity_scale)


Array = np.ndarray


class ResetIntegratorStiction(Injected):
    """Stick-slip (reset-integrator model, Haessig & Friedland 1991): while stuck, a stiff
    presliding spring k_s (theta - anchor) holds the swingarm; it breaks away when that torque
    exceeds ``breakaway``, then the anchor follows (no extra running friction) until the
    swingarm slows below ``stick_velocity`` and sticks again. States: anchor and slip mode."""

    name = "inj_stiction"
    description = "stick-slip breakaway friction (reset integrator)"
    defaults = {"breakaway": 250.0, "stiffness": 4.0e5, "stick_velocity": 0.003,
                "relax_time": 0.01, "initial_torque": 0.0}
    n_states = 2
    switch_time = 0.004

    def initial_state(self, k: Snapshot) -> np.ndarray:
        t0 = np.clip(np.asarray(self.initial_torque, float), -0.95 * self.breakaway, 0.95 * self.breakaway)
        th = np.asarray(k.theta, float)
        th = th * np.ones_like(t0)
        return np.stack([th + t0 / self.stiffness, np.zeros_like(th)])

    @staticmethod
    def _sig(x: Array) -> Array:
        return 0.5 * (1.0 + np.tanh(x))

    def state_derivative(self, k: Snapshot, z: np.ndarray) -> np.ndarray:
        anchor, mode = z[0], z[1]
        torque = self.stiffness * (anchor - k.theta)          # torque the spring applies
        brk = self._sig((np.abs(torque) - self.breakaway) / (0.03 * self.breakaway))
        keep = self._sig((mode - 0.5) / 0.05) * self._sig((np.abs(k.theta_dot) - self.stick_velocity)
                                                           / (0.2 * self.stick_velocity))
        target = np.maximum(brk, keep)
        d_mode = (target - mode) / self.switch_time
        # slipping: the anchor moves with the swingarm and the stuck spring relaxes (no
        # running friction beyond the nominal model's)
        d_anchor = np.clip(mode, 0.0, 1.0) * (k.theta_dot + (k.theta - anchor) / self.relax_time)
        return np.stack([d_anchor, d_mode])

    def generalized_force_state(self, k: Snapshot, z: np.ndarray) -> Array:
        return self.stiffness * (z[0] - k.theta)

    def generalized_force(self, k: Snapshot) -> Array:     # no state: sliding, no force
        return np.zeros_like(np.asarray(k.theta, float))


# ---------------------------------------------------------------------------------------------
class CasterBar(Injected):
    """The caster-adjustment bar (chapter 4, Figure 4.7) as its own loop, with finite stiffness
    and pin play: a bar from the swingarm to the over-wheel structure (OWS), pinned in one of
    its drilled holes, holds the OWS, which turns about its bolt.

    * ``pin_offset`` lengthens the bar (a different hole) and ``bolt_offset`` is where the bolt
      actually sits along the arm (positive = inboard of the modelled tip): together they set
      the assembly pose ``kappa``/``w0`` at which the bar has its rest length (no load);
    * under load the weight on the wheel turns the OWS about its bolt against the bar: the bar
      first takes up ``pin_play`` (total axial play of its two pins [m], a smoothed dead zone),
      then stretches or shortens at ``bar_stiffness`` [N/m]. The massless OWS sits where the
      weight's torque about the bolt balances the bar, solved at every swingarm angle.

    The wheel point therefore moves with the load and with the angle (the torque of the weight
    about the bolt changes sign where the OWS passes the vertical): no fixed pair of lengths,
    the geometry candidate's model, reproduces it. The weight moment follows the moved wheel
    (the OWS angle is at its energy minimum, so Q = -dV/dtheta at that angle), the bar's
    strain energy is part of the potential, and the mass matrix follows the wheel's velocity,
    the OWS's turning included. ``a very stiff bar without play is the rigid bar of the assembly pose."""

    name = "inj_geometry"
    description = "caster-adjustment bar loop: pin play and a finite bar stiffness (OWS turned by the load)"
    defaults = {"pin_offset": 0.0, "bolt_offset": 0.0,
                "bar_mount": 10.0 * u.IN, "bar_height": 3.0 * u.IN, "bar_ows": 9.0 * u.IN,
                "bar_stiffness": 2.0e6, "pin_play": 0.0015}
    #: the dead zone of the pin play is rounded over this length [m]
    play_rounding = 2.5e-4

    def __init__(self, p: CornerParams, **params: float):
        super().__init__(p, **params)
        if not (np.isfinite(self.bar_stiffness) and self.bar_stiffness > 0.0) or not self.pin_play >= 0.0:
            raise ConfigError("caster bar: bar_stiffness must be finite and > 0, pin_play >= 0")
        r = p.rover
        lsw, low = r.swingarm_length, r.over_wheel_steering_length
        k0 = r.caster_angle - r.caster_reference_angle
        self.bs = np.array([lsw - self.bar_mount, self.bar_height])      # bar pin on the swingarm
        tip = np.array([lsw, 0.0])
        length0 = np.linalg.norm(self.bs - (tip + self.bar_ows * _ows_dir(k0)))
        self.tip2 = tip - np.array([self.bolt_offset, 0.0])
        self.rest = float(length0 + self.pin_offset)
        v = self.bs - self.tip2
        rr = np.linalg.norm(v)
        c = (rr**2 + self.bar_ows**2 - self.rest**2) / (2.0 * self.bar_ows)
        if abs(c) > rr:
            raise ValueError("caster bar: no assembly for this pin and bolt offset")
        alpha = np.arctan2(v[1], v[0])
        # v.u(kappa) = |v| sin(kappa - alpha) = c; take the branch nearest the modelled caster
        cands = [alpha + np.arcsin(c / rr), alpha + np.pi - np.arcsin(c / rr)]
        kappa = min(cands, key=lambda kk: abs(np.angle(np.exp(1j * (kk - k0)))))
        self.kappa = float(kappa)
        self.low = low
        w = self.tip2 + low * _ows_dir(kappa)
        self.w0 = (float(w[0]), float(w[1]))          #: the assembly pose (bar at rest length, no load)
        self.m_load = p.sprung_share_mass + r.swingarm_mass

    # -- the bar loop ---------------------------------------------------------------------------
    def _bar(self, kappa: Array) -> tuple[Array, Array]:
        """Bar length and d length / d kappa at OWS angle kappa."""
        ux, uy = np.sin(kappa), -np.cos(kappa)
        dx, dy = self.bs[0] - self.tip2[0] - self.bar_ows * ux, self.bs[1] - self.tip2[1] - self.bar_ows * uy
        length = np.hypot(dx, dy)
        dl = -(dx * self.bar_ows * np.cos(kappa) + dy * self.bar_ows * np.sin(kappa)) / length
        return length, dl

    def _phi(self, a: Array) -> Array:
        e = self.play_rounding
        return 0.5 * (a + np.sqrt(a * a + e * e))

    def _Phi(self, a: Array) -> Array:
        e = self.play_rounding
        return 0.25 * a * a + 0.25 * (a * np.sqrt(a * a + e * e) + e * e * np.arcsinh(a / e))

    def _stretch(self, s: Array) -> Array:
        """Bar strain past the pin play: a dead zone of half-width pin_play / 2, rounded."""
        h = 0.5 * self.pin_play
        return np.sign(s) * (self._phi(np.abs(s) - h) - self._phi(-h))

    def _strain_energy(self, s: Array) -> Array:
        """k times the integral of the strain over the stretch, exactly."""
        h = 0.5 * self.pin_play
        a = np.abs(s)
        return self.bar_stiffness * (self._Phi(a - h) - self._Phi(-h) - self._phi(-h) * a)

    def _balance(self, kappa: Array, theta: Array) -> Array:
        """dV/dkappa: the weight's torque about the bolt against the bar [N m]."""
        g = self.p.rover.g
        length, dl = self._bar(kappa)
        z = self._stretch(length - self.rest)
        return -g * self.m_load * self.low * np.sin(theta + kappa) + self.bar_stiffness * z * dl

    def _bisect(self, theta: Array) -> Array:
        """The OWS angle by bisection on the balance (bracket +-0.3 rad about the assembly pose)."""
        lo = np.full_like(theta, self.kappa - 0.3)
        hi = np.full_like(theta, self.kappa + 0.3)
        f_lo = self._balance(lo, theta)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            f_mid = self._balance(mid, theta)
            left = np.sign(f_mid) == np.sign(f_lo)
            lo, f_lo, hi = np.where(left, mid, lo), np.where(left, f_mid, f_lo), np.where(left, hi, mid)
        return 0.5 * (lo + hi)

    #: the swingarm angles of the start table [rad] (beyond any travel), and its size
    TABLE_RANGE, TABLE_POINTS = (-0.6, 1.4), 20001

    def ows_angle(self, theta: Array) -> Array:
        """The OWS angle in the swingarm frame at each swingarm angle, where the weight's torque
        about the bolt balances the bar. Newton steps on the balance from a table of bisection
        solutions (made once); any angle where they do not converge, or outside the table, is
        solved by bisection, so the result is the bisection's to within the Newton tolerance."""
        theta = np.asarray(theta, float)
        if not hasattr(self, "_table"):
            self._grid = np.linspace(*self.TABLE_RANGE, self.TABLE_POINTS)
            self._table = self._bisect(self._grid)
            self._tol = 1e-10 * self.p.rover.g * self.m_load * self.low
        kappa = np.interp(theta, self._grid, self._table)
        h = 1e-7
        for _ in range(4):
            f = self._balance(kappa, theta)
            df = (self._balance(kappa + h, theta) - self._balance(kappa - h, theta)) / (2 * h)
            kappa = kappa - np.where(df > 0.0, f / np.where(df > 0.0, df, 1.0), 0.0)
        bad = ~(np.abs(self._balance(kappa, theta)) <= self._tol) | (theta < self._grid[0]) | (theta > self._grid[-1])
        if np.any(bad):
            kappa = np.where(bad, self._bisect(np.where(bad, theta, self.kappa)), kappa)
        return kappa

    def wheel_point(self, theta: Array) -> tuple[Array, Array]:
        """Wheel centre in the swingarm frame at each swingarm angle [m]."""
        kappa = self.ows_angle(theta)
        return self.tip2[0] + self.low * np.sin(kappa), self.tip2[1] - self.low * np.cos(kappa)

    def bar_energy(self, theta: Array) -> Array:
        length, _ = self._bar(self.ows_angle(theta))
        return self._strain_energy(length - self.rest)

    def _w(self, theta: Array):
        c, s = np.cos(theta), np.sin(theta)
        x0, y0 = self.wheel_point(theta)
        n0 = nominal_wheel0(self.p)
        return (x0 * c - y0 * s, x0 * s + y0 * c, n0[0] * c - n0[1] * s, n0[0] * s + n0[1] * c)

    def generalized_force(self, k: Snapshot) -> Array:
        return moved_wheel_gravity(self.p, *self._w(k.theta))[0]

    def potential(self, k: Snapshot) -> Array:
        return moved_wheel_gravity(self.p, *self._w(k.theta))[1] + self.bar_energy(k.theta)

    def mass_correction(self, theta: Array):
        """M and dM/dtheta of the masses with the wheel at its moved point (the rigid-rotation form
        of :func:`~vertex_suspension.model.loads.wheel_mass_terms` at each angle's OWS pose, dM by
        central differences), minus the nominal wheel's. The OWS's own turning rate is left out
        of the kinetic energy: across the pin play it turns by about 0.4 deg within a few
        hundredths of a degree of swingarm travel, which would make the inertia spike; any
        smooth M(theta) with its own derivative keeps the energy balance."""
        theta = np.asarray(theta, float)
        h = 1e-4

        def mass(th: Array) -> Array:
            return wheel_mass_terms(self.p, th, self.wheel_point(th))[0]

        m0, dm0 = wheel_mass_terms(self.p, theta, nominal_wheel0(self.p))
        return mass(theta) - m0, (mass(theta + h) - mass(theta - h)) / (2 * h) - dm0


def _ows_dir(kappa: float) -> np.ndarray:
    """Unit vector from the bolt to the wheel centre at OWS angle kappa (swingarm frame)."""
    return np.array([np.sin(kappa), -np.cos(kappa)])


def caster_bar_for_wheel(p: CornerParams, wheel0: tuple[float, float]) -> dict[str, float]:
    """Bar settings (pin and bolt offsets) that put the wheel centre at ``wheel0`` (swingarm
    frame, m): used to build chapter 4's L14 case from its equivalent lengths."""
    r = p.rover
    low, lsw = r.over_wheel_steering_length, r.swingarm_length
    # |W - T'| = low with T' = (lsw - e, 0): (wx - lsw + e)^2 + wy^2 = low^2
    e = -(wheel0[0] - lsw) - np.sqrt(low**2 - wheel0[1] ** 2)
    e2 = -(wheel0[0] - lsw) + np.sqrt(low**2 - wheel0[1] ** 2)
    e = e if abs(e) < abs(e2) else e2
    kappa = np.arctan2(wheel0[0] - (lsw - e), -wheel0[1])
    d = CasterBar.defaults
    k0 = r.caster_angle - r.caster_reference_angle
    bs = np.array([lsw - d["bar_mount"], d["bar_height"]])
    uvec = lambda k: np.array([np.sin(k), -np.cos(k)])              # noqa: E731
    length0 = np.linalg.norm(bs - (np.array([lsw, 0.0]) + d["bar_ows"] * uvec(k0)))
    length = np.linalg.norm(bs - (np.array([lsw - e, 0.0]) + d["bar_ows"] * uvec(kappa)))
    return {"pin_offset": float(length - length0), "bolt_offset": float(e)}


def l14_wheel(p: CornerParams) -> tuple[float, float]:
    """Wheel centre (swingarm frame) of chapter 4's identified lengths (L14: 32.09 / 25.98 in)."""
    r = p.rover
    k0 = r.caster_angle - r.caster_reference_angle
    lsw, low = 32.09 * u.IN, 25.98 * u.IN
    return (lsw + low * np.sin(k0), -low * np.cos(k0))


class Payload(Injected):
    """A payload of ``payload`` kg on the chassis at (``x``, ``y``) m from its centre (x towards
    the front, y towards the right), shared among the four wheels by the lever rule; this corner
    carries its share as extra sprung mass (weight and vertical inertia)."""

    name = "inj_mass"
    description = "payload at a CG offset (lever-rule share)"
    defaults = {"payload": 40.0, "x": 0.3, "y": 0.2}

    def _share_mass(self) -> float:
        track, base = self.p.rover.chassis_size
        fx = 0.5 + (self.x if self.p.corner in ("fr", "fl") else -self.x) / base
        fy = 0.5 + (self.y if self.p.corner in ("fr", "rr") else -self.y) / track
        return self.payload * float(np.clip(fx, 0, 1) * np.clip(fy, 0, 1))

    def generalized_force(self, k: Snapshot) -> Array:
        return self.p.rover.g * self._share_mass() * k.wheel_x

    def potential(self, k: Snapshot) -> Array:
        return self.p.rover.g * self._share_mass() * (self.p.rover.wheel_radius - k.wheel_y)

    def mass_correction(self, theta: Array):
        return sprung_mass_terms(self.p, theta, self._share_mass())


# ---------------------------------------------------------------------------------------------
class ActuatorPinGap(Injected):
    """Geometric backlash: the actuator's lever pin sits in a slot of length ``gap``, so the
    effective actuator length is anywhere in d +- gap/2. The massless lever and SEE float to
    zero force while the zero-force pose lies inside the slot (no SEA moment, no SEA damping);
    otherwise the pin bears on the slot end nearest that pose."""

    name = "inj_backlash"
    description = "gap in the actuator pin (exact slack kinematics)"
    defaults = {"gap": 0.002}

    def __init__(self, p: CornerParams, **params: float):
        super().__init__(p, **params)
        self._model = CornerModel(p)
        self._sea = [e for e in self._model.elements if e.name in SEA_SIDE]

    def _side(self, k: Snapshot, dd: float):
        ke = self._model.snapshot(k.theta, k.theta_dot, k.d + dd, k.d_dot, k.t, 0.0)
        q = sum((e.generalized_force(ke) for e in self._sea), np.zeros_like(ke.theta))
        f = self._model.element_forces(ke)["member_force"]
        return q, f

    def _effective(self, k: Snapshot):
        h = 0.5 * self.gap
        q_lo, f_lo = self._side(k, -h)
        q_hi, f_hi = self._side(k, +h)
        slack = np.sign(f_lo) != np.sign(f_hi)
        lo_nearer = np.abs(f_lo) < np.abs(f_hi)
        q = np.where(slack, 0.0, np.where(lo_nearer, q_lo, q_hi))
        f = np.where(slack, 0.0, np.where(lo_nearer, f_lo, f_hi))
        return q, f

    def generalized_force(self, k: Snapshot) -> Array:
        q_eff, _ = self._effective(k)
        q_nom = sum((e.generalized_force(k) for e in self._sea), np.zeros_like(np.asarray(k.theta, float)))
        return q_eff - q_nom

    def forces(self, k: Snapshot):
        return {"member_force": self._effective(k)[1]}


class ProgressiveBushing(Injected):
    """Bushing and strap compliance: the strap/rubber-bushing side of the SEE (and the load
    cell's bushings) is progressive, F = k0 s (1 + (s / s_h)^2) in the stretch s from the
    zero-force pose, with k0 = ``softening`` x the nominal rate: softer at small loads,
    hardening under load."""

    name = "inj_compliance"
    description = "progressive rubber bushing and strap"
    defaults = {"softening": 0.6, "hardening_length": 0.004}

    def member_force(self, k: Snapshot) -> Array:
        p = self.p
        x = k.see_delta
        if p.load_cell:
            k0 = self.softening * p.sea.load_cell_rate
            return k0 * x * (1.0 + (x / self.hardening_length) ** 2)
        k0 = self.softening * p.sea.bushing_rate
        s = x - member_zero(p)                       # from the zero-force pose
        strap = k0 * s * (1.0 + (s / self.hardening_length) ** 2)
        f_at0 = k0 * (-member_zero(p)) * (1.0 + (member_zero(p) / self.hardening_length) ** 2)
        spring = f_at0 + p.sea.spring_constant * x   # compressed side: the SEE spring moves
        return np.where(x > 0.0, spring, strap)

    def generalized_force(self, k: Snapshot) -> Array:
        p = self.p
        nominal = p.sea.load_cell_rate * k.see_delta if p.load_cell else see_member_force(k.see_delta, p.sea)
        return -(self.member_force(k) - nominal) * k.delta_theta

    def forces(self, k: Snapshot):
        return {"member_force": self.member_force(k)}


class BlowOffDamper(Injected):
    """Nonlinear, direction-split damping: extra GO damping through blow-off valves - linear
    ``c_up`` / ``c_down`` [N s/m] below the knee velocity, then a flatter slope (``ratio`` of it)."""

    name = "inj_damping"
    description = "GO damper with blow-off valves (digressive), split by direction"
    defaults = {"c_up": 6000.0, "c_down": 2000.0, "knee_up": 0.05, "knee_down": 0.08, "ratio": 0.3}

    def generalized_force(self, k: Snapshot) -> Array:
        v = k.go_velocity
        up = k.theta_dot > 0.0
        c = np.where(up, self.c_up, self.c_down)
        vk = np.where(up, self.knee_up, self.knee_down)
        av = np.abs(v)
        f = np.where(av < vk, c * av, c * vk + self.ratio * c * (av - vk)) * np.sign(v)
        return -f * k.go_dlength


class BypassDamper(Injected):
    """Angle-dependent damping: a position-sensitive GO damper. Extra damping ``c_peak``
    [N s/m] acts over part of the damper stroke (a cosine window of half-width ``width`` about
    ``centre`` m of deflection), none outside: bypass ports open elsewhere."""

    name = "inj_damping_angle"
    description = "position-sensitive GO damper (bypass ports)"
    defaults = {"c_peak": 8000.0, "centre": 10.0 * u.IN, "width": 5.0 * u.IN}

    def generalized_force(self, k: Snapshot) -> Array:
        x = np.clip((k.go_deflection - self.centre) / self.width, -1.0, 1.0)
        c = self.c_peak * 0.5 * (1.0 + np.cos(np.pi * x))
        return -c * k.go_velocity * k.go_dlength


class RealGOSpring(Injected):
    """The GO springs as built: rate errors of the two coils, a preload and a ring-position
    error, progressive coils (rate rising by ``progressive`` per metre of deflection) and a
    soft crossover (the slider engages the rings over ``knee_width``, a softplus)."""

    name = "inj_spring"
    description = "progressive GO coils, soft crossover, rate / preload / ring errors"
    defaults = {"upper_error": 0.0, "lower_error": 0.0, "preload_error": 0.0, "rings_error": 0.0,
                "progressive": 0.0, "knee_width": 0.002}

    def force(self, x: Array) -> Array:
        go = self.p.go
        k1 = go.k_upper * (1.0 + self.upper_error)
        k2 = go.k_lower * (1.0 + self.lower_error)
        keq = k1 * k2 / (k1 + k2)
        xp = go.preload + self.preload_error
        rings = go.rate_changeover + self.rings_error
        # slider reaches the rings when the upper coil has closed by the ring gap (eq. 3.20)
        gap = go.preload_zero_line + go.spring_lengths[0] - go.connector_stickout + xp * keq / k2 - rings
        xc = gap * k1 / keq
        w = self.knee_width
        z = (x - xc) / w
        soft = w * np.where(z > 30, z, np.log1p(np.exp(np.minimum(z, 30))))
        f = keq * (xp + x) + (k2 - keq) * soft
        return f * (1.0 + self.progressive * x)

    def generalized_force(self, k: Snapshot) -> Array:
        x = k.go_deflection
        return (self.force(x) - dual_rate_force(x, self.p.go)) * k.go_dlength


# ---------------------------------------------------------------------------------------------
_CLASSES: dict[str, type[Injected]] = {
    "friction": DahlFriction, "stiction": ResetIntegratorStiction, "geometry": CasterBar,
    "mass": Payload, "backlash": ActuatorPinGap, "compliance": ProgressiveBushing,
    "damping": BlowOffDamper, "damping_angle": BypassDamper, "spring": RealGOSpring,
}

#: the injectable effects and their default parameters (SI)
INJECTABLE: dict[str, dict[str, float]] = {n: dict(c.defaults) for n, c in _CLASSES.items()}
#: ... with the geometry default set to a 2 deg caster-bar error
INJECTABLE["geometry"]["pin_offset"] = -0.006
INJECTABLE["spring"]["lower_error"] = -0.12


def make(name: str, params: Mapping[str, float] | None, corner_params: CornerParams) -> ForceElement:
    """The injected effect ``name`` with ``params`` (missing ones take their defaults)."""
    try:
        cls = _CLASSES[name]
    except KeyError:
        raise ConfigError(f"unknown injected effect {name!r}; known: {', '.join(_CLASSES)}") from None
    return cls(corner_params, **{**INJECTABLE[name], **dict(params or {})})


# ---------------------------------------------------------------------------------------------
# Magnitudes for the blind test: level in [0, 1] maps from the detectability threshold to the
# largest magnitude drawn (see docs/diagnosis.md)
# ---------------------------------------------------------------------------------------------
def _lerp(a: float, b: float, s: float) -> float:
    return a + (b - a) * s


#: the parameters that set each effect's size, with the value at which it vanishes
MAGNITUDE_NULLS: dict[str, dict[str, float]] = {
    "friction": {"level_up": 0.0, "level_down": 0.0}, "stiction": {"breakaway": 0.0},
    "geometry": {"pin_offset": 0.0, "bolt_offset": 0.0}, "mass": {"payload": 0.0}, "backlash": {"gap": 0.0},
    "compliance": {"softening": 1.0}, "damping": {"c_up": 0.0, "c_down": 0.0},
    "damping_angle": {"c_peak": 0.0},
    "spring": {"upper_error": 0.0, "lower_error": 0.0, "preload_error": 0.0, "rings_error": 0.0,
               "progressive": 0.0},
}


def draw(name: str, rng: np.random.Generator, level: float) -> dict[str, float]:
    """Random parameters of effect ``name`` at magnitude ``level``: 0 the lower end of the
    blind test's range, 1 the largest. A negative level draws at level 0 and then moves every
    size parameter towards the value at which the effect vanishes, by the factor
    ``10**level`` (level -1: a tenth of the lower end), for tests near detectability."""
    params = _draw(name, rng, max(float(level), 0.0))
    if level < 0:
        nulls = MAGNITUDE_NULLS[name]
        f = 10.0 ** float(level)
        params = {k: (nulls[k] + f * (v - nulls[k]) if k in nulls else v) for k, v in params.items()}
    return params


def _draw(name: str, rng: np.random.Generator, level: float) -> dict[str, float]:
    sgn = lambda: float(rng.choice([-1.0, 1.0]))                      # noqa: E731
    s = float(level)
    if name == "friction":
        a = _lerp(25.0, 150.0, s)
        return {"level_up": a * rng.uniform(0.6, 1.4), "level_down": a * rng.uniform(0.6, 1.4)}
    if name == "stiction":
        return {"breakaway": _lerp(150.0, 500.0, s)}
    if name == "geometry":
        return {"pin_offset": sgn() * _lerp(0.002, 0.010, s), "bolt_offset": rng.uniform(-0.01, 0.01)}
    if name == "mass":
        return {"payload": sgn() * _lerp(20.0, 90.0, s), "x": rng.uniform(-0.5, 0.5), "y": rng.uniform(0.2, 0.5)}
    if name == "backlash":
        return {"gap": _lerp(0.0015, 0.006, s)}
    if name == "compliance":
        return {"softening": _lerp(0.8, 0.45, s), "hardening_length": rng.uniform(0.003, 0.008)}
    if name == "damping":
        c = _lerp(2500.0, 9000.0, s)
        return {"c_up": c * rng.uniform(0.3, 1.7), "c_down": c * rng.uniform(0.3, 1.7),
                "knee_up": rng.uniform(0.03, 0.1), "knee_down": rng.uniform(0.03, 0.1),
                "ratio": rng.uniform(0.1, 0.5)}
    if name == "damping_angle":
        return {"c_peak": _lerp(4000.0, 15000.0, s), "centre": rng.uniform(4.0, 11.0) * u.IN,
                "width": rng.uniform(2.5, 5.0) * u.IN}
    if name == "spring":
        kind = rng.choice(["rate", "preload", "crossover"])
        out = {"progressive": rng.uniform(0.0, 0.2)}
        if kind == "rate":
            out["upper_error" if rng.random() < 0.5 else "lower_error"] = sgn() * _lerp(0.06, 0.2, s)
        elif kind == "preload":
            out["preload_error"] = sgn() * _lerp(0.25, 1.0, s) * u.IN
        else:
            out["rings_error"] = sgn() * _lerp(0.2, 0.8, s) * u.IN
        return out
    raise KeyError(name)


Draw = Callable[[np.random.Generator, float], dict]
