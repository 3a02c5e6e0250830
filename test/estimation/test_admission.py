"""Input admission (SYNTHETIC recordings of the corner model): stamps that would stall the node,
rejected samples that would keep a corner fresh, angles outside the travel, and the ledger that
gives every message one outcome.

The recordings come from the model the estimator runs; what is tested here is the handling of
the inputs, not the accuracy of the estimates."""
from __future__ import annotations

import numpy as np
import pytest

from vertex_suspension.estimation import admission as A
from vertex_suspension.estimation import fastukf
from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.sim.synthetic import SensorModel, record, sweep_scenario

NAMES = ["fr", "fl", "rr", "rl"]
T0 = 1_700_000_000 * 10**9
HOUR = 3600 * 10**9


@pytest.fixture(scope="module")
def recs(config):
    out = {}
    for i, c in enumerate(NAMES):
        m = CornerModel(config.corner(c))
        out[c] = record(m, sweep_scenario(m, cycles=0.5, period=8.0), SensorModel(glitches=False), seed=i)
    return out


def _stamp(recs, k):
    return T0 + int(round(recs["fr"].encoder_t[k] * 1e9))


def _feed(ve, recs, k, theta=None, stamp=None):
    st = _stamp(recs, k) if stamp is None else stamp
    ve.actuator(st, NAMES, [recs[c].actuator_d[k] for c in NAMES], [recs[c].actuator_velocity[k] for c in NAMES])
    ve.load_cell("fr", st, recs["fr"].load_cell_force[k])
    ve.imu(st, 0.0, 0.0, 0.0, 1.0)
    th = {c: recs[c].encoder_theta[k] for c in NAMES}
    th.update(theta or {})
    return ve.swingarm(st, NAMES, [th[c] for c in NAMES])


@pytest.fixture
def spans(monkeypatch):
    """The longest span any compiled prediction of the corner filters integrates [s]."""
    seen = []

    def wrap(name, span):
        fn = getattr(fastukf, name)

        def f(*a):
            seen.append(span(a))
            return fn(*a)
        monkeypatch.setattr(fastukf, name, f)
    wrap("nowcast_corner", lambda a: a[7] - a[6])
    # step_corner(x, P, Wm, Wc, scale_sq, c_redraw, m, gate, freeze_nis, frozen, freeze_idx, z, R, pv, t0, dt, ...)
    wrap("step_corner", lambda a: a[15])
    wrap("predict_corner", lambda a: a[8])
    return seen


def _valid(frames, name):
    for f in frames:
        if name in f.names:
            i = f.names.index(name)
            return f.valid[i], f.values[i]
    raise KeyError(name)


def test_stamp_rules_one_by_one():
    s = A.StampAdmission(A.AdmissionSettings(time_jump=0.5, max_forward_jump=2.0, confirm_forward=3))
    assert s.admit("a", 0) == ("zero stamp", "")
    assert s.admit("a", T0) == (A.ADMITTED, "")
    assert s.admit("a", T0) == ("stamp out of order", "")
    assert s.admit("a", T0 - 10**8) == ("stamp out of order", "")
    assert s.admit("a", T0 - 10**9) == (A.RESET, "time jumped backwards")
    s.clear()
    s.admit("a", T0)
    assert s.admit("b", T0 + HOUR) == ("stamp far ahead", "")        # one stray stamp: rejected
    assert s.admit("b", T0 + 10**7) == (A.ADMITTED, "")              # the stream goes on
    assert s.admit("a", T0 + HOUR) == ("stamp far ahead", "")
    assert s.admit("a", T0 + HOUR + 10**7) == ("stamp far ahead", "")
    assert s.admit("a", T0 + HOUR + 2 * 10**7) == (A.RESET, "time jumped forwards")   # confirmed


@pytest.mark.parametrize("offset", [HOUR, -HOUR, 24 * HOUR, None])
def test_one_far_stamp_costs_no_long_prediction(config, recs, spans, offset):
    """A swingarm message stamped an hour (or a day) off, or with a zero stamp: rejected or a
    reset, no prediction longer than the filter's horizon, and valid estimates again after."""
    ve = VehicleEstimator(config)
    for k in range(100):
        _feed(ve, recs, k)
    stamp = 0 if offset is None else _stamp(recs, 100) + offset
    ve.swingarm(stamp, NAMES, [recs[c].encoder_theta[100] for c in NAMES])
    for k in range(101, 300):
        frames = _feed(ve, recs, k)
    horizon = ve.pipelines["fr"].estimator.settings.max_predict
    assert spans and max(spans) <= horizon + 1e-9
    assert all(_valid(frames, f"{c}/theta")[0] for c in NAMES)
    led = ve.ledger.as_dict()["swingarm"]
    assert led["received"] == 300 and not ve.ledger.unaccounted()
    if offset is None:
        assert led["rejected"] == {"rejected: zero stamp": 1}
    elif offset > 0:
        assert led["rejected"] == {"rejected: stamp far ahead": 1}
    else:
        assert ve.counts["reset:time jumped backwards"] >= 1


