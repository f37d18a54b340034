"""``bhr demo``: the whole study, stage by stage, through the real node graph, into one run folder.

Each stage starts its own graph of node processes (:mod:`bhr_ws.graph`), on the simulated robot under sim time
(``dynamixel_driver port:=sim publish_clock:=true``, every other node ``use_sim_time``) or on hardware in
real time, and stops it before the next:

- stage 1: driver + ``camera scene:=crawl`` + ``egomotion`` + ``recorder`` + ``babbler`` (independent design; a
  full run adds a study-design session) -> ``learner`` ``~/train`` -> ``body_schema.yaml``; the Figure-34 sweep
  -> ``stage1_sweep/``;
- stage 2: driver + ``camera scene:=sit`` + ``marker_tracker`` + ``recorder`` + ``explorer`` -> ``limits.yaml``;
  ``learner`` stage 2 -> PONNET files; held-out targets (:mod:`bhr_ws.world_check`) -> ``stage2_check.json``;
- stage 3: :func:`bhr_ws.imitate.run_imitation` -> ``dtw.csv``, ``dtw.json``, Figures 35-37.

On the simulated robot the run can be any world (``--world``, :mod:`bhr_ws.worlds`): its files go into the run
folder's ``world/``, the simulator and the camera use them, and stage 1 is scored against the world's arms.
With ``--record-images`` each stage also records the camera into ``bags/<stage bag>_images``
(:class:`StageRecording`). ``run.json`` records the world and each stage's status, wall time and headline figures
as it ends; the report (:mod:`bhr_ws.report`) is written at the end whatever happened. Ctrl-C or SIGTERM stops
every child by PID. See docs/design.md, "The demo".
"""

from __future__ import annotations

import shutil
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from std_srvs.srv import Trigger

from bhr_driver.robot_model import RobotDescription
from bhr_learning.bags import BagError, recover_bag
from bhr_learning.bags.recording import CLOCK_RUNNING
from bhr_learning.learner import TrainingOptions, load_babbling_rows
from bhr_learning.stage1 import read_body_schema, run_sweep
from bhr_learning.stage1.babbling import MAX_SESSIONS, BabblingData, session_seed
from bhr_learning.stage2 import read_stage2_summary
from bhr_ws.graph import GraphError, NodeGraph, NodeProcess, exit_description
from bhr_ws.imitate import run_imitation
from bhr_ws.progress import ProgressRelay, Say, say, wait_exit, wait_for_subscriptions
from bhr_ws.report import write_report
from bhr_ws.robot import IMAGE_COMPRESSION, IMAGE_TOPIC, start_robot
from bhr_ws.run_folders import RUN_FILE, STAGES, RunRecord
from bhr_ws.world_check import CHECK_FILE, check_inverse
from bhr_ws.worlds import World, load_world

STAGE_NAMES = {1: "limb affordance by motor babbling", 2: "self-exploration and PONNET", 3: "imitation and DTW"}
#: What a person does to the real robot before each stage (the simulated world switches scenes by itself).
REAL_ROBOT_SETUP = {
    1: "put the robot on all fours (crawling position), head camera facing the floor ahead",
    2: "sit the robot up, a red marker on its right hand and a green one on its left, arms free to move",
    3: "keep the robot sitting with its markers, as in stage 2",
}
#: The milestone lines of each node that the demo prints (matched on its ``~/progress`` lines).
BABBLER_MILESTONES = (r"trial \d+/\d+", r"babbling done")
EXPLORER_MILESTONES = (r"pose \d+/\d+", r"stop", r"exploration finished")
LEARNER_MILESTONES = (r"^stage \d: ", r"learning: \d+/\d+ \(\d+0 %\)", r"epoch \d+00,")
#: ``--record-images``: the camera goes into a bag of its own beside each stage's bag (``bags/<name>_images``),
#: chunk-compressed (:data:`bhr_ws.robot.IMAGE_COMPRESSION`), with the stage's topics again so that it alone shows a
#: run in Foxglove (docs/foxglove_layout.json). The stage's own bag stays as without the flag: the learner reads no
#: images. Sizes: README, "Recording the camera" (benchmarks/image_bag_size.py).
IMAGE_BAG_SUFFIX = "_images"


