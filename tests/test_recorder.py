"""The recorder node and ``bhr bag play`` on loopback DDS: round trips, a killed recorder, replay timing.

Each test starts real processes (``recorder``, ``bhr bag play``, and for the last one the simulated robot,
camera and egomotion) in its own ROS domain, publishes or listens from the probe, and waits with deadlines.
"""

from __future__ import annotations

import itertools
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import PointStamped
from mcap.reader import make_reader
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Int32, String
from visualization_msgs.msg import ImageMarker

from bhr_learning.bags import BagWriter, open_bag, topic_spec
from bhr_learning.bags.recording import CLOCK_RUNNING
from bhr_learning.datasets import Alignment, babbling_dataset, exploration_dataset
from bhr_ws.graph import GraphError, find_executable
from bhr_ws.testing import needs_executables

pytestmark = pytest.mark.integration

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
SEC = 1_000_000_000


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * SEC + msg.header.stamp.nanosec


def start_recorder(graph, bag: Path, topics: list[str], **params):
    return graph.start("recorder", {"output": str(bag), "topics": topics, **params})


def stop(proc, sig=signal.SIGINT) -> int:
    return proc.stop(timeout=20, sig=sig)


def wait_recording(recorder, topics: list[str], timeout: float = 30.0) -> None:
    """Wait until the recorder has logged a subscription to each of ``topics``."""
    deadline = time.monotonic() + timeout
    while not all(f"recording {t} [" in recorder.stderr() for t in topics):
        if not recorder.alive() or time.monotonic() > deadline:
            raise GraphError(f"recorder did not subscribe to {topics}:\n{recorder.stderr()}")
        time.sleep(0.05)


def acked(*publishers, timeout: float = 20.0) -> None:
    """Wait until every reliable subscriber has acknowledged what was published (delivery, not a sleep)."""
    for pub in publishers:
        assert pub.wait_for_all_acked(Duration(seconds=timeout)), f"{pub.topic_name}: not acknowledged in {timeout} s"


