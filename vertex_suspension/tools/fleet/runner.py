"""Independent tasks, run in this process or as Ray tasks, with retries, resume and progress.

A :class:`Task` is a top-level (picklable) function with its arguments and a unique ``key``.
:func:`run_tasks` runs a list of them on an executor:

* :class:`InProcess` - one after the other in this process (the default of every command);
* :class:`RayExecutor` - as Ray tasks: a local Ray with N workers (``--workers N``) or an
  existing cluster (``--ray ADDRESS``).

Both run the same worker-side wrapper (:func:`execute`), which times the task, records the
worker's process id, host and peak memory and the compiled-kernel cache counters, and turns an
exception into a reported failure. What the runner does with the outcomes is the same for both:

* **Retries.** A task is retried once when a retry can help: its worker process died (killed,
  out of memory, node lost) or it raised an ``OSError`` (a transient file-system error). A
  configuration error, a corrupt bag or any other deterministic error is not retried: the same
  input gives the same error. Every failure is kept with its reason and the attempts made.
* **Partial results and resume.** After every finished task the state file (the fleet
  ``summary.json``) is rewritten atomically. A later run with the same state file skips the
  tasks recorded as done with the same inputs (``resumed: true``) and runs the rest, so an
  interrupted run is resumed without redoing finished work.
* **Progress.** One tqdm bar over the tasks; per-task wall time in the summary.

The compiled-kernel (numba) cache is shared by the workers. A local Ray (``--workers N``) is
started from this process, so its workers inherit this process's environment and use the same
cache as the serial commands and the set-up's warm-up (numba's cache beside the modules, or
``NUMBA_CACHE_DIR`` when set): a kernel compiled once, by the set-up or by any run, is loaded by
every later worker. No per-task runtime environment is needed then, so the tasks run on the
workers Ray starts with the session instead of waiting for new ones. On a cluster joined with
``--ray`` the driver's ``NUMBA_CACHE_DIR`` (when set) is passed to every task in its runtime
environment (a folder every node can write); without it each node uses its own cache.
"""
from __future__ import annotations

import contextlib
import io
import json
import logging
import math
import os
import socket
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

#: exception types a retry can help with (the worker's environment, not the task's input)
RETRYABLE_ERRORS = (OSError,)
MAX_ATTEMPTS = 2             #: the first attempt and one retry

STATE_VERSION = 1


class FleetError(RuntimeError):
    """A fleet run cannot start (Ray missing, cluster unreachable, bad state file)."""


@dataclass
class Task:
    key: str                                  #: unique within a run; names its output folder
    fn: Callable[..., Any]                    #: a top-level function (picklable)
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)
    inputs: dict = field(default_factory=dict)     #: JSON description of the inputs (resume check)
    #: estimated cost, known before the task runs (any unit, compared within one run only): the
    #: workers take the costliest first so that none sits idle at the end (``None``: unknown)
    cost: float | None = None


def longest_first(tasks: Sequence[Task]) -> list[Task]:
    """The tasks in the order to hand them to the workers: the largest estimated cost first
    (ties and tasks without an estimate in their given order, after those with one). Run on
    several workers, the list-scheduling rule that ends closest to the ideal share of the total
    work (longest processing time first); the outputs are put back in the tasks' own order by
    the caller."""
    idx = {id(t): i for i, t in enumerate(tasks)}
    return sorted(tasks, key=lambda t: (t.cost is None, -(t.cost or 0.0), idx[id(t)]))


# ---------------------------------------------------------------------------------------------
# worker side
# ---------------------------------------------------------------------------------------------
def _peak_rss_mb() -> float | None:
    try:
        import resource
        kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return kb / 1024.0 if sys.platform != "darwin" else kb / 2**20
    except Exception:  # noqa: BLE001 - not available on this platform
        return None


def numba_counters() -> dict[str, int]:
    """Cache hits and misses (= compilations) of this process's cached numba kernels of the
    package, summed over the kernels and their signatures."""
    if "numba" not in sys.modules:
        return {"kernels": 0, "cache_hits": 0, "cache_misses": 0}
    import gc

    from numba.core.dispatcher import Dispatcher

    kernels = hits = misses = 0
    for obj in gc.get_objects():
        if isinstance(obj, Dispatcher) and getattr(obj.py_func, "__module__", "").startswith("vertex_suspension"):
            try:
                st = obj.stats
            except Exception:  # noqa: BLE001 - a kernel without a cache
                continue
            kernels += 1
            hits += sum(st.cache_hits.values())
            misses += sum(st.cache_misses.values())
    return {"kernels": kernels, "cache_hits": hits, "cache_misses": misses}


