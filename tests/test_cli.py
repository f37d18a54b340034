"""The `bhr` command: option checks of the demo (tests/test_demo.py runs it), and the bus scan."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

BHR = str(Path(sys.executable).parent / "bhr")


def test_demo_options_are_checked_before_anything_starts(tmp_path):
    missing = subprocess.run(
        [BHR, "demo", "--bvh", str(tmp_path / "nope.bvh"), "--out", str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert missing.returncode == 2 and "nope.bvh: no such BVH file" in missing.stderr
    stage = subprocess.run([BHR, "demo", "--stage", "4"], capture_output=True, text=True, timeout=60)
    assert stage.returncode == 2 and "expected 1, 2 or 3" in stage.stderr
    assert not (tmp_path / "run").exists()


def test_ping_scans_the_simulated_bus():
    result = subprocess.run([BHR, "ping", "--port", "sim", "--last", "10"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "6 servo(s) found" in result.stdout
    assert "id   1: model 12" in result.stdout


def test_ping_names_a_missing_port(tmp_path):
    result = subprocess.run(
        [BHR, "ping", "--port", str(tmp_path / "ttyUSB7")], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 1
    assert "ttyUSB7" in result.stderr and "Traceback" not in result.stderr
