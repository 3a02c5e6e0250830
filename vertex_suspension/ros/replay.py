"""``vertex-suspension replay BAG [BAG ...] --out DIR``: the live node's code path, offline.

The bags' messages (rosbag2, MCAP or SQLite3; several bags merged in log-time order) go through
the same callbacks as the node's subscriptions (:class:`~.messages.MessageAdapter`) into the same
:class:`~.estimation.vehicle_estimator.VehicleEstimator`, built from the same parameters
(``--params``, default ``config/estimator.yaml`` defaults). DIR receives:

* ``output/``: a rosbag2 bag (MCAP, zstd chunks) with the output topics
  (``/vertex/suspension/*``, ``/diagnostics``) and the input and truth topics copied, so one file
  shows raw against filtered in Foxglove Studio or PlotJuggler;
* ``outputs.csv``: one row per output stamp, ``<name>``, ``<name>:sigma`` and ``<name>:valid``
  columns;
* ``swingarm_angle.png``, ``phi.png``, ``see_force.png``, ``margins.png``;
* ``summary.json``: messages read, used and rejected by reason, resets, the real-time factor
  and, when the bags carry ground truth (``/vertex/truth/*``), the RMSE of each estimate.
"""
from __future__ import annotations

import argparse
import json
from array import array
import math
import sys
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from . import messages as M
from ..estimation.vehicle_estimator import TOPICS, Frame
from ..model.params import CORNER_NAMES, ConfigError

UNITS = {"theta": "rad", "theta_dot": "rad/s", "phi": "rad", "phi_dot": "rad/s", "tau": "N m",
         "actuator_offset": "m", "see_force": "N", "go_force": "N", "actuator_force": "N", "wheel_load": "N"}


