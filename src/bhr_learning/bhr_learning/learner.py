"""Training a learning stage from a recorded bag, ROS-free: the work behind the ``learner`` CLI and node.

The bag of babbling (or exploration) goes in, the stage's files come out in a run folder; the command line is
:mod:`bhr_learning.learner_cli`, the node :mod:`bhr_learning.learner_node`.

- :func:`train_stage1`: :func:`bhr_learning.datasets.babbling_dataset` (rows of negative trial ids, the
  babbler's rests and ramps, dropped), then :func:`bhr_learning.stage1.learn_body_schema` (with the image
  rotation as ``view_extra`` when the bag has it); writes ``body_schema.yaml`` and ``babbling_data.csv``
  (:class:`BabblingTable`; :func:`write_babbling_data` / :func:`read_babbling_data`).
- :func:`train_stage2`: :func:`bhr_learning.stage2.learn_stage2` (imported only when used: it pulls in torch).

Each returns a summary with a one-paragraph ``summary`` text; progress goes to a :class:`Progress`.
See docs/design.md, "Stage 1: babbling to a body schema" and "Stage 2: exploration, limits, PONNET".
"""

from __future__ import annotations

import math
import os
import re
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bhr_driver.robot_model import JointSpec, RobotDescription
from bhr_learning import stage1
from bhr_learning.bags import BagError
from bhr_learning.datasets import ROTATION_COLUMN, Alignment, Dataset, DatasetError, babbling_dataset
from bhr_learning.stage1.babbling import session_trials

__all__ = [
    "BABBLING_DATA_VERSION",
    "DATA_FILE",
    "SCHEMA_FILE",
    "STAGES",
    "BabblingTable",
    "LearnerError",
    "Progress",
    "TrainingJob",
    "TrainingOptions",
    "check_bag",
    "describe_stage1",
    "describe_stage2",
    "load_babbling_rows",
    "load_sessions",
    "read_babbling_data",
    "train",
    "train_stage1",
    "train_stage2",
    "write_babbling_data",
]

STAGES = (1, 2)
DATA_FILE = "babbling_data.csv"
SCHEMA_FILE = "body_schema.yaml"
#: Version of the babbling_data.csv layout (its first comment line); files without the line are version 1.
#: 1: joints, x, y. 2: joints, x, y and an optional last column ``rotation``.
BABBLING_DATA_VERSION = 2


class LearnerError(RuntimeError):
    """Training cannot run: the message names the bag, topic or option that is wrong."""


@dataclass
class TrainingOptions:
    """Everything a training job needs besides the bag and the output folder (defaults = config/learner.yaml)."""

    seed: int = 0
    # stage 1
    readout: str = "auto"
    period_s: float = 0.125
    steps_per_trial: int | None = None
    joint_names: list[str] | None = None
    alignment: str = "nearest"
    tolerance_s: float = 0.05
    time_source: str = "header"
    namespace: str = "/"
    trial_topic: str = "babble/trial"
    robot_description: str = ""
    #: Further babbling sessions (bags) of the same robot, learned together with the first bag: the demo babbles
    #: again while the schema is undecided. Each bag's trials keep their own ids, shifted past the bags before.
    more_bags: list[str] = field(default_factory=list)
    # stage 2
    epochs: int = 1000
    hidden: int = 100


class Progress:
    """Turns the learners' progress callbacks into at most one line every ``period_s`` (and every message).

    Stage code reports either ``progress(done, total)`` or ``progress(message)``; both become a line for
    ``emit``. The latest line is kept for ``~/status``.
    """

    def __init__(self, emit: Callable[[str], None], period_s: float = 2.0) -> None:
        self._emit = emit
        self._period = period_s
        self._last = -math.inf
        self.latest = ""
        self._lock = threading.Lock()

    def line(self, text: str) -> None:
        """Always emitted (a phase change)."""
        with self._lock:
            self.latest = text
            self._last = time.monotonic()
        self._emit(text)

    def __call__(self, *args: Any) -> None:
        if len(args) == 2 and all(isinstance(a, int | np.integer) for a in args):
            # progress(done, total): stage 1's restarts
            done, total = int(args[0]), int(args[1])
            text = f"learning: {done}/{total}" + (f" ({100.0 * done / total:.0f} %)" if total else "")
            always = done >= total
        elif args and isinstance(args[0], int | np.integer):
            # progress(epoch, train_loss, validation_loss): stage 2's PONNET, once per epoch
            text = f"epoch {int(args[0])}" + "".join(f", {float(v):.4g}" for v in args[1:])
            always = False
        else:
            text = " ".join(str(a) for a in args)
            always = True  # a message marks a phase
        with self._lock:
            self.latest = text
            due = always or time.monotonic() - self._last >= self._period
            if due:
                self._last = time.monotonic()
        if due:
            self._emit(text)


