"""A corner with extra elements whose *nominal* part runs on the compiled kernels (performance).

The diagnosis and the SYNTHETIC data generator integrate the nominal corner plus extra
elements (candidates, injected effects, plugins), which the compiled fast path
(:mod:`vertex_suspension.model.fast`) does not cover. Most of an integration step's time is
the nominal part all the same: the kinematic snapshot (loop closure, SEE deflection, GO
length) and the eight nominal elements. :class:`CompiledCorner` is a twin of a
:class:`~vertex_suspension.model.dynamics.CornerModel` for integration only:

* ``snapshot`` fills every :class:`~vertex_suspension.model.elements.Snapshot` field from the
  compiled kinematics (``fast._kinematics``; ``phi_d``, ``delta_phi`` and ``go_length``
  derived from its outputs);
* the nominal elements are one pseudo-element whose generalized force is the compiled sum
  (``fast._generalized_force``), and ``mass`` is the compiled mass matrix;
* the extra elements are the model's own objects, evaluated in numpy on that snapshot, their
  generalized forces and mass corrections added as the reference adds them.

The result is the reference's to the fast path's accuracy (accelerations to about 1e-12
relative; ``test/diagnosis/test_compiled.py`` checks 1e-9 against the reference with
candidates, injected effects and a stateful element). The twin is for integrators
(``acceleration``, ``snapshot``, ``generalized_force``, ``mass``): anything that reads
elements by name or their ``forces`` (the recording's member outputs, the quasi-static
channel) keeps the reference model. :func:`compiled` returns the reference model unchanged
when its nominal part is not the standard element list.
"""
from __future__ import annotations

import numpy as np

from ..model import fast as F
from ..model.dynamics import CornerModel, add_mass_corrections
from ..model.elements import ForceElement, Snapshot, nominal_elements

Array = np.ndarray

#: rows of the kernel's output
(_WX, _WY, _CX, _CY, _GO_LEN, _GO_DL, _GO_X, _GO_V, _PHI, _REACH, _PHI_TH, _PHI_D, _PHI_DOT, _DELTA,
 _DELTA_PHI, _DELTA_TH, _DELTA_DOT, _ACT_DTH, _Q, _M, _DM) = range(21)
_ROWS = 21


@F._jit()
def _nominal_kernel(theta, theta_dot, d, d_dot, tau, pv, out):
    u = pv[F.I_GO_UNCOMPRESSED]
    for i in range(theta.size):
        (wx, wy, cx, cy, s, go_dl, go_v, go_x, phi, phi_dot, phi_theta, d_theta, delta, delta_theta,
         delta_dot, reachable) = F._kinematics(theta[i], theta_dot[i], d[i], d_dot[i], pv)
        q, m, dm, _ = F._generalized_force(theta[i], theta_dot[i], d[i], d_dot[i], tau[i], pv)
        out[_WX, i] = wx
        out[_WY, i] = wy
        out[_CX, i] = cx
        out[_CY, i] = cy
        out[_GO_LEN, i] = u - go_x
        out[_GO_DL, i] = go_dl
        out[_GO_X, i] = go_x
        out[_GO_V, i] = go_v
        out[_PHI, i] = phi
        out[_REACH, i] = 1.0 if reachable else 0.0
        out[_PHI_TH, i] = phi_theta
        # phi_theta = -d_theta / d_phi and delta_theta = delta_phi phi_theta
        out[_PHI_D, i] = -phi_theta / d_theta
        out[_PHI_DOT, i] = phi_dot
        out[_DELTA, i] = delta
        out[_DELTA_PHI, i] = delta_theta / phi_theta
        out[_DELTA_TH, i] = delta_theta
        out[_DELTA_DOT, i] = delta_dot
        out[_ACT_DTH, i] = d_theta
        out[_Q, i] = q
        out[_M, i] = m
        out[_DM, i] = dm


@F._jit()
def _mass_kernel(theta, pv, m_out, dm_out):
    for i in range(theta.size):
        m, dm = F.mass(theta[i], pv)
        m_out[i] = m
        dm_out[i] = dm


class _Nominal(ForceElement):
    """The eight nominal elements as one: their compiled generalized-force sum."""

    name = "nominal_compiled"

    def __init__(self, owner: "CompiledCorner"):
        self.owner = owner

    def generalized_force(self, k: Snapshot) -> Array:
        return self.owner.nominal_force(k)

    def potential(self, k: Snapshot) -> Array:       # pragma: no cover - integrators do not ask
        raise NotImplementedError("the compiled twin is for integration; use the reference model")


