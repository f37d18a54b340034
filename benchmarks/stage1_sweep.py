"""Benchmark: stage 1's Figure-34 sweep, SOM and LVQ training next to their baselines, and the body schema's
success rate over many seeds, each measured in the same run.

Prints:
- the two babbling data sets (``study`` and ``independent`` design, default wiring, rendered camera and the
  RANSAC egomotion unless ``--estimator truth``) and what making them cost;
- SOM: ``bhr_learning.stage1.som.train_som`` (batch map, the 50 restarts in one call) next to MiniSom on the same
  data, grid and epochs (one restart, its online rule); seconds per trained map, the ratio, and both
  quantisation errors;
- LVQ: ``bhr_learning.stage1.lvq.train_lvq1`` (50 restarts in one batch) next to the plain per-sample numpy
  reference (``lvq1_reference``); seconds per trained network and the ratio;
- the whole Figure-34 sweep (SOM, LVQ, LVQS x 5 grids x 50 restarts x 2 data sets, 100 epochs) wall time,
  next to the time the per-sample references (``lvq1_reference``, MiniSom) would take for the same networks,
  timed in this run on one network per grid for a few epochs and scaled to the sweep's count, with its table
  of mean scores beside the study's claim, and where the figures went;
- the success rate of ``learn_body_schema`` (the readout it picks) over ``--seeds`` seeds x 2 designs x 3
  wirings (default; left arm = ids 1, 2, 5; left servos mirrored), on full 20 x 100 sessions with the
  geometric fixation plus drift (fast), and on ``--image-seeds`` seeds with the rendered-image egomotion.

No asserts. Uses 2 cores (BLAS and the sweep's 2 worker processes). Run:
``.venv/bin/python benchmarks/stage1_sweep.py [--out DIR] [--estimator ransac|truth] [--seeds 10]``
(about 20-40 minutes on a quiet 2-core machine; ``--sweep-only`` stops after the sweep; ``--quick`` for a
short smoke run).
"""

from __future__ import annotations

import os

# Before numpy loads: BLAS on the 2 cores the benchmark is meant for (the sweep's workers use 1 each).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from bhr_driver.sim.chain import sim_config_from_dict
from bhr_learning.stage1.babbling import BabblingData
from bhr_learning.stage1.body_schema import score_against_truth
from bhr_learning.stage1.clustering import kmeans
from bhr_learning.stage1.learn import METHODS, learn_body_schema
from bhr_learning.stage1.lvq import lvq1_reference, train_lvq1
from bhr_learning.stage1.som import quantisation_error, train_som
from bhr_learning.stage1.sweep import run_sweep
from bhr_ws.sim_world import WIRINGS, simulate_babbling, world_config


def world(kind: str):
    return sim_config_from_dict(world_config(kind), kind)


def save_data(path: Path, d: BabblingData) -> None:
    """Cache a rendered session (npz + a JSON sidecar; making one costs a minute or two)."""
    arrays = {
        k: getattr(d, k) for k in ("X", "trial", "references", "image_rotation", "step_transforms", "fixation_truth")
    }
    np.savez_compressed(path.with_suffix(".npz"), **arrays)
    meta = {
        "motor_ids": d.motor_ids,
        "truth_limbs": d.truth_limbs,
        "joint_names": d.joint_names,
        "mirrored_truth": d.mirrored_truth,
        "info": d.info,
    }
    path.with_suffix(".json").write_text(json.dumps(meta))


def load_data(path: Path) -> BabblingData | None:
    if not path.with_suffix(".npz").exists() or not path.with_suffix(".json").exists():
        return None
    arrays = np.load(path.with_suffix(".npz"))
    return BabblingData(**{k: arrays[k] for k in arrays.files}, **json.loads(path.with_suffix(".json").read_text()))


def timed(fn):
    start = time.perf_counter()
    result = fn()
    return time.perf_counter() - start, result


def bench_som(x: np.ndarray, grid: tuple[int, int], epochs: int, restarts: int) -> None:
    from minisom import MiniSom

    ours_s, ours = timed(lambda: train_som(x, grid, epochs=epochs, restarts=restarts, seed=0))
    som = MiniSom(grid[0], grid[1], x.shape[1], sigma=max(grid) / 2, learning_rate=0.5, random_seed=0)
    som.random_weights_init(x)
    theirs_s, _ = timed(lambda: som.train(x, epochs * len(x), random_order=True))
    theirs_qe = quantisation_error(x, som.get_weights().reshape(-1, x.shape[1]))
    per_map = ours_s / restarts
    print(
        f"  SOM {grid[0]}x{grid[1]}, {epochs} epochs, {len(x)} rows: ours {per_map:.3f} s/map "
        f"({restarts} maps in {ours_s:.1f} s), MiniSom {theirs_s:.2f} s/map -> {theirs_s / per_map:.1f}x faster; "
        f"quantisation error ours {ours.quantisation_error.mean():.4f} (min {ours.quantisation_error.min():.4f}) "
        f"vs MiniSom {theirs_qe:.4f}"
    )


