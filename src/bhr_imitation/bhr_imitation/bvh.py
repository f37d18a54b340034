"""BVH motion capture: parsing, forward kinematics and writing (stage 3, the first step of imitation).

Stage 3 reads the human demonstrations with :func:`read_bvh`, runs :func:`forward_kinematics` over all
frames at once and hands the hands' world positions to :mod:`bhr_imitation.hands`; :mod:`bhr_imitation.demos`
writes its demonstrations with :func:`format_bvh`. Conventions (checked against bvhio in the tests):

- rotation channels apply in the file's order as intrinsic rotations (``Zrotation Xrotation Yrotation``:
  ``R = Rz @ Rx @ Ry``, column vectors, parent frame), any order or subset, in degrees;
- position channels set the translation **instead of** the OFFSET, component by component;
- world transform = parent's world transform times ``[R | t]``; an End Site is ``<parent>_end``;
- ``scale`` multiplies every length (e.g. 0.01 for centimetre files), not rotations.

See docs/design.md, "Imitation building blocks".
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
VALID_CHANNELS = POSITION_CHANNELS + ROTATION_CHANNELS

# Length units of the files this project meets, as metres per file unit (for the ``scale`` argument).
UNIT_SCALES = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "inch": 0.0254,
    # CMU ASF length unit, as used by the cgspeed BVH conversion of the CMU database.
    "cmu": 0.05644,
}


# Plausibility limits: beyond them a file is refused with a message rather than parsed into something that
# exhausts memory downstream (a frame time in ms read as s, say, is resampled into millions of steps).
#: Deepest joint nesting accepted (human skeletons are under 20 deep).
MAX_DEPTH = 256
#: Most joints (End Sites included) accepted.
MAX_JOINTS = 4096
#: Most frames accepted (a day of 120 Hz capture is about 10 million).
MAX_FRAMES = 10_000_000
#: Accepted seconds per frame: from 10 kHz capture to one frame a second.
FRAME_TIME_RANGE_S = (1e-4, 1.0)
#: Longest motion accepted, in seconds (frames x frame time).
MAX_DURATION_S = 24 * 3600.0
#: Largest magnitude of an OFFSET or channel value, in file units or degrees.
MAX_MAGNITUDE = 1e7

# A number as BVH writers print it: no digit-group underscores, no hex, no words such as "infinity".
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


class BvhError(ValueError):
    """A BVH file is malformed; the message names the file, the line and what was expected."""


@dataclass(frozen=True)
class Joint:
    """One node of the skeleton.

    Attributes
    ----------
    name
        Joint name as in the file; End Sites are named ``<parent>_end``.
    parent
        Index of the parent joint in :attr:`Motion.joints`, -1 for the root.
    offset
        Translation from the parent (scaled), shape (3,).
    channels
        Channel names in file order (empty for End Sites).
    first_column
        Column of this joint's first channel in :attr:`Motion.frames`.
    end_site
        True for an End Site (a fixed point with no channels).
    """

    name: str
    parent: int
    offset: np.ndarray
    channels: tuple[str, ...] = ()
    first_column: int = 0
    end_site: bool = False


@dataclass(frozen=True)
class Motion:
    """A parsed BVH file: the skeleton and the channel values of every frame.

    Attributes
    ----------
    joints
        Joints in file order (parents before children), End Sites included.
    frames
        Channel values, shape (frames, channels); degrees for rotations, position channels already scaled.
    frame_time
        Seconds per frame.
    scale
        The length scale applied while parsing (metres per file unit when chosen that way).
    source
        File name (or ``<string>``) for messages.
    """

    joints: tuple[Joint, ...]
    frames: np.ndarray
    frame_time: float
    scale: float = 1.0
    source: str = "<string>"
    _index: dict[str, int] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._index.update({joint.name: k for k, joint in enumerate(self.joints)})

    @property
    def names(self) -> list[str]:
        """Joint names in file order (End Sites included)."""
        return [joint.name for joint in self.joints]

    @property
    def frame_count(self) -> int:
        return int(self.frames.shape[0])

    @property
    def times(self) -> np.ndarray:
        """Time of each frame in seconds, starting at 0."""
        return np.arange(self.frame_count) * self.frame_time

    def index(self, name: str) -> int:
        """Index of the joint ``name``; a KeyError lists the joints the file has."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"{self.source} has no joint {name!r}; its joints are: {', '.join(self.names)}") from None

    def world_positions(self) -> np.ndarray:
        """World positions of every joint in every frame, shape (frames, joints, 3); see :func:`forward_kinematics`."""
        return forward_kinematics(self)[0]


