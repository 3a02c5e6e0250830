"""Robustness figures: the worst single message, bursts, cold start, outliers by shape.

``max_message_ms`` / ``message_ms_median``: every message of 60 drawn sequences of the kinds
the property tests draw (stamps zero, repeated, backwards, an hour or a day ahead, 2**62 ns;
arrays of any length; NaN, inf, 1e300, angles outside the travel), each after a 0.3 s
SYNTHETIC prefix, timed one by one through the estimator: the worst one (a maximum, which is
the figure asked for: it bounds the work per message, and on this shared machine it includes
whatever preempted the process), the 99th percentile and the median.

``burst_loss_silent`` (must be 0) / ``burst_dropped_counted``: the live node over rclpy and Fast
DDS, four corners at 1 kHz for 3 s (10x the nominal rate): messages sent minus those received
by the estimator minus those counted dropped (publisher sequence gaps); and the dropped count.

``cold_start_s``: an empty kernel cache, then the set-up's warm-up step
(``python3 -m vertex_suspension.ros.warmup``, its time is ``setup_compile_s``), then from
process start to the first valid output of a replay of ``bags/impulse_00``.
``cold_start_no_setup_s``: the same without the warm-up step (what the issue measured).

``outlier_*``: SYNTHETIC sweeps and impulses of the corner model with glitch shapes the
generator does not make (held values for 0.11 s, runs of 2 and 3 bad samples, small spikes of
0.1-0.2 deg, wrap-around by 2 pi on the encoder; spikes of 0.25 in on the actuator and of 150-300
lbf on the load cell, single or runs of 2-3; ``*_held``: values held for 0.11 s on the actuator and
the load cell, one every 25 samples, bad where more than 3 noise sigma from the uncorrupted report
(the actuator: its resolution / sqrt 12) or the true force (the load cell: its noise), the load
cell's outcome per sample from ``pipe.load_cell_log``): recall over the bad samples whose error exceeds
3 noise sigma, and the share of good samples rejected. The encoder's noise sigma is its
quantisation (LSB / sqrt 12) and a sample's error is taken against what a perfect encoder reads
(the truth before quantisation); good samples are those not corrupted. Encoder samples go through
the pipeline the node and the replay run (``pipeline.run_recording``: the plausibility check, the
streaming glitch filter with the corner filter's veto, the held-value gate (the filter's rate,
the data's own trend or the drive's motion as witnesses from before the value, and the delayed
decision on runs of repeats with the samples after the run, ``held_defer_s`` 0.155 s, off by
default in the node: on here unless ``--no-defer``), the corner filter's innovation gate
with the impulse hypothesis and the consistent gate recovery), each sample's outcome logged; a
sample is counted rejected for any reason, start-up included, and only where it never reached
the filter (a held-back run is used or rejected once it is judged);
``outlier_encoder_held_counts_*``: the held-value gate's counts, by how the values were found.
Recall is counted over the corrupted samples whose error exceeds 3 noise sigma only (a held
sample still within a count of the truth is neither recalled nor missed, nor counted as good).
``outlier_false_rejection_encoder_good_clean_*``: the
same on the clean recording, what the filter rejects with no corruption at all;
``outlier_encoder_good_lost_by_reason_*``: the good samples lost, by the reason logged and, on the
impulses, by phase. The actuator goes through its causal gate; the load cell through the corner
filter's innovation gate in the pipeline (counts: the rejections of the run with spikes less those
of the clean run, so an approximation; its false rejections are the clean run's). The data come
from the model the estimator runs: this shows the handling of the shapes, not accuracy on a real rover.

    python benchmarks/bench_robustness.py              # all figures, JSON
    python benchmarks/bench_robustness.py --outliers   # the outlier figures only
    python benchmarks/bench_robustness.py --outliers --seed 9   # the glitches drawn from another seed (5 by default)
    python benchmarks/bench_robustness.py --outliers --no-defer # the delayed decision on runs of repeats off
"""
from __future__ import annotations

import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

NAMES = ["fr", "fl", "rr", "rl"]
_CACHE: dict = {}


