"""Compiled fast path of the nominal corner model (numba).

The reference model is :class:`~vertex_suspension.model.dynamics.CornerModel`: a sum of force
elements in numpy, easy to extend, slow to integrate. This module re-implements exactly the
nominal element list of :func:`~vertex_suspension.model.elements.nominal_elements` - GravityLoad,
GOSpring, GODamper, SEESpring or LoadCellMember (``p.load_cell``), SEEDamping, UpperHardStop,
PivotFriction and WheelInput - with the same kinematics and mass matrix, as scalar ``@njit``
kernels. The expressions and their order are the reference's, with four deliberate
exceptions for speed, each accurate to a few ulp: in the dynamics kernel the loop closure
builds cos/sin of the lever angle from the triangle (``cos(acos c) = c``,
``sin(acos c) = sqrt((1 - c)(1 + c))``) instead of calling acos, cos and sin, and lengths are
``sqrt(x*x + y*y)`` instead of libm's slower ``hypot`` (no overflow is possible at these
magnitudes); exponents of exactly 0 (damping) or 1, 2 (Stribeck shape) skip the pow call; and
the quasi-static root finder cancels the actuator length out of d phi / d theta. The tests
(``test/model/test_fast.py``) check the whole against the reference: accelerations to rtol 1e-10 over
random states (observed: a few 1e-12 at worst), trajectories to 1e-9, quasi-static angles to
1e-9 rad. Extra elements (``CornerModel(extra=...)``, diagnosis candidates) are *not* part of
the fast path; use the reference for those.

Two things keep the acceleration cheap without changing a bit of it (``test_fast`` and the
backends' tests compare the numbers; the replay's outputs are the same bytes). The scalar
kernels of the dynamics path are inlined into their callers (numba's ``inline="always"``):
each call of one compiled function by another with an array argument (``pv``) costs an atomic
increment and decrement of the array's reference count, which were about a third of an
acceleration's time. And the lever angle (an atan2) is computed only where a force law may need
it: the laws compare it with ``phi_max`` only, and a slope test shows most states short of it
(:func:`_lever_angle`). A caller's numba cache holds the inlined code, and numba checks only
the caller's own file, so this module keeps a hash of every kernel module's source beside the
caches and deletes them when it changes (:func:`refresh_kernel_caches`, at import): the callers
in other modules never run the code they were compiled with before a change here.

Parameters travel as one flat float64 vector, :func:`pack`; the layout is given by the
``I_*`` index constants below (``PARAM_NAMES[i]`` names entry i). Everything is SI.

Inputs of the integrators are arrays on the RK4 half-step grid ``t_k ~ k h / 2``
(``h = dt_out / substeps``, ``k = 0 .. 2 n_steps``): even samples are the starts of the
substeps, odd samples their midpoints, so RK4's stages read exact samples. The sample times
are those the reference :func:`~vertex_suspension.model.dynamics.simulate` evaluates its inputs at
(:func:`half_step_times`); the only difference is that RK4's last stage of a substep reads the
next substep's start sample instead of evaluating the input at ``t_j + h`` (the same instant,
but the two float sums can differ by an ulp, which matters only if an input jumps exactly
there).

Failures are never silent. Where the actuator cannot close the loop (``|cos| > 1`` in the
loop closure; the reference clips and carries on) :func:`acceleration` returns NaN, and the
integrators stop a run as soon as a stage is unreachable or non-finite: the state after the
last good output sample is NaN-filled and the run is flagged (``STATUS_UNREACHABLE`` or
``STATUS_NONFINITE``). :func:`simulate_fast` raises :class:`DivergenceError` (carrying the
NaN-filled trajectory); :func:`simulate_batch` returns per-run status and warns.
"""
from __future__ import annotations

import math
import types
import warnings
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numba
import numpy as np

from .dynamics import Inputs, Trajectory, regime_number
from .kinematics import Geometry
from .params import CornerParams
from .statics import QuasiStatic

Array = np.ndarray


# ---------------------------------------------------------------------------------------------
# numba: cache where a cache directory is writable, plain JIT otherwise
# ---------------------------------------------------------------------------------------------
#: the package's modules that define compiled kernels (relative to the package): a kernel in one
#: of them may call, and inline, kernels of the others
KERNEL_MODULES = ("model/fast.py", "model/fastprocess.py", "estimation/fastukf.py", "estimation/fastframes.py",
                  "estimation/fastoutputs.py", "estimation/fastvehicle.py", "estimation/glitch.py",
                  "diagnosis/compiled.py")
_STAMP = "vertex_suspension-kernels.sha256"


def _cache_dir_for(py_file: str) -> str | None:
    """The directory numba caches ``py_file``'s kernels in: its own choice, the first of its
    locators that accepts the file (``NUMBA_CACHE_DIR``, the ``__pycache__`` beside the module,
    the user-wide cache)."""
    from numba.core import caching

    def probe() -> None:  # a stand-in function: the locators read only its first line
        pass
    for cls in caching.CacheImpl._locator_classes:
        try:
            loc = cls.from_function(probe, py_file)
        except Exception:  # noqa: BLE001 - a locator that cannot handle the file is skipped, as numba does
            loc = None
        if loc is not None:
            return loc.get_cache_path()
    return None


def refresh_kernel_caches(files: Sequence[str], cache_dir_for: Callable[[str], str | None] = _cache_dir_for) -> bool:
    """Delete the cached kernels of ``files`` when any of their sources changed since the caches
    were written; returns whether it deleted.

    numba checks a cached kernel against its own source file only, but a kernel holds the code
    of the compiled functions it calls from other modules (inlined, or linked in), so after a
    change of ``fast.py`` the kernels of ``fastukf.py`` would load their old copies. A hash of
    all kernel modules' sources is kept beside each cache (``vertex_suspension-kernels.sha256``);
    where it differs, that cache's ``.nbi``/``.nbc`` files of these modules are deleted and the
    kernels are compiled anew on first use (or by the warm-up). Unwritable or missing caches
    are left alone: the kernels then compile in memory, as :func:`_jit` does."""
    import hashlib
    import os

    h = hashlib.sha256()
    for f in files:
        try:
            with open(f, "rb") as fh:
                h.update(fh.read())
        except OSError:
            h.update(b"missing " + f.encode())
    digest = h.hexdigest()
    deleted = False
    by_dir: dict[str, list[str]] = {}
    for f in files:
        d = cache_dir_for(f)
        if d:
            by_dir.setdefault(d, []).append(os.path.splitext(os.path.basename(f))[0])
    for d, stems in by_dir.items():
        stamp = os.path.join(d, _STAMP)
        try:
            with open(stamp) as fh:
                if fh.read().strip() == digest:
                    continue
        except OSError:
            pass
        try:
            names = os.listdir(d)
        except OSError:
            continue
        for name in names:
            if name.endswith((".nbi", ".nbc")) and name.split(".", 1)[0] in stems:
                try:
                    os.remove(os.path.join(d, name))
                    deleted = True
                except OSError:  # another process removed it first, or read-only: numba copes
                    pass
        try:
            tmp = f"{stamp}.{os.getpid()}"
            with open(tmp, "w") as fh:
                fh.write(digest + "\n")
            os.replace(tmp, stamp)
        except OSError:
            pass
    return deleted


def _refresh_package_kernel_caches() -> None:
    import os
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        refresh_kernel_caches([os.path.join(root, m) for m in KERNEL_MODULES])
    except Exception as exc:  # noqa: BLE001 - a stale-cache check must never stop the package
        warnings.warn(f"compiled-kernel cache check skipped: {type(exc).__name__}: {exc}", RuntimeWarning, stacklevel=2)


