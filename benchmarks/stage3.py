"""Benchmark: stage 3's BVH parsing + forward kinematics and DTW, each next to a baseline in the same run.

Prints:
- per real BVH file (../shared/data/bvh): parse + world positions of every joint in every frame with
  ``bhr_imitation.bvh`` and with bvhio (``readAsHierarchy`` + ``loadPose`` per frame), and the ratio;
- the 4x4 DTW matrix (Table 3 shape) on 1250-sample 3-D hand trajectories (5 s at the study's 250 fps):
  ``bhr_imitation.dtw.dtw_matrix`` next to calling dtaidistance directly for the same result
  (``warping_paths_fast`` + ``best_path``, needed for K) and for the distance alone (``distance_fast``,
  the floor: no path, so no normalisation by K);
- the fast path next to the plain numpy reference on shorter sequences.

No asserts; best of ``--repeat`` runs. Run: ``.venv/bin/python benchmarks/stage3.py [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bhr_imitation.bvh import read_bvh
from bhr_imitation.demos import DEMO_KINDS, demo_motion
from bhr_imitation.dtw import dtw_matrix
from bhr_imitation.hands import hand_trajectories

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "bvh"


def best_of(repeat: int, fn) -> tuple[float, object]:
    best, result = np.inf, None
    for _ in range(repeat):
        start = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - start)
    return best, result


def bvhio_positions(path: Path) -> np.ndarray:
    import bvhio

    root = bvhio.readAsHierarchy(str(path))
    layout = [joint for joint, _, _ in root.layout()]
    count = root.getKeyframeRange()[1] + 1
    out = np.zeros((count, len(layout), 3))
    for frame in range(count):
        root.loadPose(frame)
        for k, joint in enumerate(layout):
            out[frame, k] = tuple(joint.PositionWorld)
    return out


def bench_bvh(repeat: int) -> None:
    files = sorted(DATA.glob("*.bvh"))
    if not files:
        print(f"BVH: no files in {DATA}; skipped")
        return
    print("BVH parse + FK (all joints, all frames), best of", repeat)
    print(f"  {'file':48s} {'frames':>6s} {'ours ms':>8s} {'bvhio ms':>9s} {'bvhio/ours':>10s}")
    for path in files:
        ours, motion = best_of(repeat, lambda p=path: read_bvh(p))
        ours_fk, _ = best_of(repeat, lambda p=path: read_bvh(p).world_positions())
        theirs, _ = best_of(repeat, lambda p=path: bvhio_positions(p))
        print(
            f"  {path.name:48s} {motion.frame_count:6d} {ours_fk * 1e3:8.1f} {theirs * 1e3:9.1f} "
            f"{theirs / ours_fk:9.0f}x   (parse alone {ours * 1e3:.1f} ms)"
        )


def sequences(count: int, seed: int, noise_deg: float) -> list[np.ndarray]:
    """Right-hand (x, y, size) trajectories of the four demo kinds, resampled to ``count`` samples."""
    out = []
    for kind in DEMO_KINDS:
        hands = hand_trajectories(demo_motion(kind, seed, fps=250.0, scale=0.01, noise_deg=noise_deg), period=0.004)
        t = np.linspace(0.0, hands.times[-1], count)
        out.append(np.column_stack([np.interp(t, hands.times, hands.right[:, k]) for k in range(3)]))
    return out


def bench_dtw(repeat: int, length: int, short: int) -> None:
    from dtaidistance import dtw as dtai_dtw
    from dtaidistance import dtw_ndim

    a, b = sequences(length, 1, 0.5), sequences(length, 2, 1.0)
    print(f"\nDTW 4x4 matrix, {length}-sample 3-D sequences (Euclidean local cost / K), best of {repeat}")
    ours, matrix = best_of(repeat, lambda: dtw_matrix(a, b, normalisation="none"))

    def direct_with_path() -> np.ndarray:
        out = np.zeros((4, 4))
        for i, x in enumerate(a):
            for j, y in enumerate(b):
                cost, paths = dtw_ndim.warping_paths_fast(x, y, inner_dist="euclidean")
                out[i, j] = cost / len(dtai_dtw.best_path(paths))
        return out

    def direct_distance_only() -> np.ndarray:
        return np.array([[dtw_ndim.distance_fast(x, y, inner_dist="euclidean") for y in b] for x in a])

    direct, reference_matrix = best_of(repeat, direct_with_path)
    floor, _ = best_of(repeat, direct_distance_only)
    print(f"  bhr_imitation.dtw.dtw_matrix (fast)         {ours * 1e3:8.1f} ms")
    print(
        f"  dtaidistance warping_paths_fast + best_path {direct * 1e3:8.1f} ms   ratio ours/direct {ours / direct:.2f}"
    )
    print(f"  dtaidistance distance_fast (no path, no K)  {floor * 1e3:8.1f} ms   ratio ours/floor  {ours / floor:.2f}")
    print(f"  max |ours - direct| = {np.abs(matrix - reference_matrix).max():.2e}")
    print("  matrix (rows: seed 1, cols: seed 2, order " + ", ".join(DEMO_KINDS) + "):")
    for row in matrix:
        print("   " + " ".join(f"{v:8.4f}" for v in row))

    sa, sb = sequences(short, 1, 0.5), sequences(short, 2, 1.0)
    print(f"\nDTW 4x4 matrix, {short}-sample sequences: fast vs plain numpy reference (best of {repeat})")
    fast, fm = best_of(repeat, lambda: dtw_matrix(sa, sb, normalisation="none"))
    ref, rm = best_of(1, lambda: dtw_matrix(sa, sb, normalisation="none", method="reference"))
    print(f"  fast {fast * 1e3:8.2f} ms   reference {ref * 1e3:8.1f} ms   ratio {ref / fast:.0f}x")
    print(f"  max |fast - reference| = {np.abs(fm - rm).max():.2e}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--length", type=int, default=1250)
    parser.add_argument("--short", type=int, default=150)
    args = parser.parse_args()
    bench_bvh(args.repeat)
    bench_dtw(args.repeat, args.length, args.short)


if __name__ == "__main__":
    main()
