"""The ``bhr`` command: the user's entry point to the robot and the study.

``bhr demo``
    The whole study (stages 1-3) on the simulated robot through the real node graph, faster than real time,
    into a run folder with the bags, the learned files and ``report.html`` (bhr_ws.pipeline).
``bhr evaluate stage1``
    Stage 1 over many simulated worlds, through the node graph and offline, into a table and a figure
    (bhr_ws.evaluate).
``bhr imitate FILE...``
    Stage 3 alone: imitates BVH files on the simulated robot with a run's PONNET (bhr_ws.imitate).
``bhr ping``
    Scans a servo bus (real or simulated) and prints every servo that answers, ROS-free.
``bhr bag info|play|recover``
    Inspects, replays and repairs the recorder's bags (bhr_learning.bags.cli).
``bhr dtw FILE...``
    Prints the DTW matrix between the hand trajectories of BVH files (bhr_imitation.cli).

See docs/design.md, "The demo".
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from datetime import datetime
from pathlib import Path

from bhr_imitation.cli import add_dtw_parser
from bhr_learning.bags.cli import add_bag_parser
from bhr_learning.stage1.babbling import MAX_SESSIONS
from bhr_ws.graph import interrupt_on_signals
from bhr_ws.imitate import add_imitate_parser, demonstrations_problem
from bhr_ws.run_folders import RUNS_DIR, STAGES, latest_run, new_run_folder, run_folder_problem
from bhr_ws.worlds import WORLD_FILE, WorldError, load_world, parse_worlds

#: The fastest simulated time the demo accepts (sim seconds per wall second); beyond it a 2-core machine's
#: camera and driver fall far behind and the stages fail late (docs/findings.md, the demo).
MAX_RTF = 8.0


def _stage(text: str) -> int:
    try:
        stage = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 1, 2 or 3, got {text!r}") from None
    if stage not in (1, 2, 3):
        raise argparse.ArgumentTypeError(f"expected 1, 2 or 3, got {stage}")
    return stage


def _number_in(low: float, high: float, kind: type = float) -> Callable[[str], float]:
    """An argparse type: a ``kind`` number within [low, high] (NaN and infinities refused)."""

    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not low <= value <= high:
            shown = f"{low}-{high}" if kind is int else f"{low:g}-{high:g}"
            raise argparse.ArgumentTypeError(f"expected a value within {shown}, got {text}")
        return value

    return parse


def cmd_demo(args: argparse.Namespace) -> int:
    """Run the study (or one stage of it) through the node graph; see :mod:`bhr_ws.pipeline`."""
    # Imported here, not at the top: the pipeline brings the learners (torch), which `bhr ping` does not need.
    from bhr_ws import pipeline

    if args.out and (problem := run_folder_problem(args.out)) is not None:
        print(f"bhr demo: --out {problem}", file=sys.stderr)
        return 2
    bvh = [Path(f) for f in args.bvh]
    if (problem := demonstrations_problem(bvh)) is not None:
        print(f"bhr demo: --bvh {problem}", file=sys.stderr)
        return 2
    if args.stage is not None and args.stage > 1 and not args.out:
        # One stage on its own continues a run: the newest run folder that has the previous stage's outputs.
        need = {2: "body_schema.yaml", 3: "ponnet_inverse.json"}[args.stage]
        previous = latest_run(need)
        if previous is None:
            print(
                f"bhr demo --stage {args.stage}: no run under {RUNS_DIR} has {need}; run the previous "
                f"stage first or name a run folder with --out",
                file=sys.stderr,
            )
            return 2
        args.out = str(previous)
    world = None
    if args.world is not None and args.robot != "sim":
        print("bhr demo: --world is the simulated robot's physical truth; it cannot be used with --robot real",
              file=sys.stderr)  # fmt: skip
        return 2
    recorded = Path(args.out) / "world" / WORLD_FILE if args.out else None
    spec = args.world if args.world is not None else recorded if recorded and recorded.is_file() else None
    if spec is not None and args.robot == "sim":
        # A run continued without --world stays in the world its earlier stages ran in.
        try:
            world = load_world(spec)
        except WorldError as exc:
            print(f"bhr demo: --world {exc}", file=sys.stderr)
            return 2
    options = pipeline.DemoOptions(
        out=new_run_folder(args.out),
        seed=args.seed,
        quick=args.quick,
        robot=args.robot,
        port=args.port,
        camera=args.camera,
        bvh=bvh,
        stages=(args.stage,) if args.stage else STAGES,
        rtf=args.rtf,
        world=world,
        record_images=args.record_images,
    )
    return pipeline.run_demo(options, sys.argv[1:])


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Run stage 1 over many worlds; see :mod:`bhr_ws.evaluate`."""
    # Imported here, not at the top: the evaluation brings the learners (torch), which `bhr ping` does not need.
    from bhr_ws import evaluate
    from bhr_ws.evaluation_table import MODES, EvaluationError

    try:
        modes = MODES if args.mode == "both" else (args.mode,)
        options = evaluate.EvaluationOptions(
            out=Path(args.out) if args.out else RUNS_DIR / datetime.now().strftime("evaluate-%Y%m%d-%H%M%S"),
            modes=modes,
            worlds=tuple(parse_worlds(args.worlds)) if "graph" in modes else (),
            offline_worlds=tuple(parse_worlds(args.offline_worlds)) if "offline" in modes else (),
            seeds=tuple(evaluate.parse_seeds(args.seeds)),
            jobs=args.jobs,
            estimator=args.estimator,
            trials=args.trials,
            steps=args.steps,
            sessions=args.sessions,
            rtf=args.rtf,
        )
        return evaluate.evaluate_stage1(options)
    except (WorldError, EvaluationError) as exc:
        print(f"bhr evaluate stage1: {exc}", file=sys.stderr)
        return 2


