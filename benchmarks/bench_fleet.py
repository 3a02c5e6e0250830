"""Fleet on Ray against the serial run, on this machine (2 cores; shared, so run it with both
cores free and read the figures as what one run measured).

* ``replay_fleet_speedup_2w``: 8 bags (SYNTHETIC, ``simulate slope --seed 1..8``, 120 s each,
  written once into a temporary folder), one task per bag: in-process one after the other,
  against 2 Ray workers. The Ray session is started before the clock (its start is
  ``ray_start_s``), with the two worker processes Ray starts with it. The figure is the
  throughput on warm workers (a second run on the same workers: their imports and kernels
  loaded, as in this process on the serial side); ``replay_fleet_speedup_2w_cold_workers`` is
  the first run, whose tasks also import the package and load the kernels inside the clock. The
  fixed costs of a command are ``ray_overhead_s``.
* ``blindtest_speedup_2w``: 8 blind-test trials (seed 2026, the short protocol ``--small``:
  ``SMALL_TRAIN`` / ``SMALL_HOLDOUT``), serial ``blindtest.run`` against the same 2 Ray
  workers, the trials with the largest estimated cost first;
  ``blindtest_speedup_2w_submission_order``: the same on Ray with the trials handed out in the
  serial run's order (the fleet's order before the cost estimate). ``blindtest_list_makespan_*``:
  the end of the last trial had each trial taken the CPU seconds it took on Ray, on two workers
  that never wait, in either order, against the sum (a ratio the machine's load does not enter).
* ``ray_overhead_s``: one bag (``bags/impulse_00``) through ``replay --workers 2`` (Ray start,
  the task, shutdown: the whole command) minus the same bag replayed in-process: the median of
  ``N_PAIRS`` alternating pairs of the two commands. ``ray_breakdown_*``: the pieces of that
  command's Ray part, in this process: ``import ray`` (in a fresh interpreter, minus the
  interpreter's start), the local session's start, the one-bag task from submission to result
  against its time in the worker, and the shutdown.
  ``ray_overhead_cluster_s``: the whole command joining a running cluster (``--ray ADDRESS``,
  the bench's session standing in for ``ray start --head``) minus the in-process command.
  ``ray_overhead_session_s``: the same on a running session, in a worker started for the task
  (its own runtime environment): submission, the worker's start-up and its imports.
* ``worker_peak_rss_mb``: the largest peak resident memory of a worker over these runs.

Each figure but the one-bag ones is one measurement (the runs take minutes), not a median.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
# the subprocesses and the Ray workers import this checkout of the package
os.environ["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])

N_BAGS = 8
N_TRIALS = 8
N_PAIRS = 5
SEED = 2026
_MEMO: dict[str, float] = {}


def _bags(tmp: Path) -> list[str]:
    paths = []
    for i in range(1, N_BAGS + 1):
        p = tmp / f"slope_{i}"
        subprocess.run([sys.executable, "-m", "vertex_suspension", "simulate", "slope", "--seed", str(i),
                        "--out", str(p)], check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
        paths.append(str(p))
    return paths


def _measure() -> dict[str, float]:
    if not _MEMO:
        with contextlib.redirect_stdout(sys.stderr):       # the commands' lines, not the figures
            _run()
    return _MEMO


def _run() -> None:
    import ray

    from vertex_suspension.diagnosis import blindtest
    from vertex_suspension.diagnosis import generate as G
    from vertex_suspension.model.params import load_config
    from vertex_suspension.ros.replay import cmd_replay
    from vertex_suspension.tools.fleet.jobs import blindtest_fleet, cmd_replay_fleet
    from vertex_suspension.tools.fleet.cli import PRELOAD
    from vertex_suspension.tools.fleet.runner import LOCAL_SYSTEM_CONFIG, InProcess, RayExecutor

    tmp = Path(tempfile.mkdtemp(prefix="bench_fleet_"))
    rss: list[float] = []
    try:
        bags = _bags(tmp)
        one = str(ROOT / "bags" / "impulse_00")
        # warm this process's kernels and the workers' shared cache, outside every clock
        cmd_replay([one], str(tmp / "warm_serial"), progress=False, plots=False)
        subprocess.run([sys.executable, "-m", "vertex_suspension", "replay", one, "--out", str(tmp / "warm_ray"),
                        "--workers", "2", "--no-progress", "--no-plots"], check=True, cwd=ROOT,
                       stdout=subprocess.DEVNULL)

        # one bag: the whole command through Ray, against in-process, in alternating pairs
        t = time.perf_counter()
        cmd_replay([one], str(tmp / "one_serial"), progress=False)
        serial_one = time.perf_counter() - t
        pairs = []
        for i in range(N_PAIRS):
            walls = []
            for flags in ([], ["--workers", "2"]):
                t = time.perf_counter()
                subprocess.run([sys.executable, "-m", "vertex_suspension", "replay", one, "--out",
                                str(tmp / f"one_{i}_{len(flags)}"), *flags, "--no-progress"], check=True, cwd=ROOT,
                               stdout=subprocess.DEVNULL)
                walls.append(time.perf_counter() - t)
            pairs.append(walls)
        serial_one_cmd = statistics.median(w[0] for w in pairs)
        ray_one_cmd = statistics.median(w[1] for w in pairs)
        overhead = statistics.median(w[1] - w[0] for w in pairs)
        _MEMO["ray_overhead_pairs_s"] = [round(w[1] - w[0], 2) for w in pairs]

        # the Ray part of that command, piece by piece, in this process
        bd = {}
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True)
        bare = time.perf_counter() - t
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import ray"], check=True)
        bd["ray_breakdown_import_s"] = time.perf_counter() - t - bare
        t = time.perf_counter()
        ex = RayExecutor(workers=2, tasks=1, preload=PRELOAD["replay"])
        bd["ray_breakdown_start_s"] = time.perf_counter() - t
        t = time.perf_counter()
        cmd_replay_fleet([one], str(tmp / "one_breakdown"), None, ex, progress=False)
        bd["ray_breakdown_task_s"] = time.perf_counter() - t
        doc = json.loads((tmp / "one_breakdown" / "summary.json").read_text())
        bd["ray_breakdown_task_in_worker_s"] = doc["tasks"]["impulse_00"]["seconds"]
        t = time.perf_counter()
        ex.close()
        bd["ray_breakdown_shutdown_s"] = time.perf_counter() - t
        bd["ray_breakdown_serial_task_s"] = serial_one
        _MEMO.update(bd)

        t = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
                 _system_config=dict(LOCAL_SYSTEM_CONFIG))     # the workers at a command's priority
        ray_start = time.perf_counter() - t
        t = time.perf_counter()
        cmd_replay_fleet([one], str(tmp / "one_session"), None, RayExecutor(workers=2, env={"BENCH": "one"}),
                         progress=False)
        ray_one_session = time.perf_counter() - t
        # the whole command joining this running session as a cluster (``--ray ADDRESS``)
        addr = ray.get_runtime_context().gcs_address
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "vertex_suspension", "replay", one, "--out", str(tmp / "one_joined"),
                        "--ray", addr, "--no-progress"], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        ray_one_joined_cmd = time.perf_counter() - t

        # 8 bags. Cold: the session's two workers' first tasks import the package and load the
        # kernels inside the clock (this process has them loaded already).
        t = time.perf_counter()
        cmd_replay_fleet(bags, str(tmp / "replay_serial"), None, InProcess(), progress=False)
        replay_serial = time.perf_counter() - t
        t = time.perf_counter()
        cmd_replay_fleet(bags, str(tmp / "replay_ray_cold"), None, RayExecutor(workers=2), progress=False)
        replay_ray_cold = time.perf_counter() - t
        # warm: the same workers again (imports done, as in this process): the throughput
        t = time.perf_counter()
        cmd_replay_fleet(bags, str(tmp / "replay_ray"), None, RayExecutor(workers=2), progress=False)
        replay_ray = time.perf_counter() - t
        doc = json.loads((tmp / "replay_ray" / "summary.json").read_text())
        rss += [r["peak_rss_mb"] for r in doc["tasks"].values() if r.get("peak_rss_mb")]

        # 8 blind-test trials, short protocol
        p = load_config().corner("fr")
        kw = dict(train=G.SMALL_TRAIN, hold=G.SMALL_HOLDOUT)
        t = time.perf_counter()
        blindtest.run(p, N_TRIALS, SEED, tmp / "bt_serial", progress=False, **kw)
        bt_serial = time.perf_counter() - t
        t = time.perf_counter()
        res = blindtest_fleet(p, N_TRIALS, SEED, tmp / "bt_ray", RayExecutor(workers=2),
                              progress=False, **kw)
        bt_ray = time.perf_counter() - t
        t = time.perf_counter()
        blindtest_fleet(p, N_TRIALS, SEED, tmp / "bt_ray_given", RayExecutor(workers=2),
                        progress=False, longest_first=False, **kw)
        bt_ray_given = time.perf_counter() - t
        rss += [r["peak_rss_mb"] for r in res["fleet"]["tasks"].values() if r.get("peak_rss_mb")]
        serial_doc = json.loads((tmp / "bt_serial" / "blindtest.json").read_text())
        same = all(serial_doc["confusion"] == json.loads((tmp / d / "blindtest.json").read_text())["confusion"]
                   for d in ("bt_ray", "bt_ray_given"))
        tasks = res["fleet"]["tasks"]
        cpu = [tasks[k]["cpu_seconds"] for k in tasks]                # the serial run's order
        by_cost = sorted(range(len(cpu)), key=lambda i: -tasks[list(tasks)[i]]["estimated_cost"])
        _MEMO.update({
            "blindtest_trials": {k: {"truth": r["result"]["truth"], "estimated_cost": round(r["estimated_cost"], 1),
                                     "cpu_s": round(r["cpu_seconds"], 1), "s": round(r["seconds"], 1)}
                                 for k, r in tasks.items()},
            "blindtest_list_makespan_submission_order": sum(cpu) / _makespan(cpu, 2),
            "blindtest_list_makespan_longest_first": sum(cpu) / _makespan([cpu[i] for i in by_cost], 2),
            "blindtest_speedup_2w_submission_order": bt_serial / bt_ray_given,
            "blindtest_ray_submission_order_s": bt_ray_given})
        ray.shutdown()
        _MEMO.update({
            "replay_fleet_speedup_2w": replay_serial / replay_ray,
            "replay_fleet_speedup_2w_cold_workers": replay_serial / replay_ray_cold,
            "replay_fleet_serial_s": replay_serial, "replay_fleet_ray_s": replay_ray,
            "blindtest_speedup_2w": bt_serial / bt_ray,
            "blindtest_serial_s": bt_serial, "blindtest_ray_s": bt_ray,
            "blindtest_same_confusion": float(same),
            "ray_overhead_s": overhead, "replay_one_serial_cmd_s": serial_one_cmd, "replay_one_ray_cmd_s": ray_one_cmd,
            "ray_overhead_session_s": ray_one_session - serial_one,
            "ray_overhead_cluster_s": ray_one_joined_cmd - serial_one_cmd,
            "ray_start_s": ray_start,
            "worker_peak_rss_mb": max(rss) if rss else float("nan"),
        })
    finally:
        if ray.is_initialized():
            ray.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)


def _makespan(durations, workers: int) -> float:
    """When the last task ends, the tasks handed out in this order to whichever worker is free."""
    free = [0.0] * workers
    for d in durations:
        i = free.index(min(free))
        free[i] += d
    return max(free)


def _fig(name: str):
    return lambda: _measure()[name]


BENCHMARKS = {k: _fig(k) for k in ("replay_fleet_speedup_2w", "replay_fleet_speedup_2w_cold_workers",
                                   "blindtest_speedup_2w", "blindtest_speedup_2w_submission_order",
                                   "blindtest_list_makespan_submission_order", "blindtest_list_makespan_longest_first",
                                   "ray_overhead_s", "ray_overhead_cluster_s",
                                   "ray_overhead_session_s", "ray_start_s", "worker_peak_rss_mb",
                                   "ray_breakdown_import_s", "ray_breakdown_start_s", "ray_breakdown_task_s",
                                   "ray_breakdown_task_in_worker_s", "ray_breakdown_shutdown_s")}


if __name__ == "__main__":
    print(json.dumps(_measure(), indent=1))
