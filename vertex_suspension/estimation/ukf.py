"""Unscented Kalman filter on filterpy, hardened for a rover that runs unattended.

:class:`UnscentedFilter` is a ``filterpy.kalman.UnscentedKalmanFilter`` with

* batched sigma propagation: the process model receives all sigma points at once
  (``fx_batch(sigmas (N, n), dt, **kw) -> (N, n)``), instead of filterpy's per-point loop;
  after the prediction the sigma points are redrawn from the prior (x, P + Q), so that the
  update accounts for the process noise (exact on a linear model);
* measurement updates with a per-call measurement function (the set of sensors present
  changes from step to step: missing measurements simply skip their update), gated by the
  Mahalanobis distance: an innovation whose NIS exceeds the chi-square quantile ``gate`` is
  rejected and counted, and the prior is kept;
* covariance hygiene: P is symmetrised after every step and checked positive definite
  (Cholesky); a P that is not is repaired by clipping eigenvalues, and a non-finite state or
  covariance (or a failed repair) is reported and the filter re-initialised, never propagated.

The filter's textbook attributes (``x``, ``P``, ``Q``, ``R``, ``K``, ``y``, ``S``, ``x_prior``,
``x_post``) keep their filterpy meaning.

Compiled steps (:mod:`.fastukf`, numba): with ``compiled = True`` (the default where numba is
available and the points are Van der Merwe's) the sigma points, the unscented moments, the
measurement update and the hygiene run as single compiled calls; the process and measurement
functions are still the caller's. :meth:`finish_predict` / :meth:`finish_update` turn a
kernel's status into the same counts, reasons and re-initialisations as the numpy code, which
stays the reference (``compiled = False``) and is what the tests compare the kernels with.
"""
from __future__ import annotations

from collections import Counter
import functools
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.linalg.lapack import dpotrf as _dpotrf
from scipy.stats import chi2

Array = np.ndarray

try:
    from . import fastukf as _fk
except ImportError:          # numba unavailable: the numpy path serves
    _fk = None

#: the compiled steps can be used (numba importable)
COMPILED = _fk is not None


@dataclass(frozen=True)
class UpdateResult:
    accepted: bool
    nis: float
    reason: str = ""


@functools.lru_cache(maxsize=None)
def _chi2_ppf(q: float, dof: int) -> float:
    """``chi2.ppf(q, dof)``, computed once per (q, dof): it is the gate of every update."""
    return float(chi2.ppf(q, dof))


