"""Stage 1 motor babbling, ROS-free: the reference trajectories, the session plan and its player, the data.

:func:`babbling_references` makes the smooth sinusoids of a session (designs in :data:`DESIGNS`),
:func:`plan_babbling` adds the ramps in and out, :class:`BabblingRun` plays the plan on a clock the caller
passes in (the ``babbler`` node's timer, or a test), and :class:`BabblingData` holds the stage 1 data matrix
a session gives. Why two designs, and what each lets the readouts see: docs/design.md, "Stage 1".
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bhr_driver.robot_model import RobotDescription

__all__ = [
    "AX12_NO_LOAD_SPEED_RAD_S",
    "DESIGNS",
    "END_OF_BABBLING",
    "MAX_SESSIONS",
    "SESSION_SEED_STRIDE",
    "BabblingData",
    "BabblingPlan",
    "BabblingRun",
    "BabblingTick",
    "babbling_joints",
    "babbling_references",
    "plan_babbling",
    "ramp",
    "session_seed",
    "session_trials",
    "validated_choice",
]

#: Valid babbling design names (see :func:`babbling_references`).
DESIGNS = ("study", "independent")

# AX-12A no-load speed at 12 V: about 59 rpm (e-Manual).
AX12_NO_LOAD_SPEED_RAD_S = 59.0 * 2.0 * math.pi / 60.0
# Trial id published on babble/trial when the babbling is over (the robot then returns to rest).
END_OF_BABBLING = -1
#: Most independent-design babbling sessions of one stage-1 run: after the first, the robot babbles another session
#: of the same size while its body schema is undecided, and learns from all of them (bhr_ws.pipeline, the offline
#: harness bhr_ws.evaluate). On worlds random:0-49, seeds 0 and 1, one session decided 93 of 100, two 98, three
#: none more, never wrong (docs/findings.md, "Stage 1 on any robot").
MAX_SESSIONS = 3
#: Session ``k`` (from 1) of a run babbles with seed ``seed + SESSION_SEED_STRIDE * (k - 1)``: no two sessions repeat
#: a trial's frequencies and signs.
SESSION_SEED_STRIDE = 1000
# Half-period counts of the independent design: distinct per joint within a trial (six of these six).
_INDEPENDENT_HALF_PERIODS = (2, 3, 4, 5, 6, 7)
# References stay this far (rad) inside the joint limits: the driver clamps at the limit, which would
# flatten the waveform's tip.
_LIMIT_MARGIN = 0.02


def validated_choice(kind: str, value: str, valid: tuple[str, ...]) -> str:
    """``value`` if it is one of ``valid``, else a ValueError naming ``kind`` and listing the valid ones."""
    if value not in valid:
        raise ValueError(f"unknown {kind} {value!r}; valid: {', '.join(valid)}")
    return value


def session_seed(seed: int, session: int) -> int:
    """The babbler seed of session ``session`` (from 1) of a run babbled with ``seed``."""
    return int(seed) + SESSION_SEED_STRIDE * (int(session) - 1)


def session_trials(trials: Sequence[np.ndarray]) -> np.ndarray:
    """Several sessions' trial ids as one array, each session's shifted past the largest id before it.

    The babbler numbers every session from 0; shifted, the per-trial offsets and the folds of the readout never
    mix two sessions' trials. ``session_trials([[0, 0, 1], [0, 1]])`` is ``[0, 0, 1, 2, 3]``.
    """
    out, top = [], None
    for ids in trials:
        ids = np.asarray(ids).astype(np.int64)
        if top is not None and len(ids):
            ids = ids + (top + 1 - int(ids.min()))
        if len(ids):
            top = int(ids.max())
        out.append(ids)
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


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

    Notes
    -----
    ``study``
        The study's babbling: in every trial all joints follow one sinusoid, ``q_j(k) = q0_j + s_tj d_tj
        sin(2 pi k / (K - 1))``, one full period over the trial's ``K`` steps, with a random sign ``s_tj`` per
        trial per joint. Every joint of a trial moves with the *same* waveform, so within a trial the joint
        columns are perfectly (anti-)correlated, and over the session ``corr(q_i, q_j)`` is the mean of random
        sign products: noise that has nothing to do with the arms. The view's dependence on the joints is
        identifiable only along the trials' sign directions.
    ``independent``
        Separable babbling: in every trial each joint follows its own sinusoid, ``q0_j + s_tj d_tj sin(pi n_tj
        k / (K - 1))``, with a distinct integer number of half periods ``n_tj`` in ``2..7`` per joint (a random
        permutation per trial) and a random sign. Distinct integer half-period sines are orthogonal over the
        trial, so the joints are uncorrelated within every trial and each joint's effect on the view (linear,
        quadratic and the joints' interactions) can be told apart from the data. Every waveform still starts
        and ends at the initial pose and has one frequency per joint (smooth; never white noise).

    Both keep every reference inside the joint limits and the speed limit by reducing that joint's amplitude
    in that trial (the waveform keeps its shape: clipping it would put corners in the motion).
    """
    validated_choice("babbling design", design, DESIGNS)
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


