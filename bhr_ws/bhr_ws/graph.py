"""Start and stop a graph of BHR node processes on loopback DDS, and talk to it from Python.

There is no ``ros2 launch`` in a PyPI-only ROS 2 install, so the demo and the integration tests start
node executables as subprocesses through this module. Every graph gets its own ``ROS_DOMAIN_ID``
(leased through a lock file, so parallel runs on one machine never see each other), keeps DDS
discovery on localhost and writes ROS logs into its own folder. A :class:`Probe` is an rclpy node
inside the calling process that joins the same domain to publish, subscribe and call services with
deadlines (never a fixed sleep waiting for discovery).
"""

from __future__ import annotations

import fcntl
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "DomainLease",
    "GraphError",
    "NodeGraph",
    "NodeProcess",
    "Probe",
    "exit_description",
    "interrupt_on_signals",
    "last_error_line",
    "normalise_namespace",
    "resolve_name",
    "ros_environment",
]

# ROS_DOMAIN_ID on Linux must stay within 0..101 (higher ids collide with ephemeral ports);
# 0 is everybody's default, so leases start at 1.
DOMAIN_IDS = range(1, 102)
_LOCK_DIR = Path(tempfile.gettempdir()) / "bhr-ros-domains"

# A line that says why a node failed: a ROS log line at ERROR or FATAL, faulthandler's header of a native crash,
# or the last line of a Python traceback (``ValueError: ...``). ``run_node``'s own one-line errors start with the
# program's name and are matched apart (see :func:`last_error_line`).
_ERROR_LINE = re.compile(r"\[(ERROR|FATAL)\]|^Fatal Python error|^[A-Za-z_][\w.]*(Error|Exception|Exit|Interrupt)\b")


def interrupt_on_signals() -> None:
    """Make SIGINT and SIGTERM raise KeyboardInterrupt in this process, whatever it inherited.

    A command that starts a graph stops it on KeyboardInterrupt (every child by PID, bags finalised, the run
    marked interrupted). Two dispositions would skip that path: a process started in the background by a
    non-interactive shell inherits SIGINT ignored, and Python leaves it ignored (``kill -INT`` did nothing and
    a demo ran on into its next stage); SIGTERM's default ends the process at once and orphans every node.
    Call it from the main thread of a command's entry point.
    """

    def interrupt(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, interrupt)


class GraphError(RuntimeError):
    """A node process failed to start, died early, or a wait ran past its deadline."""


class DomainLease:
    """An exclusive ROS domain id for this process, held through an flock'ed file.

    The lock is released when :meth:`release` is called or the process dies, so a crashed run never
    leaks its domain.
    """

    def __init__(self, preferred: int | None = None) -> None:
        _LOCK_DIR.mkdir(parents=True, exist_ok=True)
        start = preferred if preferred is not None else (os.getpid() * 7) % len(DOMAIN_IDS)
        ids = list(DOMAIN_IDS)
        order = ids[start % len(ids) :] + ids[: start % len(ids)]
        for domain_id in order:
            handle = open(_LOCK_DIR / f"{domain_id}.lock", "w")  # noqa: SIM115 - held for the lease's life
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                handle.close()
                continue
            self.domain_id = domain_id
            self._handle = handle
            return
        raise GraphError(f"all ROS domain ids {DOMAIN_IDS.start}..{DOMAIN_IDS.stop - 1} are leased")

    def release(self) -> None:
        """Give the domain id back."""
        if self._handle is not None:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None


