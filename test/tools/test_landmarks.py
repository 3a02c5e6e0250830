"""The default configuration reproduces the model-side landmarks; the CLI reports them."""
from __future__ import annotations

import json

import pytest

from vertex_suspension.tools.landmarks import compute as landmarks
from vertex_suspension.cli import main

KEYS = {"travel_deg", "crossover_deg", "go_crossover_deflection_in", "see_zero_force_deg",
        "go_rate_below_lbf_per_in", "go_rate_above_lbf_per_in", "go_min_deflection_in",
        "go_max_deflection_in", "actuator_force_at_35_90_deg_lbf", "see_force_range_lbf",
        "moment_margin_min_in_lbf", "stable"}


@pytest.fixture(scope="module")
def values(fr):
    return landmarks.compute(fr)


def test_every_published_landmark_is_reproduced(values):
    failing = [r for r in landmarks.table(values) if r.id.startswith("L") and not r.ok]
    assert not failing, failing


def test_landmark_values(values):
    assert values["travel_deg"] == [-13.8, 45.0]
    assert abs(values["crossover_deg"] - 27.29) <= 0.5
    assert abs(values["see_zero_force_deg"] - 9.23) <= 0.5
    assert abs(values["actuator_force_at_35_90_deg_lbf"] - 2000.0) <= 200.0
    lo, hi = values["see_force_range_lbf"]
    assert abs(lo + 337.81) <= 0.25 * 337.81 and abs(hi - 935.78) <= 0.25 * 935.78
    assert 0.0 < values["go_min_deflection_in"] < values["go_max_deflection_in"] < 14.0


def test_cli_json(capsys):
    assert main(["landmarks", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert KEYS <= set(out)
    assert isinstance(out["stable"], bool)


def test_cli_bad_config_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("Rover: {}\n")
    assert main(["landmarks", "--config", str(bad)]) == 2
    assert "configuration error" in capsys.readouterr().err


def test_lunar_config_runs(tmp_path, capsys):
    from vertex_suspension.model.params import default_config_path
    text = default_config_path().read_text().replace("planet_g: 1.0 ", "planet_g: 0.1654 ")
    cfg = tmp_path / "moon.yaml"
    cfg.write_text(text)
    assert main(["landmarks", "--json", "--config", str(cfg)]) == 0
    out = json.loads(capsys.readouterr().out)
    # the GO spring now out-pulls the weight everywhere: the SEE is in tension over the travel
    assert out["planet_g"] == 0.1654 and out["see_zero_force_deg"] is None
    assert out["see_force_range_lbf"][0] > 0
