"""Compiled steps of the corner filter (numba): UKF predict, measurement update, nowcast frames.

:class:`~.ukf.UnscentedFilter` and :class:`~.corner.CornerEstimator` do each step of a corner's
filter in numpy (the reference, kept and selectable). The same steps are here as single
compiled calls, so that a step costs one call instead of some forty small numpy calls:

* :func:`sigma_points` - Van der Merwe points from the Cholesky factor of ``scale_sq * P``;
* :func:`predict_moments` - unscented mean and covariance of propagated points plus Q, then the
  covariance hygiene (finite check, symmetrise, Cholesky) and the redrawn sigma points;
* :func:`predict_corner` - the corner's whole prediction: sigma points, the RK4 propagation of
  :mod:`.fastprocess` (lag-compensated actuator input interpolated from the ring buffer of
  :class:`~.corner.ActuatorInput`), the process noise of
  :meth:`~.corner.EstimatorSettings.process_noise`, then :func:`predict_moments`;
* :func:`update` / :func:`update_states` - the gated measurement update (NIS, chi-square gate,
  Schmidt-frozen states, P in the form valid for any gain) and the hygiene;
* :func:`nowcast_corner` - one corner's output frames: the posterior predicted to the message
  stamp, outputs, margins, one-sigma values, regime and margin validity, written straight into
  the frame buffers of :meth:`~.vehicle_estimator.VehicleEstimator.frames`.

Every kernel returns a status code (``OK`` or one of the failure codes below); the thin Python
layer turns it into the reference's counts and reasons, re-initialises the filter where the
reference does, and repairs a covariance whose Cholesky failed with the reference's own numpy
code (eigenvalue clipping, rare). Nothing non-finite is propagated.

The expressions and their order are the reference's. The reference's weighted sums and matrix
products go through BLAS, whose summation order and use of FMA are not specified, and its
exponentials through numpy's SIMD ``exp``; here the sums run in index order and ``exp`` is
libm's. The two paths therefore agree to a few ulp per step, not bit for bit
(``test/estimation/test_fastukf.py`` checks 1e-12 relative per step and 1e-9 over whole runs, and equal
counts, decisions and validity flags).
"""
from __future__ import annotations

import math

import numpy as np

from ..model import fast
from ..model.fastprocess import _propagate, supports
from .fastoutputs import _point, evaluate
from .frames import ROW, write_row
from .margins import margin_fault
from .ukf import (GATED, HYGIENE_NONFINITE, HYGIENE_REPAIR, MEAS_NONFINITE, OK, PROCESS_NONFINITE,  # noqa: F401
                  SIGMA_NONFINITE, SIGMA_NOT_PD, SINGULAR_S, NumpySteps, UpdateResult)

_write_row = fast.twin(write_row, margin_fault=fast.twin(margin_fault))

#: the row of one corner's outputs, margins and regime (:mod:`.frames`)
N_ROW = len(ROW)


@fast._jit()
def _cholesky(A, L, upper):
    """Lower Cholesky factor of A into L; False if A is not positive definite (a pivot not
    > 0, NaN included), as LAPACK's potrf. ``upper``: read A's upper triangle (filterpy's
    ``dpotrf(lower=0)``), else its lower one (``np.linalg.cholesky``). Like potf2, each entry
    is A minus the dot product of the factor's rows, times the pivot's reciprocal."""
    n = A.shape[0]
    for j in range(n):
        d = 0.0
        for k in range(j):
            d += L[j, k] * L[j, k]
        s = A[j, j] - d
        if not s > 0.0:
            return False
        ljj = math.sqrt(s)
        L[j, j] = ljj
        r = 1.0 / ljj
        for i in range(j + 1, n):
            d = 0.0
            for k in range(j):
                d += L[i, k] * L[j, k]
            a = A[j, i] if upper else A[i, j]
            L[i, j] = (a - d) * r
        for i in range(j):
            L[i, j] = 0.0
    return True


