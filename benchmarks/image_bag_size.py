"""Benchmark: how big ``bhr demo --record-images`` bags get, and what the chunk compression costs.

Renders the simulated head camera (640x480 rgb8) in both scenes while the arms move, compresses frame by frame
as the recorder's 1 MiB MCAP chunks would (one frame is 921.6 kB, so about one frame per chunk), and prints for
each scene and each compression ('' none, zstd at the recorder's level, lz4):
- the compression ratio and the MB per minute of bag time at the demo's frame rates (stage 1: 12 frames/s of
  sim time, stages 2 and 3: 10), and at a real camera's 30 frames/s;
- the compressor's throughput and the share of one core it takes at the demo's default RTF 2 (frames per wall
  second = rate x RTF).

Run: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/image_bag_size.py [--frames 30]``.
"""

from __future__ import annotations

import argparse
import time

from bhr_learning.bags.mcap_records import compressor
from bhr_perception.render import make_renderer

DEMO_RATE_HZ = {"crawl": 12.0, "sit": 10.0}
RTF = 2.0


def frames(scene: str, count: int) -> list[bytes]:
    renderer = make_renderer(scene)
    poses = ({"r_elbow": 0.03 * i, "l_elbow": -0.02 * i, "r_shoulder_pitch": 0.01 * i} for i in range(count))
    return [renderer.render(pose, t=0.1 * i).image.tobytes() for i, pose in enumerate(poses)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    args = parser.parse_args()
    print(
        f"{'scene':6} {'compression':11} {'ratio':>6} {'MB/min demo':>12} {'MB/min 30 fps':>14} {'MB/s':>6} {'core':>6}"
    )
    for scene in ("crawl", "sit"):
        images = frames(scene, args.frames)
        raw = sum(map(len, images))
        for name in ("", "zstd", "lz4"):
            compress = compressor(name)
            start = time.perf_counter()
            size = sum(len(compress(image)) for image in images)
            seconds = time.perf_counter() - start
            per_frame_mb = size / len(images) / 1e6
            speed = raw / seconds / 1e6
            # Bytes the recorder compresses each wall second while the demo runs at RTF 2.
            load = DEMO_RATE_HZ[scene] * RTF * len(images[0]) / 1e6 / speed if name else 0.0
            print(
                f"{scene:6} {name or 'none':11} {raw / size:6.2f} {per_frame_mb * DEMO_RATE_HZ[scene] * 60:12.0f} "
                f"{per_frame_mb * 30 * 60:14.0f} {speed:6.0f} {load:6.0%}"
            )


if __name__ == "__main__":
    main()
