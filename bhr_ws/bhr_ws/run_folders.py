"""Run folders: where ``bhr demo`` writes (``bhr_ws/runs/<timestamp>/``) and its record of what ran, ``run.json``.

:class:`RunRecord` is ``run.json``'s one reader and writer: the demo (:mod:`bhr_ws.pipeline`) rewrites it after
every stage change, the report (:mod:`bhr_ws.report`) reads each stage's status, wall time, message and details
from it. See docs/design.md, "The demo".
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

__all__ = [
    "REPO_ROOT",
    "RUNS_DIR",
    "RUN_FILE",
    "RUN_FILE_VERSION",
    "STAGES",
    "RunFileError",
    "RunRecord",
    "StageRecord",
    "latest_run",
    "new_run_folder",
    "run_folder_problem",
]

REPO_ROOT = Path(__file__).resolve().parents[2]
RUNS_DIR = REPO_ROOT / "bhr_ws" / "runs"
STAGES = (1, 2, 3)
RUN_FILE = "run.json"
#: Version 1 added the ``version`` field; files without it (version 0) have the same layout.
RUN_FILE_VERSION = 1


def run_folder_problem(out: str | os.PathLike[str]) -> str | None:
    """Why ``out`` cannot be a run folder (one sentence), or None: it is a folder, or can be created as one."""
    path = Path(out)
    if path.exists():
        if not path.is_dir():
            return f"{path} exists and is not a folder"
        if not os.access(path, os.W_OK | os.X_OK):
            return f"{path} is not writable"
        return None
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        return f"cannot create {path}: {parent} is not a writable folder"
    return None


def new_run_folder(out: str | None) -> Path:
    """``out``, or a new ``bhr_ws/runs/<timestamp>`` folder; created if needed.

    Raises
    ------
    RunFileError
        ``out`` cannot be a run folder (:func:`run_folder_problem` says why); nothing is created.
    """
    folder = Path(out) if out else RUNS_DIR / datetime.now().strftime("%Y%m%d-%H%M%S")
    problem = run_folder_problem(folder)
    if problem is not None:
        raise RunFileError(problem)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def latest_run(requirement: str) -> Path | None:
    """The newest folder under ``bhr_ws/runs`` holding ``requirement`` (a file name), or None."""
    if not RUNS_DIR.is_dir():
        return None
    found = [p for p in RUNS_DIR.iterdir() if (p / requirement).exists()]
    return max(found, key=lambda p: (p / requirement).stat().st_mtime) if found else None


class RunFileError(ValueError):
    """``run.json`` is there but cannot be read (not JSON, not an object, or from a newer version)."""


@dataclass
class StageRecord:
    """One stage's entry in ``run.json``.

    Values are kept as the file gives them (a damaged file's odd value is shown by the report, not hidden), so
    the types below are what the demo writes, not a guarantee.
    """

    #: ``not run``, ``running``, ``done``, ``failed`` or ``interrupted``; None when the file gives none.
    status: str | None = None
    wall_s: float | None = None
    message: str = ""
    #: The command line of the invocation that ran the stage (absent before it ran).
    command: str | None = None
    #: The stage's headline figures (learned limbs, sweep means, DTW matrix, ...), when it finished.
    details: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"status": self.status, "wall_s": self.wall_s, "message": self.message}
        if self.command is not None:
            out["command"] = self.command
        if self.details:
            out["details"] = self.details
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StageRecord:
        return cls(
            status=data.get("status"),
            wall_s=data.get("wall_s"),
            message=data.get("message", ""),
            command=data.get("command"),
            details=data.get("details"),
        )


@dataclass
class RunRecord:
    """``run.json``: what ran, with what options, how long each stage took and with what result."""

    command: str | None = None
    started: str | None = None
    seed: int | None = None
    quick: bool | None = None
    robot: str | None = None
    #: The simulated world's spec (``random:N``, an overlay file) when not the packaged one; its files are in
    #: the run folder's ``world/`` (:meth:`bhr_ws.worlds.World.write`).
    world: str | None = None
    #: The run's :class:`bhr_ws.pipeline.Plan` as a mapping.
    plan: dict[str, Any] | None = None
    #: Every ``bhr`` command that wrote into the folder (``command``, ``started``).
    invocations: list[dict[str, Any]] = field(default_factory=list)
    #: By stage number as text (``"1"``); None when the file has no ``stages`` mapping.
    stages: dict[str, StageRecord] | None = field(default_factory=dict)
    #: Sum of the stages' wall times, written when an invocation ends.
    wall_s: float | None = None
    version: int = RUN_FILE_VERSION

    # -- what the demo does with it --
    @classmethod
    def resume(
        cls,
        path: Path,
        *,
        command: str,
        seed: int,
        quick: bool,
        robot: str,
        plan: dict[str, Any],
        world: str | None = None,
    ) -> RunRecord:
        """The record of a new invocation; one into a folder that has a record continues it (earlier stages kept)."""
        try:
            previous = cls.read(path)
        except (OSError, RunFileError):
            previous = cls()
        now = datetime.now().isoformat(timespec="seconds")
        record = cls(
            command=command,
            started=previous.started or now,
            seed=seed,
            quick=quick,
            robot=robot,
            world=world,
            plan=plan,
            invocations=[*previous.invocations, {"command": command, "started": now}],
            stages=previous.stages or {},
        )
        for stage in STAGES:
            record.stages.setdefault(str(stage), StageRecord(status="not run"))
        return record

    def set_stage(
        self, stage: int, status: str, wall_s: float | None = None, message: str = "", **details: Any
    ) -> None:
        """Replace ``stage``'s entry (wall time rounded to 0.1 s)."""
        wall = None if wall_s is None else round(wall_s, 1)
        self.stages[str(stage)] = StageRecord(status, wall, message, self.command, details or None)

    def finish(self) -> None:
        """Total wall time = the sum over the stages that ran (in this or an earlier invocation)."""
        walls = [e.wall_s for e in (self.stages or {}).values() if e.wall_s is not None]
        self.wall_s = round(sum(walls), 1)

    # -- the file --
    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "version": self.version,
            "command": self.command,
            "started": self.started,
            "seed": self.seed,
            "quick": self.quick,
            "robot": self.robot,
            "plan": self.plan,
            "invocations": self.invocations,
            "stages": None if self.stages is None else {k: v.to_dict() for k, v in self.stages.items()},
        }
        if self.world is not None:
            out["world"] = self.world
        if self.wall_s is not None:
            out["wall_s"] = self.wall_s
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunRecord:
        """The record in ``data`` (a parsed ``run.json``); a stage entry that is not a mapping is left out."""
        version = data.get("version", 0)
        if isinstance(version, int) and version > RUN_FILE_VERSION:
            raise RunFileError(f"version {version} is newer than this code reads ({RUN_FILE_VERSION})")
        stages = data.get("stages")
        invocations = data.get("invocations")
        return cls(
            command=data.get("command"),
            started=data.get("started"),
            seed=data.get("seed"),
            quick=data.get("quick"),
            robot=data.get("robot"),
            world=data.get("world"),
            plan=data.get("plan"),
            invocations=invocations if isinstance(invocations, list) else [],
            stages={k: StageRecord.from_dict(v) for k, v in stages.items() if isinstance(v, dict)}
            if isinstance(stages, dict)
            else None,
            wall_s=data.get("wall_s"),
            version=version,
        )

    @classmethod
    def read(cls, path: Path) -> RunRecord:
        """Read ``run.json``.

        Raises
        ------
        FileNotFoundError
            There is no such file.
        RunFileError
            It is not a JSON object (the message says what it is instead), or a newer version.
        """
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RunFileError(f"cannot be read as JSON ({exc})") from None
        if not isinstance(data, dict):
            raise RunFileError(f"expected a JSON object, found {type(data).__name__}")
        return cls.from_dict(data)

    def write(self, path: Path) -> None:
        """Write ``run.json`` atomically (a reader never sees half a file)."""
        path = Path(path)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=2, default=_json_default) + "\n")
        tmp.replace(path)


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
