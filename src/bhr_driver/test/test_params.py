"""Parameters declared from a dataclass (ranges, choices, empty arrays, overrides); progress and diagnostics."""

from __future__ import annotations

import time
from dataclasses import dataclass

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.exceptions import ParameterException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import String

from bhr_driver.diagnostics import Status
from bhr_driver.node_utils import (
    PROGRESS_QOS,
    DiagnosticsPublisher,
    ProgressReporter,
    StartupError,
    declare_parameters,
    finish,
)
from bhr_driver.params import check_value, param, param_specs
from bhr_ws.graph import DomainLease


@dataclass(frozen=True)
class Spec:
    mode: str = param("fast", "How to run", choices=("fast", "slow"))
    rate_hz: float = param(50.0, "Cycle rate (Hz)", value_range=(1.0, 1000.0))
    count: int = param(3, "How many", value_range=(0, 10))
    port: str = param("sim", "Where")  # read-only: the default
    ids: list = param([], "Servo ids; [] = none", array_type="integer")
    names: list = param(["a", "b"], "Joint names")


def test_specs_keep_declaration_order_defaults_and_info():
    specs = param_specs(Spec)
    assert [s.name for s in specs] == ["mode", "rate_hz", "count", "port", "ids", "names"]
    assert specs[1].default == 50.0 and specs[1].info.value_range == (1.0, 1000.0)
    assert specs[3].info.read_only
    # A list default is copied per instance, never shared.
    a, b = Spec(), Spec()
    a.names.append("c")
    assert b.names == ["a", "b"]


def test_choices_and_non_finite_values_are_refused_with_the_accepted_values():
    mode, rate = param_specs(Spec)[:2]
    assert check_value(mode, "fast") is None
    assert "fast, slow" in check_value(mode, "medium")
    assert "finite" in check_value(rate, float("nan"))


def test_bad_field_definitions_are_refused():
    with pytest.raises(ValueError, match="array_type"):
        param([], "no element type")
    with pytest.raises(ValueError, match="low must not exceed high"):
        param(1.0, "backwards", value_range=(2.0, 1.0))
    with pytest.raises(TypeError, match="not a dataclass"):
        param_specs(int)


@pytest.fixture
def ros_context():
    # Its own leased domain on loopback (bhr_ws.testing sets the discovery range for this process).
    lease = DomainLease()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=lease.domain_id)
    yield context
    rclpy.try_shutdown(context=context)
    lease.release()


def make_node(context, overrides=()):
    return Node("param_check", context=context, parameter_overrides=[Parameter(k, value=v) for k, v in overrides])


def test_declared_defaults_descriptors_and_overrides(ros_context):
    node = make_node(ros_context)
    try:
        params = declare_parameters(node, Spec, count=5)
        assert params == Spec(count=5)
        assert params.ids == []
        described = node.describe_parameter("rate_hz")
        assert described.floating_point_range[0].from_value == 1.0
        assert node.describe_parameter("count").integer_range[0].to_value == 10
        assert node.describe_parameter("port").read_only
        assert "fast, slow" in node.describe_parameter("mode").description
        # Read-only is enforced by ROS after declaration.
        result = node.set_parameters([Parameter("port", value="/dev/ttyUSB0")])[0]
        assert not result.successful
    finally:
        node.destroy_node()


def test_values_given_at_start_are_checked(ros_context):
    node = make_node(ros_context, [("ids", [1, 2]), ("mode", "slow")])
    try:
        params = declare_parameters(node, Spec)
        assert params.ids == [1, 2] and params.mode == "slow"
    finally:
        node.destroy_node()
    for bad, message in ((("mode", "medium"), "parameter mode"), (("ids", ["x"]), "parameter ids")):
        node = make_node(ros_context, [bad])
        try:
            with pytest.raises(StartupError, match=message):
                declare_parameters(node, Spec)
        finally:
            node.destroy_node()
    node = make_node(ros_context, [("rate_hz", 5000.0)])
    try:
        with pytest.raises(ParameterException):
            declare_parameters(node, Spec)
    finally:
        node.destroy_node()


