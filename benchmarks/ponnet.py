"""Benchmark: PONNET (torch) against scikit-learn's MLPRegressor, same architecture, same data, same run.

Data: stage-2-like, ``--samples`` random joint poses within the joint limits of ``config/robot.yaml``, rendered
by the simulated head camera (ground-truth markers; poses with a marker out of view are dropped); one seeded
80/20 train/validation split and one z-score normalisation (training rows) shared by every learner.

Prints, for each direction (forward joints -> markers, inverse markers -> joints):
- training wall time to ``--epochs`` epochs (the study's 1000) and the validation RMSE per output (px for
  marker features, rad and deg for joints) of
  - PONNET with the same epochs and no early stopping (final weights, like scikit-learn without
    ``early_stopping``), its default full-batch Adam (lr 0.01);
  - PONNET with its defaults (early stopping, patience 100, best epoch restored);
  - ``MLPRegressor(hidden_layer_sizes=(100,), activation, solver="adam", max_iter=epochs,
    early_stopping=False, n_iter_no_change=epochs)``, its defaults otherwise (mini-batches of 200, lr 0.001);
  - the same MLPRegressor with PONNET's full-batch schedule (``batch_size`` = all, lr 0.01), to separate the
    library from the schedule;
  and the time ratio sklearn / PONNET (aim: >= 1 at no worse accuracy);
- for the inverse, the cycle error (markers -> inverse -> forward -> markers, px, median and p90, each
  library through its own forward model), for the direct inverse and PONNET's distal inverse, and the same
  cycle through the simulated camera itself (render the proposed joints);
- inference: time per single-sample call (median of many) and per 1000-sample trajectory (one batch call),
  PONNET and MLPRegressor.

torch runs with ``threads=1`` (PONNET's default); scikit-learn's BLAS is left as it is (``--blas-threads``
sets OMP/OPENBLAS/MKL thread counts before numpy loads, default 1 so the comparison is one core each).
No asserts. Run: ``.venv/bin/python benchmarks/ponnet.py [--samples 2000] [--epochs 1000] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import os
import sys


def _parse() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--epochs", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--activation", default="tanh")
    parser.add_argument("--blas-threads", type=int, default=1)
    return parser.parse_args()


ARGS = _parse()
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, str(ARGS.blas_threads))

import statistics  # noqa: E402 - the BLAS thread count must be set before numpy loads
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402
import sklearn  # noqa: E402
import torch  # noqa: E402
from sklearn.exceptions import ConvergenceWarning  # noqa: E402
from sklearn.neural_network import MLPRegressor  # noqa: E402

from bhr_learning.stage2.ponnet import FEATURES, Ponnet, cycle_error  # noqa: E402
from bhr_learning.stage2.ponnet_training import TrainConfig, train_validation_split  # noqa: E402
from bhr_perception.render import SitRenderer  # noqa: E402
from bhr_ws.sim_world import simulated_exploration  # noqa: E402


class SklearnModel:
    """MLPRegressor with PONNET's z-scoring around it, so both see the same numbers."""

    def __init__(self, mlp: MLPRegressor, x_train: np.ndarray, y_train: np.ndarray) -> None:
        self.mlp = mlp
        self.xm, self.xs = x_train.mean(axis=0), x_train.std(axis=0)
        self.ym, self.ys = y_train.mean(axis=0), y_train.std(axis=0)

    def fit(self, x: np.ndarray, y: np.ndarray) -> float:
        zx, zy = (x - self.xm) / self.xs, (y - self.ym) / self.ys
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)  # max_iter reached is the point here
            start = time.perf_counter()
            self.mlp.fit(zx, zy)
            return time.perf_counter() - start

    def predict(self, x: np.ndarray) -> np.ndarray:
        return self.mlp.predict((np.atleast_2d(x) - self.xm) / self.xs) * self.ys + self.ym


def sklearn_mlp(epochs: int, seed: int, activation: str, **kwargs) -> MLPRegressor:
    return MLPRegressor(
        hidden_layer_sizes=(100,),
        activation=activation,
        solver="adam",
        max_iter=epochs,
        early_stopping=False,
        n_iter_no_change=epochs + 1,  # never stop on the training-loss tolerance either: run all epochs
        tol=0.0,
        random_state=seed,
        **kwargs,
    )


def rmse(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean((predicted - truth) ** 2, axis=0))


def per_call_us(predict, sample: np.ndarray, repeats: int = 2000) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        predict(sample)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e6


