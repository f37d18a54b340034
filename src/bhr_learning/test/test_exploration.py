"""Stage 2 exploration without ROS: pose sequences, the stop detector, re-planning, limits.yaml, limit points.

Small hand-checkable cases: the interpolation profiles' values and peak speeds, sequences sampled at the
control period (inside the limits, under the speed limit, smooth), hand-built effort / position traces for the
detector (a push detected after the debounce, a spike ignored, a following joint not taken for a stop), the
back-off and re-planning of a run fed a joint that sticks, and files written and read back.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import yaml

from bhr_driver.robot_model import find_config
from bhr_learning.stage2.exploration import Exploration, ExplorationConfig
from bhr_learning.stage2.explorer_params import ExplorerParams
from bhr_learning.stage2.limit_points import (
    LIMIT_POINT_NAMES,
    read_limit_points,
    robot_limit_points,
    write_limit_points,
)
from bhr_learning.stage2.limits import LearnedLimits, LimitsError, read_limits, write_limits
from bhr_learning.stage2.poses import INTERPOLATIONS, PoseSequence, random_poses, segment_durations
from bhr_learning.stage2.stops import DetectorConfig, StopDetector, StopEvidence

NAMES = ["a", "b", "c"]
LOWER = np.array([-1.0, -1.5, -0.5])
UPPER = np.array([1.0, 1.5, 2.0])


def software_limits(margin: float = 0.07) -> LearnedLimits:
    return LearnedLimits.from_software(NAMES, LOWER, UPPER, margin=margin)


# -- pose sequences -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("interpolation", list(INTERPOLATIONS))
def test_profiles_start_and_end_at_rest_with_the_stated_peak_speed(interpolation):
    seq = PoseSequence(np.array([[0.0], [1.0]]), np.array([2.0]), interpolation=interpolation)
    assert seq.sample(0.0)[0] == 0.0 and seq.sample(2.0)[0] == pytest.approx(1.0)
    assert seq.sample(1.0)[0] == pytest.approx(0.5)  # both profiles are symmetric
    t = np.linspace(0.0, 2.0, 20001)
    q = np.array([seq.sample(x)[0] for x in t])
    v = np.gradient(q, t)
    assert abs(v[0]) < 1e-3 and abs(v[-1]) < 1e-3
    # Peak speed = ratio * mean speed (1 rad in 2 s): 1.875 for minimum jerk, pi / 2 for cosine.
    assert v.max() == pytest.approx(INTERPOLATIONS[interpolation] * 0.5, rel=1e-3)


def test_minimum_jerk_by_hand():
    seq = PoseSequence(np.array([[0.0], [1.0]]), np.array([1.0]))
    # 10 s^3 - 15 s^4 + 6 s^5 at s = 0.25: 0.15625 - 0.05859375 + 0.005859375
    assert seq.sample(0.25)[0] == pytest.approx(0.103515625)


def test_durations_keep_the_peak_speed_under_max_speed():
    waypoints = np.array([[0.0, 0.0], [1.5, -0.3], [1.5, -0.3], [-1.5, 0.0]])
    durations = segment_durations(waypoints, 1.5, min_segment_s=0.5, dwell_s=0.1)
    # Farthest joint 1.5, 0 and 3.0 rad: 1.875 * d / 1.5, at least 0.5 s, plus the 0.1 s dwell.
    np.testing.assert_allclose(durations, [1.875 + 0.1, 0.5 + 0.1, 3.75 + 0.1])
    with pytest.raises(ValueError, match="max_speed"):
        segment_durations(waypoints, 7.0)
    with pytest.raises(ValueError, match="unknown interpolation 'linear'"):
        segment_durations(waypoints, 1.0, interpolation="linear")


@pytest.mark.parametrize("interpolation", list(INTERPOLATIONS))
def test_planned_sequence_is_smooth_inside_the_limits_and_under_the_speed_limit(interpolation):
    config = ExplorationConfig(poses=20, max_speed=1.2, interpolation=interpolation, seed=3)
    run = Exploration(software_limits(), [0.0, 0.0, 0.0], 10.0, config)
    period = 0.02
    times = np.arange(10.0, run.end, period)
    q = np.stack([run.command(t) for t in times])
    assert np.all(q >= LOWER - 1e-12) and np.all(q <= UPPER + 1e-12)
    speed = np.abs(np.diff(q, axis=0)) / period
    assert speed.max() <= 1.2 * 1.001
    # Smooth, not white noise: the speed changes by little from one period to the next, and consecutive
    # steps point the same way (a noise sequence's steps are uncorrelated).
    acceleration = np.abs(np.diff(speed, axis=0)) / period
    peak_accel = 5.77 if interpolation == "minimum_jerk" else math.pi**2 / 2  # * d / T^2 of one segment
    durations = run.plan.durations
    distances = np.abs(np.diff(run.plan.waypoints, axis=0)).max(axis=1)
    assert acceleration.max() <= 1.05 * np.max(peak_accel * distances / durations**2) + 1e-9
    steps = np.diff(q, axis=0)
    for j in range(3):
        s = steps[:, j]
        assert np.corrcoef(s[:-1], s[1:])[0, 1] > 0.95
    # It visits every planned target and ends where it started.
    np.testing.assert_allclose(run.command(run.end), [0.0, 0.0, 0.0])


def test_probe_poses_try_every_side_of_every_joint():
    rng = np.random.default_rng(0)
    poses, probe = random_poses(LOWER, UPPER, 10, rng, probe_limits=True)
    assert probe[:6].sum() == 6 and not probe[6:].any()
    found = {(j, bool(poses[k, j] == UPPER[j])) for k, j in zip(*np.nonzero(probe), strict=True)}
    assert found == {(j, side) for j in range(3) for side in (False, True)}
    assert np.all(poses >= LOWER) and np.all(poses <= UPPER)
    with pytest.raises(ValueError, match="at least 6 poses"):
        random_poses(LOWER, UPPER, 5, rng, probe_limits=True)


def test_same_seed_same_sequence():
    def commands(seed):
        run = Exploration(software_limits(), [0.0, 0.1, 0.2], 0.0, ExplorationConfig(poses=8, seed=seed))
        return np.stack([run.command(t) for t in np.arange(0.0, run.end, 0.05)])

    a, b, c = commands(1), commands(1), commands(2)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


# -- the stop detector ----------------------------------------------------------------------------------------
CONFIG = DetectorConfig(load_threshold=0.8, debounce_s=0.08, max_push_s=0.2)


def feed(detector: StopDetector, trace):
    """Feed (t, position, effort, command) samples; returns [(t, event)] for the non-empty results."""
    return [(t, e) for t, p, f, c in trace if (e := detector.update(t, p, f, c)) is not None]


def test_push_against_a_stop_is_detected_after_the_debounce():
    # 50 Hz: the joint sticks at 0.5 rad from t = 1.0 while the command goes on up to 0.8; the load jumps to 1.
    trace = []
    for k in range(100):
        t = k * 0.02
        command = min(0.8, 0.3 * t)
        position = min(0.5, command)
        effort = 1.0 if t >= 1.8 else 0.05
        trace.append((t, position, effort, command))
    events = feed(StopDetector("a", CONFIG), trace)
    # (This trace never backs off, so the detector reports the push again every debounce; one is enough.)
    t, event = events[0]
    assert event.kind == "stop" and event.side == "max" and event.joint == "a"
    assert t == pytest.approx(1.8 + 0.08)
    assert event.evidence.angle == 0.5 and event.evidence.effort == 1.0
    assert event.evidence.push_s == pytest.approx(0.08)


def test_lower_stop_has_negative_load():
    trace = [(k * 0.02, -0.6, -0.9, -1.0) for k in range(10)]
    (t, event), *_ = feed(StopDetector("b", CONFIG), trace)
    assert event.side == "min" and event.kind == "stop" and t == pytest.approx(0.08)


def test_transient_load_spike_is_ignored():
    # 60 ms at full load (shorter than the 80 ms debounce), twice, with normal load between.
    trace = []
    for k in range(60):
        t = k * 0.02
        spike = 0.2 <= t < 0.26 or 0.6 <= t < 0.66
        trace.append((t, 0.5, 1.0 if spike else 0.1, 0.7))
    assert feed(StopDetector("a", CONFIG), trace) == []


def test_load_without_a_command_beyond_is_no_stop_but_never_lasts_past_max_push():
    # Something pushes the joint back (the load opposes the command): no stop, yet after max_push_s it backs off.
    trace = [(k * 0.02, 0.5, 1.0, 0.2) for k in range(15)]
    events = feed(StopDetector("a", CONFIG), trace)
    assert [e.kind for _, e in events] == ["overpush"]
    assert events[0][0] == pytest.approx(0.2)


def test_a_joint_that_follows_under_load_is_not_a_stop():
    # Heavy load while the joint keeps moving 2 degrees per sample toward its command: following, not blocked.
    trace = [(k * 0.02, 0.1 + math.radians(2.0) * k, 0.9, 1.5) for k in range(12)]
    events = feed(StopDetector("a", CONFIG), trace)
    assert all(e.kind == "overpush" for _, e in events)
    assert all(t >= 0.2 - 1e-9 for t, _ in events)


def test_detector_thresholds_are_validated():
    with pytest.raises(ValueError, match="debounce_s < max_push_s"):
        DetectorConfig(debounce_s=0.3, max_push_s=0.2)
    with pytest.raises(ValueError, match="load_threshold"):
        DetectorConfig(load_threshold=1.5)


# -- back-off and re-planning ------------------------------------------------------------------------------------
def stuck_joint_run(stop: float = -0.3):
    """A run whose joint 'c' is blocked below ``stop``; the world is simulated by hand (50 Hz)."""
    config = ExplorationConfig(poses=12, seed=5, backoff_margin=0.07)
    run = Exploration(software_limits(), [0.0, 0.0, 0.0], 0.0, config)
    log = []  # (time, command sent, True for a back-off sent on an event)
    t = 0.0
    position = np.zeros(3)
    while not run.finished(t):
        command = run.command(t)
        log.append((t, command.copy(), False))
        position = command.copy()
        effort = np.full(3, 0.05)
        if command[2] < stop:
            position[2] = stop
            # Load ramps with the error as a servo's compliance slope does: full at 10 degrees.
            effort[2] = -min(1.0, (stop - command[2]) / math.radians(10.0))
        events = run.observe(t, position, effort)
        if events:
            log.append((t, run.command(t), True))
        t += 0.02
    return run, log


def test_stop_is_learned_backed_off_at_once_and_later_commands_stay_inside():
    run, log = stuck_joint_run(stop=-0.3)
    stops = [e for e in run.events if e.kind == "stop"]
    assert len(stops) == 1 and stops[0].joint == "c" and stops[0].side == "min"
    found = stops[0].evidence
    joint = run.limits.joint("c")
    assert joint.min == found.angle == -0.3 and joint.source("min") == "stop" and joint.source("max") == "software"
    assert joint.explore_min == pytest.approx(-0.3 + 0.07)
    # The command sent right after the event is the back-off point, inside the found stop.
    (event_index,) = [i for i, (_, _, backoff) in enumerate(log) if backoff]
    assert log[event_index][0] == found.time_s
    after = [q for _, q, _ in log[event_index:]]
    assert after[0][2] == pytest.approx(-0.23) and after[1][2] == pytest.approx(-0.23)
    assert min(q[2] for q in after) >= -0.23 - 1e-12
    # Before the event the command went beyond the stop (that is how it was found) ...
    assert min(q[2] for _, q, _ in log[:event_index]) < -0.3
    # ... and was held, not driven further, while the push was being confirmed.
    high_since = found.time_s - found.push_s
    held = [q[2] for t, q, _ in log[:event_index] if t > high_since + 1e-9]
    assert len(held) >= 2 and np.ptp(held) == 0.0
    # ... and exploration of 'c' goes on inside the learned range, not parked at the limit.
    values = np.array([q[2] for q in after])
    assert np.ptp(values) > 1.0
    # The other joints were not disturbed.
    assert run.limits.joint("a").source("min") == "software"


def test_replan_keeps_the_probe_of_the_other_side():
    _, log = stuck_joint_run(stop=-0.3)
    # 'c' was probed at its upper software limit too (probe poses), after or before the stop.
    assert max(q[2] for _, q, _ in log) == pytest.approx(UPPER[2])


def test_stop_found_again_further_out_changes_nothing():
    limits = software_limits()
    assert limits.record_stop("a", "max", StopEvidence(0.5, 1.0, 1.0, 0.1))
    assert not limits.record_stop("a", "max", StopEvidence(0.6, 1.0, 2.0, 0.1))
    assert limits.record_stop("a", "max", StopEvidence(0.4, 1.0, 3.0, 0.1))
    assert limits.joint("a").max == 0.4
    with pytest.raises(LimitsError, match="leaves nothing to explore"):
        limits.record_stop("a", "min", StopEvidence(0.38, -1.0, 4.0, 0.1))


# -- files --------------------------------------------------------------------------------------------------------
def test_limits_yaml_round_trip(tmp_path):
    limits = software_limits()
    limits.record_stop("c", "min", StopEvidence(-0.3, -0.97, 12.5, 0.09))
    path = write_limits(limits, tmp_path / "limits.yaml")
    text = path.read_text()
    assert text.startswith("# Learned joint limits")
    back = read_limits(path)
    assert back.names == NAMES
    c = back.joint("c")
    assert c.min == -0.3 and c.max == 2.0 and c.source("min") == "stop" and c.source("max") == "software"
    assert c.min_evidence == StopEvidence(-0.3, -0.97, 12.5, 0.09)
    assert c.explore_min == pytest.approx(-0.23)
    assert back.to_dict() == limits.to_dict()


def test_limits_and_limit_points_files_carry_their_version(tmp_path):
    path = write_limits(software_limits(), tmp_path / "limits.yaml")
    assert yaml.safe_load(path.read_text())["limits"]["version"] == 1
    path.write_text(path.read_text().replace("version: 1", "version: 2"))
    with pytest.raises(LimitsError, match=r"limits\.version 2 is not supported"):
        read_limits(path)
    points = {n: {"x": float(k), "y": 2.0 * k, "s": 10.0} for k, n in enumerate(LIMIT_POINT_NAMES)}
    path = write_limit_points(points, tmp_path / "limit_points.yaml")
    assert yaml.safe_load(path.read_text())["limit_points"]["version"] == 1
    path.write_text(path.read_text().replace("version: 1", "version: 7"))
    with pytest.raises(LimitsError, match=r"limit_points\.version 7 is not supported"):
        read_limit_points(path)


def test_a_later_run_adopts_the_earlier_stops(tmp_path):
    earlier = software_limits()
    earlier.record_stop("b", "max", StopEvidence(1.0, 0.9, 3.0, 0.1))
    limits = software_limits()
    limits.adopt(read_limits(write_limits(earlier, tmp_path / "limits.yaml")), "earlier.yaml")
    assert limits.joint("b").max == 1.0 and limits.joint("b").source("max") == "stop"
    assert "b [-85.9 software, 57.3 stop]" in limits.describe()
    fewer = LearnedLimits.from_software(["a"], [-1.0], [1.0])
    with pytest.raises(LimitsError, match=r"earlier.yaml has no limits for \['b', 'c'\]"):
        LearnedLimits.from_software(NAMES, LOWER, UPPER).adopt(fewer, "earlier.yaml")


def test_explorer_parameters_match_the_config_file_and_build_the_run():
    config = yaml.safe_load(find_config("explorer.yaml").read_text())["explorer"]["ros__parameters"]
    params = ExplorerParams()
    assert dataclasses.asdict(params) == config
    run = params.exploration_config()
    assert run.poses == 30 and run.detector.debounce_s == 0.06 and run.backoff_margin == 0.07
    with pytest.raises(ValueError, match="debounce_s"):
        dataclasses.replace(params, debounce_s=0.5).exploration_config()


def test_malformed_limits_name_the_key(tmp_path):
    path = write_limits(software_limits(), tmp_path / "limits.yaml")
    path.write_text(path.read_text().replace("min_rad: -1.0", "min_rad: lots"))
    with pytest.raises(LimitsError, match=r"limits\.joints\.a\.min_rad: expected a finite number"):
        read_limits(path)
    with pytest.raises(LimitsError, match="cannot read"):
        read_limits(tmp_path / "missing.yaml")


def test_limit_points_of_hand_made_trajectories(tmp_path):
    # The right hand goes round a circle (centre 200, 300; radius 50), the left hand along a line.
    angle = np.linspace(0.0, 2 * np.pi, 73)
    right = np.column_stack([200 + 50 * np.cos(angle), 300 + 50 * np.sin(angle), 30 + np.arange(73)])
    left = np.column_stack([np.linspace(400, 500, 11), np.linspace(100, 200, 11), np.full(11, 40.0)])
    points = robot_limit_points(right, left)
    assert list(points) == list(LIMIT_POINT_NAMES)
    assert points["right_leftmost"] == pytest.approx({"x": 150.0, "y": 300.0, "s": 30 + 36})
    assert points["right_rightmost"]["x"] == pytest.approx(250.0)
    # Image y grows downward: the top is the smallest y (angle 270 degrees), the bottom the largest.
    assert points["right_top"] == pytest.approx({"x": 200.0, "y": 250.0, "s": 30 + 54})
    assert points["right_bottom"]["y"] == pytest.approx(350.0)
    assert points["left_leftmost"] == points["left_top"] == {"x": 400.0, "y": 100.0, "s": 40.0}
    assert points["left_rightmost"] == points["left_bottom"] == {"x": 500.0, "y": 200.0, "s": 40.0}
    path = write_limit_points(points, tmp_path / "limit_points.yaml", source="hand-made")
    back = read_limit_points(path)
    assert back.shape == (8, 3)
    np.testing.assert_allclose(back[0], [150.0, 300.0, 66.0], atol=1e-3)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        robot_limit_points(right[:, :2], left)
