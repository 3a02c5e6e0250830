"""Diagnosis (issue 5): chapter 4's L14 case and a small, real blind test. SYNTHETIC data."""
from __future__ import annotations

import json

import numpy as np
import pytest

from vertex_suspension.model import units as u
from vertex_suspension.diagnosis import blindtest
from vertex_suspension.diagnosis import generate as G
from vertex_suspension.sim import injected as I
from vertex_suspension.diagnosis.engine import diagnose
from vertex_suspension.diagnosis.identify import write_config
from vertex_suspension.diagnosis.report import build, equivalents
from vertex_suspension.model.params import load_config

#: the blind tests run many diagnoses (minutes on two cores)
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def l14(fr):
    """The rover of chapter 4: the caster-adjustment bar puts the wheel where the identified
    lengths of L14 (32.09 / 25.98 in) do."""
    eff = ("geometry", I.caster_bar_for_wheel(fr, I.l14_wheel(fr)))
    tr = G.generate(fr, eff, G.SMALL_TRAIN, seed=41)
    ho = G.generate(fr, eff, G.SMALL_HOLDOUT, seed=42)
    return diagnose(fr, tr, ho, progress=False)


def test_l14_is_diagnosed_as_geometry_not_mass_or_friction(l14):
    d = l14
    # geometry first, never friction; the injected bar is its own loop (pin play, finite
    # stiffness), whose load-dependent part no pair of lengths explains, so a load-share (mass)
    # term may follow the geometry in the forward selection, but never lead it
    assert d.selected and d.selected[0] == "geometry"
    assert "friction" not in d.selected
    assert d.singles["geometry"].score > d.singles["mass"].score > 0
    eq = equivalents(d, d.singles["geometry"])
    # the moment arm at the caster reference angle, as L14's lengths give it
    k0 = d.params.rover.caster_angle - d.params.rover.caster_reference_angle
    arm = eq["swingarm_length_in"] + eq["over_wheel_steering_length_in"] * np.sin(k0)
    assert arm == pytest.approx(32.09 + 25.98 * np.sin(k0), abs=0.5)
    rep = build(d)
    assert rep["final"]["holdout_reduction"] > 0.7
    assert rep["flagged_regions"]


def test_identify_writes_a_loadable_as_built_config(l14, tmp_path):
    path, notes = write_config(l14, tmp_path / "as_built.yaml")
    cp = load_config(path).corner("fr")
    assert cp.rover.swingarm_length < 34.4 * u.IN or cp.rover.over_wheel_steering_length < 27.9 * u.IN
    text = path.read_text()
    assert "SYNTHETIC" in text and "(L10)" in text        # marked, and the file's comments kept


def test_small_blind_test_and_no_gap_on_effect_free_data(fr, tmp_path):
    """Two hidden trials (one effect drawn at random, one effect-free), scored after the
    diagnosis; the effect-free one must report "no significant gap"."""
    from vertex_suspension.diagnosis import report
    res = blindtest.run(fr, 2, seed=7, out=tmp_path, train=G.SMALL_TRAIN, hold=G.SMALL_HOLDOUT, progress=False,
                        keep=True)
    saved = json.loads((tmp_path / "blindtest.json").read_text())
    for key in ("trials", "top1_accuracy", "top1_accuracy_per_effect", "median_holdout_reduction",
                "false_alarm_rate", "confusion", "verdict_counts", "recall", "precision", "where_accuracy",
                "sigma_coverage", "seed"):
        assert key in saved
    assert saved["trials"] == 2
    assert sum(sum(row.values()) for row in saved["confusion"].values()) == 2
    truths = [r["truth"] for r in res["results"]]
    assert "none" in truths and len(set(truths)) == 2
    assert res["false_alarm_rate"] == 0.0
    assert res["top1_accuracy"] == 1.0
    assert res["median_holdout_reduction"] > 0.7
    null = next(r for r in res["results"] if r["truth"] == "none")
    out = tmp_path / "null_report"
    rep = report.write(null["_diagnosis"], out)
    assert rep["verdict"] == "no_gap" and rep["verdict_text"] == report.NO_GAP and rep["selected"] == []
    assert saved["verdict_counts"]["no_gap"] >= 1 and sum(saved["verdict_counts"].values()) == 2
    for t in rep["channels"].values():          # per channel, training and held out
        assert not t["train"]["before"]["significant"] and not t["holdout"]["before"]["significant"]
    assert rep["synthetic_data"] is True and "SYNTHETIC" in (out / "report.md").read_text()
    for key in ("regions", "candidates", "selected", "baseline", "final"):
        assert key in rep
    for c in rep["candidates"]:
        assert {"name", "parameters", "train_rmse", "holdout_rmse", "holdout_reduction", "score"} <= set(c)
        assert c["score"] < 25.0


# ---------------------------------------------------------------------------------------------
# The speed-ups must not change what the evaluator computes
# ---------------------------------------------------------------------------------------------
def _items(ev, lib, rng, per=2):
    from vertex_suspension.diagnosis.model import Item
    items = []
    for n in lib:
        pr = ev.problem([n])
        for _ in range(per):
            x = pr.null.copy()
            g = pr.kind == -1
            x[g] = pr.null[g] + (pr.hi[g] - pr.lo[g]) * rng.uniform(-0.05, 0.05, g.sum())
            items.append(Item(pr, np.clip(x, pr.lo, pr.hi), False, list(range(ev.R))))
    return items


