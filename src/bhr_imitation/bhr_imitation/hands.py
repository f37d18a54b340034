"""Hand trajectories as the actor sees them: motion capture turned into the robot's marker features (stage 3).

The robot describes each hand by its marker's x, y and size in its head camera (stage 2's PONNET features);
this module gives the human demonstration the same description from a camera at the actor's head.
View frame (:func:`view_frames`): origin the eye joint (``Head`` by default); up ``u`` the file's world up
axis (Y in our BVH files); right ``r`` the actor's right, from the left to the right hip made horizontal (the
shoulders when there are no hips); forward ``f = u x r``. Per hand, ``p`` its position relative to the eye:

- ``x = p . r``, positive to the actor's right (the motion's length units);
- ``y = p . (cos(t) u + sin(t) f)``, positive up, ``t = view_tilt_deg`` the view's tilt down (only y depends on it);
- ``size = L / max(|p|, 0.25 L)``, ``L`` the shoulder width in the first frame used: unit-free, growing as the
  hand comes closer (1.0 at a shoulder width from the eyes, about 0.5 at arm's length).

``body_frame="per_frame"`` (default) rebuilds the frame every frame (a camera the actor carries); ``"first"``
fixes it at the first frame used. Trajectories are resampled to the robot's control period (linear).
See docs/design.md, "Imitation building blocks" and "Stage 3: imitation".
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from bhr_imitation.bvh import Motion

DEFAULT_PERIOD_S = 0.125
BODY_FRAMES = ("per_frame", "first")

# Candidate joint names per role, in order of preference, compared after lower-casing and removing
# everything that is not a letter or digit ("Hand_L" -> "handl", "l_hand" -> "lhand").
JOINT_CANDIDATES: dict[str, tuple[str, ...]] = {
    "left_hand": ("Hand_L", "LeftHand", "LeftWrist", "Wrist_L", "l_hand", "l_wrist", "LHand", "LWrist"),
    "right_hand": ("Hand_R", "RightHand", "RightWrist", "Wrist_R", "r_hand", "r_wrist", "RHand", "RWrist"),
    "eye": ("Head", "head_top", "Neck1", "Neck"),
    # Upper-leg joints sit at the hip sockets; names like CMU's LHipJoint sit at the pelvis centre.
    "left_hip": ("UpperLeg_L", "LeftUpLeg", "LeftUpperLeg", "LeftThigh", "Thigh_L", "l_hip", "LeftHip"),
    "right_hip": ("UpperLeg_R", "RightUpLeg", "RightUpperLeg", "RightThigh", "Thigh_R", "r_hip", "RightHip"),
    # The arm's first joint is the shoulder ball joint; clavicle names come last.
    "left_shoulder": ("UpperArm_L", "LeftArm", "LeftUpArm", "LeftUpperArm", "l_shoulder", "Shoulder_L", "LeftShoulder"),
    "right_shoulder": (
        "UpperArm_R",
        "RightArm",
        "RightUpArm",
        "RightUpperArm",
        "r_shoulder",
        "Shoulder_R",
        "RightShoulder",
    ),
}


class HandError(ValueError):
    """A skeleton lacks a joint the hand trajectories need (the message lists the joints it has)."""


def _key(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.lower())


def find_joint(motion: Motion, role: str, name: str | None = None) -> int:
    """Index of the joint playing ``role`` (a key of :data:`JOINT_CANDIDATES`), or of ``name`` when given.

    Raises
    ------
    HandError
        When no joint matches; the message lists the skeleton's joints.
    """
    joints = [j for j in motion.joints if not j.end_site]
    if name is not None:
        wanted = (name,)
    elif role in JOINT_CANDIDATES:
        wanted = JOINT_CANDIDATES[role]
    else:
        raise ValueError(f"unknown joint role {role!r}; expected one of {', '.join(JOINT_CANDIDATES)}")
    by_key = {}
    for joint in joints:
        by_key.setdefault(_key(joint.name), joint.name)
    for candidate in wanted:
        if candidate in motion.names:
            return motion.index(candidate)
        if _key(candidate) in by_key:
            return motion.index(by_key[_key(candidate)])
    looked = f"{name!r}" if name is not None else "any of " + ", ".join(wanted)
    raise HandError(
        f"{motion.source}: no {role.replace('_', ' ')} joint ({looked}); its joints are: "
        + ", ".join(j.name for j in joints)
    )


@dataclass(frozen=True)
class HandTrajectories:
    """Both hands in the actor's view, resampled to the control period.

    Attributes
    ----------
    times
        Sample times in seconds from the first frame used, shape (T,).
    right, left
        Columns x, y, size per sample, shape (T, 3) each; see the module docstring.
    period
        Seconds between samples.
    joints
        The joint names used per role (``left_hand``, ``right_hand``, ``eye``, ``left_body``, ``right_body``).
    source
        The motion's file name.
    """

    times: np.ndarray
    right: np.ndarray
    left: np.ndarray
    period: float
    joints: dict[str, str]
    source: str

    def features(self) -> np.ndarray:
        """(T, 6) in PONNET order ``[x_r, y_r, s_r, x_l, y_l, s_l]`` (red marker = right hand, green = left)."""
        return np.hstack([self.right, self.left])

    def select(self, hands: str) -> np.ndarray:
        """``"both"`` -> :meth:`features`; ``"right"`` / ``"left"`` -> that hand's (T, 3)."""
        if hands == "both":
            return self.features()
        if hands == "right":
            return self.right
        if hands == "left":
            return self.left
        raise ValueError(f"unknown hand selection {hands!r}; expected 'both', 'right' or 'left'")


