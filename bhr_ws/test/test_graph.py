"""The node-graph harness itself: domain leases, environment, process stop, message waits."""

from __future__ import annotations

import signal
import sys
import threading
import time

import pytest

from bhr_ws.graph import (
    DomainLease,
    GraphError,
    MessageCollector,
    NodeGraph,
    _param_literal,
    exit_description,
    last_error_line,
    normalise_namespace,
    resolve_name,
    ros_environment,
)


def test_leases_are_exclusive_and_in_the_linux_range():
    leases = [DomainLease() for _ in range(5)]
    try:
        ids = [lease.domain_id for lease in leases]
        assert len(set(ids)) == 5
        assert all(1 <= i <= 101 for i in ids)
    finally:
        for lease in leases:
            lease.release()


def test_released_lease_can_be_taken_again():
    first = DomainLease(preferred=40)
    taken = first.domain_id
    first.release()
    again = DomainLease(preferred=taken - 1)
    try:
        assert again.domain_id == taken
    finally:
        again.release()


def test_environment_keeps_dds_on_loopback(tmp_path):
    env = ros_environment(17, tmp_path, base={"ROS_LOCALHOST_ONLY": "0", "PATH": "/bin"})
    assert env["ROS_DOMAIN_ID"] == "17"
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["ROS_LOG_DIR"] == str(tmp_path)
    assert "ROS_LOCALHOST_ONLY" not in env


def test_parameter_literals():
    assert _param_literal(True) == "true"
    assert _param_literal(0.5) == "0.5"
    assert _param_literal([1, 2]) == "[1, 2]"
    assert _param_literal("") == "''"
    assert _param_literal("123") == "'123'"  # stays a string, not an integer
    assert _param_literal("/dev/ttyUSB0") == "/dev/ttyUSB0"


def test_namespaces_and_names():
    assert normalise_namespace("bhr2") == "/bhr2"
    assert normalise_namespace("/bhr2/") == "/bhr2"
    assert normalise_namespace("/lab/bhr_2") == "/lab/bhr_2"
    assert normalise_namespace("") == "/"
    for bad in ("2bhr", "/a//b", "bhr-2", "bhr 2"):
        with pytest.raises(ValueError, match="is not a ROS namespace"):
            normalise_namespace(bad)
    assert resolve_name("joint_states", "/bhr2") == "/bhr2/joint_states"
    assert resolve_name("camera/image_raw", "bhr2") == "/bhr2/camera/image_raw"
    assert resolve_name("joint_states") == "/joint_states"
    assert resolve_name("/clock", "/bhr2") == "/clock"
    with pytest.raises(ValueError, match="private name"):
        resolve_name("~/progress", "/bhr2")


def test_a_namespaced_child_gets_the_namespace_and_its_own_logs(tmp_path, monkeypatch):
    graph = NodeGraph(tmp_path)
    try:
        script = tmp_path / "args"
        script.write_text(f"#!{sys.executable}\nimport sys\nprint(' '.join(sys.argv[1:]), flush=True)\n")
        script.chmod(0o755)
        monkeypatch.setattr("bhr_ws.graph.find_executable", lambda name: str(script))
        root = graph.start("camera")
        robot = graph.start("camera", namespace="bhr2")
        assert root.wait_for_output("--ros-args", timeout=10).split() == ["--ros-args"]
        assert robot.wait_for_output("__ns", timeout=10).split() == ["--ros-args", "-r", "__ns:=/bhr2"]
        assert (root.name, robot.name) == ("camera", "bhr2_camera")
        with pytest.raises(ValueError, match="not a ROS namespace"):
            graph.start("camera", namespace="bhr-3")
    finally:
        graph.close()


def fake_executable(tmp_path, monkeypatch, name: str, body: str) -> None:
    """Make ``graph.start(name)`` run a Python script of ``body`` instead of a node."""
    script = tmp_path / name
    script.write_text(f"#!{sys.executable}\n{body}")
    script.chmod(0o755)
    monkeypatch.setattr("bhr_ws.graph.find_executable", lambda _name: str(script))


def test_a_child_that_ignores_sigint_is_killed(tmp_path, monkeypatch):
    graph = NodeGraph(tmp_path)
    try:
        fake_executable(
            tmp_path,
            monkeypatch,
            "stubborn",
            "import signal, sys, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\n"
            "print('ready', flush=True)\ntime.sleep(60)\n",
        )
        child = graph.start("stubborn")
        child.wait_for_output("ready", timeout=10)
        started = time.monotonic()
        code = child.stop(timeout=0.5)
        assert code == -signal.SIGKILL
        assert time.monotonic() - started < 5
    finally:
        graph.close()


def test_check_alive_reports_a_dead_childs_stderr(tmp_path, monkeypatch):
    graph = NodeGraph(tmp_path)
    try:
        body = "import sys\nprint('servo on fire', file=sys.stderr)\nsys.exit(3)\n"
        fake_executable(tmp_path, monkeypatch, "crashes", body)
        child = graph.start("crashes")
        child.popen.wait(timeout=10)
        with pytest.raises(GraphError, match="servo on fire"):
            graph.check_alive()
    finally:
        graph.close()


TRACEBACK = """[INFO] [1.5] [imitator]: reading 2 BVH files
Traceback (most recent call last):
  File "runner.py", line 3, in load
    raise ValueError("lift.bvh:7: expected a number, got 'x'")
ValueError: lift.bvh:7: expected a number, got 'x'
"""