def test_skipping_the_rest_before_the_impulse_changes_no_residual(fr, monkeypatch):
    """Every memoryless candidate at random parameters: the residuals of the impulse runs with
    the verified rest before the impulse skipped equal those of the full integration (SYNTHETIC
    runs); the skip is taken for them (a batch holding a candidate with a state is always
    integrated from the start)."""
    from vertex_suspension.diagnosis import model as M
    from vertex_suspension.diagnosis.engine import library
    lib = {n: s for n, s in library().items() if not getattr(s.cls, "stateful", False)}
    ev = M.Evaluator(fr, G.generate(fr, None, G.SMALL_HOLDOUT, 5), lib)
    items = _items(ev, lib, np.random.default_rng(0), per=1)
    taken = []
    orig = M._rest_steps
    monkeypatch.setattr(M, "_rest_steps", lambda *a: taken.append(orig(*a)) or taken[-1])
    fast = ev.evaluate(items)
    assert taken and min(taken) > 10
    monkeypatch.setattr(M, "REST_ACC", -1.0)          # never at rest: the full integration
    full = ev.evaluate(items)
    for a, b in zip(fast, full):
        for r in range(ev.R):
            assert np.max(np.abs(a["runs"][r] - b["runs"][r])) < 1e-8


def test_a_time_dependent_law_is_integrated_from_the_start(fr):
    """A law that acts before the impulse (a torque growing with time) fails the rest check,
    so the batch is integrated from t = 0."""
    from vertex_suspension.diagnosis import model as M
    from vertex_suspension.model.dynamics import CornerModel, Inputs
    from vertex_suspension.model.elements import ForceElement

    class Creep(ForceElement):
        def generalized_force(self, k):
            return 5.0 * np.asarray(k.t) * np.ones_like(k.theta)

    m = CornerModel(fr.replace(load_cell=False))
    th = np.array([0.2])
    d = m.geometry.actuator_length(th, np.zeros(1))[0]
    d = M.Evaluator._solve_d(m, th, d)
    inp = Inputs(lambda t: (d, np.zeros_like(d)), lambda t: 0.0)
    t_arr = np.arange(100) * 0.01
    assert M._rest_steps(m, inp, th, t_arr, 0.5) > 10
    mc = CornerModel(fr.replace(load_cell=False), extra=[Creep()])
    assert M._rest_steps(mc, inp, th, t_arr, 0.5) == 0


def test_generating_two_protocols_in_one_batch_gives_the_same_data(fr):
    """The blind test's batched generation (training and held-out protocols in one
    simulation) reproduces the data of the protocols generated one by one (SYNTHETIC), with a
    stateful rover effect (Dahl friction, stuck starts) and a sensor error injected."""
    rng = np.random.default_rng(1)
    truth = [(n, blindtest.draw(n, rng, 0.5)) for n in ("friction", "encoder_scale")]
    a_pr = G.Protocol(sweep_period=8.0, impulse_angles_deg=(9.5,), post=1.5)
    b_pr = G.Protocol(sweep_period=6.0, impulse_angles_deg=(3.0, 15.0), post=1.4)
    one = [G.generate(fr, truth, a_pr, 3), G.generate(fr, truth, b_pr, 4)]
    both = G.generate_many(fr, truth, [(a_pr, 3), (b_pr, 4)])
    for x, y in zip(one, both):
        assert len(x.sweeps) == len(y.sweeps) == 1 and len(x.impulses) == len(y.impulses) > 0
        for s, q in zip(x.sweeps, y.sweeps):
            for f in ("t", "theta", "theta_dot", "force"):
                np.testing.assert_allclose(getattr(q, f), getattr(s, f), rtol=0, atol=1e-9)
        for r, q in zip(x.impulses, y.impulses):
            np.testing.assert_allclose(q.t, r.t, rtol=0, atol=1e-12)
            np.testing.assert_allclose(q.theta, r.theta, rtol=0, atol=1e-9)
            assert q.theta0 == pytest.approx(r.theta0, abs=1e-9) and q.onset == pytest.approx(r.onset, abs=1e-9)


def test_a_fit_is_converged_only_when_no_step_could_gain_its_tolerance():
    """The stopping rule: a residual the Jacobian's columns can still reduce is not converged;
    one orthogonal to them (the least-squares optimum) is."""
    from vertex_suspension.diagnosis.fit import FitState, converged
    from vertex_suspension.diagnosis.model import Problem
    pr = Problem([], 0, [])
    rng = np.random.default_rng(2)
    J = rng.normal(size=(200, 2))
    r_opt = rng.normal(size=200)
    r_opt -= J @ np.linalg.lstsq(J, r_opt, rcond=None)[0]           # orthogonal to the columns
    st = FitState(pr, np.zeros(2), np.ones(2, bool), blocks=[r_opt], J=J, cost=float(r_opt @ r_opt))
    assert converged(st, 3e-4)
    r = r_opt + J @ np.array([0.3, -0.2])
    st = FitState(pr, np.zeros(2), np.ones(2, bool), blocks=[r], J=J, cost=float(r @ r))
    assert not converged(st, 3e-4)
