"""rosbag2 bags in and out, with ``rosbags`` (no rclpy, no rosbag2 install needed).

Reading: MCAP and SQLite3 storage, through ``rosbags.highlevel.AnyReader``; messages come out
deserialised (field names as in rclpy) in log-time order, several bags merged by log time. The
chunks of an indexed MCAP bag are read by :func:`_mcap_records` (rosbags' messages, order and
errors, with a cheaper parse of each chunk's records).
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
A JointState whose layout (frame_id, names, sequence lengths) was read before is decoded from
that layout: its sequences are views of one ``frombuffer`` of the message.
"""
from __future__ import annotations

import functools
import heapq
import json
import struct
import sys
from array import array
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
@dataclass(slots=True)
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


#: JointState layouts seen (their bytes from the frame_id's length to the position count, the
#: offsets of the three sequences, the velocity and effort counts' bytes, the strings), by length
_JS_LAYOUTS: dict[int, list[tuple]] = {}


def _joint_state(raw: bytes) -> Any:
    n = len(raw)
    for lay in _JS_LAYOUTS.get(n, ()):
        prefix, cv, vbytes, ce, ebytes, spans, frame_id, names = lay
        if raw.startswith(prefix, 12) and raw.startswith(vbytes, cv) and raw.startswith(ebytes, ce):
            # the layout of a message read before (the same bytes but for the stamp and the
            # values): the same fields as the parse below, the sequences as views of one buffer
            big = np.frombuffer(raw, _F8, (n - 4) >> 3, 4)
            (a, b), (c, d), (e, f) = spans
            return JointState(Header(Time(*_TIME.unpack_from(raw, 4)), frame_id), list(names),
                              big[a:b], big[c:d], big[e:f])
    msg = _joint_state_parse(raw, n)
    _learn_layout(raw, n, msg)
    return msg


def _learn_layout(raw: bytes, n: int, msg: Any) -> None:
    """Remember the layout of a JointState the parse read (:data:`_JS_LAYOUTS`): where its
    sequences are, and the bytes that must be the same for another message to have it."""
    fid = msg.header.frame_id.encode()
    p = 12 + 4 + len(fid) + 1                     # raw offset after the frame_id
    p += -(p - 4) & 3
    p += 4                                         # the name count
    for nm in msg.name:
        p += -(p - 4) & 3
        p += 4 + len(nm.encode()) + 1
    spans, counts = [], []
    for seq in (msg.position, msg.velocity, msg.effort):
        p += -(p - 4) & 3
        counts.append(p)
        p += 4
        k = len(seq)
        if k:
            p += -(p - 4) & 7
        start = (p - 4) >> 3 if k else 0
        spans.append((start, start + k))
        p += 8 * k
    prefix = raw[12:counts[0] + 4]
    lay = (prefix, counts[1], raw[counts[1]:counts[1] + 4], counts[2], raw[counts[2]:counts[2] + 4],
           tuple(spans), msg.header.frame_id, tuple(msg.name))
    got = _JS_LAYOUTS.setdefault(n, [])
    if len(got) >= 8:
        got.pop(0)
    got.append(lay)


def _joint_state_parse(raw: bytes, n: int) -> Any:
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
    crc_errors: int = 0                    #: MCAP chunks whose CRC did not match (skipped)
    damaged_chunks: int = 0                #: MCAP chunks that could not be decompressed (skipped)
    custom_data: dict[str, str] = field(default_factory=dict)
    topics: dict[str, str] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return self.error is None and (self.messages_expected is None
                                       or self.messages_read == self.messages_expected)

    def as_dict(self) -> dict[str, Any]:
        return {"path": self.path, "storage": self.storage, "messages_expected": self.messages_expected,
                "messages_read": self.messages_read, "complete": self.complete, "error": self.error,
                "recovered_by_scan": self.recovered_by_scan, "crc_errors": self.crc_errors,
                "damaged_chunks": self.damaged_chunks, "synthetic": is_synthetic(self.custom_data)}


