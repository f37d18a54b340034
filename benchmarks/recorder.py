"""Benchmark: the recorder under a camera stream, and the bag writer next to rosbags' own writer.

A publisher in this process sends 30 Hz 640x480 rgb8 images (921,600 bytes each, reliable) and 100 Hz
joint_states for ``--seconds`` to a ``recorder`` node (a separate process, default parameters). Prints:
- messages published and recorded per topic, and drops (the recorder's own count of messages its writer
  queue refused; the aim is zero);
- CPU of the recorder process, as % of one core, and the rate it recorded at (MB/s);
- write throughput of the two writers alone, on the same messages (read back from the recorded bag) in
  the same run: ``bhr_learning.bags.BagWriter`` (chunk CRCs, chunks written whole, fsync per chunk as in
  the recorder's default) and ``rosbags.rosbag2.Writer`` (MCAP, one file, no CRCs, no fsync), and their
  ratio; plus the BagWriter without fsync, to show what the power-loss guarantee costs.

Run: ``.venv/bin/python benchmarks/recorder.py [--seconds 60]``. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import tempfile
import time
from pathlib import Path

import numpy as np
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, JointState

from bhr_learning.bags import BagWriter, open_bag
from bhr_ws.graph import NodeGraph


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def record(seconds: float, work: Path) -> dict:
    bag = work / "recorded"
    with NodeGraph(work / "graph") as graph:
        recorder = graph.start("recorder", {"output": str(bag), "topics": ["camera/image_raw", "joint_states"]})
        reliable = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
        images = graph.probe.publisher("camera/image_raw", Image, reliable, timeout=60)
        states = graph.probe.publisher("joint_states", JointState, QoSProfile(depth=10), timeout=60)
        rng = np.random.default_rng(0)
        frames = [rng.integers(0, 256, 640 * 480 * 3, dtype=np.uint8).tobytes() for _ in range(4)]
        names = ["r_shoulder_pitch", "l_shoulder_pitch", "r_shoulder_roll", "l_shoulder_roll", "r_elbow", "l_elbow"]
        sent = {"/camera/image_raw": 0, "/joint_states": 0}
        clock = graph.probe.node.get_clock()
        cpu0 = cpu_seconds(recorder.pid)
        start = time.monotonic()
        next_image = next_state = start
        while (now := time.monotonic()) - start < seconds:
            if now >= next_image:
                pixels = frames[sent["/camera/image_raw"] % 4]
                msg = Image(height=480, width=640, encoding="rgb8", step=640 * 3, data=pixels)
                msg.header.stamp = clock.now().to_msg()
                images.publish(msg)
                sent["/camera/image_raw"] += 1
                next_image += 1 / 30
            if now >= next_state:
                msg = JointState(name=names, position=[0.1] * 6, velocity=[0.0] * 6, effort=[0.0] * 6)
                msg.header.stamp = clock.now().to_msg()
                states.publish(msg)
                sent["/joint_states"] += 1
                next_state += 1 / 100
            time.sleep(max(0.0, min(next_image, next_state) - time.monotonic()))
        images.wait_for_all_acked(Duration(seconds=30))
        states.wait_for_all_acked(Duration(seconds=30))
        wall = time.monotonic() - start
        cpu = cpu_seconds(recorder.pid) - cpu0
        recorder.stop(timeout=60)
        log = recorder.stderr()
    dropped = re.search(r"(\d+) dropped", log)
    with open_bag(bag) as b:
        recorded = {t: i.count for t, i in b.topics.items()}
        size = sum(f.stat().st_size for f in b.files)
    return {
        "bag": bag,
        "sent": sent,
        "recorded": recorded,
        "dropped": int(dropped.group(1)) if dropped else None,
        "cpu_percent": 100 * cpu / wall,
        "wall_s": wall,
        "bytes": size,
    }


def write_alone(source: Path, target: Path, which: str) -> tuple[float, int]:
    """Seconds spent writing every message of ``source`` into a new bag, and bytes written."""
    with open_bag(source) as bag:
        topics = dict(bag.topics)
        if which == "rosbags":
            from rosbags.rosbag2 import StoragePlugin, Writer
            from rosbags.typesys import Stores, get_typestore

            store = get_typestore(Stores.ROS2_JAZZY)
            writer = Writer(target, version=9, storage_plugin=StoragePlugin.MCAP)
            writer.open()
            conns = {t: writer.add_connection(t, i.msgtype, typestore=store) for t, i in topics.items()}
            write, close = (lambda topic, stamp, data: writer.write(conns[topic], stamp, data)), writer.close
        else:
            from bhr_learning.bags import topic_spec

            ours = BagWriter(target, fsync=(which == "bhr"))
            ids = {t: ours.add_topic(topic_spec(t, i.msgtype, i.qos)) for t, i in topics.items()}
            write, close = (lambda topic, stamp, data: ours.write(ids[topic], stamp, data)), ours.close
        spent = 0.0
        for msg in bag.messages():
            t = time.perf_counter()
            write(msg.topic, msg.timestamp, msg.data)
            spent += time.perf_counter() - t
        t = time.perf_counter()
        close()
        spent += time.perf_counter() - t
    return spent, sum(f.stat().st_size for f in target.rglob("*.mcap"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="recording length")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bhr-bench-recorder-"))
    try:
        print(f"recording 30 Hz 640x480 rgb8 images + 100 Hz joint_states for {args.seconds:g} s ...", flush=True)
        run = record(args.seconds, work)
        for topic, n in run["sent"].items():
            print(f"  {topic:<18} published {n:6d}  recorded {run['recorded'].get(topic, 0):6d}")
        print(f"  dropped by the writer queue: {run['dropped']}")
        mb = run["bytes"] / 1e6
        print(f"  recorder CPU: {run['cpu_percent']:.1f} % of one core; recorded {mb / run['wall_s']:.1f} MB/s")
        results = {}
        for which in ("bhr", "bhr-nofsync", "rosbags"):
            spent, size = write_alone(run["bag"], work / f"alone-{which}", which)
            results[which] = size / 1e6 / spent
            shutil.rmtree(work / f"alone-{which}")
        print(f"writers alone on the same {mb:.0f} MB:")
        print(f"  bhr BagWriter (fsync per chunk): {results['bhr']:7.1f} MB/s")
        print(f"  bhr BagWriter (no fsync):        {results['bhr-nofsync']:7.1f} MB/s")
        print(f"  rosbags Writer (MCAP):           {results['rosbags']:7.1f} MB/s")
        print(f"  ratio bhr (fsync) / rosbags:     {results['bhr'] / results['rosbags']:.2f}")
        print(f"  ratio bhr (no fsync) / rosbags:  {results['bhr-nofsync'] / results['rosbags']:.2f}")
        print(f"  headroom over the 30 Hz stream:  {results['bhr'] / (mb / run['wall_s']):.1f}x")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    main()
