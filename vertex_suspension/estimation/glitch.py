"""Removal of the rover logger's periodic spurious samples (dissertation 4.1.3.1).

About every 0.11 s the logging inserts a sample into the swingarm position and velocity
streams whose value lies near the true signal and trends with it. Two filters:

* :class:`StreamingGlitchFilter` - for live use. It holds each sample until two later ones
  have arrived (lookahead = 2 samples, 20 ms at 100 Hz), then predicts it from its
  neighbours in *time* (a local least-squares polynomial through up to three accepted past
  samples and the two future ones, robust to one bad future sample) and rejects it when the
  residual exceeds ``k`` times a running robust scale of accepted residuals, or a floor of a
  few encoder counts. Sample times may be irregular; neighbours across a dropout longer than
  ``max_gap`` are not used. :meth:`flush` releases the last samples at the end of a stream.
* :func:`offline_filter` - the dissertation's batch rule: a sample is removed when it lies
  more than ``factor`` (3) times the neighbours' spread away from the median of its
  neighbours (two each side, end points kept).

Both report every sample as used or rejected: nothing is dropped silently.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Deque, NamedTuple, Optional

import numpy as np

ENCODER_LSB = 2.0 * np.pi / 2**13   #: 13-bit absolute encoder resolution [rad]


class Released(NamedTuple):
    t: float
    x: float
    v: Optional[float]
    glitch: bool
    residual: float


@dataclass
class _Sample:
    t: float
    x: float
    v: Optional[float]


def _design(tt: np.ndarray, deg: int) -> np.ndarray:
    scale = max(float(np.max(np.abs(tt))), 1e-9)
    return np.vander(tt / scale, deg + 1)


def _fit_predict_np(ts: np.ndarray, xs: np.ndarray, t0: float) -> tuple[float, float]:
    """Reference (numpy) version of :func:`_fit_predict`."""
    n = len(ts)
    deg = 2 if n >= 4 else (1 if n >= 2 else 0)
    a = _design(ts - t0, deg)
    ata_inv = np.linalg.inv(a.T @ a)
    coef = ata_inv @ (a.T @ xs)
    return float(coef[-1]), float(ata_inv[-1, -1])


def _ssr_np(ts: np.ndarray, xs: np.ndarray) -> float:
    """Reference (numpy) version of :func:`_ssr`."""
    deg = 2 if len(ts) >= 4 else 1
    a = _design(ts - ts.mean(), deg)
    coef, *_ = np.linalg.lstsq(a, xs, rcond=None)
    return float(np.sum((xs - a @ coef) ** 2))


try:
    from .. import fast as _fast

    @_fast._jit()
    def _normal(tt, xs, deg):
        n = tt.size
        scale = 1e-9
        for i in range(n):
            scale = max(scale, abs(tt[i]))
        m = deg + 1
        ata = np.zeros((m, m))
        atb = np.zeros(m)
        row = np.zeros(m)
        for i in range(n):
            u_ = tt[i] / scale
            for j in range(m):
                row[j] = u_ ** (deg - j)
            for j in range(m):
                atb[j] += row[j] * xs[i]
                for k in range(m):
                    ata[j, k] += row[j] * row[k]
        return ata, atb, scale

    @_fast._jit()
    def _fit_predict_nb(ts, xs, t0):
        n = ts.size
        deg = 2 if n >= 4 else (1 if n >= 2 else 0)
        ata, atb, _ = _normal(ts - t0, xs, deg)
        inv = np.linalg.inv(ata)
        coef = inv @ atb
        return coef[deg], inv[deg, deg]

    @_fast._jit()
    def _ssr_nb(ts, xs):
        n = ts.size
        deg = 2 if n >= 4 else 1
        tt = ts - ts.mean()
        ata, atb, scale = _normal(tt, xs, deg)
        coef = np.linalg.solve(ata, atb)
        ssr = 0.0
        for i in range(n):
            u_ = tt[i] / scale
            f = 0.0
            for j in range(deg + 1):
                f += coef[j] * u_ ** (deg - j)
            ssr += (xs[i] - f) ** 2
        return ssr

    def _fit_predict(ts: np.ndarray, xs: np.ndarray, t0: float) -> tuple[float, float]:
        """Predict x(t0) by least squares (quadratic with >= 4 points, else linear/constant).

        Returns the prediction and its noise gain g: the prediction's variance is g times the
        variance of one sample (g grows when t0 lies outside or far from the points).
        """
        p, g = _fit_predict_nb(ts, xs, float(t0))
        return float(p), float(g)

    def _ssr(ts: np.ndarray, xs: np.ndarray) -> float:
        """Residual sum of squares of the local quadratic (linear below four points) fit."""
        return float(_ssr_nb(ts, xs))
except ImportError:        # numba unavailable: the numpy versions serve
    _fit_predict = _fit_predict_np
    _ssr = _ssr_np


class StreamingGlitchFilter:
    """Streaming spurious-sample filter with a lookahead of ``lookahead`` (<= 2) samples.

    Parameters
    ----------
    k : rejection threshold in robust standard deviations of accepted residuals.
    floor : smallest residual that can be called a glitch [rad]; default three encoder
        counts, above the quantisation error of a local fit.
    max_gap : neighbours further than this in time are not used [s] (dropouts).
    """

    def __init__(self, lookahead: int = 2, k: float = 6.0, floor: float = 3.0 * ENCODER_LSB,
                 max_gap: float = 0.06, history: int = 50):
        if not 1 <= lookahead <= 2:
            raise ValueError("lookahead must be 1 or 2 samples")
        self.lookahead = lookahead
        self.k = k
        self.floor = floor
        self.max_gap = max_gap
        self._pending: Deque[_Sample] = deque()
        self._accepted: Deque[_Sample] = deque(maxlen=3)
        self._resid: Deque[float] = deque(maxlen=history)
        self.n_in = 0
        self.n_glitch = 0
        self._last_t = -np.inf

    @property
    def delay_samples(self) -> int:
        return self.lookahead

    def reset(self) -> None:
        self._pending.clear()
        self._accepted.clear()
        self._resid.clear()
        self._last_t = -np.inf

    def push(self, t: float, x: float, v: float | None = None) -> list[Released]:
        """Add a sample; return the samples whose verdict is now known (oldest first).

        Raises ValueError for a non-finite value or a time that does not increase: those
        are the caller's to reject and count before they reach the filter.
        """
        if not (np.isfinite(t) and np.isfinite(x)) or (v is not None and not np.isfinite(v)):
            raise ValueError("non-finite sample")
        if t <= self._last_t:
            raise ValueError("sample time does not increase")
        self._last_t = t
        self.n_in += 1
        self._pending.append(_Sample(float(t), float(x), None if v is None else float(v)))
        out = []
        while len(self._pending) > self.lookahead:
            out.append(self._decide(self._pending.popleft(), list(self._pending)))
        return out

    def flush(self) -> list[Released]:
        out = []
        while self._pending:
            out.append(self._decide(self._pending.popleft(), list(self._pending)))
        return out

    def _decide(self, c: _Sample, future: list[_Sample]) -> Released:
        past: list[_Sample] = []
        prev_t = c.t
        for s in reversed(self._accepted):      # neighbours must not straddle a dropout
            if prev_t - s.t > self.max_gap:
                break
            past.insert(0, s)
            prev_t = s.t
        fut = []
        prev_t = c.t
        for s in future:
            if s.t - prev_t > self.max_gap:
                break
            fut.append(s)
            prev_t = s.t
        if len(past) + len(fut) < 2:
            return self._accept(c, 0.0)
        # At most one spurious sample fits in the window. Of the candidate and its two
        # successors, the outlier is the one whose removal leaves the others best fitted
        # (smallest residual sum); the candidate is rejected when it is that one and lies
        # beyond the threshold from the fit of the rest.
        suspects = [c] + fut
        allpts = past + suspects
        best_q, best_ssr = c, np.inf
        if len(allpts) >= 5:
            for q in suspects:
                rest = [p for p in allpts if p is not q]
                ts = np.array([p.t for p in rest])
                xs = np.array([p.x for p in rest])
                ssr = _ssr(ts, xs)
                if ssr < best_ssr:
                    best_q, best_ssr = q, ssr
        rest = [p for p in allpts if p is not c and (p is not best_q or best_q is c)]
        pred, gain = _fit_predict(np.array([p.t for p in rest]), np.array([p.x for p in rest]), c.t)
        r = c.x - pred
        if abs(r) > self._threshold() * np.sqrt((1.0 + gain) / 1.5):
            self.n_glitch += 1
            return Released(c.t, c.x, c.v, True, r)
        return self._accept(c, r)

    def _threshold(self) -> float:
        if len(self._resid) >= 5:
            scale = 1.4826 * float(np.median(np.abs(self._resid)))
            return max(self.k * scale, self.floor)
        return max(self.floor, 10.0 * ENCODER_LSB)

    def _accept(self, c: _Sample, r: float) -> Released:
        self._accepted.append(c)
        self._resid.append(r)
        return Released(c.t, c.x, c.v, False, r)


def stream_filter(t: np.ndarray, x: np.ndarray, v: np.ndarray | None = None, **kw) -> np.ndarray:
    """Run :class:`StreamingGlitchFilter` over arrays; return the boolean glitch mask."""
    f = StreamingGlitchFilter(**kw)
    mask = np.zeros(len(t), bool)
    out: list[Released] = []
    for i in range(len(t)):
        out.extend(f.push(t[i], x[i], None if v is None else v[i]))
    out.extend(f.flush())
    for i, r in enumerate(out):
        mask[i] = r.glitch
    return mask


def offline_filter(x: np.ndarray, factor: float = 3.0, half_window: int = 2,
                   floor: float = ENCODER_LSB) -> np.ndarray:
    """The dissertation's rule: True where a sample is an outlier among its neighbours.

    For each interior sample, m is the median of its ``half_window`` neighbours on each side
    (the sample itself excluded) and s the median absolute deviation of those neighbours from
    m (at least ``floor``); the sample is removed when ``|x - m| > factor * s``. The first and
    last samples are kept.
    """
    x = np.asarray(x, float)
    n = len(x)
    mask = np.zeros(n, bool)
    w = half_window
    for i in range(1, n - 1):
        lo, hi = max(0, i - w), min(n, i + w + 1)
        nb = np.concatenate([x[lo:i], x[i + 1:hi]])
        m = np.median(nb)
        s = max(float(np.median(np.abs(nb - m))), floor)
        mask[i] = abs(x[i] - m) > factor * s
    return mask
