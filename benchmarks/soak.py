"""Benchmark: a soak of the whole simulated robot graph, for ``--minutes``, with memory, rates, drops and bags checked.

The graph, in one leased ROS domain on loopback (:class:`bhr_ws.graph.NodeGraph`):
- the simulated robot as :func:`bhr_ws.robot.start_robot` starts it (``ax12_sim`` on a pty, ``dynamixel_driver`` on
  it, the simulated ``camera``, scene ``sit`` at 10 Hz), with 1 % faulty status packets once the driver is up:
  ``drop_rate`` 0.005 + ``corrupt_rate`` 0.005 set live on ``ax12_sim`` (``--fault-pct``; 0 for a control run);
- ``egomotion`` and ``marker_tracker`` on the camera;
- a ``recorder`` of joint_states, joint_commands, egomotion/fixation, egomotion/rotation, markers and diagnostics
  (``--images`` adds camera/image_raw, lz4 chunks, if the disk has room for it), its bag split every
  ``--split-s`` seconds of bag time, in a fresh folder under ``--out``; deleted at the end unless ``--keep``;
- ``babbler`` (independent design) as the motion source, started again with the next seed whenever it finishes.

Every ``--sample-s`` seconds it prints and records each node's RSS (``/proc/<pid>/status``) and CPU use over the
window (``/proc/<pid>/stat``, % of one core), the machine's busy and steal % (``/proc/stat``), and the
joint_states and camera/image_raw rates over the window (receive times in this process). At the end it stops
the recorder with SIGINT and prints: memory growth per node (RSS at the end minus RSS after a warm-up of
min(2 min, 10 % of the run)), the rates' min / median / max over the windows and the worst window as % of
nominal (the driver's ``rate_hz`` 50 and the camera's 10, times ``--rtf``: both run on sim time), the recorder's
drops (its closing log and the bag's ``bhr.recorder.dropped``), CPU per node in the first and the last fifth
of the run and the machine's busy % in the windows that missed the rate target against the others (a node
whose CPU use grows, or a machine that was saturated), and whether every split file reads back
complete (MCAP scan to the end, summary counts equal to the messages read, totals equal to metadata.yaml).
Targets (issue 17), printed with PASS/MISS: rates within 5 % of nominal in every window, memory growth under
20 MB per node over 30 minutes, 0 drops, every file complete. Writes ``samples.csv`` and ``summary.json``
into ``--out``. Nothing is asserted beyond the graph coming up.

Run: ``.venv/bin/python benchmarks/soak.py --minutes 30`` (``--images`` to record the camera too, about
550 MB per minute; ``--minutes 1 --sample-s 10`` for a quick check).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import shutil
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

from bhr_learning.bags import open_bag
from bhr_learning.bags.mcap_scan import check_end, scan_mcap
from bhr_ws.graph import GraphError, NodeGraph, NodeProcess, interrupt_on_signals
from bhr_ws.progress import wait_for_subscriptions
from bhr_ws.robot import IMAGE_COMPRESSION, IMAGE_TOPIC, start_robot

DRIVER_HZ = 50.0  # config/dynamixel_driver.yaml rate_hz (start_robot keeps it)
CAMERA_HZ = 10.0  # start_robot's default rate_hz for the simulated camera
FAULT_PCT = 1.0  # % of status packets faulty, half dropped and half corrupted
TOPICS = ["joint_states", "joint_commands", "egomotion/fixation", "egomotion/rotation", "markers", "diagnostics"]
IMAGE_MB_PER_MIN = 550.0  # 640x480 rgb8 at 10 Hz (benchmarks/image_bag_size.py); lz4 keeps a little less
RATE_TOLERANCE = 0.05
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
MEMORY_TARGET_MB = 20.0
PERSISTENT = ["ax12_sim", "dynamixel_driver", "camera", "egomotion", "marker_tracker", "recorder"]


def rss_mb(pid: int) -> float | None:
    """Resident set size of a process in MB (10^6 bytes), or None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    found = re.search(r"^VmRSS:\s+(\d+) kB", text, re.MULTILINE)
    return round(int(found.group(1)) * 1024 / 1e6, 2) if found else None


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time a process has used, in seconds, or None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # after "pid (comm) ": state is fields[0], utime fields[11]
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def machine_ticks() -> tuple[int, int, int]:
    """The machine's busy, total and steal jiffies since boot (first line of ``/proc/stat``)."""
    values = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = values[3] + values[4]  # idle + iowait
    steal = values[7] if len(values) > 7 else 0
    total = sum(values[:8])
    return total - idle - steal, total, steal


