"""Stage 2 learned joint limits, ROS-free, and ``limits.yaml``, their one typed reader/writer.

Per joint the learned ``[min, max]`` (rad and deg), which side was found by a stop and which is still the
software limit, the evidence of each stop and the narrower range later exploration keeps inside
(``explore_min/max``: a margin inside a found stop).

Design: docs/design.md, "Stage 2: exploration, learned limits, PONNET".
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bhr_learning.stage2.stops import StopEvidence

__all__ = ["LIMITS_VERSION", "JointLimit", "LearnedLimits", "LimitsError", "load_yaml", "read_limits", "write_limits"]

#: Version of the ``limits.yaml`` layout (``limits.version``).
LIMITS_VERSION = 1

SIDES = ("min", "max")
SOURCES = ("software", "stop")


class LimitsError(ValueError):
    """A limits or limit-points file, or a set of limits, is malformed; the message names the key."""


@dataclass
class JointLimit:
    """One joint's limits: software limits, learned sides and their evidence.

    Attributes
    ----------
    name : str
    software : (float, float)
        The robot description's software limits (rad).
    min, max : float
        Learned limits (rad): a found stop, or the software limit while none was found.
    min_evidence, max_evidence : StopEvidence or None
        The stop that set the side (None: the side is the software limit).
    margin : float
        How far inside a found stop later exploration stays (rad).
    """

    name: str
    software: tuple[float, float]
    min: float
    max: float
    min_evidence: StopEvidence | None = None
    max_evidence: StopEvidence | None = None
    margin: float = 0.07

    def source(self, side: str) -> str:
        """``"stop"`` when ``side`` (``"min"``/``"max"``) was found by a stop, else ``"software"``."""
        return "stop" if getattr(self, f"{side}_evidence") is not None else "software"

    @property
    def explore_min(self) -> float:
        """Lower bound for later exploration: ``margin`` inside a found stop, else the software limit."""
        return self.min + self.margin if self.min_evidence is not None else self.min

    @property
    def explore_max(self) -> float:
        """Upper bound for later exploration."""
        return self.max - self.margin if self.max_evidence is not None else self.max


@dataclass
class LearnedLimits:
    """The joint limits as known so far, in joint order (what ``limits.yaml`` holds)."""

    joints: list[JointLimit]
    load_threshold: float = 0.8
    robot: str = ""

    @classmethod
    def from_software(
        cls,
        names: Sequence[str],
        lower: Sequence[float],
        upper: Sequence[float],
        *,
        margin: float = 0.07,
        load_threshold: float = 0.8,
        robot: str = "",
    ) -> LearnedLimits:
        """Start from the software limits (nothing learned yet)."""
        if not (len(names) == len(lower) == len(upper)) or not names:
            raise LimitsError(f"need one lower and one upper limit per joint, got {len(names)} names")
        joints = []
        for n, lo, hi in zip(names, lower, upper, strict=True):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise LimitsError(f"joint {n}: need finite software limits min < max, got {lo}, {hi}")
            if not 0 <= margin < (hi - lo) / 2:
                raise LimitsError(f"joint {n}: margin {margin} must be >= 0 and less than half the range")
            joints.append(JointLimit(str(n), (float(lo), float(hi)), float(lo), float(hi), margin=float(margin)))
        return cls(joints, float(load_threshold), robot)

    @classmethod
    def for_robot(cls, robot: Any, *, margin: float = 0.07, load_threshold: float = 0.8) -> LearnedLimits:
        """:meth:`from_software` with a :class:`bhr_driver.robot_model.RobotDescription`'s joints and name."""
        lower, upper = [j.min for j in robot.joints], [j.max for j in robot.joints]
        return cls.from_software(
            robot.joint_names, lower, upper, margin=margin, load_threshold=load_threshold, robot=robot.name
        )

    def describe(self) -> str:
        """One line per joint, ``name [min source, max source]`` in degrees, joined by ``; ``."""
        return "; ".join(
            f"{j.name} [{math.degrees(j.min):.1f} {j.source('min')}, {math.degrees(j.max):.1f} {j.source('max')}]"
            for j in self.joints
        )

    @property
    def names(self) -> list[str]:
        return [j.name for j in self.joints]

    def joint(self, name: str) -> JointLimit:
        for j in self.joints:
            if j.name == name:
                return j
        raise KeyError(f"no joint {name!r} in the limits; joints: {', '.join(self.names)}")

    def explore_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` arrays that exploration keeps inside."""
        return (np.array([j.explore_min for j in self.joints]), np.array([j.explore_max for j in self.joints]))

    def explore_bounds_of(self, index: int) -> tuple[float, float]:
        """``(lower, upper)`` exploration bounds of the joint at ``index``."""
        joint = self.joints[index]
        return joint.explore_min, joint.explore_max

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(min, max)`` arrays of the learned limits."""
        return np.array([j.min for j in self.joints]), np.array([j.max for j in self.joints])

    def record_stop(self, name: str, side: str, evidence: StopEvidence) -> bool:
        """Take a stop as the ``side`` limit of joint ``name``; returns False if it changes nothing.

        A stop found again further out than the known one is ignored (the inner one stays); a stop outside the
        software limits cannot be reached and is refused; a stop that would leave no range to explore (the
        explore range between the two sides empty) is refused with :class:`LimitsError`.
        """
        if side not in SIDES:
            raise ValueError(f"unknown side {side!r}; expected min or max")
        j = self.joint(name)
        angle = float(evidence.angle)
        lo, hi = j.software
        if not lo - 1e-9 <= angle <= hi + 1e-9:
            return False
        if side == "min":
            if j.min_evidence is not None and angle <= j.min:
                return False
            if angle + j.margin >= j.explore_max:
                raise LimitsError(f"joint {name}: a lower stop at {angle:.3f} rad leaves nothing to explore")
            j.min, j.min_evidence = angle, evidence
        else:
            if j.max_evidence is not None and angle >= j.max:
                return False
            if angle - j.margin <= j.explore_min:
                raise LimitsError(f"joint {name}: an upper stop at {angle:.3f} rad leaves nothing to explore")
            j.max, j.max_evidence = angle, evidence
        return True

    def adopt(self, earlier: LearnedLimits, source: str = "the earlier limits") -> None:
        """Take the stops an earlier run learned (``source`` names it in errors); order and software limits stay.

        Raises
        ------
        LimitsError
            ``earlier`` lacks one of these joints, or one of its stops leaves nothing to explore here.
        """
        missing = [n for n in self.names if n not in earlier.names]
        if missing:
            raise LimitsError(f"{source} has no limits for {missing}")
        for joint in self.joints:
            old = earlier.joint(joint.name)
            for side, evidence in (("min", old.min_evidence), ("max", old.max_evidence)):
                if evidence is not None:
                    try:
                        self.record_stop(joint.name, side, evidence)
                    except LimitsError as exc:
                        raise LimitsError(f"{source}: {exc}") from exc

    # -- YAML ---------------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        joints: dict[str, Any] = {}
        for j in self.joints:
            joints[j.name] = {
                "min_rad": round(j.min, 6),
                "max_rad": round(j.max, 6),
                "min_deg": round(math.degrees(j.min), 3),
                "max_deg": round(math.degrees(j.max), 3),
                "min_source": j.source("min"),
                "max_source": j.source("max"),
                "explore_min_rad": round(j.explore_min, 6),
                "explore_max_rad": round(j.explore_max, 6),
                "software_rad": [round(j.software[0], 6), round(j.software[1], 6)],
                "margin_rad": round(j.margin, 6),
                "min_evidence": j.min_evidence.as_dict() if j.min_evidence else None,
                "max_evidence": j.max_evidence.as_dict() if j.max_evidence else None,
            }
        return {
            "limits": {
                "version": LIMITS_VERSION,
                "robot": self.robot,
                "load_threshold": self.load_threshold,
                "joints": joints,
            }
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<dict>") -> LearnedLimits:
        """Parse what :meth:`to_dict` wrote.

        Raises
        ------
        LimitsError
            Naming the file and the key that is missing or malformed.
        """
        where = f"{source}: "
        top = data.get("limits") if isinstance(data, Mapping) else None
        if not isinstance(top, Mapping) or not isinstance(top.get("joints"), Mapping) or not top["joints"]:
            raise LimitsError(f"{where}expected a mapping 'limits' with a non-empty mapping 'joints'")
        version = top.get("version", LIMITS_VERSION)
        if version != LIMITS_VERSION:
            raise LimitsError(
                f"{where}limits.version {version!r} is not supported (this reader reads {LIMITS_VERSION})"
            )

        def number(value: Any, key: str) -> float:
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise LimitsError(f"{where}{key}: expected a finite number, got {value!r}")
            return float(value)

        def evidence(raw: Any, key: str) -> StopEvidence | None:
            if raw is None:
                return None
            if not isinstance(raw, Mapping):
                raise LimitsError(f"{where}{key}: expected a mapping or null, got {raw!r}")
            try:
                return StopEvidence(
                    *(number(raw[k], f"{key}.{k}") for k in ("angle_rad", "effort", "time_s", "push_s"))
                )
            except KeyError as exc:
                raise LimitsError(f"{where}missing key {key}.{exc.args[0]}") from None

        joints = []
        for name, raw in top["joints"].items():
            key = f"limits.joints.{name}"
            if not isinstance(raw, Mapping):
                raise LimitsError(f"{where}{key}: expected a mapping")
            try:
                software = raw["software_rad"]
                if not isinstance(software, list | tuple) or len(software) != 2:
                    raise LimitsError(f"{where}{key}.software_rad: expected [min, max], got {software!r}")
                joint = JointLimit(
                    str(name),
                    (number(software[0], f"{key}.software_rad[0]"), number(software[1], f"{key}.software_rad[1]")),
                    number(raw["min_rad"], f"{key}.min_rad"),
                    number(raw["max_rad"], f"{key}.max_rad"),
                    evidence(raw["min_evidence"], f"{key}.min_evidence"),
                    evidence(raw["max_evidence"], f"{key}.max_evidence"),
                    number(raw["margin_rad"], f"{key}.margin_rad"),
                )
            except KeyError as exc:
                raise LimitsError(f"{where}missing key {key}.{exc.args[0]}") from None
            if not joint.min < joint.max:
                raise LimitsError(f"{where}{key}: min_rad {joint.min} is not below max_rad {joint.max}")
            joints.append(joint)
        return cls(joints, number(top.get("load_threshold", 0.8), "limits.load_threshold"), str(top.get("robot", "")))


def write_limits(limits: LearnedLimits, path: str | Path) -> Path:
    """Write ``limits.yaml`` (human-readable; see :class:`LearnedLimits`); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (
        "# Learned joint limits (BHR stage 2): per joint [min, max] in rad and deg. *_source: 'stop' = found by\n"
        "# the servo load at a mechanical stop (evidence: angle, load fraction, time in s of the node clock,\n"
        "# how long it was pushed), 'software' = no stop found inside the software limit. explore_*: the range\n"
        "# later exploration keeps inside (margin_rad inside a found stop).\n"
    )
    path.write_text(header + yaml.safe_dump(limits.to_dict(), sort_keys=False), encoding="utf-8")
    return path


def read_limits(path: str | Path) -> LearnedLimits:
    """Read a ``limits.yaml`` written by :func:`write_limits`.

    Raises
    ------
    LimitsError
        The file is missing, not YAML, or malformed (naming the key).
    """
    return LearnedLimits.from_dict(load_yaml(path, "the limits file"), str(path))


def load_yaml(path: str | Path, what: str) -> Any:
    """The YAML document in ``path``; a missing or unreadable file, or bad YAML, is a LimitsError naming ``what``."""
    path = Path(path)
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise LimitsError(f"{path}: cannot read {what} ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise LimitsError(f"{path}: not valid YAML ({exc})") from None
