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

Speed: :class:`CompiledGlitchFilter` (what :func:`make_glitch_filter` gives where numba is
available, and what the estimator's pipelines use) runs each push or flush as one compiled call
on the same state held in two small arrays. :class:`StreamingGlitchFilter` decides a window in
one compiled call too (:func:`_decide_window`) and keeps the residuals' running median in a
sorted list. Both are built from the same compiled fits as the per-fit code, so their decisions
and residuals are those of the filter as first written (:meth:`StreamingGlitchFilter._decide_reference`:
per-fit calls and ``np.median``) bit for bit; ``test/estimation/test_glitch.py`` checks it.
"""
from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass
from typing import Deque, NamedTuple, Optional

import numpy as np

ENCODER_LSB = 2.0 * np.pi / 2**13   #: 13-bit absolute encoder resolution [rad]


def line_fit(samples, max_gap: float, floor: float) -> tuple[float, float, float, float, float] | None:
    """The least-squares line through ``samples`` ((time, value) pairs): (mean time, mean value,
    slope, sum of squared time deviations, residual scale, at least ``floor``); None when two
    samples in a row are more than ``max_gap`` apart or the times do not spread. One home for the
    held-value gates' trend (this module's actuator gate and the encoder's in the pipeline)."""
    n = len(samples)
    ts = [a for a, _ in samples]
    for a, b in zip(ts, ts[1:]):
        if b - a > max_gap:
            return None
    xs = [b for _, b in samples]
    tm = sum(ts) / n
    xm = sum(xs) / n
    sxx = sum((a - tm) ** 2 for a in ts)
    if sxx <= 0.0:
        return None
    slope = sum((a - tm) * (b - xm) for a, b in zip(ts, xs)) / sxx
    ssr = sum((b - xm - slope * (a - tm)) ** 2 for a, b in zip(ts, xs))
    return tm, xm, slope, sxx, max(math.sqrt(ssr / max(n - 2, 1)), floor)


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
    from ..model import fast as _fast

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

    @_fast._jit()
    def _decide_window(ts, xs, ic):
        """The fits of :meth:`StreamingGlitchFilter._decide_reference` in one call: ``ts, xs``
        are the window's points (past, candidate at index ``ic``, future). With five points or
        more the suspect is the candidate or a future point whose removal leaves the smallest
        residual sum (the first such); returns the prediction at the candidate's time, and its
        noise gain, from the points other than the candidate and the suspect."""
        n = ts.size
        best = ic
        best_ssr = np.inf
        rt = np.empty(max(n - 1, 1))
        rx = np.empty(max(n - 1, 1))
        if n >= 5:
            for q in range(ic, n):
                k = 0
                for i in range(n):
                    if i != q:
                        rt[k] = ts[i]
                        rx[k] = xs[i]
                        k += 1
                ssr = _ssr_nb(rt[:n - 1].copy(), rx[:n - 1].copy())
                if ssr < best_ssr:
                    best, best_ssr = q, ssr
        k = 0
        for i in range(n):
            if i != ic and i != best:
                rt[k] = ts[i]
                rx[k] = xs[i]
                k += 1
        return _fit_predict_nb(rt[:k].copy(), rx[:k].copy(), ts[ic])

    @_fast._jit()
    def _accept_nb(F, I, H, t, x, r):
        """_accept: the last three accepted samples and the residual history (ring of H, with
        its absolute values kept sorted for the median; NaN ones counted apart)."""
        na = I[0]
        if na == 3:
            for q in range(2):
                F[q] = F[q + 1]
                F[3 + q] = F[4 + q]
            na = 2
        F[na] = t
        F[3 + na] = x
        I[0] = na + 1
        if H == 0:
            return
        res0, srt0 = 18, 18 + H
        head, nres = I[2], I[3]
        if nres == H:                        # the oldest residual leaves
            old = abs(F[res0 + head])
            if old != old:
                I[5] -= 1
            else:
                ns = I[4]
                i = 0
                while F[srt0 + i] < old:
                    i += 1
                for q in range(i, ns - 1):
                    F[srt0 + q] = F[srt0 + q + 1]
                I[4] = ns - 1
            F[res0 + head] = r
            I[2] = (head + 1) % H
        else:
            F[res0 + (head + nres) % H] = r
            I[3] = nres + 1
        a = abs(r)
        if a != a:
            I[5] += 1
        else:
            ns = I[4]
            i = ns                           # insort (right)
            while i > 0 and F[srt0 + i - 1] > a:
                F[srt0 + i] = F[srt0 + i - 1]
                i -= 1
            F[srt0 + i] = a
            I[4] = ns + 1

    @_fast._jit()
    def _threshold_nb(F, I, H, k, floor, lsb10):
        n = I[3]
        if n >= 5:
            if I[5] > 0:
                med = np.nan
            else:
                srt0 = 18 + H
                med = F[srt0 + n // 2] if n % 2 else (F[srt0 + n // 2 - 1] + F[srt0 + n // 2]) / 2.0
            scale = 1.4826 * med
            v = k * scale
            return floor if floor > v else v         # Python's max(v, floor), NaN included
        return lsb10 if lsb10 > floor else floor     # max(floor, lsb10)

    @_fast._jit()
    def _push_nb(F, I, H, t, x, v, hv, lookahead, k, floor, max_gap, lsb10, flush, out):
        """StreamingGlitchFilter.push (flush: .flush) on the state arrays F, I: returns the
        number of released samples, written as rows (t, x, v, has v, glitch, residual) of out."""
        if not flush:
            npd = I[1]
            F[6 + npd] = t
            F[9 + npd] = x
            F[12 + npd] = v
            F[15 + npd] = hv
            I[1] = npd + 1
            limit = lookahead
        else:
            limit = 0
        count = 0
        ts = np.empty(6)
        xs = np.empty(6)
        while I[1] > limit:
            ct, cx, cv, chv = F[6], F[9], F[12], F[15]
            npd = I[1] - 1
            for q in range(npd):
                F[6 + q] = F[7 + q]
                F[9 + q] = F[10 + q]
                F[12 + q] = F[13 + q]
                F[15 + q] = F[16 + q]
            I[1] = npd
            # neighbours must not straddle a dropout
            na = I[0]
            first = na
            prev = ct
            for q in range(na - 1, -1, -1):
                if prev - F[q] > max_gap:
                    break
                first = q
                prev = F[q]
            nfut = 0
            prev = ct
            for q in range(npd):
                if F[6 + q] - prev > max_gap:
                    break
                nfut += 1
                prev = F[6 + q]
            npast = na - first
            out[count, 0] = ct
            out[count, 1] = cx
            out[count, 2] = cv
            out[count, 3] = chv
            if npast + nfut < 2:
                out[count, 4] = 0.0
                out[count, 5] = 0.0
                _accept_nb(F, I, H, ct, cx, 0.0)
                count += 1
                continue
            m = 0
            for q in range(first, na):
                ts[m] = F[q]
                xs[m] = F[3 + q]
                m += 1
            ts[m] = ct
            xs[m] = cx
            m += 1
            for q in range(nfut):
                ts[m] = F[6 + q]
                xs[m] = F[9 + q]
                m += 1
            pred, gain = _decide_window(ts[:m].copy(), xs[:m].copy(), npast)
            r = cx - pred
            thr = _threshold_nb(F, I, H, k, floor, lsb10)
            out[count, 5] = r
            if abs(r) > thr * math.sqrt((1.0 + gain) / 1.5):
                I[6] += 1
                out[count, 4] = 1.0
            else:
                out[count, 4] = 0.0
                _accept_nb(F, I, H, ct, cx, r)
            count += 1
        return count
except ImportError:        # numba unavailable: the numpy versions serve
    _fit_predict = _fit_predict_np
    _ssr = _ssr_np
    _decide_window = None
    _push_nb = None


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
        self._sorted: list[float] = []          # |residuals| held, sorted (NaN ones counted apart)
        self._n_nan = 0
        #: the window's fits in one compiled call (False: the per-fit reference)
        self.compiled = _decide_window is not None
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
        self._sorted.clear()
        self._n_nan = 0
        self._last_t = -np.inf

    def rebase(self, samples: list[tuple[float, float]]) -> None:
        """Take the last (up to three) of ``samples`` [(t, x), ...] as the accepted past the next
        decisions fit to (the caller found the samples this filter refused to be a real new level
        or motion); the residual history is kept."""
        self._accepted.clear()
        for t, x in samples[-3:]:
            self._accepted.append(_Sample(float(t), float(x), None))

    def _admit(self, t: float, x: float, v: float | None) -> None:
        if not (math.isfinite(t) and math.isfinite(x)) or (v is not None and not math.isfinite(v)):
            raise ValueError("non-finite sample")
        if t <= self._last_t:
            raise ValueError("sample time does not increase")
        self._last_t = t
        self.n_in += 1

    def push(self, t: float, x: float, v: float | None = None) -> list[Released]:
        """Add a sample; return the samples whose verdict is now known (oldest first).

        Raises ValueError for a non-finite value or a time that does not increase: those
        are the caller's to reject and count before they reach the filter.
        """
        self._admit(t, x, v)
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

    def _neighbours(self, c: _Sample, future: list[_Sample]) -> tuple[list[_Sample], list[_Sample]]:
        """Accepted samples before c and pending ones after it, neither across a dropout."""
        past: list[_Sample] = []
        prev_t = c.t
        for s in reversed(self._accepted):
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
        return past, fut

    def _decide(self, c: _Sample, future: list[_Sample]) -> Released:
        past, fut = self._neighbours(c, future)
        if len(past) + len(fut) < 2:
            return self._accept(c, 0.0)
        if self.compiled:
            pts = past + [c] + fut
            pred, gain = _decide_window(np.array([p.t for p in pts]), np.array([p.x for p in pts]), len(past))
        else:
            pred, gain = self._fit_reference(c, past, fut)
        r = c.x - pred
        if abs(r) > self._threshold() * math.sqrt((1.0 + gain) / 1.5):
            self.n_glitch += 1
            return Released(c.t, c.x, c.v, True, r)
        return self._accept(c, r)

    @staticmethod
    def _fit_reference(c: _Sample, past: list[_Sample], fut: list[_Sample]) -> tuple[float, float]:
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
        return _fit_predict(np.array([p.t for p in rest]), np.array([p.x for p in rest]), c.t)

    def _decide_reference(self, c: _Sample, future: list[_Sample]) -> Released:
        """The decision as first written (per-fit calls, ``np.median`` of the residuals); the
        tests check :meth:`_decide` against it."""
        past, fut = self._neighbours(c, future)
        if len(past) + len(fut) < 2:
            return self._accept(c, 0.0)
        pred, gain = self._fit_reference(c, past, fut)
        r = c.x - pred
        if len(self._resid) >= 5:
            thr = max(self.k * 1.4826 * float(np.median(np.abs(self._resid))), self.floor)
        else:
            thr = max(self.floor, 10.0 * ENCODER_LSB)
        if abs(r) > thr * np.sqrt((1.0 + gain) / 1.5):
            self.n_glitch += 1
            return Released(c.t, c.x, c.v, True, r)
        return self._accept(c, r)

    def _threshold(self) -> float:
        n = len(self._resid)
        if n >= 5:
            # np.median(np.abs(self._resid)), from the sorted list
            if self._n_nan:
                med = math.nan
            else:
                srt = self._sorted
                med = srt[n // 2] if n % 2 else (srt[n // 2 - 1] + srt[n // 2]) / 2.0
            scale = 1.4826 * med
            return max(self.k * scale, self.floor)
        return max(self.floor, 10.0 * ENCODER_LSB)

    def _accept(self, c: _Sample, r: float) -> Released:
        self._accepted.append(c)
        res = self._resid
        if res.maxlen is not None and 0 < res.maxlen == len(res):
            self._forget(abs(res[0]))
        res.append(r)
        a = abs(r)
        if a != a:
            self._n_nan += 1
        else:
            bisect.insort(self._sorted, a)
        return Released(c.t, c.x, c.v, False, r)

    def _forget(self, a: float) -> None:
        if a != a:
            self._n_nan -= 1
        else:
            del self._sorted[bisect.bisect_left(self._sorted, a)]


class CompiledGlitchFilter(StreamingGlitchFilter):
    """:class:`StreamingGlitchFilter` with each push decided in one compiled call
    (:func:`_push_nb`): the same state (the pending samples, the last three accepted ones, the
    residual history and its sorted absolute values) held in two small arrays. The decisions
    and residuals are the reference class's bit for bit (``test/estimation/test_glitch.py``).
    """

    def __init__(self, *args, **kwargs):
        if _push_nb is None:
            raise ImportError("numba is not available")
        super().__init__(*args, **kwargs)
        self._H = int(self._resid.maxlen or 0)
        self._F = np.zeros(18 + 2 * self._H)
        self._I = np.zeros(7, np.int64)
        self._out = np.zeros((3, 6))
        self._thr10 = 10.0 * ENCODER_LSB

    @property
    def n_glitch(self) -> int:  # type: ignore[override]
        return int(self._I[6]) if hasattr(self, "_I") else self._n_glitch0

    @n_glitch.setter
    def n_glitch(self, value: int) -> None:
        if hasattr(self, "_I"):
            self._I[6] = value
        else:
            self._n_glitch0 = value

    def reset(self) -> None:
        super().reset()
        glitches = self.n_glitch
        self._F[:] = 0.0
        self._I[:] = 0
        self.n_glitch = glitches

    def rebase(self, samples: list[tuple[float, float]]) -> None:
        last = samples[-3:]
        for q, (t, x) in enumerate(last):
            self._F[q] = float(t)
            self._F[3 + q] = float(x)
        self._I[0] = len(last)

    def _released(self, n: int) -> list[Released]:
        rows = self._out[:n].tolist()
        return [Released(t, x, v if hv else None, g != 0.0, r) for t, x, v, hv, g, r in rows]

    def push(self, t: float, x: float, v: float | None = None) -> list[Released]:
        self._admit(t, x, v)
        n = _push_nb(self._F, self._I, self._H, float(t), float(x), 0.0 if v is None else float(v),
                     0.0 if v is None else 1.0, self.lookahead, float(self.k), float(self.floor),
                     float(self.max_gap), self._thr10, False, self._out)
        return self._released(n) if n else []

    def flush(self) -> list[Released]:
        n = _push_nb(self._F, self._I, self._H, 0.0, 0.0, 0.0, 0.0, self.lookahead, float(self.k),
                     float(self.floor), float(self.max_gap), self._thr10, True, self._out)
        return self._released(n)


def make_glitch_filter(**kw) -> StreamingGlitchFilter:
    """The compiled filter where numba is available, else :class:`StreamingGlitchFilter`."""
    return CompiledGlitchFilter(**kw) if _push_nb is not None else StreamingGlitchFilter(**kw)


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


# -- the actuator and load-cell channels, and stuck channels -----------------------------------------
class CausalOutlierGate:
    """Outlier rejection without lookahead, for the actuator and load-cell channels.

    Each sample is compared with the straight line through the last accepted samples (up to
    three, none across a gap longer than ``max_gap``) extrapolated to its time; it is rejected
    when the residual exceeds ``k`` robust standard deviations of the accepted residuals (at
    least ``floor``). So a spike, a run of two or three bad samples, or a short held value is
    rejected sample by sample. A real step is not an outlier: when ``confirm`` rejected samples
    in a row agree with each other (within the same threshold), the channel re-bases on them and
    goes on (those samples stay rejected; the next ones are accepted).

    Held values (``held`` > 0): a value repeated exactly is compared with the straight line
    through the last ``held_fit`` samples accepted before the value came, at the repeat's own
    time; it is rejected (:attr:`n_held`, :attr:`last_held`) when it is off that line by more than
    ``held`` plus two of the line's sigmas (its residual scale, at least ``resolution`` / sqrt 12):
    a genuine quantised reading is within half a step of the truth. Once one repeat is rejected the
    next ones are too, up to ``held_max`` in a row (then the value is taken as real, counted in
    :attr:`n_held_freed`). Held samples never re-base the gate (a held value agrees with itself).

    Adds no delay: the caller uses or drops each sample at once. Counts in :attr:`n_rejected`.
    """

    def __init__(self, floor: float, k: float = 6.0, history: int = 50, confirm: int = 4, max_gap: float = 0.06,
                 held: float = 0.0, resolution: float = 0.0, held_fit: int = 8, held_max: int = 15,
                 held_span: float = 0.3):
        self.floor = float(floor)
        self.k = float(k)
        self.confirm = int(confirm)
        self.max_gap = float(max_gap)
        self.held = float(held)
        self.resolution = float(resolution)
        self.held_fit = max(int(held_fit), 3)
        self.held_max = int(held_max)
        self.held_span = float(held_span)
        self._hist: Deque[tuple[float, float]] = deque(maxlen=self.held_fit)   # accepted, for the held test
        self._last_x: float | None = None     # the previous sample's value
        self._pre: tuple = ()                 # _hist when the current value came
        self._held_n = 0                      # repeats rejected as held in a row
        self._free = False                    # the lock-out guard let the current value through
        self._t_first = 0.0                   # when the current value came
        self.n_held = 0
        self.n_held_freed = 0
        self.last_held = False                #: the last sample was rejected as a held value
        self._acc: Deque[tuple[float, float]] = deque(maxlen=3)
        self._resid: Deque[float] = deque(maxlen=history)
        self._run: list[tuple[float, float]] = []
        self._sorted: list[float] = []       #: the |residuals| of ``_resid``, sorted
        self._thr: float | None = None       #: the threshold, until a residual is added
        self.n_rejected = 0
        self.n_rebased = 0

    def threshold(self) -> float:
        # the median of the |accepted residuals| from their sorted copy, recomputed only when
        # one was added (numpy's median of 50 values costs a hundred microseconds)
        if self._thr is None:
            n = len(self._resid)
            if n >= 5:
                a = self._sorted
                med = a[n // 2] if n % 2 else 0.5 * (a[n // 2 - 1] + a[n // 2])
                self._thr = max(self.k * 1.4826 * med, self.floor)
            else:
                self._thr = 3.0 * self.floor
        return self._thr

    def _predict(self, t: float) -> float | None:
        acc = [s for s in self._acc if t - s[0] <= self.max_gap * len(self._acc)]
        if not acc:
            return None
        t_last, x_last = acc[-1]
        if len(acc) == 1:
            return x_last
        # the least-squares line through the (two or three) samples, in closed form, with the
        # time measured from the last sample
        n = len(acc)
        us = [s[0] - t_last for s in acc]
        mu = sum(us) / n
        mx = sum(s[1] for s in acc) / n
        suu = sum((u - mu) ** 2 for u in us)
        if suu <= 0.0:                      # the same stamp twice: no slope to fit
            return mx
        slope = sum((u - mu) * (s[1] - mx) for u, s in zip(us, acc)) / suu
        return float(mx + slope * (t - t_last - mu))

    def _is_held(self, t: float, x: float) -> bool:
        """The held-value test (see the class): True when (t, x) is a held repeat."""
        if self.held <= 0.0:
            return False
        if x != self._last_x:
            self._last_x, self._pre, self._held_n, self._free = x, tuple(self._hist), 0, False
            self._t_first = t
            return False
        if self._free:
            return False
        if self._held_n > 0:
            if self._held_n >= self.held_max:
                self._free = True
                self.n_held_freed += 1
                return False
            self._held_n += 1
            return True
        pre = self._pre
        n = len(pre)
        if n < self.held_fit or t - pre[-1][0] > self.held_span:
            return False
        fit = line_fit(pre, self.max_gap, self.resolution / math.sqrt(12.0))
        if fit is None:
            return False
        tm, xm, slope, sxx, scale = fit
        sd = scale * math.sqrt(1.0 / n + (t - tm) ** 2 / sxx)
        if abs(xm + slope * (t - tm) - x) - 2.0 * sd <= self.held:
            return False
        # a held value starts on the line and leaves it; a new level (a step) starts off it
        t0 = self._t_first
        sd0 = scale * math.sqrt(1.0 / n + (t0 - tm) ** 2 / sxx)
        if abs(xm + slope * (t0 - tm) - x) - 2.0 * sd0 > self.held:
            return False
        self._held_n = 1
        return True

    def accept(self, t: float, x: float) -> bool:
        """True: use the sample; False: an outlier or a held value (counted)."""
        self.last_held = self._is_held(t, x)
        if self.last_held:
            self.n_rejected += 1
            self.n_held += 1
            return False
        pred = self._predict(t)
        if pred is None:
            self._acc.clear()
            self._acc.append((t, x))
            self._hist.append((t, x))
            self._run.clear()
            return True
        r = x - pred
        thr = self.threshold()
        if abs(r) <= thr:
            self._acc.append((t, x))
            self._hist.append((t, x))
            res, srt = self._resid, self._sorted
            if res.maxlen:
                if len(res) == res.maxlen:
                    del srt[bisect.bisect_left(srt, abs(res[0]))]
                res.append(r)
                bisect.insort(srt, abs(r))
            self._thr = None
            self._run.clear()
            return True
        self.n_rejected += 1
        run = self._run
        if run and abs(x - run[-1][1]) > thr:
            run.clear()
        run.append((t, x))
        if len(run) >= self.confirm:
            # a new level, not an outlier: re-base on the run
            self._acc.clear()
            self._acc.extend(run[-3:])
            self._hist.clear()
            self._hist.extend(run)
            run.clear()
            self.n_rebased += 1
        return False


class StuckDetector:
    """A channel that repeats exactly the same value for ``after`` seconds or more is stuck
    (a frozen driver, a held register). Which channels may legitimately hold a value is the
    caller's: a noisy load cell never repeats a float, a quantised encoder at rest does."""

    def __init__(self, after: float):
        self.after = float(after)
        self._value: float | None = None
        self._since = 0.0
        self._t = 0.0
        self.episodes = 0
        self._stuck = False

    def push(self, t: float, x: float) -> None:
        if self._value is None or x != self._value:
            self._value, self._since = x, t
            self._stuck = False
        elif not self._stuck and t - self._since >= self.after and self._holds():
            self._stuck = True
            self.episodes += 1
        self._t = t

    def _holds(self) -> bool:
        """A further condition for calling a held value stuck (none here)."""
        return True

    @property
    def stuck_for(self) -> float:
        """Seconds the current value has been held, when stuck (else 0)."""
        return self._t - self._since if self._stuck else 0.0


#: per channel: (outlier floor [SI], stuck after [s]) of :func:`make_channel_guard`
CHANNEL_DEFAULTS = {"actuator": (0.02 * 0.0254, 2.0), "load_cell": (4.0 * 13.3447, 0.1)}
#: per channel: the reading's resolution [SI] for the held-value test of :class:`CausalOutlierGate`
#: (the drive's reported length is quantised to 0.001 in); a channel not listed has it off
CHANNEL_RESOLUTION = {"actuator": 0.001 * 0.0254}


def make_channel_guard(channel: str, **kw) -> CausalOutlierGate:
    """The outlier gate of the actuator or load-cell channel (floors in ``CHANNEL_DEFAULTS``; the
    held-value test, one resolution step, where ``CHANNEL_RESOLUTION`` has the channel)."""
    floor = kw.pop("floor", CHANNEL_DEFAULTS[channel][0])
    res = CHANNEL_RESOLUTION.get(channel, 0.0)
    kw.setdefault("resolution", res)
    kw.setdefault("held", res)
    return CausalOutlierGate(floor, **kw)


class HeldWhileDriven(StuckDetector):
    """The encoder is stuck when it repeats the same value for ``after`` seconds while the
    actuator (which drives the swingarm through the SEE) has moved by more than ``drive``
    metres: a corner at rest legitimately holds one encoder count for minutes."""

    def __init__(self, after: float = 0.5, drive: float = 0.002):
        super().__init__(after)
        self.drive = float(drive)
        self._d0: float | None = None
        self._d: float | None = None

    def push_actuator(self, t: float, d: float) -> None:
        self._d = d
        if self._d0 is None:
            self._d0 = d

    def push_encoder(self, t: float, theta: float) -> None:
        if self._value is None or theta != self._value:
            self._d0 = self._d
        self.push(t, theta)

    def _holds(self) -> bool:
        return self._d is not None and self._d0 is not None and abs(self._d - self._d0) > self.drive
