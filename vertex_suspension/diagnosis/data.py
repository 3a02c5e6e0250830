"""Data the diagnosis works on, and the adapters that build it.

Two kinds of measurement (chapter 4):

* :class:`SweepData` - quasi-static: the load-cell force against the swingarm angle over a
  height sweep, with the velocity (its sign splits the hysteresis). The 100 Hz streams are
  cleaned of the logger's spurious samples (the dissertation's offline rule) and averaged in
  blocks of ``block`` seconds; ``sigma`` is the noise of one block mean, estimated from the
  scatter inside the blocks.
* :class:`ImpulseRun` - dynamic: the swingarm angle after one obstacle impulse, in a window
  from shortly before the impulse (found in the data) to ``post`` seconds after it. The
  actuator holds its length; ``theta0`` is the rest angle before the impulse.

Adapters: :func:`from_recording` (a :class:`~vertex_suspension.sim.synthetic.Recording`) and
:func:`from_bag` (a rosbag2 bag with the rover's topics, read by :mod:`vertex_suspension.ros.bags`).
Neither reads anything but the sensor streams: labels of injected effects that a synthetic
bag may carry are never looked at.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..estimation.glitch import ENCODER_LSB, offline_filter
from ..interfaces import ACTUATOR_TOPIC, JOINT_STATE, SWINGARM_TOPIC, WRENCH_STAMPED, load_cell_topic, ns_to_s, s_to_ns


@dataclass
class SweepData:
    name: str
    t: np.ndarray               #: block centre [s]
    theta: np.ndarray           #: [rad]
    theta_dot: np.ndarray       #: [rad/s]
    force: np.ndarray           #: load cell, tension positive [N]
    sigma: float                #: noise of one block mean [N]
    corner: str = "fr"
    synthetic: bool = False
    meta: dict[str, Any] = field(default_factory=dict)
    #: the drive-reported actuator length, block-averaged like the force [m] (NaN where a block
    #: holds too few drive samples); None: no drive stream read
    drive: np.ndarray | None = None
    drive_rate: np.ndarray | None = None   #: its slope in each block [m/s]
    drive_sigma: float | None = None       #: noise of one block mean of the drive length [m]

    @property
    def n(self) -> int:
        return int(self.t.size)

    def part(self, mask: np.ndarray, name: str, meta: dict | None = None) -> "SweepData":
        """The blocks selected by ``mask`` (the drive stream with them)."""
        def sel(a):
            return None if a is None else a[mask]
        return SweepData(name, self.t[mask], self.theta[mask], self.theta_dot[mask], self.force[mask], self.sigma,
                         self.corner, self.synthetic, dict(self.meta if meta is None else meta),
                         sel(self.drive), sel(self.drive_rate), self.drive_sigma)


@dataclass
class ImpulseRun:
    name: str
    t: np.ndarray               #: [s] from the window start
    theta: np.ndarray           #: [rad]
    theta0: float               #: rest angle before the impulse [rad]
    onset: float                #: impulse start found in the data [s from the window start]
    sigma: float                #: angle noise [rad]
    corner: str = "fr"
    synthetic: bool = False
    meta: dict[str, Any] = field(default_factory=dict)
    load_cell: bool = False     #: the corner had the load cell in place of its SEE

    @property
    def n(self) -> int:
        return int(self.t.size)


@dataclass
class Dataset:
    sweeps: list[SweepData] = field(default_factory=list)
    impulses: list[ImpulseRun] = field(default_factory=list)

    @property
    def synthetic(self) -> bool:
        return any(s.synthetic for s in self.sweeps) or any(r.synthetic for r in self.impulses)

    def __add__(self, other: "Dataset") -> "Dataset":
        return Dataset(self.sweeps + other.sweeps, self.impulses + other.impulses)

    def describe(self) -> str:
        parts = [f"{len(self.sweeps)} sweep(s) ({sum(s.t[-1] - s.t[0] for s in self.sweeps):.0f} s)"
                 if self.sweeps else "no sweep", f"{len(self.impulses)} impulse run(s)"]
        return ", ".join(parts) + (" - SYNTHETIC" if self.synthetic else "")


# ---------------------------------------------------------------------------------------------
def clean_encoder(t: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop the logger's spurious samples (dissertation 4.1.3.1 rule, factor 3)."""
    t = np.asarray(t, float)
    theta = np.asarray(theta, float)
    order = np.argsort(t, kind="stable")
    t, theta = t[order], theta[order]
    bad = offline_filter(theta)
    return t[~bad], theta[~bad]


