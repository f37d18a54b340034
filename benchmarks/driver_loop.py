"""Benchmark: full 6-servo bus cycles per second against ax12_sim over a real pty.

Prints, for the driver's own cycle (one SYNC_WRITE of 6 goals + one READ(36, 6) per servo):
- cycles/s achieved over the pty and the fraction of reads that succeeded,
- bytes on the wire per cycle and the rate the same traffic would reach on a 1 Mbps bus with return
  delay 0 (the wire limit), and the ratio of the two;
- the CPU used by the ``dynamixel_driver`` node at its default 50 Hz, as % of one core.

Aims (issue of the driver): >= 200 cycles/s at 100 % success over the pty; < 10 % of one core at 50 Hz.
Run: ``.venv/bin/python benchmarks/driver_loop.py [--seconds 5]``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from sensor_msgs.msg import JointState

from bhr_driver import ax12, protocol
from bhr_driver.bus import BusError, ServoBus
from bhr_driver.robot_model import RobotDescription
from bhr_driver.transport import SerialTransport
from bhr_ws.graph import NodeGraph

BAUD = 1_000_000


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = int(fields[11]) + int(fields[12])
    return ticks / os.sysconf("SC_CLK_TCK")


def wait_port_file(path: Path, child, timeout: float = 20.0) -> str:
    deadline = time.monotonic() + timeout
    while not (path.exists() and path.read_text().strip()):
        if not child.alive() or time.monotonic() > deadline:
            raise SystemExit(f"ax12_sim did not come up:\n{child.stderr()}")
        time.sleep(0.05)
    return path.read_text().strip()


def bus_cycles(port: str, ids: list[int], seconds: float) -> dict[str, float]:
    transport = SerialTransport(port, baud=BAUD)
    transport.open()
    bus = ServoBus(transport)
    for servo_id in ids:
        bus.write(servo_id, ax12.RETURN_DELAY_TIME, bytes([0]))
        bus.set_return_delay_known(servo_id, 0.0)
    goals = {i: ax12.goal_bytes(512, 0) for i in ids}
    reads = ok = cycles = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        bus.sync_write(ax12.GOAL_POSITION, goals)
        for servo_id in ids:
            reads += 1
            try:
                ax12.decode_state(bus.read(servo_id, ax12.PRESENT_POSITION, 6).params)
                ok += 1
            except (BusError, ValueError):
                pass
        cycles += 1
    elapsed = time.perf_counter() - start
    transport.close()
    sync = protocol.sync_write(ax12.GOAL_POSITION, 4, goals)
    read = protocol.read(ids[0], ax12.PRESENT_POSITION, 6)
    bytes_per_cycle = len(sync) + len(ids) * (len(read) + protocol.status_length(6))
    wire_rate = BAUD / (10 * bytes_per_cycle)
    return {
        "cycles_per_s": cycles / elapsed,
        "success": ok / reads,
        "bytes_per_cycle": bytes_per_cycle,
        "wire_limit_cycles_per_s": wire_rate,
    }


def driver_cpu(graph: NodeGraph, port: str, seconds: float) -> tuple[float, float]:
    driver = graph.start("dynamixel_driver", {"port": port, "rate_hz": 50.0})
    states = graph.probe.subscribe("joint_states", JointState)
    states.wait(10, timeout=30.0)
    states.clear()
    c0, t0 = cpu_seconds(driver.pid), time.monotonic()
    time.sleep(seconds)
    c1, t1 = cpu_seconds(driver.pid), time.monotonic()
    rate = len(states.messages) / (t1 - t0)
    driver.stop()
    return 100.0 * (c1 - c0) / (t1 - t0), rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="duration of each measurement")
    args = parser.parse_args()
    ids = [j.servo_id for j in RobotDescription.load().joints]
    with tempfile.TemporaryDirectory() as tmp, NodeGraph(Path(tmp)) as graph:
        port_file = Path(tmp) / "ax12_sim.port"
        sim = graph.start("ax12_sim", {"port_file": str(port_file)})
        port = wait_port_file(port_file, sim)
        result = bus_cycles(port, ids, args.seconds)
        cpu, rate = driver_cpu(graph, port, args.seconds)
    ratio = result["cycles_per_s"] / result["wire_limit_cycles_per_s"]
    print(f"bus cycle over the pty:   {result['cycles_per_s']:8.1f} cycles/s  ({result['success']:.2%} reads ok)")
    print(f"bytes per cycle:          {result['bytes_per_cycle']:8d}  (1 SYNC_WRITE + {len(ids)} READ + replies)")
    print(f"1 Mbps wire limit:        {result['wire_limit_cycles_per_s']:8.1f} cycles/s  (return delay 0)")
    print(f"ratio pty / wire limit:   {ratio:8.2f}")
    print(f"dynamixel_driver @ 50 Hz: {cpu:8.1f} % of one core  ({rate:.1f} joint_states/s)")
    loop_met = result["cycles_per_s"] >= 200 and result["success"] == 1
    print(f"aim >= 200 cycles/s at 100 % success: {'met' if loop_met else 'NOT met'}")
    print(f"aim < 10 % of one core at 50 Hz:      {'met' if cpu < 10 else 'NOT met'}")


if __name__ == "__main__":
    main()
