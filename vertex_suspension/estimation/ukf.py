"""Unscented Kalman filter, hardened for a rover that runs unattended.

:class:`UnscentedFilter` is composed, not inherited: it holds filterpy's Van der Merwe sigma
points (:class:`filterpy.kalman.MerweScaledSigmaPoints`, their weights ``Wm``, ``Wc``), a
backend of numeric steps (:class:`NumpySteps`, the reference, or the compiled
:class:`~.fastukf.NumbaSteps`, picked once by :func:`~.backend.choose`) and the filter state.
It has

* batched sigma propagation: the process model receives all sigma points at once
  (``fx_batch(sigmas (N, n), dt, **kw) -> (N, n)``); after the prediction the sigma points are
  redrawn from the prior (x, P + Q), so that the update accounts for the process noise (exact
  on a linear model);
* gated measurement updates only: every public update computes the chi-square gate of its
  own measurement (``gate``, a probability in (0, 1)) and rejects, counts and keeps the prior
  for an innovation whose NIS exceeds it. The one exception is the configured
  :class:`GateRecovery`: after ``after`` consecutive gated samples of a channel that asks for
  it, the covariance is inflated and that sample taken (counted as
  ``"gate recovery: covariance inflated"``); no caller can take a sample past the gate;
* covariance hygiene: P is symmetrised after every step and checked positive definite
  (Cholesky); a P that is not is repaired by clipping eigenvalues, and a non-finite state or
  covariance (or a failed repair) is reported and the filter re-initialised, never propagated.

The textbook attributes (``x``, ``P``, ``Q``, ``K``, ``y``, ``S``, ``SI``, ``x_prior``,
``P_prior``, ``x_post``, ``P_post``) keep their filterpy meaning.

Every step of a backend returns a status code (``OK`` or one of the failure codes below) and
the filter turns it into the counts, reasons, repairs and re-initialisations, in one place for
both backends. Compiled steps that do more in one call (the corner's whole prediction, its
fused prediction and update) come in through :meth:`UnscentedFilter.predict_by`,
:meth:`~UnscentedFilter.update_by` and :meth:`~UnscentedFilter.step_by`, whose gate threshold
the filter sets and checks.
"""
from __future__ import annotations

import functools
import math
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints
from scipy.linalg.lapack import dpotrf as _dpotrf
from scipy.stats import chi2

from .backend import choose

Array = np.ndarray
_F64 = np.dtype(np.float64)
_isfinite = math.isfinite

# status codes of the steps (both backends)
OK = 0
SIGMA_NONFINITE = 1        #: sigma points: x or P not finite (raises ValueError)
SIGMA_NOT_PD = 2           #: sigma points: covariance not positive definite
PROCESS_NONFINITE = 3      #: the process model returned non-finite values
HYGIENE_NONFINITE = 4      #: non-finite state or covariance after the step
HYGIENE_REPAIR = 5         #: Cholesky of the symmetrised P failed: repair it (eigh)
MEAS_NONFINITE = 6         #: the measurement model returned non-finite values
SINGULAR_S = 7             #: singular innovation covariance
GATED = 8                  #: innovation gate


@dataclass(frozen=True)
class UpdateResult:
    """Outcome of one measurement update: used or not, its NIS, and why not."""

    accepted: bool
    nis: float
    reason: str = ""


@dataclass(frozen=True)
class GateRecovery:
    """After ``after`` consecutive gated samples of a recovering channel the filter has lost
    track (an impulse larger than its model), not met an outlier: P is scaled by ``inflation``
    (per-state variance factors, ``P * sqrt(f) sqrt(f)'``) and the sample taken with the
    ``frozen`` states not corrected."""

    after: int
    inflation: tuple[float, ...]
    frozen: tuple[int, ...] = ()
    #: where the caller says the refused samples disagree with each other
    #: (:attr:`UnscentedFilter.recovery_agree` False), the recovery waits until this many were
    #: refused in a row (a bounded lock-out; 0: it does not wait)
    lockout: int = 0