# -- stage 1 ----------------------------------------------------------------------------------------
def check_bag(bag: str | os.PathLike[str]) -> Path:
    """``bag`` as a path that exists (LearnerError naming it otherwise)."""
    path = Path(bag)
    if not str(bag):
        raise LearnerError("no bag given")
    if not path.exists():
        raise LearnerError(f"bag {path} does not exist")
    return path


def _robot(robot_description: str) -> RobotDescription:
    """The robot description (``''`` = config/robot.yaml)."""
    try:
        return RobotDescription.load(robot_description or None)
    except (OSError, ValueError) as exc:
        raise LearnerError(f"robot description: {exc}") from exc


def _robot_joints(robot_description: str) -> list[JointSpec]:
    """The robot description's joints by servo id (``''`` = config/robot.yaml)."""
    return sorted(_robot(robot_description).joints, key=lambda j: j.servo_id)


def _motor_ids(joint_names: Sequence[str], robot_description: str) -> list[int]:
    ids = {j.name: j.servo_id for j in _robot_joints(robot_description)}
    unknown = [n for n in joint_names if n not in ids]
    if unknown:
        raise LearnerError(f"joint(s) {', '.join(unknown)} not in the robot description ({', '.join(ids)})")
    return [ids[n] for n in joint_names]


def load_babbling_rows(bag: str | os.PathLike[str], options: TrainingOptions) -> tuple[Dataset, BabblingTable]:
    """The stage 1 rows of a bag: the dataset and its babbling rows as a :class:`BabblingTable`.

    Raises
    ------
    LearnerError
        For a missing or unreadable bag, a missing topic (named), or no babbling rows.
    """
    path = check_bag(bag)
    names = options.joint_names or [j.name for j in _robot_joints(options.robot_description)]
    try:
        alignment = Alignment(options.alignment, options.tolerance_s)
        dataset = babbling_dataset(
            path,
            joint_names=names,
            period_s=options.period_s,
            steps_per_trial=options.steps_per_trial,
            alignment=alignment,
            trial_topic=options.trial_topic,
            namespace=options.namespace,
            time_source=options.time_source,
        )
    except (BagError, DatasetError, ValueError) as exc:
        raise LearnerError(str(exc)) from exc
    keep = dataset.groups >= 0  # negative ids: the babbler's rests and ramps, not babbling
    if not keep.any():
        raise LearnerError(f"{path}: no babbling rows (every row was dropped or outside a trial)\n{dataset.report}")
    return dataset, BabblingTable(dataset.columns, dataset.data[keep], dataset.groups[keep])


def load_sessions(bags: Sequence[str | os.PathLike[str]], options: TrainingOptions) -> tuple[BabblingTable, str]:
    """The babbling rows of one or more sessions as one table, and the text of each bag's dataset report.

    Trial ids stay distinct: each bag's ids are shifted past the largest id of the bags before it (the babbler
    numbers every session from 0), so the per-trial offsets and the folds of the readout never mix two
    sessions' trials.

    Raises
    ------
    LearnerError
        As :func:`load_babbling_rows`, naming the bag; or when the bags do not have the same columns.
    """
    tables, reports = [], []
    for bag in bags:
        dataset, table = load_babbling_rows(bag, options)
        if tables and table.columns != tables[0].columns:
            raise LearnerError(
                f"{bag}: columns {', '.join(table.columns)} differ from {bags[0]}'s {', '.join(tables[0].columns)}; "
                "learn sessions with the same joints and view topics together"
            )
        tables.append(table)
        reports.append(f"{Path(bag).resolve()}\n{dataset.report.format()}")
    rows = np.concatenate([t.rows for t in tables])
    trial = session_trials([t.trial for t in tables])
    return BabblingTable(tables[0].columns, rows, trial), "\n".join(reports)


