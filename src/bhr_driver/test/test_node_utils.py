"""run_node's shutdown path: a signal that surfaces as a RuntimeError inside rclpy is still a clean exit."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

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


def test_a_signal_that_surfaces_as_runtime_error_is_a_clean_exit():
    env_script = [sys.executable, "-c", SCRIPT]
    result = subprocess.run(env_script, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "cleaned up" in result.stdout and "Traceback" not in result.stderr


def test_a_runtime_error_without_a_signal_still_fails():
    script = SCRIPT.replace("signal.getsignal(signal.SIGINT)(signal.SIGINT, None)", "raise KeyboardInterrupt").replace(
        "except KeyboardInterrupt:\n                pass", "except KeyboardInterrupt:\n                pass"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert result.returncode != 0 and "RuntimeError" in result.stderr