class CompiledCorner(CornerModel):
    """Integration twin of ``model`` (see the module docstring); shares its extra elements."""

    def __init__(self, model: CornerModel, n_nominal: int):
        self.__dict__.update(vars(model))
        self.reference = model
        self.extra = list(model.elements[n_nominal:])
        self.elements = [_Nominal(self), *self.extra]
        self.pv = F.pack(model.params)
        self._last: tuple[Snapshot, Array] | None = None

    def _run(self, theta, theta_dot, d, d_dot, tau) -> tuple[Array, tuple]:
        args = (theta, theta_dot, d, d_dot, tau)
        if all(type(a) is np.ndarray and a.ndim == 1 and a.dtype == np.float64 and a.flags.c_contiguous
               and a.shape == theta.shape for a in args):
            shape, flat = theta.shape, args              # the integrators' case: no copies
        else:
            args = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in args))
            shape = args[0].shape
            flat = [np.ascontiguousarray(a).ravel() for a in args]
        out = np.empty((_ROWS, flat[0].size))
        with np.errstate(all="ignore"):
            _nominal_kernel(*flat, self.pv, out)
        return out.reshape((_ROWS, *shape)), shape

    def snapshot(self, theta: Array, theta_dot: Array, d: Array, d_dot: Array,
                 t: float = 0.0, tau_ext: Array | float = 0.0) -> Snapshot:
        out, _ = self._run(theta, theta_dot, d, d_dot, tau_ext)
        k = Snapshot(
            t=t, theta=np.asarray(theta, float), theta_dot=np.asarray(theta_dot, float), d=np.asarray(d, float),
            d_dot=np.asarray(d_dot, float), tau_ext=np.asarray(tau_ext, float),
            wheel_x=out[_WX], wheel_y=out[_WY], com_x=out[_CX], com_y=out[_CY],
            go_length=out[_GO_LEN], go_dlength=out[_GO_DL], go_deflection=out[_GO_X], go_velocity=out[_GO_V],
            phi=out[_PHI], reachable=out[_REACH] > 0.5, phi_theta=out[_PHI_TH], phi_d=out[_PHI_D],
            phi_dot=out[_PHI_DOT], see_delta=out[_DELTA], delta_phi=out[_DELTA_PHI],
            delta_theta=out[_DELTA_TH], delta_dot=out[_DELTA_DOT], act_dtheta=out[_ACT_DTH])
        self._last = (k, out)
        return k

    def _cached(self, k: Snapshot) -> Array | None:
        return self._last[1] if self._last is not None and self._last[0] is k else None

    def nominal_force(self, k: Snapshot) -> Array:
        out = self._cached(k)
        if out is None:
            out, _ = self._run(k.theta, k.theta_dot, k.d, k.d_dot, k.tau_ext)
        return out[_Q]

    def mass(self, theta: Array) -> tuple[Array, Array]:
        th = np.asarray(theta, np.float64)
        flat = np.ascontiguousarray(th).ravel()
        m, dm = np.empty(flat.size), np.empty(flat.size)
        _mass_kernel(flat, self.pv, m, dm)
        return add_mass_corrections(self.extra, theta, m.reshape(th.shape), dm.reshape(th.shape))

    def acceleration(self, t: float, theta: Array, theta_dot: Array, d: Array, d_dot: Array,
                     tau_ext: Array | float = 0.0) -> Array:
        k = self.snapshot(theta, theta_dot, d, d_dot, t, tau_ext)
        out = self._last[1]
        q = out[_Q]
        m, dm = out[_M], out[_DM]
        for e in self.extra:
            q = q + e.generalized_force(k)
            corr = getattr(e, "mass_correction", None)
            if corr is not None:
                dm_e, ddm_e = corr(theta)
                m, dm = m + dm_e, dm + ddm_e
        return (q - 0.5 * dm * k.theta_dot**2) / m

    def potential(self, k: Snapshot) -> Array:       # pragma: no cover
        raise NotImplementedError("the compiled twin is for integration; use the reference model")


def compiled(model: CornerModel) -> CornerModel:
    """The integration twin of ``model`` when its first elements are exactly the nominal list of
    its parameters (types in order), else ``model`` itself."""
    if isinstance(model, CompiledCorner):
        return model
    nominal = nominal_elements(model.params)
    n = len(nominal)
    if len(model.elements) < n or any(type(a) is not type(b) for a, b in zip(model.elements[:n], nominal)):
        return model
    if any(getattr(e, "mass_correction", None) is not None for e in model.elements[:n]):
        return model
    return CompiledCorner(model, n)
