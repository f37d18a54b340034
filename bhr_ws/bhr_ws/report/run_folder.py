"""The run folder as the report reads it: ``run.json``'s statuses, then each file a stage hands on, parsed once.

:class:`RunFolder` loads and caches the files and records every problem (a file absent, and why from
``run.json``'s statuses; a file that cannot be read or lacks what a section needs) for the box at the top of the
page. Each handed-on file is read in ONE method here (:meth:`RunFolder.body_schema`, :meth:`RunFolder.limits`,
:meth:`RunFolder.dtw`, ...), so the sections never open a file themselves. Where the producer has a typed reader
the method calls it (``run.json``: :class:`bhr_ws.run_folders.RunRecord`; ``babbling_data.csv``:
:func:`bhr_learning.learner.read_babbling_data`; ``limits.yaml``, ``limit_points.yaml``, ``stage2_summary.json``:
:mod:`bhr_learning.stage2`'s readers; ``stage2_check.json``: :class:`bhr_ws.world_check.WorldCheck`; ``dtw.json``:
:class:`bhr_imitation.table3.Table3File`), and a file it refuses is a problem naming the file and the reader's
reason. See docs/design.md, "The demo".
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bhr_imitation.table3 import Table3File, Table3FileError
from bhr_learning.learner import read_babbling_data
from bhr_learning.stage1 import BodySchema, read_body_schema, read_sweep_summary
from bhr_learning.stage2 import (
    LIMIT_POINT_NAMES,
    LearnedLimits,
    LimitsError,
    Stage2Error,
    Stage2Summary,
    read_limit_points,
    read_limits,
)
from bhr_ws.run_folders import RUN_FILE, RunFileError, RunRecord, StageRecord
from bhr_ws.world_check import CheckFileError, WorldCheck

__all__ = ["EXPECTED", "REPORT_NAME", "SECTION_SOURCES", "SWEEP", "DtwTable", "RunFolder", "SectionError"]

REPORT_NAME = "report.html"
SWEEP = "stage1_sweep"
#: Files each stage leaves in the run folder (``{ds}``: one per swept data set; ``full``: full runs only).
EXPECTED: dict[str, list[str]] = {
    "1": [
        "bags/babbling",
        "bags/babbling_study (full)",
        "body_schema.yaml",
        "babbling_data.csv",
        *(f"{SWEEP}/figure{n}.png" for n in (14, 28, 29, 32, 33, 34)),
        f"{SWEEP}/figure34.csv",
        f"{SWEEP}/figure34.json",
        f"{SWEEP}/figure29.csv",
        f"{SWEEP}/figure32.csv",
        f"{SWEEP}/table1_som_{{ds}}.csv",
        f"{SWEEP}/table2_lvqs_{{ds}}.csv",
        f"{SWEEP}/summary.json",
    ],
    "2": [
        "bags/exploration",
        "limits.yaml",
        "limit_points.yaml",
        "ponnet_forward.safetensors",
        "ponnet_forward.json",
        "ponnet_inverse.safetensors",
        "ponnet_inverse.json",
        "ponnet_validation.csv",
        "exploration_samples.csv",
        "ponnet_learning_curves.png",
        "ponnet_forward_predictions.png",
        "ponnet_workspace.png",
        "visibility.csv",
        "visibility.png",
        "stage2_summary.json",
        "stage2_check.json",
    ],
    # Figures 35-37 too: which of them depends on the imitated motions (see figure_groups).
    "3": ["bags/imitation", "dtw.csv", "dtw.json"],
}


#: The file(s) each section builder reads, to name in the box when their content is not what it expects.
SECTION_SOURCES = {
    "stage1": f"{SWEEP}/summary.json",
    "body_schema": "body_schema.yaml",
    "figure14": "babbling_data.csv",
    "figure29": f"{SWEEP}/summary.json",
    "figure32": f"{SWEEP}/summary.json",
    "table1": f"{SWEEP}/table1_som_*.csv",
    "table2": f"{SWEEP}/table2_lvqs_*.csv",
    "figure34": f"{SWEEP}/figure34.csv / summary.json",
    "limits": "limits.yaml",
    "ponnet": "stage2_summary.json",
    "reprojection": "stage2_check.json",
    "figure31": "stage2_summary.json / ponnet_validation.csv",
    "limit_points": "limit_points.yaml",
    "table3": "dtw.json",
    "figure35_37": "dtw.json",
}


class SectionError(Exception):
    """A file is present but lacks what a section needs; the message names the file and the key."""


@dataclass
class DtwTable:
    """Table 3 as read: robot labels (rows), human labels (columns), the matrix, dtw.json (None: from dtw.csv)."""

    rows: list[str]
    cols: list[str]
    matrix: list[list[float]]
    table3: Table3File | None
    source: str


def as_float(value: Any) -> float | None:
    """``value`` as a finite float, else None."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return out if math.isfinite(out) else None


