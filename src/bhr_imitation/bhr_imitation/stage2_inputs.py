"""What stage 3 takes from a run folder: stage 2's models, limit points, limits and explored samples.

:func:`load_stage2` reads ``ponnet_inverse.*`` (and ``ponnet_forward.*``), ``limit_points.yaml``, ``limits.yaml``
(else the robot description's software limits), the explored samples (``exploration_samples.csv``,
``ponnet_validation.csv``), which explored poses lost which hand (``visibility.csv``: each hand's visibility model
is fitted here, over the limb that moves it) and, with the arms decoupled, stage 1's limbs; a missing file is one
:class:`~bhr_imitation.features.ImitationError` saying to run stage 2 first. See docs/design.md, "Stage 3: imitation".
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bhr_imitation.arms import ArmAssignment, assign_arms, read_limbs
from bhr_imitation.features import COLOURS, FEATURES, ImitationError
from bhr_imitation.refine import HIDDEN_WEIGHT, SEEN_WEIGHT, SIZE_WEIGHT, PonnetInverseModel

__all__ = ["FORWARD_FILES", "SAMPLE_FILES", "STAGE2_FILES", "Stage2Model", "load_stage2", "planned_hidden_steps"]


#: Files of a run folder that stage 3 needs (and the forward model when the inverse is refined).
STAGE2_FILES = ("ponnet_inverse.json", "ponnet_inverse.safetensors", "limit_points.yaml")
FORWARD_FILES = ("ponnet_forward.json", "ponnet_forward.safetensors")


#: Joint samples drawn from the forward model's training statistics when ponnet_validation.csv is absent.
SENSITIVITY_SAMPLES = 256


@dataclass(frozen=True)
class Stage2Model:
    """What stage 3 takes from a run folder; see :func:`load_stage2`.

    Attributes
    ----------
    run_dir
        The folder read.
    inverse
        The inverse model (joints clamped to :attr:`lower` / :attr:`upper`).
    robot_points
        (8, 3) the robot's limit points ``[x, y, s]`` (px) in :data:`bhr_learning.stage2.limit_points.LIMIT_POINT_NAMES`
        order.
    lower, upper
        Joint limits used (rad), in :attr:`inverse` joint order.
    limits_source
        ``"limits.yaml (learned)"`` or ``"robot description"``.
    workspace_samples
        (right (N, 3), left (N, 3)) observed marker samples from ``ponnet_validation.csv``, or None.
    arms
        Which limb drives which hand (:func:`assign_arms`), or None when the arms are not decoupled.
    visibility
        What dtw.json's ``visibility`` says: where the model came from, its weight and each hand's
        :meth:`~bhr_learning.stage2.visibility.HandVisibility.summary` (or why there is none).
    """

    run_dir: Path
    inverse: PonnetInverseModel
    robot_points: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    limits_source: str
    workspace_samples: tuple[np.ndarray, np.ndarray] | None
    arms: ArmAssignment | None = None
    visibility: dict[str, Any] | None = None


def check_stage2_outputs(run_dir: Path, names: Sequence[str] | None = None) -> None:
    """Raise :class:`ImitationError` naming what is missing unless ``run_dir`` holds every stage-2 file ``names``.

    ``names`` defaults to every file stage 3 reads with refinement on (the imitator's default), so a command can
    check a run folder before it starts a graph.
    """
    names = STAGE2_FILES + FORWARD_FILES if names is None else names
    if not run_dir.is_dir():
        raise ImitationError(f"run folder {run_dir} does not exist; run stage 2 first (bhr demo --stage 2)")
    missing = [n for n in names if not (run_dir / n).is_file()]
    if missing:
        raise ImitationError(
            f"{run_dir}: missing stage-2 output {', '.join(missing)}; run stage 2 first "
            "(bhr demo --stage 2, or learner stage2 --bag BAG --out DIR)"
        )


def load_stage2(
    run_dir: str | os.PathLike[str],
    *,
    robot_description: str | os.PathLike[str] | None = None,
    refine_steps: int = 200,
    smoothness: float = 0.1,
    seed: int = 0,
    decouple_arms: bool = True,
    size_weight: float = SIZE_WEIGHT,
    seen_weight: float = SEEN_WEIGHT,
    hidden_weight: float = HIDDEN_WEIGHT,
) -> Stage2Model:
    """Load a run folder's stage-2 outputs (see this module's docstring).

    Parameters
    ----------
    run_dir
        Folder holding ``ponnet_inverse.*``, ``limit_points.yaml`` (and ``ponnet_forward.*`` when
        ``refine_steps > 0``; ``limits.yaml`` and ``ponnet_validation.csv`` when present).
    robot_description
        Robot description for the software limits when ``limits.yaml`` is absent (default config/robot.yaml).
    refine_steps, smoothness, seed, size_weight, seen_weight
        See :class:`PonnetInverseModel`; the seen poses are ``exploration_samples.csv``'s joints (else
        ``ponnet_validation.csv``'s; neither: no seen-pose term).
    hidden_weight
        Weight of the visibility term (:class:`PonnetInverseModel`); the model is fitted per hand on
        ``visibility.csv`` over the joints of the limb that drives it (all joints with the arms coupled). A run
        folder without ``visibility.csv`` (made before stage 2 wrote it) has no visibility term; dtw.json says so.
        With weight 0 (or no refinement) the model is fitted but plans nothing: dtw.json still says what it
        expected of each plan.
    decouple_arms
        Find the limbs (:func:`read_limbs`: stage 1's ``body_schema.yaml``, else the robot description's arms)
        and which marker each drives (:func:`assign_arms`), and imitate with the arms decoupled (needs
        ``ponnet_forward.*``); False = the coupled inverse.

    Raises
    ------
    ImitationError
        A file is missing (named, with "run stage 2 first"), damaged or does not fit the others.
    """
    from bhr_driver.robot_model import RobotDescription, RobotDescriptionError
    from bhr_learning.stage2.limit_points import read_limit_points
    from bhr_learning.stage2.limits import LimitsError, read_limits
    from bhr_learning.stage2.ponnet import Ponnet
    from bhr_learning.stage2.ponnet_files import PonnetFileError

    run = Path(run_dir)
    need_forward = bool(refine_steps) or decouple_arms
    check_stage2_outputs(run, STAGE2_FILES + (FORWARD_FILES if need_forward else ()))
    try:
        inverse = Ponnet.load(run / "ponnet_inverse")
        forward = Ponnet.load(run / "ponnet_forward") if need_forward else None
        robot_points = read_limit_points(run / "limit_points.yaml")
    except (PonnetFileError, LimitsError) as exc:
        raise ImitationError(str(exc)) from None
    names = list(inverse.output_names)
    if forward is not None and list(forward.input_names) != names:
        raise ImitationError(
            f"{run}: PONNET forward takes {list(forward.input_names)}, but the inverse commands {names}"
        )
    robot = None
    if decouple_arms or not (run / "limits.yaml").is_file():
        try:
            robot = RobotDescription.load(robot_description or None)
        except (OSError, RobotDescriptionError) as exc:
            raise ImitationError(str(exc)) from None
    limits_path = run / "limits.yaml"
    if limits_path.is_file():
        try:
            learned = read_limits(limits_path)
        except LimitsError as exc:
            raise ImitationError(str(exc)) from None
        missing = [n for n in names if n not in learned.names]
        if missing:
            raise ImitationError(f"{limits_path}: no limits for joint(s) {', '.join(missing)} of the PONNET inverse")
        lower_all, upper_all = learned.explore_bounds()
        order = [learned.names.index(n) for n in names]
        lower, upper, source = lower_all[order], upper_all[order], "limits.yaml (learned)"
    else:
        by_name = {j.name: j for j in robot.joints}
        missing = [n for n in names if n not in by_name]
        if missing:
            raise ImitationError(f"the robot description has no joint(s) {', '.join(missing)} of the PONNET inverse")
        lower = np.array([by_name[n].min for n in names])
        upper = np.array([by_name[n].max for n in names])
        source = "robot description"
    arms = None
    if decouple_arms:
        limbs, limbs_source = read_limbs(run, robot, names)
        samples, observed, samples_source = _joint_samples(run, forward, lower, upper, seed)
        arms = assign_arms(
            forward, limbs, samples, source=limbs_source, samples_source=samples_source, observed=observed
        )
    hands, visibility = _visibility(run, names, arms, hidden_weight if refine_steps else 0.0)  # used if refined
    model = PonnetInverseModel(
        inverse,
        lower,
        upper,
        forward=forward,
        refine_steps=refine_steps,
        smoothness=smoothness,
        seed=seed,
        arms=arms,
        size_weight=size_weight,
        seen=_seen_poses(run, names),
        seen_weight=seen_weight,
        visibility=hands,
        hidden_weight=hidden_weight,
    )
    return Stage2Model(run, model, robot_points, lower, upper, source, _workspace_samples(run), arms, visibility)


def _visibility(
    run: Path, names: Sequence[str], arms: ArmAssignment | None, weight: float
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Each hand's visibility model from ``visibility.csv`` (none without the file), and dtw.json's record of it.

    With ``weight`` 0 the model is still fitted, so dtw.json says what it expected of plans it did not shape."""
    from bhr_learning.stage2.visibility import VISIBILITY_FILE, VisibilityError, fit_hand_visibility, read_visibility

    path = run / VISIBILITY_FILE
    if not path.is_file():
        return {}, {"source": f"none: {path} is missing (a run folder from before stage 2 wrote it)", "weight": 0.0}
    try:
        data = read_visibility(path)
        missing = [n for n in names if n not in data.joint_names]
        if missing:
            raise VisibilityError(f"{path}: no column for joint(s) {', '.join(missing)} of the PONNET inverse")
        hands = {
            colour: fit_hand_visibility(data, colour, list(arms.joints_of(colour)) if arms else list(names))
            for colour in COLOURS
            if colour in data.colours
        }
    except VisibilityError as exc:
        raise ImitationError(str(exc)) from None
    summary = {"source": f"{VISIBILITY_FILE} (stage 2)", "weight": weight, **data.counts()}
    summary["hands"] = {colour: hand.summary() for colour, hand in hands.items()}
    return hands, summary