@pytest.mark.parametrize(
    ("text", "line"),
    [
        (TRACEBACK, "ValueError: lift.bvh:7: expected a number, got 'x'"),
        # run_node's one-line error, then closing lines at INFO: the error is the line that says why.
        (
            "imitator: parameter run_dir: no ponnet_inverse.json\n[INFO] [2.0] [imitator]: bye\n",
            "imitator: parameter run_dir: no ponnet_inverse.json",
        ),
        (
            "[INFO] [1.0] [recorder]: recording\n[ERROR] [1.2] [recorder]: disk full\n[INFO] [1.3] [recorder]: 3\n",
            "[ERROR] [1.2] [recorder]: disk full",
        ),
        (
            'Fatal Python error: Segmentation fault\n\nThread 0x7f (most recent call first):\n  File "x.py", line 1\n',
            "Fatal Python error: Segmentation fault",
        ),
        ("[INFO] [1.0] [camera]: streaming\n", "[INFO] [1.0] [camera]: streaming"),
        ("", "(nothing on stderr)"),
    ],
)
def test_the_last_error_line_is_the_one_that_says_why(text, line):
    assert last_error_line(text, "imitator") == line


def test_exit_descriptions_name_signals():
    assert exit_description(1) == "exit code 1"
    assert exit_description(-signal.SIGSEGV) == "signal SIGSEGV"
    assert exit_description(-200) == "signal 200"


def test_a_failed_child_is_reported_in_one_line_with_its_log(tmp_path, monkeypatch):
    graph = NodeGraph(tmp_path)
    try:
        body = (
            "import sys\nprint('[INFO] [1.0] [imitator]: planning', file=sys.stderr)\n"
            "raise ValueError('lift.bvh:7: expected a number')\n"
        )
        fake_executable(tmp_path, monkeypatch, "imitator", body)
        child = graph.start("imitator")
        child.popen.wait(timeout=10)
        report = child.failure()
        assert report.startswith("imitator exited with exit code 1: ValueError: lift.bvh:7: expected a number")
        assert str(child.stderr_path) in report and "\n" not in report
    finally:
        graph.close()


def test_collector_waits_with_a_deadline():
    collector = MessageCollector()
    threading.Timer(0.05, collector, args=("a",)).start()
    assert collector.wait(1, timeout=5) == ["a"]
    started = time.monotonic()
    with pytest.raises(GraphError, match="got 1 of 2"):
        collector.wait(2, timeout=0.2)
    assert time.monotonic() - started < 2
    assert collector.wait(1, timeout=0.1, predicate=lambda m: m == "a") == ["a"]


def test_a_call_whose_answer_does_not_come_is_resent(tmp_path):
    """The first request's answer is held back (as when DDS drops a fresh pair's first response); the resend
    gets one, and without resending the call fails at its deadline."""
    import rclpy
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.node import Node
    from std_srvs.srv import Trigger

    from bhr_ws.graph import Probe

    lease = DomainLease()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=lease.domain_id)
    server = Node("slow_server", context=context)
    seen = []
    release = threading.Event()

    def answer(_request, response):
        seen.append(time.monotonic())
        if len(seen) == 1:
            release.wait(20.0)  # the first answer comes too late for the caller
        response.success, response.message = True, f"answer {len(seen)}"
        return response

    server.create_service(Trigger, "~/ask", answer, callback_group=ReentrantCallbackGroup())
    executor = MultiThreadedExecutor(num_threads=3, context=context)
    executor.add_node(server)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    probe = Probe(lease.domain_id)
    try:
        got = probe.call(Trigger, "/slow_server/ask", Trigger.Request(), timeout=20.0, resend_s=1.0)
        assert got.message == "answer 2" and len(seen) == 2
        with pytest.raises(GraphError, match=r"did not answer within 1\.5 s"):
            seen.clear()
            probe.call(Trigger, "/slow_server/ask", Trigger.Request(), timeout=1.5)
    finally:
        release.set()
        probe.close()
        executor.shutdown(timeout_sec=2.0)
        server.destroy_node()
        rclpy.try_shutdown(context=context)
        lease.release()


def test_the_probe_spins_on_after_an_entity_is_destroyed_under_its_wait_set():
    """rclpy raises InvalidHandle in the spin thread when the calling thread destroys a subscription (as
    wait_for_message does) while a wait set is being built (seen in CI: the two-robot test's probe then heard no
    second camera). The probe spins on; a shutdown still ends the spin."""
    from rclpy.exceptions import InvalidHandle
    from rclpy.executors import ExternalShutdownException

    from bhr_ws.graph import Probe

    class Executor:
        def __init__(self, *outcomes):
            self.outcomes, self.spins = list(outcomes), 0

        def spin(self):
            self.spins += 1
            outcome = self.outcomes.pop(0)
            if outcome is not None:
                raise outcome

    probe = Probe.__new__(Probe)  # only the spin loop, without a ROS context
    probe._executor = Executor(InvalidHandle("cannot use Destroyable because destruction was requested"), None)
    probe._spin()
    assert probe._executor.spins == 2
    probe._executor = Executor(InvalidHandle("again"), ExternalShutdownException())
    probe._spin()
    assert probe._executor.spins == 2
    probe._executor = Executor(RuntimeError("anything else"))
    with pytest.raises(RuntimeError):
        probe._spin()
