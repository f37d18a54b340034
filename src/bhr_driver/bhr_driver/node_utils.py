"""Shared ROS edges for every BHR node: parameters from a dataclass, QoS, timers, diagnostics, run/shutdown.

Every executable's ``main`` goes through :func:`run_node`, so all of them answer ``--help`` the same way
(usage and every parameter, live or read-only, without starting anything), refuse unknown plain arguments
(exit 2), shut down the same way on SIGINT and SIGTERM (no traceback, node destroyed before
``rclpy.try_shutdown``) and turn a bad start-up (a parameter out of range, a port that cannot be opened)
into one clear line on stderr and exit code 1. :func:`declare_parameters` declares a node's parameter
dataclass; :class:`LiveParameters` applies a ``ros2 param set`` of its live fields, checked as at start-up,
or refuses it with the reason (read-only fields are refused by ROS itself).
"""

from __future__ import annotations

import array
import dataclasses
import faulthandler
import signal
import sys
import time
import weakref
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Generic, TypeVar

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.timer import Timer
from std_msgs.msg import String

from bhr_driver.diagnostics import LEVELS, Status
from bhr_driver.params import ParameterRefusedError, ParamSpec, StartupError, check_value, param_specs, updated, usage

__all__ = [
    "IMAGE_QOS",
    "PROGRESS_QOS",
    "DiagnosticsPublisher",
    "LiveParameters",
    "ProgressReporter",
    "StartupError",
    "declare_parameters",
    "descriptor",
    "finish",
    "handle_command_line",
    "run_node",
    "steady_timer",
]

T = TypeVar("T")

#: How often (s) the spin loop of :func:`run_node` looks for a signal when nothing else wakes it.
SIGNAL_POLL_S = 0.1

_ARRAY_ELEMENTS = {"integer": int, "double": float, "string": str, "bool": bool}


def descriptor(
    description: str,
    *,
    float_range: tuple[float, float] | None = None,
    int_range: tuple[int, int] | None = None,
    read_only: bool = False,
) -> ParameterDescriptor:
    """A ParameterDescriptor with a description and, optionally, a validated numeric range."""
    result = ParameterDescriptor(description=description, read_only=read_only)
    if float_range is not None:
        result.floating_point_range = [FloatingPointRange(from_value=float_range[0], to_value=float_range[1])]
    if int_range is not None:
        result.integer_range = [IntegerRange(from_value=int_range[0], to_value=int_range[1], step=1)]
    return result


#: A node's milestones (``~/progress``): reliable and latched, so a late subscriber still gets the last few.
PROGRESS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


#: ``camera/image_raw``: reliable, keep last 5, volatile. The camera publishes with it and its subscribers
#: use it too: a reliable subscriber of the same depth loses no frame to the transport (a lost frame doubles
#: the next frame's motion) and never queues more than 5. A best-effort subscriber also matches.
IMAGE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=5,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


def steady_timer(node: Node, period_s: float, callback: Callable[[], None]) -> Timer:
    """A timer on the steady clock: it keeps its wall-clock period when the node runs on sim time."""
    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


_LEVEL_BYTES = dict(
    zip(
        LEVELS,
        (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR, DiagnosticStatus.STALE),
        strict=True,
    )
)


class DiagnosticsPublisher:
    """Publish ``collect()``'s :class:`~bhr_driver.diagnostics.Status` list on ``diagnostics`` every ``period_s``.

    A steady timer, so the diagnostics keep coming when the node's clock is sim time; each status is
    named ``<node name>: <status name>`` and its values are published as strings.
    """

    def __init__(self, node: Node, period_s: float, collect: Callable[[], list[Status]]) -> None:
        self._node = node
        self._collect = collect
        self._pub = node.create_publisher(DiagnosticArray, "diagnostics", 10)
        self.timer = steady_timer(node, period_s, self.publish)

    def publish(self) -> None:
        """Publish one DiagnosticArray of what ``collect`` reports now."""
        array = DiagnosticArray()
        array.header.stamp = self._node.get_clock().now().to_msg()
        for status in self._collect():
            array.status.append(
                DiagnosticStatus(
                    level=_LEVEL_BYTES[status.level],
                    name=f"{self._node.get_name()}: {status.name}",
                    message=status.message,
                    hardware_id=status.hardware_id,
                    values=[KeyValue(key=k, value=str(v)) for k, v in status.values.items()],
                )
            )
        self._pub.publish(array)