def execute(fn: Callable[..., Any], args: tuple, kwargs: dict, key: str, pid_dir: str | None) -> dict:
    """Run one task and describe what happened (the worker side of both executors).

    Never raises for an exception of the task: it is returned as ``error`` with its type, a
    short traceback and whether a retry can help. Output the task prints is captured and its
    tail returned (``log``): the fleet's one progress bar stays readable."""
    pid = os.getpid()
    pid_file = None
    if pid_dir:
        pid_file = Path(pid_dir) / f"{key}.pid"
        with contextlib.suppress(OSError):
            pid_file.parent.mkdir(parents=True, exist_ok=True)
            pid_file.write_text(f"{pid}\n")
    before = numba_counters()
    buf = io.StringIO()
    c0 = time.process_time()
    t0 = time.perf_counter()
    out: dict[str, Any] = {"pid": pid, "host": socket.gethostname()}
    try:
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            out["result"] = fn(*args, **kwargs)
        out["ok"] = True
    except Exception as exc:  # noqa: BLE001 - reported, never lost
        out["ok"] = False
        out["error"] = f"{type(exc).__name__}: {exc}"
        out["error_type"] = type(exc).__name__
        out["retryable"] = isinstance(exc, RETRYABLE_ERRORS)
        out["traceback"] = "".join(traceback.format_exception(exc)[-4:])
    out["seconds"] = time.perf_counter() - t0
    out["cpu_seconds"] = time.process_time() - c0      #: this process's CPU time: the task's cost on a shared machine
    after = numba_counters()
    out["numba"] = {"kernels": after["kernels"],
                    "cache_hits": after["cache_hits"] - before["cache_hits"],
                    "compiled": after["cache_misses"] - before["cache_misses"]}
    out["peak_rss_mb"] = _peak_rss_mb()
    out["log_tail"] = buf.getvalue()[-2000:]
    if pid_file is not None:
        with contextlib.suppress(OSError):
            pid_file.unlink()
    return out


# ---------------------------------------------------------------------------------------------
# executors
# ---------------------------------------------------------------------------------------------
class InProcess:
    """Run the tasks one after the other in this process (the commands' default)."""

    kind = "in-process"
    workers = 1

    def describe(self) -> dict:
        return {"kind": self.kind}

    def run(self, tasks: Sequence[Task], pid_dir: str | None):
        """Yield (task, outcome) as each finishes; an outcome is :func:`execute`'s dict."""
        for t in tasks:
            yield t, execute(t.fn, t.args, t.kwargs, t.key, pid_dir)

    def close(self) -> None:
        pass


def numba_cache_dir() -> str | None:
    """The compiled-kernel cache the processes of this machine share: ``NUMBA_CACHE_DIR`` when
    set, else ``None`` (numba's own cache beside the modules, or its per-user fallback where
    the package folder is read-only)."""
    d = os.environ.get("NUMBA_CACHE_DIR")
    return os.path.abspath(d) if d else None


#: what a command's own local Ray leaves out of ``ray.init``'s head node: the autoscaler's
#: monitor (a fixed local session has nothing to scale, and on ``ray.shutdown`` it ignores
#: SIGTERM until it is killed a second later) and the log monitor (it only forwards the workers'
#: output to the driver, which these sessions turn off: ``log_to_driver=False``)
LEAN_HEAD = {"no_monitor": True, "include_log_monitor": False}

#: niceness given to the node's agents (the dashboard agent: metrics; the runtime-environment
#: agent: per-task environments) of a command's own local session once it is up: they import
#: for about a second of CPU while the first task's worker imports and runs, and nothing of a
#: local session waits for them; the workers keep the command's priority
AGENT_NICENESS = 15

#: Ray settings of a command's own local session: the workers run at the command's priority
#: (Ray lowers its workers' by nice 15 by default: on a machine shared with other work they then
#: get a small share of the CPU while the serial command would get a full one)
LOCAL_SYSTEM_CONFIG = {"worker_niceness": 0}


