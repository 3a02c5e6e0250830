"""Property-based tests (Hypothesis) of the estimator over message sequences: stamps (zero,
repeated, backwards, far ahead), array lengths, names and values (NaN, inf, 1e300, outside the
travel). Whatever the sequence: the estimator never raises, never flags a non-finite or
implausible output valid, never predicts across more than its horizon for one message (the
bound on its work; the time itself is measured in benchmarks/bench_robustness.py), and gives
every message one outcome.

Each example starts from a short SYNTHETIC recording of the corner model (so the filters are
initialised), then the drawn messages."""
from __future__ import annotations

import inspect
import math
from unittest import mock

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vertex_suspension.estimation import admission as A
from vertex_suspension.estimation import fastukf
from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator
from vertex_suspension.model.dynamics import CornerModel
from vertex_suspension.model.params import load_config
from vertex_suspension.sim.synthetic import SensorModel, record, rest_scenario

NAMES = ["fr", "fl", "rr", "rl"]
T0 = 1_700_000_000 * 10**9
CFG = load_config()
RECS = {c: record(CornerModel(CFG.corner(c)), rest_scenario(CornerModel(CFG.corner(c)), 10.0, duration=1.0),
                  SensorModel(), seed=i) for i, c in enumerate(NAMES)}
PREFIX = 30

values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([1e300, -1e300, 0.0, 0.2, -0.5, 3.0]),
                   st.floats(-0.3, 0.9))
stamp_moves = st.sampled_from(["next", "next", "next", "same", "back", "far back", "far ahead", "zero", "huge",
                               "small ahead"])
names = st.one_of(st.just(NAMES), st.lists(st.sampled_from(NAMES + ["xx", ""]), max_size=6))
message = st.tuples(st.sampled_from(["swingarm", "actuator", "load_cell", "imu"]), stamp_moves, names,
                    st.lists(values, max_size=6), st.one_of(st.none(), st.lists(values, max_size=6)))


def _next_stamp(last: int, move: str) -> int:
    return {"next": last + 10_000_000, "same": last, "back": last - 5_000_000, "far back": last - 3600 * 10**9,
            "far ahead": last + 3600 * 10**9, "zero": 0, "huge": 2**62, "small ahead": last + 700_000_000}[move]


def _start() -> tuple[VehicleEstimator, int]:
    ve = VehicleEstimator(CFG)
    st_ = T0
    for k in range(PREFIX):
        st_ = T0 + k * 10_000_000
        ve.actuator(st_, NAMES, [RECS[c].actuator_d[k] for c in NAMES])
        ve.load_cell("fr", st_, RECS["fr"].load_cell_force[k])
        ve.imu(st_, 0.0, 0.0, 0.0, 1.0)
        ve.swingarm(st_, NAMES, [RECS[c].encoder_theta[k] for c in NAMES])
    return ve, st_


def _check_frames(ve: VehicleEstimator, frames) -> None:
    plaus = {c: A.Plausibility(CFG.corner(c), ve.settings.admission) for c in NAMES}
    for f in frames:
        assert len(f.names) == len(f.values) == len(f.sigmas) == len(f.valid)
        for name, v, ok in zip(f.names, f.values, f.valid):
            if not ok:
                continue
            assert math.isfinite(v), (f.topic, name, v)
            c, q = name.split("/", 1)
            if c in plaus and q in plaus[c].outputs:
                lo, hi = plaus[c].outputs[q]
                assert lo <= v <= hi, (name, v)


def _spans():
    seen = []
    patches = []
    def arg(name: str, param: str) -> int:
        """The position of a kernel's argument, read from its signature (not hard-coded)."""
        fn = getattr(fastukf, name)
        return list(inspect.signature(getattr(fn, "py_func", fn)).parameters).index(param)

    t0_n, t_n = arg("nowcast_corner", "t0"), arg("nowcast_corner", "t")
    dt_s, dt_p = arg("step_corner", "dt"), arg("predict_corner", "dt")
    for name, span in (("nowcast_corner", lambda a: a[t_n] - a[t0_n]), ("step_corner", lambda a: a[dt_s]),
                       ("predict_corner", lambda a: a[dt_p])):
        fn = getattr(fastukf, name)

        def f(*a, fn=fn, span=span):
            seen.append(span(a))
            return fn(*a)
        patches.append(mock.patch.object(fastukf, name, f))
    return seen, patches


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(message, min_size=1, max_size=25))
def test_any_message_sequence(seq):
    ve, last = _start()
    seen, patches = _spans()
    for p in patches:
        p.start()
    try:
        n = {s: ve.ledger.received[s] for s in ("swingarm", "actuator", "load_cell", "imu")}
        for kind, move, nm, a, b in seq:
            stamp = _next_stamp(last, move)
            if move == "next":
                last = stamp
            n[kind] += 1
            if kind == "swingarm":
                frames = ve.swingarm(stamp, list(nm), a, b)
                _check_frames(ve, frames)
            elif kind == "actuator":
                ve.actuator(stamp, list(nm), a, b)
            elif kind == "load_cell":
                ve.load_cell(nm[0] if nm else "fr", stamp, a[0] if a else float("nan"))
            else:
                q = (a + [0.0, 0.0, 0.0, 1.0])[:4]
                ve.imu(stamp, *q)
            assert ve.ledger.unaccounted() == {}
        assert {s: ve.ledger.received[s] for s in n} == n          # every message counted once
        _check_frames(ve, ve.frames(last))
        _check_frames(ve, ve.frames(last + 3600 * 10**9))         # a watchdog far in the future
        horizon = ve.pipelines["fr"].estimator.settings.max_predict
        assert not seen or max(seen) <= horizon + 1e-9
    finally:
        for p in patches:
            p.stop()


@settings(max_examples=15, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(NAMES), st.floats(-2.0, 2.0), st.integers(0, PREFIX - 1)), min_size=1,
                max_size=20))
def test_implausible_angles_never_give_valid_implausible_outputs(bad):
    """Angles drawn anywhere in +-2 rad (mostly outside the travel) replace real samples."""
    ve, last = _start()
    for c, theta, k in bad:
        last += 10_000_000
        ve.actuator(last, NAMES, [RECS[x].actuator_d[k] for x in NAMES])
        th = [RECS[x].encoder_theta[k] for x in NAMES]
        th[NAMES.index(c)] = theta
        _check_frames(ve, ve.swingarm(last, NAMES, th))
    assert ve.ledger.unaccounted() == {}


def test_the_property_checker_catches_an_implausible_valid_value():
    """The checker above is not vacuous: a valid output outside its range fails it."""
    from vertex_suspension.estimation.vehicle_estimator import Frame
    ve = VehicleEstimator(CFG)
    bad = Frame("forces", 1, ["fr/see_force"], [1e6], [1.0], [True])
    with pytest.raises(AssertionError):
        _check_frames(ve, [bad])
    with pytest.raises(AssertionError):
        _check_frames(ve, [Frame("estimates", 1, ["fr/phi"], [np.nan], [1.0], [True])])