def sweep_from_streams(name: str, t_enc, theta, t_lc, force, corner: str = "fr", synthetic: bool = False,
                       block: float = 0.2, meta: dict | None = None, t_act=None, d_act=None) -> SweepData:
    """Block-averaged load-cell force against the (cleaned) swingarm angle; with the drive's
    stream (``t_act``, ``d_act``) also the drive-reported actuator length in the same blocks."""
    te, th = clean_encoder(t_enc, theta)
    t_lc = np.asarray(t_lc, float)
    force = np.asarray(force, float)
    ok = (t_lc >= te[0]) & (t_lc <= te[-1]) & np.isfinite(force)
    t_lc, force = t_lc[ok], force[ok]
    idx = np.floor((t_lc - t_lc[0]) / block).astype(int)
    th_at = np.interp(t_lc, te, th)
    nb = idx.max() + 1
    cnt = np.bincount(idx, minlength=nb)
    keep = cnt >= max(3, int(0.5 * block * 100))
    tb, thb, wb, fb, sd = [], [], [], [], []
    for b in np.nonzero(keep)[0]:
        sel = idx == b
        tt, aa, ff = t_lc[sel], th_at[sel], force[sel]
        tc = tt - tt.mean()
        slope = float(np.dot(tc, aa - aa.mean()) / max(np.dot(tc, tc), 1e-12))
        tb.append(tt.mean())
        thb.append(aa.mean())
        wb.append(slope)
        fb.append(ff.mean())
        # within-block scatter of the force about a line (the force moves with the angle)
        A = np.vstack([np.ones_like(tc), tc]).T
        res = ff - A @ np.linalg.lstsq(A, ff, rcond=None)[0]
        sd.append(np.sqrt(np.sum(res**2) / max(len(ff) - 2, 1)) / np.sqrt(len(ff)))
    sigma = float(np.median(sd))
    out = SweepData(name, np.array(tb), np.array(thb), np.array(wb), np.array(fb), sigma, corner,
                    synthetic, dict(meta or {}, block_s=block))
    if t_act is not None and d_act is not None and np.size(t_act) >= 2:
        out.drive, out.drive_rate, out.drive_sigma = _drive_blocks(np.asarray(t_act, float), np.asarray(d_act, float),
                                                                   t_lc, idx, np.nonzero(keep)[0])
    return out


def _drive_blocks(t_act: np.ndarray, d_act: np.ndarray, t_lc: np.ndarray, idx: np.ndarray, blocks: np.ndarray):
    """Block means and slopes of the drive-reported length over the force blocks (its own
    samples inside each block's time span; NaN where fewer than 5) and the noise of a block
    mean (the median within-block scatter about the line, over sqrt(n))."""
    ok = np.isfinite(t_act) & np.isfinite(d_act)
    order = np.argsort(t_act[ok], kind="stable")
    ta, da = t_act[ok][order], d_act[ok][order]
    mean, rate, sd = [], [], []
    for b in blocks:
        tt = t_lc[idx == b]
        sel = (ta >= tt[0]) & (ta <= tt[-1])
        if sel.sum() < 5:
            mean.append(np.nan)
            rate.append(np.nan)
            continue
        x, y = ta[sel], da[sel]
        xc = x - x.mean()
        k = float(np.dot(xc, y - y.mean()) / max(np.dot(xc, xc), 1e-12))
        mean.append(float(y.mean() + k * (tt.mean() - x.mean())))   # at the force block's centre
        rate.append(k)
        res = y - y.mean() - k * xc
        sd.append(np.sqrt(np.sum(res**2) / max(len(y) - 2, 1)) / np.sqrt(len(y)))
    sigma = float(np.median(sd)) if sd else None
    return np.array(mean), np.array(rate), sigma


def impulses_from_stream(name: str, t_enc, theta, corner: str = "fr", synthetic: bool = False,
                         pre: float = 0.3, post: float = 2.5, meta: dict | None = None,
                         load_cell: bool = False) -> list[ImpulseRun]:
    """Every impulse in an encoder stream: onset where the angle leaves its rest level."""
    te, th = clean_encoder(t_enc, theta)
    runs: list[ImpulseRun] = []
    start = te[0]
    sigma = ENCODER_LSB / np.sqrt(12.0)
    while True:
        seg = te >= start
        if seg.sum() < 50:
            break
        ts, xs = te[seg], th[seg]
        rest_sel = ts < ts[0] + 0.5
        rest = float(np.median(xs[rest_sel]))
        thr = max(6.0 * ENCODER_LSB, 10.0 * sigma)
        moved = np.nonzero(np.abs(xs - rest) > thr)[0]
        if moved.size == 0:
            break
        i_on = moved[0]
        t_on = ts[i_on]
        # walk back to where the departure began (the last sample within one count of rest)
        j = i_on
        while j > 0 and abs(xs[j - 1] - rest) > ENCODER_LSB and ts[i_on] - ts[j - 1] < 0.1:
            j -= 1
        t_on = ts[max(j - 1, 0)]
        if t_on - pre < ts[0] - 1e-9 or t_on + 1.0 > ts[-1]:
            break
        post_r = min(post, ts[-1] - t_on)
        pre_sel = (ts >= t_on - 1.0) & (ts < t_on - 0.02)
        theta0 = float(np.mean(xs[pre_sel])) if pre_sel.sum() >= 5 else rest
        w = (te >= t_on - pre) & (te <= t_on + post_r)
        t0 = t_on - pre
        runs.append(ImpulseRun(f"{name}#{len(runs)}" if runs or False else name, te[w] - t0, th[w], theta0,
                               pre, sigma, corner, synthetic, dict(meta or {}, window_start_s=float(t0)),
                               load_cell))
        start = t_on + post_r + 0.5
    if len(runs) > 1:
        for i, r in enumerate(runs):
            r.name = f"{name}#{i}"
    return runs


