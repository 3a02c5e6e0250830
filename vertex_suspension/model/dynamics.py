"""Lagrangian dynamics of one corner in the swingarm angle theta.

Generalized coordinate theta; inputs the actuator length d(t) (a position-controlled, rigid
link) and an external wheel torque tau(t). The transfer lever and actuator are massless, so
phi = phi(theta, d) follows from the loop closure and carries no kinetic energy.

Kinetic energy (wheel on flat ground, sprung quarter moving vertically, errata 7):
``T = 1/2 M(theta) theta_dot^2`` with
``M = m_s W_x^2 + m_us W_y^2 + m_sw ((c_x - W_x)^2 + c_y^2) + I_sw``
(the chassis moves at h_dot = -W_x theta_dot, the wheel centre only horizontally at
-W_y theta_dot, the swingarm's centre c at theta_dot (-c_y, c_x - W_x)). The Euler-Lagrange
equation gives ``M theta_ddot + 1/2 M' theta_dot^2 = sum_i Q_i`` where each element's Q
contains its conservative part -dV_i/dtheta and its dissipative part (virtual work). The
six regimes of Table 3.2 are not six equations here: each piecewise law switches inside its
element, and the active regime is reported along the trajectory.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from .elements import ForceElement, Snapshot, nominal_elements
from .kinematics import Geometry, PhiSolution
from .params import CornerParams

Array = np.ndarray

#: Table 3.2: (pivot moved, crossover, tension) -> case number
REGIMES = {(True, True, False): 1, (True, False, False): 2, (False, True, True): 3,
           (False, True, False): 4, (False, False, True): 5, (False, False, False): 6}
REGIME_TEXT = {1: "pivot moved, crossover", 2: "pivot moved, below crossover",
               3: "tension, crossover", 4: "compression, crossover",
               5: "tension, below crossover", 6: "compression, below crossover"}


def regime_number(pivot_moved: Array, crossover: Array, tension: Array) -> Array:
    """Case number of Table 3.2 for arrays of the three conditions."""
    pm, co, te = (np.asarray(a, bool) for a in (pivot_moved, crossover, tension))
    te = te & ~pm
    return np.where(pm, np.where(co, 1, 2), np.where(co, np.where(te, 3, 4), np.where(te, 5, 6)))


def add_mass_corrections(elements, theta: Array, m: Array, dm: Array) -> tuple[Array, Array]:
    """M and dM/dtheta with every element's ``mass_correction(theta)`` added: an extra element
    that moves mass (a geometry or payload effect) reports its change of both (optional,
    additive)."""
    for e in elements:
        corr = getattr(e, "mass_correction", None)
        if corr is not None:
            dm_e, ddm_e = corr(theta)
            m, dm = m + dm_e, dm + ddm_e
    return m, dm


class CornerModel:
    """Sum of force elements plus the swingarm mass matrix.

    ``extra`` elements (diagnosis candidates, user plugins) are appended to the nominal list;
    ``elements`` replaces it entirely.
    """

    def __init__(self, params: CornerParams, elements: Sequence[ForceElement] | None = None,
                 extra: Iterable[ForceElement] = ()):
        self.params = params
        self.geometry = Geometry.from_params(params)
        self.elements: list[ForceElement] = list(elements if elements is not None else nominal_elements(params))
        self.elements.extend(extra)
        r = params.rover
        self._m_s = params.sprung_share_mass
        self._m_us = r.unsprung_mass
        self._m_sw = r.swingarm_mass
        self._i_sw = r.swingarm_inertia_cm

    # -- kinematics ------------------------------------------------------------------------
    def snapshot(self, theta: Array, theta_dot: Array, d: Array, d_dot: Array,
                 t: float = 0.0, tau_ext: Array | float = 0.0) -> Snapshot:
        """Kinematic snapshot for swingarm state and actuator length (phi from the loop closure)."""
        return self._snapshot(theta, theta_dot, d, d_dot, t, tau_ext, self.geometry.phi(theta, d))

    def snapshot_at_phi(self, theta: Array, phi: Array, theta_dot: Array = 0.0, d_dot: Array = 0.0,
                        t: float = 0.0, tau_ext: Array | float = 0.0) -> Snapshot:
        """Snapshot for a known lever angle (d = d(theta, phi)); used by the statics."""
        g = self.geometry
        theta, phi = np.broadcast_arrays(np.asarray(theta, float), np.asarray(phi, float))
        d, d_theta, d_phi = g.actuator_length(theta, phi)
        sol = PhiSolution(phi, np.ones_like(phi, bool), -d_theta / d_phi, 1.0 / d_phi)
        return self._snapshot(theta, theta_dot, d, d_dot, t, tau_ext, sol)

    def _snapshot(self, theta: Array, theta_dot: Array, d: Array, d_dot: Array, t: float,
                  tau_ext: Array | float, sol: PhiSolution) -> Snapshot:
        g = self.geometry
        theta = np.asarray(theta, float)
        theta_dot = np.asarray(theta_dot, float)
        wx, wy = g.wheel_centre(theta)
        cx, cy = g.swingarm_com(theta)
        go_len, go_dl = g.go_length(theta)
        phi_dot = sol.phi_theta * theta_dot + sol.phi_d * d_dot
        delta, delta_phi = g.see_deflection(sol.phi)
        _, act_dtheta, _ = g.actuator_length(theta, sol.phi)
        return Snapshot(
            t=t, theta=theta, theta_dot=theta_dot, d=np.asarray(d, float), d_dot=np.asarray(d_dot, float),
            tau_ext=np.asarray(tau_ext, float), wheel_x=wx, wheel_y=wy, com_x=cx, com_y=cy,
            go_length=go_len, go_dlength=go_dl,
            go_deflection=self.params.go.uncompressed_length - go_len, go_velocity=go_dl * theta_dot,
            phi=sol.phi, reachable=sol.reachable, phi_theta=sol.phi_theta, phi_d=sol.phi_d,
            phi_dot=phi_dot, see_delta=delta, delta_phi=delta_phi,
            delta_theta=delta_phi * sol.phi_theta, delta_dot=delta_phi * phi_dot, act_dtheta=act_dtheta)

    def mass(self, theta: Array) -> tuple[Array, Array]:
        """Generalized mass M(theta) [kg m^2] and dM/dtheta."""
        g = self.geometry
        wx, wy = g.wheel_centre(theta)
        cx, cy = g.swingarm_com(theta)
        m = (self._m_s * wx**2 + self._m_us * wy**2
             + self._m_sw * ((cx - wx) ** 2 + cy**2) + self._i_sw)
        dm = (-2.0 * self._m_s * wx * wy + 2.0 * self._m_us * wy * wx
              + self._m_sw * (2.0 * (cx - wx) * (wy - cy) + 2.0 * cy * cx))
        return add_mass_corrections(self.elements, theta, m, dm)

    # -- forces and energy -----------------------------------------------------------------
    def generalized_force(self, k: Snapshot) -> Array:
        total = np.zeros(np.broadcast(k.theta, k.d).shape)
        for e in self.elements:
            total = total + e.generalized_force(k)
        return total

    def potential(self, k: Snapshot) -> Array:
        total = np.zeros(np.broadcast(k.theta, k.d).shape)
        for e in self.elements:
            total = total + e.potential(k)
        return total

    def energy(self, theta: Array, theta_dot: Array, d: Array) -> Array:
        k = self.snapshot(theta, theta_dot, d, 0.0)
        m, _ = self.mass(theta)
        return 0.5 * m * np.asarray(theta_dot) ** 2 + self.potential(k)

    def acceleration(self, t: float, theta: Array, theta_dot: Array, d: Array, d_dot: Array,
                     tau_ext: Array | float = 0.0) -> Array:
        k = self.snapshot(theta, theta_dot, d, d_dot, t, tau_ext)
        m, dm = self.mass(theta)
        return (self.generalized_force(k) - 0.5 * dm * k.theta_dot**2) / m

    def element_forces(self, k: Snapshot) -> dict[str, Array]:
        out: dict[str, Array] = {}
        for e in self.elements:
            out.update(e.forces(k))
        return out

    def regime(self, k: Snapshot) -> Array:
        forces = self.element_forces(k)
        member = forces.get("member_force", np.zeros_like(k.theta))
        return regime_number(k.see_delta > 0.0 if not self.params.load_cell else np.zeros_like(k.theta, bool),
                             k.go_deflection > self.params.go.crossover_deflection, member < 0.0)


# ---------------------------------------------------------------------------------------------
# Inputs and scenarios
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Inputs:
    """Time-varying inputs: actuator length d(t) with its rate, and the wheel torque."""

    actuator: Callable[[float], tuple[float, float]]
    wheel_torque: Callable[[float], float] = field(default=lambda t: 0.0)


def constant_actuator(d0: float) -> Callable[[float], tuple[float, float]]:
    return lambda t: (d0, 0.0)


def sweep_actuator(d_lo: float, d_hi: float, period: float, t0: float = 0.0) -> Callable[[float], tuple[float, float]]:
    """Height cycling (chapters 2 and 4): d follows a cosine from d_hi to d_lo and back."""
    mid, amp, w = 0.5 * (d_lo + d_hi), 0.5 * (d_hi - d_lo), 2.0 * np.pi / period

    def f(t: float) -> tuple[float, float]:
        s = max(t - t0, 0.0)
        return mid + amp * np.cos(w * s), -amp * w * np.sin(w * s) if t > t0 else 0.0

    return f


def impulse_torque(magnitude: float, duration: float, t0: float = 0.0) -> Callable[[float], float]:
    """Obstacle impulse as chapter 4 fitted it: a torque step of ``magnitude`` for ``duration``."""
    return lambda t: magnitude if t0 <= t < t0 + duration else 0.0


@dataclass
class Trajectory:
    t: Array
    theta: Array
    theta_dot: Array
    d: Array
    d_dot: Array
    tau: Array
    #: internal states of stateful elements (friction with memory), when the model has any
    states: dict | None = None

    def snapshots(self, model: CornerModel) -> Snapshot:
        return model.snapshot(self.theta, self.theta_dot, self.d, self.d_dot, self.t, self.tau)


def rk4_step(f: Callable[[float, Array, Array], tuple[Array, Array]], t: float, h: float,
             th: Array, om: Array) -> tuple[Array, Array]:
    """One classical RK4 step of ``(theta, omega)' = f(t, theta, omega)`` (batched arrays)."""
    k1t, k1o = f(t, th, om)
    k2t, k2o = f(t + 0.5 * h, th + 0.5 * h * k1t, om + 0.5 * h * k1o)
    k3t, k3o = f(t + 0.5 * h, th + 0.5 * h * k2t, om + 0.5 * h * k2o)
    k4t, k4o = f(t + h, th + h * k3t, om + h * k3o)
    return (th + h / 6.0 * (k1t + 2 * k2t + 2 * k3t + k4t),
            om + h / 6.0 * (k1o + 2 * k2o + 2 * k3o + k4o))