# ----------------------------------------------------------------------------------------------- parsing


@dataclass(frozen=True)
class _Token:
    text: str
    line: int


class _Tokens:
    """The HIERARCHY section as a stream of whitespace-separated tokens that remember their line."""

    def __init__(self, lines: Sequence[str], source: str) -> None:
        self.source = source
        self.lines = lines
        self._items: list[_Token] = []
        self._pos = 0
        self.motion_line = None  # 0-based index of the MOTION line, found while tokenising
        for number, line in enumerate(lines):
            words = line.split()
            if words and words[0] == "MOTION":
                self.motion_line = number
                self._items.append(_Token("MOTION", number + 1))
                break
            self._items += [_Token(word, number + 1) for word in words]

    def error(self, line: int, message: str) -> BvhError:
        return BvhError(f"{self.source}:{line}: {message}")

    def peek(self) -> _Token | None:
        return self._items[self._pos] if self._pos < len(self._items) else None

    def take(self, expected: str) -> _Token:
        token = self.peek()
        if token is None:
            last = self._items[-1].line if self._items else 1
            raise self.error(last, f"expected {expected}, found the end of the file (truncated?)")
        self._pos += 1
        return token

    def expect(self, word: str, what: str | None = None) -> _Token:
        token = self.take(what or repr(word))
        if token.text != word:
            raise self.error(token.line, f"expected {what or repr(word)}, found {token.text!r}")
        return token

    def rest_of_line(self, line: int) -> list[_Token]:
        """The tokens left on ``line`` (joint names may contain spaces; CHANNELS lists sit on one line)."""
        out = []
        while (token := self.peek()) is not None and token.line == line:
            out.append(token)
            self._pos += 1
        return out

    def number(self, what: str) -> float:
        token = self.take(what)
        if not _NUMBER.fullmatch(token.text):
            finite = token.text.lower().lstrip("+-") not in ("nan", "inf", "infinity")
            kind = "a number" if finite else "a finite number"
            raise self.error(token.line, f"expected {what} ({kind}), found {token.text!r}")
        value = float(token.text)
        if not abs(value) <= MAX_MAGNITUDE:
            raise self.error(token.line, f"{what} {token.text} is beyond {MAX_MAGNITUDE:g}; not a plausible length")
        return value