@fast._jit()
def _points_from_chol(x, L, c, out):
    """Rows x, x + c L[:, k], x - c L[:, k] (k = 0 .. n-1), filterpy's order."""
    n = x.size
    for j in range(n):
        out[0, j] = x[j]
    for k in range(n):
        for j in range(n):
            u = c * L[j, k]
            out[1 + k, j] = x[j] + u
            out[1 + n + k, j] = x[j] - u


@fast._jit()
def _sigma_points(x, P, scale_sq, out, L):
    """Sigma points of (x, P) (``filterpy.MerweScaledSigmaPoints.sigma_points``) into out."""
    n = x.size
    A = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            a = scale_sq * P[i, j]
            if not math.isfinite(a):
                return SIGMA_NONFINITE
            A[i, j] = a
    if not _cholesky(A, L, True):
        return SIGMA_NOT_PD
    _points_from_chol(x, L, 1.0, out)
    return OK


@fast._jit()
def _draw(x, P, scale_sq):
    """(status, sigma points, their Cholesky factor) of (x, P)."""
    n = x.size
    L = np.zeros((n, n))
    pts = np.empty((2 * n + 1, n))
    st = _sigma_points(x, P, scale_sq, pts, L)
    return st, pts, L


@fast._jit()
def sigma_points(x, P, scale_sq):
    """(status, sigmas (2n+1, n)) of (x, P)."""
    st, pts, _ = _draw(x, P, scale_sq)
    return st, pts


@fast._jit()
def _matmul(A, B, C):
    """C = A B, each entry summed in index order."""
    for a in range(A.shape[0]):
        for b in range(B.shape[1]):
            s = 0.0
            for k in range(A.shape[1]):
                s += A[a, k] * B[k, b]
            C[a, b] = s


@fast._jit()
def _cross(A, am, B, bm, Wc, C):
    """Weighted cross-covariance ``sum_i Wc_i (A_i - am)(B_i - bm)'`` into C."""
    N = A.shape[0]
    for a in range(A.shape[1]):
        for b in range(B.shape[1]):
            s = 0.0
            for i in range(N):
                s += ((A[i, a] - am[a]) * Wc[i]) * (B[i, b] - bm[b])
            C[a, b] = s


@fast._jit()
def _moments(Y, Wm, Wc, xm, C):
    """Unscented mean xm and covariance C (without noise) of the rows of Y (the compiled twin
    of :func:`~.ukf.moments`)."""
    N, k = Y.shape
    for j in range(k):
        s = 0.0
        for i in range(N):
            s += Wm[i] * Y[i, j]
        xm[j] = s
    _cross(Y, xm, Y, xm, Wc, C)


@fast._jit()
def _all_finite(a):
    for v in a.ravel():
        if not math.isfinite(v):
            return False
    return True


