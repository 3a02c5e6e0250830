"""rosbag2 bags with rosbags: MCAP and SQLite3 written and read back, metadata, merging, and
corrupt or truncated bags (a clear error, and what was read is kept)."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from vertex_suspension.ros import bags

from vertex_suspension.ros import messages as M
from vertex_suspension.estimation.vehicle_estimator import Frame


def _write(path, storage, n, t0=10**18, step=10**7, payload=4):
    T = bags.rosbags_types()
    rng = np.random.default_rng(0)
    with bags.BagWriter(path, {"synthetic": "true", "description": "SYNTHETIC test bag"}, storage=storage) as w:
        for i in range(n):
            names = [f"fr/q{j}" for j in range(payload)]
            f = Frame("estimates", t0 + i * step, names, list(rng.normal(size=payload)), [0.1] * payload,
                      [True] * payload)
            w.write(M.OUTPUT_TOPICS["estimates"], M.JOINT_STATE, f.stamp_ns + 5, M.joint_state(T, f))
    return path


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip(tmp_path, storage):
    p = _write(tmp_path / "b", storage, 50)
    assert (p / "metadata.yaml").is_file()
    reports = []
    msgs = list(bags.read_messages([p], reports=reports))
    assert len(msgs) == 50 and reports[0].complete and reports[0].storage == storage
    assert [m.log_ns for m in msgs] == sorted(m.log_ns for m in msgs)
    st, names, values, sigmas, valid = M.joint_state_fields(msgs[3].msg)
    assert st == 10**18 + 3 * 10**7 and names[0] == "fr/q0" and valid == [True] * 4
    assert bags.is_synthetic(bags.custom_data(p))
    assert bags.count_messages([p]) == 50


def test_mcap_is_zstd_chunked_with_the_rosbag2_metadata_inside(tmp_path):
    from mcap.reader import make_reader

    p = _write(tmp_path / "b", "mcap", 20)
    with (p / "b.mcap").open("rb") as fh:
        r = make_reader(fh)
        summary = r.get_summary()
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        meta = {m.name: m.metadata for m in r.iter_metadata()}
    assert "synthetic" in meta["rosbag2"]["serialized_metadata"]


def test_two_bags_merge_in_log_time_order(tmp_path):
    a = _write(tmp_path / "a", "mcap", 30, t0=10**18)
    b = _write(tmp_path / "b", "sqlite3", 30, t0=10**18 + 5 * 10**6)
    msgs = list(bags.read_messages([a, b]))
    assert len(msgs) == 60
    assert [m.log_ns for m in msgs] == sorted(m.log_ns for m in msgs)
    assert {m.bag for m in msgs[:4]} == {0, 1}


@pytest.mark.parametrize("storage,suffix", [("mcap", ".mcap"), ("sqlite3", ".db3")])
def test_truncated_bag_keeps_what_was_read(tmp_path, storage, suffix):
    # large enough for several MCAP chunks (rosbags closes a chunk at about 1 MB)
    p = _write(tmp_path / "b", storage, 6000, payload=60)
    q = tmp_path / "cut"
    shutil.copytree(p, q)
    f = next(q.glob(f"*{suffix}"))
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * 0.6)])
    reports = []
    msgs = list(bags.read_messages([q], reports=reports))
    rep = reports[0]
    assert not rep.complete and rep.error and "truncated" in rep.error
    assert 0 < len(msgs) < 6000 and rep.messages_read == len(msgs)
    assert rep.messages_expected == 6000 and rep.recovered_by_scan
    good = list(bags.read_messages([p]))
    for m in msgs[:: max(1, len(msgs) // 50)]:         # what was kept is what was written
        assert m.raw == good[[g.log_ns for g in good].index(m.log_ns)].raw


def test_garbage_bag_is_a_clear_error_not_a_crash(tmp_path):
    p = tmp_path / "junk"
    p.mkdir()
    (p / "junk.mcap").write_bytes(b"not an mcap file at all" * 10)
    reports = []
    assert list(bags.read_messages([p], reports=reports)) == []
    assert reports[0].error and not reports[0].complete
    with pytest.raises(bags.BagError):
        list(bags.read_messages([tmp_path / "missing"]))


def _fields_equal(a, b, path="msg"):
    """Field by field: arrays equal in dtype and value, everything else equal in type and value."""
    if isinstance(b, np.ndarray):
        assert isinstance(a, np.ndarray) and a.dtype == b.dtype, path
        np.testing.assert_array_equal(a, b, err_msg=path)
        return
    fields = getattr(b, "__dataclass_fields__", None)
    if fields is not None:
        for f in fields:
            if f != "__msgtype__":
                _fields_equal(getattr(a, f), getattr(b, f), f"{path}.{f}")
        return
    assert type(a) is type(b) and a == b, (path, a, b)


def test_fast_reader_reads_every_bundled_message_as_rosbags():
    """The replay's reader (``decode``) against the rosbags typestore, every message of the
    bundled impulse and slope bags and the first 20000 of the sweep (all input and truth
    types, glitch messages with one corner, IMU, load cell)."""
    from pathlib import Path
    root = Path(__file__).resolve().parents[2] / "bags"
    seen = set()
    for name, limit in (("impulse_00", None), ("impulse_05", None), ("slope", None), ("sweep", 20000)):
        for i, bm in enumerate(bags.read_messages([root / name])):
            if limit is not None and i >= limit:
                break
            got = bm.decoded
            assert type(got).__module__ == "vertex_suspension.ros.bags"      # the fast reader took it
            _fields_equal(got, bm.msg)
            seen.add(bm.msgtype)
    assert seen == {M.JOINT_STATE, M.WRENCH_STAMPED, M.IMU}


def test_fast_reader_leaves_bad_records_to_rosbags():
    """Truncated, unterminated, padded, big-endian or foreign records: rosbags decides (and
    raises its own error), so a replay counts them exactly as before."""
    T = bags.rosbags_types()
    f = Frame("estimates", 10**18 + 5, ["fr/theta", "fl/theta"], [0.1, 0.2], [0.01, 0.02], [True, False])
    raw = bytes(bags.typestore().serialize_cdr(M.joint_state(T, f), M.JOINT_STATE))
    good = bags.decode(raw, M.JOINT_STATE)
    assert type(good).__module__ == "vertex_suspension.ros.bags" and good.name == ["fr/theta", "fl/theta"]
    bad = [raw[:-9], raw[:30], raw + b"\0" * 8, raw.replace(b"fl/theta\0", b"fl/thetaX"),
           b"\x00\x00" + raw[2:], b"\x01\x01" + raw[2:]]
    for b in bad:
        try:
            want = bags.typestore().deserialize_cdr(b, M.JOINT_STATE)
        except Exception as exc:  # noqa: BLE001
            with pytest.raises(type(exc)):
                bags.decode(b, M.JOINT_STATE)
        else:
            got = bags.decode(b, M.JOINT_STATE)
            _fields_equal(got, want)
    # a type the fast reader does not know goes to rosbags
    diag = M.diagnostic_array(T, 10**18, {"fr": {"level": "OK", "message": "x"}})
    raw_d = bytes(bags.typestore().serialize_cdr(diag, M.DIAGNOSTIC_ARRAY))
    assert bags.decode(raw_d, M.DIAGNOSTIC_ARRAY).status[0].message == "x"


def test_joint_state_cdr_is_the_typestores():
    """The output frames' serialiser against rosbags' ``serialize_cdr`` of the same message:
    the same bytes, for random name lists (empty ones, every alignment), values (NaN, inf,
    -0.0), validity, stamps and frame ids, and empty arrays; and the fast reader reads it back."""
    T, ts = bags.rosbags_types(), bags.typestore()
    rng = np.random.default_rng(7)
    specials = [np.nan, np.inf, -np.inf, 0.0, -0.0, 1e-300]
    for trial in range(400):
        k = int(rng.choice([0, 1, 2, 3, 5, 16, 21]))
        names = ["".join(rng.choice(list("abcxyz/_0"), size=int(rng.integers(0, 10)))) for _ in range(k)]
        vals = [float(rng.choice(specials)) if rng.random() < 0.2 else float(rng.normal(0, 1e3)) for _ in range(k)]
        sig = [abs(v) for v in reversed(vals)]
        ok = [bool(rng.random() < 0.5) for _ in range(k)]
        stamp = int(rng.integers(0, 2**31 - 1)) * 10**9 + int(rng.integers(0, 10**9))
        fid = "" if trial % 3 else "base_link"[: trial % 10]
        f = Frame("estimates", stamp, names, vals, sig, ok)
        fields = M.frame_fields(f)
        msg = T.JointState(header=M.header(T, stamp, fid), name=fields["name"],
                           position=T.array(fields["position"]), velocity=T.array(fields["velocity"]),
                           effort=T.array(fields["effort"]))
        want = ts.serialize_cdr(msg, M.JOINT_STATE)
        got = bags.joint_state_cdr(stamp, names, vals, sig, [1.0 if v else 0.0 for v in ok], fid)
        assert got == want, (trial, k)
        back = bags.decode(got, M.JOINT_STATE)
        assert M.stamp_ns(back.header) == stamp and list(back.name) == names
        np.testing.assert_array_equal(back.position, np.array(vals, float))
    # arrays of different lengths (velocity and effort empty: a plain joint state)
    msg = T.JointState(header=M.header(T, 5), name=["a", "bb"], position=T.array([1.0, 2.0]),
                       velocity=T.array([]), effort=T.array([]))
    assert bags.joint_state_cdr(5, ["a", "bb"], [1.0, 2.0], [], []) == ts.serialize_cdr(msg, M.JOINT_STATE)


def _both_readers(path, monkeypatch):
    """iter_bag's records and report with its MCAP chunk reader, then with rosbags' own
    ``AnyReader.messages`` in its place."""
    out = []
    for fast in (True, False):
        with monkeypatch.context() as mp:
            if not fast:
                mp.setattr(bags, "_mcap_storages", lambda reader: None)
            rep = bags.BagReport(str(path))
            msgs = [(m.topic, m.msgtype, m.log_ns, m.raw) for m in bags.iter_bag(path, report=rep)]
            out.append((msgs, rep.as_dict()))
    return out


def test_the_chunk_reader_gives_rosbags_messages_order_and_errors(tmp_path, monkeypatch):
    """The replay's MCAP chunk reader against rosbags' reader: the same messages (bytes, log
    times, order) and the same report on a bundled bag of many chunks, on a bag whose chunks
    overlap in time (merged by log time), and on a copy with a damaged chunk (the same
    messages before the damage, the rest recovered by the scan)."""
    from pathlib import Path
    from rosbags.rosbag2.storage_mcap import McapReader

    slope = Path(__file__).resolve().parents[2] / "bags" / "slope"
    (fast, rf), (slow, rs) = _both_readers(slope, monkeypatch)
    assert len(fast) == rf["messages_expected"] and fast == slow and rf == rs

    # two chunks over the same time span: the second chunk's stamps fall between the first's
    over = tmp_path / "overlap"
    rng = np.random.default_rng(1)
    with bags.BagWriter(over, {"synthetic": "true"}) as w:
        for k in range(2):
            for i in range(1100):                      # about 1.1 MB: one chunk each
                w.write_raw("/x", M.JOINT_STATE, 10**18 + 10 * i + 5 * k, rng.bytes(1000))
    (fast, rf), (slow, rs) = _both_readers(over, monkeypatch)
    stamps = [m[2] for m in fast]
    assert len(fast) == 2200 and stamps == sorted(stamps) and fast == slow and rf == rs

    # a byte of the second chunk's compressed data changed: that chunk fails its CRC where the
    # merge reaches it (the bundled bags carry no chunk CRCs; the writer's do)
    bad = tmp_path / "damaged"
    shutil.copytree(over, bad)
    f = next(bad.glob("*.mcap"))
    r = McapReader(f)
    r.open()
    c = r.chunks[1]
    r.close()
    at = c.chunk_start_offset + 9 + 40 + len(c.compression) + c.compressed_size // 2
    data = bytearray(f.read_bytes())
    data[at] ^= 0xFF
    f.write_bytes(bytes(data))
    (fast, rf), (slow, rs) = _both_readers(bad, monkeypatch)
    assert rf["error"] and rf["crc_errors"] + rf["damaged_chunks"] >= 1
    assert 0 < len(fast) < 2200 and fast == slow and rf == rs