class _Builder:
    def __init__(self, tokens: _Tokens, scale: float) -> None:
        self.tokens = tokens
        self.scale = scale
        self.joints: list[Joint] = []
        self.columns = 0
        self.lines: dict[str, int] = {}

    def offset(self) -> np.ndarray:
        self.tokens.expect("OFFSET")
        return np.array([self.tokens.number(f"OFFSET {axis}") for axis in "xyz"]) * self.scale

    def add(self, joint: Joint, line: int) -> int:
        if joint.name in self.lines:
            raise self.tokens.error(line, f"joint name {joint.name!r} already used at line {self.lines[joint.name]}")
        if len(self.joints) >= MAX_JOINTS:
            raise self.tokens.error(line, f"more than {MAX_JOINTS} joints; not a plausible skeleton")
        self.lines[joint.name] = line
        self.joints.append(joint)
        return len(self.joints) - 1

    def hierarchy(self, root: _Token) -> None:
        """The ROOT joint and everything below it, depth first with an explicit stack (any depth up to
        :data:`MAX_DEPTH`, without recursion)."""
        tok = self.tokens
        stack = [self.open_joint(root, -1)]  # (index, name, line of its '{') of each joint still open
        while stack:
            index, name, opened = stack[-1]
            token = tok.take(f"JOINT, End Site or '}}' closing joint {name!r} (opened at line {opened})")
            if token.text == "JOINT":
                if len(stack) >= MAX_DEPTH:
                    raise tok.error(token.line, f"joints nested deeper than {MAX_DEPTH}; not a plausible skeleton")
                stack.append(self.open_joint(token, index))
            elif token.text == "End":
                self.end_site(token, index, name)
            elif token.text == "}":
                stack.pop()
            else:
                raise tok.error(
                    token.line,
                    f"expected JOINT, End Site or '}}' closing joint {name!r} (opened at line {opened}), "
                    f"found {token.text!r}",
                )

    def open_joint(self, keyword: _Token, parent: int) -> tuple[int, str, int]:
        """A ROOT or JOINT header up to its channels; returns (index, name, line of its '{')."""
        tok = self.tokens
        name_tokens = tok.rest_of_line(keyword.line)
        if not name_tokens:
            raise tok.error(keyword.line, f"expected a joint name after {keyword.text}")
        name = " ".join(t.text for t in name_tokens)
        opened = tok.expect("{", f"'{{' opening joint {name!r}")
        offset = self.offset()
        head = tok.expect("CHANNELS", f"CHANNELS of joint {name!r}")
        channels = self.channels(head, name)
        index = self.add(Joint(name, parent, offset, channels, self.columns), keyword.line)
        self.columns += len(channels)
        return index, name, opened.line

    def channels(self, head: _Token, name: str) -> tuple[str, ...]:
        tok = self.tokens
        words = tok.rest_of_line(head.line)
        if not words:
            raise tok.error(head.line, "expected a channel count after CHANNELS")
        if not words[0].text.isdigit():
            raise tok.error(head.line, f"expected a channel count (an integer), found {words[0].text!r}")
        count = int(words[0].text)
        names = tuple(w.text for w in words[1:])
        if count != len(names):
            raise tok.error(head.line, f"CHANNELS declares {count} channels but lists {len(names)}: {' '.join(names)}")
        for channel in names:
            if channel not in VALID_CHANNELS:
                raise tok.error(
                    head.line,
                    f"bad channel name {channel!r} in joint {name!r}; expected one of {', '.join(VALID_CHANNELS)}",
                )
        if len(set(names)) != len(names):
            raise tok.error(head.line, f"joint {name!r} lists a channel twice: {' '.join(names)}")
        return names

    def end_site(self, token: _Token, parent: int, parent_name: str) -> None:
        tok = self.tokens
        site = tok.take("'Site' after 'End'")
        if site.text != "Site":
            raise tok.error(site.line, f"expected 'Site' after 'End', found {site.text!r}")
        opened = tok.expect("{", f"'{{' opening the End Site of {parent_name!r}")
        offset = self.offset()
        closing = tok.take(f"'}}' closing the End Site of {parent_name!r} (opened at line {opened.line})")
        if closing.text != "}":
            raise tok.error(
                closing.line,
                f"expected '}}' closing the End Site of {parent_name!r} (opened at line {opened.line}), "
                f"found {closing.text!r}",
            )
        self.add(Joint(f"{parent_name}_end", parent, offset, (), self.columns, end_site=True), token.line)


def parse_bvh(text: str, *, scale: float = 1.0, source: str = "<string>") -> Motion:
    """Parse BVH text.

    Parameters
    ----------
    text
        The whole file.
    scale
        Multiplies every length (offsets, position channels); see :data:`UNIT_SCALES`.
    source
        Name used in error messages.

    Returns
    -------
    Motion

    Raises
    ------
    BvhError
        On any malformed content, naming the line and what was expected.
    """
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive finite number, got {scale}")
    lines = text.splitlines()
    tok = _Tokens(lines, source)
    tok.expect("HIERARCHY")
    builder = _Builder(tok, scale)
    root = tok.expect("ROOT")
    builder.hierarchy(root)
    after = tok.take("MOTION after the hierarchy")
    if after.text != "MOTION":
        raise tok.error(after.line, f"expected MOTION after the hierarchy (one ROOT), found {after.text!r}")
    frames, frame_time = _parse_motion(lines, after.line, builder.columns, source)
    joints = tuple(builder.joints)
    # Position channels are lengths: scale them once here so FK never needs to know.
    for joint in joints:
        for k, channel in enumerate(joint.channels):
            if channel in POSITION_CHANNELS:
                frames[:, joint.first_column + k] *= scale
    return Motion(joints, frames, frame_time, scale, source)