def _grid(theta0: Any, theta_dot0: Any, t_end: float, dt_out: float, substeps: int) -> tuple:
    """The integrators' output grid and start: (n_out, h, theta, theta_dot, shape, times)."""
    n_out = int(round(t_end / dt_out)) + 1
    th = np.array(theta0, float)
    om = np.array(theta_dot0, float) * np.ones_like(th)
    return n_out, dt_out / substeps, th, om, th.shape, np.arange(n_out) * dt_out


def simulate(model: CornerModel, inputs: Inputs, theta0: float | Array, theta_dot0: float | Array,
             t_end: float, dt_out: float = 0.01, substeps: int = 10) -> Trajectory:
    """Integrate with classical RK4 at ``dt_out / substeps`` and sample every ``dt_out``.

    Every piecewise law in the elements is continuous in force (kinks, no jumps, except the
    direction-split damping coefficients, which switch where their velocity is zero), so a
    fixed small step resolves the regime switches; the stiffest element (the ~3800 lbf/in
    bushings) has a period far above the step. ``theta0`` may be an array: a batch integrates
    together. Models with stateful elements (``n_states > 0``, see :func:`stateful_elements`)
    integrate those states alongside (:func:`_simulate_with_states`).
    """
    if stateful_elements(model):
        return _simulate_with_states(model, inputs, theta0, theta_dot0, t_end, dt_out, substeps)
    n_out, h, th, om, shape, t_arr = _grid(theta0, theta_dot0, t_end, dt_out, substeps)
    out_th = np.empty((n_out, *shape))
    out_om = np.empty((n_out, *shape))
    out_d = np.empty((n_out, *shape))
    out_dd = np.empty((n_out, *shape))
    out_tau = np.empty((n_out, *shape))

    def f(t: float, th: Array, om: Array) -> tuple[Array, Array]:
        d, dd = inputs.actuator(t)
        return om, model.acceleration(t, th, om, d, dd, inputs.wheel_torque(t))

    for i in range(n_out):
        t = t_arr[i]
        out_th[i], out_om[i] = th, om
        out_d[i], out_dd[i] = inputs.actuator(t)
        out_tau[i] = inputs.wheel_torque(t)
        if i == n_out - 1:
            break
        for j in range(substeps):
            th, om = rk4_step(f, t + j * h, h, th, om)
        if not np.all(np.isfinite(th)):
            raise FloatingPointError(f"simulation diverged at t = {t:.3f} s")
    return Trajectory(t_arr, out_th, out_om, out_d, out_dd, out_tau)


