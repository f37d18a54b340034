"""The run report (``bhr_ws.report``) on run folders made by the real producers on tiny data.

A module fixture builds one complete run folder: stage 1 with ``run_sweep`` on two short simulated babbling
sessions (geometric fixation, 2 restarts, 2 small grids) plus ``write_body_schema`` and the learner's
``write_babbling_data``; stage 2 with ``learn_stage2`` on a small synthetic exploration bag (a small network,
few epochs) plus a ``stage2_check.json`` written by bhr_ws.world_check's writer; stage 3 with a hand-made matrix
written by dtw.json's writer (``bhr_imitation.table3.Table3File``), a ``dtw.csv`` and three small PNGs (the
imitator writes the real ones). Partial and broken folders are copies of it with files removed or damaged.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from bhr_imitation.features import FEATURES
from bhr_imitation.table3 import Table3File
from bhr_ws.report import main, render_report, write_report
from bhr_ws.world_check import TargetPool, WorldCheck

LABELS = ["push", "pull", "lift-left", "lift-right"]
SEC = 1_000_000_000
TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types


class _Page(HTMLParser):
    """Collects what the tests check: image sources, links, tags that would load something from outside."""

    def __init__(self) -> None:
        super().__init__()
        self.images: list[str] = []
        self.links: list[str] = []
        self.tags: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs["src"])
        if tag == "a" and "href" in attrs:
            self.links.append(attrs["href"])


def parse(page: str) -> _Page:
    parser = _Page()
    parser.feed(page)
    return parser


def missing_box(page: str) -> str:
    match = re.search(r'<div class="missing-box" id="missing">(.*?)</div>', page, re.S)
    return match.group(1) if match else ""


def names_for(box: str, reason: str) -> str:
    """The box's line (files, then the reason) that gives ``reason``; empty if none does."""
    return next((li for li in box.split("<li>") if reason in li), "")


# --- the run folder ---------------------------------------------------------------------------------------
def _header(t_ns: int):
    sec, nsec = divmod(t_ns, SEC)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="")


def write_exploration_bag(path: Path, names: list[str], frames: int = 120) -> None:
    """Random poses at 10 Hz and two markers that move smoothly with them (enough for PONNET to learn)."""
    from bhr_learning.bags import BagWriter, topic_spec

    rng = np.random.default_rng(0)
    writer = BagWriter(path)
    js = writer.add_topic(topic_spec("/joint_states", "sensor_msgs/msg/JointState"))
    mk = writer.add_topic(topic_spec("/markers", "visualization_msgs/msg/ImageMarker"))
    colour = T["std_msgs/msg/ColorRGBA"](r=0.0, g=0.0, b=0.0, a=0.0)
    for k in range(frames):
        q = rng.uniform(-0.8, 0.8, size=6)
        t = 100 * SEC + k * 100_000_000
        state = T["sensor_msgs/msg/JointState"](
            header=_header(t), name=names, position=q, velocity=np.array([]), effort=np.zeros(6)
        )
        writer.write(js, t, bytes(TS.serialize_cdr(state, "sensor_msgs/msg/JointState")))
        for ns, (x, y, s) in (
            ("red", (420 + 80 * q[0] + 40 * q[4], 240 + 90 * q[2], 30 + 5 * q[0])),
            ("green", (220 + 80 * q[1] - 40 * q[5], 240 + 90 * q[3], 30 + 5 * q[1])),
        ):
            marker = T["visualization_msgs/msg/ImageMarker"](
                header=_header(t),
                ns=ns,
                id=0,
                type=0,
                action=0,
                position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
                scale=float(s),
                outline_color=colour,
                filled=1,
                fill_color=colour,
                lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
                points=[],
                outline_colors=[],
            )
            writer.write(mk, t, bytes(TS.serialize_cdr(marker, "visualization_msgs/msg/ImageMarker")))
    writer.close()


