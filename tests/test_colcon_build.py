"""colcon (from PyPI, in the project venv) builds every package into the `ros2 run` layout."""

from __future__ import annotations

import os
import subprocess
from importlib.metadata import distribution
from pathlib import Path

import pytest

from bhr_ws.graph import DomainLease, ros_environment

PACKAGES = ["bhr_driver", "bhr_perception", "bhr_learning", "bhr_imitation"]


def console_scripts(package: str) -> list[str]:
    return [ep.name for ep in distribution(package).entry_points if ep.group == "console_scripts"]


@pytest.mark.parametrize("package", PACKAGES)
def test_package_is_in_the_ament_index(colcon_install: Path, package: str) -> None:
    assert (colcon_install / package / "share" / "ament_index" / "resource_index" / "packages" / package).is_file()
    assert (colcon_install / package / "share" / package / "package.xml").is_file()


@pytest.mark.parametrize("package", PACKAGES)
def test_every_executable_is_in_lib_pkg(colcon_install: Path, package: str) -> None:
    for exe in console_scripts(package):
        path = colcon_install / package / "lib" / package / exe
        assert path.is_file() and os.access(path, os.X_OK), f"{path} missing (ros2 run {package} {exe})"


def test_installed_driver_runs_and_finds_its_config(colcon_install: Path, tmp_path: Path) -> None:
    """The installed executable imports from the install space and reports a bad parameter clearly."""
    site = next((colcon_install / "bhr_driver" / "lib").glob("python3*/site-packages"))
    assert (colcon_install / "bhr_driver" / "share" / "bhr_driver" / "config" / "robot.yaml").is_file()
    lease = DomainLease()
    try:
        env = ros_environment(lease.domain_id, tmp_path)
        env.update(PYTHONPATH=str(site), AMENT_PREFIX_PATH=str(colcon_install / "bhr_driver"))
        exe = colcon_install / "bhr_driver" / "lib" / "bhr_driver" / "dynamixel_driver"
        result = subprocess.run(
            [str(exe), "--ros-args", "-p", f"robot_description:={tmp_path / 'missing.yaml'}"],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        lease.release()
    assert result.returncode == 1
    assert "robot_description" in result.stderr and "missing.yaml" in result.stderr