def bench_lvq(x: np.ndarray, y: np.ndarray, prototypes: int, epochs: int, restarts: int) -> None:
    ours_s, _ = timed(lambda: train_lvq1(x, y, prototypes, epochs=epochs, restarts=restarts, seed=0))
    ours32_s, _ = timed(
        lambda: train_lvq1(x, y, prototypes, epochs=epochs, restarts=restarts, seed=0, dtype=np.float32)
    )
    ref_s, _ = timed(lambda: lvq1_reference(x, y, prototypes, epochs=epochs, rng=np.random.default_rng([0, 0])))
    print(
        f"  LVQ {prototypes} prototypes, {epochs} epochs: ours {ours_s / restarts * 1e3:.1f} ms/network "
        f"(float32 {ours32_s / restarts * 1e3:.1f}), per-sample reference {ref_s * 1e3:.1f} ms/network -> "
        f"{ref_s / (ours_s / restarts):.1f}x (float32 {ref_s / (ours32_s / restarts):.1f}x)"
    )


def reference_sweep_seconds(
    x_std: np.ndarray,
    labels: np.ndarray,
    grids,
    restarts: int,
    epochs: int,
    lvqs_epochs: int,
    datasets: int,
    workers: int,
    sample_epochs: int,
) -> float:
    """Seconds the per-sample references would take for the sweep's networks (timed, then scaled).

    Per grid: ``lvq1_reference`` (one network, ``sample_epochs`` epochs) for each of the LVQ and LVQS
    restarts, and MiniSom (one map, ``sample_epochs`` epochs of its online rule) for each SOM restart; the
    7x7 LVQS example's long training; all per data set, spread over ``workers`` processes as the sweep is.
    """
    from minisom import MiniSom

    n = x_std.shape[1] - 2
    total = 0.0
    for grid in grids:
        units = grid[0] * grid[1]
        seconds, _ = timed(
            lambda units=units: lvq1_reference(
                x_std[:, :n], labels, max(units, 15), epochs=sample_epochs, rng=np.random.default_rng([0, 0])
            )
        )
        total += seconds / sample_epochs * epochs * 2 * restarts
        som = MiniSom(grid[0], grid[1], x_std.shape[1], sigma=max(grid) / 2, learning_rate=0.5, random_seed=0)
        som.random_weights_init(x_std)
        seconds, _ = timed(lambda som=som: som.train(x_std, sample_epochs * len(x_std), random_order=True))
        total += seconds / sample_epochs * epochs * restarts
    seconds, _ = timed(
        lambda: lvq1_reference(x_std[:, :n], labels, 49, epochs=sample_epochs, rng=np.random.default_rng([0, 0]))
    )
    total += seconds / sample_epochs * lvqs_epochs
    return total * datasets / max(1, min(workers, datasets))


