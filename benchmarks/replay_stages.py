"""Where a replay's time goes: a per-stage timer of ``vertex-suspension replay`` (no output files).

    python benchmarks/replay_stages.py [BAG] [--cpu]

Not a benchmark (``run.py`` collects ``bench_*.py`` only): a profile that says which stage to
cut. It wraps the replay's stages (bag reading, decoding, each input callback, the corner
pipeline's steps, the frames, the result series) with timers, replays BAG once to load the
compiled kernels and once timed, and prints each stage's total, its share of the timed loop,
its cost per call and per output frame set (one per swingarm message). Stages nest (the frames
inside the swingarm callback, the nowcast inside the frames), so shares do not add up to 100 %.
``--cpu``: process CPU time instead of wall time (less sensitive to other jobs on a shared
machine; each timer then costs a system call, so the totals are a little higher). Default BAG:
``bags/sweep`` (SYNTHETIC, the 300 s four-corner sweep of ``replay_realtime_factor``).
"""
from __future__ import annotations

import argparse
import functools
import sys
import time
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("bag", nargs="?", default=str(HERE.parent / "bags" / "sweep"))
    ap.add_argument("--cpu", action="store_true", help="process CPU time instead of wall time")
    args = ap.parse_args(argv)

    from vertex_suspension.estimation import corner as C
    from vertex_suspension.estimation import glitch as G
    from vertex_suspension.estimation import pipeline as P
    from vertex_suspension.estimation import vehicle_estimator as VE
    from vertex_suspension.ros import bags, replay
    from vertex_suspension.ros import messages as M

    clock = time.process_time if args.cpu else time.perf_counter
    total: dict[str, float] = defaultdict(float)
    calls: dict[str, int] = defaultdict(int)

    def timed(key, fn):
        @functools.wraps(fn)
        def w(*a, **k):
            t0 = clock()
            try:
                return fn(*a, **k)
            finally:
                total[key] += clock() - t0
                calls[key] += 1
        return w

    def wrap(owner, name, key):
        setattr(owner, name, timed(key, getattr(owner, name)))

    read = bags.read_messages

    def read_messages(*a, **k):
        it = iter(read(*a, **k))
        while True:
            t0 = clock()
            try:
                m = next(it)
            except StopIteration:
                total["bag reading (MCAP chunks)"] += clock() - t0
                return
            total["bag reading (MCAP chunks)"] += clock() - t0
            calls["bag reading (MCAP chunks)"] += 1
            yield m

    bags.read_messages = read_messages
    bags.BagMessage.decoded = property(timed("decoding (fast CDR reader)", bags.BagMessage.decoded.fget))
    wrap(M.MessageAdapter, "swingarm", "swingarm message (all)")
    wrap(M.MessageAdapter, "actuator", "actuator message (all)")
    wrap(M.MessageAdapter, "load_cell", "load-cell message (all)")
    wrap(M.MessageAdapter, "imu", "imu message (all)")
    wrap(VE.VehicleEstimator, "_corner_arrays", "  message arrays checked (_corner_arrays)")
    wrap(VE.VehicleEstimator, "_update_load_shares", "  imu: load shares")
    wrap(P.CornerPipeline, "push_actuator", "  actuator: pipeline push (channel gate)")
    wrap(P.CornerPipeline, "push_encoder", "  swingarm: pipeline push (all)")
    wrap(G.CompiledGlitchFilter, "push", "    glitch filter")
    wrap(P.CornerPipeline, "_held", "    held-value gate")
    wrap(P.CornerPipeline, "_veto", "    glitch veto")
    wrap(P.CornerPipeline, "_apply_load_cell", "    load-cell update")
    wrap(C.CornerEstimator, "add_encoder", "    filter step (predict + encoder update)")
    wrap(VE.VehicleEstimator, "frames", "  frames (all)")
    if hasattr(VE.VehicleEstimator, "_rows_compiled"):
        wrap(VE.VehicleEstimator, "_rows_compiled", "    corner rows (one compiled call)")
    wrap(C.CornerEstimator, "nowcast_row", "    corner rows (nowcast, per corner)")
    wrap(VE.VehicleEstimator, "_vehicle_frame", "    vehicle frame (tip-over)")
    sink = replay.frame_sink

    def frame_sink(*a):
        s = sink(*a)
        return timed("result series (Series.add)", s)

    replay.frame_sink = frame_sink
    replay.run_replay([args.bag], progress=False)          # loads the compiled kernels
    total.clear()
    calls.clear()
    c0 = time.process_time()
    res = replay.run_replay([args.bag], progress=False)
    cpu = time.process_time() - c0
    wall, n = res.summary["wall_s"], max(res.summary["output_frames"]["estimates"], 1)
    kind = "CPU" if args.cpu else "wall"
    # shares of the loop's own time of that kind (with --cpu, of the replay's process CPU time:
    # wall-clock shares say little on a loaded machine)
    whole = cpu if args.cpu else wall
    print(f"{args.bag}: {res.summary['data_duration_s']:.0f} s of data, {res.summary['messages']['read']} messages, "
          f"{n} frame sets; timed loop {wall:.2f} s wall, {cpu:.2f} s CPU ({res.summary['real_time_factor']:.1f}x "
          f"real time with the timers on); stage totals in {kind} time, shares of the replay's {kind} time")
    print(f"{'stage':46s} {'total s':>8s} {'share':>6s} {'calls':>8s} {'us/call':>8s} {'us/frame':>9s}")
    for k in sorted(total, key=lambda k: -total[k]):
        print(f"{k:46s} {total[k]:8.2f} {100 * total[k] / whole:5.1f}% {calls[k]:8d} "
              f"{1e6 * total[k] / max(calls[k], 1):8.1f} {1e6 * total[k] / n:9.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
