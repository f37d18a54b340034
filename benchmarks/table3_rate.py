"""Benchmark: how often stage 3's Table 3 holds (each robot motion nearest its own demonstration), over runs.

Both tables of dtw.json are tallied: the study's Table 3 (``human``: the robot against the human demonstrations
mapped into its view; dtw.json version 2 on) and the tracking table (``matrix``: the robot against its own
retargeted targets).

Whether push and pull come out nearest their own demonstrations varies from run to run (a hand hidden behind
the other arm, servo and camera timing), so no single test can check it: this script measures the rate.

- ``--seeds 100-119`` runs ``bhr demo --quick --seed S --out OUT/seed-S`` for each seed, one after the other
  (each demo leases its own ROS domains), then tallies the runs;
- ``--worlds 200-209`` does the same on the simulated worlds ``random:N`` (stage 1's world axes: start pose,
  wiring, mounting, build, servo and camera faults; ``bhr_ws.worlds``), seed N, into ``OUT/world-N``;
- ``--runs DIR ...`` tallies run folders that already exist (each with a ``dtw.json``);
- ``--runs DIR ... --imitate OUT`` first runs stage 3 again on each run folder's stage-2 outputs
  (``bhr imitate --run DIR --seed <its seed> --out OUT/<its name>``, with every ``--param NAME=VALUE`` given),
  writing the folder's ``visibility.csv`` from its exploration bag first when stage 2 ran before it was written
  (the PONNET files are left as they are), then tallies the new results; ``--bvh FILE ...`` imitates those
  demonstrations instead of the generated ones (e.g. the real clips of ``../shared/data/bvh``).

Prints per run the margins (the smallest other entry of a motion's row or column over its diagonal entry,
- 1: positive when it wins) and the lost-marker steps, then the count of runs where the whole Table 3 held and
where the lifts held, each with its 95 % Wilson interval, and the share of marker steps lost. Seeds 0-49 are for
choosing settings; report fresh seeds (100 and up).
Also prints the marker steps lost in the first pass (before any rehearsal) and, where dtw.json has a visibility
record, the steps stage 2's visibility model expected hidden.
Run: ``.venv/bin/python benchmarks/table3_rate.py --seeds 100-119 --out /tmp/table3``, or
``.venv/bin/python benchmarks/table3_rate.py --runs RUNS/seed-* --imitate /tmp/again --param hidden_weight=0``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import binomtest

from bhr_imitation.table3 import Table3File, Table3FileError, table3_margins

LIFTS = ("lift-left", "lift-right")


def seed_range(text: str) -> list[int]:
    """``"100-119"`` or ``"100,105"`` -> the seeds."""
    seeds: list[int] = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        seeds.extend(range(int(low), int(high or low) + 1))
    return seeds


def run_demos(seeds: list[int], out: Path, *, worlds: bool = False) -> list[Path]:
    """One quick demo per seed into ``out/seed-S`` (``worlds``: on the simulated world ``random:S`` too, into
    ``out/world-S``); returns the run folders (a failed demo is reported)."""
    bhr = str(Path(sys.executable).with_name("bhr"))
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    runs = []
    for seed in seeds:
        run = out / f"{'world' if worlds else 'seed'}-{seed}"
        started = time.monotonic()
        world = ["--world", f"random:{seed}"] if worlds else []
        result = subprocess.run(
            [bhr, "demo", "--quick", "--seed", str(seed), *world, "--out", str(run)],
            env=env,
            capture_output=True,
            text=True,
            check=False,
        )
        status = "ok" if result.returncode == 0 else f"FAILED (exit {result.returncode})"
        where = f"world random:{seed}" if worlds else f"seed {seed}"
        print(f"{where}: demo {status} in {time.monotonic() - started:.0f} s -> {run}", flush=True)
        runs.append(run)
    return runs


def imitate_again(runs: list[Path], out: Path, params: list[str], bvh: list[Path] | None = None) -> list[Path]:
    """Stage 3 again on each run folder's stage-2 outputs, into ``out/<run name>``; returns the result folders."""
    import json

    from bhr_driver.robot_model import RobotDescription
    from bhr_learning.stage2.visibility import VISIBILITY_FILE, visibility_from_bag, write_visibility

    bhr = str(Path(sys.executable).with_name("bhr"))
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    names = [j.name for j in sorted(RobotDescription.load().joints, key=lambda j: j.servo_id)]
    done = []
    for run in runs:
        if not (run / VISIBILITY_FILE).is_file() and (run / "bags" / "exploration").is_dir():
            write_visibility(visibility_from_bag(run / "bags" / "exploration", names), run / VISIBILITY_FILE)
            print(f"{run}: wrote {VISIBILITY_FILE} from its exploration bag", flush=True)
        seed = int(json.loads((run / "run.json").read_text()).get("seed", 0)) if (run / "run.json").is_file() else 0
        target = out / run.name
        command = [bhr, "imitate", "--run", str(run), "--seed", str(seed), "--out", str(target)]
        command += [f"--param={p}" for p in params] + [str(f.resolve()) for f in bvh or ()]
        started = time.monotonic()
        result = subprocess.run(command, env=env, capture_output=True, text=True, check=False)
        status = "ok" if result.returncode == 0 else f"FAILED (exit {result.returncode}): {result.stderr[-300:]}"
        print(f"{run}: stage 3 again {status} in {time.monotonic() - started:.0f} s -> {target}", flush=True)
        done.append(target)
    return done