#: Files with explored samples (joints + features), most rows first.
SAMPLE_FILES = ("exploration_samples.csv", "ponnet_validation.csv")


def _sample_rows(run: Path, columns: Sequence[str]) -> tuple[np.ndarray, str] | None:
    """Finite rows of ``columns`` from the first of :data:`SAMPLE_FILES` that has them all, or None."""
    for name in SAMPLE_FILES:
        path = run / name
        if not path.is_file():
            continue
        try:
            with path.open(encoding="utf-8") as handle:
                header = handle.readline().strip().split(",")
            if not all(c in header for c in columns):
                continue
            rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)[:, [header.index(c) for c in columns]]
        except (OSError, ValueError, IndexError) as exc:
            raise ImitationError(f"{path}: cannot read the explored samples ({exc})") from None
        return rows[np.isfinite(rows).all(axis=1)], name
    return None


def _seen_poses(run: Path, names: Sequence[str]) -> np.ndarray | None:
    found = _sample_rows(run, names)
    return found[0] if found is not None and len(found[0]) else None


def _joint_samples(
    run: Path, forward: Any, lower: np.ndarray, upper: np.ndarray, seed: int
) -> tuple[np.ndarray, np.ndarray | None, str]:
    """Explored samples for :func:`assign_arms`: ``(joints, observed features or None, description)``.

    ``exploration_samples.csv``'s (else ``ponnet_validation.csv``'s) joints and marker features when it has
    them for at least 4 rows per fitted coefficient (joints + intercept); else :data:`SENSITIVITY_SAMPLES`
    poses drawn (seeded) from a normal distribution with the forward model's training mean and standard
    deviation per joint, clipped to the limits, without features (the forward model's Jacobian is used).
    """
    names = list(forward.input_names)
    found = _sample_rows(run, [*names, *FEATURES])
    if found is not None and len(found[0]) >= 4 * (len(names) + 1):
        rows, name = found
        return rows[:, : len(names)], rows[:, len(names) :], f"{len(rows)} explored samples of {name}"
    rng = np.random.default_rng(seed)
    drawn = rng.normal(forward.input_mean, forward.input_std, size=(SENSITIVITY_SAMPLES, len(names)))
    source = f"{SENSITIVITY_SAMPLES} poses drawn from PONNET forward's training statistics"
    return np.clip(drawn, lower, upper), None, source


