"""The offline harness's simulated world: sessions run through the simulated robot, and its ground truth.

Learning and imitation code never builds a world (docs/design.md, "Simulation and time"); tests, benchmarks,
the demo and the offline checks build one here, run the robot's sessions in it offline and deterministically,
and score what was learned against the world's truth, each stage in its own section.
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np
import yaml

from bhr_driver import sim
from bhr_driver.bus import ServoBus
from bhr_driver.robot_model import RobotDescription, find_config
from bhr_driver.sim.chain import ManualClock, SimChain, SimConfig, load_sim_config
from bhr_driver.sync_loop import ChainSettings, ServoChain
from bhr_driver.transport import SerialTransport
from bhr_learning.stage1.babbling import DESIGNS, BabblingData, babbling_references, validated_choice
from bhr_perception.egomotion import EgomotionTracker
from bhr_perception.render import CrawlRenderer, Realism, SitRenderer

__all__ = [
    "SIM_ESTIMATORS",
    "WIRINGS",
    "simulate_babbling",
    "simulated_exploration",
    "truth_limbs_from_sim",
    "world_config",
]


# -- stage 1: simulated babbling and the wiring truth --
#: Estimators of :func:`simulate_babbling`: the egomotion tracker's, plus ``truth`` (geometry, no images).
SIM_ESTIMATORS = ("ransac", "lmeds", "lstsq", "homography", "truth")
#: Simulated worlds the stage-1 checks run on: the default wiring, the left arm on ids 1, 2, 5 (right arm on
#: 3, 4, 6), and the default wiring with the left arm's servos mounted mirrored.
WIRINGS = ("default", "permuted", "mirrored")
_PERMUTED_JOINTS = {
    1: "l_shoulder_pitch",
    2: "l_shoulder_roll",
    5: "l_elbow",
    3: "r_shoulder_pitch",
    4: "r_shoulder_roll",
    6: "r_elbow",
}


def world_config(kind: str) -> dict:
    """The packaged sim world (``config/sim_robot.yaml`` as a mapping) rewired or remounted as ``kind``.

    Parameters
    ----------
    kind : str
        One of :data:`WIRINGS`.

    Returns
    -------
    dict
        A fresh mapping, ready for ``sim_config_from_dict`` or to be written as YAML.
    """
    validated_choice("wiring", kind, WIRINGS)
    data = yaml.safe_load(find_config("sim_robot.yaml").read_text())
    for servo in data["sim"]["servos"]:
        if kind == "permuted":
            servo["joint"] = _PERMUTED_JOINTS[servo["id"]]
        if kind == "mirrored" and servo["joint"].startswith("l_"):
            servo["mirrored"] = True
    return data


def truth_limbs_from_sim(sim_config: Any, robot: Any) -> tuple[list[list[int]], list[int]]:
    """Which servo ids drive which arm in a simulated world, and which are mounted mirrored (truth only).

    Parameters
    ----------
    sim_config : SimConfig
        The simulated world (its ``servos`` say which physical joint each id turns).
    robot : RobotDescription
        Arm definitions (physical joint names of ``right`` and ``left``).

    Returns
    -------
    limbs : list of list of int
        ``[right arm ids, left arm ids]``, each sorted; servos on no arm are left out.
    mirrored : list of int
        Sorted ids of the mirrored servos.
    """
    limbs = []
    for side in ("right", "left"):
        joints = set(robot.arms[side].joints)
        limbs.append(sorted(s.id for s in sim_config.servos if s.joint in joints))
    mirrored = sorted(s.id for s in sim_config.servos if s.mirrored)
    return limbs, mirrored


_chain_names = itertools.count()


def simulate_babbling(
    *,
    design: str = "study",
    seed: int = 0,
    sim_config: Any = None,
    robot: Any = None,
    build_robot: Any = None,
    realism: Any = None,
    trials: int = 20,
    steps: int = 100,
    period: float = 0.125,
    amplitude: float = 0.3,
    estimator: str = "ransac",
    truth_noise_px: float = 0.5,
    physics_step_s: float | None = 0.025,
    progress: Callable[[int, int], None] | None = None,
) -> BabblingData:
    """Babble offline in the simulated world and return what the robot would have recorded.

    Every step: the references of :func:`~bhr_learning.stage1.babbling.babbling_references` go to the driver's
    :class:`~bhr_driver.sync_loop.ServoChain` (joint names of ``robot``), one bus cycle writes them and reads
    every servo (real Protocol 1.0 bytes over ``bhrsim://`` to a :class:`~bhr_driver.sim.SimChain` on a
    :class:`~bhr_driver.sim.ManualClock`), the crawl camera renders the view from the chain's *physical*
    joint angles, the egomotion tracker updates the fixation point, and the clock advances by ``period``.
    Row k pairs the readings and the frame of the same instant; the readings lag the references by one step,
    as on the live graph.

    Parameters
    ----------
    design : str
        Babbling design, one of :data:`~bhr_learning.stage1.babbling.DESIGNS`.
    seed : int
        Seeds the references, the renderer's realism and the ``truth`` noise (same seed, same data).
    sim_config : SimConfig, path or None
        The simulated world (wiring, mirrored mounts, start pose, servo imperfection); default
        ``config/sim_robot.yaml``.
    robot : RobotDescription, path or None
        The robot description the driver uses (joint names, ids, limits: the user's belief); default
        ``config/robot.yaml``.
    build_robot : RobotDescription, path or None
        The physical build the crawl renderer draws and the truth is computed on (segment lengths, camera mount);
        default ``robot``. A :class:`bhr_ws.worlds.World` gives all three: ``sim_config=world.sim_config,
        build_robot=world.build_robot(), realism=world.realism``.
    realism : bhr_perception.render.Realism, optional
        Camera imperfections of the render (default: none).
    trials, steps, period, amplitude
        As in :func:`~bhr_learning.stage1.babbling.babbling_references` (the study: 20, 100, 0.125 s).
    estimator : str
        Egomotion estimator (``ransac``, ``lmeds``, ``lstsq``: the study's, ``homography``), or ``truth``:
        no images at all, the geometric fixation point plus a random walk of ``truth_noise_px`` px per frame
        (the tracker's drift; a fast stand-in for tests over many seeds).
    truth_noise_px : float
        Only for ``estimator='truth'``: standard deviation of each frame's fixation error increment (px).
    physics_step_s : float or None
        Largest integration step of the simulated servos (s); ``None`` keeps the simulation's own 1 ms.
        Babbling stays inside the servo model's linear region, which it integrates exactly (an
        exponential lag) at any step, so 25 ms gives the same readings (checked in the tests) at a
        tenth of the cost: the 1 ms step costs about 10 ms of CPU per 125 ms babbling step.
    progress : callable, optional
        Called as ``progress(step_done, steps_total)``.

    Returns
    -------
    BabblingData
        Readings in the driver's joint order, fixation points, trial ids, and the simulated world's truth.

    Raises
    ------
    ValueError
        For an unknown design or estimator (listing the valid ones).
    bhr_driver.sync_loop.DriverError
        If the simulated servos cannot be started.
    """
    validated_choice("babbling design", design, DESIGNS)
    validated_choice("estimator", estimator, SIM_ESTIMATORS)
    if not truth_noise_px >= 0:
        raise ValueError(f"truth_noise_px must be >= 0, got {truth_noise_px!r}")
    if robot is None or isinstance(robot, str | os.PathLike):
        robot = RobotDescription.load(robot)
    if build_robot is None:
        build_robot = robot
    elif isinstance(build_robot, str | os.PathLike):
        build_robot = RobotDescription.load(build_robot)
    config = sim_config if isinstance(sim_config, SimConfig) else load_sim_config(sim_config)
    realism = realism if realism is not None else Realism()

    clock = ManualClock()
    # The session's seed also seeds the servos' read noise (when the world has any).
    sim_chain = SimChain(config, clock=clock, seed=seed)
    if physics_step_s is not None:
        if not 0 < physics_step_s <= period:
            raise ValueError(f"physics_step_s must be in (0, period={period}] s, got {physics_step_s!r}")
        for servo in sim_chain.servos:
            servo.MAX_STEP_S = float(physics_step_s)
    name = f"babbling-{os.getpid()}-{next(_chain_names)}"
    sim.register_chain(name, sim_chain)
    transport = SerialTransport(f"bhrsim://{name}")
    try:
        transport.open()
        chain = ServoChain(ServoBus(transport), robot.joints, ChainSettings())
        chain.start()
        chain.cycle()
        joint_names = [s.joint.name for s in chain.servos]
        motor_ids = [s.joint.servo_id for s in chain.servos]
        q0 = np.array([s.position for s in chain.servos])
        limits = (np.array([s.joint.min for s in chain.servos]), np.array([s.joint.max for s in chain.servos]))
        no_load_rad_s = config.no_load_speed_rpm * 2.0 * math.pi / 60.0
        refs = babbling_references(
            q0,
            design=design,
            amplitude=amplitude,
            trials=trials,
            steps=steps,
            period=period,
            seed=seed,
            limits=limits,
            max_speed_rad_s=0.5 * no_load_rad_s,
        )
        renderer = CrawlRenderer(build_robot, realism=realism, seed=seed)
        tracker = None if estimator == "truth" else EgomotionTracker(estimator)
        noise_rng = np.random.default_rng([seed, 7])
        total = trials * steps
        rows = np.empty((total, len(motor_ids) + 2))
        fixation_truth = np.empty((total, 2))
        rotation = np.empty(total)
        transforms = np.tile(np.eye(3), (total, 1, 1))
        drift = np.zeros(2)
        theta = 0.0
        previous_rotation = None
        skipped_reads = 0
        for i, (t, k) in enumerate(itertools.product(range(trials), range(steps))):
            rejection, _ = chain.command(joint_names, refs[t, k].tolist(), [])
            if rejection is not None:
                raise RuntimeError(f"the driver rejected a babbling reference: {rejection}")
            result = chain.cycle()
            if len(result.fresh) != len(chain.servos):
                skipped_reads += 1  # the previous reading stands in, as the newest published one would
            rows[i, : len(motor_ids)] = [s.position for s in chain.servos]
            angles = sim_chain.physical_joint_positions()
            angles = {j: a for j, a in angles.items() if j in build_robot.joint_names}
            if tracker is None:
                r_cam, t_cam = renderer.camera_pose(angles)
                if i == 0:
                    renderer.reset_fixation(angles)
                fixation_truth[i] = renderer.fixation(r_cam, t_cam)
                if i > 0:
                    drift += noise_rng.normal(0.0, truth_noise_px, 2)
                rows[i, -2:] = fixation_truth[i] + drift
                if previous_rotation is not None:
                    rel = r_cam @ previous_rotation.T
                    theta += math.atan2(rel[1, 0], rel[0, 0])
                previous_rotation = r_cam
            else:
                frame = renderer.render(angles, t=clock.now())
                fixation_truth[i] = frame.fixation
                step = tracker.update(frame.image)
                transforms[i] = step.transform
                rows[i, -2:] = tracker.fixation
                theta = tracker.rotation  # what the egomotion node publishes on egomotion/rotation
            rotation[i] = theta
            clock.advance(period)
            if progress is not None:
                progress(i + 1, total)
        counters = tracker.counters if tracker is not None else None
    finally:
        transport.close()
        sim.unregister_chain(name)
    truth, mirrored = truth_limbs_from_sim(config, build_robot)
    info = {
        "design": design,
        "seed": int(seed),
        "estimator": estimator,
        "trials": int(trials),
        "steps": int(steps),
        "period_s": float(period),
        "amplitude_rad": float(amplitude),
        "sim_config": getattr(config, "source", "<SimConfig>"),
        "skipped_reads": skipped_reads,
    }
    if estimator == "truth":
        info["truth_noise_px"] = float(truth_noise_px)
    if counters is not None:
        info["egomotion"] = {"frames": counters.frames, "applied": counters.applied, "skipped": counters.skipped}
    return BabblingData(
        X=rows,
        trial=np.repeat(np.arange(trials), steps),
        motor_ids=motor_ids,
        truth_limbs=truth,
        joint_names=joint_names,
        references=refs.reshape(total, -1),
        image_rotation=rotation,
        step_transforms=transforms,
        fixation_truth=fixation_truth,
        mirrored_truth=mirrored,
        info=info,
    )


# -- stage 2: simulated exploration --
def simulated_exploration(
    count: int,
    seed: int = 0,
    robot: Any = None,
    min_visible: float = 0.0,
    max_draws: int | None = None,
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Stage-2-like data from the simulated head camera's ground truth (tests and benchmarks).

    Random joint poses, uniform within the robot description's joint limits, are rendered by
    :class:`bhr_perception.render.SitRenderer`; each pose whose two markers are both in view (and at least
    ``min_visible`` of each disc visible) gives one row. The real pipeline trains on
    :func:`bhr_learning.datasets.exploration_dataset` instead.

    Parameters
    ----------
    count : int
        Rows wanted.
    seed : int
        Seeds the poses.
    robot : bhr_driver.robot_model.RobotDescription, optional
        Default: ``config/robot.yaml``.
    min_visible : float
        Minimum visible fraction of each marker, 0..1 (0 = any pixel visible).
    max_draws : int, optional
        Give up after this many poses (default ``10 * count + 100``).

    Returns
    -------
    (joints (count, 6) rad, markers (count, 6) px in :data:`bhr_learning.stage2.ponnet.FEATURES` order, joint names)

    Raises
    ------
    RuntimeError
        When ``max_draws`` poses do not give ``count`` rows.
    """
    renderer = SitRenderer(robot=robot, seed=seed)
    robot = renderer.robot
    names = robot.joint_names
    low = np.array([j.min for j in robot.joints])
    high = np.array([j.max for j in robot.joints])
    rng = np.random.default_rng(seed)
    limit = max_draws if max_draws is not None else 10 * count + 100
    joints, markers = [], []
    draws = 0
    while len(joints) < count:
        if draws >= limit:
            raise RuntimeError(f"only {len(joints)} of {count} poses had both markers in view after {draws} draws")
        q = rng.uniform(low, high)
        draws += 1
        truth = renderer.render(dict(zip(names, q.tolist(), strict=True))).markers
        red, green = truth.get("red"), truth.get("green")
        if red is None or green is None or min(red.visible, green.visible) < max(min_visible, 1e-12):
            continue
        joints.append(q)
        markers.append([red.x, red.y, red.size, green.x, green.y, green.size])
    return np.array(joints), np.array(markers), names
