"""Benchmark: the fuzz suite (tests/test_fuzz.py) with many more examples than CI gives it.

CI runs each property with 60 examples; this runs them with ``--examples`` each (default 2000) and prints, per
property, the examples tried, the wall time and whether it held. A property that fails prints hypothesis's
smallest failing input. No asserts beyond the properties themselves. Run:
``.venv/bin/python benchmarks/fuzz.py --examples 2000``
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROPERTIES = (
    "test_a_mutated_bvh_parses_or_is_one_error_naming_the_line",
    "test_deep_or_broken_hierarchies_never_recurse_or_crash",
    "test_a_damaged_bag_is_recovered_or_refused_and_then_reads",
    "test_a_mutated_world_overlay_loads_or_names_its_key",
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=2000, help="examples per property (default 2000)")
    args = parser.parse_args()
    env = {**os.environ, "BHR_FUZZ_EXAMPLES": str(args.examples), "OPENBLAS_NUM_THREADS": "1"}
    failed = 0
    print(f"{'property':60s} {'examples':>8s} {'seconds':>8s}  result")
    for name in PROPERTIES:
        started = time.perf_counter()
        run = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"tests/test_fuzz.py::{name}"],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
        )
        seconds = time.perf_counter() - started
        held = run.returncode == 0
        failed += not held
        print(f"{name:60s} {args.examples:8d} {seconds:8.1f}  {'held' if held else 'FAILED'}", flush=True)
        if not held:
            print(run.stdout[-6000:])
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