def test_progress_is_logged_and_published_latched(ros_context):
    node = make_node(ros_context)
    listener = Node("progress_listener", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    try:
        say = ProgressReporter(node)
        say("trial 1/20")
        say.warning("trial 2/20")
        got = []
        # Subscribed after both were published: the latched history still delivers them.
        listener.create_subscription(String, "/param_check/progress", lambda m: got.append(m.data), PROGRESS_QOS)
        executor.add_node(listener)
        deadline = time.monotonic() + 20.0
        while len(got) < 2 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert got == ["trial 1/20", "trial 2/20"]
    finally:
        executor.shutdown()
        listener.destroy_node()
        node.destroy_node()


def test_diagnostics_are_published_from_ros_free_statuses(ros_context):
    node = make_node(ros_context, [("use_sim_time", True)])  # no /clock: only a steady timer fires
    listener = Node("diagnostics_listener", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    try:
        statuses = [
            Status("bus", "loop://", "ok", "fine", {"cycles": 3}),
            Status("r_elbow", "loop://#id5", "stale", ""),
        ]
        DiagnosticsPublisher(node, 0.1, lambda: statuses)
        got = []
        listener.create_subscription(DiagnosticArray, "/diagnostics", got.append, 10)
        executor.add_node(node)
        executor.add_node(listener)
        deadline = time.monotonic() + 20.0
        while not got and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        bus, elbow = got[0].status
        assert (bus.name, bus.hardware_id, bus.message) == ("param_check: bus", "loop://", "fine")
        assert bus.level == DiagnosticStatus.OK
        assert [(kv.key, kv.value) for kv in bus.values] == [("cycles", "3")]
        assert (elbow.name, elbow.level) == ("param_check: r_elbow", DiagnosticStatus.STALE)
    finally:
        executor.shutdown()
        listener.destroy_node()
        node.destroy_node()


def test_flush_waits_for_the_subscriber_to_acknowledge(ros_context):
    node = make_node(ros_context)
    listener = Node("progress_listener", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    try:
        say = ProgressReporter(node)
        got = []
        listener.create_subscription(String, "/param_check/progress", lambda m: got.append(m.data), PROGRESS_QOS)
        executor.add_node(listener)
        deadline = time.monotonic() + 20.0
        while node.count_subscribers("/param_check/progress") == 0 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        say("babbling done")
        assert say.flush(timeout_s=10.0)
        while not got and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert got == ["babbling done"]
    finally:
        executor.shutdown()
        listener.destroy_node()
        node.destroy_node()


def test_finish_waits_for_the_last_milestone_then_ends_the_node(ros_context):
    node = make_node(ros_context)
    # The launcher lives in its own context: the node's is shut down by finish().
    launcher_context = rclpy.Context()
    rclpy.init(context=launcher_context, domain_id=ros_context.get_domain_id())
    launcher = Node("launcher", context=launcher_context)
    node_executor = SingleThreadedExecutor(context=ros_context)
    launcher_executor = SingleThreadedExecutor(context=launcher_context)
    try:
        say = ProgressReporter(node)
        got = []
        launcher.create_subscription(String, "/param_check/progress", lambda m: got.append(m.data), PROGRESS_QOS)
        launcher_executor.add_node(launcher)
        node_executor.add_node(node)
        deadline = time.monotonic() + 20.0
        while node.count_subscribers("/param_check/progress") == 0 and time.monotonic() < deadline:
            launcher_executor.spin_once(timeout_sec=0.05)
        say("exploration finished")
        finish(node, timeout_s=10.0)
        while ros_context.ok() and time.monotonic() < deadline:
            node_executor.spin_once(timeout_sec=0.05)
            launcher_executor.spin_once(timeout_sec=0.0)
        while not got and time.monotonic() < deadline:
            launcher_executor.spin_once(timeout_sec=0.05)
        assert not ros_context.ok()
        assert got == ["exploration finished"]
    finally:
        node_executor.shutdown()
        launcher_executor.shutdown()
        launcher.destroy_node()
        node.destroy_node()
        rclpy.try_shutdown(context=launcher_context)
