"""``bhr dtw FILE...``: the DTW matrix between the hand trajectories of BVH files (stage 3, human vs human).

Each file is parsed (:mod:`bhr_imitation.bvh`), its hands are taken in the actor's view and resampled
to the control period (:mod:`bhr_imitation.hands`), and every pair is scored by DTW
(:mod:`bhr_imitation.dtw`). Rows and columns are labelled by file stem. The ``bhr`` command
mounts this with :func:`add_dtw_parser`; ``python -m bhr_imitation.cli dtw ...`` runs it alone.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import sys
from pathlib import Path

import numpy as np

from bhr_imitation.bvh import UNIT_SCALES, BvhError, read_bvh
from bhr_imitation.dtw import METHODS, NORMALISATIONS, SCOPES, dtw_matrix
from bhr_imitation.hands import BODY_FRAMES, DEFAULT_PERIOD_S, HandError, hand_trajectories


def _scale(text: str) -> float | str:
    if text in UNIT_SCALES:
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a number (metres per file unit) or one of {', '.join(UNIT_SCALES)}, got {text!r}"
        ) from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"the scale must be positive, got {text}")
    return value


#: Accepted control periods, s: a period far below the servos' (the study's 0.125 s) only multiplies samples
#: (at 1e-9 s a minute of capture asks numpy for gigabytes).
PERIOD_RANGE_S = (1e-3, 10.0)


def _period(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"the control period must be positive, got {text}")
    low, high = PERIOD_RANGE_S
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"the control period must be within {low:g}-{high:g} s, got {text}")
    return value


def output_problem(path: Path) -> str | None:
    """Why a file cannot be written at ``path`` (one sentence), or None when it can."""
    if path.is_dir():
        return f"{path} is a folder"
    if path.exists() and not os.access(path, os.W_OK):
        return f"{path} is not writable"
    parent = path.parent
    if not parent.is_dir():
        return f"cannot write {path}: {parent} is not a folder"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"cannot write {path}: {parent} is not writable"
    return None


def _write_whole(path: Path, text: str) -> None:
    """Write ``text`` to a temporary name beside ``path`` and move it into place: no half-written file."""
    partial = path.with_name(f".{path.name}.partial")
    try:
        partial.write_text(text)
        partial.replace(path)
    finally:
        partial.unlink(missing_ok=True)


def _tilt(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected degrees, got {text!r}") from None
    if not -90.0 <= value <= 90.0:
        raise argparse.ArgumentTypeError(f"the view tilt must be between -90 and 90 degrees, got {text}")
    return value


def add_dtw_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``dtw`` subcommand to a ``bhr`` argument parser; it sets ``func`` to :func:`cmd_dtw`."""
    parser = subparsers.add_parser(
        "dtw",
        help="DTW matrix between the hand trajectories of BVH files",
        description="Print the DTW matrix (Euclidean local cost / path length K) between the hand trajectories "
        "of BVH files, as the actor sees them, resampled to the robot's control period.",
    )
    parser.add_argument("files", nargs="+", metavar="FILE", help="BVH files (rows and columns, by file stem)")
    parser.add_argument("--hands", choices=["both", "right", "left"], default="both", help="hands compared")
    parser.add_argument(
        "--normalisation",
        choices=NORMALISATIONS,
        default="zscore",
        help="normalisation before DTW (zscore: per axis; the human's axes have different units)",
    )
    parser.add_argument("--scope", choices=SCOPES, default="pooled", help="normalisation statistics per file or pooled")
    parser.add_argument("--period", type=_period, default=DEFAULT_PERIOD_S, help="control period, s (default 0.125)")
    parser.add_argument("--scale", type=_scale, default=1.0, help="metres per file unit, or a unit name (cm, cmu, ...)")
    parser.add_argument("--start-frame", type=int, default=0, help="drop frames before this one (CMU T-pose: 1)")
    parser.add_argument("--body-frame", choices=BODY_FRAMES, default="per_frame", help="view frame per frame or fixed")
    parser.add_argument(
        "--view-tilt-deg", type=_tilt, default=0.0, help="how far the actor's view looks down, degrees (default 0)"
    )
    parser.add_argument("--method", choices=METHODS, default="fast", help="dtaidistance (fast) or numpy reference")
    parser.add_argument("--json", metavar="PATH", help="also write the matrix as JSON")
    parser.add_argument("--csv", metavar="PATH", help="also write the matrix as CSV")
    parser.set_defaults(func=cmd_dtw)
    return parser


