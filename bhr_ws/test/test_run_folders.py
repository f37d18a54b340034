"""``run.json``: the demo's record of a run, written and read by :class:`bhr_ws.run_folders.RunRecord`."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bhr_ws import run_folders
from bhr_ws.run_folders import RUN_FILE_VERSION, RunFileError, RunRecord


def start(path, command="bhr demo --quick"):
    return RunRecord.resume(path, command=command, seed=3, quick=True, robot="sim", plan={"trials": 16})


def test_a_record_is_written_stage_by_stage_and_read_back(tmp_path):
    path = tmp_path / "run.json"
    record = start(path)
    record.write(path)
    data = json.loads(path.read_text())
    assert data["version"] == RUN_FILE_VERSION and data["seed"] == 3 and data["plan"] == {"trials": 16}
    assert data["stages"]["2"] == {"status": "not run", "wall_s": None, "message": ""} and "wall_s" not in data
    record.set_stage(1, "done", 12.34, "", limbs=[[1, 3, 5], [2, 4, 6]])
    record.set_stage(2, "failed", 3.0, "explorer exited with 1")
    record.finish()
    record.write(path)
    back = RunRecord.read(path)
    assert back == record
    assert back.stages["1"].wall_s == 12.3 and back.stages["1"].details == {"limbs": [[1, 3, 5], [2, 4, 6]]}
    assert back.stages["2"].command == "bhr demo --quick" and back.stages["2"].details is None
    assert back.wall_s == 15.3


def test_a_record_names_its_world_when_it_has_one(tmp_path):
    path = tmp_path / "run.json"
    start(path).write(path)
    assert "world" not in json.loads(path.read_text()) and RunRecord.read(path).world is None
    record = RunRecord.resume(path, command="bhr demo", seed=0, quick=True, robot="sim", plan={}, world="random:4")
    record.write(path)
    assert json.loads(path.read_text())["world"] == "random:4" and RunRecord.read(path) == record


def test_a_later_invocation_continues_the_record(tmp_path):
    path = tmp_path / "run.json"
    first = start(path)
    first.set_stage(1, "done", 10.0)
    first.write(path)
    second = start(path, command="bhr demo --quick --stage 2")
    assert second.started == first.started and second.stages["1"].status == "done"
    assert [i["command"] for i in second.invocations] == ["bhr demo --quick", "bhr demo --quick --stage 2"]


def test_reading_names_what_is_wrong(tmp_path):
    path = tmp_path / "run.json"
    with pytest.raises(FileNotFoundError):
        RunRecord.read(path)
    path.write_text('{"seed": 1, "stages": ')
    with pytest.raises(RunFileError, match="cannot be read as JSON"):
        RunRecord.read(path)
    path.write_text("[1, 2]")
    with pytest.raises(RunFileError, match="expected a JSON object, found list"):
        RunRecord.read(path)
    path.write_text(json.dumps({"version": RUN_FILE_VERSION + 1}))
    with pytest.raises(RunFileError, match="newer"):
        RunRecord.read(path)
    # A record from before the version field; one without a stages mapping says so (stages None).
    path.write_text(json.dumps({"seed": 7, "stages": {"1": {"status": "done", "wall_s": 2.0, "message": ""}}}))
    old = RunRecord.read(path)
    assert old.version == 0 and old.seed == 7 and old.stages["1"].status == "done"
    path.write_text(json.dumps({"seed": 7}))
    assert RunRecord.read(path).stages is None


def test_no_module_is_named_like_a_workspace_folder():
    """Run from the repository root, ``bhr_ws`` is also the workspace folder (a namespace portion on sys.path), so a
    module ``bhr_ws.runs`` was shadowed by the demo's ``bhr_ws/runs/`` folder once a demo had run: keep the names
    of the package's modules apart from the folders the workspace holds or tools create there."""
    package = Path(run_folders.__file__).parent
    workspace_folders = {"runs", "build", "install", "log", "test", "bhr_ws"}
    modules = {p.stem for p in package.glob("*.py")} | {p.name for p in package.iterdir() if p.is_dir()}
    assert not modules & workspace_folders