def success_rates(seeds: int, estimator: str, trials: int, steps: int) -> dict:
    """How often the body schema is right, undecided or confidently wrong per design and wiring."""
    table = {}
    for design in ("study", "independent"):
        for kind in WIRINGS:
            right = undecided = wrong = 0
            for seed in range(seeds):
                d = simulate_babbling(
                    design=design, seed=seed, sim_config=world(kind), estimator=estimator, trials=trials, steps=steps
                )
                r = learn_body_schema(
                    d.X, d.trial, d.motor_ids, seed=seed, view_extra=d.image_rotation, limb_sizes=[3], study=False
                )
                if not r.decided:
                    undecided += 1
                elif score_against_truth(r.limbs, d.truth_limbs) == 1.0:
                    right += 1
                else:
                    wrong += 1
            table[(design, kind)] = right / seeds
            print(
                f"  {design:11s} {kind:8s} {estimator:6s}: body schema = truth in {right} of {seeds} seeds, "
                f"undecided {undecided}, confidently wrong {wrong}",
                flush=True,
            )
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="folder for the sweep's figures (default: a temp dir)")
    parser.add_argument("--estimator", default="ransac", help="egomotion of the sweep's data sets (or 'truth')")
    parser.add_argument("--seeds", type=int, default=10, help="seeds per design and wiring for the success rate")
    parser.add_argument("--image-seeds", type=int, default=1, help="seeds with the rendered-image egomotion")
    parser.add_argument("--restarts", type=int, default=50)
    parser.add_argument("--quick", action="store_true", help="tiny settings (a smoke run of the script)")
    parser.add_argument("--sweep-only", action="store_true", help="stop after the Figure-34 sweep")
    parser.add_argument("--data-cache", type=Path, default=None, help="folder to keep the two sessions in")
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bhr-stage1-sweep-"))
    trials, steps, restarts, epochs = (20, 100, args.restarts, 100)
    grids = ((5, 5), (7, 7), (15, 15), (20, 20), (30, 30))
    lvqs_epochs = 2000
    if args.quick:
        trials, steps, restarts, epochs, grids, lvqs_epochs = 6, 40, 3, 5, ((5, 5), (7, 7)), 20
        args.seeds, args.image_seeds = min(args.seeds, 2), 0

    print(f"babbling data sets ({trials} trials x {steps} steps, estimator {args.estimator}):")
    datasets = {}
    for design in ("study", "independent"):
        cache = args.data_cache / f"{design}_{args.estimator}_{trials}x{steps}" if args.data_cache else None
        if cache is not None and (cached := load_data(cache)) is not None:
            print(f"  {design}: {len(cached.X)} rows from {cache}")
            datasets[design] = cached
            continue
        seconds, d = timed(
            lambda design=design: simulate_babbling(
                design=design, seed=0, estimator=args.estimator, trials=trials, steps=steps
            )
        )
        drift = float(np.abs(d.fixation - d.fixation_truth).max())
        print(f"  {design}: {len(d.X)} rows in {seconds:.1f} s; fixation error vs the geometry at most {drift:.1f} px")
        datasets[design] = d
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            save_data(cache, d)

    x = datasets["study"].X
    x_std = (x - x.mean(0)) / x.std(0)
    print(f"SOM next to MiniSom (same data, grid, epochs; {restarts} restarts of ours in one call):")
    for grid in ((7, 7), (30, 30)) if not args.quick else ((7, 7),):
        bench_som(x_std, grid, epochs, restarts)
    print("LVQ next to the per-sample numpy reference:")
    labels = kmeans(datasets["study"].fixation, 10, seed=0).labels
    for prototypes in (49, 900) if not args.quick else (49,):
        bench_lvq(x_std[:, :6], labels, prototypes, epochs=10 if not args.quick else 2, restarts=restarts)

    print(
        f"Figure-34 sweep: {', '.join(METHODS)} x {len(grids)} grids x {restarts} restarts x 2 data sets, "
        f"{epochs} epochs, 2 worker processes -> {out}",
        flush=True,
    )
    seconds, summary = timed(
        lambda: run_sweep(
            datasets,
            out,
            restarts=restarts,
            grids=grids,
            epochs=epochs,
            lvqs_example_epochs=lvqs_epochs,
            workers=2,
            progress=print,
        )
    )
    print(
        f"  sweep wall time {seconds:.0f} s (per data set, in parallel: "
        f"{', '.join(f'{k} {v:.0f} s' for k, v in summary['seconds'].items())})",
        flush=True,
    )
    reference = reference_sweep_seconds(
        x_std, labels, grids, restarts, epochs, lvqs_epochs, len(datasets), 2, sample_epochs=1 if args.quick else 2
    )
    study_size = restarts == 50 and len(grids) == 5 and epochs == 100 and len(datasets) == 2
    print(
        f"  the per-sample references (lvq1_reference, MiniSom) for the same networks, timed in this run on one "
        f"network per grid and scaled, on 2 processes: {reference:.1f} s -> the sweep is {reference / seconds:.1f}x "
        f"faster ({'the study size' if study_size else 'not the study size'}: {restarts} restarts, "
        f"{len(grids)} grids, {epochs} epochs, {len(datasets)} data sets)",
        flush=True,
    )
    gnames = [f"{g[0]}x{g[1]}" for g in grids]
    print(f"  mean study score (chance 0.40; the study: {summary['study']['figure34_claim']}):")
    print("  " + f"{'data set':12s} {'method':6s} " + " ".join(f"{g:>6s}" for g in gnames))
    for name, entry in summary["datasets"].items():
        for m in METHODS:
            row = " ".join(f"{entry['figure34'][m][g]['mean']:6.2f}" for g in gnames)
            div = " ".join(f"{entry['figure34'][m][g]['diverged']:2d}" for g in gnames)
            print(f"  {name:12s} {m:6s} {row}   (diverged LVQ1 networks per grid: {div})")
            unable = {entry["network_effects"][m][g].get("unable") for g in gnames} - {None}
            effects = " ".join(f"{entry['network_effects'][m][g]['mean']:6.2f}" for g in gnames)
            print(f"  {'':12s} {m:6s} network effects {effects}" + (f"   ({unable.pop()})" if unable else ""))
        readouts = ", ".join(f"{k} {v['score']:.2f}" for k, v in entry["readouts"].items())
        print(f"  {name:12s} readouts vs truth: {readouts}")
        schema = entry["body_schema"]
        print(
            f"  {name:12s} body schema: {schema['limbs']} from {schema['readout']} (score {schema['score']:.2f}); "
            f"silhouette k = {entry['clustering']['k_silhouette']} ({entry['clustering']['silhouette_score']:.3f}), "
            f"singular values k = {entry['clustering']['k_singular_values']}"
        )

    if args.sweep_only:
        print(f"figures and numbers in {out}")
        return
    print(f"success rate of the body schema over seeds (full {trials} x {steps} sessions):")
    rates = {"truth+drift": success_rates(args.seeds, "truth", trials, steps)}
    if args.image_seeds:
        rates["ransac"] = success_rates(args.image_seeds, "ransac", trials, steps)
    (out / "success_rates.json").write_text(
        json.dumps({k: {f"{d}/{w}": v for (d, w), v in t.items()} for k, t in rates.items()}, indent=1)
    )
    print(f"figures and numbers in {out}")


if __name__ == "__main__":
    main()
