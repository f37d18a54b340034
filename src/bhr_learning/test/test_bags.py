"""Bags on disk: write-then-read round trips, independent readers, splits, bad input, and recovery.

ROS-free: messages are serialized with the rosbags ROS 2 Jazzy type store.
"""

from __future__ import annotations

import shutil
import struct
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.stream_reader import CRCValidationError, StreamReader
from rosbags.typesys import Stores, get_typestore

from bhr_learning.bags import (
    BagError,
    BagWriter,
    ThreadedBagWriter,
    bag_info,
    open_bag,
    qos_profile,
    recover_bag,
    topic_spec,
)
from bhr_learning.bags import cli as bag_cli
from bhr_learning.bags.mcap_records import CHUNK_HEAD
from bhr_learning.bags.mcap_scan import scan_mcap
from bhr_learning.bags.mcap_writer import McapWriter

TS = get_typestore(Stores.ROS2_JAZZY)
JOINT_STATE = "sensor_msgs/msg/JointState"


def joint_state(i: int) -> bytes:
    """A JointState whose stamp and position both encode ``i`` (so order and content can be checked)."""
    stamp = TS.types["builtin_interfaces/msg/Time"](sec=i, nanosec=7)
    msg = TS.types[JOINT_STATE](
        header=TS.types["std_msgs/msg/Header"](stamp=stamp, frame_id=""),
        name=["a", "b"],
        position=np.array([float(i), -float(i)]),
        velocity=np.array([], dtype=float),
        effort=np.array([], dtype=float),
    )
    return bytes(TS.serialize_cdr(msg, JOINT_STATE))


def write_bag(path: Path, n: int = 50, **kwargs) -> Path:
    writer = BagWriter(path, **kwargs)
    topic = writer.add_topic(topic_spec("/joint_states", JOINT_STATE, [qos_profile()]))
    for i in range(n):
        writer.write(topic, 1_000_000_000 + i * 10_000_000, joint_state(i))
    writer.close()
    return path


def positions(path: Path) -> list[int]:
    with open_bag(path) as bag:
        return [int(m.position[0]) for _, m in bag.decoded(["/joint_states"])]


# -- the MCAP layer, small cases --------------------------------------------------------------------
def test_three_messages_read_back_by_both_readers_with_crcs(tmp_path):
    path = tmp_path / "three.mcap"
    w = McapWriter(path, chunk_size=1 << 20, chunk_period_s=0)
    sid = w.add_schema("std_msgs/msg/String", "ros2msg", b"string data")
    cid = w.add_channel("/chatter", sid, "cdr", {"offered_qos_profiles": ""})
    for i, text in enumerate(["a", "bb", "ccc"]):
        w.add_message(cid, 100 + i, TS.serialize_cdr(TS.types["std_msgs/msg/String"](data=text), "std_msgs/msg/String"))
    w.finish()

    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        got = [(m.log_time, bytes(m.data)) for _, _, m in reader.iter_messages()]
        summary = reader.get_summary()
    assert [t for t, _ in got] == [100, 101, 102]
    assert [TS.deserialize_cdr(d, "std_msgs/msg/String").data for _, d in got] == ["a", "bb", "ccc"]
    assert summary.statistics.message_count == 3 and len(summary.chunk_indexes) == 1
    # The non-seeking reader checks the data section CRC and every chunk CRC.
    with open(path, "rb") as f:
        kinds = [type(r).__name__ for r in StreamReader(f, validate_crcs=True).records]
    assert kinds[0] == "Header" and kinds[-1] == "Footer" and "DataEnd" in kinds

    report = scan_mcap(path)
    assert report.complete and report.messages == 3 and report.chunks_ok == 1 and report.trailing_bytes == 0