def _parse_motion(lines: Sequence[str], motion_line: int, columns: int, source: str) -> tuple[np.ndarray, float]:
    """Frames:, Frame Time: and the frame lines after the MOTION keyword (``motion_line`` is 1-based)."""

    def error(line: int, message: str) -> BvhError:
        return BvhError(f"{source}:{line}: {message}")

    if lines[motion_line - 1].split() != ["MOTION"]:
        raise error(motion_line, "expected MOTION alone on its line")
    numbered = ((n + 1, line.split()) for n, line in enumerate(lines[motion_line:], start=motion_line))
    it: Iterator[tuple[int, list[str]]] = ((n, words) for n, words in numbered if words)

    def next_line(expected: str) -> tuple[int, list[str]]:
        try:
            return next(it)
        except StopIteration:
            raise error(len(lines), f"expected {expected}, found the end of the file (truncated?)") from None

    n, words = next_line("'Frames: <count>'")
    joined = " ".join(words).replace("Frames:", "Frames: ", 1).split()
    if len(joined) != 2 or joined[0] != "Frames:":
        raise error(n, f"expected 'Frames: <count>', found {' '.join(words)!r}")
    if not joined[1].lstrip("+-").isdigit():
        raise error(n, f"expected an integer frame count, found {joined[1]!r}")
    count = int(joined[1])
    if count <= 0:
        raise error(n, f"the file has {count} frames; a motion needs at least one")
    if count > MAX_FRAMES:
        raise error(n, f"the file says {count} frames, more than {MAX_FRAMES}; not a plausible capture")
    frames_line = n
    n, words = next_line("'Frame Time: <seconds>'")
    joined = " ".join(words).replace("Time:", "Time: ", 1).split()
    if len(joined) != 3 or joined[:2] != ["Frame", "Time:"]:
        raise error(n, f"expected 'Frame Time: <seconds>', found {' '.join(words)!r}")
    if not _NUMBER.fullmatch(joined[2]):
        raise error(n, f"expected a frame time in seconds, found {joined[2]!r}")
    frame_time = float(joined[2])
    if not frame_time > 0:
        raise error(n, f"expected a positive frame time, found {joined[2]!r}")
    low, high = FRAME_TIME_RANGE_S
    if not low <= frame_time <= high:
        raise error(
            n,
            f"frame time {joined[2]} s is outside {low:g}-{high:g} s per frame (milliseconds instead of seconds?); "
            "not a plausible capture",
        )
    if count * frame_time > MAX_DURATION_S:
        raise error(
            n, f"{count} frames of {joined[2]} s last {count * frame_time:.0f} s, more than {MAX_DURATION_S:.0f} s"
        )
    rows = list(it)
    if len(rows) < count:
        raise error(
            len(lines),
            f"expected {count} frames (Frames: at line {frames_line}) but the file ends after {len(rows)} (truncated?)",
        )
    if len(rows) > count:
        raise error(rows[count][0], f"Frames: at line {frames_line} says {count} frames but more frame lines follow")
    for n, words in rows:
        if len(words) != columns:
            raise error(n, f"expected {columns} values in a frame line (one per channel), found {len(words)}")
    try:
        values = np.array([w for _, words in rows for w in words], dtype=np.float64)
        if any("_" in w for _, words in rows for w in words):
            raise ValueError("a digit-group underscore")  # numpy reads "1_000" as 1000; a BVH writer never wrote it
    except ValueError:
        for n, words in rows:
            for word in words:
                if not _NUMBER.fullmatch(word) and word.lower().lstrip("+-") not in ("nan", "inf", "infinity"):
                    raise error(n, f"expected a number in the frame line, found {word!r}") from None
        raise  # unreachable: the loop finds the token numpy refused
    values = values.reshape(count, columns)
    finite = np.isfinite(values)
    if not finite.all():
        row, col = np.argwhere(~finite)[0]
        raise error(rows[row][0], f"expected finite values, found {rows[row][1][col]!r} (channel {col + 1})")
    too_big = np.abs(values) > MAX_MAGNITUDE
    if too_big.any():
        row, col = np.argwhere(too_big)[0]
        raise error(
            rows[row][0], f"value {rows[row][1][col]} (channel {col + 1}) is beyond {MAX_MAGNITUDE:g}; not plausible"
        )
    return values, frame_time


def read_bvh(path: str | os.PathLike[str], *, scale: float | str = 1.0) -> Motion:
    """Read and parse a BVH file; ``scale`` is a number or a unit name from :data:`UNIT_SCALES`."""
    path = Path(path)
    if isinstance(scale, str):
        if scale not in UNIT_SCALES:
            raise ValueError(f"unknown unit {scale!r}; expected a number or one of {', '.join(UNIT_SCALES)}")
        scale = UNIT_SCALES[scale]
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError as exc:
        raise BvhError(f"{path}: not a text file ({exc})") from None
    return parse_bvh(text, scale=scale, source=str(path))


# ----------------------------------------------------------------------------------------------- kinematics


