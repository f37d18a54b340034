"""Live parameters: a set request is checked as at start-up and applied, or refused with the reason; ``--help``."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from dataclasses import dataclass

import pytest
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter

from bhr_driver.node_utils import LiveParameters, declare_parameters, handle_command_line
from bhr_driver.params import ParameterRefusedError, StartupError, param, param_specs, updated, usage
from bhr_ws.graph import DomainLease, ros_environment


@dataclass(frozen=True)
class Spec:
    mode: str = param("fast", "How to run", choices=("fast", "slow"), live=True)
    rate_hz: float = param(50.0, "Cycle rate (Hz)", value_range=(1.0, 1000.0), live=True)
    low: int = param(1, "Lower bound", value_range=(0, 10), live=True)
    high: int = param(5, "Upper bound", value_range=(0, 10), live=True)
    gains: list = param([1.0, 2.0], "Gains", value_range=(0.0, 10.0), live=True)
    port: str = param("sim", "Where")
    seed: int = param(0, "Seed", value_range=(0, 100))

    def __post_init__(self) -> None:
        if self.low > self.high:
            raise StartupError(f"parameter low: {self.low} is above high ({self.high})")


# --- the ROS-free check -------------------------------------------------------------------------------------


def test_a_valid_live_change_gives_a_new_instance_and_leaves_the_old_one():
    old = Spec()
    new = updated(old, {"rate_hz": 20.0, "mode": "slow"})
    assert (new.rate_hz, new.mode) == (20.0, "slow")
    assert (old.rate_hz, old.mode) == (50.0, "fast")
    assert updated(old, {"rate_hz": 20}).rate_hz == 20.0  # an integer for a double is that number


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"rate_hz": 5000.0}, ["rate_hz", "outside [1.0, 1000.0]"]),
        ({"gains": [1.0, 11.0]}, ["gains", "11.0", "outside"]),
        ({"mode": "medium"}, ["mode", "fast, slow"]),
        ({"rate_hz": "fast"}, ["rate_hz", "expected double"]),
        ({"low": True}, ["low", "expected integer"]),
        ({"rate_hz": float("nan")}, ["rate_hz", "nan"]),
        ({"port": "/dev/ttyUSB9"}, ["port", "read-only"]),
        ({"seed": 3}, ["seed", "read-only"]),
        ({"low": 7}, ["low", "above high"]),
        ({"nope": 1}, ["nope", "not a parameter"]),
    ],
)
def test_a_refused_change_names_the_parameter_and_the_reason(changes, words):
    with pytest.raises(ParameterRefusedError) as refused:
        updated(Spec(), changes)
    for word in words:
        assert word in str(refused.value)


def test_usage_lists_every_parameter_with_type_default_and_whether_it_is_live():
    text = usage("tool", "The tool node: does things.", param_specs(Spec), ["  extra (live)"])
    lines = text.splitlines()
    assert lines[0] == "usage: tool [--ros-args -p name:=value ...]"
    assert "The tool node: does things." in lines
    assert "  rate_hz (double, default 50.0, range [1.0, 1000.0]) (live)" in lines
    assert "  port (string, default 'sim') (read-only)" in lines
    assert "  mode (string, default 'fast', one of: fast, slow) (live)" in lines
    assert "  gains (double array, default [1.0, 2.0], range [0.0, 10.0]) (live)" in lines
    assert "      Cycle rate (Hz)" in lines
    assert lines[-1] == "  extra (live)"


def test_help_prints_usage_and_exits_0_and_a_stray_argument_exits_2(capsys):
    with pytest.raises(SystemExit) as done:
        handle_command_line("tool", ["--help"], "The tool node.", Spec)
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: tool [--ros-args") and "seed (integer, default 0" in out
    with pytest.raises(SystemExit) as done:
        handle_command_line("tool", ["-h", "--ros-args", "-p", "a:=1"], "The tool node.", Spec)
    assert done.value.code == 0
    with pytest.raises(SystemExit) as done:
        handle_command_line("tool", ["rate_hz:=5", "--ros-args"], "The tool node.", Spec)
    assert done.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unrecognized arguments: rate_hz:=5" in err[0] and "--ros-args" in err[0]
    # What follows --ros-args is ROS's, its own --help included.
    handle_command_line("tool", ["--ros-args", "--help"], "The tool node.", Spec)
    handle_command_line("tool", ["--ros-args", "-p", "rate_hz:=5.0"], "The tool node.", Spec)
    handle_command_line("tool", [], "The tool node.", Spec)


def test_run_node_help_starts_nothing(tmp_path):
    """--help from run_node returns before rclpy.init and before the node factory runs."""
    script = textwrap.dedent(
        """
        from dataclasses import dataclass
        import rclpy
        from bhr_driver.node_utils import run_node
        from bhr_driver.params import param

        @dataclass(frozen=True)
        class Spec:
            rate_hz: float = param(50.0, "Cycle rate (Hz)", live=True)

        def init(*a, **k):
            raise SystemExit("rclpy.init was called")

        rclpy.init = init
        run_node(lambda: open("created", "w"), params=Spec)
        """
    )
    lease = DomainLease()
    try:
        env = ros_environment(lease.domain_id, tmp_path)
        done = subprocess.run(
            [sys.executable, "-c", script, "--help"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60
        )
    finally:
        lease.release()
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: ") and "rate_hz (double" in done.stdout
    assert not (tmp_path / "created").exists()


# --- the ROS edge ---------------------------------------------------------------------------------------------


@pytest.fixture
def ros_context():
    lease = DomainLease()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=lease.domain_id)
    yield context
    rclpy.try_shutdown(context=context)
    lease.release()


class Applied:
    """An apply callback that records what it was handed, refusing ``mode='slow'`` with ``rate_hz`` above 100."""

    def __init__(self) -> None:
        self.calls: list[tuple[Spec, dict]] = []

    def __call__(self, new: Spec, other: dict) -> None:
        if new.mode == "slow" and new.rate_hz > 100.0:
            raise ValueError("mode slow needs rate_hz <= 100")
        self.calls.append((new, other))


def live_node(context) -> tuple[Node, LiveParameters, Applied]:
    node = Node("live_check", context=context)
    applied = Applied()
    live = LiveParameters(node, declare_parameters(node, Spec), applied)
    return node, live, applied


def test_set_of_a_live_parameter_is_applied_and_kept(ros_context):
    node, live, applied = live_node(ros_context)
    try:
        result = node.set_parameters([Parameter("rate_hz", value=20.0)])[0]
        assert result.successful, result.reason
        assert live.values.rate_hz == 20.0 and node.get_parameter("rate_hz").value == 20.0
        assert [(new.rate_hz, other) for new, other in applied.calls] == [(20.0, {})]
        # Two parameters at once reach apply together, as one new instance.
        result = node.set_parameters_atomically([Parameter("low", value=6), Parameter("high", value=8)])
        assert result.successful, result.reason
        assert (live.values.low, live.values.high) == (6, 8)
        assert node.set_parameters([Parameter("gains", value=[0.5, 3.0])])[0].successful
        assert live.values.gains == [0.5, 3.0]
        # rclpy's own parameter is rclpy's to apply.
        assert node.set_parameters([Parameter("use_sim_time", value=True)])[0].successful
        assert len(applied.calls) == 3
    finally:
        node.destroy_node()


@pytest.mark.parametrize(
    ("parameter", "words"),
    [
        (Parameter("port", value="/dev/ttyUSB9"), ["read-only", "port"]),
        (Parameter("seed", value=4), ["read-only", "seed"]),
        (Parameter("rate_hz", value=5000.0), ["rate_hz"]),  # ROS's own range check
        (Parameter("rate_hz", value="fast"), ["type"]),  # ROS's own type check
        (Parameter("mode", value="medium"), ["mode", "fast, slow"]),
        (Parameter("gains", value=[1.0, 11.0]), ["gains", "outside"]),
        (Parameter("low", value=9), ["low", "above high"]),
    ],
)
def test_a_refused_set_says_why_and_changes_nothing(ros_context, parameter, words):
    node, live, applied = live_node(ros_context)
    try:
        result = node.set_parameters([parameter])[0]
        assert not result.successful
        for word in words:
            assert word in result.reason
        assert live.values == Spec() and not applied.calls
        assert node.get_parameter(parameter.name).value == getattr(Spec(), parameter.name)
    finally:
        node.destroy_node()


def test_a_change_the_node_cannot_apply_is_refused_with_its_reason(ros_context):
    node, live, applied = live_node(ros_context)
    try:
        result = node.set_parameters_atomically([Parameter("mode", value="slow"), Parameter("rate_hz", value=500.0)])
        assert not result.successful and "rate_hz <= 100" in result.reason
        assert live.values == Spec() and node.get_parameter("mode").value == "fast" and not applied.calls
    finally:
        node.destroy_node()
