"""Stage 2, improving limb affordances through self-exploration: learned limits, limit points and PONNET.

Modules, in the order data flows: :mod:`.poses` and :mod:`.stops` (pose sequences, stop detection),
:mod:`.limits` (``limits.yaml``), :mod:`.exploration` (the clock-injected run) and :mod:`.explorer_node` (its
ROS edge); :mod:`.limit_points` (``limit_points.yaml``); :mod:`.ponnet`, :mod:`.ponnet_training`,
:mod:`.ponnet_files`, :mod:`.ponnet_plots` (the network, its training, its files, its figures); :mod:`.learn`
(learning from the bag, ``stage2_summary.json``). Importing this package does not import torch (only the
``ponnet*`` modules do).

Design: docs/design.md, "Stage 2: exploration, learned limits, PONNET".
"""

from bhr_learning.stage2.learn import (
    Stage2Error,
    Stage2Summary,
    error_stats,
    learn_stage2,
    read_stage2_summary,
    read_validation,
    reprojection_errors,
)
from bhr_learning.stage2.limit_points import LIMIT_POINT_NAMES, read_limit_points, write_limit_points
from bhr_learning.stage2.limits import LearnedLimits, LimitsError, read_limits, write_limits

__all__ = [
    "LIMIT_POINT_NAMES",
    "LearnedLimits",
    "LimitsError",
    "Stage2Error",
    "Stage2Summary",
    "error_stats",
    "learn_stage2",
    "read_limit_points",
    "read_limits",
    "read_stage2_summary",
    "read_validation",
    "reprojection_errors",
    "write_limit_points",
    "write_limits",
]