_refresh_package_kernel_caches()


def _jit(**options: Any) -> Callable:
    """``numba.njit(cache=True, **options)``, or without the cache if no cache dir is usable.

    numba picks its cache directory when the function is decorated and raises if none is
    writable (read-only install, read-only home); the fast path must still work then.
    ``error_model="numpy"``: float division by zero gives inf/NaN as in the reference (numba's
    default Python model would raise ZeroDivisionError), and the NaN is then reported.
    """
    options.setdefault("error_model", "numpy")

    def deco(fn: Callable) -> Callable:
        try:
            return numba.njit(cache=True, **options)(fn)
        except (RuntimeError, OSError):
            return numba.njit(cache=False, **options)(fn)
    return deco


def twin(fn: Callable, **compiled: Callable) -> Callable:
    """The compiled twin of a scalar rule written once in plain Python (the reference): ``fn``
    itself, compiled by :func:`_jit`, with the plain-Python functions it calls (by global name)
    replaced by their compiled twins ``compiled``. One home for the rule, no second copy."""
    env = dict(fn.__globals__)
    env.update(compiled)
    clone = types.FunctionType(fn.__code__, env, fn.__name__, fn.__defaults__, fn.__closure__)
    clone.__module__, clone.__qualname__, clone.__doc__ = fn.__module__, fn.__qualname__, fn.__doc__
    return _jit()(clone)


# ---------------------------------------------------------------------------------------------
# Parameter vector layout
# ---------------------------------------------------------------------------------------------
PARAM_NAMES: tuple[str, ...] = (
    # geometry (kinematics.Geometry)
    "wheel0_x", "wheel0_y",                 # wheel centre in the swingarm frame [m]
    "com0_x", "com0_y",                     # swingarm centre of mass in the swingarm frame [m]
    "go_chassis_x", "go_chassis_y",         # GO chassis mount [m]
    "go_arm_x", "go_arm_y",                 # GO swingarm mount (swingarm frame) [m]
    "act_arm_x", "act_arm_y",               # actuator swingarm mount (swingarm frame) [m]
    "lever_pivot_x", "lever_pivot_y",       # transfer-lever pivot P0 [m]
    "p2a_x", "p2a_y",                       # lever arm to the actuator pin at phi = 0 [m]
    "p2s_x", "p2s_y",                       # lever arm to the SEE pin at phi = 0 [m]
    "see_lower_x", "see_lower_y",           # SEE chassis mount S [m]
    "sense",                                # +-1: lever rotation sense that compresses the SEE
    "branch",                               # +-1: circle intersection the lever sits on
    "see_length0",                          # SEE length at phi = 0 [m]
    "r_act_arm",                            # |p2a| [m]
    "cos_alpha_act_arm", "sin_alpha_act_arm",  # p2a / |p2a|: direction of the lever's actuator arm
    # masses (CornerModel.mass) and gravity (GravityLoad)
    "m_sprung_share", "m_unsprung", "m_swingarm", "i_swingarm", "g",
    # GOSpring / GODamper
    "go_k_eq", "go_preload", "go_crossover", "go_k_lower", "go_uncompressed_length",
    "go_c_pos", "go_c_neg", "go_n_pos", "go_n_neg",
    # SEESpring / LoadCellMember
    "load_cell",                            # 1.0: LoadCellMember, 0.0: SEESpring
    "see_preload_force", "see_k", "see_bushing_rate", "load_cell_rate", "phi_max",
    "see_stop_rate",                        # bushing_rate * r_spring^2 [N m/rad]
    "r_spring_sq",                          # |p2s|^2 [m^2]
    # SEEDamping
    "see_c_pos", "see_c_neg", "see_n_pos", "see_n_neg", "bushing_c_pos", "bushing_c_neg",
    # UpperHardStop (rates at the contact radius, as torques)
    "theta_max", "stop_k", "stop_c_pos", "stop_c_neg",
    # PivotFriction
    "fric_r", "fric_eps",
    "fric_fs_pos", "fric_fc_pos", "fric_vs_pos", "fric_sigma_pos", "fric_delta_pos",
    "fric_fs_neg", "fric_fc_neg", "fric_vs_neg", "fric_sigma_neg", "fric_delta_neg",
    # derived for the dynamics kernel: below this lever slope the lever is surely short of phi_max
    "tan_phi_cut",                          # tan(phi_max) (1 - 1e-9), 0.0 (never) unless 0 < phi_max < 1.5
)

(I_WHEEL0_X, I_WHEEL0_Y, I_COM0_X, I_COM0_Y, I_GO_CHASSIS_X, I_GO_CHASSIS_Y, I_GO_ARM_X,
 I_GO_ARM_Y, I_ACT_ARM_X, I_ACT_ARM_Y, I_LEVER_PIVOT_X, I_LEVER_PIVOT_Y, I_P2A_X, I_P2A_Y,
 I_P2S_X, I_P2S_Y, I_SEE_LOWER_X, I_SEE_LOWER_Y, I_SENSE, I_BRANCH, I_SEE_LENGTH0, I_R_ACT_ARM,
 I_COS_ALPHA_ACT_ARM, I_SIN_ALPHA_ACT_ARM,
 I_M_S, I_M_US, I_M_SW, I_I_SW, I_G,
 I_GO_K_EQ, I_GO_PRELOAD, I_GO_CROSSOVER, I_GO_K_LOWER, I_GO_UNCOMPRESSED, I_GO_C_POS,
 I_GO_C_NEG, I_GO_N_POS, I_GO_N_NEG,
 I_LOAD_CELL, I_SEE_PRELOAD_FORCE, I_SEE_K, I_SEE_BUSHING_RATE, I_LOAD_CELL_RATE, I_PHI_MAX,
 I_SEE_STOP_RATE, I_R_SPRING_SQ,
 I_SEE_C_POS, I_SEE_C_NEG, I_SEE_N_POS, I_SEE_N_NEG, I_BUSH_C_POS, I_BUSH_C_NEG,
 I_THETA_MAX, I_STOP_K, I_STOP_C_POS, I_STOP_C_NEG,
 I_FRIC_R, I_FRIC_EPS,
 I_FRIC_FS_POS, I_FRIC_FC_POS, I_FRIC_VS_POS, I_FRIC_SIGMA_POS, I_FRIC_DELTA_POS,
 I_FRIC_FS_NEG, I_FRIC_FC_NEG, I_FRIC_VS_NEG, I_FRIC_SIGMA_NEG, I_FRIC_DELTA_NEG,
 I_TAN_PHI_CUT) = range(len(PARAM_NAMES))

N_PARAMS = len(PARAM_NAMES)
PARAM_INDEX = {name: i for i, name in enumerate(PARAM_NAMES)}

#: run status of the integrators
STATUS_OK, STATUS_UNREACHABLE, STATUS_NONFINITE = 0, 1, 2
STATUS_TEXT = {STATUS_OK: "ok", STATUS_UNREACHABLE: "actuator cannot close the loop",
               STATUS_NONFINITE: "state became non-finite"}


