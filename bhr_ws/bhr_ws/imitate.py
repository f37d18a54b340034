"""``bhr imitate FILE...``: stage 3 on the simulated (or real) robot, through the real node graph.

:func:`run_imitation` starts its own :class:`~bhr_ws.graph.NodeGraph`: the robot as the demo starts it
(:func:`bhr_ws.robot.start_robot`: ``ax12_sim`` on a pty + ``dynamixel_driver`` on sim time, or a real port),
``camera`` (``source:=sim scene:=sit``, or a device), ``marker_tracker``, optionally ``recorder`` into a bag, and the
``imitator``; relays the imitator's milestones (its ``~/progress``) with an ETA, waits with deadlines (failing
early when a child dies), stops every child on the way out (Ctrl-C included) and returns the parsed ``dtw.json``.
:func:`start_robot` and :func:`run_imitator` are its two halves, so a test can run two imitations on one graph.
``bhr`` (bhr_ws.cli) mounts :func:`add_imitate_parser`; ``bhr demo`` stage 3 calls :func:`run_imitation`.
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bhr_imitation.cli import format_matrix
from bhr_imitation.table3 import Table3File, Table3FileError
from bhr_ws.graph import GraphError, NodeGraph, NodeProcess, exit_description, interrupt_on_signals
from bhr_ws.progress import FINAL_LINES_S, ProgressRelay, Say, say
from bhr_ws.robot import IMAGE_COMPRESSION, IMAGE_TOPIC
from bhr_ws.robot import start_robot as start_driver_and_camera
from bhr_ws.run_folders import RUNS_DIR, latest_run
from bhr_ws.worlds import World

#: Camera frame rate (Hz of the node clock): two frames per 125 ms control step are plenty, and a 2-core
#: machine renders and tracks 10 Hz at twice real time (stage 2 measured the same).
CAMERA_RATE_HZ = 10.0
#: Wall seconds for the imitator to load and plan (torch import, PONNET) before its first line.
STARTUP_TIMEOUT_S = 180.0
_MILESTONE = re.compile(r"(motion \d+/\d+ .*|all motions done.*|rehearsal( \d+/\d+)?: .*|imitation finished.*)")
_PLAN = re.compile(r"(\d+) motions: .*?; ([\d.]+) s of commands")
_ETA = re.compile(r"ETA (\d+) s")


class ImitationRunError(GraphError):
    """The imitation did not complete (a child died, a deadline passed, the imitator failed); the message says why."""


def start_robot(
    graph: NodeGraph,
    *,
    robot: str = "sim",
    rtf: float = 2.0,
    port: str = "/dev/ttyUSB0",
    camera: str = "0",
    bag: Path | None = None,
    world: World | None = None,
    world_dir: Path | None = None,
    images_bag: Path | None = None,
) -> list[NodeProcess]:
    """Start the driver, camera, marker tracker (and recorder into ``bag``; another of the camera and the same
    topics into ``images_bag``, chunk-compressed) in ``graph`` (in ``world``, when given: see
    :func:`bhr_ws.robot.start_robot`)."""
    clock = start_driver_and_camera(
        graph,
        robot=robot,
        rtf=rtf,
        port=port,
        camera=camera,
        scene="sit",
        rate_hz=CAMERA_RATE_HZ,
        world=world,
        world_dir=world_dir,
    )
    children = list(graph.children)
    children.append(graph.start("marker_tracker", clock))
    topics = ["joint_states", "joint_commands", "markers", "imitation/motion"]
    if bag is not None:
        children.append(graph.start("recorder", {"output": str(bag), "topics": topics, **clock}))
    if images_bag is not None:
        if images_bag.exists():
            shutil.rmtree(images_bag)
        params = {
            "output": str(images_bag),
            "topics": [IMAGE_TOPIC, *topics],
            "compression": IMAGE_COMPRESSION,
            **clock,
        }
        children.append(graph.start("recorder", params, name="recorder_images", node_name="recorder_images"))
    return children


def run_imitator(
    graph: NodeGraph,
    run_dir: Path,
    bvh_files: Sequence[Path],
    *,
    out: Path,
    seed: int = 0,
    rtf: float = 2.0,
    say: Say = print,
    sim_time: bool = True,
    scale: str = "cm",
    name: str | None = None,
    params: dict[str, Any] | None = None,
) -> dict:
    """Run one ``imitator`` in a graph whose robot is up; returns the parsed ``dtw.json``.

    Raises
    ------
    ImitationRunError
        The imitator exited non-zero (its error line is in the message), a child died, or a deadline passed.
    """
    values = {
        "bvh_files": [str(f) for f in bvh_files] or [""],
        "run_dir": str(run_dir),
        "out": str(out),
        "seed": int(seed),
        "scale": scale,
        **({"use_sim_time": True} if sim_time else {}),
        **(params or {}),
    }
    # The imitator must not start before the driver, or it waits on its start timeout: it waits itself.
    node_name = name or "imitator"
    relay = ProgressRelay.follow(graph.probe, node_name, (), say)
    imitator = graph.start("imitator", values, name=name, node_name=node_name)
    others = [c for c in graph.children if c is not imitator and c.returncode is None]
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    speed = rtf if sim_time else 1.0

    def relay_milestones() -> None:
        nonlocal deadline
        for line in relay.new_lines():
            plan = plan_budget(line, speed)
            if plan is not None:
                motions, budget = plan
                deadline = time.monotonic() + 3.0 * budget + 60.0
                say(f"imitator: {motions} motions, about {budget:.0f} s")
            text = milestone_text(line, speed)
            if text is not None:
                say(f"imitator: {text}")

    while imitator.alive():
        relay_milestones()
        for child in others:
            if not child.alive():
                code = exit_description(child.popen.returncode)
                raise ImitationRunError(child.failure(f"exited with {code} during the imitation"))
        if time.monotonic() > deadline:
            imitator.stop()
            raise ImitationRunError(imitator.failure("did not finish in time (stopped)"))
        time.sleep(0.1)
    time.sleep(FINAL_LINES_S)
    relay_milestones()
    code = imitator.popen.wait()
    imitator.returncode = code
    if code != 0:
        raise ImitationRunError(imitator.failure())
    report_path = Path(out) / "dtw.json"
    try:
        return Table3File.read(report_path).to_dict()
    except Table3FileError as exc:
        raise ImitationRunError(f"the imitator exited 0 but {report_path} is unreadable ({exc})") from None


def plan_budget(line: str, speed: float) -> tuple[int, float] | None:
    """The motions and the wall seconds they should take, from the imitator's plan line (None for another line)."""
    plan = _PLAN.search(line)
    if plan is None:
        return None
    motions, seconds = int(plan.group(1)), float(plan.group(2))
    # Commands, an approach and settle per motion (generous), then the figures: all in node-clock s.
    return motions, (seconds + motions * 8.0) / speed