@dataclass(frozen=True)
class BabblingTable:
    """``babbling_data.csv``: the stage 1 data matrix the body schema was learned from.

    Attributes
    ----------
    columns : tuple of str
        The matrix's columns: the joint names, the fixation point (``x``, ``y``), then, when the egomotion
        gave it, the image rotation (:data:`~bhr_learning.datasets.ROTATION_COLUMN`, rad).
    rows : (N, len(columns)) float array
    trial : (N,) int array
        Trial id of each row.
    comment : str
        Where the matrix came from (the bag, the motor ids, the dataset report).
    version : int
        Layout version (:data:`BABBLING_DATA_VERSION`).

    Raises
    ------
    ValueError
        When the shapes do not make one table, or there are not at least the two fixation columns.
    """

    columns: tuple[str, ...]
    rows: np.ndarray
    trial: np.ndarray
    comment: str = ""
    version: int = BABBLING_DATA_VERSION

    def __post_init__(self) -> None:
        shape = np.shape(self.rows)
        if len(shape) != 2 or shape[1] != len(self.columns) or len(self.trial) != shape[0]:
            raise ValueError(
                f"{shape} rows, {len(self.columns)} columns and {len(self.trial)} trial ids do not make one table"
            )
        if len(self.columns) - self.has_rotation < 2:
            raise ValueError(f"columns {', '.join(self.columns)}: expected the joints, then the fixation x, y")

    @property
    def has_rotation(self) -> bool:
        """Whether the last column is the image rotation."""
        return bool(self.columns) and self.columns[-1] == ROTATION_COLUMN

    @property
    def X(self) -> np.ndarray:  # noqa: N802  (the study's name for the data matrix)
        """``(N, n + 2)`` rows ``[q1..qn, x, y]``: the matrix :func:`bhr_learning.stage1.learn_body_schema` takes."""
        return self.rows[:, : len(self.columns) - self.has_rotation]

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The joint columns' names."""
        return self.columns[: len(self.columns) - self.has_rotation - 2]

    @property
    def fixation(self) -> np.ndarray:
        """``(N, 2)`` the fixation point (px)."""
        return self.X[:, -2:]

    @property
    def rotation(self) -> np.ndarray | None:
        """``(N,)`` the accumulated image rotation (rad), or None when the table has none."""
        return self.rows[:, -1] if self.has_rotation else None


def write_babbling_data(path: Path, columns: Sequence[str], rows: np.ndarray, trial: np.ndarray, header: str) -> None:
    """Write ``babbling_data.csv``: ``#`` comment lines (the version, then ``header``), then ``trial,<columns>``.

    Parameters
    ----------
    path : path
        The file to write.
    columns : sequence of str
        Column names of ``rows`` (see :class:`BabblingTable`: the joint names, the fixation point, then the
        image rotation when there is one).
    rows : (N, len(columns)) array
    trial : (N,) int array
    header : str
        Comment text (several lines allowed).

    Raises
    ------
    ValueError
        Naming the file, when the columns, rows and trial ids do not make a :class:`BabblingTable`.
    """
    rows = np.asarray(rows, dtype=float)
    try:
        BabblingTable(tuple(columns), rows, trial)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    comments = [f"babbling_data version {BABBLING_DATA_VERSION}", *header.splitlines()]
    table = np.column_stack([trial, rows])
    with open(path, "w") as f:
        f.write("".join(f"# {line}\n" for line in comments) + ",".join(["trial", *columns]) + "\n")
        np.savetxt(f, table, delimiter=",", fmt=["%d"] + ["%.6f"] * rows.shape[1])


