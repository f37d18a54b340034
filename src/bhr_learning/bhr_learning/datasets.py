"""Learning data from recorded bags, ROS-free: the matrices the three stages train on.

Each builder reads bags through :mod:`bhr_learning.bags` and returns a :class:`Dataset` (numpy arrays with
column names) and a :class:`DatasetReport` (what was kept, dropped and skipped):

- :func:`babbling_dataset` (stage 1): ``[q1..q6, x, y]`` with a trial id, one row per babbling period from each
  trial's start (``trial_topic``, default ``babble/trial``: an integer message whose ``data`` is the trial id,
  its bag time the start; or explicit ``trials``), from ``joint_states`` and ``egomotion/fixation``, and a
  ``rotation`` column from ``egomotion/rotation`` when the bag has it;
- :func:`exploration_dataset` (stage 2): one row per frame that saw every marker: joint angles, loads
  (effort) and ``[x, y, s]`` per colour (``markers``: ImageMarker, ``ns`` colour, ``position``, ``scale``);
- :func:`marker_trajectories` (stage 3): marker trajectories split at ``segment_topic`` (String: a motion's
  name starts a segment, an empty string ends it).

:class:`Alignment` to the row times: ``nearest``, ``linear`` (both samples around within ``tolerance_s``) or
``hold`` (latest at or before, at most ``tolerance_s`` old); a row without data is dropped and counted by
reason, never filled. Times are header stamps (``"header"``) or bag receive times (``"receive"``); headerless
topics use bag time, so record on the nodes' clock. See docs/design.md, "Experience on disk".
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bhr_learning.bags import BagError, BagReader

__all__ = [
    "ALIGNMENT_RULES",
    "ROTATION_COLUMN",
    "TIME_SOURCES",
    "Alignment",
    "Dataset",
    "DatasetError",
    "DatasetReport",
    "align",
    "babbling_dataset",
    "exploration_dataset",
    "exploration_visibility",
    "marker_trajectories",
]

ALIGNMENT_RULES = ("nearest", "linear", "hold")
#: The stage 1 column of the view's accumulated in-plane rotation (rad), when the bag has it.
ROTATION_COLUMN = "rotation"
TIME_SOURCES = ("header", "receive")


class DatasetError(RuntimeError):
    """A bag cannot give the requested dataset (a needed topic is missing, a type is wrong...)."""


def _choice(kind: str, value: str, valid: Sequence[str]) -> str:
    if value not in valid:
        raise ValueError(f"unknown {kind} {value!r}; expected one of {', '.join(valid)}")
    return value


@dataclass(frozen=True)
class Alignment:
    """How a stream is sampled at the row times.

    Attributes
    ----------
    rule : str
        ``"nearest"``, ``"linear"`` or ``"hold"`` (see the module docstring).
    tolerance_s : float
        Largest accepted distance between a row time and the sample(s) used, in seconds.
    """

    rule: str = "nearest"
    tolerance_s: float = 0.05

    def __post_init__(self) -> None:
        _choice("alignment rule", self.rule, ALIGNMENT_RULES)
        if not (math.isfinite(self.tolerance_s) and self.tolerance_s >= 0):
            raise ValueError(f"alignment tolerance_s must be a finite number >= 0, got {self.tolerance_s}")

    @property
    def tolerance_ns(self) -> int:
        return round(self.tolerance_s * 1e9)

    def describe(self) -> str:
        return f"{self.rule} within {self.tolerance_s:g} s"


def align(
    row_times: np.ndarray, times: np.ndarray, values: np.ndarray, alignment: Alignment
) -> tuple[np.ndarray, np.ndarray]:
    """Sample a stream at ``row_times`` by the alignment rule.

    Parameters
    ----------
    row_times : (n,) int array
        Times (ns) to sample at.
    times : (m,) int array
        Sample times (ns), ascending (ties allowed: the last of equal times is the one used).
    values : (m,) or (m, k) array
        Samples.
    alignment : Alignment
        Rule and tolerance.

    Returns
    -------
    out : (n,) or (n, k) float array
        Sampled values; NaN where ``valid`` is False.
    valid : (n,) bool array
        Whether the row had data within tolerance.
    """
    row_times = np.asarray(row_times, dtype=np.int64)
    times = np.asarray(times, dtype=np.int64)
    values = np.asarray(values, dtype=np.float64)
    squeeze = values.ndim == 1
    vals = values[:, None] if squeeze else values
    if len(times) != len(vals):
        raise ValueError(f"{len(times)} sample times but {len(vals)} samples")
    if np.any(np.diff(times) < 0):
        raise ValueError("sample times must be ascending")
    n, k = len(row_times), vals.shape[1]
    out = np.full((n, k), np.nan)
    valid = np.zeros(n, dtype=bool)
    if len(times) and n:
        tol = alignment.tolerance_ns
        after = np.searchsorted(times, row_times, side="right")  # times[after - 1] <= t < times[after]
        before = after - 1
        has_before = before >= 0
        has_after = after < len(times)
        b = np.clip(before, 0, len(times) - 1)
        a = np.clip(after, 0, len(times) - 1)
        d_before = np.where(has_before, row_times - times[b], np.iinfo(np.int64).max)
        d_after = np.where(has_after, times[a] - row_times, np.iinfo(np.int64).max)
        if alignment.rule == "hold":
            valid = d_before <= tol
            out[valid] = vals[b[valid]]
        elif alignment.rule == "nearest":
            use_before = d_before <= d_after
            pick = np.where(use_before, b, a)
            valid = np.minimum(d_before, d_after) <= tol
            out[valid] = vals[pick[valid]]
        else:  # linear
            exact = d_before == 0
            inner = ~exact & (d_before <= tol) & (d_after <= tol)
            out[exact] = vals[b[exact]]
            span = (times[a] - times[b]).astype(np.float64)
            w = np.divide(d_before, span, out=np.zeros(n), where=inner)[:, None]
            out[inner] = ((1 - w) * vals[b] + w * vals[a])[inner]
            valid = exact | inner
        # A NaN sample (say, a servo that reported no effort) is no data either.
        valid &= ~np.isnan(out).any(axis=1)
        out[~valid] = np.nan
    return (out[:, 0] if squeeze else out), valid


@dataclass
class DatasetReport:
    """What went into a dataset and what did not."""

    bag: Path
    kind: str
    candidates: int = 0
    kept: int = 0
    missing: collections.Counter[str] = field(default_factory=collections.Counter)
    skipped_messages: collections.Counter[str] = field(default_factory=collections.Counter)
    notes: list[str] = field(default_factory=list)

    @property
    def dropped(self) -> int:
        return self.candidates - self.kept

    def format(self) -> str:
        lines = [f"{self.kind} from {self.bag}: kept {self.kept} of {self.candidates} rows, dropped {self.dropped}"]
        lines += [f"  dropped for {reason}: {n} rows" for reason, n in sorted(self.missing.items())]
        lines += [f"  skipped message(s) {what}: {n}" for what, n in sorted(self.skipped_messages.items())]
        lines += [f"  {note}" for note in self.notes]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.format()


@dataclass(frozen=True)
class Dataset:
    """Rows of a learning stage: ``data[i]`` at ``stamps_ns[i]`` in group ``groups[i]``.

    Attributes
    ----------
    data : (n, k) float64 array
    columns : tuple of str
        Names of the k columns.
    stamps_ns : (n,) int64 array
        Row times.
    groups : (n,) int64 array
        Trial id (stage 1), 0 (stage 2) or segment index (stage 3).
    group_names : dict
        Group id -> name (stage 3's motion names; empty otherwise).
    report : DatasetReport
    """

    data: np.ndarray
    columns: tuple[str, ...]
    stamps_ns: np.ndarray
    groups: np.ndarray
    group_names: dict[int, str]
    report: DatasetReport

    def __len__(self) -> int:
        return len(self.data)

    def column(self, name: str) -> np.ndarray:
        """One column by name."""
        return self.data[:, self._index(name)]

    def select(self, names: Iterable[str]) -> np.ndarray:
        """Several columns by name, in the given order."""
        return self.data[:, [self._index(n) for n in names]]

    def _index(self, name: str) -> int:
        try:
            return self.columns.index(name)
        except ValueError:
            raise KeyError(f"no column {name!r}; columns: {', '.join(self.columns)}") from None


# -- reading streams out of a bag -------------------------------------------------------------------
def _topic(name: str, namespace: str) -> str:
    if name.startswith("/"):
        return name
    return f"{namespace.rstrip('/')}/{name}" if namespace.strip("/") else f"/{name}"


def _stamp(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _open(bag: str | Path | BagReader) -> tuple[BagReader, bool]:
    if isinstance(bag, BagReader):
        return bag, False
    return BagReader(bag), True


def _require(reader: BagReader, topics: Iterable[str], expected: dict[str, tuple[str, ...]] | None = None) -> None:
    try:
        reader.require(topics)
    except BagError as exc:
        raise DatasetError(str(exc)) from None
    for topic, types in (expected or {}).items():
        got = reader.topics[topic].msgtype
        if got not in types:
            raise DatasetError(f"{reader.path}: topic {topic} is {got}; expected {' or '.join(types)}")


def _decoded(reader: BagReader, topic: str, report: DatasetReport) -> Iterable[tuple[Any, Any]]:
    before = reader.skipped[topic]
    yield from reader.decoded([topic], skip_errors=True)
    if reader.skipped[topic] > before:
        report.skipped_messages[f"on {topic} that do not decode"] += reader.skipped[topic] - before


@dataclass
class _JointSeries:
    times: np.ndarray
    position: np.ndarray
    effort: np.ndarray


def _joint_series(
    reader: BagReader, topic: str, names: Sequence[str], time_source: str, report: DatasetReport
) -> dict[str, _JointSeries]:
    """Per joint: the samples of the messages that carried it (partial messages are normal)."""
    samples: dict[str, list[tuple[int, float, float]]] = {n: [] for n in names}
    for raw, msg in _decoded(reader, topic, report):
        t = _stamp(msg) if time_source == "header" else raw.timestamp
        msg_names = list(msg.name)
        position = np.asarray(msg.position, dtype=float)
        effort = np.asarray(msg.effort, dtype=float)
        if len(position) != len(msg_names) or (len(effort) and len(effort) != len(msg_names)):
            report.skipped_messages[f"on {topic} with names/position/effort of different lengths"] += 1
            continue
        for i, name in enumerate(msg_names):
            if name in samples:
                samples[name].append((t, position[i], effort[i] if len(effort) else math.nan))
    series = {}
    for name, items in samples.items():
        arr = np.array(items, dtype=float).reshape(-1, 3)
        order = np.argsort(arr[:, 0], kind="stable")
        times = np.array([items[i][0] for i in order], dtype=np.int64)
        series[name] = _JointSeries(times, arr[order, 1], arr[order, 2])
    never = [n for n, s in series.items() if len(s.times) == 0]
    if never:
        raise DatasetError(f"{reader.path}: no {topic} message carries joint(s) {', '.join(never)}")
    return series


def _stamped_series(
    reader: BagReader,
    topic: str,
    time_source: str,
    report: DatasetReport,
    fields: Callable[[Any], Sequence[float]],
    width: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Times ``(m,)`` and ``fields(msg)`` ``(m, width)`` of a stamped topic's messages, in time order."""
    times, rows = [], []
    for raw, msg in _decoded(reader, topic, report):
        times.append(_stamp(msg) if time_source == "header" else raw.timestamp)
        rows.append([float(v) for v in fields(msg)])
    order = np.argsort(np.array(times, dtype=np.int64), kind="stable")
    values = np.array(rows, dtype=float).reshape(len(rows), width)
    return np.array(times, dtype=np.int64)[order], values[order]


def _marker_frames(
    reader: BagReader,
    topic: str,
    colours: Sequence[str],
    time_source: str,
    report: DatasetReport,
    lost_frames: bool = False,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Frame times and, per colour, ``[x, y, s]`` per frame (NaN where that colour was not seen).

    ``lost_frames``: a frame whose markers were all lost (only REMOVE messages, the tracker's "lost") is a frame
    too; by default only frames with at least one marker seen are.
    """
    frames: dict[int, dict[str, tuple[float, float, float]]] = {}
    frame_time: dict[int, int] = {}
    for raw, msg in _decoded(reader, topic, report):
        stamp = _stamp(msg)
        removed = lost_frames and int(msg.action) == 1 and msg.ns in colours  # ImageMarker.REMOVE: lost
        if int(msg.action) != 0 and not removed:  # ImageMarker.ADD; REMOVE carries no observation
            report.skipped_messages[f"on {topic} with action other than ADD"] += 1
            continue
        if msg.ns not in colours:
            report.skipped_messages[f"on {topic} with ns {msg.ns!r} (not one of {', '.join(colours)})"] += 1
            continue
        seen = frames.setdefault(stamp, {})
        frame_time.setdefault(stamp, stamp if time_source == "header" else raw.timestamp)
        if removed:
            continue
        if msg.ns in seen:
            report.skipped_messages[f"on {topic}: a second {msg.ns} marker in one frame (first kept)"] += 1
            continue
        seen[msg.ns] = (float(msg.position.x), float(msg.position.y), float(msg.scale))
    stamps = sorted(frames, key=lambda s: frame_time[s])
    times = np.array([frame_time[s] for s in stamps], dtype=np.int64)
    features = {
        c: np.array([frames[s].get(c, (math.nan,) * 3) for s in stamps], dtype=float).reshape(-1, 3) for c in colours
    }
    return times, features


def _events(reader: BagReader, topic: str, report: DatasetReport, kind: type) -> list[tuple[int, Any]]:
    events = []
    for raw, msg in _decoded(reader, topic, report):
        value = getattr(msg, "data", None)
        if not isinstance(value, kind) and not (kind is int and isinstance(value, np.integer)):
            raise DatasetError(f"{reader.path}: {topic} messages ({raw.msgtype}) have no {kind.__name__} field 'data'")
        events.append((raw.timestamp, kind(value)))
    events.sort(key=lambda e: e[0])
    return events


def _default_joint_names() -> list[str]:
    from bhr_driver.robot_model import RobotDescription

    robot = RobotDescription.load()
    return [j.name for j in sorted(robot.joints, key=lambda j: j.servo_id)]


def _joint_columns(
    series: dict[str, _JointSeries], rows: np.ndarray, alignment: Alignment, topic: str, field_name: str
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    out = np.full((len(rows), len(series)), np.nan)
    missing = {}
    for j, (name, s) in enumerate(series.items()):
        values = s.position if field_name == "position" else s.effort
        keep = ~np.isnan(values)
        out[:, j], ok = align(rows, s.times[keep], values[keep], alignment)
        missing[f"no {topic} {field_name} of {name} ({alignment.describe()})"] = ~ok
    return out, missing


def _finish(
    report: DatasetReport,
    rows: np.ndarray,
    blocks: list[np.ndarray],
    missing: dict[str, np.ndarray],
    columns: Sequence[str],
    groups: np.ndarray,
    group_names: dict[int, str] | None = None,
) -> Dataset:
    bad = np.zeros(len(rows), dtype=bool)
    for reason, mask in missing.items():
        if mask.any():
            report.missing[reason] += int(mask.sum())
        bad |= mask
    data = np.hstack(blocks) if blocks else np.zeros((len(rows), 0))
    keep = ~bad
    report.candidates += len(rows)
    report.kept += int(keep.sum())
    return Dataset(
        np.ascontiguousarray(data[keep]),
        tuple(columns),
        rows[keep].astype(np.int64),
        groups[keep].astype(np.int64),
        dict(group_names or {}),
        report,
    )


# -- stage 1 ----------------------------------------------------------------------------------------
def babbling_dataset(
    bag: str | Path | BagReader,
    *,
    joint_names: Sequence[str] | None = None,
    period_s: float = 0.125,
    steps_per_trial: int | None = None,
    alignment: Alignment = Alignment("nearest", 0.05),
    trial_topic: str = "babble/trial",
    trials: Sequence[tuple[int, int]] | None = None,
    joint_topic: str = "joint_states",
    fixation_topic: str = "egomotion/fixation",
    rotation_topic: str | None = "egomotion/rotation",
    namespace: str = "/",
    time_source: str = "header",
) -> Dataset:
    """Stage 1 data matrix: one row ``[q1..q6, x, y(, rotation)]`` per babbling step, with the trial id as group.

    Parameters
    ----------
    bag : path or BagReader
        The recorded babbling session.
    joint_names : sequence of str, optional
        Joint columns in order; default the robot description's joints by servo id (q1..q6).
    period_s : float
        Babbling period T: steps are ``start + k T`` within each trial.
    steps_per_trial : int, optional
        At most this many steps per trial (the study: 100); default until the next trial starts.
    alignment : Alignment
        How joint states and fixation points are sampled at the step times.
    trial_topic : str
        Integer-valued topic (``data`` = trial id) marking trial starts; ignored when ``trials`` is given.
    trials : sequence of (trial id, start ns), optional
        Explicit trial starts on the bag's timeline.
    joint_topic, fixation_topic : str
        Topic names (relative names are taken in ``namespace``).
    rotation_topic : str or None
        geometry_msgs/Vector3Stamped topic whose ``vector.z`` is the view's accumulated in-plane rotation
        (rad), sampled like the fixation. Optional: a bag without it (older bags, a robot whose egomotion
        does not publish it) gives no ``rotation`` column, and the report says so. None: never read.
    namespace : str
        Namespace of the robot's topics.
    time_source : str
        ``"header"`` (stamps) or ``"receive"`` (bag times) for joint states and fixation points.

    Returns
    -------
    Dataset
        Columns ``[*joint_names, "x", "y"]``, then ``"rotation"`` when the bag has ``rotation_topic``.
    """
    _choice("time source", time_source, TIME_SOURCES)
    if not period_s > 0:
        raise ValueError(f"period_s must be > 0, got {period_s}")
    if steps_per_trial is not None and steps_per_trial < 1:
        raise ValueError(f"steps_per_trial must be >= 1, got {steps_per_trial}")
    names = list(joint_names) if joint_names is not None else _default_joint_names()
    reader, owned = _open(bag)
    try:
        report = DatasetReport(reader.path, "stage 1 babbling")
        jt, ft = _topic(joint_topic, namespace), _topic(fixation_topic, namespace)
        needed = [jt, ft] + ([] if trials is not None else [_topic(trial_topic, namespace)])
        _require(
            reader,
            needed,
            {jt: ("sensor_msgs/msg/JointState",), ft: ("geometry_msgs/msg/PointStamped",)},
        )
        if trials is None:
            starts = [(value, t) for t, value in _events(reader, _topic(trial_topic, namespace), report, int)]
        else:
            starts = sorted(((int(i), int(t)) for i, t in trials), key=lambda s: s[1])
        if not starts:
            raise DatasetError(f"{reader.path}: no trial starts (topic {trial_topic} or trials=)")
        series = _joint_series(reader, jt, names, time_source, report)
        fix_t, fix_xy = _stamped_series(reader, ft, time_source, report, lambda m: (m.point.x, m.point.y), 2)
        data_end = min(min(s.times[-1] for s in series.values()), fix_t[-1] if len(fix_t) else 0)
        period = round(period_s * 1e9)
        rows, groups = [], []
        for k, (trial_id, start) in enumerate(starts):
            end = starts[k + 1][1] if k + 1 < len(starts) else data_end + 1
            count = max(0, -(-(end - start) // period))
            if steps_per_trial is not None:
                count = min(count, steps_per_trial)
            rows.append(start + period * np.arange(count, dtype=np.int64))
            groups.append(np.full(count, trial_id, dtype=np.int64))
        row_t = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
        group = np.concatenate(groups) if groups else np.zeros(0, dtype=np.int64)
        q, missing = _joint_columns(series, row_t, alignment, jt, "position")
        xy, ok = align(row_t, fix_t, fix_xy, alignment)
        missing[f"no {ft} ({alignment.describe()})"] = ~ok
        blocks, columns = [q, xy], [*names, "x", "y"]
        rt = _topic(rotation_topic, namespace) if rotation_topic else None
        if rt is not None and rt in reader.topics and reader.topics[rt].count > 0:
            _require(reader, [rt], {rt: ("geometry_msgs/msg/Vector3Stamped",)})
            rot_t, rot_z = _stamped_series(reader, rt, time_source, report, lambda m: (m.vector.z,), 1)
            rotation, ok = align(row_t, rot_t, rot_z, alignment)
            missing[f"no {rt} ({alignment.describe()})"] = ~ok
            blocks.append(rotation)
            columns.append(ROTATION_COLUMN)
            report.notes.append(f"image rotation from {rt}")
        elif rt is not None:
            report.notes.append(f"no {rt} in the bag: no rotation column (the view is the fixation shift only)")
        report.notes.append(f"{len(starts)} trials, steps every {period_s:g} s, alignment {alignment.describe()}")
        return _finish(report, row_t, blocks, missing, columns, group)
    finally:
        if owned:
            reader.close()


# -- stage 2 ----------------------------------------------------------------------------------------
def _joints_and_frames(
    reader: BagReader,
    report: DatasetReport,
    names: Sequence[str],
    colours: Sequence[str],
    jt: str,
    mt: str,
    time_source: str,
    lost_frames: bool = False,
) -> tuple[str, dict[str, _JointSeries], np.ndarray, dict[str, np.ndarray]]:
    """Stage 2's streams: the joint series of ``jt`` and the marker frames of ``mt`` (types checked)."""
    _require(reader, [jt, mt], {jt: ("sensor_msgs/msg/JointState",), mt: ("visualization_msgs/msg/ImageMarker",)})
    series = _joint_series(reader, jt, names, time_source, report)
    frame_t, features = _marker_frames(reader, mt, colours, time_source, report, lost_frames)
    return jt, series, frame_t, features


def exploration_dataset(
    bag: str | Path | BagReader,
    *,
    joint_names: Sequence[str] | None = None,
    colours: Sequence[str] = ("red", "green"),
    alignment: Alignment = Alignment("nearest", 0.05),
    joint_topic: str = "joint_states",
    marker_topic: str = "markers",
    namespace: str = "/",
    time_source: str = "header",
) -> Dataset:
    """Stage 2 data: per camera frame that saw every marker, joint angles, loads and marker features.

    Returns
    -------
    Dataset
        Columns ``[*joint_names, effort_<joint>..., x_<colour>, y_<colour>, s_<colour>...]``: angles in rad,
        loads as the driver reports them (fraction of maximum torque), marker centroid px and size.
    """
    _choice("time source", time_source, TIME_SOURCES)
    names = list(joint_names) if joint_names is not None else _default_joint_names()
    reader, owned = _open(bag)
    try:
        report = DatasetReport(reader.path, "stage 2 exploration")
        jt, series, frame_t, features = _joints_and_frames(
            reader, report, names, colours, _topic(joint_topic, namespace), _topic(marker_topic, namespace), time_source
        )
        q, missing = _joint_columns(series, frame_t, alignment, jt, "position")
        load, missing_load = _joint_columns(series, frame_t, alignment, jt, "effort")
        missing.update(missing_load)
        for colour in colours:
            missing[f"no {colour} marker in the frame"] = np.isnan(features[colour]).any(axis=1)
        columns = [*names, *(f"effort_{n}" for n in names)]
        columns += [f"{axis}_{c}" for c in colours for axis in ("x", "y", "s")]
        blocks = [q, load, *(features[c] for c in colours)]
        report.notes.append(f"{len(frame_t)} frames with markers, alignment {alignment.describe()}")
        return _finish(report, frame_t, blocks, missing, columns, np.zeros(len(frame_t), dtype=np.int64))
    finally:
        if owned:
            reader.close()


def exploration_visibility(
    bag: str | Path | BagReader,
    *,
    joint_names: Sequence[str] | None = None,
    colours: Sequence[str] = ("red", "green"),
    alignment: Alignment = Alignment("nearest", 0.05),
    joint_topic: str = "joint_states",
    marker_topic: str = "markers",
    namespace: str = "/",
    time_source: str = "header",
) -> Dataset:
    """Which poses lost which hand: per camera frame with joint states, the joint angles and, per colour, 1.0
    where the marker was seen and 0.0 where it was lost (the tracker's REMOVE, or no message for it in the frame).

    Frames whose markers were all lost count (unlike :func:`exploration_dataset`, which keeps only the frames
    that saw every marker); rows drop only where a joint state is missing.

    Returns
    -------
    Dataset
        Columns ``[*joint_names, seen_<colour>...]``.
    """
    _choice("time source", time_source, TIME_SOURCES)
    names = list(joint_names) if joint_names is not None else _default_joint_names()
    reader, owned = _open(bag)
    try:
        report = DatasetReport(reader.path, "stage 2 visibility")
        topics = _topic(joint_topic, namespace), _topic(marker_topic, namespace)
        jt, series, frame_t, features = _joints_and_frames(reader, report, names, colours, *topics, time_source, True)
        q, missing = _joint_columns(series, frame_t, alignment, jt, "position")
        seen = [(~np.isnan(features[c]).any(axis=1)).astype(np.float64)[:, None] for c in colours]
        report.notes.append(f"{len(frame_t)} camera frames, alignment {alignment.describe()}")
        columns = [*names, *(f"seen_{c}" for c in colours)]
        return _finish(report, frame_t, [q, *seen], missing, columns, np.zeros(len(frame_t), dtype=np.int64))
    finally:
        if owned:
            reader.close()


# -- stage 3 ----------------------------------------------------------------------------------------
def marker_trajectories(
    bag: str | Path | BagReader,
    *,
    colours: Sequence[str] = ("red", "green"),
    segment_topic: str | None = "imitation/motion",
    marker_topic: str = "markers",
    namespace: str = "/",
    time_source: str = "header",
) -> Dataset:
    """Stage 3 data: the executed marker trajectory, one row per frame that saw every marker.

    Parameters
    ----------
    segment_topic : str or None
        ``std_msgs/msg/String`` topic whose messages start a segment named by ``data`` (an empty string ends
        the current one); rows outside any segment are dropped and counted. None: one segment ``"all"``.

    Returns
    -------
    Dataset
        Columns ``[x_<colour>, y_<colour>, s_<colour>...]``; ``groups`` = segment index, ``group_names`` =
        motion names.
    """
    _choice("time source", time_source, TIME_SOURCES)
    reader, owned = _open(bag)
    try:
        report = DatasetReport(reader.path, "stage 3 marker trajectories")
        mt = _topic(marker_topic, namespace)
        needed = [mt] + ([_topic(segment_topic, namespace)] if segment_topic else [])
        _require(reader, needed, {mt: ("visualization_msgs/msg/ImageMarker",)})
        frame_t, features = _marker_frames(reader, mt, colours, time_source, report)
        missing = {f"no {c} marker in the frame": np.isnan(features[c]).any(axis=1) for c in colours}
        groups = np.zeros(len(frame_t), dtype=np.int64)
        names: dict[int, str] = {0: "all"}
        if segment_topic:
            events = _events(reader, _topic(segment_topic, namespace), report, str)
            names = {}
            groups[:] = -1
            index = -1
            for k, (start, name) in enumerate(events):
                if not name:
                    continue
                index += 1
                names[index] = name
                end = events[k + 1][0] if k + 1 < len(events) else np.iinfo(np.int64).max
                groups[(frame_t >= start) & (frame_t < end)] = index
            missing["frames outside any segment"] = groups < 0
        columns = [f"{axis}_{c}" for c in colours for axis in ("x", "y", "s")]
        return _finish(report, frame_t, [features[c] for c in colours], missing, columns, groups, names)
    finally:
        if owned:
            reader.close()
