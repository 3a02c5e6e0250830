"""Planar kinematics of one VERTEX corner.

Frame 0 is fixed to the chassis at the swingarm pivot: x points along the swingarm at
theta = 0 (towards the wheel), y up. theta is the swingarm angle from horizontal, positive up
(swingarm up = chassis lower). Points on the swingarm are given in the swingarm frame
(length down the arm, height above its axis) and rotate with theta.

* Swingarm tip T = l_sw (cos theta, sin theta).
* Over-wheel steering structure (OWS): rigid with the swingarm (the caster-adjustment bar locks
  it), from T to the wheel centre W, length l_ows, tilted from vertical by
  kappa(theta) = caster_angle + (theta - caster_reference_angle). The wheel contact point is
  r_wheel below W (flat ground).
* GO damper between the chassis mount C and the swingarm mount G(theta).
* Series-elastic actuator: the linear actuator (length d, pin to pin) runs from the swingarm
  mount A(theta) to the transfer lever's actuator-side point Pa(phi); the lever turns about the
  chassis-fixed pivot P0; its spring-side point Ps(phi) compresses the SEE against the
  chassis-fixed lower mount S. phi = 0 where the SEE sits at its strap length; phi > 0
  compresses the SEE.

phi follows from the exact closed-loop constraint ``|A(theta) - Pa(phi)| = d`` (errata 8),
not from eq. 3.35's chord approximation. Every length comes with its analytic derivative;
the tests check them against finite differences. All functions broadcast over numpy arrays.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from . import units as u
from .errors import ConfigError

if TYPE_CHECKING:  # the parameters are read, never imported at run time: params imports us
    from .params import CornerParams

Array = np.ndarray


def rot(theta: Array | float, v: tuple[float, float]) -> tuple[Array, Array]:
    """Rotate the swingarm-frame vector v by theta."""
    c, s = np.cos(theta), np.sin(theta)
    return v[0] * c - v[1] * s, v[0] * s + v[1] * c


def _wrap(a: Array) -> Array:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


class PhiSolution(NamedTuple):
    phi: Array          #: lever angle [rad]
    reachable: Array    #: bool: the actuator length closes the loop at this theta
    phi_theta: Array    #: d phi / d theta at constant d
    phi_d: Array        #: d phi / d d at constant theta [rad/m]


@dataclass(frozen=True)
class Geometry:
    """Mount points in SI, derived once from :class:`CornerParams`."""

    l_sw: float
    wheel0: tuple[float, float]         #: wheel centre in the swingarm frame
    r_wheel: float
    com0: tuple[float, float]           #: swingarm centre of mass in the swingarm frame
    go_chassis: tuple[float, float]
    go_arm: tuple[float, float]
    act_arm: tuple[float, float]
    lever_pivot: tuple[float, float]
    p2a: tuple[float, float]
    p2s: tuple[float, float]
    see_lower: tuple[float, float]
    sense: float                        #: +1/-1: lever rotation sense that compresses the SEE
    branch: float                       #: +1/-1: which circle intersection the lever sits on
    see_length0: float                  #: SEE length at phi = 0 (strap length) [m]

    @staticmethod
    def from_params(p: CornerParams) -> "Geometry":
        r, sea, go = p.rover, p.sea, p.go
        kappa0 = r.caster_angle - r.caster_reference_angle
        lo = r.over_wheel_steering_length
        wheel0 = (r.swingarm_length + lo * np.sin(kappa0), -lo * np.cos(kappa0))
        p0, p2s, s_low = sea.pivot_mount, sea.pivot_spring_side, sea.lower_spring_mount_xy
        ps = (p0[0] + p2s[0], p0[1] + p2s[1])
        vx, vy = ps[0] - s_low[0], ps[1] - s_low[1]
        length0 = float(np.hypot(vx, vy))
        if length0 <= 0.0:
            raise ConfigError("Prismatic_SEA.lower_spring_mount_xy: coincides with the lever's spring-side point")
        # d|Ps - S|/dphi at phi = 0 for a counter-clockwise lever rotation
        dl_ccw = (vx * -p2s[1] + vy * p2s[0]) / length0
        if abs(dl_ccw) < 1e-3 * np.hypot(*p2s):
            raise ConfigError("Prismatic_SEA.pivot_springSide: the lever arm is aligned with the SEE; "
                              "turning the lever cannot compress it")
        sense = -1.0 if dl_ccw > 0 else 1.0
        ax, ay = rot(0.0, sea.actuator_mounting_point)
        pa = sea.pivot_act_side
        beta = np.arctan2(ay - p0[1], ax - p0[0])
        branch = 1.0 if _wrap(np.arctan2(pa[1], pa[0]) - beta) >= 0 else -1.0
        return Geometry(
            l_sw=r.swingarm_length, wheel0=(float(wheel0[0]), float(wheel0[1])), r_wheel=r.wheel_radius,
            com0=(r.swingarm_length / 2.0, 0.0), go_chassis=go.chassis_mounting_point,
            go_arm=go.swingarm_mounting_point, act_arm=sea.actuator_mounting_point,
            lever_pivot=p0, p2a=pa, p2s=p2s, see_lower=s_low, sense=sense, branch=branch,
            see_length0=length0)

    # -- swingarm, wheel and masses ---------------------------------------------------------
    def wheel_centre(self, theta: Array) -> tuple[Array, Array]:
        """Wheel centre W(theta); dW/dtheta = (-W_y, W_x)."""
        return rot(theta, self.wheel0)

    def swingarm_com(self, theta: Array) -> tuple[Array, Array]:
        return rot(theta, self.com0)

    def pivot_height(self, theta: Array) -> Array:
        """Height of the swingarm pivot (chassis) above flat ground with the wheel on it [m]."""
        return self.r_wheel - self.wheel_centre(theta)[1]

    # -- gravity-offset damper --------------------------------------------------------------
    def go_length(self, theta: Array) -> tuple[Array, Array]:
        """GO eye-to-eye length and its derivative d L / d theta."""
        gx, gy = rot(theta, self.go_arm)
        dx, dy = gx - self.go_chassis[0], gy - self.go_chassis[1]
        length = np.hypot(dx, dy)
        return length, (dx * -gy + dy * gx) / length

    # -- series-elastic actuator -----------------------------------------------------------
    def actuator_mount(self, theta: Array) -> tuple[Array, Array]:
        return rot(theta, self.act_arm)

    def lever_act_point(self, phi: Array) -> tuple[Array, Array]:
        x, y = rot(self.sense * phi, self.p2a)
        return self.lever_pivot[0] + x, self.lever_pivot[1] + y

    def lever_spring_point(self, phi: Array) -> tuple[Array, Array]:
        x, y = rot(self.sense * phi, self.p2s)
        return self.lever_pivot[0] + x, self.lever_pivot[1] + y

    def actuator_length(self, theta: Array, phi: Array) -> tuple[Array, Array, Array]:
        """d(theta, phi) = |A - Pa| with d d/d theta (phi fixed) and d d/d phi (theta fixed)."""
        ax, ay = self.actuator_mount(theta)
        px, py = self.lever_act_point(phi)
        rx, ry = ax - px, ay - py
        d = np.hypot(rx, ry)
        d_theta = (rx * -ay + ry * ax) / d
        qx, qy = px - self.lever_pivot[0], py - self.lever_pivot[1]
        d_phi = -(rx * -qy + ry * qx) * self.sense / d
        return d, d_theta, d_phi

    def phi(self, theta: Array, d: Array) -> PhiSolution:
        """Exact lever angle from ``|A(theta) - Pa(phi)| = d`` (errata 8), with derivatives."""
        theta, d = np.broadcast_arrays(np.asarray(theta, float), np.asarray(d, float))
        ax, ay = self.actuator_mount(theta)
        ex, ey = ax - self.lever_pivot[0], ay - self.lever_pivot[1]
        rho = np.hypot(ex, ey)
        r = np.hypot(*self.p2a)
        c = (rho**2 + r**2 - d**2) / (2.0 * rho * r)
        reachable = np.abs(c) <= 1.0
        psi = np.arctan2(ey, ex) + self.branch * np.arccos(np.clip(c, -1.0, 1.0))
        phi = self.sense * _wrap(psi - np.arctan2(self.p2a[1], self.p2a[0]))
        dd, d_theta, d_phi = self.actuator_length(theta, phi)
        with np.errstate(divide="ignore", invalid="ignore"):
            phi_theta = -d_theta / d_phi
            phi_d = 1.0 / d_phi
        return PhiSolution(phi, reachable, phi_theta, phi_d)

    def see_length(self, phi: Array) -> tuple[Array, Array]:
        """SEE eye-to-eye length and d L / d phi."""
        px, py = self.lever_spring_point(phi)
        vx, vy = px - self.see_lower[0], py - self.see_lower[1]
        length = np.hypot(vx, vy)
        qx, qy = px - self.lever_pivot[0], py - self.lever_pivot[1]
        return length, self.sense * (vx * -qy + vy * qx) / length

    def see_deflection(self, phi: Array) -> tuple[Array, Array]:
        """SEE compression from its strap length, delta = L0 - L(phi), and d delta / d phi."""
        length, dl = self.see_length(phi)
        return self.see_length0 - length, -dl


def check_feasible(p: CornerParams, samples: int = 241) -> None:
    """Refuse a geometry the hardware cannot assemble or move through its travel.

    Checks, over the whole ``swingarm_range``: the GO damper reaches its mounts within its
    stroke (L2), the SEE fits between its mounts at its strap length, the actuator stroke can
    produce the travel with the SEE uncompressed, and the lever never passes through toggle.
    """
    g = Geometry.from_params(p)
    lo, hi = p.rover.swingarm_range
    theta = np.linspace(lo, hi, samples)
    length, _ = g.go_length(theta)
    defl = p.go.uncompressed_length - length
    if defl.min() < 0.0 or defl.max() > p.go.travel:
        i = int(np.argmin(defl)) if defl.min() < 0.0 else int(np.argmax(defl))
        raise ConfigError(
            "Gravity_Offset_Spring.chassis_mounting_point/swingarm_mounting_point: the damper cannot "
            f"reach its mounts at theta = {np.degrees(theta[i]):.2f} deg (needs {length[i] / u.IN:.2f} in, "
            f"its range is {(p.go.uncompressed_length - p.go.travel) / u.IN:.2f}.."
            f"{p.go.uncompressed_length / u.IN:.2f} in)")
    tol = 0.02 * u.IN
    if abs(g.see_length0 - p.sea.uncompressed_length) > tol:
        raise ConfigError(
            f"Prismatic_SEA.uncompressed_length: {p.sea.uncompressed_length / u.IN:.3f} in does not fit "
            f"between lower_spring_mount_xy and the lever (distance {g.see_length0 / u.IN:.3f} in at phi = 0)")
    d, d_theta, d_phi = g.actuator_length(theta, np.zeros_like(theta))
    if d.min() < p.sea.min_length - tol / 20 or d.max() > p.sea.max_length + tol / 20:
        raise ConfigError(
            "Rover.swingarm_range: the actuator stroke cannot produce this travel (needs "
            f"{d.min() / u.IN:.2f}..{d.max() / u.IN:.2f} in, Prismatic_SEA.min_length/max_length give "
            f"{p.sea.min_length / u.IN:.2f}..{p.sea.max_length / u.IN:.2f} in)")
    if np.any(np.abs(d_phi) < 1e-3 * np.hypot(*g.p2a)) or np.ptp(np.sign(d_phi)) > 0:
        raise ConfigError("Prismatic_SEA.pivot_actSide: the actuator passes through toggle with the "
                          "lever arm inside the travel")
    if np.any(np.abs(d_theta) < 1e-4):
        raise ConfigError("Prismatic_SEA.actuator_mounting_point: the actuator line passes through "
                          "the swingarm pivot inside the travel (no moment arm)")
