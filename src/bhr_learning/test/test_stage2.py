"""Stage 2 learning from a bag (``learn_stage2``) and the through-the-world scores, without ROS.

The bag is synthetic but geometric: random arm poses at 10 Hz, their joint_states at 50 Hz, and the hand
markers where the sit scene's head camera sees them (arm FK projected through the camera model, size
``2 f R / Z``), so PONNET has a real map to learn. Small networks and few epochs keep it fast; the study's
settings (100 hidden units, 1000 epochs) are the defaults.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from bhr_driver.robot_model import RobotDescription
from bhr_learning.bags import BagWriter, topic_spec
from bhr_learning.stage2 import (
    Stage2Error,
    error_stats,
    learn_stage2,
    read_stage2_summary,
    read_validation,
    reprojection_errors,
)
from bhr_learning.stage2.limit_points import LIMIT_POINT_NAMES, read_limit_points
from bhr_learning.stage2.limits import LearnedLimits, write_limits
from bhr_learning.stage2.stops import StopEvidence
from bhr_learning.stage2.visibility import read_visibility
from bhr_perception.scene import SitGeometry, sit_camera

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
SEC = 1_000_000_000
ROBOT = RobotDescription.load()
NAMES = ROBOT.joint_names


def header(t_ns: int):
    sec, nsec = divmod(t_ns, SEC)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="")


def joint_state(t_ns: int, positions, efforts) -> bytes:
    msg = T["sensor_msgs/msg/JointState"](
        header=header(t_ns),
        name=NAMES,
        position=np.asarray(positions, dtype=float),
        velocity=np.array([], dtype=float),
        effort=np.asarray(efforts, dtype=float),
    )
    return bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def marker(t_ns: int, colour: str, x: float, y: float, size: float) -> bytes:
    c = T["std_msgs/msg/ColorRGBA"](r=0.0, g=0.0, b=0.0, a=0.0)
    msg = T["visualization_msgs/msg/ImageMarker"](
        header=header(t_ns),
        ns=colour,
        id=0,
        type=0,
        action=0,
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        scale=size,
        outline_color=c,
        filled=1,
        fill_color=c,
        lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
        points=[],
        outline_colors=[],
    )
    return bytes(TS.serialize_cdr(msg, "visualization_msgs/msg/ImageMarker"))


def seen_markers(q: np.ndarray) -> np.ndarray:
    """``[x_red, y_red, s_red, x_green, y_green, s_green]`` of a pose, as the sit camera projects the hands."""
    camera = sit_camera(ROBOT, SitGeometry())
    angles = dict(zip(NAMES, q.tolist(), strict=True))
    features = []
    for side in ("right", "left"):
        pixel, depth = camera.project(ROBOT.hand_position(side, angles))
        features += [pixel[0], pixel[1], 2 * camera.fx * ROBOT.hand_marker_radius / depth]
    return np.array(features)


def write_bag(path, frames: int, seed: int = 0, namespace: str = ""):
    """``frames`` camera frames at 10 Hz of random forward-reaching poses; returns (joints, markers) per frame.

    With ``namespace`` (``"/bhr2"``) the topics are the ones a recorder in that namespace writes."""
    rng = np.random.default_rng(seed)
    low = np.array([0.3, 0.3, -0.3, -0.3, -0.5, -0.5])
    high = np.array([1.4, 1.4, 0.8, 0.8, 1.2, 1.2])
    writer = BagWriter(path)
    js = writer.add_topic(topic_spec(f"{namespace}/joint_states", "sensor_msgs/msg/JointState"))
    mk = writer.add_topic(topic_spec(f"{namespace}/markers", "visualization_msgs/msg/ImageMarker"))
    t0 = 100 * SEC
    joints, markers = [], []
    for k in range(frames):
        q = rng.uniform(low, high)
        t = t0 + k * 100_000_000
        for i in range(5):  # joint_states at 50 Hz: the pose holds for the frame's 100 ms
            writer.write(js, t + i * 20_000_000, joint_state(t + i * 20_000_000, q, np.zeros(6)))
        f = seen_markers(q)
        writer.write(mk, t, marker(t, "red", *f[:3]))
        writer.write(mk, t, marker(t, "green", *f[3:]))
        joints.append(q)
        markers.append(f)
    writer.close()
    return np.array(joints), np.array(markers)


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    root = tmp_path_factory.mktemp("stage2")
    joints, markers = write_bag(root / "bag", 240)
    out = root / "run"
    limits = LearnedLimits.from_software(NAMES, [j.min for j in ROBOT.joints], [j.max for j in ROBOT.joints])
    limits.record_stop("r_elbow", "min", StopEvidence(math.radians(-52.0), -0.95, 12.0, 0.08))
    write_limits(limits, out / "limits.yaml")
    summary = learn_stage2(root / "bag", out, seed=1, epochs=300, hidden=30)
    return summary, joints, markers, out


def test_summary_file_has_one_typed_reader(learned, tmp_path):
    summary, _, _, out = learned
    read = read_stage2_summary(out / "stage2_summary.json")
    assert read.version == 1 and read.to_dict() == summary
    assert next(iter(json.loads((out / "stage2_summary.json").read_text()))) == "version"
    assert read.samples == summary["samples"] and read.limits == summary["limits"]
    broken = tmp_path / "stage2_summary.json"
    broken.write_text(json.dumps({**summary, "version": 3}))
    with pytest.raises(Stage2Error, match="version 3 is not supported"):
        read_stage2_summary(broken)
    broken.write_text(json.dumps({k: v for k, v in summary.items() if k != "validation"}))
    with pytest.raises(Stage2Error, match="missing key 'validation'"):
        read_stage2_summary(broken)


def test_summary_counts_and_files(learned):
    summary, joints, _, out = learned
    samples = summary["samples"]
    assert samples["frames"] == samples["kept"] == 240
    assert samples["train"] + samples["validation"] == 240 and samples["validation"] == 48
    assert summary["joint_names"] == NAMES
    for name in (
        "ponnet_forward.safetensors",
        "ponnet_forward.json",
        "ponnet_inverse.safetensors",
        "ponnet_inverse.json",
        "ponnet_validation.csv",
        "exploration_samples.csv",
        "limit_points.yaml",
        "stage2_summary.json",
        "ponnet_learning_curves.png",
        "ponnet_forward_predictions.png",
        "ponnet_workspace.png",
        "visibility.csv",
        "visibility.png",
    ):
        assert (out / name).is_file(), name
    assert json.loads((out / "stage2_summary.json").read_text())["samples"] == samples
    columns, rows = read_validation(out / "ponnet_validation.csv")
    assert columns[:6] == NAMES and columns[6:] == list(summary["features"]) and len(rows) == 48
    all_columns, all_rows = read_validation(out / "exploration_samples.csv")
    assert all_columns == columns and len(all_rows) == 240
    np.testing.assert_allclose(all_rows[:, :6], joints, atol=1e-6)
    # The held-out rows are rows of the data (joints written with 6 decimals).
    assert np.abs(joints[:, None, :] - rows[None, :, :6]).max(axis=2).min(axis=0).max() < 1e-5
    # Every frame saw both hands here: the visibility data say so, pose by pose.
    assert samples["visibility"] == {"frames": 240, "seen": {"red": 240, "green": 240}}
    visibility = read_visibility(out / "visibility.csv")
    assert visibility.joint_names == tuple(NAMES) and visibility.colours == ("red", "green")
    np.testing.assert_allclose(visibility.poses, joints, atol=1e-6)
    # limits.yaml in the run folder is part of the summary.
    assert summary["limits"]["r_elbow"] == {
        "min_deg": -52.0,
        "max_deg": 90.01,
        "min_source": "stop",
        "max_source": "software",
    }


def test_models_learn_the_map(learned):
    summary, _, markers, _ = learned
    val = summary["validation"]
    spread = markers.std(axis=0)
    forward = np.array([val["forward_rmse_px"][f] for f in summary["features"]])
    # Far better than guessing the mean (RMSE = spread) after a short training of a small net.
    assert np.all(forward < 0.5 * spread), (forward, spread)
    assert val["cycle_error_px"]["median"] < 0.5 * np.linalg.norm(spread)
    assert summary["training"]["forward"]["epochs_run"] <= 300
    print(
        f"forward RMSE px {np.round(forward, 1).tolist()} (spread {np.round(spread, 1).tolist()}); "
        f"cycle error median {val['cycle_error_px']['median']:.1f} px, p95 {val['cycle_error_px']['p95']:.1f} px"
    )


def test_limit_points_are_the_observed_extremes(learned):
    summary, _, markers, out = learned
    points = read_limit_points(out / "limit_points.yaml")
    right, left = markers[:, :3], markers[:, 3:]
    expected = [
        right[np.argmin(right[:, 0])],
        right[np.argmax(right[:, 0])],
        right[np.argmin(right[:, 1])],
        right[np.argmax(right[:, 1])],
        left[np.argmin(left[:, 0])],
        left[np.argmax(left[:, 0])],
        left[np.argmin(left[:, 1])],
        left[np.argmax(left[:, 1])],
    ]
    np.testing.assert_allclose(points, expected, atol=2e-3)
    assert list(summary["limit_points"]) == list(LIMIT_POINT_NAMES)


def test_same_seed_same_models(learned, tmp_path):
    summary, _, _, _ = learned
    again = learn_stage2(summary["bag"], tmp_path / "again", seed=1, epochs=300, hidden=30)
    assert again["validation"] == summary["validation"]
    assert again["limits"] is None  # no limits.yaml in that folder


def test_too_few_frames_is_a_clear_error(tmp_path):
    write_bag(tmp_path / "short", 5)
    with pytest.raises(Stage2Error, match="only 5 camera frames saw both markers"):
        learn_stage2(tmp_path / "short", tmp_path / "out", epochs=5, hidden=4)


def test_a_namespaced_bag_is_read_in_its_namespace(tmp_path):
    from bhr_learning.datasets import DatasetError
    from bhr_learning.learner_cli import options_from, parser

    write_bag(tmp_path / "bhr2", 5, namespace="/bhr2")
    with pytest.raises(DatasetError, match="/joint_states"):
        learn_stage2(tmp_path / "bhr2", tmp_path / "out", epochs=5, hidden=4)
    # In its namespace the topics are found (and the 5 frames are too few, as at the root).
    with pytest.raises(Stage2Error, match="only 5 camera frames saw both markers"):
        learn_stage2(tmp_path / "bhr2", tmp_path / "out", epochs=5, hidden=4, namespace="/bhr2")
    args = parser().parse_args(["stage2", "--bag", "b", "--out", "o", "--namespace", "/bhr2"])
    assert options_from(args).namespace == "/bhr2"


def test_reprojection_errors_by_hand():
    targets = np.array([[100.0, 100.0, 30.0, 300.0, 200.0, 40.0], [0.0, 0.0, 1.0, 10.0, 10.0, 1.0]])
    observed = np.array([[103.0, 104.0, 99.0, 300.0, 200.0, 1.0], [np.nan, np.nan, np.nan, 16.0, 18.0, 1.0]])
    errors = reprojection_errors(targets, observed)
    np.testing.assert_allclose(errors, [[5.0, 0.0], [np.nan, 10.0]])
    stats = error_stats(errors)
    assert stats["n"] == 3 and stats["missing"] == 1 and stats["median"] == 5.0 and stats["max"] == 10.0
    assert stats["p95"] == pytest.approx(9.5)
    with pytest.raises(ValueError, match=r"\(N, 6\)"):
        reprojection_errors(targets[:, :4], observed[:, :4])
