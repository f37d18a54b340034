"""Stage 3 replayed offline on run folders: what-if runs of the imitation without the node graph.

``python -m bhr_ws.replay RUN [RUN ...] [options]`` plans the imitation from each run folder's stage-2 files
and demonstrations exactly as the ``imitator`` node does (:mod:`bhr_imitation.imitation`), renders every
commanded pose in the simulated sit world (:class:`bhr_perception.render.SitRenderer`, noise-free frames),
finds the markers with the real tracker (:class:`bhr_perception.markers.MarkerTracker`, reset per motion),
and scores the executed trajectories into the Table-3 matrix. It takes about 5 s a folder against about
25 s for ``bhr demo --stage 3``, so settings can be compared over many folders; the price is that each
commanded pose counts as reached (no servo dynamics, no camera latency), so the node graph remains the
measurement of record.

Prints per folder the matrix and each motion's margin (:func:`bhr_imitation.imitation.table3_margins`: the
nearest other entry of its row or column over its diagonal, - 1; Table 3 holds when all are positive), and
at the end how many folders held. ``--json PATH`` writes everything. Options mirror the imitator's
parameters (``config/imitator.yaml``).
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
from bhr_imitation.imitation import (
    COLOURS,
    REHEARSAL_ROUNDS,
    SEEN_WEIGHT,
    SIZE_MAPS,
    SIZE_WEIGHT,
    VIEW_TILT_DEG,
    ImitationError,
    MarkerLog,
    Rehearsal,
    executed_trajectory,
    load_stage2,
    prepare_imitation,
    read_demonstrations,
    score_imitation,
    table3_checks,
)

#: The standard demonstrations' files in a run folder (written there by the imitator).
DEMO_FOLDER = "demonstrations"


@dataclass(frozen=True)
class ReplaySettings:
    """The imitator parameters a replay uses (defaults = ``config/imitator.yaml``)."""

    view_tilt_deg: float = VIEW_TILT_DEG
    size_weight: float = SIZE_WEIGHT
    seen_weight: float = SEEN_WEIGHT
    size_map: str = "local"
    refine_steps: int = 200
    normalisation: str = "common"
    scope: str = "pooled"
    seed: int = 0
    rehearse_lost_fraction: float = 0.5
    rehearsal_rounds: int = REHEARSAL_ROUNDS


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

    demos = read_demonstrations(files, scale="cm", view_tilt_deg=settings.view_tilt_deg)
    stage2 = load_stage2(
        run,
        refine_steps=settings.refine_steps,
        seed=settings.seed,
        size_weight=settings.size_weight,
        seen_weight=settings.seen_weight,
    )
    prep = prepare_imitation(demos, stage2, size_map=settings.size_map)
    renderer, tracker = SitRenderer(), MarkerTracker()

    def execute(plans: list) -> list:
        # One log for all motions, one after the other, as the imitator keeps it: a marker hidden for a whole
        # motion is then held where it was last seen (and counted lost), not an error.
        log, offset, starts = MarkerLog(), 0.0, []
        for plan in plans:
            tracker.reset()
            starts.append(offset)
            for t, angles in zip(plan.times, plan.joint_angles, strict=True):
                found = tracker.update(renderer.render(dict(zip(plan.joint_names, angles, strict=True))).image)
                for colour in COLOURS:
                    m = found.get(colour)
                    log.add(offset + float(t), colour, None if m is None else (m.x, m.y, m.size))
            offset += float(plan.times[-1]) + 1.0
        return [
            executed_trajectory(log, start + plan.times, tolerance_s=1e-6, label=label)
            for label, plan, start in zip(prep.labels, plans, starts, strict=True)
        ]

    plans = list(prep.plans)
    executed = execute(plans)
    # The imitator's rehearsal: motions that lost a hand for most of their steps, planned again away from every
    # pose where it was lost so far, up to rehearsal_rounds times.
    rehearsal = Rehearsal(settings.rehearse_lost_fraction, settings.rehearsal_rounds)
    while replanned := rehearsal.next_round(demos, stage2, plans, executed, prep.labels, size_map=settings.size_map):
        for i, plan in replanned.items():
            plans[i] = plan
        executed = execute(plans)
    position_error = {}
    for label, plan, run_ in zip(prep.labels, plans, executed, strict=True):
        err = np.linalg.norm((run_.features - plan.targets).reshape(-1, 2, 3)[:, :, :2], axis=2)
        position_error[label] = {c: float(np.median(err[:, k])) for k, c in enumerate(COLOURS)}
    scores = score_imitation(
        [e.features for e in executed],
        [p.targets for p in plans],
        prep.labels,
        scope=settings.scope,
        normalisation=settings.normalisation,
    )
    return {
        "run": str(run),
        "labels": prep.labels,
        "matrix": scores.matrix.tolist(),
        **table3_checks(scores.matrix, prep.labels),
        "lost_markers": {label: e.lost_counts for label, e in zip(prep.labels, executed, strict=True)},
        "median_position_error_px": position_error,
        "rehearsal": rehearsal.motions,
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
            margins = [round(result["margins"][label], 2) for label in result["labels"]]
            print(f"{run} ({time.monotonic() - start:.1f} s): Table 3 holds: {result['every_diagonal_is_minimum']}")
            print(f"  {' / '.join(result['labels'])}: margins {margins}")
            print("  " + str(np.array(result["matrix"])).replace("\n", "\n  "))
    held = sum(r["every_diagonal_is_minimum"] for r in results)
    smallest = [min(r["margins"].values()) for r in results]
    summary = f"Table 3 held in {held} of {len(results)} run folders"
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