# -- the session: a plan and its player ---------------------------------------------------------------
def ramp(start: np.ndarray, end: np.ndarray, max_step: float) -> np.ndarray:
    """Straight-line steps from ``start`` to ``end``, no joint moving more than ``max_step`` per step.

    Parameters
    ----------
    start, end : (n,) array
        Joint angles, rad.
    max_step : float
        Largest change of any joint per step, rad (> 0).

    Returns
    -------
    (m, n) array
        The steps after ``start``, the last one exactly ``end``; ``m = 0`` when they are equal.
    """
    if not max_step > 0:
        raise ValueError(f"max_step must be > 0, got {max_step}")
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    distance = float(np.max(np.abs(end - start))) if start.size else 0.0
    count = math.ceil(distance / max_step - 1e-9) if distance > 0 else 0
    fractions = np.arange(1, count + 1, dtype=float)[:, None] / max(count, 1)
    return start + fractions * (end - start)


@dataclass(frozen=True)
class BabblingPlan:
    """Every command of a babbling session, one row per step.

    Attributes
    ----------
    joint_names : tuple of str
    positions : (m, n) array
        Position targets, rad: a ramp from the initial pose to the first reference (usually empty), the
        trials, then the ramp back to the initial pose.
    trial : (m,) int array
        Trial id of each row; -1 outside the babbling (the ramps).
    period_s : float
        Time between rows.
    initial : (n,) array
        The pose babbled around (and returned to).
    """

    joint_names: tuple[str, ...]
    positions: np.ndarray
    trial: np.ndarray
    period_s: float
    initial: np.ndarray

    def __len__(self) -> int:
        return len(self.positions)

    @property
    def trials(self) -> int:
        return int(self.trial.max()) + 1 if len(self.trial) and self.trial.max() >= 0 else 0

    def velocity(self, k: int) -> np.ndarray:
        """Joint speeds (rad/s, >= 0) that reach row ``k`` one period after row ``k - 1`` was sent."""
        previous = self.positions[k - 1] if k > 0 else self.initial
        return np.abs(self.positions[k] - previous) / self.period_s

    def max_step(self) -> float:
        """Largest change of any joint between consecutive rows (from the initial pose), rad."""
        path = np.vstack([self.initial[None, :], self.positions])
        return float(np.max(np.abs(np.diff(path, axis=0)))) if len(self.positions) else 0.0


