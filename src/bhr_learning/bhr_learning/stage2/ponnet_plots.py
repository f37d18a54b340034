"""PONNET's figures: learning curves, forward predictions against observations, the hands' workspace.

Bare matplotlib Figures rendered by Agg (no pyplot, no GUI backend), written as PNGs into the run folder by
:func:`bhr_learning.stage2.learn.learn_stage2`.

Design: docs/design.md, "Stage 2: exploration, learned limits, PONNET".
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from bhr_learning.stage2.ponnet import FEATURES, Ponnet, check_columns
from bhr_learning.stage2.ponnet_training import TrainHistory

__all__ = ["plot_forward_predictions", "plot_learning_curves", "plot_workspace"]


def plot_learning_curves(histories: TrainHistory | Mapping[str, TrainHistory], path: str | os.PathLike[str]) -> Path:
    """Training and validation loss per epoch (log scale), one panel per direction; the kept epoch marked."""
    if isinstance(histories, TrainHistory):
        histories = {"PONNET": histories}
    fig = _figure(figsize=(5.0 * len(histories), 3.8))
    for i, (name, history) in enumerate(histories.items()):
        ax = fig.add_subplot(1, len(histories), i + 1)
        epochs = np.arange(1, history.epochs_run + 1)
        ax.semilogy(epochs, history.train_loss, label="training", color="tab:blue")
        if history.val_loss:
            ax.semilogy(epochs, history.val_loss, label="validation", color="tab:orange")
        ax.axvline(history.best_epoch + 1, color="grey", ls="--", lw=1, label=f"kept: epoch {history.best_epoch + 1}")
        stop = ", stopped early" if history.stopped_early else ""
        ax.set_title(f"{name} ({history.seconds:.1f} s{stop})")
        ax.set_xlabel("epoch")
        ax.set_ylabel("MSE of z-scored outputs")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    return _save(fig, path)


def plot_forward_predictions(
    forward: Ponnet, joints: np.ndarray, markers: np.ndarray, path: str | os.PathLike[str]
) -> Path:
    """Forward-model prediction against observed value, one panel per marker feature, with the RMSE."""
    predicted = forward.predict(joints)
    observed = check_columns("markers", markers, forward.output_names)
    n = len(forward.output_names)
    cols = 3 if n % 3 == 0 else n
    rows = math.ceil(n / cols)
    fig = _figure(figsize=(4.0 * cols, 3.6 * rows))
    for i, name in enumerate(forward.output_names):
        ax = fig.add_subplot(rows, cols, i + 1)
        colour = "tab:red" if "red" in name else "tab:green" if "green" in name else "tab:blue"
        ax.scatter(observed[:, i], predicted[:, i], s=4, alpha=0.5, color=colour)
        lo, hi = float(observed[:, i].min()), float(observed[:, i].max())
        ax.plot([lo, hi], [lo, hi], color="black", lw=1)
        rmse = float(np.sqrt(np.mean((predicted[:, i] - observed[:, i]) ** 2)))
        ax.set_title(f"{name}: RMSE {rmse:.2f}")
        ax.set_xlabel("observed")
        ax.set_ylabel("forward model")
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"PONNET forward predictions vs observed markers ({len(observed)} samples)")
    return _save(fig, path)


def plot_workspace(
    markers: np.ndarray,
    path: str | os.PathLike[str],
    *,
    predicted: np.ndarray | None = None,
    image_size: tuple[int, int] = (640, 480),
) -> Path:
    """The hands' workspace in the image: each hand's marker positions, dot area growing with marker size.

    Parameters
    ----------
    markers : numpy.ndarray
        (N, 6) observed marker features in :data:`FEATURES` order (or the forward model's predictions).
    path : path
        PNG to write.
    predicted : numpy.ndarray, optional
        (M, 6) the forward model's predictions (e.g. for joint poses sampled within the limits): drawn in a
        second panel, the learned workspace.
    image_size : (int, int)
        Width and height of the camera image, px.

    Each panel marks every hand's extreme points (leftmost, rightmost, highest and lowest marker), the 8
    limit points stage 3 maps the human's onto.
    """
    panels = [("observed", np.asarray(markers, dtype=float))]
    if predicted is not None:
        panels.append(("learned workspace (forward model)", np.asarray(predicted, dtype=float)))
    for title, data in panels:
        if data.ndim != 2 or data.shape[1] != len(FEATURES):
            raise ValueError(f"{title} markers must have shape (N, 6) for columns {list(FEATURES)}, got {data.shape}")
    width, height = image_size
    fig = _figure(figsize=(6.0 * len(panels), 4.9))
    for i, (title, data) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), i + 1)
        for offset, colour, hand in ((0, "tab:red", "right hand (red)"), (3, "tab:green", "left hand (green)")):
            x, y, s = data[:, offset], data[:, offset + 1], data[:, offset + 2]
            ax.scatter(x, y, s=np.clip(s, 1, None) ** 2 / 40.0, color=colour, alpha=0.25, lw=0, label=hand)
            extremes = [int(np.argmin(x)), int(np.argmax(x)), int(np.argmin(y)), int(np.argmax(y))]
            ax.scatter(x[extremes], y[extremes], marker="x", s=60, color="black")
        ax.add_patch(_rectangle(width, height))
        # The image frame, widened to show predictions that fall outside it (a forward model extrapolating).
        xs, ys = data[:, [0, 3]], data[:, [1, 4]]
        pad = 0.05 * width
        ax.set_xlim(min(0.0, float(xs.min())) - pad, max(float(width), float(xs.max())) + pad)
        ax.set_ylim(max(float(height), float(ys.max())) + pad, min(0.0, float(ys.min())) - pad)  # rows grow down
        ax.set_aspect("equal")
        ax.set_title(f"{title}\n{len(data)} samples, x = limit points", fontsize="medium")
        ax.set_xlabel("x [px]")
        ax.set_ylabel("y [px]")
        ax.legend(loc="lower right", fontsize="small")
    return _save(fig, path)


def _figure(figsize: tuple[float, float]):
    # A bare Figure (no pyplot): no global figure state and no GUI backend, PNGs are rendered by Agg.
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout="constrained")


def _rectangle(width: int, height: int):
    from matplotlib.patches import Rectangle

    return Rectangle((0, 0), width, height, fill=False, color="black", lw=1)


def _save(fig, path: str | os.PathLike[str]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