@dataclass
class Series:
    """Frames of one output topic as arrays (rows: stamps).

    The rows are stored flat in ``array.array`` columns (stamps, then values, sigmas and
    validity row after row): compact, and nothing the garbage collector has to visit, so a
    long replay's rows do not slow every full collection down."""

    names: list[str] = field(default_factory=list)
    stamps: array = field(default_factory=lambda: array("q"))
    values: array = field(default_factory=lambda: array("d"))
    sigmas: array = field(default_factory=lambda: array("d"))
    valid: array = field(default_factory=lambda: array("b"))

    def add(self, stamp: int, names: Sequence[str], values, sigmas, valid) -> None:
        if not self.names:
            self.names = list(names)
        if names != self.names and list(names) != self.names:
            return          # a layout change (cannot happen with fixed corners): skipped
        n = len(self.names)
        if len(values) != n or len(sigmas) != n or len(valid) != n:
            raise ValueError(f"a frame of {len(values)}/{len(sigmas)}/{len(valid)} entries for {n} names")
        st = int(stamp)
        if type(values) is list and type(sigmas) is list and type(valid) is list:
            # the usual row (a frame's lists): array.fromlist leaves a column as it was when an
            # entry does not convert, and the columns already grown are cut back, so a bad
            # entry changes nothing here either (it raises below, as the conversion's path)
            k = len(self.values)
            try:
                self.values.fromlist(values)
                self.sigmas.fromlist(sigmas)
                self.valid.fromlist(valid)               # bools (numpy bools go the other way)
            except (TypeError, OverflowError):
                del self.values[k:], self.sigmas[k:], self.valid[k:]
            else:
                self.stamps.append(st)
                return
        # convert the whole row first: a bad entry raises before any column grows
        v, s = array("d", values), array("d", sigmas)
        try:
            ok = array("b", valid)               # a list of bools (any int reads as its truth)
        except (TypeError, OverflowError):
            ok = array("b", map(bool, valid))    # numpy bools, other truthy objects
        self.stamps.append(st)
        self.values.extend(v)
        self.sigmas.extend(s)
        self.valid.extend(ok)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        n = len(self.names)
        k = len(self.stamps)
        if not k:
            e = np.zeros((0, n))
            return np.zeros(0, np.int64), e, e.copy(), e.astype(bool)
        return (np.array(self.stamps, np.int64), np.array(self.values, float).reshape(k, n),
                np.array(self.sigmas, float).reshape(k, n), np.array(self.valid, bool).reshape(k, n))

    def column(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        st, v, s, ok = self.arrays()
        if name not in self.names:
            e = np.zeros(0)
            return st[:0], e, e, e.astype(bool)
        j = self.names.index(name)
        return st, v[:, j], s[:, j], ok[:, j]


@dataclass
class ReplayResult:
    outputs: dict[str, Series]
    truth: dict[str, Series]
    raw_theta: dict[str, tuple[array, array]]       #: per corner: stamps [ns], raw encoder angles
    load_cell: dict[str, tuple[array, array]]       #: per corner: stamps [ns], load-cell forces
    summary: dict[str, Any]
    frames: list[Frame]


def frame_sink(result_outputs: dict[str, Series], keep: list[Frame] | None):
    def sink(frames: Sequence[Frame]) -> None:
        for f in frames:
            result_outputs[f.topic].add(f.stamp_ns, f.names, f.values, f.sigmas, f.valid)
            if keep is not None:
                keep.append(f)
    return sink


def _classify(counts: Counter) -> dict[str, dict[str, int]]:
    out: dict[str, dict[str, int]] = {"used": {}, "rejected": {}, "resets": {}, "other": {}}
    for k, v in sorted(counts.items()):
        if ":rejected:" in k:
            out["rejected"][k] = int(v)
        elif k.endswith(":used") or k.endswith(":received"):
            out["used"][k] = int(v)
        elif k.startswith("reset:"):
            out["resets"][k[len("reset:"):]] = int(v)
        else:
            out["other"][k] = int(v)
    return out


def rmse_table(outputs: dict[str, Series], truth: dict[str, Series]) -> dict[str, Any] | None:
    """RMSE of each estimate against the truth at the same stamps (valid estimates only)."""
    if not any(s.stamps for s in truth.values()):
        return None
    table: dict[str, Any] = {}
    for topic, tser in truth.items():
        if not tser.stamps or not outputs[topic].stamps:
            continue
        st_e, ve, se, oke = outputs[topic].arrays()
        st_t, vt, _, _ = tser.arrays()
        idx_e = {int(s): i for i, s in enumerate(st_e)}
        pairs = [(idx_e[int(s)], j) for j, s in enumerate(st_t) if int(s) in idx_e]
        if not pairs:
            continue
        ie = np.array([p[0] for p in pairs])
        it = np.array([p[1] for p in pairs])
        for k, name in enumerate(tser.names):
            if name not in outputs[topic].names:
                continue
            je = outputs[topic].names.index(name)
            ok = oke[ie, je] & np.isfinite(ve[ie, je]) & np.isfinite(vt[it, k])
            n = int(ok.sum())
            q = name.split("/", 1)[1]
            if n == 0:
                table[name] = {"rmse": None, "n": 0, "unit": UNITS.get(q, "")}
                continue
            err = ve[ie[ok], je] - vt[it[ok], k]
            sig = se[ie[ok], je]
            table[name] = {"rmse": float(np.sqrt(np.mean(err**2))), "n": n, "unit": UNITS.get(q, ""),
                           "bias": float(np.mean(err)),
                           "within_2_sigma": float(np.mean(np.abs(err) <= 2.0 * sig))}
    return table


def run_replay(paths: Sequence[str | Path], params: dict[str, Any] | None = None,
               writer: Any = None, progress: bool = True, keep_frames: bool = False) -> ReplayResult:
    """Feed the bags through the node's callbacks; optionally write the output bag."""
    from . import bags
    from . import node_params

    values = params if params is not None else node_params.defaults()
    estimator = node_params.make_estimator(values)
    adapter = M.MessageAdapter(estimator)
    types = bags.rosbags_types()
    inputs = M.input_topics(CORNER_NAMES)
    outputs = {k: Series() for k in TOPICS}
    truth = {k: Series() for k in M.TRUTH_TOPICS}
    truth_topic = {v: k for k, v in M.TRUTH_TOPICS.items()}
    raw_theta: dict[str, tuple[array, array]] = defaultdict(lambda: (array("q"), array("d")))
    load_cell: dict[str, tuple[array, array]] = defaultdict(lambda: (array("q"), array("d")))
    kept: list[Frame] | None = [] if keep_frames else None
    sink = frame_sink(outputs, kept)
    reports: list[bags.BagReport] = []
    by_topic: Counter[str] = Counter()
    diag_period_ns = int(float(values["diagnostics_period"]) * 1e9)
    next_diag: int | None = None
    first_stamp = last_stamp = None
    total = bags.count_messages(paths)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=total, unit="msg", desc="replay", mininterval=0.5, file=sys.stderr,
                   disable=None if total is None or total > 20000 else True)
    wrong_type: dict[str, str] = {}
    # per message: the topic's role looked up once (input type, truth topic, swingarm, load
    # cell), the adapter's callback called directly; the same order of steps as the node's
    swingarm_topic, lc_prefix = M.SWINGARM_TOPIC, M.LOAD_CELL_PREFIX
    counts = estimator.counts
    joint_state_cdr = bags.joint_state_cdr
    dispatch = adapter.dispatch
    stamp_of = M.stamp_ns
    t_wall = time.perf_counter()
    for bm in bags.read_messages(paths, reports=reports):
        topic = bm.topic
        by_topic[topic] += 1
        if bar is not None:
            bar.update(1)
        want = inputs.get(topic)
        if want is not None:
            if bm.msgtype != want:
                # an input topic of another type: never decoded as the input it is not
                counts[f"{topic}:rejected:wrong type {bm.msgtype} (expected {want})"] += 1
                wrong_type[topic] = bm.msgtype
                continue
        elif topic not in truth_topic:
            continue
        if writer is not None:
            writer.write_raw(topic, bm.msgtype, bm.log_ns, bm.raw)
        try:
            msg = bm.decoded          # the fast reader for the input types, else rosbags
        except Exception as exc:  # noqa: BLE001 - an undecodable record is counted, not fatal
            counts[f"{topic}:rejected:cannot deserialise ({type(exc).__name__})"] += 1
            continue
        if want is None:              # a truth topic
            try:
                st, names, vals, sig, ok = M.joint_state_fields(msg)
                truth[truth_topic[topic]].add(st, names, vals, sig, ok)
            except Exception as exc:  # noqa: BLE001 - a malformed truth record is counted, not fatal
                counts[f"{topic}:rejected:malformed truth ({type(exc).__name__})"] += 1
            continue
        if topic == swingarm_topic:
            try:
                st = stamp_of(msg.header)
                pos = msg.position
                if type(pos) is np.ndarray and pos.dtype == np.float64 and pos.ndim == 1:
                    pos = pos.tolist()           # the same floats (float(v) of each)
                for n, v in zip(msg.name, pos):
                    col = raw_theta[str(n)]
                    col[0].append(st)
                    col[1].append(float(v))
            except Exception:  # noqa: BLE001 - the adapter counts it
                pass
        elif topic.startswith(lc_prefix):
            try:
                c = topic[len(lc_prefix):]
                load_cell[c][0].append(stamp_of(msg.header))
                load_cell[c][1].append(float(msg.wrench.force.x))
            except Exception:  # noqa: BLE001
                pass
        frames = dispatch(topic, msg)
        if not frames:
            continue
        sink(frames)
        stamp = frames[0].stamp_ns
        first_stamp = stamp if first_stamp is None else first_stamp
        last_stamp = stamp
        if writer is not None:
            # the frames' JointState bytes written as they are (the typestore's bytes, without a
            # message object per frame: bags.joint_state_cdr)
            for f in frames:
                writer.write_raw(M.OUTPUT_TOPICS[f.topic], M.JOINT_STATE, bm.log_ns,
                                 joint_state_cdr(f.stamp_ns, f.names, f.values, f.sigmas,
                                                 [1.0 if v else 0.0 for v in f.valid]))
        if next_diag is None or stamp >= next_diag or stamp < next_diag - 2 * diag_period_ns:
            next_diag = stamp + diag_period_ns
            if writer is not None:
                writer.write(M.DIAGNOSTICS_TOPIC, M.DIAGNOSTIC_ARRAY, bm.log_ns,
                             M.diagnostic_array(types, stamp, estimator.health(stamp)))
    wall = time.perf_counter() - t_wall
    if bar is not None:
        bar.close()
    duration = (last_stamp - first_stamp) * 1e-9 if first_stamp is not None else 0.0
    health = estimator.health(last_stamp) if last_stamp is not None else {}
    summary = {
        "synthetic": any(bags.is_synthetic(r.custom_data) for r in reports),
        "bags": [r.as_dict() for r in reports],
        "complete": all(r.complete for r in reports),
        "messages": {"read": int(sum(by_topic.values())), "by_topic": dict(sorted(by_topic.items()))},
        "counts": _classify(estimator.counts),
        "corners": {c: {k: v for k, v in h.items()} for c, h in health.items() if c != "vehicle"},
        "output_frames": {k: len(s.stamps) for k, s in outputs.items()},
        "data_duration_s": duration,
        "wall_s": wall,
        "real_time_factor": duration / wall if wall > 0 else None,
        "rmse": rmse_table(outputs, truth),
        # every input message: received by the estimator and admitted, rejected (reason) or a
        # reset; "unaccounted" is always empty (a message without an outcome would be a bug)
        "inputs": estimator.ledger.as_dict(),
        "unaccounted": estimator.ledger.unaccounted(),
        "crc_errors": int(sum(r.crc_errors for r in reports)),
        "damaged_chunks": int(sum(r.damaged_chunks for r in reports)),
    }
    summary["no_usable_input"] = _no_usable_input(summary, by_topic, inputs, wrong_type)
    return ReplayResult(outputs, truth, dict(raw_theta), dict(load_cell), summary, kept or [])