_REPORTERS: weakref.WeakSet[ProgressReporter] = weakref.WeakSet()


class ProgressReporter:
    """A node's milestones (``trial 3/20``, ``pose 5/30, ETA 40 s``), logged and published on ``~/progress``.

    Whoever launched the node (the demo, a test) follows it by subscribing to ``/<node>/progress``
    (std_msgs/String, :data:`PROGRESS_QOS`) instead of parsing its log.
    """

    def __init__(self, node: Node) -> None:
        self._node = node
        self._pub = node.create_publisher(String, "~/progress", PROGRESS_QOS)
        _REPORTERS.add(self)

    def __call__(self, text: str) -> None:
        """Log ``text`` at info level and publish it."""
        self._node.get_logger().info(text)
        self._pub.publish(String(data=text))

    def flush(self, timeout_s: float = 1.0) -> bool:
        """Wait until every subscriber has acknowledged what was published (False if ``timeout_s`` ran out).

        :func:`run_node` calls it before the node is destroyed, so a node's last milestone ("exploration
        finished", "babbling done") reaches its launcher even when the node exits right after saying it.
        """
        try:
            return self._pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9)))
        except Exception:
            return False

    def warning(self, text: str) -> None:
        """Log ``text`` at warning level and publish it (a milestone the launcher should show as a concern)."""
        self._node.get_logger().warning(text)
        self._pub.publish(String(data=text))


def _progress_publishers(node: Node) -> list[Any]:
    return [reporter._pub for reporter in _REPORTERS if reporter._node is node]


def finish(node: Node, publishers: Sequence[Any] = (), timeout_s: float = 5.0) -> None:
    """End a node that has done its work once its last messages have arrived.

    Shuts the node's context down (so :func:`run_node`'s spin returns and the process exits 0) as soon as every
    subscriber has acknowledged what ``publishers`` and the node's ``~/progress`` carried, or after
    ``timeout_s`` wall seconds with a warning naming the topics still unacknowledged. It polls on a steady
    timer and never blocks a callback; a node that exited right after its last publish lost that message.
    """
    pubs = [*publishers, *_progress_publishers(node)]
    deadline = time.monotonic() + timeout_s

    def poll() -> None:
        waiting = [pub.topic_name for pub in pubs if not pub.wait_for_all_acked(Duration(seconds=0))]
        if waiting and time.monotonic() < deadline:
            return
        timer.cancel()
        if waiting:
            node.get_logger().warning(
                f"{', '.join(waiting)} not acknowledged by every subscriber within {timeout_s:g} s"
            )
        rclpy.try_shutdown(context=node.context)

    timer = steady_timer(node, 0.05, poll)


def _descriptor_of(spec: ParamSpec) -> ParameterDescriptor:
    info = spec.info
    text = info.description
    if info.choices is not None and "one of" not in text:
        text = f"{text} (one of: {', '.join(str(c) for c in info.choices)})"
    float_range = int_range = None
    if info.value_range is not None and not info.dynamic_typing:
        if isinstance(spec.default, float) or (isinstance(spec.default, list) and info.array_type == "double"):
            float_range = (float(info.value_range[0]), float(info.value_range[1]))
        else:
            int_range = (int(info.value_range[0]), int(info.value_range[1]))
    result = descriptor(text, float_range=float_range, int_range=int_range, read_only=info.read_only)
    # An empty list has no element type in ROS parameters (a YAML `[]` arrives as NOT_SET, a Python [] as
    # a byte array), so such a parameter is dynamically typed and its elements are checked here.
    result.dynamic_typing = info.dynamic_typing or (isinstance(spec.default, list) and not spec.default)
    return result


def _declared_value(spec: ParamSpec, param: Parameter) -> Any:
    if not (isinstance(spec.default, list) and not spec.default):
        if param.type_ == Parameter.Type.NOT_SET:
            # `-p name:=[]` (an empty list has no element type in ROS parameters) or an empty YAML value.
            raise StartupError(
                f"parameter {spec.name}: no value given (an empty list or an empty YAML value has no type in ROS "
                f"parameters); expected a value like its default {spec.default!r}"
            )
        return param.value
    if param.type_ == Parameter.Type.NOT_SET or (param.type_ == Parameter.Type.BYTE_ARRAY and not param.value):
        return []
    element = _ARRAY_ELEMENTS[spec.info.array_type]
    values = list(param.value) if isinstance(param.value, list | tuple) else None
    if values is None or not all(
        isinstance(v, element) and not (element is int and isinstance(v, bool)) for v in values
    ):
        raise StartupError(
            f"parameter {spec.name}: expected a list of {spec.info.array_type} values, got {param.value!r}"
        )
    return values