def from_recording(rec, name: str | None = None, post: float = 2.5) -> Dataset:
    """A :class:`~vertex_suspension.sim.synthetic.Recording` (SYNTHETIC) as diagnosis data. Only the
    sensor streams are used (never ``truth``)."""
    syn = bool(rec.meta.get("synthetic", False))
    name = name or str(rec.meta.get("scenario", "recording"))
    meta = {"source": "synthetic recording", "description": rec.meta.get("description", "")}
    if rec.load_cell_t is not None and len(rec.load_cell_t):
        return Dataset([sweep_from_streams(name, rec.encoder_t, rec.encoder_theta, rec.load_cell_t,
                                           rec.load_cell_force, rec.corner, syn, meta=meta,
                                           t_act=rec.actuator_t, d_act=rec.actuator_d)], [])
    return Dataset([], impulses_from_stream(name, rec.encoder_t, rec.encoder_theta, rec.corner, syn,
                                            post=post, meta=meta))


# ---------------------------------------------------------------------------------------------
# rosbag2 bags
# ---------------------------------------------------------------------------------------------
def _stamp(msg, log_ns: int) -> float:
    """The header stamp [s], or the log time where the logger left the stamp at zero."""
    st = getattr(getattr(msg, "header", None), "stamp", None)
    if st is not None and (st.sec or st.nanosec):
        return ns_to_s(int(st.sec) * 1_000_000_000 + int(st.nanosec))
    return ns_to_s(log_ns)


def read_bag_streams(path: str | Path, corner: str = "fr") -> dict[str, np.ndarray]:
    """The swingarm encoder, drive-reported actuator length and load cell of one corner.

    A bag that cannot be read whole raises ``ValueError`` with the reader's reason."""
    from ..ros.bags import BagReport, iter_bag

    lc_topic = load_cell_topic(corner)
    out: dict[str, list] = {"enc_t": [], "enc_theta": [], "act_t": [], "act_d": [], "lc_t": [], "lc_f": []}
    report = BagReport(str(path))
    for m in iter_bag(path, topics=(SWINGARM_TOPIC, ACTUATOR_TOPIC, lc_topic), report=report):
        msg = m.decoded
        t = _stamp(msg, m.log_ns)
        if m.topic == lc_topic:
            out["lc_t"].append(t)
            out["lc_f"].append(float(msg.wrench.force.x))
            continue
        names = list(msg.name)
        if corner not in names:
            continue
        i = names.index(corner)
        key = ("enc_t", "enc_theta") if m.topic == SWINGARM_TOPIC else ("act_t", "act_d")
        if len(msg.position) > i:
            out[key[0]].append(t)
            out[key[1]].append(float(msg.position[i]))
    if report.error is not None:
        raise ValueError(f"{path}: {report.error}")
    return {k: np.asarray(v, float) for k, v in out.items()}


def from_bag(path: str | Path, corner: str = "fr", post: float = 2.5, synthetic: bool | None = None) -> Dataset:
    """Diagnosis data from a rosbag2 bag: a sweep when the corner's load cell is logged,
    otherwise the impulse runs found in the swingarm angle. ``synthetic`` marks the data
    (default: read from the bag's ``custom_data['synthetic']`` flag only)."""
    s = read_bag_streams(path, corner)
    if s["enc_t"].size == 0:
        raise ValueError(f"{path}: no {SWINGARM_TOPIC} samples for corner {corner!r}")
    if synthetic is None:
        synthetic = _bag_synthetic_flag(path)
    name = Path(path).name
    meta = {"source": str(Path(path).name)}
    if s["lc_t"].size and is_sweep(s["enc_t"], s["enc_theta"]):
        return Dataset([sweep_from_streams(name, s["enc_t"], s["enc_theta"], s["lc_t"], s["lc_f"], corner,
                                           synthetic, meta=meta, t_act=s["act_t"], d_act=s["act_d"])], [])
    return Dataset([], impulses_from_stream(name, s["enc_t"], s["enc_theta"], corner, synthetic, post=post,
                                            meta=meta, load_cell=bool(s["lc_t"].size)))


