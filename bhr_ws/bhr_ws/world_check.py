"""Stage 2's check through the world: PONNET's inverse drives the running robot, the camera says where the hands went.

Held-out marker features (the rows ``learn_stage2`` kept for validation, never trained on) whose two markers lie
wholly inside the camera image go through PONNET's inverse to joint angles (clamped to the learned limits), the
robot is sent there, and the marker tracker's centroids of the second frame after the joints settle are compared
with the targets. A marker cut by the image border is seen as its visible part (bhr_perception.markers), so such
rows would measure the border, not PONNET. The offline replay (:func:`replay_check`) renders each pose as reached
and starts the tracker afresh on it: a pessimistic stand-in for the node graph. :class:`WorldCheck` is the
check's file, ``stage2_check.json`` (its one reader and writer). See docs/design.md, "Stage 2" and
docs/findings.md for what the replay measured.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bhr_ws.graph import GraphError

#: What ``bhr demo`` and the stage 2 integration test accept (see tests/test_stage2_pipeline.py for how it was
#: measured): median and 95th percentile of the re-projection error in px.
REPROJECTION_BOUND_PX = {"median": 15.0, "p95": 80.0}
CHECK_FILE = "stage2_check.json"
#: Version 1 added the ``version`` field; files without it (version 0) have the same layout.
CHECK_FILE_VERSION = 1


class CheckFileError(ValueError):
    """``stage2_check.json`` lacks a key or holds something else than the check writes (the message says which)."""


@dataclass(frozen=True)
class TargetPool:
    """Where the check's targets were drawn from: the held-out rows, and those wholly in the camera image."""

    held_out: int
    whole_in_view: int
    image_size: tuple[int, int]