def as_matrix(raw: Any, rows: Any, cols: Any, where: str) -> tuple[list[str], list[str], list[list[float]]]:
    """Label lists and a numeric matrix of matching shape, or :class:`SectionError` naming ``where``."""
    try:
        values = [[float(v) for v in r] for r in raw]
        rows, cols = [str(x) for x in rows], [str(x) for x in cols]
    except (TypeError, ValueError) as exc:
        raise SectionError(
            f"{where}: expected label lists and a numeric matrix ({type(exc).__name__}: {exc})"
        ) from None
    if len(values) != len(rows) or any(len(r) != len(cols) for r in values):
        raise SectionError(
            f"{where}: {len(rows)} row and {len(cols)} column labels, but rows of {[len(r) for r in values]} values"
        )
    return rows, cols, values


@dataclass
class RunFolder:
    """A run folder being reported: its record (``run.json``), the files read so far, the problems found."""

    root: Path
    record: RunRecord | None = None
    problems: dict[str, str] = field(default_factory=dict)  # file or stage -> why
    _cache: dict[str, Any] = field(default_factory=dict, repr=False)

    @classmethod
    def open(cls, root: Path) -> RunFolder:
        """The folder with its ``run.json`` read (a missing or broken record is a problem, not an error)."""
        run = cls(root)
        path = root / RUN_FILE
        if not path.is_file():
            run.missing(RUN_FILE, "absent: the run did not record what ran (stage statuses unknown)")
            return run
        try:
            run.record = RunRecord.read(path)
        except (OSError, RunFileError) as exc:
            run.missing(RUN_FILE, f"{exc}; stage statuses unknown")
            return run
        if run.record.stages is None:
            run.missing(f"{RUN_FILE} stages", "run.json has no 'stages' mapping; stage statuses unknown")
        return run

    # -- run.json and statuses --
    def stage(self, number: str) -> StageRecord:
        stages = self.record.stages if self.record is not None else None
        return (stages or {}).get(number) or StageRecord()

    def details(self, number: str) -> dict[str, Any] | None:
        """The stage's details in run.json, when it has a mapping of them."""
        details = self.stage(number).details
        return details if isinstance(details, dict) else None

    def status(self, number: str) -> str:
        status = self.stage(number).status
        return "unknown" if self.record is None or status is None else str(status)

    def message(self, number: str, first_line: bool = True) -> str:
        """The stage's message in run.json (its first line, at most 300 characters, unless asked for all)."""
        text = str(self.stage(number).message or "").strip()
        if first_line and text:
            text = text.splitlines()[0]
            text = text if len(text) <= 300 else text[:297] + "..."
        return text

    def why_absent(self, number: str, rel: str = "") -> str:
        """Why a file ``rel`` of stage ``number`` is absent, from run.json."""
        status = self.status(number)
        message = self.message(number)
        suffix = f": {message}" if message else ""
        if self.record is None:
            return "run.json is missing or unreadable, so why is unknown"
        sweep = (self.details(number) or {}).get("sweep")
        if rel.startswith(f"{SWEEP}/") and isinstance(sweep, dict) and sweep.get("skipped"):
            return f"the stage 1 sweep was skipped: {sweep['skipped']}"
        if status == "done":
            return f"stage {number} finished but did not write it"
        if status == "running":
            return f"stage {number} was still running when run.json was last written (the run was killed?)"
        if status == "failed":
            return f"stage {number} failed{suffix}"
        if status == "interrupted":
            return f"stage {number} was interrupted before writing it{suffix}"
        if status == "not run":
            return f"stage {number} was not run{suffix}"
        return f"run.json gives no status for stage {number}"

    @property
    def quick(self) -> bool | None:
        value = self.record.quick if self.record is not None else None
        return value if isinstance(value, bool) else None

    @property
    def robot(self) -> Any:
        return self.record.robot if self.record is not None else None

    # -- files --
    def exists(self, rel: str) -> bool:
        return (self.root / rel).exists()

    def missing(self, rel: str, why: str) -> None:
        self.problems.setdefault(rel, why)

    def absent(self, rel: str, stage: str) -> None:
        self.missing(rel, self.why_absent(stage, rel))

    def check_expected(self, datasets: Sequence[str]) -> None:
        """Name every expected file (:data:`EXPECTED`) that is absent."""
        for stage, files in EXPECTED.items():
            for pattern in files:
                full_only = pattern.endswith(" (full)")
                rel = pattern.removesuffix(" (full)")
                if full_only and self.quick is not False:
                    continue
                for ds in datasets if "{ds}" in rel else [None]:
                    path = rel.format(ds=ds) if ds else rel
                    if not self.exists(path):
                        self.absent(path, stage)

    def read_text(self, rel: str, stage: str) -> str | None:
        path = self.root / rel
        if not path.is_file():
            self.absent(rel, stage)
            return None
        try:
            return path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            self.missing(rel, f"cannot be read ({exc})")
            return None

    def _typed(self, rel: str, stage: str, reader: Callable[[Path], Any], errors: tuple[type[Exception], ...]) -> Any:
        """The producer's ``reader(path)`` of ``rel`` (read once), or None with the problem recorded: the file
        absent, unreadable, or refused by the reader with one of ``errors`` (its message is the reason)."""

        def load() -> Any:
            path = self.root / rel
            if not path.is_file():
                self.absent(rel, stage)
                return None
            try:
                return reader(path)
            except (OSError, UnicodeDecodeError) as exc:
                self.missing(rel, f"cannot be read ({exc})")
            except errors as exc:
                # The readers name the file by its full path; the box names it by ``rel`` already.
                self.missing(rel, " ".join(str(exc).removeprefix(f"{path}: ").split()))
            return None

        return self._once(rel, load)

    def _once(self, key: str, load: Callable[[], Any]) -> Any:
        """``load()`` the first time, its result after (a SectionError is raised again each time)."""
        if key not in self._cache:
            self._cache[key] = load()
        return self._cache[key]

    def csv_rows(self, rel: str, stage: str) -> list[list[str]] | None:
        """Rows of a CSV file (``#`` comment lines dropped)."""
        text = self.read_text(rel, stage)
        if text is None:
            return None
        lines = [line for line in text.splitlines() if line.strip() and not line.startswith("#")]
        rows = list(csv.reader(lines))
        if not rows:
            self.missing(rel, "empty CSV file")
            return None
        return rows

    # -- each handed-on file, parsed in one place --
    def sweep_summary(self) -> dict[str, Any] | None:
        """``stage1_sweep/summary.json`` checked by its reader (bhr_learning.stage1.read_sweep_summary), as plain
        values; None when absent or refused."""
        summary = self._typed(f"{SWEEP}/summary.json", "1", read_sweep_summary, (ValueError,))
        return None if summary is None else summary.to_dict()

    def body_schema(self) -> BodySchema | None:
        """``body_schema.yaml`` (bhr_learning.stage1.read_body_schema), or None when absent or refused."""
        return self._typed("body_schema.yaml", "1", read_body_schema, (ValueError,))

    def babbling_fixations(self) -> tuple[list[tuple[float, float]], int] | None:
        """The fixation points of ``babbling_data.csv`` and its number of trials."""
        rel = "babbling_data.csv"
        table = self._typed(rel, "1", read_babbling_data, (ValueError,))
        if table is None:
            return None
        if not len(table.rows):
            raise SectionError(f"{rel}: no rows")
        points = [(float(x), float(y)) for x, y in table.fixation]
        return points, len(np.unique(table.trial))

    def correlation_matrix(self, rel: str) -> tuple[list[int], list[list[float]]] | None:
        """A sweep's Table 1 / Table 2 CSV: motor ids and the square correlation matrix."""
        rows = self.csv_rows(rel, "1")
        if rows is None:
            return None
        try:
            ids = [int(h.lstrip("M")) for h in rows[0][1:]]
            matrix = [[float(v) for v in r[1:]] for r in rows[1:]]
        except ValueError as exc:
            raise SectionError(f"{rel}: expected motor labels M<id> and numbers ({exc})") from None
        if len(matrix) != len(ids) or any(len(r) != len(ids) for r in matrix):
            raise SectionError(f"{rel}: expected a square matrix, got {len(matrix)} rows of {len(ids)} motors")
        return ids, matrix

    def figure34_rows(self, entries: Mapping[str, Any]) -> list[dict[str, Any]]:
        """Figure 34's numbers: ``stage1_sweep/figure34.csv``, else the sweep's ``entries`` (summary.json)."""
        rel = f"{SWEEP}/figure34.csv"
        rows = self.csv_rows(rel, "1") if self.exists(rel) else None
        out: list[dict[str, Any]] = []
        if rows is not None:
            header = rows[0]
            for r in rows[1:]:
                rec = dict(zip(header, r, strict=False))
                try:
                    out.append(
                        {
                            "dataset": rec["dataset"],
                            "method": rec["method"],
                            "grid": rec["grid"],
                            "mean": float(rec["mean_score"]),
                            "std": float(rec["std"]),
                            "restarts": rec.get("restarts", "?"),
                            "abs": as_float(rec.get("abs_corr_mean")),
                            "effects": as_float(rec.get("network_effects_mean")),
                            "effects_unable": rec.get("network_effects_unable") or None,
                            "diverged": rec.get("diverged", "?"),
                        }
                    )
                except (KeyError, ValueError) as exc:
                    raise SectionError(f"{rel}: unexpected row {r} ({type(exc).__name__}: {exc})") from None
            return out
        for name, entry in entries.items():
            for method, grids in (entry.get("figure34") or {}).items():
                for grid, s in grids.items():
                    out.append(
                        {
                            "dataset": name,
                            "method": method,
                            "grid": grid,
                            "mean": float(s["mean"]),
                            "std": float(s["std"]),
                            "restarts": len(s.get("scores", [])),
                            "abs": as_float(
                                (entry.get("abs_correlation") or {}).get(method, {}).get(grid, {}).get("mean")
                            ),
                            "effects": as_float(
                                (entry.get("network_effects") or {}).get(method, {}).get(grid, {}).get("mean")
                            ),
                            "effects_unable": (entry.get("network_effects") or {})
                            .get(method, {})
                            .get(grid, {})
                            .get("unable"),
                            "diverged": s.get("diverged", "?"),
                        }
                    )
        return out

    def limits(self) -> LearnedLimits | None:
        """``limits.yaml`` (bhr_learning.stage2.limits.read_limits), or None when absent or unreadable."""
        rel = "limits.yaml"
        return self._typed(rel, "2", read_limits, (LimitsError,))

    def limit_points(self) -> dict[str, np.ndarray] | None:
        """``limit_points.yaml``'s points by name, each ``[x, y, s]`` (bhr_learning.stage2.read_limit_points)."""
        rel = "limit_points.yaml"
        points = self._typed(rel, "2", read_limit_points, (LimitsError,))
        return None if points is None else dict(zip(LIMIT_POINT_NAMES, points, strict=True))

    def stage2_summary(self) -> Stage2Summary | None:
        """``stage2_summary.json`` (bhr_learning.stage2.Stage2Summary), or None when absent or unreadable."""
        rel = "stage2_summary.json"
        return self._typed(rel, "2", Stage2Summary.read, (Stage2Error,))

    def feature_spread(self, features: Sequence[str]) -> dict[str, float]:
        """The standard deviation of each of ``features`` over ``ponnet_validation.csv``'s rows."""
        rows = self._once("ponnet_validation.csv", lambda: self.csv_rows("ponnet_validation.csv", "2"))
        if not rows:
            return {}
        header = rows[0]
        out = {}
        for f in features:
            if f in header:
                k = header.index(f)
                values = [v for v in (as_float(r[k]) for r in rows[1:] if k < len(r)) if v is not None]
                if len(values) > 1:
                    mean = sum(values) / len(values)
                    out[f] = math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))
        return out

    def stage2_check(self) -> WorldCheck | None:
        """``stage2_check.json`` (:class:`bhr_ws.world_check.WorldCheck`), or None when absent or unreadable."""
        rel = "stage2_check.json"
        return self._typed(rel, "2", WorldCheck.read, (CheckFileError,))

    def dtw(self) -> DtwTable | None:
        """Table 3 from ``dtw.json`` (:class:`bhr_imitation.table3.Table3File`), else ``dtw.csv``; None if neither.

        ``dtw.csv`` is read only when ``dtw.json`` is absent: a ``dtw.json`` the reader refuses is a problem.
        """
        if self.exists("dtw.json"):
            table3 = self._typed("dtw.json", "3", Table3File.read, (Table3FileError,))
            if table3 is None:
                return None
            matrix = np.asarray(table3.matrix, dtype=float).tolist()
            return DtwTable(list(table3.labels), list(table3.labels), matrix, table3, "dtw.json")
        self.absent("dtw.json", "3")
        csv_rows = self.csv_rows("dtw.csv", "3")
        if csv_rows is None:
            return None
        body = csv_rows[1:]
        rows, cols, matrix = as_matrix([r[1:] for r in body], [r[0] for r in body], csv_rows[0][1:], "dtw.csv")
        return DtwTable(rows, cols, matrix, None, "dtw.csv")