def bag_dir(path: str | Path) -> Path:
    """The rosbag2 directory of ``path`` (the directory itself, or the folder of a storage file)."""
    p = Path(path)
    if p.is_file() and (p.parent / "metadata.yaml").is_file():
        return p.parent
    return p


def read_metadata(path: str | Path) -> dict[str, Any]:
    """``rosbag2_bagfile_information`` of a bag's metadata.yaml ({} if it has none).

    Raises :class:`BagError` (one line, naming the file) for a file that is not text, not YAML,
    not a mapping, or whose counts are not whole numbers; the storage files can still be read
    without it."""
    meta = bag_dir(path) / "metadata.yaml"
    if not meta.is_file():
        return {}
    try:
        text = meta.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(f"{meta}: metadata.yaml is not readable text ({type(exc).__name__})") from exc
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BagError(f"{meta}: metadata.yaml is not valid YAML ({first})") from exc
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise BagError(f"{meta}: metadata.yaml is a {type(raw).__name__}, not a mapping")
    info = raw.get("rosbag2_bagfile_information", {}) or {}
    if not isinstance(info, dict):
        raise BagError(f"{meta}: rosbag2_bagfile_information is a {type(info).__name__}, not a mapping")
    count = info.get("message_count")
    if count is not None and (isinstance(count, bool) or not isinstance(count, int) or count < 0):
        raise BagError(f"{meta}: message_count is {count!r}, not a whole number")
    for key, kind in (("custom_data", dict), ("relative_file_paths", list), ("topics_with_message_count", list)):
        if info.get(key) is not None and not isinstance(info[key], kind):
            raise BagError(f"{meta}: {key} is a {type(info[key]).__name__}, not a {kind.__name__}")
    if any(not isinstance(f, str) for f in info.get("relative_file_paths") or []):
        raise BagError(f"{meta}: relative_file_paths holds something other than file names")
    return info


def custom_data(path: str | Path) -> dict[str, str]:
    return {str(k): str(v) for k, v in (read_metadata(path).get("custom_data") or {}).items()}


def is_synthetic(custom: Mapping[str, str]) -> bool:
    return str(custom.get(SYNTHETIC_KEY, "")).lower() == "true"


def _storage_files(d: Path, info: Mapping[str, Any]) -> list[Path]:
    files = [d / f for f in info.get("relative_file_paths", [])]
    if not files:
        files = sorted(d.glob("*.mcap")) + sorted(d.glob("*.db3"))
    return files


def _scan_mcap(files: Sequence[Path], report: BagReport, topics: set[str] | None, index: int
               ) -> Iterator[BagMessage]:
    """Read an MCAP file record by record (no summary needed), chunk by chunk: a chunk whose
    CRC does not match, or that does not decompress, is skipped and counted
    (``report.crc_errors``, ``report.damaged_chunks``); the scan stops at the first damaged
    record outside a chunk (a truncated file) and keeps what was read before."""
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

    msgs: list[tuple[int, int, bytes]] = []
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}

    def take(rec: Any) -> None:
        if isinstance(rec, Schema):
            schemas[rec.id] = rec.name
        elif isinstance(rec, Channel):
            channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
        elif isinstance(rec, Message):
            msgs.append((int(rec.channel_id), int(rec.log_time), bytes(rec.data)))

    for f in files:
        try:
            with f.open("rb") as fh:
                for rec in StreamReader(fh, skip_magic=False, emit_chunks=True).records:
                    if isinstance(rec, Chunk):
                        try:
                            inner = breakup_chunk(rec, validate_crc=True)
                        except CRCValidationError:
                            report.crc_errors += 1
                            continue
                        except Exception:  # noqa: BLE001 - a chunk that does not decompress
                            report.damaged_chunks += 1
                            continue
                        for r in inner:
                            take(r)
                    else:
                        take(rec)
        except Exception as exc:  # noqa: BLE001 - truncated or damaged: keep what was read
            report.error = (f"{f}: damaged or truncated MCAP ({type(exc).__name__}: {exc}); "
                            f"kept the {len(msgs)} messages read before the damage")
    for _, (topic, msgtype) in channels.items():
        report.topics[topic] = msgtype
    out = []
    for cid, log_ns, raw in msgs:
        topic, msgtype = channels.get(cid, ("", ""))
        if topic and (topics is None or topic in topics):
            out.append(BagMessage(topic, msgtype, log_ns, raw, index))
    out.sort(key=lambda m: m.log_ns)
    yield from out


