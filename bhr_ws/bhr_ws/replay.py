"""Stage 3 replayed offline on run folders: what-if runs of the imitation without the node graph.

``python -m bhr_ws.replay RUN [RUN ...] [options]`` plans the imitation from each run folder's stage-2 files
and demonstrations and runs the ``imitator``'s own runner (:class:`bhr_imitation.runner.ImitationRunner`) on a
simulated clock: each commanded pose is rendered in the simulated sit world
(:class:`bhr_perception.render.SitRenderer`, noise-free) and taken as reached, the markers are found by the real
tracker (:class:`bhr_perception.markers.MarkerTracker`, reset per motion), and the runner rehearses and scores
into the Table-3 matrix. The node graph remains the measurement of record.

Prints per folder both tables (the study's: the robot against the human mapped into its view; the tracking
table: against its own targets) with each motion's margin (:func:`bhr_imitation.table3.table3_margins`: the
nearest other entry of its row or column over its diagonal, - 1; a table holds when all are positive) and how
many folders held; ``--json PATH`` writes everything. Options mirror ``config/imitator.yaml``.
See docs/findings.md, "Stage 3: imitation".
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bhr_imitation.dtw import NORMALISATIONS, SCOPES
from bhr_imitation.features import COLOURS, ImitationError
from bhr_imitation.planning import RETARGET_FIT, SIZE_MAPS, SMOOTHING, SMOOTHING_WINDOW, VIEW_TILT_DEG
from bhr_imitation.refine import SEEN_WEIGHT, SIZE_WEIGHT
from bhr_imitation.rehearsal import REHEARSAL_ROUNDS
from bhr_imitation.retarget import RETARGET_FITS, SMOOTHING_METHODS
from bhr_imitation.runner import ImitationRunner, ImitatorParams, load_imitation
from bhr_imitation.table3 import Table3File, human_table

#: The standard demonstrations' files in a run folder (written there by the imitator).
DEMO_FOLDER = "demonstrations"


@dataclass(frozen=True)
class ReplaySettings:
    """The imitator parameters a replay uses (defaults = ``config/imitator.yaml``)."""

    view_tilt_deg: float = VIEW_TILT_DEG
    size_weight: float = SIZE_WEIGHT
    seen_weight: float = SEEN_WEIGHT
    size_map: str = "local"
    retarget_fit: str = RETARGET_FIT
    smoothing: str = SMOOTHING
    smoothing_window: int = SMOOTHING_WINDOW
    refine_steps: int = 200
    normalisation: str = "common"
    scope: str = "pooled"
    seed: int = 0
    rehearse_lost_fraction: float = 0.5
    rehearsal_rounds: int = REHEARSAL_ROUNDS

    def imitator_params(self, files: list[Path]) -> ImitatorParams:
        """The imitator's parameters for these settings; markers are stamped exactly at their step's sample time."""
        return ImitatorParams(
            bvh_files=[str(f) for f in files],
            view_tilt_deg=self.view_tilt_deg,
            size_weight=self.size_weight,
            seen_weight=self.seen_weight,
            size_map=self.size_map,
            retarget_fit=self.retarget_fit,
            smoothing=self.smoothing,
            smoothing_window=self.smoothing_window,
            refine_steps=self.refine_steps,
            dtw_normalisation=self.normalisation,
            dtw_scope=self.scope,
            seed=self.seed,
            rehearse_lost_fraction=self.rehearse_lost_fraction,
            rehearsal_rounds=self.rehearsal_rounds,
            marker_tolerance_s=1e-6,
        )


def demonstration_files(run: Path, bvh: list[Path] | None, seed: int, scratch: Path) -> list[Path]:
    """The BVH files to replay: ``bvh`` if given, else the run's ``demonstrations/``, else freshly generated."""
    if bvh:
        return bvh
    folder = run / DEMO_FOLDER
    if folder.is_dir():
        from bhr_imitation.demos import DEMO_KINDS

        files = [folder / f"{kind}.bvh" for kind in DEMO_KINDS]
        if all(f.is_file() for f in files):
            return files
    from bhr_imitation.demos import write_demos

    return write_demos(scratch / run.name, seed)


