"""Benchmark: egomotion frames/s against a bare OpenCV loop, renderer frames/s, node latency.

Prints:
- frames/s of :class:`bhr_perception.egomotion.EgomotionTracker` (default ``ransac``) at 640x480, next to
  a bare OpenCV loop doing the same calls (grid Shi-Tomasi when features run low, Lucas-Kanade forward
  and back, forward-backward filter, RANSAC affine and the tight second RANSAC) in the same process on
  the same frames, and their ratio; both with ``cv2.setNumThreads(1)``. Aims: ratio >= 0.9, >= 100
  frames/s single-threaded.
- the renderer's frames/s for the crawl and sit scenes (``bhr_perception.render.benchmark_fps``);
- image-to-fixation latency through the nodes (``dynamixel_driver port:=sim`` -> ``camera source:=sim``
  -> ``egomotion``), p50 / p99: from the image's capture stamp to the fixation's arrival in a probe
  node, and from the image's arrival in the probe to the fixation's (matched by stamp).

No asserts (speed depends on the machine). Run: ``.venv/bin/python benchmarks/egomotion.py [--frames 300]``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time

import cv2
import numpy as np
from skimage import data

from bhr_perception.egomotion import EgomotionTracker
from bhr_perception.render import benchmark_fps

W, H = 640, 480


def frames_of(count: int, seed: int = 0) -> list[np.ndarray]:
    """A 640x480 view into a real photograph moving by small random affine steps, with sensor noise."""
    rng = np.random.default_rng(seed)
    base = cv2.resize(cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2GRAY), (960, 720))
    offset = np.array([[1.0, 0.0, 160.0], [0.0, 1.0, 120.0], [0.0, 0.0, 1.0]])
    centre = np.array([[1.0, 0.0, W / 2], [0.0, 1.0, H / 2], [0.0, 0.0, 1.0]])
    motion = np.eye(3)
    frames = []
    for _ in range(count):
        a = math.radians(rng.normal(0.0, 0.3))
        step = np.array([[math.cos(a), -math.sin(a), rng.normal(0, 1.5)], [math.sin(a), math.cos(a), 0.0], [0, 0, 1]])
        step[1, 2] = rng.normal(0, 1.5)
        motion = centre @ step @ np.linalg.inv(centre) @ motion
        # A random walk would leave the photo: pull the view back toward the start a little each frame.
        motion = 0.97 * motion + 0.03 * np.eye(3)
        inverse = offset @ np.linalg.inv(motion)
        frame = cv2.warpAffine(base, inverse[:2], (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        frames.append(np.clip(frame + rng.normal(0, 2.0, frame.shape), 0, 255).astype(np.uint8))
    return frames


def bare_opencv(frames: list[np.ndarray]) -> float:
    """The same OpenCV calls as the tracker's default configuration, with no bookkeeping; returns seconds."""
    max_corners, min_features, cols, rows = 200, 100, 4, 3
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    lk = {"winSize": (21, 21), "maxLevel": 3, "criteria": criteria}
    quota = -(-max_corners // (cols * rows))

    def detect(gray: np.ndarray, points: np.ndarray) -> np.ndarray:
        mask = np.full(gray.shape, 255, np.uint8)
        for x, y in points.reshape(-1, 2):
            cv2.circle(mask, (round(float(x)), round(float(y))), 8, 0, -1)
        found = [points.reshape(-1, 2)]
        for r in range(rows):
            for c in range(cols):
                y0, y1, x0, x1 = r * H // rows, (r + 1) * H // rows, c * W // cols, (c + 1) * W // cols
                new = cv2.goodFeaturesToTrack(gray[y0:y1, x0:x1], quota, 0.01, 8, mask=mask[y0:y1, x0:x1], blockSize=7)
                if new is not None:
                    found.append(new.reshape(-1, 2) + np.array([x0, y0], np.float32))
        return np.concatenate(found).astype(np.float32).reshape(-1, 1, 2)

    start = time.perf_counter()
    prev = frames[0]
    points = detect(prev, np.empty((0, 1, 2), np.float32))
    fixation, half = np.zeros(2), np.array([W / 2, H / 2])
    for gray in frames[1:]:
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(prev, gray, points, None, **lk)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(gray, prev, nxt, None, **lk)
        keep = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm((points - back).reshape(-1, 2), axis=1) <= 1)
        src, dst = points[keep], nxt[keep]
        _, inl = cv2.estimateAffine2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=3.0)
        inl = inl.ravel().astype(bool)
        model2, inl2 = cv2.estimateAffine2D(src[inl], dst[inl], method=cv2.RANSAC, ransacReprojThreshold=0.5)
        fixation = model2[:, :2] @ (fixation + half) + model2[:, 2] - half
        points = dst[inl][inl2.ravel().astype(bool)].reshape(-1, 1, 2)
        if len(points) < min_features:
            points = detect(gray, points)
        prev = gray
    return time.perf_counter() - start


