"""``evaluate.csv`` and what is made of it: one row per stage-1 run over a world, the summary and the figure.

:class:`EvaluationRow` is the table's row (the world's axis values, :class:`WorldAxes`, and the run's
:class:`Verdict`); :func:`read_rows`, :func:`write_rows` and :func:`append_row` are the file's one reader and
writers; :func:`summarise` counts right / undecided / confidently wrong runs with 95 % Wilson intervals
(``summary.json``), :func:`plot_evaluation` draws ``evaluate.png``. The runs themselves: :mod:`bhr_ws.evaluate`.
See docs/design.md, "How results are judged".
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, fields
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from bhr_driver.robot_model import RobotDescription
from bhr_ws.report.run_folder import as_float
from bhr_ws.worlds import World, load_world

__all__ = [
    "AXIS_COLUMNS",
    "COLUMNS",
    "CSV_FILE",
    "CSV_VERSION",
    "FIGURE_FILE",
    "MODES",
    "SUMMARY_FILE",
    "EvaluationError",
    "EvaluationRow",
    "Verdict",
    "WorldAxes",
    "append_row",
    "count",
    "limb_sizes",
    "plot_evaluation",
    "read_rows",
    "summarise",
    "verdict",
    "wilson_interval",
    "world_axes",
    "write_rows",
    "write_summary",
]

#: The modes of an evaluation, in the order it runs them (offline first: it is the faster).
MODES = ("offline", "graph")
CSV_FILE = "evaluate.csv"
SUMMARY_FILE = "summary.json"
FIGURE_FILE = "evaluate.png"
#: Version of ``evaluate.csv``'s columns (written in ``summary.json``).
CSV_VERSION = 2  # 2: the trials column


class EvaluationError(ValueError):
    """A malformed option (seeds, worlds, jobs) or an ``evaluate.csv`` this code cannot continue."""


# -- a world's axis values ------------------------------------------------------------------------------
@dataclass(frozen=True)
class WorldAxes:
    """Where a world lies on each axis (:data:`bhr_ws.worlds.AXES`), relative to the packaged world."""

    #: Largest |power-on angle - packaged power-on angle| over the joints (deg).
    start_pose_max_deg: float
    mirrored_count: int
    #: Some servo drives another joint than in the packaged wiring.
    wiring_permuted: bool
    upper_arm_delta_mm: float
    forearm_delta_mm: float
    #: Largest |offset| of the head camera's position over x, y, z (mm).
    camera_shift_mm: float
    camera_tilt_delta_deg: float
    position_noise_ticks: float
    dead_band_ticks: float
    camera_noise_sigma: float
    camera_blur_sigma: float
    camera_flicker: float
    #: 0 = no JPEG round trip.
    jpeg_quality: int


@lru_cache(maxsize=1)
def _packaged_world() -> World:
    return load_world("default")


def world_axes(world: World) -> WorldAxes:
    """The world's axis values (the packaged world's are all zero / False)."""
    base = _packaged_world()
    base_joints = {s["joint"]: s for s in base.sim["sim"]["servos"]}
    base_ids = {s["id"]: s["joint"] for s in base.sim["sim"]["servos"]}
    servos = world.sim["sim"]["servos"]
    robot, base_robot = world.build["robot"], base.build["robot"]
    shift = np.abs(np.subtract(robot["camera"]["position"], base_robot["camera"]["position"]))
    return WorldAxes(
        start_pose_max_deg=round(
            max(abs(s["initial_deg"] - base_joints[s["joint"]]["initial_deg"]) for s in servos), 2
        ),
        mirrored_count=sum(bool(s["mirrored"]) for s in servos),
        wiring_permuted=any(base_ids[s["id"]] != s["joint"] for s in servos),
        upper_arm_delta_mm=round(1000.0 * (robot["upper_arm_length"] - base_robot["upper_arm_length"]), 2),
        forearm_delta_mm=round(1000.0 * (robot["forearm_length"] - base_robot["forearm_length"]), 2),
        camera_shift_mm=round(1000.0 * float(shift.max()), 2),
        camera_tilt_delta_deg=round(robot["camera"]["tilt_deg"] - base_robot["camera"]["tilt_deg"], 2),
        position_noise_ticks=float(world.sim["sim"].get("position_noise_ticks", 0.0)),
        dead_band_ticks=float(world.sim["sim"].get("dead_band_ticks", 0.0)),
        camera_noise_sigma=float(world.realism.noise_sigma),
        camera_blur_sigma=float(world.realism.blur_sigma),
        camera_flicker=float(world.realism.flicker),
        jpeg_quality=int(world.realism.jpeg_quality),
    )


def limb_sizes(robot: RobotDescription | None = None) -> list[int]:
    """The limb sizes the robot description declares (joints per arm), for the learner's ``limb_sizes``."""
    robot = robot if robot is not None else RobotDescription.load()
    return sorted({len(arm.joints) for arm in robot.arms.values()})