class CpuMeter:
    """CPU use over each sampling window: per process (% of one core) and the whole machine (% of all cores)."""

    def __init__(self, pids: list[int]) -> None:
        self._last = {pid: cpu_seconds(pid) for pid in pids}  # the start of each process's first window
        self._machine = machine_ticks()

    def process_pct(self, pid: int, window_s: float) -> float | None:
        now = cpu_seconds(pid)
        before = self._last.get(pid)
        if now is None:
            return None
        self._last[pid] = now
        return None if before is None else round(100 * (now - before) / window_s, 1)

    def machine_pct(self) -> tuple[float, float]:
        """(busy %, steal %) of all cores since the last call."""
        busy, total, steal = machine_ticks()
        b0, t0, s0 = self._machine
        self._machine = (busy, total, steal)
        span = max(1, total - t0)
        return round(100 * (busy - b0) / span, 1), round(100 * (steal - s0) / span, 1)


class Counter:
    """Messages received on one raw subscription (the bytes are not deserialized)."""

    def __init__(self) -> None:
        self.count = 0
        self._lock = threading.Lock()

    def __call__(self, _data: bytes) -> None:
        with self._lock:
            self.count += 1

    def take(self) -> int:
        with self._lock:
            n, self.count = self.count, 0
        return n


class DriverDiagnostics:
    """The driver's latest own figures from ``diagnostics``: its cycle rate and the servos' read counters."""

    def __init__(self) -> None:
        self.rate_hz: float | None = None
        self.reads: dict[str, dict[str, int]] = {}

    def __call__(self, msg) -> None:
        for status in msg.status:
            if not status.name.startswith("dynamixel_driver: "):
                continue
            values = {kv.key: kv.value for kv in status.values}
            if status.name.endswith(": bus") and "rate_hz" in values:
                self.rate_hz = float(values["rate_hz"])
            elif "reads_ok" in values:
                self.reads[status.name] = {k: int(values[k]) for k in ("reads_ok", "no_reply", "corrupt")}

    def faulty_pct(self) -> float | None:
        """Failed reads (no reply or corrupt) as % of all reads so far, over every servo."""
        ok = sum(r["reads_ok"] for r in self.reads.values())
        bad = sum(r["no_reply"] + r["corrupt"] for r in self.reads.values())
        return 100 * bad / (ok + bad) if ok + bad else None


def fault_rates(pct: float) -> dict[str, float]:
    """``pct`` % of status packets faulty: half dropped, half corrupted."""
    return {"drop_rate": pct / 200.0, "corrupt_rate": pct / 200.0}