def _no_usable_input(summary: dict[str, Any], by_topic: Counter, inputs: dict[str, str],
                     wrong_type: dict[str, str]) -> str:
    """'' when the bags gave the estimator something to estimate from, else why not (one line)."""
    admitted = summary["inputs"].get("swingarm", {}).get("admitted", 0) + \
        summary["inputs"].get("swingarm", {}).get("reset", 0)
    if admitted and any(summary["output_frames"].values()):
        return ""
    if M.SWINGARM_TOPIC in wrong_type:
        return (f"no usable input: {M.SWINGARM_TOPIC} has type {wrong_type[M.SWINGARM_TOPIC]}, "
                f"expected {inputs[M.SWINGARM_TOPIC]}")
    present = sorted(t for t in by_topic if t in inputs)
    if M.SWINGARM_TOPIC not in by_topic:
        topics = ", ".join(sorted(by_topic)[:6]) or "none"
        return (f"no usable input: no {M.SWINGARM_TOPIC} messages (input topics found: "
                f"{', '.join(present) or 'none'}; topics in the bag: {topics})")
    rejected = summary["inputs"].get("swingarm", {}).get("rejected", {})
    why = ", ".join(f"{k} x{v}" for k, v in list(rejected.items())[:3]) or "no estimate produced"
    return f"no usable input: every {M.SWINGARM_TOPIC} message was rejected ({why})"


