"""Candidates with memory: friction laws that carry a state along each run's time order.

A memoryless candidate is a function of the snapshot; a *stateful* candidate (class attribute
``stateful = True``) also has an internal state that the evaluator advances sample by sample,
in time order, in both channels (:mod:`.model`):

* ``reset(shape)`` sets the state for a batch (the shape of the parameter arrays broadcast
  with the run's angle); the event parameters (one value per impulse run) give the state a
  run starts in, their null gives the sweep's;
* ``advance(d_theta, theta_dot)`` moves the state over one step: ``d_theta`` the change of the
  swingarm angle over the step [rad], ``theta_dot`` its rate [rad/s];
* ``generalized_force(snapshot)`` uses the current state (``self.z``).

The impulse channel advances the state after every RK4 step (5 ms; the friction torque is
held over the step: operator splitting, the update itself is exact for a constant rate, so
it is stable at any presliding stiffness); the sweep channel advances it from block to block
in time order (the change of the block-mean angle), then solves every block's lever balance
with the state it reached. Memoryless candidates keep the batched path.

:class:`LuGreStiction` is the diagnosis' stiction candidate: LuGre friction (Canudas de Wit et
al. 1995) with a Stribeck breakaway peak and a running level below half of it. The injected
stiction (:class:`vertex_suspension.sim.injected.ResetIntegratorStiction`) is another mechanism:
a reset integrator with discrete stuck / slipping modes, a breakaway threshold, re-sticking
below a velocity and no running friction; the LuGre law is smooth, has no modes and its
bristle saturates at a velocity-dependent level. The injected *friction* effect is Dahl
friction, which is the LuGre law with running level = breakaway level; the candidate's running
level is bounded at half the breakaway level, so it cannot take the Dahl form.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..model.elements import ForceElement, Snapshot
from ..model.params import CornerParams

Array = np.ndarray


class LuGreStiction(ForceElement):
    """Stiction with memory: LuGre friction at the pivot, T = -sigma0 z with the bristle state
    dz/dt = w - |w| z / z_ss(w), z_ss(w) = g(w) / sigma0, g(w) = peak (ratio + (1 - ratio)
    exp(-(w / velocity)^2)), sigma0 = peak / presliding (a stiff presliding spring). Before
    each impulse the bristle holds the run's ``hold`` torque (one value per run: where
    friction held the swingarm)."""

    name = "cand_stiction"
    effect = "stiction"
    description = "LuGre stiction with memory: breakaway peak, running level, holding torque per run"
    stateful = True
    parameters = {"peak": (0.0, 0.0, 600.0), "ratio": (0.0, 0.0, 0.5), "velocity": (0.01, 0.001, 0.1)}
    event_parameters = {"hold": (0.0, -600.0, 600.0)}
    units = {"peak": "N m", "ratio": "-", "velocity": "rad/s", "hold": "N m"}
    #: the holding torques only act through the peak (a hold is capped at it): with the peak
    #: pruned to zero the effect is gone, so they go with it and do not keep it selected
    shape_parameters = ("ratio", "velocity", "hold")
    plausible = {"peak": (0.0, 500.0)}
    presliding = 0.001        #: rad, bristle deflection at the breakaway torque

    def __init__(self, p: CornerParams, **params: Any):
        unknown = set(params) - set(self.parameters) - set(self.event_parameters)
        if unknown:
            raise TypeError(f"{type(self).__name__}: unknown parameter(s) {sorted(unknown)}")
        self.p = p
        for name, (null, _, _) in {**self.parameters, **self.event_parameters}.items():
            setattr(self, name, params.get(name, null))
        self.z = np.zeros(1)
        self.reset(np.shape(np.asarray(self.peak)))

    def _g(self, w: Array) -> Array:
        """Steady bristle deflection at rate w, in units of ``presliding`` (1 at rest)."""
        r = np.asarray(self.ratio, float)
        return r + (1.0 - r) * np.exp(-(np.asarray(w, float) / np.asarray(self.velocity, float)) ** 2)

    def reset(self, shape: tuple) -> None:
        """The state a run starts in: the bristle holding ``hold`` (capped at the peak). The
        state ``z`` is the bristle deflection in units of ``presliding``; the torque is
        ``-peak z``, exactly zero at the null."""
        peak = np.asarray(self.peak, float)
        hold = np.clip(np.asarray(self.hold, float), -peak, peak)
        u = np.where(peak > 0.0, -hold / np.where(peak > 0.0, peak, 1.0), 0.0)
        self.z = np.broadcast_to(u, shape).astype(float)

    def step_state(self, z: Array, d_theta: Array, theta_dot: Array) -> Array:
        """The state after a step from ``z`` (not committed): the exact LuGre update over a step
        with a constant rate, the bristle relaxing towards sgn(d_theta) g(w) with the travelled
        angle |d_theta| as the 'time'. Used by :meth:`advance` and, with trial steps, by the
        drive-input sweep channel (:func:`.model.drive_input_sweep`), which solves for the step
        that balances the moment."""
        g = self._g(theta_dot)
        target = np.sign(d_theta) * g
        decay = np.exp(-np.abs(d_theta) / np.maximum(self.presliding * g, 1e-15))
        return np.where(np.isfinite(d_theta), target + (z - target) * decay, z)

    def advance(self, d_theta: Array, theta_dot: Array) -> None:
        """Exact LuGre update over a step with a constant rate (:meth:`step_state`)."""
        self.z = self.step_state(self.z, d_theta, theta_dot)

    def torque_of(self, z: Array) -> Array:
        """The friction torque [N m, + = up] that state ``z`` applies."""
        return -np.asarray(self.peak, float) * z

    def torque(self) -> Array:
        """The friction torque the current state applies [N m, + = up]."""
        return self.torque_of(self.z)

    def generalized_force(self, k: Snapshot) -> Array:
        return self.torque() * np.ones_like(np.asarray(k.theta, float))