def set_faults(graph: NodeGraph, faults: dict[str, float]) -> None:
    """Set the simulator's fault rates live (they are live parameters) once the driver has found the servos."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    request = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in faults.items()])
    response = graph.probe.call(SetParameters, "/ax12_sim/set_parameters", request, timeout=30, resend_s=5)
    refused = [r.reason for r in response.results if not r.successful]
    if refused:
        raise GraphError(f"ax12_sim refused the fault rates: {refused}")


def start_babbler(graph: NodeGraph, timing: dict, seed: int, trials: int) -> NodeProcess:
    params = {"design": "independent", "trials": trials, "steps": 100, "seed": seed, "wait_subscribers": 0}
    return graph.start("babbler", {**params, **timing}, name="babbler")


def check_bag(bag: Path) -> dict:
    """Every file of the bag read back: complete, summary counts equal to the messages read; totals vs metadata."""
    files = []
    totals: dict[str, int] = {}
    with open_bag(bag) as whole:
        listed = {t: info.count for t, info in whole.topics.items()}
        custom = whole.custom_data
        paths = list(whole.files)
    for path in paths:
        scan = scan_mcap(path)
        problems = list(scan.problems) + (check_end(path, scan) if scan.complete else [])
        with open_bag(path) as one:
            summary = {t: info.count for t, info in one.topics.items()}
            read: dict[str, int] = dict.fromkeys(summary, 0)
            for msg in one.messages():
                read[msg.topic] += 1
        if read != summary:
            problems.append(f"summary counts {summary} but {read} read")
        for topic, n in read.items():
            totals[topic] = totals.get(topic, 0) + n
        files.append(
            {
                "file": path.name,
                "mb": path.stat().st_size / 1e6,
                "messages": sum(read.values()),
                "complete": scan.complete and not problems,
                "problems": problems,
            }
        )
    return {"files": files, "totals": totals, "metadata_counts": listed, "custom_data": custom}


def spread(values: list[float]) -> dict:
    if not values:
        return {"min": None, "median": None, "max": None}
    return {"min": min(values), "median": statistics.median(values), "max": max(values)}


def within_tolerance(rate_hz: float, nominal_hz: float) -> bool:
    """Whether a window's rate is within RATE_TOLERANCE of nominal (the issue's target)."""
    return abs(rate_hz - nominal_hz) <= RATE_TOLERANCE * nominal_hz


def verdict(ok: bool) -> str:
    return "PASS" if ok else "MISS"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="length of the soak (wall minutes)")
    parser.add_argument("--sample-s", type=float, default=30.0, help="sampling period, seconds")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: a fresh one in /tmp)")
    parser.add_argument("--images", action="store_true", help="record camera/image_raw too (if the disk has room)")
    parser.add_argument("--keep", action="store_true", help="keep the bag (default: deleted once checked)")
    parser.add_argument("--split-s", type=float, default=60.0, help="bag split period, seconds of bag time")
    parser.add_argument("--rtf", type=float, default=1.0, help="the simulator's real-time factor")
    parser.add_argument("--trials", type=int, default=4, help="trials per babbler run (100 steps of 0.125 s each)")
    parser.add_argument(
        "--fault-pct", type=float, default=FAULT_PCT, help="%% of status packets faulty (half dropped, half corrupted)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulator and the first babbler run")
    args = parser.parse_args()
    if args.minutes <= 0 or args.sample_s <= 0 or args.split_s <= 0 or args.rtf <= 0:
        parser.error("--minutes, --sample-s, --split-s and --rtf must be positive")
    interrupt_on_signals()
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    out = args.out if args.out is not None else Path(tempfile.mkdtemp(prefix="bhr-soak-"))
    out.mkdir(parents=True, exist_ok=True)
    free_mb = shutil.disk_usage(out).free / 1e6
    need_mb = IMAGE_MB_PER_MIN * args.rtf * args.minutes * 1.2 + 1000 if args.images else 1000
    if free_mb < need_mb:
        print(f"--images: {free_mb:.0f} MB free in {out}, {need_mb:.0f} MB needed; run without --images", flush=True)
        return 2
    bag_root = Path(tempfile.mkdtemp(prefix="bag-", dir=out))
    bag = bag_root / "soak"
    topics = TOPICS + ([IMAGE_TOPIC] if args.images else [])
    duration = args.minutes * 60.0
    warmup = min(120.0, 0.1 * duration)
    nominal = {"joint_states": DRIVER_HZ * args.rtf, "camera/image_raw": CAMERA_HZ * args.rtf}
    if not 0 <= args.fault_pct <= 100:
        parser.error("--fault-pct must be within 0..100")
    faults = fault_rates(args.fault_pct)
    described = ", ".join(f"{k} {v:g}" for k, v in faults.items())
    print(f"soak: {args.minutes:g} min, samples every {args.sample_s:g} s, rtf {args.rtf:g}, out {out}")
    print(
        f"  ax12_sim faults: {described} ({args.fault_pct:g} % of status packets faulty), set live once the driver "
        "is up"
    )
    print(f"  recording {', '.join(topics)}; split every {args.split_s:g} s into {bag}")
    print(f"  disk free in {out}: {free_mb / 1000:.1f} GB; warm-up for memory growth: {warmup:.0f} s", flush=True)

    samples: list[dict] = []
    babbler_runs = babbler_failures = 0
    recorder_log = ""
    interrupted = False
    with NodeGraph(out / "graph") as graph:
        try:
            timing = start_robot(graph, rtf=args.rtf, rate_hz=CAMERA_HZ, seed=args.seed)
            nodes = {c.name: c for c in graph.children}
            probe = graph.probe
            from diagnostic_msgs.msg import DiagnosticArray
            from geometry_msgs.msg import Vector3Stamped
            from sensor_msgs.msg import Image, JointState

            from bhr_driver.node_utils import IMAGE_QOS

            counters = {"joint_states": Counter(), "camera/image_raw": Counter()}
            probe.node.create_subscription(JointState, "/joint_states", counters["joint_states"], 10, raw=True)
            probe.node.create_subscription(Image, "/" + IMAGE_TOPIC, counters["camera/image_raw"], IMAGE_QOS, raw=True)
            diagnostics = DriverDiagnostics()
            probe.node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics, 10)
            probe.wait_for_message("/joint_states", JointState, timeout=120)
            set_faults(graph, faults)
            nodes["egomotion"] = graph.start("egomotion", timing)
            nodes["marker_tracker"] = graph.start("marker_tracker", timing)
            params = {"output": str(bag), "topics": topics, "split_duration_s": args.split_s, **timing}
            if args.images:
                params["compression"] = IMAGE_COMPRESSION
            nodes["recorder"] = recorder = graph.start("recorder", params)
            listening = ["joint_states", "diagnostics"] + ([IMAGE_TOPIC] if args.images else [])
            wait_for_subscriptions(graph, recorder, "recorder", listening, 120)
            # Egomotion publishes once it has tracked a frame: the perception chain is up.
            probe.wait_for_message("/egomotion/rotation", Vector3Stamped, timeout=120)
            babbler = start_babbler(graph, timing, args.seed, args.trials)
            babbler_runs = 1
            print("graph up; soaking", flush=True)
            for c in counters.values():
                c.take()
            cpu = CpuMeter([nodes[name].pid for name in PERSISTENT])
            start = last = time.monotonic()
            while True:
                now = time.monotonic()
                next_sample = last + args.sample_s
                end = start + duration
                # Wake at least every second: a finished babbler is replaced at once, a dead node seen at once.
                time.sleep(max(0.0, min(next_sample, end, now + 1.0) - now))
                now = time.monotonic()
                if not babbler.alive():
                    code = babbler.stop()
                    if code != 0:
                        babbler_failures += 1
                        print(f"  babbler run {babbler_runs} exited {code}: {babbler.stderr()[-500:]}", flush=True)
                    babbler = start_babbler(graph, timing, args.seed + babbler_runs, args.trials)
                    babbler_runs += 1
                for name in PERSISTENT:
                    if not nodes[name].alive():
                        tail = nodes[name].stderr()[-3000:]
                        raise GraphError(f"{name} exited with {nodes[name].popen.returncode}:\n{tail}")
                if now < next_sample and now < end:
                    continue
                window = now - last
                row = {"t_s": round(now - start, 1), "window_s": round(window, 2)}
                for topic, counter in counters.items():
                    row[f"{topic}_hz"] = round(counter.take() / window, 2)
                row["driver_cycles_hz"] = diagnostics.rate_hz
                faulty = diagnostics.faulty_pct()
                row["faulty_reads_pct"] = None if faulty is None else round(faulty, 3)
                for name in PERSISTENT:
                    row[f"{name}_rss_mb"] = rss_mb(nodes[name].pid)
                    row[f"{name}_cpu_pct"] = cpu.process_pct(nodes[name].pid, window)
                row["babbler_rss_mb"] = rss_mb(babbler.pid)
                row["babbler_runs"] = babbler_runs
                row["machine_busy_pct"], row["machine_steal_pct"] = cpu.machine_pct()
                samples.append(row)
                rss = " ".join(f"{n}={row[f'{n}_rss_mb']:.0f}" for n in PERSISTENT if row[f"{n}_rss_mb"] is not None)
                print(
                    f"  t={row['t_s']:7.1f} s  joint_states {row['joint_states_hz']:6.2f} Hz  "
                    f"(driver says {row['driver_cycles_hz']}/s)  image {row['camera/image_raw_hz']:5.2f} Hz  "
                    f"faulty reads {row['faulty_reads_pct']} %  RSS MB: {rss}  babbler runs {babbler_runs}  "
                    f"machine busy {row['machine_busy_pct']} % (steal {row['machine_steal_pct']} %)",
                    flush=True,
                )
                last = now
                if now >= end:
                    break
        except KeyboardInterrupt:
            interrupted = True
            print("interrupted: stopping the graph and reporting what was sampled", flush=True)
        finally:
            # The babbler first (its last commands), then the recorder by SIGINT so it finalises the bag.
            for child in graph.children:
                if child.name.startswith("babbler") and child.returncode is None:
                    child.stop()
            recorder_proc = next((c for c in graph.children if c.name == "recorder"), None)
            if recorder_proc is not None:
                recorder_proc.stop(timeout=120)
                recorder_log = recorder_proc.stderr()
    return report(
        args, out, bag, bag_root, samples, recorder_log, nominal, warmup, babbler_runs, babbler_failures, interrupted
    )


def report(args, out, bag, bag_root, samples, recorder_log, nominal, warmup, runs, failures, interrupted) -> int:
    print()
    summary: dict = {
        "minutes": args.minutes,
        "rtf": args.rtf,
        "faults": fault_rates(args.fault_pct),
        "interrupted": interrupted,
    }
    summary["babbler"] = {"runs": runs, "failed": failures}
    # Rates
    rates = {}
    for topic, hz in nominal.items():
        values = [s[f"{topic}_hz"] for s in samples]
        worst = max(values, key=lambda v: abs(v - hz)) if values else None
        rates[topic] = {
            "nominal_hz": hz,
            **spread(values),
            "worst_pct_of_nominal": 100 * worst / hz if worst is not None else None,
            "pass": bool(values) and all(within_tolerance(v, hz) for v in values),
        }
    summary["rates"] = rates
    cycles = [s["driver_cycles_hz"] for s in samples if s["driver_cycles_hz"] is not None]
    faulty = samples[-1]["faulty_reads_pct"] if samples else None
    summary["driver"] = {"cycles_hz": spread(cycles), "faulty_reads_pct": faulty}
    print(f"rates over {len(samples)} windows of {args.sample_s:g} s (target: every window within 5 % of nominal):")
    for topic, r in rates.items():
        if r["min"] is None:
            print(f"  {topic:<17} no windows  MISS")
            continue
        print(
            f"  {topic:<17} nominal {r['nominal_hz']:5.1f} Hz  min {r['min']:6.2f}  median {r['median']:6.2f}  "
            f"max {r['max']:6.2f}  worst window {r['worst_pct_of_nominal']:5.1f} %  {verdict(r['pass'])}"
        )
    if cycles:
        c = summary["driver"]["cycles_hz"]
        print(
            f"  the driver's own cycle rate (diagnostics): min {c['min']:.2f}  median {c['median']:.2f}  "
            f"max {c['max']:.2f}"
        )
    print(
        f"  reads that failed (no reply or corrupt), whole run: {faulty} % "
        f"(injected: {args.fault_pct:g} % of status packets)"
    )
    # Memory
    memory = {}
    after = [s for s in samples if s["t_s"] >= warmup]
    for name in PERSISTENT:
        key = f"{name}_rss_mb"
        if not after or after[0][key] is None or samples[-1][key] is None:
            memory[name] = {"growth_mb": None, "pass": False}
            continue
        growth = samples[-1][key] - after[0][key]
        limit = MEMORY_TARGET_MB
        memory[name] = {
            "after_warmup_mb": after[0][key],
            "end_mb": samples[-1][key],
            "max_mb": max(s[key] for s in samples if s[key] is not None),
            "growth_mb": growth,
            "limit_mb": limit,
            "pass": growth < limit,
        }
    babbler_rss = [s["babbler_rss_mb"] for s in samples if s["babbler_rss_mb"] is not None]
    summary["memory"] = memory
    summary["babbler"]["max_rss_mb"] = max(babbler_rss) if babbler_rss else None
    short = f"; this run is {args.minutes:g} min, so it only checks the script" if args.minutes < 30 else ""
    print(
        f"memory growth, RSS at the end minus RSS after {warmup:.0f} s (target: < 20 MB per node over 30 min{short}):"
    )
    for name, m in memory.items():
        if m["growth_mb"] is None:
            print(f"  {name:<17} not sampled after the warm-up  MISS")
            continue
        print(
            f"  {name:<17} {m['after_warmup_mb']:7.1f} -> {m['end_mb']:7.1f} MB  growth {m['growth_mb']:+6.1f} MB  "
            f"max {m['max_mb']:7.1f} MB  {verdict(m['pass'])}"
        )
    print(
        f"  babbler: {runs} run(s), {failures} failed, max RSS {summary['babbler']['max_rss_mb'] or 0:.0f} MB "
        "(restarted per run; no growth figure)"
    )
    # CPU: a node whose use grows, and whether the machine was saturated in the windows that missed a rate
    fifth = max(1, len(samples) // 5)
    cpu_use = {}
    for name in PERSISTENT:
        key = f"{name}_cpu_pct"
        first = [s[key] for s in samples[:fifth] if s.get(key) is not None]
        end = [s[key] for s in samples[-fifth:] if s.get(key) is not None]
        cpu_use[name] = {
            "first_fifth_pct": statistics.median(first) if first else None,
            "last_fifth_pct": statistics.median(end) if end else None,
        }
    missed, kept = [], []
    for s in samples:
        (kept if all(within_tolerance(s[f"{t}_hz"], hz) for t, hz in nominal.items()) else missed).append(s)
    busy = {
        "missed_windows": len(missed),
        "busy_pct_missed": spread([s["machine_busy_pct"] for s in missed]),
        "busy_pct_others": spread([s["machine_busy_pct"] for s in kept]),
        "steal_pct": spread([s["machine_steal_pct"] for s in samples]),
    }
    summary["cpu"] = {"nodes": cpu_use, "machine": busy}
    print("CPU, % of one core, median of the first and the last fifth of the windows:")
    for name, c in cpu_use.items():
        if c["first_fifth_pct"] is not None and c["last_fifth_pct"] is not None:
            print(f"  {name:<17} {c['first_fifth_pct']:5.1f} -> {c['last_fifth_pct']:5.1f} %")
    for label, key in (("windows that missed a rate", "busy_pct_missed"), ("the other windows", "busy_pct_others")):
        b = busy[key]
        if b["median"] is not None:
            print(f"  machine busy in {label}: median {b['median']:.1f} %, max {b['max']:.1f} % of all cores")
    if busy["steal_pct"]["max"] is not None:
        print(
            f"  steal (time the host gave to others): median {busy['steal_pct']['median']:.1f} %, "
            f"max {busy['steal_pct']['max']:.1f} %"
        )
    # Drops and the bag
    logged = re.search(r"closed: (\d+) messages in (\d+) file\(s\), (\d+) dropped", recorder_log)
    bag_check = None
    if bag.exists():
        try:
            bag_check = check_bag(bag)
        except Exception as exc:  # a bag that does not open is a finding, not a crash of the benchmark
            bag_check = {"error": str(exc)}
    custom = (bag_check or {}).get("custom_data", {})
    drops = int(logged.group(3)) if logged else None
    stored = custom.get("bhr.recorder.dropped", "")
    summary["recorder"] = {
        "closed": bool(logged),
        "messages": int(logged.group(1)) if logged else None,
        "dropped_logged": drops,
        "dropped_custom_data": stored,
        "before_first_clock": custom.get("bhr.recorder.before_first_clock"),
        "pass": drops == 0 and not stored,
    }
    print("recorder (target: 0 drops):")
    if logged:
        print(f"  closed: {logged.group(1)} messages in {logged.group(2)} file(s), {drops} dropped (log)  ", end="")
        print(f"bhr.recorder.dropped: {stored or '(none)'}  {verdict(summary['recorder']['pass'])}")
    else:
        print(f"  no closing line in its log (did it finalise?)  MISS\n{recorder_log[-1500:]}")
    summary["bag"] = bag_check
    if bag_check is None:
        print("bag: none written  MISS")
    elif "error" in bag_check:
        print(f"bag: does not open: {bag_check['error']}  MISS")
    else:
        complete = all(f["complete"] for f in bag_check["files"])
        totals_ok = bag_check["totals"] == bag_check["metadata_counts"]
        bag_check["pass"] = complete and totals_ok and bool(bag_check["files"])
        size = sum(f["mb"] for f in bag_check["files"])
        print(f"bag: {len(bag_check['files'])} file(s), {size:.1f} MB (target: every file reads back complete):")
        for f in bag_check["files"]:
            extra = f"  {'; '.join(f['problems'])}" if f["problems"] else ""
            print(f"  {f['file']:<16} {f['mb']:8.1f} MB  {f['messages']:7d} messages  {verdict(f['complete'])}{extra}")
        counts = ", ".join(f"{t} {n}" for t, n in sorted(bag_check["totals"].items()))
        print(f"  read back: {counts}")
        print(f"  totals equal metadata.yaml's counts: {verdict(totals_ok)}")
    # Files
    with open(out / "samples.csv", "w", newline="") as f:
        if samples:
            writer = csv.DictWriter(f, fieldnames=list(samples[0]))
            writer.writeheader()
            writer.writerows(samples)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if args.keep:
        print(f"bag kept: {bag}")
    else:
        shutil.rmtree(bag_root, ignore_errors=True)
    print(f"samples: {out / 'samples.csv'}; summary: {out / 'summary.json'}; node logs: {out / 'graph'}")
    return 1 if interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
