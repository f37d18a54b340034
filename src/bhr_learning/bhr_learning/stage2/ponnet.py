"""PONNET, the stage-2 network: joint angles <-> hand-marker features, ROS-free (torch, CPU).

The study's 3-layer backpropagation network (one hidden layer of 100 units, 1000 epochs), fitted both ways on
``[x_red, y_red, s_red, x_green, y_green, s_green]``: forward (joints -> markers: what the camera will see)
and inverse (markers -> joints: what stage 3 drives the arms with). One :class:`Ponnet` is one direction; it
stores its z-score normalisation, so :meth:`Ponnet.predict` takes and returns raw units. Training settings
and loop: :mod:`bhr_learning.stage2.ponnet_training`; files: :mod:`bhr_learning.stage2.ponnet_files`;
figures: :mod:`bhr_learning.stage2.ponnet_plots`.

Design: docs/design.md, "Stage 2: exploration, learned limits, PONNET".
"""

from __future__ import annotations

import contextlib
import copy
import os
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from bhr_learning.stage2.ponnet_files import (
    DTYPE,
    PonnetFile,
    PonnetFileError,
    check_names,
    ponnet_paths,
    read_ponnet,
    write_ponnet,
)
from bhr_learning.stage2.ponnet_training import (
    ACTIVATIONS,
    TrainConfig,
    TrainHistory,
    check_activation,
    data_sha256,
    is_int,
    is_real,
    train_network,
    train_validation_split,
)

__all__ = [
    "FEATURES",
    "INVERSE_METHODS",
    "Ponnet",
    "check_columns",
    "cycle_error",
    "fit_both",
]

FEATURES = ("x_red", "y_red", "s_red", "x_green", "y_green", "s_green")
INVERSE_METHODS = ("direct", "distal")


