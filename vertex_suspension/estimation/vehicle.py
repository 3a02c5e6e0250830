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
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kinematics import Geometry
from ..params import CornerParams

ORDER = ("fr", "fl", "rl", "rr")       #: counter-clockwise seen from above
SIGN = {"fr": (1.0, -1.0), "fl": (1.0, 1.0), "rr": (-1.0, -1.0), "rl": (-1.0, 1.0)}


def gravity_in_body(roll: float, pitch: float, g: float) -> np.ndarray:
    """Gravity vector in the body frame for ZYX (yaw-pitch-roll) attitude."""
    return g * np.array([np.sin(pitch), -np.sin(roll) * np.cos(pitch), -np.cos(roll) * np.cos(pitch)])


def roll_pitch_from_quaternion(x: float, y: float, z: float, w: float) -> tuple[float, float]:
    n = np.sqrt(x * x + y * y + z * z + w * w)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError("invalid quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    return float(roll), float(pitch)


def pivot_x(p: CornerParams) -> float:
    """Distance of the front pivots ahead of the chassis centre [m]."""
    g = Geometry.from_params(p)
    wx_ref, _ = g.wheel_centre(np.array(p.rover.caster_reference_angle))
    return 0.5 * p.rover.chassis_size[1] - float(wx_ref)


def contact_point(p: CornerParams, corner: str, theta: float) -> np.ndarray:
    g = Geometry.from_params(p)
    track = p.rover.chassis_size[0]
    sx, sy = SIGN[corner]
    wx, wy = g.wheel_centre(np.array(theta))
    return np.array([sx * (pivot_x(p) + float(wx)), sy * track / 2, float(wy) - p.rover.wheel_radius])


def centre_of_mass(p: CornerParams) -> np.ndarray:
    x, z = p.rover.sprung_mass_xy
    return np.array([pivot_x(p) + x, 0.0, z])


@dataclass(frozen=True)
class TipOver:
    margin: float          #: smallest force-angle [rad]; <= 0: tipping
    axis: str              #: the critical edge, e.g. "fr-fl"
    angles: dict[str, float]


def force_angle(contacts: dict[str, np.ndarray], com: np.ndarray, force: np.ndarray) -> TipOver:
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
