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
    # (in the frames a few impulse nowcasts leave the physical range and are flagged implausible;
    # the nowcast's wider sigma covers phi 67 % of the time, still below the band's 85 %)
    assert before.metrics["phi"]["valid"] >= 0.99
    assert before.metrics["phi"]["coverage"] < 0.8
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
        # the frames flag a few impulse nowcasts beyond the physical range, as "before" does
        assert after.metrics[q]["valid"] == before.metrics[q]["valid"] >= 0.99
        assert after.metrics[q]["coverage"] >= before.metrics[q]["coverage"] - 1e-9
        assert after.metrics[q]["rmse"] == pytest.approx(before.metrics[q]["rmse"])   # sigmas only


def test_summary_and_markdown_report_every_case(fr_bushing, fr_clean):
    res = [fr_bushing[0], fr_clean[0]]
    s = R.summary(res, R.QUANTITIES)        # the offset of the softer member is the worst
    assert s["cases"] == 2
    assert s["coverage_min"] < 0.5 <= s["coverage_max"]
    md = R.markdown(res)
    assert md.count("\n") == 3 and "bushing_rate-30%" in md


def test_unknown_truth_and_scenario_are_rejected(config):
    with pytest.raises(ValueError, match="unknown truth"):
        R.truth_model(config, "gremlins", "fr")
    with pytest.raises(ValueError, match="unknown scenario"):
        R.scenario(R.truth_model(config, "clean", "fr")[0], "moonwalk")


def test_terrain_scenarios_add_a_torque_drawn_from_the_seed(config):
    """The monitor's clean data: the filter's own model, with a wheel torque it does not run."""
    model, _ = R.truth_model(config, "clean", "fl")
    plain = R.scenario(model, "sweep")
    a, b, c = (R.scenario(model, "sweep_terrain", s) for s in (1, 1, 2))
    ts = [0.5 + 0.37 * k for k in range(70)]
    ta = [a.inputs.wheel_torque(t) for t in ts]
    assert ta == [b.inputs.wheel_torque(t) for t in ts]                 # deterministic in the seed
    assert ta != [c.inputs.wheel_torque(t) for t in ts]
    assert max(abs(x) for x in ta) > 50.0                               # a real torque, N m
    assert all(plain.inputs.wheel_torque(t) == 0.0 for t in ts)
    assert a.inputs.actuator(3.0) == plain.inputs.actuator(3.0) and a.duration == plain.duration
    imp = R.scenario(model, "impulse_terrain", 1)
    base = R.scenario(model, "impulse")
    assert imp.inputs.wheel_torque(2.05) != base.inputs.wheel_torque(2.05)
    assert R.DURATION["impulse_terrain"] == imp.duration


def test_cached_recording_is_the_recording(tmp_path):
    case = R.Case("clean", "impulse", "fl", seed=3)
    fresh = R.recording(case)
    first = R.recording(case, cache=str(tmp_path))
    again = R.recording(case, cache=str(tmp_path))
    assert list(tmp_path.iterdir()) and all(p.suffix == ".pkl" for p in tmp_path.iterdir())
    for rec in (first, again):
        assert (rec.encoder_theta == fresh.encoder_theta).all()
        assert (rec.actuator_d == fresh.actuator_d).all()
        assert (rec.truth["phi"] == fresh.truth["phi"]).all()


def test_monitor_raises_no_alarm_on_a_terrain_torque_it_does_not_model():
    """SYNTHETIC clean model plus terrain bumps and drift the filter does not run, on the
    load-cell corner (both streams tested): no model gap, no ERROR."""
    r = R.run_case(R.Case("clean", "sweep_terrain", "fr", seed=2), R.Honesty(monitor=True))
    assert r.alarms == 0 and math.isnan(r.first_alarm)
    assert all(r.metrics[q]["valid"] == 1.0 for q in R.HEADLINE)


