"""Benchmark: choose the limb model's confidence threshold on worlds set aside for choosing (random:0-49).

Runs the offline harness (:func:`bhr_ws.evaluate.run_offline`: independent babbling, the quick demo's 16 x 40 steps,
geometric fixation with drift unless ``--estimator ransac``) on every world with the threshold at 0, so each row
keeps the best grouping, its confidence and whether the two limb models agree; then prints, for each candidate
threshold, how many schemas would be right, undecided and confidently wrong. No asserts. Run:
``.venv/bin/python benchmarks/stage1_threshold.py --worlds random:0-49 --jobs 2``
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import functools
from concurrent.futures import ProcessPoolExecutor

from bhr_learning.stage1 import learn_body_schema
from bhr_ws.evaluate import run_offline
from bhr_ws.worlds import parse_worlds


def one(spec: str, estimator: str, trials: int, steps: int) -> tuple[str, bool | None, float, bool]:
    """(world, best grouping right?, confidence, the two models agree?) with the threshold at 0."""
    learner = functools.partial(learn_body_schema, min_confidence=0.0)
    row = run_offline(spec, 0, estimator=estimator, trials=trials, steps=steps, learner=learner)
    if row.status != "ok":
        return spec, None, 0.0, False
    right = sorted(map(sorted, row.best_limbs or [])) == sorted(map(sorted, row.truth_limbs))
    return spec, right, float(row.confidence or 0.0), bool(row.decided)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worlds", default="random:0-49")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--estimator", default="truth")
    parser.add_argument("--trials", type=int, default=16)
    parser.add_argument("--steps", type=int, default=40)
    args = parser.parse_args()
    specs = parse_worlds(args.worlds)
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(one, specs, *zip(*[(args.estimator, args.trials, args.steps)] * len(specs), strict=True)))
    for spec, right, z, agree in rows:
        print(f"  {spec:14s} best right: {right}  confidence {z:6.2f}  models agree: {agree}")
    errors = sum(r[1] is None for r in rows)
    print(f"{len(rows)} worlds ({errors} errors), {args.trials} x {args.steps} steps, estimator {args.estimator}")
    for threshold in (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0):
        decided = [r for r in rows if r[1] is not None and r[3] and r[2] >= threshold]
        right = sum(r[1] for r in decided)
        print(
            f"  threshold {threshold:3.1f}: right {right} of {len(rows)}, undecided {len(rows) - len(decided)}, "
            f"confidently wrong {len(decided) - right}"
        )


if __name__ == "__main__":
    main()