def read_babbling_data(path: str | os.PathLike[str]) -> BabblingTable:
    """Read ``babbling_data.csv`` as :func:`write_babbling_data` wrote it.

    Raises
    ------
    ValueError
        Naming the file, when it has no ``trial,...`` header, a row of the wrong length or a value that is
        not a number, or was written in a newer layout.
    """
    path = Path(path)
    lines = path.read_text().splitlines()
    comments = [line[1:].strip() for line in lines if line.startswith("#")]
    body = [line for line in lines if line.strip() and not line.startswith("#")]
    version = 1  # files written before the version line had the same layout
    if comments and (match := re.fullmatch(r"babbling_data version (\d+)", comments[0])):
        version = int(match.group(1))
        comments = comments[1:]
    if version > BABBLING_DATA_VERSION:
        raise ValueError(f"{path}: babbling_data version {version}; this reader knows up to {BABBLING_DATA_VERSION}")
    if not body or body[0].split(",")[0] != "trial":
        raise ValueError(f"{path}: no header line 'trial,<columns>' after the comments")
    columns = tuple(body[0].split(",")[1:])
    try:
        table = np.loadtxt(body[1:], delimiter=",", ndmin=2).reshape(-1, len(columns) + 1)
    except ValueError as exc:
        raise ValueError(f"{path}: rows do not match the header's {len(columns) + 1} columns ({exc})") from None
    if version < 2 and columns[-1:] == (ROTATION_COLUMN,):
        raise ValueError(f"{path}: a {ROTATION_COLUMN} column in a version {version} file (it came in version 2)")
    try:
        return BabblingTable(columns, table[:, 1:], table[:, 0].astype(np.int64), "\n".join(comments), version)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def describe_stage1(result: Any) -> str:
    """One paragraph: the limbs, the readout that gave them and why, its separation, the clustering, the study's.

    Parameters
    ----------
    result : bhr_learning.stage1.Stage1Result
    """
    evidence = result.evidence
    chosen = result.readout
    quality = evidence.get(chosen, {})
    if result.limbs is None:
        parts = [f"Body schema: undecided (the {chosen} readout cannot tell the limbs apart)"]
    else:
        limbs = " and ".join(str(list(limb)) for limb in result.limbs)
        parts = [f"Body schema: {len(result.limbs)} limb(s) {limbs} from the {chosen} readout"]
    if all(k in quality for k in ("within", "between", "margin")):
        parts[0] += (
            f" (mean similarity within limbs {quality['within']:.2f}, between {quality['between']:.2f}, "
            f"margin {quality['margin']:.2f})"
        )
    why = evidence.get("readout", {}).get("why")
    if why:
        parts.append(f"Why this readout: {why}")
    other = [r for r in ("curvature", "effects") if r != chosen and "limbs" in evidence.get(r, {})]
    for r in other:
        parts.append(f"The {r} readout gives {' and '.join(str(list(m)) for m in evidence[r]['limbs'])}")
    clustering = evidence.get("clustering", {})
    if "k_silhouette" in clustering:
        parts.append(
            f"Fixation clusters: silhouette k = {clustering['k_silhouette']} (score "
            f"{clustering['silhouette_score']:.3f}; the study: k = 10, 0.386), singular values suggest "
            f"k = {clustering.get('k_singular_values')}"
        )
    lvqs = evidence.get("study", {}).get("LVQS", {})
    if "limbs_consensus" in lvqs:
        parts.append(
            "The study's readout (LVQS weight correlations) gives "
            f"{' and '.join(str(list(m)) for m in lvqs['limbs_consensus'])}, its best partners agreeing with the "
            f"babbling schedule's own joint correlations in {100 * lvqs['agreement_with_schedule']:.0f} % of rows"
        )
    parts.append(f"{evidence.get('rows', '?')} rows from {evidence.get('trials', '?')} trials")
    parts += [f"Warning: {w}" for w in evidence.get("warnings", [])]
    return ". ".join(parts) + "."