def pack(p: CornerParams) -> Array:
    """Flat float64 parameter vector of the nominal model (layout: ``PARAM_NAMES``/``I_*``).

    Derived values are computed by the same expressions the elements' constructors use, so
    the compiled sums see the same numbers.
    """
    g = Geometry.from_params(p)
    r, sea, go = p.rover, p.sea, p.go
    r_spring = float(np.hypot(*sea.pivot_spring_side))     # SEESpring / SEEDamping
    hs_r2 = r.upper_hard_stop_radius**2                    # UpperHardStop
    v = np.full(N_PARAMS, np.nan)
    v[I_WHEEL0_X], v[I_WHEEL0_Y] = g.wheel0
    v[I_COM0_X], v[I_COM0_Y] = g.com0
    v[I_GO_CHASSIS_X], v[I_GO_CHASSIS_Y] = g.go_chassis
    v[I_GO_ARM_X], v[I_GO_ARM_Y] = g.go_arm
    v[I_ACT_ARM_X], v[I_ACT_ARM_Y] = g.act_arm
    v[I_LEVER_PIVOT_X], v[I_LEVER_PIVOT_Y] = g.lever_pivot
    v[I_P2A_X], v[I_P2A_Y] = g.p2a
    v[I_P2S_X], v[I_P2S_Y] = g.p2s
    v[I_SEE_LOWER_X], v[I_SEE_LOWER_Y] = g.see_lower
    v[I_SENSE], v[I_BRANCH], v[I_SEE_LENGTH0] = g.sense, g.branch, g.see_length0
    v[I_R_ACT_ARM] = np.hypot(*g.p2a)
    v[I_COS_ALPHA_ACT_ARM] = g.p2a[0] / v[I_R_ACT_ARM]
    v[I_SIN_ALPHA_ACT_ARM] = g.p2a[1] / v[I_R_ACT_ARM]
    v[I_M_S], v[I_M_US], v[I_M_SW], v[I_I_SW] = (p.sprung_share_mass, r.unsprung_mass, r.swingarm_mass,
                                                 r.swingarm_inertia_cm)
    v[I_G] = r.g
    v[I_GO_K_EQ], v[I_GO_PRELOAD], v[I_GO_CROSSOVER], v[I_GO_K_LOWER] = (go.k_eq, go.preload,
                                                                         go.crossover_deflection, go.k_lower)
    v[I_GO_UNCOMPRESSED] = go.uncompressed_length
    v[I_GO_C_POS], v[I_GO_C_NEG] = go.damping_coeff_pos, go.damping_coeff_neg
    v[I_GO_N_POS], v[I_GO_N_NEG] = go.damping_exp_pos, go.damping_exp_neg
    v[I_LOAD_CELL] = 1.0 if p.load_cell else 0.0
    v[I_SEE_PRELOAD_FORCE], v[I_SEE_K] = sea.preload_force, sea.spring_constant
    v[I_SEE_BUSHING_RATE], v[I_LOAD_CELL_RATE] = sea.bushing_rate, sea.load_cell_rate
    v[I_PHI_MAX] = sea.phi_max
    v[I_SEE_STOP_RATE] = sea.bushing_rate * r_spring**2
    v[I_R_SPRING_SQ] = r_spring**2
    v[I_SEE_C_POS], v[I_SEE_C_NEG] = sea.damping_coeff_pos, sea.damping_coeff_neg
    v[I_SEE_N_POS], v[I_SEE_N_NEG] = sea.damping_exp_pos, sea.damping_exp_neg
    v[I_BUSH_C_POS], v[I_BUSH_C_NEG] = sea.bushing_damp_pos, sea.bushing_damp_neg
    v[I_THETA_MAX] = r.swingarm_range[1]
    v[I_STOP_K] = r.upper_bushing_rate * hs_r2
    v[I_STOP_C_POS] = r.upper_bushing_damp_pos * hs_r2
    v[I_STOP_C_NEG] = r.upper_bushing_damp_neg * hs_r2
    v[I_FRIC_R], v[I_FRIC_EPS] = r.pivot_friction_radius, r.friction_velocity_scale
    (v[I_FRIC_FS_POS], v[I_FRIC_FC_POS], v[I_FRIC_VS_POS], v[I_FRIC_SIGMA_POS],
     v[I_FRIC_DELTA_POS]) = (r.pivot_friction_Fs_pos, r.pivot_friction_Fc_pos, r.pivot_friction_vs_pos,
                             r.pivot_friction_sigma_pos, r.pivot_friction_delta_pos)
    (v[I_FRIC_FS_NEG], v[I_FRIC_FC_NEG], v[I_FRIC_VS_NEG], v[I_FRIC_SIGMA_NEG],
     v[I_FRIC_DELTA_NEG]) = (r.pivot_friction_Fs_neg, r.pivot_friction_Fc_neg, r.pivot_friction_vs_neg,
                             r.pivot_friction_sigma_neg, r.pivot_friction_delta_neg)
    v[I_TAN_PHI_CUT] = tan_phi_cut(sea.phi_max)
    if not np.all(np.isfinite(v)):
        bad = [PARAM_NAMES[i] for i in np.flatnonzero(~np.isfinite(v))]
        raise ValueError(f"pack: non-finite parameter(s) {', '.join(bad)}")
    return v


def tan_phi_cut(phi_max: float) -> float:
    """The lever slope below which the dynamics kernel knows the lever angle is short of
    ``phi_max`` without computing it (:func:`_kinematics_of`): ``tan(phi_max)`` less a relative
    margin of 1e-9, far wider than the rounding of atan2 and of the slope test (a few 1e-16);
    0.0 (test never taken, the angle always computed) unless ``0 < phi_max < 1.5``."""
    phi_max = float(phi_max)
    if not 0.0 < phi_max < 1.5:
        return 0.0
    return math.tan(phi_max) * (1.0 - 1e-9)


def _as_pvec(p_or_pvec: CornerParams | Array) -> Array:
    if isinstance(p_or_pvec, CornerParams):
        return pack(p_or_pvec)
    v = np.ascontiguousarray(p_or_pvec, dtype=np.float64)
    if v.shape != (N_PARAMS,):
        raise ValueError(f"parameter vector must have shape ({N_PARAMS},), got {v.shape}")
    return v


# ---------------------------------------------------------------------------------------------
# Scalar kernels (the reference's expressions, in the reference's order)
# ---------------------------------------------------------------------------------------------
@_jit(inline="always")
def _sign(v):
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return v            # 0.0, -0.0 or NaN, as np.sign


@_jit(inline="always")
def _power_damping(v, c_pos, c_neg, n_pos, n_neg, split_by):
    """elements._power_damping: c |v|^(n+1) sgn(v), (c, n) chosen by sgn(split_by)."""
    if split_by > 0.0:
        c, n = c_pos, n_pos
    else:
        c, n = c_neg, n_neg
    if n == 0.0:                        # linear damping: |v|^1 is |v| exactly, without a pow call
        return c * abs(v) * _sign(v)
    return c * abs(v) ** (n + 1.0) * _sign(v)


# The nominal force laws, each once, shared by the dynamics, output and quasi-static kernels
# (``test_fast`` compares each with its element on random states).
@_jit(inline="always")
def go_spring_force(go_x, pv):
    """GOSpring's ``dual_rate_force`` (eqs. 2.4, 3.16, 3.18): compression force [N] at damper
    deflection go_x."""
    keq = pv[I_GO_K_EQ]
    xp = pv[I_GO_PRELOAD]
    xc = pv[I_GO_CROSSOVER]
    if go_x < xc:
        return keq * (xp + go_x)
    return keq * (xp + xc) + pv[I_GO_K_LOWER] * (go_x - xc)