class DemoError(RuntimeError):
    """A stage cannot run or failed (the message says which part and why)."""


@dataclass(frozen=True)
class Plan:
    """How much of each stage a run does (``QUICK`` for smoke tests, ``FULL`` for the study)."""

    trials: int
    steps: int
    study_session: bool
    sweep_restarts: int
    sweep_grids: tuple[tuple[int, int], ...]
    lvqs_example_epochs: int
    poses: int
    epochs: int
    check_targets: int
    #: Most independent babbling sessions: stage 1 babbles ``trials`` more while its body schema is undecided.
    babbling_sessions: int = MAX_SESSIONS


# Babbling 40 steps per trial (not the study's 100): with the independent design 10 x 40 steps find the arms in
# 9 of 10 live sessions (docs/findings.md, stage 1); the quick run babbles 16 x 40 (80 s of sim time) for a
# margin, the full run 20 x 40 per design. The full run's sweep trains 10 restarts per grid: the study's 50 took
# 227 s inside a fresh clone's demo (cold numba cache, two 800-row data sets), a 512 s demo; the study's size runs
# in benchmarks/stage1_sweep.py.
FULL = Plan(
    trials=20,
    steps=40,
    study_session=True,
    sweep_restarts=10,
    sweep_grids=((5, 5), (7, 7), (15, 15), (20, 20), (30, 30)),
    lvqs_example_epochs=2000,
    poses=30,
    epochs=1000,
    check_targets=20,
)
# Stage 2 is the same size in both: with 14 poses (235 frames seeing both hands) stage 3's push and pull targets
# lay a median 45 px from anywhere the robot had seen its hand and Table 3 failed; 30 poses (~590 frames) cover
# them within 5-7 px.
QUICK = Plan(
    trials=16,
    steps=40,
    study_session=False,
    sweep_restarts=3,
    sweep_grids=((5, 5), (7, 7)),
    lvqs_example_epochs=200,
    poses=30,
    epochs=1000,
    check_targets=10,
)


@dataclass
class DemoOptions:
    """The ``bhr demo`` command line."""

    out: Path
    seed: int = 0
    quick: bool = False
    robot: str = "sim"
    port: str = "/dev/ttyUSB0"
    camera: str = "0"
    bvh: list[Path] = field(default_factory=list)
    stages: tuple[int, ...] = STAGES
    rtf: float = 2.0
    #: The simulated world (None: the packaged one, config/sim_robot.yaml).
    world: World | None = None
    #: Also record camera/image_raw, into ``bags/<stage bag>_images`` (``--record-images``).
    record_images: bool = False

    @property
    def plan(self) -> Plan:
        return QUICK if self.quick else FULL

    @property
    def sim(self) -> bool:
        return self.robot == "sim"

    @property
    def world_dir(self) -> Path:
        """Where the run folder records the world's files."""
        return self.out / "world"


def _start_robot(graph: NodeGraph, options: DemoOptions, scene: str, rate_hz: float) -> dict[str, Any]:
    return start_robot(
        graph,
        robot=options.robot,
        rtf=options.rtf,
        port=options.port,
        camera=options.camera,
        scene=scene,
        rate_hz=rate_hz,
        seed=options.seed,
        world=options.world,
        world_dir=options.world_dir,
    )


def start_recorder(
    graph: NodeGraph,
    bag: Path,
    topics: list[str],
    timing: dict[str, Any],
    name: str,
    listening: list[str],
    compression: str = "",
) -> NodeProcess:
    """Start a ``recorder`` (ROS node ``name``) of ``topics`` into ``bag``; returns once it subscribes to
    ``listening`` (the streams already published: it subscribes to a topic once it sees its type) and, under sim
    time, once its clock runs: what it receives before its first /clock is only held, and is lost if the session
    ends before the clock comes (seen once with a 2 s session on a loaded machine)."""
    params = {"output": str(bag), "topics": topics, "compression": compression, **timing}
    recorder = graph.start("recorder", params, name=name, node_name=name)
    wait_for_subscriptions(graph, recorder, name, listening, 90)
    if timing.get("use_sim_time"):
        try:
            recorder.wait_for_output(CLOCK_RUNNING, 90, stream="stderr")
        except GraphError as exc:
            raise DemoError(f"recorder {name}: {exc}") from None
    return recorder


