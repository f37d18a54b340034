"""Benchmark: how often stage 3's Table 3 holds (each robot motion nearest its own demonstration), over runs.

Both tables of dtw.json are tallied: the study's Table 3 (``human``: the robot against the human demonstrations
mapped into its view; dtw.json version 2 on) and the tracking table (``matrix``: the robot against its own
retargeted targets).

Whether push and pull come out nearest their own demonstrations varies from run to run (a hand hidden behind
the other arm, servo and camera timing), so no single test can check it: this script measures the rate.

- ``--seeds 100-119`` runs ``bhr demo --quick --seed S --out OUT/seed-S`` for each seed, one after the other
  (each demo leases its own ROS domains), then tallies the runs;
- ``--runs DIR ...`` tallies run folders that already exist (each with a ``dtw.json``).

Prints per run the margins (the smallest other entry of a motion's row or column over its diagonal entry,
- 1: positive when it wins) and the lost-marker steps, then the count of runs where the whole Table 3 held and
where the lifts held, each with its 95 % Wilson interval, and the share of marker steps lost. Seeds 0-49 are for
choosing settings; report fresh seeds (100 and up).
Run: ``.venv/bin/python benchmarks/table3_rate.py --seeds 100-119 --out /tmp/table3``.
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


def run_demos(seeds: list[int], out: Path) -> list[Path]:
    """One quick demo per seed into ``out/seed-S``; returns the run folders (a failed demo is reported)."""
    bhr = str(Path(sys.executable).with_name("bhr"))
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    runs = []
    for seed in seeds:
        run = out / f"seed-{seed}"
        started = time.monotonic()
        result = subprocess.run(
            [bhr, "demo", "--quick", "--seed", str(seed), "--out", str(run)],
            env=env,
            capture_output=True,
            text=True,
            check=False,
        )
        status = "ok" if result.returncode == 0 else f"FAILED (exit {result.returncode})"
        print(f"seed {seed}: demo {status} in {time.monotonic() - started:.0f} s -> {run}", flush=True)
        runs.append(run)
    return runs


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
    source.add_argument("--runs", type=Path, nargs="+", help="run folders that already hold a dtw.json")
    parser.add_argument("--out", type=Path, default=Path("table3_runs"), help="where --seeds puts its run folders")
    args = parser.parse_args()
    runs = run_demos(args.seeds, args.out) if args.seeds else args.runs
    tables = []
    for run in runs:
        try:
            table = Table3File.read(run / "dtw.json")
        except (OSError, Table3FileError) as exc:
            print(f"{run}: no Table 3 ({exc})")
            continue
        tables.append(table)
        lost = ", ".join(f"{k} {sum(v.values())}" for k, v in (table.lost_markers or {}).items())
        study = study_matrix(table)
        if study is None:
            print(f"{run}: the study's Table 3: not in this dtw.json (written before version 2)")
        else:
            verdict = "held" if held(table.labels, study) else "MISSED"
            print(f"{run}: the study's Table 3 {verdict}; margins {margins_text(study, table.labels)}")
        verdict = "held" if held(table.labels, table.matrix) else "MISSED"
        print(f"{run}: tracking table {verdict}; margins {margins_text(table.matrix, table.labels)}; lost steps {lost}")
    if not tables:
        sys.exit(f"none of the {len(runs)} runs has a readable dtw.json")
    n = len(tables)
    studied = [(t.labels, m) for t in tables if (m := study_matrix(t)) is not None]
    if studied:
        k = sum(held(labels, m) for labels, m in studied)
        print(f"the study's Table 3 (robot vs the mapped human) held: {interval(k, len(studied))}")
        k = sum(held(labels, m, LIFTS) for labels, m in studied)
        print(f"  its lifts nearest their own demonstrations: {interval(k, len(studied))}")
    k = sum(held(t.labels, t.matrix) for t in tables)
    print(f"tracking table (robot vs its own targets) held: {interval(k, n)}")
    k = sum(held(t.labels, t.matrix, LIFTS) for t in tables)
    print(f"  its lifts nearest their own demonstrations: {interval(k, n)}")
    lost, seen = marker_steps(tables)
    share = 100 * lost / max(seen, 1)
    print(f"marker steps lost (each hand's marker at each scored step): {lost} of {seen} ({share:.1f} %)")
    if n < len(runs):
        print(f"{len(runs) - n} of {len(runs)} runs gave no Table 3 (see above)")


if __name__ == "__main__":
    main()
