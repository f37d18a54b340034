"""Datasets from bags: alignment rules on hand-checkable cases, then the three stages on synthetic bags."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from bhr_learning.bags import BagWriter, topic_spec
from bhr_learning.datasets import (
    Alignment,
    DatasetError,
    align,
    babbling_dataset,
    exploration_dataset,
    exploration_visibility,
    marker_trajectories,
)

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
MS = 1_000_000
SEC = 1_000_000_000
NAMES = ["j1", "j2"]


# -- alignment --------------------------------------------------------------------------------------
SAMPLE_T = np.array([0, 10, 20, 40]) * MS
SAMPLE_V = np.array([0.0, 1.0, 2.0, 4.0])


@pytest.mark.parametrize(
    ("rule", "tolerance_ms", "expected"),
    [
        # rows at:             0     4     6     10    15    30    34    45    60
        ("nearest", 5, [0.0, 0.0, 1.0, 1.0, 1.0, np.nan, np.nan, 4.0, np.nan]),
        ("nearest", 10, [0.0, 0.0, 1.0, 1.0, 1.0, 2.0, 4.0, 4.0, np.nan]),
        ("hold", 5, [0.0, 0.0, np.nan, 1.0, 1.0, np.nan, np.nan, 4.0, np.nan]),
        ("hold", 15, [0.0, 0.0, 0.0, 1.0, 1.0, 2.0, 2.0, 4.0, np.nan]),
        ("linear", 10, [0.0, 0.4, 0.6, 1.0, 1.5, 3.0, np.nan, np.nan, np.nan]),
        ("linear", 20, [0.0, 0.4, 0.6, 1.0, 1.5, 3.0, 3.4, np.nan, np.nan]),
    ],
)
def test_alignment_rules_by_hand(rule, tolerance_ms, expected):
    rows = np.array([0, 4, 6, 10, 15, 30, 34, 45, 60]) * MS
    got, valid = align(rows, SAMPLE_T, SAMPLE_V, Alignment(rule, tolerance_ms / 1000))
    np.testing.assert_allclose(got, expected)
    np.testing.assert_array_equal(valid, ~np.isnan(expected))


def test_alignment_of_several_columns_and_nan_samples():
    values = np.array([[0.0, 10.0], [1.0, np.nan], [2.0, 12.0]])
    got, valid = align(np.array([0, 9, 20]) * MS, np.array([0, 10, 20]) * MS, values, Alignment("nearest", 0.002))
    np.testing.assert_allclose(got[[0, 2]], [[0.0, 10.0], [2.0, 12.0]])
    assert valid.tolist() == [True, False, True]  # the sample it would use has no second column


def test_alignment_names_are_validated():
    with pytest.raises(ValueError, match="expected one of nearest, linear, hold"):
        Alignment("cubic")
    with pytest.raises(ValueError, match="tolerance_s"):
        Alignment("nearest", -1.0)
    with pytest.raises(ValueError, match="ascending"):
        align(np.array([0]), np.array([2, 1]), np.array([0.0, 1.0]), Alignment())


# -- synthetic bags ---------------------------------------------------------------------------------
def header(t_ns: int):
    sec, nsec = divmod(t_ns, SEC)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="")


def ser(msg, msgtype: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, msgtype))


def joint_state(t_ns: int, positions, efforts=None, names=NAMES) -> bytes:
    return ser(
        T["sensor_msgs/msg/JointState"](
            header=header(t_ns),
            name=list(names),
            position=np.asarray(positions, dtype=float),
            velocity=np.array([], dtype=float),
            effort=np.asarray(efforts if efforts is not None else [], dtype=float),
        ),
        "sensor_msgs/msg/JointState",
    )


def fixation(t_ns: int, x: float, y: float) -> bytes:
    point = T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0)
    return ser(T["geometry_msgs/msg/PointStamped"](header=header(t_ns), point=point), "geometry_msgs/msg/PointStamped")


def rotation(t_ns: int, z: float) -> bytes:
    vector = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=z)
    return ser(
        T["geometry_msgs/msg/Vector3Stamped"](header=header(t_ns), vector=vector), "geometry_msgs/msg/Vector3Stamped"
    )


def marker(t_ns: int, colour: str, x: float, y: float, size: float, action: int = 0) -> bytes:
    colour_msg = T["std_msgs/msg/ColorRGBA"](r=0.0, g=0.0, b=0.0, a=0.0)
    msg = T["visualization_msgs/msg/ImageMarker"](
        header=header(t_ns),
        ns=colour,
        id=0,
        type=0,
        action=action,
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        scale=size,
        outline_color=colour_msg,
        filled=1,
        fill_color=colour_msg,
        lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
        points=[],
        outline_colors=[],
    )
    return ser(msg, "visualization_msgs/msg/ImageMarker")


class BagBuilder:
    def __init__(self, path):
        self.writer = BagWriter(path)
        self.ids: dict[str, int] = {}
        self.path = path

    def add(self, topic: str, msgtype: str, t_ns: int, data: bytes) -> None:
        if topic not in self.ids:
            self.ids[topic] = self.writer.add_topic(topic_spec(topic, msgtype))
        self.writer.write(self.ids[topic], t_ns, data)

    def close(self):
        self.writer.close()
        return self.path


def babbling_bag(path, gap=None, rotation_gap=None, with_rotation=False):
    """Two trials (ids 7 and 8) of 1 s; joint_states at 50 Hz (q1 = t, q2 = -t), fixation at 25 Hz (x = 10 t);
    with ``with_rotation``, egomotion/rotation with the fixation's stamps (z = 0.1 t, outside ``rotation_gap``)."""
    b = BagBuilder(path)
    b.add("/babble/trial", "std_msgs/msg/Int32", 1 * SEC, ser(T["std_msgs/msg/Int32"](data=7), "std_msgs/msg/Int32"))
    b.add("/babble/trial", "std_msgs/msg/Int32", 2 * SEC, ser(T["std_msgs/msg/Int32"](data=8), "std_msgs/msg/Int32"))
    for k in range(101):
        t = SEC + k * 20 * MS
        if gap is not None and gap[0] <= t < gap[1]:
            continue
        b.add("/joint_states", "sensor_msgs/msg/JointState", t, joint_state(t, [t / SEC, -t / SEC]))
    for k in range(51):
        t = SEC + k * 40 * MS
        b.add("/egomotion/fixation", "geometry_msgs/msg/PointStamped", t, fixation(t, 10 * t / SEC, 0.5))
        if with_rotation and not (rotation_gap is not None and rotation_gap[0] <= t < rotation_gap[1]):
            b.add("/egomotion/rotation", "geometry_msgs/msg/Vector3Stamped", t, rotation(t, 0.1 * t / SEC))
    return b.close()


