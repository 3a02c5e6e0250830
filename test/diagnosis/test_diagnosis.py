"""Diagnosis (issue 5): candidates and injected effects, recovery, no-gap verdict, plugins,
the CLI on bags and identify. All data here are SYNTHETIC (simulated)."""
from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest

from vertex_suspension.model import plugins
from vertex_suspension.diagnosis import candidates as C
from vertex_suspension.diagnosis import generate as G
from vertex_suspension.sim import injected as I
from vertex_suspension.diagnosis.engine import _initial_nuisance, diagnose, library
from vertex_suspension.diagnosis.fit import FitState, lockstep_lm
from vertex_suspension.diagnosis.model import Evaluator
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.model.elements import ForceElement

QS_ONLY = G.Protocol(sweep_period=30.0, impulse_angles_deg=())
DYN_ONLY = G.Protocol(sweep_cycles=0.0, impulse_angles_deg=(9.5, 22.0), post=1.8)
#: which data each effect shows in (its recovery test uses only those, to stay fast)
PROTOCOL = {"friction": QS_ONLY, "geometry": QS_ONLY, "mass": QS_ONLY, "spring": QS_ONLY,
            "stiction": DYN_ONLY, "backlash": DYN_ONLY, "compliance": DYN_ONLY, "damping": DYN_ONLY,
            "damping_angle": G.Protocol(sweep_cycles=0.0, impulse_angles_deg=(-2.0, 22.0), post=1.8)}
STRONG = {"friction": {"level_up": 120.0, "level_down": 70.0},
          "stiction": {"breakaway": 450.0},
          "geometry": {"pin_offset": -0.008},
          "mass": {"payload": 80.0, "x": 0.4, "y": 0.4},
          "backlash": {"gap": 0.003},
          "compliance": {"softening": 0.5, "hardening_length": 0.015},
          "damping": {"c_up": 8000.0, "c_down": 3000.0},
          "damping_angle": {"c_peak": 14000.0},
          "spring": {"lower_error": -0.15, "progressive": 0.2}}


def _snapshots(p, n=400, seed=0):
    rng = np.random.default_rng(seed)
    m = CornerModel(p)
    th = rng.uniform(np.radians(-10), np.radians(36), n)
    om = rng.normal(0.0, 1.0, n)
    d, _, _ = m.geometry.actuator_length(th, rng.uniform(-0.01, 0.01, n))
    return m.snapshot(th, om, d, np.zeros(n), 0.5)


def test_every_effect_has_a_candidate_of_another_form(fl):
    # the rover's effects; the sensor path's have candidates of their own (test_diagnosis_truth)
    assert set(I.INJECTABLE) == set(C.CANDIDATES) - set(C.SENSOR_CANDIDATES)
    k = _snapshots(fl)
    for name in I.INJECTABLE:
        inj = I.make(name, STRONG[name], fl)
        cand_cls = C.CANDIDATES[name]
        assert isinstance(inj, ForceElement) and not isinstance(inj, cand_cls)
        assert type(inj).__mro__[1] is not cand_cls
        if getattr(inj, "n_states", 0):
            # integrated states against a candidate of another form: a memoryless one, or the
            # stiction candidate's LuGre law (test_diagnosis_memory checks it is another form)
            assert not getattr(cand_cls, "n_states", 0)
            continue
        if name in ("geometry", "mass"):
            continue            # checked by the mechanism tests below
        q = inj.generalized_force(k)
        spec = library([name])[name]
        from scipy.optimize import least_squares
        names = list(spec.params)
        lo = np.array([spec.params[n][1] for n in names])
        hi = np.array([spec.params[n][2] for n in names])
        x0 = np.array([spec.params[n][0] for n in names])

        def res(x):
            e = cand_cls(fl, **dict(zip(names, x)))
            return (e.generalized_force(k) - q) / (np.std(q) + 1e-9)
        best = least_squares(res, np.clip(x0, lo, hi), bounds=(lo, hi))
        # the candidate's best fit to the injected force law leaves a clear residual
        assert np.sqrt(np.mean(best.fun**2)) > 0.02, name


