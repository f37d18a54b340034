"""The ``ax12_sim`` executable: serves a pty, writes its port file, answers a PING, exits cleanly."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial


def executable() -> str:
    candidate = Path(sys.executable).parent / "ax12_sim"
    if candidate.is_file():
        return str(candidate)
    found = shutil.which("ax12_sim")
    if not found:
        pytest.fail("the ax12_sim console script is not installed (pip install -e src/bhr_driver --no-deps)")
    return found


def ros_env(tmp_path: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_DOMAIN_ID", str(60 + os.getpid() % 30))
    env["ROS_LOG_DIR"] = str(tmp_path / "ros_log")
    return env


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(5)


def test_ax12_sim_serves_a_pty_and_exits_cleanly(tmp_path: Path) -> None:
    port_file = tmp_path / "port"
    proc = subprocess.Popen(
        [executable(), "--ros-args", "-p", f"port_file:={port_file}", "-p", "publish_clock:=false"],
        env=ros_env(tmp_path),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 15.0
        while not port_file.exists():
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "port file never appeared"
            time.sleep(0.05)
        path = port_file.read_text().strip()
        assert path.startswith("/dev/pts/")
        assert proc.stdout.readline().strip() == f"ax12_sim: serving 6 AX-12A servos on {path}"
        body = [1, 2, 1]
        with serial.Serial(path, 1_000_000, timeout=2.0) as port:
            port.write(bytes([0xFF, 0xFF, *body, (~sum(body)) & 0xFF]))
            assert port.read(6) == bytes.fromhex("FFFF010200FC")
        proc.send_signal(signal.SIGINT)
        assert proc.wait(5) == 0
        assert not port_file.exists()  # removed on shutdown so nobody opens a dead path
        assert "Traceback" not in proc.stderr.read()
    finally:
        stop(proc)


def test_ax12_sim_rejects_a_bad_parameter_naming_it(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [executable(), "--ros-args", "-p", "transport:=usb"],
        env=ros_env(tmp_path),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _, err = proc.communicate(timeout=15)
        assert proc.returncode != 0
        assert "transport" in err and "Traceback" not in err
    finally:
        stop(proc)