def image_bag(bag: Path) -> Path:
    """Where ``--record-images`` records the camera of the stage whose bag is ``bag``."""
    return bag.with_name(bag.name + IMAGE_BAG_SUFFIX)


def image_bag_topics(topics: list[str]) -> list[str]:
    """The topics of an images bag: the camera first, then the stage's own (so that the bag alone shows the run)."""
    return [IMAGE_TOPIC, *(t for t in topics if t != IMAGE_TOPIC)]


@dataclass
class StageRecording:
    """The recorders of one stage's session: its bag, and with ``--record-images`` the camera's bag beside it."""

    recorders: list[tuple[NodeProcess, Path]]

    @classmethod
    def start(
        cls,
        graph: NodeGraph,
        bag: Path,
        topics: list[str],
        timing: dict[str, Any],
        name: str,
        listening: list[str],
        record_images: bool,
    ) -> StageRecording:
        """Start the recorder(s); each returns once it subscribes to ``listening`` (images too, for the second)."""
        recorders = [(start_recorder(graph, bag, topics, timing, name, listening), bag)]
        if record_images:
            images = image_bag(bag)
            if images.exists():
                shutil.rmtree(images)  # a repeated stage records afresh, as its bag does
            recorder = start_recorder(
                graph,
                images,
                image_bag_topics(topics),
                timing,
                name + IMAGE_BAG_SUFFIX,
                image_bag_topics(listening),
                compression=IMAGE_COMPRESSION,
            )
            recorders.append((recorder, images))
        return cls(recorders)

    def stop(self, emit: Say) -> None:
        """Stop every recorder (each finalises its bag; see :func:`stop_recorder`), the stage's own bag last.

        An images bag that cannot be kept is a warning, not the stage's failure: the stage's own bag holds
        everything it learns from.
        """
        (main, bag), *images = self.recorders
        for recorder, images_bag in reversed(images):
            try:
                stop_recorder(recorder, images_bag, images_bag.name, emit)
            except DemoError as exc:
                emit(f"WARNING: the camera images of {bag.name} are lost: {exc}")
        stop_recorder(main, bag, bag.name, emit)


def stop_recorder(recorder: NodeProcess, bag: Path, what: str, emit: Say) -> None:
    """Stop a recorder (SIGINT: it finalises its bag); a recorder that fails at the end still leaves its bag.

    A non-zero exit (a crash while finalising) does not throw the session away: the bag is rebuilt from its
    intact chunks (as ``bhr bag recover`` does) and the demo goes on with a warning saying what was kept. Only
    a bag that cannot be recovered stops the stage.
    """
    code = recorder.stop(timeout=30)
    if code == 0:
        return
    how = exit_description(code)
    why = f"{recorder.last_error()} (its log: {recorder.stderr_path})"
    try:
        report = recover_bag(bag)
    except (BagError, OSError) as exc:
        raise DemoError(f"recorder of {what} ended with {how}; its bag cannot be recovered: {exc}; {why}") from None
    if report.messages == 0:
        raise DemoError(f"recorder of {what} ended with {how}; its bag {bag} holds no message; {why}")
    emit(
        f"WARNING: recorder of {what} ended with {how} instead of finalising its bag; rebuilt {bag} from its intact "
        f"chunks ({report.messages} messages kept; its log: {recorder.stderr_path})"
    )


