"""Stage 3 end to end on the simulated robot: the study's Table 3 from generated demonstrations, then real clips.

A run folder gets quick stage-2 outputs: PONNET trained on :func:`bhr_learning.ponnet.simulated_exploration`
(the sit renderer's truth, 400 rows, 300 epochs: a few seconds), the limit points of those rows and a
validation CSV, as :func:`bhr_learning.stage2.learn_stage2` writes them. One graph on loopback DDS, on the
simulation's clock (RTF 2): ``dynamixel_driver port:=sim``, ``camera source:=sim scene:=sit``,
``marker_tracker``, then the ``imitator`` with the four generated demonstrations, and (when ../shared/data is
there) a second imitator on the same graph with the Bandai Namco clips.

Checks: every robot motion's DTW to its own demonstration is the smallest of its row and its column (Table 3),
printed beside the study's numbers; each real clip's imitation is nearest to that clip (its row). Measured
here (2-core machine shared with other runs): 4 motions in ~37 s wall, Table 3 held (diagonal 2.23 / 2.20 /
1.63 / 1.96, off-diagonal 2.27..3.73); real clips: each row's nearest is itself (2.25, 1.91, 0.89).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from bhr_ws.graph import GraphError, find_executable
from bhr_ws.testing import REPO_ROOT, write_quick_stage2

pytestmark = [pytest.mark.integration, pytest.mark.slow]

EXECUTABLES = ("dynamixel_driver", "camera", "marker_tracker", "imitator")
BANDAI = ("raise-up-left-hand", "raise-up-right-hand", "wave-right-hand")


def _missing() -> list[str]:
    missing = []
    for name in EXECUTABLES:
        try:
            find_executable(name)
        except GraphError:
            missing.append(name)
    return missing


def _shared_bvh() -> Path | None:
    # Not the shared_data fixture: its skip would also skip the Table 3 check on generated demonstrations.
    candidates = [Path(os.environ["BHR_SHARED_DATA"])] if os.environ.get("BHR_SHARED_DATA") else []
    candidates.append(REPO_ROOT.parent / "shared" / "data")
    return next((c / "bvh" for c in candidates if (c / "bvh").is_dir()), None)


def print_matrix(title: str, report: dict) -> None:
    from bhr_imitation.cli import format_matrix

    print(f"{title} (rows robot, columns human, {report['scope']} z-score):")
    print(format_matrix(report["labels"], np.array(report["matrix"])))


@pytest.mark.skipif(bool(_missing()), reason=f"needs executables {_missing()} (run make setup)")
def test_table3_on_the_simulated_robot(ros_graph, tmp_path):
    from bhr_ws.imitate import run_imitator, start_robot

    started = time.monotonic()
    run = tmp_path / "run"
    run.mkdir()
    write_quick_stage2(run)
    trained = time.monotonic()
    start_robot(ros_graph, rtf=2.0)
    lines: list[str] = []
    report = run_imitator(ros_graph, run, [], out=run / "imitation", rtf=2.0, say=lines.append)
    imitated = time.monotonic()
    assert any("motion 4/4 lift-right" in line for line in lines), lines

    labels = report["labels"]
    assert labels == ["push", "pull", "lift-left", "lift-right"]
    print_matrix("Table 3 here", report)
    study = report["study_table3"]
    print(
        f"the study: diagonal {' / '.join(str(study['diagonal'][k]) for k in labels)}, off-diagonal "
        f"{study['off_diagonal_range'][0]}..{study['off_diagonal_range'][1]}; here: diagonal "
        f"{' / '.join(f'{v:.2f}' for v in report['diagonal'].values())}, off-diagonal "
        f"{report['off_diagonal_range'][0]:.2f}..{report['off_diagonal_range'][1]:.2f}"
    )
    print(
        f"retargeting residual {report['retargeting']['residual_px']:.1f} px; clamped {report['clamped']}; "
        f"lost marker steps {report['lost_markers']}; wall time: stage 2 {trained - started:.0f} s, "
        f"imitation {imitated - trained:.0f} s"
    )
    for name in ("dtw.csv", "dtw.json", "figure35.png", "figure36.png", "figure37.png", "trajectory_push.csv"):
        assert (run / "imitation" / name).is_file(), name
    for label in labels:
        steps = report["samples"][label]["steps"]
        assert sum(report["lost_markers"][label].values()) <= steps, (label, report["lost_markers"][label])
    assert report["every_diagonal_is_minimum"], (
        report["diagonal_is_row_minimum"],
        report["diagonal_is_column_minimum"],
    )

    bvh = _shared_bvh()
    if bvh is None:
        print("real clips not checked: ../shared/data/bvh is absent")
        return
    clips = [bvh / f"dataset-2_{name}_normal_001.bvh" for name in BANDAI]
    real = run_imitator(ros_graph, run, clips, out=run / "bandai", rtf=2.0, say=lines.append, name="imitator_bandai")
    print_matrix("real clips", real)
    print(f"real clips: column minima {real['diagonal_is_column_minimum']}; lost {real['lost_markers']}")
    for label in real["labels"]:
        assert real["nearest"][label] == label, (label, real["nearest"])


@pytest.mark.skipif(bool(_missing()), reason=f"needs executables {_missing()} (run make setup)")
def test_bad_input_is_one_clear_line(ros_graph, tmp_path):
    bad = tmp_path / "broken.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    out = tmp_path / "out"
    broken = ros_graph.start("imitator", {"bvh_files": [str(bad)], "run_dir": str(tmp_path), "out": str(out)})
    good = REPO_ROOT / "bhr_ws" / "does-not-exist"
    from bhr_imitation.demos import write_demos

    demo = write_demos(tmp_path / "demos", 0, kinds=("push",))[0]
    no_stage2 = ros_graph.start("imitator", {"bvh_files": [str(demo)], "run_dir": str(good)}, name="imitator_nostage2")
    for proc, expected in ((broken, "broken.bvh"), (no_stage2, "run stage 2 first")):
        assert proc.popen.wait(timeout=60) == 1, proc.stderr()
        err = proc.stderr()
        assert expected in err and "Traceback" not in err, err
        assert len([line for line in err.splitlines() if line.strip()]) == 1, err
    assert not out.exists()