# ---------------------------------------------------------------------------------------------
# Optional internal states (additive): friction with memory (Dahl, LuGre) and the like
# ---------------------------------------------------------------------------------------------
def stateful_elements(model: CornerModel) -> list[ForceElement]:
    """Elements that carry internal states: they set ``n_states > 0`` and implement
    ``initial_state(k) -> (n_states, *shape)``, ``state_derivative(k, z)`` and
    ``generalized_force_state(k, z)``. Their plain ``generalized_force(k)`` is the
    steady-state law (used where no state is integrated, e.g. the statics)."""
    return [e for e in model.elements if getattr(e, "n_states", 0)]


def _simulate_with_states(model: CornerModel, inputs: Inputs, theta0: float | Array,
                          theta_dot0: float | Array, t_end: float, dt_out: float,
                          substeps: int) -> Trajectory:
    """RK4 as :func:`simulate`, with the internal states of stateful elements integrated
    alongside theta and theta_dot (one augmented state vector)."""
    stateful = stateful_elements(model)
    plain = [e for e in model.elements if not getattr(e, "n_states", 0)]
    n_out, h, th, om, shape, t_arr = _grid(theta0, theta_dot0, t_end, dt_out, substeps)
    d0, dd0 = inputs.actuator(0.0)
    k0 = model.snapshot(th, om, d0, dd0, 0.0, inputs.wheel_torque(0.0))
    zs = [np.asarray(e.initial_state(k0), float) * np.ones((e.n_states, *shape)) for e in stateful]
    out = {n: np.empty((n_out, *shape)) for n in ("th", "om", "d", "dd", "tau")}
    out_z = [np.empty((n_out, *z.shape)) for z in zs]

    def f(t: float, th: Array, om: Array, zs: list[Array]) -> tuple[Array, Array, list[Array]]:
        d, dd = inputs.actuator(t)
        k = model.snapshot(th, om, d, dd, t, inputs.wheel_torque(t))
        q = np.zeros(np.broadcast(k.theta, k.d).shape)
        for e in plain:
            q = q + e.generalized_force(k)
        dz = []
        for e, z in zip(stateful, zs):
            q = q + e.generalized_force_state(k, z)
            dz.append(e.state_derivative(k, z))
        m, dm = model.mass(th)
        return om, (q - 0.5 * dm * om**2) / m, dz

    for i in range(n_out):
        t = t_arr[i]
        out["th"][i], out["om"][i] = th, om
        out["d"][i], out["dd"][i] = inputs.actuator(t)
        out["tau"][i] = inputs.wheel_torque(t)
        for oz, z in zip(out_z, zs):
            oz[i] = z
        if i == n_out - 1:
            break
        for j in range(substeps):
            tj = t + j * h
            k1t, k1o, k1z = f(tj, th, om, zs)
            k2t, k2o, k2z = f(tj + 0.5 * h, th + 0.5 * h * k1t, om + 0.5 * h * k1o,
                              [z + 0.5 * h * a for z, a in zip(zs, k1z)])
            k3t, k3o, k3z = f(tj + 0.5 * h, th + 0.5 * h * k2t, om + 0.5 * h * k2o,
                              [z + 0.5 * h * a for z, a in zip(zs, k2z)])
            k4t, k4o, k4z = f(tj + h, th + h * k3t, om + h * k3o, [z + h * a for z, a in zip(zs, k3z)])
            th = th + h / 6.0 * (k1t + 2 * k2t + 2 * k3t + k4t)
            om = om + h / 6.0 * (k1o + 2 * k2o + 2 * k3o + k4o)
            zs = [z + h / 6.0 * (a + 2 * b + 2 * c + e_) for z, a, b, c, e_ in zip(zs, k1z, k2z, k3z, k4z)]
        if not np.all(np.isfinite(th)):
            raise FloatingPointError(f"simulation diverged at t = {t:.3f} s")
    states = {getattr(e, "name", str(i)): oz for i, (e, oz) in enumerate(zip(stateful, out_z))}
    return Trajectory(t_arr, out["th"], out["om"], out["d"], out["dd"], out["tau"], states)


