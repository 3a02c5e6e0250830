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
tip-over margin and load shares of a set of swingarm angles in one compiled call (numba; the
functions above are the numpy reference, and the fallback without numba). The two agree to
1e-12 (``test/estimation/test_vehicle_fast.py``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..model.kinematics import Geometry
from ..model.params import CornerParams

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


# ---------------------------------------------------------------------------------------------
# the estimator's per-step vehicle quantities: constant geometry cached, compiled arithmetic
# ---------------------------------------------------------------------------------------------
try:
    from ..model import fast as _fast

    @_fast._jit()
    def _contacts(thetas, geo, out):
        """contact_point for rows geo = (sx, sy, pivot_x, wheel0_x, wheel0_y, track, r_wheel)."""
        for i in range(thetas.size):
            sx, sy, px, w0x, w0y, track, rw = geo[i, 0], geo[i, 1], geo[i, 2], geo[i, 3], geo[i, 4], geo[i, 5], geo[i, 6]
            c = math.cos(thetas[i])
            s = math.sin(thetas[i])
            wx = w0x * c - w0y * s
            wy = w0x * s + w0y * c
            out[i, 0] = sx * (px + wx)
            out[i, 1] = sy * track / 2
            out[i, 2] = wy - rw

    @_fast._jit()
    def _norm3(v0, v1, v2):
        return math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)

    @_fast._jit()
    def _gravity(roll, pitch, g):
        return (g * math.sin(pitch), g * (-math.sin(roll) * math.cos(pitch)),
                g * (-math.cos(roll) * math.cos(pitch)))

    @_fast._jit()
    def _tipover_kernel(thetas, geo, com, roll, pitch, g, total_mass):
        """force_angle(contacts, com, gravity_in_body(roll, pitch, g) * total_mass).margin for the
        contacts of rows already in ORDER."""
        n = thetas.size
        pts = np.empty((n, 3))
        _contacts(thetas, geo, pts)
        g0, g1, g2 = _gravity(roll, pitch, g)
        f = np.array([g0 * total_mass, g1 * total_mass, g2 * total_mass])
        best = np.inf
        ax = np.empty(3)
        li = np.empty(3)
        fi = np.empty(3)
        r = np.empty(3)
        for i in range(n):
            k = (i + 1) % n
            for q in range(3):
                ax[q] = pts[k, q] - pts[i, q]
            nrm = _norm3(ax[0], ax[1], ax[2])
            for q in range(3):
                ax[q] = ax[q] / nrm
                r[q] = pts[i, q] - com[q]
            for q in range(3):                  # (I - ax ax') v
                s_l = 0.0
                s_f = 0.0
                for w in range(3):
                    pq = (1.0 if q == w else 0.0) - ax[q] * ax[w]
                    s_l += pq * r[w]
                    s_f += pq * f[w]
                li[q] = s_l
                fi[q] = s_f
            dot = fi[0] * li[0] + fi[1] * li[1] + fi[2] * li[2]
            cosang = dot / (_norm3(fi[0], fi[1], fi[2]) * _norm3(li[0], li[1], li[2]))
            if cosang > 1.0:                    # np.clip (NaN passes)
                cosang = 1.0
            elif cosang < -1.0:
                cosang = -1.0
            ang = math.acos(cosang)
            cx = li[1] * fi[2] - li[2] * fi[1]
            cy = li[2] * fi[0] - li[0] * fi[2]
            cz = li[0] * fi[1] - li[1] * fi[0]
            sign = 1.0 if cx * ax[0] + cy * ax[1] + cz * ax[2] >= 0 else -1.0
            a = sign * ang
            if a < best or i == 0:
                best = a
        return best

    @_fast._jit()
    def _load_share_kernel(thetas, geo, com, roll, pitch, g):
        """load_shares(contacts, com, gravity_in_body(roll, pitch, g)) for rows in ORDER: the
        minimum-norm solution a' (a a')^-1 e1 of the three balance equations (pinv's, for the
        full-rank a of a support polygon), clipped at zero and renormalised."""
        n = thetas.size
        pts = np.empty((n, 3))
        _contacts(thetas, geo, pts)
        g0, g1, g2 = _gravity(roll, pitch, g)
        gn = _norm3(g0, g1, g2)
        h0, h1, h2 = g0 / gn, g1 / gn, g2 / gn
        # e1 = gh x (0, 1, 0), normalised; e2 = gh x e1
        e10, e11, e12 = -h2, 0.0, h0
        en = _norm3(e10, e11, e12)
        e10, e11, e12 = e10 / en, e11 / en, e12 / en
        e20 = h1 * e12 - h2 * e11
        e21 = h2 * e10 - h0 * e12
        e22 = h0 * e11 - h1 * e10
        a = np.empty((3, n))
        for i in range(n):
            r0, r1, r2 = pts[i, 0] - com[0], pts[i, 1] - com[1], pts[i, 2] - com[2]
            a[0, i] = 1.0
            a[1, i] = r0 * e10 + r1 * e11 + r2 * e12
            a[2, i] = r0 * e20 + r1 * e21 + r2 * e22
        y = np.linalg.solve(a @ a.T, np.array([1.0, 0.0, 0.0]))
        share = a.T @ y
        tot = 0.0
        for i in range(n):
            if share[i] < 0.0:                  # np.clip(share, 0, None) (NaN passes)
                share[i] = 0.0
            tot += share[i]
        for i in range(n):
            share[i] = share[i] / tot
        return share
    _COMPILED = True
