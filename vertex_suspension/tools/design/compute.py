"""Chapter 2.3.5 component search: the computation of ``vertex-suspension design``.

Report writing and the figure are in :mod:`.report`, the command line in :mod:`.cli`.

A structured grid search, as in section 2.3.5, over

* the placement of the adjustable mounts: the transfer lever's two arm points, the upper
  mounts of the linear actuator and of the SEE (``Prismatic_SEA.pivot_actSide`` and
  ``pivot_springSide``). The lever pivot stays where it is ("the pivot center of the SEA was
  fixed"). Each arm point sits on a standard weldable bracket: a *linear offset* along the
  as-built arm direction and a bracket *height* (standoff) perpendicular to it, taken from a
  short list of predetermined heights (:class:`DesignSpace`);
* the parallel (GO) spring: a single-rate spring (rate k, preload) or a dual-rate spring
  (upper and lower rate, preload, crossover deflection), over the chapter's ranges.

The lever is a rigid body that turns freely about its pivot, and the SEE keeps its strap
length (it is not the component being replaced). A new pair of arm points therefore fixes the
lever's *body*; the lever is then turned until the SEE sits at its strap length (phi = 0), and
the reported ``pivot_actSide``/``pivot_springSide`` are the arm vectors in that pose, the
convention of ``config/vertex.yaml``.

Every geometry passes the chapter's geometric checks or is dropped
(:func:`evaluate_geometry`): the SEE fits (a pose with the strap length exists), the actuator
stays within its stroke over the whole travel, the lever does not pass through toggle, the
lever points stay inside the SEA bay of the chassis, the GO damper stays within its stroke, and
the mirrored rear SEA of the same side keeps a clearance (the corner is mirrored about the
chassis mid-plane). Every spring passes its interlocks (:func:`spring_grid`). Each surviving
combination is judged by eq. 2.7 (the sum of moments with the full-contribution SEA moment) and
by the actuator constraint, the exact quasi-static actuator force within its +-2000 lbf rating
over the whole travel.

Vectorisation. M_total(theta) = M_SEA(theta; lever) + M_PS(theta; spring) - M_mass(theta; W):
the geometry part is computed once per mount placement and the spring part once per spring,
and the grid is their broadcast sum. The wheel moment and the weight of the sprung mass are
linear in the sprung mass m_s, so each combination reduces to a few numbers: the largest
sprung mass it holds stably, and the interval of sprung masses for which the actuator stays
within its rating (the exact quasi-static actuator force depends on the lever pose phi, which
depends on the load; :func:`evaluate_geometry` inverts that relation once per geometry and
swingarm angle into an interval of admissible loads). All weights are then chosen from the same
reductions. Every chosen configuration is re-checked with the physics core
(:func:`vertex_suspension.model.statics.sum_of_moments`, :func:`~vertex_suspension.model.statics.quasi_static`,
:func:`~vertex_suspension.model.kinematics.check_feasible`).

SI inside; inputs and outputs in the configuration's units (lbf, in, lbf/in, in lbf).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Sequence

import numpy as np

from ...model import units as u
from ...model.dynamics import CornerModel
from ...model.elements import dual_rate_force, see_member_force
from ...model.kinematics import Geometry, check_feasible
from ...model.params import ConfigError, CornerParams, rate_changeover_for
from ...model.params import crossover_deflection as gravity_offset_crossover_deflection
from ...model.statics import quasi_static, sum_of_moments

Array = np.ndarray

WHEEL_MOMENTS = ("conservative", "kinematic")
KINDS = ("single", "dual")
#: a crossover deflection beyond any stroke: the dual-rate law then has a single rate
NO_CROSSOVER = 1.0e3
#: length tolerance of the actuator stroke check, as in kinematics.check_feasible [m]
LENGTH_TOL = 0.001 * u.IN


# ---------------------------------------------------------------------------------------------
# The search space
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DesignSpace:
    """Grid and bounds of the search, in the configuration's units (in, lbf/in, lbf).

    Lever brackets: each arm point is ``(r0 + offset) e + height n`` in the lever body, with e
    the as-built arm direction, n its normal (e turned +90 deg) and r0 the as-built arm
    length. The default offsets give actuator arms of 2.2-5.7 in and spring arms of
    4.9-11.9 in (as built: 3.73 and 7.87 in); the bracket heights are the standoffs of a
    flush mount and of a 1 in bracket on either side.

    SEA bay: over the lever's whole range of motion (from the pose at which the actuator
    reaches its rating in tension to the upper bushing stop ``phi_max``) the lever points stay
    inside the box ``bay_x_in`` x ``bay_y_in`` of frame 0. The box encloses the as-built lever
    with 2-5 in of room; its top, 34 in, is 2.4 in above the highest chassis mount of the
    model (the GO chassis mount), taken as the chassis top rail.

    Mirror check: the rear SEA of the same side is this corner mirrored about the chassis
    mid-plane, which lies half the wheelbase (``Rover.chassis_size[1]``) behind the wheel
    centre at the caster reference angle. The SEE and lever centre lines of the two corners
    keep ``clearance_in`` apart in the side view.
    """

    n_theta: int = 60
    act_offsets_in: tuple[float, ...] = (-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)
    act_heights_in: tuple[float, ...] = (-1.0, 0.0, 1.0)
    spring_offsets_in: tuple[float, ...] = (-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0, 4.0)
    spring_heights_in: tuple[float, ...] = (-1.0, 0.0, 1.0)
    bay_x_in: tuple[float, float] = (-14.0, 8.0)
    bay_y_in: tuple[float, float] = (12.0, 34.0)
    min_arm_in: float = 1.5
    clearance_in: float = 2.0
    rates_lbf_per_in: tuple[float, ...] = tuple(float(k) for k in range(100, 501, 50))
    preload_max_in: float = 6.0
    preload_step_in: float = 0.25
    crossover_max_in: float = 10.0
    crossover_step_in: float = 0.25
    phi_scan: tuple[float, int] = (-0.5, 97)   #: lowest lever angle [rad] and samples of the rating scan

    @staticmethod
    def small() -> "DesignSpace":
        """A coarse grid for tests and quick looks (same bounds, fewer points)."""
        return DesignSpace(n_theta=31, act_offsets_in=(-1.0, 0.0, 1.0), act_heights_in=(0.0,),
                           spring_offsets_in=(-2.0, 0.0, 2.0, 4.0), spring_heights_in=(0.0,),
                           rates_lbf_per_in=(100.0, 200.0, 300.0, 400.0, 500.0),
                           preload_step_in=1.0, crossover_step_in=2.0)

    def preloads(self) -> Array:
        return np.arange(0.0, self.preload_max_in + 1e-9, self.preload_step_in) * u.IN

    def crossovers(self) -> Array:
        """Crossover deflections: the grid step up to the maximum (0 itself is refused)."""
        return np.arange(self.crossover_step_in, self.crossover_max_in + 1e-9, self.crossover_step_in) * u.IN


def weights_default() -> list[float]:
    """Total vehicle weights of chapter 2.3.3: 1800 to 3600 lbf in 100 lbf steps."""
    return [float(w) for w in range(1800, 3601, 100)]


def sprung_mass_for_weight(p: CornerParams, weight_lbf: float) -> float:
    """Whole-rover sprung mass [kg] for a total weight: unsprung and swingarms stay fixed."""
    r = p.rover
    m_s = weight_lbf * u.LB_MASS - 4.0 * (r.unsprung_mass + r.swingarm_mass)
    if m_s <= 0.0:
        raise ConfigError(f"total weight {weight_lbf} lbf is below the four wheels and swingarms")
    return m_s


def travel(p: CornerParams, n: int) -> Array:
    lo, hi = p.rover.swingarm_range
    return np.linspace(lo, hi, n)


def wheel_moment_coefficients(p: CornerParams, theta: Array, mode: str) -> tuple[Array, Array]:
    """The wheel moment of the stability criterion as ``a(theta) + b(theta) m_s`` [N m, N m/kg].

    ``conservative``: eq. 2.6, the margin times the swingarm length times the load per wheel,
    (m_total - n m_us) / n with m_total = m_s + 4 (m_us + m_sw). ``kinematic``: the exact
    moment of the weight (:class:`~vertex_suspension.model.elements.GravityLoad`).
    """
    r = p.rover
    theta = np.asarray(theta, float)
    if mode == "conservative":
        n = r.wheels_in_contact
        arm = r.wheel_moment_margin * r.swingarm_length * r.g
        a = arm * (4.0 * r.swingarm_mass + (4.0 - n) * r.unsprung_mass) / n
        return np.full_like(theta, a), np.full_like(theta, arm / n)
    if mode == "kinematic":
        return gravity_coefficients(p, theta)
    raise ValueError(f"unknown wheel moment {mode!r}; choose from {WHEEL_MOMENTS}")


def gravity_coefficients(p: CornerParams, theta: Array) -> tuple[Array, Array]:
    """Generalized force of the weight on theta as ``a(theta) + b(theta) m_s`` (GravityLoad)."""
    g = Geometry.from_params(p)
    wx, _ = g.wheel_centre(theta)
    cx, _ = g.swingarm_com(theta)
    r = p.rover
    return r.g * r.swingarm_mass * (wx - cx), r.g * p.load_share * wx


# ---------------------------------------------------------------------------------------------
# Lever geometries
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LeverGrid:
    """Candidate transfer-lever bodies and their strap-length poses (SI, shape (G,))."""

    act_offset: Array
    act_height: Array
    spring_offset: Array
    spring_height: Array
    p2a: Array               #: (G, 2) actuator-side arm vector at phi = 0
    p2s: Array               #: (G, 2) spring-side arm vector at phi = 0
    rotation: Array          #: lever turned from the as-built pose to fit the SEE [rad]
    see_fits: Array          #: a pose with the SEE at its strap length exists
    sense: Array
    branch: Array
    see_length0: Array

    def __len__(self) -> int:
        return int(self.act_offset.size)

    def params(self, p: CornerParams, i: int) -> CornerParams:
        """The corner with lever ``i`` fitted."""
        return p.with_values(**{"sea.pivot_act_side": (float(self.p2a[i, 0]), float(self.p2a[i, 1])),
                                "sea.pivot_spring_side": (float(self.p2s[i, 0]), float(self.p2s[i, 1]))})


def _wrap(a: Array) -> Array:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _rot(a: Array, x: Array, y: Array) -> tuple[Array, Array]:
    c, s = np.cos(a), np.sin(a)
    return x * c - y * s, x * s + y * c


def lever_grid(p: CornerParams, space: DesignSpace) -> LeverGrid:
    """Every bracket combination of the two arm points, posed with the SEE at its strap length."""
    sea = p.sea
    ua0, us0 = np.array(sea.pivot_act_side), np.array(sea.pivot_spring_side)
    ra0, rs0 = np.hypot(*ua0), np.hypot(*us0)
    ea, es = ua0 / ra0, us0 / rs0
    na, ns = np.array([-ea[1], ea[0]]), np.array([-es[1], es[0]])
    grids = np.meshgrid(np.asarray(space.act_offsets_in) * u.IN, np.asarray(space.act_heights_in) * u.IN,
                        np.asarray(space.spring_offsets_in) * u.IN, np.asarray(space.spring_heights_in) * u.IN,
                        indexing="ij")
    oa, ha, os_, hs = (gr.ravel() for gr in grids)
    ua = (ra0 + oa)[:, None] * ea + ha[:, None] * na          # lever body, as-built orientation
    us = (rs0 + os_)[:, None] * es + hs[:, None] * ns
    # Turn the lever about its pivot until |P0 + R us - S| equals the SEE strap length.
    p0, s_low = np.array(sea.pivot_mount), np.array(sea.lower_spring_mount_xy)
    v = s_low - p0
    dv = np.hypot(*v)
    rs = np.hypot(us[:, 0], us[:, 1])
    length = sea.uncompressed_length
    c = (rs**2 + dv**2 - length**2) / (2.0 * rs * dv)
    fits = (np.abs(c) <= 1.0) & (rs > 0.0)
    side = 1.0 if _wrap(np.arctan2(us0[1], us0[0]) - np.arctan2(v[1], v[0])) >= 0 else -1.0
    target = np.arctan2(v[1], v[0]) + side * np.arccos(np.clip(c, -1.0, 1.0))
    alpha = np.where(fits, _wrap(target - np.arctan2(us[:, 1], us[:, 0])), 0.0)
    p2a = np.stack(_rot(alpha, ua[:, 0], ua[:, 1]), axis=1)
    p2s = np.stack(_rot(alpha, us[:, 0], us[:, 1]), axis=1)
    # sense, branch and strap length of each pose, from the physics core (setup only).
    sense = np.ones(len(oa))
    branch = np.ones(len(oa))
    l0 = np.full(len(oa), length)
    for i in range(len(oa)):
        if not fits[i]:
            continue
        try:
            g = Geometry.from_params(p.with_values(**{"sea.pivot_act_side": tuple(p2a[i]),
                                                      "sea.pivot_spring_side": tuple(p2s[i])}))
        except ConfigError:
            fits[i] = False
            continue
        sense[i], branch[i], l0[i] = g.sense, g.branch, g.see_length0
    return LeverGrid(oa, ha, os_, hs, p2a, p2s, alpha, fits, sense, branch, l0)


def _batched(base: Geometry, lever: LeverGrid, ndim: int) -> Geometry:
    """The core's Geometry with array-valued lever fields, shaped (G, 1, ...) to broadcast."""
    shape = (-1,) + (1,) * (ndim - 1)
    col = lambda a: np.asarray(a, float).reshape(shape)  # noqa: E731
    return dataclasses.replace(base, p2a=(col(lever.p2a[:, 0]), col(lever.p2a[:, 1])),
                               p2s=(col(lever.p2s[:, 0]), col(lever.p2s[:, 1])),
                               sense=col(lever.sense), branch=col(lever.branch),
                               see_length0=col(lever.see_length0))


