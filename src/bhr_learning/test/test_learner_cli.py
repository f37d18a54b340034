"""The learner's command line and the babbler's plan, ROS-free: hand-checkable pieces, then stage 1 end to end.

Stage 1 data come from :func:`bhr_ws.sim_world.simulate_babbling` (the simulated chain and crawl camera,
offline), written into a real rosbag2 bag the way the recorder writes a live session: ``joint_states`` and
``egomotion/fixation`` (and, in newer bags, ``egomotion/rotation``) with header stamps, ``babble/trial``
markers at the trial starts and -1 at the end.
"""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.typesys import Stores, get_typestore

from bhr_learning.bags import BagWriter, topic_spec
from bhr_learning.learner import (
    BABBLING_DATA_VERSION,
    DATA_FILE,
    SCHEMA_FILE,
    BabblingTable,
    LearnerError,
    Progress,
    TrainingJob,
    TrainingOptions,
    read_babbling_data,
    write_babbling_data,
)
from bhr_learning.learner_cli import cli
from bhr_learning.stage1 import learn_body_schema, read_body_schema
from bhr_learning.stage1.babbling import AX12_NO_LOAD_SPEED_RAD_S, END_OF_BABBLING, BabblingData, plan_babbling, ramp
from bhr_ws.sim_world import simulate_babbling

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
SEC = 1_000_000_000
PERIOD_NS = 125_000_000


# -- the babbler's plan -----------------------------------------------------------------------------
def test_ramp_by_hand():
    steps = ramp(np.array([0.0, 1.0]), np.array([0.25, 1.0]), 0.1)
    np.testing.assert_allclose(steps, [[0.25 / 3, 1.0], [0.5 / 3, 1.0], [0.25, 1.0]])
    assert ramp(np.zeros(2), np.zeros(2), 0.1).shape == (0, 2)
    assert len(ramp(np.zeros(1), np.array([0.2]), 0.1)) == 2  # exactly two steps, not three
    with pytest.raises(ValueError, match="max_step"):
        ramp(np.zeros(1), np.ones(1), 0.0)


def test_plan_stays_inside_limits_and_speed_and_returns_to_rest():
    names = ["a", "b", "c"]
    limits = np.array([[-1.0, 1.0], [-0.5, 0.5], [-1.5, 1.5]])
    initial = np.array([0.0, 0.45, 1.6])  # b near its limit, c a hair outside (clipped, never a jump)
    max_speed = 0.5 * AX12_NO_LOAD_SPEED_RAD_S
    plan = plan_babbling(
        names,
        initial,
        limits,
        design="study",
        amplitude=0.3,
        trials=4,
        steps=30,
        period_s=0.125,
        seed=3,
        max_speed_rad_s=max_speed,
    )
    assert plan.trials == 4
    assert np.all(plan.positions >= limits[:, 0]) and np.all(plan.positions <= limits[:, 1])
    assert plan.max_step() <= max_speed * 0.125 + 1e-9
    np.testing.assert_allclose(plan.initial, [0.0, 0.45, 1.5])
    np.testing.assert_allclose(plan.positions[-1], plan.initial, atol=1e-12)
    # Every trial keeps exactly its planned steps, in order.
    trial_rows = plan.trial[plan.trial != END_OF_BABBLING]
    assert trial_rows.tolist() == np.repeat(np.arange(4), 30).tolist()
    # velocity = step / period: the servo reaches each reference one period after the previous one.
    k = 5
    np.testing.assert_allclose(plan.velocity(k), np.abs(plan.positions[k] - plan.positions[k - 1]) / 0.125)
    # Same seed, same plan.
    again = plan_babbling(
        names,
        initial,
        limits,
        design="study",
        amplitude=0.3,
        trials=4,
        steps=30,
        period_s=0.125,
        seed=3,
        max_speed_rad_s=max_speed,
    )
    np.testing.assert_array_equal(plan.positions, again.positions)