def test_garbage_does_not_keep_a_corner_fresh(config, recs):
    """fl's encoder sends only alternating +-1e300 (finite): its outputs turn invalid and its
    status stale; the other corners stay valid."""
    ve = VehicleEstimator(config)
    for k in range(100):
        frames = _feed(ve, recs, k)
    assert _valid(frames, "fl/theta")[0]
    for k in range(100, 160):
        frames = _feed(ve, recs, k, theta={"fl": 1e300 if k % 2 else -1e300})
    assert not any(_valid(frames, f"fl/{q}")[0] for q in ("theta", "see_force", "wheel_load"))
    assert not _valid(frames, "fl/travel_margin_low")[0]
    assert all(_valid(frames, f"{c}/theta")[0] for c in ("fr", "rr", "rl"))
    h = ve.health(_stamp(recs, 159))
    assert h["fl"]["level"] == "ERROR" and "encoder data stale" in h["fl"]["message"]
    assert ve.counts["swingarm:rejected:outside the travel"] == 60


def test_angles_outside_the_travel_are_rejected_and_outputs_stay_in_range(config, recs):
    ve = VehicleEstimator(config)
    lo = config.corner("fl").rover.swingarm_range[0]
    for k in range(200):
        th = {"fl": lo - np.radians(12.0)} if k >= 100 else None
        frames = _feed(ve, recs, k, theta=th)
        for f in frames[:4]:
            for name, v, ok in zip(f.names, f.values, f.valid):
                if ok:
                    assert np.isfinite(v), name
        ok, theta = _valid(frames, "fl/theta")
        if ok:
            assert theta >= lo - np.radians(3.0)
        ok, wl = _valid(frames, "fl/wheel_load")
        if ok:
            assert wl > -0.03 * config.corner("fl").rover.total_mass * 9.81
    assert ve.counts["swingarm:rejected:outside the travel"] == 100
    assert not _valid(frames, "fl/theta")[0]                  # no accepted encoder data: stale


def test_actuator_outside_the_stroke_is_rejected(config, recs):
    ve = VehicleEstimator(config)
    p = config.corner("rr").sea
    for k in range(60):
        st = _stamp(recs, k)
        ve.actuator(st, ["rr"], [p.max_length + 0.05])
    assert ve.counts["actuator:rejected:outside the stroke"] == 60
    assert ve.counts["actuator:used"] == 0


def test_output_outside_its_range_is_invalid(config, recs):
    """Plausibility of the outputs, on the buffers: a value beyond its range (or NaN) makes the
    whole corner invalid."""
    ve = VehicleEstimator(config)
    for k in range(100):
        frames = _feed(ve, recs, k)
    assert all(_valid(frames, f"{c}/see_force")[0] for c in NAMES)
    pl = A.Plausibility(config.corner("fr"), A.AdmissionSettings())
    lo, hi = pl.output_bounds(["see_force", "wheel_load", "theta", "phi"])
    assert hi[0] == pytest.approx(4 * config.corner("fr").sea.actuator_force_rating)
    assert lo[1] < 0 < hi[1] and np.isinf(hi[3])
    assert pl.encoder(np.radians(-30.0), None) == "outside the travel"
    assert pl.encoder(np.radians(10.0), 100.0) == "rate implausible"
    assert pl.encoder(np.radians(10.0), 1.0) == ""


def test_too_many_entries_rejected(config):
    ve = VehicleEstimator(config)
    n = 10_000
    ve.swingarm(T0, ["fr"] * n, [0.1] * n)
    assert ve.counts["swingarm:rejected:too many entries"] == 1
    assert ve.ledger.as_dict()["swingarm"]["rejected"] == {"rejected: malformed arrays": 1}


def test_samples_the_filter_does_not_take_do_not_refresh_staleness(config, recs):
    """Encoder and load-cell samples that reach the corner filter before it can start (no drive
    data yet: ``not ready``) are counted and leave the staleness clock alone; once the filter
    runs, the clock is the stamp of the last sample it took."""
    from vertex_suspension.estimation.pipeline import CornerPipeline

    r = recs["fr"]
    pipe = CornerPipeline(CornerModel(config.corner("fr")))
    pipe.encoder_log = []
    for k in range(30):
        pipe.push_load_cell(r.encoder_t[k], r.load_cell_force[k])
        pipe.push_encoder(r.encoder_t[k], r.encoder_theta[k])
    assert pipe.counts["encoder:rejected:not ready"] > 0 and pipe.counts["encoder:used"] == 0
    assert pipe.accepted_t["encoder"] is None and pipe.accepted_t["load_cell"] is None
    for k in range(30, 200):
        pipe.push_actuator(r.actuator_t[k], r.actuator_d[k])
        pipe.push_load_cell(r.encoder_t[k], r.load_cell_force[k])
        pipe.push_encoder(r.encoder_t[k], r.encoder_theta[k])
    used = [t for t, o in pipe.encoder_log if o == "used"]
    assert used and pipe.accepted_t["encoder"] == used[-1]
    assert pipe.counts["load_cell:used"] > 0 and pipe.accepted_t["load_cell"] is not None
