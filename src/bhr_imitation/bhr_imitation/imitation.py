"""Stage 3 imitation, ROS-free: from stage 2's outputs and BVH files to joint commands, then to Table 3.

The ``imitator`` node (:mod:`bhr_imitation.imitator_node`) is a thin edge around this module:

1. :func:`load_stage2` reads a run folder's stage-2 outputs: PONNET's inverse (``ponnet_inverse.*``, and the
   forward model ``ponnet_forward.*`` for the refinement below), the robot's 8 limit points
   (``limit_points.yaml``), the learned joint limits (``limits.yaml``; without it the robot description's
   software limits) and, when present, ``ponnet_validation.csv`` (observed marker features of held-out
   exploration frames: a sample of where the robot's hands can be). A missing file is one
   :class:`ImitationError` naming it and saying to run stage 2 first. With the arms decoupled (default) it
   also reads stage 1's limbs (``body_schema.yaml``, :func:`read_limbs`) and finds which limb drives which
   marker (:func:`assign_arms`).
2. :func:`read_demonstrations` parses each BVH file and takes both hands in the actor's view at the control
   period (:mod:`bhr_imitation.hands`); any problem is one :class:`ImitationError` naming the file.
3. :func:`prepare_imitation` takes the human's 8 limit points from ALL demonstrations together (a single lift
   has one still hand whose extremes coincide), fits the retargeting once
   (:func:`bhr_imitation.retarget.fit_retargeting`, residual reported) and plans every motion
   (:func:`bhr_imitation.retarget.plan_imitation`): targets clamped into the workspace (counted), joint angles
   from the inverse model (clamped to the limits, counted).
4. :func:`executed_trajectory` turns the timestamped marker observations into the robot's executed trajectory
   per control step (the nearest frame within a tolerance; steps whose marker was lost are counted and
   interpolated, never dropped silently), and :func:`score_imitation` builds the Table-3 matrix, robot
   motions (rows) against human demonstrations (columns), with :func:`bhr_imitation.dtw.dtw_matrix`.
5. :func:`write_results` writes ``dtw.csv``, ``dtw.json``, ``trajectory_<label>.csv`` per motion and the
   study's Figures 35-37 (``figure35.png``, ``figure36.png``, ``figure37.png``).

Decisions (measured on the simulated robot; see docs/design.md):

- **What the robot is compared with**: the retargeted targets the robot was asked to reach (the human's hand
  trajectories mapped into the robot's camera view, smoothed and clamped), not the human's own trajectory in
  the actor's view. Both sides are then marker features in one frame and one unit (image px), so one
  normalisation treats them alike, and the score measures how well the robot executed the demonstration it
  was given; what retargeting itself lost is reported beside it (residual, clamped counts).
- **Normalisation**: every axis centred, and all six divided by ONE scale (the root mean square of the axes'
  standard deviations), pooled over every robot and human series of the matrix (``normalisation="common"``,
  ``scope="pooled"``). All six features are image pixels of one camera, so a pixel counts the same on every
  axis: per-axis z-scores divided the size axes by their spread of 1.3-3.7 px (against 33-54 px for x and y),
  which made a few pixels of size error, noise for the tracker and the forward model alike, weigh like
  100 px of position and decide the matrix (offline replays of six real demo run folders: per-axis z-scores
  passed Table 3 in 3 of 6, one scale in 6 of 6; see docs/design.md). A still hand stays still next to a
  moving one, and the normalised trajectories are what Figures 35-37 show. ``normalisation="zscore"`` (the
  earlier per-axis rule) and ``scope="series"`` (shape only) remain available; dtw.json carries the matrix of
  both scopes.
- **View tilt** (``view_tilt_deg``, default :data:`VIEW_TILT_DEG` = 60): the actor's view looks down at the
  hands (:mod:`bhr_imitation.hands`). Seen straight ahead, a push or pull at chest height only changes the
  hand's size, and the robot's arm cannot change its hand's size at a fixed image position (its reachable
  sizes there span about 3 px), so push and pull became movements of 10-30 px that the robot's tracking errors
  hid. The robot's head camera looks down at its hands, and sees a hand that reaches forward rise in the
  image; tilting the actor's view the same way gives the human's forward movement the same image direction.
  The more it looks down, the more a push and a pull differ in y, and the less a raised hand does: offline
  replays (``python -m bhr_ws.replay``) of twelve real demo run folders with the generated demonstrations,
  and of four of them with the real raise-left / raise-right / wave-right clips (Table 3 held in; smallest
  margin per folder, min / median): 45 deg 11 of 12 (-0.11 / 0.39), real 4 of 4 (0.44 / 1.17); 60 deg 12 of
  12 (0.03 / 0.77), real 4 of 4 (0.29 / 0.93); 75 deg 12 of 12 (0.42 / 1.35), real 4 of 4 (0.14 / 0.25);
  90 deg 12 of 12, real 2 of 4. 60 and 75 deg held both sets everywhere; 60 keeps the real clips' margins
  near those at 45 deg (a raised hand still rises by half its height in the view), hence the default.
- **Size map**: the 8 limit points are the extremes of x and y, so their sizes say nothing about how near
  the hands come: fitted on them, a push (whose hands mostly move in depth) maps to an almost constant size
  (measured gain 0.5 px over the human's whole size range). ``size_map="local"`` (default) asks, at each step,
  for the human's size (as a fraction of that hand's range over all demonstrations) within the band of sizes the
  robot's hand showed near the step's target (x, y) (:func:`_plan_local_sizes`): an arm reaches only a band of
  depths at a given image position, and a global size asked where it is unreachable made the refinement trade
  100+ px of y for a few px of size. Offline replays of three real demo run folders (before the view tilt
  and the common scale): the lifts' margins rose from -0.06..0.12 to 0.09..0.33 (lift-left) and 0.12..0.33 to
  0.71..1.12 (lift-right); push and pull stayed within the noise, as with the global map. ``size_map="range"`` maps the
  human's size range over all demonstrations onto the 5th..95th percentile of the robot's observed sizes
  (``ponnet_validation.csv``; the limit points' sizes when it is absent); ``"limit_points"`` is the fit on
  the 8 points. x and y always use the study's affine fit of the 8 limit points.
- **Workspace**: each hand's bounding box of the observed exploration samples when ``ponnet_validation.csv``
  exists (else of its 4 limit points, which bound x and y but not the size).
- **Inverse refinement** (``refine_steps``): PONNET's inverse averages the two elbow branches of an arm
  (docs: 27-40 px through the world with a quickly trained model), so its joints are refined by gradient
  steps through PONNET's forward model: the features the forward model predicts for the joints are pulled
  toward the targets, the joints kept inside the limits (a sigmoid parametrisation) and smooth in time (a
  penalty on step-to-step change). 0 steps = the study's plain inverse. The size errors weigh
  ``size_weight`` = 0.1 of the x and y errors (in the forward model's z-units): at a given image position the
  arm reaches only a narrow band of sizes, and with equal weights an unreachable size made the refinement move
  the hand 60 px away from the asked position (a real run's push) to gain a few px of size.
- **Decoupled arms** (``decouple_arms``, default on): PONNET's inverse and forward are fully connected, so one
  hand's target moved the other arm (real ``bhr demo`` run, lift-right: a constant green target, yet the left
  elbow swung 1.44 -> 0.92 -> 1.56 rad and hid the left hand for 15 steps), and the refinement pushed joints
  to where stage 2 never saw the hand. Each hand's target now sets only its own limb's joints: the inverse is
  evaluated with the other hand's features at their explored mean (the inverse's training mean) and only that
  limb's outputs are kept; the refinement predicts each hand's features with the other joints held, so a
  hand's error moves only its limb; joints of no hand's limb are held at the explored mean. The limbs are
  stage 1's body schema (motor ids -> joints through the robot description's ``servo_id``) when the run
  folder has ``body_schema.yaml``, else the robot description's arms. Which limb drives which marker is not
  assumed: :func:`observed_sensitivity` fits the observed marker features of the explored samples
  (``exploration_samples.csv``, else ``ponnet_validation.csv``) linearly on all joints at once, and the
  one-to-one marker -> limb assignment with the larger summed effect wins if it beats the other by
  :data:`ASSIGNMENT_MARGIN` (:func:`choose_drives`). Without samples, PONNET forward's autograd Jacobian
  (:func:`limb_sensitivity`) at poses drawn from its training statistics stands in. The Jacobian came first
  and failed a real run (seed 2: the right arm credited with more effect on the left hand, 3.03 vs 2.83,
  stage 3 stopped): the explorer moves every joint at once along straight segments, so along the data the
  model cannot tell one joint's effect from another's. The linear fit over all segments separates the arms in
  every run folder measured (seven, 415-649 samples: own arm 1.31-1.72, other arm 0.18-0.41, the right
  assignment's summed effect 4.0-8.5 times the other's). That the
  learned forward model credits the other arm with a large effect at all is why the coupling is cut by
  structure rather than left for the models to sort out.
- **Rehearsal** (the imitator's ``rehearse_lost_fraction``, default 0.5, and ``rehearsal_rounds``, default
  :data:`REHEARSAL_ROUNDS` = 1): a motion in which a hand was lost for more than that fraction of its steps
  is planned again with the refinement kept :data:`AVOID_RADIUS` away from every pose where that hand was
  lost so far (:func:`to_rehearse`, :func:`lost_poses`, :attr:`PonnetInverseModel.avoid`) and performed
  again; with ``rehearsal_rounds`` > 1 a repeat that still loses a hand that long is rehearsed again. The
  last repeat is what is scored, and dtw.json's ``rehearsal`` names the motions with their lost steps in
  every replaced pass. The robot cannot know beforehand that a pose hides its hand behind its own upper arm
  (those poses lie within 7 % of poses where stage 2 saw the hands), but it sees it happen. A real run (seed
  2) lost both hands through push and pull (104 of 104 steps) and failed Table 3 (margins -0.23 / -0.10);
  rehearsed, 33 steps were lost and Table 3 held (0.17 / 0.20). Another (seed 0, from a fresh clone) lost the
  right hand through 13 of 23 steps of pull and 15 of the repeat (poses near the first ones hid it behind the
  forearm too) and missed Table 3 (pull margin -0.38). Offline (``python -m bhr_ws.replay``) a second round
  fixed it (-0.39 -> 0.04; thirteen run folders 13 of 13 held against 12 of 13; the real clips 8 of 8 either
  way), but through the node graph it did not (-0.26, 13 red steps lost), so one round stays the default.
  A lower fraction (0.3) or a larger radius (0.25) lost fewer steps offline but cost the real clips (Table 3
  held in 3-5 of 6 folders).
- **Seen poses** (``seen_weight``, default 10): the refinement pays for moving a limb further than 5 % of its
  joints' ranges from the nearest pose where stage 2 saw the hands (``exploration_samples.csv``): there the
  forward model was fitted, and a hand hidden behind the robot's own upper arm never entered its training
  data. Offline replays of five real run folders: lost-marker steps 108 -> 83 (one folder's push 13 -> 0),
  smallest margins 0.47 / 0.31 / 0.24 / 0.98 / 0.17 -> 0.36 / 0.41 / 0.22 / 0.51 / 0.20 (Table 3 held in all
  five either way).
  Measured (offline replay of a real demo run folder: plan, render the commanded poses with the sit renderer,
  real MarkerTracker, score; margin = smallest off-diagonal of the row and column over the diagonal, - 1):
  coupled margins -0.09 / 0.06 / -0.18 / 0.09 (push / pull / lift-left / lift-right, fails); decoupled with
  the explored mean held 0.12 / 0.13 / 0.12 / 0.31 (passes); decoupled but each limb taken from the inverse
  of the FULL target and the other limb held at those values in the refinement 0.02 / 0.07 / -0.16 / 0.26
  (fails: lift-left's green error 121 px) - hence the explored mean. The real ``bhr demo --stage 3`` on a copy
  of that run: diagonal 1.95 / 1.84 / 2.56 / 2.43, margins 0.05 / 0.12 / 0.10 / 0.23, every diagonal the
  minimum; lost-marker steps fell from 14-17 per hand in push/pull to at most 4.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bhr_imitation.bvh import UNIT_SCALES, BvhError, read_bvh
from bhr_imitation.dtw import NORMALISATIONS, SCOPES, dtw, dtw_matrix, normalise
from bhr_imitation.hands import DEFAULT_PERIOD_S, HandError, HandTrajectories, hand_trajectories
from bhr_imitation.retarget import (
    HandWorkspace,
    ImitationPlan,
    RetargetError,
    Retargeting,
    fit_linear_1d,
    fit_retargeting,
    plan_imitation,
    smooth,
)
from bhr_learning.stage2.limit_points import limit_points

__all__ = [
    "ASSIGNMENT_MARGIN",
    "AVOID_RADIUS",
    "AVOID_WEIGHT",
    "BODY_SCHEMA_FILE",
    "COLOURS",
    "FEATURES",
    "FIGURES",
    "SEEN_WEIGHT",
    "SIZE_MAPS",
    "SIZE_WEIGHT",
    "STUDY_TABLE3",
    "VIEW_TILT_DEG",
    "ArmAssignment",
    "Demonstration",
    "ExecutedTrajectory",
    "ImitationError",
    "ImitationScores",
    "MarkerLog",
    "PonnetInverseModel",
    "Preparation",
    "Stage2Model",
    "assign_arms",
    "choose_drives",
    "command_velocities",
    "executed_trajectory",
    "figure_groups",
    "limb_sensitivity",
    "load_stage2",
    "lost_poses",
    "motion_labels",
    "observed_sensitivity",
    "plot_figures",
    "prepare_imitation",
    "read_demonstrations",
    "read_limbs",
    "rehearsal_plans",
    "score_imitation",
    "table3_checks",
    "table3_margins",
    "to_rehearse",
    "write_results",
]

#: PONNET's feature order: red marker = right hand, green = left hand.
FEATURES = ("x_red", "y_red", "s_red", "x_green", "y_green", "s_green")
COLOURS = ("red", "green")
SIZE_MAPS = ("local", "range", "limit_points")
#: The study's Figures 35-37 (push, pull, lift) for the four standard motions.
FIGURES = {"figure35": ("push",), "figure36": ("pull",), "figure37": ("lift-left", "lift-right")}
#: The study's Table 3: DTW of the robot's motions (rows) against the human's (columns).
STUDY_TABLE3: dict[str, Any] = {
    "labels": ["push", "pull", "lift-left", "lift-right"],
    "diagonal": {"push": 1.22, "pull": 1.60, "lift-left": 1.62, "lift-right": 2.69},
    "off_diagonal_range": [3.28, 9.12],
}
#: Files of a run folder that stage 3 needs (and the forward model when the inverse is refined).
STAGE2_FILES = ("ponnet_inverse.json", "ponnet_inverse.safetensors", "limit_points.yaml")
FORWARD_FILES = ("ponnet_forward.json", "ponnet_forward.safetensors")
#: Stage 1's output: which motors form which limb (used when present; else the robot description's arms).
BODY_SCHEMA_FILE = "body_schema.yaml"
#: Joint samples drawn from the forward model's training statistics when ponnet_validation.csv is absent.
SENSITIVITY_SAMPLES = 256
#: Percentiles of the robot's observed sizes that the human's size range maps onto (``size_map="range"``).
SIZE_PERCENTILES = (5.0, 95.0)
#: How far the actor's view looks down (degrees; see the module docstring, "View tilt").
VIEW_TILT_DEG = 60.0
#: Weight of the size errors against x and y in the inverse's refinement (see "Inverse refinement").
SIZE_WEIGHT = 0.1
#: The refinement keeps each limb within this distance (a fraction of the joints' ranges, Euclidean over the
#: limb's joints) of a pose where stage 2 saw the hands, with this weight (see "Seen poses").
SEEN_RADIUS = 0.05
SEEN_WEIGHT = 10.0
#: After a rehearsal, the refinement keeps each limb this far (same units) from poses where its hand was lost,
#: with this weight (see "Rehearsal").
AVOID_RADIUS = 0.15
AVOID_WEIGHT = 100.0
#: Rehearsals at most; with more than one, a repeat still losing a hand is rehearsed again (see "Rehearsal").
REHEARSAL_ROUNDS = 1


class ImitationError(RuntimeError):
    """Stage 3 cannot go on (a missing stage-2 file, a bad BVH file, a marker never seen); one clear message."""


# -- stage 2's outputs ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ArmAssignment:
    """Which joints move which hand: stage 1's limbs, and the marker each of them drives.

    Attributes
    ----------
    limbs
        Joint names of each limb (stage 1's body schema, or the robot description's arms); only joints the
        PONNET inverse commands.
    source
        Where :attr:`limbs` came from: ``"body_schema.yaml (stage 1)"`` or ``"robot description arms"``.
    drives
        Colour (``"red"``, ``"green"``) -> index into :attr:`limbs` of the limb that moves that marker.
    sensitivity
        (2, L) RMS effect of each limb's joints on each marker's features (rows :data:`COLOURS`), in the forward
        model's z-scored units, over the explored samples; see :func:`limb_sensitivity`.
    samples
        How many joint samples the sensitivity was averaged over, and where they came from.
    """

    limbs: tuple[tuple[str, ...], ...]
    source: str
    drives: dict[str, int]
    sensitivity: np.ndarray
    samples: str

    def joints_of(self, colour: str) -> tuple[str, ...]:
        """The joints of the limb that drives ``colour``."""
        return self.limbs[self.drives[colour]]

    def to_dict(self) -> dict[str, Any]:
        """Plain values for dtw.json."""
        return {
            "source": self.source,
            "limbs": [list(limb) for limb in self.limbs],
            "drives": {c: list(self.joints_of(c)) for c in COLOURS},
            "sensitivity": {
                c: [round(float(v), 4) for v in row] for c, row in zip(COLOURS, self.sensitivity, strict=True)
            },
            "sensitivity_samples": self.samples,
        }


def read_limbs(
    run_dir: str | os.PathLike[str], robot: Any, joint_names: Sequence[str]
) -> tuple[tuple[tuple[str, ...], ...], str]:
    """The limbs as joint names: stage 1's ``body_schema.yaml`` in ``run_dir``, else the robot's arms.

    Parameters
    ----------
    run_dir
        The run folder; its ``body_schema.yaml`` (limbs as lists of motor ids) is used when it exists.
    robot : bhr_driver.robot_model.RobotDescription
        Maps motor ids to joint names (``JointSpec.servo_id``); its ``arms`` are the fallback.
    joint_names
        The joints the PONNET inverse commands; other joints of a limb are dropped, and so are limbs left
        empty.

    Raises
    ------
    ImitationError
        The body schema cannot be read, names a motor the robot does not have, or fewer than two limbs hold
        commanded joints (stage 3 needs one per hand).
    """
    from bhr_learning.stage1 import read_body_schema

    path = Path(run_dir) / BODY_SCHEMA_FILE
    commanded = set(joint_names)
    if path.is_file():
        try:
            schema = read_body_schema(path)
        except ValueError as exc:
            raise ImitationError(str(exc)) from None
        by_id = {j.servo_id: j.name for j in robot.joints}
        unknown = sorted({m for limb in schema["limbs"] for m in limb if m not in by_id})
        if unknown:
            raise ImitationError(f"{path}: motor id(s) {unknown} are not in the robot description")
        named = [[by_id[m] for m in limb] for limb in schema["limbs"]]
        source = f"{BODY_SCHEMA_FILE} (stage 1)"
    else:
        named = [list(arm.joints) for arm in robot.arms.values()]
        source = "robot description arms"
    limbs = tuple(tuple(n for n in limb if n in commanded) for limb in named)
    limbs = tuple(limb for limb in limbs if limb)
    if len(limbs) < 2:
        where = path if path.is_file() else "the robot description"
        raise ImitationError(
            f"{where}: {len(limbs)} limb(s) with joints of the PONNET inverse {list(joint_names)}; "
            "stage 3 needs one limb per hand"
        )
    return limbs, source


def limb_sensitivity(forward: Any, limbs: Sequence[Sequence[str]], samples: np.ndarray) -> np.ndarray:
    """RMS effect of each limb's joints on each marker's features, from the forward model's Jacobian.

    At every sample the Jacobian of PONNET forward is taken by autograd in the model's own normalised units
    (inputs and outputs z-scored by its training statistics, so pixels and sizes, and joints of different
    range, weigh alike); entry ``[c, l]`` is the root of the mean over samples of the sum of squares of the
    block (marker ``c``'s 3 features) x (limb ``l``'s joints).

    Parameters
    ----------
    forward : bhr_learning.ponnet.Ponnet
        Joint angles -> :data:`FEATURES` (any order).
    limbs
        Joint names of each limb (inputs of ``forward``).
    samples
        (N, J) joint angles in ``forward.input_names`` order (rad).

    Returns
    -------
    (2, L) array, rows :data:`COLOURS`.
    """
    import torch

    names = list(forward.input_names)
    outputs = list(forward.output_names)
    z = (np.asarray(samples, dtype=np.float64) - forward.input_mean) / forward.input_std
    inputs = torch.as_tensor(z, dtype=torch.float32).requires_grad_(True)
    network = copy_frozen(forward.network)
    predicted = network(inputs)
    jacobian = np.zeros((len(samples), len(FEATURES), len(names)))
    for k, feature in enumerate(FEATURES):
        # Samples are independent, so the gradient of the batch sum is each sample's Jacobian row.
        (grad,) = torch.autograd.grad(predicted[:, outputs.index(feature)].sum(), inputs, retain_graph=True)
        jacobian[:, k, :] = grad.numpy()
    effect = np.zeros((len(COLOURS), len(limbs)))
    for c in range(len(COLOURS)):
        for li, limb in enumerate(limbs):
            columns = [names.index(n) for n in limb]
            block = jacobian[:, 3 * c : 3 * c + 3, :][:, :, columns]
            effect[c, li] = math.sqrt(float(np.mean((block**2).sum(axis=(1, 2)))))
    return effect


def observed_sensitivity(
    limbs: Sequence[Sequence[str]], joint_names: Sequence[str], joints: np.ndarray, features: np.ndarray
) -> np.ndarray:
    """RMS effect of each limb's joints on each marker's features, from a linear fit to observed samples.

    Joints and features are standardised per column, every feature is fitted by least squares on all joints
    at once (plus an intercept), and entry ``[c, l]`` is the root of the sum of squares of the coefficient
    block (marker ``c``'s 3 features) x (limb ``l``'s joints): the same quantity as :func:`limb_sensitivity`
    for a linear model.

    Parameters
    ----------
    joints
        (N, J) joint angles in ``joint_names`` order.
    features
        (N, 6) observed marker features in :data:`FEATURES` order.

    Returns
    -------
    (2, L) array, rows :data:`COLOURS`.
    """
    q = np.asarray(joints, dtype=np.float64)
    y = np.asarray(features, dtype=np.float64)
    names = list(joint_names)

    def z(a: np.ndarray) -> np.ndarray:
        spread = a.std(axis=0)
        return (a - a.mean(axis=0)) / np.where(spread > 1e-12, spread, 1.0)

    design = np.column_stack([z(q), np.ones(len(q))])
    coef, *_ = np.linalg.lstsq(design, z(y), rcond=None)
    effect = np.zeros((len(COLOURS), len(limbs)))
    for c in range(len(COLOURS)):
        for li, limb in enumerate(limbs):
            block = coef[[names.index(n) for n in limb]][:, 3 * c : 3 * c + 3]
            effect[c, li] = math.sqrt(float((block**2).sum()))
    return effect


#: The best limb-to-marker assignment must beat the next one by this factor (summed effects), else ambiguous.
ASSIGNMENT_MARGIN = 1.2


def choose_drives(sensitivity: np.ndarray) -> tuple[dict[str, int], float]:
    """The one-to-one marker -> limb assignment with the largest summed effect, and its ratio to the next best.

    ``sensitivity`` is (2, L) (rows :data:`COLOURS`). The ratio is infinite when there is no other assignment.
    """
    import itertools

    effect = np.asarray(sensitivity, dtype=np.float64)
    totals = sorted(
        (
            (sum(effect[c, li] for c, li in enumerate(pick)), pick)
            for pick in itertools.permutations(range(effect.shape[1]), 2)
        ),
        reverse=True,
    )
    best, pick = totals[0]
    runner_up = totals[1][0] if len(totals) > 1 else 0.0
    ratio = best / runner_up if runner_up > 0 else math.inf
    return {colour: int(pick[c]) for c, colour in enumerate(COLOURS)}, float(ratio)


def assign_arms(
    forward: Any,
    limbs: Sequence[Sequence[str]],
    samples: np.ndarray,
    *,
    source: str,
    samples_source: str = "given",
    observed: np.ndarray | None = None,
) -> ArmAssignment:
    """Find which limb drives which marker: the one-to-one assignment with the larger effect (:func:`choose_drives`).

    The effects come from a linear fit to the observed marker ``features`` at the explored ``samples``
    (:func:`observed_sensitivity`) when ``observed`` ((N, 6), :data:`FEATURES` order, one row per sample) is
    given, else from PONNET forward's Jacobian at ``samples`` (:func:`limb_sensitivity`). The data come first:
    the explorer moves every joint at once along straight segments between poses, so along the data the
    forward model cannot tell one joint's effect from another's that moved with it; its Jacobian credited the
    right arm with more effect on the left hand than the left arm (a real run: green 3.03 vs 2.83), while a
    linear fit over the samples of all segments separates them (own arm 0.45-0.59, other 0.08-0.17, six runs).

    Raises
    ------
    ImitationError
        No assignment beats the other by :data:`ASSIGNMENT_MARGIN` (the data do not tell the hands apart).
    """
    if observed is not None:
        sensitivity = observed_sensitivity(limbs, forward.input_names, samples, observed)
        how = f"{samples_source}, linear fit"
    else:
        sensitivity = limb_sensitivity(forward, limbs, samples)
        how = f"{samples_source}, PONNET forward's Jacobian"
    drives, ratio = choose_drives(sensitivity)
    if ratio < ASSIGNMENT_MARGIN:
        raise ImitationError(
            f"cannot tell which limb moves which hand: RMS effect red {np.round(sensitivity[0], 3).tolist()}, green "
            f"{np.round(sensitivity[1], 3).tolist()} per limb {[list(limb) for limb in limbs]} ({how}); the best "
            f"assignment beats the other by only {ratio:.2f}x (need {ASSIGNMENT_MARGIN}x; decouple_arms:=false "
            "imitates with the coupled inverse)"
        )
    return ArmAssignment(tuple(tuple(limb) for limb in limbs), source, drives, sensitivity, how)


class PonnetInverseModel:
    """PONNET's inverse as an :class:`~bhr_imitation.retarget.InverseModel`: joints clamped to limits, refined.

    Parameters
    ----------
    inverse : bhr_learning.ponnet.Ponnet
        Marker features (:data:`FEATURES`, any column order) -> joint angles.
    lower, upper : (J,) arrays
        Joint limits in the inverse's output order (rad).
    forward : bhr_learning.ponnet.Ponnet, optional
        Joint angles -> features; needed when ``refine_steps > 0``.
    refine_steps : int
        Adam steps through the forward model (see the module docstring); 0 = the plain inverse, clamped.
    smoothness : float
        Weight of the step-to-step joint change (in units of each joint's range) against the feature error
        (z-scored by the forward model's statistics).
    size_weight : float
        Weight of each hand's size error against its x and y errors (1 = all three alike in z-scored units).
    seen : (N, J) array, optional
        Joint angles (inverse output order) of poses where stage 2 saw both hands; with ``seen_weight > 0`` the
        refinement pays ``seen_weight * max(0, d - seen_radius)**2`` per step and limb, ``d`` the limb's
        distance (in fractions of its joints' ranges) to the nearest seen pose.
    seen_radius, seen_weight : float
        See ``seen``.

    Attributes
    ----------
    avoid : dict, optional
        Colour -> (N, J) joint angles where that hand was lost (a rehearsal, :func:`lost_poses`); the
        refinement then pays ``AVOID_WEIGHT * max(0, AVOID_RADIUS - d)**2`` per step for the limb that drives
        it, ``d`` its distance to the nearest such pose. None (default) = nothing to avoid.
    seed : int
        Seeds torch inside the refinement (Adam itself is deterministic; kept for bit-for-bit repeats).
    arms : ArmAssignment, optional
        Decouple the arms (see the module docstring): each hand's target features set only the joints of the
        limb that drives it, through the inverse with the other hand's features at their explored mean and a
        refinement against that hand's features alone; every other joint is held at its explored mean (the
        inverse's training mean of the joints). None = the study's coupled inverse (all 6 features -> all
        joints).
    """

    def __init__(
        self,
        inverse: Any,
        lower: np.ndarray,
        upper: np.ndarray,
        *,
        forward: Any = None,
        refine_steps: int = 200,
        smoothness: float = 0.1,
        seed: int = 0,
        arms: ArmAssignment | None = None,
        size_weight: float = SIZE_WEIGHT,
        seen: np.ndarray | None = None,
        seen_radius: float = SEEN_RADIUS,
        seen_weight: float = SEEN_WEIGHT,
    ) -> None:
        if sorted(inverse.input_names) != sorted(FEATURES):
            raise ImitationError(f"the PONNET inverse takes {list(inverse.input_names)}, expected {list(FEATURES)}")
        self.inverse = inverse
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        if self.lower.shape != (len(inverse.output_names),) or not np.all(self.lower < self.upper):
            raise ImitationError(
                f"need one lower < upper limit per joint of the inverse ({len(inverse.output_names)}), "
                f"got {self.lower.tolist()} and {self.upper.tolist()}"
            )
        if refine_steps < 0:
            raise ValueError(f"refine_steps must be >= 0, got {refine_steps}")
        if not (math.isfinite(size_weight) and size_weight >= 0):
            raise ValueError(f"size_weight must be a number >= 0, got {size_weight}")
        self.size_weight = float(size_weight)
        if not (math.isfinite(seen_radius) and seen_radius >= 0 and math.isfinite(seen_weight) and seen_weight >= 0):
            raise ValueError(f"seen_radius and seen_weight must be numbers >= 0, got {seen_radius}, {seen_weight}")
        if seen is not None:
            seen = np.asarray(seen, dtype=np.float64)
            if seen.ndim != 2 or seen.shape[1] != len(inverse.output_names) or not len(seen):
                raise ImitationError(
                    f"seen poses: expected (N, {len(inverse.output_names)}) joint angles, got shape {seen.shape}"
                )
        self.seen = seen
        self.seen_radius, self.seen_weight = float(seen_radius), float(seen_weight)
        self.avoid: dict[str, np.ndarray] | None = None
        if refine_steps and forward is None:
            raise ImitationError("refining the inverse needs PONNET's forward model (ponnet_forward.*)")
        if forward is not None and (
            list(forward.input_names) != list(inverse.output_names) or sorted(forward.output_names) != sorted(FEATURES)
        ):
            raise ImitationError(
                f"PONNET's forward model maps {list(forward.input_names)} -> {list(forward.output_names)}, which does "
                f"not match the inverse {list(inverse.input_names)} -> {list(inverse.output_names)}"
            )
        self.forward = forward
        self.refine_steps = int(refine_steps)
        self.smoothness = float(smoothness)
        self.seed = int(seed)
        self._in_order = [FEATURES.index(n) for n in inverse.input_names]
        names = list(inverse.output_names)
        if arms is not None:
            unknown = [n for c in COLOURS for n in arms.joints_of(c) if n not in names]
            if unknown:
                raise ImitationError(f"arm joint(s) {unknown} are not joints of the PONNET inverse {names}")
        self.arms = arms
        #: Per colour, which joints (inverse output order) its limb owns.
        self._own = {c: np.array([n in arms.joints_of(c) for n in names]) for c in COLOURS} if arms else {}
        #: Held joint values (the explored mean) for joints no hand drives.
        self._hold = np.clip(np.asarray(inverse.output_mean, dtype=np.float64), self.lower, self.upper)
        #: Joint values the last :meth:`joint_angles` call clamped to the limits (before refinement).
        self.last_clamped = 0

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.inverse.output_names)

    def joint_angles(self, targets: np.ndarray) -> np.ndarray:
        """(N, 6) features in :data:`FEATURES` order -> (N, J) joint angles inside the limits (rad)."""
        targets = np.asarray(targets, dtype=np.float64)
        raw = self.inverse.predict(targets[:, self._in_order]) if self.arms is None else self._decoupled(targets)
        clamped = np.clip(raw, self.lower, self.upper)
        self.last_clamped = int(np.sum(np.abs(clamped - raw) > 1e-12))
        if self.refine_steps == 0 or len(targets) == 0:
            return clamped
        return self._refine(clamped, targets)

    def _decoupled(self, targets: np.ndarray) -> np.ndarray:
        """Each limb's joints from the inverse given its own hand's features, the other hand's at their mean."""
        result = np.tile(self._hold, (len(targets), 1))
        features = targets[:, self._in_order]
        for c, colour in enumerate(COLOURS):
            mine = np.array([FEATURES.index(n) // 3 == c for n in self.inverse.input_names])
            x = np.where(mine, features, np.asarray(self.inverse.input_mean, dtype=np.float64))
            if len(x):
                result[:, self._own[colour]] = self.inverse.predict(x)[:, self._own[colour]]
        return result

    def _refine(self, start: np.ndarray, targets: np.ndarray) -> np.ndarray:
        import torch

        fwd = self.forward
        out_order = [list(fwd.output_names).index(n) for n in FEATURES]

        def tensor(values: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(values, dtype=np.float32))

        lo, span = tensor(self.lower), tensor(self.upper - self.lower)
        in_mean, in_std = tensor(fwd.input_mean), tensor(fwd.input_std)
        out_mean, out_std = tensor(fwd.output_mean[out_order]), tensor(fwd.output_std[out_order])
        goal = (tensor(targets) - out_mean) / out_std
        weight = tensor([self.size_weight if f.startswith("s_") else 1.0 for f in FEATURES])
        hold = tensor(self._hold)
        own = {c: torch.as_tensor(mask) for c, mask in self._own.items()}
        seen = tensor(self.seen) if self.seen is not None and self.seen_weight > 0 else None
        everything = torch.ones(len(self.lower), dtype=torch.bool)
        limbs = list(own.values()) if own else [everything]

        def nearest(joints: torch.Tensor, poses: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
            """Per step, the distance of the masked joints to the nearest pose, in fractions of their ranges."""
            gap = ((joints[:, None, mask] - poses[None, :, mask]) / span[mask]) ** 2
            return torch.sqrt(gap.sum(dim=2).min(dim=1).values + 1e-12)

        avoid = [
            (own.get(colour, everything), tensor(poses)) for colour, poses in (self.avoid or {}).items() if len(poses)
        ]
        # A sigmoid keeps every joint strictly inside its limits whatever the steps do.
        fraction = np.clip((start - self.lower) / (self.upper - self.lower), 1e-3, 1 - 1e-3)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            logits = tensor(np.log(fraction / (1 - fraction))).requires_grad_(True)
            optimiser = torch.optim.Adam([logits], lr=0.05)
            network = copy_frozen(fwd.network)
            for _ in range(self.refine_steps):
                joints = lo + span * torch.sigmoid(logits)
                if self.arms is None:
                    predicted = network((joints - in_mean) / in_std)[:, out_order]
                    loss = (weight * (predicted - goal) ** 2).sum(dim=1).mean()
                else:
                    # Each hand's features are predicted from its own limb's joints with every other joint
                    # held, so a hand's error moves only its own limb.
                    loss = torch.zeros(())
                    for c, colour in enumerate(COLOURS):
                        q = torch.where(own[colour], joints, hold)
                        predicted = network((q - in_mean) / in_std)[:, out_order][:, 3 * c : 3 * c + 3]
                        error = weight[3 * c : 3 * c + 3] * (predicted - goal[:, 3 * c : 3 * c + 3]) ** 2
                        loss = loss + error.sum(dim=1).mean()
                if seen is not None:
                    # Stay near a pose where the hands were seen: where the forward model was fitted, and
                    # not behind the robot's own arm (a hidden hand never entered the training data).
                    for mask in limbs:
                        far = torch.relu(nearest(joints, seen, mask) - self.seen_radius)
                        loss = loss + self.seen_weight * (far**2).mean()
                for mask, poses in avoid:
                    # Away from where this hand was lost in the rehearsal (behind the robot's own arm).
                    near = torch.relu(AVOID_RADIUS - nearest(joints, poses, mask))
                    loss = loss + AVOID_WEIGHT * (near**2).mean()
                if self.smoothness > 0 and len(joints) > 1:
                    # Per-step change in units of 1 % of each joint's range: keeps one elbow branch.
                    change = (joints[1:] - joints[:-1]) / (0.01 * span)
                    loss = loss + self.smoothness * (change**2).sum(dim=1).mean() * 1e-2
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
            with torch.no_grad():
                result = (lo + span * torch.sigmoid(logits)).numpy().astype(np.float64)
        if self.arms is not None:
            held = ~np.logical_or.reduce(list(self._own.values()))
            result[:, held] = self._hold[held]
        return np.clip(result, self.lower, self.upper)


def copy_frozen(network: Any) -> Any:
    """A copy of a torch module with gradients off for its weights (the refinement moves only the joints)."""
    import copy

    frozen = copy.deepcopy(network)
    for parameter in frozen.parameters():
        parameter.requires_grad_(False)
    frozen.eval()
    return frozen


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
        (8, 3) the robot's limit points ``[x, y, s]`` (px) in :data:`bhr_imitation.retarget.LIMIT_POINT_NAMES`
        order.
    lower, upper
        Joint limits used (rad), in :attr:`inverse` joint order.
    limits_source
        ``"limits.yaml (learned)"`` or ``"robot description"``.
    workspace_samples
        (right (N, 3), left (N, 3)) observed marker samples from ``ponnet_validation.csv``, or None.
    arms
        Which limb drives which hand (:func:`assign_arms`), or None when the arms are not decoupled.
    """

    run_dir: Path
    inverse: PonnetInverseModel
    robot_points: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    limits_source: str
    workspace_samples: tuple[np.ndarray, np.ndarray] | None
    arms: ArmAssignment | None = None


def _stage2_missing(run_dir: Path, names: Sequence[str]) -> None:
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
) -> Stage2Model:
    """Load a run folder's stage-2 outputs (see the module docstring).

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
    _stage2_missing(run, STAGE2_FILES + (FORWARD_FILES if need_forward else ()))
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
    )
    return Stage2Model(run, model, robot_points, lower, upper, source, _workspace_samples(run), arms)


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


# -- demonstrations ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Demonstration:
    """One human demonstration: its label (file stem), file, BVH frame count and hands at the control period."""

    label: str
    path: Path
    hands: HandTrajectories
    frames: int


def motion_labels(paths: Sequence[Path]) -> list[str]:
    """Labels by file stem; two files with one stem keep their paths so they stay tellable apart."""
    stems = [Path(p).stem for p in paths]
    return [str(p) if stems.count(Path(p).stem) > 1 else Path(p).stem for p in paths]


def _scale(scale: float | str) -> float | str:
    if isinstance(scale, str):
        if scale in UNIT_SCALES:
            return scale
        try:
            value = float(scale)
        except ValueError:
            raise ImitationError(
                f"scale {scale!r}: expected metres per file unit or one of {', '.join(UNIT_SCALES)}"
            ) from None
    else:
        value = float(scale)
    if not (math.isfinite(value) and value > 0):
        raise ImitationError(f"scale must be a positive number of metres per file unit, got {scale!r}")
    return value


def read_demonstrations(
    paths: Sequence[str | os.PathLike[str]],
    *,
    scale: float | str = 1.0,
    period: float = DEFAULT_PERIOD_S,
    view_tilt_deg: float = VIEW_TILT_DEG,
) -> list[Demonstration]:
    """Parse BVH files and take both hands in the actor's view every ``period`` seconds.

    ``view_tilt_deg``: how far the actor's view looks down (:func:`bhr_imitation.hands.hand_trajectories`;
    see the module docstring for the default).

    Raises
    ------
    ImitationError
        No files, a missing or malformed file (truncated, NaN values, zero frames, ...) or one without hand
        joints: one message naming the file and what was wrong.
    """
    files = [Path(p) for p in paths]
    if not files:
        raise ImitationError("no BVH files to imitate")
    unit = _scale(scale)
    demos = []
    for path, label in zip(files, motion_labels(files), strict=True):
        try:
            if not path.is_file():
                raise ImitationError(f"{path}: no such BVH file")
            motion = read_bvh(path, scale=unit)
            hands = hand_trajectories(motion, period=period, view_tilt_deg=view_tilt_deg)
        except (BvhError, HandError, OSError, ValueError) as exc:
            text = str(exc)
            raise ImitationError(text if str(path) in text else f"{path}: {text}") from None
        demos.append(Demonstration(label, path, hands, motion.frame_count))
    return demos


@dataclass(frozen=True)
class Preparation:
    """The plans of all motions and the one retargeting they share; see :func:`prepare_imitation`.

    Attributes
    ----------
    demonstrations, plans
        One per motion, in order.
    retargeting
        The fitted map (``residual_px``: RMS of the 8 mapped human limit points against the robot's).
    human_points
        (8, 3) the human's limit points over all demonstrations.
    size_map
        ``"range"`` or ``"limit_points"``; ``size_fit`` holds the 8-point fit (gain, offset, rms) either way.
    joint_clamped
        Joint values clamped to the limits per motion (before refinement).
    """

    demonstrations: list[Demonstration]
    plans: list[ImitationPlan]
    retargeting: Retargeting
    human_points: np.ndarray
    size_map: str
    size_fit: tuple[float, float, float]
    joint_clamped: list[int] = field(default_factory=list)

    @property
    def labels(self) -> list[str]:
        return [d.label for d in self.demonstrations]


def _range_size_map(
    demos: Sequence[Demonstration], robot_sizes: np.ndarray, robot_points: np.ndarray
) -> tuple[float, float]:
    human = np.concatenate([np.concatenate([d.hands.right[:, 2], d.hands.left[:, 2]]) for d in demos])
    robot = robot_sizes if robot_sizes.size >= 4 else robot_points[:, 2]
    low, high = np.percentile(robot, SIZE_PERCENTILES)
    if np.ptp(human) <= 1e-9 or high - low <= 1e-9:
        raise ImitationError("the hands' sizes do not vary (human or robot): the size map is not determined")
    gain = (high - low) / np.ptp(human)
    return float(gain), float(low - gain * human.min())


def prepare_imitation(
    demonstrations: Sequence[Demonstration],
    stage2: Stage2Model,
    *,
    size_map: str = "local",
    smoothing: str = "moving_average",
    window: int = 5,
) -> Preparation:
    """Fit the retargeting once over all demonstrations and plan each motion; see the module docstring.

    Raises
    ------
    ImitationError
        The limit points cannot define the map (e.g. every demonstration keeps both hands still).
    """
    if size_map not in SIZE_MAPS:
        raise ValueError(f"unknown size map {size_map!r}; expected one of {', '.join(SIZE_MAPS)}")
    demos = list(demonstrations)
    right = np.vstack([d.hands.right for d in demos])
    left = np.vstack([d.hands.left for d in demos])
    human_points = limit_points(right, left, y_up=True)
    samples = stage2.workspace_samples
    try:
        retargeting = fit_retargeting(human_points, stage2.robot_points, workspace_samples=samples)
        size_fit = fit_linear_1d(human_points[:, 2], stage2.robot_points[:, 2])
    except RetargetError as exc:
        raise ImitationError(f"cannot fit the retargeting from the human's limit points: {exc}") from None
    if size_map == "local" and samples is None:
        size_map = "range"  # no observed samples to condition on: the global range map
    if size_map in ("range", "local"):
        robot_sizes = np.concatenate(samples)[:, 2] if samples is not None else np.zeros(0)
        gain, offset = _range_size_map(demos, robot_sizes, stage2.robot_points)
        retargeting = dataclasses.replace(retargeting, size_gain=gain, size_offset=offset)
        if samples is None:
            # The limit points' boxes bound the size to their own (narrow) range: take the mapped range.
            retargeting = dataclasses.replace(
                retargeting,
                right_workspace=_with_size_range(retargeting.right_workspace, gain, offset, demos),
                left_workspace=_with_size_range(retargeting.left_workspace, gain, offset, demos),
            )
    plans, clamped = [], []
    for demo in demos:
        if size_map == "local":
            plans.append(_plan_local_sizes(demo, demos, retargeting, stage2, samples, smoothing, window))
        else:
            plans.append(plan_imitation(demo.hands, retargeting, stage2.inverse, smoothing=smoothing, window=window))
        clamped.append(getattr(stage2.inverse, "last_clamped", 0))
    return Preparation(demos, plans, retargeting, human_points, size_map, size_fit, clamped)


#: Observed samples around a target's (x, y) whose sizes bound the size asked for there (``size_map="local"``).
LOCAL_SIZE_NEIGHBOURS = 8


def _plan_local_sizes(
    demo: Demonstration,
    demos: Sequence[Demonstration],
    retargeting: Retargeting,
    stage2: Stage2Model,
    samples: tuple[np.ndarray, np.ndarray],
    smoothing: str,
    window: int,
) -> ImitationPlan:
    """Plan one motion with each size target inside the sizes the robot showed near that target's (x, y).

    A hand's apparent size and its image position are not independent for an arm: at a given (x, y) only a band
    of depths is reachable. The size asked for is the human's size, as a fraction of that hand's range over all
    demonstrations, placed in the band of sizes the robot's hand showed at its :data:`LOCAL_SIZE_NEIGHBOURS`
    nearest observed positions (stage 2's held-out frames), so a push still shrinks and grows, but never asks
    for a depth the arm cannot take where it is asked to be.
    """
    result = retargeting.apply(demo.hands.features(), smoothing=smoothing, window=window)
    targets = result.targets.copy()
    human = smooth(demo.hands.features(), smoothing, window)
    for c, (cloud, column) in enumerate(zip(samples, (2, 5), strict=True)):
        everything = np.concatenate([d.hands.features()[:, column] for d in demos])
        low, span = everything.min(), max(np.ptp(everything), 1e-9)
        fraction = np.clip((human[:, column] - low) / span, 0.0, 1.0)
        distance = np.linalg.norm(targets[:, None, 3 * c : 3 * c + 2] - cloud[None, :, :2], axis=2)
        nearest = np.argsort(distance, axis=1)[:, : min(LOCAL_SIZE_NEIGHBOURS, len(cloud))]
        sizes = cloud[nearest, 2]
        lo, hi = sizes.min(axis=1), sizes.max(axis=1)
        targets[:, column] = smooth((lo + fraction * (hi - lo))[:, None], smoothing, window)[:, 0]
    names = tuple(stage2.inverse.joint_names)
    angles = np.asarray(stage2.inverse.joint_angles(targets), dtype=np.float64)
    if not np.isfinite(angles).all():
        raise ImitationError(f"{demo.label}: the inverse model returned non-finite joint angles")
    return ImitationPlan(demo.hands.times.copy(), targets, angles, names, result.clamped_counts)


def _with_size_range(workspace: HandWorkspace, gain: float, offset: float, demos: Sequence[Demonstration]):
    sizes = np.concatenate([np.concatenate([d.hands.right[:, 2], d.hands.left[:, 2]]) for d in demos])
    lower, upper = workspace.lower.copy(), workspace.upper.copy()
    mapped = gain * np.array([sizes.min(), sizes.max()]) + offset
    lower[2], upper[2] = mapped.min(), mapped.max()
    return dataclasses.replace(workspace, lower=lower, upper=upper)


# -- commands ------------------------------------------------------------------------------------------------
def command_velocities(
    target: np.ndarray, measured: np.ndarray, period: float, *, floor: float = 0.1, ceiling: float = 6.0
) -> np.ndarray:
    """Joint speeds (rad/s) that bring each joint from where it is to its target in one control period.

    An AX-12A takes a goal position and a moving speed; 0 means its maximum speed, so the result is at least
    ``floor`` (a joint already there creeps, it does not jump). Joints whose measured position is unknown
    (NaN) get ``ceiling``.
    """
    if not period > 0:
        raise ValueError(f"period must be > 0, got {period}")
    distance = np.abs(np.asarray(target, dtype=np.float64) - np.asarray(measured, dtype=np.float64))
    speed = np.where(np.isfinite(distance), distance / period, ceiling)
    return np.clip(speed, floor, ceiling)


# -- the executed trajectory ---------------------------------------------------------------------------------
class MarkerLog:
    """Timestamped marker observations per colour, as the marker tracker publishes them.

    :meth:`add` takes one observation: the frame's stamp (s), the colour, and ``[x, y, size]`` or None when
    the tracker reported the marker lost (ImageMarker REMOVE).
    """

    def __init__(self, colours: Sequence[str] = COLOURS) -> None:
        self.colours = tuple(colours)
        self._times: dict[str, list[float]] = {c: [] for c in self.colours}
        self._values: dict[str, list[tuple[float, float, float]]] = {c: [] for c in self.colours}

    def add(self, stamp: float, colour: str, value: Sequence[float] | None) -> None:
        if colour not in self._times:
            return  # a colour stage 3 does not use
        self._times[colour].append(float(stamp))
        self._values[colour].append((math.nan,) * 3 if value is None else tuple(float(v) for v in value[:3]))

    def latest(self) -> float:
        """The latest stamp of any colour (-inf when empty)."""
        return max((max(t) for t in self._times.values() if t), default=-math.inf)

    def count(self, colour: str) -> int:
        return len(self._times[colour])

    def track(self, colour: str) -> tuple[np.ndarray, np.ndarray]:
        """(times (N,), values (N, 3) with NaN rows where lost), sorted by time."""
        times = np.array(self._times[colour], dtype=np.float64)
        values = np.array(self._values[colour], dtype=np.float64).reshape(-1, 3)
        order = np.argsort(times, kind="stable")
        return times[order], values[order]


@dataclass(frozen=True)
class ExecutedTrajectory:
    """The robot's marker trajectory at the control steps of one motion.

    Attributes
    ----------
    times
        (T,) the sample times (s).
    features
        (T, 6) in :data:`FEATURES` order; lost steps interpolated.
    lost
        (T, 2) True where the red / green marker was lost (or no frame lay within the tolerance).
    """

    times: np.ndarray
    features: np.ndarray
    lost: np.ndarray

    @property
    def lost_counts(self) -> dict[str, int]:
        return {colour: int(self.lost[:, k].sum()) for k, colour in enumerate(COLOURS)}


def executed_trajectory(
    log: MarkerLog, times: np.ndarray, *, tolerance_s: float, label: str = "the motion"
) -> ExecutedTrajectory:
    """Sample each marker at ``times``: the nearest frame within ``tolerance_s``; lost steps interpolated.

    A step is lost for a colour when no frame of it lies within ``tolerance_s`` or the nearest one reported
    it lost. Lost steps are filled by linear interpolation over the step index between the nearest seen
    steps (held at the ends) and flagged in :attr:`ExecutedTrajectory.lost`. A marker hidden for the whole
    motion is held where it was last seen before it (else first seen after it), every step flagged lost.

    Raises
    ------
    ImitationError
        A marker was never seen at all (no camera, or the hand never in view).
    """
    times = np.asarray(times, dtype=np.float64)
    if not tolerance_s > 0:
        raise ValueError(f"tolerance_s must be > 0, got {tolerance_s}")
    columns, lost = [], []
    for colour in COLOURS:
        stamps, values = log.track(colour)
        sampled = np.full((len(times), 3), np.nan)
        if len(stamps):
            after = np.searchsorted(stamps, times)
            left = np.clip(after - 1, 0, len(stamps) - 1)
            right = np.clip(after, 0, len(stamps) - 1)
            # Ties go to the earlier frame.
            nearest = np.where(np.abs(stamps[right] - times) < np.abs(stamps[left] - times), right, left)
            near = np.abs(stamps[nearest] - times) <= tolerance_s
            sampled[near] = values[nearest[near]]
        missing = ~np.isfinite(sampled).all(axis=1)
        seen = np.isfinite(values).all(axis=1) if len(stamps) else np.zeros(0, dtype=bool)
        if missing.all() and seen.any():
            # Hidden for the whole motion (the arm itself occludes the hand when the forearm points away from
            # the camera): every step is counted lost and the hand held where the camera last saw it (or,
            # if only later, first saw it again).
            earlier = np.flatnonzero(seen & (stamps <= times[0]))
            index = earlier[-1] if len(earlier) else np.flatnonzero(seen)[0]
            sampled[:] = values[index]
        elif missing.all():
            raise ImitationError(
                f"the {colour} marker was never seen during {label} ({log.count(colour)} observations in all, "
                f"none within {tolerance_s} s of its {len(times)} steps): is the camera running and the hand in view?"
            )
        steps = np.arange(len(times))
        if not missing.all():
            for k in range(3):
                sampled[missing, k] = np.interp(steps[missing], steps[~missing], sampled[~missing, k])
        columns.append(sampled)
        lost.append(missing)
    return ExecutedTrajectory(times.copy(), np.hstack(columns), np.column_stack(lost))


# -- rehearsal ---------------------------------------------------------------------------------------------
def to_rehearse(executed: Sequence[ExecutedTrajectory], fraction: float) -> list[int]:
    """Indices of the motions in which a hand was lost for more than ``fraction`` of the steps."""
    return [i for i, run in enumerate(executed) if len(run.lost) and run.lost.mean(axis=0).max() > fraction]


def lost_poses(plans: Sequence[ImitationPlan], executed: Sequence[ExecutedTrajectory]) -> dict[str, np.ndarray]:
    """Per colour, the commanded joint angles of every step at which that marker was lost."""
    return {
        colour: np.vstack(
            [plan.joint_angles[run.lost[:, c]] for plan, run in zip(plans, executed, strict=True)] or [np.zeros((0, 0))]
        )
        for c, colour in enumerate(COLOURS)
    }


def rehearsal_plans(
    demonstrations: Sequence[Demonstration],
    stage2: Stage2Model,
    plans: Sequence[ImitationPlan],
    executed: Sequence[ExecutedTrajectory],
    fraction: float,
    *,
    size_map: str = "local",
    earlier: Sequence[tuple[ImitationPlan, ExecutedTrajectory]] = (),
) -> dict[int, ImitationPlan]:
    """New plans for the motions that lost a hand for more than ``fraction`` of their steps (:func:`to_rehearse`).

    They are planned as :func:`prepare_imitation` plans them, with the refinement kept away from every pose where a
    hand was lost in ``executed`` and in the ``earlier`` passes (plan, what it executed) of a previous rehearsal
    (:func:`lost_poses`, :attr:`PonnetInverseModel.avoid`); ``fraction`` >= 1 never rehearses. Returns motion
    index -> plan (empty when nothing is to be rehearsed).
    """
    again = to_rehearse(executed, fraction)
    if not again:
        return {}
    inverse = stage2.inverse
    inverse.avoid = lost_poses([*plans, *(p for p, _ in earlier)], [*executed, *(e for _, e in earlier)])
    try:
        replanned = prepare_imitation(demonstrations, stage2, size_map=size_map)
    finally:
        inverse.avoid = None
    return {i: replanned.plans[i] for i in again}


@dataclass
class Rehearsal:
    """The rehearsals of one imitation so far: the passes they replaced and what dtw.json's ``rehearsal`` says.

    Attributes
    ----------
    lost_fraction, rounds
        ``rehearse_lost_fraction`` and ``rehearsal_rounds`` (see the module docstring, "Rehearsal").
    rounds_done
        Rounds that rehearsed at least one motion.
    motions
        Label -> ``lost_steps_first_pass`` and ``lost_steps_by_pass`` (lost steps of every replaced pass).
    replaced
        (plan, what it executed) of every replaced pass: their lost poses stay avoided.
    """

    lost_fraction: float
    rounds: int
    rounds_done: int = 0
    motions: dict[str, dict[str, Any]] = field(default_factory=dict)
    replaced: list[tuple[ImitationPlan, ExecutedTrajectory]] = field(default_factory=list)

    def next_round(
        self,
        demonstrations: Sequence[Demonstration],
        stage2: Stage2Model,
        plans: Sequence[ImitationPlan],
        executed: Sequence[ExecutedTrajectory],
        labels: Sequence[str],
        *,
        size_map: str = "local",
    ) -> dict[int, ImitationPlan]:
        """:func:`rehearsal_plans` for the next round, recording the passes they replace; empty when none is left."""
        if self.rounds_done >= self.rounds:
            return {}
        replanned = rehearsal_plans(
            demonstrations, stage2, plans, executed, self.lost_fraction, size_map=size_map, earlier=self.replaced
        )
        if replanned:
            self.rounds_done += 1
        for i in sorted(replanned):
            lost = executed[i].lost_counts
            motion = self.motions.setdefault(labels[i], {"lost_steps_first_pass": lost, "lost_steps_by_pass": []})
            motion["lost_steps_by_pass"].append(lost)
            self.replaced.append((plans[i], executed[i]))
        return replanned

    def to_dict(self) -> dict[str, Any]:
        """dtw.json's ``rehearsal``."""
        return {
            "lost_fraction": self.lost_fraction,
            "rounds": self.rounds,
            "rounds_done": self.rounds_done,
            "motions": self.motions,
        }


# -- scores ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ImitationScores:
    """The Table-3 matrix and what the figures need.

    Attributes
    ----------
    labels
        Motion labels (rows = robot, columns = human, same order).
    matrix
        (M, M) DTW distances with the chosen ``normalisation`` and ``scope``; ``matrix_other`` the other
        scope's (for the report).
    robot_normalised, human_normalised
        The normalised series (as the matrix compared them).
    paths
        Warping path of each robot motion against its own demonstration (the diagonal).
    """

    labels: list[str]
    matrix: np.ndarray
    scope: str
    matrix_other: np.ndarray
    robot_normalised: list[np.ndarray]
    human_normalised: list[np.ndarray]
    paths: list[np.ndarray]
    normalisation: str = "common"


def score_imitation(
    robot: Sequence[np.ndarray],
    human: Sequence[np.ndarray],
    labels: Sequence[str],
    *,
    scope: str = "pooled",
    normalisation: str = "common",
) -> ImitationScores:
    """DTW of every robot trajectory (rows) against every human one (columns), normalised per ``scope``.

    ``normalisation`` is :func:`bhr_imitation.dtw.normalise`'s method: ``"common"`` (default; one scale for
    every axis, the features all being image pixels; see the module docstring) or ``"zscore"`` (per axis).
    """
    if normalisation not in NORMALISATIONS:
        raise ValueError(f"unknown normalisation {normalisation!r}; expected one of {', '.join(NORMALISATIONS)}")
    if scope not in SCOPES:
        raise ValueError(f"unknown normalisation scope {scope!r}; expected one of {', '.join(SCOPES)}")
    if not (len(robot) == len(human) == len(labels)) or not labels:
        raise ValueError(
            f"need one robot and one human series per label, got {len(robot)}, {len(human)}, {len(labels)}"
        )
    matrix = dtw_matrix(list(robot), list(human), normalisation=normalisation, scope=scope)
    other = "pooled" if scope == "series" else "series"
    matrix_other = dtw_matrix(list(robot), list(human), normalisation=normalisation, scope=other)
    normalised = normalise(list(robot) + list(human), normalisation, scope)
    robot_n, human_n = normalised[: len(robot)], normalised[len(robot) :]
    paths = [dtw(r, h).path for r, h in zip(robot_n, human_n, strict=True)]
    return ImitationScores(list(labels), matrix, scope, matrix_other, robot_n, human_n, paths, normalisation)


def table3_checks(matrix: np.ndarray, labels: Sequence[str]) -> dict[str, Any]:
    """Per row the nearest human motion, and whether every diagonal entry is its row's and column's minimum."""
    matrix = np.asarray(matrix, dtype=np.float64)
    nearest = {label: labels[int(np.argmin(row))] for label, row in zip(labels, matrix, strict=True)}
    n = len(labels)
    row_min = [bool(all(matrix[i, i] < matrix[i, j] for j in range(n) if j != i)) for i in range(n)]
    column_min = [bool(all(matrix[i, i] < matrix[j, i] for j in range(n) if j != i)) for i in range(n)]
    off = matrix[~np.eye(n, dtype=bool)] if n > 1 else np.zeros(0)
    margins = table3_margins(matrix)
    return {
        "nearest": nearest,
        "diagonal_is_row_minimum": dict(zip(labels, row_min, strict=True)),
        "diagonal_is_column_minimum": dict(zip(labels, column_min, strict=True)),
        "every_diagonal_is_minimum": bool(all(row_min) and all(column_min)),
        "diagonal": dict(zip(labels, (float(v) for v in np.diag(matrix)), strict=True)),
        "off_diagonal_range": [float(off.min()), float(off.max())] if off.size else None,
        "margins": dict(zip(labels, (float(v) for v in margins), strict=True)),
    }


def table3_margins(matrix: np.ndarray) -> np.ndarray:
    """Per motion, how clearly its diagonal entry wins: the smallest other entry of its row or column over it, - 1.

    Positive everywhere exactly when every diagonal entry is the minimum of its row and column; NaN for a
    1 x 1 matrix (nothing to beat) and infinite for a zero diagonal entry.
    """
    matrix = np.asarray(matrix, dtype=np.float64)
    n = len(matrix)
    out = np.full(n, np.nan)
    for i in range(n):
        others = [matrix[i, j] for j in range(n) if j != i] + [matrix[j, i] for j in range(n) if j != i]
        if others:
            with np.errstate(divide="ignore"):
                out[i] = min(others) / matrix[i, i] - 1.0
    return out


# -- files ---------------------------------------------------------------------------------------------------
def figure_groups(labels: Sequence[str]) -> dict[str, list[int]]:
    """Which motions each of Figures 35-37 shows (indices into ``labels``).

    The four standard motions: 35 = push, 36 = pull, 37 = lift-left + lift-right (as the study's push, pull,
    lift). Any other set: the motions in order, split into three consecutive groups as equal as possible
    (the first groups one larger); a figure with no motion is not written (one motion -> figure35 only).
    """
    if sorted(labels) == sorted(STUDY_TABLE3["labels"]):
        return {name: [list(labels).index(k) for k in kinds] for name, kinds in FIGURES.items()}
    groups = np.array_split(np.arange(len(labels)), 3)
    return {name: [int(i) for i in group] for name, group in zip(FIGURES, groups, strict=True) if len(group)}


def _moving_hand(human: np.ndarray) -> int:
    """0 (right, red) or 1 (left, green): the hand whose normalised path moves more in the demonstration."""
    travel = [float(np.abs(np.diff(human[:, 3 * h : 3 * h + 3], axis=0)).sum()) for h in (0, 1)]
    return int(np.argmax(travel))


def plot_figures(out: Path, scores: ImitationScores) -> list[Path]:
    """The study's Figures 35-37: per motion, human vs robot normalised x, y, size with the DTW links.

    Each column is a motion, each row one feature of the hand that moves more in the demonstration; the
    robot's curve is drawn 3 units below the human's and every DTW index pair is a grey line between them.
    """
    from matplotlib.figure import Figure

    written = []
    for name, members in figure_groups(scores.labels).items():
        fig = Figure(figsize=(5.2 * len(members), 7.0), layout="constrained")
        axes = fig.subplots(3, len(members), squeeze=False, sharex="col")
        for column, index in enumerate(members):
            human, robot, path = scores.human_normalised[index], scores.robot_normalised[index], scores.paths[index]
            hand = _moving_hand(human)
            colour = COLOURS[hand]
            for row, axis_name in enumerate(("x", "y", "size")):
                ax = axes[row, column]
                k = 3 * hand + row
                offset = 3.0
                for i, j in path:
                    ax.plot([j, i], [human[j, k], robot[i, k] - offset], color="0.75", lw=0.5, zorder=1)
                ax.plot(human[:, k], color="black", lw=1.5, label="human (retargeted)", zorder=2)
                ax.plot(robot[:, k] - offset, color=colour, lw=1.5, label=f"robot ({colour} marker) - 3", zorder=2)
                ax.set_ylabel(f"{axis_name}, normalised")
                ax.grid(True, alpha=0.3)
                if row == 0:
                    ax.set_title(f"{scores.labels[index]}: DTW {scores.matrix[index, index]:.2f}")
                    ax.legend(fontsize=7, loc="upper right")
                if row == 2:
                    ax.set_xlabel("control step")
        fig.suptitle(f"{name}: human vs robot ({scores.scope} {scores.normalisation} scale), DTW alignment links")
        path = out / f"{name}.png"
        fig.savefig(path, dpi=100)
        written.append(path)
    return written


def _fmt(value: float) -> str:
    return f"{value:.6f}"


def write_results(
    out: str | os.PathLike[str],
    preparation: Preparation,
    executed: Sequence[ExecutedTrajectory],
    scores: ImitationScores,
    *,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Write ``dtw.csv``, ``dtw.json``, ``trajectory_<label>.csv`` and the figures into ``out``.

    Returns
    -------
    dict
        What ``dtw.json`` holds: ``labels``, ``matrix`` (rows robot, columns human), ``scope``, ``matrix_pooled``
        / ``matrix_series`` (both scopes), ``nearest``, ``diagonal_is_row_minimum``,
        ``diagonal_is_column_minimum``, ``every_diagonal_is_minimum``, ``diagonal``, ``off_diagonal_range``,
        ``study_table3``, ``retargeting`` (``residual_px``, ``size_residual``, ``size_map``, ``size_gain``,
        ``size_offset``, ``size_fit_8_points``, ``affine``), ``clamped`` (per motion and hand),
        ``joint_clamped``, ``lost_markers`` (per motion and colour), ``samples`` (per motion: planned steps and
        BVH frames), ``files``, plus ``extra``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    labels = scores.labels
    files: dict[str, Any] = {"csv": str(out / "dtw.csv"), "json": str(out / "dtw.json"), "trajectories": {}}
    with open(out / "dtw.csv", "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["robot \\ human", *labels])
        for label, row in zip(labels, scores.matrix, strict=True):
            writer.writerow([label, *(_fmt(v) for v in row)])
    joint_names = list(preparation.plans[0].joint_names)
    for label, demo, plan, run in zip(labels, preparation.demonstrations, preparation.plans, executed, strict=True):
        path = out / f"trajectory_{_safe(label)}.csv"
        header = (
            ["step", "t_s"]
            + [f"human_{a}_{h}" for h in ("right", "left") for a in ("x", "y", "s")]
            + [f"target_{f}" for f in FEATURES]
            + [f"robot_{f}" for f in FEATURES]
            + ["lost_red", "lost_green"]
            + [f"command_{n}" for n in joint_names]
        )
        human = demo.hands.features()
        with open(path, "w", newline="", encoding="utf-8") as handle:
            writer = csv.writer(handle)
            writer.writerow(header)
            for k in range(len(plan.times)):
                writer.writerow(
                    [k, _fmt(plan.times[k])]
                    + [_fmt(v) for v in human[k]]
                    + [_fmt(v) for v in plan.targets[k]]
                    + [_fmt(v) for v in run.features[k]]
                    + [int(run.lost[k, 0]), int(run.lost[k, 1])]
                    + [_fmt(v) for v in plan.joint_angles[k]]
                )
        files["trajectories"][label] = str(path)
    files["figures"] = [str(p) for p in plot_figures(out, scores)]
    rt = preparation.retargeting
    checks = table3_checks(scores.matrix, labels)
    report: dict[str, Any] = {
        "labels": labels,
        "rows": "robot",
        "columns": "human (retargeted targets)",
        "matrix": scores.matrix.tolist(),
        "scope": scores.scope,
        "normalisation": scores.normalisation,
        f"matrix_{scores.scope}": scores.matrix.tolist(),
        f"matrix_{'pooled' if scores.scope == 'series' else 'series'}": scores.matrix_other.tolist(),
        **checks,
        "study_table3": STUDY_TABLE3,
        "retargeting": {
            "residual_px": float(rt.residual_px),
            "size_residual": float(rt.size_residual),
            "size_map": preparation.size_map,
            "size_gain": float(rt.size_gain),
            "size_offset": float(rt.size_offset),
            "size_fit_8_points": dict(zip(("gain", "offset", "rms"), preparation.size_fit, strict=True)),
            "affine": rt.affine.tolist(),
            "human_limit_points": preparation.human_points.tolist(),
        },
        "clamped": {label: plan.clamped for label, plan in zip(labels, preparation.plans, strict=True)},
        "joint_clamped": dict(zip(labels, preparation.joint_clamped, strict=True)),
        "lost_markers": {label: run.lost_counts for label, run in zip(labels, executed, strict=True)},
        "samples": {
            d.label: {"steps": len(plan.times), "bvh_frames": d.frames}
            for d, plan in zip(preparation.demonstrations, preparation.plans, strict=True)
        },
        "files": files,
        "sources": {d.label: str(d.path) for d in preparation.demonstrations},
    }
    if extra:
        report.update(extra)
    (out / "dtw.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return report


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)