def is_sweep(t, theta) -> bool:
    """A height sweep: the (cleaned) angle travels more than 10 deg, slowly (the median
    angular rate under 10 deg/s); otherwise the recording holds impulse runs."""
    te, th = clean_encoder(t, theta)
    if te.size < 20 or np.ptp(th) < np.radians(10.0):
        return False
    rate = np.abs(np.diff(th) / np.maximum(np.diff(te), 1e-3))
    return bool(np.median(rate) < np.radians(10.0))


def _bag_synthetic_flag(path: str | Path) -> bool:
    """The bag's ``custom_data['synthetic']`` flag (False where the bag has no metadata)."""
    from ..ros.bags import BagError, custom_data, is_synthetic

    try:
        return is_synthetic(custom_data(path))
    except (BagError, OSError, AttributeError, TypeError):
        return False


def hold_out_sweep_tail(train: Dataset, holdout: Dataset, share: float = 1.0 / 3.0
                        ) -> tuple[Dataset, Dataset, str | None]:
    """A held-out design that cannot hide the quasi-static channel: when the training data
    hold a sweep and the held-out data none, the last ``share`` of each training sweep (in
    time) is moved to the held-out data. Returns the new sets and a note (None: unchanged)."""
    if not train.sweeps or holdout.sweeps or share <= 0.0:
        return train, holdout, None
    if not 0.0 < share < 1.0:
        raise ValueError(f"sweep hold-out share must lie in (0, 1), got {share}")
    tr, ho = Dataset(list(), list(train.impulses)), Dataset(list(), list(holdout.impulses))
    for s in train.sweeps:
        cut = s.t[0] + (1.0 - share) * (s.t[-1] - s.t[0])
        for part, m, tag in ((tr, s.t < cut, "/train"), (ho, s.t >= cut, "/held-out")):
            part.sweeps.append(s.part(m, s.name + tag, dict(s.meta, split_from=s.name)))
    note = (f"the held-out data held no sweep: the last {100 * share:.0f} % of each training sweep (in time) "
            "was held out, so that quasi-static effects are scored on held-out data")
    return tr, ho, note


def load(paths: Sequence[str | Path], corner: str = "fr") -> Dataset:
    ds = Dataset()
    for p in paths:
        ds = ds + from_bag(p, corner)
    return ds


def write_bag(rec, path: str | Path, description: str = "") -> Path:
    """Write a SYNTHETIC recording as a small rosbag2 bag with the rover's topics (the bag's
    custom_data says it is synthetic). Used by the tests and the blind test's bag output."""
    from ..ros.bags import BagWriter, msg_class

    JointState, Wrench = msg_class(JOINT_STATE), msg_class(WRENCH_STAMPED)
    Header, Time = msg_class("std_msgs/msg/Header"), msg_class("builtin_interfaces/msg/Time")
    Vec, W = msg_class("geometry_msgs/msg/Vector3"), msg_class("geometry_msgs/msg/Wrench")
    path = Path(path)
    events = []
    corner = rec.corner

    def hdr(t: float):
        ns = s_to_ns(t)
        return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=corner)

    for t, x, v in zip(rec.encoder_t, rec.encoder_theta, rec.encoder_velocity):
        events.append((t, SWINGARM_TOPIC, JOINT_STATE,
                       JointState(header=hdr(t), name=[corner], position=np.array([x]), velocity=np.array([v]),
                                  effort=np.array([], float))))
    for t, d, v in zip(rec.actuator_t, rec.actuator_d, rec.actuator_velocity):
        events.append((t, ACTUATOR_TOPIC, JOINT_STATE,
                       JointState(header=hdr(t), name=[corner], position=np.array([d]), velocity=np.array([v]),
                                  effort=np.array([], float))))
    if rec.load_cell_t is not None:
        for t, f in zip(rec.load_cell_t, rec.load_cell_force):
            events.append((t, load_cell_topic(corner), WRENCH_STAMPED,
                           Wrench(header=hdr(t), wrench=W(force=Vec(x=float(f), y=0.0, z=0.0),
                                                          torque=Vec(x=0.0, y=0.0, z=0.0)))))
    events.sort(key=lambda e: e[0])
    custom = {"synthetic": "true",
              "description": description or "SYNTHETIC recording (vertex_suspension.sim.synthetic)"}
    with BagWriter(path, custom) as w:
        for t, topic, mt, msg in events:
            w.write(topic, mt, s_to_ns(t) + 1, msg)
    return path
