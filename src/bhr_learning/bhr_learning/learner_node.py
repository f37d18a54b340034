"""The ``learner``: trains a stage from a recorded bag, as a command-line tool or as a ROS node with a service.

Stage 1 and stage 2 of the pipeline end here: the bag the recorder wrote during babbling (or exploration)
goes in, the stage's files come out in a run folder.

Command line (a subcommand first)
    ``learner stage1 --bag BAG --out DIR [--seed N] [--readout NAME] [...]``: the stage 1 data matrix from
    the bag (:func:`bhr_learning.datasets.babbling_dataset`: one row ``[q1..q6, x, y]`` per babbling step, on
    the trial boundaries of ``babble/trial``; rows of negative trial ids -- the babbler's rests and ramps --
    are dropped), then :func:`bhr_learning.stage1.learn_body_schema`. Writes ``DIR/body_schema.yaml`` (limbs
    as lists of motor ids, with the evidence), whatever else stage 1 writes beside it, and
    ``DIR/babbling_data.csv`` (the data matrix with its trial ids, so a result can be re-derived without the
    bag). Prints progress lines and a one-paragraph result.
    ``learner stage2 --bag BAG --out DIR [--seed N] [--epochs N] [--hidden N]``:
    :func:`bhr_learning.stage2.learn_stage2` (imported only when used).
    Exit status 0 on success, 1 on an error (a missing or unreadable bag, a missing topic: one line naming
    it), 2 on a usage error.

Node (no subcommand: ``learner --ros-args ...``, node name ``learner``)
    ``~/train`` (std_srvs/Trigger) starts a training job from the bag named by parameter ``bag`` for the
    stage named by ``stage`` (1 or 2) into ``out``, with the other parameters as the CLI options, and
    answers at once: success = the job started (false, with the reason, when a job is already running or
    the bag does not exist). The job runs in a worker thread and logs its progress.
    ``~/status`` (std_srvs/Trigger) reports the last job: success = it finished and succeeded; the message
    starts with ``idle``, ``running``, ``succeeded`` or ``failed`` and carries the latest progress line or
    the result paragraph (or the error).
    Why start-and-poll instead of a service that answers when training is done: a Trigger call that takes
    minutes blocks its caller and times out clients, and answering late needs a MultiThreadedExecutor,
    which busy-spins under sim time (docs/design.md). Here every callback returns at once and the
    single-threaded executor keeps parameters and services answering while the worker trains.
    Parameters are read when ``~/train`` is called, so they can be changed between jobs.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["LearnerError", "TrainingOptions", "main", "train", "train_stage1", "train_stage2"]

STAGES = (1, 2)
DATA_FILE = "babbling_data.csv"
SCHEMA_FILE = "body_schema.yaml"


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
def _check_bag(bag: str | os.PathLike[str]) -> Path:
    path = Path(bag)
    if not str(bag):
        raise LearnerError("no bag given")
    if not path.exists():
        raise LearnerError(f"bag {path} does not exist")
    return path


def _motor_ids(joint_names: Sequence[str], robot_description: str) -> list[int]:
    from bhr_driver.robot_model import RobotDescription

    try:
        robot = RobotDescription.load(robot_description or None)
    except (OSError, ValueError) as exc:
        raise LearnerError(f"robot description: {exc}") from exc
    ids = {j.name: j.servo_id for j in robot.joints}
    unknown = [n for n in joint_names if n not in ids]
    if unknown:
        raise LearnerError(f"joint(s) {', '.join(unknown)} not in the robot description ({', '.join(ids)})")
    return [ids[n] for n in joint_names]


def _default_joints(robot_description: str) -> list[str]:
    from bhr_driver.robot_model import RobotDescription

    try:
        robot = RobotDescription.load(robot_description or None)
    except (OSError, ValueError) as exc:
        raise LearnerError(f"robot description: {exc}") from exc
    return [j.name for j in sorted(robot.joints, key=lambda j: j.servo_id)]


def load_babbling_rows(bag: str | os.PathLike[str], options: TrainingOptions) -> tuple[Any, np.ndarray, np.ndarray]:
    """The stage 1 rows of a bag: the dataset, ``rows`` (N, n+2) and ``trial`` (N,), babbling rows only.

    Raises
    ------
    LearnerError
        For a missing or unreadable bag, a missing topic (named), or no babbling rows.
    """
    from bhr_learning.bags import BagError
    from bhr_learning.datasets import Alignment, DatasetError, babbling_dataset

    path = _check_bag(bag)
    names = options.joint_names or _default_joints(options.robot_description)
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
    rows = dataset.data[keep]
    trial = dataset.groups[keep]
    if len(rows) == 0:
        raise LearnerError(f"{path}: no babbling rows (every row was dropped or outside a trial)\n{dataset.report}")
    return dataset, rows, trial


def write_babbling_data(path: Path, columns: Sequence[str], rows: np.ndarray, trial: np.ndarray, header: str) -> None:
    """The stage 1 data matrix as CSV (``#`` comment lines first, then ``trial,<columns>``)."""
    comments = "\n".join(f"# {line}" for line in header.splitlines())
    table = np.column_stack([trial, rows])
    with open(path, "w") as f:
        f.write(comments + "\n" + ",".join(["trial", *columns]) + "\n")
        np.savetxt(f, table, delimiter=",", fmt=["%d"] + ["%.6f"] * rows.shape[1])


def describe_stage1(result: Any) -> str:
    """One paragraph: the limbs, the readout that gave them and why, its separation, the clustering, the study's.

    Parameters
    ----------
    result : bhr_learning.stage1.Stage1Result
    """
    evidence = result.evidence
    chosen = result.readout
    limbs = " and ".join(str(list(limb)) for limb in result.limbs)
    quality = evidence.get(chosen, {})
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
        ``stage``, ``bag``, ``out``, ``rows``, ``trials``, ``limbs``, ``files`` and ``summary`` (the paragraph).
    """
    options = options or TrainingOptions()
    progress = progress or Progress(lambda _line: None)
    start = time.monotonic()
    from bhr_learning import stage1

    if options.readout not in stage1.AUTO_READOUTS:
        raise LearnerError(f"unknown readout {options.readout!r}; expected one of {', '.join(stage1.AUTO_READOUTS)}")
    progress.line(f"stage 1: reading {bag}")
    dataset, rows, trial = load_babbling_rows(bag, options)
    trials = len(np.unique(trial))
    progress.line(f"stage 1: {len(rows)} rows from {trials} trials ({dataset.report.dropped} dropped)")
    for line in dataset.report.format().splitlines()[1:]:
        progress.line(f"stage 1: {line.strip()}")
    motor_ids = _motor_ids(list(dataset.columns[:-2]), options.robot_description)
    out_dir = Path(out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LearnerError(f"cannot create output folder {out_dir}: {exc}") from exc
    write_babbling_data(
        out_dir / DATA_FILE,
        dataset.columns,
        rows,
        trial,
        f"stage 1 data matrix from {Path(bag).resolve()}\nmotor ids {motor_ids}\n{dataset.report.format()}",
    )
    progress.line(f"stage 1: learning the body schema (seed {options.seed}, readout {options.readout})")
    try:
        result = stage1.learn_body_schema(
            rows, trial, motor_ids, seed=options.seed, readout=options.readout, progress=progress
        )
    except ValueError as exc:
        raise LearnerError(f"stage 1: {exc}") from exc
    schema = out_dir / SCHEMA_FILE
    stage1.write_body_schema(result, schema)
    files = sorted(p.name for p in out_dir.iterdir())
    summary = describe_stage1(result)
    progress.line(f"stage 1: done in {time.monotonic() - start:.1f} s; wrote {schema}")
    return {
        "stage": 1,
        "bag": str(bag),
        "out": str(out_dir),
        "rows": len(rows),
        "trials": int(trials),
        "limbs": [list(map(int, limb)) for limb in result.limbs],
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
    path = _check_bag(bag)
    try:
        # Imported here: stage 2 pulls in torch (seconds), which stage 1 and the node's start-up do not need.
        from bhr_learning.stage2 import Stage2Error, learn_stage2
    except ImportError as exc:
        raise LearnerError(f"stage 2 is not available: cannot import bhr_learning.stage2.learn_stage2 ({exc})") from exc
    from bhr_learning.bags import BagError
    from bhr_learning.datasets import DatasetError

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


# -- command line -----------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    from bhr_learning.datasets import ALIGNMENT_RULES, TIME_SOURCES

    parser = argparse.ArgumentParser(
        prog="learner",
        description="Train a learning stage from a recorded bag. Without a subcommand (learner --ros-args ...) it "
        "runs as the ROS node 'learner' with the services ~/train and ~/status.",
    )
    sub = parser.add_subparsers(dest="stage", required=True, metavar="{stage1,stage2}")
    s1 = sub.add_parser("stage1", help="body schema from a babbling bag (writes body_schema.yaml)")
    s2 = sub.add_parser("stage2", help="limits and PONNET from an exploration bag")
    for p in (s1, s2):
        p.add_argument("--bag", required=True, help="bag directory (or .mcap file)")
        p.add_argument("--out", required=True, help="output folder (created)")
        p.add_argument("--seed", type=int, default=0, help="seed of every stochastic step (default 0)")
        p.add_argument("--quiet", action="store_true", help="print only the result")
    s1.add_argument("--readout", default="auto", help="stage 1 readout (default auto: the one the evidence supports)")
    s1.add_argument("--period", type=float, default=0.125, help="babbling period T in s (default 0.125)")
    s1.add_argument("--steps-per-trial", type=int, default=None, help="at most this many steps per trial")
    s1.add_argument("--joints", default="", help="comma-separated joint columns (default: robot description order)")
    s1.add_argument("--alignment", choices=ALIGNMENT_RULES, default="nearest", help="how streams meet the steps")
    s1.add_argument("--tolerance", type=float, default=0.05, help="alignment tolerance in s (default 0.05)")
    s1.add_argument("--time-source", choices=TIME_SOURCES, default="header", help="header stamps or bag times")
    s1.add_argument("--namespace", default="/", help="namespace of the robot's topics (default /)")
    s1.add_argument("--trial-topic", default="babble/trial", help="trial boundary topic (default babble/trial)")
    s1.add_argument("--robot-description", default="", help="robot description YAML (default config/robot.yaml)")
    s2.add_argument("--epochs", type=int, default=1000, help="PONNET training epochs (the study: 1000)")
    s2.add_argument("--hidden", type=int, default=100, help="PONNET hidden neurons (the study: 100)")
    return parser


def cli(argv: Sequence[str]) -> int:
    """``learner stage1|stage2 ...``; returns the exit status."""
    args = _parser().parse_args(list(argv))
    options = TrainingOptions(seed=args.seed)
    if args.stage == "stage1":
        options.readout = args.readout
        options.period_s = args.period
        options.steps_per_trial = args.steps_per_trial
        options.joint_names = [n.strip() for n in args.joints.split(",") if n.strip()] or None
        options.alignment = args.alignment
        options.tolerance_s = args.tolerance
        options.time_source = args.time_source
        options.namespace = args.namespace
        options.trial_topic = args.trial_topic
        options.robot_description = args.robot_description
    else:
        options.epochs = args.epochs
        options.hidden = args.hidden

    def emit(line: str) -> None:
        if not args.quiet:
            print(f"[learner] {line}", flush=True)

    try:
        result = train(int(args.stage[-1]), args.bag, args.out, options=options, progress=Progress(emit))
    except LearnerError as exc:
        print(f"learner: error: {exc}", file=sys.stderr, flush=True)
        return 1
    print(result["summary"], flush=True)
    return 0


# -- node -------------------------------------------------------------------------------------------
def _node_class() -> type:
    """The ROS node class (rclpy imported only when running as a node, not for the CLI)."""
    from rclpy.node import Node
    from std_srvs.srv import Trigger

    from bhr_driver.node_utils import StartupError, descriptor
    from bhr_learning.datasets import ALIGNMENT_RULES, TIME_SOURCES

    class Learner(Node):
        """``~/train`` starts a job in a worker thread; ``~/status`` reports it."""

        def __init__(self) -> None:
            super().__init__("learner")
            p = self.declare_parameter
            p("bag", "", descriptor("Bag to train from (directory or .mcap)"))
            p("stage", 1, descriptor("Stage to train: 1 (body schema) or 2 (limits, PONNET)", int_range=(1, 2)))
            p("out", "", descriptor("Output folder; '' = $BHR_RUN_DIR/stage<N>"))
            p("seed", 0, descriptor("Seed of every stochastic step", int_range=(0, 2**31 - 1)))
            p(
                "readout",
                "auto",
                descriptor("Stage 1 readout: auto (the one the evidence supports), curvature, effects, study"),
            )
            p("period_s", 0.125, descriptor("Stage 1 babbling period T (s)", float_range=(0.001, 10.0)))
            p(
                "steps_per_trial",
                0,
                descriptor(
                    "Stage 1: at most this many steps per trial; 0 = until the trial ends", int_range=(0, 100000)
                ),
            )
            p("alignment", "nearest", descriptor(f"Stage 1 alignment rule: {', '.join(ALIGNMENT_RULES)}"))
            p("tolerance_s", 0.05, descriptor("Stage 1 alignment tolerance (s)", float_range=(0.0, 10.0)))
            p("time_source", "header", descriptor(f"Stage 1 row times: {', '.join(TIME_SOURCES)}"))
            p("epochs", 1000, descriptor("Stage 2 PONNET epochs", int_range=(1, 1_000_000)))
            p("hidden", 100, descriptor("Stage 2 PONNET hidden neurons", int_range=(1, 100000)))
            from bhr_learning.stage1 import AUTO_READOUTS

            checks = (("alignment", ALIGNMENT_RULES), ("time_source", TIME_SOURCES), ("readout", AUTO_READOUTS))
            for name, valid in checks:
                value = self.get_parameter(name).value
                if value not in valid:
                    raise StartupError(f"parameter {name}: {value!r} is not one of {', '.join(valid)}")
            self._lock = threading.Lock()
            self._worker: threading.Thread | None = None
            self._state = "idle"
            self._text = "no training job yet"
            self._progress: Progress | None = None
            self._started = 0.0
            self.create_service(Trigger, "~/train", self._on_train)
            self.create_service(Trigger, "~/status", self._on_status)
            self.get_logger().info("learner ready: call ~/train to start a job, ~/status to follow it")

        def _options(self) -> tuple[int, str, Path, TrainingOptions]:
            value = self.get_parameter
            stage = int(value("stage").value)
            bag = str(value("bag").value)
            out = str(value("out").value)
            if not out:
                run_dir = os.environ.get("BHR_RUN_DIR")
                if not run_dir:
                    raise LearnerError("parameter out is empty and BHR_RUN_DIR is not set; name an output folder")
                out = str(Path(run_dir) / f"stage{stage}")
            steps = int(value("steps_per_trial").value)
            options = TrainingOptions(
                seed=int(value("seed").value),
                readout=str(value("readout").value),
                period_s=float(value("period_s").value),
                steps_per_trial=steps or None,
                alignment=str(value("alignment").value),
                tolerance_s=float(value("tolerance_s").value),
                time_source=str(value("time_source").value),
                namespace=self.get_namespace(),
                epochs=int(value("epochs").value),
                hidden=int(value("hidden").value),
            )
            return stage, bag, Path(out), options

        def _on_train(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
            with self._lock:
                if self._worker is not None and self._worker.is_alive():
                    response.success = False
                    response.message = f"a job is already running: {self._status_text()}"
                    return response
                try:
                    stage, bag, out, options = self._options()
                    _check_bag(bag)
                except LearnerError as exc:
                    response.success = False
                    response.message = f"not started: parameter bag/out: {exc}"
                    self.get_logger().error(response.message)
                    return response
                self._state = "running"
                self._text = f"stage {stage} from {bag} into {out}"
                self._started = time.monotonic()
                self._progress = Progress(self.get_logger().info)
                self._worker = threading.Thread(
                    target=self._run, args=(stage, bag, out, options, self._progress), name="learner-job", daemon=True
                )
                self._worker.start()
                response.success = True
                response.message = f"started stage {stage} training from {bag} into {out}; poll ~/status"
                return response

        def _run(self, stage: int, bag: str, out: Path, options: TrainingOptions, progress: Progress) -> None:
            try:
                result = train(stage, bag, out, options=options, progress=progress)
            except LearnerError as exc:
                self._end("failed", str(exc))
            except Exception as exc:  # a bug in a learner: report it, keep the node up for the next job
                self.get_logger().error(traceback.format_exc())
                self._end("failed", f"{type(exc).__name__}: {exc}")
            else:
                self._end("succeeded", result["summary"])

        def _end(self, state: str, text: str) -> None:
            elapsed = time.monotonic() - self._started
            with self._lock:
                self._state, self._text = state, f"{text} ({elapsed:.1f} s)"
            log = self.get_logger().info if state == "succeeded" else self.get_logger().error
            log(f"training {state}: {self._text}")

        def _status_text(self) -> str:
            if self._state == "running":
                latest = self._progress.latest if self._progress is not None else ""
                elapsed = time.monotonic() - self._started
                return f"running: {self._text}, {elapsed:.0f} s: {latest}"
            return f"{self._state}: {self._text}"

        def _on_status(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
            with self._lock:
                response.success = self._state == "succeeded"
                response.message = self._status_text()
            return response

    return Learner


def main(args: list[str] | None = None) -> None:
    """``learner stage1|stage2 ...`` (CLI), or the ``learner`` node when no subcommand comes first."""
    argv = sys.argv[1:] if args is None else list(args)
    if argv and argv[0] != "--ros-args":
        sys.exit(cli(argv))
    from bhr_driver.node_utils import run_node

    run_node(_node_class(), args=args)


if __name__ == "__main__":
    main()