@_jit(inline="always")
def see_member_law(delta, pv):
    """The member's compression force [N] at compression delta: ``elements.see_member_force``
    (SEESpring, eq. 2.2 with the strap and bushings, errata 3) or LoadCellMember's stiff link."""
    if pv[I_LOAD_CELL] != 0.0:
        return pv[I_LOAD_CELL_RATE] * delta
    if delta > 0.0:
        return pv[I_SEE_PRELOAD_FORCE] + pv[I_SEE_K] * delta
    return pv[I_SEE_PRELOAD_FORCE] + pv[I_SEE_BUSHING_RATE] * delta


@_jit(inline="always")
def _member_q(delta, delta_theta, phi, phi_theta, pv):
    """SEESpring (with its bushing stop past phi_max) or LoadCellMember: (Q [N m], member
    compression force [N])."""
    f_m = see_member_law(delta, pv)
    if pv[I_LOAD_CELL] != 0.0:
        return -f_m * delta_theta, f_m
    return -f_m * delta_theta - pv[I_SEE_STOP_RATE] * max(phi - pv[I_PHI_MAX], 0.0) * phi_theta, f_m


@_jit(inline="always")
def _see_damping_q(phi, phi_dot, delta, delta_dot, delta_theta, phi_theta, pv):
    """SEEDamping's generalized force [N m]: the bushings (and the SEE damper once the spring
    moves), and the bushing stop's damping past phi_max."""
    c_bush = pv[I_BUSH_C_POS] if phi_dot > 0.0 else pv[I_BUSH_C_NEG]
    if pv[I_LOAD_CELL] != 0.0 or not delta > 0.0:
        f_sd = c_bush * delta_dot
    else:
        f_sd = _power_damping(delta_dot, pv[I_SEE_C_POS], pv[I_SEE_C_NEG], pv[I_SEE_N_POS], pv[I_SEE_N_NEG],
                              phi_dot)
    q_sd = -f_sd * delta_theta
    if phi > pv[I_PHI_MAX]:
        q_sd = q_sd - c_bush * pv[I_R_SPRING_SQ] * phi_dot * phi_theta
    return q_sd


@_jit(inline="always")
def _swingarm_points(c, s, pv):
    """The wheel centre and the swingarm's centre of mass (wx, wy, cx, cy) at cos, sin theta
    (Geometry.wheel_centre / swingarm_com)."""
    return (pv[I_WHEEL0_X] * c - pv[I_WHEEL0_Y] * s, pv[I_WHEEL0_X] * s + pv[I_WHEEL0_Y] * c,
            pv[I_COM0_X] * c - pv[I_COM0_Y] * s, pv[I_COM0_X] * s + pv[I_COM0_Y] * c)


@_jit(inline="always")
def _mass_terms(wx, wy, cx, cy, pv):
    """CornerModel.mass from the wheel centre and the swingarm's centre of mass: (M, dM/dtheta)."""
    m_s = pv[I_M_S]
    m_us = pv[I_M_US]
    m_sw = pv[I_M_SW]
    m = (m_s * wx**2 + m_us * wy**2 + m_sw * ((cx - wx) ** 2 + cy**2) + pv[I_I_SW])
    dm = (-2.0 * m_s * wx * wy + 2.0 * m_us * wy * wx
          + m_sw * (2.0 * (cx - wx) * (wy - cy) + 2.0 * cy * cx))
    return m, dm


@_jit(inline="always")
def _lever_angle(cp, sp, pv, exact):
    """phi from the cosine and sine of ``sense phi``; not ``exact``: ``-inf`` where the slope test
    ``sense sp < tan_phi_cut cp`` with ``cp > 0`` shows the lever short of ``phi_max``
    (:func:`tan_phi_cut`), else the angle."""
    sense = pv[I_SENSE]
    cut = pv[I_TAN_PHI_CUT]
    if not exact and cut > 0.0 and cp > 0.0 and sense * sp < cut * cp:
        return -math.inf
    return sense * math.atan2(sp, cp)


@_jit(inline="always")
def _kinematics(theta, theta_dot, d, d_dot, pv):
    """The corner's kinematic snapshot (CornerModel.snapshot), shared by every compiled kernel.

    Returns (wx, wy, cx, cy, sin theta, dL_GO/dtheta, L_GO rate, GO deflection, phi, phi rate,
    dphi/dtheta, dd/dtheta, delta, ddelta/dtheta, delta rate, reachable).
    """
    return _kinematics_of(theta, theta_dot, d, d_dot, pv, True)


@_jit(inline="always")
def _kinematics_of(theta, theta_dot, d, d_dot, pv, exact_phi):
    """:func:`_kinematics`; with ``exact_phi`` False the lever angle phi is returned only where
    the lever may be at or past ``phi_max`` and is ``-inf`` where it is surely short of it (the
    slope test ``sense sin < tan_phi_cut cos`` with ``cos > 0``): the force laws compare phi
    with ``phi_max`` only (:func:`_member_q`, :func:`_see_damping_q`), so they give the same
    numbers, bit for bit, without the atan2 call (the dynamics kernel's most frequent case)."""
    c = math.cos(theta)
    s = math.sin(theta)
    wx, wy, cx, cy = _swingarm_points(c, s, pv)
    # GO damper length (Geometry.go_length)
    gx = pv[I_GO_ARM_X] * c - pv[I_GO_ARM_Y] * s
    gy = pv[I_GO_ARM_X] * s + pv[I_GO_ARM_Y] * c
    gdx = gx - pv[I_GO_CHASSIS_X]
    gdy = gy - pv[I_GO_CHASSIS_Y]
    go_len = math.sqrt(gdx * gdx + gdy * gdy)
    go_dl = (gdx * -gy + gdy * gx) / go_len
    # loop closure (Geometry.phi)
    ax = pv[I_ACT_ARM_X] * c - pv[I_ACT_ARM_Y] * s
    ay = pv[I_ACT_ARM_X] * s + pv[I_ACT_ARM_Y] * c
    p0x = pv[I_LEVER_PIVOT_X]
    p0y = pv[I_LEVER_PIVOT_Y]
    ex = ax - p0x
    ey = ay - p0y
    rho = math.sqrt(ex * ex + ey * ey)
    ra = pv[I_R_ACT_ARM]
    cc = (rho**2 + ra**2 - d**2) / (2.0 * rho * ra)
    reachable = abs(cc) <= 1.0
    cc = min(max(cc, -1.0), 1.0)
    sense = pv[I_SENSE]
    # psi = atan2(ey, ex) + branch acos(cc) and phi = sense wrap(psi - alpha) as in the
    # reference, with cos/sin of psi - alpha (= sense phi) composed from the triangle instead
    # of four trig calls: cos(acos c) = c, sin(acos c) = sqrt((1 - c)(1 + c)).
    sq = pv[I_BRANCH] * math.sqrt((1.0 - cc) * (1.0 + cc))
    cb = ex / rho
    sb = ey / rho
    cpsi = cb * cc - sb * sq
    spsi = sb * cc + cb * sq
    ca = pv[I_COS_ALPHA_ACT_ARM]
    sa = pv[I_SIN_ALPHA_ACT_ARM]
    cp = cpsi * ca + spsi * sa
    sp = spsi * ca - cpsi * sa
    phi = _lever_angle(cp, sp, pv, exact_phi)
    # Geometry.actuator_length(theta, phi)
    pax = p0x + (pv[I_P2A_X] * cp - pv[I_P2A_Y] * sp)
    pay = p0y + (pv[I_P2A_X] * sp + pv[I_P2A_Y] * cp)
    rx = ax - pax
    ry = ay - pay
    dd = math.sqrt(rx * rx + ry * ry)
    d_theta = (rx * -ay + ry * ax) / dd
    qx = pax - p0x
    qy = pay - p0y
    d_phi = -(rx * -qy + ry * qx) * sense / dd
    phi_theta = -d_theta / d_phi
    phi_d = 1.0 / d_phi
    # SEE deflection (Geometry.see_deflection)
    psx = p0x + (pv[I_P2S_X] * cp - pv[I_P2S_Y] * sp)
    psy = p0y + (pv[I_P2S_X] * sp + pv[I_P2S_Y] * cp)
    vx = psx - pv[I_SEE_LOWER_X]
    vy = psy - pv[I_SEE_LOWER_Y]
    see_len = math.sqrt(vx * vx + vy * vy)
    sqx = psx - p0x
    sqy = psy - p0y
    see_dl = sense * (vx * -sqy + vy * sqx) / see_len
    delta = pv[I_SEE_LENGTH0] - see_len
    delta_phi = -see_dl
    # snapshot derived rates
    go_x = pv[I_GO_UNCOMPRESSED] - go_len
    go_v = go_dl * theta_dot
    phi_dot = phi_theta * theta_dot + phi_d * d_dot
    delta_theta = delta_phi * phi_theta
    delta_dot = delta_phi * phi_dot
    return (wx, wy, cx, cy, s, go_dl, go_v, go_x, phi, phi_dot, phi_theta, d_theta, delta, delta_theta,
     delta_dot, reachable)


