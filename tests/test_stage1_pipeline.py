"""Stage 1 end to end on the simulated robot: babbler -> driver -> camera -> egomotion -> recorder -> learner.

The babbler is first checked alone, against a probe standing in for the driver (commands inside the limits,
smooth, trial boundaries, exit 0). Then the demo's stage 1 runs the whole graph faster than real time under sim
time (``dynamixel_driver port:=sim real_time_factor:=2 publish_clock:=true``, every other node ``use_sim_time``):
the recorder keeps ``joint_states``, ``egomotion/fixation``, ``egomotion/rotation`` and ``babble/trial``, the
``learner`` node turns the bags (image rotation included) into ``body_schema.yaml``, and the demo babbles again
while the schema is undecided, on a robot whose servo ids are permuted and two servos mirrored in the simulated
world: a decided schema must follow the wiring. The default wiring runs in the quick demo (tests/test_demo.py),
which also checks the learner node's services and that the node and the CLI learn the same schema; the fixed
worlds of the offline harness (bhr_ws/test/test_stage1_worlds.py) must each decide right.

Real time factor 2 (not 4): on the shared 2-core machine, at 4x the driver's bus cycles and the camera's
renders fall behind (joint_states gaps of 0.5 s of sim time were measured) and a quarter of the rows lose
their data; at 2x about 4 % do.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Int32, String

from bhr_driver.node_utils import PROGRESS_QOS
from bhr_driver.robot_model import RobotDescription
from bhr_learning.learner import read_babbling_data
from bhr_learning.stage1.babbling import AX12_NO_LOAD_SPEED_RAD_S, plan_babbling
from bhr_ws.progress import wait_exit

pytestmark = pytest.mark.integration

ROBOT = RobotDescription.load()
JOINTS = [j.name for j in sorted(ROBOT.joints, key=lambda j: j.servo_id)]
LIMITS = np.array([[j.min, j.max] for j in sorted(ROBOT.joints, key=lambda j: j.servo_id)])
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# 40 steps of 125 ms per trial, as the demo babbles. With the study's design (every joint on one waveform per
# trial) the view's dependence on the joints is identifiable only along one direction per trial: 6 trials for 6
# joints left the readouts at the noise (measured live: limbs [1, 2, 5, 6], [3], [4]).
STEPS = 40


# -- the babbler alone ------------------------------------------------------------------------------
def test_babbler_commands_stay_inside_limits_are_smooth_and_mark_trials(ros_graph):
    probe = ros_graph.probe
    commands = probe.subscribe("joint_commands", JointState, RELIABLE)
    trials = probe.subscribe("babble/trial", Int32, RELIABLE)
    done = probe.subscribe("babble/done", Bool, LATCHED)
    progress = probe.subscribe("/babbler/progress", String, PROGRESS_QOS)
    # An initial pose near the limits (the amplitude must shrink there), reported in two partial messages
    # per cycle, as a driver does when some reads fail.
    initial = {name: 0.0 for name in JOINTS}
    initial.update(r_elbow=1.45, l_shoulder_roll=-1.50, r_shoulder_pitch=0.4)
    states = probe.node.create_publisher(JointState, "joint_states", 10)
    halves = [JOINTS[:3], JOINTS[3:]]
    tick = [0]

    def publish_state() -> None:
        names = halves[tick[0] % 2]
        tick[0] += 1
        states.publish(JointState(name=names, position=[initial[n] for n in names]))

    probe.node.create_timer(0.02, publish_state)
    params = {"trials": 3, "steps": 20, "period_s": 0.05, "start_delay_s": 0.2, "seed": 4, "wait_subscribers": 1}
    babbler = ros_graph.start("babbler", params)
    assert wait_exit(ros_graph, babbler, 60) == 0
    assert done.wait(1, 10)[0].data is True
    assert [m.data for m in trials.wait(4, 10)] == [0, 1, 2, -1]
    # The milestones the log shows, on ~/progress too.
    milestones = [m.data for m in progress.wait(4, 10)]
    assert milestones[0] == "trial 1/3" and milestones[1].startswith("trial 2/3")
    assert milestones[-1].startswith("back at the initial pose after ")

    plan = plan_babbling(
        JOINTS,
        np.array([initial[n] for n in JOINTS]),
        LIMITS,
        design="study",
        amplitude=0.3,
        trials=3,
        steps=20,
        period_s=0.05,
        seed=4,
        max_speed_rad_s=0.5 * AX12_NO_LOAD_SPEED_RAD_S,
    )
    received = list(commands.messages)
    assert all(list(m.name) == JOINTS for m in received)
    positions = np.array([m.position for m in received])
    velocities = np.array([m.velocity for m in received])
    assert np.all(positions >= LIMITS[:, 0]) and np.all(positions <= LIMITS[:, 1])
    # Every command is the next row of the plan made from the probe's pose (a few late ticks may skip one).
    row, skipped = -1, 0
    for p in positions:
        start = row + 1
        while row + 1 < len(plan) and not np.allclose(plan.positions[row + 1], p, atol=1e-9):
            row += 1
        row += 1
        assert row < len(plan), f"command {p} is not in the plan after row {start - 1}"
        skipped += row - start
    assert row == len(plan) - 1 and skipped <= len(plan) // 10, f"{skipped} of {len(plan)} steps skipped"
    # Smooth: a step is at most the speed limit times the period (twice that across one skipped step).
    step_limit = 0.5 * AX12_NO_LOAD_SPEED_RAD_S * 0.05
    assert plan.max_step() <= step_limit
    assert np.abs(np.diff(positions, axis=0)).max() <= 2 * step_limit
    assert np.abs(positions[0] - plan.initial).max() <= step_limit
    # The amplitude shrank near the limits: r_elbow never came within 0.02 rad of 1.571.
    assert positions[:, JOINTS.index("r_elbow")].max() <= LIMITS[JOINTS.index("r_elbow"), 1] - 0.02 + 1e-9
    assert np.all(velocities >= 0) and velocities.shape == positions.shape


def test_babbler_unknown_design_or_joint_names_the_parameter(ros_graph):
    bad = ros_graph.start("babbler", {"design": "white_noise"})
    assert bad.popen.wait(timeout=30) == 1
    assert "parameter design" in bad.stderr() and "study" in bad.stderr() and "Traceback" not in bad.stderr()
    joint = ros_graph.start("babbler", {"joints": ["r_elbow", "tail"]})
    assert joint.popen.wait(timeout=30) == 1
    assert "parameter joints" in joint.stderr() and "tail" in joint.stderr()


# -- the whole stage on the simulated robot ---------------------------------------------------------
def check_recording(bag: Path, trials: int) -> None:
    """The bag holds every trial boundary, the image rotation with the fixation's stamps, and nearly every step of
    every trial."""
    from bhr_learning.bags import open_bag
    from bhr_learning.datasets import babbling_dataset

    with open_bag(bag) as reader:
        markers = [msg.data for _, msg in reader.decoded(["/babble/trial"])]
        # The marker has no header: its bag time (sim time, as the fixation's stamps).
        first_trial = next(raw.timestamp for raw, msg in reader.decoded(["/babble/trial"]) if msg.data == 0)
        fixations = [(_stamp(msg), msg.point) for _, msg in reader.decoded(["/egomotion/fixation"])]
        fixation_stamps = {stamp for stamp, _ in fixations}
        rotations = [(_stamp(msg), msg.vector) for _, msg in reader.decoded(["/egomotion/rotation"])]
    assert markers == [*range(trials), -1]
    # Every session starts from the image centre (the demo re-centres the fixation before each babbler starts;
    # the robot is still until the first trial).
    start = min(fixations, key=lambda f: abs(f[0] - first_trial))[1]
    assert math.hypot(start.x, start.y) < 5.0, f"the session's fixation starts at ({start.x:.1f}, {start.y:.1f})"
    # One rotation per frame, stamped like its fixation (the image's capture time); only z is estimated.
    assert len({stamp for stamp, _ in rotations} & fixation_stamps) >= 0.9 * len(fixation_stamps) > 0
    assert all(v.x == 0.0 and v.y == 0.0 for _, v in rotations)
    assert max(abs(v.z) for _, v in rotations) > 0.0  # the crawling torso rolls the head camera
    rows = babbling_dataset(bag, period_s=0.125)
    assert rows.columns[-3:] == ("x", "y", "rotation"), rows.columns
    per_trial = np.bincount(rows.groups[rows.groups >= 0], minlength=trials)
    # Rows drop where a stream has a gap longer than the alignment tolerance: on the shared 2-core machine a
    # starved driver or camera loses up to half a trial's rows (measured: 14 of 40 at load average 9).
    assert per_trial.min() >= STEPS // 4, f"rows per trial {per_trial.tolist()}\n{rows.report}"


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


# -- the demo's stage 1 babbles again while undecided ------------------------------------------------
@pytest.mark.slow
def test_the_demo_babbles_again_while_undecided_and_its_schema_follows_the_wiring(tmp_path, monkeypatch):
    """The demo's stage 1 on a world whose left arm is on ids 1, 2, 5 and right arm on 3, 4, 6, two servos mounted
    the other way round: the schema must follow the wiring, not the joint names.

    Sessions of 6 trials: the first cannot decide (a decision needs 8 trials), so the demo babbles again, into
    ``bags/babbling_2`` with the next session's seed, and learns from both; at most three sessions in all. Whether
    12 or 18 trials decide depends on the run (on the loaded machine the driver skips bus cycles); a decided
    schema must be the world's arms: a wrong one is worse than "undecided".
    """
    import dataclasses

    from bhr_learning.stage1 import read_body_schema
    from bhr_learning.stage1.limb_model import MIN_DECIDING_TRIALS
    from bhr_ws import pipeline
    from bhr_ws.worlds import world_from_overlay

    per_session = 6
    assert per_session < MIN_DECIDING_TRIALS <= 2 * per_session
    servos = {1: "l_shoulder_pitch", 2: "l_shoulder_roll", 3: "r_shoulder_pitch", 4: "r_shoulder_roll"}
    servos |= {5: "l_elbow", 6: "r_elbow"}
    overlay = {sid: {"joint": joint, "mirrored": sid in (2, 6)} for sid, joint in servos.items()}
    world = world_from_overlay({"world": {"name": "rewired", "servos": overlay}}, "rewired")
    truth = [[1, 2, 5], [3, 4, 6]]
    assert sorted(sorted(limb) for limb in world.truth_limbs()) == truth  # the world is what it says
    monkeypatch.setattr(pipeline, "QUICK", dataclasses.replace(pipeline.QUICK, trials=per_session, steps=STEPS))
    options = pipeline.DemoOptions(out=tmp_path, quick=True, stages=(1,), seed=3, world=world)
    said: list[str] = []
    result = pipeline.run_stage1(tmp_path, options, said.append)
    print("\n".join(said))
    sessions = result["independent_sessions"]
    assert 2 <= sessions <= 3 and result["trials"] == per_session * sessions
    assert any("undecided after 6 trials" in line and "babbling 6 more trials" in line for line in said), said
    bags = sorted(p.name for p in (tmp_path / "bags").iterdir())
    assert bags == ["babbling", *[f"babbling_{k}" for k in range(2, sessions + 1)]]
    for bag in bags:
        check_recording(tmp_path / "bags" / bag, per_session)
    # The babblers ran with seeds 3, 1003 (, 2003), each as its own node: their logs say so.
    work = tmp_path / "processes" / "stage1"
    for k in range(1, sessions + 1):
        label = "babbler_independent" + (f"_{k}" if k > 1 else "")
        log = (work / f"{label}.stderr.log").read_text() + (work / f"{label}.stdout.log").read_text()
        assert f"seed {3 + 1000 * (k - 1)};" in log, log[-2000:]
    # One data matrix of every session, trials numbered on, the image rotation learned from and handed on; the
    # schema says how many trials it rests on.
    table = read_babbling_data(tmp_path / "babbling_data.csv")
    assert sorted(set(table.trial.tolist())) == list(range(per_session * sessions))
    assert table.has_rotation and np.abs(table.rotation).max() > 0.0
    schema = read_body_schema(tmp_path / "body_schema.yaml")
    assert schema.evidence["trials"] == per_session * sessions
    assert result["truth_limbs"] == truth
    assert (sessions == 3) or schema.decided, schema.why
    if schema.decided:
        assert result["limbs"] == truth and result["schema_matches_wiring"], (result["limbs"], schema.evidence)
    else:
        assert result["limbs"] is None and "undecided" in schema.why, schema.why
