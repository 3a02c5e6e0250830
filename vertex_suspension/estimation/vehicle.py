"""Vehicle-level quantities: wheel contact points, load shares and the tip-over margin.

Body frame (REP-103): x forward, y left, z up, origin at the chassis centre in the plane of
the swingarm pivots. ``Rover.chassis_size = [track, wheelbase]`` is measured between wheel
centres at ``caster_reference_angle``, so a pivot sits at x = +-(wheelbase/2 - W_x(theta_ref)),
y = -+track/2. Each corner's swingarm points outwards along x (forward at the front corners,
backward at the rear), so its wheel contact is at x = +-(x_pivot + W_x(theta)),
z = W_y(theta) - r_wheel. The sprung centre of mass is at ``sprung_mass_xy`` from the FR
pivot (x along the FR swingarm, y up), on the centre line.

Tip-over: the force-angle stability measure of Papadopoulos and Rey (1996). For each edge of
the support polygon (the tipping axes between consecutive contacts) it is the angle between
the net force on the centre of mass (here gravity, from the IMU attitude) and the normal from
the axis to the centre of mass; the margin is the smallest angle, positive while stable.
Quasi-static: inertial forces of the chassis are not included.

:class:`VehicleGeometry` is the same for the estimator's every step: each corner's constant
geometry (pivot position, wheel centre, track) derived once with the functions above, and the
tip-over margin and load shares of a set of swingarm angles by the backend
:func:`~.backend.choose` picks once: the functions above (numpy, the reference) or one compiled
call each (:mod:`.fastvehicle`). The wheel contact point and the gravity vector are each
written once (:func:`wheel_contact`, :func:`gravity_components`), plain Python that the
compiled kernels compile. The two backends agree to 1e-12 (``test_vehicle_fast``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..model.kinematics import Geometry
from ..model.params import CornerParams
from .backend import choose

ORDER = ("fr", "fl", "rl", "rr")       #: counter-clockwise seen from above
SIGN = {"fr": (1.0, -1.0), "fl": (1.0, 1.0), "rr": (-1.0, -1.0), "rl": (-1.0, 1.0)}


def gravity_components(roll: float, pitch: float, g: float) -> tuple[float, float, float]:
    """Gravity in the body frame for ZYX (yaw-pitch-roll) attitude, as three floats. The one
    home of the rule: plain Python that numba also compiles (:mod:`.fastvehicle`)."""
    return (g * math.sin(pitch), g * (-math.sin(roll) * math.cos(pitch)),
            g * (-math.cos(roll) * math.cos(pitch)))


def gravity_in_body(roll: float, pitch: float, g: float) -> np.ndarray:
    """Gravity vector in the body frame for ZYX (yaw-pitch-roll) attitude."""
    return np.array(gravity_components(roll, pitch, g))


def roll_pitch_from_quaternion(x: float, y: float, z: float, w: float) -> tuple[float, float]:
    """Roll and pitch (ZYX) of an attitude quaternion, normalised first; ValueError for one
    that is not finite or of zero length."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError("invalid quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    s = 2 * (w * y - z * x)
    pitch = math.asin(-1.0 if s < -1.0 else (1.0 if s > 1.0 else s))
    return roll, pitch


def pivot_x(p: CornerParams) -> float:
    """Distance of the front pivots ahead of the chassis centre [m]."""
    g = Geometry.from_params(p)
    wx_ref, _ = g.wheel_centre(np.array(p.rover.caster_reference_angle))
    return 0.5 * p.rover.chassis_size[1] - float(wx_ref)


def geometry_row(p: CornerParams, corner: str) -> tuple[float, ...]:
    """The constant geometry :func:`wheel_contact` reads: (sx, sy, pivot_x, wheel0_x, wheel0_y,
    track, r_wheel)."""
    g = Geometry.from_params(p)
    sx, sy = SIGN[corner]
    return (sx, sy, pivot_x(p), float(g.wheel0[0]), float(g.wheel0[1]), float(p.rover.chassis_size[0]),
            float(p.rover.wheel_radius))


def wheel_contact(theta, sx, sy, px, w0x, w0y, track, rw):
    """The wheel's contact point (x, y, z) in the body frame at swingarm angle theta, for the
    corner geometry :func:`geometry_row`: the wheel centre W(theta) (wheel0 rotated by theta)
    outwards of the pivot, half the track to the side, a wheel radius below. The one home of
    the rule: plain Python that numba also compiles (:mod:`.fastvehicle`)."""
    c = math.cos(theta)
    s = math.sin(theta)
    wx = w0x * c - w0y * s
    wy = w0x * s + w0y * c
    return sx * (px + wx), sy * track / 2, wy - rw


def contact_point(p: CornerParams, corner: str, theta: float) -> np.ndarray:
    """The wheel contact point of ``corner`` at swingarm angle theta (body frame) [m]."""
    return np.array(wheel_contact(float(theta), *geometry_row(p, corner)))


def centre_of_mass(p: CornerParams) -> np.ndarray:
    """The sprung centre of mass in the body frame [m]."""
    x, z = p.rover.sprung_mass_xy
    return np.array([pivot_x(p) + x, 0.0, z])


@dataclass(frozen=True)
class TipOver:
    """The force-angle tip-over measure: the smallest angle, its edge, every edge's angle."""

    margin: float          #: smallest force-angle [rad]; <= 0: tipping
    axis: str              #: the critical edge, e.g. "fr-fl"
    angles: dict[str, float]