except ImportError:          # numba unavailable: the numpy reference serves
    _COMPILED = False


class VehicleGeometry:
    """The constant vehicle geometry of a configuration's corners, for repeated tip-over and
    load-share evaluations (the estimator's every step). ``compiled=False``: the numpy
    reference functions of this module."""

    def __init__(self, corners: Mapping[str, CornerParams], compiled: bool = True):
        self.params = dict(corners)
        self.compiled = compiled and _COMPILED
        self.order = [c for c in ORDER if c in self.params]
        rows = []
        for c in self.order:
            p = self.params[c]
            g = Geometry.from_params(p)
            sx, sy = SIGN[c]
            rows.append([sx, sy, pivot_x(p), g.wheel0[0], g.wheel0[1], p.rover.chassis_size[0], p.rover.wheel_radius])
        self._geo = np.array(rows, float).reshape(len(rows), 7)
        first = next(iter(self.params.values()), None)
        self.com = centre_of_mass(first) if first is not None else np.zeros(3)
        self._subsets: dict[tuple[str, ...], np.ndarray] = {}

    def _rows(self, thetas: Mapping[str, float]) -> tuple[list[str], np.ndarray, np.ndarray]:
        names = [c for c in self.order if c in thetas]
        key = tuple(names)
        geo = self._subsets.get(key)
        if geo is None:
            geo = self._subsets[key] = np.ascontiguousarray(self._geo[[self.order.index(c) for c in names]])
        return names, np.array([float(thetas[c]) for c in names]), geo

    def tipover_margin(self, thetas: Mapping[str, float], roll: float, pitch: float, g: float,
                       total_mass: float) -> float:
        """``force_angle(contacts, com, gravity_in_body(roll, pitch, g) * total_mass).margin``."""
        if not self.compiled:
            contacts = {c: contact_point(self.params[c], c, th) for c, th in thetas.items()}
            return force_angle(contacts, self.com, gravity_in_body(roll, pitch, g) * total_mass).margin
        names, th, geo = self._rows(thetas)
        if len(names) < 3:
            raise ValueError("a support polygon needs at least three wheel contacts")
        return float(_tipover_kernel(th, geo, self.com, float(roll), float(pitch), float(g), float(total_mass)))

    def load_shares(self, thetas: Mapping[str, float], roll: float, pitch: float, g: float) -> dict[str, float]:
        """``load_shares(contacts, com, gravity_in_body(roll, pitch, g))``."""
        if not self.compiled:
            contacts = {c: contact_point(self.params[c], c, th) for c, th in thetas.items()}
            return load_shares(contacts, self.com, gravity_in_body(roll, pitch, g))
        names, th, geo = self._rows(thetas)
        share = _load_share_kernel(th, geo, self.com, float(roll), float(pitch), float(g))
        return dict(zip(names, share.tolist()))

    def roll_pitch(self, x: float, y: float, z: float, w: float) -> tuple[float, float]:
        """:func:`roll_pitch_from_quaternion` (with libm's functions where compiled)."""
        if not self.compiled:
            return roll_pitch_from_quaternion(x, y, z, w)
        n = math.sqrt(x * x + y * y + z * z + w * w)
        if not math.isfinite(n) or n < 1e-9:
            raise ValueError("invalid quaternion")
        x, y, z, w = x / n, y / n, z / n, w / n
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        s = 2 * (w * y - z * x)
        pitch = math.asin(-1.0 if s < -1.0 else (1.0 if s > 1.0 else s))
        return roll, pitch
