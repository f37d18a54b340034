"""``bhr demo --quick`` end to end, as a new user runs it, and its outputs checked against the simulated world.

One quick demo (all three stages through the node graph, about 3 minutes on the 2-core machine) is run once for
the module; the checks read its run folder:
- stage 1: the body schema equals the simulated wiring (arms {1, 3, 5} and {2, 4, 6});
- stage 2: the learned limits, the PONNET files, and the inverse through the world within the stage 2 bound;
- stage 3: both DTW tables (the study's, robot vs the human mapped into its view, and the tracking table, robot
  vs its own targets): each lift nearest its own demonstration (row and column) in the tracking table, dtw.json's
  checks equal to its matrices'; whether push and pull hold too is a rate (benchmarks/table3_rate.py); and the
  real motion-capture clips imitated with this run's own stage-2 PONNET (the left-hand raise nearest itself);
- the report exists and every image it shows is in the run folder; run.json says every stage finished.
A second test interrupts a demo with SIGINT (Ctrl-C) during stage 1 and checks that every child is gone, the bag
was finalised, and the run folder says what is missing.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bhr_ws.graph import DomainLease, ros_environment

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(900)]

BHR = str(Path(sys.executable).parent / "bhr")


def demo_env(tmp: Path, lease: DomainLease) -> dict[str, str]:
    return ros_environment(lease.domain_id, tmp / "log")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("demo")
    run = tmp / "run"
    lease = DomainLease()
    try:
        started = time.monotonic()
        result = subprocess.run(
            [BHR, "demo", "--quick", "--out", str(run)],
            env=demo_env(tmp, lease),
            capture_output=True,
            text=True,
            timeout=900,
        )
        wall = time.monotonic() - started
    finally:
        lease.release()
    print(result.stdout[-4000:])
    print(f"quick demo wall time {wall:.0f} s")
    assert result.returncode == 0, result.stdout[-6000:] + result.stderr[-4000:]
    return run, result


def test_every_stage_finished_and_said_so(quick_run):
    run, result = quick_run
    record = json.loads((run / "run.json").read_text())
    assert {s: e["status"] for s, e in record["stages"].items()} == {"1": "done", "2": "done", "3": "done"}
    for stage in ("1", "2", "3"):
        assert record["stages"][stage]["wall_s"] > 0
    for line in ("== stage 1/3", "== stage 2/3", "== stage 3/3", "trial 1/", "pose 1/", "report: "):
        assert line in result.stdout, line
    for bag in ("babbling", "exploration", "imitation"):
        assert (run / "bags" / bag / "metadata.yaml").is_file(), bag


def test_the_body_schema_matches_the_simulated_wiring(quick_run):
    from bhr_learning.stage1 import read_body_schema

    run, _ = quick_run
    schema = read_body_schema(run / "body_schema.yaml")
    assert schema.decided, schema.why  # the default world, babbling again while undecided: measured to decide
    assert sorted(sorted(int(m) for m in limb) for limb in schema.limbs) == [[1, 3, 5], [2, 4, 6]]
    for figure in ("figure14", "figure28", "figure29", "figure32", "figure33", "figure34"):
        assert (run / "stage1_sweep" / f"{figure}.png").is_file(), figure


def test_the_learned_limits_are_the_simulated_stops(quick_run):
    from test_stage2_pipeline import check_learned_limits

    run, _ = quick_run
    driver_log = (run / "processes" / "stage2" / "dynamixel_driver.stderr.log").read_text()
    check_learned_limits(run, driver_log, run / "bags" / "exploration")


def test_the_learner_cli_learns_what_the_node_learned(quick_run, tmp_path):
    from bhr_learning.stage1 import read_body_schema

    run, _ = quick_run
    learner = str(Path(sys.executable).parent / "learner")
    cli = subprocess.run(
        [learner, "stage1", "--bag", str(run / "bags" / "babbling"), "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert cli.returncode == 0, cli.stderr
    schemas = [read_body_schema(folder / "body_schema.yaml") for folder in (run, tmp_path)]
    for schema in schemas:
        schema.evidence.pop("seconds")  # the one entry that differs between identical runs
    assert schemas[0] == schemas[1], "the learner node and the CLI learned different schemas from one bag and seed"


def test_the_learner_node_answers_while_it_trains(quick_run, ros_graph, tmp_path):
    from std_srvs.srv import Trigger

    run, _ = quick_run
    node = ros_graph.start("learner", {"bag": str(run / "bags" / "babbling"), "stage": 1, "out": str(tmp_path)})
    probe = ros_graph.probe
    status = probe.call(Trigger, "/learner/status", Trigger.Request(), timeout=30)
    assert not status.success and status.message.startswith("idle")
    started = probe.call(Trigger, "/learner/train", Trigger.Request(), timeout=10)
    assert started.success, started.message
    again = probe.call(Trigger, "/learner/train", Trigger.Request(), timeout=10)
    assert not again.success and "already running" in again.message
    deadline = time.monotonic() + 180
    while (status := probe.call(Trigger, "/learner/status", Trigger.Request(), timeout=10)).message.startswith(
        "running"
    ):
        assert time.monotonic() < deadline, status.message
        time.sleep(0.5)
    assert status.success and status.message.startswith("succeeded: Body schema"), status.message
    assert "training succeeded" in node.stderr()


def test_ponnet_reaches_its_targets_through_the_world(quick_run):
    from bhr_learning.stage2.limits import read_limits
    from bhr_ws.world_check import REPROJECTION_BOUND_PX

    run, _ = quick_run
    limits = read_limits(run / "limits.yaml")
    assert {j.name for j in limits.joints if "stop" in (j.source("min"), j.source("max"))}, "no stop found"
    for name in ("ponnet_forward.json", "ponnet_inverse.json", "limit_points.yaml", "stage2_summary.json"):
        assert (run / name).is_file(), name
    check = json.loads((run / "stage2_check.json").read_text())
    stats = check["reprojection_px"]
    print(f"re-projection error median {stats['median']:.1f} px, p95 {stats['p95']:.1f} px")
    # Targets wholly in view (bhr_ws.world_check): offline over seventeen run folders at most 2 of 20-40 hand
    # positions were lost; drawing from every held-out row, one CI run lost 5 of 20 here.
    assert stats["missing"] <= 0.2 * (stats["n"] + stats["missing"])
    assert check["target_pool"]["whole_in_view"] <= check["target_pool"]["held_out"]
    assert stats["median"] < REPROJECTION_BOUND_PX["median"] and stats["p95"] < REPROJECTION_BOUND_PX["p95"]


def test_each_imitation_is_nearest_its_own_demonstration(quick_run):
    """Table 3 as every run must show it: the lifts nearest their own demonstrations, dtw.json's own check equal to
    the matrix's.

    Whether push and pull are too varies from run to run (docs/findings.md, stage 3: a hand hidden behind the
    forearm through most of pull), so this test does not claim it: benchmarks/table3_rate.py measures the rate
    over fresh seeds. The matrix and margins are printed.
    """
    run, _ = quick_run
    table = json.loads((run / "dtw.json").read_text())
    matrix = np.array(table["matrix"])
    labels = table["labels"]
    print(np.round(matrix, 2), table.get("margins"), table.get("rehearsal"))
    assert labels == ["push", "pull", "lift-left", "lift-right"] and matrix.shape == (4, 4)
    assert (run / "dtw.csv").is_file()
    for figure in ("figure35", "figure36", "figure37"):
        assert (run / f"{figure}.png").is_file(), figure
    for i in (2, 3):
        assert np.argmin(matrix[i]) == i, f"robot {labels[i]} row: {np.round(matrix[i], 2)}"
        assert np.argmin(matrix[:, i]) == i, f"human {labels[i]} column: {np.round(matrix[:, i], 2)}"
    strict = all(np.argmin(matrix[i]) == i and np.argmin(matrix[:, i]) == i for i in range(4))
    assert strict == table["every_diagonal_is_minimum"]
    # The study's table (robot vs the mapped human) is there beside the tracking table, with each axis's share.
    human = table["human"]
    study = np.array(human["matrix"])
    print("robot vs the mapped human:", np.round(study, 2), human["axis_shares"]["mean"])
    assert study.shape == (4, 4) and np.isfinite(study).all() and "tracking" in table["columns"]
    for label in labels:
        assert sum(human["axis_shares"][label].values()) == pytest.approx(1.0), label
    held = all(np.argmin(study[i]) == i and np.argmin(study[:, i]) == i for i in range(4))
    assert held == human["every_diagonal_is_minimum"]
    # Stage 2's visibility model, fitted on this run's exploration: what it expected hidden in each first-pass plan
    # (it plans only with hidden_weight > 0), and what each first pass lost.
    visibility = table["visibility"]
    print("visibility:", visibility["planned_hidden_steps"], visibility["lost_steps_first_pass"])
    assert visibility["source"] == "visibility.csv (stage 2)" and visibility["weight"] == 0.0
    assert set(visibility["hands"]) == {"red", "green"}
    for label in labels:
        steps = table["samples"][label]["steps"]
        for counts in (visibility["planned_hidden_steps"][label], visibility["lost_steps_first_pass"][label]):
            assert set(counts) == {"red", "green"} and all(0 <= n <= steps for n in counts.values()), counts
        if label not in table["rehearsal"]["motions"]:  # not rehearsed: the scored pass is the first pass
            assert visibility["lost_steps_first_pass"][label] == table["lost_markers"][label]


#: The real motion-capture clips of ../shared/data/bvh (Bandai Namco dataset 2).
BANDAI = ("raise-up-left-hand", "raise-up-right-hand", "wave-right-hand")


def test_real_clips_imitated_with_the_runs_own_ponnet(quick_run, shared_data, tmp_path):
    """``bhr imitate`` of the three real clips on this run's stage-2 outputs (PONNET learned from its exploration,
    not from the renderer's truth), scored in the study's table (robot vs the mapped human).

    What holds in every run measured: the one left-hand clip is nearest itself, in its row and its column. Which of
    the two right-hand clips (a raise, and a raise with a side-to-side wave) each imitation is nearest is not
    claimed: the retargeting's smoothing halves the wave's sideways swing (docs/findings.md, stage 3), and two runs
    of two told them apart in neither (benchmarks/table3_rate.py --runs takes their folders). The matrix is
    printed."""
    run, _ = quick_run
    clips = [shared_data / "bvh" / f"dataset-2_{name}_normal_001.bvh" for name in BANDAI]
    out = tmp_path / "clips"
    lease = DomainLease()
    try:
        result = subprocess.run(
            [BHR, "imitate", "--run", str(run), "--out", str(out), *map(str, clips)],
            env=demo_env(tmp_path, lease),
            capture_output=True,
            text=True,
            timeout=600,
        )
    finally:
        lease.release()
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]
    table = json.loads((out / "dtw.json").read_text())
    labels, study = table["labels"], np.array(table["human"]["matrix"])
    print("real clips, robot vs the mapped human:", labels, np.round(study, 2), table["lost_markers"])
    assert labels == [f"dataset-2_{name}_normal_001" for name in BANDAI], labels
    assert study.shape == (3, 3) and np.isfinite(study).all()
    left = labels.index("dataset-2_raise-up-left-hand_normal_001")
    assert np.argmin(study[left]) == left, f"robot raise-left row: {np.round(study[left], 2)}"
    assert np.argmin(study[:, left]) == left, f"human raise-left column: {np.round(study[:, left], 2)}"
    held = all(np.argmin(study[i]) == i and np.argmin(study[:, i]) == i for i in range(3))
    assert held == table["human"]["every_diagonal_is_minimum"]


def test_the_report_shows_every_figure(quick_run):
    run, _ = quick_run
    html = (run / "report.html").read_text()
    images = re.findall(r'<img[^>]+src="([^"]+)"', html)
    assert images, "the report shows no figure"
    for src in images:
        assert (run / src).is_file(), src
    for figure in ("14", "28", "29", "31", "32", "33", "34", "35", "36", "37"):
        assert f"Figure {figure}" in html, figure
    for table in ("Table 1", "Table 2", "Table 3"):
        assert table in html, table
    assert "visibility.png" in images and "Which poses hide a hand" in html


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is gone for every purpose here (its parent, the demo, has exited).
    stat = Path(f"/proc/{pid}/stat")
    return stat.exists() and stat.read_text().split()[2] != "Z"


def _stop_leftovers(run: Path) -> list[int]:
    """SIGKILL every node still running after the demo ended (pids.txt of each stage's graph); returns them."""
    left = [
        int(line.split()[0])
        for pids in sorted((run / "processes").glob("*/pids.txt"))
        for line in pids.read_text().splitlines()
        if line.strip() and _alive(int(line.split()[0]))
    ]
    for pid in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    return left


# Launched by a non-interactive shell in the background, a process inherits SIGINT ignored (the demo once ran on
# into stage 2 after a SIGINT that way); SIGTERM is what schedulers and timeouts send.
INTERRUPTS = {
    "sigint-ignored-by-the-launcher": (["sh", "-c", 'trap "" INT; exec "$0" "$@"'], signal.SIGINT),
    "sigterm": ([], signal.SIGTERM),
}


@pytest.mark.parametrize("how", INTERRUPTS)
def test_an_interrupt_stops_every_child_and_keeps_what_was_recorded(tmp_path, how):
    from bhr_learning.bags import open_bag

    launcher, sig = INTERRUPTS[how]
    run = tmp_path / "run"
    lease = DomainLease()
    demo = None
    try:
        with open(tmp_path / "demo.log", "w") as log:
            demo = subprocess.Popen(
                [*launcher, BHR, "demo", "--quick", "--out", str(run)],
                env=demo_env(tmp_path, lease),
                stdout=log,
                stderr=subprocess.STDOUT,
                text=True,
            )
            deadline = time.monotonic() + 180
            while "trial 3/" not in (tmp_path / "demo.log").read_text():
                assert demo.poll() is None, (tmp_path / "demo.log").read_text()[-3000:]
                assert time.monotonic() < deadline, "the demo never reached babbling trial 3"
                time.sleep(0.2)
            demo.send_signal(sig)
            code = demo.wait(timeout=90)
    finally:
        if demo is not None and demo.poll() is None:
            demo.kill()
        leftovers = _stop_leftovers(run)
        lease.release()
    output = (tmp_path / "demo.log").read_text()
    assert code == 130, output[-3000:]
    assert "interrupted" in output and "Traceback" not in output, output[-3000:]
    assert (run / "processes" / "stage1" / "pids.txt").read_text().strip(), "stage 1 started no child"
    assert not leftovers, f"children outlived the demo: {leftovers}"
    record = json.loads((run / "run.json").read_text())
    assert record["stages"]["1"]["status"] == "interrupted"
    assert record["stages"]["2"]["status"] == "not run" and record["stages"]["3"]["status"] == "not run"
    with open_bag(run / "bags" / "babbling") as bag:  # finalised: metadata and a readable MCAP
        trials = [msg.data for _, msg in bag.decoded(["/babble/trial"])]
    # The trials babbled before the interrupt, in order (one run lost trial 0's marker: docs/findings.md, "A trial
    # marker lost before the first /clock").
    assert trials and trials == list(range(trials[0], trials[0] + len(trials))) and trials[-1] >= 1, trials
    report = (run / "report.html").read_text()
    assert "interrupted" in report
