"""Stage 2 on the simulated robot: the explorer's start-up checks, and the checks the quick demo's stage 2 must pass.

The stage itself runs in ``bhr demo`` (tests/test_demo.py runs it once): driver, ``camera scene:=sit``,
``marker_tracker``, ``recorder`` and ``explorer`` on the simulation's clock, then ``learner`` stage 2 and
PONNET's inverse through the world (bhr_ws.world_check). :func:`check_learned_limits` holds what the learned
limits must satisfy against the simulated world's stops, and :func:`check_pushes` how the explorer backed off.

1. ``limits.yaml``: every side the body blocks is found within 2 degrees of the simulated stop, every other side
   stays the software limit; the explorer's commands after a stop never left the learned range, and it backed
   off from every stop within ``max_push_s`` of the samples it got.
2. Through the world (bhr_ws.world_check.REPROJECTION_BOUND_PX): measured over a dozen runs here, on a shared
   2-core machine (load average 4-7), a 14-pose exploration, 400 epochs, 20-30 held-out targets: re-projection
   median 2.1-6.5 px, 95th percentile 14-38 px, 0-7 of 60 hand positions lost (a hand hidden behind the other
   arm); the demo's 30-pose exploration (1000 epochs, 20 targets): median 4.6 px, 95th percentile 19.5 px. The
   bound asks for a median < 15 px and a 95th percentile < 80 px (about 2x the worst measured) and at most 20 %
   of the hand positions lost. Those targets were drawn from every held-out row; now only rows whose markers lie
   wholly in the image are (bhr_ws.world_check): a marker cut by the border was most of the losses (one CI run of
   the quick demo lost 5 of 20). Replayed offline on seventeen run folders, 16 of 540 hand positions were lost
   against 56 of 540 from every row, at most 2 per folder, median and 95th percentile in the same range.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from std_msgs.msg import String

from bhr_driver.node_utils import PROGRESS_QOS
from bhr_driver.robot_model import RobotDescription
from bhr_driver.sim.chain import load_sim_config
from bhr_ws.testing import needs_executables
from bhr_ws.world_check import stamp_s

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROBOT = RobotDescription.load()
NAMES = ROBOT.joint_names
EXECUTABLES = ("dynamixel_driver", "camera", "marker_tracker", "recorder", "explorer")
TOLERANCE_DEG = 2.0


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


def check_learned_limits(run_dir: Path, driver_log: str, bag: Path) -> None:
    """``run_dir/limits.yaml`` against the simulated world's stops, the pushes, and the commands after each stop.

    Commands are read from the bag's ``joint_commands``, stamped with the explorer's clock, which follows /clock a
    little behind the driver's stamps, so "after" starts 0.5 s of sim time after the stopping sample; the exact
    guarantee (every goal on the wire) is test_exploration_chain's.
    """
    from bhr_learning.bags import open_bag
    from bhr_learning.stage2.limits import read_limits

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
    check_pushes(driver_log, limits, bag, max_push_s=0.2)
    with open_bag(bag) as b:
        sent = [msg for _, msg in b.decoded(["/joint_commands"])]
    for joint in limits.joints:
        for side, evidence in (("min", joint.min_evidence), ("max", joint.max_evidence)):
            if evidence is None:
                continue
            later = [
                dict(zip(m.name, m.position, strict=True))[joint.name]
                for m in sent
                if stamp_s(m) > evidence.time_s + 0.5 and joint.name in m.name
            ]
            assert len(later) > 10, f"hardly any command after the {joint.name} {side} stop"
            if side == "min":
                assert min(later) >= joint.explore_min - 1e-6, (joint.name, min(later), joint.explore_min)
            else:
                assert max(later) <= joint.explore_max + 1e-6, (joint.name, max(later), joint.explore_max)


@needs_executables(*EXECUTABLES)
def test_explorer_start_problems_are_one_clear_line(ros_graph, tmp_path):
    bad = ros_graph.start("explorer", {"debounce_s": 0.5, "max_push_s": 0.2, "out": str(tmp_path)})
    few = ros_graph.start("explorer", {"poses": 5, "out": str(tmp_path)}, name="explorer_few")
    alone = ros_graph.start("explorer", {"start_timeout_s": 1.0, "out": str(tmp_path)}, name="explorer_alone")
    for proc, text in ((bad, "debounce_s"), (few, "parameter poses"), (alone, "no joint_states with every joint")):
        assert proc.popen.wait(timeout=60) == 1, proc.stderr()
        assert text in proc.stderr() and "Traceback" not in proc.stderr(), proc.stderr()
    assert not (tmp_path / "limits.yaml").exists()


def test_explorer_milestones_are_published_on_its_progress_topic(ros_graph, tmp_path):
    """What the demo prints comes from /explorer/progress, the same lines as the log, the last one included."""
    from bhr_learning.stage2.limits import read_limits

    progress = ros_graph.probe.subscribe("/explorer/progress", String, PROGRESS_QOS)
    ros_graph.start("dynamixel_driver", {"port": "sim"})
    explorer = ros_graph.start("explorer", {"poses": 12, "out": str(tmp_path), "max_speed": 3.0})
    assert explorer.popen.wait(timeout=240) == 0, explorer.stderr()[-3000:]
    texts = [m.data for m in progress.messages]
    assert texts[0].startswith("exploring from [")
    assert [t for t in texts if t.startswith("pose ")][-1].startswith("pose 12/12, ETA")
    assert any(" stop at " in t for t in texts)
    assert texts[-1].startswith(f"exploration finished; limits (deg) written to {tmp_path / 'limits.yaml'}: ")
    log = explorer.stderr()
    assert all(t in log for t in texts)
    read_limits(tmp_path / "limits.yaml")
