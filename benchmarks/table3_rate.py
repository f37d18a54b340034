"""Benchmark: how often stage 3's Table 3 holds (each robot motion nearest its own demonstration), over runs.

Whether push and pull come out nearest their own demonstrations varies from run to run (a hand hidden behind
the other arm, servo and camera timing), so no single test can check it: this script measures the rate.

- ``--seeds 100-119`` runs ``bhr demo --quick --seed S --out OUT/seed-S`` for each seed, one after the other
  (each demo leases its own ROS domains), then tallies the runs;
- ``--runs DIR ...`` tallies run folders that already exist (each with a ``dtw.json``).

Prints per run the margins (the smallest other entry of a motion's row or column over its diagonal entry,
- 1: positive when it wins) and the lost-marker steps, then the count of runs where the whole Table 3 held and
where the lifts held, each with its 95 % Wilson interval. Seeds 0-49 are for choosing settings; report fresh
seeds (100 and up). Run: ``.venv/bin/python benchmarks/table3_rate.py --seeds 100-119 --out /tmp/table3``.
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

from bhr_imitation.table3 import Table3File, Table3FileError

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


def held(table: Table3File, labels: tuple[str, ...] | None = None) -> bool:
    """Every motion in ``labels`` (default: all) nearest its own demonstration, in its row and its column."""
    matrix = np.asarray(table.matrix)
    index = range(len(table.labels)) if labels is None else [table.labels.index(label) for label in labels]
    return all(np.argmin(matrix[i]) == i and np.argmin(matrix[:, i]) == i for i in index)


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
        margins = ", ".join(f"{k} {v:+.2f}" for k, v in (table.margins or {}).items())
        lost = ", ".join(f"{k} {sum(v.values())}" for k, v in (table.lost_markers or {}).items())
        print(f"{run}: Table 3 {'held' if held(table) else 'MISSED'}; margins {margins}; lost steps {lost}")
    if not tables:
        sys.exit(f"none of the {len(runs)} runs has a readable dtw.json")
    n = len(tables)
    print(f"Table 3 held (every motion nearest its own demonstration): {interval(sum(map(held, tables)), n)}")
    lifts = sum(held(t, LIFTS) for t in tables)
    print(f"the lifts nearest their own demonstrations: {interval(lifts, n)}")
    if n < len(runs):
        print(f"{len(runs) - n} of {len(runs)} runs gave no Table 3 (see above)")


if __name__ == "__main__":
    main()