def test_progress_lines_are_throttled_but_phases_and_the_end_always_pass():
    lines: list[str] = []
    progress = Progress(lines.append, period_s=3600.0)
    progress.line("phase one")
    progress(1, 10)  # throttled: within the period of the last line
    progress(5, 10)
    progress(10, 10)  # the end always passes
    progress(7, 0.5, 0.25)  # a PONNET epoch: throttled
    progress("a message")
    assert lines == ["phase one", "learning: 10/10 (100 %)", "a message"]
    assert progress.latest == "a message"
    progress(8, 0.5, 0.25)
    assert progress.latest == "epoch 8, 0.5, 0.25"


# -- stage 1 from a bag -----------------------------------------------------------------------------
def _header(t_ns: int):
    sec, nsec = divmod(t_ns, SEC)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="")


def _ser(msg, msgtype: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, msgtype))


def write_babbling_bag(
    path, data: BabblingData, *, fixation: bool = True, rotation: bool = False, start_ns: int = 100 * SEC
):
    """A bag as the recorder writes a babbling session: one row per step, trial markers, -1 at the end;
    with ``rotation``, the session's image rotation on egomotion/rotation as the egomotion node publishes it."""
    writer = BagWriter(path)
    ids = {}
    for topic, msgtype in [
        ("/babble/trial", "std_msgs/msg/Int32"),
        ("/joint_states", "sensor_msgs/msg/JointState"),
        *([("/egomotion/fixation", "geometry_msgs/msg/PointStamped")] if fixation else []),
        *([("/egomotion/rotation", "geometry_msgs/msg/Vector3Stamped")] if rotation else []),
    ]:
        ids[topic] = writer.add_topic(topic_spec(topic, msgtype))
    previous = None
    for k, (row, trial) in enumerate(zip(data.X, data.trial, strict=True)):
        t = start_ns + k * PERIOD_NS
        if trial != previous:
            writer.write(ids["/babble/trial"], t, _ser(T["std_msgs/msg/Int32"](data=int(trial)), "std_msgs/msg/Int32"))
            previous = trial
        state = T["sensor_msgs/msg/JointState"](
            header=_header(t),
            name=list(data.joint_names),
            position=np.asarray(row[:-2], dtype=float),
            velocity=np.array([], dtype=float),
            effort=np.array([], dtype=float),
        )
        writer.write(ids["/joint_states"], t, _ser(state, "sensor_msgs/msg/JointState"))
        if fixation:
            point = T["geometry_msgs/msg/Point"](x=float(row[-2]), y=float(row[-1]), z=0.0)
            msg = T["geometry_msgs/msg/PointStamped"](header=_header(t), point=point)
            writer.write(ids["/egomotion/fixation"], t, _ser(msg, "geometry_msgs/msg/PointStamped"))
        if rotation:
            vector = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=float(data.image_rotation[k]))
            msg = T["geometry_msgs/msg/Vector3Stamped"](header=_header(t), vector=vector)
            writer.write(ids["/egomotion/rotation"], t, _ser(msg, "geometry_msgs/msg/Vector3Stamped"))
    end = start_ns + len(data.X) * PERIOD_NS
    writer.write(ids["/babble/trial"], end, _ser(T["std_msgs/msg/Int32"](data=END_OF_BABBLING), "std_msgs/msg/Int32"))
    # The robot at rest after the babbling: rows the learner must not use.
    for k in range(8):
        t = end + k * PERIOD_NS
        state = T["sensor_msgs/msg/JointState"](
            header=_header(t),
            name=list(data.joint_names),
            position=np.full(len(data.joint_names), 9.0),
            velocity=np.array([], dtype=float),
            effort=np.array([], dtype=float),
        )
        writer.write(ids["/joint_states"], t, _ser(state, "sensor_msgs/msg/JointState"))
        if fixation:
            point = T["geometry_msgs/msg/Point"](x=99.0, y=99.0, z=0.0)
            msg = T["geometry_msgs/msg/PointStamped"](header=_header(t), point=point)
            writer.write(ids["/egomotion/fixation"], t, _ser(msg, "geometry_msgs/msg/PointStamped"))
    writer.close()
    return path