# -- one run's verdict ----------------------------------------------------------------------------------
def _sorted_limbs(limbs: Iterable[Iterable[int]] | None) -> list[list[int]] | None:
    return None if limbs is None else sorted(sorted(int(m) for m in limb) for limb in limbs)


@dataclass(frozen=True)
class Verdict:
    """What one stage-1 result says: the grouping (None when undecided), the best grouping, the confidence."""

    found: list[list[int]] | None
    best: list[list[int]] | None
    decided: bool
    confidence: float | None
    threshold: float | None
    readout: str | None
    why: str = ""
    #: Babbling trials behind the result (``evidence['trials']``; 0 when not recorded).
    trials: int = 0

    def right(self, truth: Sequence[Sequence[int]]) -> bool:
        """Decided and equal to the true arms (an undecided schema is not right, nor wrong)."""
        return self.decided and self.found == _sorted_limbs(truth)


def verdict(limbs: Iterable[Iterable[int]] | None, readout: str | None, evidence: dict[str, Any] | None) -> Verdict:
    """The verdict of a stage-1 result (a :class:`~bhr_learning.stage1.Stage1Result` or a read ``body_schema.yaml``).

    A result with ``evidence['limb_model']`` carries its decision (``decided``, ``confidence``,
    ``min_confidence``, ``best``, ``why``); one without (written before the schema could be undecided) is
    decided, with no confidence.
    """
    model = (evidence or {}).get("limb_model")
    found = _sorted_limbs(limbs)
    trials = (evidence or {}).get("trials")
    trials = int(trials) if isinstance(trials, int | float) and not isinstance(trials, bool) else 0
    if not isinstance(model, dict):
        return Verdict(found, found, found is not None, None, None, readout, trials=trials)
    decided = bool(model.get("decided", found is not None)) and found is not None
    best = model.get("best")
    return Verdict(
        found=found if decided else None,
        best=_sorted_limbs(best) if isinstance(best, list) else found,
        decided=decided,
        confidence=as_float(model.get("confidence")),
        threshold=as_float(model.get("min_confidence")),
        readout=readout,
        why=str(model.get("why", "")),
        trials=trials,
    )


# -- the table ------------------------------------------------------------------------------------------
AXIS_COLUMNS = tuple(f.name for f in fields(WorldAxes))