# -- SQLite3 pages, read without SQLite ------------------------------------------------------------
def _varint(b: bytes, p: int) -> tuple[int, int]:
    v = 0
    for i in range(8):
        c = b[p + i]
        v = (v << 7) | (c & 0x7F)
        if c < 0x80:
            return v, p + i + 1
    return (v << 8) | b[p + 8], p + 9


def _record(payload: bytes) -> list[Any]:
    """The column values of one SQLite record (ints, floats, bytes, str, None)."""
    hlen, p = _varint(payload, 0)
    types = []
    while p < hlen:
        t, p = _varint(payload, p)
        types.append(t)
    q, out = hlen, []
    sizes = {1: 1, 2: 2, 3: 3, 4: 4, 5: 6, 6: 8}
    for t in types:
        if t == 0:
            out.append(None)
        elif t in sizes:
            n = sizes[t]
            out.append(int.from_bytes(payload[q:q + n], "big", signed=True))
            q += n
        elif t == 7:
            out.append(struct.unpack(">d", payload[q:q + 8])[0])
            q += 8
        elif t in (8, 9):
            out.append(t - 8)
        elif t >= 12:
            n = (t - 12) // 2
            v = payload[q:q + n]
            if len(v) != n:
                raise ValueError("record cut short")
            out.append(bytes(v) if t % 2 == 0 else bytes(v).decode("utf-8", "replace"))
            q += n
        else:
            raise ValueError(f"reserved serial type {t}")
    return out