@_jit(inline="always")
def _generalized_force(theta, theta_dot, d, d_dot, tau, pv):
    """Sum of the nominal elements' generalized forces [N m] and the two mass terms.

    Returns (Q, M, dM/dtheta, reachable).
    """
    k = _kinematics_of(theta, theta_dot, d, d_dot, pv, False)
    q, m, dm = _forces(theta, theta_dot, tau, k, pv)
    return q, m, dm, k[15]


@_jit(inline="always")
def _forces(theta, theta_dot, tau, kin, pv):
    """The nominal elements' generalized force [N m] and the two mass terms (Q, M, dM/dtheta)
    at the kinematic snapshot ``kin`` of :func:`_kinematics_of` (phi exact or not)."""
    (wx, wy, cx, cy, s, go_dl, go_v, go_x, phi, phi_dot, phi_theta, d_theta, delta, delta_theta,
     delta_dot, reachable) = kin

    total = 0.0
    # GravityLoad
    total = total + pv[I_G] * (pv[I_M_S] * wx + pv[I_M_SW] * (wx - cx))
    # GOSpring (dual_rate_force)
    total = total + go_spring_force(go_x, pv) * go_dl
    # GODamper
    f_gd = _power_damping(go_v, pv[I_GO_C_POS], pv[I_GO_C_NEG], pv[I_GO_N_POS], pv[I_GO_N_NEG], theta_dot)
    total = total + -f_gd * go_dl
    # SEESpring or LoadCellMember
    total = total + _member_q(delta, delta_theta, phi, phi_theta, pv)[0]
    # SEEDamping
    total = total + _see_damping_q(phi, phi_dot, delta, delta_dot, delta_theta, phi_theta, pv)
    # UpperHardStop
    over = max(theta - pv[I_THETA_MAX], 0.0)
    if over > 0.0:
        damp = (pv[I_STOP_C_POS] if theta_dot > 0.0 else pv[I_STOP_C_NEG]) * theta_dot
    else:
        damp = 0.0
    total = total + (-pv[I_STOP_K] * over - damp)
    # PivotFriction
    w = theta_dot
    if w > 0.0:
        fs, fc, vs, sigma, dl_ = (pv[I_FRIC_FS_POS], pv[I_FRIC_FC_POS], pv[I_FRIC_VS_POS],
                                  pv[I_FRIC_SIGMA_POS], pv[I_FRIC_DELTA_POS])
    else:
        fs, fc, vs, sigma, dl_ = (pv[I_FRIC_FS_NEG], pv[I_FRIC_FC_NEG], pv[I_FRIC_VS_NEG],
                                  pv[I_FRIC_SIGMA_NEG], pv[I_FRIC_DELTA_NEG])
    x = abs(w) / vs
    if dl_ == 2.0:                      # the configured Gaussian Stribeck curve, without a pow call
        xd = x * x
    elif dl_ == 1.0:
        xd = x
    else:
        xd = x ** dl_
    stribeck = fc + (fs - fc) * math.exp(-xd)
    total = total + -pv[I_FRIC_R] * (sigma * w + math.tanh(w / pv[I_FRIC_EPS]) * stribeck)
    # WheelInput
    total = total + tau * 1.0

    m, dm = _mass_terms(wx, wy, cx, cy, pv)
    return total, m, dm


@_jit(inline="always")
def acceleration(theta, theta_dot, d, d_dot, tau, pvec):
    """Swingarm angular acceleration (Q - 1/2 M' theta_dot^2) / M [rad/s^2].

    NaN where the actuator length cannot close the loop at theta (the reference clips).
    """
    q, m, dm, reachable = _generalized_force(theta, theta_dot, d, d_dot, tau, pvec)
    if not reachable:
        return np.nan
    return (q - 0.5 * dm * theta_dot**2) / m


@_jit()
def mass(theta, pvec):
    """Generalized mass M(theta) [kg m^2] and dM/dtheta, as CornerModel.mass."""
    wx, wy, cx, cy = _swingarm_points(math.cos(theta), math.sin(theta), pvec)
    return _mass_terms(wx, wy, cx, cy, pvec)


@_jit()
def _acceleration_loop(theta, theta_dot, d, d_dot, tau, pvec, out):
    for i in range(out.size):
        out[i] = acceleration(theta[i], theta_dot[i], d[i], d_dot[i], tau[i], pvec)


def acceleration_array(theta: Array, theta_dot: Array, d: Array, d_dot: Array, tau: Array | float,
                       p_or_pvec: CornerParams | Array) -> Array:
    """:func:`acceleration` over broadcast arrays (NaN where unreachable)."""
    pv = _as_pvec(p_or_pvec)
    args = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (theta, theta_dot, d, d_dot, tau)))
    flat = [np.ascontiguousarray(a).ravel() for a in args]
    out = np.empty(flat[0].size)
    _acceleration_loop(*flat, pv, out)
    return out.reshape(args[0].shape)


# ---------------------------------------------------------------------------------------------
# Inputs on the half-step grid
# ---------------------------------------------------------------------------------------------
def n_output(t_end: float, dt_out: float) -> int:
    """Number of output samples, as dynamics.simulate."""
    return int(round(t_end / dt_out)) + 1


def half_step_times(t_end: float, dt_out: float = 0.01, substeps: int = 10) -> Array:
    """Sample times of the half-step grid, ``2 (n_out - 1) substeps + 1`` of them.

    Even sample 2m is the start of substep m = i substeps + j, ``t_i + j h`` with
    ``t_i = i dt_out``; odd sample 2m+1 its midpoint ``t_i + j h + h/2``: the exact floats at
    which dynamics.simulate evaluates its inputs. The last sample is the last output time.
    """
    n_out = n_output(t_end, dt_out)
    h = dt_out / substeps
    i = np.repeat(np.arange(n_out - 1), substeps).astype(float)
    j = np.tile(np.arange(substeps), n_out - 1).astype(float)
    start = i * dt_out + j * h
    t = np.empty(2 * start.size + 1)
    t[0:-1:2] = start
    t[1::2] = start + 0.5 * h
    t[-1] = (n_out - 1) * dt_out
    return t