@dataclass
class EvaluationRow:
    """One row of ``evaluate.csv``: one world x seed x mode, its axis values and its verdict.

    ``status`` is ``ok`` (the run produced a schema) or ``error`` (it did not; ``note`` says why); an error row
    is neither right nor decided, and a rerun into the same folder runs it again.
    """

    world: str
    seed: int
    mode: str
    status: str
    truth_limbs: list[list[int]]
    mirrored_ids: list[int]
    axes: WorldAxes
    found_limbs: list[list[int]] | None = None
    best_limbs: list[list[int]] | None = None
    right: bool = False
    decided: bool = False
    confidence: float | None = None
    threshold: float | None = None
    readout: str | None = None
    #: Babbling trials the schema was learned from (more than one session's when the first left it undecided).
    trials: int = 0
    seconds: float = 0.0
    run_folder: str = ""
    note: str = ""

    @property
    def key(self) -> tuple[str, int, str]:
        return (self.world, self.seed, self.mode)

    @property
    def outcome(self) -> str:
        """``right``, ``wrong`` (decided and not right), ``undecided`` or ``error``."""
        if self.status != "ok":
            return "error"
        return "right" if self.right else "wrong" if self.decided else "undecided"

    @classmethod
    def measured(
        cls,
        world: World,
        seed: int,
        mode: str,
        result: Verdict | None,
        seconds: float,
        run_folder: str = "",
        note: str = "",
    ) -> EvaluationRow:
        """The row of a run on ``world``; ``result`` None is an error (``note`` says why)."""
        truth = _sorted_limbs(world.truth_limbs())
        row = cls(world.spec, int(seed), mode, "ok" if result else "error", truth, world.mirrored(), world_axes(world))
        row.seconds, row.run_folder, row.note = round(float(seconds), 1), run_folder, note
        if result is not None:
            row.found_limbs, row.best_limbs, row.decided = result.found, result.best, result.decided
            row.confidence, row.threshold, row.readout = result.confidence, result.threshold, result.readout
            row.right = result.right(truth)
            row.trials = result.trials
            row.note = note or (result.why if not result.decided else "")
        return row

    def to_csv(self) -> dict[str, str]:
        values = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "axes"} | asdict(self.axes)
        out = {}
        for name in COLUMNS:
            value = values[name]
            if name == "found_limbs" and value is None and self.status == "ok":
                out[name] = "undecided"
            elif isinstance(value, list):
                out[name] = json.dumps(value)
            else:
                out[name] = "" if value is None else str(value)
        return out

    @classmethod
    def from_csv(cls, data: dict[str, str]) -> EvaluationRow:
        def limbs(text: str) -> Any:
            return json.loads(text) if text.startswith("[") else None

        def flag(text: str) -> bool:
            return text == "True"

        kinds = {f.name: f.type for f in fields(WorldAxes)}
        axes = {
            n: flag(data[n]) if kinds[n] == "bool" else int(data[n]) if kinds[n] == "int" else float(data[n])
            for n in AXIS_COLUMNS
        }
        return cls(
            world=data["world"],
            seed=int(data["seed"]),
            mode=data["mode"],
            status=data["status"],
            truth_limbs=json.loads(data["truth_limbs"]),
            mirrored_ids=json.loads(data["mirrored_ids"]),
            axes=WorldAxes(**axes),
            found_limbs=limbs(data["found_limbs"]),
            best_limbs=limbs(data["best_limbs"]),
            right=flag(data["right"]),
            decided=flag(data["decided"]),
            confidence=as_float(data["confidence"]) if data["confidence"] else None,
            threshold=as_float(data["threshold"]) if data["threshold"] else None,
            readout=data["readout"] or None,
            trials=int(data["trials"] or 0),
            seconds=float(data["seconds"] or 0.0),
            run_folder=data["run_folder"],
            note=data["note"],
        )


_HEAD = ("world", "seed", "mode", "status", "truth_limbs", "mirrored_ids")
_TAIL = tuple(f.name for f in fields(EvaluationRow) if f.name not in (*_HEAD, "axes"))
#: ``evaluate.csv``'s columns, in order.
COLUMNS = (*_HEAD, *AXIS_COLUMNS, *_TAIL)


def read_rows(path: str | Path) -> list[EvaluationRow]:
    """Read ``evaluate.csv``.

    Raises
    ------
    EvaluationError
        If its columns are not this code's (the message names the file and the difference) or a row is malformed.
    """
    path = Path(path)
    with path.open(newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        if tuple(reader.fieldnames or ()) != COLUMNS:
            missing = sorted(set(COLUMNS) - set(reader.fieldnames or ()))
            raise EvaluationError(f"{path}: not this version's columns (missing {missing}); use another --out")
        try:
            return [EvaluationRow.from_csv(row) for row in reader]
        except (KeyError, TypeError, ValueError) as exc:
            raise EvaluationError(f"{path}: line {reader.line_num}: malformed row ({exc})") from None


def write_rows(path: str | Path, rows: Iterable[EvaluationRow]) -> None:
    """Write ``evaluate.csv`` afresh (header and ``rows``)."""
    with Path(path).open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, COLUMNS)
        writer.writeheader()
        writer.writerows(row.to_csv() for row in rows)