def replay_run(run: Path, files: list[Path], settings: ReplaySettings) -> dict[str, Any]:
    """Replay one run folder; returns the matrix, the Table-3 checks (with margins) and per-motion counts.

    Raises
    ------
    ImitationError
        The run folder lacks stage-2 files, a BVH file is bad, or a marker is never seen in a motion.
    """
    from bhr_perception.markers import MarkerTracker
    from bhr_perception.render import SitRenderer

    params = settings.imitator_params(files)
    prep, stage2 = load_imitation(params, run, run)
    renderer, tracker = SitRenderer(), MarkerTracker()
    t, period = 0.0, params.period_s
    # The frames of a step come exactly at its sample time, so the tail never needs to wait.
    runner = ImitationRunner(prep, stage2, params, wall_clock=lambda: t, tail_timeout_s=0.0)
    runner.start(t)
    while not runner.done:
        tick = runner.command(t)
        if tick.motion:
            tracker.reset()  # a motion starts
        if tick.command is not None:
            runner.observe_joints(tick.command)  # each commanded pose counts as reached
        if tick.step is not None:
            found = tracker.update(renderer.render(dict(zip(runner.joint_names, tick.command, strict=True))).image)
            for colour in COLOURS:
                m = found.get(colour)
                runner.observe_marker(t + period, colour, None if m is None else (m.x, m.y, m.size))
        t += period
    position_error = {}
    for label, plan, run_ in zip(runner.labels, runner.plans, runner.executed, strict=True):
        err = np.linalg.norm((run_.features - plan.targets).reshape(-1, 2, 3)[:, :, :2], axis=2)
        position_error[label] = {c: float(np.median(err[:, k])) for k, c in enumerate(COLOURS)}
    scores = runner.scores()
    record = Table3File.build(runner.preparation, runner.executed, scores)
    study = human_table(runner.preparation, runner.executed, scope=scores.scope, normalisation=scores.normalisation)
    return {
        "run": str(run),
        "labels": record.labels,
        "matrix": record.matrix.tolist(),
        **record.checks(),
        "study": {k: study[k] for k in ("matrix", "every_diagonal_is_minimum", "margins")},
        "residual_px": {
            "fitted": record.retargeting["residual_px"],
            "limit_points": record.retargeting["limit_points_residual_px"],
        },
        "lost_markers": record.lost_markers,
        "median_position_error_px": position_error,
        "rehearsal": runner.rehearsal.motions,
    }


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m bhr_ws.replay",
        description="Replay stage 3 offline on run folders (commanded poses rendered in the simulated sit world, "
        "real marker tracker) and print Table 3 with each motion's margin.",
    )
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="run folders with stage-2 outputs")
    parser.add_argument("--bvh", nargs="+", type=Path, metavar="FILE", help="demonstrations (default: the run's)")
    parser.add_argument("--view-tilt-deg", type=float, default=VIEW_TILT_DEG, help="actor's view tilt, degrees")
    parser.add_argument("--size-weight", type=float, default=SIZE_WEIGHT, help="size error weight in the refinement")
    parser.add_argument("--seen-weight", type=float, default=SEEN_WEIGHT, help="keep limbs near seen poses (0 = off)")
    parser.add_argument("--size-map", choices=SIZE_MAPS, default="local", help="human -> robot size map")
    parser.add_argument("--retarget-fit", choices=RETARGET_FITS, default=RETARGET_FIT, help="the map's 8 points")
    parser.add_argument("--smoothing", choices=SMOOTHING_METHODS, default=SMOOTHING, help="of the human")
    parser.add_argument("--smoothing-window", type=int, default=SMOOTHING_WINDOW, help="smoothing window (odd samples)")
    parser.add_argument("--refine-steps", type=int, default=200, help="refinement steps (0 = the plain inverse)")
    parser.add_argument("--normalisation", choices=NORMALISATIONS, default="common", help="DTW normalisation")
    parser.add_argument("--scope", choices=SCOPES, default="pooled", help="normalisation statistics")
    parser.add_argument("--seed", type=int, default=0, help="seed of generated demonstrations and refinement")
    parser.add_argument(
        "--rehearse-lost-fraction", type=float, default=0.5, help="rehearse motions losing a hand longer (1 = never)"
    )
    parser.add_argument(
        "--rehearsal-rounds", type=int, default=REHEARSAL_ROUNDS, help="rehearsals at most (0 = never rehearse)"
    )
    parser.add_argument("--json", type=Path, metavar="PATH", help="also write every result as JSON")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the replay CLI; returns 0 when every folder replayed, 1 when one could not be read."""
    args = _parser().parse_args(argv)
    settings = ReplaySettings(
        view_tilt_deg=args.view_tilt_deg,
        size_weight=args.size_weight,
        seen_weight=args.seen_weight,
        size_map=args.size_map,
        retarget_fit=args.retarget_fit,
        smoothing=args.smoothing,
        smoothing_window=args.smoothing_window,
        refine_steps=args.refine_steps,
        normalisation=args.normalisation,
        scope=args.scope,
        seed=args.seed,
        rehearse_lost_fraction=args.rehearse_lost_fraction,
        rehearsal_rounds=args.rehearsal_rounds,
    )
    results, failed = [], []
    np.set_printoptions(precision=2, suppress=True)
    with tempfile.TemporaryDirectory(prefix="bhr-replay-") as scratch:
        for run in args.runs:
            start = time.monotonic()
            try:
                files = demonstration_files(run, args.bvh, args.seed, Path(scratch))
                result = replay_run(run, files, settings)
            except (ImitationError, ValueError) as exc:
                print(f"{run}: {exc}", file=sys.stderr)
                failed.append(str(run))
                continue
            results.append(result)
            residual = result["residual_px"]
            print(
                f"{run} ({time.monotonic() - start:.1f} s): retargeting residual {residual['fitted']:.0f} px "
                f"(the 8 limit points' fit: {residual['limit_points']:.0f} px)"
            )
            for name, table in (("the study's Table 3", result["study"]), ("tracking table", result)):
                margins = [round(table["margins"][label], 2) for label in result["labels"]]
                print(f"  {name} holds: {table['every_diagonal_is_minimum']}")
                print(f"    {' / '.join(result['labels'])}: margins {margins}")
                print("    " + str(np.array(table["matrix"])).replace("\n", "\n    "))
    for name, tables in (("the study's Table 3", [r["study"] for r in results]), ("tracking table", results)):
        held = sum(t["every_diagonal_is_minimum"] for t in tables)
        smallest = [min(t["margins"].values()) for t in tables]
        summary = f"{name} held in {held} of {len(tables)} run folders"
        if smallest:
            summary += f"; smallest margin per folder {np.round(smallest, 2).tolist()}"
        print(summary)
    if args.json:
        args.json.write_text(
            json.dumps({"settings": settings.__dict__, "results": results, "failed": failed}, indent=1) + "\n"
        )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