def test_round_trip_through_recorder_bag_and_datasets(ros_graph, tmp_path):
    bag = tmp_path / "session"
    topics = ["joint_states", "camera/image_raw", "egomotion/fixation", "markers", "babble/trial"]
    recorder = start_recorder(ros_graph, bag, topics, chunk_size_kb=64)
    probe = ros_graph.probe
    trial = probe.publisher("babble/trial", Int32, RELIABLE, timeout=30)
    states = probe.publisher("joint_states", JointState, RELIABLE, timeout=30)
    images = probe.publisher("camera/image_raw", Image, RELIABLE, timeout=30)
    fixations = probe.publisher("egomotion/fixation", PointStamped, RELIABLE, timeout=30)
    markers = probe.publisher("markers", ImageMarker, RELIABLE, timeout=30)
    names = ["j1", "j2"]
    t0 = 1_000 * SEC  # header stamps far from the receive times: they must come back untouched

    def at(t_ns: int):
        return divmod(t_ns, SEC)

    trial.publish(Int32(data=3))
    sent_images = []
    for k in range(20):
        t = t0 + k * 50_000_000
        msg = JointState(name=names, position=[0.01 * k, -0.02 * k], effort=[0.1, -0.1 * k])
        msg.header.stamp.sec, msg.header.stamp.nanosec = at(t)
        states.publish(msg)
        point = PointStamped()
        point.header.stamp.sec, point.header.stamp.nanosec = at(t)
        point.point.x, point.point.y = float(k), float(-k)
        fixations.publish(point)
        for colour, x in (("red", 100.0 + k), ("green", 300.0 - k)):
            marker = ImageMarker(ns=colour, action=ImageMarker.ADD, scale=12.0)
            marker.header.stamp.sec, marker.header.stamp.nanosec = at(t)
            marker.position.x, marker.position.y = x, 50.0
            markers.publish(marker)
        if k % 4 == 0:
            pixels = np.full((48, 64, 3), k, dtype=np.uint8)
            pixels[:, :, 1] = np.arange(64, dtype=np.uint8)
            image = Image(height=48, width=64, encoding="rgb8", step=64 * 3, data=pixels.tobytes())
            image.header.stamp.sec, image.header.stamp.nanosec = at(t)
            image.header.frame_id = "head_camera"
            images.publish(image)
            sent_images.append(pixels)
        time.sleep(0.005)
    acked(trial, states, images, fixations, markers)
    assert stop(recorder) == 0, recorder.stderr()
    assert "closed: 86 messages" in recorder.stderr()

    with open_bag(bag) as b:
        counts = {t: i.count for t, i in b.topics.items()}
        assert counts == {
            "/babble/trial": 1,
            "/joint_states": 20,
            "/camera/image_raw": 5,
            "/egomotion/fixation": 20,
            "/markers": 40,
        }
        decoded = {}
        for raw, msg in b.decoded():
            decoded.setdefault(raw.topic, []).append((raw.timestamp, msg))
        receive = [t for items in decoded.values() for t, _ in items]
    assert all(abs(t - time.time_ns()) < 600 * SEC for t in receive), "bag times are receive times (node clock)"
    js = decoded["/joint_states"]
    assert [stamp_ns(m) for _, m in js] == [t0 + k * 50_000_000 for k in range(20)]
    np.testing.assert_allclose([m.position[1] for _, m in js], [-0.02 * k for k in range(20)])
    got_images = [m for _, m in decoded["/camera/image_raw"]]
    assert all(m.encoding == "rgb8" and m.header.frame_id == "head_camera" for m in got_images)
    for m, pixels in zip(got_images, sent_images, strict=True):
        np.testing.assert_array_equal(np.asarray(m.data).reshape(48, 64, 3), pixels)
    assert [m.point.x for _, m in decoded["/egomotion/fixation"]] == [float(k) for k in range(20)]

    # The same bag through the datasets: stage 1 rows at the babbling period, stage 2 rows per frame.
    trial_start = decoded["/babble/trial"][0][0]
    stage1 = babbling_dataset(bag, joint_names=names, trials=[(3, t0)], period_s=0.1, steps_per_trial=10)
    assert stage1.columns == ("j1", "j2", "x", "y") and len(stage1) == 10
    np.testing.assert_allclose(stage1.column("x"), 2.0 * np.arange(10))
    np.testing.assert_allclose(stage1.column("j2"), -0.04 * np.arange(10))
    stage2 = exploration_dataset(bag, joint_names=names, alignment=Alignment("nearest", 0.001))
    assert len(stage2) == 20 and stage2.report.dropped == 0
    np.testing.assert_allclose(stage2.column("x_green"), 300.0 - np.arange(20))
    np.testing.assert_allclose(stage2.column("effort_j2"), -0.1 * np.arange(20))
    # Trial starts from the topic use bag (receive) time: the rows then need receive-time stamps as well.
    by_topic = babbling_dataset(bag, joint_names=names, time_source="receive", alignment=Alignment("nearest", 1.0))
    assert by_topic.groups.tolist() and set(by_topic.groups.tolist()) == {3}
    assert by_topic.stamps_ns[0] == trial_start

    # An independent reader, checking every CRC, agrees.
    (mcap_file,) = bag.glob("*.mcap")
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        per_topic: dict[str, int] = {}
        for _, channel, _ in reader.iter_messages():
            per_topic[channel.topic] = per_topic.get(channel.topic, 0) + 1
        assert reader.get_summary().statistics.message_count == 86
    assert per_topic == counts
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    # The file carries the same metadata in its rosbag2 record, so it still describes the bag on its own.
    with open(mcap_file, "rb") as f:
        (*_, closing) = [m.metadata for m in make_reader(f).iter_metadata() if m.name == "rosbag2"]
    assert closing["ROS_DISTRO"] == "jazzy" and yaml.safe_load(closing["serialized_metadata"]) == meta
    listed = [t["topic_metadata"] for t in meta["topics_with_message_count"]]
    qos = {t["name"]: t["offered_qos_profiles"] for t in listed}
    assert qos["/camera/image_raw"][0]["reliability"] == "reliable"