def test_the_oracle_bound_needs_a_model_a_filter_can_run():
    for truth in ("clean", "friction", "stiction", "actuator_lag+50%"):
        with pytest.raises(ValueError, match="no filter model"):
            R.oracle_log_lr(R.Case(truth, "impulse", "fl"))


# -- the truth of the SEA-side effects, and the pin's lost motion ---------------------------------
_RECORDINGS: dict = {}


def _recording(case: R.Case):
    """One simulation per case in this module (an injected effect takes tens of seconds)."""
    if case not in _RECORDINGS:
        _RECORDINGS[case] = R.recording(case)
    return _RECORDINGS[case]


def _virtual_work_ratio(case: R.Case, truth: dict):
    """(actuator force x dd/dtheta) / (member force x delta_theta) at rest (the first 1.5 s, no
    damping): -1 for a massless lever in balance."""
    import numpy as np

    from vertex_suspension.model.params import load_config
    m, _ = R.truth_model(load_config(), case.truth, case.corner)
    k = m.snapshot(truth["theta"], truth["theta_dot"], truth["d"], np.gradient(truth["d"], truth["t"]))
    rest = (truth["t"] < 1.5) & (np.abs(truth["see_force"]) > 1.0)
    return np.median(truth["actuator_force"][rest] * k.act_dtheta[rest]
                     / (truth["see_force"][rest] * k.delta_theta[rest]))


@pytest.mark.parametrize("truth", ["clean", "compliance", "backlash"])
def test_the_physical_truth_keeps_the_lever_in_balance(truth):
    """The truth's actuator force is the lever's: its virtual work balances the member's (the
    truth's own member force, made by the injected element). The raw truth read the actuator
    force from the nominal elements, which breaks the balance for the SEA-side effects
    (measured: -1.55 for the progressive bushing, -4.3 for the pin gap)."""
    case = R.Case(truth, "impulse", "fr")
    rec = _recording(case)
    phys = R.physical_truth(case, rec)
    assert _virtual_work_ratio(case, phys) == pytest.approx(-1.0, abs=0.01)   # backlash: the nominal pose's arms
    if truth == "clean":
        assert all((phys[q] == rec.truth[q]).all() for q in rec.truth)
    else:
        assert abs(_virtual_work_ratio(case, rec.truth) + 1.0) > 0.3


def test_the_pin_gap_truth_has_no_actuator_force_while_the_lever_floats():
    import numpy as np
    case = R.Case("backlash", "impulse", "fr")
    phys = R.physical_truth(case, _recording(case))
    slack = phys["see_force"] == 0.0
    assert 0.01 < slack.mean() < 0.5
    assert (phys["actuator_force"][slack] == 0.0).all()
    assert (np.abs(phys["actuator_force"][~slack]) > 0.0).all()


@pytest.fixture(scope="module")
def fl_backlash_sweep():
    """FL (no load cell), a pin gap of 2 mm in the truth, a 30 s sweep (slow: the reference
    integrator)."""
    gap = R.Honesty(monitor=True, pin_gap=0.002)
    return R.run_case(R.Case("backlash", "sweep", "fl"), (BEFORE, gap))


@pytest.mark.slow
def test_a_pin_gap_leaves_the_nominal_filter_valid_and_wrong_after_a_reversal(fl_backlash_sweep):
    """FL sees nothing of the gap (no load cell), and after the member force changes sign at
    7 s the pin bears on the slot's other end: the offset is off by the gap."""
    before, _ = fl_backlash_sweep
    for q in ("phi", "see_force", "actuator_force"):
        assert before.metrics[q]["valid"] == 1.0 and before.metrics[q]["coverage"] < 0.5, q


@pytest.mark.slow
def test_the_offset_opened_at_member_force_reversals_covers_the_gap(fl_backlash_sweep):
    _, gap = fl_backlash_sweep
    for q in R.HEADLINE:
        m = gap.metrics[q]
        assert m["valid"] == 1.0 and m["coverage"] >= 0.85, (q, m)