def first_pass_lost(table: Table3File) -> int | None:
    """Marker steps lost in the first pass of every motion (dtw.json's visibility record), or None without it."""
    record = table.extra.get("visibility")
    if not isinstance(record, dict) or "lost_steps_first_pass" not in record:
        return None
    return sum(sum(v.values()) for v in record["lost_steps_first_pass"].values())


def planned_hidden(table: Table3File) -> int | None:
    record = table.extra.get("visibility")
    steps = record.get("planned_hidden_steps") if isinstance(record, dict) else None
    return None if not steps else sum(sum(v.values()) for v in steps.values())


def visibility_agreement(result: Path, table: Table3File) -> tuple[np.ndarray, list[float]] | None:
    """Per scored step and hand, the visibility model (fitted as stage 3 fits it on the run folder) against what was
    lost: counts [[lost & expected, lost & not], [seen & expected, seen & not]], and each commanded pose's distance
    to the nearest explored one (fractions of the explored ranges). None without the files."""
    import csv

    from bhr_imitation.stage2_inputs import load_stage2
    from bhr_learning.stage2.visibility import VISIBILITY_FILE, read_visibility

    run = Path(str(table.run_dir or ""))
    if not (run / VISIBILITY_FILE).is_file():
        return None
    hands = load_stage2(run).inverse.visibility
    explored = read_visibility(run / VISIBILITY_FILE)
    names, span = list(explored.joint_names), np.ptp(explored.poses, axis=0)
    counts, distances = np.zeros((2, 2), dtype=int), []
    for label in table.labels:
        with (result / f"trajectory_{label}.csv").open(newline="") as handle:
            rows = list(csv.DictReader(handle))
        q = np.array([[float(r[f"command_{n}"]) for n in names] for r in rows])
        gap = ((q[:, None, :] - explored.poses[None, :, :]) / span) ** 2
        distances += np.sqrt(gap.sum(axis=2).min(axis=1)).tolist()
        for colour, hand in hands.items():
            lost = np.array([float(r[f"lost_{colour}"]) > 0.5 for r in rows])
            expected = hand.hidden_logit(q, names) > 0
            counts += [
                [np.sum(lost & expected), np.sum(lost & ~expected)],
                [np.sum(~lost & expected), np.sum(~lost & ~expected)],
            ]
    return counts, distances


def held(all_labels: list[str], matrix: np.ndarray, labels: tuple[str, ...] | None = None) -> bool:
    """Every motion in ``labels`` (default: all) nearest its own demonstration, in its row and its column."""
    matrix = np.asarray(matrix, dtype=np.float64)
    index = range(len(all_labels)) if labels is None else [all_labels.index(label) for label in labels]
    return all(np.argmin(matrix[i]) == i and np.argmin(matrix[:, i]) == i for i in index)


def study_matrix(table: Table3File) -> np.ndarray | None:
    """The study's Table 3 of a dtw.json (its ``human`` matrix), or None for a file written before it."""
    human = table.human if isinstance(table.human, dict) else {}
    return np.asarray(human["matrix"], dtype=np.float64) if "matrix" in human else None


def margins_text(matrix: np.ndarray, labels: list[str]) -> str:
    return ", ".join(f"{k} {v:+.2f}" for k, v in zip(labels, table3_margins(matrix), strict=True))


def marker_steps(tables: list[Table3File]) -> tuple[int, int]:
    """Marker steps lost and marker steps scored over the runs (two markers, one per hand, at every step)."""
    lost = seen = 0
    for table in tables:
        for label, counts in (table.lost_markers or {}).items():
            lost += sum(counts.values())
            seen += len(counts) * int((table.samples or {}).get(label, {}).get("steps", 0))
    return lost, seen


