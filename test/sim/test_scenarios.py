"""``simulate``: SYNTHETIC four-corner bags with truth, deterministic per seed, labelled, and the
injection hooks of the diagnosis (issue 5) and of user plugins."""
from __future__ import annotations

import json
import sys
import types

import numpy as np
import pytest

from vertex_suspension.ros import bags

from vertex_suspension import cli

from vertex_suspension.ros import messages as M

from vertex_suspension.sim import scenarios as S

from vertex_suspension.ros import simulate as RS
from vertex_suspension.model.elements import ForceElement
from vertex_suspension.model.params import ConfigError, load_config


def _digest(run):
    import hashlib
    h = hashlib.sha256()
    for log_ns, topic, mt, msg in RS.run_events(run):
        h.update(topic.encode() + int(log_ns).to_bytes(8, "little"))
        h.update(bags.typestore().serialize_cdr(msg, mt))
    return h.hexdigest()


def test_deterministic_per_seed(config):
    a = S.run_impulse(config, 4, t0=0.5, t_end=1.5)
    b = S.run_impulse(config, 4, t0=0.5, t_end=1.5)
    c = S.run_impulse(config, 5, t0=0.5, t_end=1.5)
    assert _digest(a) == _digest(b) != _digest(c)


def test_cli_bag_is_labelled_synthetic_with_truth_in_the_output_layout(tmp_path):
    out = tmp_path / "imp"
    assert cli.main(["simulate", "impulses", "--index", "5", "--seed", "2", "--out", str(out)]) == 0
    meta = bags.custom_data(out)
    assert meta["synthetic"] == "true" and "SYNTHETIC" in meta["description"]
    params = json.loads(meta["scenario_params"])
    assert params["split"] == "test" and params["height_deg"] == 10.0 and params["magnitude_Nm"] == 3500.0
    assert json.loads(meta["injected"]) == []
    rep = bags.BagReport("x")
    msgs = list(bags.iter_bag(out, report=rep))
    assert rep.complete
    topics = {m.topic for m in msgs}
    assert {M.SWINGARM_TOPIC, M.ACTUATOR_TOPIC, M.IMU_TOPIC, M.load_cell_topic("fr"),
            *M.TRUTH_TOPICS.values()} <= topics
    assert M.load_cell_topic("fl") not in topics              # only FR has the load cell
    sw = [m.msg for m in msgs if m.topic == M.SWINGARM_TOPIC]
    full = [s for s in sw if list(s.name) == ["fr", "fl", "rr", "rl"]]
    assert len(full) > 700 and len(sw) > len(full)            # 100 Hz, plus the glitch samples
    lsb = 2 * np.pi / 2**13
    q = np.concatenate([np.asarray(s.position) for s in full]) / lsb
    np.testing.assert_allclose(q, np.round(q), atol=1e-6)     # 13-bit quantisation
    stamps = np.array([M.stamp_ns(s.header) for s in full])
    assert np.max(np.diff(stamps)) >= 0.3e9                   # the dropout
    truth = [m.msg for m in msgs if m.topic == M.TRUTH_TOPICS["forces"]]
    st, names, values, sigmas, valid = M.joint_state_fields(truth[0])
    assert names[:4] == ["fr/see_force", "fr/go_force", "fr/actuator_force", "fr/wheel_load"]
    assert all(valid) and sigmas == [0.0] * len(names)


def test_inject_without_the_diagnosis_is_a_clear_error(tmp_path, monkeypatch, capsys):
    # a build without the diagnosis: neither the package nor its module can be imported
    monkeypatch.setitem(sys.modules, "vertex_suspension.diagnosis", None)
    monkeypatch.setitem(sys.modules, "vertex_suspension.sim.injected", None)
    assert cli.main(["simulate", "impulses", "--out", str(tmp_path / "x"), "--inject", "friction:scale=2"]) == 2
    assert "vertex_suspension.sim.injected" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


class ExtraTorque(ForceElement):
    name = "extra_torque"

    def __init__(self, p, torque=0.0):
        self.torque = float(torque)

    def generalized_force(self, k):
        return np.full(np.shape(k.theta), self.torque)


def test_bad_injection_parameters_are_a_clear_error(tmp_path, capsys):
    assert cli.main(["simulate", "impulses", "--out", str(tmp_path / "y"), "--inject", "friction:scale=2"]) == 2
    assert "--inject friction" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()


def test_injected_effects_reach_the_simulated_rover_and_the_metadata(monkeypatch):
    calls = []
    fake = types.ModuleType("vertex_suspension.sim.injected")

    def make(name, params, corner_params):
        calls.append((name, params, corner_params.corner))
        return ExtraTorque(corner_params, params["torque"])
    fake.make = make
    plugins = types.ModuleType("vertex_suspension.model.plugins")
    plugins.load_class = lambda spec: {"mine:ExtraTorque": ExtraTorque}[spec]
    monkeypatch.setitem(sys.modules, "vertex_suspension.diagnosis", types.ModuleType("vertex_suspension.diagnosis"))
    monkeypatch.setitem(sys.modules, "vertex_suspension.sim.injected", fake)
    monkeypatch.setitem(sys.modules, "vertex_suspension.model.plugins", plugins)
    cfg = load_config()
    effects = S.parse_effects(["extra:torque=-400"], ["mine:ExtraTorque:torque=150"], ["fl"])
    run = S.run_impulse(cfg, 1, effects, t0=0.5, t_end=1.0)
    nominal = S.run_impulse(cfg, 1, (), t0=0.5, t_end=1.0)
    assert calls == [("extra", {"torque": -400.0}, "fl")]
    th = lambda r, c: r.recordings[c].truth["theta"]  # noqa: E731
    assert np.abs(th(run, "fl") - th(nominal, "fl")).max() > 1e-3       # the effect acts ...
    np.testing.assert_array_equal(th(run, "rr"), th(nominal, "rr"))      # ... on fl only
    meta = RS.bag_metadata(run, 1, "cfg", "vertex.yaml", effects)
    assert json.loads(meta["injected"]) == [
        {"kind": "inject", "name": "extra", "params": {"torque": -400.0}, "corners": ["fl"]},
        {"kind": "plugin", "name": "mine:ExtraTorque", "params": {"torque": 150.0}, "corners": ["fl"]}]


def test_bad_effect_specs_are_refused():
    with pytest.raises(ConfigError):
        S.parse_effects(["x:k"], [], ["fr"])
    with pytest.raises(ConfigError):
        S.parse_effects([], ["nomodule"], ["fr"])
    with pytest.raises(ConfigError):
        S.parse_effects(["x:k=abc"], [], ["fr"])


def test_slope_shares_follow_the_attitude(config):
    run = S.run_slope(config, 0, duration=12.0, segment=1.0)
    assert np.ptp(run.imu_pitch) > np.radians(4)
    w = {c: run.recordings[c].truth["wheel_load"] for c in ("fr", "rr")}
    i = np.argmax(S.slope_attitude(run.imu_t, 12.0)[1])     # nose down: the front carries more
    assert w["fr"][i] - w["rr"][i] > w["fr"][0] - w["rr"][0] + 100.0
