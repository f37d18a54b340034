"""``bhr evaluate stage1``: options, the table, the summary's intervals, the figure, resuming, the runners' plumbing.

The learner is replaced by a small fake where the test is about the evaluation itself; one test runs the real
offline harness and learner on two worlds.
"""

from __future__ import annotations

import inspect
import json
import sys
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from bhr_learning.stage1 import learn_body_schema
from bhr_learning.stage1.learn import BodySchema
from bhr_ws import evaluate
from bhr_ws.cli import main
from bhr_ws.evaluation_table import (
    COLUMNS,
    CSV_FILE,
    FIGURE_FILE,
    SUMMARY_FILE,
    EvaluationError,
    EvaluationRow,
    Verdict,
    plot_evaluation,
    read_rows,
    summarise,
    verdict,
    wilson_interval,
    world_axes,
    write_rows,
)
from bhr_ws.worlds import load_world


# -- options ----------------------------------------------------------------------------------------------
def test_seeds_are_a_count_a_range_or_a_list():
    assert evaluate.parse_seeds("1") == [0]
    assert evaluate.parse_seeds("3") == [0, 1, 2]
    assert evaluate.parse_seeds("5-7") == [5, 6, 7]
    assert evaluate.parse_seeds("4,9, 11") == [4, 9, 11]
    for bad in ("0", "7-5", "x", "1,1", "", "1,,a"):
        with pytest.raises(EvaluationError, match="--seeds"):
            evaluate.parse_seeds(bad)


def test_options_are_checked(tmp_path):
    for kwargs, match in [
        ({"modes": ("graph", "live")}, "modes"),
        ({"jobs": 0}, "jobs"),
        ({"estimator": "lstsq"}, "estimator"),
        ({"trials": 2, "steps": 10}, "50 rows"),
        ({"rtf": 0.0}, "rtf"),
        ({"sessions": 0}, "sessions"),
        ({"seeds": ()}, "seeds"),
    ]:
        with pytest.raises(EvaluationError, match=match):
            evaluate.EvaluationOptions(out=tmp_path, **kwargs)


