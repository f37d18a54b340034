"""Stage 2 end to end on the simulated robot: explore, learn the limits, learn PONNET, check the inverse in the world.

One graph on loopback DDS, everything on the simulation's clock (``real_time_factor`` 3):
``dynamixel_driver port:=sim`` (the simulated chain of config/sim_robot.yaml, with the body's stops inside the
software limits), ``camera source:=sim scene:=sit``, ``marker_tracker``, ``recorder`` and a short ``explorer``
run. Then:

1. ``limits.yaml``: every side the body blocks is found within 2 degrees of the simulated stop, every other side
   stays the software limit; the explorer exited 0, its commands after a stop never left the learned range, and
   it backed off from every stop within ``max_push_s`` of the samples it got (see :func:`check_pushes`).
2. The bag -> :func:`bhr_learning.stage2.learn_stage2` (fewer epochs than the study's 1000, to keep it short).
3. Through the world: held-out observed marker features (the validation rows, never trained on) -> PONNET's
   inverse -> joint commands (inside the learned limits) -> the running simulated robot -> the camera -> the
   marker tracker; the re-projection error (px, per hand, target vs observed centroid) is reported as median
   and 95th percentile, next to the cycle error through the forward model.

Bounds (stated honestly; the figures are printed). Measured over a dozen runs here, on a shared 2-core machine
(load average 4-7), a 14-pose exploration (~45 s of sim time, 250-310 frames with both hands in view), 400
epochs, the study's direct inverse, 20-30 held-out targets: re-projection median 2.1-6.5 px, 95th percentile
14-38 px, max 18-114 px, 0-7 of 60 hand positions lost by the tracker (a hand hidden behind the other arm); cycle
error (norm over the six features, sizes included) median 7-8 px, 95th percentile 17-55 px. The data set depends
on the timing of a loaded machine, so the test asks for a median < 15 px and a 95th percentile < 80 px (about
2x the worst measured), at most 20 % of the hand positions lost, and a median far below the targets' spread
around the image centre (a model that ignored its input would score about that spread).
"""

from __future__ import annotations

import math
import re
import time

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from visualization_msgs.msg import ImageMarker

from bhr_driver.robot_model import RobotDescription
from bhr_driver.sim.chain import load_sim_config
from bhr_ws.pipeline import wait_output
from bhr_ws.testing import needs_executables
from bhr_ws.world_check import observe_pose, stamp_s

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROBOT = RobotDescription.load()
NAMES = ROBOT.joint_names
EXECUTABLES = ("dynamixel_driver", "camera", "marker_tracker", "recorder", "explorer")
TOLERANCE_DEG = 2.0
TARGETS = 30


def joint_state_gaps(bag, limits) -> dict[str, float]:
    """Per stop found: the longest gap (s, sim time) between joint_states carrying that joint around the stop."""
    from bhr_learning.bags import open_bag

    stamps: dict[str, list[float]] = {n: [] for n in NAMES}
    with open_bag(bag) as b:
        for _, msg in b.decoded(["/joint_states"]):
            for name in msg.name:
                stamps[name].append(stamp_s(msg))
    gaps = {}
    for joint in limits.joints:
        for evidence in (joint.min_evidence, joint.max_evidence):
            if evidence is not None:
                near = np.array([s for s in stamps[joint.name] if evidence.time_s - 0.6 <= s <= evidence.time_s + 0.4])
                gaps[joint.name] = float(np.diff(np.sort(near)).max()) if len(near) > 1 else math.inf
    return gaps


