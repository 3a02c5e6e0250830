"""Diagnosis that tells the truth beyond its own library: per-channel significance and the three
verdicts, the held-out design, scores fixed by the reference, plausibility, sensor and timing
errors, time in every channel, combined effects in the blind test. All data here are
SYNTHETIC (simulated); the sensor errors are injected in the recording path, which the
candidates do not share."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from vertex_suspension.diagnosis import blindtest as B
from vertex_suspension.diagnosis import candidates as C
from vertex_suspension.diagnosis import generate as G
from vertex_suspension.diagnosis import verdict as V
from vertex_suspension.diagnosis.data import hold_out_sweep_tail
from vertex_suspension.diagnosis.engine import (Fit, _jointly_null, _plausibility, _prune, bic_gain, diagnose,
                                                library, own_channel_score, reference_shares, remaining_gaps,
                                                worse_channels)
from vertex_suspension.diagnosis.fit import FitState, lockstep_lm
from vertex_suspension.diagnosis.model import Evaluator
from vertex_suspension.model.elements import ForceElement
from vertex_suspension.sim import sensor_effects as SE
from vertex_suspension.sim.synthetic import SensorModel, record, sweep_scenario
from vertex_suspension.model.dynamics import CornerModel

SWEEP = G.Protocol(sweep_period=24.0, impulse_angles_deg=())


# -- sensor and timing errors: injected in the recording -----------------------------------------
def test_sensor_errors_change_only_what_is_logged(fr):
    m = CornerModel(fr.replace(load_cell=True))
    sc = sweep_scenario(m, 0.5, 20.0)
    clean = SensorModel(glitches=False)
    base = record(m, sc, clean, seed=3)
    off = record(m, sc, SensorModel(glitches=False, load_cell_offset=40.0, encoder_offset=np.radians(0.5)), seed=3)
    for k in ("theta", "see_force"):
        assert np.array_equal(base.truth[k], off.truth[k])           # the physics is untouched
    assert np.allclose(off.load_cell_force - base.load_cell_force, 40.0)
    d = off.encoder_theta - base.encoder_theta
    assert np.all(np.abs(d - np.radians(0.5)) <= clean.encoder_lsb)   # quantised after the offset
    late = record(m, sc, SensorModel(glitches=False, load_cell_delay=0.2), seed=3)
    t = base.load_cell_t
    want = np.interp(t - 0.2, base.truth["t"], base.truth["see_force"])
    assert np.allclose(late.load_cell_force - (base.load_cell_force - base.truth["see_force"]), want)
    assert late.meta["sensors"]["errors"] == {"load_cell_delay": 0.2}


def test_sensor_effects_have_candidates_of_their_own_and_draws_above_zero():
    assert set(SE.SENSOR_EFFECTS) - SE.NOT_IDENTIFIABLE == set(C.SENSOR_CANDIDATES)
    rng = np.random.default_rng(1)
    for name in SE.SENSOR_EFFECTS:
        v = SE.draw(name, rng, 0.0)
        (k, x), = v.items()
        assert x != 0.0 and k in SE.SENSOR_EFFECTS[name]
        weak = SE.draw(name, np.random.default_rng(1), -1.0)
        full = SE.draw(name, np.random.default_rng(1), 0.0)[k]
        assert abs(next(iter(weak.values()))) == pytest.approx(0.1 * abs(full))
        sm = SE.sensor_model([(name, v)])
        assert sm != SensorModel()
    with pytest.raises(Exception, match="unknown parameter"):
        SE.sensor_model([("encoder_offset", {"bogus": 1.0})])


def test_encoder_maps_invert_and_vanish_at_the_null(fr):
    th = np.radians(np.linspace(-10, 35, 7))
    for cls, kw in ((C.EncoderOffset, {"offset": 0.01}), (C.EncoderScale, {"scale": 0.03})):
        e = cls(fr, **kw)
        back, _ = e.true_angle(e.measured_angle(th), np.zeros_like(th))
        assert np.allclose(back, th)
        null = cls(fr)
        assert np.array_equal(null.measured_angle(th), th)


@pytest.mark.parametrize("name,params,want", [("load_cell_offset", {"offset": 45.0}, "load_cell_offset.offset"),
                                               ("time_skew", {"delay": 0.3}, "time_skew.delay")])
def test_sensor_candidate_recovers_the_injected_error_within_its_sigma(fr, name, params, want):
    """Sweep channel only (fast): the candidate's map is not the injection's mechanism (the
    skew's candidate is first order in the velocity, the recording delays the 100 Hz signal)."""
    data = G.generate(fr, (name, params), SWEEP, seed=8)
    ev = Evaluator(fr, data, library([name]))
    pr = ev.problem([name])
    st = FitState(pr, pr.null.copy(), np.ones(pr.lo.size, bool))
    p0 = FitState(ev.problem([]), ev.problem([]).null.copy(), np.ones(0, bool))
    lockstep_lm(ev, [st, p0], max_iter=10)
    assert st.cost < 0.2 * p0.cost
    from vertex_suspension.diagnosis.fit import covariance
    cov = covariance(st)
    i = pr.names.index(want)
    truth = next(iter(params.values()))
    assert abs(st.x[i] - truth) < max(3.0 * np.sqrt(cov[i, i]), 0.05 * abs(truth))


# -- time in every channel ---------------------------------------------------------------------
class LateTorque(ForceElement):
    """A torque that appears after ``t_on`` seconds (a time-dependent law)."""
    name = "late_torque"
    parameters = {"torque": (0.0, -200.0, 200.0)}

    def __init__(self, corner_params, torque=0.0):
        self.torque = torque

    def generalized_force(self, s):
        return np.where(np.asarray(s.t) > 10.0, self.torque, 0.0) * np.ones(np.shape(s.theta))


def test_time_dependent_law_sees_the_block_time_in_the_sweep_channel(fr):
    data = G.generate(fr, None, SWEEP, seed=4)
    lib = library([], plugins=[LateTorque])
    ev = Evaluator(fr, data, lib)
    pr = ev.problem(["plugin:LateTorque"])
    x = pr.null.copy()
    x[pr.names.index("plugin:LateTorque.torque")] = 100.0
    from vertex_suspension.diagnosis.model import Item
    r0, r1 = (ev.evaluate([Item(pr, xx, True, [])])[0]["qs"] for xx in (pr.null, x))
    t = data.sweeps[0].t - data.sweeps[0].t[0]
    changed = np.abs(r1 - r0) > 1e-6
    assert changed.any() and not changed[t < 9.5].any() and changed[t > 10.5].all()


# -- per-channel significance and the verdicts ---------------------------------------------------
def test_channel_test_on_noise_and_on_a_gap():
    rng = np.random.default_rng(0)
    white = [rng.normal(size=400) for _ in range(3)]
    assert not V.channel_test(white)["significant"]
    shifted = [b + 1.0 for b in white]
    t = V.channel_test(shifted)
    assert t["significant"] and t["gap"] == pytest.approx(1.0, abs=0.15)


def _t(gap, sig):
    return {"gap": gap, "significant": sig}


def test_three_verdicts_and_an_unscored_channel():
    before = {"sweep": {"train": _t(3.0, True), "holdout": _t(3.1, True)},
              "impulse": {"train": _t(0.1, False), "holdout": _t(0.1, False)}}
    assert V.decide({"sweep": {"train": _t(0.1, False), "holdout": _t(0.1, False)}}, None, [])["verdict"] == V.NO_GAP
    fixed = {"sweep": {"train": _t(0.1, False), "holdout": _t(0.2, False)},
             "impulse": {"train": _t(0.1, False), "holdout": _t(0.1, False)}}
    assert V.decide(before, fixed, ["spring"])["verdict"] == V.EXPLAINED
    left = {"sweep": {"train": _t(0.1, False), "holdout": _t(2.0, True)},
            "impulse": {"train": _t(0.1, False), "holdout": _t(0.1, False)}}
    dec = V.decide(before, left, ["spring"])
    assert dec["verdict"] == V.UNEXPLAINED and dec["channels"]["sweep"]["reduction"] == pytest.approx(1 - 2.0 / 3.1)
    assert V.decide(before, None, [])["verdict"] == V.UNEXPLAINED          # significant, nothing selected
    big = {"sweep": {"train": _t(20.0, True), "holdout": _t(20.0, True)}}
    most = {"sweep": {"train": _t(0.8, True), "holdout": _t(0.9, True)}}   # 95 % removed, a little left
    assert V.decide(big, most, ["mass"])["verdict"] == V.EXPLAINED
    assert V.decide(big, {"sweep": {"train": _t(5.0, True), "holdout": _t(5.0, True)}}, ["mass"])["verdict"] \
        == V.UNEXPLAINED
    # no held-out sweep: judged on the training sweep, and said so
    tr_only = {"sweep": {"train": _t(3.0, True), "holdout": None}}
    dec = V.decide(tr_only, {"sweep": {"train": _t(1.5, True), "holdout": None}}, ["mass"])
    assert dec["verdict"] == V.UNEXPLAINED and dec["channels"]["sweep"]["scored_on"] == "train"
    assert "training data only" in dec["channels"]["sweep"]["note"]


def test_held_out_design_keeps_a_sweep(fr):
    tr = G.generate(fr, None, G.Protocol(sweep_period=20.0, impulse_angles_deg=(15.0,), post=1.0), seed=2)
    ho = G.generate(fr, None, G.Protocol(sweep_cycles=0.0, impulse_angles_deg=(9.5,), post=1.0), seed=3)
    tr2, ho2, note = hold_out_sweep_tail(tr, ho)
    assert note and ho2.sweeps and tr2.sweeps and ho2.impulses == ho.impulses
    s, a, b = tr.sweeps[0], tr2.sweeps[0], ho2.sweeps[0]
    assert a.n + b.n == s.n and a.t[-1] < b.t[0]
    assert b.n == pytest.approx(s.n / 3, abs=2)
    same = hold_out_sweep_tail(tr, tr)
    assert same[2] is None and same[1] is tr


# -- scores fixed by the reference ---------------------------------------------------------------
def test_score_is_monotone_in_the_held_out_fit():
    """The effective-sample weighting comes from the reference's residual, so of two
    candidates the one with the smaller chi-square in every block scores higher, however
    structured its residual is."""
    rng = np.random.default_rng(2)
    t = np.linspace(0, 20, 500)
    ref = [3.0 * np.sin(t) + rng.normal(size=t.size), rng.normal(size=300) + 1.0]
    good = [0.2 * np.sin(t) + 0.5 * rng.normal(size=t.size), rng.normal(size=300) * 0.9]     # structured, small
    worse = [rng.normal(size=t.size) * 1.2, rng.normal(size=300)]                             # white, larger
    sh = reference_shares(ref)
    assert bic_gain(ref, good, 1, sh)[0] > bic_gain(ref, worse, 1, sh)[0]


def test_an_explanation_that_worsens_a_held_out_channel_is_refused():
    # a sweep explained, the impulse runs made clearly worse: refused for the impulse channel
    assert worse_channels({"sweep": 5000.0, "impulse": -400.0}, {"sweep": 6000.0, "impulse": 900.0}) == ["impulse"]
    # a small change, within what the re-fitted excitations move a misfitting reference
    assert worse_channels({"sweep": 5000.0, "impulse": -53.0}, {"sweep": 6000.0, "impulse": 40000.0}) == []
    assert worse_channels({"impulse": -20.0}, {"impulse": 100.0}) == []


def test_implausible_parameters_are_flagged(fr):
    lib = library(["spring"])
    from vertex_suspension.diagnosis.model import Problem
    pr = Problem([lib["spring"]], 0, [])
    x = pr.null.copy()
    x[pr.names.index("spring.d_preload")] = -0.99 * fr.go.preload
    f = Fit(("spring",), FitState(pr, x, np.ones(x.size, bool)))
    _plausibility(fr, lib, f)
    assert any("spring.d_preload" in w for w in f.implausible) and f.implausible[0] in f.warnings
    x[pr.names.index("spring.d_preload")] = 0.1 * fr.go.preload
    f2 = Fit(("spring",), FitState(pr, x, np.ones(x.size, bool)))
    _plausibility(fr, lib, f2)
    assert f2.implausible == []


def test_a_parameter_zero_within_two_sigma_drops_out(fr):
    """A load-cell offset with a drift candidate beside it (sweep channel, fast): the drift
    fits to zero within its sigma and leaves the selection; the offset stays."""
    tr = G.generate(fr, ("load_cell_offset", {"offset": 45.0}), SWEEP, seed=21)
    ho = G.generate(fr, ("load_cell_offset", {"offset": 45.0}), G.Protocol(sweep_period=20.0, impulse_angles_deg=()),
                    seed=22)
    lib = library(["load_cell_offset", "load_cell_drift"])
    ev_t, ev_h = Evaluator(fr, tr, lib), Evaluator(fr, ho, lib)
    key = ["load_cell_offset", "load_cell_drift"]
    pr = ev_t.problem(key)
    st = FitState(pr, pr.null.copy(), np.ones(pr.lo.size, bool))
    lockstep_lm(ev_t, [st], max_iter=10)
    p0h = ev_h.problem([])
    base_h = FitState(p0h, p0h.null.copy(), np.ones(0, bool))
    lockstep_lm(ev_h, [base_h], max_iter=1)

    class _Bar:
        def update(self, n=1): pass
    cur, sel, dropped = _prune(ev_t, ev_h, base_h, Fit(tuple(key), st), list(key), _Bar())
    assert sel == ["load_cell_offset"]
    assert [d["parameter"] for d in dropped] == ["load_cell_drift.rate"]
    assert cur.train.x[pr.names.index("load_cell_offset.offset")] == pytest.approx(45.0, abs=3.0)



def test_an_addition_counts_only_the_channels_the_added_effect_acts_on():
    """A joint fit re-fits the effects already selected: a load-cell offset (which reaches the
    sweep only) that lets a caster geometry fit the impulse runs better gains there through the
    geometry, not by itself. Only the gain where the new effect acts counts, with the BIC
    penalty of those channels' effective samples."""
    class _Ev:
        def blocks(self):
            return [("sweep", 100), ("run", 200), ("drive", 100)]
    ref = [np.ones(100), np.ones(200), np.ones(100)]
    shares = np.array([0.05, 0.5, 1.0])
    c = Fit(("geometry", "load_cell_offset"), None, channel_gain={"sweep": 27.0, "impulse": 170.0, "drive": 0.02})
    got = own_channel_score(_Ev(), ref, c, {"sweep"}, 1, shares)
    assert got == pytest.approx(27.0 - np.log(5.0))
    assert own_channel_score(_Ev(), ref, c, {"sweep", "impulse"}, 1, shares) == pytest.approx(197.0 - np.log(105.0))
    assert own_channel_score(_Ev(), ref, c, set(), 1, shares) == -np.inf     # acts nowhere: no evidence


def test_effects_zero_one_by_one_but_not_together_stay():
    """Two size parameters each within 2 sigma of their null, but strongly anti-correlated (a
    friction level per direction beside a confounded effect): jointly far from the null (Wald),
    so the effect is not dropped whole; uncorrelated, they are jointly null."""
    pr = type("P", (), {"null": np.zeros(2)})()
    st = type("S", (), {"x": np.array([1.5, 1.5]), "problem": pr})()
    corr = np.array([[1.0, -0.9], [-0.9, 1.0]])
    assert not _jointly_null(st, corr, [0, 1])          # W = 45
    assert _jointly_null(st, np.eye(2), [0, 1])          # W = 4.5 < 6.2 (95.45 %, 2 dof)
    st.x = np.array([1.9, 0.0])
    assert _jointly_null(st, np.eye(2)[:1, :1], [0])     # one parameter: the 2-sigma rule itself


@pytest.fixture(scope="module")
def gain_and_offset(fr):
    """SYNTHETIC training and held-out data with a load-cell gain and offset error together
    (sweep channel only, to stay fast), made once for the two tests that diagnose them (each
    gets its own copy)."""
    hold = G.Protocol(sweep_period=20.0, impulse_angles_deg=())
    eff = [("load_cell_scale", {"scale": 0.05}), ("load_cell_offset", {"offset": 45.0})]
    return G.generate(fr, eff, SWEEP, seed=41), G.generate(fr, eff, hold, seed=42)


def test_a_real_second_sensor_error_is_still_added(fr, gain_and_offset):
    """A load-cell gain and offset error together (sweep channel only, to stay fast): the offset
    enters as the second effect, significant beside the gain held at its fit and in the channel
    it acts on, and is recovered within 2 sigma."""
    tr, ho = copy.deepcopy(gain_and_offset)
    d = diagnose(fr, tr, ho, effects=["load_cell_scale", "load_cell_offset", "load_cell_drift"], progress=False)
    assert d.selected == ["load_cell_scale", "load_cell_offset"]
    tried = next(r for r in d.rounds if "tried" in r)
    row = next(t for t in tried["tried"] if t["candidate"] == "load_cell_offset")
    assert row["acts_on"] == ["sweep"] and row["score_beside_the_selection_held"] > 25.0
    pr = d.final.train.problem
    i = pr.names.index("load_cell_offset.offset")
    assert abs(d.final.train.x[i] - 45.0) <= 2.0 * np.sqrt(d.final.cov[i, i])



def test_a_second_effect_the_data_cannot_tell_from_another_is_not_named(fr, gain_and_offset):
    """The same load-cell gain and offset errors, with the payload among the candidates: in a
    sweep alone a payload's load share and a load-cell offset move the force alike, so their
    joint scores beside the gain lie within the threshold of each other and neither is named
    (the round says which were ambiguous)."""
    tr, ho = copy.deepcopy(gain_and_offset)
    d = diagnose(fr, tr, ho, effects=["load_cell_scale", "load_cell_offset", "mass"], progress=False)
    assert d.selected == ["load_cell_scale"]
    amb = next(r for r in d.rounds if "tried" in r)
    assert amb["added"] is None and set(amb["ambiguous"]) == {"load_cell_offset", "mass"}
    scores = {t["candidate"]: t["score"] for t in amb["tried"]}
    assert min(scores.values()) > 25.0 and abs(scores["mass"] - scores["load_cell_offset"]) < 25.0


def test_the_remaining_gap_is_judged_per_channel():
    """A sweep gap of about 0.7 noise units beside a drive channel below the noise (RMS 0.45):
    pooled, the gap would read below 0.5 and the search for another effect would stop."""
    class _Ev:
        def blocks(self):
            return [("sweep", 400), ("run", 100), ("drive", 400)]
    rng = np.random.default_rng(3)
    blocks = [rng.normal(size=400) * np.sqrt(1.5), rng.normal(size=100), 0.45 * rng.normal(size=400)]
    left = remaining_gaps(_Ev(), blocks)
    assert set(left) == {"sweep", "impulse", "drive"}
    assert left["sweep"] > 0.5 and left["drive"] == 0.0
    pooled = np.sqrt(max(np.mean(np.concatenate(blocks) ** 2) - 1.0, 0.0))
    assert pooled < 0.5

def test_a_pruned_parameter_is_scored_with_the_sigma_it_was_dropped_with(fr):
    """sigma_check: a caster-bar length factor fixed at its null by the pruning covers the truth
    when the truth lies within 2 of the sigma it had when it was dropped."""
    from types import SimpleNamespace
    names = ["geometry.f_swingarm", "geometry.f_over_wheel"]
    pr = SimpleNamespace(names=names)
    st = SimpleNamespace(problem=pr, x=np.array([0.98, 1.0]), free=np.array([True, False]))
    final = SimpleNamespace(train=st, cov=np.diag([0.0017 ** 2, np.nan]))
    d = SimpleNamespace(params=fr, final=final, selected=["geometry"], singles={},
                        dropped=[{"parameter": "geometry.f_over_wheel", "value": 1.0086, "sigma": 0.0047}])
    truth = B.truth_values(fr, "geometry", {"pin_offset": -0.0026, "bolt_offset": -0.0032})
    out = B.sigma_check(d, [("geometry", {"pin_offset": -0.0026, "bolt_offset": -0.0032})])
    q = out["geometry"]["parameters"]["geometry.f_over_wheel"]
    assert q["pruned"] and q["sigma"] == 0.0047
    assert q["covered"] == (abs(1.0 - truth["geometry.f_over_wheel"]) <= 2 * 0.0047)


# -- combined effects and the blind test's per-trial function -------------------------------------
def test_schedule_draws_distinct_combinations():
    sched = B.schedule(10, np.random.default_rng(0), B.all_effects(), combos=2)
    effect_trials = [s for s in sched if s]
    assert len(sched) == 10 and len(effect_trials) == 8
    assert all(len(s) == 2 and len(set(s)) == 2 for s in effect_trials)
    import pickle
    assert pickle.loads(pickle.dumps(B.trial)) is B.trial          # a plain top-level function
    assert pickle.loads(pickle.dumps(B.default_settings()))["train"] == G.TRAIN


def test_where_signature_and_truth_counterparts(fr):
    """The blind test's scorer: where an effect acts (its signature on the samples) and the
    candidate parameters an injected effect corresponds to exactly."""
    data = G.generate(fr, None, G.Protocol(sweep_period=20.0, impulse_angles_deg=(15.0,), post=1.0), seed=6)
    ev = Evaluator(fr, data, library(["mass"]))
    n = sum(s.n for s in data.sweeps) + sum(r.n for r in data.impulses)
    ns = data.sweeps[0].n
    drift = B.signature(ev, "load_cell_drift", {"rate": 0.5})
    assert drift.size == n and np.all(drift[ns:] == 0.0) and drift[ns - 1] == pytest.approx(1.0)
    damp = B.signature(ev, "damping", {"c_up": 6000.0, "c_down": 2000.0})
    assert damp[ns:].max() == pytest.approx(1.0)
    tv = B.truth_values(fr, "time_skew", {"delay": 0.2})
    assert tv == {"time_skew.delay": 0.2}
    share = B.truth_values(fr, "mass", {"payload": 50.0, "x": 0.3, "y": 0.3})["mass.delta_share"]
    assert 0.0 < share < 50.0 / fr.rover.sprung_mass
    assert B.truth_values(fr, "damping", {"c_up": 1.0}) == {}


class PivotSpring(ForceElement):
    """A torsion spring at the pivot: an effect written outside the library."""
    name = "pivot_spring"
    parameters = {"k": (0.0, -5000.0, 20000.0)}

    def __init__(self, corner_params, k=0.0):
        self.k = k

    def generalized_force(self, s):
        return -self.k * (s.theta - np.radians(10.0))


def test_a_gap_no_candidate_describes_is_reported_unexplained(fr):
    """The rover carries a pivot spring; the diagnosis may only try damping (which a sweep
    barely sees). Sweep channel only, to stay fast."""
    from vertex_suspension.diagnosis import report
    hold = G.Protocol(sweep_period=20.0, impulse_angles_deg=())
    tr = G.generate(fr, None, SWEEP, seed=31, plugins=[(PivotSpring, {"k": 2500.0})])
    ho = G.generate(fr, None, hold, seed=32, plugins=[(PivotSpring, {"k": 2500.0})])
    d = diagnose(fr, tr, ho, effects=["damping"], progress=False)
    rep = report.build(d)
    assert rep["verdict"] == "unexplained" and rep["significant_gap"]
    assert rep["verdict_text"].startswith("significant gap, not explained")
    assert rep["channels"]["sweep"]["holdout"]["before"]["significant"]
    ux = rep["unexplained"]
    assert ux["channels"] == ["sweep"] and ux["regions"]
    assert ux["share_removed_by_selection"]["sweep"] < 0.5
    assert ux["best_candidates"][0]["candidate"] == "damping"


def test_blindtest_command_checks_its_combination_options():
    from vertex_suspension.diagnosis.cli import cmd_blindtest
    from vertex_suspension.model.params import ConfigError
    with pytest.raises(ConfigError, match="--combos"):
        cmd_blindtest(1, 0, "unused", combos=4, progress=False)
    with pytest.raises(ConfigError, match="--inject"):
        cmd_blindtest(1, 0, "unused", inject="mass,bogus", progress=False)
    with pytest.raises(ConfigError, match="--combos"):
        cmd_blindtest(1, 0, "unused", inject="mass", combos=2, progress=False)
