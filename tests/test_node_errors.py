"""A node started with a bad command line or parameter ends in one clear line on stderr, never a traceback.

Each case starts the real executable in its own leased ROS domain (the ``ros_graph`` fixture) and waits for it
to exit: a malformed ``--ros-args`` is refused before the node exists, an empty list or an empty port is
refused when the parameter is declared, and nothing is created on disk.
"""

from __future__ import annotations

import re

import pytest

from bhr_ws.testing import needs_executables

pytestmark = [pytest.mark.integration, needs_executables("recorder", "dynamixel_driver", "camera")]


def our_lines(stderr: str) -> list[str]:
    """The node's own stderr lines (rcl logs its own '[ERROR] [rcl]' line for arguments it cannot parse)."""
    return [
        line for line in stderr.splitlines() if line.strip() and not re.match(r"\[ERROR\] \[[\d.]+\] \[rcl\]:", line)
    ]


@pytest.mark.parametrize(
    ("executable", "ros_args", "code", "words"),
    [
        ("recorder", ["-p", "name:="], 2, "recorder: bad ROS arguments: Couldn't parse parameter override rule"),
        ("camera", ["-p", ":=3"], 2, "camera: bad ROS arguments:"),
        ("recorder", ["-p", "topics:=[]"], 1, "recorder: parameter topics: no value given"),
        ("dynamixel_driver", ["-p", "port:=''"], 1, "dynamixel_driver: parameter port: empty; expected a serial"),
    ],
)
def test_bad_ros_arguments_and_empty_values_are_one_line(ros_graph, tmp_path, executable, ros_args, code, words):
    out = tmp_path / "bag"
    node = ros_graph.start(
        executable, ros_args=[*ros_args, "-p", f"output:={out}"] if executable == "recorder" else ros_args
    )
    assert node.popen.wait(timeout=60) == code, node.stderr()
    lines = our_lines(node.stderr())
    assert len(lines) == 1 and lines[0].startswith(words), node.stderr()
    assert not out.exists()