def test_weak_levels_shrink_each_effect_towards_its_null(fr):
    """Below level 0 the draw is the level-0 draw moved towards the null by 10**level; every
    effect's size parameters are known, and the weakened effect still builds."""
    from vertex_suspension.diagnosis.cli import cmd_blindtest
    from vertex_suspension.model.params import ConfigError
    for name in I.INJECTABLE:
        at0 = I.draw(name, np.random.default_rng(5), 0.0)
        weak = I.draw(name, np.random.default_rng(5), -1.0)
        assert set(weak) == set(at0)
        nulls = I.MAGNITUDE_NULLS[name]
        assert any(k in nulls for k in at0), name
        for k, v in at0.items():
            want = nulls[k] + 0.1 * (v - nulls[k]) if k in nulls else v
            assert weak[k] == pytest.approx(want, abs=1e-12), (name, k)
        I.make(name, weak, fr)
    assert I.draw("friction", np.random.default_rng(5), 0.5) == I.draw("friction", np.random.default_rng(5), 0.5)
    for bad in ("a,b", "0.5,0.2", "-5,0", "0,2"):
        with pytest.raises(ConfigError):
            cmd_blindtest(1, 0, "unused", levels=bad, progress=False)


def test_caster_bar_turns_the_over_wheel_structure(fr):
    bar = I.make("geometry", {"pin_offset": -0.006}, fr)
    k0 = fr.rover.caster_angle - fr.rover.caster_reference_angle
    assert abs(bar.kappa - k0) > np.radians(0.5)          # the bar turns the OWS ...
    w = np.array(bar.w0)
    tip = np.array([fr.rover.swingarm_length, 0.0])
    assert np.linalg.norm(w - tip) == pytest.approx(fr.rover.over_wheel_steering_length)   # ... rigidly
    l14 = I.make("geometry", I.caster_bar_for_wheel(fr, I.l14_wheel(fr)), fr)
    assert np.allclose(l14.w0, I.l14_wheel(fr), atol=1e-9)


def test_payload_share_follows_the_lever_rule(fr):
    front = I.make("mass", {"payload": 50.0, "x": 0.5, "y": 0.3}, fr)._share_mass()
    rear = I.make("mass", {"payload": 50.0, "x": -0.5, "y": 0.3}, fr)._share_mass()
    assert front > rear > 0


def test_stateful_effects_hold_an_offset(fl):
    """Stuck at the start: the Dahl and stick-slip rovers hold an initial torque."""
    for name in ("friction", "stiction"):
        m = G.rover(fl, (name, STRONG[name]), False)
        traj, info = G.simulate_impulses(m, [15.0], [0.0], [0.05], np.random.default_rng(3), pre=0.3, post=0.3)
        assert abs(info["theta0"][0] - info["theta_eq"][0]) > 1e-5
        assert np.ptp(traj.theta[:, 0]) < 2e-4                 # stays where friction holds it


@pytest.mark.parametrize("name", list(STRONG))
def test_candidate_recovers_its_injected_effect(fr, name):
    data = G.generate(fr, (name, STRONG[name]), PROTOCOL[name], seed=5)
    assert data.synthetic
    ev = Evaluator(fr, data, library([name]))
    p0 = ev.problem([])
    base = FitState(p0, p0.with_nuisance(p0.null, _initial_nuisance(ev)), np.ones(p0.lo.size, bool))
    lockstep_lm(ev, [base], max_iter=8)
    ev.despike(base.blocks)
    lockstep_lm(ev, [base], max_iter=3)
    pr = ev.problem([name])
    starts = [pr.with_nuisance(pr.null, p0.nuisance(base.x))]
    g = pr.kind == -1
    x1 = starts[0].copy()
    x1[g] = pr.lo[g] + 0.3 * (pr.hi[g] - pr.lo[g])
    starts.append(x1)
    fits = lockstep_lm(ev, [FitState(pr, x, np.ones(pr.lo.size, bool)) for x in starts], max_iter=8)
    best = min(fits, key=lambda f: f.cost)
    # the dead zone and the linear rate are cruder forms of their injected laws
    share = 0.5 if name in ("compliance", "backlash") else 0.3
    assert best.cost < share * base.cost, (name, best.cost, base.cost)
    v = pr.candidate_values(best.x)[name]
    if name == "friction":
        assert v["torque_up"] > v["torque_down"] > 20.0        # injected 120 / 70 N m (Dahl)
        assert v["torque_up"] == pytest.approx(120.0, rel=0.25)
    elif name == "geometry":
        assert min(v["f_swingarm"], v["f_over_wheel"]) < 0.995
    elif name == "mass":
        share = I.make("mass", STRONG["mass"], fr)._share_mass() / fr.rover.sprung_mass
        assert v["delta_share"] == pytest.approx(share, rel=0.2)
    elif name == "spring":
        assert v["f_lower"] < 0.97 or v["f_upper"] < 0.97
    elif name == "backlash":
        assert v["width"] > 0.002
    elif name == "damping":
        assert v["c_up"] > v["c_down"] > 0.0
    elif name == "damping_angle":
        assert max(abs(v[f"c{i}"]) for i in range(4)) > 100.0
    elif name == "stiction":
        assert np.max(np.abs(v["hold"])) > 30.0
    elif name == "compliance":
        assert v["rate_factor"] < 0.85                         # softer than modelled at these loads