#: elements on the series-elastic side of the actuator (their moment passes through it)
SEA_SIDE = ("see_spring", "load_cell", "see_damping")


def member_outputs(model: CornerModel, k: Snapshot, theta_ddot: Array | None = None) -> dict[str, Array]:
    """Member forces and loads at an instant, SI, tension positive for SEE and actuator.

    ``see_force``: SEE or load-cell axial force (spring part); ``actuator_force``: from the
    massless lever's balance, -Q_SEA / (d d/d theta); ``go_force`` (compression positive);
    ``wheel_load``: ground normal force on the wheel, including the vertical inertia of the
    sprung quarter and swingarm when ``theta_ddot`` is given (static share otherwise).
    """
    p = model.params
    forces = model.element_forces(k)
    q_sea = np.zeros(np.broadcast(k.theta, k.d).shape)
    for e in model.elements:
        if e.name in SEA_SIDE:
            q_sea = q_sea + e.generalized_force(k)
    r = p.rover
    acc = np.zeros_like(q_sea) if theta_ddot is None else np.asarray(theta_ddot, float)
    h_dd = -k.wheel_x * acc + k.wheel_y * k.theta_dot**2
    com_dd = h_dd + k.com_x * acc - k.com_y * k.theta_dot**2
    wheel = (model._m_s * (r.g + h_dd) + r.swingarm_mass * (r.g + com_dd) + r.unsprung_mass * r.g)
    return {
        "see_force": -forces.get("member_force", np.zeros_like(q_sea)),
        "actuator_force": -q_sea / k.act_dtheta,
        "go_force": forces.get("go_force", np.zeros_like(q_sea)),
        "wheel_load": wheel,
        "phi": k.phi,
        "phi_dot": k.phi_dot,
        "regime": model.regime(k),
    }