@pytest.fixture(scope="module")
def session() -> BabblingData:
    # The fast stand-in for the camera (geometric fixation + 0.5 px random walk), short but separable babbling.
    return simulate_babbling(design="independent", trials=12, steps=40, estimator="truth", seed=1)


@pytest.fixture(scope="module")
def learned(tmp_path_factory, session) -> tuple[Path, Path, str]:
    """``learner stage1`` run once on the session's bag: (bag, output folder, what it printed)."""
    root = tmp_path_factory.mktemp("stage1")
    bag = write_babbling_bag(root / "babbling", session, rotation=True)
    out = root / "run"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = cli(["stage1", "--bag", str(bag), "--out", str(out), "--seed", "0"])
    assert status == 0, printed.getvalue()
    return bag, out, printed.getvalue()


def test_stage1_cli_writes_the_body_schema_and_the_data_matrix(learned, session):
    from bhr_learning import stage1

    _, out, printed = learned
    assert "[learner] stage 1: 480 rows from 12 trials" in printed
    assert "Body schema: 2 limb(s)" in printed
    limbs = [sorted(limb) for limb in stage1.read_body_schema(out / SCHEMA_FILE).limbs]
    assert sorted(limbs) == sorted(map(sorted, session.truth_limbs))
    # The data matrix is the session itself (the rest rows after the -1 marker were dropped).
    table = np.loadtxt(out / DATA_FILE, delimiter=",", comments="#", ndmin=2, dtype=str)
    assert table[0].tolist() == ["trial", *session.joint_names, "x", "y", "rotation"]
    values = table[1:].astype(float)
    np.testing.assert_array_equal(values[:, 0], session.trial)
    np.testing.assert_allclose(values[:, 1:-1], session.X, atol=1e-6)
    np.testing.assert_allclose(values[:, -1], session.image_rotation, atol=1e-6)


def test_babbling_data_reads_back_as_written(learned, session, tmp_path):
    _, out, _ = learned
    table = read_babbling_data(out / DATA_FILE)
    assert table.version == BABBLING_DATA_VERSION and table.columns == (*session.joint_names, "x", "y", "rotation")
    assert table.has_rotation and table.joint_names == tuple(session.joint_names)
    np.testing.assert_array_equal(table.trial, session.trial)
    np.testing.assert_allclose(table.X, session.X, atol=1e-6)
    np.testing.assert_allclose(table.rotation, session.image_rotation, atol=1e-6)
    assert table.comment.startswith("stage 1 data matrix from ")
    # A file from before the version line reads the same; a newer layout or a broken row is one clear error.
    legacy = tmp_path / "legacy.csv"
    legacy.write_text("# old session\ntrial,a,x,y\n3,0.5,1.0,2.0\n")
    old = read_babbling_data(legacy)
    assert old.version == 1 and old.columns == ("a", "x", "y") and old.trial.tolist() == [3]
    np.testing.assert_array_equal(old.fixation, [[1.0, 2.0]])
    # Version 1 had no rotation column: a file that says otherwise is refused.
    mixed = tmp_path / "mixed.csv"
    mixed.write_text("# babbling_data version 1\ntrial,a,x,y,rotation\n3,0.5,1.0,2.0,0.1\n")
    with pytest.raises(ValueError, match=r"mixed\.csv: a rotation column in a version 1 file"):
        read_babbling_data(mixed)
    newer = tmp_path / "newer.csv"
    newer.write_text("# babbling_data version 9\ntrial,a\n")
    with pytest.raises(ValueError, match="version 9"):
        read_babbling_data(newer)
    broken = tmp_path / "broken.csv"
    write_babbling_data(broken, ["a", "x", "y"], np.zeros((2, 3)), np.array([0, 1]), "test")
    broken.write_text(broken.read_text() + "2,1.0\n")
    with pytest.raises(ValueError, match=r"broken\.csv"):
        read_babbling_data(broken)
    with pytest.raises(ValueError, match="do not make one table"):
        write_babbling_data(tmp_path / "x.csv", ["a"], np.zeros((2, 3)), np.array([0, 1]), "")


