"""The `bhr` command end to end: the demo on the simulated robot, and the bus scan."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bhr_ws.graph import DomainLease, ros_environment

pytestmark = pytest.mark.integration

BHR = str(Path(sys.executable).parent / "bhr")


def test_quick_demo_writes_its_run_folder(tmp_path):
    lease = DomainLease()
    try:
        env = ros_environment(lease.domain_id, tmp_path / "log")
        result = subprocess.run(
            [BHR, "demo", "--quick", "--out", str(tmp_path / "run")],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        lease.release()
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads((tmp_path / "run" / "bringup.json").read_text())
    assert summary["joint_states_rate_hz"] >= 45.0
    assert summary["median_tracking_error_rad"] < 0.02
    assert "done in" in result.stdout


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