@pytest.mark.parametrize("compression", ["", "zstd", "lz4"])
def test_compressed_chunks_read_back_by_both_readers(tmp_path, compression):
    bag = write_bag(tmp_path / "bag", n=50, compression=compression, chunk_size=2048)
    assert positions(bag) == list(range(50))
    files = sorted(bag.glob("*.mcap"))
    with open(files[0], "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert len(summary.chunk_indexes) > 1
    assert {c.compression for c in summary.chunk_indexes} == {compression}
    with open(files[0], "rb") as stream:
        assert sum(1 for _ in make_reader(stream).iter_messages()) == 50
    # The compression lives inside the MCAP file; rosbag2's file-level compression stays off.
    assert yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["compression_mode"] == ""


def test_an_unknown_compression_names_the_valid_ones(tmp_path):
    with pytest.raises(ValueError, match="expected one of '', 'zstd', 'lz4'"):
        BagWriter(tmp_path / "bag", compression="gzip")
    assert not (tmp_path / "bag").exists()


def test_chunks_close_by_size_and_by_age(tmp_path):
    w = McapWriter(tmp_path / "c.mcap", chunk_size=300, chunk_period_s=1.0)
    cid = w.add_channel("/x", w.add_schema("std_msgs/msg/String", "ros2msg", b"string data"))
    start = w.bytes_written
    w.add_message(cid, 1, b"\0" * 100)
    assert w.bytes_written == start and w.pending_bytes > 100  # in memory, not full
    assert not w.chunk_due(now=w._chunk_opened + 0.5)
    assert w.chunk_due(now=w._chunk_opened + 1.0)
    w.add_message(cid, 2, b"\0" * 300)  # over chunk_size: written at once
    assert w.pending_bytes == 0 and w.bytes_written > start + 400
    assert w.flushed_counts[cid] == 2
    w.finish()


def test_a_flipped_byte_fails_the_crc_and_recovery_skips_that_chunk(tmp_path):
    bag = write_bag(tmp_path / "bag", n=60, chunk_size=1024, chunk_period_s=0)
    mcap = bag / "bag_0.mcap"
    data = bytearray(mcap.read_bytes())
    # Find the chunk records by walking the file (opcode + length), and damage the 2nd chunk's payload.
    pos, chunks = 8, []
    while pos < len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == 0x06:
            chunks.append((pos, length))
        if op == 0x0F:
            break
        pos += 9 + length
    assert len(chunks) >= 3
    at = chunks[1][0] + 9 + chunks[1][1] - 5
    data[at] ^= 0xFF
    mcap.write_bytes(bytes(data))
    with open(mcap, "rb") as f, pytest.raises(CRCValidationError):
        list(make_reader(f, validate_crcs=True).iter_messages())

    report = recover_bag(bag)
    (f,) = report.files
    assert f.chunks_damaged == 1 and f.rewritten
    got = positions(bag)
    assert len(got) < 60 and got == sorted(got)
    assert "damaged chunk" in report.format()


# -- the bag layer ----------------------------------------------------------------------------------
def test_round_trip_through_rosbags_and_mcap(tmp_path):
    bag = write_bag(tmp_path / "rt", n=200, chunk_size=2048, chunk_period_s=0)
    assert positions(bag) == list(range(200))
    with open_bag(bag) as b:
        stamps = [m.header.stamp.sec for _, m in b.decoded()]
        assert stamps == list(range(200))
        assert b.topics["/joint_states"].count == 200
        assert b.start_ns == 1_000_000_000 and b.end_ns == 1_000_000_000 + 199 * 10_000_000
        (qos,) = b.topics["/joint_states"].qos
        assert qos.reliability.name == "RELIABLE"
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == ["rt_0.mcap"] and meta["message_count"] == 200
    topic = meta["topics_with_message_count"][0]["topic_metadata"]
    assert topic["type_description_hash"].startswith("RIHS01_")
    assert topic["offered_qos_profiles"][0]["reliability"] == "reliable"
    with open(bag / "rt_0.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert sum(1 for _ in reader.iter_messages()) == 200
        assert reader.get_header().profile == "ros2"
        (schema,) = reader.get_summary().schemas.values()
        assert schema.name == JOINT_STATE and schema.encoding == "ros2msg" and b"float64[] position" in schema.data


def test_split_by_size_and_by_duration(tmp_path):
    by_size = write_bag(tmp_path / "size", n=300, chunk_size=1024, chunk_period_s=0, split_size=8 * 1024)
    info = bag_info(by_size)
    assert len(info.files) >= 3 and info.message_count == 300
    assert [f.name for f in info.files] == [f"size_{i}.mcap" for i in range(len(info.files))]
    assert positions(by_size) == list(range(300))

    # 50 messages 10 ms apart = 0.49 s of bag time; split every 0.1 s.
    by_time = write_bag(tmp_path / "time", n=50, split_duration_ns=100_000_000)
    meta = yaml.safe_load((by_time / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert len(meta["files"]) == 5 and [f["message_count"] for f in meta["files"]] == [10] * 5
    assert positions(by_time) == list(range(50))


def test_metadata_is_on_disk_from_the_start_and_counts_only_flushed_messages(tmp_path):
    writer = BagWriter(tmp_path / "live", chunk_size=1024, chunk_period_s=0, metadata_period_s=1e-9)
    meta_path = tmp_path / "live" / "metadata.yaml"
    assert yaml.safe_load(meta_path.read_text())["rosbag2_bagfile_information"]["message_count"] == 0
    topic = writer.add_topic(topic_spec("/joint_states", JOINT_STATE))
    for i in range(40):
        writer.write(topic, 1000 + i, joint_state(i))
    listed = yaml.safe_load(meta_path.read_text())["rosbag2_bagfile_information"]["message_count"]
    assert 0 < listed < 40  # what closed chunks hold; the open chunk is not on disk yet
    writer.abort()  # as if killed
    report = recover_bag(tmp_path / "live")
    assert report.messages == listed == report.listed_before


def test_truncated_anywhere_recovers_every_whole_chunk_before_the_cut(tmp_path):
    """Cut the file at many points: recovery returns a prefix that holds every chunk ending before the cut."""
    source = write_bag(tmp_path / "src", n=120, chunk_size=1500, chunk_period_s=0)
    mcap = source / "src_0.mcap"
    full = mcap.read_bytes()
    ends = []  # end offset of each chunk record
    pos = 8
    while True:
        op, length = struct.unpack_from("<BQ", full, pos)
        if op == 0x0F:
            break
        pos += 9 + length
        if op == 0x06:
            ends.append(pos)
    assert len(ends) >= 4
    per_chunk = scan_counts(mcap)
    for cut in [ends[0] - 1, ends[0], ends[1] + 3, ends[2] + 40, len(full) - 50, len(full) - 1]:
        bag = tmp_path / f"cut{cut}"
        shutil.copytree(source, bag)
        target = bag / "src_0.mcap"
        with open(target, "r+b") as f:
            f.truncate(cut)
        with pytest.raises(BagError, match="truncated"):
            open_bag(bag)
        report = recover_bag(bag)
        whole = sum(n for end, n in zip(ends, per_chunk, strict=True) if end <= cut)
        got = positions(bag)
        assert got == list(range(len(got))), "recovered messages are a prefix, in order"
        assert len(got) >= whole and report.messages == len(got)
        assert (bag / "src_0.mcap.damaged").exists()


def scan_counts(path: Path) -> list[int]:
    """Messages per chunk, in file order (through the scanner)."""
    counts: list[int] = []
    data = path.read_bytes()
    pos = 8
    while True:
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == 0x0F:
            return counts
        if op == 0x06:
            _s, _e, usize, _crc = CHUNK_HEAD.unpack_from(data, pos + 9)
            (clen,) = struct.unpack_from("<I", data, pos + 9 + CHUNK_HEAD.size)
            q = pos + 9 + CHUNK_HEAD.size + 4 + clen + 8
            n, end = 0, q + usize
            while q < end:
                inner_op, inner_len = struct.unpack_from("<BQ", data, q)
                n += inner_op == 0x05
                q += 9 + inner_len
            counts.append(n)
        pos += 9 + length


def test_recover_leaves_an_intact_bag_as_it_is(tmp_path):
    bag = write_bag(tmp_path / "ok", n=30)
    before = (bag / "ok_0.mcap").read_bytes()
    report = recover_bag(bag)
    assert report.messages == 30 and not report.files[0].rewritten
    assert (bag / "ok_0.mcap").read_bytes() == before
    assert positions(bag) == list(range(30))


def test_threaded_writer_drops_and_counts_when_the_queue_is_full(tmp_path):
    writer = BagWriter(tmp_path / "q")
    gate = threading.Event()
    real_write = writer.write

    def slow_write(*args):
        gate.wait(10)
        real_write(*args)

    writer.write = slow_write
    threaded = ThreadedBagWriter(writer, max_queue_bytes=3 * len(joint_state(0)))
    topic = threaded.add_topic(topic_spec("/joint_states", JOINT_STATE))
    accepted = [threaded.put(topic, 1000 + i, joint_state(i)) for i in range(10)]
    gate.set()
    summary = threaded.close()
    # The writer thread may already hold one message when the queue fills: 3 or 4 get through.
    kept = sum(accepted)
    assert 3 <= kept <= 4 and threaded.dropped[topic] == 10 - kept and threaded.received[topic] == 10
    assert summary.counts == {"/joint_states": kept}
    assert positions(tmp_path / "q") == list(range(kept))


# -- bad input: one clear error naming the file -----------------------------------------------------
def test_bad_inputs_are_one_clear_error(tmp_path):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    text = tmp_path / "notes.mcap"
    text.write_text("hello, I am not a bag\n")
    plain_dir = tmp_path / "plain"
    plain_dir.mkdir()
    cut_dir = write_bag(tmp_path / "cut", n=10)
    (cut_dir / "metadata.yaml").unlink()
    cases = [
        (tmp_path / "missing", "no such file"),
        (empty, "empty"),
        (text, "not a bag"),
        (plain_dir, "no metadata.yaml and no .mcap"),
        (cut_dir, "bhr bag recover"),
    ]
    for path, expected in cases:
        with pytest.raises(BagError) as info:
            open_bag(path)
        assert str(path) in str(info.value) and expected in str(info.value)

    bad_meta = write_bag(tmp_path / "badmeta", n=3)
    (bad_meta / "metadata.yaml").write_text("rosbag2_bagfile_information: [1, 2\n")
    with pytest.raises(BagError, match="not rosbag2 metadata"):
        open_bag(bad_meta)


def test_unknown_type_is_named_and_a_type_defined_in_the_bag_decodes(tmp_path):
    from bhr_learning.bags import TopicSpec

    writer = BagWriter(tmp_path / "types")
    undefined = writer.add_topic(TopicSpec("/mystery", "my_pkg/msg/Mystery"))
    defined = writer.add_topic(TopicSpec("/custom", "my_pkg/msg/Reading", (), "float64 value\nstring unit\n"))
    writer.write(undefined, 1, b"\x00\x01\x00\x00")
    store = get_typestore(Stores.ROS2_JAZZY)
    from rosbags.typesys import get_types_from_msg

    store.register(get_types_from_msg("float64 value\nstring unit\n", "my_pkg/msg/Reading"))
    reading = store.types["my_pkg/msg/Reading"](value=2.5, unit="V")
    writer.write(defined, 2, bytes(store.serialize_cdr(reading, "my_pkg/msg/Reading")))
    writer.close()
    with open_bag(tmp_path / "types") as bag:
        with pytest.raises(BagError, match=r"my_pkg/msg/Mystery \(topic /mystery\) is unknown"):
            list(bag.decoded(["/mystery"]))
        ((_, value),) = list(bag.decoded(["/custom"]))
        assert value.value == 2.5 and value.unit == "V"
        with pytest.raises(BagError, match="no topic /nope"):
            list(bag.messages(["/nope"]))


def test_undecodable_message_names_topic_or_is_skipped_and_counted(tmp_path):
    writer = BagWriter(tmp_path / "garbage")
    topic = writer.add_topic(topic_spec("/joint_states", JOINT_STATE))
    writer.write(topic, 1, joint_state(1))
    writer.write(topic, 2, b"\x00\x01\x00\x00\xff")
    writer.write(topic, 3, joint_state(3))
    writer.close()
    with open_bag(tmp_path / "garbage") as bag:
        with pytest.raises(BagError, match="/joint_states at 2 ns does not decode"):
            list(bag.decoded())
        assert [int(m.position[0]) for _, m in bag.decoded(skip_errors=True)] == [1, 3]
        assert bag.skipped["/joint_states"] == 1


def test_writer_refuses_an_existing_bag(tmp_path):
    write_bag(tmp_path / "once", n=1)
    with pytest.raises(BagError, match="exists already"):
        BagWriter(tmp_path / "once")


# -- real data: a bag written by the real rosbag2 recorder ------------------------------------------
@pytest.fixture
def talker(shared_data) -> Path:
    path = shared_data / "bags" / "talker"
    if not path.is_dir():
        pytest.skip(f"{path} not found")
    return path


@pytest.mark.parametrize("which", ["directory", "bare mcap"])
def test_real_rosbag2_bag_is_read_and_decoded(talker, which):
    path = talker if which == "directory" else talker / "talker.mcap"
    with open_bag(path) as bag:
        types = {t: i.msgtype for t, i in bag.topics.items()}
        assert types["/topic"] == "std_msgs/msg/String" and types["/rosout"] == "rcl_interfaces/msg/Log"
        texts = [m.data for _, m in bag.decoded(["/topic"])]
        logs = [m for _, m in bag.decoded(["/rosout"])]
        stamps = [raw.timestamp for raw, _ in bag.decoded(["/topic"])]
    assert texts == [f"Hello, world! {i}" for i in range(10)]
    assert stamps == sorted(stamps)
    assert len(logs) == 10 and logs[0].name == "minimal_publisher" and "Hello, world! 0" in logs[0].msg
    info = bag_info(path)
    assert info.message_count == 20 and info.duration_s == pytest.approx(4.531, abs=1e-3)


@pytest.mark.parametrize(("cut", "expected"), [(4000, 10), (2000, 0)])
def test_real_bag_recovers_after_truncation(talker, tmp_path, cut, expected):
    """The real recorder wrote one chunk (bytes 45..3010) then the summary: a cut in the summary loses
    nothing, a cut inside the chunk loses the chunk (and with it every channel, kept inside it)."""
    bag = tmp_path / "talker"
    shutil.copytree(talker, bag)
    with open(bag / "talker.mcap", "r+b") as f:
        f.truncate(cut)
    report = recover_bag(bag)
    assert report.files[0].rewritten
    assert report.per_topic.get("/topic", 0) == expected
    with open_bag(bag) as b:
        texts = [m.data for _, m in b.decoded(["/topic"])] if "/topic" in b.topics else []
    assert texts == [f"Hello, world! {i}" for i in range(expected)]
    if not expected:
        assert "a chunk record at byte 45" in report.format()


# -- the CLI ----------------------------------------------------------------------------------------
def test_cli_info_and_recover(tmp_path, capsys):
    import argparse

    parser = argparse.ArgumentParser(prog="bhr")
    bag_cli.add_bag_parser(parser.add_subparsers(dest="command"))
    bag = write_bag(tmp_path / "cli", n=5)
    args = parser.parse_args(["bag", "info", str(bag)])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "/joint_states" in out and "sensor_msgs/msg/JointState" in out and "5 msgs" in out
    args = parser.parse_args(["bag", "info", str(tmp_path / "nothing")])
    assert args.func(args) == 1
    assert "bhr bag info:" in capsys.readouterr().err
    args = parser.parse_args(["bag", "recover", str(bag)])
    assert args.func(args) == 0 and "Recovered 5 messages" in capsys.readouterr().out
