"""Stage 1 measured over many worlds: the ``bhr evaluate stage1`` command (ROS-free orchestration).

Two modes, each judged against the world's true arms (:meth:`bhr_ws.worlds.World.truth_limbs`):

- ``graph``: one ``bhr demo --quick --stage 1 --world SPEC --seed S`` subprocess per world and seed, each in its
  own run folder (``OUT/runs/``) and its own leased ROS domain (the demo leases it), at most ``jobs`` at a time;
- ``offline``: the offline harness (:func:`bhr_ws.sim_world.simulate_babbling` with the independent design, then
  :func:`bhr_learning.stage1.learn_body_schema` without the study's networks) in a pool of ``jobs`` processes.

Every finished run appends one row to ``evaluate.csv`` (:class:`EvaluationRow`), so an interrupted evaluation keeps
what it measured and a rerun into the same folder skips the rows it has; ``summary.json`` (:func:`summarise`) and
``evaluate.png`` (:func:`plot_evaluation`) are written from the whole table at the end. See docs/design.md,
"How results are judged".
"""

from __future__ import annotations

import multiprocessing
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bhr_learning.stage1 import learn_body_schema, read_body_schema
from bhr_learning.stage1.babbling import MAX_SESSIONS, session_seed, session_trials
from bhr_ws.evaluation_table import (
    CSV_FILE,
    FIGURE_FILE,
    MODES,
    SUMMARY_FILE,
    EvaluationError,
    EvaluationRow,
    append_row,
    limb_sizes,
    plot_evaluation,
    read_rows,
    verdict,
    write_rows,
    write_summary,
)
from bhr_ws.run_folders import RUN_FILE, RunFileError, RunRecord
from bhr_ws.sim_world import simulate_babbling
from bhr_ws.worlds import load_world

__all__ = [
    "ESTIMATORS",
    "EvaluationOptions",
    "demo_command",
    "evaluate_stage1",
    "parse_seeds",
    "run_folder_name",
    "run_graph",
    "run_offline",
]

#: Egomotion estimators of the offline mode: geometric fixation plus drift (fast), or the tracker on rendered images
#: with the egomotion node's affine RANSAC or its homography fit.
ESTIMATORS = ("truth", "ransac", "homography")
#: How long a demo has to stop its graph after SIGINT before its process group is killed.
STOP_GRACE_S = 60.0
Emit = Callable[[str], None]


# -- options --------------------------------------------------------------------------------------------
def parse_seeds(text: str) -> list[int]:
    """Seeds from ``N`` (a count: seeds 0..N-1), ``A-B`` (A to B) or a comma-separated list ``3,7,11``.

    >>> parse_seeds("3"), parse_seeds("5-7"), parse_seeds("4,9")
    ([0, 1, 2], [5, 6, 7], [4, 9])
    """
    item = str(text).strip()
    if re.fullmatch(r"\d+", item):
        if int(item) < 1:
            raise EvaluationError(f"--seeds {text!r}: a count must be at least 1")
        return list(range(int(item)))
    match = re.fullmatch(r"(\d+)-(\d+)", item)
    if match:
        first, last = int(match.group(1)), int(match.group(2))
        if last < first:
            raise EvaluationError(f"--seeds {text!r}: the range ends before it starts")
        return list(range(first, last + 1))
    parts = [p.strip() for p in item.split(",")]
    if len(parts) > 1 and all(re.fullmatch(r"\d+", p) for p in parts if p) and any(parts):
        seeds = [int(p) for p in parts if p]
        if len(set(seeds)) != len(seeds):
            raise EvaluationError(f"--seeds {text!r}: a seed is listed twice")
        return seeds
    raise EvaluationError(f"--seeds {text!r}: expected a count N, a range A-B or a list A,B,...")


