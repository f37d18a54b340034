"""How one PONNET direction is trained: settings, history, the seeded split and the deterministic loop (torch, CPU).

:class:`TrainConfig` (validated settings) and :class:`TrainHistory` (what a fit did), the train / validation
split, the training-data hash for the sidecar, and :func:`train_network`, the Adam loop with early stopping
that :meth:`bhr_learning.stage2.ponnet.Ponnet.fit` runs on z-scored tensors.

Design: docs/design.md, "Stage 2: exploration, learned limits, PONNET".
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

__all__ = [
    "ACTIVATIONS",
    "TrainConfig",
    "TrainHistory",
    "check_activation",
    "data_sha256",
    "is_int",
    "is_real",
    "train_network",
    "train_validation_split",
]

# The hidden layer's nonlinearity; the names are scikit-learn's MLPRegressor names, so the benchmark can
# configure both libraries with one string.
ACTIVATIONS: dict[str, Callable[[], nn.Module]] = {
    "tanh": nn.Tanh,
    "relu": nn.ReLU,
    "logistic": nn.Sigmoid,
    "identity": nn.Identity,
}


# --- validation helpers (used by the dataclass defaults below) ---------------------------------------
def is_int(value: Any) -> bool:
    """True for a Python or numpy integer (not a bool)."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def is_real(value: Any) -> bool:
    """True for a finite Python or numpy real number (not a bool)."""
    return isinstance(value, int | float | np.floating) and not isinstance(value, bool) and math.isfinite(value)


def check_activation(name: Any) -> str:
    """``name`` if it is one of :data:`ACTIVATIONS`.

    Raises
    ------
    ValueError
        An unknown name (the message lists the valid ones).
    """
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; valid activations: {', '.join(ACTIVATIONS)}")
    return str(name)