def test_stage1_rows_per_step_with_trial_ids(tmp_path):
    bag = babbling_bag(tmp_path / "b")
    ds = babbling_dataset(bag, joint_names=NAMES, period_s=0.125, alignment=Alignment("linear", 0.04))
    assert ds.columns == ("j1", "j2", "x", "y")
    # Trial 7: 1.000 .. 1.875 (8 steps); trial 8: 2.000 .. 3.000 (data ends at 3.0, inclusive): 9 steps.
    assert ds.groups.tolist() == [7] * 8 + [8] * 9
    t = ds.stamps_ns / SEC
    np.testing.assert_allclose(t[:3], [1.0, 1.125, 1.25])
    np.testing.assert_allclose(ds.column("j1"), t)
    np.testing.assert_allclose(ds.column("j2"), -t)
    np.testing.assert_allclose(ds.column("x"), 10 * t)
    assert ds.report.dropped == 0 and ds.report.kept == 17
    # A bag without egomotion/rotation (older bags, a robot without it): the columns as ever, and the report says so.
    assert "no /egomotion/rotation in the bag: no rotation column" in ds.report.format()
    limited = babbling_dataset(tmp_path / "b", joint_names=NAMES, steps_per_trial=3)
    assert limited.groups.tolist() == [7, 7, 7, 8, 8, 8]


def test_stage1_rotation_is_a_column_sampled_like_the_fixation(tmp_path):
    bag = babbling_bag(tmp_path / "rot", with_rotation=True)
    ds = babbling_dataset(bag, joint_names=NAMES, period_s=0.125, alignment=Alignment("linear", 0.04))
    assert ds.columns == ("j1", "j2", "x", "y", "rotation")
    t = ds.stamps_ns / SEC
    assert ds.groups.tolist() == [7] * 8 + [8] * 9
    np.testing.assert_allclose(ds.column("x"), 10 * t)
    np.testing.assert_allclose(ds.column("rotation"), 0.1 * t)  # linear between samples 40 ms apart, as x
    assert "image rotation from /egomotion/rotation" in ds.report.format()
    # Not asked for: the columns as without it.
    without = babbling_dataset(bag, joint_names=NAMES, rotation_topic=None)
    assert without.columns == ("j1", "j2", "x", "y") and "egomotion/rotation" not in without.report.format()