@dataclass(frozen=True)
class WorldCheck:
    """``stage2_check.json``: the figures of one check of PONNET's inverse through the world.

    Each ``*_px`` statistic is :func:`bhr_learning.stage2.error_stats` (``n``, ``missing``, ``median``, ``p95``,
    ``mean``, ``max``) over the hand positions: ``reprojection_px`` where the camera saw the hands against the
    targets, ``cycle_error_px`` through the forward model (same targets), ``target_spread_px`` the targets'
    distance from the image centre (what a model ignoring its input would score).
    """

    targets: int
    target_pool: TargetPool
    reprojection_px: dict[str, float]
    cycle_error_px: dict[str, float]
    target_spread_px: dict[str, float]
    #: What the re-projection median and 95th percentile must stay under (:data:`REPROJECTION_BOUND_PX`).
    bound: dict[str, float]
    within_bound: bool
    version: int = CHECK_FILE_VERSION

    def statistics(self) -> dict[str, dict[str, float]]:
        """Every statistic of the file by name, the re-projection error first."""
        return {
            "reprojection_px": self.reprojection_px,
            "cycle_error_px": self.cycle_error_px,
            "target_spread_px": self.target_spread_px,
        }

    def to_dict(self) -> dict[str, Any]:
        pool = self.target_pool
        return {
            "version": self.version,
            "targets": self.targets,
            "target_pool": {
                "held_out": pool.held_out,
                "whole_in_view": pool.whole_in_view,
                "image_size": list(pool.image_size),
            },
            **self.statistics(),
            "bound": self.bound,
            "within_bound": self.within_bound,
        }

    @classmethod
    def from_dict(cls, data: Any) -> WorldCheck:
        """The check in ``data`` (a parsed ``stage2_check.json``).

        Raises
        ------
        CheckFileError
            A key is missing or of the wrong kind (named).
        """
        if not isinstance(data, dict):
            raise CheckFileError(f"expected a JSON object, found {type(data).__name__}")
        mappings = ("target_pool", "reprojection_px", "cycle_error_px", "target_spread_px", "bound")
        wrong = [k for k in ("targets", *mappings, "within_bound") if k not in data]
        wrong += [f"{k} (not a mapping)" for k in mappings if k in data and not isinstance(data[k], dict)]
        if wrong:
            raise CheckFileError(f"missing or malformed {', '.join(wrong)}")
        version = data.get("version", 0)
        if not isinstance(version, int) or version > CHECK_FILE_VERSION:
            raise CheckFileError(f"version {version!r}: this code reads versions up to {CHECK_FILE_VERSION}")
        pool = data["target_pool"]
        try:
            width, height = pool["image_size"]
            target_pool = TargetPool(int(pool["held_out"]), int(pool["whole_in_view"]), (int(width), int(height)))
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckFileError(f"target_pool: expected held_out, whole_in_view, image_size [w, h] ({exc})") from None
        return cls(
            targets=int(data["targets"]),
            target_pool=target_pool,
            reprojection_px=data["reprojection_px"],
            cycle_error_px=data["cycle_error_px"],
            target_spread_px=data["target_spread_px"],
            bound=data["bound"],
            within_bound=bool(data["within_bound"]),
            version=version,
        )

    def write(self, path: Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def read(cls, path: Path) -> WorldCheck:
        """Read ``stage2_check.json``; raises OSError, or :class:`CheckFileError` (also for text that is not JSON)."""
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise CheckFileError(f"not valid JSON ({exc})") from None
        return cls.from_dict(data)


def stamp_s(msg: Any) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def observe_pose(
    probe_states, probe_markers, publisher, names: Sequence[str], command: np.ndarray, timeout: float = 20.0
) -> np.ndarray:
    """Send one pose, wait until the joints are there, return the markers of the second frame after that.

    Returns ``[x_red, y_red, s_red, x_green, y_green, s_green]`` with NaN for a marker the tracker lost.
    """
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import ImageMarker

    latest: dict[str, float] = {}
    settled_at: list[float] = []

    def reached(msg: JointState) -> bool:
        latest.update(zip(msg.name, msg.position, strict=True))
        ok = all(abs(latest.get(n, math.inf) - q) < 0.02 for n, q in zip(names, command, strict=True))
        if ok and not settled_at:
            settled_at.append(stamp_s(msg))
        return ok

    probe_states.clear()
    # A gentle move (1.5 rad/s), not a jump at the servo's full speed.
    publisher.publish(JointState(name=list(names), position=command.tolist(), velocity=[1.5] * len(names)))
    probe_states.wait(1, timeout=timeout, predicate=reached)
    t0 = settled_at[0]

    def frames() -> list[dict[str, Any]]:
        by_stamp: dict[float, dict[str, Any]] = {}
        for m in list(probe_markers.messages):
            if stamp_s(m) > t0:
                by_stamp.setdefault(stamp_s(m), {})[m.ns] = m
        return [f for _, f in sorted(by_stamp.items()) if {"red", "green"} <= set(f)]

    deadline = time.monotonic() + timeout
    while len(frames()) < 2:
        if time.monotonic() > deadline:
            raise GraphError(f"no two complete marker frames after the pose settled at {t0:.2f} s")
        time.sleep(0.02)
    frame = frames()[1]
    out: list[float] = []
    for colour in ("red", "green"):
        m = frame[colour]
        out += [m.position.x, m.position.y, m.scale] if m.action == ImageMarker.ADD else [math.nan] * 3
    return np.array(out)


def whole_in_view(features: np.ndarray, width: int, height: int) -> np.ndarray:
    """Which rows of ``[x_red, y_red, s_red, x_green, y_green, s_green]`` have both markers wholly in the image.

    A marker is the disc of diameter ``s`` around ``(x, y)`` (pixel centres, origin at the top-left pixel); it is
    wholly in a ``width`` x ``height`` image when that disc lies within ``[0, width - 1] x [0, height - 1]``. Rows
    with a NaN are not.
    """
    features = np.asarray(features, dtype=float)
    inside = np.ones(len(features), dtype=bool)
    for k in (0, 3):
        x, y, r = features[:, k], features[:, k + 1], features[:, k + 2] / 2.0
        with np.errstate(invalid="ignore"):
            inside &= (x - r >= 0) & (x + r <= width - 1) & (y - r >= 0) & (y + r <= height - 1)
    return inside


@dataclass(frozen=True)
class CheckPlan:
    """The targets of one check and the joint commands PONNET's inverse gives for them."""

    targets: np.ndarray  # (n, 6) marker features
    joints: np.ndarray  # (n, joints) clamped to the learned limits
    joint_names: list[str]
    held_out: int  # held-out rows in ponnet_validation.csv
    whole_in_view: int  # of which both markers lie wholly in the image
    image_size: tuple[int, int]
    forward: Any  # Ponnet
    inverse: Any  # Ponnet


def plan_check(
    run_dir: Path, *, targets: int, seed: int, image_size: tuple[int, int], border_targets: bool = False
) -> CheckPlan:
    """Draw ``targets`` held-out rows of ``run_dir`` (seeded) among those :func:`whole_in_view`; invert them.

    ``border_targets`` draws from every held-out row instead (markers cut by the border included), as the check
    did before; kept to compare the two.

    Raises
    ------
    GraphError
        A stage-2 file is missing (named), or no held-out row has both markers wholly in a ``image_size`` image.
    PonnetFileError, LimitsError, Stage2Error
        A stage-2 file is damaged.
    """
    from bhr_learning.stage2 import read_validation
    from bhr_learning.stage2.limits import read_limits
    from bhr_learning.stage2.ponnet import Ponnet

    needed = ("ponnet_forward.json", "ponnet_inverse.json", "ponnet_validation.csv", "limits.yaml")
    missing = [name for name in needed if not (run_dir / name).is_file()]
    if missing:
        raise GraphError(f"{run_dir}: missing stage-2 output {', '.join(missing)}; run stage 2 first")
    forward = Ponnet.load(run_dir / "ponnet_forward")
    inverse = Ponnet.load(run_dir / "ponnet_inverse")
    columns, rows = read_validation(run_dir / "ponnet_validation.csv")
    features = rows[:, [columns.index(f) for f in forward.output_names]]
    width, height = image_size
    inside = whole_in_view(features, width, height)
    pool = features if border_targets else features[inside]
    if not len(pool):
        raise GraphError(
            f"none of the {len(features)} held-out rows of {run_dir} has both markers wholly inside the "
            f"{width} x {height} image: no target to check PONNET's inverse with"
        )
    chosen = pool[np.random.default_rng(seed).permutation(len(pool))[:targets]]
    lower, upper = read_limits(run_dir / "limits.yaml").explore_bounds()
    joints = np.clip(inverse.predict(chosen), lower, upper)  # never command beyond the learned limits
    names = list(inverse.output_names)
    return CheckPlan(chosen, joints, names, len(features), int(inside.sum()), (width, height), forward, inverse)


def check_result(plan: CheckPlan, observed: np.ndarray) -> WorldCheck:
    """The check's figures (``stage2_check.json``) from the markers ``observed`` at each of ``plan``'s poses."""
    from bhr_learning.stage2 import error_stats, reprojection_errors
    from bhr_learning.stage2.ponnet import cycle_error

    width, height = plan.image_size
    centre = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    spread = np.hypot(*(plan.targets[:, [0, 1, 3, 4]].reshape(-1, 2) - centre).T)
    reprojection = error_stats(reprojection_errors(plan.targets, observed))
    return WorldCheck(
        targets=len(plan.targets),
        target_pool=TargetPool(plan.held_out, plan.whole_in_view, (width, height)),
        reprojection_px=reprojection,
        cycle_error_px=error_stats(cycle_error(plan.forward, plan.inverse, plan.targets)),
        target_spread_px=error_stats(spread),
        bound=dict(REPROJECTION_BOUND_PX),
        within_bound=within_bound(reprojection),
    )


def check_inverse(probe, run_dir: Path, *, targets: int, seed: int = 0, say=None) -> WorldCheck:
    """Drive the robot of ``probe``'s graph to ``targets`` held-out features of ``run_dir``; the errors.

    The targets come from :func:`plan_check`, for the size of one ``camera/image_raw`` frame.

    Returns
    -------
    WorldCheck
        What ``stage2_check.json`` holds.
    """
    from sensor_msgs.msg import Image, JointState
    from visualization_msgs.msg import ImageMarker

    frame = probe.wait_for_message("camera/image_raw", Image, timeout=30.0)
    plan = plan_check(run_dir, targets=targets, seed=seed, image_size=(int(frame.width), int(frame.height)))
    states = probe.subscribe("joint_states", JointState, 50)
    markers = probe.subscribe("markers", ImageMarker, 50)
    publisher = probe.publisher("joint_commands", JointState)
    observed = []
    for k, q in enumerate(plan.joints):
        observed.append(observe_pose(states, markers, publisher, plan.joint_names, q))
        if say is not None and (k + 1) % 5 == 0:
            say(f"checked {k + 1}/{len(plan.joints)} targets")
    return check_result(plan, np.stack(observed))


def replay_check(run_dir: Path, *, targets: int, seed: int = 0, border_targets: bool = False) -> WorldCheck:
    """:func:`check_inverse` offline: each pose rendered in the simulated sit world, markers by the real tracker.

    Each commanded pose counts as reached and the tracker starts afresh on it (two frames of the same image), so
    a marker half hidden is lost here where the running tracker, following the hand there, may keep it: a
    pessimistic stand-in for the node graph, for comparing run folders and settings in seconds.
    """
    from bhr_perception.markers import MarkerTracker
    from bhr_perception.render import SitRenderer

    renderer = SitRenderer()
    size = (renderer.width, renderer.height)
    plan = plan_check(run_dir, targets=targets, seed=seed, image_size=size, border_targets=border_targets)
    observed = []
    for q in plan.joints:
        image = renderer.render(dict(zip(plan.joint_names, q, strict=True))).image
        tracker = MarkerTracker()
        tracker.update(image)
        found = tracker.update(image)
        row: list[float] = []
        for colour in ("red", "green"):
            m = found.get(colour)
            row += [math.nan] * 3 if m is None else [m.x, m.y, m.size]
        observed.append(row)
    return check_result(plan, np.array(observed))


def within_bound(stats: Mapping[str, float]) -> bool:
    """The re-projection ``stats``' median and 95th percentile are inside :data:`REPROJECTION_BOUND_PX`."""
    return bool(stats["median"] < REPROJECTION_BOUND_PX["median"] and stats["p95"] < REPROJECTION_BOUND_PX["p95"])


def main(argv: list[str] | None = None) -> int:
    """``python -m bhr_ws.world_check RUN...``: :func:`replay_check` on run folders; 0, or 1 if one failed."""
    parser = argparse.ArgumentParser(
        prog="python -m bhr_ws.world_check",
        description="Stage 2's check of PONNET's inverse replayed offline on run folders (poses rendered in the "
        "simulated sit world, real marker tracker): re-projection error and hand positions lost.",
    )
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="run folders with stage-2 outputs")
    parser.add_argument("--targets", type=int, default=20, help="held-out targets per folder (the demo: 20, quick 10)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the target draw (the demo's --seed)")
    parser.add_argument(
        "--border-targets", action="store_true", help="draw from every held-out row, markers cut by the border too"
    )
    parser.add_argument("--json", type=Path, metavar="PATH", help="also write every result as JSON")
    args = parser.parse_args(argv)
    from bhr_learning.stage2 import Stage2Error
    from bhr_learning.stage2.limits import LimitsError
    from bhr_learning.stage2.ponnet_files import PonnetFileError

    results, failed = {}, 0
    for run in args.runs:
        try:
            check = replay_check(run, targets=args.targets, seed=args.seed, border_targets=args.border_targets)
        except (GraphError, PonnetFileError, Stage2Error, LimitsError, OSError) as exc:
            print(f"{run}: {exc}", file=sys.stderr)
            failed += 1
            continue
        results[str(run)] = check.to_dict()
        stats, pool = check.reprojection_px, check.target_pool
        print(
            f"{run}: median {stats['median']:.1f} px, 95th percentile {stats['p95']:.1f} px, "
            f"{stats['missing']} of {stats['n'] + stats['missing']} hand positions lost "
            f"({pool.whole_in_view} of {pool.held_out} held-out rows wholly in view)"
        )
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