def module(frames: list[np.ndarray]) -> float:
    tracker = EgomotionTracker()
    start = time.perf_counter()
    for gray in frames:
        tracker.update(gray)
    elapsed = time.perf_counter() - start
    if tracker.counters.skipped:
        print(f"  (module skipped {tracker.counters.skipped} frames)")
    return elapsed


def node_latency(seconds: float) -> None:
    from geometry_msgs.msg import PointStamped
    from sensor_msgs.msg import Image

    from bhr_driver.node_utils import IMAGE_QOS
    from bhr_ws.graph import NodeGraph

    with NodeGraph(tempfile.mkdtemp(prefix="bhr-bench-")) as graph:
        graph.start("dynamixel_driver", {"port": "sim"})
        graph.start("camera", {"source": "sim", "scene": "crawl", "rate_hz": 30.0, "publish_truth": False})
        graph.start("egomotion")
        node = graph.probe.node
        image_arrivals: dict[tuple[int, int], float] = {}
        latencies_capture: list[float] = []
        latencies_probe: list[float] = []

        def key(msg) -> tuple[int, int]:
            return msg.header.stamp.sec, msg.header.stamp.nanosec

        def on_image(msg: Image) -> None:
            image_arrivals[key(msg)] = time.monotonic()

        def on_fixation(msg: PointStamped) -> None:
            now_wall, now = time.time(), time.monotonic()
            latencies_capture.append(now_wall - (msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec))
            if key(msg) in image_arrivals:
                latencies_probe.append(now - image_arrivals[key(msg)])

        node.create_subscription(Image, "camera/image_raw", on_image, IMAGE_QOS)
        node.create_subscription(PointStamped, "egomotion/fixation", on_fixation, 10)
        deadline = time.monotonic() + 60
        while not latencies_capture:
            graph.check_alive()
            if time.monotonic() > deadline:
                raise SystemExit("no fixation within 60 s")
            time.sleep(0.1)
        latencies_capture.clear()
        latencies_probe.clear()
        time.sleep(seconds)
        for label, values in (("capture stamp -> fixation", latencies_capture), ("image -> fixation", latencies_probe)):
            ms = sorted(1000.0 * v for v in values)
            p50, p99 = ms[len(ms) // 2], ms[min(len(ms) - 1, int(0.99 * len(ms)))]
            print(f"latency {label:26s}: p50 {p50:6.1f} ms, p99 {p99:6.1f} ms ({len(ms)} frames at 30 Hz)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--latency-seconds", type=float, default=10.0)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    frames = frames_of(args.frames)
    module(frames[:20])  # warm-up
    bare_opencv(frames[:20])
    ours, bare = [], []
    for _ in range(args.repeats):  # interleaved, so both see the same machine load
        ours.append(module(frames))
        bare.append(bare_opencv(frames))
    fps_ours = args.frames / statistics.median(ours)
    fps_bare = (args.frames - 1) / statistics.median(bare)
    print(f"egomotion module (ransac): {fps_ours:7.1f} frames/s at 640x480, 1 thread")
    print(f"bare OpenCV loop         : {fps_bare:7.1f} frames/s (same calls, same frames)")
    print(f"ratio module / bare      : {fps_ours / fps_bare:7.2f}  (aim >= 0.9; module aim >= 100 frames/s)")
    for scene in ("crawl", "sit"):
        print(f"renderer {scene:5s}           : {benchmark_fps(scene, frames=100):7.1f} frames/s")
    node_latency(args.latency_seconds)


if __name__ == "__main__":
    main()