# --- configuration and history ---------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainConfig:
    """How :meth:`~bhr_learning.stage2.ponnet.Ponnet.fit` trains.

    Attributes
    ----------
    hidden : int
        Units in the hidden layer (the study: 100).
    epochs : int
        Maximum passes over the training split (the study: 1000).
    lr : float
        Adam learning rate. 0.01 suits full-batch training on z-scored data (measured on stage-2-like data:
        1000 full-batch epochs reach a lower forward error than scikit-learn's default mini-batch Adam).
    batch_size : int or None
        Samples per gradient step; None = the whole training split (one step per epoch), which is the
        fastest on CPU for the ~2000 samples of stage 2.
    val_fraction : float
        Share of the samples held out for validation, in [0, 1). 0 = no validation (then ``patience`` must
        be None).
    patience : int or None
        Stop when the validation loss has not improved for this many epochs; None = always run ``epochs``.
    restore_best : bool
        Return the weights of the epoch with the lowest validation loss (True) or the last epoch's.
    weight_decay : float
        Adam's L2 penalty on the weights.
    activation : str
        Hidden nonlinearity, one of :data:`ACTIVATIONS` (``tanh``, ``relu``, ``logistic``, ``identity``).
    seed : int
        Seeds the initial weights, the split and the shuffles.
    threads : int
        torch intra-op threads while training. Default 1: at 2000 x 100 the network is far too small to gain
        from intra-op threads, a fixed count keeps the floating-point reduction order fixed, and the machine
        is shared.

    Notes
    -----
    Determinism: the weight initialisation draws from torch's global generator inside
    ``torch.random.fork_rng`` seeded with ``seed`` (the caller's generator state is left untouched); the split
    and the mini-batch shuffles use their own ``torch.Generator``; training runs with ``threads`` threads and
    ``torch.use_deterministic_algorithms``, both restored afterwards. The same seed on the same machine gives
    the same weights, bit for bit.
    """

    hidden: int = 100
    epochs: int = 1000
    lr: float = 0.01
    batch_size: int | None = None
    val_fraction: float = 0.2
    patience: int | None = 100
    restore_best: bool = True
    weight_decay: float = 0.0
    activation: str = "tanh"
    seed: int = 0
    threads: int = 1

    def __post_init__(self) -> None:
        check_activation(self.activation)
        checks = [
            ("hidden", is_int(self.hidden) and self.hidden >= 1, "an integer >= 1"),
            ("epochs", is_int(self.epochs) and self.epochs >= 1, "an integer >= 1"),
            ("lr", is_real(self.lr) and self.lr > 0, "a finite number > 0"),
            (
                "batch_size",
                self.batch_size is None or (is_int(self.batch_size) and self.batch_size >= 1),
                "None or an integer >= 1",
            ),
            ("val_fraction", is_real(self.val_fraction) and 0 <= self.val_fraction < 1, "in [0, 1)"),
            (
                "patience",
                self.patience is None or (is_int(self.patience) and self.patience >= 1),
                "None or an integer >= 1",
            ),
            ("restore_best", isinstance(self.restore_best, bool), "True or False"),
            ("weight_decay", is_real(self.weight_decay) and self.weight_decay >= 0, "a finite number >= 0"),
            ("seed", is_int(self.seed) and self.seed >= 0, "an integer >= 0"),
            ("threads", is_int(self.threads) and self.threads >= 1, "an integer >= 1"),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise ValueError(f"TrainConfig.{name} must be {expected}, got {getattr(self, name)!r}")
        if self.val_fraction == 0 and (self.patience is not None or self.restore_best):
            raise ValueError(
                "TrainConfig.val_fraction = 0 leaves no validation set: set patience=None and restore_best=False"
            )


@dataclass
class TrainHistory:
    """What happened while fitting one direction.

    Attributes
    ----------
    train_loss, val_loss : list of float
        Per epoch, the mean squared error of the z-scored outputs (dimensionless: 1.0 = predicting the mean)
        on the training split (mean over the epoch's batches) and on the validation split (after the epoch).
        ``val_loss`` is empty without a validation split.
    best_epoch : int
        Index (0-based, into the lists) of the epoch whose weights the model holds.
    stopped_early : bool
        True when the patience ran out before ``epochs``.
    seconds : float
        Wall time of the training loop.
    val_rmse : dict
        Output name -> RMSE on the validation split (training split without one) of the returned model, in
        the output's own units (px for marker features, rad for joints).
    """

    train_loss: list[float]
    val_loss: list[float]
    best_epoch: int
    stopped_early: bool
    seconds: float
    val_rmse: dict[str, float] = field(default_factory=dict)

    @property
    def epochs_run(self) -> int:
        """Number of epochs trained."""
        return len(self.train_loss)

    def summary(self) -> dict[str, Any]:
        """A JSON-ready summary (no per-epoch curves) for the sidecar."""
        best_val = self.val_loss[self.best_epoch] if self.val_loss else None
        return {
            "epochs_run": self.epochs_run,
            "best_epoch": self.best_epoch,
            "stopped_early": self.stopped_early,
            "seconds": self.seconds,
            "final_train_loss": self.train_loss[-1] if self.train_loss else None,
            "best_val_loss": best_val,
            "val_rmse": dict(self.val_rmse),
        }


# --- the training loop -----------------------------------------------------------------------------------
def train_network(
    net: nn.Module,
    x_train: torch.Tensor,
    y_train: torch.Tensor,
    x_val: torch.Tensor,
    y_val: torch.Tensor,
    config: TrainConfig,
    progress: bool | Callable[[int, float, float], None],
    teacher: nn.Module | None = None,
    joint_weight: float = 0.0,
    desc: str = "PONNET",
) -> TrainHistory:
    """Train ``net`` in place with Adam, early stopping and (``config.restore_best``) the best epoch's weights.

    Runs with ``config.threads`` torch threads and deterministic algorithms, both restored afterwards.

    Parameters
    ----------
    net : torch.nn.Module
        The network, acting on z-scored values; left in eval mode.
    x_train, y_train, x_val, y_val : torch.Tensor
        z-scored inputs and targets of the two splits (the validation ones may have 0 rows).
    config : TrainConfig
        Epochs, learning rate, batch size, patience, seed (the shuffles use ``seed + 1``).
    progress : bool or callable
        As for :meth:`bhr_learning.stage2.ponnet.Ponnet.fit`.
    teacher : torch.nn.Module or None
        A frozen forward network: the loss becomes ``mse(teacher(net(x)), x) + joint_weight * mse(net(x), y)``
        (the distal teacher); None = ``mse(net(x), y)``.
    joint_weight : float
        Weight of the joint term with a ``teacher``.
    desc : str
        The tqdm bar's label.

    Returns
    -------
    TrainHistory
        Without ``val_rmse`` (the caller measures it in raw units).
    """

    def objective(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        out = net(x)
        if teacher is None:
            return nn.functional.mse_loss(out, y)
        return nn.functional.mse_loss(teacher(out), x) + joint_weight * nn.functional.mse_loss(out, y)

    with _training_context(config.threads):
        optimiser = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        generator = torch.Generator().manual_seed(config.seed + 1)  # +1: not the split's stream
        n = len(x_train)
        batch = n if config.batch_size is None else min(config.batch_size, n)
        has_val = len(x_val) > 0
        train_loss: list[float] = []
        val_loss: list[float] = []
        best, best_epoch, best_state = math.inf, 0, None
        stopped_early = False
        bar = _progress_bar(progress, config.epochs, desc)
        start = time.perf_counter()
        try:
            for epoch in range(config.epochs):
                net.train()
                if batch == n:
                    optimiser.zero_grad(set_to_none=True)
                    loss = objective(x_train, y_train)
                    loss.backward()
                    optimiser.step()
                    epoch_loss = loss.item()
                else:
                    order = torch.randperm(n, generator=generator)
                    total = 0.0
                    for first in range(0, n, batch):
                        rows = order[first : first + batch]
                        optimiser.zero_grad(set_to_none=True)
                        loss = objective(x_train[rows], y_train[rows])
                        loss.backward()
                        optimiser.step()
                        total += loss.item() * len(rows)
                    epoch_loss = total / n
                train_loss.append(epoch_loss)
                monitored = epoch_loss
                if has_val:
                    net.eval()
                    with torch.no_grad():
                        monitored = objective(x_val, y_val).item()
                    val_loss.append(monitored)
                if monitored < best:
                    best, best_epoch = monitored, epoch
                    if config.restore_best:
                        best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
                if callable(progress):
                    progress(epoch, epoch_loss, monitored if has_val else math.nan)
                elif bar is not None:
                    bar.update(1)
                    if epoch % 25 == 0 or epoch == config.epochs - 1:
                        bar.set_postfix(train=f"{epoch_loss:.4g}", val=f"{monitored:.4g}" if has_val else "-")
                if config.patience is not None and epoch - best_epoch >= config.patience:
                    stopped_early = True
                    break
        finally:
            if bar is not None:
                bar.close()
        seconds = time.perf_counter() - start
        if config.restore_best and best_state is not None:
            net.load_state_dict(best_state)
        else:
            best_epoch = len(train_loss) - 1
        net.eval()
        return TrainHistory(train_loss, val_loss, best_epoch, stopped_early, seconds)


# --- data ------------------------------------------------------------------------------------------------
def train_validation_split(count: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The seeded random split :meth:`~bhr_learning.stage2.ponnet.Ponnet.fit` uses: ``(train_rows, val_rows)``.

    Each sorted.

    ``round(count * val_fraction)`` rows (at least 1 when ``val_fraction > 0`` and ``count > 1``) go to
    validation, drawn by a ``torch.Generator`` seeded with ``seed``.
    """
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    n_val = round(count * val_fraction)
    if val_fraction > 0 and count > 1:
        n_val = min(max(n_val, 1), count - 1)
    order = torch.randperm(count, generator=torch.Generator().manual_seed(seed)).numpy()
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def data_sha256(inputs: np.ndarray, targets: np.ndarray) -> str:
    """sha256 of a training set: shape and float64 bytes of the inputs, then of the targets (for the sidecar)."""
    digest = hashlib.sha256()
    for array in (inputs, targets):
        a = np.ascontiguousarray(array, dtype=np.float64)
        digest.update(repr(a.shape).encode())
        digest.update(a.tobytes())
    return digest.hexdigest()


# --- helpers ---------------------------------------------------------------------------------------------
@contextlib.contextmanager
def _training_context(threads: int) -> Iterator[None]:
    previous_threads = torch.get_num_threads()
    previous_deterministic = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(previous_deterministic)
        torch.set_num_threads(previous_threads)


def _progress_bar(progress: Any, total: int, desc: str):
    if progress is True:
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit="epoch", mininterval=0.5)
    if progress is False or progress is None or callable(progress):
        return None
    raise ValueError(f"progress must be True, False or a callable, got {progress!r}")
