"""The diagnosis' speed paths give the reference's numbers: the integration twin with the nominal
part compiled, and the batching of several datasets (and of stateful candidates apart) in one
evaluation. All data here are SYNTHETIC (simulated). The reference is the numpy model
(``CornerModel``), which these paths do not share code with beyond the element objects."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.diagnosis import generate as G
from vertex_suspension.diagnosis.candidates import CANDIDATES
from vertex_suspension.diagnosis.compiled import CompiledCorner, compiled
from vertex_suspension.diagnosis.engine import library
from vertex_suspension.diagnosis.fit import FitState, lockstep_lm
from vertex_suspension.diagnosis.model import Evaluator, Item, Spec, evaluate_many
from vertex_suspension.model.dynamics import CornerModel, Inputs, simulate
from vertex_suspension.model.elements import GravityLoad
from vertex_suspension.model.statics import equilibrium
from vertex_suspension.sim import injected as I


def _candidate_elements(p, B, rng):
    """Every force candidate at a random non-null point per member (sensor maps excluded)."""
    out = []
    for n, cls in CANDIDATES.items():
        sp = Spec.of(n, cls)
        if sp.sensor:
            continue
        bounds = {**sp.params, **sp.events}
        kw = {k: rng.uniform(a + 0.3 * (b - a), a + 0.5 * (b - a), B) for k, (_, a, b) in bounds.items()}
        if sp.needs_onset:
            kw["onset"] = np.full(B, 0.2)
        e = cls(p, **kw)
        if getattr(e, "stateful", False):
            e.reset((B,))
        out.append(e)
    return out


@pytest.mark.parametrize("load_cell", [False, True])
def test_twin_gives_the_reference_acceleration_and_snapshot(fr, load_cell):
    p = fr.replace(load_cell=load_cell)
    rng = np.random.default_rng(4)
    B = 40
    for extra in ([], _candidate_elements(p, B, rng)):
        ref = CornerModel(p, extra=extra)
        twin = compiled(ref)
        assert isinstance(twin, CompiledCorner)
        th = rng.uniform(np.radians(-10), np.radians(35), B)
        om = rng.normal(0.0, 1.0, B)
        d = ref.geometry.actuator_length(th + rng.normal(0.0, 0.02, B), np.zeros(B))[0]
        dd, tau = rng.normal(0.0, 0.01, B), rng.normal(0.0, 100.0, B)
        np.testing.assert_allclose(twin.acceleration(0.3, th, om, d, dd, tau),
                                   ref.acceleration(0.3, th, om, d, dd, tau), rtol=1e-9, atol=1e-9)
        k0, k1 = ref.snapshot(th, om, d, dd, 0.3, tau), twin.snapshot(th, om, d, dd, 0.3, tau)
        for name in k0.__dataclass_fields__:
            np.testing.assert_allclose(np.asarray(getattr(k1, name), float), np.asarray(getattr(k0, name), float),
                                       rtol=1e-9, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(twin.generalized_force(k1), ref.generalized_force(k0), rtol=1e-9, atol=1e-9)
        for a, b in zip(twin.mass(th), ref.mass(th)):
            np.testing.assert_allclose(a, b, rtol=1e-12)


def test_twin_integrates_a_stateful_rover_as_the_reference(fl):
    """Dahl friction (an integrated state) and a payload (a mass correction): the reference
    integrator run on the twin and on the reference model gives the same trajectory."""
    extra = [I.make("friction", {"level_up": 120.0, "level_down": 70.0}, fl),
             I.make("mass", {"payload": 80.0, "x": 0.4, "y": 0.4}, fl)]
    ref = CornerModel(fl, extra=extra)
    d = float(ref.geometry.actuator_length(np.radians(12.0), 0.0)[0])
    th0 = equilibrium(ref, d)
    inputs = Inputs(lambda t: (d, 0.0), G.pulse(3000.0, 0.08, 0.1))
    a = simulate(ref, inputs, th0, 0.0, 0.6, substeps=4)
    b = simulate(compiled(ref), inputs, th0, 0.0, 0.6, substeps=4)
    assert np.ptp(a.theta) > 0.01                            # the impulse moved the arm
    np.testing.assert_allclose(b.theta, a.theta, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.theta_dot, a.theta_dot, rtol=0, atol=1e-7)


def test_twin_is_not_made_for_another_nominal_list(fr):
    m = CornerModel(fr, elements=[GravityLoad(fr)])
    assert compiled(m) is m


def test_generator_keeps_the_reference_for_stick_slip(fr):
    m = G.rover(fr, ("stiction", {"breakaway": 300.0}), True)
    assert G.compiled(m) is m
    assert isinstance(G.compiled(G.rover(fr, ("damping", {}), True)), CompiledCorner)


@pytest.fixture(scope="module")
def two_datasets(fr):
    proto = G.Protocol(sweep_cycles=0.0, impulse_angles_deg=(9.5, 22.0), post=1.8)
    eff = ("damping", {"c_up": 6000.0, "c_down": 3000.0})
    out = G.generate(fr, eff, proto, 1), G.generate(fr, eff, proto, 2)
    assert all(len(d.impulses) == 2 for d in out)
    return out


def test_datasets_batched_together_give_their_own_residuals(fr, two_datasets):
    """evaluate_many (two datasets, a stateful and a memoryless candidate in one call) gives
    each item the residuals it gets evaluated alone, to far below the noise."""
    lib = library(["damping", "stiction"])
    ev1, ev2 = (Evaluator(fr, d, lib) for d in two_datasets)

    def items(ev):
        out = []
        for key in (["damping"], ["stiction"], []):
            pr = ev.problem(key)
            x = pr.with_nuisance(pr.null, [(3000.0, 0.08, r.onset, 0.0) for r in ev.data.impulses])
            for i, nm in enumerate(pr.names):
                if not nm.startswith("run"):
                    x[i] = pr.lo[i] + 0.3 * (pr.hi[i] - pr.lo[i])
            out.append(Item(pr, x, False, list(range(ev.R))))
        return out
    i1, i2 = items(ev1), items(ev2)
    together = evaluate_many([(ev1, i1), (ev2, i2)])
    for ev, its, got in ((ev1, i1, together[0]), (ev2, i2, together[1])):
        for it, g in zip(its, got):
            alone = ev.evaluate([it])[0]
            for r in it.runs:
                assert np.all(np.isfinite(g["runs"][r]))
                np.testing.assert_allclose(g["runs"][r], alone["runs"][r], rtol=0, atol=1e-3)


def test_lockstep_over_two_datasets_fits_each_as_alone(fr, two_datasets):
    lib = library([])
    evs = [Evaluator(fr, d, lib) for d in two_datasets]

    def start(ev):
        pr = ev.problem([])
        return FitState(pr, pr.with_nuisance(pr.null, [(2500.0, 0.09, r.onset, 0.0) for r in ev.data.impulses]),
                        np.ones(pr.lo.size, bool))
    joint = lockstep_lm(evs, [start(e) for e in evs], max_iter=3)
    for ev, j in zip(evs, joint):
        alone, = lockstep_lm(ev, [start(ev)], max_iter=3)
        assert j.iterations == alone.iterations
        np.testing.assert_allclose(j.x, alone.x, rtol=1e-6, atol=1e-9)
        assert j.cost == pytest.approx(alone.cost, rel=1e-6)