def milestone_text(line: str, speed: float) -> str | None:
    """An imitator milestone as ``bhr`` prints it (its ETA in wall seconds), or None for any other line."""
    milestone = _MILESTONE.search(line)
    if milestone is None:
        return None
    text = milestone.group(1)
    eta = _ETA.search(text)
    suffix = f" (about {int(eta.group(1)) / speed:.0f} s left)" if eta else ""
    return f"{_ETA.sub('', text).rstrip('; ')}{suffix}"


def run_imitation(
    run_dir: Path,
    bvh_files: list[Path],
    *,
    out: Path | None = None,
    seed: int = 0,
    rtf: float = 2.0,
    say: Say = print,
    robot: str = "sim",
    port: str = "/dev/ttyUSB0",
    camera: str = "0",
    bag: Path | None = None,
    graph_logs: Path | None = None,
    world: World | None = None,
    world_dir: Path | None = None,
    images_bag: Path | None = None,
    params: dict[str, Any] | None = None,
) -> dict:
    """Imitate BVH files (none: the four generated demonstrations) on the robot; returns the parsed dtw.json.

    Parameters
    ----------
    run_dir
        Run folder with the stage-2 outputs.
    bvh_files
        Demonstrations; an empty list lets the imitator generate push, pull, lift-left and lift-right.
    out
        Where the results go (default ``run_dir / "imitation"``).
    seed, rtf
        Seed of the generated demonstrations; real-time factor of the simulated robot.
    say
        Receives one line per milestone.
    robot, port, camera
        ``"sim"``, or ``"real"`` with the servo bus ``port`` and the camera device.
    bag
        Record joint_states, joint_commands, markers and imitation/motion into this bag folder.
    images_bag
        Record the camera too, with the same topics, into this bag folder (``bhr demo --record-images``).
    graph_logs
        Folder for the node processes' logs (default ``out / "processes"``).
    world, world_dir
        The simulated world and the folder its files go to (see :func:`bhr_ws.robot.start_robot`).
    params
        More imitator parameters (config/imitator.yaml), e.g. ``{"hidden_weight": 0.0}``.

    Raises
    ------
    ImitationRunError
        See :func:`run_imitator`.
    """
    out = Path(out) if out is not None else Path(run_dir) / "imitation"
    sim = robot == "sim"
    with NodeGraph(Path(graph_logs) if graph_logs else out / "processes") as graph:
        say(f"starting the robot ({'simulated, RTF ' + str(rtf) if sim else port}) in ROS domain {graph.domain_id}")
        start_robot(
            graph,
            robot=robot,
            rtf=rtf,
            port=port,
            camera=camera,
            bag=bag,
            world=world,
            world_dir=world_dir,
            images_bag=images_bag,
        )
        try:
            return run_imitator(
                graph, Path(run_dir), bvh_files, out=out, seed=seed, rtf=rtf, say=say, sim_time=sim, params=params
            )
        except GraphError as exc:
            raise ImitationRunError(str(exc)) from None


