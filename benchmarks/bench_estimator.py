"""Benchmark of the offline replay (the live node's code path) on a SYNTHETIC recording.

* ``replay_realtime_factor``: a 300 s, 100 Hz, four-corner sweep (``vertex-suspension simulate
  sweep``: encoder with glitch samples, actuator, FR load cell, IMU, truth) replayed offline
  through the node's callbacks and the VehicleEstimator, reading the bag included, writing no
  output files: seconds of data per second of wall time. The bag is generated once, outside the
  timing (about a minute). The figure is the median of ``VERTEX_BENCH_REPEATS`` replays (default
  1; one replay takes about 13 s on the shared 2-core machine). The wall time includes reading
  and decoding the bag (the replay's fast CDR reader) and loading the cached numba kernels on
  the first messages. Target: at least 20.

Where the time goes, stage by stage: ``python benchmarks/replay_stages.py [BAG] [--cpu]`` (a
profile, not collected by ``run.py``). To compare two trees, run this figure from each in
turn, alternating, in one session: the machine is shared, so only the ratio and the medians of
one session say anything.
"""
from __future__ import annotations

import functools
import os
import statistics
import tempfile
from pathlib import Path


@functools.lru_cache(maxsize=None)
def _bag() -> Path:
    from vertex_suspension.sim import scenarios as S
    from vertex_suspension.ros import simulate as RS
    from vertex_suspension.model.params import load_config

    d = Path(tempfile.mkdtemp(prefix="vertex_bench_")) / "sweep"
    run = S.run_sweep(load_config(), seed=1)
    RS.write_run(run, d, RS.bag_metadata(run, 1, "", "vertex.yaml", []))
    return d


def replay_realtime_factor() -> float:
    from vertex_suspension.ros import replay

    bag = _bag()
    out = []
    for _ in range(int(os.environ.get("VERTEX_BENCH_REPEATS", "1"))):
        res = replay.run_replay([bag], progress=False)
        out.append(res.summary["real_time_factor"])
    return statistics.median(out)


BENCHMARKS = {"replay_realtime_factor": replay_realtime_factor}
