"""The packages driven the way a ROS user drives them: the ROS 2 Jazzy command line against the colcon install.

``ros2 run <pkg> <exe> --help`` for every executable; every node started under ``ros2 run`` (listed by ``ros2 node
list``, ended by SIGINT with status 0); and a live simulated robot (``ax12_sim`` + ``dynamixel_driver``, with the
``learner`` for a service) through ``ros2 node``, ``topic``, ``param``, ``service`` and ``interface``.

The command line is a test tool, not a dependency: ``make ros2cli`` (run by ``make test``) installs it into the venv
from the vendored Jazzy sources, and without it these tests skip. Each command runs with the environment of a
sourced ``install/setup.sh`` in its graph's own ROS domain on loopback, with ``--no-daemon`` where the verb takes
it (the others make a node of their own), so no ROS 2 daemon is started. Each ``ros2`` process is started in a
process group of its own: Ctrl-C in a terminal reaches ``ros2 run`` and the node it started, and so does the
SIGINT sent here to that group; on a deadline the group is killed.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from importlib.metadata import distribution
from pathlib import Path

import pytest
from sensor_msgs.msg import JointState

from bhr_driver.robot_model import RobotDescription
from bhr_ws.graph import NodeGraph
from bhr_ws.robot import SIM_REPLY_MARGIN_S, SIM_STARTUP_PINGS
from bhr_ws.testing import sourced_environment

ROS2 = Path(sys.executable).parent / "ros2"
pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(
        not ROS2.is_file(),
        reason=f"the ROS 2 command line is not installed ({ROS2} missing): `make ros2cli` installs it from the "
        "vendored Jazzy sources in ../shared/vendor (or VENDOR=DIR)",
    ),
]

PACKAGES = ["bhr_driver", "bhr_perception", "bhr_learning", "bhr_imitation"]
EXECUTABLES = [
    (package, ep.name)
    for package in PACKAGES
    for ep in distribution(package).entry_points
    if ep.group == "console_scripts"
]
JOINTS = RobotDescription.load().joint_names


def _kill_group(popen: subprocess.Popen, sig: int) -> None:
    """Signal the process group of a ``ros2`` process started here (its id is that process's PID)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(popen.pid, sig)


@dataclass
class Ros2Process:
    """A long-running ``ros2`` command (``ros2 run``, ``ros2 topic hz``) in a process group of its own."""

    label: str
    popen: subprocess.Popen
    stdout_path: Path
    stderr_path: Path

    def output(self) -> str:
        return self.stdout_path.read_text(errors="replace") + self.stderr_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.popen.poll() is None

    def interrupt(self, timeout: float = 60.0) -> int:
        """Ctrl-C: SIGINT to the group, wait; SIGKILL to the group past ``timeout``. Returns the exit status."""
        if self.popen.poll() is None:
            _kill_group(self.popen, signal.SIGINT)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                _kill_group(self.popen, signal.SIGKILL)
                self.popen.wait(timeout=10)
                return -signal.SIGKILL
        return self.popen.returncode

    def kill(self) -> None:
        """Whatever is left of the group, at the end of a test (a no-op once it has ended)."""
        if self.popen.poll() is None:
            _kill_group(self.popen, signal.SIGKILL)
            self.popen.wait(timeout=10)


@dataclass
class Cli:
    """``ros2`` commands with one graph's environment, run in its folder (where a node's default output lands)."""

    env: dict[str, str]
    work_dir: Path

    def popen(self, args: tuple[str, ...], stdout=subprocess.PIPE, stderr=subprocess.PIPE) -> subprocess.Popen:
        return subprocess.Popen(
            [str(ROS2), *args],
            env=self.env,
            cwd=self.work_dir,
            stdin=subprocess.DEVNULL,
            stdout=stdout,
            stderr=stderr,
            start_new_session=True,
        )

    def finish(self, popen: subprocess.Popen, timeout: float) -> tuple[int | None, str, str]:
        """Exit status (None past ``timeout``: the group is killed), stdout, stderr."""
        try:
            out, err = popen.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            _kill_group(popen, signal.SIGKILL)
            out, err = popen.communicate(timeout=10)
            return None, out.decode(errors="replace"), err.decode(errors="replace")
        return popen.returncode, out.decode(errors="replace"), err.decode(errors="replace")

    def run(self, *args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
        """``ros2 ARGS`` to its end; past ``timeout`` its process group is killed and the test fails."""
        status, out, err = self.finish(self.popen(args), timeout)
        if status is None:
            pytest.fail(f"`ros2 {' '.join(args)}` still running after {timeout:.0f} s:\n{out[-2000:]}\n{err[-2000:]}")
        return subprocess.CompletedProcess(args, status, out, err)

    def until(self, *args: str, ok, timeout: float = 60.0, attempt_s: float = 20.0) -> subprocess.CompletedProcess:
        """Repeat ``ros2 ARGS`` (a query) until ``ok(result)``: discovery by a fresh command-line node takes a while.

        An attempt that hangs past ``attempt_s`` is killed and repeated too: right after discovery Fast DDS can drop
        the first response of a new client/service pair.
        """
        deadline = time.monotonic() + timeout
        attempts = []
        while True:
            began = time.monotonic()
            status, out, err = self.finish(self.popen(args), max(1.0, min(attempt_s, deadline - began)))
            attempts.append(f"{time.monotonic() - began:.1f} s, status {status}")
            result = subprocess.CompletedProcess(args, status, out, err)
            if status is not None and ok(result):
                return result
            if time.monotonic() >= deadline:
                pytest.fail(
                    f"`ros2 {' '.join(args)}` never gave the expected answer in {len(attempts)} attempts "
                    f"({'; '.join(attempts)}); last:\n{out[-2000:]}\n{err[-2000:]}"
                )
            with open(self.work_dir / "retries.log", "a") as log:
                log.write(f"ros2 {' '.join(args)}: {attempts[-1]}: {out[-300:]!r} {err[-300:]!r}\n")
            time.sleep(0.5)

    def start(self, label: str, *args: str) -> Ros2Process:
        """``ros2 ARGS`` left running, its output in ``<work_dir>/<label>.std{out,err}.log``."""
        stdout_path, stderr_path = self.work_dir / f"{label}.stdout.log", self.work_dir / f"{label}.stderr.log"
        with open(stdout_path, "wb") as out, open(stderr_path, "wb") as err:
            popen = self.popen(args, stdout=out, stderr=err)
        return Ros2Process(label, popen, stdout_path, stderr_path)


def run_args(package: str, exe: str, params: dict[str, object], ros_args: tuple[str, ...] = ()) -> list[str]:
    args = ["run", package, exe, "--ros-args", *ros_args]
    for key, value in params.items():
        args += ["-p", f"{key}:={value}"]
    return args


def node_list(cli: Cli, expected: set[str], timeout: float = 120.0) -> set[str]:
    """Every node ``ros2 node list`` showed until it had shown each of ``expected``.

    One listing is what a fresh command-line node discovered in its spin time: with ten nodes up, a 2-s listing
    often misses one or two (a different one each time), so the listings are repeated and their union counts.
    """
    seen: set[str] = set()

    def shows_all(result) -> bool:
        if result.returncode == 0:
            seen.update(result.stdout.split())
        return expected <= seen

    cli.until("node", "list", "--no-daemon", "--spin-time", "2", ok=shows_all, timeout=timeout)
    return seen


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    """A leased ROS domain on loopback with its own log folder, for one module's ``ros2`` processes."""
    with NodeGraph(tmp_path_factory.mktemp("ros2cli_graph")) as node_graph:
        yield node_graph


@pytest.fixture(scope="module")
def cli(graph: NodeGraph, colcon_install: Path) -> Cli:
    return Cli(sourced_environment(colcon_install, graph.env), graph.work_dir)


def test_ros2_pkg_lists_every_executable(cli):
    result = cli.run("pkg", "executables")
    assert result.returncode == 0, result.stderr
    listed = {tuple(line.split()) for line in result.stdout.splitlines() if line.split()[0] in PACKAGES}
    assert listed == set(EXECUTABLES)


def test_ros2_interface_shows_joint_state(cli):
    result = cli.run("interface", "show", "sensor_msgs/msg/JointState")
    assert result.returncode == 0, result.stderr
    fields = {" ".join(line.split()[:2]) for line in result.stdout.splitlines() if line and not line[0].isspace()}
    expected = {"std_msgs/Header header", "string[] name", "float64[] position", "float64[] velocity"}
    assert expected | {"float64[] effort"} <= fields, result.stdout


@pytest.fixture(scope="module")
def help_results(cli) -> dict[str, tuple[int | None, str, str]]:
    """``ros2 run <pkg> <exe> --help`` for every executable, all at once: exit status (None: still running after
    the deadline, then killed), stdout, and stdout + stderr."""
    running = {exe: cli.start(f"help_{exe}", "run", package, exe, "--help") for package, exe in EXECUTABLES}
    deadline = time.monotonic() + 30.0
    results = {}
    try:
        for exe, process in running.items():
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
            results[exe] = (process.popen.poll(), process.stdout_path.read_text(errors="replace"), process.output())
    finally:
        for process in running.values():
            process.kill()
    return results


@pytest.mark.parametrize("exe", [exe for _, exe in EXECUTABLES])
def test_ros2_run_help(help_results, exe):
    """``--help`` prints the usage and exits 0, without starting a node."""
    status, out, both = help_results[exe]
    output = both[-3000:]
    assert status is not None, f"still running after 30 s (a node started?):\n{output}"
    assert status == 0, f"exit {status}:\n{output}"
    assert "usage:" in out, output


# Parameters each node needs to start alone here (no hardware, nothing else in its namespace); the explorer and the
# imitator would give up waiting for their inputs after start_timeout_s, and the imitator plans its motions without
# refining them (its refinement takes half a minute of the start on a loaded machine, with nothing to check here).
START_PARAMS: dict[str, dict[str, object]] = {
    "ax12_sim": {"port_file": "{tmp}/ax12_sim.port"},
    "dynamixel_driver": {"port": "sim"},
    "camera": {"rate_hz": 2.0},
    "egomotion": {},
    "marker_tracker": {},
    "recorder": {"output": "{tmp}/bag", "topics": "[unused_topic]"},
    "babbler": {},
    "explorer": {"out": "{tmp}/explorer", "start_timeout_s": 600.0},
    "learner": {},
    "imitator": {"run_dir": "{stage2}", "out": "{tmp}/imitator", "start_timeout_s": 600.0, "refine_steps": 0},
}


@pytest.fixture(scope="module")
def started_nodes(cli, stage2_run, tmp_path_factory):
    """Every node under ``ros2 run``, each in a namespace of its own, all started at once; the node list then."""
    tmp = tmp_path_factory.mktemp("ros2_run")
    assert {exe for _, exe in EXECUTABLES} == set(START_PARAMS), "a new executable needs its START_PARAMS"
    processes = {}
    try:
        for package, exe in EXECUTABLES:
            params = {k: str(v).format(tmp=tmp, stage2=stage2_run) for k, v in START_PARAMS[exe].items()}
            args = run_args(package, exe, params, ("-r", f"__ns:=/alone_{exe}"))
            processes[exe] = cli.start(f"run_{exe}", *args)
        expected = {f"/alone_{exe}/{exe}" for exe in processes}
        try:
            listed = node_list(cli, expected)
        except pytest.fail.Exception:
            dead = {exe: p.output()[-1500:] for exe, p in processes.items() if not p.alive()}
            raise AssertionError(f"not every node came up; ended early: {dead}") from None
        yield processes, listed
    finally:
        for process in processes.values():
            process.kill()


@pytest.mark.parametrize("exe", [exe for _, exe in EXECUTABLES])
def test_ros2_run_starts_the_node(started_nodes, exe):
    processes, listed = started_nodes
    assert f"/alone_{exe}/{exe}" in listed
    assert processes[exe].alive(), processes[exe].output()[-2000:]


@pytest.mark.parametrize("exe", [exe for _, exe in EXECUTABLES])
def test_sigint_ends_ros2_run_with_status_0(started_nodes, exe):
    process = started_nodes[0][exe]
    status = process.interrupt()
    output = process.output()
    assert status == 0, f"exit {status}:\n{output[-3000:]}"
    assert "Traceback" not in output, output[-3000:]


# The live graph: the simulated chain on a pty, the driver on it, the learner for a service, all under `ros2 run`.


@pytest.fixture(scope="module")
def robot(cli, graph, tmp_path_factory):
    """``ax12_sim`` on a pty, ``dynamixel_driver`` on it at 50 Hz and the ``learner``, once joint_states flow."""
    tmp = tmp_path_factory.mktemp("ros2cli_robot")
    port_file = tmp / "ax12_sim.port"
    processes = []
    try:
        sim = cli.start("ax12_sim", *run_args("bhr_driver", "ax12_sim", {"port_file": port_file}))
        processes.append(sim)
        deadline = time.monotonic() + 60
        while not (port_file.exists() and port_file.read_text().strip()):
            assert sim.alive(), f"ax12_sim ended:\n{sim.output()[-2000:]}"
            assert time.monotonic() < deadline, "ax12_sim wrote no port file within 60 s"
            time.sleep(0.05)
        driver_params = {
            "port": port_file.read_text().strip(),
            "rate_hz": 50.0,
            "reply_margin_s": SIM_REPLY_MARGIN_S,
            "startup_ping_attempts": SIM_STARTUP_PINGS,
        }
        for package, exe, params in (
            ("bhr_driver", "dynamixel_driver", driver_params),
            ("bhr_learning", "learner", {}),
        ):
            processes.append(cli.start(exe, *run_args(package, exe, params)))
        graph.probe.wait_for_message("joint_states", JointState, timeout=60)
        yield {p.label: p for p in processes}
        for process in reversed(processes):
            assert process.interrupt() == 0, f"{process.label}:\n{process.output()[-3000:]}"
    finally:
        for process in processes:
            process.kill()


def topic_rate(cli: Cli, label: str, reports: int = 4, timeout: float = 60.0) -> float:
    """The rate ``ros2 topic hz /joint_states`` reports once it has printed ``reports`` averages (the last one)."""
    hz = cli.start(label, "topic", "hz", "/joint_states", "--window", "50")
    try:
        deadline = time.monotonic() + timeout
        while len(rates := re.findall(r"average rate: ([0-9.]+)", hz.output())) < reports:
            assert hz.alive(), hz.output()[-2000:]
            assert time.monotonic() < deadline, f"ros2 topic hz printed {len(rates)} averages:\n{hz.output()[-2000:]}"
            time.sleep(0.2)
        return float(rates[-1])
    finally:
        hz.interrupt()
        hz.kill()


def test_node_list_shows_the_robot(cli, robot):
    expected = {"/ax12_sim", "/dynamixel_driver", "/learner"}
    assert expected <= node_list(cli, expected, timeout=60)


def test_topic_hz_is_the_drivers_rate(cli, robot):
    rate = topic_rate(cli, "hz_50")
    assert 40.0 < rate < 60.0, f"joint_states at {rate} Hz, rate_hz 50"


def test_topic_echo_once_prints_every_joint(cli, robot):
    """One message printed as YAML; a cycle whose read of a servo failed leaves that joint out, so until one has all."""

    def echoed_names(result) -> list[str]:
        return re.findall(r"^- (\w+)$", result.stdout.split("position:")[0], flags=re.MULTILINE)

    def complete(result) -> bool:
        names = echoed_names(result)
        assert result.returncode == 0 and set(names) <= set(JOINTS), result.stdout + result.stderr
        return set(names) == set(JOINTS)

    result = cli.until(
        "topic", "echo", "--once", "--no-daemon", "/joint_states", "sensor_msgs/msg/JointState", ok=complete
    )
    assert "header:" in result.stdout and "effort:" in result.stdout, result.stdout


def test_topic_pub_moves_a_joint(cli, graph, robot):
    states = graph.probe.subscribe("joint_states", JointState)
    target = 0.5
    result = cli.run(
        "topic",
        "pub",
        "--once",
        "-w",
        "1",
        "/joint_commands",
        "sensor_msgs/msg/JointState",
        f"{{name: [r_elbow], position: [{target}]}}",
        timeout=60,
    )
    assert result.returncode == 0, result.stderr

    def at_target(msg: JointState) -> bool:
        position = dict(zip(msg.name, msg.position, strict=True)).get("r_elbow", math.inf)
        return abs(position - target) < 0.02

    states.wait(1, timeout=10.0, predicate=at_target)


def test_param_get_rate_hz(cli, robot):
    result = cli.until(
        "param",
        "get",
        "--no-daemon",
        "--spin-time",
        "2",
        "/dynamixel_driver",
        "rate_hz",
        ok=lambda r: "Node not found" not in r.stdout + r.stderr,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.strip() == "Double value is: 50.0"


def test_param_set_port_is_refused_as_read_only(cli, robot):
    result = cli.until(
        "param",
        "set",
        "--no-daemon",
        "--spin-time",
        "2",
        "/dynamixel_driver",
        "port",
        "/dev/ttyUSB9",
        ok=lambda r: "Node not found" not in r.stdout + r.stderr,
    )
    output = result.stdout + result.stderr
    assert "Set parameter successful" not in output
    assert "read-only" in output.lower(), output
    assert robot["dynamixel_driver"].alive()


def test_param_set_rate_hz_applies_live(cli, robot):
    result = cli.until(
        "param",
        "set",
        "--no-daemon",
        "--spin-time",
        "2",
        "/dynamixel_driver",
        "rate_hz",
        "20.0",
        ok=lambda r: "Node not found" not in r.stdout + r.stderr,
    )
    assert result.returncode == 0 and "Set parameter successful" in result.stdout, result.stdout + result.stderr
    rate = topic_rate(cli, "hz_20")
    assert 15.0 < rate < 25.0, f"joint_states at {rate} Hz after rate_hz 20"


def test_service_call_learner_status(cli, robot):
    result = cli.until("service", "call", "/learner/status", "std_srvs/srv/Trigger", ok=lambda r: r.returncode == 0)
    assert "response:" in result.stdout, result.stdout
    assert re.search(r"message='idle", result.stdout), result.stdout