def test_an_old_bag_without_rotation_learns_from_the_fixation_alone(tmp_path, session):
    bag = write_babbling_bag(tmp_path / "babbling", session)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert cli(["stage1", "--bag", str(bag), "--out", str(tmp_path / "run"), "--seed", "0"]) == 0
    assert "no /egomotion/rotation in the bag: no rotation column" in printed.getvalue()
    assert "view x, y)" in printed.getvalue()
    schema = read_body_schema(tmp_path / "run" / SCHEMA_FILE)
    assert any("no image rotation" in w for w in schema.evidence["warnings"])


def test_the_image_rotation_goes_from_the_bag_to_the_learner_and_the_data_matrix(tmp_path, session):
    bag = write_babbling_bag(tmp_path / "babbling", session, rotation=True)
    out = tmp_path / "run"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert cli(["stage1", "--bag", str(bag), "--out", str(out), "--seed", "0"]) == 0
    assert "image rotation from /egomotion/rotation" in printed.getvalue()
    assert "view x, y, rotation)" in printed.getvalue()
    table = read_babbling_data(out / DATA_FILE)
    assert table.columns == (*session.joint_names, "x", "y", "rotation") and table.has_rotation
    np.testing.assert_allclose(table.X, session.X, atol=1e-6)
    np.testing.assert_allclose(table.rotation, session.image_rotation, atol=1e-6)
    # The learner gave it to learn_body_schema as view_extra: the schema is the offline one with the rotation.
    from bhr_learning import stage1

    offline = learn_body_schema(
        session.X, session.trial, session.motor_ids, seed=0, view_extra=session.image_rotation, limb_sizes=[3]
    )
    offline_path = tmp_path / "offline.yaml"
    stage1.write_body_schema(offline, offline_path)
    learned = schema_without_timing(out / SCHEMA_FILE)
    assert learned["evidence"]["view_features"] == ["fixation_x", "fixation_y", "extra_0"]
    assert learned == schema_without_timing(offline_path)


def test_two_sessions_are_learned_as_one_table_with_their_trials_kept_apart(tmp_path, session):
    from bhr_learning import stage1

    # A second session, as the demo babbles it while the schema is undecided: another seed, trials again from 0.
    second = simulate_babbling(design="independent", trials=6, steps=40, estimator="truth", seed=1001)
    first_bag = write_babbling_bag(tmp_path / "babbling", session, rotation=True)
    second_bag = write_babbling_bag(tmp_path / "babbling_2", second, rotation=True, start_ns=500 * SEC)
    out = tmp_path / "run"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        argv = ["stage1", "--bag", str(first_bag), "--more-bag", str(second_bag), "--out", str(out), "--seed", "0"]
        assert cli(argv) == 0
    assert "720 rows from 18 trials in 2 session(s)" in printed.getvalue()
    table = read_babbling_data(out / DATA_FILE)
    # The second session's trials 0-5 follow the first's 0-11 as 12-17, rows in recording order.
    np.testing.assert_array_equal(table.trial, np.concatenate([session.trial, second.trial + 12]))
    np.testing.assert_allclose(table.X, np.concatenate([session.X, second.X]), atol=1e-6)
    assert str(second_bag.resolve()) in table.comment
    # The learner saw the same matrix as an offline call on both sessions with the shifted ids.
    offline = learn_body_schema(
        np.concatenate([session.X, second.X]),
        np.concatenate([session.trial, second.trial + 12]),
        session.motor_ids,
        seed=0,
        view_extra=np.concatenate([session.image_rotation, second.image_rotation]),
        limb_sizes=[3],
    )
    offline_path = tmp_path / "offline.yaml"
    stage1.write_body_schema(offline, offline_path)
    assert schema_without_timing(out / SCHEMA_FILE) == schema_without_timing(offline_path)
    # Sessions must have the same columns: one without the rotation is refused, naming both bags.
    plain = write_babbling_bag(tmp_path / "plain", second)
    errors = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(errors):
        argv = ["stage1", "--bag", str(first_bag), "--more-bag", str(plain), "--out", str(tmp_path / "mixed")]
        assert cli(argv) == 1
    message = errors.getvalue()
    assert message.count("\n") == 1 and "plain" in message and "differ from" in message and "babbling" in message
    assert not (tmp_path / "mixed").exists()


