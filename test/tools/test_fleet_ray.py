"""Fleet runs on a real local Ray (2 CPUs, no dashboard), one session shared by the module:
the same answers as the serial commands, a corrupt bag and a configuration error reported
without losing the other tasks, a worker process killed mid-run and retried, fresh workers
loading the compiled kernels from the shared cache instead of compiling them, and a command
joining a running cluster with ``--ray ADDRESS``.

The bags are the bundled SYNTHETIC bags (and damaged copies of one); the blind test's data is
SYNTHETIC by construction. These tests show that a fleet run reproduces the serial run; they
say nothing about the estimator's or the diagnosis's accuracy.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from vertex_suspension.cli import main  # noqa: E402
from vertex_suspension.diagnosis import blindtest  # noqa: E402
from vertex_suspension.diagnosis import generate as G  # noqa: E402
from vertex_suspension.diagnosis.cli import cmd_diagnose  # noqa: E402
from vertex_suspension.model.params import load_config  # noqa: E402
from vertex_suspension.ros.replay import cmd_replay  # noqa: E402
from vertex_suspension.tools.design.cli import cmd_design  # noqa: E402
from vertex_suspension.tools.fleet.jobs import blindtest_fleet, cmd_replay_fleet  # noqa: E402
from vertex_suspension.tools.fleet.runner import AGENT_NICENESS, LOCAL_SYSTEM_CONFIG, RayExecutor  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
BAGS = ROOT / "bags"
TIMING = {"wall_s", "real_time_factor", "generate_s", "diagnose_s", "median_diagnose_s", "median_trial_s", "timing_s",
          "seconds",
          "bag_bytes"}


@pytest.fixture(scope="module")
def session():
    if ray.is_initialized():
        ray.shutdown()
    # the workers at this process's priority, as a command's own session runs them
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _system_config=dict(LOCAL_SYSTEM_CONFIG))
    yield ray
    ray.shutdown()


def strip(o):
    """The document without its wall-clock figures (the only fields that differ between runs)."""
    if isinstance(o, dict):
        return {k: strip(v) for k, v in o.items() if k not in TIMING}
    if isinstance(o, list):
        return [strip(v) for v in o]
    return o


def close(a, b, rel=1e-9):
    """Equal, floats to ``rel`` (summation order may differ between processes)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(close(a[k], b[k], rel) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(close(x, y, rel) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, (int, float)):
        return bool(np.isclose(a, b, rtol=rel, atol=1e-12))
    return a == b


def _damaged(tmp: Path) -> tuple[Path, Path]:
    trunc = tmp / "truncated"
    shutil.copytree(BAGS / "impulse_00", trunc)
    mcap = next(trunc.glob("*.mcap"))
    with mcap.open("r+b") as fh:
        fh.truncate(mcap.stat().st_size // 2)
    garbage = tmp / "garbage"
    garbage.mkdir()
    (garbage / "metadata.yaml").write_text("not a bag\n")
    return trunc, garbage


def test_replay_fleet_equals_serial_and_keeps_going_past_damaged_bags(session, tmp_path):
    trunc, garbage = _damaged(tmp_path)
    bags = [str(BAGS / "impulse_00"), str(BAGS / "impulse_05"), str(garbage), str(trunc)]
    out = tmp_path / "fleet"
    rc = main(["replay", *bags, "--out", str(out), "--workers", "2", "--no-plots", "--no-progress"])
    assert rc == 1                                       # one failed, one incomplete
    doc = json.loads((out / "summary.json").read_text())
    t = doc["tasks"]
    assert doc["engine"]["kind"] == "ray" and doc["finished"] and doc["synthetic_data"]
    assert t["garbage"]["status"] == "failed" and t["garbage"]["attempts"] == 1
    assert "not retried" in t["garbage"]["reason"]
    assert t["truncated"]["status"] == "done" and not t["truncated"]["result"]["complete"]
    assert "truncated" in t["truncated"]["result"]["warning"]
    for name in ("impulse_00", "impulse_05"):
        assert t[name]["status"] == "done" and t[name]["seconds"] > 0
        assert 0 < t[name]["peak_rss_mb"] < 1500
        serial = tmp_path / f"serial_{name}"
        assert cmd_replay([str(BAGS / name)], str(serial), progress=False, plots=False) == 0
        a = json.loads((out / name / "summary.json").read_text())
        b = json.loads((serial / "summary.json").read_text())
        assert strip(a) == strip(b)
        assert (out / name / "outputs.csv").read_bytes() == (serial / "outputs.csv").read_bytes()
    assert not any(p.name.endswith(".partial") for p in out.iterdir())


def test_killed_worker_is_retried_and_fresh_workers_load_the_shared_kernel_cache(session, tmp_path):
    # fill the shared cache (a no-op when an earlier run did), in workers of their own
    warm = RayExecutor(workers=2, env={"VERTEX_FLEET_TEST": "warm"})
    assert cmd_replay_fleet([str(BAGS / "impulse_02")], str(tmp_path / "warm"), None, warm, progress=False,
                            plots=False, csv=False) == 0
    # a run in fresh worker processes (another runtime environment), one of them killed mid-run
    ex = RayExecutor(workers=2, env={"VERTEX_FLEET_TEST": "kill"})
    out = tmp_path / "kill"
    pid_file = out / ".fleet" / "running" / "slope.pid"
    killed: list[int] = []

    def killer():
        t_end = time.time() + 300
        while time.time() < t_end and not pid_file.exists():
            time.sleep(0.05)
        time.sleep(1.0)                              # well inside the slope's replay
        pid = int(pid_file.read_text())
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    rc = cmd_replay_fleet([str(BAGS / "slope"), str(BAGS / "impulse_03")], str(out), None, ex, progress=False,
                          plots=False, csv=False)
    th.join(10)
    assert killed, "the worker was not killed"
    assert rc == 0
    doc = json.loads((out / "summary.json").read_text())
    s = doc["tasks"]["slope"]
    assert s["status"] == "done" and s["attempts"] == 2
    assert "worker died" in s["failures"][0]["reason"] and s["worker"]["pid"] != killed[0]
    assert doc["tasks"]["impulse_03"]["status"] == "done"
    # no worker of this run compiled a kernel: the fresh processes loaded them from the cache
    assert all(r["numba"]["compiled"] == 0 for r in doc["tasks"].values()), doc["tasks"]
    assert sum(r["numba"]["cache_hits"] for r in doc["tasks"].values()) > 0
    # resumed: nothing is redone
    again = cmd_replay_fleet([str(BAGS / "slope"), str(BAGS / "impulse_03")], str(out), None, ex,
                             progress=False, plots=False, csv=False)
    assert again == 0
    doc2 = json.loads((out / "summary.json").read_text())
    assert doc2["resumed"] == 2 and doc2["tasks"]["slope"]["worker"]["pid"] == s["worker"]["pid"]


#: shorter still than the blind test's short protocol (``--small``): this test checks that the
#: trials are the serial run's, not what the diagnosis finds in them
TINY_TRAIN = G.Protocol(sweep_period=20.0, impulse_angles_deg=(9.5,), post=1.2)
TINY_HOLDOUT = G.Protocol(sweep_period=20.0, impulse_angles_deg=(15.0,), post=1.2)


def test_blindtest_fleet_gives_the_serial_blind_test(session, tmp_path):
    p = load_config().corner("fr")
    kw = dict(train=TINY_TRAIN, hold=TINY_HOLDOUT, effects=["friction"])
    serial = blindtest.run(p, 2, 11, tmp_path / "serial", progress=False, **kw)
    fleet = blindtest_fleet(p, 2, 11, tmp_path / "fleet", RayExecutor(workers=2), progress=False, **kw)
    assert fleet["fleet"]["counts"] == {"done": 2}
    # each trial's cost estimated before it ran, its wall and CPU time recorded
    recs = fleet["fleet"]["tasks"].values()
    assert all(r["estimated_cost"] > 0 and r["cpu_seconds"] > 0 and r["seconds"] > 0 for r in recs)
    a = json.loads((tmp_path / "fleet" / "blindtest.json").read_text())
    b = json.loads((tmp_path / "serial" / "blindtest.json").read_text())
    assert [r["truth"] for r in a["results"]] == [r["truth"] for r in serial["results"]]
    assert close(strip(a), strip(b))


def test_design_fleet_gives_the_serial_design(session, tmp_path):
    assert cmd_design(None, str(tmp_path / "serial"), weights=[2000.0, 2600.0], grid="small", quiet=True) == 0
    assert main(["design", "--out", str(tmp_path / "fleet"), "--weights", "2000,2600", "--grid", "small",
                 "--workers", "2"]) == 0
    a = json.loads((tmp_path / "fleet" / "design.json").read_text())
    b = json.loads((tmp_path / "serial" / "design.json").read_text())
    assert strip(a) == strip(b)
    s = json.loads((tmp_path / "fleet" / "summary.json").read_text())
    assert set(s["tasks"]) == {"weight_2000", "weight_2600"}


def test_manifest_gives_the_serial_reports_and_configurations_and_reports_a_bad_rover(session, tmp_path):
    bad_cfg = tmp_path / "bad.yaml"
    cfg = (ROOT / "config" / "vertex.yaml").read_text()
    bad_cfg.write_text(cfg.replace("swingarm_length:", "swingarm_length: -1 #", 1))
    man = tmp_path / "fleet.yaml"
    man.write_text(f"""rovers:
  - name: rover_a
    corners: [fr]
    train: [{BAGS}/impulse_00, {BAGS}/impulse_02]
    holdout: [{BAGS}/impulse_04]
  - name: rover_b
    train: [{BAGS}/impulse_01, {BAGS}/impulse_03]
    holdout: [{BAGS}/impulse_05]
  - name: rover_bad
    config: {bad_cfg}
    train: [{BAGS}/impulse_01]
    holdout: [{BAGS}/impulse_05]
""")
    out = tmp_path / "fleet"
    rc = main(["diagnose", "--manifest", str(man), "--out", str(out), "--effects", "friction",
               "--workers", "2", "--no-progress"])
    assert rc == 1
    doc = json.loads((out / "summary.json").read_text())
    assert doc["tasks"]["rover_bad__fr"]["status"] == "failed"
    assert "swingarm_length" in doc["tasks"]["rover_bad__fr"]["reason"]
    assert doc["tasks"]["rover_bad__fr"]["attempts"] == 1
    rep = json.loads((out / "fleet_report.json").read_text())
    assert set(rep["selected"]) == {"rover_a/fr", "rover_b/fr"} and "rover_bad/fr" in rep["failed"]
    assert rep["parameters"]["friction.torque_up"]["pair"] is not None
    assert "SYNTHETIC" in (out / "fleet_report.md").read_text()
    # rover_a: the serial diagnose of the same bags
    tr, ho = [str(BAGS / "impulse_00"), str(BAGS / "impulse_02")], [str(BAGS / "impulse_04")]
    assert cmd_diagnose(tr, ho, str(tmp_path / "serial"), effects="friction", progress=False) == 0
    a = json.loads((out / "rover_a" / "fr" / "report.json").read_text())
    b = json.loads((tmp_path / "serial" / "report.json").read_text())
    assert close(strip(a), strip(b))
    # the as-built configuration identify writes, from the same diagnosis; the estimator loads it
    as_built = out / "rover_a" / "fr" / "as_built.yaml"
    assert as_built.read_text().startswith("# As-built configuration identified")
    load_config(as_built)


def test_ray_address_joins_a_running_cluster(session, tmp_path):
    """``--ray ADDRESS`` from another process: this module's session stands in for a cluster
    started with ``ray start --head``."""
    addr = ray.get_runtime_context().gcs_address
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    out = tmp_path / "joined"
    r = subprocess.run([sys.executable, "-m", "vertex_suspension", "replay", str(BAGS / "impulse_06"), "--out",
                        str(out), "--ray", addr, "--no-plots", "--no-progress"], capture_output=True, text=True,
                       timeout=600, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads((out / "summary.json").read_text())
    assert doc["engine"]["address"] == addr and doc["engine"]["cluster_cpus"] == 2
    assert doc["tasks"]["impulse_06"]["status"] == "done"
    assert (out / "impulse_06" / "outputs.csv").exists()
    assert ray.is_initialized()                  # the joining command left the cluster running


LOCAL_PROBE = r'''
import json, os, sys
import ray
from vertex_suspension.tools.fleet.runner import RayExecutor, Task, run_tasks

def probe():
    return {"nice": os.nice(0), "preloaded": "vertex_suspension.ros.replay" in sys.modules}

ex = RayExecutor(workers=2, tasks=1, preload=["vertex_suspension.ros.replay"], background=True)
try:
    doc = run_tasks([Task("probe", probe)], ex, sys.argv[1], "probe", progress=False)
    head = sorted(ray._private.worker._global_node.all_processes)
    agents = {}
    for pid in ex.reniced:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            agents[f.read().split(b"\0")[0].decode()] = os.getpriority(os.PRIO_PROCESS, pid)
finally:
    ex.close()
print(json.dumps({"doc": doc, "head": head, "agents": agents, "after_close": ray.is_initialized()}))
'''


def test_a_commands_own_local_ray_is_lean_sized_to_its_tasks_and_runs_at_the_commands_priority(tmp_path):
    """A local session started by the executor itself (not this module's): in a process of its
    own, since one process holds one Ray session."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    r = subprocess.run([sys.executable, "-c", LOCAL_PROBE, str(tmp_path / "summary.json")], capture_output=True,
                       text=True, timeout=600, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    doc = out["doc"]
    assert doc["tasks"]["probe"]["status"] == "done"
    # one task: one worker of the two asked for
    assert doc["engine"]["workers"] == 1 and doc["engine"]["cluster_cpus"] == 1
    assert doc["engine"]["requested_workers"] == 2 and doc["engine"]["ray_start_s"] > 0
    # the worker imported the task's modules as it started, and runs at this process's priority
    assert doc["tasks"]["probe"]["result"] == {"nice": os.nice(0), "preloaded": True}
    # the head without the autoscaler's monitor, the log monitor and the API server (the
    # dashboard process); the session stopped
    assert "gcs_server" in out["head"] and "raylet" in out["head"]
    assert "monitor" not in out["head"] and "log_monitor" not in out["head"]
    assert "dashboard" not in out["head"]
    # the node's agents (started by the raylet) at a low priority, the workers not
    assert set(out["agents"]) <= {"ray::DashboardAgent", "ray::RuntimeEnvAgent"} and out["agents"]
    assert all(n == AGENT_NICENESS for n in out["agents"].values())
    assert out["after_close"] is False