def check_pushes(driver_log: str, limits, bag, max_push_s: float) -> None:
    """The explorer reacted to every stop within ``max_push_s`` of the samples it got; overloads are reported.

    The explorer decides on the joint_states it receives (every 20 ms of sim time when the driver keeps up):
    each stop's recorded push (load above the threshold until the decision) must be at most ``max_push_s``
    plus the longest gap between those samples around it. Whether the simulated servo's overload alarm
    (0.3 s of sim time at full torque = 0.1 s of wall time at 3x) trips also depends on the driver cycling
    and on the back-off travelling to it in time. On this shared 2-core machine (load average 4-7 measured)
    both sometimes stall for longer than that: the driver published no joint_states for 0.4 s of sim time at
    the start of a run, and a servo overloaded before the explorer had any sample showing the push. So the
    alarms are counted and printed here, not failed; that no servo even reaches full torque when the loop
    keeps its period is test_exploration_chain's (exact, ManualClock) check.
    """
    gaps = joint_state_gaps(bag, limits)
    print(
        "longest joint_states gap around each stop (s of sim time): "
        + ", ".join(f"{n} {g:.3f}" for n, g in gaps.items())
    )
    for joint in limits.joints:
        for evidence in (joint.min_evidence, joint.max_evidence):
            if evidence is not None:
                assert evidence.push_s <= max_push_s + gaps[joint.name] + 1e-6, (joint.name, evidence, gaps[joint.name])
    overloads = re.findall(r"(\w+) \(id \d+\) reports \[[^\]]*'overload'", driver_log)
    print(f"simulated overload alarms: {len(overloads)} {sorted(overloads)}")


