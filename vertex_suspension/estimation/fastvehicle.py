"""Compiled (numba) tip-over margin and load shares of :class:`~.vehicle.VehicleGeometry`.

The same arithmetic as the numpy reference functions of :mod:`.vehicle` (``force_angle``,
``load_shares``) for the contact points of rows of constant geometry, one compiled call each.
The wheel contact point and the gravity vector are :mod:`.vehicle`'s own functions
(:func:`~.vehicle.wheel_contact`, :func:`~.vehicle.gravity_components`), compiled.
"""
from __future__ import annotations

import math

import numpy as np

from ..model import fast
from .vehicle import gravity_components, wheel_contact


_wheel_contact = fast.twin(wheel_contact)
_gravity = fast.twin(gravity_components)


@fast._jit()
def _contacts(thetas, geo, out):
    """:func:`~.vehicle.wheel_contact` for rows geo = (sx, sy, pivot_x, wheel0_x, wheel0_y,
    track, r_wheel)."""
    for i in range(thetas.size):
        out[i, 0], out[i, 1], out[i, 2] = _wheel_contact(thetas[i], geo[i, 0], geo[i, 1], geo[i, 2], geo[i, 3],
                                                         geo[i, 4], geo[i, 5], geo[i, 6])


@fast._jit()
def _norm3(v0, v1, v2):
    return math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)

@fast._jit()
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

@fast._jit()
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


def tipover_margin(names, thetas, geo, com, roll, pitch, g, total_mass) -> float:
    """:meth:`~.vehicle.VehicleGeometry.tipover_margin` for the rows of ``names``."""
    return _tipover_kernel(thetas, geo, com, roll, pitch, g, total_mass)


def load_shares(names, thetas, geo, com, roll, pitch, g) -> list[float]:
    """:meth:`~.vehicle.VehicleGeometry.load_shares` for the rows of ``names``."""
    return _load_share_kernel(thetas, geo, com, roll, pitch, g).tolist()