def cmd_ping(args: argparse.Namespace) -> int:
    """Scan the bus and print the servos that answer."""
    from bhr_driver import ax12
    from bhr_driver.bus import BusError, ServoBus
    from bhr_driver.transport import SerialTransport, TransportError

    if args.first > args.last:
        print(f"bhr ping: --first {args.first} is after --last {args.last}", file=sys.stderr)
        return 2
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

    demo = sub.add_parser(
        "demo",
        help="run the whole study (stages 1-3) on the simulated robot, with a report",
        description="Run stages 1-3 through the node graph on the simulated robot (or the real one) and write a "
        "run folder with the bags, body_schema.yaml, limits.yaml, the PONNET files, dtw.csv and report.html.",
    )
    demo.add_argument("--out", help="run folder (default bhr_ws/runs/<timestamp>)")
    demo.add_argument("--seed", type=int, default=0, help="seed of every stochastic part")
    demo.add_argument("--quick", action="store_true", help="a short run for smoke tests (about 3 minutes)")
    demo.add_argument("--stage", type=_stage, help="run only this stage, from the previous stage's outputs in --out")
    demo.add_argument("--bvh", nargs="+", default=[], metavar="FILE", help="stage 3: your demonstrations (BVH)")
    demo.add_argument("--robot", choices=["sim", "real"], default="sim", help="simulated robot or hardware")
    demo.add_argument("--port", default="/dev/ttyUSB0", help="with --robot real: the servo bus port")
    demo.add_argument("--camera", default="0", help="with --robot real: camera device index or path")
    demo.add_argument(
        "--rtf",
        type=_number_in(0.05, MAX_RTF),
        default=2.0,
        help=f"simulated robot: sim seconds per wall second (0.05-{MAX_RTF:g}; 2 keeps up on 2 cores)",
    )
    demo.add_argument(
        "--world",
        metavar="FILE|random:N",
        help="simulated robot: the world (an overlay on config/sim_robot.yaml, see config/worlds/example.yaml) or "
        "random world N; default the packaged world, or the one the run folder's earlier stages ran in",
    )
    demo.add_argument(
        "--record-images",
        action="store_true",
        help="also record camera/image_raw (lz4-compressed, about 420 MB per minute at 10 frames/s) into "
        "bags/<stage bag>_images beside each stage's bag, to look at in Foxglove (docs/foxglove_layout.json)",
    )
    demo.set_defaults(func=cmd_demo)

    add_evaluate_parser(sub)

    ping = sub.add_parser("ping", help="scan a servo bus and list the servos that answer")
    ping.add_argument("--port", default="/dev/ttyUSB0", help="device, pyserial URL, or 'sim'")
    ping.add_argument("--baud", type=_number_in(9600, 3_000_000, int), default=1_000_000, help="9600-3000000")
    ping.add_argument("--first", type=_number_in(0, 253, int), default=0, help="first id to try (0-253)")
    ping.add_argument("--last", type=_number_in(0, 253, int), default=253, help="last id to try (0-253)")
    ping.add_argument("--latency", type=_number_in(0.0, 1.0), default=0.005, help="adapter latency allowance, s (0-1)")
    ping.set_defaults(func=cmd_ping)

    add_bag_parser(sub)
    add_dtw_parser(sub)
    add_imitate_parser(sub)
    return parser


