"""The imitation's motion loop on a fake clock: approach, settle, one command per step, the tail wait, rehearsal."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from bhr_driver.params import param_specs
from bhr_driver.robot_model import find_config
from bhr_imitation import rehearsal
from bhr_imitation.features import ImitationError
from bhr_imitation.planning import Preparation
from bhr_imitation.retarget import ImitationPlan
from bhr_imitation.runner import ImitationRunner, ImitatorParams, Tick

PERIOD = 0.25  # exact in binary, so the fake clock's sums are exact too
NAMES = ("j1", "j2")


def plan(steps: int, first: float) -> ImitationPlan:
    """``steps`` steps of 0.01 rad from ``first`` on both joints, targets = step index."""
    angles = first + 0.01 * np.arange(steps)[:, None] * np.ones((1, 2))
    return ImitationPlan(PERIOD * np.arange(steps), np.tile(np.arange(steps)[:, None], (1, 6)), angles, NAMES, {})


def runner_of(plans, *, fraction=1.0, rounds=1, wall=None, say=None, **options) -> ImitationRunner:
    demos = [SimpleNamespace(label=label) for label in ("a", "b", "c")[: len(plans)]]
    prep = Preparation(demos, plans, None, np.zeros((8, 3)), "local", (1.0, 0.0, 0.0), [0] * len(plans))
    params = ImitatorParams(
        period_s=PERIOD,
        settle_s=0.5,
        max_speed=1.5,
        marker_tolerance_s=0.01,
        rehearse_lost_fraction=fraction,
        rehearsal_rounds=rounds,
        **options,
    )
    stage2 = SimpleNamespace(inverse=SimpleNamespace(avoid=None))
    clock = wall if wall is not None else (lambda: 0.0)
    return ImitationRunner(prep, stage2, params, say=say or (lambda _text: None), wall_clock=clock)


def drive(runner: ImitationRunner, t: float, *, until: float, lost=()) -> list[tuple[float, Tick]]:
    """Tick every period from ``t`` + period up to ``until``; each step's frame arrives one period later.

    ``lost``: (motion label, colour) pairs whose marker the camera reports lost at every step.
    """
    ticks, label = [], None
    while t < until - 1e-9 and not runner.done:
        t += PERIOD
        tick = runner.command(t)
        ticks.append((t, tick))
        label = tick.motion or label
        if tick.step is not None:
            for colour in ("red", "green"):
                seen = [*np.asarray(tick.command).tolist(), 10.0]
                runner.observe_marker(t + PERIOD, colour, None if (label, colour) in lost else seen)
    return ticks


def kind(tick: Tick) -> str:
    return "step" if tick.step is not None else "approach" if tick.command is not None else "-"


def test_each_motion_is_an_approach_a_settle_then_one_command_per_step():
    said = []
    runner = runner_of([plan(3, 0.0), plan(2, 0.1)], say=said.append)
    runner.observe_joints([0.0, 0.0])  # already at the first pose: the approach is its shortest, 0.5 s
    runner.start(0.0)
    ticks = drive(runner, 0.0, until=3.75)
    kinds = [
        ("step" if k.step is not None else "approach" if k.command is not None else "-", k.motion) for _, k in ticks
    ]
    # Motion a: approach 0.5 s + settle 0.5 s = commands at 0.25 .. 1.0, the label with the last of them; 3 steps
    # at 1.25, 1.5, 1.75; "" at 2.0, where motion b's approach starts (0.1 rad away: 0.5 s again).
    assert kinds == [
        ("approach", None), ("approach", None), ("approach", None), ("approach", "a"),
        ("step", None), ("step", None), ("step", None), ("-", ""),
        ("approach", None), ("approach", None), ("approach", None), ("approach", "b"),
        ("step", None), ("step", None), ("-", ""),
    ]  # fmt: skip
    assert [t for t, k in ticks if k.step is not None] == [1.25, 1.5, 1.75, 3.25, 3.5]
    steps = [k for _, k in ticks if k.step is not None]
    np.testing.assert_allclose(steps[-1].command, [0.11, 0.11])
    # The approach ends at the motion's first pose (minimum jerk from where the arms were, motion a's pose).
    np.testing.assert_allclose(ticks[11][1].command, [0.1, 0.1])
    assert 0.0 < ticks[8][1].command[0] < 0.1
    assert said == [
        "motion 1/2 a: 3 steps, approach 0.5 s + settle 0.5 s; ETA 4 s",
        "motion 2/2 b: 2 steps, approach 0.5 s + settle 0.5 s; ETA 2 s",
        "all motions done; waiting for the last camera frames",
    ]
    assert runner.state == "tail" and not runner.done


def test_the_tail_waits_for_the_last_steps_frame_then_samples_every_step():
    runner = runner_of([plan(3, 0.0), plan(2, 0.1)])
    runner.observe_joints([0.0, 0.0])
    runner.start(0.0)
    drive(runner, 0.0, until=3.75)
    # The last step (3.5 s) is sampled one period later; its frame (stamped 3.75) is not yet past the tolerance.
    assert runner.command(4.0) == Tick() and runner.state == "tail"
    runner.observe_marker(3.8, "red", [0.0, 0.0, 10.0])
    assert runner.command(4.25) == Tick() and runner.done
    a, b = runner.executed
    np.testing.assert_allclose(a.times, [1.5, 1.75, 2.0])
    np.testing.assert_allclose(a.features[:, :3], [[0.0, 0.0, 10.0], [0.01, 0.01, 10.0], [0.02, 0.02, 10.0]])
    assert a.lost_counts == b.lost_counts == {"red": 0, "green": 0}
    assert all(a is b for a, b in zip(runner.preparation.plans, runner.plans, strict=True))


def test_the_tail_gives_up_waiting_after_the_wall_timeout():
    wall = [0.0]
    runner = runner_of([plan(2, 0.0)], wall=lambda: wall[0])
    runner.observe_joints([0.0, 0.0])
    runner.start(0.0)
    drive(runner, 0.0, until=2.0)
    assert runner.state == "tail"
    wall[0] = 9.0
    runner.command(10.0)
    assert not runner.done
    wall[0] = 10.5
    runner.command(10.25)
    assert runner.done


def test_a_motion_that_lost_a_hand_is_planned_again_and_repeated(monkeypatch):
    again, planned = plan(2, 0.3), []

    def replan(demonstrations, stage2, **planning):
        planned.append(planning)
        return SimpleNamespace(plans=[None, again])

    monkeypatch.setattr(rehearsal, "prepare_imitation", replan)
    said = []
    options = {"retarget_fit": "workspace", "smoothing": "savgol", "smoothing_window": 7, "size_map": "range"}
    runner = runner_of([plan(2, 0.0), plan(2, 0.1)], fraction=0.5, say=said.append, **options)
    runner.observe_joints([0.0, 0.0])
    runner.start(0.0)
    drive(runner, 0.0, until=3.5, lost={("b", "green")})
    runner.observe_marker(3.6, "red", [0.0, 0.0, 10.0])
    ticks = drive(runner, 3.5, until=7.0)
    assert said[-3] == (
        "rehearsal 1/1: a hand was lost for most of b ({'red': 0, 'green': 2}); planned again away from every pose "
        "where it was lost, and repeated"
    )
    assert said[-2].startswith("motion 2/2 b: 2 steps") and said[-1].startswith("all motions done")
    # The rehearsal is planned as the first pass was: the same fit, smoothing and size map.
    assert planned == [{"fit": "workspace", "smoothing": "savgol", "window": 7, "size_map": "range"}]
    labels = [k.motion for _, k in ticks if k.motion is not None]
    assert labels == ["b", ""]
    repeat = [k.command for _, k in ticks if k.step is not None]
    np.testing.assert_allclose(repeat, again.joint_angles)
    runner.observe_marker(10.0, "red", [0.0, 0.0, 10.0])
    drive(runner, 7.0, until=8.0)
    assert runner.done and runner.plans[1] is again
    assert runner.rehearsal.motions == {
        "b": {"lost_steps_first_pass": {"red": 0, "green": 2}, "lost_steps_by_pass": [{"red": 0, "green": 2}]}
    }
    # The repeat is what is scored: it kept both hands in view.
    assert runner.executed[1].lost_counts == {"red": 0, "green": 0}


def test_a_marker_never_seen_in_a_motion_stops_the_run():
    runner = runner_of([plan(2, 0.0)])
    runner.observe_joints([0.0, 0.0])
    runner.start(0.0)
    ticks = drive(runner, 0.0, until=1.75, lost={("a", "red")})
    assert ticks[-1][1].motion == ""
    runner.observe_marker(3.0, "green", [0.0, 0.0, 10.0])
    with pytest.raises(ImitationError, match="red marker was never seen during a"):
        runner.command(3.25)
    with pytest.raises(RuntimeError, match="already started"):
        runner.start(4.0)


def test_parameter_defaults_are_config_imitator_yaml():
    config = yaml.safe_load(find_config("imitator.yaml").read_text())["imitator"]["ros__parameters"]
    specs = param_specs(ImitatorParams)
    assert {s.name for s in specs} == set(config)
    for spec in specs:
        assert spec.default == config[spec.name], spec.name
    with pytest.raises(ImitationError, match="parameter scale"):
        dataclasses.replace(ImitatorParams(), scale=True)