def sample_actuator(actuator: Callable[[float], tuple[float, float]] | float, times: Array) -> tuple[Array, Array]:
    """d(t) and its rate at ``times`` from an ``Inputs.actuator`` callable (or a constant length)."""
    if callable(actuator):
        vals = np.array([actuator(t) for t in times.tolist()], dtype=np.float64)
        if vals.shape != (times.size, 2):
            raise ValueError("the actuator callable must return (d, d_dot) scalars")
        return np.ascontiguousarray(vals[:, 0]), np.ascontiguousarray(vals[:, 1])
    return np.full(times.size, float(actuator)), np.zeros(times.size)


def sample_torque(torque: Callable[[float], float] | float, times: Array) -> Array:
    """tau(t) at ``times`` from an ``Inputs.wheel_torque`` callable (or a constant)."""
    if callable(torque):
        vals = np.array([torque(t) for t in times.tolist()], dtype=np.float64)
        if vals.shape != times.shape:
            raise ValueError("the torque callable must return a scalar")
        return vals
    return np.full(times.size, float(torque))


def _grid_inputs(actuator: Any, torque: Any, t_end: float, dt_out: float, substeps: int
                 ) -> tuple[Array, Array, Array]:
    """(d, d_dot, tau) on the half-step grid from callables, constants or ready arrays."""
    n_grid = 2 * (n_output(t_end, dt_out) - 1) * substeps + 1
    times = half_step_times(t_end, dt_out, substeps) if (callable(actuator) or callable(torque)) else None
    if callable(actuator):
        d, dd = sample_actuator(actuator, times)
    elif np.ndim(actuator) == 0:
        d, dd = np.full(n_grid, float(actuator)), np.zeros(n_grid)
    else:
        d, dd = (np.ascontiguousarray(a, np.float64) for a in actuator)
    if callable(torque):
        tau = sample_torque(torque, times)
    elif np.ndim(torque) == 0:
        tau = np.full(n_grid, float(torque))
    else:
        tau = np.ascontiguousarray(torque, np.float64)
    for name, a in (("actuator length", d), ("actuator rate", dd), ("torque", tau)):
        if a.shape != (n_grid,):
            raise ValueError(f"{name} samples: expected {n_grid} half-step samples "
                             f"(t_end={t_end}, dt_out={dt_out}, substeps={substeps}), got shape {a.shape}")
    return d, dd, tau


# ---------------------------------------------------------------------------------------------
# RK4 integrators
# ---------------------------------------------------------------------------------------------
@_jit()
def _stage_fail(theta, d, pv):
    """Why a stage failed: unreachable loop closure or a non-finite state."""
    q, m, dm, reachable = _generalized_force(theta, 0.0, d, 0.0, 0.0, pv)
    if math.isfinite(theta) and math.isfinite(d) and not reachable:
        return STATUS_UNREACHABLE
    return STATUS_NONFINITE


@_jit()
def _stage(th, om, ch, kt, ko, d, dd, tau, pv):
    """One RK4 stage from (th, om) along (kt, ko) scaled by ch (0 for the first stage): (rate,
    acceleration, status); the status says why the acceleration is not finite."""
    w = om + ch * ko
    a = acceleration(th + ch * kt, w, d, dd, tau, pv)
    if math.isfinite(a):
        return w, a, STATUS_OK
    return w, a, _stage_fail(th + ch * kt, d, pv)


@_jit()
def _rk4_run(pv, th0, om0, dg, ddg, taug, n_out, substeps, h, out_th, out_om):
    """One run; writes out_th/out_om (n_out,), returns (status, failed substep index)."""
    th = th0
    om = om0
    status = STATUS_OK
    fail = -1
    for i in range(n_out):
        out_th[i] = th
        out_om[i] = om
        if i == n_out - 1:
            break
        for j in range(substeps):
            m = i * substeps + j
            k = 2 * m
            k1t, k1o, s1 = _stage(th, om, 0.0, 0.0, 0.0, dg[k], ddg[k], taug[k], pv)
            k2t, k2o, s2 = _stage(th, om, 0.5 * h, k1t, k1o, dg[k + 1], ddg[k + 1], taug[k + 1], pv)
            k3t, k3o, s3 = _stage(th, om, 0.5 * h, k2t, k2o, dg[k + 1], ddg[k + 1], taug[k + 1], pv)
            k4t, k4o, s4 = _stage(th, om, h, k3t, k3o, dg[k + 2], ddg[k + 2], taug[k + 2], pv)
            status = s1 if s1 != STATUS_OK else (s2 if s2 != STATUS_OK else (s3 if s3 != STATUS_OK else s4))
            if status != STATUS_OK:          # the first stage that failed says why
                fail = m
                break
            th = th + h / 6.0 * (k1t + 2 * k2t + 2 * k3t + k4t)
            om = om + h / 6.0 * (k1o + 2 * k2o + 2 * k3o + k4o)
            if not (math.isfinite(th) and math.isfinite(om)):
                status = STATUS_NONFINITE
                fail = m
                break
        if status != STATUS_OK:
            for r in range(i + 1, n_out):
                out_th[r] = np.nan
                out_om[r] = np.nan
            break
    return status, fail


@_jit(parallel=True)
def _rk4_batch(pvecs, th0, om0, dg, ddg, taug, n_out, substeps, h, out_th, out_om, status, fail_step):
    for b in numba.prange(pvecs.shape[0]):
        st, fs = _rk4_run(pvecs[b], th0[b], om0[b], dg, ddg, taug, n_out, substeps, h, out_th[b], out_om[b])
        status[b] = st
        fail_step[b] = fs


class DivergenceError(FloatingPointError):
    """A fast run stopped: the loop closure became unreachable or the state non-finite.

    ``trajectory`` holds the run up to the last good output sample and NaN after it.
    """

    def __init__(self, message: str, trajectory: Trajectory, status: int, t_fail: float):
        super().__init__(message)
        self.trajectory = trajectory
        self.status = status
        self.t_fail = t_fail


def _output_inputs(d: Array, dd: Array, tau: Array, n_out: int, substeps: int) -> tuple[Array, Array, Array]:
    idx = np.arange(n_out) * (2 * substeps)
    return d[idx], dd[idx], tau[idx]


def simulate_fast(p_or_pvec: CornerParams | Array, theta0: float, theta_dot0: float, t_end: float,
                  dt_out: float = 0.01, substeps: int = 10,
                  actuator: Callable[[float], tuple[float, float]] | float | tuple[Array, Array] | None = None,
                  torque: Callable[[float], float] | float | Array = 0.0,
                  inputs: Inputs | None = None) -> Trajectory:
    """Classical RK4 at ``dt_out / substeps``, sampled every ``dt_out``; same stepping as
    dynamics.simulate.

    ``actuator``: an ``Inputs.actuator`` callable, a constant length [m], or ``(d, d_dot)``
    arrays on the half-step grid (:func:`half_step_times`). ``torque``: a callable, a constant
    [N m] or an array on the grid. ``inputs`` (a dynamics.Inputs) may replace both. Raises
    :class:`DivergenceError` if the run stops (unreachable loop closure, non-finite state).
    """
    if inputs is not None:
        actuator, torque = inputs.actuator, inputs.wheel_torque
    if actuator is None:
        raise ValueError("simulate_fast needs an actuator input (callable, constant or arrays)")
    if np.ndim(theta0) != 0 or np.ndim(theta_dot0) != 0:
        raise ValueError("simulate_fast integrates one run; use simulate_batch for several")
    pv = _as_pvec(p_or_pvec)
    n_out = n_output(t_end, dt_out)
    h = dt_out / substeps
    d, dd, tau = _grid_inputs(actuator, torque, t_end, dt_out, substeps)
    out_th = np.empty(n_out)
    out_om = np.empty(n_out)
    status, fail_step = _rk4_run(pv, float(theta0), float(theta_dot0), d, dd, tau, n_out, substeps, h,
                                 out_th, out_om)
    traj = Trajectory(np.arange(n_out) * dt_out, out_th, out_om, *_output_inputs(d, dd, tau, n_out, substeps))
    if status != STATUS_OK:
        t_fail = fail_step * h
        raise DivergenceError(f"simulate_fast: run stopped at t = {t_fail:.4f} s: {STATUS_TEXT[status]}",
                              traj, int(status), t_fail)
    return traj