def sqlite_leaf_rows(data: bytes) -> Iterator[tuple[int, list[Any]]]:
    """(rowid, columns) of every table-leaf cell in the whole pages of an SQLite file.

    SQLite finds rows through the B-tree's interior pages, and in a rosbag2 file those are
    written last: a file cut short loses them, and with them every row. The leaf pages before
    the cut still hold the rows themselves; this reads them page by page (overflow chains
    followed while their pages are there; a cell that cannot be read whole is skipped)."""
    if len(data) < 100 or data[:16] != b"SQLite format 3\x00":
        return
    page = struct.unpack(">H", data[16:18])[0]
    page = 65536 if page == 1 else page
    usable = page - data[20]
    n_pages = len(data) // page
    x_max = usable - 35
    m_min = ((usable - 12) * 32 // 255) - 23
    for pg in range(n_pages):
        off = pg * page
        hdr = off + (100 if pg == 0 else 0)
        if data[hdr] != 0x0D:                 # table b-tree leaf
            continue
        ncells = struct.unpack(">H", data[hdr + 3:hdr + 5])[0]
        for i in range(ncells):
            try:
                cp = struct.unpack(">H", data[hdr + 8 + 2 * i:hdr + 10 + 2 * i])[0]
                p = off + cp
                plen, p = _varint(data, p)
                rowid, p = _varint(data, p)
                if plen <= x_max:
                    payload = data[p:p + plen]
                else:
                    k = m_min + ((plen - m_min) % (usable - 4))
                    local = k if k <= x_max else m_min
                    parts = [data[p:p + local]]
                    nxt = struct.unpack(">I", data[p + local:p + local + 4])[0]
                    got = local
                    while got < plen:
                        if nxt == 0 or nxt > n_pages:
                            raise ValueError("overflow page missing")
                        o = (nxt - 1) * page
                        take = min(usable - 4, plen - got)
                        parts.append(data[o + 4:o + 4 + take])
                        got += take
                        nxt = struct.unpack(">I", data[o:o + 4])[0]
                    payload = b"".join(parts)
                if len(payload) != plen:
                    continue
                yield rowid, _record(payload)
            except (ValueError, IndexError, struct.error):
                continue


def _scan_sqlite(files: Sequence[Path], report: BagReport, topics: set[str] | None, index: int
                 ) -> Iterator[BagMessage]:
    """Read a damaged or truncated SQLite3 bag from its leaf pages (:func:`sqlite_leaf_rows`):
    the ``topics`` rows (id, name starting with '/', type, ...) and the ``messages`` rows
    (id, topic_id, timestamp, data) of every page before the damage."""
    msgs: list[BagMessage] = []
    for f in files:
        try:
            data = f.read_bytes()
        except OSError as exc:
            report.error = f"{f}: cannot read ({type(exc).__name__}: {exc})"
            continue
        names: dict[int, tuple[str, str]] = {}
        rows: dict[int, tuple[int, int, bytes]] = {}
        for rowid, cols in sqlite_leaf_rows(data):
            if (len(cols) >= 4 and cols[0] is None and isinstance(cols[1], str) and cols[1].startswith("/")
                    and isinstance(cols[2], str) and "/" in cols[2]):
                names[rowid] = (cols[1], cols[2])
            elif (len(cols) == 4 and cols[0] is None and isinstance(cols[1], int) and isinstance(cols[2], int)
                  and isinstance(cols[3], bytes)):
                rows[rowid] = (cols[1], cols[2], cols[3])
        for n, t in names.values():
            report.topics[n] = t
        n0 = len(msgs)
        for _, (tid, ts, raw) in sorted(rows.items()):
            topic, msgtype = names.get(tid, ("", ""))
            if topic and (topics is None or topic in topics):
                msgs.append(BagMessage(topic, msgtype, int(ts), raw, index))
        report.error = (f"{f}: damaged or truncated SQLite3 storage; recovered the {len(msgs) - n0} "
                        f"messages of the pages before the damage")
    msgs.sort(key=lambda m: m.log_ns)
    yield from msgs


def _mcap_storages(reader: Any) -> list[Any] | None:
    """The MCAP storage readers under an opened ``AnyReader`` of one rosbag2 bag, for
    :func:`_mcap_records`; None where that reader does not apply (another layout, per-message
    compression, another rosbags): then rosbags' own ``messages`` reads the bag."""
    try:
        from rosbags.rosbag2.reader import DirectoryReader
        from rosbags.rosbag2.storage_mcap import McapReader, decompress, read_exact  # noqa: F401
    except ImportError:
        return None
    readers = getattr(reader, "readers", None)
    if not isinstance(readers, list) or len(readers) != 1:
        return None
    st = getattr(readers[0], "storage", None)
    if type(st) is not DirectoryReader or getattr(st.metadata, "compression_mode", None) == "message":
        return None
    storages = getattr(st, "storages", None)
    if not storages or any(type(s) is not McapReader or not hasattr(s, "chunks") or s.bio is None
                           for s in storages):
        return None
    return list(storages)


class _SlowChunk(Exception):
    """A chunk's records not as the fast parse expects: parsed again rosbags' way."""


_MSG_HEAD = struct.Struct("<HIQQ")       # channel id, sequence, log time, publish time
_U64 = struct.Struct("<Q")


def _chunk_records(storage: Any, chunk: Any, channels: Mapping[int, tuple[str, str]]
                   ) -> list[tuple[int, int, bytes]]:
    """One chunk's messages of ``channels`` as (log time, channel id, CDR bytes), in log-time
    order (stable): what rosbags' ``storage_mcap.msgsrc`` yields for the chunk, with its errors
    (a checksum or size mismatch raises rosbags' ``ReaderError`` here, when the chunk is
    reached), parsed with ``unpack_from`` on the chunk's bytes instead of a ``BytesIO`` per
    record. A record the fast parse does not take as it is goes through rosbags' loop again."""
    from rosbags.rosbag2.storage_mcap import decompress, read_exact, read_sized, skip_sized

    bio = storage.bio
    bio.seek(chunk.chunk_start_offset + 9 + 24)
    crc = _U32.unpack(read_exact(bio, 4))[0]
    bio.seek(chunk.chunk_start_offset + 9 + 40 + len(chunk.compression))
    data = decompress(read_exact(bio, chunk.compressed_size), chunk.compression, chunk.uncompressed_size, crc)
    start, stop = chunk.message_start_time, chunk.message_end_time + 1
    n = chunk.uncompressed_size
    out: list[tuple[int, int, bytes]] = []
    head, u64 = _MSG_HEAD.unpack_from, _U64.unpack_from
    try:
        p = 0
        while p < n:
            op = data[p]
            if p + 9 > n:
                raise _SlowChunk
            body = p + 9
            end = body + u64(data, p + 1)[0]
            if end > n:
                raise _SlowChunk
            if op == 0x05:
                if end - body < 22:
                    raise _SlowChunk
                cid, _, log_time, _ = head(data, body)
                if start <= log_time < stop and cid in channels:
                    out.append((log_time, cid, data[body + 22:end]))
            p = end
    except _SlowChunk:
        from io import BytesIO
        out = []
        sub = BytesIO(data)
        while sub.tell() < n:          # rosbags' own loop (storage_mcap.msgsrc), its errors included
            if ord(sub.read(1)) == 0x05:
                rec = BytesIO(read_sized(sub))
                cid, _, log_time, _ = _MSG_HEAD.unpack(rec.read(22))
                if start <= log_time < stop and cid in channels:
                    out.append((log_time, cid, rec.read()))
            else:
                skip_sized(sub)
    out.sort(key=lambda r: r[0])
    return out


def _mcap_records(storages: Sequence[Any], conns: Sequence[Any]) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, type, log time, CDR bytes) of the bag's connections ``conns``: the messages, the
    order and the errors of rosbags' ``AnyReader.messages`` on one rosbag2 MCAP bag (storage
    files one after the other; in each, its chunks merged by (log time, chunk offset), a chunk
    read and checked when the merge reaches its start time), about 4x faster per message.
    ``test_bags.py`` compares both readers on every bundled bag and on damaged ones."""
    from collections import deque

    for storage in storages:
        # the storage's connections that match one of ``conns`` (as rosbags' DirectoryReader)
        channels = {x.id: (x.topic, x.msgtype) for x in storage.connections
                    if any(y.topic == x.topic and y.msgtype == x.msgtype and y.ext == x.ext
                           and (not x.digest or not y.digest or y.digest == x.digest) for y in conns)}
        if not channels:
            continue
        if not storage.chunks:          # no chunk index: rosbags' scan, as it reads such a file
            conn_of = {x.id: x for x in storage.connections if x.id in channels}
            for c, ts, raw in storage.messages(list(conn_of.values())):
                yield c.topic, c.msgtype, ts, raw
            continue
        chunks = [x for x in storage.chunks if any(x.channel_count.get(cid, 0) for cid in channels)]
        # a chunk enters the merge at its start time (rosbags' sentinel (start, 0) sorts before
        # every message at or after it); equal start times in index order
        pending = deque(sorted(chunks, key=lambda x: x.message_start_time))
        active: list[list[Any]] = []              # [records, next index, chunk offset]
        while True:
            best = None
            for a in active:
                if a[1] < len(a[0]):
                    key = (a[0][a[1]][0], a[2])
                    if best is None or key < best[0]:
                        best = (key, a)
            if pending and (best is None or pending[0].message_start_time <= best[0][0]):
                c = pending.popleft()
                active = [a for a in active if a[1] < len(a[0])]
                active.append([_chunk_records(storage, c, channels), 0, c.chunk_start_offset])
                continue
            if best is None:
                break
            recs, i = best[1][0], best[1][1]
            live = [a for a in active if a[1] < len(a[0]) and a is not best[1]]
            if not live:
                # the only chunk with messages left: its run up to the next chunk's start
                limit = pending[0].message_start_time if pending else None
                j = i
                m = len(recs)
                while j < m and (limit is None or recs[j][0] < limit):
                    ts, cid, raw = recs[j]
                    topic, msgtype = channels[cid]
                    yield topic, msgtype, ts, raw
                    j += 1
                best[1][1] = j
            else:
                ts, cid, raw = recs[i]
                topic, msgtype = channels[cid]
                yield topic, msgtype, ts, raw
                best[1][1] = i + 1


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:200]}" if text else type(exc).__name__


def iter_bag(path: str | Path, topics: Iterable[str] | None = None, report: BagReport | None = None,
             index: int = 0) -> Iterator[BagMessage]:
    """Messages of one bag in log-time order (raw CDR, deserialise with ``.msg``).

    Problems are put in ``report.error`` (one line) and end the iteration; nothing raises once
    the bag has been found. A metadata.yaml that cannot be used is reported and the storage
    files are read without it. Storage that rosbags cannot open, or that fails part way, is
    read by scanning (:func:`_scan_mcap`, :func:`_scan_sqlite`) for what lies after the point
    already read, so what could be read is kept.
    """
    from rosbags.highlevel import AnyReader

    report = report if report is not None else BagReport(str(path))
    d = bag_dir(path)
    if not d.exists():
        raise BagError(f"{path}: no such bag")
    wanted = set(topics) if topics is not None else None
    errors: list[str] = []
    try:
        info = read_metadata(d)
    except BagError as exc:
        info = {}
        errors.append(str(exc))
    report.storage = str(info.get("storage_identifier", "") or "")
    report.messages_expected = info.get("message_count")
    report.custom_data = {str(k): str(v) for k, v in (info.get("custom_data") or {}).items()}
    files = _storage_files(d, info) if d.is_dir() else [d]
    if d.is_dir() and not any(f.is_file() for f in files):
        files = sorted(d.glob("*.mcap")) + sorted(d.glob("*.db3"))
    mcaps = [f for f in files if f.suffix == ".mcap" and f.is_file()]
    dbs = [f for f in files if f.suffix == ".db3" and f.is_file()]

    def scan(after_ns: int | None, seen: set[tuple[str, bytes]]) -> Iterator[BagMessage]:
        report.recovered_by_scan = True
        report.storage = report.storage or ("mcap" if mcaps else "sqlite3")
        report.error = None
        gen = _scan_mcap(mcaps, report, wanted, index) if mcaps else _scan_sqlite(dbs, report, wanted, index)
        for m in gen:
            if after_ns is not None and (m.log_ns < after_ns or (m.log_ns == after_ns and (m.topic, m.raw) in seen)):
                continue
            report.messages_read += 1
            yield m
        if report.crc_errors or report.damaged_chunks:
            errors.append(f"{d}: {report.crc_errors} chunk(s) failed their CRC and {report.damaged_chunks} did "
                          f"not decompress: skipped")
        if report.error:
            errors.append(report.error)

    reader = None
    try:
        if info == {} and errors:
            raise BagError("metadata.yaml unusable")
        reader = AnyReader([d])
        reader.open()
    except Exception as exc:  # noqa: BLE001
        if mcaps or dbs:
            errors.append(f"{d}: cannot open with its index ({_one_line(exc)}); read by scanning the storage")
            yield from scan(None, set())
        else:
            errors.append(f"{d}: cannot open bag ({_one_line(exc)})")
        report.error = "; ".join(errors)
        return
    last_ns: int | None = None
    at_last: set[tuple[str, bytes]] = set()
    at_list: list[tuple[str, bytes]] = []         # the messages at last_ns (the set on a failure)
    failed = None
    try:
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for c in reader.connections:
            report.topics[c.topic] = c.msgtype
        if conns:
            storages = _mcap_storages(reader)
            if storages is None:
                records = ((conn.topic, conn.msgtype, ts, raw) for conn, ts, raw in reader.messages(connections=conns))
            else:
                records = _mcap_records(storages, conns)
            for topic, msgtype, ts, raw in records:
                report.messages_read += 1
                m = BagMessage(topic, msgtype, int(ts), bytes(raw), index)
                if m.log_ns != last_ns:
                    last_ns, at_list = m.log_ns, []
                at_list.append((topic, m.raw))
                yield m
    except Exception as exc:  # noqa: BLE001 - damaged storage: keep what was read, scan the rest
        failed = exc
        at_last = set(at_list)
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001
            pass
    if failed is not None:
        n = report.messages_read
        errors.append(f"{d}: damaged or truncated bag ({_one_line(failed)}) after {n} messages")
        if mcaps or dbs:
            yield from scan(last_ns, at_last)
    if not errors and wanted is None and report.messages_expected is not None \
            and report.messages_read != report.messages_expected:
        errors.append(f"{d}: read {report.messages_read} messages, metadata.yaml says {report.messages_expected}")
    report.error = "; ".join(errors) if errors else None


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
        try:
            if wanted is None:
                total += int(info.get("message_count", 0))
            else:
                total += sum(int(t.get("message_count", 0)) for t in info.get("topics_with_message_count", [])
                             if t.get("topic_metadata", {}).get("name") in wanted)
        except (TypeError, ValueError, AttributeError):
            return None
    return total


# -- writing ------------------------------------------------------------------------------------
_BIG_ENDIAN = sys.byteorder != "little"
#: the CDR of recent name lists (their count, strings and padding; 4-aligned at both ends), by list
_NAME_CDR: dict[tuple[str, ...], bytes] = {}


def _names_cdr(names: Sequence[str]) -> bytes:
    key = tuple(names)
    block = _NAME_CDR.get(key)
    if block is None:
        out = bytearray(_U32.pack(len(key)))
        for n in key:
            b = n.encode()
            out += _U32.pack(len(b) + 1) + b + b"\x00"
            out += b"\x00" * (-len(out) & 3)
        if len(_NAME_CDR) >= 64:
            _NAME_CDR.pop(next(iter(_NAME_CDR)))
        block = _NAME_CDR[key] = bytes(out)
    return block


def joint_state_cdr(stamp_ns: int, names: Sequence[str], position: Sequence[float], velocity: Sequence[float],
                    effort: Sequence[float], frame_id: str = "") -> bytes:
    """``sensor_msgs/msg/JointState`` in little-endian CDR, the bytes the rosbags typestore's
    ``serialize_cdr`` gives for the same message (``test_joint_state_cdr_is_the_typestores``):
    the output frames' serialiser, without building a message object per frame."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    fid = frame_id.encode()
    out = bytearray(b"\x00\x01\x00\x00")
    out += _TIME.pack(sec, nsec)
    out += _U32.pack(len(fid) + 1) + fid + b"\x00"
    out += b"\x00" * (-(len(out) - 4) & 3)
    out += _names_cdr(names)
    for seq in (position, velocity, effort):
        n = len(seq)
        out += b"\x00" * (-(len(out) - 4) & 3)
        out += _U32.pack(n)
        if n:
            out += b"\x00" * (-(len(out) - 4) & 7)
            a = array("d", seq)
            if _BIG_ENDIAN:
                a.byteswap()
            out += a.tobytes()
    return bytes(out)


