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
"""
from __future__ import annotations

from collections import Counter
import functools
from dataclasses import dataclass
from typing import Callable

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.linalg.lapack import dpotrf as _dpotrf
from scipy.stats import chi2

Array = np.ndarray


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

    # -- update --------------------------------------------------------------------------------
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
