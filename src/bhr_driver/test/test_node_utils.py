"""run_node's shutdown path: signals end a node in order, in the main thread, and always as a clean exit."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap

import pytest

from bhr_ws.graph import DomainLease, ros_environment

pytestmark = pytest.mark.integration

# The timer callback plays what happens when SIGINT lands while rclpy takes a message: the handler runs (its
# KeyboardInterrupt is swallowed by pybind11) and the C++ call then fails with a RuntimeError. The cleanup runs.
SCRIPT = textwrap.dedent(
    """
    import os, signal
    from rclpy.node import Node
    from bhr_driver.node_utils import run_node

    class Late(Node):
        def __init__(self):
            super().__init__("late_signal")
            self.create_timer(0.05, self.tick)

        def tick(self):
            try:
                signal.getsignal(signal.SIGINT)(signal.SIGINT, None)
            except KeyboardInterrupt:
                pass
            raise RuntimeError("Unable to convert call argument '0' to Python object")

    run_node(Late, cleanup=lambda node: print("cleaned up", flush=True))
    """
)


@pytest.fixture
def node_env(tmp_path):
    """A node process's environment: its own leased ROS domain on loopback, logs under ``tmp_path``."""
    lease = DomainLease()
    yield ros_environment(lease.domain_id, tmp_path)
    lease.release()


def test_a_signal_that_surfaces_as_runtime_error_is_a_clean_exit(node_env):
    env_script = [sys.executable, "-c", SCRIPT]
    result = subprocess.run(env_script, capture_output=True, text=True, timeout=60, env=node_env)
    assert result.returncode == 0, result.stderr
    assert "cleaned up" in result.stdout and "Traceback" not in result.stderr


def test_a_runtime_error_without_a_signal_still_fails(node_env):
    script = SCRIPT.replace("signal.getsignal(signal.SIGINT)(signal.SIGINT, None)", "raise KeyboardInterrupt").replace(
        "except KeyboardInterrupt:\n                pass", "except KeyboardInterrupt:\n                pass"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, env=node_env)
    assert result.returncode != 0 and "RuntimeError" in result.stderr


# A node with nothing to wake its executor once it spins: no timer left, no subscription. The cleanup reports
# whether the context was still up, i.e. whether the shutdown happened in order in the main thread, not under it.
QUIET = textwrap.dedent(
    """
    import sys
    from rclpy.node import Node
    from bhr_driver.node_utils import run_node

    class Quiet(Node):
        def __init__(self):
            super().__init__("quiet")
            self.timer = self.create_timer(0.01, self.once)

        def once(self):
            self.timer.cancel()  # from now on nothing wakes the executor
            print("ready", flush=True)

    run_node(Quiet, cleanup=lambda node: print(f"cleanup, context ok: {node.context.ok()}", flush=True))
    """
)

# A timer callback that never returns: the first signal cannot end the spin loop, the second interrupts it.
STUCK = textwrap.dedent(
    """
    import time
    from rclpy.node import Node
    from bhr_driver.node_utils import run_node

    class Stuck(Node):
        def __init__(self):
            super().__init__("stuck")
            self.create_timer(0.01, self.tick)

        def tick(self):
            print("stuck", flush=True)
            while True:
                time.sleep(0.01)

    run_node(Stuck, cleanup=lambda node: print("cleaned up", flush=True))
    """
)


# A node that takes long to build (a learner loading its models, say): a signal then interrupts the start-up.
SLOW_START = textwrap.dedent(
    """
    import time
    from rclpy.node import Node
    from bhr_driver.node_utils import run_node

    class Slow(Node):
        def __init__(self):
            super().__init__("slow")
            print("building", flush=True)
            time.sleep(600)

    run_node(Slow)
    """
)


def _start(script: str, ready: str, env: dict[str, str]) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    assert proc.stdout is not None
    line = proc.stdout.readline().decode()
    assert line.strip() == ready, line + proc.stderr.read().decode()
    return proc


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_ends_an_idle_node_in_order_in_the_main_thread(sig, node_env):
    proc = _start(QUIET, "ready", node_env)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err.decode()
    assert "cleanup, context ok: True" in out.decode(), out.decode() + err.decode()


def test_a_second_signal_interrupts_a_callback_that_does_not_return(node_env):
    proc = _start(STUCK, "stuck", node_env)
    proc.send_signal(signal.SIGINT)
    with pytest.raises(subprocess.TimeoutExpired):
        proc.wait(timeout=1.0)  # the first signal waits for the callback, which never returns
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err.decode()
    assert "cleaned up" in out.decode() and "Traceback" not in err.decode()


def test_a_signal_interrupts_a_node_that_is_still_being_built(node_env):
    proc = _start(SLOW_START, "building", node_env)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)  # not the constructor's 600 s
    assert proc.returncode == 0, err.decode()
    assert "Traceback" not in err.decode()
