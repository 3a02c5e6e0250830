"""Malformed bags given to the replay (SYNTHETIC input bags): every one ends in a clear one-line
error and keeps what could be read; a bag with no usable input exits non-zero with the reason;
a truncated SQLite3 bag gives back its rows before the damage; MCAP chunks carry CRCs and a
mismatch is reported and counted."""
from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from vertex_suspension.model.params import load_config
from vertex_suspension.ros import bags
from vertex_suspension.ros import messages as M
from vertex_suspension.ros import replay
from vertex_suspension.ros import simulate as RS
from vertex_suspension.sim import scenarios as S


@pytest.fixture(scope="module")
def run():
    return S.run_impulse(load_config(), 2, t0=1.0, t_end=2.5)


@pytest.fixture(scope="module")
def mcap_bag(run, tmp_path_factory):
    d = tmp_path_factory.mktemp("in") / "impulse"
    RS.write_run(run, d, {"synthetic": "true"})
    return d


@pytest.fixture(scope="module")
def sqlite_bag(run, tmp_path_factory):
    d = tmp_path_factory.mktemp("in") / "impulse_db"
    with bags.BagWriter(d, {"synthetic": "true"}, storage="sqlite3") as w:
        for log_ns, topic, msgtype, msg in RS.run_events(run):
            w.write(topic, msgtype, log_ns, msg)
    return d


def _replay(bag, tmp_path, capsys):
    out = tmp_path / "out"
    code = replay.cmd_replay([str(bag)], str(out), progress=False, plots=False)
    err = capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else None
    return code, err, summary


def _one_line_errors(err: str) -> None:
    assert "Traceback" not in err
    for line in err.strip().splitlines():
        assert line.startswith("vertex-suspension replay: "), line


@pytest.mark.parametrize("content", [b"\x00\xff\xfe binary \x80\x81", b"just a scalar\n", b"- a\n- list\n",
                                     b"rosbag2_bagfile_information:\n  message_count: lots\n",
                                     b"rosbag2_bagfile_information: [1, 2]\n", b"key: [unclosed\n"])
def test_bad_metadata_is_one_line_and_the_mcap_is_still_replayed(mcap_bag, tmp_path, capsys, content):
    bag = tmp_path / "bag"
    shutil.copytree(mcap_bag, bag)
    (bag / "metadata.yaml").write_bytes(content)
    code, err, summary = _replay(bag, tmp_path, capsys)
    _one_line_errors(err)
    assert code == replay.EXIT_DAMAGED and "metadata.yaml" in err
    assert summary["output_frames"]["estimates"] > 100           # the MCAP was intact: replayed


def _rewrite(src: Path, dst: Path, keep=lambda bm: True, retype=None) -> None:
    with bags.BagWriter(dst) as w:
        for bm in bags.read_messages([src]):
            if not keep(bm):
                continue
            if retype and bm.topic in retype:
                w.write(bm.topic, retype[bm.topic], bm.log_ns, bags.typestore().types[retype[bm.topic]](data="x"))
            else:
                w.write_raw(bm.topic, bm.msgtype, bm.log_ns, bm.raw)


def test_no_input_topic_exits_non_zero_with_the_reason(mcap_bag, tmp_path, capsys):
    bag = tmp_path / "noinput"
    _rewrite(mcap_bag, bag, keep=lambda bm: bm.topic not in M.input_topics())
    code, err, summary = _replay(bag, tmp_path, capsys)
    _one_line_errors(err)
    assert code == replay.EXIT_NO_INPUT and "no usable input" in err and M.SWINGARM_TOPIC in err
    assert summary["no_usable_input"]


def test_input_topic_of_the_wrong_type_exits_non_zero(mcap_bag, tmp_path, capsys):
    bag = tmp_path / "wrongtype"
    _rewrite(mcap_bag, bag, retype={M.SWINGARM_TOPIC: "std_msgs/msg/String"})
    code, err, summary = _replay(bag, tmp_path, capsys)
    _one_line_errors(err)
    assert code == replay.EXIT_NO_INPUT and "std_msgs/msg/String" in err
    assert any("wrong type" in k for k in summary["counts"]["rejected"])


@pytest.mark.parametrize("frac", [0.5, 0.9])
def test_truncated_sqlite_gives_back_the_rows_before_the_damage(sqlite_bag, tmp_path, capsys, frac):
    total = sum(1 for _ in bags.read_messages([sqlite_bag]))
    bag = tmp_path / "cut"
    shutil.copytree(sqlite_bag, bag)
    f = next(bag.glob("*.db3"))
    data = f.read_bytes()
    f.write_bytes(data[:int(len(data) * frac)])
    reports = []
    got = list(bags.read_messages([bag], reports=reports))
    assert (frac - 0.15) * total < len(got) < total
    good = {(m.log_ns, m.topic): m.raw for m in bags.read_messages([sqlite_bag])}
    assert all(good[(m.log_ns, m.topic)] == m.raw for m in got)     # what came back is what was written
    code, err, summary = _replay(bag, tmp_path, capsys)
    _one_line_errors(err)
    assert code == replay.EXIT_DAMAGED and summary["output_frames"]["estimates"] > 0