@fast._jit()
def _symmetrise(P):
    """P = (P + P') / 2 in place (the reference's ``0.5 * (P + P.T)``, diagonal included)."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            s = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = s
            P[j, i] = s
        P[i, i] = 0.5 * (P[i, i] + P[i, i])


@fast._jit()
def _hygiene(x, P, c_redraw, sig, L):
    """The reference's ``_hygiene`` and ``_sigmas_from_chol``: finite check, P symmetrised in
    place, Cholesky, redrawn sigma points. HYGIENE_REPAIR leaves the symmetrised P for the
    Python repair."""
    if not (_all_finite(x) and _all_finite(P)):
        return HYGIENE_NONFINITE
    _symmetrise(P)
    if not _cholesky(P, L, False):
        return HYGIENE_REPAIR
    _points_from_chol(x, L, c_redraw, sig)
    return OK


@fast._jit()
def _moments_into(sigmas_f, Wm, Wc, Q, c_redraw, x, P, sig, L):
    if not _all_finite(sigmas_f):
        return PROCESS_NONFINITE
    _moments(sigmas_f, Wm, Wc, x, P)
    n = x.size
    for i in range(n):
        for j in range(n):
            P[i, j] = P[i, j] + Q[i, j]
    return _hygiene(x, P, c_redraw, sig, L)


@fast._jit()
def predict_moments(sigmas_f, Wm, Wc, Q, c_redraw):
    """After propagation: (status, x, P, redrawn sigmas). PROCESS_NONFINITE if a propagated
    point is not finite; HYGIENE_REPAIR leaves the symmetrised P."""
    N, n = sigmas_f.shape
    x = np.empty(n)
    P = np.empty((n, n))
    sig = np.empty((N, n))
    st = _moments_into(sigmas_f, Wm, Wc, Q, c_redraw, x, P, sig, np.zeros((n, n)))
    return st, x, P, sig


# ---------------------------------------------------------------------------------------------
# the corner's process model on the actuator ring buffer
# ---------------------------------------------------------------------------------------------
@fast._jit()
def actuator_at(buf, lo, hi, lag, t):
    """:meth:`~.corner.ActuatorInput.at`: the lag-compensated (d, v) at t from the reports in
    ``buf[:, lo:hi]`` (rows t, d, v; hi > lo)."""
    tq = t + lag
    last = hi - 1
    if tq >= buf[0, last] or hi - lo == 1:
        return buf[1, last] + buf[2, last] * (tq - buf[0, last]), buf[2, last]
    i = lo                                   # searchsorted(side="right")
    while i < hi and buf[0, i] <= tq:
        i += 1
    if i == lo:
        return buf[1, lo] + buf[2, lo] * (tq - buf[0, lo]), buf[2, lo]
    t0 = buf[0, i - 1]
    t1 = buf[0, i]
    w = (tq - t0) / (t1 - t0)
    return (1 - w) * buf[1, i - 1] + w * buf[1, i], (1 - w) * buf[2, i - 1] + w * buf[2, i]


@fast._jit()
def _propagate_corner(X, pv, t0, t1, max_substep, buf, lo, hi, lag, tau_corr, out):
    """``CornerEstimator.process`` (the input grid sampled here, then ``_propagate``)."""
    n = max(1, int(math.ceil((t1 - t0) / max_substep - 1e-9)))
    h = (t1 - t0) / n
    d_grid = np.empty(2 * n + 1)
    v_grid = np.empty(2 * n + 1)
    hh = 0.5 * h
    for k in range(2 * n + 1):
        d_grid[k], v_grid[k] = actuator_at(buf, lo, hi, lag, t0 + hh * k)
    _propagate(X, pv, h, n, d_grid, v_grid, math.exp(-(t1 - t0) / tau_corr), out)


@fast._jit()
def _process_noise(dt, boost, qpar, Q):
    """:meth:`~.corner.EstimatorSettings.process_noise` into Q;
    qpar = (q_theta_dot, tau_sigma, tau_corr, offset_walk)."""
    a = math.exp(-dt / qpar[2])
    Q[:, :] = 0.0
    Q[0, 0] = 1e-12
    Q[1, 1] = qpar[0] * dt
    Q[2, 2] = boost * qpar[1] ** 2 * (1.0 - a * a)
    Q[3, 3] = qpar[3] ** 2 * dt


@fast._jit()
def _predict_into(x, P, Wm, Wc, scale_sq, c_redraw, pv, t0, dt, boost, max_substep, qpar, buf, lo, hi, lag,
                  xo, Po, sig):
    n = x.size
    st, pts, L = _draw(x, P, scale_sq)
    if st != OK:
        return st
    prop = np.empty_like(pts)
    _propagate_corner(pts, pv, t0, t0 + dt, max_substep, buf, lo, hi, lag, qpar[2], prop)
    Q = np.empty((n, n))
    _process_noise(dt, boost, qpar, Q)
    return _moments_into(prop, Wm, Wc, Q, c_redraw, xo, Po, sig, L)


@fast._jit()
def predict_corner(x, P, Wm, Wc, scale_sq, c_redraw, pv, t0, dt, boost, max_substep, qpar, buf, lo, hi, lag):
    """The corner filter's prediction by dt from t0 (``UnscentedFilter.predict`` with
    ``CornerEstimator._fx``): (status, x, P, redrawn sigmas)."""
    n = x.size
    xo = x.copy()
    Po = P.copy()
    sig = np.empty((2 * n + 1, n))
    st = _predict_into(x, P, Wm, Wc, scale_sq, c_redraw, pv, t0, dt, boost, max_substep, qpar, buf, lo, hi, lag,
                       xo, Po, sig)
    return st, xo, Po, sig


# ---------------------------------------------------------------------------------------------
# measurement update
# ---------------------------------------------------------------------------------------------
@fast._jit()
def _update_into(sigmas_f, x, P, Wm, Wc, sig_h, z, R, gate_thr, freeze_thr, frozen, freeze_idx, c_redraw,
                 xn, Pn, sig, aux):
    """``UnscentedFilter.update_with`` after the measurement function: (status, nis); the
    posterior into xn, Pn, sig (left as they are on a rejection) and K, y, S, SI packed into
    aux (:func:`unpack_aux`). ``gate_thr``: inf for no gate; ``freeze_thr``: inf for no
    ``freeze_above``; ``frozen`` / ``freeze_idx``: boolean masks over the state."""
    N, n = sigmas_f.shape
    m = z.size
    nis = np.nan
    K = np.zeros((n, m))
    y = np.empty(m)
    S = np.empty((m, m))
    SI = np.empty((m, m))
    if not _all_finite(sig_h):
        return MEAS_NONFINITE, nis
    zp = np.empty(m)
    _moments(sig_h, Wm, Wc, zp, S)
    for a in range(m):
        for b in range(m):
            S[a, b] = S[a, b] + R[a, b]
    Pxz = np.empty((n, m))
    _cross(sigmas_f, x, sig_h, zp, Wc, Pxz)
    for a in range(m):
        y[a] = z[a] - zp[a]
    if m == 1:
        if not S[0, 0] > 0.0:
            return SINGULAR_S, nis
        SI[0, 0] = 1.0 / S[0, 0]
    else:                                    # m == 2
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        if not (det != 0.0 and math.isfinite(det)):
            return SINGULAR_S, nis
        SI[0, 0] = S[1, 1] / det
        SI[0, 1] = -S[0, 1] / det
        SI[1, 0] = -S[1, 0] / det
        SI[1, 1] = S[0, 0] / det
    nis = 0.0
    for b in range(m):
        s = 0.0
        for a in range(m):
            s += y[a] * SI[a, b]
        nis += s * y[b]
    if nis > gate_thr:
        return GATED, nis
    _matmul(Pxz, SI, K)
    freeze_more = nis > freeze_thr
    any_frozen = False
    for a in range(n):
        if frozen[a] or (freeze_more and freeze_idx[a]):
            any_frozen = True
            for b in range(m):
                K[a, b] = 0.0
    KS = np.empty((n, m))
    _matmul(K, S, KS)
    for a in range(n):
        for b in range(n):
            kskt = 0.0
            for k in range(m):
                kskt += KS[a, k] * K[b, k]
            if any_frozen:
                kp = 0.0
                pk = 0.0
                for k in range(m):
                    kp += K[a, k] * Pxz[b, k]
                    pk += Pxz[a, k] * K[b, k]
                Pn[a, b] = ((P[a, b] - kp) - pk) + kskt
            else:
                Pn[a, b] = P[a, b] - kskt
    for a in range(n):
        s = 0.0
        for k in range(m):
            s += K[a, k] * y[k]
        xn[a] = x[a] + s
    q = 0
    for a in range(n):
        for b in range(m):
            aux[q] = K[a, b]
            q += 1
    for a in range(m):
        aux[q] = y[a]
        q += 1
    for a in range(m):
        for b in range(m):
            aux[q] = S[a, b]
            aux[q + m * m] = SI[a, b]
            q += 1
    return _hygiene(xn, Pn, c_redraw, sig, np.zeros((n, n))), nis


@fast._jit()
def update(sigmas_f, x, P, Wm, Wc, sig_h, z, R, gate_thr, freeze_thr, frozen, freeze_idx, c_redraw):
    """:func:`_update_into` with fresh outputs: (status, nis, x, P, sigmas, aux); x, P, sigmas
    are copies of the inputs on a rejection."""
    N, n = sigmas_f.shape
    m = z.size
    xn = x.copy()
    Pn = P.copy()
    sig = sigmas_f.copy()
    aux = np.zeros(n * m + m + 2 * m * m)
    st, nis = _update_into(sigmas_f, x, P, Wm, Wc, sig_h, z, R, gate_thr, freeze_thr, frozen, freeze_idx,
                           c_redraw, xn, Pn, sig, aux)
    return st, nis, xn, Pn, sig, aux


@fast._jit()
def update_states(sigmas_f, x, P, Wm, Wc, m, z, R, gate_thr, freeze_thr, frozen, freeze_idx, c_redraw):
    """:func:`update` with the measurement of the first m states (``hx = X[:, :m]``)."""
    return update(sigmas_f, x, P, Wm, Wc, sigmas_f[:, :m], z, R, gate_thr, freeze_thr, frozen, freeze_idx,
                  c_redraw)


@fast._jit()
def step_corner(x, P, Wm, Wc, scale_sq, c_redraw, m, gate_thr, freeze_thr, frozen, freeze_idx, z, R,
                pv, t0, dt, boost, max_substep, qpar, buf, lo, hi, lag):
    """One encoder sample: :func:`predict_corner` then :func:`update_states`, in one call
    (the convention of :meth:`~.ukf.UnscentedFilter.step_by`).

    Returns (predict status, update status, nis, x, P, sigmas, pack). Where the prediction is
    OK, x, P and sigmas are the posterior if the update status is OK or a hygiene code, the
    prior (a copy) if the update was rejected, and ``pack`` holds x_prior, P_prior, x_post,
    P_post (the posterior, when accepted) and the update's K, y, S, SI (:func:`~.ukf.unpack`).
    Where the prediction is not OK the update is not run: x, P (and sigmas) are the
    prediction's output, for the caller's handling of the status."""
    n = x.size
    N = 2 * n + 1
    pack = np.zeros(2 * n + 2 * n * n + n * m + m + 2 * m * m)
    xp = x.copy()
    Pp = P.copy()
    sigp = np.empty((N, n))
    pst = _predict_into(x, P, Wm, Wc, scale_sq, c_redraw, pv, t0, dt, boost, max_substep, qpar, buf, lo, hi,
                        lag, xp, Pp, sigp)
    if pst != OK:
        return pst, OK, np.nan, xp, Pp, sigp, pack
    for a in range(n):
        pack[a] = xp[a]
        for b in range(n):
            pack[n + a * n + b] = Pp[a, b]
    xn = xp.copy()
    Pn = Pp.copy()
    sig = sigp.copy()
    base = 2 * n + 2 * n * n
    ust, nis = _update_into(sigp, xp, Pp, Wm, Wc, sigp[:, :m], z, R, gate_thr, freeze_thr, frozen, freeze_idx,
                            c_redraw, xn, Pn, sig, pack[base:])
    if ust == OK:
        q = n + n * n
        for a in range(n):
            pack[q + a] = xn[a]
            for b in range(n):
                pack[q + n + a * n + b] = Pn[a, b]
    return pst, ust, nis, xn, Pn, sig, pack


@fast._jit()
def update_member_force(sigmas_f, x, P, Wm, Wc, c_redraw, gate_thr, freeze_thr, frozen, freeze_idx, z, R,
                        pv, t, buf, lo, hi, lag):
    """The load-cell update (``CornerEstimator.add_load_cell``): the member force of the
    compiled outputs at the sigma points as the measurement, then :func:`update` (the
    convention of :meth:`~.ukf.UnscentedFilter.update_by`)."""
    N, n = sigmas_f.shape
    out = np.empty((N, 16))
    _eval_points(sigmas_f, pv, buf, lo, hi, lag, t, 0.0, np.nan, 0.0, out)
    sig_h = np.empty((N, 1))
    for i in range(N):
        sig_h[i, 0] = out[i, 4]
    return update(sigmas_f, x, P, Wm, Wc, sig_h, z, R, gate_thr, freeze_thr, frozen, freeze_idx, c_redraw)


# ---------------------------------------------------------------------------------------------
# output frames
# ---------------------------------------------------------------------------------------------
@fast._jit()
def _eval_points(X, pv, buf, lo, hi, lag, t, rating, strap, theta_lo, out):
    """:meth:`NumbaCorner.evaluate` at time t (outputs, margins, regime)."""
    d_in, v = actuator_at(buf, lo, hi, lag, t)
    for i in range(X.shape[0]):
        _point(X[i, 0], X[i, 1], d_in - X[i, 3], v, X[i, 2], pv, rating, strap, theta_lo, out, i)
        out[i, 9] = X[i, 3]


@fast._jit()
def _summary_into(xp, Pp, Wm, Wc, scale_sq, pv, t, buf, lo, hi, lag, rating, strap, theta_lo, mean, sd):
    """Means and one-sigma values of the 10 outputs and 5 margins over the sigma points of
    (xp, Pp) at t, then the regime at xp: the row (:data:`~.frames.ROW`) into mean, sd (the
    regime's sd is 0). Returns OK or the sigma-point failure."""
    n = xp.size
    st, sig, _ = _draw(xp, Pp, scale_sq)
    if st != OK:
        return st
    N = sig.shape[0]
    out = np.empty((N, N_ROW))
    _eval_points(sig, pv, buf, lo, hi, lag, t, rating, strap, theta_lo, out)
    reg = np.empty((1, N_ROW))
    _eval_points(xp.reshape((1, n)), pv, buf, lo, hi, lag, t, rating, strap, theta_lo, reg)
    for c in range(N_ROW - 1):
        s = 0.0
        for i in range(N):
            s += Wm[i] * out[i, c]
        mean[c] = s
    for c in range(N_ROW - 1):
        s = 0.0
        for i in range(N):
            dv = out[i, c] - mean[c]
            s += (dv * Wc[i]) * dv
        if s != s:
            sd[c] = np.nan
        elif s > 0.0:
            sd[c] = math.sqrt(s)
        else:
            sd[c] = 0.0
    mean[N_ROW - 1] = reg[0, N_ROW - 1]
    sd[N_ROW - 1] = 0.0
    return OK


@fast._jit()
def _predicted_into(x, P, Wm, Wc, scale_sq, pv, t0, t, max_substep, qpar, buf, lo, hi, lag, xp, Pp):
    """``CornerEstimator.predicted(t)``: (x, P) at t0 predicted to t >= t0 into xp, Pp (the
    moments of the propagated points plus Q, symmetrised). Returns OK, PROCESS_NONFINITE or
    the sigma-point failure."""
    n = x.size
    if t == t0:
        xp[:] = x
        Pp[:, :] = P
        return OK
    st, sig, _ = _draw(x, P, scale_sq)
    if st != OK:
        return st
    prop = np.empty_like(sig)
    _propagate_corner(sig, pv, t0, t, max_substep, buf, lo, hi, lag, qpar[2], prop)
    if not _all_finite(prop):
        return PROCESS_NONFINITE
    _moments(prop, Wm, Wc, xp, Pp)
    Q = np.empty((n, n))
    _process_noise(t - t0, 1.0, qpar, Q)
    for a in range(n):
        for b in range(n):
            Pp[a, b] = Pp[a, b] + Q[a, b]
    _symmetrise(Pp)
    return OK


@fast._jit()
def predict_state(x, P, Wm, Wc, scale_sq, pv, t0, t, max_substep, qpar, buf, lo, hi, lag):
    """:func:`_predicted_into` with fresh outputs: (status, xp, Pp)."""
    xp, Pp = np.empty_like(x), np.empty_like(P)
    return _predicted_into(x, P, Wm, Wc, scale_sq, pv, t0, t, max_substep, qpar, buf, lo, hi, lag, xp, Pp), xp, Pp


@fast._jit()
def summary_corner(x, P, Wm, Wc, scale_sq, pv, t, buf, lo, hi, lag, rating, strap, theta_lo):
    """``CornerEstimator.summary(t, x, P, strap)``: (status, mean, sd) of the row."""
    mean, sd = np.empty(N_ROW), np.empty(N_ROW)
    return _summary_into(x, P, Wm, Wc, scale_sq, pv, t, buf, lo, hi, lag, rating, strap, theta_lo, mean, sd), mean, sd


@fast._jit()
def nowcast_corner(x, P, Wm, Wc, scale_sq, pv, t0, t, max_substep, qpar, buf, lo, hi, lag,
                   rating, strap, theta_lo, mset, ok, dest, V, SG, VALID):
    """One corner of ``VehicleEstimator.frames``: :func:`_predicted_into` (x, P at t0 predicted
    to t >= t0) and :func:`_summary_into` on that prediction, written into the frame buffers
    V (values), SG (one-sigma) and VALID at the corner's positions ``dest`` by
    :func:`~.frames.write_row` (margin validity included); ``ok``: the corner's data are not
    stale; ``mset``: :func:`~.margins.margin_limits`. Returns OK, PROCESS_NONFINITE (no
    prediction: the corner's entries are left as they are, invalid) or the sigma-point
    failure the reference raises on."""
    st, xp, Pp = predict_state(x, P, Wm, Wc, scale_sq, pv, t0, t, max_substep, qpar, buf, lo, hi, lag)
    if st != OK:
        return st
    st, mean, sd = summary_corner(xp, Pp, Wm, Wc, scale_sq, pv, t, buf, lo, hi, lag, rating, strap, theta_lo)
    if st != OK:
        return st
    _write_row(mean, sd, math.sqrt(Pp[0, 0]), mset, ok, dest, V, SG, VALID)
    return OK


# ---------------------------------------------------------------------------------------------
# the numba backends
# ---------------------------------------------------------------------------------------------
def _raise_sigma(st: int) -> None:
    """The sigma-point failures, raised as the reference's sigma points raise them."""
    if st == SIGMA_NOT_PD:
        raise np.linalg.LinAlgError("covariance is not positive definite")
    raise ValueError("array must not contain infs or NaNs")


class NumbaSteps(NumpySteps):
    """The filter's generic steps as compiled calls (:class:`~.ukf.NumpySteps` for
    measurements of more than two values, which the kernels do not cover)."""

    name = "numba"

    def __init__(self, points):
        super().__init__(points)
        n = points.n
        self.scale_sq = float(points.alpha**2 * (n + points.kappa))

    def sigma_points(self, x, P):
        return sigma_points(x, P, self.scale_sq)

    def predict_moments(self, sigmas_f, Q):
        return predict_moments(sigmas_f, self.Wm, self.Wc, Q, self.c_redraw)

    def update(self, sigmas_f, x, P, sig_h, z, R, thr, fthr, frozen, freeze_idx):
        if z.size > 2:
            return super().update(sigmas_f, x, P, sig_h, z, R, thr, fthr, frozen, freeze_idx)
        return update(sigmas_f, x, P, self.Wm, self.Wc, sig_h, z, R, thr, fthr, frozen, freeze_idx, self.c_redraw)

    def update_states(self, sigmas_f, x, P, m, z, R, thr, fthr, frozen, freeze_idx):
        if m > 2:
            return super().update_states(sigmas_f, x, P, m, z, R, thr, fthr, frozen, freeze_idx)
        return update_states(sigmas_f, x, P, self.Wm, self.Wc, m, z, R, thr, fthr, frozen, freeze_idx,
                             self.c_redraw)


class NumbaCorner:
    """The corner filter's backend (:class:`~.corner.CornerBackend`) as compiled calls: the
    whole prediction, the fused prediction and encoder update, the load-cell update, the
    outputs and the nowcast frames each one call, on the nominal model's packed parameters
    (:func:`~vertex_suspension.model.fast.pack`). Only for the nominal element list
    (:func:`~vertex_suspension.model.fastprocess.supports`)."""

    name = "numba"

    def __init__(self, est):
        if not supports(est.model):
            raise ValueError("the numba corner backend covers the nominal model only")
        self.est = est
        p = est.model.params
        self.pv = fast.pack(p)
        self.rating = float(p.sea.actuator_force_rating)
        self.theta_lo = float(p.rover.swingarm_range[0])
        self._qpar_of = None

    @property
    def qpar(self) -> np.ndarray:
        """(q_theta_dot, tau_sigma, tau_corr, offset_walk), following the estimator's settings."""
        s = self.est.settings
        if self._qpar_of is not s:
            self._qpar = np.array([s.q_theta_dot, s.tau_sigma, s.tau_corr, s.offset_walk], float)
            self._qpar_of = s
        return self._qpar

    def predict(self, t0: float, dt: float, boost: float) -> bool:
        e, a = self.est, self.est.actuator
        return e.ufilter.predict_by(predict_corner, self.pv, t0, dt, boost, e.settings.max_substep, self.qpar,
                                    a.buf, a.lo, a.hi, a.lag)

    def encoder_step(self, t0, dt, boost, z, R, m, frozen, freeze_above) -> UpdateResult | None:
        e, a = self.est, self.est.actuator
        args = (self.pv, t0, dt, boost, e.settings.max_substep, self.qpar, a.buf, a.lo, a.hi, a.lag)
        return e.ufilter.step_by(step_corner, args, z, R, m, frozen, freeze_above, recover=True)

    def load_cell_update(self, t: float, force: float) -> UpdateResult:
        e, a = self.est, self.est.actuator
        return e.ufilter.update_by(update_member_force, np.array([float(force)]),
                                   np.array([[e.settings.load_cell_sigma**2]]), self.pv, t, a.buf, a.lo, a.hi, a.lag)

    def evaluate(self, t: float, X: np.ndarray, strap: float = math.nan) -> np.ndarray:
        d_in, v = self.est.actuator.at(t)
        X = np.asarray(X, float)
        return evaluate(self.pv, X, d_in - X[:, 3], v, self.rating, strap, self.theta_lo)

    def predicted(self, t0: float, t: float, x: np.ndarray, P: np.ndarray):
        e = self.est
        f, a = e.ufilter, e.actuator
        st, xp, Pp = predict_state(x, P, f.Wm, f.Wc, f.scale_sq, self.pv, t0, t, e.settings.max_substep,
                                   self.qpar, a.buf, a.lo, a.hi, a.lag)
        if st == PROCESS_NONFINITE:
            return None
        if st != OK:
            _raise_sigma(st)
        return xp, Pp

    def summary(self, t: float, x: np.ndarray, P: np.ndarray, strap: float = math.nan):
        f, a = self.est.ufilter, self.est.actuator
        st, mean, sd = summary_corner(x, P, f.Wm, f.Wc, f.scale_sq, self.pv, t, a.buf, a.lo, a.hi, a.lag, self.rating,
                                      strap, self.theta_lo)
        if st != OK:
            _raise_sigma(st)
        return mean, sd

    def nowcast_row(self, t0, t, x, P, strap, mset, ok, dest, V, SG, VALID) -> bool:
        e = self.est
        f, a = e.ufilter, e.actuator
        st = nowcast_corner(x, P, f.Wm, f.Wc, f.scale_sq, self.pv, t0, t, e.settings.max_substep, self.qpar,
                            a.buf, a.lo, a.hi, a.lag, self.rating, strap, self.theta_lo, mset, ok, dest, V, SG, VALID)
        if st == OK:
            return True
        if st == PROCESS_NONFINITE:          # predicted() returns None
            return False
        _raise_sigma(st)
        return False
