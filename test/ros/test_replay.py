"""Offline replay: the files a person looks at, the counts, the RMSE against the synthetic truth,
a damaged bag, and the parameter file the node and the replay share."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from vertex_suspension.ros import bags

from vertex_suspension import cli

from vertex_suspension.ros import messages as M

from vertex_suspension.ros import node_params

from vertex_suspension.ros import replay

from vertex_suspension.sim import scenarios as S

from vertex_suspension.ros import simulate as RS
from vertex_suspension.model.params import ConfigError, load_config

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("in") / "impulse"
    run = S.run_impulse(load_config(), 5, height=15.0, magnitude=3000.0, t0=1.0, t_end=5.0)
    RS.write_run(run, d, RS.bag_metadata(run, 5, "x", "vertex.yaml", []))
    return d


@pytest.fixture(scope="module")
def replayed(bag, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    assert cli.main(["replay", str(bag), "--out", str(out), "--no-progress"]) == 0
    return out


def test_replay_writes_the_bag_csv_plots_and_summary(replayed):
    s = json.loads((replayed / "summary.json").read_text())
    for f in ("swingarm_angle.png", "phi.png", "see_force.png", "margins.png", "outputs.csv"):
        assert (replayed / f).stat().st_size > 10_000, f
    assert s["synthetic"] and s["complete"]
    used = s["counts"]["used"]
    assert used["swingarm:used"] > 4 * 250 and used["actuator:used"] > 4 * 250 and used["imu:used"] == 501
    assert s["real_time_factor"] > 0 and s["data_duration_s"] == pytest.approx(5.0, abs=0.05)
    # every swingarm message produced one frame per output topic
    n = s["messages"]["by_topic"][M.SWINGARM_TOPIC]
    assert set(s["output_frames"].values()) == {n}
    header = (replayed / "outputs.csv").read_text().split("\n", 1)[0].split(",")
    assert header[:3] == ["stamp_ns", "t_s", "fr/theta"] and "fl/sag_margin:valid" in header
    assert sum(1 for _ in (replayed / "outputs.csv").open()) == n + 1


def test_rmse_against_the_truth(replayed):
    r = json.loads((replayed / "summary.json").read_text())["rmse"]
    for c in ("fr", "fl", "rr", "rl"):
        assert r[f"{c}/theta"]["n"] > 200
        assert r[f"{c}/theta"]["rmse"] < np.radians(0.3)
        assert r[f"{c}/go_force"]["rmse"] < 100.0
    assert r["fr/see_force"]["rmse"] < 1000.0            # through a 3000 N m impulse (swing about 15 kN)
    assert 0.8 < r["fl/theta"]["within_2_sigma"] <= 1.0


def test_output_bag_holds_exactly_the_replayed_frames(bag, replayed):
    res = replay.run_replay([bag], progress=False, keep_frames=True)
    want = {(M.OUTPUT_TOPICS[f.topic], f.stamp_ns): f for f in res.frames}
    got = {}
    topics = set(M.OUTPUT_TOPICS.values())
    for bm in bags.read_messages([replayed / "output"]):
        if bm.topic in topics:
            st, names, values, sigmas, valid = M.joint_state_fields(bm.msg)
            got[(bm.topic, st)] = (names, values, valid)
    assert set(got) == set(want)
    for key, f in want.items():
        names, values, valid = got[key]
        assert names == f.names and valid == list(f.valid)
        np.testing.assert_array_equal(values, f.values)
    out_topics = bags.BagReport("x")
    list(bags.iter_bag(replayed / "output", report=out_topics))
    assert {M.DIAGNOSTICS_TOPIC, M.SWINGARM_TOPIC, M.TRUTH_TOPICS["estimates"]} <= set(out_topics.topics)
    assert bags.is_synthetic(bags.custom_data(replayed / "output"))


def test_truncated_bag_replays_what_it_has_and_says_so(bag, tmp_path, capsys):
    cut = tmp_path / "cut"
    shutil.copytree(bag, cut)
    f = next(cut.glob("*.mcap"))
    from mcap.reader import make_reader
    with f.open("rb") as fh:
        chunks = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 2
    data = f.read_bytes()                        # cut in the middle of the last chunk
    f.write_bytes(data[: chunks[-1].chunk_start_offset + chunks[-1].chunk_length // 2])
    out = tmp_path / "out"
    assert cli.main(["replay", str(cut), "--out", str(out), "--no-progress", "--no-plots"]) == 1
    assert "truncated" in capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert not s["complete"] and s["bags"][0]["error"]
    assert 0 < s["bags"][0]["messages_read"] < s["bags"][0]["messages_expected"]
    assert s["counts"]["used"]["swingarm:used"] > 0


def test_parameter_file_is_the_node_defaults_and_is_checked(tmp_path):
    assert node_params.load_yaml(ROOT / "config" / "estimator.yaml") == node_params.defaults()
    from vertex_suspension.estimation.vehicle_estimator import VehicleSettings
    assert node_params.build(node_params.defaults())[1] == VehicleSettings()
    raw = yaml.safe_load((ROOT / "config" / "estimator.yaml").read_text())
    assert set(raw["/**"]["ros__parameters"]) == {p.name for p in node_params.PARAMETERS}
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    stale_timeout: 0.1\n    watchdog_period: 0.5\n")
    with pytest.raises(ConfigError, match="watchdog_period"):
        node_params.load_yaml(bad)
    bad.write_text("/**:\n  ros__parameters:\n    corners: [fr, xx]\n")
    with pytest.raises(ConfigError, match="xx"):
        node_params.load_yaml(bad)
    ok = tmp_path / "ok.yaml"
    ok.write_text("vertex_suspension:\n  ros__parameters:\n    stale_timeout: 0.5\n")
    assert node_params.load_yaml(ok)["stale_timeout"] == 0.5