def _labels(paths: list[Path]) -> list[str]:
    stems = [p.stem for p in paths]
    # Two files with one stem (in different folders) keep their paths so the rows stay tellable apart.
    return [str(p) if stems.count(p.stem) > 1 else p.stem for p in paths]


def format_matrix(labels: list[str], matrix: np.ndarray) -> str:
    """The matrix as an aligned text table, rows and columns labelled."""
    width = max(8, *(len(label) for label in labels))
    lines = [" " * width + "".join(f"  {label:>{width}}" for label in labels)]
    for label, row in zip(labels, matrix, strict=True):
        lines.append(f"{label:<{width}}" + "".join(f"  {value:>{width}.3f}" for value in row))
    return "\n".join(lines)


def cmd_dtw(args: argparse.Namespace) -> int:
    """Run ``bhr dtw``; returns the exit code (1 on a malformed or unusable file)."""
    paths = [Path(f) for f in args.files]
    for option, value in (("--json", args.json), ("--csv", args.csv)):
        problem = output_problem(Path(value)) if value else None
        if problem is not None:  # said before the work, not after it
            print(f"bhr dtw: {option} {problem}", file=sys.stderr)
            return 1
    series = []
    try:
        for path in paths:
            if not path.is_file():
                raise BvhError(f"{path}: no such file")
            motion = read_bvh(path, scale=args.scale)
            if not 0 <= args.start_frame < motion.frame_count:
                raise BvhError(f"{path}: --start-frame {args.start_frame} is beyond its {motion.frame_count} frames")
            hands = hand_trajectories(
                motion,
                period=args.period,
                body_frame=args.body_frame,
                start_frame=args.start_frame,
                view_tilt_deg=args.view_tilt_deg,
            )
            series.append(hands.select(args.hands))
    except (BvhError, HandError, OSError) as exc:
        print(f"bhr dtw: {exc}", file=sys.stderr)
        return 1
    matrix = dtw_matrix(series, normalisation=args.normalisation, scope=args.scope, method=args.method)
    labels = _labels(paths)
    print(
        f"DTW (Euclidean local cost / path length K) of {args.hands} hand(s), {args.normalisation} "
        f"normalisation ({args.scope}), control period {args.period} s"
    )
    print(format_matrix(labels, matrix))
    outputs = {}
    if args.json:
        report = {
            "labels": labels,
            "files": [str(p) for p in paths],
            "matrix": matrix.tolist(),
            "hands": args.hands,
            "normalisation": args.normalisation,
            "scope": args.scope,
            "period_s": args.period,
            "samples": [len(s) for s in series],
            "method": args.method,
        }
        outputs[Path(args.json)] = json.dumps(report, indent=2) + "\n"
    if args.csv:
        table = io.StringIO(newline="")
        writer = csv.writer(table)
        writer.writerow(["", *labels])
        for label, row in zip(labels, matrix, strict=True):
            writer.writerow([label, *(f"{value:.6f}" for value in row)])
        outputs[Path(args.csv)] = table.getvalue()
    for path, text in outputs.items():
        try:
            _write_whole(path, text)
        except OSError as exc:
            print(f"bhr dtw: cannot write {path}: {exc.strerror or exc}", file=sys.stderr)
            return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``python -m bhr_imitation.cli dtw FILE...``)."""
    parser = argparse.ArgumentParser(prog="bhr")
    add_dtw_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