def batch_ms(predict, batch: np.ndarray, repeats: int = 50) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        predict(batch)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def render_cycle(renderer: SitRenderer, names: list[str], joints: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Pixel error between the markers the camera sees at ``joints`` and ``targets`` (NaN: a marker out of view)."""
    out = np.full(len(joints), np.nan)
    for i, (q, target) in enumerate(zip(joints, targets, strict=True)):
        seen = renderer.render(dict(zip(names, q.tolist(), strict=True))).markers
        if seen["red"] is not None and seen["green"] is not None:
            got = [getattr(seen[c], f) for c in ("red", "green") for f in ("x", "y", "size")]
            out[i] = float(np.linalg.norm(np.array(got) - target))
    return out


def fmt(values: np.ndarray, digits: int = 2) -> str:
    return " ".join(f"{v:7.{digits}f}" for v in values)


def main() -> None:
    args = ARGS
    print(
        f"torch {torch.__version__} (threads 1), scikit-learn {sklearn.__version__}, numpy {np.__version__}, "
        f"BLAS threads {os.environ['OMP_NUM_THREADS']}; python {sys.version.split()[0]}"
    )
    start = time.perf_counter()
    joints, markers, names = simulated_exploration(args.samples, seed=args.seed)
    print(f"data: {len(joints)} poses rendered in {time.perf_counter() - start:.1f} s (simulated camera truth)")
    train, val = train_validation_split(len(joints), 0.2, args.seed)
    print(f"split: {len(train)} training, {len(val)} validation rows; {args.epochs} epochs; {args.activation}\n")

    timed = TrainConfig(epochs=args.epochs, patience=None, restore_best=False, activation=args.activation)
    default = TrainConfig(epochs=args.epochs, activation=args.activation)
    directions = {
        "forward": (joints, markers, list(names), list(FEATURES), "px"),
        "inverse": (markers, joints, list(FEATURES), list(names), "rad"),
    }
    fitted: dict[str, dict[str, object]] = {}
    for direction, (x, y, in_names, out_names, unit) in directions.items():
        print(f"== {direction}: {', '.join(in_names)} -> {', '.join(out_names)}")
        print(f"   validation RMSE [{unit}] per output: {' '.join(f'{n[:7]:>7}' for n in out_names)}")
        rows = {}
        model, history = Ponnet.fit(x, y, in_names, out_names, timed)
        rows["PONNET, all epochs"] = (history.seconds, model, f"{history.epochs_run} epochs")
        model_es, history_es = Ponnet.fit(x, y, in_names, out_names, default)
        stop = f"{history_es.epochs_run} epochs, best {history_es.best_epoch + 1}"
        rows["PONNET, early stopping"] = (history_es.seconds, model_es, stop)
        sk = SklearnModel(sklearn_mlp(args.epochs, args.seed, args.activation), x[train], y[train])
        rows["MLPRegressor defaults"] = (sk.fit(x[train], y[train]), sk, f"{sk.mlp.n_iter_} epochs, batch 200")
        sk_fb = SklearnModel(
            sklearn_mlp(args.epochs, args.seed, args.activation, batch_size=len(train), learning_rate_init=0.01),
            x[train],
            y[train],
        )
        rows["MLPRegressor full batch"] = (sk_fb.fit(x[train], y[train]), sk_fb, f"{sk_fb.mlp.n_iter_} epochs")
        for label, (seconds, learner, note) in rows.items():
            error = rmse(learner.predict(x[val]), y[val])
            extra = f"  = {fmt(np.degrees(error), 1)} deg" if unit == "rad" else ""
            print(f"   {label:<24} {seconds:6.2f} s  {fmt(error)}{extra}   ({note})")
        base = rows["PONNET, all epochs"][0]
        ratio_default = rows["MLPRegressor defaults"][0] / base
        ratio_full = rows["MLPRegressor full batch"][0] / base
        print(
            f"   time ratio MLPRegressor / PONNET (same epochs): defaults {ratio_default:.2f}x, "
            f"full batch {ratio_full:.2f}x\n"
        )
        fitted[direction] = {"ponnet": model, "ponnet_es": model_es, "sklearn": sk}

    print("== inverse through the forward model (cycle error, px: median / p90 on the validation rows)")
    renderer = SitRenderer()
    distal, distal_history = Ponnet.fit_distal(fitted["forward"]["ponnet_es"], markers, joints, default)
    candidates = {
        "PONNET direct (all epochs)": (fitted["forward"]["ponnet"], fitted["inverse"]["ponnet"]),
        "PONNET direct (early stopping)": (fitted["forward"]["ponnet_es"], fitted["inverse"]["ponnet_es"]),
        f"PONNET distal ({distal_history.seconds:.1f} s)": (fitted["forward"]["ponnet_es"], distal),
        "MLPRegressor direct": (fitted["forward"]["sklearn"], fitted["inverse"]["sklearn"]),
    }
    for label, (fwd, inv) in candidates.items():
        target = markers[val]
        if isinstance(fwd, Ponnet):
            through_model = cycle_error(fwd, inv, target)
        else:
            through_model = np.linalg.norm(fwd.predict(inv.predict(target)) - target, axis=1)
        world = render_cycle(renderer, names, inv.predict(target), target)
        seen = np.isfinite(world)
        model_p50, model_p90 = np.median(through_model), np.percentile(through_model, 90)
        print(
            f"   {label:<32} via forward model {model_p50:6.1f} / {model_p90:6.1f}"
            f"   via simulated camera {np.median(world[seen]):6.1f} / {np.percentile(world[seen], 90):6.1f}"
            f"   ({seen.mean():.0%} with both markers in view)"
        )

    print("\n== inference (forward direction; inverse is the same size)")
    sample, trajectory = joints[val[0]], joints[np.resize(val, 1000)]
    ponnet, sk = fitted["forward"]["ponnet"], fitted["forward"]["sklearn"]
    for label, predict in (("PONNET", ponnet.predict), ("MLPRegressor", sk.predict)):
        print(
            f"   {label:<13} per sample {per_call_us(predict, sample):7.1f} us   "
            f"per 1000-sample trajectory {batch_ms(predict, trajectory):6.2f} ms"
        )


if __name__ == "__main__":
    main()
