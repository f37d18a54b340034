"""The ``explorer`` node's parameters (config/explorer.yaml), ROS-free: one frozen dataclass.

Declared by :func:`bhr_driver.node_utils.declare_parameters` in :mod:`bhr_learning.stage2.explorer_node`;
:meth:`ExplorerParams.exploration_config` turns them into the run's :class:`ExplorationConfig`.

Design: docs/design.md, "Stage 2: exploration, learned limits, PONNET".
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from bhr_driver.params import param
from bhr_learning.stage2.exploration import ExplorationConfig
from bhr_learning.stage2.poses import INTERPOLATIONS

__all__ = ["ExplorerParams"]


@dataclass(frozen=True)
class ExplorerParams:
    """The explorer's parameters (config/explorer.yaml); the names of the run's settings are
    :class:`ExplorationConfig`'s and :class:`~bhr_learning.stage2.stops.DetectorConfig`'s fields."""

    out: str = param("", "Run folder for limits.yaml; '' = $BHR_RUN_DIR, else the current directory")
    limits_in: str = param("", "limits.yaml of an earlier run to start from; '' = the software limits")
    robot_description: str = param("", "Robot description YAML (joints, software limits); '' = config/robot.yaml")
    poses: int = param(30, "Random target poses to visit", value_range=(1, 100_000))
    seed: int = param(0, "Seed of the pose sequence", value_range=(0, 2**31 - 1))
    control_period_s: float = param(0.05, "Period of the commands on joint_commands (s)", value_range=(0.005, 1.0))
    max_speed: float = param(
        1.5, "Peak planned joint speed (rad/s; the AX-12A's no-load speed is 6.18)", value_range=(0.05, 6.0)
    )
    min_segment_s: float = param(0.5, "Shortest move between two poses (s)", value_range=(0.05, 60.0))
    dwell_s: float = param(0.0, "Rest at each pose (s)", value_range=(0.0, 60.0))
    interpolation: str = param("minimum_jerk", "Pose-to-pose profile", choices=tuple(INTERPOLATIONS))
    probe_limits: bool = param(True, "The first 2 x joints poses each take one joint to one side of its limits")
    load_threshold: float = param(0.8, "|effort| (load fraction) that counts as pushing hard", value_range=(0.05, 1.0))
    debounce_s: float = param(
        0.06, "How long a push must last to be taken as a stop (s); below max_push_s", value_range=(0.005, 2.0)
    )
    max_push_s: float = param(
        0.2,
        "Longest time any joint may push at load_threshold before it backs off (s); keep it below the "
        "servo's overload trip (0.3 s in the simulation)",
        value_range=(0.01, 5.0),
    )
    follow_tolerance: float = param(
        0.035, "The command must lie this far (rad) beyond the joint for a stop", value_range=(0.001, 0.5)
    )
    still_tolerance: float = param(
        0.0175, "A joint at a stop stays within this distance (rad) while pushed", value_range=(0.001, 0.5)
    )
    backoff_margin: float = param(
        0.07, "Back-off distance inside a found stop; later exploration keeps it (rad)", value_range=(0.005, 0.5)
    )
    settle_s: float = param(0.5, "Wait after the last pose before finishing (s)", value_range=(0.0, 60.0))
    stay_up: bool = param(False, "Stay up after the run (holding the last pose) instead of exiting")
    start_timeout_s: float = param(
        30.0, "Wall seconds to wait for joint_states with every joint before giving up", value_range=(1.0, 3600.0)
    )

    def exploration_config(self) -> ExplorationConfig:
        """The run's settings; a ValueError names the parameters that do not fit together."""
        return ExplorationConfig.from_flat(dataclasses.asdict(self))
