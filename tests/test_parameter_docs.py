"""The README's live-parameter table says what the parameter dataclasses say (``live=True`` fields)."""

from __future__ import annotations

import re
from pathlib import Path

from bhr_driver.driver_node import DriverParams
from bhr_driver.params import param_specs
from bhr_driver.sim.ax12_sim_node import Ax12SimParams
from bhr_imitation.runner import ImitatorParams
from bhr_learning.bags.recording import RecorderParams
from bhr_learning.learner_node import LearnerParams
from bhr_learning.stage1.babbler_node import BabblerParams
from bhr_learning.stage2.explorer_params import ExplorerParams
from bhr_perception.camera import CameraParams
from bhr_perception.egomotion_node import EgomotionParams
from bhr_perception.marker_tracker_node import MarkerTrackerParams

README = Path(__file__).resolve().parents[1] / "README.md"
PARAMS = {
    "dynamixel_driver": DriverParams,
    "ax12_sim": Ax12SimParams,
    "camera": CameraParams,
    "egomotion": EgomotionParams,
    "marker_tracker": MarkerTrackerParams,
    "recorder": RecorderParams,
    "babbler": BabblerParams,
    "learner": LearnerParams,
    "explorer": ExplorerParams,
    "imitator": ImitatorParams,
}
# Declared by the node itself, outside its dataclass (a name made from another parameter).
EXTRA = {"marker_tracker": {"<colour>.hsv_ranges"}}


def readme_table() -> dict[str, str]:
    section = README.read_text().split("**Live parameters.**", 1)[1]
    rows = re.findall(r"^\| `([a-z0-9_]+)` \| (.+) \|$", section, flags=re.MULTILINE)
    return dict(rows)


def test_the_readme_lists_exactly_the_live_fields_of_every_node():
    table = readme_table()
    assert set(table) == set(PARAMS)
    for node, spec in PARAMS.items():
        specs = param_specs(spec)
        names = {s.name for s in specs}
        live = {s.name for s in specs if s.info.live}
        cell = table[node]
        if cell == "none":
            assert not live, f"{node}: README says none, the dataclass has {sorted(live)}"
        elif cell.startswith("all"):
            assert live == names, f"{node}: README says all, read-only: {sorted(names - live)}"
        else:
            listed = set(re.findall(r"`([^`]+)`", cell))
            assert listed == live | EXTRA.get(node, set()), f"{node}: README {sorted(listed)}, dataclass {sorted(live)}"
