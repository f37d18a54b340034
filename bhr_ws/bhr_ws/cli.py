"""The ``bhr`` command: the user's entry point to the robot and the study.

Subcommands:

``bhr demo``
    Runs what this version of BHR can do end to end on the simulated robot, through the real node graph
    (``ax12_sim`` serving a pty + ``dynamixel_driver``, each its own process on loopback DDS), and writes
    a run folder. The learning stages join this pipeline as their packages land.
``bhr ping``
    Scans a servo bus (real or simulated) and prints every servo that answers, ROS-free: the first
    thing to run when a real robot is plugged in.
``bhr bag info|play|recover``
    Inspects, replays and repairs the rosbag2 MCAP bags the recorder writes (bhr_learning.bag_cli).
``bhr dtw FILE...``
    Prints the DTW matrix between the hand trajectories of BVH files (bhr_imitation.cli).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np

from bhr_imitation.cli import add_dtw_parser
from bhr_learning.bag_cli import add_bag_parser

REPO_ROOT = Path(__file__).resolve().parents[2]


def _run_folder(out: str | None) -> Path:
    folder = Path(out) if out else REPO_ROOT / "bhr_ws" / "runs" / datetime.now().strftime("%Y%m%d-%H%M%S")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _say(text: str) -> None:
    print(f"[bhr {time.strftime('%H:%M:%S')}] {text}", flush=True)


def cmd_demo(args: argparse.Namespace) -> int:
    """Bring the simulated robot up through the node graph and drive it through a posture sequence."""
    from sensor_msgs.msg import JointState

    from bhr_driver.robot_model import RobotDescription
    from bhr_ws.graph import GraphError, NodeGraph

    run = _run_folder(args.out)
    robot = RobotDescription.load()
    duration = 3.0 if args.quick else 8.0
    _say(f"run folder {run}")
    started = time.monotonic()
    with NodeGraph(run / "processes") as graph:
        try:
            if args.robot == "sim":
                _say(f"starting ax12_sim (simulated AX-12A chain on a pty) in ROS domain {graph.domain_id}")
                port_file = run / "processes" / "ax12_sim.port"
                sim = graph.start("ax12_sim", {"port_file": str(port_file), "seed": args.seed})
                _wait_for_file(port_file, sim, 20.0)
                port = port_file.read_text().strip()
            else:
                port = args.port
            _say(f"starting dynamixel_driver on {port}")
            graph.start("dynamixel_driver", {"port": port, "rate_hz": 50.0})
            states = graph.probe.subscribe("joint_states", JointState)
            states.wait(1, timeout=30.0)
            _say("joint_states flowing; driving both arms through a smooth posture sequence")
            pub = graph.probe.publisher("joint_commands", JointState)
            names = robot.joint_names
            states.clear()
            t0 = time.monotonic()
            sent: list[tuple[float, list[float]]] = []
            while (t := time.monotonic() - t0) < duration:
                # Each joint follows its own slow sinusoid at 40 % of its range: smooth, inside limits.
                targets = []
                for k, joint in enumerate(robot.joints):
                    centre = 0.5 * (joint.min + joint.max)
                    amplitude = 0.4 * (joint.max - joint.min) / 2
                    targets.append(centre + amplitude * math.sin(2 * math.pi * 0.25 * t + k))
                pub.publish(JointState(name=names, position=targets))
                sent.append((time.monotonic(), targets))
                time.sleep(0.02)
            graph.check_alive()
        except GraphError as exc:
            _say(f"FAILED: {exc}")
            return 1
    received = states.messages
    elapsed = states.receive_times[-1] - states.receive_times[0] if len(received) > 1 else 0.0
    rate = (len(received) - 1) / elapsed if elapsed > 0 else 0.0
    # The servos follow with a lag (speed limit + first-order response): report the error at the lag
    # that fits best, and the lag itself.
    lag, errors = min(
        (
            (lag, _tracking_errors(sent, received, states.receive_times, names, lag))
            for lag in np.arange(0.0, 0.4, 0.01)
        ),
        key=lambda item: np.median(item[1]) if item[1] else np.inf,
    )
    summary = {
        "robot": args.robot,
        "seed": args.seed,
        "duration_s": duration,
        "joint_states_received": len(received),
        "joint_states_rate_hz": round(rate, 1),
        "tracking_lag_s": round(float(lag), 2),
        "median_tracking_error_rad": round(float(np.median(errors)), 4) if errors else None,
        "wall_time_s": round(time.monotonic() - started, 1),
        "stages_run": [],
        "note": "bhr demo does not run the learning stages yet; README 'Running the learning stages by hand'",
    }
    (run / "bringup.json").write_text(json.dumps(summary, indent=2) + "\n")
    _say(
        f"joint_states at {summary['joint_states_rate_hz']} Hz; median tracking error "
        f"{summary['median_tracking_error_rad']} rad at a lag of {summary['tracking_lag_s']} s"
    )
    _say("only the robot bring-up ran: the demo does not chain the learning stages yet (README: by hand)")
    _say(f"done in {summary['wall_time_s']} s; summary in {run / 'bringup.json'}")
    return 0


def _wait_for_file(path: Path, child, timeout: float) -> None:
    from bhr_ws.graph import GraphError

    deadline = time.monotonic() + timeout
    while not (path.exists() and path.read_text().strip()):
        if not child.alive():
            raise GraphError(f"{child.name} exited early:\n{child.stderr()[-2000:]}")
        if time.monotonic() > deadline:
            raise GraphError(f"{child.name} did not write {path} within {timeout} s")
        time.sleep(0.05)


def _tracking_errors(sent, received, receive_times, names, lag_s: float) -> list[float]:
    """|observed - commanded| for each received state against the command sent ``lag_s`` earlier."""
    errors: list[float] = []
    k = 0
    for msg, t in zip(received, receive_times, strict=True):
        while k + 1 < len(sent) and sent[k + 1][0] <= t - lag_s:
            k += 1
        if not sent or sent[k][0] > t - lag_s:
            continue
        command = dict(zip(names, sent[k][1], strict=True))
        errors += [abs(p - command[n]) for n, p in zip(msg.name, msg.position, strict=True) if n in command]
    return errors


def cmd_ping(args: argparse.Namespace) -> int:
    """Scan the bus and print the servos that answer."""
    from bhr_driver import ax12
    from bhr_driver.bus import BusError, ServoBus
    from bhr_driver.transport import SerialTransport, TransportError

    url = args.port
    if url == "sim":
        from bhr_driver import sim
        from bhr_driver.sim.chain import SimChain, load_sim_config

        sim.register_chain("bhr-ping", SimChain(load_sim_config(None)))
        url = "bhrsim://bhr-ping"
    transport = SerialTransport(url, baud=args.baud, adapter_latency_s=args.latency)
    try:
        transport.open()
    except TransportError as exc:
        print(f"bhr ping: {exc}", file=sys.stderr)
        return 1
    bus = ServoBus(transport)
    ids = range(args.first, args.last + 1)
    found = 0
    print(f"scanning ids {args.first}..{args.last} on {args.port} at {args.baud} baud")
    for servo_id in ids:
        if bus.ping(servo_id) is None:
            continue
        found += 1
        try:
            table = bus.read(servo_id, 0, 50).params
        except BusError as exc:
            print(f"  id {servo_id:3d}: answers PING, READ failed ({exc})")
            continue
        position = ax12.u16_from(table, ax12.PRESENT_POSITION)
        print(
            f"  id {servo_id:3d}: model {ax12.u16_from(table, ax12.MODEL_NUMBER)}"
            f" firmware {table[ax12.FIRMWARE_VERSION]}"
            f" position {position} ({math.degrees(ax12.ticks_to_rad(position)):+.1f} deg)"
            f" angle limits {ax12.u16_from(table, ax12.CW_ANGLE_LIMIT)}..{ax12.u16_from(table, ax12.CCW_ANGLE_LIMIT)}"
            f" return delay {table[ax12.RETURN_DELAY_TIME] * 2} us"
            f" {table[ax12.PRESENT_VOLTAGE] / 10:.1f} V {table[ax12.PRESENT_TEMPERATURE]} C"
            f" torque {'on' if table[ax12.TORQUE_ENABLE] else 'off'}"
        )
    transport.close()
    print(f"{found} servo(s) found")
    return 0 if found else 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="bhr", description="BHR: a Bioloid humanoid that learns like an infant.")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="run the pipeline end to end on the simulated robot")
    demo.add_argument("--out", help="run folder (default bhr_ws/runs/<timestamp>)")
    demo.add_argument("--seed", type=int, default=0, help="seed of every stochastic part")
    demo.add_argument("--quick", action="store_true", help="a short run for smoke tests")
    demo.add_argument("--robot", choices=["sim", "real"], default="sim", help="simulated robot or hardware")
    demo.add_argument("--port", default="/dev/ttyUSB0", help="with --robot real: the servo bus port")
    demo.set_defaults(func=cmd_demo)

    ping = sub.add_parser("ping", help="scan a servo bus and list the servos that answer")
    ping.add_argument("--port", default="/dev/ttyUSB0", help="device, pyserial URL, or 'sim'")
    ping.add_argument("--baud", type=int, default=1_000_000)
    ping.add_argument("--first", type=int, default=0, help="first id to try")
    ping.add_argument("--last", type=int, default=253, help="last id to try")
    ping.add_argument("--latency", type=float, default=0.005, help="adapter latency allowance, s")
    ping.set_defaults(func=cmd_ping)

    add_bag_parser(sub)
    add_dtw_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        _say("interrupted; every child process was stopped")
        return 130


if __name__ == "__main__":
    sys.exit(main())
