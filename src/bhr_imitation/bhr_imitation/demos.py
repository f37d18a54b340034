"""Synthetic human demonstrations of push, pull, lift-left and lift-right, written as BVH (stage 3 input).

They stand in for the study's motion-capture actor. Each animates a standard skeleton (Hips root with 6
channels, every other joint 3 rotation channels, order ZXY; centimetres, Y up, facing +Z, arms hanging at
rest) and is written with :func:`bhr_imitation.bvh.format_bvh`. Hand paths come from shoulder and elbow
angles along minimum-jerk profiles: ``push`` (chest to arm's length and back), ``pull`` (arm's length to the
body, staying there), ``lift-left`` / ``lift-right`` (that hand from the side to above the head and back, the
other still). Variation (duration, onset, hold, amplitudes, a lag between the hands, postural sway, smooth
joint noise) comes from ``numpy.random.default_rng(seed)``: the same seed gives byte-identical text.
See docs/design.md, "Imitation building blocks".
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bhr_imitation.bvh import Joint, Motion, format_bvh, parse_bvh

DEMO_KINDS = ("push", "pull", "lift-left", "lift-right")
DEFAULT_FPS = 120.0

_ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
_ROT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")

# (name, parent name, offset in cm); the legs and feet come last. Left = +X for an actor facing +Z.
_SKELETON: tuple[tuple[str, str | None, tuple[float, float, float]], ...] = (
    ("Hips", None, (0.0, 0.0, 0.0)),
    ("Spine", "Hips", (0.0, 10.0, 0.0)),
    ("Chest", "Spine", (0.0, 15.0, 0.0)),
    ("Neck", "Chest", (0.0, 22.0, 0.0)),
    ("Head", "Neck", (0.0, 10.0, 2.0)),
    ("Head_end", "Head", (0.0, 16.0, 0.0)),
    ("LeftShoulder", "Chest", (3.0, 18.0, 0.0)),
    ("LeftArm", "LeftShoulder", (15.0, 0.0, 0.0)),
    ("LeftForeArm", "LeftArm", (0.0, -28.0, 0.0)),
    ("LeftHand", "LeftForeArm", (0.0, -26.0, 0.0)),
    ("LeftHand_end", "LeftHand", (0.0, -8.0, 0.0)),
    ("RightShoulder", "Chest", (-3.0, 18.0, 0.0)),
    ("RightArm", "RightShoulder", (-15.0, 0.0, 0.0)),
    ("RightForeArm", "RightArm", (0.0, -28.0, 0.0)),
    ("RightHand", "RightForeArm", (0.0, -26.0, 0.0)),
    ("RightHand_end", "RightHand", (0.0, -8.0, 0.0)),
    ("LeftUpLeg", "Hips", (9.0, -3.0, 0.0)),
    ("LeftLeg", "LeftUpLeg", (0.0, -42.0, 0.0)),
    ("LeftFoot", "LeftLeg", (0.0, -42.0, 0.0)),
    ("LeftFoot_end", "LeftFoot", (0.0, -7.0, 13.0)),
    ("RightUpLeg", "Hips", (-9.0, -3.0, 0.0)),
    ("RightLeg", "RightUpLeg", (0.0, -42.0, 0.0)),
    ("RightFoot", "RightLeg", (0.0, -42.0, 0.0)),
    ("RightFoot_end", "RightFoot", (0.0, -7.0, 13.0)),
)
_HIPS_HEIGHT_CM = 95.0


@dataclass(frozen=True)
class ArmPose:
    """Shoulder flexion (forward raise), shoulder abduction (sideways raise) and elbow flexion, degrees."""

    flexion: float
    abduction: float
    elbow: float

    def toward(self, other: ArmPose, gain: float) -> ArmPose:
        """The pose ``gain`` of the way from self to other (gain > 1 overshoots: a larger movement)."""
        return ArmPose(*(a + gain * (b - a) for a, b in zip(self.as_tuple(), other.as_tuple(), strict=True)))

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.flexion, self.abduction, self.elbow)


REST = ArmPose(flexion=4.0, abduction=6.0, elbow=8.0)
NEAR_CHEST = ArmPose(flexion=15.0, abduction=-4.0, elbow=118.0)
FORWARD = ArmPose(flexion=82.0, abduction=-6.0, elbow=8.0)
RAISED = ArmPose(flexion=148.0, abduction=18.0, elbow=15.0)


def _skeleton() -> tuple[Joint, ...]:
    names = [entry[0] for entry in _SKELETON]
    joints = []
    column = 0
    for name, parent, offset in _SKELETON:
        end = name.endswith("_end")
        channels = () if end else (_ROOT_CHANNELS if parent is None else _ROT_CHANNELS)
        joints.append(
            Joint(name, -1 if parent is None else names.index(parent), np.array(offset), channels, column, end)
        )
        column += len(channels)
    return tuple(joints)


def _min_jerk(t: np.ndarray, start: float, duration: float) -> np.ndarray:
    """0 before ``start``, 1 after ``start + duration``, the minimum-jerk profile between."""
    tau = np.clip((t - start) / duration, 0.0, 1.0)
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


def _smooth_noise(rng: np.random.Generator, count: int, fps: float, std: float, correlation_s: float) -> np.ndarray:
    """Gaussian noise low-passed by a moving average of ``correlation_s``, rescaled to ``std``."""
    width = max(1, round(correlation_s * fps))
    raw = rng.normal(size=count + width - 1)
    smooth = np.convolve(raw, np.ones(width) / width, mode="valid")
    return smooth * (std / np.sqrt(1.0 / width))


def demo_frames(
    kind: str, seed: int = 0, *, fps: float = DEFAULT_FPS, variation: float = 1.0, noise_deg: float = 0.5
) -> tuple[tuple[Joint, ...], np.ndarray]:
    """The skeleton and its channel values (frames x channels, cm and degrees) for one demonstration.

    Parameters
    ----------
    kind
        One of :data:`DEMO_KINDS`.
    seed
        Seed of every random choice.
    fps
        Frame rate of the recording (the study's OptiTrack: 250; default 120 like the CMU files).
    variation
        Scales the spread of timing and amplitude (0 = the nominal motion every time).
    noise_deg
        Standard deviation of the smooth joint-angle noise, degrees.
    """
    if kind not in DEMO_KINDS:
        raise ValueError(f"unknown demonstration kind {kind!r}; expected one of {', '.join(DEMO_KINDS)}")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    if variation < 0 or noise_deg < 0:
        raise ValueError("variation and noise_deg must be >= 0")
    rng = np.random.default_rng(seed)

    def spread(nominal: float, relative: float) -> float:
        return nominal * (1.0 + variation * relative * rng.uniform(-1.0, 1.0))

    onset = spread(0.6, 0.5)
    move = spread(1.2, 0.25)
    hold = spread(0.35, 0.5)
    back = spread(1.2, 0.25)
    tail = spread(0.5, 0.4)
    gain = spread(1.0, 0.15)
    lag = variation * rng.uniform(-0.06, 0.06)  # the second hand starts a little before or after the first
    hand_gain = {"left": gain * spread(1.0, 0.05), "right": gain * spread(1.0, 0.05)}
    hand_onset = {"left": onset + max(lag, 0.0), "right": onset + max(-lag, 0.0)}
    single = kind in ("pull",)  # one movement, no return
    total = onset + abs(lag) + move + (0.0 if single else hold + back) + tail
    count = int(np.ceil(total * fps)) + 1
    t = np.arange(count) / fps

    poses: dict[str, list[np.ndarray]] = {}
    for side in ("left", "right"):
        if kind == "push":
            start, turn = NEAR_CHEST, NEAR_CHEST.toward(FORWARD, hand_gain[side])
        elif kind == "pull":
            start, turn = NEAR_CHEST.toward(FORWARD, hand_gain[side]), NEAR_CHEST
        elif kind == f"lift-{side}":
            start, turn = REST, REST.toward(RAISED, hand_gain[side])
        else:  # the still hand of a lift
            start, turn = REST, REST
        go = _min_jerk(t, hand_onset[side], move)
        ret = np.zeros_like(t) if single else _min_jerk(t, hand_onset[side] + move + hold, back)
        phase = go - ret
        poses[side] = [s + phase * (e - s) for s, e in zip(start.as_tuple(), turn.as_tuple(), strict=True)]

    joints = _skeleton()
    frames = np.zeros((count, sum(len(j.channels) for j in joints)))
    column = {j.name: j.first_column for j in joints}

    def noise(std: float) -> np.ndarray:
        return _smooth_noise(rng, count, fps, std, 0.25)

    def set_rotation(name: str, z: np.ndarray | float, x: np.ndarray | float, y: np.ndarray | float) -> None:
        c = column[name] + (3 if name == "Hips" else 0)
        frames[:, c], frames[:, c + 1], frames[:, c + 2] = z, x, y

    # Postural sway: the hips drift a centimetre or so and the spine leans with the arms' effort.
    frames[:, column["Hips"] + 0] = noise(0.6 * noise_deg)
    frames[:, column["Hips"] + 1] = _HIPS_HEIGHT_CM + noise(0.3 * noise_deg)
    frames[:, column["Hips"] + 2] = noise(0.6 * noise_deg)
    set_rotation("Hips", noise(noise_deg), noise(noise_deg), noise(noise_deg))
    lean = 0.0
    if kind == "push":
        lean = -6.0 * (poses["left"][0] - NEAR_CHEST.flexion) / (FORWARD.flexion - NEAR_CHEST.flexion)
    elif kind == "pull":
        lean = 4.0 * (poses["left"][0] - NEAR_CHEST.flexion) / (FORWARD.flexion - NEAR_CHEST.flexion)
    for name in ("Spine", "Chest", "Neck", "Head"):
        # Negative X rotation leans forward (toward +Z) for this Y-up, +Z-facing skeleton.
        set_rotation(name, noise(noise_deg), 0.5 * lean + noise(noise_deg), noise(noise_deg))
    for side, sign in (("left", 1.0), ("right", -1.0)):
        prefix = "Left" if side == "left" else "Right"
        flexion, abduction, elbow = poses[side]
        set_rotation(f"{prefix}Shoulder", noise(0.5 * noise_deg), noise(0.5 * noise_deg), noise(0.5 * noise_deg))
        # Flexion is a negative X rotation (hand toward +Z); abduction is +Z for the left arm, -Z for the right.
        set_rotation(
            f"{prefix}Arm",
            sign * abduction + noise(noise_deg),
            -flexion + noise(noise_deg),
            sign * 10.0 + noise(noise_deg),
        )
        set_rotation(f"{prefix}ForeArm", noise(0.5 * noise_deg), -elbow + noise(noise_deg), noise(noise_deg))
        set_rotation(f"{prefix}Hand", noise(2 * noise_deg), noise(2 * noise_deg), noise(2 * noise_deg))
        set_rotation(f"{prefix}UpLeg", noise(0.5 * noise_deg), noise(0.5 * noise_deg), noise(0.5 * noise_deg))
        set_rotation(f"{prefix}Leg", 0.0, noise(0.5 * noise_deg), 0.0)
        set_rotation(f"{prefix}Foot", 0.0, noise(0.5 * noise_deg), 0.0)
    return joints, frames


def demo_bvh(
    kind: str, seed: int = 0, *, fps: float = DEFAULT_FPS, variation: float = 1.0, noise_deg: float = 0.5
) -> str:
    """One demonstration as BVH text (centimetres); arguments as :func:`demo_frames`."""
    joints, frames = demo_frames(kind, seed, fps=fps, variation=variation, noise_deg=noise_deg)
    return format_bvh(joints, frames, 1.0 / fps)


def demo_motion(
    kind: str,
    seed: int = 0,
    *,
    fps: float = DEFAULT_FPS,
    variation: float = 1.0,
    noise_deg: float = 0.5,
    scale: float = 1.0,
) -> Motion:
    """One demonstration parsed back from its BVH text (so it holds exactly what a file would)."""
    text = demo_bvh(kind, seed, fps=fps, variation=variation, noise_deg=noise_deg)
    return parse_bvh(text, scale=scale, source=f"<demo {kind} seed {seed}>")


def write_demos(
    folder: str | os.PathLike[str],
    seed: int = 0,
    *,
    kinds: tuple[str, ...] = DEMO_KINDS,
    fps: float = DEFAULT_FPS,
    variation: float = 1.0,
    noise_deg: float = 0.5,
) -> list[Path]:
    """Write ``<kind>.bvh`` for each kind into ``folder``; kind k uses the seed ``[seed, k]``.

    Returns the paths written, in the order of ``kinds``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for kind in kinds:
        if kind not in DEMO_KINDS:
            raise ValueError(f"unknown demonstration kind {kind!r}; expected one of {', '.join(DEMO_KINDS)}")
        # A per-kind seed keeps one kind's file unchanged when the list of kinds changes.
        kind_seed = int(np.random.SeedSequence([seed, DEMO_KINDS.index(kind)]).generate_state(1)[0])
        path = folder / f"{kind}.bvh"
        path.write_text(demo_bvh(kind, kind_seed, fps=fps, variation=variation, noise_deg=noise_deg))
        paths.append(path)
    return paths
