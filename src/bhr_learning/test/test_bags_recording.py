"""The recorder's ROS-free bookkeeping: its parameters against config/recorder.yaml, the output check, the end lines."""

from __future__ import annotations

import os
from datetime import datetime
from pathlib import Path

import pytest
import yaml

from bhr_driver.params import param_specs
from bhr_driver.robot_model import find_config
from bhr_learning.bags import BagSummary
from bhr_learning.bags.recording import RecorderParams, closing_lines, default_output, output_problem


def test_parameter_defaults_are_the_config_file():
    config = yaml.safe_load(find_config("recorder.yaml").read_text())["recorder"]["ros__parameters"]
    assert {s.name: s.default for s in param_specs(RecorderParams)} == config


def test_bag_settings_convert_units():
    params = RecorderParams(chunk_size_kb=4, split_size_mb=1.5, split_duration_s=2.0, queue_size_mb=3)
    settings = params.bag_settings()
    assert settings["chunk_size"] == 4096
    assert settings["split_size"] == 1_500_000 and settings["split_duration_ns"] == 2_000_000_000
    assert params.queue_bytes == 3 * 1024 * 1024
    assert RecorderParams().topic_names == [] and RecorderParams(topics=["a", ""]).topic_names == ["a"]


def test_default_output_follows_the_run_folder(monkeypatch, tmp_path):
    when = datetime(2026, 1, 2, 3, 4, 5)
    monkeypatch.setenv("BHR_RUN_DIR", str(tmp_path))
    assert default_output(when) == tmp_path / "bags" / "recording_20260102-030405"
    monkeypatch.delenv("BHR_RUN_DIR")
    assert default_output(when) == Path.cwd() / "rosbag2_2026_01_02-03_04_05"


def test_output_problem_names_what_is_wrong(tmp_path):
    assert output_problem(tmp_path / "new" / "bag") is None
    (tmp_path / "empty").mkdir()
    assert output_problem(tmp_path / "empty") is None
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    assert "exists already and is not an empty directory" in output_problem(tmp_path / "full")
    (tmp_path / "file").write_text("")
    assert "is not a writable directory" in output_problem(tmp_path / "file" / "bag")
    if os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        try:
            assert "is not a writable directory" in output_problem(locked / "bag")
        finally:
            locked.chmod(0o700)


@pytest.mark.parametrize("before_clock", [0, 3])
def test_closing_lines(before_clock):
    summary = BagSummary(Path("/b"), ["b_0.mcap"], {"/joint_states": 10, "/image": 4}, 0, 1)
    lines = closing_lines(summary, {"/image": 2}, before_clock)
    assert lines[0].startswith("bag /b closed: 14 messages in 1 file(s), 2 dropped (writer queue full)")
    assert lines[0].endswith(", 3 received with no /clock after them") == bool(before_clock)
    assert lines[1:] == ["  /image: 4 messages (dropped 2)", "  /joint_states: 10 messages"]