def _workspace_samples(run: Path) -> tuple[np.ndarray, np.ndarray] | None:
    path = run / "ponnet_validation.csv"
    if not path.is_file():
        return None
    try:
        with path.open(encoding="utf-8") as handle:
            header = handle.readline().strip().split(",")
        rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        columns = [header.index(f) for f in FEATURES]
    except (OSError, ValueError) as exc:
        raise ImitationError(f"{path}: cannot read the observed marker features ({exc})") from None
    features = rows[:, columns]
    features = features[np.isfinite(features).all(axis=1)]
    if len(features) < 4:
        return None  # too few to bound a workspace: fall back to the limit points
    return features[:, :3], features[:, 3:]


def planned_hidden_steps(stage2: Stage2Model, plans: Sequence[Any], labels: Sequence[str]) -> dict[str, dict[str, int]]:
    """Per motion and colour, the planned steps at which the visibility model expects that hand hidden
    (logit P(hidden) > :data:`~bhr_imitation.refine.HIDDEN_LOGIT`); empty without a visibility model."""
    from bhr_imitation.refine import HIDDEN_LOGIT

    hands = getattr(stage2.inverse, "visibility", None)  # an inverse model other than PONNET's has none
    if not hands:
        return {}
    return {
        label: {
            colour: int((hand.hidden_logit(plan.joint_angles, plan.joint_names) > HIDDEN_LOGIT).sum())
            for colour, hand in hands.items()
        }
        for label, plan in zip(labels, plans, strict=True)
    }
