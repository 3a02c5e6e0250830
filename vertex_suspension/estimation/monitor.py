"""Live model-gap monitor: windowed tests of one corner's innovations (NIS and whiteness).

Under the filter's model, the normalised encoder innovations e_k = y_k / sqrt(S_k) are white
with unit variance. An unmodelled effect shows as innovations that are too large (NIS test)
or correlated from step to step (whiteness test). Per corner, over a sliding window of the
last ``window`` accepted (or gated) encoder updates:

* NIS statistic: the mean of the per-sample NIS clipped at ``clip`` (robust to a single
  outlier the glitch filter let through), standardised by the mean and variance that clipped
  chi-square(1) samples have under the model: z_nis = (mean - mu_c) / (sd_c / sqrt(N)).
* whiteness statistic: the unnormalised lag-1..L autocovariances c_l = mean(e_k e_{k-l})
  (clipped like the NIS), which under the model have mean 0 and variance 1/N: z_white =
  sqrt(N) * sum_l c_l / sqrt(L). A one-sided test: an unmodelled effect that the state
  absorbs late leaves innovations of one sign for several steps. Unnormalised on purpose: at
  rest the quantised encoder gives tiny, correlated innovations, which must not alarm.

Each corner has one window per measurement stream (the encoder's angle and, where fitted,
the load cell), :class:`CornerMonitor`; its level is the worse of the two. Encoder
samples inside a detected obstacle impulse (the filter's own manoeuvre window, where its
torque model is opened up by design) are not counted. The load cell's are counted in the NIS
test only (``nis_only_manoeuvre``): an impulse does not change the load cell's measurement
model, so its innovations' size stays a test, but while the filter's torque state catches up
with the impulse a few innovations of one sign are expected, and the whiteness test alarmed on
them on clean SYNTHETIC terrain data.

Optional (``cusum_streams``, off by default): a two-sided CUSUM of the normalised innovation
*mean*, g = max(0, g + e - k) and its mirror, z_mean = error_z * g / cusum_h; with k = 0.5 and
h = 14 its mean time to a false alarm on white unit innovations at 100 Hz is about 10 h. It
adds no detection in the robustness matrix: the unnormalised lag products of the whiteness
test already respond to a mean (c_l ~ mean^2), and the region of bursts the CUSUM alone
catches is narrow. ``cusum_min_rate`` counts in it only samples where the filter's swingarm
rate exceeds a threshold (a test conditioned on excitation).

What it can see (measured, docs/estimator_robustness.md): where a load cell is fitted, its
innovations reveal member errors (the progressive bushing, the pin gap, a softer member); the
encoder's innovations alone reveal almost nothing, because the wheel-torque and offset states
absorb a model error within a few samples. That is mostly a limit of the data, not of these
tests: a filter that runs the truth's own model explains the data of most injected effects
barely better than the nominal filter, or worse (the log-likelihood ratio of
:func:`~vertex_suspension.sim.robustness.oracle_log_lr` over 10 s, the most any test could
see, against about 10 for one false alarm per hour). Where it is larger and these tests miss
it (the sprung mass on the load-cell corner, the progressive bushing's and the blow-off
damper's impulses without one), the signature is a pattern in time that only a test which
knows it (a parallel model) could see.
The level is OK below ``warn_z``, WARN above it, and ERROR above
``error_z`` for ``error_after`` consecutive evaluations; it returns from ERROR to OK only
after ``clear_after`` evaluations below ``warn_z`` (hysteresis). Thresholds are set for at
most one false ERROR per hour of clean SYNTHETIC data (measured in the benchmark).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

LEVELS = ("OK", "WARN", "ERROR")
OK, WARN, ERROR = 0, 1, 2


@dataclass(frozen=True)
class MonitorSettings:
    window: int = 200            #: updates in the window (2 s at 100 Hz)
    min_samples: int = 100       #: evaluate once the window holds this many
    skip_manoeuvre: tuple[str, ...] = ("encoder",)   #: streams not counted in the manoeuvre window
    #: streams whose manoeuvre-window samples count in the NIS test only, not in the whiteness
    #: test or the CUSUM (the filter lets its torque state catch up there: innovations of one
    #: sign for a few samples are expected, their size is not)
    nis_only_manoeuvre: tuple[str, ...] = ("load_cell",)
    lags: int = 3                #: whiteness: lags 1..lags
    clip: float = 9.0            #: per-sample NIS (and |e|^2) clip
    every: int = 10              #: evaluate every this many updates
    warn_z: float = 4.0
    error_z: float = 6.0
    error_after: int = 3         #: consecutive evaluations above error_z before ERROR
    clear_after: int = 30        #: consecutive evaluations below warn_z before back to OK
    #: the innovation-mean CUSUM's streams (empty: off); see :class:`InnovationMonitor`
    cusum_streams: tuple[str, ...] = ()
    cusum_k: float = 0.5         #: CUSUM drift (reference value) in units of the normalised innovation
    #: CUSUM threshold, z_mean = error_z * g / cusum_h; 14 with k = 0.5: a mean time to a false
    #: alarm of about 10 h on white unit innovations at 100 Hz (Siegmund's approximation)
    cusum_h: float = 14.0
    #: count a sample in the CUSUM only while the filter's swingarm rate exceeds this [rad/s]
    #: (0: every sample)
    cusum_min_rate: float = 0.0


def _clipped_chi2_moments(c: float) -> tuple[float, float]:
    """Mean and sd of min(X, c), X ~ chi-square(1)."""
    # E[min(X,c)] = E[X; X<c] + c P(X>=c); E[X; X<c] = P(chi2_3 < c) (since x f1(x) = f3(x))
    p1, p3, p5 = chi2.cdf(c, 1), chi2.cdf(c, 3), chi2.cdf(c, 5)
    m1 = p3 + c * (1.0 - p1)
    m2 = 3.0 * p5 + c * c * (1.0 - p1)      # E[X^2; X<c] = 3 P(chi2_5 < c)
    return float(m1), float(math.sqrt(max(m2 - m1 * m1, 1e-12)))


class _Levelled:
    """``status`` (OK, WARN, ERROR) and ``consistent`` of an object with a ``level``."""

    level: int

    @property
    def status(self) -> str:
        return LEVELS[self.level]

    @property
    def consistent(self) -> bool:
        return self.level != ERROR


class InnovationMonitor(_Levelled):
    """One corner's monitor. Feed :meth:`push` with each encoder update's normalised
    innovation (nan where none), read :attr:`level`, :attr:`z_nis`, :attr:`z_white`."""

    def __init__(self, settings: MonitorSettings | None = None, stream: str = ""):
        self.settings = settings or MonitorSettings()
        s = self.settings
        self.stream = stream
        self.cusum = stream in s.cusum_streams
        self._mu, self._sd = _clipped_chi2_moments(s.clip)
        self._e = np.zeros(s.window)
        self._w = np.ones(s.window)       # 1: the sample counts in the whiteness test
        self.reset()

    def reset(self) -> None:
        self._e[:] = 0.0
        self._w[:] = 1.0
        self._n = 0              # samples held (<= window)
        self._i = 0              # next write position
        self._since = 0
        self._above = 0
        self._below = 0
        self.level = OK
        self.z_nis = 0.0
        self.z_white = 0.0
        self.z_mean = 0.0
        self._g_pos = 0.0        # the CUSUM's two sides
        self._g_neg = 0.0
        self.alarms = 0          #: transitions into ERROR
        self.first_alarm = math.nan
        self.t = math.nan

    def push(self, e: float, skip: bool = False, t: float = math.nan, rate: float = math.nan,
             nis_only: bool = False) -> None:
        """One update: ``e`` = innovation / sqrt(S) (a gated sample: +sqrt(NIS), it is
        clipped); ``skip``: inside the filter's manoeuvre window (not counted); ``rate``: the
        filter's swingarm rate [rad/s] (the CUSUM's excitation condition; nan: unknown, counted);
        ``nis_only``: counted in the NIS test only (not in the whiteness test or the CUSUM)."""
        self.t = t
        if skip or not math.isfinite(e):
            return
        s = self.settings
        lim = math.sqrt(s.clip)
        e = min(max(e, -lim), lim)
        if self.cusum and not nis_only and not abs(rate) < s.cusum_min_rate:
            self._g_pos = max(0.0, self._g_pos + e - s.cusum_k)
            self._g_neg = max(0.0, self._g_neg - e - s.cusum_k)
        self._w[self._i] = 0.0 if nis_only else 1.0
        self._e[self._i] = e
        self._i = (self._i + 1) % s.window
        self._n = min(self._n + 1, s.window)
        self._since += 1
        if self._since >= s.every and self._n >= s.min_samples:
            self._since = 0
            self._evaluate()

    @property
    def z(self) -> float:
        """The largest of the stream's standardised statistics."""
        return max(self.z_nis, self.z_white, self.z_mean)

    def _evaluate(self) -> None:
        s = self.settings
        e = np.roll(self._e, -self._i)[s.window - self._n:]    # oldest first
        n = e.size
        nis = e * e
        self.z_nis = float((nis.mean() - self._mu) / (self._sd / math.sqrt(n)))
        ew = e * np.roll(self._w, -self._i)[s.window - self._n:]     # NIS-only samples: no products
        c = sum(float(np.dot(ew[lag:], ew[:-lag])) / (n - lag) for lag in range(1, s.lags + 1))
        self.z_white = float(math.sqrt(n) * c / math.sqrt(s.lags))
        self.z_mean = s.error_z * max(self._g_pos, self._g_neg) / s.cusum_h if self.cusum else 0.0
        z = max(self.z_nis, self.z_white, self.z_mean)
        if z > s.error_z:
            self._above += 1
        else:
            self._above = 0
        if z > s.warn_z:
            self._below = 0
        else:
            self._below += 1
        if self.level == ERROR:
            if self._below >= s.clear_after:
                self.level = OK
        elif self._above >= s.error_after:
            self.level = ERROR
            self.alarms += 1
            if math.isnan(self.first_alarm):
                self.first_alarm = self.t
        else:
            self.level = WARN if z > s.warn_z else OK


