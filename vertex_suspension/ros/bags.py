"""rosbag2 bags in and out, with ``rosbags`` (no rclpy, no rosbag2 install needed).

Reading: MCAP and SQLite3 storage, through ``rosbags.highlevel.AnyReader``; messages come out
deserialised (field names as in rclpy) in log-time order, several bags merged by log time.
A bag that is corrupt or cut short does not stop a replay: what could be read is yielded, and
the bag's :class:`BagReport` says what went wrong (``error``) and how much was read. An MCAP
file whose summary section is missing (a recorder killed mid-write) is read by scanning its
records from the start with the ``mcap`` library, up to the first damaged record.

Writing: rosbag2 layout (a directory with ``metadata.yaml`` and one ``.mcap`` file), MCAP storage
with zstd-compressed chunks (rosbags' ``CompressionMode.STORAGE``: the compression is inside the
MCAP file, so Foxglove Studio, PlotJuggler and ``ros2 bag`` open it as a plain MCAP bag), and
``custom_data`` in the metadata (also stored inside the MCAP file's ``rosbag2`` metadata record).
Synthetic bags carry ``synthetic: "true"`` and a description there.

Decoding: rosbags' typestore deserialiser is generic and costs about 12 us per message, as much
as a replay step's filter work. :func:`decode` reads the estimator's input types (JointState,
WrenchStamped, Imu) with a dedicated little-endian CDR reader, into light records with the same
field names and the same values (float64 sequences as ``numpy.frombuffer`` views, as rosbags);
anything it does not read exactly as rosbags would (big-endian data, a bad length, a missing
terminator, trailing bytes, another type) goes to rosbags, so a bad record raises rosbags' own
error. ``test/ros/test_bags.py`` checks both readers give the same fields on every bundled bag.
"""
from __future__ import annotations

import functools
import heapq
import json
import struct
from collections import namedtuple
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np
import yaml

from ..interfaces import MessageTypes

SYNTHETIC_KEY = "synthetic"


class BagError(RuntimeError):
    """A bag that cannot be opened or read at all."""


@functools.lru_cache(maxsize=1)
def typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


@functools.lru_cache(maxsize=1)
def rosbags_types() -> MessageTypes:
    """The output message classes of the rosbags typestore (for writing bags)."""
    T = typestore().types
    return MessageTypes(
        JointState=T["sensor_msgs/msg/JointState"], Header=T["std_msgs/msg/Header"],
        Time=T["builtin_interfaces/msg/Time"], DiagnosticArray=T["diagnostic_msgs/msg/DiagnosticArray"],
        DiagnosticStatus=T["diagnostic_msgs/msg/DiagnosticStatus"], KeyValue=T["diagnostic_msgs/msg/KeyValue"],
        array=lambda v: np.asarray(v, dtype=np.float64), level=int)


def msg_class(msgtype: str) -> Any:
    return typestore().types[msgtype]


# -- reading ------------------------------------------------------------------------------------
@dataclass
class BagMessage:
    topic: str
    msgtype: str
    log_ns: int           #: log (receive) time [ns]
    raw: bytes            #: CDR bytes as stored
    bag: int = 0          #: index of the bag in the list read

    @property
    def msg(self) -> Any:
        """The message deserialised by the rosbags typestore."""
        return typestore().deserialize_cdr(self.raw, self.msgtype)

    @property
    def decoded(self) -> Any:
        """The message as :func:`decode` reads it (the fast reader where it applies)."""
        return decode(self.raw, self.msgtype)


# -- fast CDR reader for the estimator's input types ----------------------------------------------
Time = namedtuple("Time", "sec nanosec")
Header = namedtuple("Header", "stamp frame_id")
JointState = namedtuple("JointState", "header name position velocity effort")
Vector3 = namedtuple("Vector3", "x y z")
Quaternion = namedtuple("Quaternion", "x y z w")
Wrench = namedtuple("Wrench", "force torque")
WrenchStamped = namedtuple("WrenchStamped", "header wrench")
Imu = namedtuple("Imu", "header orientation orientation_covariance angular_velocity "
                        "angular_velocity_covariance linear_acceleration linear_acceleration_covariance")

