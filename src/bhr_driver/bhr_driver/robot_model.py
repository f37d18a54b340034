"""The robot model: the servo bus description, arm kinematics and head camera of the Bioloid humanoid.

Loaded from ``config/robot.yaml``. The driver uses the joint table (ids, offsets, directions, software
limits); the simulated camera and perception use the arm kinematics and the camera intrinsics. ROS-free.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

__all__ = [
    "Arm",
    "CameraModel",
    "JointSpec",
    "RobotDescription",
    "RobotDescriptionError",
    "find_config",
]


class RobotDescriptionError(ValueError):
    """A robot description file is missing, malformed or inconsistent."""


def find_config(name: str) -> Path:
    """Locate a file of the workspace's ``config/`` folder.

    Looked up, in order: the folder named by the ``BHR_CONFIG_DIR`` environment variable; the
    ``config/`` folder installed into the ``bhr_driver`` share directory (a colcon install found
    through the ament index); the ``config/`` folder of the source checkout (an editable install).

    Parameters
    ----------
    name : str
        File name inside ``config/``, e.g. ``"robot.yaml"``.

    Returns
    -------
    pathlib.Path
        The first existing candidate.

    Raises
    ------
    FileNotFoundError
        If no candidate exists; the message lists every place that was searched.
    """
    candidates: list[Path] = []
    env_dir = os.environ.get("BHR_CONFIG_DIR")
    if env_dir:
        candidates.append(Path(env_dir) / name)
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("bhr_driver")) / "config" / name)
    except (ImportError, LookupError, OSError, ValueError):
        # Not a colcon install (no AMENT_PREFIX_PATH, or bhr_driver not in the index).
        pass
    candidates.append(Path(__file__).resolve().parents[3] / "config" / name)
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    searched = ", ".join(str(c) for c in candidates)
    raise FileNotFoundError(f"config file {name!r} not found; searched {searched}")


@dataclass(frozen=True)
class JointSpec:
    """One joint of the servo bus.

    Attributes
    ----------
    name : str
        Joint name used on ``joint_states`` / ``joint_commands``.
    servo_id : int
        Dynamixel id (0..253).
    offset : float
        Joint angle in rad at the servo's centre tick (512).
    direction : int
        +1 if the joint angle grows with the servo's ticks, -1 for a mirrored mount.
    min, max : float
        Software limits in rad.
    """

    name: str
    servo_id: int
    offset: float
    direction: int
    min: float
    max: float


@dataclass(frozen=True)
class Arm:
    """One arm: shoulder position in the torso frame and its (pitch, roll, elbow) joint names."""

    side: str
    shoulder: tuple[float, float, float]
    joints: tuple[str, str, str]


@dataclass(frozen=True)
class CameraModel:
    """Pinhole model of the head camera.

    The camera frame is x right, y down, z forward (OpenCV convention). The camera sits at
    ``position`` in the torso frame (x forward, y left, z up), looking forward and tilted down
    by ``tilt_deg``.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    position: tuple[float, float, float]
    tilt_deg: float

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 intrinsic matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def torso_to_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """Rotation R and translation t with ``p_cam = R @ p_torso + t``."""
        # Axes of the untilted camera expressed in the torso frame: right = -y, down = -z, forward = x.
        base = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
        tilt = math.radians(self.tilt_deg)
        # Tilting down is a rotation about the camera's x (right) axis.
        c, s = math.cos(tilt), math.sin(tilt)
        rot_x = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
        rotation = rot_x @ base
        translation = -rotation @ np.asarray(self.position, dtype=float)
        return rotation, translation

    def project(self, points_torso: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project torso-frame points into the image.

        Parameters
        ----------
        points_torso : numpy.ndarray
            Shape (..., 3), metres.

        Returns
        -------
        pixels : numpy.ndarray
            Shape (..., 2), pixel coordinates (u right, v down).
        depth : numpy.ndarray
            Shape (...,), distance along the optical axis in metres (<= 0: behind the camera).
        """
        rotation, translation = self.torso_to_camera()
        p_cam = np.asarray(points_torso, dtype=float) @ rotation.T + translation
        depth = p_cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * p_cam[..., 0] / depth + self.cx
            v = self.fy * p_cam[..., 1] / depth + self.cy
        return np.stack([u, v], axis=-1), depth


def _rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@dataclass(frozen=True)
class RobotDescription:
    """The whole robot description (``config/robot.yaml``)."""

    name: str
    joints: tuple[JointSpec, ...]
    arms: dict[str, Arm]
    upper_arm_length: float
    forearm_length: float
    hand_marker_radius: float
    camera: CameraModel

    @classmethod
    def load(cls, path: str | os.PathLike[str] | None = None) -> RobotDescription:
        """Read a robot description file (default: the workspace's ``config/robot.yaml``).

        Raises
        ------
        RobotDescriptionError
            Naming the file and the key that is missing or invalid.
        """
        file = Path(path) if path else find_config("robot.yaml")
        try:
            data = yaml.safe_load(file.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise RobotDescriptionError(f"{file}: cannot read robot description: {exc}") from exc
        try:
            return cls.from_dict(data["robot"])
        except KeyError as exc:
            raise RobotDescriptionError(f"{file}: missing key {exc} in robot description") from exc
        except (TypeError, ValueError) as exc:
            raise RobotDescriptionError(f"{file}: {exc}") from exc

    @classmethod
    def from_dict(cls, robot: dict) -> RobotDescription:
        """Build from the mapping under the file's ``robot:`` key (see :meth:`load`)."""
        joints = []
        for entry in robot["joints"]:
            joint = JointSpec(
                name=str(entry["name"]),
                servo_id=int(entry["id"]),
                offset=float(entry.get("offset", 0.0)),
                direction=int(entry.get("direction", 1)),
                min=float(entry["min"]),
                max=float(entry["max"]),
            )
            if joint.direction not in (1, -1):
                raise ValueError(f"joint {joint.name}: direction must be 1 or -1, got {joint.direction}")
            if not 0 <= joint.servo_id <= 253:
                raise ValueError(f"joint {joint.name}: id must be in 0..253, got {joint.servo_id}")
            if not (math.isfinite(joint.min) and math.isfinite(joint.max) and joint.min < joint.max):
                raise ValueError(f"joint {joint.name}: need finite min < max, got {joint.min}, {joint.max}")
            joints.append(joint)
        names = [j.name for j in joints]
        ids = [j.servo_id for j in joints]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate joint names in {names}")
        if len(set(ids)) != len(ids):
            raise ValueError(f"duplicate servo ids in {ids}")
        arms = {}
        for side, arm in robot["arms"].items():
            arm_joints = tuple(str(n) for n in arm["joints"])
            unknown = [n for n in arm_joints if n not in names]
            if len(arm_joints) != 3 or unknown:
                raise ValueError(f"arm {side}: needs 3 known joints (pitch, roll, elbow), got {arm_joints}")
            shoulder = tuple(float(v) for v in arm["shoulder"])
            arms[side] = Arm(side=side, shoulder=shoulder, joints=arm_joints)  # type: ignore[arg-type]
        cam = robot["camera"]
        camera = CameraModel(
            width=int(cam["width"]),
            height=int(cam["height"]),
            fx=float(cam["fx"]),
            fy=float(cam["fy"]),
            cx=float(cam["cx"]),
            cy=float(cam["cy"]),
            position=tuple(float(v) for v in cam["position"]),  # type: ignore[arg-type]
            tilt_deg=float(cam["tilt_deg"]),
        )
        return cls(
            name=str(robot.get("name", "robot")),
            joints=tuple(joints),
            arms=arms,
            upper_arm_length=float(robot["upper_arm_length"]),
            forearm_length=float(robot["forearm_length"]),
            hand_marker_radius=float(robot["hand_marker_radius"]),
            camera=camera,
        )

    @property
    def joint_names(self) -> list[str]:
        """Joint names in bus order."""
        return [j.name for j in self.joints]

    def joint(self, name: str) -> JointSpec:
        """The joint called ``name``; ``KeyError`` naming the known joints otherwise."""
        for joint in self.joints:
            if joint.name == name:
                return joint
        raise KeyError(f"unknown joint {name!r}; known joints: {', '.join(self.joint_names)}")

    def arm_points(self, side: str, angles: dict[str, float]) -> np.ndarray:
        """Forward kinematics of one arm.

        Parameters
        ----------
        side : str
            ``"right"`` or ``"left"`` (a key of ``arms``).
        angles : dict
            Joint angles in rad by joint name (physical joint angles).

        Returns
        -------
        numpy.ndarray
            Shape (3, 3): shoulder, elbow and hand positions in the torso frame (metres).
        """
        arm = self.arms[side]
        pitch, roll, elbow = (float(angles[n]) for n in arm.joints)
        shoulder = np.asarray(arm.shoulder, dtype=float)
        # Pitch swings the arm forward about the shoulder's y axis; roll then lifts it sideways
        # (outwards for both arms, hence the sign per side); the elbow bends the forearm forward.
        outward = 1.0 if side == "left" else -1.0
        r_upper = _rot_y(-pitch) @ _rot_x(outward * roll)
        down = np.array([0.0, 0.0, -1.0])
        elbow_pos = shoulder + r_upper @ down * self.upper_arm_length
        hand_pos = elbow_pos + r_upper @ _rot_y(-elbow) @ down * self.forearm_length
        return np.stack([shoulder, elbow_pos, hand_pos])

    def hand_position(self, side: str, angles: dict[str, float]) -> np.ndarray:
        """Hand position (torso frame, metres) of one arm; see :meth:`arm_points`."""
        return self.arm_points(side, angles)[2]
