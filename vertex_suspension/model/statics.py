"""Quasi-static analysis: chapter 2's sum of moments and the exact member forces at rest.

* :func:`sum_of_moments` - eqs. 2.1-2.7 with the full-contribution assumption: the SEA is
  credited with the moment its SEE preload can hold (M_SEA, eq. 2.1, through the exact
  transmission of the lever and actuator), the GO spring with its moment (M_PS, eq. 2.3), and
  the wheel moment M_mass is eq. 2.6's conservative constant (``wheel_moment_margin`` times the
  swingarm length times the load per wheel). ``M_total >= 0`` over the travel means the SEE
  does not sag. The same sum with the kinematic wheel moment is reported beside it.
* :func:`quasi_static` - at each swingarm angle, the forces that hold the corner at rest:
  the SEE (or load-cell) force, the actuator force, the GO force, the lever angle phi (the SEE
  compresses once the demanded force exceeds its preload: 'pivot moved'), the actuator length,
  and the regime of Table 3.2. Every element of the model takes part, so candidate effects
  added by the diagnosis change the statics too.
* :func:`equilibrium` - the swingarm angle at which the corner rests for an actuator length.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from .dynamics import CornerModel, regime_number
from .elements import GOSpring, GravityLoad, dual_rate_force
from .params import CornerParams

Array = np.ndarray


@dataclass(frozen=True)
class MomentSum:
    theta: Array
    m_sea: Array            #: full-contribution SEA moment, eq. 2.1 [N m]
    m_ps: Array             #: parallel (GO) spring moment, eq. 2.3 [N m]
    m_mass: Array           #: conservative wheel moment, eq. 2.6 [N m]
    m_mass_kinematic: Array  #: exact wheel moment from the kinematics [N m]

    @property
    def m_total(self) -> Array:
        """eq. 2.7."""
        return self.m_sea + self.m_ps - self.m_mass

    @property
    def m_total_kinematic(self) -> Array:
        return self.m_sea + self.m_ps - self.m_mass_kinematic

    @property
    def stable(self) -> bool:
        return bool(np.all(self.m_total >= 0.0))

    @property
    def stable_kinematic(self) -> bool:
        return bool(np.all(self.m_total_kinematic >= 0.0))


def sum_of_moments(model: CornerModel, theta: Array) -> MomentSum:
    p: CornerParams = model.params
    theta = np.asarray(theta, float)
    g = model.geometry
    d0, _, _ = g.actuator_length(theta, np.zeros_like(theta))
    k = model.snapshot(theta, 0.0, d0, 0.0)
    m_sea = p.sea.preload_force * np.abs(k.delta_theta)
    m_ps = -GOSpring(p).generalized_force(k)
    r = p.rover
    n = r.wheels_in_contact
    load = (r.total_mass - n * r.unsprung_mass) / n * r.g
    m_mass = np.full_like(theta, r.wheel_moment_margin * r.swingarm_length * load)
    m_kin = GravityLoad(p).generalized_force(k)
    return MomentSum(theta, m_sea, m_ps, m_mass, m_kin)


@dataclass(frozen=True)
class QuasiStatic:
    theta: Array
    phi: Array
    d: Array
    member_force: Array     #: SEE or load-cell axial force, tension positive [N]
    actuator_force: Array   #: actuator axial force, tension positive [N]
    go_force: Array         #: GO spring force, compression positive [N]
    go_deflection: Array    #: [m]
    regime: Array           #: Table 3.2 case number
    sea_moment: Array       #: moment the SEA applies to the swingarm [N m]


def _static_force(model: CornerModel, theta: Array, phi: Array) -> Array:
    return model.generalized_force(model.snapshot_at_phi(theta, phi))


def quasi_static(model: CornerModel, theta: Array, iterations: int = 60) -> QuasiStatic:
    """Member forces at rest at each swingarm angle (vectorised bisection on phi)."""
    theta = np.atleast_1d(np.asarray(theta, float))
    p = model.params
    g = model.geometry
    # Grow the bracket outwards from phi = 0 until the static force changes sign: the root
    # nearest the strap-held position (far out the lever transmission folds over).
    lo = np.full_like(theta, np.nan)
    hi = np.full_like(theta, np.nan)
    for w in (0.01, 0.03, 0.1, 0.3, p.sea.phi_max, p.sea.phi_max + 0.2):
        a, b = np.full_like(theta, -min(w, 0.2)), np.full_like(theta, w)
        fa, fb = _static_force(model, theta, a), _static_force(model, theta, b)
        new = np.isnan(lo) & (np.sign(fa) != np.sign(fb))
        lo, hi = np.where(new, a, lo), np.where(new, b, hi)
    if np.any(np.isnan(lo)):
        bad = theta[np.isnan(lo)]
        raise ValueError("no quasi-static equilibrium of the lever at theta = "
                         f"{np.degrees(bad[:3]).round(2).tolist()} deg")
    f_lo = _static_force(model, theta, lo)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        f_mid = _static_force(model, theta, mid)
        same = np.sign(f_mid) == np.sign(f_lo)
        lo = np.where(same, mid, lo)
        f_lo = np.where(same, f_mid, f_lo)
        hi = np.where(same, hi, mid)
    phi = 0.5 * (lo + hi)
    d, d_theta, _ = g.actuator_length(theta, phi)
    k = model.snapshot_at_phi(theta, phi)
    forces = model.element_forces(k)
    member_c = forces["member_force"]
    # Everything but the SEA side, at rest: what the actuator must hold.
    sea_side = {"see_spring", "load_cell", "see_damping"}
    q_rest = sum((e.generalized_force(k) for e in model.elements if e.name not in sea_side),
                 np.zeros_like(theta))
    actuator_t = q_rest / d_theta
    go_f = dual_rate_force(k.go_deflection, p.go)
    pivot_moved = (k.see_delta > 0.0) if not p.load_cell else np.zeros_like(theta, bool)
    regime = regime_number(pivot_moved, k.go_deflection > p.go.crossover_deflection, member_c < 0.0)
    return QuasiStatic(theta, phi, d, -member_c, actuator_t, go_f, k.go_deflection, regime, -q_rest)


def equilibrium(model: CornerModel, d: float, samples: int = 400) -> float:
    """Stable rest angle for actuator length d (root of the static generalized force)."""
    lo, hi = model.params.rover.swingarm_range
    theta = np.linspace(lo - 0.05, hi + 0.05, samples)
    with np.errstate(invalid="ignore", divide="ignore"):   # unreachable samples are masked below
        q = model.generalized_force(model.snapshot(theta, 0.0, d, 0.0))
    ok = model.geometry.phi(theta, d).reachable & np.isfinite(q)
    idx = np.where(ok[:-1] & ok[1:] & (q[:-1] > 0.0) & (q[1:] <= 0.0))[0]
    if idx.size == 0:
        raise ValueError(f"no stable equilibrium for actuator length {d:.4f} m")

    def f(x: float) -> float:
        return float(model.generalized_force(model.snapshot(np.array(x), 0.0, d, 0.0)))

    i = idx[0]
    return float(brentq(f, theta[i], theta[i + 1], xtol=1e-13, rtol=1e-13))
