"""The commands' independent tasks, and what a fleet run writes.

* ``replay`` of many bags: one task per bag, its own output folder under ``--out`` named after
  the bag (the serial replay's files), the fleet ``summary.json`` at the top;
* ``blindtest``: one task per trial (:func:`~vertex_suspension.diagnosis.blindtest.run_trial`),
  the trials drawn exactly as the serial run draws them, so the same seed gives the same trials;
* ``design``: one task per vehicle weight, the per-weight results joined into the serial
  command's ``design.json``;
* a fleet manifest for ``diagnose`` / ``identify``: one task per rover and corner
  (:mod:`.manifest`, :mod:`.report`).

Every task writes into a hidden ``.<name>.partial`` folder and renames it when it is complete,
so a folder named after a task holds finished output only.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path
from typing import Mapping, Sequence

from ...model.params import ConfigError
from .runner import Task, run_tasks

SUMMARY = "summary.json"


def _fresh(final: Path) -> Path:
    tmp = final.with_name(f".{final.name}.partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    return tmp


@contextlib.contextmanager
def _partial(tmp: Path):
    """A failed task leaves no partial folder behind."""
    try:
        yield
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _commit(tmp: Path, final: Path) -> None:
    if final.exists():            # left by a run that ended before recording the task as done
        shutil.rmtree(final)
    os.replace(tmp, final)


def check_out_dir(out: Path) -> None:
    """A fleet writes into an empty directory, or resumes the fleet run that wrote it."""
    if out.exists() and any(out.iterdir()) and not (out / SUMMARY).exists():
        raise ConfigError(f"{out} is not empty and holds no fleet {SUMMARY}; choose an empty --out "
                          "(or the --out of an earlier fleet run, to resume it)")


# ---------------------------------------------------------------------------------------------
# replay: one task per bag
# ---------------------------------------------------------------------------------------------
def bag_names(paths: Sequence[str]) -> list[str]:
    """Output folder names: each bag's name, with as many parent folders as make them unique
    (``day1/run`` and ``day2/run`` become ``day1__run`` and ``day2__run``)."""
    parts = [Path(os.path.abspath(p)).parts for p in paths]
    if len(set(parts)) != len(parts):
        dup = sorted({p for p in paths if paths.count(p) > 1})
        raise ConfigError(f"a bag is listed twice: {', '.join(dup)}")
    depth = 1
    while True:
        names = ["__".join(p[-depth:]) for p in parts]
        if len(set(names)) == len(names):
            return names
        depth += 1


class NoUsableInput(ValueError):
    """The bag holds nothing the estimator can use (the serial replay's exit 3)."""


def replay_bag(bag: str, outdir: str, params: str | None = None, plots: bool = True, csv: bool = True) -> dict:
    """Replay one bag alone into ``outdir`` (the serial command's files); a headline back.

    A damaged bag replayed up to the damage is done, with ``complete: false`` and the reason;
    a bag with no usable input fails (not retried); an output that could not be written fails
    as an ``OSError`` (retried once)."""
    from ...ros.replay import EXIT_FAILED, EXIT_NO_INPUT, cmd_replay

    final = Path(outdir)
    tmp = _fresh(final)
    with _partial(tmp):
        rc = cmd_replay([bag], str(tmp), params, progress=False, plots=plots, csv=csv)
        if rc == EXIT_FAILED:       # a full or failing disk: a retry may find it writable
            raise OSError(f"the replay's output could not be written (exit {rc})")
        s = json.loads((tmp / "summary.json").read_text())
        bad = [b.get("error") for b in s.get("bags", []) if not b.get("complete", True)]
        if rc == EXIT_NO_INPUT or s.get("no_usable_input"):
            raise NoUsableInput("; ".join(str(x) for x in [s.get("no_usable_input"), *bad] if x))
    _commit(tmp, final)
    return {"folder": final.name, "exit_code": rc, "complete": bool(s.get("complete")),
            "warning": "; ".join(str(e) for e in bad) or None, "synthetic": bool(s.get("synthetic")),
            "messages_read": s["messages"]["read"], "data_duration_s": s.get("data_duration_s"),
            "replay_wall_s": s.get("wall_s"), "real_time_factor": s.get("real_time_factor")}


def cmd_replay_fleet(paths: Sequence[str], out: str, params: str | None, executor, progress: bool = True,
                     plots: bool = True, csv: bool = True) -> int:
    from ...ros import bags, node_params

    outdir = Path(out)
    missing = [p for p in paths if not bags.bag_dir(p).exists()]
    if missing:
        raise ConfigError(f"no such bag: {', '.join(missing)}")
    if params:
        node_params.load_yaml(params)          # a bad parameter file fails here, not in every task
    check_out_dir(outdir)
    names = bag_names(list(paths))
    tasks = [Task(n, replay_bag, (os.path.abspath(p), str(outdir / n)),
                  {"params": os.path.abspath(params) if params else None, "plots": plots, "csv": csv},
                  inputs={"bag": os.path.abspath(p), "params": os.path.abspath(params) if params else None,
                          "plots": plots, "csv": csv})
             for n, p in zip(names, paths)]
    synthetic = False
    for p in paths:
        try:
            synthetic = synthetic or bags.is_synthetic(bags.custom_data(p))
        except Exception:  # noqa: BLE001 - an unreadable bag fails in its own task
            pass
    doc = run_tasks(tasks, executor, outdir / SUMMARY, "replay", progress=progress,
                    is_done=lambda t, rec: (outdir / t.key / "summary.json").exists(), desc="replay (bags)",
                    extra={"synthetic_data": synthetic})
    incomplete = {k: r["result"]["warning"] for k, r in doc["tasks"].items()
                  if r["status"] == "done" and not r["result"]["complete"]}
    _report(doc, outdir, incomplete)
    return 0 if not doc["failed"] and not incomplete else 1


def _report(doc: dict, outdir: Path, incomplete: dict | None = None) -> None:
    import sys
    c = doc["counts"]
    print(f"{doc['command']}: {c.get('done', 0)} of {len(doc['tasks'])} tasks done ({doc['resumed']} resumed), "
          f"{c.get('failed', 0)} failed, in {doc['wall_s']:.1f} s on {doc['engine']['kind']}"
          f"{' x' + str(doc['engine'].get('workers')) if doc['engine'].get('workers') else ''} "
          f"-> {outdir / SUMMARY}")
    for k, reason in doc["failed"].items():
        print(f"vertex-suspension {doc['command']}: FAILED {k}: {reason}", file=sys.stderr)
    for k, w in (incomplete or {}).items():
        print(f"vertex-suspension {doc['command']}: WARNING {k}: {w}", file=sys.stderr)


# ---------------------------------------------------------------------------------------------
# blindtest: one task per trial
# ---------------------------------------------------------------------------------------------
#: CPU seconds of one blind-test trial on the short protocol (``--small``): effect-free, and with
#: each effect injected alone (one trial each, seed 7, this package's trial code; measured with
#: ``time.process_time`` in one process, so the machine's load does not enter). Only their ratios
#: are used: they order a run's trials, the costliest first, so that two workers end together.
TRIAL_CPU_S = {"none": 30.3, "geometry": 86.1, "compliance": 47.9, "backlash": 43.6, "friction": 43.2,
               "stiction": 40.5, "damping": 40.4, "damping_angle": 39.4, "mass": 34.6, "spring": 32.5,
               "load_cell_drift": 28.0, "encoder_offset": 27.5, "load_cell_offset": 26.1, "time_skew": 25.9,
               "load_cell_scale": 25.5, "encoder_scale": 25.4}


def _protocol_s(pr) -> float:
    """A protocol's recorded length (s): the sweep and the impulses."""
    return float(pr.sweep_cycles * pr.sweep_period
                 + len(pr.impulse_angles_deg) * (pr.pre + pr.post + max(pr.duration_range)))


def trial_cost(spec, train, hold) -> float:
    """The estimated CPU seconds of a trial, before it runs: the effect-free trial's plus, per
    injected effect, what that effect added (or saved) in :data:`TRIAL_CPU_S` (an effect not
    listed there: the median effect), scaled by the protocols' length against the short
    protocol's. Combinations are estimated as the sum of their effects' shares, an assumption
    no measurement here has checked."""
    from ...diagnosis import generate as G

    labels = list(spec.get("effects", []) if isinstance(spec, Mapping) else spec)
    base = TRIAL_CPU_S["none"]
    effects = sorted(v for k, v in TRIAL_CPU_S.items() if k != "none")
    typical = effects[len(effects) // 2] if effects else base
    cost = max(0.1 * base, base + sum(TRIAL_CPU_S.get(e, typical) - base for e in labels))
    scale = (_protocol_s(train) + _protocol_s(hold)) / (_protocol_s(G.SMALL_TRAIN) + _protocol_s(G.SMALL_HOLDOUT))
    return cost * scale


def blindtest_fleet(p, trials: int, seed: int, out: str | Path, executor, train=None, hold=None,
                    effects: Sequence[str] | None = None, levels: tuple[float, float] = (0.0, 1.0),
                    progress: bool = True, combos: int = 1, inject: Sequence[str] | None = None,
                    longest_first: bool = True) -> dict:
    """The blind test with one task per trial (:func:`~vertex_suspension.diagnosis.blindtest.trial`),
    the trials and their seeds drawn exactly as the serial :func:`~.blindtest.run` draws them;
    ``blindtest.json`` / ``.md`` as the serial run writes them (rewritten as trials finish, in
    the serial run's order), the fleet ``summary.json`` beside them. The workers take the trials
    with the largest estimated cost (:func:`trial_cost`) first; ``longest_first=False``: in the
    serial run's order (the benchmark's comparison)."""
    import numpy as np

    from ...diagnosis import blindtest
    from ...diagnosis import generate as G

    train = train or G.TRAIN
    hold = hold or G.HOLDOUT
    out = Path(out)
    check_out_dir(out)
    rng = np.random.default_rng(seed)
    effs = list(inject) if inject else blindtest.all_effects()
    sched = blindtest.schedule(trials, rng, effs, combos)
    settings = blindtest.default_settings(params=p, train=train, hold=hold, effects=effects, keep=False,
                                          levels=tuple(levels))
    seeds = [int(rng.integers(0, 2**31)) for _ in sched]
    width = max(3, len(str(len(sched))))
    tasks = [Task(f"trial_{i:0{width}d}", blindtest.trial, (spec, sd, settings),
                  inputs={"index": i, "spec": list(spec) if not isinstance(spec, str) else spec, "seed": sd,
                          "settings": repr(settings)},
                  cost=trial_cost(spec, train, hold) if longest_first else None)
             for i, (spec, sd) in enumerate(zip(sched, seeds))]
    order = {t.key: i for i, t in enumerate(tasks)}
    done: dict[str, dict] = {}

    def summary(results):
        return {**blindtest.summarise(results, effs), "seed": seed, "combos": combos}

    def write(_t=None, rec=None) -> None:
        if rec is not None:
            done[_t.key] = rec["result"]
        results = [done[k] for k in sorted(done, key=order.__getitem__)]
        blindtest._write(out, summary(results), results)

    doc = run_tasks(tasks, executor, out / SUMMARY, "blindtest", progress=progress, on_result=write,
                    extra={"trials": trials, "seed": seed, "synthetic_data": True}, desc="blind test (trials)")
    for k, r in doc["tasks"].items():
        if r["status"] == "done":
            done[k] = r["result"]
    write()
    _report(doc, out)
    results = [done[k] for k in sorted(done, key=order.__getitem__)]
    return {**summary(results), "results": results, "fleet": doc}


# ---------------------------------------------------------------------------------------------
# design: one task per weight
# ---------------------------------------------------------------------------------------------
def design_weight(config: str | None, corner: str, wheel_moment: str, weight: float, grid: str) -> dict:
    """``design.json`` of one weight (the serial command's search and summary)."""
    from ...model.params import load_config
    from ..design import compute as D

    p = load_config(config).corner(corner)
    space = D.DesignSpace.small() if grid == "small" else D.DesignSpace()
    res = D.search(p, space, [weight], wheel_moment)
    springs_only = D.search(p, D.as_built_lever_space(space), [weight], wheel_moment)
    return D.summary(p, res, springs_only)


PER_WEIGHT = ("weights_lbf", "single_rate", "dual_rate", "as_built")


def join_design(docs: Sequence[dict]) -> dict:
    """One ``design.json`` from per-weight documents (in weight order)."""
    out = json.loads(json.dumps(docs[0]))
    for key in PER_WEIGHT:
        out[key] = [x for d in docs for x in d[key]]
    out["stable_without_actuator_limit"] = {k: [x for d in docs for x in d["stable_without_actuator_limit"][k]]
                                            for k in docs[0]["stable_without_actuator_limit"]}
    if "as_built_lever" in out:
        out["as_built_lever"] = {k: [x for d in docs for x in d["as_built_lever"][k]]
                                 for k in docs[0]["as_built_lever"]}
    out["seconds"] = round(sum(d["seconds"] for d in docs), 2)
    return out


def cmd_design_fleet(config: str | None, out: str, corner: str, wheel_moment: str,
                     weights: Sequence[float] | None, grid: str, executor, progress: bool = True) -> int:
    from ...model.params import load_config
    from ..design import compute as D
    from ..design.report import write_outputs

    load_config(config).corner(corner)              # a bad configuration fails here, once
    if wheel_moment not in D.WHEEL_MOMENTS:
        raise ConfigError(f"unknown wheel moment {wheel_moment!r}; choose from {D.WHEEL_MOMENTS}")
    ws = [float(w) for w in (weights if weights is not None else D.weights_default())]
    outdir = Path(out)
    check_out_dir(outdir)
    cfg = os.path.abspath(config) if config else None
    tasks = [Task(f"weight_{w:g}", design_weight, (cfg, corner, wheel_moment, w, grid),
                  inputs={"config": cfg, "corner": corner, "wheel_moment": wheel_moment, "weight_lbf": w,
                          "grid": grid}) for w in ws]
    doc = run_tasks(tasks, executor, outdir / SUMMARY, "design", progress=progress, desc="design (weights)")
    if not doc["failed"]:
        write_outputs(join_design([doc["tasks"][t.key]["result"] for t in tasks]), outdir)
        print(f"wrote {outdir / 'design.json'}")
    _report(doc, outdir)
    return 0 if not doc["failed"] else 1