def test_recorder_matches_best_effort_publishers_records_every_topic_and_stops_on_sigterm(ros_graph, tmp_path):
    bag = tmp_path / "all"
    recorder = start_recorder(ros_graph, bag, [""], discovery_period_s=0.2)
    best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    pub = ros_graph.probe.publisher("chatter", String, best_effort, timeout=30)
    for i in range(5):
        pub.publish(String(data=f"hello {i}"))
        time.sleep(0.05)
    deadline = time.monotonic() + 10
    while "recording /chatter [std_msgs/msg/String] best_effort" not in recorder.stderr():
        assert time.monotonic() < deadline, recorder.stderr()
        time.sleep(0.05)
    time.sleep(0.3)  # best effort cannot be acknowledged: give the last datagrams a moment
    assert stop(recorder, signal.SIGTERM) == 0, "SIGTERM finalises the bag like SIGINT"
    assert "closed:" in recorder.stderr()
    with open_bag(bag) as b:
        assert "/chatter" in b.topics and b.topics["/chatter"].count >= 3
        assert b.topics["/chatter"].qos[0].reliability.name == "BEST_EFFORT"


def test_a_latched_message_before_the_first_clock_is_kept(ros_graph, tmp_path):
    """Under sim time a transient-local sample can reach the recorder before its first /clock does (handed over
    as the subscription matches): it is written with the first clock time, in order; with no /clock to the end it
    is counted, in the closing line and the bag's custom data."""
    latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    probe = ros_graph.probe
    trial = probe.node.create_publisher(Int32, "trial", latched)
    trial.publish(Int32(data=0))  # before any recorder exists: only the publisher's history holds it

    lonely_bag = tmp_path / "no_clock"
    lonely = start_recorder(ros_graph, lonely_bag, ["trial"], use_sim_time=True, discovery_period_s=0.2)
    wait_recording(lonely, ["/trial"])
    acked(trial)
    assert stop(lonely) == 0
    assert "1 received with no /clock after them" in lonely.stderr()
    assert CLOCK_RUNNING not in lonely.stderr()
    with open_bag(lonely_bag) as b:
        assert b.custom_data["bhr.recorder.before_first_clock"] == "1"
        assert b.topics["/trial"].count == 0

    bag = tmp_path / "held"
    recorder = start_recorder(ros_graph, bag, ["trial"], use_sim_time=True, discovery_period_s=0.2)
    wait_recording(recorder, ["/trial"])
    acked(trial)  # trial 0 is in the recorder now, and no /clock has been published in this domain yet
    clock = probe.publisher("/clock", Clock, RELIABLE, timeout=30)
    for sec in (5, 5, 5, 6, 6, 6):
        clock.publish(Clock(clock=TimeMsg(sec=sec)))
        time.sleep(0.1)
    trial.publish(Int32(data=1))
    acked(trial)
    assert stop(recorder) == 0
    assert "/clock after them" not in recorder.stderr()
    assert CLOCK_RUNNING in recorder.stderr()  # what the demo waits for before a session starts
    with open_bag(bag) as b:
        got = [(m.timestamp, msg.data) for m, msg in b.decoded(["/trial"])]
    assert [data for _, data in got] == [0, 1], got
    assert 5 * SEC <= got[0][0] <= got[1][0] <= 6 * SEC, got


def test_bad_parameter_is_one_clear_line(ros_graph, tmp_path):
    bad = ros_graph.start("recorder", {"output": str(tmp_path / "x"), "storage": "sqlite3"})
    assert bad.popen.wait(timeout=30) == 1
    assert "storage" in bad.stderr() and "Traceback" not in bad.stderr()
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "file").write_text("x")
    taken = ros_graph.start("recorder", {"output": str(tmp_path / "taken")})
    assert taken.popen.wait(timeout=30) == 1
    assert "output" in taken.stderr() and "exists already" in taken.stderr()