def test_the_command_rejects_bad_arguments_before_running(tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(["evaluate", "stage1", "--out", str(out), "--seeds", "x"]) == 2
    assert "--seeds 'x'" in capsys.readouterr().err
    assert main(["evaluate", "stage1", "--out", str(out), "--jobs", "0", "--mode", "graph"]) == 2
    assert "jobs must be an integer >= 1" in capsys.readouterr().err
    assert main(["evaluate", "stage1", "--out", str(out), "--mode", "graph", "--worlds", "random:5-2"]) == 2
    assert "the range ends before it starts" in capsys.readouterr().err
    missing = tmp_path / "nope.yaml"
    assert main(["evaluate", "stage1", "--out", str(out), "--mode", "graph", "--worlds", str(missing)]) == 2
    assert "cannot read the world overlay" in capsys.readouterr().err
    assert not (out / CSV_FILE).exists()
    with pytest.raises(SystemExit):
        main(["evaluate", "stage1", "--mode", "live"])


def test_a_graph_run_is_the_quick_demos_stage_1_in_its_own_folder(tmp_path):
    command = evaluate.demo_command("random:3", 2, tmp_path / "random-3-seed2", 2.0)
    assert command[:3] == [sys.executable, "-m", "bhr_ws.cli"]
    assert command[3:] == ["demo", "--quick", "--stage", "1", "--world", "random:3", "--seed", "2",
                           "--out", str(tmp_path / "random-3-seed2"), "--rtf", "2"]  # fmt: skip
    assert evaluate.run_folder_name("random:3", 2) == "random-3-seed2"
    assert evaluate.run_folder_name("config/worlds/example.yaml", 0) == "config-worlds-example.yaml-seed0"


# -- the table and the summary ----------------------------------------------------------------------------
def test_wilson_interval_matches_hand_values():
    # 38 of 40: p = 0.95, z = 1.96: centre 0.9106, half-width 0.0756.
    low, high = wilson_interval(38, 40)
    assert low == pytest.approx(0.8350, abs=1e-4) and high == pytest.approx(0.9862, abs=1e-4)
    low, high = wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_verdicts_of_old_and_undecided_schemas():
    old = verdict([[6, 4, 2], [5, 3, 1]], "curvature", {"curvature": {}})
    assert old == Verdict([[1, 3, 5], [2, 4, 6]], [[1, 3, 5], [2, 4, 6]], True, None, None, "curvature")
    assert old.right([[2, 4, 6], [1, 3, 5]])
    model = {"confidence": 1.2, "min_confidence": 3.0, "decided": False, "best": [[1, 2, 3], [4, 5, 6]], "why": "z"}
    undecided = verdict(None, "limb_model", {"limb_model": model})
    assert (undecided.found, undecided.best, undecided.decided) == (None, [[1, 2, 3], [4, 5, 6]], False)
    assert (undecided.confidence, undecided.threshold, undecided.why) == (1.2, 3.0, "z")
    assert not undecided.right([[1, 2, 3], [4, 5, 6]])
    decided = verdict([[1, 2, 3], [4, 5, 6]], "limb_model", {"limb_model": {**model, "decided": True}})
    assert decided.decided and not decided.right([[1, 3, 5], [2, 4, 6]])


def test_world_axes():
    default = world_axes(load_world("default"))
    assert default.start_pose_max_deg == 0 and default.mirrored_count == 0 and not default.wiring_permuted
    assert default.camera_shift_mm == 0 and default.jpeg_quality == 0
    world = load_world("random:4")
    axes = world_axes(world)
    body = world.overlay["world"]
    assert axes.start_pose_max_deg == pytest.approx(max(abs(s["initial_deg"]) for s in body["servos"].values()))
    assert axes.mirrored_count == sum(s["mirrored"] for s in body["servos"].values()) == len(world.mirrored())
    assert axes.upper_arm_delta_mm == pytest.approx(1000 * (body["build"]["upper_arm_length"] - 0.068), abs=0.01)
    assert axes.dead_band_ticks == body["servo"]["dead_band_ticks"]
    assert axes.camera_noise_sigma == body["camera"]["noise_sigma"]


def _row(spec: str, seed: int = 0, mode: str = "offline", outcome: str = "right", confidence: float = 5.0):
    world = load_world(spec)
    truth = world.truth_limbs()
    wrong = [[1, 2, 3], [4, 5, 6]] if sorted(map(sorted, truth)) != [[1, 2, 3], [4, 5, 6]] else [[1, 2], [3, 4, 5, 6]]
    if outcome == "error":
        return EvaluationRow.measured(world, seed, mode, None, 1.0, note="RuntimeError('x')")
    found = {"right": truth, "wrong": wrong, "undecided": None}[outcome]
    model = {"confidence": confidence, "min_confidence": 3.0, "decided": found is not None, "best": found or wrong}
    return EvaluationRow.measured(world, seed, mode, verdict(found, "limb_model", {"limb_model": model}), 2.0)


def test_rows_round_trip_through_the_csv(tmp_path):
    rows = [_row("random:1"), _row("random:2", 1, "graph", "undecided", 1.5), _row("default", 0, "graph", "error")]
    path = tmp_path / CSV_FILE
    write_rows(path, rows)
    assert read_rows(path) == rows
    text = path.read_text().splitlines()
    assert text[0] == ",".join(COLUMNS)
    assert ",undecided," in text[2] and rows[1].outcome == "undecided" and rows[2].outcome == "error"
    path.write_text("world,seed\nrandom:1,0\n")
    with pytest.raises(EvaluationError, match="not this version's columns"):
        read_rows(path)


def test_summary_counts_with_wilson_intervals_and_the_figure(tmp_path):
    outcomes = ["right"] * 7 + ["undecided", "wrong", "error"]
    rows = [_row(f"random:{i}", 0, "offline", o) for i, o in enumerate(outcomes)]
    rows += [_row("random:0", 0, "graph"), _row("random:1", 0, "graph", "undecided", 0.5)]
    summary = summarise(rows)
    offline, graph = summary["modes"]["offline"], summary["modes"]["graph"]
    assert offline["right"]["text"] == "7 of 10" and offline["right"]["rate"] == 0.7
    assert offline["right"]["ci95"] == [round(v, 4) for v in wilson_interval(7, 10)]
    assert offline["confidently_wrong"]["text"] == "1 of 10" and offline["wrong_worlds"] == ["random:8 seed 0"]
    assert offline["undecided"]["k"] == 1 and offline["errors"]["k"] == 1 and offline["decided"]["k"] == 8
    assert graph["right"]["text"] == "1 of 2" and graph["undecided"]["text"] == "1 of 2"
    figure = plot_evaluation(rows, tmp_path / FIGURE_FILE)
    assert figure.stat().st_size > 10_000 and figure.read_bytes()[:4] == b"\x89PNG"


# -- running, resuming ------------------------------------------------------------------------------------
def _fake_babbling(*, seed, sim_config, trials, steps, **_):
    n = trials * steps
    # Each session's rows carry its babbler seed in the first column, so the learner's call shows every session.
    X = np.zeros((n, 8))  # noqa: N806
    X[:, 0] = seed
    return SimpleNamespace(X=X, trial=np.repeat(np.arange(trials), steps), motor_ids=[1, 2, 3, 4, 5, 6],
                           image_rotation=np.zeros(n), sim=sim_config)  # fmt: skip


def _fake_learner(calls: list):
    """Decided and right on even seeds, undecided on odd ones; records its keyword arguments, and per call the
    babbler seeds and trial ids it was given (``sessions``, ``trials``)."""

    def learn(X, trial, motor_ids, **kwargs):  # noqa: N803
        calls.append({**kwargs, "sessions": sorted({int(v) for v in X[:, 0]}), "trials": sorted(set(trial.tolist()))})
        truth = [[1, 3, 5], [2, 4, 6]]
        decided = kwargs["seed"] % 2 == 0
        model = {"confidence": 6.0 if decided else 1.0, "min_confidence": 3.0, "decided": decided, "best": truth}
        evidence = {"limb_model": model, "trials": len(set(trial.tolist()))}
        return SimpleNamespace(limbs=truth if decided else None, readout="limb_model", evidence=evidence)

    return learn


def test_offline_evaluation_appends_rows_and_a_rerun_skips_finished_ones(tmp_path, monkeypatch):
    calls: list = []
    monkeypatch.setattr(evaluate, "simulate_babbling", _fake_babbling)
    monkeypatch.setattr(evaluate, "learn_body_schema", _fake_learner(calls))
    said: list[str] = []
    options = evaluate.EvaluationOptions(
        out=tmp_path, modes=("offline",), offline_worlds=("default", "random:0"), seeds=(0, 1), jobs=1
    )
    assert evaluate.evaluate_stage1(options, said.append) == 0
    rows = read_rows(tmp_path / CSV_FILE)
    assert [(r.world, r.seed) for r in rows] == [("default", 0), ("default", 1), ("random:0", 0), ("random:0", 1)]
    assert calls[0]["study"] is False and calls[0]["limb_sizes"] == [3] and calls[0]["view_extra"] is not None
    default = rows[0]
    assert default.right and default.decided and default.found_limbs == [[1, 3, 5], [2, 4, 6]]
    assert rows[1].outcome == "undecided" and rows[1].best_limbs == [[1, 3, 5], [2, 4, 6]]
    # Decided from the first session: 16 trials. Undecided: babbled again (seeds 1, 1001, 2001, as the demo), up
    # to 3 sessions, each learned with the sessions before it and its trials numbered on.
    assert default.trials == 16 and rows[1].trials == 48
    odd = [c for c in calls if c["seed"] == 1][:3]
    assert [c["sessions"] for c in odd] == [[1], [1, 1001], [1, 1001, 2001]]
    assert [c["trials"] for c in odd] == [list(range(16)), list(range(32)), list(range(48))]
    summary = json.loads((tmp_path / SUMMARY_FILE).read_text())
    assert summary["modes"]["offline"]["undecided"]["text"] == "2 of 4"
    assert (tmp_path / FIGURE_FILE).is_file()
    assert any("offline 4/4" in line for line in said)

    # A rerun with one more world runs only that world's seeds; an error row runs again.
    write_rows(tmp_path / CSV_FILE, [*rows[:3], EvaluationRow.measured(load_world("random:0"), 1, "offline", None, 0)])
    calls.clear()
    more = evaluate.EvaluationOptions(
        out=tmp_path, modes=("offline",), offline_worlds=("default", "random:0", "random:1"), seeds=(0, 1), jobs=1
    )
    assert evaluate.evaluate_stage1(more, said.append) == 0
    assert [(c["seed"], len(c["sessions"])) for c in calls] == [(1, 1), (1, 2), (1, 3), (0, 1), (1, 1), (1, 2), (1, 3)]
    again = read_rows(tmp_path / CSV_FILE)
    assert [(r.world, r.seed) for r in again[3:]] == [("random:0", 1), ("random:1", 0), ("random:1", 1)]
    assert all(r.status == "ok" for r in again) and len({r.key for r in again}) == 6


def test_an_offline_failure_is_an_error_row_and_a_world_runs_once(tmp_path, monkeypatch):
    def broken(*_args, **_kwargs):
        raise ValueError("X: expected at least 50 finite rows")

    monkeypatch.setattr(evaluate, "simulate_babbling", _fake_babbling)
    monkeypatch.setattr(evaluate, "learn_body_schema", broken)
    worlds = ("default", "default")  # listed twice, run once
    options = evaluate.EvaluationOptions(out=tmp_path, modes=("offline",), offline_worlds=worlds, jobs=1)
    assert evaluate.evaluate_stage1(options, lambda _: None) == 1
    (row,) = read_rows(tmp_path / CSV_FILE)
    assert row.outcome == "error" and "50 finite rows" in row.note


_FAKE_DEMO = """
import sys
from pathlib import Path
from bhr_learning.stage1.learn import BodySchema
out = Path(sys.argv[sys.argv.index("--out") + 1])
BodySchema([[1, 3, 5], [2, 4, 6]], "curvature", [1, 2, 3, 4, 5, 6]).write(out / "body_schema.yaml")
print("stage 1 done")
"""


def test_a_graph_run_reads_the_schema_its_demo_wrote(tmp_path, monkeypatch):
    def fake(spec, seed, folder, rtf):
        return [sys.executable, "-c", _FAKE_DEMO, "--out", str(folder)]

    monkeypatch.setattr(evaluate, "demo_command", fake)
    (tmp_path / "default-seed0").mkdir()
    BodySchema([[9]], "stale", [9]).write(tmp_path / "default-seed0" / "body_schema.yaml")
    row = evaluate.run_graph("default", 0, tmp_path)
    assert row.mode == "graph" and row.outcome == "right" and row.note == ""
    assert "stage 1 done" in (tmp_path / "default-seed0" / "demo.log").read_text()

    monkeypatch.setattr(evaluate, "demo_command", lambda *a: [sys.executable, "-c", "raise SystemExit(1)"])
    failed = evaluate.run_graph("default", 1, tmp_path)
    assert failed.outcome == "error" and failed.note.startswith("exit 1: no run.json")


def test_stopping_a_graph_evaluation_stops_its_demos(tmp_path, monkeypatch):
    sleeper = "import time\ntry:\n    time.sleep(60)\nexcept KeyboardInterrupt:\n    raise SystemExit(130)"
    monkeypatch.setattr(evaluate, "demo_command", lambda *a: [sys.executable, "-c", sleeper])
    children = evaluate._Children()
    outcome: list = []

    def run() -> None:
        try:
            evaluate.run_graph("default", 0, tmp_path, children=children)
        except KeyboardInterrupt:
            outcome.append("interrupted")

    thread = threading.Thread(target=run)
    thread.start()
    deadline = time.monotonic() + 10
    while not children.running and time.monotonic() < deadline:
        time.sleep(0.05)
    (child,) = children.running.values()
    time.sleep(0.5)  # the child's interpreter is up and sleeping
    started = time.monotonic()
    children.stop_all()
    thread.join(10)
    assert outcome == ["interrupted"] and child.returncode == 130 and time.monotonic() - started < 10


# -- the real harness -------------------------------------------------------------------------------------
@pytest.mark.skipif(
    "study" not in inspect.signature(learn_body_schema).parameters,
    reason="needs the learner that can leave the schema undecided (limb_sizes=, study=)",
)
def test_offline_runs_on_two_worlds_with_the_real_learner(tmp_path):
    options = evaluate.EvaluationOptions(
        out=tmp_path,
        modes=("offline",),
        offline_worlds=("default", "random:0"),
        jobs=1,
        trials=8,
        steps=30,
        sessions=2,
    )
    evaluate.evaluate_stage1(options, lambda _: None)
    rows = read_rows(tmp_path / CSV_FILE)
    assert [r.status for r in rows] == ["ok", "ok"], [r.note for r in rows]
    assert all(r.confidence is not None and r.threshold is not None for r in rows)
    assert not any(r.outcome == "wrong" for r in rows)
    # One or two sessions of 8 trials; an undecided schema only after both.
    assert all(r.trials in (8, 16) and (r.decided or r.trials == 16) for r in rows), [
        (r.decided, r.trials) for r in rows
    ]