def view_frames(
    motion: Motion,
    positions: np.ndarray,
    *,
    eye: int,
    left_body: int,
    right_body: int,
    up: Sequence[float] = (0.0, 1.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame camera origin (F, 3) and axes (F, 3, 3): rows right, up, forward.

    ``positions`` is (F, joints, 3) from :func:`bhr_imitation.bvh.forward_kinematics`.
    """
    u = np.asarray(up, dtype=np.float64)
    if u.shape != (3,) or not np.isfinite(u).all() or np.linalg.norm(u) == 0:
        raise ValueError(f"up must be a non-zero 3-vector, got {up}")
    u = u / np.linalg.norm(u)
    across = positions[:, right_body] - positions[:, left_body]
    across = across - np.outer(across @ u, u)  # horizontal: tilting the hips must not tilt the view
    width = np.linalg.norm(across, axis=1)
    if np.any(width < 1e-9):
        frame = int(np.argmax(width < 1e-9))
        raise HandError(
            f"{motion.source}: {motion.names[left_body]} and {motion.names[right_body]} coincide (seen from above) "
            f"at frame {frame}; name other body joints"
        )
    r = across / width[:, None]
    f = np.cross(np.broadcast_to(u, r.shape), r)
    axes = np.stack([r, np.broadcast_to(u, r.shape), f], axis=1)
    return positions[:, eye].copy(), axes


def hand_trajectories(
    motion: Motion,
    *,
    period: float = DEFAULT_PERIOD_S,
    left_hand: str | None = None,
    right_hand: str | None = None,
    eye: str | None = None,
    body_frame: str = "per_frame",
    start_frame: int = 0,
    up: Sequence[float] = (0.0, 1.0, 0.0),
    view_tilt_deg: float = 0.0,
) -> HandTrajectories:
    """The two hands' x, y, size in the actor's view, sampled every ``period`` seconds.

    Parameters
    ----------
    motion
        A parsed BVH file.
    period
        Control period of the robot in seconds (the study: 0.125 s).
    left_hand, right_hand, eye
        Joint names overriding the common-name search (:data:`JOINT_CANDIDATES`).
    body_frame
        ``"per_frame"`` or ``"first"``; see the module docstring.
    start_frame
        Frames before it are dropped (CMU cgspeed files begin with an added T-pose frame: pass 1).
    up
        World up axis of the file.
    view_tilt_deg
        How far the view looks down from horizontal (degrees, -90..90); see the module docstring.

    Returns
    -------
    HandTrajectories
    """
    if not (np.isfinite(period) and period > 0):
        raise ValueError(f"period must be a positive number of seconds, got {period}")
    if not (np.isfinite(view_tilt_deg) and -90.0 <= view_tilt_deg <= 90.0):
        raise ValueError(f"view_tilt_deg must be between -90 and 90 degrees, got {view_tilt_deg}")
    if body_frame not in BODY_FRAMES:
        raise ValueError(f"unknown body_frame {body_frame!r}; expected one of {', '.join(BODY_FRAMES)}")
    if not 0 <= start_frame < motion.frame_count:
        raise ValueError(f"start_frame {start_frame} is outside the motion's {motion.frame_count} frames")
    idx = {
        "left_hand": find_joint(motion, "left_hand", left_hand),
        "right_hand": find_joint(motion, "right_hand", right_hand),
        "eye": find_joint(motion, "eye", eye),
    }
    try:
        idx["left_body"], idx["right_body"] = find_joint(motion, "left_hip"), find_joint(motion, "right_hip")
    except HandError:
        idx["left_body"], idx["right_body"] = find_joint(motion, "left_shoulder"), find_joint(motion, "right_shoulder")
    left_shoulder, right_shoulder = find_joint(motion, "left_shoulder"), find_joint(motion, "right_shoulder")

    positions = motion.world_positions()[start_frame:]
    origin, axes = view_frames(
        motion, positions, eye=idx["eye"], left_body=idx["left_body"], right_body=idx["right_body"], up=up
    )
    if body_frame == "first":
        origin = np.broadcast_to(origin[0], origin.shape)
        axes = np.broadcast_to(axes[0], axes.shape)
    reference = float(np.linalg.norm(positions[0, right_shoulder] - positions[0, left_shoulder]))
    if reference < 1e-9:
        raise HandError(f"{motion.source}: the shoulders coincide in the first frame; cannot scale the size")

    tilt = math.radians(view_tilt_deg)
    view_up = math.cos(tilt) * axes[:, 1] + math.sin(tilt) * axes[:, 2]

    def view(hand: int) -> np.ndarray:
        rel = positions[:, hand] - origin
        x = np.einsum("fi,fi->f", rel, axes[:, 0])
        y = np.einsum("fi,fi->f", rel, view_up)
        distance = np.maximum(np.linalg.norm(rel, axis=1), 0.25 * reference)
        return np.column_stack([x, y, reference / distance])

    source_times = np.arange(positions.shape[0]) * motion.frame_time
    times = np.arange(0.0, source_times[-1] + 1e-9, period)

    def resample(samples: np.ndarray) -> np.ndarray:
        return np.column_stack([np.interp(times, source_times, samples[:, k]) for k in range(samples.shape[1])])

    return HandTrajectories(
        times=times,
        right=resample(view(idx["right_hand"])),
        left=resample(view(idx["left_hand"])),
        period=float(period),
        joints={role: motion.names[k] for role, k in idx.items()},
        source=motion.source,
    )