def declare_parameters(node: Node, spec: type[T], **overrides: Any) -> T:
    """Declare every field of the dataclass ``spec`` (built with :func:`bhr_driver.params.param`) on ``node``.

    Each parameter gets its description, range and read-only flag from the field; a value outside its
    choices (or of the wrong element type) raises :class:`StartupError` naming the parameter and what it
    accepts. ``overrides`` replace a field's default (a node that computes one at start-up). Returns the
    dataclass filled with the values the node was started with.
    """
    values = {}
    for item in param_specs(spec):
        if item.name in overrides:
            item = dataclasses.replace(item, default=overrides[item.name])
        declared = node.declare_parameter(item.name, item.default, _descriptor_of(item))
        value = _declared_value(item, declared)
        reason = check_value(item, value)
        if reason is not None:
            raise StartupError(f"parameter {item.name}: {reason}")
        values[item.name] = value
    return spec(**values)


#: Parameters rclpy declares on every node and applies itself.
ROS_OWN_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


def _plain(value: Any) -> Any:
    """A parameter value as Python lists (rclpy gives numeric arrays as ``array.array``)."""
    return list(value) if isinstance(value, array.array | tuple) else value


class LiveParameters(Generic[T]):
    """A node's parameters as they are now; a ``ros2 param set`` of a live field is checked, applied or refused.

    Create it at the end of the node's ``__init__``, after every parameter is declared (rclpy calls a set
    callback for declarations too). On a set request the changed fields are checked with
    :func:`bhr_driver.params.updated` (type, range, choices, the dataclass's own checks) and the new
    dataclass instance is handed to ``apply(new, other)``; ``other`` holds the changed parameters the node
    declared outside the dataclass (``<colour>.hsv_ranges``, say). ``apply`` raises ``ValueError`` (or
    :class:`StartupError`) to refuse; the reason goes back to the caller and the node keeps its old values.
    Without ``apply`` the new values are only kept in :attr:`values` (a node that reads them per request).
    Read-only fields never get here: ROS refuses them ("Trying to set a read-only parameter").
    """

    def __init__(self, node: Node, values: T, apply: Callable[[T, dict[str, Any]], None] | None = None) -> None:
        self.values = values
        self._node = node
        self._apply = apply
        self._fields = {f.name for f in dataclasses.fields(values)}
        node.add_on_set_parameters_callback(self._on_set)

    def _on_set(self, parameters: list[Parameter]) -> SetParametersResult:
        changes = {p.name: _plain(p.value) for p in parameters if p.name in self._fields}
        other = {
            p.name: _plain(p.value)
            for p in parameters
            if p.name not in self._fields and p.name not in ROS_OWN_PARAMETERS
        }
        if not changes and not other:
            return SetParametersResult(successful=True)
        try:
            new = updated(self.values, changes)
            if self._apply is not None:
                self._apply(new, other)
            elif other:
                raise ParameterRefusedError(f"parameter {', '.join(other)}: not applied by this node")
        except (ParameterRefusedError, StartupError, ValueError) as exc:
            self._node.get_logger().warning(f"parameter change refused: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        self.values = new
        said = ", ".join(f"{name}={value!r}" for name, value in {**changes, **other}.items())
        self._node.get_logger().info(f"parameters applied: {said}")
        return SetParametersResult(successful=True)


def _description_of(factory: Callable[[], Node]) -> str:
    """The first line of the factory's module docstring, without reST markup: what the node does."""
    doc = sys.modules[factory.__module__].__doc__ or factory.__doc__ or ""
    return doc.strip().splitlines()[0].replace("``", "") if doc.strip() else ""


def handle_command_line(
    prog: str, argv: Sequence[str], description: str, params: type | None = None, notes: Sequence[str] = ()
) -> None:
    """``--help``/``-h`` before ``--ros-args``: print the usage and exit 0; any other plain argument: exit 2.

    What follows ``--ros-args`` is ROS's (its own ``--help`` included). Nothing is started before this
    returns, so ``--help`` opens no port, creates no file and joins no ROS graph.
    """
    plain = list(argv[: argv.index("--ros-args")] if "--ros-args" in argv else argv)
    if "-h" in plain or "--help" in plain:
        specs = param_specs(params) if params is not None else []
        sys.stdout.write(usage(prog, description, specs, notes))
        sys.stdout.flush()
        sys.exit(0)
    if plain:
        print(
            f"{prog}: unrecognized arguments: {' '.join(plain)} (parameters go after --ros-args: "
            f"{prog} --ros-args -p name:=value; see {prog} --help)",
            file=sys.stderr,
            flush=True,
        )
        sys.exit(2)


def run_node(
    factory: Callable[[], Node],
    *,
    args: list[str] | None = None,
    threads: int = 1,
    cleanup: Callable[[Node], None] | None = None,
    params: type | None = None,
    notes: Sequence[str] = (),
) -> None:
    """Create the node from ``factory`` and spin it until SIGINT/SIGTERM (or its context is shut down).

    Parameters
    ----------
    factory : callable
        Builds the node (after ``rclpy.init``); may raise :class:`StartupError`.
    args : list of str, optional
        Command-line arguments without the program name (default ``sys.argv[1:]``): ``--help`` or
        nothing before ``--ros-args``, then ROS's own (passed to ``rclpy.init``).
    threads : int
        1 for a single-threaded executor; more for a MultiThreadedExecutor, so that a node whose
        callbacks do I/O keeps answering parameters and services.
    cleanup : callable, optional
        Releases hardware before the node is destroyed (e.g. torque off, port closed).
    params : dataclass type, optional
        The node's parameter dataclass, listed by ``--help``.
    notes : sequence of str
        Extra ``--help`` lines (parameters outside the dataclass, other forms of use).
    """
    prog = Path(sys.argv[0]).name
    argv = sys.argv[1:] if args is None else list(args)
    handle_command_line(prog, argv, _description_of(factory), params, notes)
    # A native crash (a segfault in a C extension) prints every thread's stack instead of a bare exit code.
    faulthandler.enable()
    # SIGINT and SIGTERM are handled here, in the main thread, between callbacks: the first one ends the spin
    # loop below and the node shuts down in order (executor, cleanup, node, context). rclpy's own handlers are
    # off, because they shut every context down from a thread of their own, under whatever the main thread is
    # doing at that instant (taking a message, say). While the node is still being built (a long start-up), and
    # for a second signal (a callback that does not return), the signal raises KeyboardInterrupt at once; when
    # that lands inside a C++ call, pybind11 turns it into a RuntimeError ("Unable to convert call argument"),
    # which after a signal is the interrupt, not a fault.
    signalled: list[int] = []
    spinning = False

    def interrupt(signum: int, _frame: object) -> None:
        signalled.append(signum)
        if not spinning or len(signalled) > 1:
            raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
    signal.signal(signal.SIGINT, interrupt)
    try:
        rclpy.init(args=[sys.argv[0], *argv], signal_handler_options=SignalHandlerOptions.NO)
    except RuntimeError as exc:  # rclpy's RCLError: ROS could not parse the --ros-args
        detail = str(exc).split(", at ")[0].removeprefix("failed to initialize rcl: ")
        print(f"{prog}: bad ROS arguments: {detail}", file=sys.stderr, flush=True)
        sys.exit(2)
    executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
    node = None
    failed = False
    try:
        node = factory()
        executor.add_node(node)
        spinning = True
        # Polled, so that a signal is seen within SIGNAL_POLL_S even when no message wakes the executor.
        while not signalled and node.context.ok():
            executor.spin_once(timeout_sec=SIGNAL_POLL_S)
    except (StartupError, ParameterException) as exc:
        print(f"{prog}: {exc}", file=sys.stderr, flush=True)
        failed = True
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        if not signalled:
            raise
    finally:
        executor.shutdown(timeout_sec=2.0)
        if node is not None:
            if cleanup is not None:
                cleanup(node)
            for reporter in [r for r in _REPORTERS if r._node is node]:
                reporter.flush()  # interrupted: what was said so far still reaches the launcher
            node.destroy_node()
        rclpy.try_shutdown()
    if failed:
        sys.exit(1)