class CornerMonitor(_Levelled):
    """The monitors of one corner: the encoder's and the load cell's innovations."""

    STREAMS = ("encoder", "load_cell")

    def __init__(self, settings: MonitorSettings | None = None):
        self.settings = settings or MonitorSettings()
        self.streams = {s: InnovationMonitor(self.settings, s) for s in self.STREAMS}

    def reset(self) -> None:
        for m in self.streams.values():
            m.reset()

    def observe(self, estimator, stream: str, t: float, accepted: bool) -> None:
        """After an update of ``stream`` by a :class:`~.corner.CornerEstimator`: its NIS, the
        innovation's sign where it was accepted, whether it fell in the manoeuvre window, and
        the filter's swingarm rate."""
        e, manoeuvre = self.normalised(estimator, stream, t, accepted)
        if e is None:
            return
        rate = float(np.ravel(estimator.ufilter.x)[1]) if self.streams[stream].cusum else math.nan
        st = self.settings
        self.streams[stream].push(e, manoeuvre and stream in st.skip_manoeuvre, t, rate,
                                  manoeuvre and stream in st.nis_only_manoeuvre)

    @staticmethod
    def normalised(estimator, stream: str, t: float, accepted: bool) -> tuple[float | None, bool]:
        """The monitor's input of one update: the normalised innovation (None: no NIS) and
        whether the update fell in the filter's manoeuvre window."""
        nis = estimator.last_nis.get(stream, math.nan)
        if not math.isfinite(nis):
            return None, False
        sign = 1.0
        if accepted:
            y = estimator.ufilter.y
            sign = -1.0 if float(np.ravel(y)[0]) < 0.0 else 1.0
        manoeuvre = getattr(estimator, "_boost_left", 0) > 0 or t < getattr(estimator, "_freeze_until", -math.inf)
        return sign * math.sqrt(max(nis, 0.0)), bool(manoeuvre)

    @property
    def level(self) -> int:
        return max(m.level for m in self.streams.values())

    @property
    def alarms(self) -> int:
        return sum(m.alarms for m in self.streams.values())

    @property
    def first_alarm(self) -> float:
        t = [m.first_alarm for m in self.streams.values() if not math.isnan(m.first_alarm)]
        return min(t) if t else math.nan

    def statistic(self) -> dict[str, float]:
        """The current test statistics, for /diagnostics (``z_mean`` where the CUSUM is on)."""
        out = {}
        for name, m in self.streams.items():
            out[f"{name} z_nis"] = m.z_nis
            out[f"{name} z_white"] = m.z_white
            if m.cusum:
                out[f"{name} z_mean"] = m.z_mean
        return out

    def value(self) -> float:
        """``c/model_consistency``: the largest standardised statistic (0 while too few samples)."""
        return max(m.z for m in self.streams.values())

    def message(self) -> str:
        name, m = max(self.streams.items(), key=lambda kv: kv[1].z)
        mean = f", z_mean {m.z_mean:.1f}" if m.cusum else ""
        return (f"model {'inconsistent' if self.level == ERROR else 'consistent'}: {name} "
                f"z_nis {m.z_nis:.1f}, z_white {m.z_white:.1f}{mean}")
