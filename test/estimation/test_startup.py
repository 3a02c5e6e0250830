"""Start-up of the estimator (SYNTHETIC data): the rest prior, applied only while the data say
the corner is at rest, and the offset's quantisation floor.

The bundled bags are made by the model the filter runs (self-consistency only); the rest
detector is also checked against a corner moved by a torque the filter does not know."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vertex_suspension.estimation.corner import offset_quantisation_sigma
from vertex_suspension.estimation.glitch import ENCODER_LSB
from vertex_suspension.estimation.pipeline import PipelineSettings, run_recording
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.model.params import CORNER_NAMES
from vertex_suspension.ros import node_params
from vertex_suspension.ros.replay import run_replay
from vertex_suspension.sim.consistency import terrain_torque
from vertex_suspension.sim.synthetic import SensorModel, impulse_scenario, record

BAGS = Path(__file__).resolve().parents[2] / "bags"


@pytest.fixture(scope="module")
def replays():
    # impulse_02: the bag where the load-cell corner's offset was 0 % within 2 sigma
    return {b: run_replay([str(BAGS / b)], node_params.defaults(), progress=False)
            for b in ("impulse_00", "impulse_02")}


def _first_valid_s(res, corner: str) -> tuple[float, int]:
    st, _, _, ok = res.outputs["margins"].column(f"{corner}/actuator_margin")
    t = (st - st[0]) * 1e-9
    stay = np.array([ok[i:i + 100].all() for i in range(ok.size)])
    assert stay.any(), corner
    i = int(np.argmax(stay))
    return float(t[i]), i


def test_margins_are_valid_within_1_s_of_the_first_messages_with_coverage_kept(replays):
    for bag, res in replays.items():
        for c in CORNER_NAMES:
            t0, i0 = _first_valid_s(res, c)
            assert t0 <= 1.0, (bag, c, t0)
            fs, fv, fsg, _ = res.outputs["forces"].column(f"{c}/actuator_force")
            ts, tv, _, _ = res.truth["forces"].column(f"{c}/actuator_force")
            sel = slice(i0, i0 + 100)
            cov = float(np.mean(np.abs(fv[sel] - np.interp(fs[sel], ts, tv)) <= 2.0 * fsg[sel]))
            assert 0.85 <= cov, (bag, c, cov)


def test_load_cell_corner_offset_covered_in_the_last_second(replays):
    for bag, res in replays.items():
        os_, ov, osg, _ = res.outputs["estimates"].column("fr/actuator_offset")
        ts, tv, _, _ = res.truth["estimates"].column("fr/actuator_offset")
        last = os_ >= os_[-1] - 10**9
        err = ov[last] - np.interp(os_[last], ts, tv)
        assert np.mean(np.abs(err) <= 2.0 * osg[last]) >= 0.85, bag
        # not needlessly wide either: the error is a sizeable part of sigma
        assert np.median(osg[last] / np.abs(err)) <= 5.0, bag


def test_the_offset_floor_is_the_rest_angles_quantisation_through_the_kinematics(fr):
    m = CornerModel(fr)
    th, floor = offset_quantisation_sigma(m)
    lo, hi = fr.rover.swingarm_range
    assert th[0] == lo and th[-1] == hi and np.all(floor > 0.0)
    x = float(np.radians(20.0))
    h = 1e-5
    dd = (m.geometry.actuator_length(x + h, 0.0)[0] - m.geometry.actuator_length(x - h, 0.0)[0]) / (2 * h)
    assert np.interp(x, th, floor) == pytest.approx(abs(float(dd)) * ENCODER_LSB / np.sqrt(12.0), rel=1e-3)


def _counts(model, disturbance=None, seed=3, rest_prior_s=1.0):
    sc = impulse_scenario(model, theta_deg=15.0, magnitude=0.0, duration=0.1, t0=2.0, t_end=3.0,
                          disturbance=disturbance)
    rec = record(model, sc, SensorModel(), seed=seed)
    est, pipe = run_recording(model, rec, PipelineSettings(rest_prior_s=rest_prior_s))
    return est, rec, pipe.counts


def test_rest_prior_applies_at_rest_only_and_learns_the_offset_fast(fl):
    m = CornerModel(fl)
    est, rec, counts = _counts(m)
    assert counts["encoder:rest prior applied"] > 30
    # the offset is learned within the first second: its sigma well below the 0.25 in prior
    e = next(e for e in est if e.t >= rec.encoder_t[0] + 1.0)
    assert e.sigmas["actuator_offset"] < 0.05 * 0.0254
    err = e.values["actuator_offset"] - np.interp(e.t, rec.truth["t"], rec.truth["actuator_offset"])
    assert abs(err) <= 2.0 * e.sigmas["actuator_offset"]
    # off: no pseudo-measurement
    _, _, off = _counts(m, rest_prior_s=0.0)
    assert off["encoder:rest prior applied"] == 0


def test_rest_prior_not_applied_while_a_torque_moves_the_arm(fl):
    """A wheel torque the filter does not run (terrain bumps on a drift, 3x its usual size) moves
    the arm by more than a count in the window: the data do not say rest, no prior."""
    m = CornerModel(fl)
    rng = np.random.default_rng([5, 1])
    dist = 3.0 * terrain_torque(rng, 302, rate=4.0)
    _, rec, counts = _counts(m, dist)
    moved = np.ptp(rec.truth["theta"][:100]) / ENCODER_LSB
    assert moved > 3.0, moved
    assert counts["encoder:rest prior applied"] <= 10, counts