def train_stage1(
    bag: str | os.PathLike[str],
    out: str | os.PathLike[str],
    options: TrainingOptions | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Stage 1 from a babbling bag: writes ``out/body_schema.yaml`` and ``out/babbling_data.csv``.

    Returns
    -------
    dict
        ``stage``, ``bag``, ``out``, ``rows``, ``trials``, ``view`` (the view columns the schema was learned
        from: ``x``, ``y`` and ``rotation`` when the bag has it), ``limbs``, ``files`` and ``summary``.
    """
    options = options or TrainingOptions()
    progress = progress or Progress(lambda _line: None)
    start = time.monotonic()
    if options.readout not in stage1.AUTO_READOUTS:
        raise LearnerError(f"unknown readout {options.readout!r}; expected one of {', '.join(stage1.AUTO_READOUTS)}")
    bags = [bag, *options.more_bags]
    progress.line(f"stage 1: reading {', '.join(str(b) for b in bags)}")
    table, report = load_sessions(bags, options)
    trials = len(np.unique(table.trial))
    progress.line(f"stage 1: {len(table.rows)} rows from {trials} trials in {len(bags)} session(s)")
    for line in report.splitlines():
        progress.line(f"stage 1: {line.strip()}")
    motor_ids = _motor_ids(list(table.joint_names), options.robot_description)
    view = ["x", "y", ROTATION_COLUMN] if table.has_rotation else ["x", "y"]
    out_dir = Path(out)
    progress.line(
        f"stage 1: learning the body schema (seed {options.seed}, readout {options.readout}, view {', '.join(view)})"
    )
    try:
        result = stage1.learn_body_schema(
            table.X,
            table.trial,
            motor_ids,
            seed=options.seed,
            readout=options.readout,
            progress=progress,
            view_extra=table.rotation,
            limb_sizes=sorted({len(arm.joints) for arm in _robot(options.robot_description).arms.values()}) or None,
        )
    except ValueError as exc:
        raise LearnerError(f"stage 1: {exc}") from exc
    # Written only once the schema is learned: a failed run leaves no data file (or folder) behind.
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LearnerError(f"cannot create output folder {out_dir}: {exc}") from exc
    write_babbling_data(
        out_dir / DATA_FILE,
        table.columns,
        table.rows,
        table.trial,
        f"stage 1 data matrix from {len(bags)} session(s)\nmotor ids {motor_ids}\n{report}",
    )
    schema = out_dir / SCHEMA_FILE
    stage1.write_body_schema(result, schema)
    files = sorted(p.name for p in out_dir.iterdir())
    summary = describe_stage1(result)
    progress.line(f"stage 1: done in {time.monotonic() - start:.1f} s; wrote {schema}")
    return {
        "stage": 1,
        "bag": str(bag),
        "bags": [str(b) for b in bags],
        "out": str(out_dir),
        "rows": len(table.rows),
        "trials": int(trials),
        "view": view,
        "limbs": None if result.limbs is None else [list(map(int, limb)) for limb in result.limbs],
        "decided": result.decided,
        "files": files,
        "summary": summary,
    }


# -- stage 2 ----------------------------------------------------------------------------------------
def train_stage2(
    bag: str | os.PathLike[str],
    out: str | os.PathLike[str],
    options: TrainingOptions | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Stage 2 from an exploration bag through :func:`bhr_learning.stage2.learn_stage2`."""
    options = options or TrainingOptions()
    progress = progress or Progress(lambda _line: None)
    path = check_bag(bag)
    try:
        # Imported here: stage 2 pulls in torch (seconds), which stage 1 and the node's start-up do not need.
        from bhr_learning.stage2 import Stage2Error, learn_stage2
    except ImportError as exc:
        raise LearnerError(f"stage 2 is not available: cannot import bhr_learning.stage2.learn_stage2 ({exc})") from exc
    start = time.monotonic()
    progress.line(
        f"stage 2: training from {path} (seed {options.seed}, {options.epochs} epochs, {options.hidden} hidden)"
    )
    try:
        summary = learn_stage2(
            path,
            Path(out),
            seed=options.seed,
            epochs=options.epochs,
            hidden=options.hidden,
            progress=progress,
            namespace=options.namespace,
        )
    except (BagError, DatasetError, Stage2Error, ValueError) as exc:
        raise LearnerError(f"stage 2: {exc}") from exc
    progress.line(f"stage 2: done in {time.monotonic() - start:.1f} s; wrote {out}")
    return {"stage": 2, "bag": str(bag), "out": str(out), **summary, "summary": describe_stage2(summary)}


def describe_stage2(summary: dict[str, Any]) -> str:
    """One paragraph from :func:`bhr_learning.stage2.learn_stage2`'s summary."""
    samples = summary.get("samples", {})
    validation = summary.get("validation", {})
    forward = list(validation.get("forward_rmse_px", {}).values())
    inverse = list(validation.get("inverse_rmse_rad", {}).values())
    cycle = validation.get("cycle_error_px", {})
    parts = [
        f"stage 2: PONNET from {samples.get('kept', '?')} of {samples.get('frames', '?')} frames "
        f"(train {samples.get('train', '?')}, validation {samples.get('validation', '?')})"
    ]
    if forward:
        parts.append(f"forward RMSE {np.mean(forward):.2f} px (mean of {len(forward)} features)")
    if inverse:
        parts.append(f"inverse RMSE {np.mean(inverse):.3f} rad (mean of {len(inverse)} joints)")
    if "median" in cycle:
        parts.append(f"cycle error median {cycle['median']:.2f} px, p95 {cycle['p95']:.2f} px")
    parts.append(f"files in {summary.get('out_dir', '?')}")
    return "; ".join(parts) + "."


def train(stage: int, bag: str | os.PathLike[str], out: str | os.PathLike[str], **kwargs: Any) -> dict[str, Any]:
    """Train ``stage`` (1 or 2) from ``bag`` into ``out``; keyword arguments as :func:`train_stage1`/2."""
    if stage == 1:
        return train_stage1(bag, out, **kwargs)
    if stage == 2:
        return train_stage2(bag, out, **kwargs)
    raise LearnerError(f"unknown stage {stage!r}; expected 1 or 2")


# -- one job at a time ------------------------------------------------------------------------------
class TrainingJob:
    """Training jobs run one at a time in a worker thread, with the state ``~/status`` reports.

    Parameters
    ----------
    emit : callable
        Receives every progress line of a job (the node logs and publishes them).
    on_end : callable
        Called as ``on_end(state, text, trace)`` when a job ends: ``state`` is ``"succeeded"`` or ``"failed"``,
        ``text`` the result paragraph or the error with the time taken, ``trace`` the traceback of an
        unexpected exception (a bug in a learner) or None.
    """

    def __init__(self, emit: Callable[[str], None], on_end: Callable[[str, str, str | None], None]) -> None:
        self._emit = emit
        self._on_end = on_end
        self._lock = threading.Lock()
        self._worker: threading.Thread | None = None
        self._state = "idle"
        self._text = "no training job yet"
        self._progress: Progress | None = None
        self._started = 0.0

    @property
    def running(self) -> bool:
        return self._worker is not None and self._worker.is_alive()

    def start(self, stage: int, bag: str, out: Path, options: TrainingOptions) -> str:
        """Start training ``stage`` from ``bag`` into ``out``; returns what was started.

        Raises
        ------
        LearnerError
            When a job is already running (the message carries its status) or the bag does not exist.
        """
        with self._lock:
            if self.running:
                raise LearnerError(f"a job is already running: {self._status_text()}")
            for path in [bag, *options.more_bags] if stage == 1 else [bag]:
                check_bag(path)
            self._state = "running"
            self._text = f"stage {stage} from {bag} into {out}"
            self._started = time.monotonic()
            self._progress = Progress(self._emit)
            self._worker = threading.Thread(
                target=self._run, args=(stage, bag, out, options, self._progress), name="learner-job", daemon=True
            )
            self._worker.start()
        return f"started stage {stage} training from {bag} into {out}; poll ~/status"

    def _run(self, stage: int, bag: str, out: Path, options: TrainingOptions, progress: Progress) -> None:
        try:
            result = train(stage, bag, out, options=options, progress=progress)
        except LearnerError as exc:
            self._end("failed", str(exc), None)
        except Exception as exc:  # a bug in a learner: report it, keep the node up for the next job
            self._end("failed", f"{type(exc).__name__}: {exc}", traceback.format_exc())
        else:
            self._end("succeeded", result["summary"], None)

    def _end(self, state: str, text: str, trace: str | None) -> None:
        elapsed = time.monotonic() - self._started
        with self._lock:
            self._state, self._text = state, f"{text} ({elapsed:.1f} s)"
        self._on_end(state, self._text, trace)

    def _status_text(self) -> str:
        if self._state == "running":
            latest = self._progress.latest if self._progress is not None else ""
            return f"running: {self._text}, {time.monotonic() - self._started:.0f} s: {latest}"
        return f"{self._state}: {self._text}"

    def status(self) -> tuple[bool, str]:
        """Whether the last job finished and succeeded, and the status text.

        The text starts with ``idle``, ``running`` (with the latest progress line), ``succeeded`` (with the
        result paragraph) or ``failed`` (with the error).
        """
        with self._lock:
            return self._state == "succeeded", self._status_text()