_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")
_F8 = np.dtype("<f8")
#: recent name blocks (count, strings and padding as bytes) and their strings, by count
_NAME_BLOCKS: dict[int, list[tuple[bytes, list[str]]]] = {}


class _NotMine(Exception):
    """The fast reader does not take this record; rosbags does."""


def _header(raw: bytes, n: int) -> tuple[Any, int]:
    """std_msgs/Header at data offset 0 (raw offset 4); returns it and the data offset after."""
    if n < 4 + 12:
        raise _NotMine
    sec, nsec = _TIME.unpack_from(raw, 4)
    length = _U32.unpack_from(raw, 12)[0]
    end = 16 + length
    if length < 1 or end > n or raw[end - 1] != 0:
        raise _NotMine
    return Header(Time(sec, nsec), raw[16:end - 1].decode()), end - 4


def _f8_seq(raw: bytes, n: int, p: int) -> tuple[np.ndarray, int]:
    p = (p + 3) & -4
    if 4 + p + 4 > n:
        raise _NotMine
    size = _U32.unpack_from(raw, 4 + p)[0]
    p += 4
    if size:
        p = (p + 7) & -8
    end = p + 8 * size
    if 4 + end > n:
        raise _NotMine
    return np.frombuffer(raw, _F8, size, 4 + p), end


def _joint_state(raw: bytes) -> Any:
    n = len(raw)
    header, p = _header(raw, n)
    p = (p + 3) & -4
    if 4 + p + 4 > n:
        raise _NotMine
    size = _U32.unpack_from(raw, 4 + p)[0]
    start = p
    blocks = _NAME_BLOCKS.get(size)
    if blocks is None:
        blocks = _NAME_BLOCKS[size] = []
    for block, known in blocks:
        if raw.startswith(block, 4 + start):
            names = list(known)           # the same bytes: the same, valid, strings
            p = start + len(block)
            break
    else:
        p += 4
        if 4 + p + 5 * size > n:
            raise _NotMine
        names = []
        for _ in range(size):
            p = (p + 3) & -4
            if 4 + p + 4 > n:
                raise _NotMine
            length = _U32.unpack_from(raw, 4 + p)[0]
            end = 4 + p + 4 + length
            if length < 1 or end > n or raw[end - 1] != 0:
                raise _NotMine
            names.append(raw[4 + p + 4:end - 1].decode())
            p += 4 + length
        if len(blocks) >= 8:
            blocks.pop(0)
        blocks.append((raw[4 + start:4 + p], list(names)))
    position, p = _f8_seq(raw, n, p)
    velocity, p = _f8_seq(raw, n, p)
    effort, p = _f8_seq(raw, n, p)
    if p + 4 + 3 < n:
        raise _NotMine
    return JointState(header, names, position, velocity, effort)


def _doubles(raw: bytes, n: int, p: int, count: int) -> tuple[int, int]:
    p = (p + 7) & -8
    if 4 + p + 8 * count > n:
        raise _NotMine
    return 4 + p, p + 8 * count


_V6 = struct.Struct("<6d")
_V7 = struct.Struct("<7d")


def _wrench_stamped(raw: bytes) -> Any:
    n = len(raw)
    header, p = _header(raw, n)
    at, p = _doubles(raw, n, p, 6)
    if p + 4 + 3 < n:
        raise _NotMine
    f = _V6.unpack_from(raw, at)
    return WrenchStamped(header, Wrench(Vector3(*f[:3]), Vector3(*f[3:])))


def _imu(raw: bytes) -> Any:
    n = len(raw)
    header, p = _header(raw, n)
    at, p = _doubles(raw, n, p, 37)
    if p + 4 + 3 < n:
        raise _NotMine
    q = struct.unpack_from("<4d", raw, at)
    oc = np.frombuffer(raw, _F8, 9, at + 32)
    av = struct.unpack_from("<3d", raw, at + 104)
    avc = np.frombuffer(raw, _F8, 9, at + 128)
    la = struct.unpack_from("<3d", raw, at + 200)
    lac = np.frombuffer(raw, _F8, 9, at + 224)
    return Imu(header, Quaternion(*q), oc, Vector3(*av), avc, Vector3(*la), lac)


