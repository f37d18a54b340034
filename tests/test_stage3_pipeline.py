"""Stage 3 on the simulated robot through the node graph: rehearsal of the motions that lost a hand, and bad input.

The run folder is the ``stage2_run`` fixture: quick stage-2 outputs, PONNET trained on
:func:`bhr_ws.sim_world.simulated_exploration` (the sit renderer's truth, 400 rows, 300 epochs: a few seconds),
the limit points, the simulated body's stops as ``limits.yaml`` and a validation CSV, as
:func:`bhr_learning.stage2.learn_stage2` writes them. One graph on loopback DDS on the simulation's clock (RTF 2):
``dynamixel_driver port:=sim``, ``camera source:=sim scene:=sit``, ``marker_tracker``, then the ``imitator``.
What a real run shows (Table 3 on the generated demonstrations, and the real motion-capture clips) is checked
where the whole study runs, on the quick demo's own stage-2 outputs (tests/test_demo.py).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from bhr_ws.testing import REPO_ROOT, needs_executables

pytestmark = [pytest.mark.integration, pytest.mark.slow]

EXECUTABLES = ("dynamixel_driver", "camera", "marker_tracker", "imitator")


@needs_executables(*EXECUTABLES)
def test_rehearsal_repeats_the_motions_that_lost_a_hand(ros_graph, stage2_run, tmp_path):
    """With ``rehearse_lost_fraction:=0`` every motion that lost a marker at any step is planned again and repeated.

    With ``rehearsal_rounds:=2`` a repeat that lost a marker again is rehearsed once more. What is scored is the last
    repeat; dtw.json names the rehearsed motions with their lost steps in every replaced pass, and the progress
    lines say so.
    """
    from bhr_ws.imitate import run_imitator, start_robot

    start_robot(ros_graph, rtf=2.0)
    lines: list[str] = []
    report = run_imitator(
        ros_graph, stage2_run, [], out=tmp_path / "rehearse", rtf=2.0, say=lines.append,
        params={"rehearse_lost_fraction": 0.0, "rehearsal_rounds": 2},
    )  # fmt: skip
    rehearsal = report["rehearsal"]
    print("rehearsed:", rehearsal, "scored lost steps:", report["lost_markers"])
    assert rehearsal["lost_fraction"] == 0.0
    # dtw.json says which settings planned and scored the matrix: the one given and the defaults.
    from bhr_imitation.planning import VIEW_TILT_DEG

    settings = report["settings"]
    assert settings["rehearse_lost_fraction"] == 0.0 and settings["view_tilt_deg"] == VIEW_TILT_DEG, settings
    assert settings["dtw_normalisation"] == "common" and settings["size_map"] == "local", settings
    assert rehearsal["rounds"] == 2 and settings["rehearsal_rounds"] == 2
    passes = [len(m["lost_steps_by_pass"]) for m in rehearsal["motions"].values()]
    assert rehearsal["rounds_done"] == max(passes, default=0) <= 2, rehearsal
    for label, motion in rehearsal["motions"].items():
        assert label in report["labels"] and sum(motion["lost_steps_first_pass"].values()) > 0, rehearsal
        # Each replaced pass lost a marker (that is why it was replaced); the first one is the first pass.
        assert motion["lost_steps_by_pass"][0] == motion["lost_steps_first_pass"], rehearsal
        assert all(sum(lost.values()) > 0 for lost in motion["lost_steps_by_pass"]), rehearsal
    assert any(re.match(r".*rehearsal 1/2: ", line) for line in lines) == bool(rehearsal["motions"]), lines
    matrix = np.array(report["matrix"])
    held = all(np.argmin(matrix[i]) == i and np.argmin(matrix[:, i]) == i for i in range(len(matrix)))
    assert matrix.shape == (4, 4) and report["every_diagonal_is_minimum"] == held


@needs_executables(*EXECUTABLES)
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