# -- files --------------------------------------------------------------------------------------
def write_csv(path: Path, outputs: dict[str, Series]) -> int:
    blocks, header = [], ["stamp_ns", "t_s"]
    stamps = None
    for topic in TOPICS:
        st, v, s, ok = outputs[topic].arrays()
        if stamps is None:
            stamps = st
        if len(st) != len(stamps) or not np.array_equal(st, stamps):
            continue
        for j, n in enumerate(outputs[topic].names):
            header += [n, f"{n}:sigma", f"{n}:valid"]
        blocks.append(np.column_stack([np.column_stack([v[:, j], s[:, j], ok[:, j]]) for j in range(v.shape[1])])
                      if v.shape[1] else np.zeros((len(st), 0)))
    stamps = stamps if stamps is not None else np.zeros(0, np.int64)
    data = np.column_stack(blocks) if blocks else np.zeros((len(stamps), 0))
    t = (stamps - stamps[0]) * 1e-9 if len(stamps) else np.zeros(0)
    with path.open("w") as fh:
        fh.write(",".join(header) + "\n")
        body = np.column_stack([t, data]) if len(stamps) else np.zeros((0, 1 + data.shape[1]))
        for st, row in zip(stamps, body):
            fh.write(f"{int(st)}," + ",".join("nan" if not math.isfinite(x) else f"{x:.10g}" for x in row) + "\n")
    return len(stamps)