@functools.lru_cache(maxsize=None)
def gate_threshold(q: float, dof: int) -> float:
    """``chi2.ppf(q, dof)``, computed once per (q, dof): the gate of every update."""
    return float(chi2.ppf(q, dof))


def moments(Y: Array, Wm: Array, Wc: Array) -> tuple[Array, Array]:
    """The unscented transform's moments of transformed sigma points ``Y (N, k)``: the
    weighted mean ``Wm @ Y`` and covariance ``sum_i Wc_i (Y_i - mean)(Y_i - mean)'``. The one
    numpy home of the moments (the compiled twin is :func:`~.fastukf._moments`)."""
    mean = Wm @ Y
    d = Y - mean
    return mean, (d.T * Wc) @ d


class _MerwePoints(MerweScaledSigmaPoints):
    """filterpy's Van der Merwe points, the same numbers with less overhead per call.

    filterpy computes ``U = scipy.linalg.cholesky((lambda + n) P)`` (LAPACK ``dpotrf``, upper,
    other triangle zeroed) and rows ``x - (-U[k])``, ``x - U[k]``; this calls the same LAPACK
    routine directly and fills the rows in two vectorised subtractions, which gives the same
    floats bit for bit (``test_fastoutputs`` checks it), in about a third of the time.
    """

    def sigma_points(self, x, P):  # type: ignore[override]
        n = self.n
        x = np.asarray(x, float)
        P = np.asarray(P, float)
        if x.shape != (n,) or P.shape != (n, n):
            return super().sigma_points(x, P)
        a = (self.alpha**2 * (n + self.kappa)) * P
        if not np.isfinite(a).all():
            raise ValueError("array must not contain infs or NaNs")
        U, info = _dpotrf(a, lower=0, overwrite_a=1, clean=1)
        if info > 0:
            raise np.linalg.LinAlgError(f"{info}-th leading minor of the array is not positive definite")
        if info < 0:
            raise ValueError(f"LAPACK reported an illegal value in {-info}-th argument of POTRF")
        sigmas = np.empty((2 * n + 1, n))
        sigmas[0] = x
        sigmas[1:n + 1] = x - (-U)
        sigmas[n + 1:] = x - U
        return sigmas


def sigma_points(n: int, alpha: float = 1.0, beta: float = 2.0, kappa: float = 0.0) -> MerweScaledSigmaPoints:
    """Van der Merwe's scaled sigma points; alpha = 1, kappa = 0 keeps every weight >= 0."""
    return _MerwePoints(n, alpha=alpha, beta=beta, kappa=kappa)


# ---------------------------------------------------------------------------------------------
# packed gain and posterior attributes (both backends hand them over as one array)
# ---------------------------------------------------------------------------------------------
def unpack_aux(aux: Array, n: int, m: int) -> tuple[Array, Array, Array, Array]:
    """K (n, m), y (m,), S (m, m), SI (m, m) of an update's packed ``aux``."""
    k = n * m
    return (aux[:k].reshape(n, m), aux[k:k + m], aux[k + m:k + m + m * m].reshape(m, m),
            aux[k + m + m * m:k + m + 2 * m * m].reshape(m, m))


def unpack(pack: Array, n: int, m: int, group: str) -> tuple[Array, ...]:
    """Views of a fused step's pack (:func:`~.fastukf.step_corner`): group "prior" (x_prior,
    P_prior), "post" (x_post, P_post) or "gain" (K, y, S, SI)."""
    if group == "prior":
        return pack[:n], pack[n:n + n * n].reshape(n, n)
    if group == "post":
        q = n + n * n
        return pack[q:q + n], pack[q + n:q + n + n * n].reshape(n, n)
    return unpack_aux(pack[2 * n + 2 * n * n:], n, m)