def _seg_point(px: Array, py: Array, ax: Array, ay: Array, bx: Array, by: Array) -> Array:
    """Distance from points P to segments AB (broadcasting)."""
    dx, dy = bx - ax, by - ay
    den = dx * dx + dy * dy
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / np.where(den > 0, den, 1.0), 0.0, 1.0)
    return np.hypot(px - ax - t * dx, py - ay - t * dy)


def segment_distance(a: tuple[Array, Array], b: tuple[Array, Array],
                     c: tuple[Array, Array], d: tuple[Array, Array]) -> Array:
    """Shortest distance between segments AB and CD in the plane (0 where they cross)."""
    (ax, ay), (bx, by), (cx, cy), (dx, dy) = a, b, c, d
    dist = np.minimum(np.minimum(_seg_point(ax, ay, cx, cy, dx, dy), _seg_point(bx, by, cx, cy, dx, dy)),
                      np.minimum(_seg_point(cx, cy, ax, ay, bx, by), _seg_point(dx, dy, ax, ay, bx, by)))

    def orient(px, py, qx, qy, rx, ry):
        return np.sign((qx - px) * (ry - py) - (qy - py) * (rx - px))

    o1, o2 = orient(ax, ay, bx, by, cx, cy), orient(ax, ay, bx, by, dx, dy)
    o3, o4 = orient(cx, cy, dx, dy, ax, ay), orient(cx, cy, dx, dy, bx, by)
    crossing = (o1 * o2 < 0) & (o3 * o4 < 0)
    return np.where(crossing, 0.0, dist)