def add_evaluate_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``evaluate stage1`` to a ``bhr`` argument parser; it sets ``func`` to :func:`cmd_evaluate`."""
    evaluate = sub.add_parser("evaluate", help="measure a stage over many simulated worlds (a table and a figure)")
    stages = evaluate.add_subparsers(dest="stage_to_evaluate", required=True)
    stage1 = stages.add_parser(
        "stage1",
        help="stage 1 (the body schema) over many worlds",
        description="Run stage 1 on many simulated worlds, through the node graph (one `bhr demo --quick --stage 1` "
        "per world and seed, each in its own ROS domain) and offline (the offline harness), and write OUT/evaluate.csv "
        "(appended as runs finish; a rerun with the same --out skips finished rows), summary.json and evaluate.png.",
    )
    stage1.add_argument("--out", metavar="DIR", help="results folder (default bhr_ws/runs/evaluate-<timestamp>)")
    stage1.add_argument("--mode", choices=["graph", "offline", "both"], default="both", help="default both")
    stage1.add_argument(
        "--worlds", default="random:0-39", metavar="SPECS", help="graph mode: world specs, e.g. random:0-39,FILE"
    )
    stage1.add_argument("--offline-worlds", default="random:0-399", metavar="SPECS", help="offline mode: world specs")
    stage1.add_argument("--seeds", default="1", help="a count N (seeds 0..N-1), a range A-B or a list A,B (default 1)")
    stage1.add_argument("--jobs", type=int, default=2, help="runs at a time (default 2)")
    stage1.add_argument(
        "--estimator",
        choices=["truth", "ransac", "homography"],
        default="truth",
        help="offline: egomotion (default truth: fast; ransac, homography: the tracker on rendered frames)",
    )
    stage1.add_argument(
        "--trials", type=int, default=16, help="offline: babbling trials a session (default 16, as --quick)"
    )
    stage1.add_argument(
        "--sessions",
        type=int,
        default=MAX_SESSIONS,
        help=f"offline: most sessions, babbled while undecided (default {MAX_SESSIONS}, as the demo)",
    )
    stage1.add_argument("--steps", type=int, default=40, help="offline: steps per trial (default 40)")
    stage1.add_argument(
        "--rtf", type=_number_in(0.05, MAX_RTF), default=2.0, help="graph: sim seconds per wall second (default 2)"
    )
    stage1.set_defaults(func=cmd_evaluate)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    interrupt_on_signals()
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("bhr: interrupted (Ctrl-C, SIGINT or SIGTERM); every child process was stopped", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