def test_babbling_table_columns():
    rows = np.arange(8.0).reshape(2, 4)
    table = BabblingTable(("a", "x", "y", "rotation"), rows, np.array([0, 1]))
    assert table.joint_names == ("a",) and table.has_rotation
    np.testing.assert_array_equal(table.X, rows[:, :3])
    np.testing.assert_array_equal(table.fixation, rows[:, 1:3])
    np.testing.assert_array_equal(table.rotation, rows[:, 3])
    with pytest.raises(ValueError, match="expected the joints, then the fixation x, y"):
        BabblingTable(("x", "rotation"), rows[:, :2], np.array([0, 1]))
    with pytest.raises(ValueError, match="do not make one table"):
        BabblingTable(("a", "x", "y"), rows, np.array([0, 1]))


def test_training_job_runs_one_job_at_a_time(learned, tmp_path):
    """What the node's ~/train and ~/status do, without ROS: one job in a worker thread, its state polled."""
    import threading

    bag, out, _ = learned
    lines: list[str] = []
    ended = threading.Event()
    endings: list[tuple[str, str, str | None]] = []

    def on_end(state, text, trace):
        endings.append((state, text, trace))
        ended.set()

    job = TrainingJob(lines.append, on_end)
    assert job.status() == (False, "idle: no training job yet")
    with pytest.raises(LearnerError, match="does not exist"):
        job.start(1, str(tmp_path / "nothing"), tmp_path / "o", TrainingOptions())
    message = job.start(1, str(bag), tmp_path / "job", TrainingOptions())
    assert message.startswith(f"started stage 1 training from {bag}")
    assert job.running and job.status()[1].startswith("running: stage 1 from")
    with pytest.raises(LearnerError, match="already running"):
        job.start(1, str(bag), tmp_path / "job2", TrainingOptions())
    assert ended.wait(300)
    succeeded, text = job.status()
    assert succeeded and text.startswith("succeeded: Body schema") and endings[0][0] == "succeeded"
    assert lines[0] == f"stage 1: reading {bag}" and lines[-1].startswith("stage 1: done in ")
    assert schema_without_timing(tmp_path / "job" / SCHEMA_FILE) == schema_without_timing(out / SCHEMA_FILE)


def schema_without_timing(path: Path) -> dict:
    """A body_schema.yaml without the one entry that may differ between identical runs (the seconds taken)."""
    data = yaml.safe_load(path.read_text())
    data["evidence"].pop("seconds")
    return data


def test_stage1_same_seed_same_schema(tmp_path, learned):
    bag, out, _ = learned
    assert cli(["stage1", "--bag", str(bag), "--out", str(tmp_path / "again"), "--quiet"]) == 0
    assert schema_without_timing(tmp_path / "again" / SCHEMA_FILE) == schema_without_timing(out / SCHEMA_FILE)