def write_plots(outdir: Path, res: ReplayResult) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    est, forces, margins, vehicle = (res.outputs["estimates"], res.outputs["forces"], res.outputs["margins"],
                                     res.outputs["vehicle"])
    if not est.stamps:
        return []
    t0 = est.stamps[0]
    sec = lambda st: (np.asarray(st, np.int64) - t0) * 1e-9  # noqa: E731
    corners = [c for c in CORNER_NAMES if f"{c}/theta" in est.names]
    synth = " (SYNTHETIC data)" if res.summary.get("synthetic") else ""
    files = []

    def masked(v, ok):
        v = np.array(v, float)
        v[~np.asarray(ok, bool)] = np.nan
        return v

    def truth_col(topic, name):
        s = res.truth.get(topic)
        if s is None or name not in s.names:
            return None
        st, v, _, _ = s.column(name)
        return sec(st), v

    def quantity_plot(fname, series, topic, q, scale, unit, title, band=True, extra=None):
        fig, axes = plt.subplots(len(corners), 1, figsize=(11, 2.4 * len(corners)), sharex=True, squeeze=False)
        for ax, c in zip(axes[:, 0], corners):
            st, v, s, ok = series.column(f"{c}/{q}")
            t = sec(st)
            if extra:
                extra(ax, c)
            vm = masked(v, ok) * scale
            ax.plot(t, vm, lw=1.0, color="C0", label="estimate (valid)")
            if band:
                ax.fill_between(t, vm - 2 * s * scale, vm + 2 * s * scale, color="C0", alpha=0.25, lw=0,
                                label="±2σ")
            tc = truth_col(topic, f"{c}/{q}")
            if tc is not None:
                ax.plot(tc[0], tc[1] * scale, "--", lw=0.9, color="k", label="truth")
            ax.set_ylabel(f"{c} [{unit}]")
            ax.grid(alpha=0.3)
        axes[0, 0].legend(loc="upper right", fontsize=8, ncol=4)
        axes[-1, 0].set_xlabel("time [s]")
        fig.suptitle(title + synth)
        fig.tight_layout()
        fig.savefig(outdir / fname, dpi=90)
        plt.close(fig)
        files.append(fname)

    def raw_theta(ax, c):
        st, v = res.raw_theta.get(c, ([], []))
        if st:
            ax.plot(sec(st), np.degrees(v), ".", ms=1.5, color="0.55", label="encoder (raw, with glitches)")

    quantity_plot("swingarm_angle.png", est, "estimates", "theta", np.degrees(1.0), "deg",
                  "Swingarm angle θ: raw encoder and filtered", band=True, extra=raw_theta)
    quantity_plot("phi.png", est, "estimates", "phi", np.degrees(1.0), "deg", "Transfer-lever angle φ")

    def load_cell(ax, c):
        st, v = res.load_cell.get(c, ([], []))
        if st:
            ax.plot(sec(st), np.asarray(v), ".", ms=1.5, color="C3", alpha=0.5, label="load cell")

    quantity_plot("see_force.png", forces, "forces", "see_force", 1.0, "N",
                  "SEE / load-cell force (tension +) with its ±2σ band", extra=load_cell)

    names = ("sag_margin", "actuator_margin", "tension_margin", "travel_margin_low", "travel_margin_high")
    units = ("N m", "N", "N", "deg", "deg")
    scales = (1.0, 1.0, 1.0, np.degrees(1.0), np.degrees(1.0))
    fig, axes = plt.subplots(len(names) + 1, 1, figsize=(11, 2.2 * (len(names) + 1)), sharex=True)
    for ax, q, unit, sc in zip(axes, names, units, scales):
        for k, c in enumerate(corners):
            st, v, s, ok = margins.column(f"{c}/{q}")
            ax.plot(sec(st), masked(v, ok) * sc, lw=1.0, color=f"C{k}", label=c)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(f"{q}\n[{unit}]", fontsize=8)
        ax.grid(alpha=0.3)
    st, v, s, ok = vehicle.column("vehicle/tipover_margin")
    axes[-1].plot(sec(st), np.degrees(masked(v, ok)), lw=1.0, color="k", label="tip-over")
    axes[-1].set_ylabel("tip-over margin\n[deg]", fontsize=8)
    axes[-1].grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=4)
    axes[-1].set_xlabel("time [s]  (gaps: margin invalid)")
    fig.suptitle("Margins for the leveling controller (valid samples only)" + synth)
    fig.tight_layout()
    fig.savefig(outdir / "margins.png", dpi=90)
    plt.close(fig)
    files.append("margins.png")
    return files


