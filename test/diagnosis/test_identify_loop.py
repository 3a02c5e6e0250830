"""Identify closes the loop (SYNTHETIC data): the configuration ``identify`` writes is what the
replay (and the node: the same ``config_path`` parameter and loader) runs, and it restores the
estimator on held-out data.

The "real rover" has the GO lower coil 25 % softer than the configuration says, injected as
:class:`~vertex_suspension.sim.injected.RealGOSpring` (a softplus crossover, not the sharp
dual-rate law the diagnosis fits, so the fit is not circular). ``identify`` sees a short
height sweep of the load-cell corner (FR) only; the held-out bag is an impulse on FR with FL
standing at rest - FL has no load cell, so its forces come from the spring rates alone. The
estimator is scored on FL: held-out RMSE of phi, the SEE and actuator forces and the wheel
load, and the share within 2 sigma, with the nominal configuration, with the as-built one,
and on the same run without the effect (the clean case)."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.cli import main
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.model.params import default_config_path, load_config
from vertex_suspension.ros import node_params
from vertex_suspension.ros.replay import run_replay
from vertex_suspension.ros.simulate import bag_metadata, write_run
from vertex_suspension.sim import injected
from vertex_suspension.sim.scenarios import Run, parse_effects
from vertex_suspension.sim.synthetic import SensorModel, impulse_scenario, record, sweep_scenario

EFFECT = "spring:lower_error=-0.25"
QUANTITIES = (("estimates", "phi"), ("forces", "see_force"), ("forces", "actuator_force"), ("forces", "wheel_load"))


def _bag(path, corners, scenario, seed: int, effect: bool):
    cfg = load_config()
    effects = parse_effects([EFFECT], [], corners) if effect else []
    name, kv = EFFECT.split(":")
    params = {k: float(v) for k, v in (x.split("=") for x in kv.split(","))}
    recs = {}
    for i, c in enumerate(corners):
        p = cfg.corner(c)
        m = CornerModel(p, extra=[injected.make(name, params, p)] if effect else [])
        recs[c] = record(m, scenario(m), SensorModel(), seed=seed * 10 + i)
    t = recs[corners[0]].truth["t"]
    z = np.zeros_like(t)
    run = Run("impulses", recs, t, z, z, {})
    write_run(run, path, bag_metadata(run, seed, default_config_path().read_text(), "vertex.yaml", effects))
    return str(path)


def _score(bag: str, config: str, corner: str = "fl") -> dict[str, tuple[float, float]]:
    res = run_replay([bag], {**node_params.defaults(), "corners": ["fr", "fl"], "config_path": config},
                     progress=False)
    out = {}
    for topic, q in QUANTITIES:
        s, v, sg, ok = res.outputs[topic].column(f"{corner}/{q}")
        ts, tv, _, _ = res.truth[topic].column(f"{corner}/{q}")
        ok = ok.astype(bool)
        assert ok.mean() > 0.9, (q, ok.mean())
        e = v[ok] - np.interp(s[ok], ts, tv)
        out[q] = (float(np.sqrt(np.mean(e**2))), float(np.mean(np.abs(e) <= 2.0 * sg[ok])))
    return out


@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    d = tmp_path_factory.mktemp("loop")
    train = _bag(d / "train_sweep", ["fr"], lambda m: sweep_scenario(m, cycles=1.0, period=14.0), 1, True)

    def held(m):   # an impulse on FR; FL at rest
        return impulse_scenario(m, theta_deg=15.0, magnitude=3000.0 if m.params.load_cell else 0.0,
                                duration=0.1, t0=1.0, t_end=5.0)
    hold = _bag(d / "hold", ["fr", "fl"], held, 5, True)
    clean = _bag(d / "clean", ["fr", "fl"], held, 5, False)
    as_built = d / "as_built.yaml"
    assert main(["identify", train, "--out", str(as_built), "--effects", "spring", "--no-progress"]) == 0
    return {"as_built": as_built, "clean": _score(clean, ""), "nominal": _score(hold, ""),
            "identified": _score(hold, str(as_built))}


def test_identify_writes_the_fitted_spring_into_a_config_the_replay_loads(loop):
    nominal, built = load_config().corner("fl"), load_config(loop["as_built"]).corner("fl")
    # the fitted sharp dual-rate law is not the injected soft one: within 10 % of the true rate
    assert built.go.k_lower == pytest.approx(0.75 * nominal.go.k_lower, rel=0.10)
    assert built.go.k_upper == pytest.approx(nominal.go.k_upper, rel=0.10)
    assert "SYNTHETIC" in loop["as_built"].read_text().splitlines()[0]
    assert node_params.check({"config_path": str(loop["as_built"])}) == ""


def test_the_effect_hurts_the_nominal_estimator(loop):
    """The control: without identify, the softer coil biases the resting corner's forces."""
    clean, nom = loop["clean"], loop["nominal"]
    assert nom["actuator_force"][0] > 2.0 * clean["actuator_force"][0], (nom, clean)
    assert nom["see_force"][0] > 2.0 * clean["see_force"][0], (nom, clean)
    # ... and flags them valid with a sigma that does not cover the error
    assert nom["see_force"][1] < 0.5 and nom["phi"][1] < 0.5 and nom["actuator_force"][1] < 0.85, nom


def test_as_built_restores_held_out_rmse_within_1_3x_of_clean_and_coverage(loop):
    clean, built = loop["clean"], loop["identified"]
    for q, (rmse, cov) in built.items():
        assert rmse <= 1.3 * clean[q][0], (q, rmse, clean[q][0])
        # coverage restored to the clean case's (which is 100 % here: at rest the sigma is wider
        # than the error even without the effect, so the 99 % upper bound is not claimed)
        assert cov >= 0.85 and cov >= clean[q][1] - 0.02, (q, cov, clean[q][1])