def test_sigkill_loses_at_most_the_last_chunk(ros_graph, tmp_path):
    """Kill -9 mid-recording, recover: the messages on disk are an unbroken prefix of what was sent.

    The bound: the recorder writes a chunk when it is chunk_period_s (0.5 s) old, so what can be lost is
    the open chunk (at most 0.5 s of data), plus what was in flight: at 100 Hz that is at most about
    100 * (0.5 + 1.0 s of slack for a loaded machine) = 150 messages.
    """
    bag = tmp_path / "killed"
    recorder = start_recorder(ros_graph, bag, ["joint_states"], chunk_period_s=0.5, metadata_period_s=0.5)
    pub = ros_graph.probe.publisher("joint_states", JointState, RELIABLE, timeout=30)
    sent = 0
    start = time.monotonic()
    while time.monotonic() - start < 3.0:
        pub.publish(JointState(name=["a"], position=[float(sent)]))
        sent += 1
        time.sleep(0.01)
    rate = sent / (time.monotonic() - start)
    recorder.stop(sig=signal.SIGKILL)
    assert recorder.returncode == -signal.SIGKILL
    assert (bag / "metadata.yaml").exists(), "metadata.yaml is written while recording"

    result = subprocess.run(
        [find_executable("bhr"), "bag", "recover", str(bag)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    with open_bag(bag) as b:
        got = [int(m.position[0]) for _, m in b.decoded(["/joint_states"])]
    assert got == list(range(len(got))), "an unbroken prefix of what was published"
    lost = sent - len(got)
    print(f"SIGKILL after {sent} messages at {rate:.0f} Hz: {len(got)} recovered, {lost} lost")
    assert 0 <= lost <= rate * (0.5 + 1.0), f"lost {lost} of {sent} messages at {rate:.0f} Hz:\n{result.stdout}"
    assert f"Recovered {len(got)} messages" in result.stdout


def test_demo_keeps_the_bag_of_a_recorder_that_died(ros_graph, tmp_path):
    """The demo's stop_recorder: a recorder that died (here SIGKILL) costs a warning, not the session's bag."""
    from bhr_ws.pipeline import DemoError, stop_recorder

    bag = tmp_path / "died"
    recorder = start_recorder(ros_graph, bag, ["joint_states"], chunk_period_s=0.2, metadata_period_s=0.2)
    pub = ros_graph.probe.publisher("joint_states", JointState, RELIABLE, timeout=30)
    for k in range(150):
        pub.publish(JointState(name=["a"], position=[float(k)]))
        time.sleep(0.01)
    acked(pub)
    time.sleep(0.6)  # past a chunk period: the first chunks are on disk
    recorder.popen.kill()
    recorder.popen.wait(timeout=10)
    said = []
    stop_recorder(recorder, bag, "the test session", said.append)
    assert len(said) == 1 and "ended with signal SIGKILL" in said[0], said
    with open_bag(bag) as b:
        got = [int(m.position[0]) for _, m in b.decoded(["/joint_states"])]
    assert 0 < len(got) <= 150 and got == list(range(len(got)))
    assert f"({len(got)} messages kept" in said[0]

    empty = start_recorder(ros_graph, tmp_path / "never", ["not_published"])
    time.sleep(1.0)
    empty.popen.kill()
    empty.popen.wait(timeout=10)
    with pytest.raises(DemoError, match="recorder of nothing ended with signal SIGKILL; its bag cannot be recovered"):
        stop_recorder(empty, tmp_path / "never", "nothing", said.append)


def write_chatter_bag(path: Path) -> Path:
    """21 String messages on /chatter 100 ms apart (2.0 s of bag time) and 3 on /other."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    writer = BagWriter(path)
    chatter = writer.add_topic(topic_spec("/chatter", "std_msgs/msg/String"))
    other = writer.add_topic(topic_spec("/other", "std_msgs/msg/String"))
    base = 5_000 * SEC
    for i in range(21):
        text = store.types["std_msgs/msg/String"](data=f"msg {i}")
        writer.write(chatter, base + i * 100_000_000, bytes(store.serialize_cdr(text, "std_msgs/msg/String")))
        if i % 10 == 0:
            writer.write(other, base + i * 100_000_000 + 1, bytes(store.serialize_cdr(text, "std_msgs/msg/String")))
    writer.close()
    return path


def play(graph, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [find_executable("bhr"), "bag", "play", *args], capture_output=True, text=True, timeout=timeout, env=graph.env
    )


def test_play_rate_remap_topics_and_clock(ros_graph, tmp_path):
    bag = write_chatter_bag(tmp_path / "chatter")
    probe = ros_graph.probe
    played = probe.subscribe("played", String, RELIABLE)
    original = probe.subscribe("chatter", String, RELIABLE)
    other = probe.subscribe("other", String, RELIABLE)
    clock = probe.subscribe("/clock", Clock, QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    result = play(
        ros_graph, str(bag), "--rate", "2", "--topics", "chatter", "--remap", "chatter:=played",
        "--clock", "50", "--wait-subscribers", "1",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    msgs = played.wait(21, timeout=10)
    assert [m.data for m in msgs] == [f"msg {i}" for i in range(21)]
    assert not original.messages and not other.messages, "remapped and selected topics only"
    span = played.receive_times[-1] - played.receive_times[0]
    # 2.0 s of bag time at rate 2: 1.0 s of wall time (generous bounds for a loaded machine).
    assert 0.8 < span < 1.6, f"played 2.0 s of bag in {span:.2f} s at rate 2"
    ticks = [m.clock.sec * SEC + m.clock.nanosec for m in clock.wait(10, timeout=10)]
    assert ticks == sorted(ticks)
    assert ticks[0] >= 5_000 * SEC and ticks[-1] == 5_000 * SEC + 20 * 100_000_000
    wall = clock.receive_times[-1] - clock.receive_times[0]
    assert (ticks[-1] - ticks[0]) / SEC / wall == pytest.approx(2.0, rel=0.35)


def test_play_errors_are_clear(ros_graph, tmp_path):
    bag = write_chatter_bag(tmp_path / "chatter")
    result = play(ros_graph, str(bag), "--topics", "nope")
    assert result.returncode == 1 and "no topic /nope" in result.stderr and "Traceback" not in result.stderr
    result = play(ros_graph, str(bag), "--wait-subscribers", "1", "--wait-timeout", "1")
    assert result.returncode == 1 and "0 of 1 subscriptions matched" in result.stderr

    from bhr_learning.bags import TopicSpec

    writer = BagWriter(tmp_path / "unknown")
    writer.write(writer.add_topic(TopicSpec("/mystery", "my_pkg/msg/Mystery")), 1, b"\0\1\0\0")
    writer.close()
    result = play(ros_graph, str(tmp_path / "unknown"))
    assert result.returncode == 1 and "my_pkg/msg/Mystery" in result.stderr and "my_pkg" in result.stderr


# -- last: a short simulated run, recorded, then its images replayed into a fresh egomotion node ----------
SIM_EXECUTABLES = ("dynamixel_driver", "camera", "egomotion")


@pytest.mark.slow
@needs_executables(*SIM_EXECUTABLES)
def test_simulated_run_recorded_and_replayed_into_egomotion(ros_graph, tmp_path):
    """Record driver + simulated camera + egomotion while the arms move; replay the images into a fresh
    egomotion node; its fixation trajectory matches the live one frame by frame (by image stamp).

    Tolerance: 1 px median and 5 px at most over the frames both runs processed, when the live node saw
    exactly the recorded frames. The estimator is deterministic on identical images, but its tracks and
    reference frame carry history: the camera starts last, so that both the live node and the recorder see
    it from its first frame (the camera waits for both subscribers), and the arms move only once the live node
    has processed a frame; still, on a loaded machine the live node may lose frames (depth-5 image queue), which
    changes the flow baseline of what follows.
    Then the accumulated paths part for good at the lost frame, so the frame-to-frame motion over consecutive
    frames both nodes processed is compared instead (median 0.5 px), and the counts are printed. Coverage is
    counted over the recorded frames from the live node's first one on.
    """
    bag = tmp_path / "sim_run"
    ros_graph.start("dynamixel_driver", {"port": "sim", "rate_hz": 50.0})
    recorder = start_recorder(ros_graph, bag, ["joint_states", "camera/image_raw", "egomotion/fixation"])
    live = ros_graph.start("egomotion", name="egomotion_live")
    wait_recording(recorder, ["/joint_states", "/egomotion/fixation"], timeout=60)
    probe = ros_graph.probe
    heard_live = probe.subscribe("egomotion/fixation", PointStamped, 10)
    # The first frame only once the live node and the recorder have both matched: the recorder subscribes when it
    # discovers the camera, after the live node, and a frame only the live node saw changed its flow baseline for
    # the rest of the run (seen under the full suite's load).
    camera = ros_graph.start("camera", {"source": "sim", "rate_hz": 5.0, "wait_subscribers": 2})
    wait_recording(recorder, ["/camera/image_raw"], timeout=60)
    # Each subscription matches the camera on its own; on a loaded machine the live node has been seen to
    # match 2 s after the recorder. The arms move only once it processes frames.
    heard_live.wait(1, timeout=60)
    commands = probe.publisher("joint_commands", JointState, timeout=30)
    names = ["r_shoulder_pitch", "l_shoulder_pitch", "r_shoulder_roll", "l_shoulder_roll", "r_elbow", "l_elbow"]
    start = time.monotonic()
    while (t := time.monotonic() - start) < 4.0:
        angle = 0.4 * np.sin(2 * np.pi * 0.5 * t)
        commands.publish(JointState(name=names, position=[angle, -angle, 0.2 * angle, -0.2 * angle, angle, -angle]))
        time.sleep(0.04)
    ros_graph.check_alive()
    camera.stop()
    time.sleep(0.5)  # the last frames reach egomotion and the recorder (no more frames are coming)
    live.stop()
    assert stop(recorder) == 0, recorder.stderr()

    with open_bag(bag) as b:
        frames = b.topics["/camera/image_raw"].count
        assert frames >= 12  # 5 Hz for 4 s of motion
        live_fix = {stamp_ns(m): (m.point.x, m.point.y) for _, m in b.decoded(["/egomotion/fixation"])}
        image_stamps = {stamp_ns(m) for _, m in b.decoded(["/camera/image_raw"])}
    moved = np.ptp(np.array(list(live_fix.values())), axis=0).max()
    assert moved > 2.0, f"the view hardly moved ({moved:.2f} px): nothing to compare"

    replay_node = ros_graph.start("egomotion", name="egomotion_replay")
    replayed = probe.subscribe("egomotion/fixation", PointStamped, 10)
    deadline = time.monotonic() + 30
    while probe.node.count_publishers("egomotion/fixation") < 1:  # the probe must hear the first fixation
        assert time.monotonic() < deadline and replay_node.alive(), replay_node.stderr()
        time.sleep(0.05)
    result = play(ros_graph, str(bag), "--topics", "camera/image_raw", "--rate", "0.5", "--wait-subscribers", "1")
    assert result.returncode == 0, result.stderr
    deadline = time.monotonic() + 20
    while len(replayed.messages) < frames and time.monotonic() < deadline:
        time.sleep(0.05)
    again = {stamp_ns(m): (m.point.x, m.point.y) for m in replayed.messages}
    common = sorted(set(live_fix) & set(again))
    # Recorded frames from the live node's first one on: the frames both nodes could have processed.
    window = [s for s in image_stamps if s >= min(live_fix)]
    assert len(common) >= 0.8 * len(window), f"{len(common)} common frames of {len(window)} ({frames} recorded)"
    # Each node anchors its fixation at its own first frame: compare the motion from the first common frame.
    live_path = np.array([live_fix[s] for s in common]) - live_fix[common[0]]
    replay_path = np.array([again[s] for s in common]) - again[common[0]]
    diff = np.hypot(*(live_path - replay_path).T)
    lost_live = len(image_stamps - set(live_fix))
    unrecorded = len(set(live_fix) - image_stamps)
    lost_replay = len(image_stamps - set(again))
    # Frame-to-frame motion over consecutive recorded frames that both nodes processed: a frame one node lost
    # shifts its accumulated path for good, but not the steps after it.
    order = sorted(image_stamps)
    pairs = [(a, b) for a, b in itertools.pairwise(order) if all(t in live_fix and t in again for t in (a, b))]
    steps = np.array(
        [np.hypot(*(np.subtract(live_fix[b], live_fix[a]) - np.subtract(again[b], again[a]))) for a, b in pairs]
    )
    summary = (
        f"{len(common)} frames, moved {moved:.1f} px, path difference median {np.median(diff):.2f} px, max "
        f"{diff.max():.2f} px; frame-to-frame difference median {np.median(steps):.2f} px over {len(pairs)} "
        f"steps; frames lost live {lost_live}, on replay {lost_replay}, processed live unrecorded {unrecorded}"
    )
    print(summary)
    if lost_live == lost_replay == unrecorded == 0:
        assert np.median(diff) <= 1.0 and diff.max() <= 5.0, summary
    else:  # a loaded machine: the nodes saw different frame sequences
        assert len(pairs) >= 0.5 * len(window) and np.median(steps) <= 0.5, summary