def append_row(path: str | Path, row: EvaluationRow) -> None:
    """Append one row to ``evaluate.csv`` and flush it to disk (the header first when the file is new)."""
    path = Path(path)
    new = not path.exists() or path.stat().st_size == 0
    with path.open("a", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, COLUMNS)
        if new:
            writer.writeheader()
        writer.writerow(row.to_csv())
        handle.flush()
        os.fsync(handle.fileno())


# -- the summary ----------------------------------------------------------------------------------------
def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of a proportion ``k / n`` (95 % for the default ``z``); ``(0, 1)`` when n = 0."""
    if not 0 <= k <= n:
        raise ValueError(f"expected 0 <= k <= n, got k = {k}, n = {n}")
    if n == 0:
        return 0.0, 1.0
    p, z2 = k / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    # k = 0 and k = n reach the bound exactly (the formula's rounding leaves a hair off).
    return (0.0 if k == 0 else max(0.0, centre - half)), (1.0 if k == n else min(1.0, centre + half))


def count(k: int, n: int) -> dict[str, Any]:
    """``k`` of ``n`` with its rate and 95 % Wilson interval, as ``summary.json`` writes it."""
    low, high = wilson_interval(k, n)
    return {"text": f"{k} of {n}", "k": k, "n": n, "rate": round(k / n, 4) if n else None,
            "ci95": [round(low, 4), round(high, 4)]}  # fmt: skip


def summarise(rows: Sequence[EvaluationRow]) -> dict[str, Any]:
    """Per mode: right, decided, undecided, confidently wrong (decided and not right) and error counts."""
    modes = {}
    for mode in [m for m in MODES if any(r.mode == m for r in rows)]:
        these = [r for r in rows if r.mode == mode]
        n = len(these)
        outcomes = [r.outcome for r in these]
        modes[mode] = {
            "runs": n,
            "worlds": len({r.world for r in these}),
            "seeds": sorted({r.seed for r in these}),
            "right": count(outcomes.count("right"), n),
            "decided": count(sum(r.decided for r in these), n),
            "undecided": count(outcomes.count("undecided"), n),
            "confidently_wrong": count(outcomes.count("wrong"), n),
            "errors": count(outcomes.count("error"), n),
            "seconds_median": round(float(np.median([r.seconds for r in these])), 1),
            "trials": {str(t): sum(r.trials == t for r in these) for t in sorted({r.trials for r in these})},
            "wrong_worlds": sorted({f"{r.world} seed {r.seed}" for r in these if r.outcome == "wrong"}),
        }
    return {"version": CSV_VERSION, "csv": CSV_FILE, "modes": modes}


def write_summary(path: str | Path, rows: Sequence[EvaluationRow]) -> dict[str, Any]:
    """Write ``summary.json`` (:func:`summarise` of ``rows``) and return it."""
    summary = summarise(rows)
    Path(path).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


# -- the figure -----------------------------------------------------------------------------------------
def _build_mm(a: WorldAxes) -> float:
    return max(abs(a.upper_arm_delta_mm), abs(a.forearm_delta_mm), a.camera_shift_mm)


#: The figure's axes: (label, value of a row, whether the axis takes a few discrete values).
_FIGURE_AXES: tuple[tuple[str, Callable[[WorldAxes], float], bool], ...] = (
    ("start pose: max |offset| (deg)", lambda a: a.start_pose_max_deg, False),
    ("mirrored servos", lambda a: a.mirrored_count, True),
    ("wiring permuted", lambda a: float(a.wiring_permuted), True),
    ("build: max |delta| (mm)", _build_mm, False),
    ("camera tilt |delta| (deg)", lambda a: abs(a.camera_tilt_delta_deg), False),
    ("servo read noise (ticks)", lambda a: a.position_noise_ticks, False),
    ("servo dead band (ticks)", lambda a: a.dead_band_ticks, False),
    ("camera noise (grey levels)", lambda a: a.camera_noise_sigma, False),
)
_COLOURS = {"right": "tab:green", "wrong": "tab:red", "undecided": "tab:grey", "error": "black"}
_MARKERS = {"graph": "o", "offline": "."}


def _bins(values: np.ndarray, discrete: bool) -> list[tuple[float, np.ndarray]]:
    """(bin centre, mask) per bin: each value of a discrete axis, else three equal-width bins."""
    if discrete or len(np.unique(values)) <= 3:
        return [(float(v), values == v) for v in np.unique(values)]
    edges = np.linspace(values.min(), values.max(), 4)
    index = np.clip(np.digitize(values, edges[1:-1]), 0, 2)
    return [(float((edges[i] + edges[i + 1]) / 2), index == i) for i in range(3) if np.any(index == i)]


def plot_evaluation(rows: Sequence[EvaluationRow], path: str | Path, columns: int = 4) -> Path:
    """``evaluate.png``: per world axis, each run's confidence (coloured right / wrong / undecided, the threshold
    dashed; graph runs as circles, offline runs as dots) above the share of right runs per bin of the axis, with
    its 95 % Wilson interval, per mode."""
    import matplotlib  # here, not at the top: the command's start does not wait for it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panel_rows = 2 * math.ceil(len(_FIGURE_AXES) / columns)
    fig, grid = plt.subplots(panel_rows, columns, figsize=(4.0 * columns, 2.6 * panel_rows), squeeze=False)
    modes = [m for m in MODES if any(r.mode == m for r in rows)]
    jitter = np.random.default_rng(0)
    for index, (label, value, discrete) in enumerate(_FIGURE_AXES):
        col = index % columns
        top, bottom = grid[2 * (index // columns), col], grid[2 * (index // columns) + 1, col]
        top.sharex(bottom)
        for mode in modes:
            these = [r for r in rows if r.mode == mode]
            x = np.array([value(r.axes) for r in these], dtype=float)
            shown = x + (jitter.uniform(-0.12, 0.12, len(x)) if discrete else 0.0)
            conf = np.array([np.nan if r.confidence is None else r.confidence for r in these])
            colours = [_COLOURS[r.outcome] for r in these]
            top.scatter(shown, conf, c=colours, marker=_MARKERS[mode], s=22 if mode == "graph" else 8, alpha=0.7)
            thresholds = [r.threshold for r in these if r.threshold is not None]
            if thresholds:
                top.axhline(float(np.median(thresholds)), color="tab:blue", ls="--", lw=0.8)
            centres, rates, errors = [], [], []
            for centre, mask in _bins(x, discrete):
                k, n = sum(r.right for r, m in zip(these, mask, strict=True) if m), int(mask.sum())
                low, high = wilson_interval(int(k), n)
                centres.append(centre)
                rates.append(k / n)
                errors.append((max(0.0, k / n - low), max(0.0, high - k / n)))
            bottom.errorbar(centres, rates, yerr=np.array(errors).T, marker=_MARKERS[mode], capsize=3, label=mode)
        if all(r.confidence is None for r in rows):
            top.text(0.5, 0.5, "no confidences in these schemas", ha="center", transform=top.transAxes, fontsize=8)
        top.set_title(label, fontsize=9)
        bottom.set_ylim(-0.05, 1.05)
        if discrete:
            bottom.set_xlim(-0.5, max([1.0] + [value(r.axes) for r in rows]) + 0.5)
        if col == 0:
            top.set_ylabel("confidence", fontsize=8)
            bottom.set_ylabel("right (95 % Wilson)", fontsize=8)
    grid[1, 0].legend(fontsize=8)
    for ax in grid.flat[2 * len(_FIGURE_AXES) :]:
        ax.set_visible(False)
    handles = [plt.Line2D([], [], ls="", marker="o", color=c, label=o) for o, c in _COLOURS.items()]
    handles.append(plt.Line2D([], [], ls="--", color="tab:blue", label="threshold"))
    fig.legend(handles=handles, loc="upper right", ncol=5, fontsize=8)
    fig.suptitle(f"stage 1 over {len({r.world for r in rows})} worlds ({', '.join(modes)})", fontsize=11, x=0.3)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