@needs_executables(*EXECUTABLES)
def test_explore_learn_limits_and_check_the_inverse_through_the_world(ros_graph, tmp_path):
    from bhr_learning.exploration import read_limits
    from bhr_learning.ponnet import Ponnet, cycle_error
    from bhr_learning.stage2 import error_stats, learn_stage2, read_validation, reprojection_errors

    started = time.monotonic()
    run_dir = tmp_path / "run"
    bag = run_dir / "bags" / "exploration"
    sim_time = {"use_sim_time": True}
    driver = ros_graph.start(
        "dynamixel_driver", {"port": "sim", "real_time_factor": 3.0, "publish_clock": True, **sim_time}
    )
    ros_graph.start("camera", {"source": "sim", "scene": "sit", "rate_hz": 10.0, **sim_time})
    ros_graph.start("marker_tracker", sim_time)
    recorder = ros_graph.start("recorder", {"output": str(bag), "topics": ["joint_states", "markers"], **sim_time})
    wait_output(recorder, ["recording /joint_states [", "recording /markers ["], timeout=60)
    probe = ros_graph.probe
    commands = probe.subscribe("joint_commands", JointState, 100)

    explorer = ros_graph.start("explorer", {"poses": 14, "seed": 0, "out": str(run_dir), **sim_time})
    assert explorer.popen.wait(timeout=150) == 0, explorer.stderr()[-3000:]
    log = explorer.stderr() + explorer.stdout()
    assert "pose 14/14" in log and "exploration finished" in log
    assert recorder.stop(timeout=20) == 0, recorder.stderr()
    explored_at = time.monotonic()

    # -- 1. the learned limits against the simulated world's stops -----------------------------------------
    limits = read_limits(run_dir / "limits.yaml")
    stops = {s.joint: s.stops_deg for s in load_sim_config(None).servos}
    lines = []
    for joint in limits.joints:
        for side, stop in zip(("min", "max"), stops[joint.name], strict=True):
            learned = joint.min if side == "min" else joint.max
            software = joint.software[0] if side == "min" else joint.software[1]
            evidence = joint.min_evidence if side == "min" else joint.max_evidence
            pushed = f" (load {evidence.effort:+.2f} for {evidence.push_s:.2f} s)" if evidence else ""
            lines.append(
                f"  {joint.name} {side}: sim stop {stop:+.1f}, learned {math.degrees(learned):+.2f} deg{pushed}"
            )
            if (side == "min" and math.radians(stop) > software) or (side == "max" and math.radians(stop) < software):
                assert joint.source(side) == "stop", lines[-1]
                assert abs(math.degrees(learned) - stop) <= TOLERANCE_DEG, lines[-1]
            else:
                assert joint.source(side) == "software" and learned == software, lines[-1]
    print("learned limits:\n" + "\n".join(lines))
    check_pushes(driver.stderr() + driver.stdout(), limits, bag, max_push_s=0.2)
    # Once the explorer has seen a stop, its commands stay inside the learned range (with the back-off margin).
    # Commands are stamped with the explorer's clock, which follows /clock a little behind the driver's stamps,
    # and the probe may miss a message under load, so "after" starts 0.5 s of sim time after the stopping
    # sample here; the exact guarantee (every goal on the wire) is test_exploration_chain's.
    sent = list(commands.messages)
    for joint_index, joint in enumerate(limits.joints):
        for side, evidence in (("min", joint.min_evidence), ("max", joint.max_evidence)):
            if evidence is None:
                continue
            later = [m.position[joint_index] for m in sent if stamp_s(m) > evidence.time_s + 0.5]
            assert len(later) > 10, f"hardly any command after the {joint.name} {side} stop"
            if side == "min":
                assert min(later) >= joint.explore_min - 1e-6, (joint.name, min(later), joint.explore_min)
            else:
                assert max(later) <= joint.explore_max + 1e-6, (joint.name, max(later), joint.explore_max)

    # -- 2. learn PONNET from the bag ------------------------------------------------------------------------
    summary = learn_stage2(bag, run_dir, seed=0, epochs=400, hidden=100)
    learned_at = time.monotonic()
    assert summary["limits"] is not None and summary["samples"]["kept"] >= 100, summary["samples"]
    for name in ("limit_points.yaml", "ponnet_forward.json", "ponnet_inverse.json", "ponnet_workspace.png"):
        assert (run_dir / name).is_file(), name

    # -- 3. the inverse through the world -------------------------------------------------------------------
    forward = Ponnet.load(run_dir / "ponnet_forward")
    inverse = Ponnet.load(run_dir / "ponnet_inverse")
    columns, rows = read_validation(run_dir / "ponnet_validation.csv")
    features = rows[:, [columns.index(f) for f in forward.output_names]]
    pick = np.random.default_rng(0).permutation(len(features))[:TARGETS]
    targets = features[pick]
    lower, upper = limits.explore_bounds()
    joints = np.clip(inverse.predict(targets), lower, upper)  # never command beyond the learned limits
    states = probe.subscribe("joint_states", JointState, 50)
    markers = probe.subscribe("markers", ImageMarker, 50)
    publisher = probe.publisher("joint_commands", JointState)
    observed = np.stack([observe_pose(states, markers, publisher, NAMES, q) for q in joints])
    checked_at = time.monotonic()

    errors = reprojection_errors(targets, observed)
    world = error_stats(errors)
    cycle = error_stats(cycle_error(forward, inverse, targets))
    centre = np.array([320.0, 240.0])
    spread = error_stats(np.hypot(*(targets[:, [0, 1, 3, 4]].reshape(-1, 2) - centre).T))
    samples = summary["samples"]
    forward_rmse = ", ".join(f"{k} {v:.1f}" for k, v in summary["validation"]["forward_rmse_px"].items())
    print(
        f"stage 2: {samples['kept']} frames with both hands ({samples['train']} train, {samples['validation']} "
        f"held out) from {samples['frames']}; wall time: explore {explored_at - started:.0f} s, learn "
        f"{learned_at - explored_at:.0f} s, check {checked_at - learned_at:.0f} s\n"
        f"through the world ({len(targets)} held-out targets, {world['n']} hand positions seen, "
        f"{world['missing']} lost): "
        f"re-projection error median {world['median']:.1f} px, 95th percentile {world['p95']:.1f} px, max "
        f"{world['max']:.1f} px\n"
        f"cycle error through the forward model (6 features): median {cycle['median']:.1f} px, 95th percentile "
        f"{cycle['p95']:.1f} px; targets' distance from the image centre: median {spread['median']:.1f} px\n"
        f"forward validation RMSE px: {forward_rmse}"
    )
    assert world["missing"] <= 0.2 * errors.size, f"{world['missing']} of {errors.size} hand positions not seen"
    assert world["median"] < 15.0 and world["p95"] < 80.0, world
    assert world["median"] < 0.1 * spread["median"], (world, spread)


@needs_executables(*EXECUTABLES)
def test_explorer_start_problems_are_one_clear_line(ros_graph, tmp_path):
    bad = ros_graph.start("explorer", {"debounce_s": 0.5, "max_push_s": 0.2, "out": str(tmp_path)})
    few = ros_graph.start("explorer", {"poses": 5, "out": str(tmp_path)}, name="explorer_few")
    alone = ros_graph.start("explorer", {"start_timeout_s": 1.0, "out": str(tmp_path)}, name="explorer_alone")
    for proc, text in ((bad, "debounce_s"), (few, "parameter poses"), (alone, "no joint_states with every joint")):
        assert proc.popen.wait(timeout=60) == 1, proc.stderr()
        assert text in proc.stderr() and "Traceback" not in proc.stderr(), proc.stderr()
    assert not (tmp_path / "limits.yaml").exists()
