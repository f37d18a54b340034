"""Geometry of the simulated worlds the head camera sees: the crawl pose (stage 1) and the sit pose (stages 2, 3).

Pure functions of the robot description and the physical joint angles, ROS-free; :mod:`bhr_perception.render`
draws what they place. World frame: x forward, y left, z up, metres, the floor at z = 0.

Crawl: the knees are fixed, so the torso pivots about the hip centre ``(0, 0, hip_height)``, the shoulder centre
``torso_length`` ahead; both hands are planted. With ``h`` each shoulder's support height (the vertical extent
of the hand's offset, arm FK rotated by roll and pitch), solved by :data:`_ITERATIONS` fixed-point rounds:
``pitch = -asin((mean(h) - hip_height) / torso_length)`` (negative = nose up) and
``roll = atan2(h_left - h_right, shoulder width)`` (positive = right side down). Yaw is the fraction
``hand_grip`` of the least-slip yaw ``-(w (df_R - df_L) + T (dl_R + dl_L)) / (2 w^2 + 2 T^2)`` (``df``, ``dl``:
change from the zero pose of each hand's forward and lateral offset in the torso frame; ``w`` half the
shoulder width, ``T`` the torso length). Positive pitch, roll or elbow of the right arm shift the view right
(fixation x > 0); the left arm's mirror them.

Sit: the robot sits still (torso frame = world frame); the camera is mounted as :class:`SitGeometry` says.
See docs/design.md, "Perception" (the views' figures: docs/findings.md, "Perception").
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from bhr_driver.robot_model import CameraModel, RobotDescription

__all__ = [
    "CrawlGeometry",
    "SitGeometry",
    "TorsoPose",
    "crawl_camera_pose",
    "crawl_torso_pose",
    "full_angles",
    "sit_camera",
]

# Fixed-point rounds for the coupled roll/pitch (contraction ~0.4 per round: 0.4^20 ~ 1e-8).
_ITERATIONS = 20


@dataclass(frozen=True)
class CrawlGeometry:
    """The crawl world: body proportions and where the floor and wall are.

    Attributes
    ----------
    hip_height : float
        Height of the hip centre above the floor (m), fixed by the kneeling legs.
    torso_length : float
        Distance from the hip centre to the shoulder centre along the torso's x axis (m).
    hand_grip : float
        Fraction (0..1) of the least-slip yaw the planted hands impose on the torso; the rest slides.
    wall_x : float
        The wall plane ``x = wall_x`` (m), facing the robot.
    wall_width, wall_height : float
        Wall extent (m), centred on y = 0, from the floor up.
    floor_back : float
        The floor spans ``floor_back <= x <= wall_x`` and the wall's width in y (m).
    """

    hip_height: float = 0.10
    torso_length: float = 0.12
    hand_grip: float = 0.1
    wall_x: float = 0.80
    wall_width: float = 3.0
    wall_height: float = 1.5
    floor_back: float = -0.4


@dataclass(frozen=True)
class SitGeometry:
    """The sit world: where the head camera looks from and the background planes (torso frame = world).

    Attributes
    ----------
    camera_position : tuple of float
        Camera position in the torso frame (m): above and behind the shoulders.
    camera_tilt_deg : float
        Downward tilt of the camera (degrees).
    table_z : float
        Height of the table plane under the arms (m, below the reach of the hands: 0.142 m).
    table_front : float
        The table spans ``-0.3 <= x <= table_front``; the wall stands at ``x = table_front``.
    wall_height : float
        Height of the wall above the table (m).
    width : float
        Width of table and wall (m), centred on y = 0.
    """

    camera_position: tuple[float, float, float] = (-0.24, 0.0, 0.15)
    camera_tilt_deg: float = 34.0
    table_z: float = -0.20
    table_front: float = 0.45
    wall_height: float = 1.0
    width: float = 1.6


@dataclass(frozen=True)
class TorsoPose:
    """The crawling torso: rotation ``torso -> world`` and the torso origin (shoulder centre) in the world.

    Attributes
    ----------
    roll, pitch, yaw : float
        rad; ``rotation = R_z(yaw) R_y(pitch) R_x(roll)``. Positive roll = right side down, negative
        pitch = nose up, positive yaw = turned left.
    rotation : numpy.ndarray
        (3, 3) torso -> world.
    origin : numpy.ndarray
        (3,) shoulder centre in the world (m).
    support_heights : dict
        Shoulder height above the floor (m) by arm side.
    """

    roll: float
    pitch: float
    yaw: float
    rotation: np.ndarray
    origin: np.ndarray
    support_heights: dict[str, float]


def full_angles(robot: RobotDescription, angles: Mapping[str, float], default: float = 0.0) -> dict[str, float]:
    """Every joint of ``robot`` with its angle from ``angles`` (rad), ``default`` for those missing.

    Raises
    ------
    KeyError
        If ``angles`` names a joint the robot does not have (the message lists the known joints).
    ValueError
        If an angle is not a finite number (naming the joint).
    """
    names = robot.joint_names
    unknown = [n for n in angles if n not in names]
    if unknown:
        raise KeyError(f"unknown joint(s) {unknown}; known joints: {', '.join(names)}")
    result = {n: float(angles.get(n, default)) for n in names}
    bad = [n for n, v in result.items() if not math.isfinite(v)]
    if bad:
        raise ValueError(f"joint angle(s) of {bad} not finite: {[result[n] for n in bad]}")
    return result


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _hand_offsets(robot: RobotDescription, angles: Mapping[str, float]) -> dict[str, np.ndarray]:
    offsets = {}
    for side in ("right", "left"):
        points = robot.arm_points(side, dict(angles))
        offsets[side] = points[2] - points[0]
    return offsets


def crawl_torso_pose(
    robot: RobotDescription, angles: Mapping[str, float], geometry: CrawlGeometry = CrawlGeometry()
) -> TorsoPose:
    """The crawling torso's pose for the given physical joint angles (see the module docstring).

    Parameters
    ----------
    robot : RobotDescription
        Arm geometry (``right`` and ``left`` arms are required).
    angles : mapping
        Physical joint angles (rad) by joint name; missing joints count as 0.
    geometry : CrawlGeometry
        Body proportions and hand grip.

    Returns
    -------
    TorsoPose
    """
    if not {"right", "left"} <= set(robot.arms):
        raise ValueError(f"the crawl model needs a 'right' and a 'left' arm, got {sorted(robot.arms)}")
    q = full_angles(robot, angles)
    offsets = _hand_offsets(robot, q)
    zero_offsets = _hand_offsets(robot, dict.fromkeys(robot.joint_names, 0.0))
    shoulder_width = float(np.linalg.norm(np.subtract(robot.arms["left"].shoulder, robot.arms["right"].shoulder)))
    half_width = shoulder_width / 2.0
    torso = geometry.torso_length
    roll = pitch = 0.0
    heights: dict[str, float] = {}
    for _ in range(_ITERATIONS):
        level = _rot_y(pitch) @ _rot_x(roll)
        # A hand above its shoulder cannot carry it: the torso then rests on a minimal support height.
        heights = {side: max(-float((level @ v)[2]), 0.01) for side, v in offsets.items()}
        mean_height = 0.5 * (heights["right"] + heights["left"])
        pitch = -math.asin(float(np.clip((mean_height - geometry.hip_height) / torso, -1.0, 1.0)))
        roll = math.atan2(heights["left"] - heights["right"], shoulder_width)
    d = {side: offsets[side] - zero_offsets[side] for side in offsets}
    least_slip_yaw = -(half_width * (d["right"][0] - d["left"][0]) + torso * (d["right"][1] + d["left"][1])) / (
        2.0 * half_width**2 + 2.0 * torso**2
    )
    yaw = geometry.hand_grip * float(least_slip_yaw)
    rotation = _rot_z(yaw) @ _rot_y(pitch) @ _rot_x(roll)
    origin = np.array([0.0, 0.0, geometry.hip_height]) + rotation @ np.array([torso, 0.0, 0.0])
    return TorsoPose(roll, pitch, yaw, rotation, origin, heights)


def crawl_camera_pose(
    robot: RobotDescription, angles: Mapping[str, float], geometry: CrawlGeometry = CrawlGeometry()
) -> tuple[np.ndarray, np.ndarray]:
    """World -> camera transform of the head camera while crawling.

    Returns
    -------
    rotation : numpy.ndarray
        (3, 3) R with ``p_cam = R @ p_world + t`` (camera frame: x right, y down, z forward).
    translation : numpy.ndarray
        (3,) t.
    """
    pose = crawl_torso_pose(robot, angles, geometry)
    r_tc, t_tc = robot.camera.torso_to_camera()
    # p_torso = pose.rotation.T @ (p_world - origin)
    rotation = r_tc @ pose.rotation.T
    translation = t_tc - rotation @ pose.origin
    return rotation, translation


def sit_camera(robot: RobotDescription, geometry: SitGeometry = SitGeometry()) -> CameraModel:
    """The head camera of the sit scene: ``robot.yaml``'s intrinsics at the sit mount of ``geometry``."""
    return replace(robot.camera, position=tuple(geometry.camera_position), tilt_deg=geometry.camera_tilt_deg)