# --- the network -----------------------------------------------------------------------------------------
class Ponnet:
    """One direction of PONNET: a 3-layer (input, hidden, output) network with stored z-score normalisation.

    :meth:`fit` z-scores inputs and outputs with statistics of the training split, splits train / validation
    with a seeded generator, trains with Adam on the mean squared error of the normalised outputs, stops early
    when the validation loss has not improved for ``patience`` epochs and restores the best weights.

    Parameters
    ----------
    input_names, output_names : sequence of str
        Column names of the inputs and outputs (unique, non-empty), e.g. joint names and :data:`FEATURES`.
    hidden : int
        Hidden units.
    activation : str
        One of :data:`~bhr_learning.stage2.ponnet_training.ACTIVATIONS`.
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
        :func:`~bhr_learning.stage2.ponnet_training.data_sha256` of the data it was fitted on.
    """

    def __init__(
        self,
        input_names: Sequence[str],
        output_names: Sequence[str],
        hidden: int = 100,
        activation: str = "tanh",
        seed: int = 0,
    ) -> None:
        self.input_names = check_names("input_names", input_names)
        self.output_names = check_names("output_names", output_names)
        if not (is_int(hidden) and hidden >= 1):
            raise ValueError(f"hidden must be an integer >= 1, got {hidden!r}")
        self.hidden = int(hidden)
        self.activation = check_activation(activation)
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
        if not (is_real(joint_weight) and joint_weight >= 0):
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
        x = check_columns("X", inputs, model.input_names)
        y = check_columns("Y", targets, model.output_names)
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
        zx = torch.from_numpy(model._normalise_inputs(x)).to(DTYPE)
        zy = torch.from_numpy((y - model.output_mean) / model.output_std).to(DTYPE)
        t_train, t_val = torch.from_numpy(train_idx), torch.from_numpy(val_idx)
        desc = f"PONNET {model.input_names[0]}.. -> {model.output_names[0]}.."
        history = train_network(
            model.network, zx[t_train], zy[t_train], zx[t_val], zy[t_val], config, progress, teacher, joint_weight, desc
        )
        rows = val_idx if len(val_idx) else train_idx
        rmse = np.sqrt(np.mean((model.predict(x[rows]) - y[rows]) ** 2, axis=0))
        history.val_rmse = {n: float(v) for n, v in zip(model.output_names, rmse, strict=True)}
        model.history = history
        model.training_summary = history.summary()
        return model, history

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
        x = check_columns("X", np.atleast_2d(X) if single else X, self.input_names)
        z = torch.from_numpy(self._normalise_inputs(x)).to(DTYPE)
        with torch.inference_mode():
            out = self.network(z).numpy().astype(np.float64)
        out = out * self.output_std + self.output_mean
        return out[0] if single else out

    def _normalise_inputs(self, x: np.ndarray) -> np.ndarray:
        return (x - self.input_mean) / self.input_std

    # -- files ------------------------------------------------------------------------------------------
    def save(self, path_stem: str | os.PathLike[str]) -> tuple[Path, Path]:
        """Write ``<stem>.safetensors`` (weights) and ``<stem>.json`` (sidecar) by
        :func:`~bhr_learning.stage2.ponnet_files.write_ponnet`; returns ``(weights_path, sidecar_path)``."""
        training = {
            "config": asdict(self.config) if self.config is not None else None,
            "method": self.method,
            "history": self.training_summary or None,
            "data_sha256": self.data_sha256,
        }
        normalisation = {
            "input_mean": self.input_mean,
            "input_std": self.input_std,
            "output_mean": self.output_mean,
            "output_std": self.output_std,
        }
        layers = (len(self.input_names), self.hidden, len(self.output_names))
        state = dict(self.network.state_dict())
        return write_ponnet(
            path_stem,
            PonnetFile(self.input_names, self.output_names, layers, self.activation, normalisation, state, training),
        )

    @classmethod
    def load(cls, path_stem: str | os.PathLike[str]) -> Ponnet:
        """Read a model written by :meth:`save` (``path_stem`` with or without the ``.json`` suffix).

        Raises
        ------
        PonnetFileError
            As :func:`~bhr_learning.stage2.ponnet_files.read_ponnet`, or the sidecar names an unknown
            activation. The message names the file.
        """
        stored = read_ponnet(path_stem)
        try:
            activation = check_activation(stored.activation)
        except ValueError as exc:
            sidecar = ponnet_paths(path_stem)[1]
            raise PonnetFileError(f"{sidecar}: not a valid PONNET sidecar: {exc}") from exc
        model = cls(stored.input_names, stored.output_names, stored.layers[1], activation)
        model.network.load_state_dict(stored.state)
        model.network.eval()
        norm = stored.normalisation
        model.input_mean, model.input_std = norm["input_mean"], norm["input_std"]
        model.output_mean, model.output_std = norm["output_mean"], norm["output_std"]
        training = stored.training
        model.training_summary = training.get("history") or {}
        model.data_sha256 = training.get("data_sha256")
        model.method = training.get("method") or {"name": "unknown"}
        config = training.get("config")
        if isinstance(config, dict):
            with contextlib.suppress(TypeError, ValueError):  # an older or hand-edited config is informative only
                model.config = TrainConfig(**config)
        return model


def check_columns(what: str, values: Any, names: Sequence[str]) -> np.ndarray:
    """``values`` as a float64 (N, len(names)) array of finite numbers.

    Raises
    ------
    ValueError
        Wrong shape (naming the columns), or a NaN / infinite value (naming the column and the first bad row).
    """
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

    Why this and not the inverse's joint error: a 3-joint arm reaches most hand positions with the elbow bent
    either way, so the markers -> joints map is two-valued and a least-squares network averages the branches.
    The cycle measures what stage 3 needs: whether the joints proposed put the hands where asked.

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
    markers = check_columns("markers", markers, inverse.input_names)
    return np.linalg.norm(forward.predict(inverse.predict(markers)) - markers, axis=1)


# --- helpers ---------------------------------------------------------------------------------------------
def _build_network(n_in: int, hidden: int, n_out: int, activation: str) -> nn.Sequential:
    layers = OrderedDict(
        hidden=nn.Linear(n_in, hidden), activation=ACTIVATIONS[activation](), output=nn.Linear(hidden, n_out)
    )
    return nn.Sequential(layers).to(DTYPE).eval()


def _z_stats(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = values.mean(axis=0)
    std = values.std(axis=0)
    # A constant column carries no information; std 1 keeps it finite (it normalises to 0).
    std = np.where(std > 1e-12 * np.maximum(np.abs(mean), 1.0), std, 1.0)
    return mean, std