@dataclass
class BatchResult:
    """B runs over the same inputs; trajectory arrays are (n_out, B) like dynamics.simulate's batch."""

    trajectory: Trajectory
    status: Array           #: (B,) STATUS_* per run
    t_fail: Array           #: (B,) time of the failing substep [s], NaN where the run is ok

    @property
    def ok(self) -> Array:
        return self.status == STATUS_OK

    @property
    def diverged(self) -> Array:
        """Indices of the runs that stopped."""
        return np.flatnonzero(self.status != STATUS_OK)


def simulate_batch(pvecs: Array | Sequence[CornerParams], theta0: Array, theta_dot0: Array | float,
                   t_end: float, dt_out: float = 0.01, substeps: int = 10,
                   actuator: Callable[[float], tuple[float, float]] | float | tuple[Array, Array] | None = None,
                   torque: Callable[[float], float] | float | Array = 0.0,
                   inputs: Inputs | None = None) -> BatchResult:
    """B parameter sets ``pvecs (B, N_PARAMS)`` (or CornerParams) from ``theta0 (B,)`` over the
    same inputs, in parallel over B (numba prange). Runs that stop are NaN-filled after their
    last good output sample, flagged in ``status`` and named in a RuntimeWarning.
    """
    if inputs is not None:
        actuator, torque = inputs.actuator, inputs.wheel_torque
    if actuator is None:
        raise ValueError("simulate_batch needs an actuator input (callable, constant or arrays)")
    if len(pvecs) and isinstance(pvecs[0], CornerParams):
        pv = np.stack([pack(p) for p in pvecs])
    else:
        pv = np.ascontiguousarray(pvecs, dtype=np.float64)
    if pv.ndim != 2 or pv.shape[1] != N_PARAMS:
        raise ValueError(f"pvecs must have shape (B, {N_PARAMS}), got {pv.shape}")
    b = pv.shape[0]
    th0 = np.ascontiguousarray(np.broadcast_to(np.asarray(theta0, np.float64), (b,)))
    om0 = np.ascontiguousarray(np.broadcast_to(np.asarray(theta_dot0, np.float64), (b,)))
    n_out = n_output(t_end, dt_out)
    h = dt_out / substeps
    d, dd, tau = _grid_inputs(actuator, torque, t_end, dt_out, substeps)
    out_th = np.empty((b, n_out))
    out_om = np.empty((b, n_out))
    status = np.empty(b, np.int64)
    fail_step = np.empty(b, np.int64)
    _rk4_batch(pv, th0, om0, d, dd, tau, n_out, substeps, h, out_th, out_om, status, fail_step)
    d_o, dd_o, tau_o = (np.repeat(a[:, None], b, axis=1) for a in _output_inputs(d, dd, tau, n_out, substeps))
    traj = Trajectory(np.arange(n_out) * dt_out, np.ascontiguousarray(out_th.T), np.ascontiguousarray(out_om.T),
                      d_o, dd_o, tau_o)
    t_fail = np.where(status == STATUS_OK, np.nan, fail_step * h)
    res = BatchResult(traj, status, t_fail)
    bad = res.diverged
    if bad.size:
        warnings.warn(f"simulate_batch: {bad.size} of {b} runs stopped (indices {bad[:10].tolist()}"
                      f"{' ...' if bad.size > 10 else ''}); see BatchResult.status", RuntimeWarning,
                      stacklevel=2)
    return res


# ---------------------------------------------------------------------------------------------
# Quasi-static sweep (statics.quasi_static for the nominal model)
# ---------------------------------------------------------------------------------------------
@_jit()
def _lever_pins(theta_c, theta_s, phi, pv):
    """At swingarm angle theta (its cos, sin) and lever angle phi: the actuator's swingarm pin
    (ax, ay), the lever's actuator pin (pax, pay) and its SEE pin (psx, psy), frame 0."""
    sense = pv[I_SENSE]
    p0x = pv[I_LEVER_PIVOT_X]
    p0y = pv[I_LEVER_PIVOT_Y]
    ax = pv[I_ACT_ARM_X] * theta_c - pv[I_ACT_ARM_Y] * theta_s
    ay = pv[I_ACT_ARM_X] * theta_s + pv[I_ACT_ARM_Y] * theta_c
    cp = math.cos(sense * phi)
    sp = math.sin(sense * phi)
    pax = p0x + (pv[I_P2A_X] * cp - pv[I_P2A_Y] * sp)
    pay = p0y + (pv[I_P2A_X] * sp + pv[I_P2A_Y] * cp)
    psx = p0x + (pv[I_P2S_X] * cp - pv[I_P2S_Y] * sp)
    psy = p0y + (pv[I_P2S_X] * sp + pv[I_P2S_Y] * cp)
    return ax, ay, pax, pay, psx, psy


@_jit()
def _see_compression(psx, psy, pv):
    """(delta, d L_SEE / d phi) of the SEE pin at (psx, psy): the SEE compression from its
    strap length and the rate of its length with the lever angle."""
    vx = psx - pv[I_SEE_LOWER_X]
    vy = psy - pv[I_SEE_LOWER_Y]
    see_len = math.hypot(vx, vy)
    sqx = psx - pv[I_LEVER_PIVOT_X]
    sqy = psy - pv[I_LEVER_PIVOT_Y]
    see_dl = pv[I_SENSE] * (vx * -sqy + vy * sqx) / see_len
    return pv[I_SEE_LENGTH0] - see_len, see_dl


@_jit()
def _static_member_q(theta_c, theta_s, phi, pv):
    """The phi-dependent part of the static generalized force: SEE (or load cell) member.

    Returns (Q_member, member compression force, d, d_theta, see_delta).
    """
    ax, ay, pax, pay, psx, psy = _lever_pins(theta_c, theta_s, phi, pv)
    rx = ax - pax
    ry = ay - pay
    dd = math.hypot(rx, ry)
    d_theta = (rx * -ay + ry * ax) / dd
    d_phi = -(rx * -(pay - pv[I_LEVER_PIVOT_Y]) + ry * (pax - pv[I_LEVER_PIVOT_X])) * pv[I_SENSE] / dd
    phi_theta = -d_theta / d_phi
    delta, see_dl = _see_compression(psx, psy, pv)
    q, f_m = _member_q(delta, -see_dl * phi_theta, phi, phi_theta, pv)
    return q, f_m, dd, d_theta, delta