def demonstrations_problem(files: Sequence[Path]) -> str | None:
    """Why the BVH ``files`` cannot be imitated, read as the imitator reads them (its defaults), or None.

    Called before any node starts, so a malformed, truncated or handless file is one line naming it and its line,
    instead of an imitator that fails 30 s into its start-up.
    """
    if not files:
        return None
    from bhr_imitation.features import ImitationError
    from bhr_imitation.planning import read_demonstrations
    from bhr_imitation.runner import ImitatorParams

    defaults = ImitatorParams()
    try:
        read_demonstrations(files, scale=defaults.scale, period=defaults.period_s, view_tilt_deg=defaults.view_tilt_deg)
    except ImitationError as exc:
        return str(exc)
    return None


def newest_run() -> Path | None:
    """The newest run folder under ``bhr_ws/runs`` that holds ``ponnet_inverse.json`` (None when there is none)."""
    return latest_run("ponnet_inverse.json")


def add_imitate_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``imitate`` to a ``bhr`` argument parser; it sets ``func`` to :func:`cmd_imitate`."""
    parser = subparsers.add_parser(
        "imitate",
        help="imitate BVH files on the simulated robot and print the robot-vs-human DTW matrix",
        description="Run stage 3: retarget the BVH demonstrations into the robot's view, execute them on the "
        "simulated robot through the node graph, and print the DTW matrix (robot rows, human columns).",
    )
    parser.add_argument("files", nargs="*", metavar="FILE", help="BVH files (none: generate the four standard ones)")
    parser.add_argument("--run", metavar="DIR", help="run folder with stage 2's outputs (default: the newest)")
    parser.add_argument("--out", metavar="DIR", help="results folder (default RUN/imitation)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the generated demonstrations")
    parser.add_argument("--rtf", type=float, default=2.0, help="real-time factor of the simulated robot")
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="an imitator parameter of config/imitator.yaml (repeatable), e.g. --param hidden_weight=0",
    )
    parser.set_defaults(func=cmd_imitate)
    return parser


#: Imitator parameters ``bhr imitate`` sets itself (its own options), not through ``--param``.
OWN_PARAMETERS = ("bvh_files", "run_dir", "out", "seed")


def parse_params(items: Sequence[str]) -> dict[str, Any]:
    """``["hidden_weight=0", ...]`` -> imitator parameter values, checked as the node checks them at start-up
    (:func:`bhr_driver.params.updated`: type, range, choices).

    Raises
    ------
    ValueError
        Not NAME=VALUE, an unknown name or one ``bhr imitate`` sets itself, or a value the node would refuse
        (the message names it).
    """
    import dataclasses

    import yaml

    from bhr_driver.params import updated
    from bhr_imitation.features import ImitationError
    from bhr_imitation.runner import ImitatorParams

    known = [f.name for f in dataclasses.fields(ImitatorParams)]
    values: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"--param {item!r}: expected NAME=VALUE")
        if name in OWN_PARAMETERS:
            raise ValueError(f"--param {name}: set by bhr imitate's own options (FILE, --run, --out, --seed)")
        if name not in known:
            raise ValueError(f"--param {name}: not an imitator parameter (config/imitator.yaml has {', '.join(known)})")
        try:
            values[name] = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ValueError(f"--param {name}: cannot read the value {text!r} ({exc})") from None
    try:
        checked = updated(ImitatorParams(), values, at_startup=True)
    except (ValueError, ImitationError) as exc:  # the refusal, or the parameters' own check (scale)
        raise ValueError(f"--param: {exc}") from None
    return {name: getattr(checked, name) for name in values}


def cmd_imitate(args: argparse.Namespace) -> int:
    """Run ``bhr imitate``; returns the exit code."""
    run = Path(args.run) if args.run else newest_run()
    if run is None:
        print(
            f"bhr imitate: no run folder with stage 2's outputs under {RUNS_DIR}; run `bhr demo --stage 2` first",
            file=sys.stderr,
        )
        return 1
    if not args.rtf > 0:
        print(f"bhr imitate: --rtf must be positive, got {args.rtf}", file=sys.stderr)
        return 1
    from bhr_imitation.features import ImitationError
    from bhr_imitation.stage2_inputs import check_stage2_outputs

    try:
        check_stage2_outputs(run)
    except ImitationError as exc:
        print(f"bhr imitate: --run {exc}", file=sys.stderr)
        return 1
    try:
        params = parse_params(args.param)
    except ValueError as exc:
        print(f"bhr imitate: {exc}", file=sys.stderr)
        return 1
    files = [Path(f).resolve() for f in args.files]
    if (problem := demonstrations_problem(files)) is not None:
        print(f"bhr imitate: {problem}", file=sys.stderr)
        return 1
    try:
        report = run_imitation(
            run, files, out=Path(args.out) if args.out else None, seed=args.seed, rtf=args.rtf, say=say, params=params
        )
    except ImitationRunError as exc:
        print(f"bhr imitate: {exc}", file=sys.stderr)
        return 1
    scale = f"{report['scope']} {report.get('normalisation', 'zscore')} scale"
    human = report.get("human")
    if human is not None:
        print(f"Table 3, DTW (Euclidean local cost / path length K) of the robot (rows) vs the human mapped into its "
              f"view (columns), {scale}:")  # fmt: skip
        print(format_matrix(report["labels"], np.array(human["matrix"])))
        print(f"every diagonal the minimum of its row and column: {human['every_diagonal_is_minimum']}")
    print(f"Tracking table, the robot (rows) vs its own retargeted targets (columns), {scale}:")
    print(format_matrix(report["labels"], np.array(report["matrix"])))
    print(f"every diagonal the minimum of its row and column: {report['every_diagonal_is_minimum']}")
    study = STUDY_LINE.format(**{k.replace("-", "_"): v for k, v in report["study_table3"]["diagonal"].items()})
    print(study)
    print(f"results in {Path(report['files']['json']).parent}")
    return 0


STUDY_LINE = (
    "the study's Table 3: diagonal push {push} / pull {pull} / lift-left {lift_left} / lift-right {lift_right}, "
    "off-diagonal 3.28..9.12"
)


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``python -m bhr_ws.imitate FILE...``)."""
    parser = argparse.ArgumentParser(prog="bhr")
    add_imitate_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    interrupt_on_signals()
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("bhr imitate: interrupted (Ctrl-C, SIGINT or SIGTERM); every child process was stopped", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