#: exit codes of ``vertex-suspension replay`` (2, a configuration error, is the command line's)
EXIT_OK, EXIT_DAMAGED, EXIT_NO_INPUT, EXIT_FAILED = 0, 1, 3, 4


def cmd_replay(paths: Sequence[str], out: str, params: str | None = None, progress: bool = True,
               plots: bool = True, csv: bool = True) -> int:
    """Replay, write DIR; returns 0, 1 (a bag was damaged: what could be read was replayed and
    written), 3 (no usable input, with the reason) or 4 (the output could not be written).
    Every problem is one line on stderr, never a traceback."""
    from . import bags
    from . import node_params

    outdir = Path(out)
    for p in paths:
        if not bags.bag_dir(p).exists():
            raise ConfigError(f"{p}: no such bag")
    values = node_params.load_yaml(params) if params else node_params.defaults()
    out_bag = outdir / "output"
    if out_bag.exists():
        raise ConfigError(f"{out_bag} exists already; choose an empty --out directory")
    try:
        outdir.mkdir(parents=True, exist_ok=True)
        return _replay_to(paths, outdir, out_bag, values, progress, plots, csv)
    except (OSError, bags.BagError) as exc:
        print(f"vertex-suspension replay: error: {bags._one_line(exc)}", file=sys.stderr)
        return EXIT_FAILED


def _replay_to(paths: Sequence[str], outdir: Path, out_bag: Path, values: dict[str, Any], progress: bool,
               plots: bool, csv: bool) -> int:
    from . import bags

    src_custom = {}
    for p in paths:
        try:
            src_custom.update(bags.custom_data(p))
        except bags.BagError:
            pass                  # reported by the reader, which reads the storage without it
    custom = {"description": "vertex_suspension replay output: the estimator's topics, with the input and "
                             "truth topics copied", "generator": "vertex_suspension.ros.replay",
              "source_bags": ",".join(Path(p).name for p in paths)}
    if bags.is_synthetic(src_custom):
        custom["synthetic"] = "true"
        custom["description"] = "SYNTHETIC input data. " + custom["description"]
    with bags.BagWriter(out_bag, custom) as w:
        res = run_replay(paths, values, writer=w, progress=progress)
    res.summary["outputs"] = {"bag": "output", "bag_bytes": bags.bag_size(out_bag)}
    if csv:
        rows = write_csv(outdir / "outputs.csv", res.outputs)
        res.summary["outputs"]["csv"] = "outputs.csv"
        res.summary["outputs"]["csv_rows"] = rows
    if plots:
        res.summary["outputs"]["plots"] = write_plots(outdir, res)
    (outdir / "summary.json").write_text(json.dumps(res.summary, indent=2, allow_nan=False,
                                                    default=lambda o: None) + "\n")
    s = res.summary
    rtf = s["real_time_factor"]
    print(f"replayed {s['messages']['read']} messages ({s['data_duration_s']:.1f} s of data) at "
          f"{rtf if rtf is None else round(rtf, 1)}x real time -> {outdir}/summary.json, {outdir}/*.png, "
          f"{outdir}/output")
    bad = [b for b in s["bags"] if not b["complete"]]
    for b in bad:
        print(f"vertex-suspension replay: WARNING: {b['error'] or 'incomplete'}", file=sys.stderr)
    if s["no_usable_input"]:
        print(f"vertex-suspension replay: error: {s['no_usable_input']}", file=sys.stderr)
        return EXIT_NO_INPUT
    return EXIT_DAMAGED if bad else EXIT_OK


def add_parser(sub: argparse._SubParsersAction) -> None:
    sp = sub.add_parser("replay", help="run the live node's estimator over rosbag2 bags (MCAP/SQLite3)")
    sp.add_argument("bags", nargs="+", metavar="BAG", help="rosbag2 bag directories (merged in log-time order)")
    sp.add_argument("--out", required=True, help="output directory")
    sp.add_argument("--params", help="parameter file in ros__parameters form (default: the node's defaults, "
                                     "as in config/estimator.yaml)")
    sp.add_argument("--no-progress", action="store_true")
    sp.add_argument("--no-plots", action="store_true")
    sp.add_argument("--no-csv", action="store_true")
    sp.set_defaults(handler=lambda a: cmd_replay(a.bags, a.out, a.params, not a.no_progress, not a.no_plots,
                                                 not a.no_csv))
