"""Stage 1 motor babbling: the reference trajectories, and an offline simulated babbling session (ROS-free).

The ``babbler`` node publishes :func:`babbling_references` on ``joint_commands``; :func:`simulate_babbling`
runs the same session offline, deterministically, through the same code paths as the live graph (the driver's
:class:`~bhr_driver.sync_loop.ServoChain` speaking Protocol 1.0 bytes to the simulated chain over
``bhrsim://``, the crawl camera render, the egomotion tracker) and returns the stage 1 data matrix.

Designs (``DESIGNS``)
---------------------
``study``
    The study's babbling: in every trial all six joints follow one sinusoid, ``q_j(k) = q0_j + s_tj d_tj
    sin(2 pi k / (K - 1))``, one full period over the trial's ``K`` steps, with a random sign ``s_tj`` per
    trial per joint. Every joint of a trial moves with the *same* waveform, so within a trial the joint
    columns are perfectly (anti-)correlated, and over the session ``corr(q_i, q_j)`` is the mean of random
    sign products: noise that has nothing to do with the arms (DESIGN.md section 5). The view's dependence
    on the joints is identifiable only along the 20 sign directions.
``independent``
    Separable babbling: in every trial each joint follows its own sinusoid, ``q0_j + s_tj d_tj sin(pi n_tj k /
    (K - 1))``, with a distinct integer number of half periods ``n_tj`` in ``2..7`` per joint (a random
    permutation per trial) and a random sign. Distinct integer half-period sines are orthogonal over the
    trial, so the joints are uncorrelated within every trial and each joint's effect on the view (linear,
    quadratic and the joints' interactions) can be told apart from the data. Every waveform still starts and
    ends at the initial pose and never has more than one frequency per joint (smooth; never white noise).

Both keep every reference inside the joint limits and the servo's speed limit by reducing that joint's
amplitude in that trial (the waveform keeps its shape: clipping it would put corners in the motion).
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "DESIGNS",
    "WIRINGS",
    "BabblingData",
    "babbling_references",
    "sim_world",
    "simulate_babbling",
    "truth_limbs_from_sim",
]

#: Valid babbling design names (see the module docstring).
DESIGNS = ("study", "independent")

#: Estimators of :func:`simulate_babbling`: the egomotion tracker's, plus ``truth`` (geometry, no images).
SIM_ESTIMATORS = ("ransac", "lmeds", "lstsq", "homography", "truth")

# Half-period counts of the independent design: distinct per joint within a trial (six of these six).
_INDEPENDENT_HALF_PERIODS = (2, 3, 4, 5, 6, 7)
# References stay this far (rad) inside the joint limits: the driver clamps at the limit, which would
# flatten the waveform's tip.
_LIMIT_MARGIN = 0.02


def _choice(kind: str, value: str, valid: tuple[str, ...]) -> str:
    if value not in valid:
        raise ValueError(f"unknown {kind} {value!r}; valid: {', '.join(valid)}")
    return value


def babbling_references(
    initial: Mapping[int, float] | np.ndarray,
    *,
    design: str = "study",
    amplitude: float = 0.3,
    trials: int = 20,
    steps: int = 100,
    period: float = 0.125,
    seed: int = 0,
    limits: tuple[np.ndarray, np.ndarray] | None = None,
    max_speed_rad_s: float | None = None,
) -> np.ndarray:
    """Smooth sinusoidal joint references around the initial pose, one block per trial.

    Parameters
    ----------
    initial : mapping of int to float, or array
        Initial joint angles (rad): a mapping motor id -> angle (taken in its iteration order) or an
        ``(n_joints,)`` array. The output's last axis has the same order.
    design : str
        One of :data:`DESIGNS` (``'study'``: the study's design).
    amplitude : float
        Largest excursion ``d`` from the initial angle (rad, > 0), reduced per joint and trial where the
        limits or the speed limit require it.
    trials, steps : int
        Trials (the study: 20) and steps per trial (the study: 100, at least 3).
    period : float
        Step period T in seconds (the study: 0.125); only used for the speed limit.
    seed : int
        Seeds the signs (and the independent design's frequencies).
    limits : (low, high) arrays, optional
        Joint limits in rad, same order as ``initial``; references stay ``0.02`` rad inside them.
    max_speed_rad_s : float, optional
        Largest joint speed (rad/s) of the reference, e.g. the servo's no-load speed.

    Returns
    -------
    numpy.ndarray
        ``(trials, steps, n_joints)`` references in rad. Each trial starts and ends at ``initial``.

    Raises
    ------
    ValueError
        For an unknown design (listing the valid ones), a non-positive number, an initial pose outside the
        limits, or mismatched shapes.
    """
    _choice("babbling design", design, DESIGNS)
    q0 = np.asarray(list(initial.values()) if isinstance(initial, Mapping) else initial, dtype=float).reshape(-1)
    n = q0.size
    if n == 0 or not np.all(np.isfinite(q0)):
        raise ValueError(f"initial: expected finite joint angles, got {q0}")
    if not (amplitude > 0 and math.isfinite(amplitude)):
        raise ValueError(f"amplitude must be a finite number > 0 rad, got {amplitude!r}")
    if int(trials) < 1 or int(steps) < 3:
        raise ValueError(f"need trials >= 1 and steps >= 3, got trials={trials}, steps={steps}")
    if not period > 0:
        raise ValueError(f"period must be > 0 s, got {period!r}")
    if max_speed_rad_s is not None and not max_speed_rad_s > 0:
        raise ValueError(f"max_speed_rad_s must be > 0 rad/s, got {max_speed_rad_s!r}")
    trials, steps = int(trials), int(steps)
    rng = np.random.default_rng(seed)
    signs = rng.choice([-1.0, 1.0], size=(trials, n))
    phase = np.arange(steps) / (steps - 1)  # 0 .. 1 over the trial
    if design == "study":
        half_periods = np.full((trials, n), 2)
    else:
        if n > len(_INDEPENDENT_HALF_PERIODS):
            raise ValueError(f"the independent design supports up to {len(_INDEPENDENT_HALF_PERIODS)} joints")
        half_periods = np.stack([rng.permutation(_INDEPENDENT_HALF_PERIODS)[:n] for _ in range(trials)])
    waves = np.sin(np.pi * half_periods[:, None, :] * phase[None, :, None])  # (trials, steps, n)
    amp = np.full((trials, n), float(amplitude))
    if limits is not None:
        lo, hi = (np.asarray(a, dtype=float).reshape(-1) for a in limits)
        if lo.shape != (n,) or hi.shape != (n,):
            raise ValueError(f"limits: expected two arrays of {n} angles, got shapes {lo.shape}, {hi.shape}")
        if np.any(q0 < lo) or np.any(q0 > hi):
            raise ValueError(f"initial pose {q0} lies outside the limits [{lo}, {hi}]")
        # The wave reaches both +1 and -1 times the amplitude, whatever its sign.
        room = np.maximum(np.minimum(hi - q0, q0 - lo) - _LIMIT_MARGIN, 0.0)
        amp = np.minimum(amp, room[None, :])
    if max_speed_rad_s is not None:
        # Peak speed of d sin(pi n k / (K - 1)) sampled every T: d pi n / ((K - 1) T).
        peak_per_rad = np.pi * half_periods / ((steps - 1) * period)
        amp = np.minimum(amp, max_speed_rad_s / peak_per_rad)
    return q0[None, None, :] + (signs * amp)[:, None, :] * waves


@dataclass
class BabblingData:
    """One babbling session: the stage 1 data matrix and, from a simulation, the truth.

    Attributes
    ----------
    X : numpy.ndarray
        ``(N, 8)`` rows ``[q1..q6, x, y]``: joint readings (rad, the driver's joint order, what it publishes)
        and the fixation point (px, relative to the image centre).
    trial : numpy.ndarray
        ``(N,)`` int trial id of each row.
    motor_ids : list of int
        Motor id of each joint column (labels only: the learner does not know the wiring).
    truth_limbs : list of list of int or None
        Simulation only: motor ids of each arm (``[right, left]``), for scoring.
    joint_names : list of str
        The driver's joint name of each column.
    references : numpy.ndarray or None
        ``(N, n_joints)`` commanded references (rad); the readings lag them by one step.
    image_rotation : numpy.ndarray or None
        ``(N,)`` accumulated in-plane rotation of the view (rad, x towards y), from each frame's
        egomotion transform: the "full egomotion" beyond the fixation shift.
    step_transforms : numpy.ndarray or None
        ``(N, 3, 3)`` each frame's egomotion map (centred coordinates; identity when skipped or in
        ``truth`` mode).
    fixation_truth : numpy.ndarray or None
        ``(N, 2)`` the geometric fixation point the renderer computes (px), for checking the tracker.
    mirrored_truth : list of int
        Simulation only: motor ids mounted mirrored.
    info : dict
        How the session was made (design, seed, estimator, counters).
    """

    X: np.ndarray
    trial: np.ndarray
    motor_ids: list[int]
    truth_limbs: list[list[int]] | None = None
    joint_names: list[str] = field(default_factory=list)
    references: np.ndarray | None = None
    image_rotation: np.ndarray | None = None
    step_transforms: np.ndarray | None = None
    fixation_truth: np.ndarray | None = None
    mirrored_truth: list[int] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.X = np.asarray(self.X, dtype=float)
        self.trial = np.asarray(self.trial, dtype=np.int64).reshape(-1)
        n_joints = len(self.motor_ids)
        if self.X.ndim != 2 or self.X.shape[1] != n_joints + 2:
            raise ValueError(f"X: expected (N, {n_joints + 2}) rows [q1..q{n_joints}, x, y], got {self.X.shape}")
        if self.trial.shape != (self.X.shape[0],):
            raise ValueError(f"trial: expected {self.X.shape[0]} trial ids, got {self.trial.shape}")

    @property
    def joints(self) -> np.ndarray:
        """``(N, n_joints)`` joint readings (rad)."""
        return self.X[:, : len(self.motor_ids)]

    @property
    def fixation(self) -> np.ndarray:
        """``(N, 2)`` fixation points (px)."""
        return self.X[:, len(self.motor_ids) :]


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


def sim_world(kind: str) -> dict:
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
    import yaml

    from bhr_driver.robot_model import find_config

    _choice("wiring", kind, WIRINGS)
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

    Every step: the references of :func:`babbling_references` go to the driver's
    :class:`~bhr_driver.sync_loop.ServoChain` (joint names of ``robot``), one bus cycle writes them and reads
    every servo (real Protocol 1.0 bytes over ``bhrsim://`` to a :class:`~bhr_driver.sim.SimChain` on a
    :class:`~bhr_driver.sim.ManualClock`), the crawl camera renders the view from the chain's *physical*
    joint angles, the egomotion tracker updates the fixation point, and the clock advances by ``period``.
    Row k pairs the readings and the frame of the same instant; the readings lag the references by one step,
    as on the live graph.

    Parameters
    ----------
    design : str
        Babbling design, one of :data:`DESIGNS`.
    seed : int
        Seeds the references, the renderer's realism and the ``truth`` noise (same seed, same data).
    sim_config : SimConfig, path or None
        The simulated world (wiring, mirrored mounts); default ``config/sim_robot.yaml``.
    robot : RobotDescription, path or None
        The robot description the driver uses (joint names, limits) and the crawl renderer's geometry;
        default ``config/robot.yaml``.
    realism : bhr_perception.render.Realism, optional
        Camera imperfections of the render (default: none).
    trials, steps, period, amplitude
        As in :func:`babbling_references` (the study: 20, 100, 0.125 s).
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
    from bhr_driver import sim
    from bhr_driver.bus import ServoBus
    from bhr_driver.robot_model import RobotDescription
    from bhr_driver.sim.chain import ManualClock, SimChain, SimConfig, load_sim_config
    from bhr_driver.sync_loop import ChainSettings, ServoChain
    from bhr_driver.transport import SerialTransport
    from bhr_perception.egomotion import EgomotionTracker
    from bhr_perception.render import CrawlRenderer, Realism

    _choice("babbling design", design, DESIGNS)
    _choice("estimator", estimator, SIM_ESTIMATORS)
    if not truth_noise_px >= 0:
        raise ValueError(f"truth_noise_px must be >= 0, got {truth_noise_px!r}")
    if robot is None or isinstance(robot, str | os.PathLike):
        robot = RobotDescription.load(robot)
    config = sim_config if isinstance(sim_config, SimConfig) else load_sim_config(sim_config)
    realism = realism if realism is not None else Realism()

    clock = ManualClock()
    sim_chain = SimChain(config, clock=clock)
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
        renderer = CrawlRenderer(robot, realism=realism, seed=seed)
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
            angles = {j: a for j, a in angles.items() if j in robot.joint_names}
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
                a = step.transform
                theta += math.atan2(a[1, 0] - a[0, 1], a[0, 0] + a[1, 1])
                rows[i, -2:] = tracker.fixation
            rotation[i] = theta
            clock.advance(period)
            if progress is not None:
                progress(i + 1, total)
        counters = tracker.counters if tracker is not None else None
    finally:
        transport.close()
        sim.unregister_chain(name)
    truth, mirrored = truth_limbs_from_sim(config, robot)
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