def test_stage1_rows_without_rotation_are_dropped_and_counted(tmp_path):
    bag = babbling_bag(tmp_path / "rgap", rotation_gap=(int(1.2 * SEC), int(1.6 * SEC)), with_rotation=True)
    ds = babbling_dataset(bag, joint_names=NAMES, alignment=Alignment("nearest", 0.03))
    assert ds.report.missing["no /egomotion/rotation (nearest within 0.03 s)"] == 3 and len(ds) == 14
    with pytest.raises(DatasetError, match="expected geometry_msgs/msg/Vector3Stamped"):
        babbling_dataset(bag, joint_names=NAMES, rotation_topic="egomotion/fixation")


def test_stage1_rows_without_data_are_dropped_and_counted(tmp_path):
    # No joint_states from 1.2 s to 1.6 s: steps at 1.25, 1.375, 1.5 have nothing within 30 ms.
    bag = babbling_bag(tmp_path / "gap", gap=(int(1.2 * SEC), int(1.6 * SEC)))
    ds = babbling_dataset(bag, joint_names=NAMES, alignment=Alignment("nearest", 0.03))
    assert ds.report.candidates == 17 and ds.report.dropped == 3 and len(ds) == 14
    reasons = ds.report.missing
    assert reasons["no /joint_states position of j1 (nearest within 0.03 s)"] == 3
    assert not np.isnan(ds.data).any()
    assert "dropped 3" in ds.report.format()


def test_stage1_explicit_trials_and_missing_topics(tmp_path):
    bag = babbling_bag(tmp_path / "b")
    ds = babbling_dataset(bag, joint_names=NAMES, trials=[(0, int(1.5 * SEC))], steps_per_trial=2)
    assert ds.groups.tolist() == [0, 0] and ds.stamps_ns.tolist() == [int(1.5 * SEC), int(1.625 * SEC)]
    with pytest.raises(DatasetError, match="no topic /camera/fixation"):
        babbling_dataset(bag, joint_names=NAMES, fixation_topic="camera/fixation")
    with pytest.raises(DatasetError, match="no topic /babble/start"):
        babbling_dataset(bag, joint_names=NAMES, trial_topic="babble/start")
    with pytest.raises(DatasetError, match=r"carries joint.* j9"):
        babbling_dataset(bag, joint_names=["j1", "j9"])
    with pytest.raises(ValueError, match="time source"):
        babbling_dataset(bag, joint_names=NAMES, time_source="wall")


def test_stage1_default_joint_names_come_from_the_robot_description(tmp_path):
    b = BagBuilder(tmp_path / "robot")
    from bhr_driver.robot_model import RobotDescription

    names = [j.name for j in sorted(RobotDescription.load().joints, key=lambda j: j.servo_id)]
    for k in range(10):
        t = SEC + k * 50 * MS
        b.add("/joint_states", "sensor_msgs/msg/JointState", t, joint_state(t, np.arange(6) + k, names=names))
        b.add("/egomotion/fixation", "geometry_msgs/msg/PointStamped", t, fixation(t, k, -k))
    b.close()
    ds = babbling_dataset(tmp_path / "robot", trials=[(1, SEC)], period_s=0.05)
    assert ds.columns[:6] == tuple(names) and ds.columns[0] == "r_shoulder_pitch"
    np.testing.assert_allclose(ds.data[2], [2, 3, 4, 5, 6, 7, 2, -2])


def exploration_bag(path):
    """Frames every 100 ms; frame 3 misses the green marker; joint_states at 100 Hz with effort."""
    b = BagBuilder(path)
    for k in range(60):
        t = SEC + k * 10 * MS
        b.add("/joint_states", "sensor_msgs/msg/JointState", t, joint_state(t, [k, 2 * k], [0.1 * k, -0.1]))
    for f in range(5):
        t = SEC + f * 100 * MS + 2 * MS  # stamps 2 ms after a joint sample
        b.add("/markers", "visualization_msgs/msg/ImageMarker", t + MS, marker(t, "red", 100 + f, 200, 12))
        if f != 3:
            b.add("/markers", "visualization_msgs/msg/ImageMarker", t + MS, marker(t, "green", 300, 50 + f, 9))
    b.add("/markers", "visualization_msgs/msg/ImageMarker", 3 * SEC, marker(3 * SEC, "blue", 1, 1, 1))
    b.add("/markers", "visualization_msgs/msg/ImageMarker", 3 * SEC, marker(3 * SEC, "red", 1, 1, 1, action=2))
    return b.close()