_FAST = {"sensor_msgs/msg/JointState": _joint_state, "geometry_msgs/msg/WrenchStamped": _wrench_stamped,
         "sensor_msgs/msg/Imu": _imu}


def decode(raw: bytes | memoryview, msgtype: str) -> Any:
    """The deserialised message: for JointState, WrenchStamped and Imu in little-endian CDR the
    fast reader's record (same field names and values as rosbags'), for anything else, and for
    any record the fast reader does not take as it is, the rosbags typestore's message (or its
    error)."""
    fn = _FAST.get(msgtype)
    if fn is not None and isinstance(raw, bytes) and raw[:4] == b"\x00\x01\x00\x00":
        try:
            return fn(raw)
        except (_NotMine, struct.error, UnicodeDecodeError, ValueError):
            pass
    return typestore().deserialize_cdr(raw, msgtype)


@dataclass
class BagReport:
    path: str
    storage: str = ""
    messages_expected: int | None = None   #: from metadata.yaml, when it has one
    messages_read: int = 0
    error: str | None = None
    recovered_by_scan: bool = False
    custom_data: dict[str, str] = field(default_factory=dict)
    topics: dict[str, str] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return self.error is None and (self.messages_expected is None
                                       or self.messages_read == self.messages_expected)

    def as_dict(self) -> dict[str, Any]:
        return {"path": self.path, "storage": self.storage, "messages_expected": self.messages_expected,
                "messages_read": self.messages_read, "complete": self.complete, "error": self.error,
                "recovered_by_scan": self.recovered_by_scan, "synthetic": is_synthetic(self.custom_data)}


def bag_dir(path: str | Path) -> Path:
    """The rosbag2 directory of ``path`` (the directory itself, or the folder of a storage file)."""
    p = Path(path)
    if p.is_file() and (p.parent / "metadata.yaml").is_file():
        return p.parent
    return p


def read_metadata(path: str | Path) -> dict[str, Any]:
    """``rosbag2_bagfile_information`` of a bag's metadata.yaml ({} if it has none)."""
    meta = bag_dir(path) / "metadata.yaml"
    if not meta.is_file():
        return {}
    try:
        info = yaml.safe_load(meta.read_text()) or {}
    except yaml.YAMLError as exc:
        raise BagError(f"{meta}: metadata.yaml is not valid YAML: {exc}") from exc
    return info.get("rosbag2_bagfile_information", {}) or {}


def custom_data(path: str | Path) -> dict[str, str]:
    return dict(read_metadata(path).get("custom_data") or {})


def is_synthetic(custom: Mapping[str, str]) -> bool:
    return str(custom.get(SYNTHETIC_KEY, "")).lower() == "true"


def _storage_files(d: Path, info: Mapping[str, Any]) -> list[Path]:
    files = [d / f for f in info.get("relative_file_paths", [])]
    if not files:
        files = sorted(d.glob("*.mcap")) + sorted(d.glob("*.db3"))
    return files