def train_with_learner(graph: NodeGraph, stage: int, bag: Path, run: Path, seed: int, emit: Say, **params: Any) -> str:
    """Start the ``learner`` node, call ``~/train``, follow ``~/status`` to the end; returns its message."""
    node = graph.start("learner", {"bag": str(bag), "stage": stage, "out": str(run), "seed": seed, **params})
    probe = graph.probe
    relay = ProgressRelay.follow(probe, "learner", LEARNER_MILESTONES, emit, "  learner: ")
    # Resent when the first answer is lost (see Probe.call); the learner is this graph's own, so a resend that
    # finds "a job is already running" means the first request started it.
    started = probe.call(Trigger, "/learner/train", Trigger.Request(), timeout=60, resend_s=10.0)
    if not started.success and not started.message.startswith("a job is already running"):
        raise DemoError(f"learner did not start stage {stage}: {started.message}")
    last = ""
    while True:
        relay.poll()
        status = probe.call(Trigger, "/learner/status", Trigger.Request(), timeout=30, resend_s=5.0)
        if not status.message.startswith("running"):
            break
        if not node.alive():
            raise DemoError(node.failure(f"exited with {exit_description(node.popen.returncode)} during training"))
        last = status.message
        time.sleep(1.0)
    relay.poll()
    if not status.success:
        raise DemoError(f"learner stage {stage} failed: {status.message} (last: {last})")
    node.stop()
    return status.message


# -- stage 1 ------------------------------------------------------------------------------------------
def run_stage1(run: Path, options: DemoOptions, emit: Say) -> dict[str, Any]:
    plan = options.plan
    session_s = plan.trials * plan.steps * 0.125 + 3.0
    sessions = 1 + plan.study_session
    eta = sessions * session_s / (options.rtf if options.sim else 1.0)
    emit(
        f"stage 1: babbling {sessions} session(s) of {plan.trials} trials x {plan.steps} steps "
        f"(independent{', study' if plan.study_session else ''} design), about {eta:.0f} s, and up to "
        f"{plan.babbling_sessions - 1} more independent one(s) while the body schema is undecided"
    )
    bags: dict[str, Path] = {}
    with NodeGraph(run / "processes" / "stage1") as graph:
        emit(f"stage 1: ROS domain {graph.domain_id}, node logs in {graph.work_dir}")
        # 12 frames/s of sim time: a fixation sample within 50 ms of every 125 ms babbling step.
        timing = _start_robot(graph, options, "crawl", 12.0)
        graph.start("egomotion", timing)

        def babble(bag_name: str, design: str, seed: int, session: int = 1) -> Path:
            bag = run / "bags" / bag_name
            if bag.exists():
                shutil.rmtree(bag)  # a repeated --stage 1 into the same folder records afresh
            topics = ["joint_states", "egomotion/fixation", "egomotion/rotation", "babble/trial"]
            recorder = f"recorder_{bag_name}"
            recording = StageRecording.start(graph, bag, topics, timing, recorder, topics[:3], options.record_images)
            # Every session's fixation starts at the image centre, as the first one's does: a fixation carried
            # 100-200 px off it by the tracker's drift over earlier sessions moves differently with the same
            # torso motion (the in-plane rotation and scale of the view move it by its distance from the centre),
            # so sessions learned together would not share one view function (docs/design.md, "Stage 1").
            graph.probe.call(Trigger, "/egomotion/reset", Trigger.Request(), timeout=30, resend_s=5.0)
            babbling = {"design": design, "trials": plan.trials, "steps": plan.steps, "seed": seed}
            name = f"babbler_{design}" + (f"_{session}" if session > 1 else "")
            relay = ProgressRelay.follow(graph.probe, name, BABBLER_MILESTONES, emit, f"  babbler ({design}): ")
            babbler = graph.start("babbler", {**babbling, "wait_subscribers": 1, **timing}, name=name, node_name=name)
            wait_exit(graph, babbler, 120 + 3 * session_s, (relay,))
            recording.stop(emit)
            return bag

        for stale in sorted((run / "bags").glob("babbling_[0-9]*")):
            shutil.rmtree(stale)  # an earlier run's further sessions are not this run's
        independent = [babble("babbling", "independent", options.seed)]
        emit("stage 1: learning the body schema (learner ~/train)")
        message = train_with_learner(graph, 1, independent[0], run, options.seed, emit)
        learned = schema_against_truth(run, options)
        while not learned["decided"] and len(independent) < plan.babbling_sessions:
            emit(
                f"stage 1: undecided after {len(independent) * plan.trials} trials ({learned['undecided_why']}); "
                f"babbling {plan.trials} more trials"
            )
            session = len(independent) + 1
            independent.append(
                babble(f"babbling_{session}", "independent", session_seed(options.seed, session), session)
            )
            more = [str(bag) for bag in independent[1:]]
            message = train_with_learner(graph, 1, independent[0], run, options.seed, emit, more_bags=more)
            learned = schema_against_truth(run, options)
        bags["independent"] = independent[0]
        if plan.study_session:
            bags["study"] = babble("babbling_study", "study", options.seed)
    emit(f"stage 1: {message.removeprefix('succeeded: ')}")
    if not learned["decided"]:
        emit(
            "stage 1: the body schema is UNDECIDED, not learned: "
            f"{learned['undecided_why']}. Stage 3 falls back to the robot description's arms. To learn it, run "
            "stage 1 again with the robot put down in another crawl pose."
        )
    sweep = stage1_sweep(run, bags, options, emit)
    sessions_out = {"independent_sessions": len(independent), "trials": len(independent) * plan.trials}
    bag_paths = {k: str(v) for k, v in bags.items()} | {
        f"independent_{k + 1}": str(b) for k, b in enumerate(independent) if k
    }
    return {**learned, **sessions_out, "sweep": sweep, "bags": bag_paths}


