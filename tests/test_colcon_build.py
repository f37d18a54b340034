"""colcon (from PyPI, in the project venv) builds every package into the `ros2 run` layout."""

from __future__ import annotations

import os
import subprocess
import sys
from importlib.metadata import distribution
from pathlib import Path

import pytest

from bhr_ws.graph import DomainLease, ros_environment

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ["bhr_driver", "bhr_perception", "bhr_learning", "bhr_imitation"]


def console_scripts(package: str) -> list[str]:
    return [ep.name for ep in distribution(package).entry_points if ep.group == "console_scripts"]


@pytest.fixture(scope="module")
def install_base(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("colcon")
    colcon = Path(sys.executable).parent / "colcon"
    env = dict(os.environ, COLCON_LOG_PATH=str(base / "log"))
    result = subprocess.run(
        [
            str(colcon),
            "build",
            "--base-paths",
            str(REPO / "src"),
            "--build-base",
            str(base / "build"),
            "--install-base",
            str(base / "install"),
        ],
        cwd=base,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, f"colcon build failed:\n{result.stdout[-4000:]}\n{result.stderr[-4000:]}"
    return base / "install"


@pytest.mark.parametrize("package", PACKAGES)
def test_package_is_in_the_ament_index(install_base: Path, package: str) -> None:
    assert (install_base / package / "share" / "ament_index" / "resource_index" / "packages" / package).is_file()
    assert (install_base / package / "share" / package / "package.xml").is_file()


@pytest.mark.parametrize("package", PACKAGES)
def test_every_executable_is_in_lib_pkg(install_base: Path, package: str) -> None:
    for exe in console_scripts(package):
        path = install_base / package / "lib" / package / exe
        assert path.is_file() and os.access(path, os.X_OK), f"{path} missing (ros2 run {package} {exe})"


def test_installed_driver_runs_and_finds_its_config(install_base: Path, tmp_path: Path) -> None:
    """The installed executable imports from the install space and reports a bad parameter clearly."""
    site = next((install_base / "bhr_driver" / "lib").glob("python3*/site-packages"))
    assert (install_base / "bhr_driver" / "share" / "bhr_driver" / "config" / "robot.yaml").is_file()
    lease = DomainLease()
    try:
        env = ros_environment(lease.domain_id, tmp_path)
        env.update(PYTHONPATH=str(site), AMENT_PREFIX_PATH=str(install_base / "bhr_driver"))
        exe = install_base / "bhr_driver" / "lib" / "bhr_driver" / "dynamixel_driver"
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