def _scan_mcap(files: Sequence[Path], report: BagReport, topics: set[str] | None, index: int
               ) -> Iterator[BagMessage]:
    """Read an MCAP file record by record (no summary needed); stop at the first bad record."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    msgs: list[BagMessage] = []
    for f in files:
        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str]] = {}
        try:
            with f.open("rb") as fh:
                for rec in StreamReader(fh, skip_magic=False).records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec.name
                    elif isinstance(rec, Channel):
                        channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
                    elif isinstance(rec, Message):
                        topic, msgtype = channels.get(rec.channel_id, ("", ""))
                        if topics is None or topic in topics:
                            msgs.append(BagMessage(topic, msgtype, int(rec.log_time), bytes(rec.data), index))
        except Exception as exc:  # noqa: BLE001 - truncated or damaged: keep what was read
            report.error = (f"{f}: damaged or truncated MCAP ({type(exc).__name__}: {exc}); "
                            f"kept the {len(msgs)} messages read before the damage")
        for _, (topic, msgtype) in channels.items():
            report.topics[topic] = msgtype
    msgs.sort(key=lambda m: m.log_ns)
    yield from msgs


def _scan_sqlite(files: Sequence[Path], report: BagReport, topics: set[str] | None, index: int
                 ) -> Iterator[BagMessage]:
    """Read a damaged or truncated SQLite3 bag row by row, up to the first unreadable page.

    SQLite refuses a file shorter than its header says; a copy padded with empty pages to that
    length opens, and its rows read up to the first page that was cut off.
    """
    import sqlite3
    import struct
    import tempfile

    msgs: list[BagMessage] = []
    for f in files:
        data = f.read_bytes()
        if len(data) >= 32 and data[:16] == b"SQLite format 3\x00":
            page = struct.unpack(">H", data[16:18])[0]
            page = 65536 if page == 1 else page
            pages = struct.unpack(">I", data[28:32])[0]
            data = data + b"\0" * max(0, page * pages - len(data))
        with tempfile.TemporaryDirectory() as tmp:
            copy = Path(tmp) / f.name
            copy.write_bytes(data)
            con = sqlite3.connect(f"file:{copy}?mode=ro", uri=True)
            n0 = len(msgs)
            try:
                names = {i: (n, t) for i, n, t in con.execute("SELECT id, name, type FROM topics")}
                for i, (n, t) in names.items():
                    report.topics[n] = t
                for tid, ts, raw in con.execute("SELECT topic_id, timestamp, data FROM messages"):
                    topic, msgtype = names.get(tid, ("", ""))
                    if topics is None or topic in topics:
                        msgs.append(BagMessage(topic, msgtype, int(ts), bytes(raw), index))
            except Exception as exc:  # noqa: BLE001
                report.error = (f"{f}: damaged or truncated SQLite3 storage ({type(exc).__name__}: {exc}); "
                                f"kept the {len(msgs) - n0} messages read before the damage")
            finally:
                con.close()
    msgs.sort(key=lambda m: m.log_ns)
    yield from msgs


def iter_bag(path: str | Path, topics: Iterable[str] | None = None, report: BagReport | None = None,
             index: int = 0) -> Iterator[BagMessage]:
    """Messages of one bag in log-time order (raw CDR, deserialise with ``.msg``).

    Problems are put in ``report.error`` and end the iteration; nothing raises once the bag
    has been found.
    """
    from rosbags.highlevel import AnyReader

    report = report if report is not None else BagReport(str(path))
    d = bag_dir(path)
    if not d.exists():
        raise BagError(f"{path}: no such bag")
    wanted = set(topics) if topics is not None else None
    try:
        info = read_metadata(d)
    except BagError as exc:
        info, report.error = {}, str(exc)
    report.storage = str(info.get("storage_identifier", ""))
    report.messages_expected = info.get("message_count")
    report.custom_data = dict(info.get("custom_data") or {})
    files = _storage_files(d, info) if d.is_dir() else [d]
    try:
        reader = AnyReader([d])
        reader.open()
    except Exception as exc:  # noqa: BLE001
        mcaps = [f for f in files if f.suffix == ".mcap" and f.is_file()]
        dbs = [f for f in files if f.suffix == ".db3" and f.is_file()]
        if mcaps or dbs:
            report.recovered_by_scan = True
            report.storage = report.storage or ("mcap" if mcaps else "sqlite3")
            first_error = f"{d}: cannot open with its index ({type(exc).__name__}: {exc})"
            scan = _scan_mcap(mcaps, report, wanted, index) if mcaps else _scan_sqlite(dbs, report, wanted, index)
            for m in scan:
                report.messages_read += 1
                yield m
            report.error = first_error + ("; " + report.error if report.error else "")
            return
        report.error = f"{d}: cannot open bag ({type(exc).__name__}: {exc})"
        return
    try:
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for c in reader.connections:
            report.topics[c.topic] = c.msgtype
        if conns:
            for conn, ts, raw in reader.messages(connections=conns):
                report.messages_read += 1
                yield BagMessage(conn.topic, conn.msgtype, int(ts), bytes(raw), index)
    except Exception as exc:  # noqa: BLE001 - damaged storage: keep what was read
        report.error = (f"{d}: damaged or truncated bag ({type(exc).__name__}: {exc}); "
                        f"kept the {report.messages_read} messages read before the damage")
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001
            pass
    if report.error is None and wanted is None and report.messages_expected is not None \
            and report.messages_read != report.messages_expected:
        report.error = (f"{d}: read {report.messages_read} messages, metadata.yaml says "
                        f"{report.messages_expected}")


def read_messages(paths: Sequence[str | Path], topics: Iterable[str] | None = None,
                  reports: list[BagReport] | None = None) -> Iterator[BagMessage]:
    """Messages of several bags merged in log-time order; one :class:`BagReport` per bag is
    appended to ``reports``."""
    topics = list(topics) if topics is not None else None
    gens = []
    for i, p in enumerate(paths):
        rep = BagReport(str(p))
        if reports is not None:
            reports.append(rep)
        gens.append(iter_bag(p, topics, rep, i))
    if len(gens) == 1:
        yield from gens[0]
        return
    yield from heapq.merge(*gens, key=lambda m: (m.log_ns, m.bag))


def count_messages(paths: Sequence[str | Path], topics: Iterable[str] | None = None) -> int | None:
    """Message count from the metadata (for a progress bar); None if unknown."""
    total = 0
    wanted = set(topics) if topics is not None else None
    for p in paths:
        try:
            info = read_metadata(p)
        except BagError:
            return None
        if not info:
            return None
        if wanted is None:
            total += int(info.get("message_count", 0))
        else:
            total += sum(int(t.get("message_count", 0)) for t in info.get("topics_with_message_count", [])
                         if t.get("topic_metadata", {}).get("name") in wanted)
    return total


# -- writing ------------------------------------------------------------------------------------
class BagWriter:
    """A rosbag2 bag (MCAP storage, zstd chunks by default; SQLite3 for tests of both readers).

    ``write(topic, msgtype, log_ns, msg)`` serialises a rosbags message; ``write_raw`` stores
    CDR bytes as they are (copying input topics into an output bag).
    """

    def __init__(self, path: str | Path, custom: Mapping[str, str] | None = None, storage: str = "mcap",
                 compress: bool = True):
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

        self.path = Path(path)
        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
        self._w = Writer(self.path, version=9, storage_plugin=plugin)
        if compress and storage == "mcap":
            self._w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for k, v in (custom or {}).items():
            self._w.set_custom_data(str(k), v if isinstance(v, str) else json.dumps(v))
        self._w.open()
        self._conns: dict[str, Any] = {}
        self.count = 0

    def connection(self, topic: str, msgtype: str) -> Any:
        c = self._conns.get(topic)
        if c is None:
            c = self._conns[topic] = self._w.add_connection(topic, msgtype, typestore=typestore())
        return c

    def write(self, topic: str, msgtype: str, log_ns: int, msg: Any) -> None:
        self.write_raw(topic, msgtype, log_ns, typestore().serialize_cdr(msg, msgtype))

    def write_raw(self, topic: str, msgtype: str, log_ns: int, raw: bytes | memoryview) -> None:
        self._w.write(self.connection(topic, msgtype), int(log_ns), raw)
        self.count += 1

    def close(self) -> None:
        if self._w is not None:
            self._w.close()
            self._w = None  # type: ignore[assignment]

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def bag_size(path: str | Path) -> int:
    """Bytes on disk of a bag directory (or file)."""
    p = Path(path)
    if p.is_file():
        return p.stat().st_size
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