def schema_against_truth(run: Path, options: DemoOptions) -> dict[str, Any]:
    """The learned limbs and, on the simulated robot, the simulated wiring they should equal."""
    schema = read_body_schema(run / "body_schema.yaml")
    found = None if schema.limbs is None else sorted(sorted(int(m) for m in limb) for limb in schema.limbs)
    out: dict[str, Any] = {"limbs": found, "readout": schema.readout, "decided": schema.decided}
    if schema.confidence is not None:
        out["confidence"] = schema.confidence
    if not schema.decided:
        out["undecided_why"] = schema.why
    truth = simulated_truth(options) if options.sim else None
    if truth is not None:
        out["truth_limbs"] = truth
        out["schema_matches_wiring"] = found == truth
    return out


def simulated_truth(options: DemoOptions) -> list[list[int]]:
    """The simulated world's arms (servo ids), each sorted, in sorted order."""
    world = options.world if options.world is not None else load_world("default")
    return sorted(sorted(limb) for limb in world.truth_limbs())


def stage1_sweep(run: Path, bags: dict[str, Path], options: DemoOptions, emit: Say) -> dict[str, Any]:
    """The study's Figure-34 sweep (and Figures 14, 28, 29, 32, 33, Tables 1-2) on the recorded sessions."""
    plan = options.plan
    truth = simulated_truth(options) if options.sim else None
    if truth is None:
        emit("stage 1: the Figure-34 sweep scores against a known wiring; on the real robot it is skipped")
        return {"skipped": "the real robot's wiring is not known to the scoring"}
    datasets = {}
    for design, bag in bags.items():
        _, table = load_babbling_rows(bag, TrainingOptions(seed=options.seed))
        names = list(table.joint_names)
        datasets[design] = BabblingData(
            X=table.X,
            trial=table.trial,
            motor_ids=_motor_ids(names),
            truth_limbs=truth,
            joint_names=names,
            image_rotation=table.rotation,
            info={"source": str(bag), "design": design, "rows": len(table.rows)},
        )
    emit(
        f"stage 1: the study's Figure-34 sweep: SOM, LVQ, LVQS x {len(plan.sweep_grids)} grids x "
        f"{plan.sweep_restarts} restarts on {', '.join(f'{k} ({len(d.X)} rows)' for k, d in datasets.items())}"
    )
    summary = run_sweep(
        datasets,
        run / "stage1_sweep",
        restarts=plan.sweep_restarts,
        grids=plan.sweep_grids,
        seed=options.seed,
        progress=lambda text: emit(f"  sweep: {text}"),
        lvqs_example_epochs=plan.lvqs_example_epochs,
        workers=2 if len(datasets) > 1 else 1,
        limb_sizes=sorted({len(arm.joints) for arm in RobotDescription.load().arms.values()}),
    )
    means = {
        name: {m: {g: round(v["mean"], 3) for g, v in grids.items()} for m, grids in entry["figure34"].items()}
        for name, entry in summary["datasets"].items()
    }
    for name, methods in means.items():
        emit(
            f"stage 1: Figure 34 ({name}): "
            + "; ".join(f"{m} {min(g.values()):.2f}-{max(g.values()):.2f}" for m, g in methods.items())
            + " (chance 0.40; the study: LVQ and LVQS 1.0)"
        )
    return {"figure34_means": means, "seconds": summary.get("seconds")}