def force_angle(contacts: dict[str, np.ndarray], com: np.ndarray, force: np.ndarray) -> TipOver:
    """Papadopoulos and Rey's force-angle measure of the support polygon of ``contacts`` [m]
    (three or more, body frame) for the net ``force`` [N] on the centre of mass ``com`` [m]."""
    names = [c for c in ORDER if c in contacts]
    if len(names) < 3:
        raise ValueError("a support polygon needs at least three wheel contacts")
    pts = [contacts[c] for c in names]
    angles = {}
    for i, (a, b) in enumerate(zip(pts, pts[1:] + pts[:1])):
        ax = (b - a) / np.linalg.norm(b - a)
        proj = np.eye(3) - np.outer(ax, ax)
        li = proj @ (a - com)              # from the centre of mass to the axis, normal to it
        fi = proj @ force
        cosang = np.clip(np.dot(fi, li) / (np.linalg.norm(fi) * np.linalg.norm(li)), -1.0, 1.0)
        ang = np.arccos(cosang)
        # positive while the force passes inside the axis (restoring)
        sign = 1.0 if np.dot(np.cross(li, fi), ax) >= 0 else -1.0
        angles[f"{names[i]}-{names[(i + 1) % len(names)]}"] = float(sign * ang)
    axis = min(angles, key=angles.get)
    return TipOver(angles[axis], axis, angles)


def load_shares(contacts: dict[str, np.ndarray], com: np.ndarray, gravity: np.ndarray) -> dict[str, float]:
    """Static wheel-load fractions: least-norm solution of force and moment balance.

    Four vertical-in-gravity contact forces carry the weight with zero moment about the
    centre of mass (three equations, four unknowns: the minimum-norm solution, the one a
    symmetric, equally stiff suspension would take), clipped at zero and renormalised.
    """
    names = [c for c in ORDER if c in contacts]
    gh = gravity / np.linalg.norm(gravity)
    # horizontal (gravity-normal) lever arms
    rel = [contacts[c] - com for c in names]
    e1 = np.cross(gh, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(gh, e1)
    a = np.array([[1.0] * len(names), [r @ e1 for r in rel], [r @ e2 for r in rel]])
    share = np.linalg.pinv(a) @ np.array([1.0, 0.0, 0.0])
    share = np.clip(share, 0.0, None)
    share /= share.sum()
    return dict(zip(names, map(float, share)))


# ---------------------------------------------------------------------------------------------
# the estimator's per-step vehicle quantities: constant geometry cached, the backend chosen once
# ---------------------------------------------------------------------------------------------
class VehicleGeometry:
    """The constant vehicle geometry of a configuration's corners, for repeated tip-over and
    load-share evaluations (the estimator's every step). ``backend``: "numpy" (the reference
    functions of this module), "numba" (:mod:`.fastvehicle`) or None (:func:`~.backend.choose`)."""

    def __init__(self, corners: Mapping[str, CornerParams], backend: str | None = None):
        self.params = dict(corners)
        self.backend = choose(backend)
        self.order = [c for c in ORDER if c in self.params]
        rows = [geometry_row(self.params[c], c) for c in self.order]
        self._geo = np.array(rows, float).reshape(len(rows), 7)
        first = next(iter(self.params.values()), None)
        self.com = centre_of_mass(first) if first is not None else np.zeros(3)
        self._subsets: dict[tuple[str, ...], np.ndarray] = {}
        if self.backend == "numba":
            from . import fastvehicle
            self._tipover, self._shares = fastvehicle.tipover_margin, fastvehicle.load_shares
        else:
            self._tipover, self._shares = self._tipover_numpy, self._shares_numpy

    def _rows(self, thetas: Mapping[str, float]) -> tuple[list[str], np.ndarray, np.ndarray]:
        names = [c for c in self.order if c in thetas]
        key = tuple(names)
        geo = self._subsets.get(key)
        if geo is None:
            geo = self._subsets[key] = np.ascontiguousarray(self._geo[[self.order.index(c) for c in names]])
        return names, np.array([float(thetas[c]) for c in names]), geo

    def _contacts(self, names: list[str], th: np.ndarray, geo: np.ndarray) -> dict[str, np.ndarray]:
        return {c: np.array(wheel_contact(float(t), *row)) for c, t, row in zip(names, th, geo.tolist())}

    def _tipover_numpy(self, names, th, geo, com, roll, pitch, g, total_mass) -> float:
        return force_angle(self._contacts(names, th, geo), com, gravity_in_body(roll, pitch, g) * total_mass).margin

    def _shares_numpy(self, names, th, geo, com, roll, pitch, g) -> list[float]:
        shares = load_shares(self._contacts(names, th, geo), com, gravity_in_body(roll, pitch, g))
        return [shares[c] for c in names]

    def tipover_margin(self, thetas: Mapping[str, float], roll: float, pitch: float, g: float,
                       total_mass: float) -> float:
        """``force_angle(contacts, com, gravity_in_body(roll, pitch, g) * total_mass).margin``."""
        names, th, geo = self._rows(thetas)
        if len(names) < 3:
            raise ValueError("a support polygon needs at least three wheel contacts")
        return float(self._tipover(names, th, geo, self.com, float(roll), float(pitch), float(g), float(total_mass)))

    def load_shares(self, thetas: Mapping[str, float], roll: float, pitch: float, g: float) -> dict[str, float]:
        """``load_shares(contacts, com, gravity_in_body(roll, pitch, g))``."""
        names, th, geo = self._rows(thetas)
        return dict(zip(names, self._shares(names, th, geo, self.com, float(roll), float(pitch), float(g))))

    def roll_pitch(self, x: float, y: float, z: float, w: float) -> tuple[float, float]:
        """:func:`roll_pitch_from_quaternion`."""
        return roll_pitch_from_quaternion(x, y, z, w)