def _lean_params():
    """``ray.init`` builds its head node's parameters with ``ray._private.parameter.RayParams``
    and takes no option for these two processes (``ray start`` has ``--no-monitor`` and
    ``--include-log-monitor``); a subclass that sets them, used for the duration of one
    ``ray.init`` call. ``None`` when this Ray has no such class (then the full head starts)."""
    try:
        from ray._private import parameter
        base = parameter.RayParams
    except (ImportError, AttributeError):       # pragma: no cover - another Ray layout
        return None, None

    class LeanRayParams(base):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            if not getattr(self, "gcs_address", None):       # a new head node, not a connection
                for k, v in LEAN_HEAD.items():
                    if hasattr(self, k):
                        setattr(self, k, v)

    return parameter, LeanRayParams


def _skip_api_server():
    """``ray.init`` starts its head node's API server (``dashboard.py``, in its minimal mode
    when ``include_dashboard=False``: the job-submission and state APIs) and waits until it has
    registered (half a second of CPU, on the start's critical path). A command's own session
    uses neither API; the replacement of ``Node.start_api_server`` used for the duration of one
    ``ray.init`` call leaves the server out, as Ray does itself when the server fails to start
    (no web URL). ``(None, None)`` when this Ray has no such method (the server starts then)."""
    try:
        from ray._private import node
        orig = node.Node.start_api_server
    except (ImportError, AttributeError):       # pragma: no cover - another Ray layout
        return None, None

    def start_api_server(self, *, include_dashboard=None, raise_on_failure=False):
        if include_dashboard:
            return orig(self, include_dashboard=include_dashboard, raise_on_failure=raise_on_failure)
        self._webui_url = None
        return None

    return node.Node, start_api_server


#: how the agents' command lines read (their process titles, or their scripts before they set
#: them); a worker's arguments name the agents' ports, not these
_AGENT_MARKS = ("ray::DashboardAgent", "ray::RuntimeEnvAgent", os.path.join("dashboard", "agent.py"),
                os.path.join("runtime_env", "agent", "main.py"))


def _renice_agents(niceness: int) -> list[int]:
    """Raise the niceness of the agents the local raylet started (its child processes that are
    not workers) to ``niceness``; best effort (Linux ``/proc``; an agent not yet started is left
    as it is). Returns the process ids changed."""
    try:
        import ray
        raylet = ray._private.worker._global_node.all_processes["raylet"][0].process.pid
    except Exception:  # noqa: BLE001 - another Ray layout, or not a local session
        return []
    changed = []
    with contextlib.suppress(OSError):
        for d in os.listdir("/proc"):
            if not d.isdigit():
                continue
            try:
                with open(f"/proc/{d}/stat") as f:
                    stat = f.read()
                with open(f"/proc/{d}/cmdline", "rb") as f:
                    cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
                if int(stat[stat.rindex(")") + 2:].split()[1]) != raylet:
                    continue
                if any(m in cmd for m in _AGENT_MARKS):
                    pid = int(d)
                    if os.getpriority(os.PRIO_PROCESS, pid) < niceness:
                        os.setpriority(os.PRIO_PROCESS, pid, niceness)
                    changed.append(pid)
            except (OSError, ValueError, IndexError):
                continue
    return changed