def _chunks(data: bytes) -> list[tuple[int, int]]:
    p, out = 8, []
    while p + 9 <= len(data):
        op, ln = data[p], struct.unpack_from("<Q", data, p + 1)[0]
        if op == 0x06:
            out.append((p, ln))
        if op == 0x02:                # data end
            break
        p += 9 + ln
    return out


def test_written_mcap_chunks_carry_crcs_and_a_mismatch_is_counted(mcap_bag, tmp_path, capsys):
    f = next(mcap_bag.glob("*.mcap"))
    data = f.read_bytes()
    chunks = _chunks(data)
    assert chunks and all(struct.unpack_from("<I", data, p + 9 + 24)[0] != 0 for p, _ in chunks)
    bag = tmp_path / "flipped"
    shutil.copytree(mcap_bag, bag)
    g = next(bag.glob("*.mcap"))
    b = bytearray(data)
    p, ln = chunks[0]
    at = p + 9 + ln - 200                  # inside the first chunk's (compressed) records
    for k in range(64):
        b[at + k] ^= 0x5A
    g.write_bytes(bytes(b))
    reports = []
    list(bags.read_messages([bag], reports=reports))
    assert reports[0].crc_errors + reports[0].damaged_chunks == 1 and not reports[0].complete
    code, err, summary = _replay(bag, tmp_path, capsys)
    _one_line_errors(err)
    assert "CRC" in err and summary["crc_errors"] + summary["damaged_chunks"] == 1
    # the other chunks are replayed; a bag of one chunk has nothing left, and says so
    assert code == (replay.EXIT_DAMAGED if len(chunks) > 1 else replay.EXIT_NO_INPUT)


def test_a_damaged_chunk_among_several_keeps_the_others(tmp_path):
    src = tmp_path / "many"
    T = bags.rosbags_types()
    with bags.BagWriter(src) as w:
        for i in range(6000):
            w.write("/t", M.JOINT_STATE, 10**9 + i * 10**7, T.JointState(
                header=T.Header(stamp=T.Time(sec=1, nanosec=i), frame_id=""), name=["a"] * 8,
                position=bags.np.random.default_rng(i).normal(size=8), velocity=bags.np.zeros(800),
                effort=bags.np.zeros(8)))
    f = next(src.glob("*.mcap"))
    data = bytearray(f.read_bytes())
    chunks = _chunks(bytes(data))
    assert len(chunks) >= 3
    p, ln = chunks[1]
    for k in range(64):
        data[p + 9 + ln // 2 + k] ^= 0x5A
    f.write_bytes(bytes(data))
    reports = []
    got = list(bags.read_messages([src], reports=reports))
    assert reports[0].crc_errors + reports[0].damaged_chunks == 1
    assert 6000 * (1 - 1.5 / len(chunks)) < len(got) < 6000
    assert [m.log_ns for m in got] == sorted(m.log_ns for m in got)


def test_replay_summary_accounts_for_every_input(mcap_bag, tmp_path, capsys):
    code, err, summary = _replay(mcap_bag, tmp_path, capsys)
    assert code == 0 and summary["unaccounted"] == {}
    read = summary["messages"]["by_topic"]
    ins = summary["inputs"]
    assert ins["swingarm"]["received"] == read[M.SWINGARM_TOPIC]
    assert ins["actuator"]["received"] == read[M.ACTUATOR_TOPIC]


# -- corrupted bags, drawn by Hypothesis -------------------------------------------------------------
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

corruption = st.tuples(st.sampled_from(["truncate", "flip", "zero"]), st.floats(0.0, 1.0), st.integers(1, 512),
                       st.integers(1, 255))


def _corrupt(src: Path, dst: Path, how) -> None:
    kind, where, length, xor = how
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst)
    f = next(p for p in dst.iterdir() if p.suffix in (".mcap", ".db3"))
    data = bytearray(f.read_bytes())
    at = int(where * (len(data) - 1))
    if kind == "truncate":
        data = data[:at]
    else:
        for k in range(at, min(at + length, len(data))):
            data[k] = (data[k] ^ xor) if kind == "flip" else 0
    f.write_bytes(bytes(data))


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(how=corruption)
def test_any_corrupted_bag_replays_without_raising(mcap_bag, sqlite_bag, tmp_path, storage, how):
    src = mcap_bag if storage == "mcap" else sqlite_bag
    bag = tmp_path / "corrupt"
    _corrupt(src, bag, how)
    reports: list = []
    sum(1 for _ in bags.read_messages([bag], reports=reports))
    assert reports[0].error is None or "\n" not in reports[0].error        # one line
    res = replay.run_replay([bag], progress=False, keep_frames=True)
    assert res.summary["unaccounted"] == {}
    for f in res.frames:
        assert all(np.isfinite(v) for v, ok in zip(f.values, f.valid) if ok)