def test_missing_bag_and_missing_topic_are_one_clear_line(tmp_path, session, capsys):
    assert cli(["stage1", "--bag", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("learner: error: bag ") and "nothing does not exist" in err and "Traceback" not in err
    blind = write_babbling_bag(tmp_path / "blind", session, fixation=False)
    assert cli(["stage1", "--bag", str(blind), "--out", str(tmp_path / "o")]) == 1
    assert "/egomotion/fixation" in capsys.readouterr().err
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "metadata.yaml").write_text("not: a bag\n")
    assert cli(["stage1", "--bag", str(tmp_path / "junk"), "--out", str(tmp_path / "o")]) == 1
    assert "junk" in capsys.readouterr().err
    assert cli(["stage1", "--bag", str(blind), "--out", str(tmp_path / "o"), "--readout", "best"]) == 1
    assert "unknown readout 'best'; expected one of auto" in capsys.readouterr().err
    assert cli(["stage2", "--bag", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")]) == 1
    assert "nothing does not exist" in capsys.readouterr().err


def test_executable_exit_codes(tmp_path):
    exe = [sys.executable, "-m", "bhr_learning.learner_node"]
    usage = subprocess.run([*exe, "stage1", "--bag"], capture_output=True, text=True, timeout=60)
    assert usage.returncode == 2 and "usage: learner" in usage.stderr
    missing = subprocess.run(
        [*exe, "stage1", "--bag", str(tmp_path / "x"), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert missing.returncode == 1 and "does not exist" in missing.stderr and "Traceback" not in missing.stderr


def test_node_parameter_defaults_are_the_config_file():
    from bhr_driver.params import param_specs
    from bhr_driver.robot_model import find_config
    from bhr_learning.learner_node import LearnerParams

    config = yaml.safe_load(find_config("learner.yaml").read_text())["learner"]["ros__parameters"]
    assert {s.name: s.default for s in param_specs(LearnerParams)} == config


def test_node_trains_on_request_and_publishes_its_milestones(learned, tmp_path):
    """The learner node in this process (its own leased domain): ~/train, ~/status and the latched ~/progress."""
    import time

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from bhr_driver.node_utils import PROGRESS_QOS
    from bhr_learning.learner_node import Learner
    from bhr_ws.graph import DomainLease

    bag, _, _ = learned
    lease = DomainLease()
    rclpy.init(args=["--ros-args", "-p", f"bag:={bag}", "-p", f"out:={tmp_path / 'node'}"], domain_id=lease.domain_id)
    node = Learner()
    listener = Node("progress_listener")
    executor = SingleThreadedExecutor()
    try:
        got: list[str] = []
        listener.create_subscription(String, "/learner/progress", lambda m: got.append(m.data), PROGRESS_QOS)
        executor.add_node(listener)
        deadline = time.monotonic() + 20
        while node.count_subscribers("/learner/progress") < 1:  # matched before the job, so no line is missed
            assert time.monotonic() < deadline, "the listener never matched /learner/progress"
            executor.spin_once(timeout_sec=0.1)
        assert node._on_status(Trigger.Request(), Trigger.Response()).message.startswith("idle")
        started = node._on_train(Trigger.Request(), Trigger.Response())
        assert started.success, started.message
        again = node._on_train(Trigger.Request(), Trigger.Response())
        assert not again.success and "already running" in again.message
        deadline = time.monotonic() + 300
        while (status := node._on_status(Trigger.Request(), Trigger.Response())).message.startswith("running"):
            assert time.monotonic() < deadline, status.message
            executor.spin_once(timeout_sec=0.2)
        assert status.success and status.message.startswith("succeeded: Body schema"), status.message
        deadline = time.monotonic() + 20
        while not any(line.startswith("stage 1: done in ") for line in got) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert got[0] == f"stage 1: reading {bag}" and got[-1].startswith("stage 1: done in "), got
    finally:
        executor.shutdown()
        listener.destroy_node()
        node.destroy_node()
        rclpy.try_shutdown()
        lease.release()


def test_a_failed_learning_leaves_nothing_behind(tmp_path, session, capsys):
    """Constant babbling (the joints never moved) is refused, and no data file or output folder is left."""
    still = BabblingData(
        X=np.concatenate([np.zeros((len(session.X), session.X.shape[1] - 2)), session.X[:, -2:]], axis=1),
        trial=session.trial,
        motor_ids=session.motor_ids,
        truth_limbs=session.truth_limbs,
        joint_names=session.joint_names,
        image_rotation=session.image_rotation,
    )
    bag = write_babbling_bag(tmp_path / "still", still)
    out = tmp_path / "run"
    assert cli(["stage1", "--bag", str(bag), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("learner: error: stage 1: ") and "Traceback" not in err, err
    assert not out.exists(), sorted(p.name for p in out.iterdir())


def test_stage2_on_a_bag_without_its_topics_leaves_no_folder(tmp_path, session, capsys):
    bag = write_babbling_bag(tmp_path / "babbling", session)  # joint states and fixations, no markers
    out = tmp_path / "run2"
    assert cli(["stage2", "--bag", str(bag), "--out", str(out)]) == 1
    assert "/markers" in capsys.readouterr().err
    assert not out.exists()