def plan_babbling(
    joint_names: Sequence[str],
    initial: np.ndarray,
    limits: np.ndarray,
    *,
    design: str,
    amplitude: float,
    trials: int,
    steps: int,
    period_s: float,
    seed: int,
    max_speed_rad_s: float,
) -> BabblingPlan:
    """Plan a babbling session: the references of :func:`babbling_references` plus ramps in and out.

    Parameters
    ----------
    joint_names : sequence of str
        Joints babbled, in the order of ``initial`` and ``limits``.
    initial : (n,) array
        Initial joint angles, rad (clipped into the limits first: a joint resting a hair outside its software
        limit must not make the first command jump).
    limits : (n, 2) array
        Software limits [min, max] per joint, rad.
    design, amplitude, trials, steps, period_s, seed
        As :func:`babbling_references`.
    max_speed_rad_s : float
        Speed limit of every joint, rad/s; also the speed of the ramps.

    Returns
    -------
    BabblingPlan

    Raises
    ------
    ValueError
        If the references leave the limits or move a joint faster than ``max_speed_rad_s`` within a trial.
    """
    limits = np.asarray(limits, dtype=float)
    initial = np.clip(np.asarray(initial, dtype=float), limits[:, 0], limits[:, 1])
    references = np.asarray(
        babbling_references(
            initial,
            design=design,
            amplitude=amplitude,
            trials=trials,
            steps=steps,
            period=period_s,
            seed=seed,
            limits=(limits[:, 0], limits[:, 1]),
            max_speed_rad_s=max_speed_rad_s,
        ),
        dtype=float,
    )
    n = len(joint_names)
    if references.shape != (trials, steps, n):
        raise ValueError(f"babbling_references returned shape {references.shape}; expected {(trials, steps, n)}")
    tol = 1e-9
    if np.any(references < limits[:, 0] - tol) or np.any(references > limits[:, 1] + tol):
        raise ValueError("babbling references leave the joint limits")
    max_step = max_speed_rad_s * period_s
    flat = references.reshape(trials * steps, n)
    rows, labels = [], []
    previous = initial
    for k in range(trials):
        # Between trials the references may restart elsewhere (a new sign): ramp there within the speed limit,
        # outside any trial, so every trial keeps exactly its planned steps.
        lead_in = ramp(previous, references[k, 0], max_step)
        if len(lead_in) > 1:
            rows.append(lead_in[:-1])
            labels.append(np.full(len(lead_in) - 1, END_OF_BABBLING))
        rows.append(references[k])
        labels.append(np.full(steps, k))
        previous = references[k, -1]
    within = np.abs(np.diff(references, axis=1)).max() if steps > 1 else 0.0
    if within > max_step + tol:
        raise ValueError(
            f"babbling references move a joint {within:.3f} rad in one step; the speed limit allows {max_step:.3f}"
        )
    back = ramp(flat[-1], initial, max_step)
    rows.append(back)
    labels.append(np.full(len(back), END_OF_BABBLING))
    return BabblingPlan(
        tuple(joint_names),
        np.vstack(rows),
        np.concatenate(labels).astype(np.int64),
        float(period_s),
        initial,
    )


def babbling_joints(joints: Sequence[str], robot: RobotDescription) -> tuple[tuple[str, ...], np.ndarray]:
    """The joints to babble and their software limits.

    Parameters
    ----------
    joints : sequence of str
        Joint names; empty names are ignored, and none at all means every joint of ``robot`` by servo id.
    robot : RobotDescription
        Joint names and software limits.

    Returns
    -------
    names : tuple of str
    limits : (n, 2) array
        [min, max] per joint, rad.

    Raises
    ------
    ValueError
        For an unknown joint (listing the robot's) or a joint listed twice.
    """
    by_name = {j.name: j for j in robot.joints}
    names = [n for n in joints if n] or [j.name for j in sorted(robot.joints, key=lambda j: j.servo_id)]
    unknown = [n for n in names if n not in by_name]
    if unknown:
        raise ValueError(f"unknown joint(s) {', '.join(unknown)}; the robot has {', '.join(by_name)}")
    if len(set(names)) != len(names):
        raise ValueError(f"a joint is listed twice in {names}")
    return tuple(names), np.array([[by_name[n].min, by_name[n].max] for n in names])