def _crc_mcap_writer():
    """rosbags' MCAP storage writer with each chunk's CRC filled in (rosbags writes 0, "no
    CRC", so damage inside a chunk could not be detected): the CRC-32 of the uncompressed chunk
    data, at its place in the chunk record (opcode, length, start, end, size, then the CRC)."""
    import zlib

    from rosbags.rosbag2.storage_mcap import McapWriter

    class CrcMcapWriter(McapWriter):
        def close_chunk(self) -> None:
            crc = zlib.crc32(self.chunk.bio.getvalue())
            start = self.bio.tell()
            super().close_chunk()
            end = self.bio.tell()
            self.bio.seek(start + 1 + 8 + 24)
            self.bio.write(struct.pack("<I", crc))
            self.bio.seek(end)

    return CrcMcapWriter


class BagWriter:
    """A rosbag2 bag (MCAP storage, zstd chunks with their CRCs by default; SQLite3 for tests of
    both readers).

    ``write(topic, msgtype, log_ns, msg)`` serialises a rosbags message; ``write_raw`` stores
    CDR bytes as they are (copying input topics into an output bag).
    """

    def __init__(self, path: str | Path, custom: Mapping[str, str] | None = None, storage: str = "mcap",
                 compress: bool = True):
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

        self.path = Path(path)
        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
        self._w = Writer(self.path, version=9, storage_plugin=plugin)
        if storage == "mcap":
            self._w.STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _crc_mcap_writer()}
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