# ---------------------------------------------------------------------------------------------
PLUGIN_SRC = textwrap.dedent('''
    import numpy as np
    from vertex_suspension.model.elements import ForceElement

    class ExtraPivotStiffness(ForceElement):
        """A torsion spring at the pivot (a hypothesis of the user's own)."""
        name = "extra_pivot_stiffness"
        parameters = {"k": (0.0, -5000.0, 20000.0)}     # N m/rad: (null, lower, upper)
        units = {"k": "N m/rad"}
        description = "torsion spring at the pivot about 10 deg"

        def __init__(self, corner_params, k=0.0):
            self.k = k

        def generalized_force(self, s):
            return -self.k * (s.theta - np.radians(10.0))

    class NotAnElement:
        pass
''')


@pytest.fixture
def plugin_module(tmp_path, monkeypatch):
    (tmp_path / "my_effects.py").write_text(PLUGIN_SRC)
    monkeypatch.syspath_prepend(str(tmp_path))
    return "my_effects"


def test_plugin_loading(plugin_module):
    cls = plugins.load_class(f"{plugin_module}:ExtraPivotStiffness")
    assert issubclass(cls, ForceElement)
    assert plugins.fit_parameters(cls) == {"k": (0.0, -5000.0, 20000.0)}
    for bad, msg in ((f"{plugin_module}:NotAnElement", "not a subclass"),
                     (f"{plugin_module}:Missing", "no attribute"),
                     ("no_such_module_xyz:Thing", "cannot import"),
                     ("just_a_name", "module:Class")):
        with pytest.raises(plugins.PluginError, match=msg):
            plugins.load_class(bad)
    with pytest.raises(plugins.PluginError, match="parameters"):
        plugins.fit_parameters(ForceElement)


@pytest.mark.slow
def test_cli_diagnose_on_bags_with_a_plugin_and_identify(fr, tmp_path, plugin_module):
    """End to end on rosbag2 bags: a stiffer-than-modelled GO spring, found by the plugin or
    the spring candidate; identify writes a configuration the estimator loads."""
    from vertex_suspension.cli import main
    from vertex_suspension.diagnosis.data import from_bag, write_bag
    from vertex_suspension.model.params import load_config
    eff = ("spring", {"lower_error": 0.2})
    paths = {}
    for tag, pro, seed in (("train", G.Protocol(sweep_period=24.0, impulse_angles_deg=(15.0,), post=1.3), 31),
                           ("hold", G.Protocol(sweep_period=20.0, impulse_angles_deg=(20.0,), post=1.3), 32)):
        recs = []
        G.generate(fr, eff, pro, seed, recordings=recs)
        paths[tag] = [str(write_bag(r, tmp_path / f"{tag}{i}")) for i, r in enumerate(recs)]
    ds = from_bag(paths["train"][0])
    assert ds.sweeps and ds.synthetic
    out = tmp_path / "report"
    rc = main(["diagnose", *paths["train"], "--holdout", *paths["hold"], "--out", str(out),
               "--effects", "spring,mass", "--plugin", f"{plugin_module}:ExtraPivotStiffness", "--no-progress"])
    assert rc == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["selected"] and rep["selected"][0] == "spring"
    assert any(c["name"] == "plugin:ExtraPivotStiffness" for c in rep["candidates"])
    assert (out / "residual_map.png").is_file() and (out / "impulse_fits_holdout.png").is_file()
    cfg = tmp_path / "asbuilt.yaml"
    rc = main(["identify", *paths["train"], "--holdout", *paths["hold"], "--out", str(cfg),
               "--effects", "spring", "--no-progress"])
    assert rc == 0
    cp = load_config(cfg).corner("fr")
    assert cp.go.k_lower > 1.05 * fr.go.k_lower           # the stiffer lower spring is in the file
    assert "#" in cfg.read_text()                          # comments kept
    assert main(["diagnose", *paths["train"], "--holdout", *paths["hold"], "--out", str(out),
                 "--plugin", f"{plugin_module}:NotAnElement"]) == 2