# ---------------------------------------------------------------------------------------------
# the reference steps
# ---------------------------------------------------------------------------------------------
class NumpySteps:
    """The filter's generic steps in numpy (the reference), each returning a status code."""

    name = "numpy"

    def __init__(self, points: MerweScaledSigmaPoints):
        self.points = points
        self.Wm, self.Wc = points.Wm, points.Wc
        n = points.n
        lam = points.alpha**2 * (n + points.kappa) - n
        self.c_redraw = float(np.sqrt(lam + n))

    def sigma_points(self, x: Array, P: Array) -> tuple[int, Array | None]:
        """(status, sigma points of (x, P))."""
        try:
            return OK, self.points.sigma_points(x, P)
        except np.linalg.LinAlgError:
            return SIGMA_NOT_PD, None
        except ValueError:
            return SIGMA_NONFINITE, None

    def hygiene(self, x: Array, P: Array) -> tuple[int, Array, Array, Array | None]:
        """Finite check, P symmetrised, Cholesky, the redrawn sigma points: (status, x, P, sigmas);
        HYGIENE_REPAIR leaves the symmetrised P for the filter's repair."""
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
            return HYGIENE_NONFINITE, x, P, None
        P = 0.5 * (P + P.T)
        try:
            L = np.linalg.cholesky(P)
        except np.linalg.LinAlgError:
            return HYGIENE_REPAIR, x, P, None
        U = self.c_redraw * L.T
        return OK, x, P, np.vstack([x[None, :], x + U, x - U])

    def predict_moments(self, sigmas_f: Array, Q: Array) -> tuple[int, Any, Any, Any]:
        """After propagation: (status, x, P, redrawn sigmas)."""
        if not np.all(np.isfinite(sigmas_f)):
            return PROCESS_NONFINITE, None, None, None
        x, P = moments(sigmas_f, self.Wm, self.Wc)
        return self.hygiene(x, P + Q)

    def update(self, sigmas_f: Array, x: Array, P: Array, sig_h: Array, z: Array, R: Array, thr: float,
               fthr: float, frozen: Array, freeze_idx: Array) -> tuple[int, float, Any, Any, Any, Any]:
        """The gated update after the measurement function: (status, nis, x, P, sigmas, aux),
        aux = K, y, S, SI packed (:func:`unpack_aux`). ``thr``: the gate; ``fthr``: the NIS
        above which ``freeze_idx`` are frozen too; ``frozen``, ``freeze_idx``: boolean masks."""
        nan = float("nan")
        if not np.all(np.isfinite(sig_h)):
            return MEAS_NONFINITE, nan, None, None, None, None
        zp, S = moments(sig_h, self.Wm, self.Wc)
        S = S + R
        dz = sig_h - zp
        dx = sigmas_f - x
        Pxz = (dx.T * self.Wc) @ dz
        y = z - zp
        if S.shape == (1, 1):           # one measurement: a scalar division
            if not S[0, 0] > 0.0:
                return SINGULAR_S, nan, None, None, None, None
            SI = 1.0 / S
        else:
            try:
                SI = np.linalg.inv(S)
            except np.linalg.LinAlgError:
                return SINGULAR_S, nan, None, None, None, None
        nis = float(y @ SI @ y)
        if nis > thr:
            return GATED, nis, None, None, None, None
        K = Pxz @ SI
        mask = frozen | freeze_idx if nis > fthr else frozen
        if mask.any():
            K[mask, :] = 0.0
            P = P - K @ Pxz.T - Pxz @ K.T + K @ S @ K.T
        else:
            P = P - K @ S @ K.T
        x = x + K @ y
        aux = np.concatenate([K.ravel(), y, S.ravel(), SI.ravel()])
        st, x, P, sig = self.hygiene(x, P)
        return st, nis, x, P, sig, aux

    def update_states(self, sigmas_f: Array, x: Array, P: Array, m: int, z: Array, R: Array, thr: float,
                      fthr: float, frozen: Array, freeze_idx: Array) -> tuple[int, float, Any, Any, Any, Any]:
        """:meth:`update` for a measurement of the first m states (``hx = X[:, :m]``)."""
        return self.update(sigmas_f, x, P, sigmas_f[:, :m], z, R, thr, fthr, frozen, freeze_idx)


def make_steps(points: MerweScaledSigmaPoints, backend: str | None = None):
    """The generic steps of the backend :func:`~.backend.choose` picks."""
    if choose(backend) == "numba":
        from .fastukf import NumbaSteps
        return NumbaSteps(points)
    return NumpySteps(points)