def test_stage2_joints_loads_and_marker_features(tmp_path):
    ds = exploration_dataset(exploration_bag(tmp_path / "e"), joint_names=NAMES, alignment=Alignment("nearest", 0.005))
    features = ("x_red", "y_red", "s_red", "x_green", "y_green", "s_green")
    assert ds.columns == ("j1", "j2", "effort_j1", "effort_j2", *features)
    assert len(ds) == 4 and ds.report.missing["no green marker in the frame"] == 1
    frame0 = ds.data[0]
    np.testing.assert_allclose(frame0, [0, 0, 0.0, -0.1, 100, 200, 12, 300, 50, 9])
    np.testing.assert_allclose(ds.select(["j1", "x_red"])[:, 1], [100, 101, 102, 104])
    skipped = ds.report.skipped_messages
    assert any("blue" in k for k in skipped) and any("action" in k for k in skipped)
    wrong = "topic /joint_states is sensor_msgs/msg/JointState; expected visualization_msgs/msg/ImageMarker"
    with pytest.raises(DatasetError, match=wrong):
        exploration_dataset(tmp_path / "e", joint_names=NAMES, marker_topic="joint_states")


def test_visibility_counts_every_frame_and_each_lost_marker(tmp_path):
    """Frame 0 sees both; 1: red reported lost; 2: both lost (only REMOVE messages); 3: no green message at all;
    4: no joint state within the tolerance (dropped). Frames 1-3 are not in the stage-2 dataset."""
    b = BagBuilder(tmp_path / "v")
    for k in range(40):  # joint states every 10 ms up to 390 ms
        t = SEC + k * 10 * MS
        b.add("/joint_states", "sensor_msgs/msg/JointState", t, joint_state(t, [k, -k], [0.0, 0.0]))
    remove = 1  # ImageMarker.REMOVE
    frames = {0: ("add", "add"), 1: ("remove", "add"), 2: ("remove", "remove"), 3: ("add", None), 4: ("add", "add")}
    for f, actions in frames.items():
        t = SEC + f * 100 * MS
        for colour, action in zip(("red", "green"), actions, strict=True):
            if action is not None:
                message = marker(t, colour, 10.0, 20.0, 5.0, action=0 if action == "add" else remove)
                b.add("/markers", "visualization_msgs/msg/ImageMarker", t + MS, message)
    bag = b.close()
    seen = exploration_visibility(bag, joint_names=NAMES, alignment=Alignment("nearest", 0.005))
    assert seen.columns == ("j1", "j2", "seen_red", "seen_green")
    np.testing.assert_array_equal(seen.data, [[0, 0, 1, 1], [10, -10, 0, 1], [20, -20, 0, 0], [30, -30, 1, 0]])
    assert (
        seen.report.candidates == 5
        and seen.report.missing["no /joint_states position of j1 (nearest within 0.005 s)"] == 1
    )
    assert len(exploration_dataset(bag, joint_names=NAMES, alignment=Alignment("nearest", 0.005))) == 1


def test_stage3_trajectories_by_segment(tmp_path):
    b = BagBuilder(tmp_path / "s")
    string = "std_msgs/msg/String"
    b.add("/imitation/motion", string, int(0.95 * SEC), ser(T[string](data="push"), string))
    b.add("/imitation/motion", string, int(1.25 * SEC), ser(T[string](data=""), string))
    b.add("/imitation/motion", string, int(1.45 * SEC), ser(T[string](data="lift_left"), string))
    for f in range(8):
        t = SEC + f * 100 * MS
        b.add("/markers", "visualization_msgs/msg/ImageMarker", t, marker(t, "red", f, 0, 5))
        b.add("/markers", "visualization_msgs/msg/ImageMarker", t, marker(t, "green", -f, 0, 6))
    b.close()
    ds = marker_trajectories(tmp_path / "s")
    assert ds.group_names == {0: "push", 1: "lift_left"}
    assert ds.groups.tolist() == [0, 0, 0, 1, 1, 1]
    np.testing.assert_allclose(ds.column("x_red"), [0, 1, 2, 5, 6, 7])
    assert ds.report.missing["frames outside any segment"] == 2
    whole = marker_trajectories(tmp_path / "s", segment_topic=None)
    assert len(whole) == 8 and whole.group_names == {0: "all"}
    with pytest.raises(KeyError, match="no column 'x_blue'"):
        whole.column("x_blue")