def ros_environment(domain_id: int, log_dir: Path, base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for a node process: isolated domain, loopback discovery, own log folder."""
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_LOG_DIR"] = str(log_dir)
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_LOGGING_BUFFERED_STREAM"] = "0"
    # Keep an old-style setting from overriding the discovery range.
    env.pop("ROS_LOCALHOST_ONLY", None)
    return env


def find_executable(name: str) -> str:
    """Path of a node executable: the running interpreter's environment first, then PATH."""
    local = Path(sys.executable).parent / name
    if local.is_file() and os.access(local, os.X_OK):
        return str(local)
    found = shutil.which(name)
    if found is None:
        raise GraphError(f"executable {name!r} not found next to {sys.executable} or on PATH; run `make setup`")
    return found


@dataclass
class NodeProcess:
    """One running node executable with its output captured to files."""

    name: str
    argv: list[str]
    popen: subprocess.Popen
    stdout_path: Path
    stderr_path: Path
    returncode: int | None = None

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace") if self.stdout_path.exists() else ""

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""

    def last_error(self) -> str:
        """The last line of this node's stderr that says why it failed (see :func:`last_error_line`)."""
        return last_error_line(self.stderr(), Path(self.argv[0]).name if self.argv else self.name)

    def failure(self, what: str | None = None) -> str:
        """One line for whoever launched the node: what happened, its last error line and where its log is.

        ``what`` defaults to how it ended (``exited with exit code 1``, ``exited with signal SIGSEGV``).
        """
        if what is None:
            code = self.popen.poll()
            what = "is still running" if code is None else f"exited with {exit_description(code)}"
        return f"{self.name} {what}: {self.last_error()} (its log: {self.stderr_path})"

    def wait_for_output(self, text: str, timeout: float, stream: str = "stdout") -> str:
        """Wait until ``text`` appears in the process output; returns the whole output."""
        reader = self.stdout if stream == "stdout" else self.stderr
        deadline = time.monotonic() + timeout
        while True:
            out = reader()
            if text in out:
                return out
            if not self.alive():
                raise GraphError(
                    self.failure(f"exited with {exit_description(self.popen.returncode)} before printing {text!r}")
                )
            if time.monotonic() > deadline:
                raise GraphError(f"{self.name} did not print {text!r} within {timeout} s")
            time.sleep(0.02)

    def stop(self, timeout: float = 10.0, sig: int = signal.SIGINT) -> int:
        """Send ``sig`` (SIGINT by default), wait, then SIGKILL; returns the exit code."""
        if self.popen.poll() is None:
            try:
                self.popen.send_signal(sig)
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout=5)
        self.returncode = self.popen.returncode
        return self.returncode


@dataclass
class NodeGraph:
    """A set of node processes sharing one leased ROS domain on loopback.

    Use as a context manager; on exit every child is stopped by PID (SIGINT, then SIGKILL).
    """

    work_dir: Path
    domain_id: int | None = None
    children: list[NodeProcess] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.work_dir = Path(self.work_dir)
        self.work_dir.mkdir(parents=True, exist_ok=True)
        self._lease = DomainLease() if self.domain_id is None else None
        if self._lease is not None:
            self.domain_id = self._lease.domain_id
        self.log_dir = self.work_dir / "ros_log"
        self.log_dir.mkdir(exist_ok=True)
        self.env = ros_environment(int(self.domain_id), self.log_dir)
        self._probe: Probe | None = None

    def __enter__(self) -> NodeGraph:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(
        self,
        executable: str,
        params: dict[str, Any] | None = None,
        args: Iterable[str] = (),
        name: str | None = None,
        ros_args: Iterable[str] = (),
        node_name: str | None = None,
        namespace: str | None = None,
    ) -> NodeProcess:
        """Start a node executable.

        Parameters
        ----------
        executable : str
            Console script name, e.g. ``"dynamixel_driver"``.
        params : dict, optional
            ROS parameters passed as ``-p name:=value`` (lists as YAML flow sequences).
        args : iterable of str
            Plain arguments before ``--ros-args``.
        name : str, optional
            Label for logs (defaults to the executable; made unique).
        ros_args : iterable of str
            Extra arguments after ``--ros-args`` (remaps, ``--params-file``, ...).
        node_name : str, optional
            The ROS node name (``-r __node:=``; default the executable's own), e.g. to follow two babblers'
            ``~/progress`` apart.
        namespace : str, optional
            The node's namespace (``-r __ns:=``), e.g. ``"/bhr2"`` for a second robot in the same domain: every
            node's relative names (``joint_states``, ``~/progress``) resolve inside it. The label (and so the log
            files) then starts with the namespace, so two robots' nodes are told apart.
        """
        if namespace is not None:
            namespace = normalise_namespace(namespace)
        ns_label = "" if namespace in (None, "/") else namespace.strip("/").replace("/", "_") + "_"
        label = ns_label + (name or executable)
        existing = {c.name for c in self.children}
        suffix = 1
        while label in existing:
            suffix += 1
            label = f"{ns_label}{name or executable}_{suffix}"
        argv = [find_executable(executable), *args, "--ros-args", *ros_args]
        if namespace not in (None, "/"):
            argv += ["-r", f"__ns:={namespace}"]
        if node_name is not None:
            argv += ["-r", f"__node:={node_name}"]
        for key, value in (params or {}).items():
            argv += ["-p", f"{key}:={_param_literal(value)}"]
        stdout_path = self.work_dir / f"{label}.stdout.log"
        stderr_path = self.work_dir / f"{label}.stderr.log"
        with open(stdout_path, "wb") as out, open(stderr_path, "wb") as err:
            popen = subprocess.Popen(argv, stdout=out, stderr=err, stdin=subprocess.DEVNULL, env=self.env)
        child = NodeProcess(label, argv, popen, stdout_path, stderr_path)
        self.children.append(child)
        # Every child's PID on disk: whoever started the graph can check that none outlived it.
        with open(self.work_dir / "pids.txt", "a") as pids:
            pids.write(f"{popen.pid} {label}\n")
        return child

    @property
    def probe(self) -> Probe:
        """An rclpy node in this process, in the graph's domain (created on first use)."""
        if self._probe is None:
            self._probe = Probe(int(self.domain_id))
        return self._probe

    def check_alive(self) -> None:
        """Raise :class:`GraphError` with its stderr if any child has died."""
        for child in self.children:
            if child.returncode is None and not child.alive():
                raise GraphError(child.failure())

    def close(self) -> None:
        """Stop every child (last started first), close the probe, release the domain."""
        for child in reversed(self.children):
            child.stop()
        if self._probe is not None:
            self._probe.close()
            self._probe = None
        if self._lease is not None:
            self._lease.release()
            self._lease = None


