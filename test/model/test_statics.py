"""Quasi-static member forces and the chapter 2 sum of moments."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.model import units as u
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.model.statics import quasi_static, sum_of_moments


def test_quasi_static_forces_balance_the_swingarm(fl):
    model = CornerModel(fl)
    th = np.radians(np.linspace(-13.0, 44.0, 30))
    qs = quasi_static(model, th)
    k = model.snapshot_at_phi(th, qs.phi)
    assert np.max(np.abs(model.generalized_force(k))) < 1e-6
    # actuator tension times its moment arm equals the SEA moment
    np.testing.assert_allclose(-qs.actuator_force * k.act_dtheta, qs.sea_moment, rtol=1e-9)


def test_see_compresses_only_past_its_preload(fl):
    """Above 550 lbf of demanded compression the pivot moves (regimes 1-2), not before."""
    heavy = fl.with_values(load_share=0.42)
    qs = quasi_static(CornerModel(heavy), np.radians(np.linspace(-13.0, 44.0, 60)))
    moved = np.isin(qs.regime, (1, 2))
    assert moved.any() and (~moved).any()
    assert np.all(qs.member_force[moved] <= -550.0 * u.LBF + 1e-6)
    assert np.all(qs.phi[moved] > 0) and np.all(qs.phi[~moved] <= 0)


def test_regimes_follow_table_3_2(fl):
    qs = quasi_static(CornerModel(fl), np.radians([-10.0, 20.0, 30.0, 40.0]))
    assert qs.regime.tolist() == [6, 5, 3, 3]   # compression; tension below / above crossover


def test_sum_of_moments_terms(fr):
    model = CornerModel(fr)
    th = np.radians(np.linspace(-13.8, 45.0, 50))
    ms = sum_of_moments(model, th)
    # eq. 2.6: 1.3 * 34.5 in * (2600 - 4 * 250) / 4 lbf
    assert ms.m_mass[0] / u.IN_LBF == pytest.approx(1.3 * 34.5 * 400.0, rel=1e-9)
    np.testing.assert_allclose(ms.m_total, ms.m_sea + ms.m_ps - ms.m_mass)
    assert np.all(ms.m_sea > 0) and np.all(ms.m_ps > 0)
    # a stronger SEE preload makes the configuration stable under eq. 2.6
    strong = fr.with_values(**{"sea.spring_constant": fr.sea.spring_constant * 4})
    assert sum_of_moments(CornerModel(strong), th).stable