@dataclass(frozen=True)
class BabblingTick:
    """What one tick of :class:`BabblingRun` asks to be sent, in this order.

    Attributes
    ----------
    marker : int or None
        A trial id for ``babble/trial`` (:data:`END_OF_BABBLING` ends a trial without starting another).
    milestone : str or None
        Progress text (``trial 3/20, ETA 40 s wall``, ``babbling done; ...``, ``back at the initial pose ...``).
    row : int or None
        The plan row to send on ``joint_commands``.
    finished : bool
        The session is over and the robot is back at rest (``babble/done``).
    """

    marker: int | None = None
    milestone: str | None = None
    row: int | None = None
    finished: bool = False


class BabblingRun:
    """Plays a :class:`BabblingPlan` on the caller's clock, one row every ``plan.period_s``.

    Row k is due at ``t0 + k * period`` from the first tick ``t0`` at or after ``begin_ns``. A tick sends
    the newest due row, so a late tick (a loaded machine) never stretches the schedule; a row overtaken by
    the next one before any tick came is skipped and counted (rows are at most the speed limit times the
    period apart, so the jump stays bounded). Tick a few times per period to send every row on time.

    Parameters
    ----------
    plan : BabblingPlan
    begin_ns : int
        Earliest time of the first row (ns, the caller's clock: sim time under ``use_sim_time``).
    wall : callable
        Wall clock (s) for the milestones' ETA and duration; default :func:`time.monotonic`.
    """

    def __init__(self, plan: BabblingPlan, begin_ns: int, *, wall: Callable[[], float] = time.monotonic) -> None:
        self.plan = plan
        self._begin_ns = int(begin_ns)
        self._period_ns = round(plan.period_s * 1e9)
        self._wall = wall
        self._t0_ns: int | None = None
        self._wall_start = 0.0
        self._last_row = -1
        self._trial = END_OF_BABBLING
        self.skipped = 0
        self.finished = False

    def tick(self, now_ns: int) -> BabblingTick:
        """What to send at ``now_ns`` (nothing once :attr:`finished`)."""
        if self.finished:
            return BabblingTick()
        if self._t0_ns is None:
            if now_ns < self._begin_ns:
                return BabblingTick()
            self._t0_ns = now_ns
            self._wall_start = self._wall()
        row = (now_ns - self._t0_ns) // self._period_ns
        if row <= self._last_row:
            return BabblingTick()
        if row >= len(self.plan):
            return self._finish()
        self.skipped += row - self._last_row - 1
        self._last_row = row
        trial = int(self.plan.trial[row])
        marker = milestone = None
        # A trial starts at its first row and ends at the next trial or at the first row outside any trial.
        if trial != self._trial and (trial >= 0 or self._trial >= 0):
            marker, milestone = trial, self._milestone(trial)
        self._trial = trial
        return BabblingTick(marker=marker, milestone=milestone, row=int(row))

    def _milestone(self, trial: int) -> str | None:
        plan = self.plan
        if trial < 0:
            if self._trial == plan.trials - 1:
                return f"babbling done; returning to the initial pose ({len(plan) - self._last_row} steps)"
            return None
        elapsed = self._wall() - self._wall_start
        done_rows = self._last_row
        eta = elapsed / done_rows * (len(plan) - done_rows) if done_rows > 0 else math.nan
        eta_text = f", ETA {eta:.0f} s wall" if math.isfinite(eta) else ""
        return f"trial {trial + 1}/{plan.trials}{eta_text}"

    def _finish(self) -> BabblingTick:
        marker = None
        if self._trial >= 0:
            # The plan ended inside a trial (no ramp back was needed): that trial ends now.
            marker = self._trial = END_OF_BABBLING
        self.finished = True
        skipped = f", {self.skipped} step(s) skipped (ticks came late)" if self.skipped else ""
        text = f"back at the initial pose after {self._wall() - self._wall_start:.1f} s wall{skipped}"
        return BabblingTick(marker=marker, milestone=text, finished=True)