def exit_description(code: int) -> str:
    """``exit code 1`` or, for a process killed by a signal, ``signal SIGSEGV``."""
    if code < 0:
        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"exit code {code}"


def last_error_line(text: str, program: str) -> str:
    """The line of a node's stderr ``text`` that says why it failed, for one-line reports.

    The last of: ``run_node``'s one-line error (it starts with ``program:``), a ROS log line at ERROR or FATAL,
    faulthandler's ``Fatal Python error``, a traceback's final ``SomethingError: ...``; failing those, the last
    line written; ``(nothing on stderr)`` when there is none.
    """
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    for line in reversed(lines):
        if line.startswith(f"{program}: ") or _ERROR_LINE.search(line):
            return line
    return lines[-1] if lines else "(nothing on stderr)"


def normalise_namespace(namespace: str) -> str:
    """``"bhr2"`` or ``"/bhr2/"`` -> ``"/bhr2"`` (``""`` -> ``"/"``); raises ValueError on an invalid ROS name.

    A ROS namespace is made of tokens of letters, digits and underscores, none starting with a digit.
    """
    text = namespace.strip()
    tokens = text.strip("/").split("/") if text.strip("/") else []
    if not all(re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", t) for t in tokens):
        raise ValueError(
            f"namespace {namespace!r} is not a ROS namespace (tokens of [A-Za-z0-9_] not starting with a digit, "
            "separated by single '/')"
        )
    return "/" + "/".join(tokens)


def resolve_name(name: str, namespace: str = "/") -> str:
    """The fully qualified name of a topic or service ``name`` seen from a node in ``namespace``.

    Absolute names (``/clock``) stay as they are; relative ones (``joint_states``) go into the namespace.
    Private names (``~/progress``) need the node's name and are not accepted here.
    """
    if name.startswith("~"):
        raise ValueError(f"{name!r} is a private name: it resolves against a node's name, not a namespace")
    if name.startswith("/"):
        return name
    ns = normalise_namespace(namespace)
    return f"{ns.rstrip('/')}/{name}"


def _param_literal(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_param_literal(v) for v in value) + "]"
    if isinstance(value, str):
        # Quote strings that YAML would otherwise read as numbers or booleans.
        return f"'{value}'" if value == "" or _yaml_is_not_string(value) else value
    return repr(value)


def _yaml_is_not_string(text: str) -> bool:
    import yaml

    try:
        return not isinstance(yaml.safe_load(text), str)
    except yaml.YAMLError:
        return False


class MessageCollector:
    """Messages received on one subscription, with deadline-bounded waits."""

    def __init__(self) -> None:
        self.messages: list[Any] = []
        self.receive_times: list[float] = []
        self._cond = threading.Condition()

    def __call__(self, msg: Any) -> None:
        with self._cond:
            self.messages.append(msg)
            self.receive_times.append(time.monotonic())
            self._cond.notify_all()

    def wait(self, count: int = 1, timeout: float = 10.0, predicate: Callable[[Any], bool] | None = None) -> list[Any]:
        """Wait until ``count`` messages (matching ``predicate``, if given) have arrived."""

        def matching() -> list[Any]:
            return [m for m in self.messages if predicate is None or predicate(m)]

        with self._cond:
            if not self._cond.wait_for(lambda: len(matching()) >= count, timeout=timeout):
                got = len(matching())
                raise GraphError(f"got {got} of {count} expected messages within {timeout} s")
            return matching()

    def clear(self) -> None:
        with self._cond:
            self.messages.clear()
            self.receive_times.clear()


class Probe:
    """An rclpy node in the calling process, joined to a graph's domain, spun in a thread.

    The probe lives in the root namespace: a relative name (``joint_states``) means ``/joint_states``. To reach a
    robot started under a namespace, pass absolute names (``resolve_name("joint_states", "/bhr2")``).
    """

    def __init__(self, domain_id: int, name: str = "bhr_probe") -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        os.environ.pop("ROS_LOCALHOST_ONLY", None)
        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name=f"{name}-spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.exceptions import InvalidHandle
        from rclpy.executors import ExternalShutdownException

        while True:
            try:
                self._executor.spin()
                return
            except ExternalShutdownException:
                return
            except InvalidHandle:
                # An entity the calling thread destroyed (wait_for_message's subscription, call's client) was in
                # the wait set being built; rclpy does not guard that (ros2/rclpy#1142) and the spin thread died,
                # so the probe heard nothing more. The node has already dropped the entity: the next wait omits it.
                continue

    def subscribe(self, topic: str, msg_type: type, qos: Any = 10) -> MessageCollector:
        """Subscribe and collect every message on ``topic``."""
        collector = MessageCollector()
        self.node.create_subscription(msg_type, topic, collector, qos)
        return collector

    def wait_for_message(
        self,
        topic: str,
        msg_type: type,
        timeout: float = 15.0,
        predicate: Callable[[Any], bool] | None = None,
    ) -> Any:
        """The first message on ``topic`` (matching ``predicate``) within ``timeout`` seconds.

        The subscription is destroyed again, so a stream (images) is not collected on after the first message.
        """
        collector = MessageCollector()
        subscription = self.node.create_subscription(msg_type, topic, collector, 10)
        try:
            return collector.wait(1, timeout, predicate)[0]
        except GraphError as exc:
            raise GraphError(f"no message on {topic}: {exc}") from None
        finally:
            self.node.destroy_subscription(subscription)

    def publisher(
        self, topic: str, msg_type: type, qos: Any = 10, wait_subscribers: int = 1, timeout: float = 15.0
    ) -> Any:
        """A publisher, returned once ``wait_subscribers`` subscriptions have matched it."""
        pub = self.node.create_publisher(msg_type, topic, qos)
        deadline = time.monotonic() + timeout
        while pub.get_subscription_count() < wait_subscribers:
            if time.monotonic() > deadline:
                raise GraphError(f"no subscriber matched {topic} within {timeout} s")
            time.sleep(0.02)
        return pub

    def call(
        self, srv_type: type, name: str, request: Any, timeout: float = 15.0, resend_s: float | None = None
    ) -> Any:
        """Call a service and wait for the response (from the test thread, not a callback).

        ``resend_s``: send the request again when no response came within this many seconds, until
        ``timeout``. Only for requests that may be repeated: right after discovery the server can see the
        request before it has matched the client's response reader, and Fast DDS then drops the response
        ("failed to send response (timeout)"), so the first answer of a fresh pair can be lost.
        """
        client = self.node.create_client(srv_type, name)
        try:
            deadline = time.monotonic() + timeout
            if not client.wait_for_service(timeout_sec=timeout):
                raise GraphError(f"service {name} not available within {timeout} s")
            while True:
                future = client.call_async(request)
                done = threading.Event()
                future.add_done_callback(lambda _f, done=done: done.set())
                left = deadline - time.monotonic()
                if done.wait(max(0.0, left if resend_s is None else min(resend_s, left))):
                    return future.result()
                client.remove_pending_request(future)
                if time.monotonic() >= deadline:
                    raise GraphError(f"service {name} did not answer within {timeout} s")
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        """Stop spinning and shut the context down."""
        self._executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self.context.try_shutdown()
        self._thread.join(timeout=5)
