"""``bhr demo --record-images``: the camera goes into a compressed bag of its own beside a stage's bag.

The topic lists and paths are checked on their own; one short integration test records a few frames of the
simulated camera through the stage's recording helper (:class:`bhr_ws.pipeline.StageRecording`), with the flag off
and on, and reads the bags back with two readers (ours through rosbags, and the ``mcap`` library).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader
from sensor_msgs.msg import Image

from bhr_learning.bags import BagReader
from bhr_ws.cli import build_parser
from bhr_ws.pipeline import StageRecording, image_bag, image_bag_topics
from bhr_ws.progress import say
from bhr_ws.robot import start_robot
from bhr_ws.testing import needs_executables


def test_the_images_bag_holds_the_camera_and_the_stage_topics():
    stage2 = ["joint_states", "joint_commands", "markers"]
    assert image_bag_topics(stage2) == ["camera/image_raw", "joint_states", "joint_commands", "markers"]
    assert image_bag_topics(["camera/image_raw", "markers"]) == ["camera/image_raw", "markers"]
    assert image_bag(Path("/run/bags/babbling")) == Path("/run/bags/babbling_images")


def test_the_flag_is_off_unless_given():
    parser = build_parser()
    assert parser.parse_args(["demo"]).record_images is False
    assert parser.parse_args(["demo", "--record-images"]).record_images is True


def test_stage3_records_the_camera_beside_its_bag(tmp_path, monkeypatch):
    """``bhr_ws.imitate.start_robot`` with ``images_bag``: a second recorder of the camera and the stage's topics."""
    from bhr_ws import imitate

    started = []

    class Graph:
        def __init__(self) -> None:
            self.children: list = []

        def start(self, executable, params=None, name=None, node_name=None, **_):
            started.append((executable, params, node_name))

    monkeypatch.setattr(imitate, "start_driver_and_camera", lambda graph, **_: {"use_sim_time": True})
    stale = tmp_path / "imitation_images"
    stale.mkdir()  # a repeated stage 3 records afresh
    imitate.start_robot(Graph(), bag=tmp_path / "imitation", images_bag=stale)
    recorders = {node: params for exe, params, node in started if exe == "recorder"}
    stage = ["joint_states", "joint_commands", "markers", "imitation/motion"]
    assert recorders[None]["topics"] == stage and "compression" not in recorders[None]
    images = recorders["recorder_images"]
    assert images["topics"] == ["camera/image_raw", *stage]
    assert (images["output"], images["compression"], images["use_sim_time"]) == (str(stale), "lz4", True)
    assert not stale.exists()
    started.clear()
    imitate.start_robot(Graph(), bag=tmp_path / "imitation")
    assert [node for exe, _, node in started if exe == "recorder"] == [None]


def chunk_compressions(bag: Path) -> set[str]:
    compressions = set()
    for file in sorted(bag.glob("*.mcap")):
        with open(file, "rb") as stream:
            summary = make_reader(stream).get_summary()
            compressions |= {c.compression for c in summary.chunk_indexes}
    return compressions


def image_count_by_mcap(bag: Path) -> int:
    """Images read back by the mcap library (the other reader), each checked to be a whole 640x480 rgb8 frame."""
    count = 0
    for file in sorted(bag.glob("*.mcap")):
        with open(file, "rb") as stream:
            for _schema, channel, message in make_reader(stream).iter_messages(topics=["/camera/image_raw"]):
                assert channel.message_encoding == "cdr"
                assert len(message.data) > 640 * 480 * 3
                count += 1
    return count


@pytest.mark.integration
@needs_executables("ax12_sim", "dynamixel_driver", "camera", "recorder")
def test_images_are_recorded_only_with_the_flag(ros_graph, tmp_path):
    timing = start_robot(ros_graph, scene="sit", rate_hz=5.0)
    images = ros_graph.probe.subscribe("camera/image_raw", Image)
    images.wait(1, timeout=60)
    bags = {}
    for flag in (False, True):
        bag = tmp_path / "bags" / f"session_{'on' if flag else 'off'}"
        recording = StageRecording.start(
            ros_graph, bag, ["joint_states"], timing, f"recorder_{bag.name}", ["joint_states"], flag
        )
        seen = len(images.messages)
        # Five seconds of frames while recording: the graph shows the recorder subscribed before the publishers
        # have matched it, and on a loaded machine (the tests run two at a time) one second once gave a bag
        # without a single joint state.
        images.wait(seen + 25, timeout=60)
        recording.stop(say)
        bags[flag] = bag

    off, on = bags[False], bags[True]
    assert not image_bag(off).exists()
    for bag in (off, on):
        with BagReader(bag) as reader:
            assert set(reader.topics) == {"/joint_states"}, bag
            assert reader.topics["/joint_states"].count > 0
    with BagReader(image_bag(on)) as reader:
        assert set(reader.topics) == {"/camera/image_raw", "/joint_states"}
        assert reader.topics["/camera/image_raw"].count >= 2
        _, first = next(reader.decoded(["/camera/image_raw"]))
        assert (first.width, first.height, first.encoding) == (640, 480, "rgb8")
        recorded = reader.topics["/camera/image_raw"].count
    assert chunk_compressions(image_bag(on)) == {"lz4"}
    assert chunk_compressions(on) == {""}
    assert image_count_by_mcap(image_bag(on)) == recorded
    ros_graph.check_alive()