def mid_plane_x(p: CornerParams) -> float:
    """x of the chassis mid-plane in frame 0: half the wheelbase behind the wheel centre
    at the caster reference angle (where the wheelbase of ``Rover.chassis_size`` holds)."""
    g = Geometry.from_params(p)
    wx, _ = g.wheel_centre(np.array(p.rover.caster_reference_angle))
    return float(wx) - 0.5 * p.rover.chassis_size[1]


def go_stroke_check(p: CornerParams, theta: Array) -> tuple[bool, float, float]:
    """GO damper within its stroke over the travel: (ok, min, max deflection [m])."""
    g = Geometry.from_params(p)
    length, _ = g.go_length(theta)
    defl = p.go.uncompressed_length - length
    return bool(defl.min() >= 0.0 and defl.max() <= p.go.travel), float(defl.min()), float(defl.max())


@dataclass(frozen=True)
class GeometryEval:
    """Geometric checks and the geometry-only parts of the sum of moments, per lever (G,)."""

    theta: Array
    lever: LeverGrid
    checks: dict[str, Array]      #: name -> (G,) bool
    m_sea: Array                  #: (G, T) full-contribution SEA moment, eq. 2.1 [N m]
    q_lo: Array                   #: (G, T) lowest load the actuator holds within its rating [N m]
    q_hi: Array                   #: (G, T) highest load [N m]
    clearance: Array              #: (G,) to the mirrored rear SEA [m]
    actuator_range: Array         #: (G, 2) actuator length needed over the travel at phi = 0 [m]
    phi_envelope: Array           #: (G, 2) lever angles the bay and mirror checks covered [rad]
    phi_limits: Array             #: (G, T, 2) lever angles at the two ends of the admissible loads [rad]

    @property
    def ok(self) -> Array:
        out = np.ones(len(self.lever), bool)
        for v in self.checks.values():
            out &= v
        return out