class _MerwePoints(MerweScaledSigmaPoints):
    """filterpy's Van der Merwe points, the same numbers with less overhead per call.

    filterpy computes ``U = scipy.linalg.cholesky((lambda + n) P)`` (LAPACK ``dpotrf``, upper,
    other triangle zeroed) and rows ``x - (-U[k])``, ``x - U[k]``; this calls the same LAPACK
    routine directly and fills the rows in two vectorised subtractions, which gives the same
    floats bit for bit (``test_ukf`` checks it), in about a third of the time.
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


class UnscentedFilter(UnscentedKalmanFilter):
    def __init__(self, dim_x: int, fx_batch: Callable[..., Array], x0: Array, P0: Array, Q: Array,
                 gate: float = 0.9999, points: MerweScaledSigmaPoints | None = None):
        pts = points or sigma_points(dim_x)
        super().__init__(dim_x=dim_x, dim_z=1, dt=1.0, hx=lambda x: x[:1], fx=lambda x, dt: x, points=pts)
        self.fx_batch = fx_batch
        self.x0 = np.array(x0, float)
        self.P0 = np.array(P0, float)
        self.Q = np.array(Q, float)
        self.gate = gate
        self.counts: Counter[str] = Counter()
        self._gate_cache: dict[tuple[float, int], float] = {}
        self.events: list[str] = []
        merwe = isinstance(pts, MerweScaledSigmaPoints)
        #: run the steps through the compiled kernels (:mod:`.fastukf`); False: numpy reference
        self.compiled = COMPILED and merwe
        if merwe:
            # the factors of MerweScaledSigmaPoints.sigma_points and _sigmas_from_chol
            self.scale_sq = float(pts.alpha**2 * (dim_x + pts.kappa))
            lam = pts.alpha**2 * (dim_x + pts.kappa) - dim_x
            self.c_redraw = float(np.sqrt(lam + dim_x))
        self._masks: dict[tuple[int, ...], Array] = {}
        self.reset()

    # -- lifecycle ---------------------------------------------------------------------------
    def reset(self, x0: Array | None = None, P0: Array | None = None) -> None:
        self.x = np.array(self.x0 if x0 is None else x0, float)
        self.P = np.array(self.P0 if P0 is None else P0, float)
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
        self.sigmas_f = self.points_fn.sigma_points(self.x, self.P)

    def _reinit(self, why: str) -> None:
        self.counts[f"reinit:{why}"] += 1
        self.events.append(why)
        self.reset()

    # -- predict -------------------------------------------------------------------------------
    def compute_process_sigmas(self, dt: float, fx=None, **fx_args) -> None:
        sigmas = self.points_fn.sigma_points(self.x, self.P)
        self.sigmas_f = np.asarray(self.fx_batch(sigmas, dt, **fx_args), float)

    def predict(self, dt: float, Q: Array | None = None, **fx_args) -> bool:  # type: ignore[override]
        """Propagate by dt; returns False (after re-initialising) if the prediction is unusable."""
        if self.compiled:
            st, sig = _fk.sigma_points(self.x, self.P, self.scale_sq)
            if st != _fk.OK:
                return self.finish_predict(st, self.x, self.P, sig)
            self.sigmas_f = np.asarray(self.fx_batch(sig, dt, **fx_args), float)
            q = np.asarray(self.Q if Q is None else Q, float)
            return self.finish_predict(*_fk.predict_moments(np.ascontiguousarray(self.sigmas_f), self.Wm,
                                                            self.Wc, q, self.c_redraw))
        try:
            self.compute_process_sigmas(dt, **fx_args)
        except np.linalg.LinAlgError:
            self._reinit("sigma points: covariance not positive definite")
            return False
        if not np.all(np.isfinite(self.sigmas_f)):
            self._reinit("process model returned non-finite values")
            return False
        q = self.Q if Q is None else Q
        self.x = self.Wm @ self.sigmas_f
        dx = self.sigmas_f - self.x
        self.P = (dx.T * self.Wc) @ dx + q
        if not self._hygiene():
            return False
        # redraw the sigma points from the prior so the update sees the process noise too
        # (exact on linear models; filterpy reuses the propagated points)
        self.sigmas_f = self._sigmas_from_chol()
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()
        return True

    def finish_predict(self, status: int, x: Array, P: Array, sigmas: Array) -> bool:
        """Take the result of a compiled prediction (:mod:`.fastukf`): the reference's counts,
        re-initialisations and repairs for its status; True if the prediction is usable."""
        if status != 0:
            if status == _fk.SIGMA_NONFINITE:         # the reference raises here too
                raise ValueError("array must not contain infs or NaNs")
            if status == _fk.SIGMA_NOT_PD:
                self._reinit("sigma points: covariance not positive definite")
                return False
            if status == _fk.PROCESS_NONFINITE:
                self._reinit("process model returned non-finite values")
                return False
            self.x, self.P = x, P
            if status == _fk.HYGIENE_NONFINITE:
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

    # The filterpy attributes x_prior, P_prior, x_post, P_post, K, y, S, SI: the compiled steps
    # hand them over packed, one array per step, unpacked (as views) when first read.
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
            vals = _fk.unpack(arr, self._dim_x, m, group) if packed else _fk.unpack_aux(arr, self._dim_x, m)
            for member, v in zip(self._MEMBERS[group], vals):
                d["_v_" + member] = v
        return d["_v_" + name]

    def _lazy_set(self, name: str, value: Array) -> None:
        d = self.__dict__
        if d.get("_pend_" + self._GROUPS[name]) is not None:
            self._lazy_get(name)           # the group's other members keep their values
        d["_v_" + name] = value

    def _pending(self, group: str, arr: Array, m: int = 0, packed: bool = True) -> None:
        """Publish a group of attributes from ``step_corner``'s pack (``packed``) or from an
        update's K, y, S, SI array; unpacked when read."""
        self.__dict__["_pend_" + group] = (arr, m, packed)

    x_prior = property(lambda self: self._lazy_get("x_prior"), lambda self, v: self._lazy_set("x_prior", v))
    P_prior = property(lambda self: self._lazy_get("P_prior"), lambda self, v: self._lazy_set("P_prior", v))
    x_post = property(lambda self: self._lazy_get("x_post"), lambda self, v: self._lazy_set("x_post", v))
    P_post = property(lambda self: self._lazy_get("P_post"), lambda self, v: self._lazy_set("P_post", v))
    K = property(lambda self: self._lazy_get("K"), lambda self, v: self._lazy_set("K", v))
    y = property(lambda self: self._lazy_get("y"), lambda self, v: self._lazy_set("y", v))
    S = property(lambda self: self._lazy_get("S"), lambda self, v: self._lazy_set("S", v))
    SI = property(lambda self: self._lazy_get("SI"), lambda self, v: self._lazy_set("SI", v))

    def finish_step(self, z: Array, status: int, nis: float, x: Array, P: Array, sigmas: Array,
                    pack: Array) -> UpdateResult:
        """Take the result of a fused compiled prediction (whose status was OK) and update
        (:func:`.fastukf.step_corner`): the prior, then the update as :meth:`finish_update`."""
        self._pending("prior", pack)
        self.x, self.P, self.sigmas_f = x, P, sigmas      # the prior, if the update is rejected
        return self.finish_update(z, status, nis, x, P, sigmas, pack, packed=True)

    # -- update --------------------------------------------------------------------------------
    def _mask(self, idx: tuple[int, ...]) -> Array:
        m = self._masks.get(idx)
        if m is None:
            m = np.zeros(self.x.size, np.bool_)
            m[list(idx)] = True
            m = self._masks[idx] = m
        return m

    def update_states(self, z: Array, R: Array, m: int, gate: bool = True, frozen: tuple[int, ...] = (),
                      freeze_above: tuple[float, tuple[int, ...]] | None = None) -> UpdateResult:
        """:meth:`update_with` for a measurement of the first ``m`` states (``hx = X[:, :m]``),
        in one compiled call where :attr:`compiled`."""
        if not (self.compiled and m <= 2):
            return self.update_with(z, R, lambda X: X[:, :m], gate=gate, frozen=frozen, freeze_above=freeze_above)
        z = np.atleast_1d(np.asarray(z, float))
        if z.size != m:
            raise ValueError(f"measurement of {m} states with {z.size} values")
        for v in z:
            if not math.isfinite(v):
                self.counts["rejected:non-finite measurement"] += 1
                return UpdateResult(False, float("nan"), "non-finite measurement")
        thr = _chi2_ppf(self.gate, m) if gate else math.inf
        if freeze_above is None:
            fthr, fidx = math.inf, ()
        else:
            fthr, fidx = float(freeze_above[0]), tuple(freeze_above[1])
        res = _fk.update_states(self.sigmas_f, self.x, self.P, self.Wm, self.Wc, m, z,
                                np.asarray(R, float).reshape(m, m), thr, fthr, self._mask(tuple(frozen)),
                                self._mask(fidx), self.c_redraw)
        return self.finish_update(z, *res)

    def finish_update(self, z: Array, status: int, nis: float, x: Array, P: Array, sigmas: Array,
                      aux: Array, packed: bool = False) -> UpdateResult:
        """Take the result of a compiled update (:mod:`.fastukf`): the reference's counts,
        reasons, re-initialisations and repairs for its status. ``aux``: the update's K, y, S,
        SI (``packed``: :func:`.fastukf.step_corner`'s pack, x_post and P_post included)."""
        if status != 0:
            if status == _fk.MEAS_NONFINITE:
                self.counts["rejected:measurement model non-finite"] += 1
                return UpdateResult(False, float("nan"), "measurement model non-finite")
            if status == _fk.SINGULAR_S:
                self.counts["rejected:singular innovation covariance"] += 1
                return UpdateResult(False, float("nan"), "singular innovation covariance")
            if status == _fk.GATED:
                self.counts["rejected:innovation gate"] += 1
                return UpdateResult(False, nis, "innovation gate")
        self.P, self.x = P, x
        self._pending("gain", aux, z.size, packed)
        self.z = z
        if status != 0:
            if status == _fk.HYGIENE_NONFINITE:
                self._reinit("non-finite state or covariance")
                return UpdateResult(False, nis, "re-initialised")
            if not self._repair():                  # HYGIENE_REPAIR
                return UpdateResult(False, nis, "re-initialised")
            sigmas = self._sigmas_from_chol()
        self.sigmas_f = sigmas
        if status == 0 and packed:
            self._pending("post", aux)
        else:
            self.x_post, self.P_post = x.copy(), self.P.copy()
        self.counts["accepted"] += 1
        return UpdateResult(True, nis)

    def update_with(self, z: Array, R: Array, hx_batch: Callable[[Array], Array],
                    gate: bool = True, frozen: tuple[int, ...] = (),
                    freeze_above: tuple[float, tuple[int, ...]] | None = None) -> UpdateResult:
        """Measurement update with ``hx_batch(sigmas (N, n)) -> (N, m)``; gated by NIS.

        ``frozen`` state indices are not corrected by this measurement (Schmidt "consider"
        states): their gain rows are zero, and P is updated with the form valid for any gain,
        P - K Pxz' - Pxz K' + K S K'. ``freeze_above = (nis, indices)`` also freezes those
        states when this very innovation's NIS exceeds ``nis`` (decided before correcting).
        """
        z = np.atleast_1d(np.asarray(z, float))
        if not np.all(np.isfinite(z)):
            self.counts["rejected:non-finite measurement"] += 1
            return UpdateResult(False, float("nan"), "non-finite measurement")
        sig_h = np.atleast_2d(np.asarray(hx_batch(self.sigmas_f), float))
        if sig_h.shape != (self.sigmas_f.shape[0], z.size):
            raise ValueError(f"measurement function returned {sig_h.shape}, expected "
                             f"({self.sigmas_f.shape[0]}, {z.size})")
        if self.compiled and z.size <= 2:
            if freeze_above is None:
                fthr, fidx = math.inf, ()
            else:
                fthr, fidx = float(freeze_above[0]), tuple(freeze_above[1])
            res = _fk.update(self.sigmas_f, self.x, self.P, self.Wm, self.Wc, np.ascontiguousarray(sig_h), z,
                             np.asarray(np.atleast_2d(R), float).reshape(z.size, z.size),
                             _chi2_ppf(self.gate, z.size) if gate else math.inf, fthr,
                             self._mask(tuple(frozen)), self._mask(fidx), self.c_redraw)
            return self.finish_update(z, *res)
        if not np.all(np.isfinite(sig_h)):
            self.counts["rejected:measurement model non-finite"] += 1
            return UpdateResult(False, float("nan"), "measurement model non-finite")
        zp = self.Wm @ sig_h
        dz = sig_h - zp
        S = (dz.T * self.Wc) @ dz + np.atleast_2d(R)
        dx = self.sigmas_f - self.x
        Pxz = (dx.T * self.Wc) @ dz
        y = z - zp
        if S.shape == (1, 1):           # one measurement: a scalar division
            if not S[0, 0] > 0.0:
                self.counts["rejected:singular innovation covariance"] += 1
                return UpdateResult(False, float("nan"), "singular innovation covariance")
            SI = 1.0 / S
        else:
            try:
                SI = np.linalg.inv(S)
            except np.linalg.LinAlgError:
                self.counts["rejected:singular innovation covariance"] += 1
                return UpdateResult(False, float("nan"), "singular innovation covariance")
        nis = float(y @ SI @ y)
        if gate and nis > _chi2_ppf(self.gate, z.size):
            self.counts["rejected:innovation gate"] += 1
            return UpdateResult(False, nis, "innovation gate")
        K = Pxz @ SI
        if freeze_above is not None and nis > freeze_above[0]:
            frozen = tuple(sorted(set(frozen) | set(freeze_above[1])))
        if frozen:
            K[list(frozen), :] = 0.0
            self.P = self.P - K @ Pxz.T - Pxz @ K.T + K @ S @ K.T
        else:
            self.P = self.P - K @ S @ K.T
        self.x = self.x + K @ y
        self.K, self.y, self.S, self.SI = K, y, S, SI
        self.z = z
        # the posterior sigma points for a following update at the same time
        if not self._hygiene():
            return UpdateResult(False, nis, "re-initialised")
        self.sigmas_f = self._sigmas_from_chol()
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
        self.counts["accepted"] += 1
        return UpdateResult(True, nis)

    def _gate_threshold(self, m: int) -> float:
        key = (self.gate, m)
        if key not in self._gate_cache:
            self._gate_cache[key] = float(chi2.ppf(self.gate, m))
        return self._gate_cache[key]

    # -- covariance hygiene --------------------------------------------------------------------
    def _hygiene(self) -> bool:
        if not (np.all(np.isfinite(self.x)) and np.all(np.isfinite(self.P))):
            self._reinit("non-finite state or covariance")
            return False
        self.P = 0.5 * (self.P + self.P.T)
        try:
            self._chol = np.linalg.cholesky(self.P)
        except np.linalg.LinAlgError:
            return self._repair()
        return True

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
        """Sigma points of the current (x, P), as ``points_fn.sigma_points`` (which raises
        ValueError on a non-finite and LinAlgError on a non-positive-definite P)."""
        if not self.compiled:
            return self.points_fn.sigma_points(self.x, self.P)
        st, sig = _fk.sigma_points(self.x, self.P, self.scale_sq)
        if st == _fk.SIGMA_NONFINITE:
            raise ValueError("array must not contain infs or NaNs")
        if st == _fk.SIGMA_NOT_PD:
            raise np.linalg.LinAlgError("covariance is not positive definite")
        return sig

    def _sigmas_from_chol(self) -> Array:
        """Sigma points of (x, P) from the Cholesky factor the hygiene check just computed."""
        pts = self.points_fn
        n = pts.n
        lam = pts.alpha**2 * (n + pts.kappa) - n
        U = np.sqrt(lam + n) * self._chol.T
        return np.vstack([self.x[None, :], self.x + U, self.x - U])

    def transform(self, fn: Callable[[Array], Array]) -> tuple[Array, Array]:
        """Mean and covariance of ``fn(sigmas) -> (N, k)`` over the current x, P (unscented)."""
        sig = self.points_fn.sigma_points(self.x, self.P)
        out = np.asarray(fn(sig), float)
        if out.ndim == 1:
            out = out[:, None]
        mean = self.Wm @ out
        d = out - mean
        return mean, (d.T * self.Wc) @ d
