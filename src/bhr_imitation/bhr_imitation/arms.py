"""Which joints move which hand: stage 1's limbs, and which marker each of them drives.

:func:`read_limbs` takes the limbs from stage 1's ``body_schema.yaml`` (else the robot description's arms);
:func:`assign_arms` finds the one-to-one marker -> limb assignment from the explored samples (a linear fit,
:func:`observed_sensitivity`), or from PONNET forward's Jacobian (:func:`limb_sensitivity`) when there are none.
Why the arms are decoupled and why the data decide: docs/design.md, "Stage 3: imitation" (arms decoupled by
the body schema).
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bhr_imitation.features import COLOURS, FEATURES, ImitationError

__all__ = [
    "ASSIGNMENT_MARGIN",
    "BODY_SCHEMA_FILE",
    "ArmAssignment",
    "assign_arms",
    "choose_drives",
    "copy_frozen",
    "limb_sensitivity",
    "observed_sensitivity",
    "read_limbs",
]


#: Stage 1's output: which motors form which limb (used when present; else the robot description's arms).
BODY_SCHEMA_FILE = "body_schema.yaml"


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
    schema = None
    if path.is_file():
        try:
            schema = read_body_schema(path)
        except ValueError as exc:
            raise ImitationError(str(exc)) from None
    if schema is not None and schema.limbs is not None:
        by_id = {j.servo_id: j.name for j in robot.joints}
        unknown = sorted({m for limb in schema.limbs for m in limb if m not in by_id})
        if unknown:
            raise ImitationError(f"{path}: motor id(s) {unknown} are not in the robot description")
        named = [[by_id[m] for m in limb] for limb in schema.limbs]
        source = f"{BODY_SCHEMA_FILE} (stage 1)"
    else:
        named = [list(arm.joints) for arm in robot.arms.values()]
        source = "robot description arms" + (" (stage 1 was undecided)" if schema is not None else "")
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
    forward : bhr_learning.stage2.ponnet.Ponnet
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


def copy_frozen(network: Any) -> Any:
    """A copy of a torch module with gradients off for its weights (the refinement moves only the joints)."""
    import copy

    frozen = copy.deepcopy(network)
    for parameter in frozen.parameters():
        parameter.requires_grad_(False)
    frozen.eval()
    return frozen
