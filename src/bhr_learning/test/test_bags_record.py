"""The ``rosbag2`` metadata record in every MCAP file: written as rosbag2 writes it, read by bag info and recover.

Checked against the independent ``mcap`` reader (its ``iter_metadata``) and against metadata.yaml; ROS-free.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_typestore

from bhr_learning.bags import BagWriter, bag_info, open_bag, qos_profile, recover_bag, topic_spec
from bhr_learning.bags import cli as bag_cli
from bhr_learning.bags.mcap_writer import McapWriter

TS = get_typestore(Stores.ROS2_JAZZY)
JOINT_STATE = "sensor_msgs/msg/JointState"
DROPPED = "/joint_states=3, /chatter=1"


def joint_state(i: int) -> bytes:
    msg = TS.types[JOINT_STATE](
        header=TS.types["std_msgs/msg/Header"](
            stamp=TS.types["builtin_interfaces/msg/Time"](sec=i, nanosec=0), frame_id=""
        ),
        name=["a"],
        position=np.array([float(i)]),
        velocity=np.array([], dtype=float),
        effort=np.array([], dtype=float),
    )
    return bytes(TS.serialize_cdr(msg, JOINT_STATE))


def chatter(i: int) -> bytes:
    return bytes(TS.serialize_cdr(TS.types["std_msgs/msg/String"](data=f"hello {i}"), "std_msgs/msg/String"))


def write_bag(path: Path, n: int = 40, **kwargs) -> Path:
    """40 joint states (reliable) and 10 chatter messages (best effort), one unused topic, drop counts."""
    writer = BagWriter(path, **kwargs)
    js = writer.add_topic(topic_spec("/joint_states", JOINT_STATE, [qos_profile()]))
    ch = writer.add_topic(topic_spec("/chatter", "std_msgs/msg/String", [qos_profile("best_effort", depth=5)]))
    writer.add_topic(topic_spec("/unused", "std_msgs/msg/String", [qos_profile()]))
    for i in range(n):
        writer.write(js, 1_000_000_000 + i * 10_000_000, joint_state(i))
        if i % 4 == 0:
            writer.write(ch, 1_000_000_000 + i * 10_000_000 + 1, chatter(i))
    writer.custom_data["bhr.recorder.dropped"] = DROPPED
    writer.close()
    return path


def records(path: Path) -> list[dict[str, str]]:
    """The ``rosbag2`` records of a file, in file order, through the independent mcap reader."""
    with open(path, "rb") as f:
        return [dict(m.metadata) for m in make_reader(f, validate_crcs=True).iter_metadata() if m.name == "rosbag2"]


def metadata_yaml(bag: Path) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def test_each_file_has_the_record_at_open_and_close_and_the_last_equals_metadata_yaml(tmp_path):
    bag = write_bag(tmp_path / "b")
    found = records(bag / "b_0.mcap")
    assert len(found) == 2, "one record when the file opens, one just before it closes (as rosbag2)"
    assert all(set(r) == {"ROS_DISTRO", "serialized_metadata"} and r["ROS_DISTRO"] == "jazzy" for r in found)
    first, last = (yaml.safe_load(r["serialized_metadata"]) for r in found)
    assert first["message_count"] == 0 and first["topics_with_message_count"] == []
    assert last == metadata_yaml(bag)
    assert last["custom_data"]["bhr.recorder.dropped"] == DROPPED
    with open(bag / "b_0.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
        assert [i.name for i in summary.metadata_indexes] == ["rosbag2", "rosbag2"]
        assert summary.statistics.metadata_count == 2


def test_bare_mcap_info_shows_the_bag_from_its_record(tmp_path):
    bag = write_bag(tmp_path / "b")
    (bag / "metadata.yaml").unlink()
    info = bag_info(bag / "b_0.mcap")
    assert info.metadata_source == "rosbag2 record" and info.ros_distro == "jazzy" and not info.warnings
    assert {t.name: t.count for t in info.topics} == {"/joint_states": 40, "/chatter": 10, "/unused": 0}
    assert info.custom_data == {"bhr.recorder.dropped": DROPPED}
    assert info.start_ns == 1_000_000_000 and info.end_ns == 1_000_000_000 + 39 * 10_000_000
    qos = {t.name: t.qos[0] for t in info.topics}
    assert qos["/chatter"].reliability.name == "BEST_EFFORT" and qos["/chatter"].depth == 5
    text = info.format()
    assert "bhr.recorder.dropped: " + DROPPED in text and "best_effort/volatile/keep_last 5" in text
    assert "Part of a bag" not in text  # a one-file bag: the record lists exactly this file

    parser = argparse.ArgumentParser(prog="bhr")
    bag_cli.add_bag_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["bag", "info", str(bag / "b_0.mcap")])
    assert args.func(args) == 0


def test_lone_copy_of_the_file_reads_the_same(tmp_path):
    bag = write_bag(tmp_path / "b")
    lone = tmp_path / "elsewhere.mcap"
    shutil.copy(bag / "b_0.mcap", lone)
    info = bag_info(lone)
    assert info.custom_data == {"bhr.recorder.dropped": DROPPED} and info.message_count == 50
    assert info.bag_files == ("b_0.mcap",)  # the record names the file as the bag knew it


def test_split_files_each_carry_the_bag_as_it_stood_when_they_closed(tmp_path):
    bag = write_bag(tmp_path / "s", n=200, chunk_size=1024, chunk_period_s=0, split_size=6 * 1024)
    names = metadata_yaml(bag)["relative_file_paths"]
    assert len(names) >= 3
    for k, name in enumerate(names):
        found = records(bag / name)
        assert len(found) == 2
        opened, closed = (yaml.safe_load(r["serialized_metadata"]) for r in found)
        assert opened["relative_file_paths"] == names[: k + 1] and opened["files"][-1]["message_count"] == 0
        assert closed["relative_file_paths"] == names[: k + 1]
        with open(bag / name, "rb") as f:
            in_file = sum(1 for _ in make_reader(f).iter_messages())
        assert closed["files"][k]["message_count"] == in_file
        assert closed["message_count"] == sum(f["message_count"] for f in closed["files"])
    assert closed == metadata_yaml(bag), "the last file's closing record is the whole bag"
    middle = bag_info(bag / names[1])
    assert middle.bag_files == tuple(names[:2]) and "Part of a bag" in middle.format()


def cut_summary(path: Path) -> None:
    """Cut a finished file inside its summary: the footer and index are gone, every record before stays."""
    size = path.stat().st_size
    with open(path, "r+b") as f:
        f.truncate(size - 60)


@pytest.mark.parametrize("metadata", ["missing", "damaged"])
def test_recover_without_metadata_yaml_keeps_custom_data_and_qos_from_the_record(tmp_path, metadata):
    bag = write_bag(tmp_path / "r")
    if metadata == "missing":
        (bag / "metadata.yaml").unlink()
    else:
        (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [not, a, mapping\n")
    cut_summary(bag / "r_0.mcap")
    report = recover_bag(bag)
    assert report.files[0].rewritten and report.messages == 50
    assert "rosbag2 record in r_0.mcap" in report.format()
    assert ("unreadable" in report.format()) == (metadata == "damaged")
    meta = metadata_yaml(bag)
    assert meta["custom_data"]["bhr.recorder.dropped"] == DROPPED and "bhr.recovered" in meta["custom_data"]
    listed = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert listed["/chatter"]["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
    assert listed["/chatter"]["message_count"] == 10 and listed["/unused"]["message_count"] == 0
    (rebuilt,) = records(bag / "r_0.mcap")  # the old records are replaced by one for the recovered bag
    assert yaml.safe_load(rebuilt["serialized_metadata"]) == meta and rebuilt["ROS_DISTRO"] == "jazzy"
    with open_bag(bag) as b:
        assert b.topics["/joint_states"].count == 40


def test_recover_a_lone_file_writes_the_record_into_it(tmp_path):
    bag = write_bag(tmp_path / "r")
    lone = tmp_path / "lone.mcap"
    shutil.copy(bag / "r_0.mcap", lone)
    cut_summary(lone)
    report = recover_bag(lone)
    assert report.files[0].rewritten and not report.metadata_written
    info = bag_info(lone)
    assert info.metadata_source == "rosbag2 record" and info.message_count == 50
    assert info.custom_data["bhr.recorder.dropped"] == DROPPED and "bhr.recovered" in info.custom_data


def test_recover_a_split_bag_cut_in_its_last_file(tmp_path):
    bag = write_bag(tmp_path / "s", n=200, chunk_size=1024, chunk_period_s=0, split_size=6 * 1024)
    names = metadata_yaml(bag)["relative_file_paths"]
    before = [(bag / n).read_bytes() for n in names[:-1]]
    (bag / "metadata.yaml").unlink()
    cut_summary(bag / names[-1])
    recover_bag(bag)
    assert [(bag / n).read_bytes() for n in names[:-1]] == before, "intact files are left as they were"
    (rebuilt,) = records(bag / names[-1])
    assert yaml.safe_load(rebuilt["serialized_metadata"]) == metadata_yaml(bag)
    assert metadata_yaml(bag)["message_count"] == 250


def mcap_with_record(path: Path, items: dict[str, str] | None) -> Path:
    """One String message on /chatter, as another writer would leave it, with an optional rosbag2 record."""
    w = McapWriter(path, chunk_period_s=0)
    sid = w.add_schema("std_msgs/msg/String", "ros2msg", b"string data")
    cid = w.add_channel("/chatter", sid, "cdr", {"offered_qos_profiles": ""})
    w.add_message(cid, 5, chatter(0))
    if items is not None:
        w.add_metadata("rosbag2", items)
    w.finish()
    return path


@pytest.mark.parametrize(
    ("items", "problem"),
    [
        ({"ROS_DISTRO": "jazzy", "serialized_metadata": "{unclosed: [yaml"}, "is not YAML"),
        ({"ROS_DISTRO": "jazzy", "serialized_metadata": "- a list\n"}, "is not bag metadata"),
        ({"something": "else"}, "neither serialized_metadata nor ROS_DISTRO"),
    ],
)
def test_a_malformed_record_falls_back_to_the_summary_with_a_warning(tmp_path, items, problem):
    path = mcap_with_record(tmp_path / "bad.mcap", items)
    info = bag_info(path)
    assert info.message_count == 1 and [t.name for t in info.topics] == ["/chatter"]
    assert info.metadata_source == "MCAP summary"
    (warning,) = info.warnings
    assert problem in warning and str(path) in warning
    assert "Warning:" in info.format()
    report = recover_bag(path)  # intact: left as it is, nothing to keep from the record
    assert not report.files[0].rewritten


def test_files_without_a_full_record_open_as_before(tmp_path):
    plain = bag_info(mcap_with_record(tmp_path / "plain.mcap", None))  # e.g. written by Foxglove tools
    assert plain.metadata_source == "MCAP summary" and not plain.warnings and plain.message_count == 1
    iron = bag_info(mcap_with_record(tmp_path / "iron.mcap", {"ROS_DISTRO": "iron"}))  # rosbag2 before 0.25
    assert iron.ros_distro == "iron" and iron.metadata_source == "MCAP summary" and not iron.warnings


def test_the_real_rosbag2_bag_has_no_record_and_reads_as_before(shared_data):
    talker = shared_data / "bags" / "talker"
    if not talker.is_dir():
        pytest.skip(f"{talker} not found")
    assert records(talker / "talker.mcap") == []
    bare = bag_info(talker / "talker.mcap")
    assert bare.metadata_source == "MCAP summary" and not bare.warnings and bare.message_count == 20
    listed = bag_info(talker)
    assert listed.metadata_source == "metadata.yaml" and listed.message_count == 20