@_jit()
def _static_q(theta_c, theta_s, phi, q_rest, pv):
    """q_rest + Q_member(phi), the static force the root finder zeroes. The actuator length
    cancels from phi_theta = -d_theta / d_phi (both carry 1/d), which saves a hypot and two
    divisions over :func:`_static_member_q`."""
    ax, ay, pax, pay, psx, psy = _lever_pins(theta_c, theta_s, phi, pv)
    rx = ax - pax
    ry = ay - pay
    phi_theta = (rx * -ay + ry * ax) / ((rx * -(pay - pv[I_LEVER_PIVOT_Y]) + ry * (pax - pv[I_LEVER_PIVOT_X]))
                                        * pv[I_SENSE])
    delta, see_dl = _see_compression(psx, psy, pv)
    return q_rest + _member_q(delta, -see_dl * phi_theta, phi, phi_theta, pv)[0]


@_jit()
def _static_rest_q(theta, pv):
    """Static generalized force of everything but the SEA side (gravity, GO, hard stop) and the
    GO deflection, at rest (dissipative laws and the wheel torque are zero there)."""
    c = math.cos(theta)
    s = math.sin(theta)
    wx = pv[I_WHEEL0_X] * c - pv[I_WHEEL0_Y] * s
    cx = pv[I_COM0_X] * c - pv[I_COM0_Y] * s
    gx = pv[I_GO_ARM_X] * c - pv[I_GO_ARM_Y] * s
    gy = pv[I_GO_ARM_X] * s + pv[I_GO_ARM_Y] * c
    gdx = gx - pv[I_GO_CHASSIS_X]
    gdy = gy - pv[I_GO_CHASSIS_Y]
    go_len = math.hypot(gdx, gdy)
    go_dl = (gdx * -gy + gdy * gx) / go_len
    go_x = pv[I_GO_UNCOMPRESSED] - go_len
    f_go = go_spring_force(go_x, pv)
    q = pv[I_G] * (pv[I_M_S] * wx + pv[I_M_SW] * (wx - cx))
    q = q + f_go * go_dl
    q = q + (-pv[I_STOP_K] * max(theta - pv[I_THETA_MAX], 0.0))
    return q, go_x, f_go


@_jit()
def _quasi_static_kernel(theta, pv, iterations, width, phi, d, member_c, act_t, go_f, go_x, q_rest, see_delta):
    """statics.quasi_static's bracket and bisection for every angle, finished by regula falsi.

    The bracket (grown outwards from phi = 0) and the bisection steps are the reference's, so
    where the bracket holds several roots (a soft SEE past phi_max) the same root is chosen.
    The bisection stops once the bracket is ``width`` wide (the reference's 60 steps would
    continue inside it), and a few Illinois regula-falsi steps inside that bracket find the
    root: the result lies within ``width`` of the reference's, and equals it to rounding where
    the bracket holds one root. The angles are processed side by side (iteration-major), so the
    CPU overlaps their independent evaluations.
    """
    n = theta.size
    widths = (0.01, 0.03, 0.1, 0.3, pv[I_PHI_MAX], pv[I_PHI_MAX] + 0.2)
    cos_t = np.empty(n)
    sin_t = np.empty(n)
    lo = np.empty(n)
    hi = np.empty(n)
    f_lo = np.empty(n)
    f_hi = np.empty(n)
    active = np.zeros(n, np.bool_)
    for i in range(n):
        th = theta[i]
        c = math.cos(th)
        s = math.sin(th)
        cos_t[i] = c
        sin_t[i] = s
        q, gx, fgo = _static_rest_q(th, pv)
        q_rest[i] = q
        go_x[i] = gx
        go_f[i] = fgo
        phi[i] = np.nan                     # stays NaN without a bracket; reported by the caller
        for w in widths:
            a = -min(w, 0.2)
            fa = q + _static_member_q(c, s, a, pv)[0]
            fb = q + _static_member_q(c, s, w, pv)[0]
            if _sign(fa) != _sign(fb):
                if math.isfinite(fa) and math.isfinite(fb):
                    lo[i] = a
                    hi[i] = w
                    f_lo[i] = fa
                    f_hi[i] = fb
                    active[i] = True
                    phi[i] = 0.0
                break
    # bisection, as the reference (sign(f_mid) == sign(f_lo) moves lo), down to `width`
    for _ in range(iterations):
        for i in range(n):
            if not active[i]:
                continue
            mid = 0.5 * (lo[i] + hi[i])
            if hi[i] - lo[i] <= width or mid == lo[i] or mid == hi[i]:
                active[i] = False
                continue
            f_mid = _static_q(cos_t[i], sin_t[i], mid, q_rest[i], pv)
            if _sign(f_mid) == _sign(f_lo[i]):
                lo[i] = mid
                f_lo[i] = f_mid
            else:
                hi[i] = mid
                f_hi[i] = f_mid
    for i in range(n):
        if math.isnan(phi[i]):
            continue
        # Illinois regula falsi inside the final bracket (f is all but linear there)
        a = lo[i]
        b = hi[i]
        fa = f_lo[i]
        fb = f_hi[i]
        x = 0.5 * (a + b)
        side = 0
        for _ in range(16):
            if fa == 0.0:
                x = a
                break
            if fb == 0.0:
                x = b
                break
            x_old = x
            x = a - fa * (b - a) / (fb - fa)
            if not (a < x < b):
                x = 0.5 * (a + b)
            if x == x_old or b - a <= 4.440892098500626e-16 * abs(x):
                break
            fx = _static_q(cos_t[i], sin_t[i], x, q_rest[i], pv)
            if fx == 0.0 or x == a or x == b:
                break
            if _sign(fx) == _sign(fa):
                a = x
                fa = fx
                if side == -1:
                    fb *= 0.5
                side = -1
            else:
                b = x
                fb = fx
                if side == 1:
                    fa *= 0.5
                side = 1
        q_m, f_m, dd, d_theta, delta = _static_member_q(cos_t[i], sin_t[i], x, pv)
        phi[i] = x
        d[i] = dd
        member_c[i] = f_m
        act_t[i] = q_rest[i] / d_theta
        see_delta[i] = delta


def quasi_static_fast(p_or_pvec: CornerParams | Array, theta: Array, iterations: int = 60,
                      width: float = 2.0**-32) -> QuasiStatic:
    """statics.quasi_static for the nominal model, compiled: the same bracket (grown outwards
    from phi = 0 until the static force changes sign) and the same bisection, stopped when the
    bracket is ``width`` [rad] wide (2.3e-10) and finished by regula falsi inside it, so phi is
    within ``width`` of the reference's bisection result (to rounding where the root is unique).

    Raises ValueError where no bracket exists, as the reference does, and also where the
    bracket's end forces are not finite (the reference would bisect on NaN).
    """
    pv = _as_pvec(p_or_pvec)
    theta = np.ascontiguousarray(np.atleast_1d(np.asarray(theta, np.float64))).ravel()
    n = theta.size
    phi, d, member_c, act_t, go_f, go_x, q_rest, see_delta = (np.empty(n) for _ in range(8))
    _quasi_static_kernel(theta, pv, int(iterations), float(width), phi, d, member_c, act_t, go_f, go_x, q_rest,
                         see_delta)
    if np.any(np.isnan(phi)):
        bad = theta[np.isnan(phi)]
        raise ValueError("no quasi-static equilibrium of the lever at theta = "
                         f"{np.degrees(bad[:3]).round(2).tolist()} deg")
    load_cell = pv[I_LOAD_CELL] != 0.0
    pivot_moved = (see_delta > 0.0) if not load_cell else np.zeros(n, bool)
    regime = regime_number(pivot_moved, go_x > pv[I_GO_CROSSOVER], member_c < 0.0)
    return QuasiStatic(theta, phi, d, -member_c, act_t, go_f, go_x, regime, -q_rest)
