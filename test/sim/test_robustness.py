"""The robustness matrix harness on a small subset of its cases (SYNTHETIC data).

The truths are made with effects and parameters the nominal filter does not run: this tests
the estimator against data it did not make. The full matrix is the benchmark
(benchmarks/bench_robustness_matrix.py, docs/estimator_robustness.md).
"""
from __future__ import annotations

import math

import pytest

from vertex_suspension.sim import robustness as R

BEFORE = R.Honesty()
AFTER = R.Honesty(consider=True, monitor=True)


@pytest.fixture(scope="module")
def fr_bushing():
    """FR (load cell) with its member 30 % softer than the filter's model, after an impulse."""
    return R.run_case(R.Case("bushing_rate-30%", "impulse", "fr"), (BEFORE, AFTER))


@pytest.fixture(scope="module")
def fr_clean():
    return R.run_case(R.Case("clean", "impulse", "fr"), (BEFORE, AFTER))


def test_the_nominal_filter_is_overconfident_on_a_softer_member(fr_bushing):
    """The case that motivated the consider term: phi and the drive's offset valid and wrong."""
    before, _ = fr_bushing
    assert before.metrics["phi"]["valid"] == 1.0
    assert before.metrics["phi"]["coverage"] < 0.5
    assert before.metrics["actuator_offset"]["coverage"] < 0.5


def test_consider_and_monitor_restore_coverage_or_flag_invalid(fr_bushing):
    _, after = fr_bushing
    for q in ("phi", "actuator_offset"):
        m = after.metrics[q]
        assert m["valid"] == 0.0 or m["coverage"] >= 0.85, (q, m)
    # the load cell's innovations reveal the softer member within 0.5 s of the impulse (2 s)
    assert after.alarms >= 1 and after.first_alarm - 2.0 <= 0.5


def test_forces_are_valid_and_wrong_only_until_the_alarm(fr_bushing):
    """Measured shortfall: between the impulse and the monitor's alarm (0.4 s) the member
    forces are valid with errors beyond 2 sigma, which leaves their coverage at 84 %, below
    the 85 % target; after the alarm they are invalid."""
    _, after = fr_bushing
    for q in ("see_force", "actuator_force"):
        m = after.metrics[q]
        assert m["coverage"] >= 0.80, (q, m)
        assert m["valid"] <= (after.first_alarm + 0.05) / 8.0, (q, m)


def test_clean_truth_raises_no_alarm_and_keeps_every_output_valid(fr_clean):
    before, after = fr_clean
    assert after.alarms == 0 and math.isnan(after.first_alarm)
    for q in R.HEADLINE:
        assert after.metrics[q]["valid"] == 1.0
        assert after.metrics[q]["coverage"] >= before.metrics[q]["coverage"] - 1e-9
        assert after.metrics[q]["rmse"] == pytest.approx(before.metrics[q]["rmse"])   # sigmas only


def test_summary_and_markdown_report_every_case(fr_bushing, fr_clean):
    res = [fr_bushing[0], fr_clean[0]]
    s = R.summary(res)
    assert s["cases"] == 2
    assert s["coverage_min"] < 0.5 <= s["coverage_max"]
    md = R.markdown(res)
    assert md.count("\n") == 3 and "bushing_rate-30%" in md


def test_unknown_truth_and_scenario_are_rejected(config):
    with pytest.raises(ValueError, match="unknown truth"):
        R.truth_model(config, "gremlins", "fr")
    with pytest.raises(ValueError, match="unknown scenario"):
        R.scenario(R.truth_model(config, "clean", "fr")[0], "moonwalk")