class _QuietThreadStart(logging.Filter):
    """``ray.init`` off the main thread warns that it set no SIGTERM handler; the executor sets
    the same handler on the main thread itself."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "SIGTERM handler is not set" not in record.getMessage()


class RayExecutor:
    """Run the tasks as Ray tasks, as many at a time as the cluster has CPUs.

    ``workers``: start a local Ray with that many CPUs (no dashboard). ``address``: join a
    running cluster (``ray start --head`` on one machine, ``ray start --address HEAD:6379`` on
    the others; ``auto`` finds the local one). A Ray session already started in this process
    (``ray.is_initialized()``) is used as it is and left running.

    A local session is started lean (:data:`LEAN_HEAD`, no API server: :func:`_skip_api_server`,
    its two agents at :data:`AGENT_NICENESS` once it is up, usage statistics off unless
    ``RAY_USAGE_STATS_ENABLED`` says otherwise), with no more CPUs than there are tasks
    (``tasks``, when known: each CPU is a worker process Ray starts and imports at once), and
    its workers import ``preload`` (the tasks' modules) as they start, before they take work.
    ``background=True`` starts it in a thread, so that the command's own preparation (reading
    its inputs, loading the configuration) runs meanwhile; the first use waits for it, and an
    error of the start is raised there."""

    kind = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None,
                 cache_dir: str | None = None, env: Mapping[str, str] | None = None,
                 tasks: int | None = None, preload: Sequence[str] = (), background: bool = False):
        if workers is not None and workers < 1:
            raise FleetError(f"--workers must be at least 1 (got {workers})")
        try:
            import ray
        except ImportError as exc:        # pragma: no cover - ray is a pinned dependency
            raise FleetError("--workers/--ray need Ray: pip install ray==2.60.0") from exc
        self.ray = ray
        self.cache_dir = cache_dir or numba_cache_dir()
        if self.cache_dir:
            with contextlib.suppress(OSError):
                os.makedirs(self.cache_dir, exist_ok=True)
        # what the tasks must see beyond what the workers inherit: a local session's workers
        # inherit this process's environment (its cache included); a joined cluster's do not
        self.env = dict(env or {})
        if self.cache_dir and (address or cache_dir):
            self.env.setdefault("NUMBA_CACHE_DIR", self.cache_dir)
        self.address = address
        self.requested = int(workers) if workers else None
        self.started = False
        self._remote = None
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._up = threading.Event()
        self._down = threading.Event()
        self.start_s: float | None = None
        self.reniced: list[int] = []
        if ray.is_initialized():
            self._connected()
            return
        cpus = int(workers or os.cpu_count() or 1)
        if tasks is not None and tasks >= 1:
            cpus = min(cpus, int(tasks))
        self.started = True
        if background and threading.current_thread() is threading.main_thread():
            _set_sigterm_exit()
            self._thread = threading.Thread(target=self._start_and_hold, args=(cpus, tuple(preload)),
                                            name="ray-session", daemon=True)
            self._thread.start()
        else:
            self._start(cpus, tuple(preload))
            self._ready()

    def _start_and_hold(self, cpus: int, preload: tuple[str, ...]) -> None:
        """The background start. The thread stays until :meth:`close`: Ray's processes are
        bound to the thread that started them (``PR_SET_PDEATHSIG``) and die with it."""
        try:
            self._start(cpus, preload)
        finally:
            self._up.set()
        self._down.wait()

    def _start(self, cpus: int, preload: tuple[str, ...]) -> None:
        ray = self.ray
        t0 = time.perf_counter()
        opts: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        quiet = _QuietThreadStart()
        log = logging.getLogger("ray._private.worker")
        log.addFilter(quiet)
        try:
            if self.address:
                ray.init(address=self.address, **opts)
            else:
                os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
                opts["_system_config"] = dict(LOCAL_SYSTEM_CONFIG)
                if preload:
                    opts["_system_config"]["preload_python_modules"] = list(preload)
                module, lean = _lean_params()
                node_cls, no_api = _skip_api_server()
                orig_api = node_cls.start_api_server if node_cls is not None else None
                if lean is not None:
                    module.RayParams = lean
                if node_cls is not None:
                    node_cls.start_api_server = no_api
                try:
                    ray.init(num_cpus=cpus, **opts)
                finally:
                    if lean is not None:
                        module.RayParams = lean.__mro__[1]
                    if node_cls is not None:
                        node_cls.start_api_server = orig_api
                self.reniced = _renice_agents(AGENT_NICENESS)
        except BaseException as exc:  # noqa: BLE001 - raised where the session is first used
            self.started = False
            self._error = exc
        finally:
            log.removeFilter(quiet)
            self.start_s = time.perf_counter() - t0

    def _ready(self) -> None:
        """Wait for a background start; raise its error as a :class:`FleetError`."""
        if self._thread is not None:
            self._up.wait()
        if self._error is not None:
            exc, self._error = self._error, None
            where = "address " + self.address if self.address else "local"
            raise FleetError(f"cannot start Ray ({where}): {exc}") from exc
        if self._remote is None:
            self._connected()

    def _connected(self) -> None:
        ray = self.ray
        cpus = int(ray.cluster_resources().get("CPU", 1))
        # a joined cluster: all its CPUs; a session this executor started: its CPUs (the workers
        # asked for, or fewer when there are fewer tasks); a session already running here: the
        # workers asked for, else all its CPUs
        self.workers = cpus if self.address or self.started else (self.requested or cpus)
        opts = {"runtime_env": {"env_vars": dict(self.env)}} if self.env else {}
        # without a runtime environment of their own the tasks go to the workers started with
        # the session; with one (a joined cluster's cache folder, extra variables) Ray starts
        # workers for it on first use
        self._remote = ray.remote(execute).options(num_cpus=1, max_retries=0, **opts)

    def describe(self) -> dict:
        self._ready()
        return {"kind": self.kind, "workers": self.workers, "address": self.address,
                "requested_workers": self.requested,
                "cluster_cpus": int(self.ray.cluster_resources().get("CPU", 0)),
                "ray_start_s": self.start_s,
                "numba_cache_dir": self.cache_dir or "numba's default (beside the modules)"}

    def run(self, tasks: Sequence[Task], pid_dir: str | None):
        self._ready()
        ray = self.ray
        pending = {}
        queue = longest_first(tasks)
        limit = max(1, self.workers)

        def submit():
            while queue and len(pending) < limit:
                t = queue.pop(0)
                pending[self._remote.remote(t.fn, t.args, t.kwargs, t.key, pid_dir)] = t

        submit()
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                ref = done[0]
                t = pending.pop(ref)
                try:
                    outcome = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - the worker died or the task was lost
                    outcome = {"ok": False, "error": _ray_reason(exc), "error_type": type(exc).__name__,
                               "retryable": True, "seconds": None}
                submit()
                yield t, outcome
        finally:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)

    def close(self) -> None:
        if self._thread is not None:
            self._up.wait()                    # a start still under way: let it finish, then stop
        try:
            if self.started:
                self.ray.shutdown()
                self.started = False
        finally:
            if self._thread is not None:
                self._down.set()
                self._thread.join()
                self._thread = None


def _set_sigterm_exit() -> None:
    """What ``ray.init`` does on the main thread: SIGTERM exits through ``sys.exit`` (so that
    the session is shut down by its exit handler)."""
    import signal

    def handler(signum, frame):
        sys.exit(signum)

    with contextlib.suppress(ValueError, OSError):
        if signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
            signal.signal(signal.SIGTERM, handler)


def _ray_reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    first = next((ln for ln in text if ln.strip()), "")
    name = type(exc).__name__
    if "WorkerCrashed" in name or "died" in " ".join(text[:3]).lower():
        return f"worker died ({name}): {first[:300]}"
    return f"{name}: {first[:300]}"


def make_executor(workers: int | None = None, address: str | None = None, tasks: int | None = None,
                  preload: Sequence[str] = (), background: bool = False) -> InProcess | RayExecutor:
    """No flag: in-process; ``workers`` or ``address``: Ray (see :class:`RayExecutor` for
    ``tasks``, ``preload`` and ``background``)."""
    if workers is None and not address:
        return InProcess()
    return RayExecutor(workers=workers, address=address, tasks=tasks, preload=preload, background=background)


# ---------------------------------------------------------------------------------------------
# the runner
# ---------------------------------------------------------------------------------------------
def _write_json(path: Path, doc: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(doc, indent=1, allow_nan=False, default=_default) + "\n")
    os.replace(tmp, path)


def _default(o: Any) -> Any:
    try:
        import numpy as np
        if isinstance(o, np.generic):
            v = o.item()
            return None if isinstance(v, float) and v != v else v
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:       # pragma: no cover
        pass
    return str(o)


def load_state(path: Path, command: str) -> dict:
    """The tasks a previous run with this state file finished (key -> record)."""
    if not path.exists():
        return {}
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise FleetError(f"{path}: not a fleet summary ({exc}); choose another --out") from None
    if not isinstance(doc, dict) or doc.get("fleet_state_version") != STATE_VERSION:
        raise FleetError(f"{path} exists and is not a fleet summary; choose another --out")
    if doc.get("command") != command:
        raise FleetError(f"{path} is the summary of a fleet '{doc.get('command')}' run, not '{command}'; "
                         "choose another --out")
    return {k: r for k, r in (doc.get("tasks") or {}).items() if r.get("status") == "done"}


def run_tasks(tasks: Sequence[Task], executor, state_path: str | Path, command: str,
              progress: bool = True, extra: Mapping[str, Any] | None = None,
              is_done: Callable[[Task, dict], bool] | None = None,
              on_result: Callable[[Task, dict], None] | None = None,
              desc: str | None = None) -> dict:
    """Run ``tasks`` on ``executor``; return (and keep writing) the fleet summary.

    ``is_done(task, record)``: whether a task recorded as done by an earlier run is still done
    (its outputs exist); ``on_result(task, record)``: called in this process after every
    finished task (partial outputs)."""
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise FleetError("task keys must be unique")
    state_path = Path(state_path)
    previous = load_state(state_path, command)
    pid_dir = str(state_path.parent / ".fleet" / "running")
    records: dict[str, dict] = {}
    todo: list[Task] = []
    for t in tasks:
        rec = previous.get(t.key)
        if rec is not None and rec.get("inputs") == _jsonable(t.inputs) and (is_done is None or is_done(t, rec)):
            records[t.key] = {**rec, "resumed": True}
        else:
            records[t.key] = {"status": "pending", "inputs": _jsonable(t.inputs), "attempts": 0, "failures": []}
            if t.cost is not None:
                records[t.key]["estimated_cost"] = float(t.cost)
            todo.append(t)
    t_start = time.perf_counter()
    head = {"fleet_state_version": STATE_VERSION, "command": command, "engine": executor.describe(),
            **(dict(extra) if extra else {})}

    def doc(final: bool) -> dict:
        counts: dict[str, int] = {}
        for r in records.values():
            counts[r["status"]] = counts.get(r["status"], 0) + 1
        done = [r for r in records.values() if r["status"] == "done" and not r.get("resumed")]
        secs = [r["seconds"] for r in done if r.get("seconds") is not None]
        rss = [r["peak_rss_mb"] for r in done if r.get("peak_rss_mb") is not None]
        return {**head, "finished": final and counts.get("pending", 0) == 0,
                "counts": counts, "resumed": sum(1 for r in records.values() if r.get("resumed")),
                "wall_s": time.perf_counter() - t_start,
                "task_seconds_total": sum(secs), "task_seconds_max": max(secs) if secs else None,
                "worker_peak_rss_mb_max": max(rss) if rss else None,
                "compiled_in_workers": sum((r.get("numba") or {}).get("compiled", 0) for r in done),
                "failed": {k: r["reason"] for k, r in records.items() if r["status"] == "failed"},
                "tasks": records}

    _write_json(state_path, doc(False))
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), unit="task", desc=desc or command,
                   file=sys.stderr, mininterval=0.2, dynamic_ncols=True)
    attempts: dict[str, int] = {t.key: 0 for t in todo}
    queue = list(todo)
    try:
        while queue:
            retry: list[Task] = []
            for t, out in executor.run(queue, pid_dir):
                attempts[t.key] += 1
                rec = records[t.key]
                rec["attempts"] = attempts[t.key]
                if out.get("ok"):
                    rec.update({"status": "done", "seconds": out.get("seconds"),
                                "cpu_seconds": out.get("cpu_seconds"), "worker": {
                        "pid": out.get("pid"), "host": out.get("host")}, "peak_rss_mb": out.get("peak_rss_mb"),
                        "numba": out.get("numba"), "result": _jsonable(out.get("result"))})
                    rec.pop("reason", None)
                    if on_result is not None:
                        on_result(t, rec)
                else:
                    rec["failures"].append({"attempt": attempts[t.key], "reason": out.get("error"),
                                            "seconds": out.get("seconds"),
                                            "traceback": out.get("traceback")})
                    can_retry = bool(out.get("retryable")) and attempts[t.key] < MAX_ATTEMPTS
                    rec["reason"] = out.get("error")
                    if can_retry:
                        rec["status"] = "pending"
                        retry.append(t)
                    else:
                        rec["status"] = "failed"
                        if not out.get("retryable"):
                            rec["reason"] = f"{out.get('error')} (not retried: the same input gives the same error)"
                if bar is not None and rec["status"] != "pending":
                    bar.update(1)
                _write_json(state_path, doc(False))
            queue = retry
    finally:
        if bar is not None:
            bar.close()
        final = doc(True)
        _write_json(state_path, final)
    return final


def _jsonable(o: Any) -> Any:
    """A JSON-safe copy: numpy scalars and arrays as Python values, NaN and inf as null."""
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, (str, int, bool)) or o is None:
        return o
    v = _default(o)
    return _jsonable(v) if not isinstance(v, str) or isinstance(o, str) else v