# ---------------------------------------------------------------------------------------------
class UnscentedFilter:
    """The gated, self-repairing UKF (see the module docstring).

    ``fx_batch(sigmas (N, n), dt, **fx_args) -> (N, n)``: the process model of :meth:`predict`;
    ``gate``: chi-square probability of the innovation gate, in (0, 1); ``recovery``: the
    policy of channels that recover from a lock-out (None: none); ``backend``: "numpy",
    "numba" or None (:func:`~.backend.choose`).
    """

    def __init__(self, dim_x: int, fx_batch: Callable[..., Array] | None, x0: Array, P0: Array, Q: Array,
                 gate: float = 0.9999, points: MerweScaledSigmaPoints | None = None,
                 recovery: GateRecovery | None = None, backend: str | None = None):
        if not 0.0 < gate < 1.0:
            raise ValueError(f"gate must be a probability in (0, 1), got {gate!r}")
        self.dim_x = dim_x
        self.points = points or sigma_points(dim_x)
        if not isinstance(self.points, MerweScaledSigmaPoints) or self.points.n != dim_x:
            raise ValueError("points must be MerweScaledSigmaPoints of the state dimension")
        self.steps = make_steps(self.points, backend)
        #: the backend of the steps, "numpy" or "numba"
        self.backend: str = self.steps.name
        self.Wm, self.Wc = self.points.Wm, self.points.Wc
        pts = self.points
        #: the factors of MerweScaledSigmaPoints.sigma_points and of the redrawn points
        self.scale_sq = float(pts.alpha**2 * (dim_x + pts.kappa))
        self.c_redraw = self.steps.c_redraw
        self.fx_batch = fx_batch
        self.x0 = np.array(x0, float)
        self.P0 = np.array(P0, float)
        self.Q = np.array(Q, float)
        self.gate = gate
        self.recovery = recovery
        self._recovery_scale = (None if recovery is None else
                                np.outer(np.sqrt(np.asarray(recovery.inflation, float)),
                                         np.sqrt(np.asarray(recovery.inflation, float))))
        self.counts: Counter[str] = Counter()
        #: the caller's view of the refused samples of a recovering channel, for its next update:
        #: None (none: recover after ``after`` refusals), True (they agree with each other: one
        #: smooth motion; recover at this refusal), False (they disagree: keep refusing until
        #: the recovery's ``lockout``)
        self.recovery_agree: bool | None = None
        self.events: list[str] = []
        self._masks: dict[tuple[int, ...], Array] = {}
        self._freezes: dict[Any, tuple[Array, float, Array]] = {}
        self._last_freeze: tuple = (None, None, None)
        self._no_freeze = (self._mask(()), math.inf, self._mask(()))
        # the last update's gain, innovation and its covariance (filterpy's initial values)
        self.K, self.y = np.zeros((dim_x, 1)), np.zeros(1)
        self.S, self.SI = np.zeros((1, 1)), np.zeros((1, 1))
        self.reset()

    # -- lifecycle ---------------------------------------------------------------------------
    def reset(self, x0: Array | None = None, P0: Array | None = None) -> None:
        """Start again from (x0, P0) (default: the configured prior); the gate-recovery count
        starts again too."""
        self._restart(x0, P0)
        self._gated = 0

    def _restart(self, x0: Array | None = None, P0: Array | None = None) -> None:
        self.x = np.array(self.x0 if x0 is None else x0, float)
        self.P = np.array(self.P0 if P0 is None else P0, float)
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
        self.sigmas_f = self.points.sigma_points(self.x, self.P)

    def _reinit(self, why: str) -> None:
        self.counts[f"reinit:{why}"] += 1
        self.events.append(why)
        self._restart()

    # The filterpy attributes x_prior, P_prior, x_post, P_post, K, y, S, SI: the steps hand
    # them over packed, one array per step, unpacked (as views) when first read.
    _GROUPS = {"x_prior": "prior", "P_prior": "prior", "x_post": "post", "P_post": "post",
               "K": "gain", "y": "gain", "S": "gain", "SI": "gain"}
    _MEMBERS = {"prior": ("x_prior", "P_prior"), "post": ("x_post", "P_post"), "gain": ("K", "y", "S", "SI")}

    def _lazy_get(self, name: str) -> Array:
        d = self.__dict__
        group = self._GROUPS[name]
        pend = d.get("_pend_" + group)
        if pend is not None:
            d["_pend_" + group] = None
            arr, m, packed = pend
            vals = unpack(arr, self.dim_x, m, group) if packed else unpack_aux(arr, self.dim_x, m)
            for member, v in zip(self._MEMBERS[group], vals):
                d["_v_" + member] = v
        return d["_v_" + name]

    def _lazy_set(self, name: str, value: Array) -> None:
        d = self.__dict__
        if d.get("_pend_" + self._GROUPS[name]) is not None:
            self._lazy_get(name)           # the group's other members keep their values
        d["_v_" + name] = value

    def _pending(self, group: str, arr: Array, m: int = 0, packed: bool = True) -> None:
        self.__dict__["_pend_" + group] = (arr, m, packed)

    x_prior = property(lambda self: self._lazy_get("x_prior"), lambda self, v: self._lazy_set("x_prior", v))
    P_prior = property(lambda self: self._lazy_get("P_prior"), lambda self, v: self._lazy_set("P_prior", v))
    x_post = property(lambda self: self._lazy_get("x_post"), lambda self, v: self._lazy_set("x_post", v))
    P_post = property(lambda self: self._lazy_get("P_post"), lambda self, v: self._lazy_set("P_post", v))
    K = property(lambda self: self._lazy_get("K"), lambda self, v: self._lazy_set("K", v))
    y = property(lambda self: self._lazy_get("y"), lambda self, v: self._lazy_set("y", v))
    S = property(lambda self: self._lazy_get("S"), lambda self, v: self._lazy_set("S", v))
    SI = property(lambda self: self._lazy_get("SI"), lambda self, v: self._lazy_set("SI", v))

    # -- predict -------------------------------------------------------------------------------
    def predict(self, dt: float, Q: Array | None = None, **fx_args) -> bool:
        """Propagate by dt through ``fx_batch``; False (after re-initialising) if the prediction
        is unusable. Raises ValueError where x or P is not finite (no sigma points exist)."""
        st, sig = self.steps.sigma_points(self.x, self.P)
        if st != OK:
            return self._take_prediction(st, self.x, self.P, sig)
        assert self.fx_batch is not None, "this filter has no process model: use predict_by"
        self.sigmas_f = np.asarray(self.fx_batch(sig, dt, **fx_args), float)
        q = np.asarray(self.Q if Q is None else Q, float)
        return self._take_prediction(*self.steps.predict_moments(np.ascontiguousarray(self.sigmas_f), q))

    def predict_by(self, kernel: Callable[..., tuple], *args: Any) -> bool:
        """A whole prediction in one call, ``kernel(x, P, Wm, Wc, scale_sq, c_redraw, *args)
        -> (status, x, P, sigmas)`` (e.g. :func:`~.fastukf.predict_corner`); as :meth:`predict`."""
        return self._take_prediction(*kernel(self.x, self.P, self.Wm, self.Wc, self.scale_sq, self.c_redraw,
                                             *args))

    def _take_prediction(self, status: int, x: Array, P: Array, sigmas: Array | None) -> bool:
        """A step's prediction: the counts, re-initialisations and repairs for its status; True
        if the prediction is usable."""
        if status != OK:
            if status == SIGMA_NONFINITE:
                raise ValueError("array must not contain infs or NaNs")
            if status == SIGMA_NOT_PD:
                self._reinit("sigma points: covariance not positive definite")
                return False
            if status == PROCESS_NONFINITE:
                self._reinit("process model returned non-finite values")
                return False
            self.x, self.P = x, P
            if status == HYGIENE_NONFINITE:
                self._reinit("non-finite state or covariance")
                return False
            if not self._repair():                  # HYGIENE_REPAIR
                return False
            sigmas = self._sigmas_from_chol()
        else:
            self.x, self.P = x, P
        self.sigmas_f = sigmas
        self.x_prior, self.P_prior = x.copy(), self.P.copy()
        return True

    # -- update --------------------------------------------------------------------------------
    def _mask(self, idx: tuple[int, ...]) -> Array:
        m = self._masks.get(idx)
        if m is None:
            m = np.zeros(self.dim_x, np.bool_)
            m[list(idx)] = True
            m = self._masks[idx] = m
        return m

    def _freeze(self, frozen: tuple[int, ...], freeze_above: tuple[float, tuple[int, ...]] | None
                ) -> tuple[Array, float, Array]:
        if freeze_above is None and not frozen:
            return self._no_freeze
        last = self._last_freeze            # the same two objects as the last call: the usual case
        if last[0] is frozen and last[1] is freeze_above:
            return last[2]
        key = (frozen, freeze_above)
        got = self._freezes.get(key)
        if got is None:
            if freeze_above is None:
                got = self._mask(tuple(frozen)), math.inf, self._mask(())
            else:
                got = self._mask(tuple(frozen)), float(freeze_above[0]), self._mask(tuple(freeze_above[1]))
            self._freezes[key] = got
        self._last_freeze = (frozen, freeze_above, got)
        return got

    @staticmethod
    def _finite_z(z: Any) -> Array | None:
        """z as a float64 vector, or None if a value is not finite."""
        if not (type(z) is np.ndarray and z.dtype is _F64 and z.ndim == 1):
            z = np.atleast_1d(np.asarray(z, float)).ravel()
        for v in z.tolist():
            if not _isfinite(v):
                return None
        return z

    @staticmethod
    def _square(R: Any, m: int) -> Array:
        """R as a float64 (m, m) matrix."""
        if type(R) is np.ndarray and R.dtype is _F64 and R.ndim == 2 and R.size == m * m:
            return R
        return np.asarray(np.atleast_2d(R), float).reshape(m, m)

    def _non_finite_z(self) -> UpdateResult:
        self.counts["rejected:non-finite measurement"] += 1
        return UpdateResult(False, float("nan"), "non-finite measurement")

    def update_with(self, z: Array, R: Array, hx_batch: Callable[[Array], Array], frozen: tuple[int, ...] = (),
                    freeze_above: tuple[float, tuple[int, ...]] | None = None) -> UpdateResult:
        """Gated measurement update with ``hx_batch(sigmas (N, n)) -> (N, m)``.

        ``frozen`` state indices are not corrected by this measurement (Schmidt "consider"
        states): their gain rows are zero, and P is updated with the form valid for any gain,
        P - K Pxz' - Pxz K' + K S K'. ``freeze_above = (nis, indices)`` also freezes those
        states when this very innovation's NIS exceeds ``nis`` (decided before correcting).
        """
        zf = self._finite_z(z)
        if zf is None:
            return self._non_finite_z()
        sig_h = np.atleast_2d(np.asarray(hx_batch(self.sigmas_f), float))
        if sig_h.shape != (self.sigmas_f.shape[0], zf.size):
            raise ValueError(f"measurement function returned {sig_h.shape}, expected "
                             f"({self.sigmas_f.shape[0]}, {zf.size})")
        R = self._square(R, zf.size)
        thr = gate_threshold(self.gate, zf.size)
        fr, fthr, fidx = self._freeze(frozen, freeze_above)
        res = self.steps.update(self.sigmas_f, self.x, self.P, np.ascontiguousarray(sig_h), zf, R, thr, fthr,
                                fr, fidx)
        return self._take_update(zf, thr, *res)

    def update_states(self, z: Array, R: Array, m: int, frozen: tuple[int, ...] = (),
                      freeze_above: tuple[float, tuple[int, ...]] | None = None,
                      recover: bool = False) -> UpdateResult:
        """:meth:`update_with` for a measurement of the first ``m`` states (``hx = X[:, :m]``).
        ``recover``: this channel takes part in the :class:`GateRecovery`."""
        zf = self._finite_z(z)
        if zf is None:
            return self._non_finite_z()
        if zf.size != m:
            raise ValueError(f"measurement of {m} states with {zf.size} values")
        R = self._square(R, m)
        thr = gate_threshold(self.gate, m)
        fr, fthr, fidx = self._freeze(frozen, freeze_above)
        res = self._take_update(zf, thr, *self.steps.update_states(self.sigmas_f, self.x, self.P, m, zf, R, thr,
                                                                   fthr, fr, fidx))
        return self._recovered(zf, R, m, res) if recover else res

    def update_by(self, kernel: Callable[..., tuple], z: Array, R: Array, *args: Any,
                  frozen: tuple[int, ...] = ()) -> UpdateResult:
        """A measurement function and the gated update in one call, ``kernel(sigmas_f, x, P, Wm,
        Wc, c_redraw, gate, freeze_nis, frozen, freeze_idx, z, R, *args) -> (status, nis, x, P,
        sigmas, aux)`` (e.g. :func:`~.fastukf.update_member_force`); the gate is this filter's."""
        zf = self._finite_z(z)
        if zf is None:
            return self._non_finite_z()
        R = self._square(R, zf.size)
        thr = gate_threshold(self.gate, zf.size)
        fr, fthr, fidx = self._freeze(frozen, None)
        res = kernel(self.sigmas_f, self.x, self.P, self.Wm, self.Wc, self.c_redraw, thr, fthr, fr, fidx, zf, R,
                     *args)
        return self._take_update(zf, thr, *res)

    def step_by(self, kernel: Callable[..., tuple], predict_args: tuple, z: Array, R: Array, m: int,
                frozen: tuple[int, ...] = (), freeze_above: tuple[float, tuple[int, ...]] | None = None,
                recover: bool = False) -> UpdateResult | None:
        """A prediction and the update of the first ``m`` states in one call, ``kernel(x, P, Wm,
        Wc, scale_sq, c_redraw, m, gate, freeze_nis, frozen, freeze_idx, z, R, *predict_args)
        -> (predict status, update status, nis, x, P, sigmas, pack)`` (e.g.
        :func:`~.fastukf.step_corner`): as :meth:`predict_by` then :meth:`update_states`.
        None where the prediction failed (the filter was re-initialised)."""
        zf = self._finite_z(z)
        if zf is None or zf.size != m:
            raise ValueError("step_by needs m finite measurement values")
        R = self._square(R, m)
        thr = gate_threshold(self.gate, m)
        fr, fthr, fidx = self._freeze(frozen, freeze_above)
        pst, ust, nis, x, P, sig, pack = kernel(self.x, self.P, self.Wm, self.Wc, self.scale_sq, self.c_redraw,
                                                m, thr, fthr, fr, fidx, zf, R, *predict_args)
        if pst != OK:
            if not self._take_prediction(pst, x, P, sig):
                return None
            return self.update_states(zf, R, m, frozen, freeze_above, recover)     # repaired P
        self._pending("prior", pack)
        self.x, self.P, self.sigmas_f = x, P, sig      # the prior, if the update is rejected
        res = self._take_update(zf, thr, ust, nis, x, P, sig, pack, True)
        if res.accepted:
            self._gated = 0
            return res
        return self._recovered(zf, R, m, res) if recover else res

    def _take_update(self, z: Array, thr: float, status: int, nis: float, x: Array, P: Array, sigmas: Array,
                     aux: Array, packed: bool = False) -> UpdateResult:
        """A step's update: the counts, reasons, re-initialisations and repairs for its status.
        ``aux``: the update's K, y, S, SI (``packed``: a fused step's pack, x_post and P_post
        included). An accepted NIS above ``thr`` is rejected here too: nothing passes the gate."""
        if status in (OK, HYGIENE_REPAIR) and not nis <= thr:
            status = GATED
        if status != OK:
            if status == MEAS_NONFINITE:
                self.counts["rejected:measurement model non-finite"] += 1
                return UpdateResult(False, float("nan"), "measurement model non-finite")
            if status == SINGULAR_S:
                self.counts["rejected:singular innovation covariance"] += 1
                return UpdateResult(False, float("nan"), "singular innovation covariance")
            if status == GATED:
                self.counts["rejected:innovation gate"] += 1
                return UpdateResult(False, nis, "innovation gate")
        self.P, self.x = P, x
        self._pending("gain", aux, z.size, packed)
        self.z = z
        if status != OK:
            if status == HYGIENE_NONFINITE:
                self._reinit("non-finite state or covariance")
                return UpdateResult(False, nis, "re-initialised")
            if not self._repair():                  # HYGIENE_REPAIR
                return UpdateResult(False, nis, "re-initialised")
            sigmas = self._sigmas_from_chol()
        self.sigmas_f = sigmas
        if status == OK and packed:
            self._pending("post", aux)
        else:
            self.x_post, self.P_post = x.copy(), self.P.copy()
        self.counts["accepted"] += 1
        return UpdateResult(True, nis)

    def _recovered(self, z: Array, R: Array, m: int, res: UpdateResult) -> UpdateResult:
        """The :class:`GateRecovery` of a recovering channel, after its update ``res``."""
        if res.accepted:
            self._gated = 0
            return res
        rec = self.recovery
        if rec is not None and res.reason == "innovation gate":
            self._gated += 1
            agree = self.recovery_agree
            if agree is None:
                recover = self._gated >= rec.after
            else:
                recover = agree or self._gated >= (rec.lockout if rec.lockout > 0 else rec.after)
            if agree is False and self._gated >= rec.after:
                self.counts["gate recovery: forced after the lock-out (the refused samples disagree)" if recover
                            else "gate recovery: withheld (the refused samples disagree)"] += 1
            if recover:
                self.counts["gate recovery: covariance inflated"] += 1
                self.P = self.P * self._recovery_scale
                self.sigmas_f = self.draw_sigmas()
                fr = self._mask(tuple(rec.frozen))
                res = self._take_update(z, math.inf, *self.steps.update_states(
                    self.sigmas_f, self.x, self.P, m, z, R, math.inf, math.inf, fr, self._mask(())))
        if res.accepted:
            self._gated = 0
        return res

    def set_prior(self, x: Array, P: Array) -> None:
        """Replace the prior at the filter's time by (x, P), e.g. that of a manoeuvre hypothesis a
        caller has checked against the data; the gate-recovery run starts again. Raises
        ValueError / LinAlgError where (x, P) has no sigma points."""
        self.x, self.P = np.array(x, float), np.array(P, float)
        self.sigmas_f = self.draw_sigmas()
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()
        self._gated = 0

    # -- covariance hygiene --------------------------------------------------------------------
    def _repair(self) -> bool:
        """A symmetric P whose Cholesky failed: clip its eigenvalues (counted), or re-initialise."""
        w, v = np.linalg.eigh(self.P)
        floor = 1e-12 * max(float(np.max(np.abs(np.diag(self.P0)))), 1e-300)
        self.P = (v * np.maximum(w, floor)) @ v.T
        self.P = 0.5 * (self.P + self.P.T)
        self.counts["repaired covariance"] += 1
        try:
            self._chol = np.linalg.cholesky(self.P)
        except np.linalg.LinAlgError:
            self._reinit("covariance not positive definite")
            return False
        return True

    def draw_sigmas(self) -> Array:
        """Sigma points of the current (x, P). Raises ValueError on a non-finite and
        LinAlgError on a non-positive-definite P."""
        st, sig = self.steps.sigma_points(self.x, self.P)
        if st == SIGMA_NONFINITE:
            raise ValueError("array must not contain infs or NaNs")
        if st == SIGMA_NOT_PD:
            raise np.linalg.LinAlgError("covariance is not positive definite")
        return sig

    def _sigmas_from_chol(self) -> Array:
        """Sigma points of (x, P) from the Cholesky factor the repair just computed."""
        U = self.c_redraw * self._chol.T
        return np.vstack([self.x[None, :], self.x + U, self.x - U])
