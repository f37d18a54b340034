"""PONNET's files: ``<stem>.safetensors`` (the four weight tensors, no pickle) and ``<stem>.json`` (the sidecar).

The sidecar holds the architecture, column names, normalisation, training summary, library versions and the
sha256 of the training data and of the weights file. :func:`read_ponnet` checks the sidecar's format and
version, the weights' sha256 and the tensor shapes against the architecture; every problem is one
:class:`PonnetFileError` naming the file. :class:`bhr_learning.stage2.ponnet.Ponnet` saves and loads through
these two functions.

Design: docs/design.md, "Stage 2: exploration, learned limits, PONNET".
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = [
    "DTYPE",
    "FILE_FORMAT",
    "FILE_FORMAT_VERSION",
    "TENSORS",
    "PonnetFile",
    "PonnetFileError",
    "check_names",
    "ponnet_paths",
    "read_ponnet",
    "write_ponnet",
]

FILE_FORMAT = "bhr-ponnet"
FILE_FORMAT_VERSION = 1
#: The weights' dtype, in memory and on disk.
DTYPE = torch.float32
#: The tensors of one direction, in the network's state_dict order.
TENSORS = ("hidden.weight", "hidden.bias", "output.weight", "output.bias")
_NORMALISATION = ("input_mean", "input_std", "output_mean", "output_std")


class PonnetFileError(RuntimeError):
    """A PONNET file pair cannot be loaded: missing, damaged, truncated or not matching its sidecar."""


@dataclass
class PonnetFile:
    """What one direction's file pair holds (the weights and what a reader needs to use them).

    Attributes
    ----------
    input_names, output_names : tuple of str
    layers : (int, int, int)
        Inputs, hidden units, outputs.
    activation : str
        The hidden nonlinearity's name (checked by the model that loads it).
    normalisation : dict
        ``input_mean``, ``input_std``, ``output_mean``, ``output_std`` (float64 arrays): ``z = (x - mean) / std``.
    state : dict
        The :data:`TENSORS`, float32.
    training : dict
        ``config``, ``method``, ``history``, ``data_sha256`` (informative; may be empty in a reader's hands).
    """

    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    layers: tuple[int, int, int]
    activation: str
    normalisation: dict[str, np.ndarray]
    state: dict[str, torch.Tensor]
    training: dict[str, Any] = field(default_factory=dict)


def check_names(what: str, names: Any) -> tuple[str, ...]:
    """``names`` as a tuple of unique non-empty strings; else a ValueError saying what ``what`` must be."""
    if isinstance(names, str) or not isinstance(names, Sequence):
        raise ValueError(f"{what} must be a sequence of column names, got {names!r}")
    out = tuple(names)
    if not out or not all(isinstance(n, str) and n for n in out):
        raise ValueError(f"{what} must be non-empty strings, got {list(out)!r}")
    if len(set(out)) != len(out):
        raise ValueError(f"{what} has duplicates: {list(out)!r}")
    return out


def ponnet_paths(path_stem: str | os.PathLike[str]) -> tuple[Path, Path]:
    """``(weights, sidecar)`` paths of a stem given with or without a ``.json`` / ``.safetensors`` suffix."""
    stem = Path(path_stem)
    if stem.suffix in (".json", ".safetensors"):
        stem = stem.with_suffix("")
    return stem.with_name(stem.name + ".safetensors"), stem.with_name(stem.name + ".json")


def _shapes(layers: Sequence[int]) -> dict[str, tuple[int, ...]]:
    n_in, hidden, n_out = layers
    return {
        "hidden.weight": (hidden, n_in),
        "hidden.bias": (hidden,),
        "output.weight": (n_out, hidden),
        "output.bias": (n_out,),
    }


def write_ponnet(path_stem: str | os.PathLike[str], model: PonnetFile) -> tuple[Path, Path]:
    """Write ``<stem>.safetensors`` and ``<stem>.json``; parent folders are created.

    Each file is written to a temporary name and renamed, so a crash never leaves half a file under the real
    name. Returns ``(weights_path, sidecar_path)``.
    """
    from safetensors.torch import save as safetensors_bytes

    weights_path, sidecar_path = ponnet_paths(path_stem)
    weights_path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous() for k, v in model.state.items()}
    # One metadata key only: safetensors writes its metadata map in hash order, and a single key keeps the
    # bytes (and so the sha256) of the same weights the same from one save to the next.
    payload = safetensors_bytes(state, metadata={"format": f"{FILE_FORMAT}/{FILE_FORMAT_VERSION}"})
    norm = model.normalisation
    sidecar = {
        "format": FILE_FORMAT,
        "format_version": FILE_FORMAT_VERSION,
        "weights_file": weights_path.name,
        "weights_sha256": hashlib.sha256(payload).hexdigest(),
        "architecture": {
            "layers": list(model.layers),
            "activation": model.activation,
            "dtype": str(DTYPE).removeprefix("torch."),
            "tensors": {k: list(v.shape) for k, v in state.items()},
        },
        "input_names": list(model.input_names),
        "output_names": list(model.output_names),
        "normalisation": {
            "rule": "z = (value - mean) / std, for inputs and outputs",
            **{key: np.asarray(norm[key]).tolist() for key in _NORMALISATION},
        },
        "training": {key: model.training.get(key) for key in ("config", "method", "history", "data_sha256")},
        "versions": _versions(),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    _write_atomic(weights_path, payload)
    _write_atomic(sidecar_path, (json.dumps(sidecar, indent=2) + "\n").encode())
    return weights_path, sidecar_path


def read_ponnet(path_stem: str | os.PathLike[str]) -> PonnetFile:
    """Read a file pair written by :func:`write_ponnet` (``path_stem`` with or without a suffix).

    Raises
    ------
    PonnetFileError
        A file is missing or unreadable, the sidecar is not a PONNET sidecar or lacks a field, the weights'
        sha256 differs from the sidecar's (damaged, truncated or replaced), or the tensors do not match the
        sidecar's architecture. The message starts with the file.
    """
    from safetensors.torch import load as safetensors_load

    weights_path, sidecar_path = ponnet_paths(path_stem)
    sidecar = _read_sidecar(sidecar_path)
    try:
        names_in = check_names("input_names", sidecar["input_names"])
        names_out = check_names("output_names", sidecar["output_names"])
        arch = sidecar["architecture"]
        layers = tuple(int(v) for v in arch["layers"])
        activation = arch["activation"]
        if len(layers) != 3 or layers[0] != len(names_in) or layers[2] != len(names_out) or layers[1] < 1:
            raise ValueError(
                f"architecture layers {list(layers)} do not fit {len(names_in)} inputs and {len(names_out)} outputs"
            )
        if arch.get("dtype") != str(DTYPE).removeprefix("torch."):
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

    expected_shapes = _shapes(layers)
    if set(state) != set(expected_shapes):
        raise PonnetFileError(
            f"{weights_path}: architecture mismatch: tensors {sorted(state)} but {sidecar_path.name} describes "
            f"{sorted(expected_shapes)}"
        )
    for key, shape in expected_shapes.items():
        if tuple(state[key].shape) != shape or state[key].dtype != DTYPE:
            raise PonnetFileError(
                f"{weights_path}: architecture mismatch: {key} is {tuple(state[key].shape)} {state[key].dtype}, "
                f"but {sidecar_path.name} describes layers {list(layers)} -> {shape} {DTYPE}"
            )
    tensors = {k: state[k] for k in TENSORS}
    return PonnetFile(names_in, names_out, layers, str(activation), stats, tensors, sidecar.get("training") or {})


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