@dataclass(frozen=True)
class EvaluationOptions:
    """What ``bhr evaluate stage1`` runs: modes, worlds, seeds, parallelism and the offline babbling size."""

    out: Path
    modes: tuple[str, ...] = MODES
    #: World specs of the graph mode (``random:N``, ``default`` or overlay files).
    worlds: tuple[str, ...] = ()
    #: World specs of the offline mode.
    offline_worlds: tuple[str, ...] = ()
    seeds: tuple[int, ...] = (0,)
    jobs: int = 2
    estimator: str = "truth"
    #: Offline babbling length (the graph mode babbles as the quick demo does: 16 trials x 40 steps a session).
    trials: int = 16
    steps: int = 40
    #: Offline: most babbling sessions while undecided (the graph mode: the quick demo's).
    sessions: int = MAX_SESSIONS
    #: The graph mode's simulated time per wall second (``bhr demo --rtf``).
    rtf: float = 2.0

    def __post_init__(self) -> None:
        unknown = [m for m in self.modes if m not in MODES]
        if unknown or not self.modes:
            raise EvaluationError(f"modes {list(self.modes)}: expected some of {', '.join(MODES)}")
        if self.estimator not in ESTIMATORS:
            raise EvaluationError(f"estimator {self.estimator!r}: expected one of {', '.join(ESTIMATORS)}")
        checks = [("jobs", self.jobs, 1), ("trials", self.trials, 2), ("steps", self.steps, 5)]
        checks.append(("sessions", self.sessions, 1))
        for name, value, low in checks:
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise EvaluationError(f"{name} must be an integer >= {low}, got {value!r}")
        if self.trials * self.steps < 50:
            raise EvaluationError(f"trials x steps = {self.trials * self.steps}: stage 1 needs at least 50 rows")
        if not self.rtf > 0:
            raise EvaluationError(f"rtf must be positive, got {self.rtf!r}")
        if not self.seeds:
            raise EvaluationError("no seeds")

    def worlds_of(self, mode: str) -> tuple[str, ...]:
        return self.worlds if mode == "graph" else self.offline_worlds


# -- the offline mode -----------------------------------------------------------------------------------
def run_offline(
    spec: str,
    seed: int,
    *,
    estimator: str = "truth",
    trials: int = 16,
    steps: int = 40,
    sessions: int = MAX_SESSIONS,
    learner: Callable[..., Any] | None = None,
) -> EvaluationRow:
    """Babble offline in world ``spec`` (independent design) and learn the body schema; the run's row.

    As the demo does: while the schema is undecided, babble another session of ``trials`` (babbler seed ``seed +``
    :func:`~bhr_learning.stage1.babbling.session_seed`, trial ids by
    :func:`~bhr_learning.stage1.babbling.session_trials`) and learn from all of them, up to ``sessions`` in all.

    ``learner`` (default :func:`~bhr_learning.stage1.learn_body_schema`) is called as ``learner(X, trial,
    motor_ids, view_extra=..., seed=..., limb_sizes=..., study=False)``. A failure of the babbling or the
    learner is an ``error`` row naming the exception.
    """
    world = load_world(spec)
    learner = learner if learner is not None else learn_body_schema
    started = time.perf_counter()
    rows: list[Any] = []
    try:
        while True:
            data = simulate_babbling(
                design="independent",
                seed=session_seed(seed, len(rows) + 1),
                sim_config=world.sim_config,
                build_robot=world.build_robot(),
                realism=world.realism,
                trials=trials,
                steps=steps,
                estimator=estimator,
            )
            rows.append(data)
            result = learner(
                np.concatenate([d.X for d in rows]),
                session_trials([d.trial for d in rows]),
                data.motor_ids,
                view_extra=np.concatenate([d.image_rotation for d in rows]),
                seed=seed,
                limb_sizes=limb_sizes(),
                study=False,
            )
            if result.limbs is not None or len(rows) >= sessions:
                break
    except Exception as exc:  # whatever breaks on one world is that world's result, named in its row
        return EvaluationRow.measured(world, seed, "offline", None, time.perf_counter() - started, note=repr(exc))
    judged = verdict(result.limbs, result.readout, result.evidence)
    return EvaluationRow.measured(world, seed, "offline", judged, time.perf_counter() - started)


def _offline_task(task: tuple[str, int, str, int, int, int]) -> EvaluationRow:
    spec, seed, estimator, trials, steps, sessions = task
    return run_offline(spec, seed, estimator=estimator, trials=trials, steps=steps, sessions=sessions)


