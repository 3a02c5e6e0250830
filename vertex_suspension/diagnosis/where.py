"""Where the gap lies: residuals decomposed by swingarm-angle bin, velocity direction, regime
of Table 3.2 and time since the impulse, tested against the measurement noise; whiteness
(Ljung-Box) and input cross-correlation tests.

A region is *flagged* when its residuals are significantly larger than the measurement noise:
the sum of squared standardised residuals, scaled by the share of effectively independent
samples (``fit.independent_share``), is tested against chi-square with that many degrees of freedom, at a
Bonferroni-corrected level of 1 % over all regions.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy import stats

from ..model import units as u
from ..model.dynamics import REGIME_TEXT
from .fit import independent_share
from .model import Evaluator

ANGLE_EDGES = np.arange(-15.0, 47.6, 5.0)
TIME_EDGES = (-0.3, 0.0, 0.25, 0.5, 1.0, 1.5, 2.6)
ALPHA = 0.01


def samples(ev: Evaluator, blocks: Sequence[np.ndarray]) -> dict[str, np.ndarray]:
    """Per-sample features and residuals (measured minus model, physical units)."""
    cols: dict[str, list] = {k: [] for k in ("channel", "z", "resid", "sigma", "angle", "direction",
                                             "regime", "t_since", "block")}
    for i, (s, pre) in enumerate(zip(ev.data.sweeps, ev.sweeps)):
        z = blocks[i]
        n = s.n
        thr = 0.05 * np.max(np.abs(s.theta_dot)) if n else 0.0
        cols["channel"] += ["sweep"] * n
        cols["z"].append(z)
        cols["resid"].append(-z * s.sigma / u.LBF)
        cols["sigma"].append(np.full(n, s.sigma / u.LBF))
        cols["angle"].append(np.degrees(s.theta))
        cols["direction"].append(np.where(s.theta_dot > thr, 1, np.where(s.theta_dot < -thr, -1, 0)))
        cols["regime"].append(pre["regime"])
        cols["t_since"].append(np.full(n, np.nan))
        cols["block"].append(np.full(n, i))
    ns = len(ev.data.sweeps)
    for j, r in enumerate(ev.data.impulses):
        z = blocks[ns + j]
        n = r.n
        w = np.gradient(r.theta, r.t)
        w = np.convolve(w, np.ones(5) / 5, mode="same")
        d = np.full(n, ev.runs[j]["d0"])
        m = ev.dyn_model(r)
        k = m.snapshot(r.theta, w, d, np.zeros(n))
        reg = m.regime(k)
        cols["channel"] += ["impulse"] * n
        cols["z"].append(z)
        cols["resid"].append(-z * r.sigma * 180.0 / np.pi)
        cols["sigma"].append(np.full(n, r.sigma * 180.0 / np.pi))
        cols["angle"].append(np.degrees(r.theta))
        cols["direction"].append(np.where(w > 0.02, 1, np.where(w < -0.02, -1, 0)))
        cols["regime"].append(reg)
        cols["t_since"].append(r.t - r.onset)
        cols["block"].append(np.full(n, ns + j))
    out = {k: (np.array(v) if k == "channel" else (np.concatenate(v) if v else np.zeros(0)))
           for k, v in cols.items()}
    return out


def region_masks(S: dict[str, np.ndarray]) -> list[tuple[dict, np.ndarray]]:
    regions = []
    for ch, unit in (("sweep", "lbf"), ("impulse", "deg")):
        base = S["channel"] == ch
        if not base.any():
            continue
        for lo, hi in zip(ANGLE_EDGES[:-1], ANGLE_EDGES[1:]):
            for dname, dv in (("up", 1), ("down", -1)):
                m = base & (S["angle"] >= lo) & (S["angle"] < hi) & (S["direction"] == dv)
                regions.append(({"channel": ch, "by": "angle x direction", "angle_deg": [float(lo), float(hi)],
                                 "direction": dname, "unit": unit}, m))
        for reg in np.unique(S["regime"][base]):
            m = base & (S["regime"] == reg)
            regions.append(({"channel": ch, "by": "regime", "regime": int(reg),
                             "regime_text": REGIME_TEXT.get(int(reg), ""), "unit": unit}, m))
        if ch == "impulse":
            for lo, hi in zip(TIME_EDGES[:-1], TIME_EDGES[1:]):
                m = base & (S["t_since"] >= lo) & (S["t_since"] < hi)
                regions.append(({"channel": ch, "by": "time since impulse", "t_s": [lo, hi], "unit": unit}, m))
    return [(d, m) for d, m in regions if m.sum() >= 5]


def region_stats(S: dict[str, np.ndarray], m: np.ndarray) -> dict:
    z = S["z"][m]
    res = S["resid"][m]
    f = independent_share(z)
    n_eff = max(f * z.size, 1.0)
    chi2 = float(np.dot(z, z)) * f
    p = float(stats.chi2.sf(chi2, n_eff))
    return {"n": int(m.sum()), "mean": float(np.mean(res)), "rms": float(np.sqrt(np.mean(res**2))),
            "noise_rms": float(np.sqrt(np.mean(S["sigma"][m] ** 2))),
            "chi2_per_sample": float(np.dot(z, z) / z.size), "p_value": p}


def localise(S: dict[str, np.ndarray]) -> list[dict]:
    regs = region_masks(S)
    out = []
    for d, m in regs:
        st = region_stats(S, m)
        d = dict(d, **st)
        d["significant"] = bool(st["p_value"] < ALPHA / max(len(regs), 1))
        d["confidence"] = float(1.0 - st["p_value"])
        out.append(d)
    return out


def same_region(S: dict[str, np.ndarray], reg: dict) -> np.ndarray:
    """The mask of a region (from :func:`localise`) on another sample table."""
    m = S["channel"] == reg["channel"]
    if reg["by"] == "angle x direction":
        lo, hi = reg["angle_deg"]
        m &= (S["angle"] >= lo) & (S["angle"] < hi) & (S["direction"] == (1 if reg["direction"] == "up" else -1))
    elif reg["by"] == "regime":
        m &= S["regime"] == reg["regime"]
    else:
        lo, hi = reg["t_s"]
        m &= (S["t_since"] >= lo) & (S["t_since"] < hi)
    return m


def ljung_box(z: np.ndarray, lags: int = 20) -> dict:
    z = np.asarray(z, float) - np.mean(z)
    n = z.size
    lags = min(lags, n // 4)
    den = float(np.dot(z, z))
    if lags < 1 or den <= 0:
        return {"Q": 0.0, "lags": lags, "p_value": 1.0, "white": True}
    rho = np.array([np.dot(z[k:], z[:-k]) / den for k in range(1, lags + 1)])
    q = float(n * (n + 2) * np.sum(rho**2 / (n - np.arange(1, lags + 1))))
    p = float(stats.chi2.sf(q, lags))
    return {"Q": q, "lags": lags, "p_value": p, "white": bool(p > ALPHA), "rho1": float(rho[0])}


def cross_correlation(z: np.ndarray, x: np.ndarray, max_lag: int = 50) -> dict:
    """Largest normalised cross-correlation between the residual and an input at lags
    0..max_lag (input leading), against the 99 % bound 2.58 / sqrt(n)."""
    z = np.asarray(z, float) - np.mean(z)
    x = np.asarray(x, float) - np.mean(x)
    n = z.size
    den = np.sqrt(np.dot(z, z) * np.dot(x, x))
    if den <= 0 or n < 10:
        return {"max_abs": 0.0, "lag": 0, "bound": float(2.58 / np.sqrt(max(n, 1))), "independent": True}
    cc = np.array([np.dot(z[k:], x[:n - k]) / den for k in range(0, min(max_lag, n // 2) + 1)])
    k = int(np.argmax(np.abs(cc)))
    bound = 2.58 / np.sqrt(n)
    return {"max_abs": float(abs(cc[k])), "lag": k, "bound": float(bound), "independent": bool(abs(cc[k]) < bound)}


def residual_tests(ev: Evaluator, blocks: Sequence[np.ndarray], nuisance: np.ndarray | None = None) -> list[dict]:
    out = []
    ns = len(ev.data.sweeps)
    for i, s in enumerate(ev.data.sweeps):
        z = blocks[i]
        out.append({"block": s.name, "channel": "sweep", "whiteness": ljung_box(z),
                    "xcorr_velocity": cross_correlation(z, s.theta_dot, 25),
                    "xcorr_angle": cross_correlation(z, s.theta, 25)})
    for j, r in enumerate(ev.data.impulses):
        z = blocks[ns + j]
        tau = np.zeros(r.n)
        if nuisance is not None:
            imp, dur, on = nuisance[j][:3]
            tau = ((r.t >= on) & (r.t < on + dur)).astype(float)
        out.append({"block": r.name, "channel": "impulse", "whiteness": ljung_box(z),
                    "xcorr_excitation": cross_correlation(z, tau, 50)})
    return out