# -- the worst message ----------------------------------------------------------------------------
def _messages():
    if "msg" in _CACHE:
        return _CACHE["msg"]
    from vertex_suspension.estimation.vehicle_estimator import VehicleEstimator
    from vertex_suspension.model.dynamics import CornerModel
    from vertex_suspension.model.params import load_config
    from vertex_suspension.ros.warmup import warm_up
    from vertex_suspension.sim.synthetic import SensorModel, record, sweep_scenario

    warm_up()
    cfg = load_config()
    recs = {c: record(CornerModel(cfg.corner(c)), sweep_scenario(CornerModel(cfg.corner(c)), cycles=0.5, period=4.0),
                      SensorModel(), seed=i) for i, c in enumerate(NAMES)}
    rng = np.random.default_rng(11)
    moves = ["next"] * 4 + ["same", "back", "far back", "far ahead", "day ahead", "zero", "huge", "small ahead"]
    specials = [1e300, -1e300, float("nan"), float("inf"), -float("inf"), 0.0, 3.0, -0.5]
    times = []
    T0 = 1_700_000_000 * 10**9
    for seq in range(60):
        ve = VehicleEstimator(cfg)
        last = T0
        for k in range(30):
            last = T0 + k * 10_000_000
            ve.actuator(last, NAMES, [recs[c].actuator_d[k] for c in NAMES])
            ve.load_cell("fr", last, recs["fr"].load_cell_force[k])
            ve.swingarm(last, NAMES, [recs[c].encoder_theta[k] for c in NAMES])
        k = 30
        for _ in range(25):
            move = moves[rng.integers(len(moves))]
            stamp = {"next": last + 10_000_000, "same": last, "back": last - 5_000_000,
                     "far back": last - 3600 * 10**9, "far ahead": last + 3600 * 10**9,
                     "day ahead": last + 86400 * 10**9, "zero": 0, "huge": 2**62,
                     "small ahead": last + 700_000_000}[move]
            if move == "next":
                last = stamp
                k += 1
            n = int(rng.integers(0, 7)) if rng.random() < 0.3 else 4
            names = NAMES[:n] if n <= 4 else NAMES + ["xx"] * (n - 4)
            vals = [float(recs[c].encoder_theta[min(k, 299)]) for c in NAMES][:n] + [0.1] * max(0, n - 4)
            if rng.random() < 0.4:
                vals = [specials[rng.integers(len(specials))] if rng.random() < 0.5 else v for v in vals]
            kind = rng.integers(3)
            t0 = time.perf_counter()
            if kind == 0:
                ve.swingarm(stamp, names, vals)
            elif kind == 1:
                ve.actuator(stamp, names, [recs[c].actuator_d[min(k, 299)] for c in NAMES][:len(names)])
            else:
                ve.load_cell("fr", stamp, vals[0] if vals else float("nan"))
            times.append((time.perf_counter() - t0) * 1e3)
    _CACHE["msg"] = times
    return times


# -- bursts over rclpy -------------------------------------------------------------------------------
def _burst():
    if "burst" in _CACHE:
        return _CACHE["burst"]
    env = dict(os.environ, ROS_DOMAIN_ID=str(150 + os.getpid() % 40), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "burst.json"
        node = subprocess.Popen([sys.executable, "-m", "vertex_suspension.ros.node", "--ros-args", "--params-file",
                                 str(ROOT / "config" / "estimator.yaml"), "-p", "diagnostics_period:=0.2"],
                                env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            subprocess.run([sys.executable, str(ROOT / "test" / "ros" / "ros_peer.py"), "burst", str(out),
                            "--seconds", "3", "--rate", "1000"], env=env, timeout=300, check=True)
        finally:
            node.terminate()
            node.wait(timeout=30)
        d = json.loads(out.read_text())
    v = d["vehicle"]
    silent = dropped = 0
    for stream in ("swingarm", "actuator"):
        rec = int(v.get(f"messages {stream} received", 0))
        drop = sum(int(x) for k, x in v.items() if k.startswith(f"messages {stream} dropped: "))
        silent += d["sent"][stream] - rec - drop
        dropped += drop
    _CACHE["burst"] = (silent, dropped)
    return _CACHE["burst"]


# -- cold start ---------------------------------------------------------------------------------------
_FIRST_VALID = r"""
import sys, time
from vertex_suspension.ros import replay
t0 = float(sys.argv[1])
seen = []
def sink(frames):
    if not seen and frames[0].valid and all(frames[0].valid):
        seen.append(time.time())
        print(seen[0] - t0, flush=True)
        raise SystemExit(0)
orig = replay.frame_sink
replay.frame_sink = lambda outputs, keep: (lambda frames: (orig(outputs, keep)(frames), sink(frames)))
replay.run_replay([sys.argv[2]], progress=False)
"""


def _cold(setup: bool) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=str(ROOT))
        t_setup = 0.0
        if setup:
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "vertex_suspension.ros.warmup"], env=env, check=True,
                           stdout=subprocess.DEVNULL)
            t_setup = time.perf_counter() - t
        t0 = time.time()
        r = subprocess.run([sys.executable, "-c", _FIRST_VALID, str(t0), str(ROOT / "bags" / "impulse_00")],
                           env=env, capture_output=True, text=True, timeout=900)
        return float(r.stdout.strip().splitlines()[-1]), t_setup