def _offline_worker_init() -> None:
    # The evaluation's own process handles Ctrl-C (and terminates the pool); one thread each, as jobs share cores.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def _run_offline_all(
    tasks: list[tuple[str, int]], options: EvaluationOptions, done: Callable[[EvaluationRow], None]
) -> None:
    work = [(spec, seed, options.estimator, options.trials, options.steps, options.sessions) for spec, seed in tasks]
    if options.jobs == 1:
        for task in work:
            done(_offline_task(task))
        return
    threads = {name: os.environ.get(name) for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    os.environ.update({name: "1" for name in threads})  # inherited by the spawned workers
    try:
        pool = multiprocessing.get_context("spawn").Pool(options.jobs, initializer=_offline_worker_init)
    finally:
        for name, old in threads.items():
            if old is None:
                os.environ.pop(name)
            else:
                os.environ[name] = old
    try:
        for row in pool.imap_unordered(_offline_task, work):
            done(row)
        pool.close()
    except BaseException:
        pool.terminate()  # its own worker processes, by PID
        raise
    finally:
        pool.join()


# -- the graph mode -------------------------------------------------------------------------------------
def run_folder_name(spec: str, seed: int) -> str:
    """A run folder's name for world ``spec`` and ``seed`` (``random-3-seed0``)."""
    return f"{re.sub(r'[^A-Za-z0-9_.]+', '-', spec).strip('-')}-seed{seed}"


def demo_command(spec: str, seed: int, folder: Path, rtf: float) -> list[str]:
    """The ``bhr demo`` command line of one graph run (stage 1 of the quick demo)."""
    return [sys.executable, "-m", "bhr_ws.cli", "demo", "--quick", "--stage", "1", "--world", spec,
            "--seed", str(seed), "--out", str(folder), "--rtf", f"{rtf:g}"]  # fmt: skip


@dataclass
class _Children:
    """The demo processes this evaluation started, so an interrupt stops exactly those."""

    stopping: threading.Event = field(default_factory=threading.Event)
    running: dict[int, subprocess.Popen] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def stop_all(self) -> None:
        self.stopping.set()
        with self.lock:
            children = list(self.running.values())
        for child in children:  # SIGINT: the demo stops its graph and marks the run interrupted
            if child.poll() is None:
                child.send_signal(signal.SIGINT)
        deadline = time.monotonic() + STOP_GRACE_S
        for child in children:
            try:
                child.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(child.pid, signal.SIGKILL)  # its own session, started by us
                child.wait()


def run_graph(spec: str, seed: int, runs: Path, rtf: float = 2.0, children: _Children | None = None) -> EvaluationRow:
    """Run stage 1 of the quick demo on world ``spec`` in ``runs/<world>-seed<S>`` (afresh); the run's row.

    The demo's output goes to ``demo.log`` in its folder. The schema it wrote is the measurement, whatever the
    demo's exit code; a run without one is an ``error`` row with the run record's message.
    """
    world = load_world(spec)
    folder = runs / run_folder_name(spec, seed)
    for stale in ("body_schema.yaml", RUN_FILE):
        (folder / stale).unlink(missing_ok=True)
    folder.mkdir(parents=True, exist_ok=True)
    children = children if children is not None else _Children()
    started = time.perf_counter()
    with (folder / "demo.log").open("w", encoding="utf-8") as log:
        with children.lock:
            if children.stopping.is_set():
                raise KeyboardInterrupt
            # Its own session: a Ctrl-C at the terminal reaches the evaluation, which passes it on to each demo.
            try:
                child = subprocess.Popen(
                    demo_command(spec, seed, folder, rtf), stdout=log, stderr=subprocess.STDOUT, start_new_session=True
                )
            except OSError as exc:
                return EvaluationRow.measured(world, seed, "graph", None, 0.0, str(folder), f"cannot start: {exc}")
            children.running[child.pid] = child
        try:
            code = child.wait()
        finally:
            with children.lock:
                children.running.pop(child.pid, None)
    seconds = time.perf_counter() - started
    if children.stopping.is_set():
        raise KeyboardInterrupt
    try:
        schema = read_body_schema(folder / "body_schema.yaml")
    except ValueError as exc:
        note = f"exit {code}: {_stage1_message(folder) or exc}"
        return EvaluationRow.measured(world, seed, "graph", None, seconds, str(folder), note)
    judged = verdict(schema.limbs, schema.readout, schema.evidence)
    note = "" if code == 0 else f"exit {code}: {_stage1_message(folder)}"
    return EvaluationRow.measured(world, seed, "graph", judged, seconds, str(folder), note)


def _stage1_message(folder: Path) -> str:
    try:
        stage = (RunRecord.read(folder / RUN_FILE).stages or {}).get("1")
    except (OSError, RunFileError):
        return "no run.json"
    return "" if stage is None else f"stage 1 {stage.status}: {stage.message}".strip().splitlines()[0]


def _run_graph_all(
    tasks: list[tuple[str, int]], options: EvaluationOptions, done: Callable[[EvaluationRow], None]
) -> None:
    children = _Children()
    runs = options.out / "runs"
    with ThreadPoolExecutor(max_workers=options.jobs, thread_name_prefix="demo") as pool:
        pending: set[Future] = {pool.submit(run_graph, s, seed, runs, options.rtf, children) for s, seed in tasks}
        try:
            while pending:
                finished, pending = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
                for future in finished:
                    done(future.result())
        except BaseException:
            for future in pending:
                future.cancel()
            children.stop_all()
            raise


# -- the command ----------------------------------------------------------------------------------------
@dataclass
class _Recorder:
    """Called with each finished run's row: appends it to the table and says how it went."""

    table: Path
    rows: list[EvaluationRow]
    emit: Emit
    mode: str
    total: int
    finished: int = 0

    def __call__(self, row: EvaluationRow) -> None:
        append_row(self.table, row)
        self.rows.append(row)
        self.finished += 1
        confidence = "" if row.confidence is None else f", confidence {row.confidence:.2f}"
        note = f" ({row.note})" if row.note else ""
        self.emit(
            f"  {self.mode} {self.finished}/{self.total}: {row.world} seed {row.seed}: {row.outcome}{confidence}, "
            f"{row.seconds:.0f} s{note}"
        )


def evaluate_stage1(options: EvaluationOptions, emit: Emit = print) -> int:
    """Run the evaluation into ``options.out``; 0 when every run produced a schema, 1 when some failed.

    Rows already in ``OUT/evaluate.csv`` with status ``ok`` are kept and not run again; its error rows are run
    again. ``summary.json`` and ``evaluate.png`` are written from the whole table at the end, also after an
    interrupt (KeyboardInterrupt is raised on once they are written).

    Raises
    ------
    bhr_ws.worlds.WorldError
        For a world spec that does not load (before anything runs).
    EvaluationError
        If ``OUT/evaluate.csv`` is from another version of the columns.
    """
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    table = out / CSV_FILE
    previous = read_rows(table) if table.exists() else []
    kept = {r.key: r for r in previous if r.status == "ok"}
    if len(kept) != len(previous):
        write_rows(table, kept.values())  # error rows (and repeats) are dropped: they run again
    for mode in options.modes:
        for spec in options.worlds_of(mode):
            if not spec.startswith("random:"):
                load_world(spec)  # a bad overlay fails now, not in the middle of the evaluation
    rows = list(kept.values())
    try:
        for mode in options.modes:
            # A world listed twice runs once (two runs of one world and seed would share a run folder).
            tasks = list(dict.fromkeys((s, seed) for s in options.worlds_of(mode) for seed in options.seeds))
            todo = [(s, seed) for s, seed in tasks if (s, seed, mode) not in kept]
            emit(
                f"evaluate stage 1, {mode}: {len(tasks)} runs ({len(set(options.worlds_of(mode)))} worlds x "
                f"{len(options.seeds)} seeds), {len(tasks) - len(todo)} already in {table}, {options.jobs} at a time"
            )
            if not todo:
                continue
            done = _Recorder(table, rows, emit, mode, len(todo))
            (_run_graph_all if mode == "graph" else _run_offline_all)(todo, options, done)
    finally:
        if rows:
            summary = write_summary(out / SUMMARY_FILE, rows)
            plot_evaluation(rows, out / FIGURE_FILE)
            for mode, entry in summary["modes"].items():
                emit(
                    f"{mode}: right {entry['right']['text']}, undecided {entry['undecided']['text']}, confidently "
                    f"wrong {entry['confidently_wrong']['text']}, errors {entry['errors']['text']}"
                )
            emit(f"table {table}, summary {out / SUMMARY_FILE}, figure {out / FIGURE_FILE}")
    return 1 if any(r.status != "ok" for r in rows) else 0