def _motor_ids(joint_names: list[str]) -> list[int]:
    ids = {j.name: j.servo_id for j in RobotDescription.load().joints}
    return [ids[n] for n in joint_names]


# -- stage 2 ------------------------------------------------------------------------------------------
def run_stage2(run: Path, options: DemoOptions, emit: Say) -> dict[str, Any]:
    plan = options.plan
    bag = run / "bags" / "exploration"
    if bag.exists():
        shutil.rmtree(bag)
    emit(f"stage 2: exploring {plan.poses} random poses, learning the limits from the servo load")
    with NodeGraph(run / "processes" / "stage2") as graph:
        emit(f"stage 2: ROS domain {graph.domain_id}, node logs in {graph.work_dir}")
        timing = _start_robot(graph, options, "sit", 10.0)
        graph.start("marker_tracker", timing)
        topics = ["joint_states", "joint_commands", "markers"]
        listening = ["joint_states", "markers"]
        recording = StageRecording.start(graph, bag, topics, timing, "recorder", listening, options.record_images)
        relay = ProgressRelay.follow(graph.probe, "explorer", EXPLORER_MILESTONES, emit, "  explorer: ")
        explorer = graph.start("explorer", {"poses": plan.poses, "seed": options.seed, "out": str(run), **timing})
        wait_exit(graph, explorer, 120 + 10 * plan.poses, (relay,))
        recording.stop(emit)
        emit(f"stage 2: training PONNET both ways ({plan.epochs} epochs, learner ~/train)")
        message = train_with_learner(graph, 2, bag, run, options.seed, emit, epochs=plan.epochs)
        emit(f"stage 2: {message.removeprefix('succeeded: ').removeprefix('stage 2: ')}")
        emit(f"stage 2: PONNET's inverse through the world: {plan.check_targets} held-out targets wholly in view")
        check = check_inverse(
            graph.probe, run, targets=plan.check_targets, seed=options.seed, say=lambda t: emit(f"  check: {t}")
        )
    check.write(run / CHECK_FILE)
    stats = check.reprojection_px
    emit(
        f"stage 2: re-projection error median {stats['median']:.1f} px, 95th percentile {stats['p95']:.1f} px "
        f"({stats['missing']} of {stats['n'] + stats['missing']} hand positions lost; bound "
        f"{check.bound['median']:.0f} / {check.bound['p95']:.0f} px)"
    )
    summary = read_stage2_summary(run / "stage2_summary.json")
    return {
        "bag": str(bag),
        "samples": summary.samples,
        "limits": summary.limits,
        "reprojection_px": stats,
        "within_bound": check.within_bound,
    }


# -- stage 3 ------------------------------------------------------------------------------------------
def run_stage3(run: Path, options: DemoOptions, emit: Say) -> dict[str, Any]:
    missing = [n for n in ("ponnet_inverse.json", "limit_points.yaml") if not (run / n).exists()]
    if missing:
        raise DemoError(f"stage 3 needs stage 2's {', '.join(missing)} in {run}: run `bhr demo --stage 2` first")
    bag = run / "bags" / "imitation"
    if bag.exists():
        shutil.rmtree(bag)
    what = f"{len(options.bvh)} BVH file(s)" if options.bvh else "the four generated demonstrations"
    emit(f"stage 3: imitating {what}")
    result = run_imitation(
        run,
        list(options.bvh),
        out=run,
        seed=options.seed,
        rtf=options.rtf,
        say=emit,
        robot=options.robot,
        port=options.port,
        camera=options.camera,
        bag=bag,
        images_bag=image_bag(bag) if options.record_images else None,
        graph_logs=run / "processes" / "stage3",
        world=options.world,
        world_dir=options.world_dir,
    )
    return {"bag": str(bag), "dtw": result}


