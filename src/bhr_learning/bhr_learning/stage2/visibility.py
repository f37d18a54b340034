"""Which poses hide which hand: the visibility model, learned from what exploration saw.

While the robot explores (stage 2), the marker tracker reports every hand it loses (ImageMarker REMOVE): behind the
robot's own forearm, behind the other arm, out of the image. :func:`~bhr_learning.datasets.exploration_visibility`
gives, per camera frame, the joint angles and which markers were seen; :func:`write_visibility` keeps them in the
run folder (``visibility.csv``), :func:`plot_visibility` draws them (``visibility.png``: where PONNET forward puts
each explored pose's hand, seen or hidden).

:class:`HandVisibility` is, per hand, a Parzen (Gaussian kernel) classifier over the joints of the limb that
moves that hand, each joint in units of its explored range: with ``k(q, q_i) = exp(-|q - q_i|^2 / (2 h^2))``,

    logit P(hidden | q) = log sum_{i hidden} k(q, q_i) - log sum_{i seen} k(q, q_i)

(the two classes' kernel density estimates, each weighted by its share of the frames). :func:`fit_hand_visibility`
chooses the bandwidth ``h`` from :data:`BANDWIDTHS` by blocked cross-validation (contiguous folds of frames, since
consecutive frames are near copies of each other) on the log loss, and reports the held-out accuracy beside the
majority rule's. Why a kernel classifier: it needs no training beyond the bandwidth, and its logit is smooth in the
joint angles with a gradient that does not vanish deep inside a hidden region (it grows like the difference of the
squared distances to the two classes), which stage 3's refinement follows (:mod:`bhr_imitation.refine`). Stage 3
fits it per hand once the limbs are known (docs/design.md, "Stage 3: imitation", visibility).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import expit, logsumexp

__all__ = [
    "BANDWIDTHS",
    "CV_FOLDS",
    "VISIBILITY_FILE",
    "HandVisibility",
    "VisibilityData",
    "VisibilityError",
    "fit_hand_visibility",
    "plot_visibility",
    "read_visibility",
    "visibility_from_bag",
    "write_visibility",
]

#: The run folder's record of which explored poses lost which hand.
VISIBILITY_FILE = "visibility.csv"
#: Kernel bandwidths tried, in units of each joint's explored range.
BANDWIDTHS = (0.02, 0.05, 0.1, 0.2, 0.3)
#: Contiguous folds of the cross-validation choosing the bandwidth.
CV_FOLDS = 5


class VisibilityError(ValueError):
    """The visibility data are malformed or cannot fit a model (a missing column, no frames, ...)."""


@dataclass(frozen=True)
class VisibilityData:
    """Per camera frame of an exploration: the joint angles (rad) and, per colour, whether that marker was seen."""

    joint_names: tuple[str, ...]
    colours: tuple[str, ...]
    poses: np.ndarray  # (N, J)
    seen: np.ndarray  # (N, C) bool

    def __post_init__(self) -> None:
        poses, seen = np.asarray(self.poses, dtype=np.float64), np.asarray(self.seen, dtype=bool)
        if poses.ndim != 2 or poses.shape[1] != len(self.joint_names):
            raise VisibilityError(f"poses must be (N, {len(self.joint_names)}), got {poses.shape}")
        if seen.shape != (len(poses), len(self.colours)):
            raise VisibilityError(f"seen must be ({len(poses)}, {len(self.colours)}), got {seen.shape}")
        if not np.isfinite(poses).all():
            raise VisibilityError("the poses contain non-finite joint angles")
        object.__setattr__(self, "poses", poses)
        object.__setattr__(self, "seen", seen)

    def counts(self) -> dict[str, Any]:
        """Frames, and per colour how many saw that marker."""
        seen = {c: int(self.seen[:, i].sum()) for i, c in enumerate(self.colours)}
        return {"frames": len(self.poses), "seen": seen}


def visibility_from_bag(bag: str | Path, joint_names: Sequence[str], **dataset: Any) -> VisibilityData:
    """The visibility data of an exploration bag (:func:`~bhr_learning.datasets.exploration_visibility`; ``dataset``:
    its ``alignment``, ``namespace``, ...)."""
    from bhr_learning.datasets import exploration_visibility

    table = exploration_visibility(bag, joint_names=joint_names, **dataset)
    names = list(joint_names)
    colours = tuple(c.removeprefix("seen_") for c in table.columns[len(names) :])
    return VisibilityData(tuple(names), colours, table.select(names), table.data[:, len(names) :] > 0.5)


def write_visibility(data: VisibilityData, path: str | Path) -> Path:
    """``visibility.csv``: the joints (rad), then ``seen_<colour>`` (1 seen, 0 lost), one row per frame."""
    path = Path(path)
    header = ",".join([*data.joint_names, *(f"seen_{c}" for c in data.colours)])
    table = np.hstack([data.poses, data.seen.astype(np.float64)])
    np.savetxt(path, table, delimiter=",", header=header, comments="", fmt="%.6f")
    return path


def read_visibility(path: str | Path) -> VisibilityData:
    """Read ``visibility.csv`` (see :func:`write_visibility`).

    Raises
    ------
    VisibilityError
        Unreadable, no ``seen_<colour>`` or joint column, a value that is not a number, or seen flags other
        than 0 / 1 (naming the file).
    """
    path = Path(path)
    try:
        header = path.read_text(encoding="utf-8").splitlines()[:1]
    except OSError as exc:
        raise VisibilityError(f"{path}: cannot read the visibility data ({exc.strerror})") from None
    names = header[0].split(",") if header else []
    colours = tuple(n.removeprefix("seen_") for n in names if n.startswith("seen_"))
    joints = tuple(n for n in names if not n.startswith("seen_"))
    if not colours or not joints or names != [*joints, *(f"seen_{c}" for c in colours)]:
        raise VisibilityError(f"{path}: expected the joint columns then seen_<colour> columns, got {names}")
    try:
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise VisibilityError(f"{path}: not a table of numbers ({exc})") from None
    if table.shape[0] == 0 or table.shape[1] != len(names):
        raise VisibilityError(f"{path}: expected rows of {len(names)} numbers, got shape {table.shape}")
    flags = table[:, len(joints) :]
    if not np.isin(flags, (0.0, 1.0)).all():
        raise VisibilityError(f"{path}: the seen_<colour> columns must be 0 or 1")
    try:
        return VisibilityData(joints, colours, table[:, : len(joints)], flags.astype(bool))
    except VisibilityError as exc:
        raise VisibilityError(f"{path}: {exc}") from None


@dataclass(frozen=True)
class HandVisibility:
    """One hand's visibility model (see the module docstring).

    Attributes
    ----------
    colour
        The hand's marker.
    joints
        The joints it conditions on (the limb that moves the hand).
    scale
        (k,) each joint's explored range (rad): the model's unit of distance per joint.
    poses
        (N, k) the explored poses of those joints, divided by ``scale``.
    hidden
        (N,) True where the hand was lost.
    bandwidth
        Kernel width, in units of ``scale``.
    cv
        The cross-validation: ``log_loss`` per bandwidth tried, and for the chosen one the held-out ``accuracy``
        (P(hidden) > 0.5 against what happened) and ``base_accuracy`` (the training folds' majority).
    """

    colour: str
    joints: tuple[str, ...]
    scale: np.ndarray
    poses: np.ndarray
    hidden: np.ndarray
    bandwidth: float
    cv: dict[str, Any]

    def hidden_logit(self, poses: np.ndarray, joint_names: Sequence[str]) -> np.ndarray:
        """logit P(hidden) at each of (T, J) ``poses`` whose columns are ``joint_names`` (all of :attr:`joints`)."""
        missing = [j for j in self.joints if j not in joint_names]
        if missing:
            raise VisibilityError(f"the {self.colour} hand's visibility needs joints {missing}, not in {joint_names}")
        columns = [list(joint_names).index(j) for j in self.joints]
        query = np.asarray(poses, dtype=np.float64)[:, columns] / self.scale
        return _logit(self.poses, self.hidden, query, self.bandwidth)

    def hidden_probability(self, poses: np.ndarray, joint_names: Sequence[str]) -> np.ndarray:
        """P(hidden) at each of (T, J) ``poses``; see :meth:`hidden_logit`."""
        return expit(self.hidden_logit(poses, joint_names))

    def summary(self) -> dict[str, Any]:
        """What dtw.json says of the model: the joints, frames, hidden share, bandwidth and cross-validation."""
        return {
            "joints": list(self.joints),
            "frames": len(self.hidden),
            "hidden": int(self.hidden.sum()),
            "bandwidth": self.bandwidth,
            "cv": self.cv,
        }


def _logit(poses: np.ndarray, hidden: np.ndarray, query: np.ndarray, bandwidth: float) -> np.ndarray:
    """logit P(hidden) at ``query`` (module docstring); +-inf where one class has no frames."""
    out = np.empty(len(query))
    with np.errstate(divide="ignore"):
        log_hidden, log_seen = np.log(hidden.astype(np.float64)), np.log((~hidden).astype(np.float64))
    for start in range(0, len(query), 256):  # (256, N) kernel blocks keep the memory small
        block = query[start : start + 256]
        log_kernel = -0.5 * ((block[:, None, :] - poses[None, :, :]) ** 2).sum(axis=2) / bandwidth**2
        lost = logsumexp(log_kernel + log_hidden, axis=1)
        seen = logsumexp(log_kernel + log_seen, axis=1)
        with np.errstate(invalid="ignore"):
            out[start : start + 256] = np.where(np.isneginf(lost) & np.isneginf(seen), 0.0, lost - seen)
    return out


def fit_hand_visibility(
    data: VisibilityData,
    colour: str,
    joints: Sequence[str],
    *,
    bandwidths: Sequence[float] = BANDWIDTHS,
    folds: int = CV_FOLDS,
) -> HandVisibility:
    """Fit ``colour``'s model over ``joints``, the bandwidth chosen by blocked cross-validation.

    Raises
    ------
    VisibilityError
        An unknown colour or joint, fewer frames than folds, or no bandwidth given.
    """
    if colour not in data.colours:
        raise VisibilityError(f"no visibility data for the {colour} marker (have {', '.join(data.colours)})")
    unknown = [j for j in joints if j not in data.joint_names]
    if unknown or not joints:
        raise VisibilityError(f"visibility joints {list(joints)}: {unknown or 'none'} not in {data.joint_names}")
    if len(data.poses) < max(folds, 2) or not bandwidths or folds < 2:
        raise VisibilityError(f"need at least {max(folds, 2)} frames, {folds} >= 2 folds and a bandwidth")
    columns = [data.joint_names.index(j) for j in joints]
    raw = data.poses[:, columns]
    scale = np.ptp(raw, axis=0)
    scale[scale <= 1e-9] = 1.0  # a joint that never moved: any unit will do
    poses = raw / scale
    hidden = ~data.seen[:, data.colours.index(colour)]
    blocks = np.array_split(np.arange(len(poses)), folds)
    losses: dict[float, float] = {}
    scores: dict[float, tuple[float, float]] = {}
    for width in bandwidths:
        loss, right, base = 0.0, 0, 0
        for test in blocks:
            train = np.setdiff1d(np.arange(len(poses)), test)
            prior = float(hidden[train].mean())
            p = np.clip(expit(_logit(poses[train], hidden[train], poses[test], width)), 1e-6, 1 - 1e-6)
            truth = hidden[test]
            loss -= float(np.sum(np.where(truth, np.log(p), np.log1p(-p))))
            right += int(np.sum((p > 0.5) == truth))
            base += int(np.sum(truth == (prior > 0.5)))
        losses[float(width)] = loss / len(poses)
        scores[float(width)] = (right / len(poses), base / len(poses))
    best = min(losses, key=lambda w: (losses[w], w))
    cv = {
        "folds": folds,
        "log_loss": {f"{w:g}": round(v, 4) for w, v in losses.items()},
        "accuracy": round(scores[best][0], 4),
        "base_accuracy": round(scores[best][1], 4),
    }
    return HandVisibility(colour, tuple(joints), scale, poses, hidden, best, cv)


def plot_visibility(data: VisibilityData, predicted: np.ndarray, path: str | Path) -> Path:
    """``visibility.png``: per hand, where PONNET forward puts that hand at every explored pose, seen or hidden.

    ``predicted`` is (N, 3 C): forward's ``x, y, s`` per colour at ``data.poses``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(data.colours), figsize=(5 * len(data.colours), 4), squeeze=False)
    for i, colour in enumerate(data.colours):
        ax = axes[0, i]
        xy = predicted[:, 3 * i : 3 * i + 2]
        seen = data.seen[:, i]
        ax.scatter(xy[seen, 0], xy[seen, 1], s=6, c="tab:blue", label=f"seen ({int(seen.sum())})")
        ax.scatter(xy[~seen, 0], xy[~seen, 1], s=10, c="black", marker="x", label=f"hidden ({int((~seen).sum())})")
        ax.set_title(f"{colour} hand: explored poses, by what the camera saw")
        ax.set_xlabel("x (px, PONNET forward)")
        ax.set_ylabel("y (px)")
        ax.invert_yaxis()
        ax.legend(loc="best", fontsize=8)
    figure.tight_layout()
    path = Path(path)
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path
