"""The model-gap monitor's windowed tests on innovation sequences with known statistics.

These feed the monitor synthetic innovation sequences (white, too large, correlated, the
tiny correlated innovations of a quantised encoder at rest), so they test the statistics
themselves; the monitor on the estimator's own innovations is tested in test/sim/test_robustness.py.
"""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.estimation.monitor import (ERROR, OK, CornerMonitor, InnovationMonitor, MonitorSettings,
                                                   _clipped_chi2_moments)


#: the innovation-mean CUSUM on the load cell's stream (off by default)
CUSUM = MonitorSettings(cusum_streams=("load_cell",))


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
    """With the innovation-mean CUSUM on as well (its default h and k: a mean time to a false
    alarm of about 10 h on white unit innovations at 100 Hz)."""
    m = InnovationMonitor(CUSUM, "load_cell")
    assert m.cusum
    _feed(m, np.random.default_rng(1).normal(size=360_000))
    assert m.alarms == 0
    assert 0.0 <= m.z_mean < m.settings.error_z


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
    """A quantised encoder at rest: innovations far below their predicted size, and correlated
    (on a stream with the CUSUM too: its reference value is far above them)."""
    e = 0.05 * np.sign(np.sin(np.arange(20_000) * 0.01))
    for m in (InnovationMonitor(), InnovationMonitor(CUSUM, "load_cell")):
        _feed(m, e)
        assert m.alarms == 0 and m.z_mean == 0.0   # |e| far below the CUSUM's reference value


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




# -- the innovation-mean CUSUM (MonitorSettings.cusum_streams) and the NIS-only samples ----------

def test_cusum_is_off_by_default_and_on_only_for_its_streams():
    assert not InnovationMonitor(MonitorSettings(), "load_cell").cusum
    assert InnovationMonitor(CUSUM, "load_cell").cusum and not InnovationMonitor(CUSUM, "encoder").cusum
    m = InnovationMonitor(CUSUM, "encoder")
    _feed(m, 0.8 + np.random.default_rng(10).normal(size=2000))
    assert m.z_mean == 0.0 and m._g_pos == 0.0
    assert "load_cell z_mean" not in CornerMonitor().statistic()
    assert "load_cell z_mean" in CornerMonitor(CUSUM).statistic()


def test_cusum_is_the_two_sided_page_recursion_on_clipped_innovations():
    k, lim = CUSUM.cusum_k, np.sqrt(CUSUM.clip)
    e = [2.0, 2.0, -1.0, 7.0, -0.2, -4.0, -1.0]
    m = InnovationMonitor(CUSUM, "load_cell")
    gp = gn = 0.0
    for x in e:
        m.push(x)
        c = min(max(x, -lim), lim)
        gp, gn = max(0.0, gp + c - k), max(0.0, gn - c - k)
        assert (m._g_pos, m._g_neg) == pytest.approx((gp, gn))
    assert gp == pytest.approx(0.0) and gn == pytest.approx(3.0)   # 7 and -4 were clipped at +-3


def test_a_sustained_innovation_mean_is_an_error_by_the_cusum_in_about_h_over_mu_minus_k():
    s = CUSUM
    mu = 1.5
    m = InnovationMonitor(s, "load_cell")
    _feed(m, np.random.default_rng(22).normal(size=1000))
    assert m.level == OK
    levels = _feed(m, mu + np.random.default_rng(23).normal(size=600), t0=10.0)
    assert ERROR in levels and m.z_mean > s.error_z
    crossing = s.cusum_h / (mu - s.cusum_k)                      # samples to cross h, on average
    assert m.first_alarm - 10.0 <= (2.0 * crossing + s.every * s.error_after) * 0.01


def test_cusum_is_two_sided():
    m = InnovationMonitor(CUSUM, "load_cell")
    _feed(m, np.concatenate([np.random.default_rng(24).normal(size=500),
                             -1.5 + np.random.default_rng(25).normal(size=300)]))
    assert m.alarms == 1 and m._g_neg > m._g_pos


def test_nis_only_samples_count_in_the_nis_test_not_in_whiteness_or_the_cusum():
    """The load cell inside the manoeuvre window (MonitorSettings.nis_only_manoeuvre): a run of
    gated samples of one sign raises the NIS as before, but neither the lag products nor the
    CUSUM (the filter's torque state is catching up with an impulse there)."""
    s = CUSUM
    base = np.random.default_rng(21).normal(size=400)
    runs = {}
    for only in (False, True):
        m = InnovationMonitor(s, "load_cell")
        _feed(m, base)
        g0 = max(m._g_pos, m._g_neg)
        for i in range(30):
            m.push(3.0, t=4.0 + i * 0.01, nis_only=only)
        runs[only] = (m.z_nis, m.z_white, max(m._g_pos, m._g_neg) - g0)
    assert runs[True][0] == pytest.approx(runs[False][0])      # the NIS counts them alike
    assert runs[False][1] > s.error_z and runs[True][1] < s.warn_z
    assert runs[False][2] > s.cusum_h and runs[True][2] <= 0.0
    assert MonitorSettings().nis_only_manoeuvre == ("load_cell",)


def test_cusum_counts_only_samples_where_the_state_moves_if_asked():
    s = MonitorSettings(cusum_streams=("load_cell",), cusum_min_rate=0.05)
    e = 1.0 + np.random.default_rng(15).normal(size=300)
    m = InnovationMonitor(s, "load_cell")
    for i, x in enumerate(e):
        m.push(float(x), t=i * 0.01, rate=0.01)          # at rest: not counted
    assert m._g_pos == 0.0
    for i, x in enumerate(e):
        m.push(float(x), t=3.0 + i * 0.01, rate=-0.2)    # moving (either way): counted
    assert m._g_pos > s.cusum_h
    m2 = InnovationMonitor(s, "load_cell")
    m2.push(2.0, rate=float("nan"))                      # rate unknown: counted
    assert m2._g_pos == pytest.approx(2.0 - s.cusum_k)


def test_cusum_error_clears_with_hysteresis_once_the_mean_is_gone():
    s = CUSUM
    m = InnovationMonitor(s, "load_cell")
    _feed(m, np.concatenate([np.random.default_rng(26).normal(size=300),
                             1.5 + np.random.default_rng(27).normal(size=100)]))
    assert m.level == ERROR
    levels = _feed(m, np.random.default_rng(28).normal(size=3000))
    assert levels[-1] == OK
    assert levels.index(OK) >= s.every * s.clear_after - s.every
