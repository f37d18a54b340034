"""PONNET, the stage-2 network: joint angles <-> hand-marker features, ROS-free (torch, CPU).

Stage 2 of the pipeline: the robot explores its arm workspace and records, per camera frame, its joint angles
and what the camera sees of its hands, ``[x_red, y_red, s_red, x_green, y_green, s_green]`` (centroid px and
apparent size px of the right-hand red marker and the left-hand green marker; see
:func:`bhr_learning.datasets.exploration_dataset`). PONNET is the study's 3-layer backpropagation network
(input, one hidden layer of 100 units, output; trained for 1000 epochs) fitted in both directions:

- forward, joints -> markers: predicts what the camera will see for a pose (checks, figures, the cycle);
- inverse, markers -> joints: stage 3 turns each retargeted hand target into joint angles with it.

One :class:`Ponnet` is one direction. :meth:`Ponnet.fit` z-scores inputs and outputs with statistics of the
training split (stored in the model, so :meth:`Ponnet.predict` takes and returns raw units), splits train /
validation with a seeded generator, trains with Adam on the mean squared error of the normalised outputs,
stops early when the validation loss has not improved for ``patience`` epochs and restores the best weights.

Determinism: the weight initialisation draws from torch's global generator inside ``torch.random.fork_rng``
seeded with ``TrainConfig.seed`` (the caller's generator state is left untouched); the split and the
mini-batch shuffles use their own ``torch.Generator``. Training runs with ``torch.set_num_threads(threads)``
(default 1: at 2000 x 100 the network is far too small to gain from intra-op threads, a fixed count keeps the
floating-point reduction order fixed, and the machine is shared) and ``torch.use_deterministic_algorithms``,
both restored afterwards. The same seed on the same machine gives the same weights, bit for bit.

Files (DESIGN.md section 3): :meth:`Ponnet.save` writes ``<stem>.safetensors`` (the four weight tensors, no
pickle) and ``<stem>.json`` (architecture, column names, normalisation, training summary, library versions,
the sha256 of the training data and of the weights file). :meth:`Ponnet.load` checks the sidecar's format,
the weights' sha256 and the tensor shapes against the sidecar's architecture; every problem is one
:class:`PonnetFileError` naming the file and what is wrong.

Why the inverse is harder: a 3-joint arm reaches most hand positions with the elbow bent either way, so the
markers -> joints map is two-valued over the whole joint range; a least-squares network averages the
branches. The joint error of the inverse is therefore a poor score; :func:`cycle_error` (markers -> inverse ->
forward -> markers) measures what stage 3 needs: whether the joints it proposes put the hands where asked.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import json
import math
import os
import platform
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

__all__ = [
    "ACTIVATIONS",
    "FEATURES",
    "FILE_FORMAT",
    "FILE_FORMAT_VERSION",
    "INVERSE_METHODS",
    "Ponnet",
    "PonnetFileError",
    "TrainConfig",
    "TrainHistory",
    "cycle_error",
    "data_sha256",
    "fit_both",
    "plot_forward_predictions",
    "plot_learning_curves",
    "plot_workspace",
    "simulated_exploration",
    "train_validation_split",
]

FEATURES = ("x_red", "y_red", "s_red", "x_green", "y_green", "s_green")
# The hidden layer's nonlinearity; the names are scikit-learn's MLPRegressor names, so the benchmark can
# configure both libraries with one string.
ACTIVATIONS: dict[str, Callable[[], nn.Module]] = {
    "tanh": nn.Tanh,
    "relu": nn.ReLU,
    "logistic": nn.Sigmoid,
    "identity": nn.Identity,
}
INVERSE_METHODS = ("direct", "distal")
FILE_FORMAT = "bhr-ponnet"
FILE_FORMAT_VERSION = 1
_DTYPE = torch.float32
_TENSORS = ("hidden.weight", "hidden.bias", "output.weight", "output.bias")


class PonnetFileError(RuntimeError):
    """A PONNET file pair cannot be loaded: missing, damaged, truncated or not matching its sidecar."""


# --- validation helpers (used by the dataclass defaults below) ---------------------------------------
def _is_int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return isinstance(value, int | float | np.floating) and not isinstance(value, bool) and math.isfinite(value)


def _check_activation(name: Any) -> str:
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; valid activations: {', '.join(ACTIVATIONS)}")
    return str(name)


# --- configuration and history ---------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainConfig:
    """How :meth:`Ponnet.fit` trains.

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
        torch intra-op threads while training (see the module docstring for why 1).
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
        _check_activation(self.activation)
        checks = [
            ("hidden", _is_int(self.hidden) and self.hidden >= 1, "an integer >= 1"),
            ("epochs", _is_int(self.epochs) and self.epochs >= 1, "an integer >= 1"),
            ("lr", _is_real(self.lr) and self.lr > 0, "a finite number > 0"),
            (
                "batch_size",
                self.batch_size is None or (_is_int(self.batch_size) and self.batch_size >= 1),
                "None or an integer >= 1",
            ),
            ("val_fraction", _is_real(self.val_fraction) and 0 <= self.val_fraction < 1, "in [0, 1)"),
            (
                "patience",
                self.patience is None or (_is_int(self.patience) and self.patience >= 1),
                "None or an integer >= 1",
            ),
            ("restore_best", isinstance(self.restore_best, bool), "True or False"),
            ("weight_decay", _is_real(self.weight_decay) and self.weight_decay >= 0, "a finite number >= 0"),
            ("seed", _is_int(self.seed) and self.seed >= 0, "an integer >= 0"),
            ("threads", _is_int(self.threads) and self.threads >= 1, "an integer >= 1"),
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


# --- the network -----------------------------------------------------------------------------------------
class Ponnet:
    """One direction of PONNET: a 3-layer (input, hidden, output) network with stored z-score normalisation.

    Parameters
    ----------
    input_names, output_names : sequence of str
        Column names of the inputs and outputs (unique, non-empty), e.g. joint names and :data:`FEATURES`.
    hidden : int
        Hidden units.
    activation : str
        One of :data:`ACTIVATIONS`.
    seed : int
        Seeds the initial weights.

    Attributes
    ----------
    network : torch.nn.Module
        ``Sequential(hidden=Linear, activation, output=Linear)`` in float32, acting on z-scored values.
    input_mean, input_std, output_mean, output_std : numpy.ndarray
        Normalisation (identity until :meth:`fit`): ``z = (x - mean) / std``.
    history : TrainHistory or None
        Set by :meth:`fit`; a loaded model keeps the summary in ``training_summary`` instead.
    data_sha256 : str or None
        :func:`data_sha256` of the data it was fitted on.
    """

    def __init__(
        self,
        input_names: Sequence[str],
        output_names: Sequence[str],
        hidden: int = 100,
        activation: str = "tanh",
        seed: int = 0,
    ) -> None:
        self.input_names = _check_names("input_names", input_names)
        self.output_names = _check_names("output_names", output_names)
        if not (_is_int(hidden) and hidden >= 1):
            raise ValueError(f"hidden must be an integer >= 1, got {hidden!r}")
        self.hidden = int(hidden)
        self.activation = _check_activation(activation)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.network = _build_network(len(self.input_names), self.hidden, len(self.output_names), activation)
        n_in, n_out = len(self.input_names), len(self.output_names)
        self.input_mean, self.input_std = np.zeros(n_in), np.ones(n_in)
        self.output_mean, self.output_std = np.zeros(n_out), np.ones(n_out)
        self.history: TrainHistory | None = None
        self.training_summary: dict[str, Any] = {}
        self.config: TrainConfig | None = None
        self.data_sha256: str | None = None
        self.method: dict[str, Any] = {"name": "untrained"}

    def __repr__(self) -> str:
        return (
            f"Ponnet({list(self.input_names)} -> {list(self.output_names)}, hidden={self.hidden}, "
            f"activation={self.activation!r})"
        )

    # -- training ---------------------------------------------------------------------------------------
    @classmethod
    def fit(
        cls,
        X: np.ndarray,  # noqa: N803 - X, Y: the names of the documented API (inputs, targets)
        Y: np.ndarray,  # noqa: N803
        input_names: Sequence[str],
        output_names: Sequence[str],
        config: TrainConfig = TrainConfig(),
        progress: bool | Callable[[int, float, float], None] = False,
    ) -> tuple[Ponnet, TrainHistory]:
        """Normalise, split, train and early-stop one direction.

        Parameters
        ----------
        X : numpy.ndarray
            (N, len(input_names)) inputs in raw units.
        Y : numpy.ndarray
            (N, len(output_names)) targets in raw units.
        input_names, output_names : sequence of str
            Column names.
        config : TrainConfig
            Architecture and training settings.
        progress : bool or callable
            True: a tqdm bar on stderr. A callable is called after every epoch as
            ``progress(epoch, train_loss, val_loss)`` (``val_loss`` NaN without a validation split).

        Returns
        -------
        (Ponnet, TrainHistory)

        Raises
        ------
        ValueError
            Wrong shapes, too few samples, or a NaN / infinite value (naming the column and row).
        """
        return cls._fit(X, Y, input_names, output_names, config, progress)

    @classmethod
    def fit_distal(
        cls,
        forward: Ponnet,
        markers: np.ndarray,
        joints: np.ndarray,
        config: TrainConfig = TrainConfig(),
        joint_weight: float = 0.01,
        progress: bool | Callable[[int, float, float], None] = False,
    ) -> tuple[Ponnet, TrainHistory]:
        """Fit the inverse (markers -> joints) through a trained forward model (a "distal teacher").

        The loss is the forward model's error on the inverse's joints, ``|f(g(m)) - m|^2``, plus
        ``joint_weight * |g(m) - q|^2``, all in z-scored units, with the forward network frozen. Where the arm
        reaches a hand position with the elbow bent either way, the direct fit averages the two branches (a
        pose that puts the hand elsewhere); this loss asks only for joints that put the hand where asked, and
        the small joint term picks, smoothly, the branch nearest the data. The inverse is the same 3-layer
        network as :meth:`fit`; it takes the forward model's normalisation (inputs = the forward's outputs).

        Parameters
        ----------
        forward : Ponnet
            The trained forward direction (joints -> markers).
        markers : numpy.ndarray
            (N, n_markers) inputs, columns ``forward.output_names``.
        joints : numpy.ndarray
            (N, n_joints) the joint angles observed with them, columns ``forward.input_names``.
        config : TrainConfig
            As for :meth:`fit` (the same seed gives the same split as the forward's).
        joint_weight : float
            Weight of the joint term, >= 0.
        progress : bool or callable
            As for :meth:`fit`.

        Returns
        -------
        (Ponnet, TrainHistory)
            ``TrainHistory`` losses are the combined loss; ``val_rmse`` is the joint RMSE (rad).
        """
        if not (_is_real(joint_weight) and joint_weight >= 0):
            raise ValueError(f"joint_weight must be a finite number >= 0, got {joint_weight!r}")
        return cls._fit(
            markers, joints, forward.output_names, forward.input_names, config, progress, forward, float(joint_weight)
        )

    @classmethod
    def _fit(
        cls,
        inputs: np.ndarray,
        targets: np.ndarray,
        input_names: Sequence[str],
        output_names: Sequence[str],
        config: TrainConfig,
        progress: bool | Callable[[int, float, float], None],
        through: Ponnet | None = None,
        joint_weight: float = 0.0,
    ) -> tuple[Ponnet, TrainHistory]:
        model = cls(input_names, output_names, config.hidden, config.activation, config.seed)
        x = model._check_array("X", inputs, model.input_names)
        y = model._check_array("Y", targets, model.output_names)
        if len(x) != len(y):
            raise ValueError(f"X has {len(x)} rows but Y has {len(y)}")
        train_idx, val_idx = train_validation_split(len(x), config.val_fraction, config.seed)
        if len(train_idx) < 2 or (config.val_fraction > 0 and len(val_idx) < 1):
            raise ValueError(
                f"{len(x)} samples are too few for val_fraction={config.val_fraction}: need at least 2 to train "
                "and 1 to validate"
            )
        if through is None:
            model.input_mean, model.input_std = _z_stats(x[train_idx])
            model.output_mean, model.output_std = _z_stats(y[train_idx])
            model.method = {"name": "direct"}
            teacher = None
        else:
            # The loss composes the two networks in z-space, so the inverse must speak the forward's units.
            model.input_mean, model.input_std = through.output_mean.copy(), through.output_std.copy()
            model.output_mean, model.output_std = through.input_mean.copy(), through.input_std.copy()
            model.method = {"name": "distal", "joint_weight": joint_weight, "forward_data_sha256": through.data_sha256}
            teacher = copy.deepcopy(through.network).eval().requires_grad_(False)
        model.data_sha256 = data_sha256(x, y)
        model.config = config
        zx = torch.from_numpy(model._normalise_inputs(x)).to(_DTYPE)
        zy = torch.from_numpy((y - model.output_mean) / model.output_std).to(_DTYPE)
        t_train, t_val = torch.from_numpy(train_idx), torch.from_numpy(val_idx)
        with _training_context(config.threads):
            history = model._train(
                zx[t_train], zy[t_train], zx[t_val], zy[t_val], config, progress, teacher, joint_weight
            )
        rows = val_idx if len(val_idx) else train_idx
        rmse = np.sqrt(np.mean((model.predict(x[rows]) - y[rows]) ** 2, axis=0))
        history.val_rmse = {n: float(v) for n, v in zip(model.output_names, rmse, strict=True)}
        model.history = history
        model.training_summary = history.summary()
        return model, history

    def _train(
        self,
        x_train: torch.Tensor,
        y_train: torch.Tensor,
        x_val: torch.Tensor,
        y_val: torch.Tensor,
        config: TrainConfig,
        progress: bool | Callable[[int, float, float], None],
        teacher: nn.Module | None,
        joint_weight: float,
    ) -> TrainHistory:
        net = self.network

        def objective(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
            out = net(x)
            if teacher is None:
                return nn.functional.mse_loss(out, y)
            return nn.functional.mse_loss(teacher(out), x) + joint_weight * nn.functional.mse_loss(out, y)

        optimiser = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        generator = torch.Generator().manual_seed(config.seed + 1)  # +1: not the split's stream
        n = len(x_train)
        batch = n if config.batch_size is None else min(config.batch_size, n)
        has_val = len(x_val) > 0
        train_loss: list[float] = []
        val_loss: list[float] = []
        best, best_epoch, best_state = math.inf, 0, None
        stopped_early = False
        bar = _progress_bar(progress, config.epochs, f"PONNET {self.input_names[0]}.. -> {self.output_names[0]}..")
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

    # -- inference --------------------------------------------------------------------------------------
    def predict(self, X: np.ndarray) -> np.ndarray:  # noqa: N803 - the documented API's name
        """Outputs for inputs in raw units.

        Parameters
        ----------
        X : numpy.ndarray
            (N, n_inputs) or one sample (n_inputs,); N may be 0.

        Returns
        -------
        numpy.ndarray
            float64, (N, n_outputs), or (n_outputs,) for one sample.

        Raises
        ------
        ValueError
            Wrong width, or a NaN / infinite input (naming the column and the first bad row).
        """
        single = np.ndim(X) == 1
        x = self._check_array("X", np.atleast_2d(X) if single else X, self.input_names)
        z = torch.from_numpy(self._normalise_inputs(x)).to(_DTYPE)
        with torch.inference_mode():
            out = self.network(z).numpy().astype(np.float64)
        out = out * self.output_std + self.output_mean
        return out[0] if single else out

    def _normalise_inputs(self, x: np.ndarray) -> np.ndarray:
        return (x - self.input_mean) / self.input_std

    def _check_array(self, what: str, values: Any, names: tuple[str, ...]) -> np.ndarray:
        x = np.asarray(values, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != len(names):
            raise ValueError(f"{what} must have shape (N, {len(names)}) for columns {list(names)}, got {x.shape}")
        bad = ~np.isfinite(x)
        if bad.any():
            column = int(np.argmax(bad.any(axis=0)))
            row = int(np.argmax(bad[:, column]))
            raise ValueError(
                f"{what} column {names[column]!r} has a non-finite value ({x[row, column]}) at row {row}"
                f" ({int(bad.sum())} non-finite values in all)"
            )
        return x

    # -- files ------------------------------------------------------------------------------------------
    def save(self, path_stem: str | os.PathLike[str]) -> tuple[Path, Path]:
        """Write ``<stem>.safetensors`` (weights) and ``<stem>.json`` (sidecar); parent folders are created.

        Each file is written to a temporary name and renamed, so a crash never leaves half a file under
        the real name. Returns ``(weights_path, sidecar_path)``.
        """
        from safetensors.torch import save as safetensors_bytes

        weights_path, sidecar_path = _paths(path_stem)
        weights_path.parent.mkdir(parents=True, exist_ok=True)
        state = {k: v.detach().contiguous() for k, v in self.network.state_dict().items()}
        # One metadata key only: safetensors writes its metadata map in hash order, and a single key keeps the
        # bytes (and so the sha256) of the same weights the same from one save to the next.
        payload = safetensors_bytes(state, metadata={"format": f"{FILE_FORMAT}/{FILE_FORMAT_VERSION}"})
        sidecar = {
            "format": FILE_FORMAT,
            "format_version": FILE_FORMAT_VERSION,
            "weights_file": weights_path.name,
            "weights_sha256": hashlib.sha256(payload).hexdigest(),
            "architecture": {
                "layers": [len(self.input_names), self.hidden, len(self.output_names)],
                "activation": self.activation,
                "dtype": str(_DTYPE).removeprefix("torch."),
                "tensors": {k: list(v.shape) for k, v in state.items()},
            },
            "input_names": list(self.input_names),
            "output_names": list(self.output_names),
            "normalisation": {
                "rule": "z = (value - mean) / std, for inputs and outputs",
                "input_mean": self.input_mean.tolist(),
                "input_std": self.input_std.tolist(),
                "output_mean": self.output_mean.tolist(),
                "output_std": self.output_std.tolist(),
            },
            "training": {
                "config": asdict(self.config) if self.config is not None else None,
                "method": self.method,
                "history": self.training_summary or None,
                "data_sha256": self.data_sha256,
            },
            "versions": _versions(),
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
        }
        _write_atomic(weights_path, payload)
        _write_atomic(sidecar_path, (json.dumps(sidecar, indent=2) + "\n").encode())
        return weights_path, sidecar_path

    @classmethod
    def load(cls, path_stem: str | os.PathLike[str]) -> Ponnet:
        """Read a model written by :meth:`save` (``path_stem`` with or without the ``.json`` suffix).

        Raises
        ------
        PonnetFileError
            A file is missing or unreadable, the sidecar is not a PONNET sidecar or lacks a field, the
            weights' sha256 differs from the sidecar's (damaged, truncated or replaced), or the tensors do not
            match the sidecar's architecture. The message names the file.
        """
        from safetensors.torch import load as safetensors_load

        weights_path, sidecar_path = _paths(path_stem)
        sidecar = _read_sidecar(sidecar_path)
        try:
            names_in = _check_names("input_names", sidecar["input_names"])
            names_out = _check_names("output_names", sidecar["output_names"])
            arch = sidecar["architecture"]
            layers = [int(v) for v in arch["layers"]]
            activation = _check_activation(arch["activation"])
            if len(layers) != 3 or layers[0] != len(names_in) or layers[2] != len(names_out) or layers[1] < 1:
                raise ValueError(
                    f"architecture layers {layers} do not fit {len(names_in)} inputs and {len(names_out)} outputs"
                )
            if arch.get("dtype") != str(_DTYPE).removeprefix("torch."):
                raise ValueError(f"architecture dtype {arch.get('dtype')!r} is not supported (expected float32)")
            norm = sidecar["normalisation"]
            stats = {}
            sizes = {"input_mean": layers[0], "input_std": layers[0], "output_mean": layers[2], "output_std": layers[2]}
            for key, size in sizes.items():
                values = np.asarray(norm[key], dtype=np.float64)
                if values.shape != (size,) or not np.isfinite(values).all():
                    raise ValueError(f"normalisation {key} must be {size} finite numbers, got {norm[key]!r}")
                if key.endswith("std") and (values <= 0).any():
                    raise ValueError(f"normalisation {key} must be > 0, got {norm[key]!r}")
                stats[key] = values
            expected_sha = str(sidecar["weights_sha256"])
        except (KeyError, TypeError, ValueError) as exc:
            detail = f"missing field {exc}" if isinstance(exc, KeyError) else str(exc)
            raise PonnetFileError(f"{sidecar_path}: not a valid PONNET sidecar: {detail}") from exc

        try:
            payload = weights_path.read_bytes()
        except FileNotFoundError:
            raise PonnetFileError(
                f"{weights_path}: PONNET weights file is missing (its sidecar {sidecar_path.name} exists)"
            ) from None
        except OSError as exc:
            raise PonnetFileError(f"{weights_path}: cannot read PONNET weights: {exc}") from exc
        actual_sha = hashlib.sha256(payload).hexdigest()
        if actual_sha != expected_sha:
            raise PonnetFileError(
                f"{weights_path}: sha256 {actual_sha[:16]}... does not match {expected_sha[:16]}... in "
                f"{sidecar_path.name}: the weights file is damaged, truncated or not the one the sidecar describes"
            )
        try:
            state = safetensors_load(payload)
        except Exception as exc:  # safetensors raises its own SafetensorError and others for bad headers
            raise PonnetFileError(f"{weights_path}: not a readable safetensors file: {exc}") from exc

        model = cls(names_in, names_out, layers[1], activation)
        expected_shapes = {k: tuple(v.shape) for k, v in model.network.state_dict().items()}
        if set(state) != set(expected_shapes):
            raise PonnetFileError(
                f"{weights_path}: architecture mismatch: tensors {sorted(state)} but {sidecar_path.name} describes "
                f"{sorted(expected_shapes)}"
            )
        for key, shape in expected_shapes.items():
            if tuple(state[key].shape) != shape or state[key].dtype != _DTYPE:
                raise PonnetFileError(
                    f"{weights_path}: architecture mismatch: {key} is {tuple(state[key].shape)} {state[key].dtype}, "
                    f"but {sidecar_path.name} describes layers {layers} -> {shape} {_DTYPE}"
                )
        model.network.load_state_dict(state)
        model.network.eval()
        model.input_mean, model.input_std = stats["input_mean"], stats["input_std"]
        model.output_mean, model.output_std = stats["output_mean"], stats["output_std"]
        training = sidecar.get("training") or {}
        model.training_summary = training.get("history") or {}
        model.data_sha256 = training.get("data_sha256")
        model.method = training.get("method") or {"name": "unknown"}
        config = training.get("config")
        if isinstance(config, dict):
            with contextlib.suppress(TypeError, ValueError):  # an older or hand-edited config is informative only
                model.config = TrainConfig(**config)
        return model


# --- both directions ------------------------------------------------------------------------------------
def fit_both(
    joints: np.ndarray,
    markers: np.ndarray,
    joint_names: Sequence[str],
    config: TrainConfig = TrainConfig(),
    progress: bool = False,
    inverse: str = "direct",
    joint_weight: float = 0.01,
) -> tuple[Ponnet, Ponnet, dict[str, TrainHistory]]:
    """Fit the forward (joints -> :data:`FEATURES`) and inverse (:data:`FEATURES` -> joints) networks.

    Both use ``config`` and therefore the same seed, so the same rows land in their validation splits.

    Parameters
    ----------
    joints : numpy.ndarray
        (N, len(joint_names)) joint angles, rad.
    markers : numpy.ndarray
        (N, 6) marker features in :data:`FEATURES` order, px.
    joint_names : sequence of str
    config : TrainConfig
    progress : bool
        tqdm bars on stderr.
    inverse : str
        ``"direct"`` (the study: the inverse fitted to the joints, :meth:`Ponnet.fit`) or ``"distal"``
        (fitted through the forward model, :meth:`Ponnet.fit_distal`; several times lower :func:`cycle_error`
        where the arm reaches a point with the elbow either way).
    joint_weight : float
        The joint term's weight for ``"distal"``.

    Returns
    -------
    (forward, inverse, {"forward": TrainHistory, "inverse": TrainHistory})
    """
    if inverse not in INVERSE_METHODS:
        raise ValueError(f"unknown inverse method {inverse!r}; valid methods: {', '.join(INVERSE_METHODS)}")
    forward, h_forward = Ponnet.fit(joints, markers, joint_names, FEATURES, config, progress)
    if inverse == "direct":
        backward, h_inverse = Ponnet.fit(markers, joints, FEATURES, joint_names, config, progress)
    else:
        backward, h_inverse = Ponnet.fit_distal(forward, markers, joints, config, joint_weight, progress)
    return forward, backward, {"forward": h_forward, "inverse": h_inverse}


def cycle_error(forward: Ponnet, inverse: Ponnet, markers: np.ndarray) -> np.ndarray:
    """Per-sample pixel error of markers -> inverse -> forward -> markers.

    Parameters
    ----------
    forward, inverse : Ponnet
        The two directions (the forward's outputs must be the inverse's inputs and vice versa).
    markers : numpy.ndarray
        (N, 6) marker features (px).

    Returns
    -------
    numpy.ndarray
        (N,) Euclidean norm, over the six features, of the forward model's prediction for the inverse's joint
        angles minus the asked-for markers (px).
    """
    if forward.input_names != inverse.output_names or forward.output_names != inverse.input_names:
        raise ValueError(
            f"forward {forward!r} and inverse {inverse!r} are not two directions of one map (column names differ)"
        )
    markers = inverse._check_array("markers", markers, inverse.input_names)
    return np.linalg.norm(forward.predict(inverse.predict(markers)) - markers, axis=1)


# --- data ------------------------------------------------------------------------------------------------
def train_validation_split(count: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The seeded random split :meth:`Ponnet.fit` uses: ``(train_rows, val_rows)``, each sorted.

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
    (joints (count, 6) rad, markers (count, 6) px in :data:`FEATURES` order, joint names)

    Raises
    ------
    RuntimeError
        When ``max_draws`` poses do not give ``count`` rows.
    """
    from bhr_perception.render import SitRenderer  # only this helper needs perception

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


# --- figures ---------------------------------------------------------------------------------------------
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
    observed = forward._check_array("markers", markers, forward.output_names)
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


# --- helpers ---------------------------------------------------------------------------------------------
def _check_names(what: str, names: Any) -> tuple[str, ...]:
    if isinstance(names, str) or not isinstance(names, Sequence):
        raise ValueError(f"{what} must be a sequence of column names, got {names!r}")
    out = tuple(names)
    if not out or not all(isinstance(n, str) and n for n in out):
        raise ValueError(f"{what} must be non-empty strings, got {list(out)!r}")
    if len(set(out)) != len(out):
        raise ValueError(f"{what} has duplicates: {list(out)!r}")
    return out


def _build_network(n_in: int, hidden: int, n_out: int, activation: str) -> nn.Sequential:
    layers = OrderedDict(
        hidden=nn.Linear(n_in, hidden), activation=ACTIVATIONS[activation](), output=nn.Linear(hidden, n_out)
    )
    return nn.Sequential(layers).to(_DTYPE).eval()


def _z_stats(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = values.mean(axis=0)
    std = values.std(axis=0)
    # A constant column carries no information; std 1 keeps it finite (it normalises to 0).
    std = np.where(std > 1e-12 * np.maximum(np.abs(mean), 1.0), std, 1.0)
    return mean, std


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


def _paths(path_stem: str | os.PathLike[str]) -> tuple[Path, Path]:
    stem = Path(path_stem)
    if stem.suffix in (".json", ".safetensors"):
        stem = stem.with_suffix("")
    return stem.with_name(stem.name + ".safetensors"), stem.with_name(stem.name + ".json")


def _read_sidecar(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise PonnetFileError(f"{path}: PONNET sidecar is missing (expected next to the .safetensors file)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PonnetFileError(f"{path}: cannot read PONNET sidecar: {exc}") from exc
    try:
        sidecar = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PonnetFileError(f"{path}: PONNET sidecar is not valid JSON (damaged or truncated?): {exc}") from exc
    if not isinstance(sidecar, dict) or sidecar.get("format") != FILE_FORMAT:
        found = sidecar.get("format") if isinstance(sidecar, dict) else type(sidecar).__name__
        raise PonnetFileError(f"{path}: not a PONNET sidecar (format {found!r}, expected {FILE_FORMAT!r})")
    if sidecar.get("format_version") != FILE_FORMAT_VERSION:
        raise PonnetFileError(
            f"{path}: PONNET sidecar format_version {sidecar.get('format_version')!r} is not supported "
            f"(this version reads {FILE_FORMAT_VERSION})"
        )
    return sidecar


def _write_atomic(path: Path, data: bytes) -> None:
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        temporary.write_bytes(data)
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


def _versions() -> dict[str, str]:
    import safetensors

    try:
        bhr = metadata.version("bhr_learning")
    except metadata.PackageNotFoundError:
        bhr = "not installed"
    return {
        "bhr_learning": bhr,
        "torch": torch.__version__,
        "numpy": np.__version__,
        "safetensors": safetensors.__version__,
        "python": platform.python_version(),
    }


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