RUNNERS: dict[int, Callable[[Path, DemoOptions, Say], dict[str, Any]]] = {1: run_stage1, 2: run_stage2, 3: run_stage3}


# -- the whole demo -----------------------------------------------------------------------------------
def run_demo(options: DemoOptions, argv: list[str], emit: Say = say) -> int:
    """Run the chosen stages into ``options.out``; returns the exit code (0 all done, 1 failed, 130 Ctrl-C)."""
    run = options.out
    path = run / RUN_FILE
    plan = asdict(options.plan)
    command = "bhr " + " ".join(argv)
    world = options.world
    record = RunRecord.resume(
        path,
        command=command,
        seed=options.seed,
        quick=options.quick,
        robot=options.robot,
        plan=plan,
        world=world.spec if world is not None else None,
    )
    record.write(path)
    if world is not None:
        world.write(options.world_dir)

    def mark(stage: int, status: str, wall_s: float | None = None, message: str = "", **details: Any) -> None:
        record.set_stage(stage, status, wall_s, message, **details)
        record.write(path)

    started = time.monotonic()
    mode = f"simulated robot at {options.rtf:g}x real time" if options.sim else f"real robot on {options.port}"
    emit(f"run folder {run}; {mode}; seed {options.seed}; {'quick' if options.quick else 'full'} run")
    if world is not None:
        emit(f"simulated world {world.name} ({world.spec}): its files are in {options.world_dir}")
    code = 0
    for stage in options.stages:
        emit(f"== stage {stage}/3: {STAGE_NAMES[stage]} ==")
        mark(stage, "running")
        t0 = time.monotonic()
        try:
            if not options.sim:
                operator_ready(stage, emit)
            details = RUNNERS[stage](run, options, emit)
        except KeyboardInterrupt:
            mark(stage, "interrupted", time.monotonic() - t0, "stopped by Ctrl-C; every child was stopped")
            emit(f"stage {stage} interrupted after {time.monotonic() - t0:.0f} s; every child process was stopped")
            code = 130
            break
        except (DemoError, GraphError, OSError, ValueError, RuntimeError) as exc:
            message = str(exc).strip()
            mark(stage, "failed", time.monotonic() - t0, message)
            emit(f"stage {stage} FAILED after {time.monotonic() - t0:.0f} s: {message.splitlines()[0]}")
            for line in message.splitlines()[1:12]:
                emit(f"  {line}")
            if not isinstance(exc, DemoError | GraphError):
                traceback.print_exc(file=sys.stderr)
            code = 1
            break
        wall = time.monotonic() - t0
        mark(stage, "done", wall, "", **details)
        emit(f"stage {stage} done in {wall:.0f} s")
    record.finish()
    record.write(path)
    report = write_report_safely(run, emit)
    walls = ", ".join(
        f"stage {s} {e.status}" + (f" {e.wall_s:.0f} s" if e.wall_s is not None else "")
        for s, e in sorted(record.stages.items())
    )
    emit(f"{walls}; total {time.monotonic() - started:.0f} s")
    if report is not None:
        emit(f"report: {report}")
    return code


def operator_ready(stage: int, emit: Say) -> None:
    """On the real robot: say how to pose it for ``stage`` and wait for Enter (when someone is at the terminal)."""
    emit(f"stage {stage} on the real robot: {REAL_ROBOT_SETUP[stage]}")
    if sys.stdin.isatty():
        input("press Enter when the robot is ready (Ctrl-C to stop) ")


def write_report_safely(run: Path, emit: Say) -> Path | None:
    """Write ``report.html``; a report problem is printed, never hides the run's own result."""
    try:
        return write_report(run)
    except KeyboardInterrupt:
        emit("report not written (interrupted); `python -m bhr_ws.report RUN` writes it")
    except Exception as exc:  # the run's files are kept whatever the report does
        emit(f"report not written: {type(exc).__name__}: {exc}")
        traceback.print_exc(file=sys.stderr)
    return None