def _cold_start():
    if "cold" not in _CACHE:
        _CACHE["cold"] = _cold(True)
    return _CACHE["cold"]


# -- outliers by shape ------------------------------------------------------------------------------
SHAPES = ("held", "run2", "run3", "small", "wrap")


def _corrupt_encoder(th: np.ndarray, ref: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """Place the encoder's glitch shapes in ``th`` (in place), one every 25 samples from the 20th,
    drawn from ``rng``; ``ref`` is what a perfect encoder reads. Returns the mask of the samples
    whose error exceeds 3 noise sigma and the shape of each sample ("" where not corrupted)."""
    from vertex_suspension.estimation.glitch import ENCODER_LSB

    sig_enc = ENCODER_LSB / math.sqrt(12.0)
    n = th.size
    bad = np.zeros(n, bool)
    shape = np.array([""] * n, object)
    k = 20
    while k < n - 30:
        s = SHAPES[rng.integers(len(SHAPES))]
        if s == "held":
            idx = np.arange(k, k + 11)
            th[idx] = th[k - 1]
        elif s in ("run2", "run3"):
            idx = np.arange(k, k + (2 if s == "run2" else 3))
            th[idx] += rng.choice([-1, 1]) * np.radians(rng.uniform(0.25, 2.0))
        elif s == "small":
            idx = np.array([k])
            th[idx] += rng.choice([-1, 1]) * np.radians(rng.uniform(0.1, 0.2))
        else:
            idx = np.array([k])
            th[idx] += rng.choice([-1, 1]) * 2.0 * math.pi
        th[idx] = np.round(th[idx] / ENCODER_LSB) * ENCODER_LSB
        err = np.abs(th[idx] - ref[idx])
        bad[idx] = err > 3.0 * sig_enc
        shape[idx] = s
        k += 25
    return bad, shape


def _scenarios(m):
    from vertex_suspension.sim.synthetic import impulse_scenario, sweep_scenario

    return {"sweep": [sweep_scenario(m, cycles=1.0, period=30.0)],
            "impulse": [impulse_scenario(m, theta_deg=th, magnitude=mag, duration=0.12, t0=1.0, t_end=6.0)
                        for th, mag in ((5.0, 5000.0), (15.0, 6000.0), (25.0, 4000.0))]}


def _outliers(seed: int = 5, defer: bool = True):
    if "out" in _CACHE:
        return _CACHE["out"]
    from vertex_suspension.estimation import admission as A
    from dataclasses import replace as _replace

    from vertex_suspension.estimation.glitch import make_channel_guard
    from vertex_suspension.estimation.pipeline import HELD_DEFER_S, PipelineSettings, encoder_rejected
    from vertex_suspension.estimation.pipeline import run_recording as _run
    from vertex_suspension.model import units as u
    from vertex_suspension.model.dynamics import CornerModel
    from vertex_suspension.model.params import load_config
    from vertex_suspension.sim.synthetic import SensorModel, record

    # the delayed decision on runs of repeats on (off by default in the node and the replay)
    st = _replace(PipelineSettings(), held_defer_s=0.0 if defer is False else HELD_DEFER_S)

    def run_recording(m_, rec, **kw):
        return _run(m_, rec, st, **kw)

    cfg = load_config()
    m = CornerModel(cfg.corner("fr"))
    plaus = A.Plausibility(cfg.corner("fr"), A.AdmissionSettings())
    scen = _scenarios(m)
    rng = np.random.default_rng(seed)
    res: dict = {}
    for cond, scs in scen.items():
        tally: dict = {}
        lost: dict = {}
        found: dict = {}
        for i, sc in enumerate(scs):
            sm = SensorModel(glitches=False)
            r = record(m, sc, sm, seed=i)
            t, th = r.encoder_t, r.encoder_theta.copy()
            n = t.size
            # a sample's error is against what a perfect encoder reads at that time (the truth,
            # before quantisation): the noise sigma is the quantisation's, about that
            assert np.array_equal(t, r.truth["t"])
            ref = (1.0 + sm.encoder_scale) * r.truth["theta"] + sm.encoder_offset
            bad, shape = _corrupt_encoder(th, ref, rng)
            # the encoder: through the pipeline the node and the replay run (plausibility, glitch
            # filter, held-value gate, the corner filter's innovation gate), sample by sample
            _, pipe = run_recording(m, _replace(r, encoder_theta=th), plausibility=plaus, log=True)
            flagged = encoder_rejected(pipe, t)
            # how the held values were found (a sample is counted rejected only where it never
            # reached the filter: the delayed decision holds a run back until it is judged)
            for kk, v in pipe.counts.items():
                if kk.startswith("encoder:held value"):
                    found[kk[len("encoder:"):]] = found.get(kk[len("encoder:"):], 0) + v
            _, pipe0 = run_recording(m, r, plausibility=plaus, log=True)
            a, b = tally.get("encoder_good_clean", (0, 0))
            tally["encoder_good_clean"] = (a + int(encoder_rejected(pipe0, t).sum()), b + n)
            corrupted = shape != ""
            for s in SHAPES:
                sel = bad & (shape == s)
                a, b = tally.get(s, (0, 0))
                tally[s] = (a + int(flagged[sel].sum()), b + int(sel.sum()))
            a, b = tally.get("encoder_good", (0, 0))
            tally["encoder_good"] = (a + int(flagged[~corrupted].sum()), b + int((~corrupted).sum()))
            # where the good samples lost are: the reason logged, and the phase of an impulse
            # (before its onset, from the onset to 0.1 s after the torque ends, after)
            outcome = dict(pipe.encoder_log)
            p0 = sc.params.get("t0")
            p1 = None if p0 is None else p0 + sc.params["duration"] + 0.1
            for tt in t[flagged & ~corrupted]:
                phase = "" if p0 is None else (" before onset" if tt < p0 else " onset" if tt <= p1 else " after")
                lost[f"{outcome.get(float(tt), 'never ruled on')}{phase}"] = lost.get(
                    f"{outcome.get(float(tt), 'never ruled on')}{phase}", 0) + 1
            # actuator and load cell: spikes, single and runs of 2-3
            for ch, x, size in (("actuator", r.actuator_d.copy(), 0.25 * u.IN),):
                if x is None:
                    continue
                tt = r.actuator_t if ch == "actuator" else r.load_cell_t
                nb = np.zeros(x.size, bool)
                k = 15
                while k < x.size - 20:
                    ln = int(rng.integers(1, 4))
                    x[k:k + ln] += rng.choice([-1, 1]) * size * rng.uniform(0.5, 1.0)
                    nb[k:k + ln] = True
                    k += 11
                g = make_channel_guard(ch)
                rej = np.array([not g.accept(float(a_), float(b_)) for a_, b_ in zip(tt, x)])
                a, b = tally.get(f"{ch}_bad", (0, 0))
                tally[f"{ch}_bad"] = (a + int(rej[nb].sum()), b + int(nb.sum()))
                a, b = tally.get(f"{ch}_good", (0, 0))
                tally[f"{ch}_good"] = (a + int(rej[~nb].sum()), b + int((~nb).sum()))
            # load cell: its outliers are the filter's innovation gate's, so through the pipeline:
            # the rejections of a run with spikes, less those of the same run without them
            if r.load_cell_force is not None:
                x = r.load_cell_force.copy()
                nb = np.zeros(x.size, bool)
                k = 15
                while k < x.size - 20:
                    ln = int(rng.integers(1, 4))
                    x[k:k + ln] += rng.choice([-1, 1]) * 300.0 * u.LBF * rng.uniform(0.5, 1.0)
                    nb[k:k + ln] = True
                    k += 11
                rej = []
                for force in (r.load_cell_force, x):
                    _, pipe = run_recording(m, _replace(r, load_cell_force=force))
                    rej.append(sum(v for kk, v in pipe.counts.items() if kk.startswith("load_cell:rejected")))
                a, b = tally.get("load_cell_bad", (0, 0))
                tally["load_cell_bad"] = (a + max(rej[1] - rej[0], 0), b + int(nb.sum()))
                a, b = tally.get("load_cell_good", (0, 0))
                tally["load_cell_good"] = (a + rej[0], b + int(x.size))
            # held values on the actuator and the load cell: 0.11 s (11 samples) repeating the sample
            # before, one every 25 samples (fixed places: the draws above are kept); a sample is bad
            # when it is more than 3 noise sigma from what the sensor reads uncorrupted (the
            # actuator: the clean recorded length, sigma its resolution / sqrt 12; the load cell: the
            # true SEE force, sigma its noise)
            sm0 = SensorModel()
            x = r.actuator_d.copy()
            for k in range(17, x.size - 30, 25):
                x[k:k + 11] = x[k - 1]
            nb = np.abs(x - r.actuator_d) > 3.0 * sm0.actuator_resolution / math.sqrt(12.0)
            held = x != r.actuator_d
            g = make_channel_guard("actuator")
            rej = np.array([not g.accept(float(a_), float(b_)) for a_, b_ in zip(r.actuator_t, x)])
            a, b = tally.get("actuator_held", (0, 0))
            tally["actuator_held"] = (a + int(rej[nb].sum()), b + int(nb.sum()))
            a, b = tally.get("actuator_good_with_held", (0, 0))
            tally["actuator_good_with_held"] = (a + int(rej[~held].sum()), b + int((~held).sum()))
            if r.load_cell_force is not None:
                x = r.load_cell_force.copy()
                for k in range(17, x.size - 30, 25):
                    x[k:k + 11] = x[k - 1]
                truth = np.interp(r.load_cell_t, r.truth["t"], r.truth["see_force"])
                nb = np.abs(x - truth) > 3.0 * sm0.load_cell_noise
                held = x != r.load_cell_force
                _, pipe = run_recording(m, _replace(r, load_cell_force=x), log=True)
                used = {tt for tt, o in pipe.load_cell_log if o == "used"}
                rej = np.array([float(tt) not in used for tt in r.load_cell_t])
                a, b = tally.get("load_cell_held", (0, 0))
                tally["load_cell_held"] = (a + int(rej[nb].sum()), b + int(nb.sum()))
                a, b = tally.get("load_cell_good_with_held", (0, 0))
                tally["load_cell_good_with_held"] = (a + int(rej[~held].sum()), b + int((~held).sum()))
        for key, (a, b) in tally.items():
            res[f"outlier_{'false_rejection' if '_good' in key else 'recall'}_{key}_{cond}"] = \
                round(a / b, 4) if b else None
        res[f"outlier_encoder_good_lost_by_reason_{cond}"] = dict(sorted(lost.items()))
        res[f"outlier_encoder_held_counts_{cond}"] = dict(sorted(found.items()))
    _CACHE["out"] = res
    return res


BENCHMARKS = {
    "max_message_ms": lambda: max(_messages()),
    "message_ms_median": lambda: statistics.median(_messages()),
    "message_ms_p99": lambda: float(np.percentile(_messages(), 99)),
    "burst_loss_silent": lambda: _burst()[0],
    "burst_dropped_counted": lambda: _burst()[1],
    "cold_start_s": lambda: _cold_start()[0],
    "setup_compile_s": lambda: _cold_start()[1],
}


def main() -> int:
    seed = int(sys.argv[sys.argv.index("--seed") + 1]) if "--seed" in sys.argv else 5
    if "--outliers" in sys.argv:
        print(json.dumps(_outliers(seed, "--no-defer" not in sys.argv), indent=2))
        return 0
    out = {k: f() for k, f in BENCHMARKS.items()}
    out.update(_outliers(seed))
    if "--no-setup" in sys.argv:
        out["cold_start_no_setup_s"] = _cold(False)[0]
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
