"""The model-gap monitor's windowed tests on innovation sequences with known statistics.

These feed the monitor synthetic innovation sequences (white, too large, correlated, the
tiny correlated innovations of a quantised encoder at rest), so they test the statistics
themselves; the monitor on the estimator's own innovations is tested in test/sim/test_robustness.py.
"""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.estimation.monitor import ERROR, OK, InnovationMonitor, MonitorSettings, _clipped_chi2_moments


def _feed(m: InnovationMonitor, e: np.ndarray, t0: float = 0.0, dt: float = 0.01) -> list[int]:
    levels = []
    for i, x in enumerate(e):
        m.push(float(x), t=t0 + i * dt)
        levels.append(m.level)
    return levels


def test_clipped_chi_square_moments_match_sampling():
    rng = np.random.default_rng(0)
    x = np.minimum(rng.normal(size=2_000_000) ** 2, 9.0)
    mu, sd = _clipped_chi2_moments(9.0)
    assert mu == pytest.approx(x.mean(), rel=2e-3)
    assert sd == pytest.approx(x.std(), rel=5e-3)


def test_white_unit_innovations_raise_no_alarm_in_an_hour():
    m = InnovationMonitor()
    _feed(m, np.random.default_rng(1).normal(size=360_000))
    assert m.alarms == 0


def test_innovations_twice_too_large_are_an_error_within_the_window():
    m = InnovationMonitor()
    _feed(m, np.random.default_rng(2).normal(size=3000))
    assert m.level == OK
    levels = _feed(m, 2.0 * np.random.default_rng(3).normal(size=600), t0=30.0)
    assert ERROR in levels
    assert m.first_alarm - 30.0 <= m.settings.window * 0.01 + 0.5
    assert m.z_nis > m.settings.error_z


def test_correlated_unit_innovations_fail_the_whiteness_test():
    rng = np.random.default_rng(4)
    rho, n = 0.7, 2000
    e = np.empty(n)
    e[0] = rng.normal()
    for k in range(1, n):
        e[k] = rho * e[k - 1] + np.sqrt(1 - rho * rho) * rng.normal()
    m = InnovationMonitor()
    _feed(m, e)
    assert m.alarms >= 1
    assert m.z_white > m.settings.error_z


def test_tiny_correlated_innovations_at_rest_do_not_alarm():
    """A quantised encoder at rest: innovations far below their predicted size, and correlated."""
    e = 0.05 * np.sign(np.sin(np.arange(20_000) * 0.01))
    m = InnovationMonitor()
    _feed(m, e)
    assert m.alarms == 0


def test_skipped_samples_are_not_counted_and_the_error_clears_with_hysteresis():
    s = MonitorSettings()
    m = InnovationMonitor(s)
    for x in 5.0 * np.ones(1000):
        m.push(x, skip=True)
    assert m._n == 0 and m.level == OK
    _feed(m, 3.0 * np.random.default_rng(5).normal(size=500))
    assert m.level == ERROR
    white = np.random.default_rng(6).normal(size=s.window + s.every * (s.clear_after + 2))
    levels = _feed(m, white)
    assert levels[-1] == OK
    # not before the window has forgotten the bad samples and clear_after evaluations passed
    assert levels.index(OK) >= s.every * s.clear_after - s.every