def interval(k: int, n: int) -> str:
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return f"{k} of {n} (95 % interval {ci.low:.2f}-{ci.high:.2f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--seeds", type=seed_range, help="run a quick demo per seed, e.g. 100-119")
    source.add_argument(
        "--worlds", type=seed_range, help="run a quick demo per simulated world random:N (seed N), e.g. 200-209"
    )
    source.add_argument("--runs", type=Path, nargs="+", help="run folders that already hold a dtw.json")
    parser.add_argument("--out", type=Path, default=Path("table3_runs"), help="where --seeds puts its run folders")
    parser.add_argument("--imitate", type=Path, metavar="OUT", help="with --runs: run stage 3 again into OUT first")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="with --imitate")
    parser.add_argument("--bvh", type=Path, nargs="+", metavar="FILE", help="with --imitate: imitate these instead")
    args = parser.parse_args()
    if args.imitate and not args.runs:
        parser.error("--imitate takes the run folders of --runs")
    if args.bvh and not args.imitate:
        parser.error("--bvh needs --imitate (the demonstrations of a new stage 3)")
    if args.seeds or args.worlds:
        runs = run_demos(args.seeds or args.worlds, args.out, worlds=bool(args.worlds))
    else:
        runs = args.runs
    if args.imitate:
        runs = imitate_again(runs, args.imitate, args.param, args.bvh)
    tables, read = [], []
    for run in runs:
        try:
            table = Table3File.read(run / "dtw.json")
        except (OSError, Table3FileError) as exc:
            print(f"{run}: no Table 3 ({exc})")
            continue
        tables.append(table)
        read.append(run)
        lost = ", ".join(f"{k} {sum(v.values())}" for k, v in (table.lost_markers or {}).items())
        first, expected = first_pass_lost(table), planned_hidden(table)
        if first is not None:
            lost += f"; first pass {first}" + ("" if expected is None else f" (visibility model expected {expected})")
        study = study_matrix(table)
        if study is None:
            print(f"{run}: the study's Table 3: not in this dtw.json (written before version 2)")
        else:
            verdict = "held" if held(table.labels, study) else "MISSED"
            print(f"{run}: the study's Table 3 {verdict}; margins {margins_text(study, table.labels)}")
        verdict = "held" if held(table.labels, table.matrix) else "MISSED"
        print(f"{run}: tracking table {verdict}; margins {margins_text(table.matrix, table.labels)}; lost steps {lost}")
        fit = table.retargeting or {}
        if "residual_px" in fit:
            study_fit = fit.get("limit_points_residual_px", fit["residual_px"])
            print(
                f"{run}: retargeting fit {fit.get('fit', 'limit_points')}, residual {fit['residual_px']:.0f} px "
                f"(the 8 limit points' fit: {study_fit:.0f} px)"
            )
    if not tables:
        sys.exit(f"none of the {len(runs)} runs has a readable dtw.json")
    n = len(tables)
    studied = [(t.labels, m) for t in tables if (m := study_matrix(t)) is not None]
    if studied:
        k = sum(held(labels, m) for labels, m in studied)
        print(f"the study's Table 3 (robot vs the mapped human) held: {interval(k, len(studied))}")
        lifted = [(labels, m) for labels, m in studied if set(LIFTS) <= set(labels)]
        if lifted:
            k = sum(held(labels, m, LIFTS) for labels, m in lifted)
            print(f"  its lifts nearest their own demonstrations: {interval(k, len(lifted))}")
    k = sum(held(t.labels, t.matrix) for t in tables)
    print(f"tracking table (robot vs its own targets) held: {interval(k, n)}")
    lifted = [t for t in tables if set(LIFTS) <= set(t.labels)]
    if lifted:
        k = sum(held(t.labels, t.matrix, LIFTS) for t in lifted)
        print(f"  its lifts nearest their own demonstrations: {interval(k, len(lifted))}")
    lost, seen = marker_steps(tables)
    share = 100 * lost / max(seen, 1)
    print(f"marker steps lost (each hand's marker at each scored step): {lost} of {seen} ({share:.1f} %)")
    firsts = [f for t in tables if (f := first_pass_lost(t)) is not None]
    if len(firsts) == n:
        print(f"  in the first passes, before any rehearsal: {sum(firsts)} ({100 * sum(firsts) / max(seen, 1):.1f} %)")
    agreement = [a for run, t in zip(read, tables, strict=True) if (a := visibility_agreement(run, t)) is not None]
    if agreement:
        counts = sum(a[0] for a in agreement)
        distances = np.concatenate([a[1] for a in agreement])
        print(
            f"visibility model at the scored steps ({len(agreement)} runs): of {counts[0].sum()} hand-steps lost it "
            f"expected {counts[0, 0]}; it expected {counts[:, 0].sum()} hidden of {counts.sum()}; commanded poses a "
            f"median {np.median(distances):.2f} (5-95 %: {np.percentile(distances, 5):.2f}-"
            f"{np.percentile(distances, 95):.2f}) of the explored ranges from the nearest explored pose"
        )
    if n < len(runs):
        print(f"{len(runs) - n} of {len(runs)} runs gave no Table 3 (see above)")


if __name__ == "__main__":
    main()