def actuator_tension(g: Geometry, sea: Any, theta: Array, phi: Array) -> Array:
    """Actuator force (tension +) that holds the lever at phi against the SEE [N].

    Lever balance by virtual work: T = -F_SEE(delta(phi)) (d delta/d phi) / (d d/d phi).
    With T times d d/d theta = the load it carries this is the quasi-static force of
    :func:`vertex_suspension.model.statics.quasi_static`.
    """
    _, _, d_phi = g.actuator_length(theta, phi)
    delta, delta_phi = g.see_deflection(phi)
    return -see_member_force(delta, sea) * delta_phi / d_phi


def evaluate_geometry(p: CornerParams, lever: LeverGrid, theta: Array, space: DesignSpace) -> GeometryEval:
    """Geometric checks of every lever over the travel, M_SEA, and the actuator's load interval."""
    sea = p.sea
    base = Geometry.from_params(p)
    g2 = _batched(base, lever, 2)
    n_g = len(lever)
    th = theta[None, :]
    checks: dict[str, Array] = {"see_fits": lever.see_fits.copy()}
    ra = np.hypot(lever.p2a[:, 0], lever.p2a[:, 1])
    rs = np.hypot(lever.p2s[:, 0], lever.p2s[:, 1])
    checks["arm_lengths"] = (ra >= space.min_arm_in * u.IN) & (rs >= space.min_arm_in * u.IN)
    zero = np.zeros((n_g, theta.size))
    d0, d_theta0, d_phi0 = g2.actuator_length(th, zero)
    checks["actuator_stroke"] = ((d0.min(axis=1) >= sea.min_length - LENGTH_TOL)
                                 & (d0.max(axis=1) <= sea.max_length + LENGTH_TOL))
    _, delta_phi0 = g2.see_deflection(zero)
    no_toggle = ((np.abs(d_phi0) >= 1e-3 * ra[:, None]).all(axis=1) & (np.ptp(np.sign(d_phi0), axis=1) == 0)
                 & (np.abs(d_theta0) >= 1e-4).all(axis=1) & (delta_phi0 > 0).all(axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        m_sea = sea.preload_force * np.abs(delta_phi0 * d_theta0 / d_phi0)

    # Actuator rating. At rest the actuator holds the load q (everything but the SEA side) with
    # T = q / (d d/d theta), and the lever sits where the SEE balances T (actuator_tension).
    # Scan the lever angle outwards from the strap-held pose phi = 0 on both sides, up to the
    # first pose where T reaches its rating or where the load-to-pose relation stops being
    # one-to-one (beyond it the lever has no nearby equilibrium: it snaps). The loads between
    # the two limits are the ones the actuator holds within its rating.
    phi_lo, n_phi = space.phi_scan
    n_neg = max(2, int(round(n_phi * -phi_lo / (sea.phi_max - phi_lo))))
    phis = np.concatenate([np.linspace(phi_lo, 0.0, n_neg), np.linspace(0.0, sea.phi_max, n_phi - n_neg + 1)[1:]])
    i0 = n_neg - 1                                   # phis[i0] == 0
    g3 = _batched(base, lever, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_s = actuator_tension(g3, sea, theta[None, :, None], phis[None, None, :])
        _, d_theta_s, _ = g3.actuator_length(theta[None, :, None], phis[None, None, :])
    q_s = t_s * d_theta_s
    st, sq = np.sign(np.diff(t_s, axis=-1)), np.sign(np.diff(q_s, axis=-1))
    s0, q0 = st[..., i0:i0 + 1], sq[..., i0:i0 + 1]
    good = (st == s0) & (sq == q0) & (s0 != 0) & (q0 != 0)        # (G, T, n_phi - 1) intervals
    rating = sea.actuator_force_rating
    j = np.arange(n_phi - 1)
    limits = []
    for side in (-1, 1):                     # -1: phi < 0 (strap side), +1: phi > 0 (SEE compressing)
        level = side * s0[..., 0] * rating    # T moves towards this rating on this side
        f = t_s - level[..., None]
        cross = np.sign(f[..., :-1]) * np.sign(f[..., 1:]) <= 0.0
        on_side = (j < i0) if side < 0 else (j >= i0)
        order = (i0 - 1 - j) if side < 0 else (j - i0)            # distance from phi = 0
        big = n_phi + 1
        first_bad = np.where(~good & on_side, order, big).min(axis=-1)
        first_cross = np.where(cross & on_side, order, big).min(axis=-1)
        use_root = first_cross < first_bad
        # sample index where the monotone range ends (last good sample), or the bracket start
        if side < 0:
            j_bad_sample = np.clip(i0 - first_bad, 0, n_phi - 1)
            j_cross = np.clip(i0 - 1 - first_cross, 0, n_phi - 2)
        else:
            j_bad_sample = np.clip(i0 + first_bad, 0, n_phi - 1)
            j_cross = np.clip(i0 + first_cross, 0, n_phi - 2)
        a, b = phis[j_cross], phis[j_cross + 1]
        fa = np.take_along_axis(t_s, j_cross[..., None], -1)[..., 0] - level
        for _ in range(48):                  # bisection inside the bracketing interval
            m = 0.5 * (a + b)
            with np.errstate(divide="ignore", invalid="ignore"):
                fm = actuator_tension(g2, sea, th, m) - level
            left = np.sign(fm) == np.sign(fa)
            a, fa, b = np.where(left, m, a), np.where(left, fm, fa), np.where(left, b, m)
        limits.append(np.where(use_root, 0.5 * (a + b), phis[j_bad_sample]))
    with np.errstate(divide="ignore", invalid="ignore"):
        q_limit = [actuator_tension(g2, sea, th, ph) * g2.actuator_length(th, ph)[1] for ph in limits]
    q_lo, q_hi = np.minimum(*q_limit), np.maximum(*q_limit)
    checks["no_toggle"] = (no_toggle & (s0 != 0).all(axis=(1, 2)) & (q0 != 0).all(axis=(1, 2))
                           & np.isfinite(q_lo).all(axis=1) & np.isfinite(q_hi).all(axis=1)
                           & (q_hi > q_lo).all(axis=1))
    phi_limits = np.stack(limits, axis=-1)   # (G, T, 2): strap-side and compression-side limits

    # Envelope of the lever over its motion: from the most stretched pose to the stop phi_max.
    env_lo = np.minimum(np.where(np.isfinite(limits[0]), limits[0], 0.0).min(axis=1), 0.0)
    env = env_lo[:, None] + (sea.phi_max - env_lo)[:, None] * np.linspace(0.0, 1.0, 7)[None, :]
    pax, pay = g2.lever_act_point(env)
    psx, psy = g2.lever_spring_point(env)
    (bx0, bx1), (by0, by1) = (np.asarray(space.bay_x_in) * u.IN, np.asarray(space.bay_y_in) * u.IN)
    inside_bay = lambda x, y: ((x >= bx0) & (x <= bx1) & (y >= by0) & (y <= by1)).all(axis=1)  # noqa: E731
    checks["chassis_bay"] = inside_bay(pax, pay) & inside_bay(psx, psy)
    # Mirrored rear SEA: SEE and lever centre lines of both corners.
    xm = mid_plane_x(p)
    p0x, p0y = base.lever_pivot
    sx, sy = base.see_lower
    front = [((np.full_like(psx, sx), np.full_like(psy, sy)), (psx, psy)),
             ((np.full_like(psx, p0x), np.full_like(psy, p0y)), (psx, psy)),
             ((np.full_like(pax, p0x), np.full_like(pay, p0y)), (pax, pay))]
    fa_ = [np.concatenate([s[k][c] for s in front], axis=1) for k in (0, 1) for c in (0, 1)]
    ax_, ay_, bx_, by_ = fa_          # (G, 3 n_e) segment end points
    mx = lambda x: 2.0 * xm - x       # noqa: E731
    dist = segment_distance((ax_[:, :, None], ay_[:, :, None]), (bx_[:, :, None], by_[:, :, None]),
                            (mx(ax_)[:, None, :], ay_[:, None, :]), (mx(bx_)[:, None, :], by_[:, None, :]))
    clearance = dist.reshape(n_g, -1).min(axis=1)
    checks["no_interference"] = clearance >= space.clearance_in * u.IN
    go_ok, _, _ = go_stroke_check(p, theta)
    checks["go_stroke"] = np.full(n_g, go_ok)
    # invalid geometries: keep their arrays finite so that nothing downstream sees NaN
    bad = ~np.all([c for c in checks.values()], axis=0)
    m_sea = np.where(bad[:, None], 0.0, m_sea)
    q_lo = np.where(bad[:, None], 0.0, q_lo)
    q_hi = np.where(bad[:, None], 0.0, q_hi)
    return GeometryEval(theta, lever, checks, m_sea, q_lo, q_hi, clearance,
                        np.stack([d0.min(axis=1), d0.max(axis=1)], axis=1),
                        np.stack([env[:, 0], env[:, -1]], axis=1), phi_limits)


# ---------------------------------------------------------------------------------------------
# Springs
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SpringGrid:
    """Parallel-spring candidates (SI, shape (S,)). A single-rate spring of rate k uses the
    dual-rate law with k_eq = k and no crossover inside the stroke."""

    kind: str
    k_upper: Array
    k_lower: Array
    k_eq: Array
    preload: Array
    crossover_deflection: Array   #: damper deflection at crossover (NO_CROSSOVER for single)
    rate_changeover: Array        #: crossover ring distance d_CRs from eq. 3.20 (NaN for single)
    ok: Array                     #: interlocks passed

    def __len__(self) -> int:
        return int(self.preload.size)

    def law(self, idx: Any = slice(None)) -> SimpleNamespace:
        """The fields :func:`~vertex_suspension.model.elements.dual_rate_force` reads, as columns."""
        col = lambda a: np.asarray(a[idx], float)[:, None]  # noqa: E731
        return SimpleNamespace(k_eq=col(self.k_eq), preload=col(self.preload),
                               crossover_deflection=col(self.crossover_deflection), k_lower=col(self.k_lower))

    def go_params(self, p: CornerParams, i: int) -> CornerParams:
        """The corner with spring ``i`` fitted to the GO damper.

        A single-rate spring of rate k is set up as two springs of 2k in series (k_eq = k) with
        the crossover rings at the top of the thread, so the crossover lies beyond the stroke.
        """
        if self.kind == "single":
            k = float(self.k_eq[i])
            vals = {"go.k_upper": 2.0 * k, "go.k_lower": 2.0 * k, "go.preload": float(self.preload[i]),
                    "go.rate_changeover": 0.0}
        else:
            vals = {"go.k_upper": float(self.k_upper[i]), "go.k_lower": float(self.k_lower[i]),
                    "go.preload": float(self.preload[i]), "go.rate_changeover": float(self.rate_changeover[i])}
        return p.with_values(**vals)

    def describe(self, i: int) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind, "preload_in": round(float(self.preload[i] / u.IN), 4)}
        if self.kind == "single":
            out["rate_lbf_per_in"] = round(float(self.k_eq[i] / u.LBF_PER_IN), 3)
        else:
            out.update({"k_upper_lbf_per_in": round(float(self.k_upper[i] / u.LBF_PER_IN), 3),
                        "k_lower_lbf_per_in": round(float(self.k_lower[i] / u.LBF_PER_IN), 3),
                        "crossover_deflection_in": round(float(self.crossover_deflection[i] / u.IN), 4),
                        "rate_changeover_in": round(float(self.rate_changeover[i] / u.IN), 4)})
        return out


def ring_distance(go: Any, k_upper: Array, k_lower: Array, preload: Array, x_c: Array) -> Array:
    """Crossover ring distance d_CRs that gives crossover deflection x_c: eq. 3.20 solved the
    other way (:func:`~vertex_suspension.model.params.rate_changeover_for`)."""
    return rate_changeover_for(go, k_upper, k_lower, preload, x_c)


def dual_rate_interlocks(go: Any, k_upper: Array, k_lower: Array, preload: Array, ring: Array) -> dict[str, Array]:
    """The checks a set of dual-rate damper settings must pass: exactly those the configuration
    applies to the same settings (:func:`vertex_suspension.model.params.parse_config`), so that
    a setting the tools refuse is one a configuration file refuses, and the other way round.

    The crossover deflection of eq. 3.20 (errata 2) must be positive (the slider clears the
    crossover rings at rest), the rings sit on the thread (d_CRs >= 0), the rates are positive
    and the preload is not negative. A crossover beyond the stroke is admissible: the rings are
    never reached and the spring acts at its series rate over the whole travel (the single-rate
    springs of :func:`spring_grid` are set up this way); :func:`dual_rate_notes` reports it.
    """
    x_c = gravity_offset_crossover_deflection(go, k_upper, k_lower, preload, ring)
    return {"crossover_positive": x_c > 0.0,
            "rings_on_thread": ring >= 0.0,
            "rates_positive": (k_upper > 0.0) & (k_lower > 0.0),
            "preload_nonnegative": preload >= 0.0}


def dual_rate_notes(go: Any, k_upper: Array, k_lower: Array, preload: Array, ring: Array) -> dict[str, Array]:
    """Facts about admissible settings that change how the damper works but refuse nothing:
    ``crossover_in_stroke`` (the rings are reached inside the damper's stroke) and
    ``rings_below_preload_rings`` (d_CRs >= preload_zero_line + preload; neither the dissertation
    nor the configuration makes it a rule)."""
    x_c = gravity_offset_crossover_deflection(go, k_upper, k_lower, preload, ring)
    return {"crossover_in_stroke": x_c <= go.travel,
            "rings_below_preload_rings": ring >= go.preload_zero_line + preload}


def spring_grid(p: CornerParams, kind: str, space: DesignSpace) -> SpringGrid:
    """The chapter's spring grid: preload 0-6 in, crossover 0-10 in, rates 100-500 lbf/in."""
    rates = np.asarray(space.rates_lbf_per_in, float) * u.LBF_PER_IN
    pre = space.preloads()
    if kind == "single":
        k, xp = (a.ravel() for a in np.meshgrid(rates, pre, indexing="ij"))
        n = k.size
        return SpringGrid("single", k, k, k, xp, np.full(n, NO_CROSSOVER), np.full(n, np.nan),
                          (k > 0) & (xp >= 0) & (xp <= space.preload_max_in * u.IN + 1e-12))
    if kind != "dual":
        raise ValueError(f"unknown spring kind {kind!r}")
    k1, k2, xp, xc = (a.ravel() for a in np.meshgrid(rates, rates, pre, space.crossovers(), indexing="ij"))
    keq = 1.0 / (1.0 / k1 + 1.0 / k2)
    ring = ring_distance(p.go, k1, k2, xp, xc)
    locks = dual_rate_interlocks(p.go, k1, k2, xp, ring)
    return SpringGrid("dual", k1, k2, keq, xp, xc, ring, np.all(list(locks.values()), axis=0))


def spring_moments(p: CornerParams, springs: SpringGrid, theta: Array) -> Array:
    """M_PS of eq. 2.3 for every spring over theta, (S, T) [N m]."""
    g = Geometry.from_params(p)
    length, dl = g.go_length(theta)
    x = p.go.uncompressed_length - length
    return -dual_rate_force(x[None, :], springs.law()) * dl[None, :]


# ---------------------------------------------------------------------------------------------
# The search
# ---------------------------------------------------------------------------------------------
@dataclass
class Best:
    peak: float = np.inf          #: peak M_total [N m]
    geometry: int = -1
    spring: int = -1
    n_stable: int = 0             #: stable combinations (any actuator force)
    n_feasible: int = 0           #: stable and within the actuator rating


@dataclass
class SearchResult:
    weights_lbf: list[float]
    mode: str
    theta: Array
    geometry: GeometryEval
    springs: dict[str, SpringGrid]
    best: dict[str, list[Best]]
    seconds: float
    counts: dict[str, Any] = field(default_factory=dict)


def _select(best: list[Best], m_s: Array, ms_stab: Array, act_lo: Array, act_hi: Array, ok: Array,
            peak0: Array | None, exact_peak, g_index: Array, s_count: int, w_max: Array) -> None:
    """Update the best combination per weight from one chunk of reductions (shape (c, S))."""
    for k, m in enumerate(m_s):
        stable = ok & (ms_stab >= m)
        feas = stable & (act_lo <= m) & (act_hi >= m)
        best[k].n_stable += int(stable.sum())
        nf = int(feas.sum())
        best[k].n_feasible += nf
        if nf == 0:
            continue
        flat = np.flatnonzero(feas)
        if exact_peak is None:                    # constant wheel moment: peak = max M_sup - M_w
            vals = peak0.ravel()[flat] - w_max[k]
            i = int(np.argmin(vals))
            cand = [(float(vals[i]), flat[i])]
        else:                                     # theta-dependent wheel moment: bound, then exact
            lb = peak0.ravel()[flat] - w_max[k]
            order = np.argsort(lb, kind="stable")
            cand = []
            cur = best[k].peak
            for start in range(0, order.size, 4096):
                sel = flat[order[start:start + 4096]]
                if lb[order[start]] >= cur:
                    break
                vals = exact_peak(sel // s_count, sel % s_count, m)
                i = int(np.argmin(vals))
                if vals[i] < cur:
                    cur = float(vals[i])
                    cand.append((cur, sel[i]))
        for val, fi in cand:
            if val < best[k].peak:
                best[k].peak, best[k].geometry, best[k].spring = val, int(g_index[fi // s_count]), int(fi % s_count)


@dataclass(frozen=True)
class Loads:
    """The weight-dependent terms of one search, linear in the sprung mass m_s.

    Wheel moment of the criterion ``a_w + b_w m_s`` and generalized force of the weight
    ``a_k + b_k m_s`` (what the actuator holds together with the GO spring), over theta.
    """

    a_w: Array
    b_w: Array
    a_k: Array
    b_k: Array

    @staticmethod
    def of(p: CornerParams, theta: Array, mode: str) -> "Loads":
        aw, bw = wheel_moment_coefficients(p, theta, mode)
        ak, bk = gravity_coefficients(p, theta)
        if not (np.all(bw > 0) and np.all(bk > 0)):
            raise ConfigError("Rover: the wheel lies behind the swingarm pivot somewhere in the travel; "
                              "the weight no longer loads the suspension monotonically")
        return Loads(aw, bw, ak, bk)

    @property
    def constant(self) -> bool:
        return bool(np.ptp(self.b_w) == 0 and np.ptp(self.a_w) == 0)


def reductions(m_sea: Array, q_lo: Array, q_hi: Array, m_ps: Array, loads: Loads,
               scaled: tuple[Array, Array] | None = None) -> dict[str, Array]:
    """Per (geometry, spring) pair, the numbers that decide every weight (shape (G, S)).

    * ``ms_stable``: the largest sprung mass with M_total >= 0 over the travel
      (min over theta of (M_SEA + M_PS - a_w) / b_w, as b_w > 0);
    * ``ms_act_lo``, ``ms_act_hi``: the sprung masses for which the load the actuator holds,
      a_k + b_k m_s - M_PS, stays inside its admissible interval [q_lo, q_hi] at every angle;
    * ``peak0``: max over theta of M_SEA + M_PS (the peak of M_total is peak0 - M_mass for a
      constant wheel moment).
    Inputs: m_sea, q_lo, q_hi (G, T); m_ps (S, T); ``scaled`` optionally caches
    (m_ps / b_w, m_ps / b_k).
    """
    lw = loads
    ps_w, ps_k = scaled if scaled is not None else (m_ps / lw.b_w, m_ps / lw.b_k)
    ms_stable = (((m_sea - lw.a_w) / lw.b_w)[:, None, :] + ps_w[None]).min(axis=2)
    act_lo = (((q_lo - lw.a_k) / lw.b_k)[:, None, :] + ps_k[None]).max(axis=2)
    act_hi = (((q_hi - lw.a_k) / lw.b_k)[:, None, :] + ps_k[None]).min(axis=2)
    peak0 = (m_sea[:, None, :] + m_ps[None]).max(axis=2)
    return {"ms_stable": ms_stable, "ms_act_lo": act_lo, "ms_act_hi": act_hi, "peak0": peak0}


def search(p: CornerParams, space: DesignSpace | None = None, weights_lbf: Sequence[float] | None = None,
           mode: str = "conservative", kinds: Sequence[str] = KINDS, chunk_elements: int = 4_000_000) -> SearchResult:
    """Run the grid search for every weight; the geometry is evaluated once for all springs."""
    if mode not in WHEEL_MOMENTS:
        raise ValueError(f"unknown wheel moment {mode!r}; choose from {WHEEL_MOMENTS}")
    t0 = time.perf_counter()
    space = space or DesignSpace()
    weights = [float(w) for w in (weights_lbf if weights_lbf is not None else weights_default())]
    p = p.replace(load_cell=False)            # the design is for the SEE-fitted suspension
    theta = travel(p, space.n_theta)
    lever = lever_grid(p, space)
    geo = evaluate_geometry(p, lever, theta, space)
    valid = np.flatnonzero(geo.ok)
    m_s = np.array([sprung_mass_for_weight(p, w) for w in weights])
    loads = Loads.of(p, theta, mode)
    w_max = np.max(loads.a_w[None, :] + loads.b_w[None, :] * m_s[:, None], axis=1)       # (W,)
    a_sea, q_lo, q_hi = geo.m_sea[valid], geo.q_lo[valid], geo.q_hi[valid]
    springs, best = {}, {}
    for kind in kinds:
        sg = spring_grid(p, kind, space)
        springs[kind] = sg
        b = spring_moments(p, sg, theta)
        scaled = (b / loads.b_w, b / loads.b_k)
        best[kind] = [Best() for _ in weights]
        n_s = len(sg)
        chunk = max(1, chunk_elements // max(1, n_s * theta.size))
        for c0 in range(0, valid.size, chunk):
            sl = slice(c0, min(c0 + chunk, valid.size))
            red = reductions(a_sea[sl], q_lo[sl], q_hi[sl], b, loads, scaled)
            exact = None
            if not loads.constant:
                a_c = a_sea[sl]

                def exact(gi, si, m, a_c=a_c):
                    return (a_c[gi] + b[si] - (loads.a_w + loads.b_w * m)[None, :]).max(axis=1)
            okc = np.broadcast_to(sg.ok[None, :], red["peak0"].shape)
            _select(best[kind], m_s, red["ms_stable"], red["ms_act_lo"], red["ms_act_hi"], okc, red["peak0"],
                    exact, valid[sl], n_s, w_max)
    counts = {"geometries": len(lever), "geometries_ok": int(valid.size),
              "geometry_checks_failed": {k: int((~v).sum()) for k, v in geo.checks.items()},
              "springs": {k: len(s) for k, s in springs.items()},
              "springs_ok": {k: int(s.ok.sum()) for k, s in springs.items()}}
    return SearchResult(weights, mode, theta, geo, springs, best, time.perf_counter() - t0, counts)


# ---------------------------------------------------------------------------------------------
# Configurations, verification with the physics core
# ---------------------------------------------------------------------------------------------
def configuration(p: CornerParams, res: SearchResult, kind: str, k: int) -> CornerParams | None:
    """The corner (SEE fitted) of the best ``kind`` configuration for weight ``k``."""
    b = res.best[kind][k]
    if b.geometry < 0:
        return None
    q = res.geometry.lever.params(p.replace(load_cell=False), b.geometry)
    q = res.springs[kind].go_params(q, b.spring)
    return q.replace(rover=dataclasses.replace(q.rover, sprung_mass=sprung_mass_for_weight(p, res.weights_lbf[k])))


def assess(q: CornerParams, theta: Array, mode: str) -> dict[str, Any]:
    """The chapter 2 verdict of one corner by the physics core (dissertation units)."""
    model = CornerModel(q.replace(load_cell=False))
    ms = sum_of_moments(model, theta)
    total = ms.m_total if mode == "conservative" else ms.m_total_kinematic
    out: dict[str, Any] = {"stable": bool(np.all(total >= 0.0)),
                           "min_moment_in_lbf": round(float(total.min() / u.IN_LBF), 2),
                           "peak_moment_in_lbf": round(float(total.max() / u.IN_LBF), 2)}
    try:
        check_feasible(q)
        out["geometry_feasible"] = True
    except ConfigError as exc:
        out["geometry_feasible"] = False
        out["geometry_problem"] = str(exc)
    try:
        qs = quasi_static(model, theta)
        act = qs.actuator_force / u.LBF
        out["max_actuator_tension_lbf"] = round(float(max(0.0, act.max())), 2)
        out["max_actuator_compression_lbf"] = round(float(max(0.0, -act.min())), 2)
        out["actuator_within_rating"] = bool(np.abs(qs.actuator_force).max()
                                             <= q.sea.actuator_force_rating * (1 + 1e-9))
    except ValueError as exc:
        out["actuator_within_rating"] = False
        out["actuator_problem"] = str(exc)
    return out


def describe_best(p: CornerParams, res: SearchResult, kind: str, k: int) -> dict[str, Any] | None:
    b = res.best[kind][k]
    if b.geometry < 0:
        return None
    lv = res.geometry.lever
    i = b.geometry
    out: dict[str, Any] = {"peak_moment_in_lbf": round(b.peak / u.IN_LBF, 2)}
    out.update(res.springs[kind].describe(b.spring))
    out["lever"] = {
        "pivot_actSide_in": [round(float(v / u.IN), 4) for v in lv.p2a[i]],
        "pivot_springSide_in": [round(float(v / u.IN), 4) for v in lv.p2s[i]],
        "act_arm_offset_in": round(float(lv.act_offset[i] / u.IN), 4),
        "act_bracket_height_in": round(float(lv.act_height[i] / u.IN), 4),
        "spring_arm_offset_in": round(float(lv.spring_offset[i] / u.IN), 4),
        "spring_bracket_height_in": round(float(lv.spring_height[i] / u.IN), 4),
        "lever_rotation_deg": round(float(np.degrees(lv.rotation[i])), 3),
        "clearance_to_rear_sea_in": round(float(res.geometry.clearance[i] / u.IN), 3)}
    q = configuration(p, res, kind, k)
    assert q is not None
    ver = assess(q, res.theta, res.mode)
    ver["consistent"] = bool(ver["stable"] and ver["geometry_feasible"] and ver.get("actuator_within_rating", False)
                             and abs(ver["peak_moment_in_lbf"] - out["peak_moment_in_lbf"])
                             <= 1e-6 * max(1.0, abs(out["peak_moment_in_lbf"])) + 0.02)
    out["verified"] = ver
    out["stable_configurations"] = res.best[kind][k].n_feasible
    return out


def as_built_lever_space(space: DesignSpace) -> DesignSpace:
    """The same spring grid with the lever as built (only the parallel spring is replaced)."""
    return dataclasses.replace(space, act_offsets_in=(0.0,), act_heights_in=(0.0,),
                               spring_offsets_in=(0.0,), spring_heights_in=(0.0,))


def summary(p: CornerParams, res: SearchResult, springs_only: SearchResult | None = None) -> dict[str, Any]:
    """The JSON document of ``design.json``."""
    base = p.replace(load_cell=False)
    as_built = []
    for w in res.weights_lbf:
        q = base.replace(rover=dataclasses.replace(base.rover, sprung_mass=sprung_mass_for_weight(p, w)))
        as_built.append(assess(q, res.theta, res.mode))
    out: dict[str, Any] = {
        "wheel_moment": res.mode,
        "weights_lbf": res.weights_lbf,
        "theta_deg": [round(float(np.degrees(res.theta[0])), 3), round(float(np.degrees(res.theta[-1])), 3),
                      int(res.theta.size)],
        "single_rate": [describe_best(p, res, "single", k) if "single" in res.best else None
                        for k in range(len(res.weights_lbf))],
        "dual_rate": [describe_best(p, res, "dual", k) if "dual" in res.best else None
                      for k in range(len(res.weights_lbf))],
        "stable_without_actuator_limit": {kind: [b.n_stable for b in bl] for kind, bl in res.best.items()},
        "as_built": as_built,
        "grid": res.counts,
        "mid_plane_x_in": round(mid_plane_x(p) / u.IN, 3),
        "seconds": round(res.seconds, 2),
    }
    if springs_only is not None:
        out["as_built_lever"] = {
            f"{kind}_rate": [None if b.geometry < 0 else {"peak_moment_in_lbf": round(b.peak / u.IN_LBF, 2),
                                                           **springs_only.springs[kind].describe(b.spring)}
                             for b in springs_only.best[kind]]
            for kind in springs_only.best}
    return out