def write_stage3(run: Path) -> None:
    """Stage 3's files: a 4x4 matrix with a minimal diagonal by hand, and three small figures."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    matrix = [[1.1, 3.5, 6.0, 7.2], [3.9, 1.4, 5.5, 6.1], [6.6, 5.9, 1.7, 8.8], [7.0, 6.4, 9.0, 2.2]]
    series = [[2.1, 2.0, 2.9, 3.2], [2.7, 1.2, 3.2, 2.8], [3.2, 3.3, 2.3, 2.9], [2.4, 2.9, 2.8, 2.3]]
    Table3File(
        labels=LABELS,
        matrix=np.array(matrix),
        scope="pooled",
        matrices={"pooled": np.array(matrix), "series": np.array(series)},
        every_diagonal_is_minimum=True,
        study_table3={"labels": LABELS, "diagonal": dict(zip(LABELS, [1.22, 1.6, 1.62, 2.69], strict=True))},
        retargeting={
            "fit": "workspace",
            "residual_px": 3.4,
            "limit_points_residual_px": 140.2,
            "smoothing": {"method": "savgol", "window": 5},
            "affine": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        },
        clamped={label: {"right": 0, "left": 2} for label in LABELS},
        lost_markers={label: {"red": 1, "green": 0} for label in LABELS},
        samples={label: {"steps": 30, "bvh_frames": 400} for label in LABELS},
        period_s=0.125,
        human={
            "columns": "the mapped human",
            "scope": "pooled",
            "normalisation": "common",
            # push's row minimum is pull's column: the study table misses what the tracking table holds.
            "matrix": [[2.5, 2.0, 6.0, 7.0], [3.0, 2.4, 5.0, 6.0], [6.0, 5.0, 1.9, 8.0], [7.0, 6.0, 9.0, 2.6]],
            "every_diagonal_is_minimum": False,
            "axis_shares": {
                label: dict(zip(FEATURES, [0.3, 0.6, 0.01, 0.04, 0.04, 0.01], strict=True))
                for label in [*LABELS, "mean"]
            },
        },
        extra={
            "visibility": {
                "source": "visibility.csv (stage 2)",
                "weight": 1.0,
                "hands": {
                    "red": {
                        "joints": ["r_shoulder_pitch", "r_shoulder_roll", "r_elbow"],
                        "frames": 800,
                        "hidden": 228,
                        "bandwidth": 0.2,
                        "cv": {"folds": 5, "accuracy": 0.81, "base_accuracy": 0.72},
                    }
                },
                "planned_hidden_steps": {label: {"red": 3, "green": 0} for label in LABELS},
                "lost_steps_first_pass": {label: {"red": 5, "green": 0} for label in LABELS},
            }
        },
    ).write(run / "dtw.json")
    rows = [",".join(["", *LABELS])] + [",".join([lab, *map(str, r)]) for lab, r in zip(LABELS, matrix, strict=True)]
    (run / "dtw.csv").write_text("\n".join(rows) + "\n")
    for n in (35, 36, 37):
        fig = Figure(figsize=(3, 2))
        fig.add_subplot().plot(np.sin(np.linspace(0, n, 50)))
        fig.savefig(run / f"figure{n}.png", dpi=50)
    (run / "bags" / "imitation").mkdir(parents=True)


@pytest.fixture(scope="module")
def full_run(tmp_path_factory) -> Path:
    from bhr_driver.robot_model import RobotDescription
    from bhr_learning.learner import write_babbling_data
    from bhr_learning.stage1 import learn_body_schema, run_sweep, write_body_schema
    from bhr_learning.stage2 import learn_stage2
    from bhr_learning.stage2.limits import LearnedLimits, write_limits
    from bhr_learning.stage2.stops import StopEvidence
    from bhr_ws.sim_world import simulate_babbling

    run = tmp_path_factory.mktemp("run")
    # Stage 1.
    independent = simulate_babbling(design="independent", seed=3, estimator="truth", trials=12, steps=40)
    study = simulate_babbling(design="study", seed=0, estimator="truth", trials=5, steps=40)
    result = learn_body_schema(
        independent.X,
        independent.trial,
        independent.motor_ids,
        seed=0,
        restarts=2,
        epochs=5,
        ks=range(2, 8),
        view_extra=independent.image_rotation,
        limb_sizes=[3],
    )
    write_body_schema(result, run / "body_schema.yaml")
    columns = [*independent.joint_names, "fixation_x", "fixation_y"]
    write_babbling_data(run / "babbling_data.csv", columns, independent.X, independent.trial, "test session")
    run_sweep(
        {"independent": independent, "study": study},
        run / "stage1_sweep",
        restarts=2,
        grids=((3, 3), (4, 4)),
        epochs=3,
        lvqs_example_epochs=3,
        ks=range(2, 11),
        limb_sizes=[3],
    )
    for bag in ("babbling", "babbling_study"):
        (run / "bags" / bag).mkdir(parents=True)
    # Stage 2.
    robot = RobotDescription.load()
    write_exploration_bag(run / "bags" / "exploration", robot.joint_names)
    limits = LearnedLimits.from_software(
        robot.joint_names, [j.min for j in robot.joints], [j.max for j in robot.joints]
    )
    limits.record_stop("r_elbow", "min", StopEvidence(math.radians(-52.0), -0.95, 12.0, 0.08))
    write_limits(limits, run / "limits.yaml")
    learn_stage2(run / "bags" / "exploration", run, seed=1, epochs=20, hidden=8)
    WorldCheck(
        targets=30,
        target_pool=TargetPool(held_out=110, whole_in_view=81, image_size=(640, 480)),
        reprojection_px={"median": 4.2, "p95": 21.0, "max": 40.3, "n": 58, "missing": 2},
        cycle_error_px={"median": 2.1, "p95": 6.0, "max": 9.5, "n": 60, "missing": 0},
        target_spread_px={"median": 181.0, "p95": 260.0, "max": 290.0, "n": 60, "missing": 0},
        bound={"median": 15.0, "p95": 80.0},
        within_bound=True,
    ).write(run / "stage2_check.json")
    # Stage 3 and the record.
    write_stage3(run)
    done = {"status": "done", "wall_s": 10.0, "message": ""}
    meta = {
        "command": "bhr demo --seed 7",
        "started": "2025-01-01T12:00:00",
        "seed": 7,
        "quick": False,
        "robot": "sim",
        "wall_s": 30.0,
        "stages": {
            "1": {**done, "details": {"truth_limbs": [[1, 3, 5], [2, 4, 6]], "limbs": result.limbs}},
            "2": done,
            "3": done,
        },
    }
    (run / "run.json").write_text(json.dumps(meta))
    return run


def copy_run(full_run: Path, tmp_path: Path) -> Path:
    run = tmp_path / "run"
    shutil.copytree(full_run, run)
    return run


def edit_meta(run: Path, stage: str, **entry) -> None:
    meta = json.loads((run / "run.json").read_text())
    meta["stages"][stage] = entry
    (run / "run.json").write_text(json.dumps(meta))


# --- tests ----------------------------------------------------------------------------------------------
def test_full_run_shows_every_figure_and_the_studys_numbers(full_run):
    path = write_report(full_run)
    assert path == full_run / "report.html"
    page = path.read_text()
    parsed = parse(page)
    for src in parsed.images:
        assert not re.match(r"[a-z]+:", src), f"image {src} is not a relative path"
        assert (full_run / src).is_file(), f"<img src={src!r}> does not resolve"
    expected = [f"stage1_sweep/figure{n}.png" for n in (14, 28, 29, 32, 33, 34)]
    expected += ["ponnet_learning_curves.png", "ponnet_workspace.png", "ponnet_forward_predictions.png"]
    expected += [*(f"figure{n}.png" for n in (35, 36, 37)), "visibility.png"]
    assert set(expected) <= set(parsed.images), set(expected) - set(parsed.images)
    # The visibility model beside Table 3: each hand's fit, and per motion what it expected against what was lost.
    assert "r_shoulder_pitch, r_shoulder_roll, r_elbow" in page and "228 of 800" in page, "visibility hands table"
    assert "red 3, green 0" in page and "red 5, green 0" in page
    for title in ("Figure 14", "Figure 28", "Figure 29", "Figure 31", "Figure 32", "Figure 33", "Figure 34"):
        assert title in page, title
    for title in ("Figure 35", "Figure 36", "Figure 37", "Table 1", "Table 2", "Table 3"):
        assert title in page, title
    # The study's own numbers beside ours.
    for number in ("k = 10", "0.386", "0.40", "1.22", "1.60", "1.62", "2.69", "3.28", "9.12", "2000 epochs"):
        assert number in page, number
    assert "LVQ and LVQS find the arms" in page
    # One verdict per reproduced item, each a known word.
    verdicts = re.findall(r'<span class="verdict v-[a-z-]+">([a-z ]+)</span>', page)
    assert len(verdicts) >= 14 and set(verdicts) <= {"matched", "partly", "not matched", "not available"}
    # Table 3 by hand: the diagonal is minimal in every row and column.
    table3 = page[page.index("Table 3: DTW") :]
    assert re.search(r'v-matched">matched</span> every robot motion \(4\)', table3)
    assert "columns: the robot&#x27;s own retargeted targets (tracking table)" in table3
    assert "RMS residual 3.4 px" in table3 and "5-95 % box" in table3
    assert "fit of the 8 limit points: 140.2 px" in table3 and "smoothed (savgol) over 5 samples" in table3
    study = table3[table3.index("Table 3 as the study defines it") :]
    assert "Columns: the mapped human; every axis centred" in study
    assert "Every diagonal the minimum of its row and column: False." in study
    assert "<td>60 %</td>" in study and "<td>mean</td>" in study
    assert "right 0, left 2" in table3 and "red 1, green 0" in table3 and "steps 30, bvh_frames 400" in table3
    assert "The same with series normalisation" in table3 and "period_s" in table3
    # The body schema against the simulated wiring (the independent design finds it).
    body = page[page.index("Body schema (body_schema.yaml)") :]
    assert re.search(r'v-matched">matched</span> the learned limbs are exactly the wiring', body)
    # Re-projection within the bound; Figure 31 says what it is in this report.
    assert "30 targets drawn from the 81 of 110 held-out rows whose markers lie wholly in the 640 x 480 image" in page
    assert "median 4.2 &lt; 15.0 px" in page and "Figure 31 is stage 2&#x27;s PONNET figures" in page
    # Offline: no scripts, external style sheets or remote links.
    assert not {"script", "link", "iframe"} & set(parsed.tags)
    assert not [h for h in parsed.links if not h.startswith("#") and re.match(r"[a-z]+:", h)]
    assert "Nothing is missing" in page and not missing_box(page)


def test_interrupted_run_without_stage_3_names_what_is_missing(full_run, tmp_path):
    run = copy_run(full_run, tmp_path)
    for name in ("dtw.json", "dtw.csv", "figure35.png", "figure36.png", "figure37.png"):
        (run / name).unlink()
    shutil.rmtree(run / "bags" / "imitation")
    edit_meta(run, "3", status="interrupted", wall_s=3.2, message="stopped by Ctrl-C; every child was stopped")
    page = write_report(run).read_text()
    box = missing_box(page)
    assert "Stage 3: imitation from motion capture: interrupted" in box
    line = names_for(box, "stage 3 was interrupted before writing it: stopped by Ctrl-C")
    for name in ("dtw.json", "dtw.csv", "figure35.png", "figure37.png", "bags/imitation"):
        assert f"<code>{name}</code>" in line, name
    parsed = parse(page)
    assert "figure35.png" not in parsed.images
    assert all((run / src).is_file() for src in parsed.images)
    # Stages 1 and 2 are still reported in full.
    assert "stage1_sweep/figure34.png" in parsed.images and "ponnet_workspace.png" in parsed.images
    assert 'v-not-available">not available</span> dtw.json / dtw.csv' in page


def test_stage_not_run_and_failed_stage_give_their_reasons(full_run, tmp_path):
    run = copy_run(full_run, tmp_path)
    for name in ("stage2_check.json", "ponnet_workspace.png"):
        (run / name).unlink()
    edit_meta(run, "2", status="failed", wall_s=1.0, message="explorer exited early:\nTraceback <details>")
    shutil.rmtree(run / "stage1_sweep")
    meta = json.loads((run / "run.json").read_text())
    meta["stages"]["1"]["details"]["sweep"] = {"skipped": "the real robot's wiring is not known to the scoring"}
    (run / "run.json").write_text(json.dumps(meta))
    page = render_report(run)
    box = missing_box(page)
    assert "<code>stage2_check.json</code>" in names_for(box, "stage 2 failed: explorer exited early")
    assert "<code>ponnet_workspace.png</code>" in names_for(box, "stage 2 failed: explorer exited early")
    skipped = names_for(box, "the stage 1 sweep was skipped: the real robot")
    assert "<code>stage1_sweep/figure34.png</code>" in skipped and "<code>stage1_sweep/summary.json</code>" in skipped
    # The full message is on the page, escaped.
    assert "Traceback &lt;details&gt;" in page and "<details>" not in page.split("Traceback", 1)[1][:30]


def test_an_undecided_body_schema_is_reported_as_not_learned_with_why(full_run, tmp_path):
    from bhr_learning.stage1 import read_body_schema, write_body_schema

    run = copy_run(full_run, tmp_path)
    schema = read_body_schema(run / "body_schema.yaml")
    schema.limbs = None
    schema.evidence["readout"]["why"] = "undecided: the best grouping is not clear (z = 1.2 < 2.5)"
    write_body_schema(schema, run / "body_schema.yaml")
    assert "limbs: undecided" in (run / "body_schema.yaml").read_text()
    body = write_report(run).read_text()
    body = body[body.index("Body schema (body_schema.yaml)") :]
    assert re.search(r'v-not-matched">not matched</span> undecided, not learned: the best grouping is not clear', body)


def test_malformed_files_are_named_and_the_page_still_builds(full_run, tmp_path):
    run = copy_run(full_run, tmp_path)
    (run / "run.json").write_text('{"seed": 1, "stages": ')
    (run / "stage1_sweep" / "summary.json").write_text("[1, 2, 3]")
    (run / "stage2_check.json").write_text(json.dumps({"bound": 15.0}))
    (run / "dtw.json").write_text(json.dumps({"labels": LABELS, "matrix": [[1.0, 2.0]]}))
    (run / "body_schema.yaml").write_text("body_schema: [unclosed\n")
    (run / "stage2_summary.json").write_text(json.dumps({"config": {}}))
    page = write_report(run).read_text()
    box = missing_box(page)
    assert "<code>run.json</code>: cannot be read as JSON" in box
    assert "<code>stage1_sweep/summary.json</code>: expected a JSON object, found list" in box
    assert "<code>stage2_check.json</code>" in box and "reprojection_px" in box
    assert "<code>dtw.json</code>: &#x27;matrix&#x27; has shape (1, 2), expected 4 x 4" in box
    assert "<code>body_schema.yaml</code>: not valid YAML" in box
    assert "<code>stage2_summary.json</code>: missing key &#x27;bag&#x27;" in box
    # What could be read is still shown.
    parsed = parse(page)
    assert "stage1_sweep/figure34.png" in parsed.images and all((run / s).is_file() for s in parsed.images)


def test_files_the_producers_readers_refuse_are_named_with_their_reason(full_run, tmp_path):
    run = copy_run(full_run, tmp_path)
    (run / "limits.yaml").write_text("limits: {joints: {}}\n")
    (run / "limit_points.yaml").write_text("limit_points: [unclosed\n")
    (run / "babbling_data.csv").write_text("a,b\n1,2\n")
    (run / "dtw.json").write_text("{not json")
    page = render_report(run)
    box = missing_box(page)
    assert "<code>limits.yaml</code>: expected a mapping &#x27;limits&#x27; with a non-empty mapping" in box
    assert "<code>limit_points.yaml</code>: not valid YAML" in box
    assert "<code>babbling_data.csv</code>: no header line" in box
    assert "<code>dtw.json</code>: cannot read the Table-3 file" in box
    assert 'v-not-available">not available</span> limits.yaml: expected a mapping' in page
    assert 'v-not-available">not available</span> limit_points.yaml: not valid YAML' in page
    # A dtw.json that is there but unreadable is not replaced by dtw.csv.
    assert 'v-not-available">not available</span> dtw.json / dtw.csv: cannot read the Table-3 file' in page
    assert "babbling_data.csv cannot be read (no header line" in page


def test_empty_folder_and_hostile_text(tmp_path):
    page = render_report(tmp_path)
    box = missing_box(page)
    assert "<code>run.json</code>: absent" in box
    unknown = names_for(box, "run.json is missing or unreadable, so why is unknown")
    assert "<code>dtw.json</code>" in unknown and "<code>stage1_sweep/figure34.png</code>" in unknown
    (tmp_path / "run.json").write_text(
        json.dumps({"seed": "<script>alert(1)</script>", "robot": "sim", "stages": {"1": {"status": "failed"}}})
    )
    page = render_report(tmp_path)
    assert "<script>" not in page and "&lt;script&gt;alert(1)&lt;/script&gt;" in page
    assert "<code>body_schema.yaml</code>" in names_for(missing_box(page), "stage 1 failed")
    assert "<code>dtw.json</code>" in names_for(missing_box(page), "run.json gives no status for stage 3")


def test_console_entry_rewrites_the_report(full_run, tmp_path, capsys):
    run = copy_run(full_run, tmp_path)
    (run / "report.html").unlink(missing_ok=True)
    assert main([str(run)]) == 0
    assert (run / "report.html").is_file() and capsys.readouterr().out.strip() == str(run / "report.html")
    assert main([str(tmp_path / "nowhere")]) == 1
    assert "not a run folder" in capsys.readouterr().err


def test_table3_and_figure34_verdicts_by_hand(tmp_path):
    # Pull's robot motion is nearer the push demonstration (3.0 < 3.5).
    matrix = [[1.0, 4.0, 6.0, 7.0], [3.0, 3.5, 5.0, 6.0], [6.0, 5.0, 1.5, 8.0], [7.0, 6.0, 9.0, 2.0]]
    Table3File(labels=LABELS, matrix=np.array(matrix)).write(tmp_path / "dtw.json")
    sweep = tmp_path / "stage1_sweep"
    sweep.mkdir()
    rows = ["dataset,method,grid,mean_score,std,restarts,abs_corr_mean,network_effects_mean,diverged,mean_converged"]
    for method, score in (("SOM", 0.3), ("LVQ", 1.0), ("LVQS", 0.9)):
        rows += [f"study,{method},{g},{score},0.0,50,{score},1.0,0,{score}" for g in ("5x5", "7x7")]
    (sweep / "figure34.csv").write_text("\n".join(rows) + "\n")
    page = render_report(tmp_path)
    table3 = page[page.index("Table 3: DTW") :]
    assert 'v-partly">partly</span> 3 of 4 motions closest to their own; not: pull' in table3
    figure36 = page[page.index("Figure 36: pull") :]
    assert 'v-not-matched">not matched</span>' in figure36[:2000]
    figure34 = page[page.index("Figure 34: do the networks") :]
    assert 'v-matched">matched</span> study: LVQ/LVQS mean 0.95, SOM 0.30' in figure34
    # A readout the sweep marks as structurally unable is labelled with the reason, not shown as a score.
    why = "structurally unable: the view targets are the means of k = 2 fixation classes"
    header = rows[0] + ",network_effects_unable"
    labelled = [header] + [r + (f",{why}" if ",LVQS," in r else ",") for r in rows[1:]]
    (sweep / "figure34.csv").write_text("\n".join(labelled) + "\n")
    figure34 = render_report(tmp_path)
    figure34 = figure34[figure34.index("Figure 34: do the networks") :]
    assert "LVQS network effects: " + why in figure34
    assert figure34.count(">unable<") == 2


def test_figures_follow_the_imitated_motions(tmp_path):
    from bhr_ws.report import figure_groups

    assert figure_groups(["pull", "lift-right", "push", "lift-left"]) == {
        35: ["push"],
        36: ["pull"],
        37: ["lift-left", "lift-right"],
    }
    assert figure_groups(list("abcde")) == {35: ["a", "b"], 36: ["c", "d"], 37: ["e"]}
    assert figure_groups(["wave"]) == {35: ["wave"]}
    # One user motion: Figure 35 only; 36 and 37 are not expected, so not "missing".
    Table3File(labels=["wave"], matrix=np.array([[0.8]])).write(tmp_path / "dtw.json")
    page = render_report(tmp_path)
    assert "Figure 36: not written, as this run imitated only 1 motion(s)" in page
    box = missing_box(page)
    assert "<code>figure35.png</code>" in box and "figure36.png" not in box and "figure37.png" not in box