def axis_rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    """Rotation matrices about ``axis`` ('X', 'Y' or 'Z') by ``degrees``, shape (..., 3, 3)."""
    angle = np.radians(np.asarray(degrees, dtype=np.float64))
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(c), np.zeros_like(c)
    if axis == "X":
        rows = ((one, zero, zero), (zero, c, -s), (zero, s, c))
    elif axis == "Y":
        rows = ((c, zero, s), (zero, one, zero), (-s, zero, c))
    elif axis == "Z":
        rows = ((c, -s, zero), (s, c, zero), (zero, zero, one))
    else:
        raise ValueError(f"unknown rotation axis {axis!r}; expected 'X', 'Y' or 'Z'")
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def local_transforms(motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """Every joint's rotation and translation relative to its parent in every frame.

    Returns
    -------
    rotations : ndarray, shape (frames, joints, 3, 3)
    translations : ndarray, shape (frames, joints, 3)
    """
    count = motion.frame_count
    rotations = np.broadcast_to(np.eye(3), (count, len(motion.joints), 3, 3)).copy()
    translations = np.broadcast_to(np.stack([j.offset for j in motion.joints]), (count, len(motion.joints), 3)).copy()
    for k, joint in enumerate(motion.joints):
        for c, channel in enumerate(joint.channels):
            values = motion.frames[:, joint.first_column + c]
            axis = "XYZ".index(channel[0])
            if channel in POSITION_CHANNELS:
                translations[:, k, axis] = values
            else:
                # Intrinsic order as listed: each later rotation acts in the frame the earlier ones made.
                rotations[:, k] = rotations[:, k] @ axis_rotation(channel[0], values)
    return rotations, translations


def forward_kinematics(motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """World positions and orientations of every joint in every frame (vectorised over frames).

    Returns
    -------
    positions : ndarray, shape (frames, joints, 3)
        In the file's axes, times ``motion.scale``.
    rotations : ndarray, shape (frames, joints, 3, 3)
        World orientation of each joint's frame.
    """
    local_r, local_t = local_transforms(motion)
    world_r = np.empty_like(local_r)
    world_p = np.empty_like(local_t)
    for k, joint in enumerate(motion.joints):
        if joint.parent < 0:
            world_r[:, k] = local_r[:, k]
            world_p[:, k] = local_t[:, k]
        else:
            parent_r = world_r[:, joint.parent]
            world_r[:, k] = parent_r @ local_r[:, k]
            world_p[:, k] = world_p[:, joint.parent] + np.einsum("fij,fj->fi", parent_r, local_t[:, k])
    return world_p, world_r


# ----------------------------------------------------------------------------------------------- writing


def format_bvh(joints: Sequence[Joint], frames: np.ndarray, frame_time: float, *, decimals: int = 4) -> str:
    """BVH text for a skeleton and its frames (lengths written as given: pass them in file units).

    Joints must be in parent-before-child order with children listed after their parent's channels, as
    :func:`parse_bvh` returns them; End Sites must be leaves. The output is deterministic (fixed decimals),
    so the same input gives byte-identical text.
    """
    frames = np.asarray(frames, dtype=np.float64)
    columns = sum(len(j.channels) for j in joints)
    if frames.ndim != 2 or frames.shape[1] != columns or frames.shape[0] == 0:
        raise ValueError(f"frames must have shape (>= 1, {columns}), got {frames.shape}")
    if not np.isfinite(frames).all():
        raise ValueError("frames contain non-finite values")
    children: dict[int, list[int]] = {k: [] for k in range(-1, len(joints))}
    for k, joint in enumerate(joints):
        children[joint.parent].append(k)
    if children[-1] != [0]:
        raise ValueError("the skeleton must have exactly one root, first")
    out = ["HIERARCHY"]

    def number(value: float) -> str:
        text = f"{value:.{decimals}f}"
        return "0." + "0" * decimals if text.lstrip("-").strip("0.") == "" else text

    def emit(k: int, depth: int) -> None:
        joint = joints[k]
        pad = "\t" * depth
        offset = " ".join(number(v) for v in joint.offset)
        if joint.end_site:
            out.extend([f"{pad}End Site", f"{pad}{{", f"{pad}\tOFFSET {offset}", f"{pad}}}"])
            return
        out.append(f"{pad}{'ROOT' if joint.parent < 0 else 'JOINT'} {joint.name}")
        out.append(f"{pad}{{")
        out.append(f"{pad}\tOFFSET {offset}")
        out.append(f"{pad}\tCHANNELS {len(joint.channels)} {' '.join(joint.channels)}")
        for child in children[k]:
            emit(child, depth + 1)
        out.append(f"{pad}}}")

    emit(0, 0)
    out += ["MOTION", f"Frames: {frames.shape[0]}", f"Frame Time: {frame_time:.7f}"]
    out += [" ".join(number(v) for v in row) for row in frames]
    return "\n".join(out) + "\n"
