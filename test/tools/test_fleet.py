"""The fleet runner without Ray: retries, failures kept with their reason, resume after an
interruption; the manifest's checks; the fleet comparison's flag (tools/fleet)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from vertex_suspension.cli import main
from vertex_suspension.model.params import ConfigError
from vertex_suspension.tools.fleet import compare, manifest
from vertex_suspension.tools.fleet.runner import FleetError, InProcess, Task, run_tasks

ROOT = Path(__file__).resolve().parents[2]
BAGS = ROOT / "bags"


# -- task functions (top level: picklable) ----------------------------------------------------
def _count(d: str, key: str) -> int:
    p = Path(d) / f"{key}.calls"
    n = int(p.read_text()) + 1 if p.exists() else 1
    p.write_text(str(n))
    return n


def square(d: str, key: str, x: float) -> float:
    _count(d, key)
    return x * x


def flaky_io(d: str, key: str) -> str:
    if _count(d, key) == 1:
        raise OSError("disk hiccup")
    return "ok on the retry"


def always_io(d: str, key: str) -> str:
    _count(d, key)
    raise OSError("disk gone")


def bad_config(d: str, key: str) -> str:
    _count(d, key)
    raise ConfigError("Rover.swingarm_length: must be positive")


def interrupted(d: str, key: str) -> str:
    if _count(d, key) == 1:
        raise KeyboardInterrupt
    return "finished after the resume"


def _calls(d: Path, key: str) -> int:
    p = d / f"{key}.calls"
    return int(p.read_text()) if p.exists() else 0


def test_retry_once_where_it_can_help_and_keep_every_failure_with_its_reason(tmp_path):
    d = str(tmp_path)
    tasks = [Task("a", square, (d, "a", 3.0)), Task("flaky", flaky_io, (d, "flaky")),
             Task("gone", always_io, (d, "gone")), Task("config", bad_config, (d, "config")),
             Task("b", square, (d, "b", 4.0))]
    doc = run_tasks(tasks, InProcess(), tmp_path / "summary.json", "test", progress=False)
    t = doc["tasks"]
    assert t["a"]["status"] == "done" and t["a"]["result"] == 9.0 and t["b"]["result"] == 16.0
    assert t["flaky"]["status"] == "done" and t["flaky"]["attempts"] == 2
    assert "disk hiccup" in t["flaky"]["failures"][0]["reason"]
    assert t["gone"]["status"] == "failed" and t["gone"]["attempts"] == 2 and _calls(tmp_path, "gone") == 2
    assert t["config"]["status"] == "failed" and t["config"]["attempts"] == 1 and _calls(tmp_path, "config") == 1
    assert "swingarm_length" in t["config"]["reason"] and "not retried" in t["config"]["reason"]
    assert set(doc["failed"]) == {"gone", "config"}
    assert all(t[k]["seconds"] >= 0.0 for k in ("a", "b", "flaky"))
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["tasks"]["b"]["result"] == 16.0 and on_disk["finished"]


def test_an_interrupted_run_resumes_without_redoing_finished_tasks(tmp_path):
    d = str(tmp_path)
    tasks = [Task(k, square, (d, k, float(i)), inputs={"x": i}) for i, k in enumerate(("t0", "t1"))]
    tasks.insert(1, Task("stop", interrupted, (d, "stop")))
    with pytest.raises(KeyboardInterrupt):
        run_tasks(tasks, InProcess(), tmp_path / "summary.json", "test", progress=False)
    partial = json.loads((tmp_path / "summary.json").read_text())
    assert partial["tasks"]["t0"]["status"] == "done" and not partial["finished"]
    assert partial["tasks"]["t1"]["status"] == "pending"
    doc = run_tasks(tasks, InProcess(), tmp_path / "summary.json", "test", progress=False)
    assert _calls(tmp_path, "t0") == 1                   # not redone
    assert doc["tasks"]["t0"]["resumed"] and doc["tasks"]["t0"]["result"] == 0.0
    assert doc["tasks"]["stop"]["result"] == "finished after the resume" and doc["tasks"]["t1"]["result"] == 1.0
    assert doc["finished"] and doc["resumed"] == 1
    # changed inputs are not a finished task
    tasks[0] = Task("t0", square, (d, "t0", 5.0), inputs={"x": 5})
    doc = run_tasks(tasks, InProcess(), tmp_path / "summary.json", "test", progress=False)
    assert doc["tasks"]["t0"]["result"] == 25.0 and _calls(tmp_path, "t0") == 2


def test_a_state_file_of_another_command_is_refused(tmp_path):
    run_tasks([Task("a", square, (str(tmp_path), "a", 1.0))], InProcess(), tmp_path / "s.json", "replay",
              progress=False)
    with pytest.raises(FleetError, match="replay"):
        run_tasks([Task("a", square, (str(tmp_path), "a", 1.0))], InProcess(), tmp_path / "s.json", "design",
                  progress=False)


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_manifest_checks_name_the_rover_and_the_key(tmp_path):
    good = _write(tmp_path / "m.yaml", f"rovers:\n  - name: a\n    corners: [fr]\n    train: [{BAGS}/impulse_00]\n"
                                        f"    holdout: [{BAGS}/impulse_04]\n  - name: b\n"
                                        f"    train: [{BAGS}/impulse_01]\n")
    m = manifest.load(good)
    assert [(r.name, c) for r, c in m.entries()] == [("a", "fr"), ("b", "fr")]
    assert m.rovers[1].holdout == ()
    cases = {
        "rovers: []\n": "non-empty list",
        f"rovers:\n  - name: a\n    train: [{BAGS}/nope]\n": "rover 'a': train: no such bag: .*nope",
        f"rovers:\n  - name: a\n    corners: [xx]\n    train: [{BAGS}/impulse_00]\n": "rover 'a': corners",
        f"rovers:\n  - name: a\n    train: [{BAGS}/impulse_00]\n  - name: a\n    train: [{BAGS}/impulse_00]\n":
            "used twice",
        f"rovers:\n  - name: a\n    trian: [{BAGS}/impulse_00]\n": "unknown key.*trian",
        "rovers:\n  - name: a\n": "rover 'a': train: missing",
        f"rovers:\n  - name: a\n    config: nope.yaml\n    train: [{BAGS}/impulse_00]\n": "config: no such file",
        "rovers: [": "not YAML",
    }
    for text, msg in cases.items():
        with pytest.raises(ConfigError, match=msg):
            manifest.load(_write(tmp_path / "bad.yaml", text))


def _entry(x: float, s: float, sel=()):
    return {"candidate_parameters": {"friction.torque_up": {"value": x, "sigma": s, "unit": "N m"},
                                     "mass.delta_share": {"value": 0.001, "sigma": 0.002, "unit": "1"}},
            "selected": list(sel), "synthetic_data": True}


def test_fleet_report_flags_the_rover_that_differs_beyond_its_uncertainty():
    entries = {"a/fr": _entry(1.0, 4.0), "b/fr": _entry(-3.0, 5.0), "c/fr": _entry(2.0, 3.0),
               "d/fr": _entry(60.0, 5.0, ["friction"])}
    cmp = compare.compare(entries)
    assert cmp["flagged_entries"] == ["d/fr"]
    f = cmp["flags"][0]
    assert f["parameter"] == "friction.torque_up" and f["z"] > 3.0
    assert not any(r["flagged"] for r in cmp["parameters"]["mass.delta_share"]["entries"].values())
    # the same offset with an uncertainty as large is not flagged
    entries["d/fr"] = _entry(60.0, 40.0, ["friction"])
    assert compare.compare(entries)["flags"] == []
    # a parameter whose fit sits at a bound is shown, not compared
    entries["d/fr"] = _entry(60.0, 5.0, ["friction"])
    entries["d/fr"]["candidate_parameters"]["friction.torque_up"].update(comparable=False, why_not=["at a bound"])
    cmp2 = compare.compare(entries)
    assert cmp2["flags"] == [] and not cmp2["parameters"]["friction.torque_up"]["entries"]["d/fr"]["usable"]
    # two entries: a disagreement of the pair, no culprit named
    two = compare.compare({"a/fr": _entry(0.0, 2.0), "b/fr": _entry(30.0, 2.0)})
    assert two["flagged_entries"] == [] and two["flags"][0]["entries"] == ["a/fr", "b/fr"]
    md = compare.markdown(cmp, {})
    assert "SYNTHETIC" in md and "d/fr" in md


def test_without_a_fleet_flag_the_commands_parse_as_before(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["diagnose", "--out", str(tmp_path / "x")])             # no bags, no manifest
    assert "bags" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["diagnose", str(BAGS / "impulse_00"), "--out", str(tmp_path / "x"), "--workers", "2"])
    assert "--manifest" in capsys.readouterr().err
    m = _write(tmp_path / "m.yaml", f"rovers:\n  - name: a\n    train: [{BAGS}/impulse_00]\n")
    with pytest.raises(SystemExit):
        main(["identify", "--manifest", str(m), str(BAGS / "impulse_00"), "--out", str(tmp_path / "y")])


def test_a_candidate_with_a_parameter_at_a_bound_is_not_compared():
    """The values of an effect-free bundled-bag diagnosis: a stiction peak at its lower bound
    (zero) leaves the velocity scale undetermined, with a sigma far too small to trust."""
    rep = {"verdict": "no significant gap", "selected": [], "synthetic_data": True,
           "final": {"holdout_reduction": 0.0, "parameters": {}},
           "candidates": [
               {"name": "stiction", "warnings": [], "parameters": {
                   "stiction.peak": {"value": 0.0, "sigma": 2.94, "bounds": [0.0, 600.0]},
                   "stiction.velocity": {"value": 0.0242, "sigma": 6.1e-06, "bounds": [0.001, 0.1]}}},
               {"name": "damping", "warnings": ["damping.exponent at its bound"], "parameters": {
                   "damping.c_up": {"value": -146.0, "sigma": 177.0, "bounds": [-1500.0, 30000.0]}}},
               {"name": "friction", "warnings": ["confounded with damping on the training data (cos 0.956)"],
                "parameters": {
                   "friction.torque_up": {"value": -7.4, "sigma": 4.7, "bounds": [-9.0, 400.0]}}}]}
    e = compare.entry(rep)["candidate_parameters"]
    assert not e["stiction.velocity"]["comparable"] and not e["stiction.peak"]["comparable"]
    assert not e["damping.c_up"]["comparable"] and e["friction.torque_up"]["comparable"]


def test_the_workers_take_the_costliest_task_first_and_ties_keep_their_order():
    from vertex_suspension.tools.fleet.runner import longest_first
    tasks = [Task("a", square, cost=1.0), Task("b", square, cost=5.0), Task("c", square),
             Task("d", square, cost=5.0), Task("e", square, cost=3.0)]
    assert [t.key for t in longest_first(tasks)] == ["b", "d", "e", "a", "c"]
    assert [t.key for t in longest_first([Task("x", square), Task("y", square)])] == ["x", "y"]


def test_a_trial_is_estimated_from_its_effects_and_its_protocols_before_it_runs():
    from vertex_suspension.diagnosis import generate as G
    from vertex_suspension.tools.fleet.jobs import TRIAL_CPU_S, trial_cost
    small = (G.SMALL_TRAIN, G.SMALL_HOLDOUT)
    # the short protocol's estimates are the recorded CPU seconds, an effect alone or none
    for name, cpu in TRIAL_CPU_S.items():
        assert trial_cost([] if name == "none" else [name], *small) == pytest.approx(cpu)
    costliest = max((k for k in TRIAL_CPU_S if k != "none"), key=TRIAL_CPU_S.get)
    cheapest = min((k for k in TRIAL_CPU_S if k != "none"), key=TRIAL_CPU_S.get)
    assert trial_cost([costliest], *small) > trial_cost([cheapest], *small)
    # a second effect adds its own share; an effect the table lacks counts as the median one
    assert trial_cost([costliest, cheapest], *small) == pytest.approx(
        trial_cost([costliest], *small) + TRIAL_CPU_S[cheapest] - TRIAL_CPU_S["none"])
    others = sorted(v for k, v in TRIAL_CPU_S.items() if k != "none")
    assert trial_cost(["an_effect_not_measured"], *small) == pytest.approx(others[len(others) // 2])
    # the full protocol records longer: every trial costs more, in the same ratio
    ratio = trial_cost([costliest], G.TRAIN, G.HOLDOUT) / trial_cost([costliest], *small)
    assert ratio > 1.0
    assert trial_cost([], G.TRAIN, G.HOLDOUT) / trial_cost([], *small) == pytest.approx(ratio)


def test_the_early_start_reads_workers_trials_and_bags_from_the_command_line_and_skips_the_rest():
    from vertex_suspension.tools.fleet import cli as F
    argv = ["replay", str(BAGS / "impulse_00"), str(BAGS / "impulse_01"), "--out", str(BAGS), "--workers=3"]
    assert F._option_int(argv, "--workers") == 3 and F._bags_named(argv) == 2      # --out is no bag
    assert F._option_int(["blindtest", "--trials", "8", "--workers", "2"], "--trials") == 8
    assert F._option_int(["blindtest", "--workers", "two"], "--workers") is None
    # command lines that start nothing early (the command then starts its engine itself, if any)
    for line in (["replay", "b", "--workers", "2", "--help"], ["replay", "b", "--workers", "2", "--ray", "auto"],
                 ["replay", "b", "--workers", "0"], ["tune", "--workers", "2"], ["diagnose", "b", "--workers", "2"]):
        F.start_early(line)
        assert not F._EARLY, line
