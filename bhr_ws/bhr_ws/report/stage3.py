"""Stage 3 in the report: Table 3 (DTW of the robot's motions against the human demonstrations) and Figures 35-37.

How the verdicts are reached: each robot motion's DTW to its own demonstration is the minimum of its row and of
its column (the study's ordering; absolute values depend on the normalisation). See docs/design.md, "Stage 3".
"""

from __future__ import annotations

from typing import Any

from bhr_imitation.table3 import Table3File
from bhr_ws.report.page import Markup, Verdict, block, guard, image, join, num, short, table, tag
from bhr_ws.report.run_folder import DtwTable, RunFolder, SectionError, as_float
from bhr_ws.report.study import FIGURE_NUMBERS, STUDY_TABLE3, STUDY_TABLE3_OFF, figure_groups

__all__ = ["section"]


def section(run: RunFolder) -> Markup:
    """Stage 3's Table 3 and Figures 35-37, with verdicts."""
    run.check_expected([])
    read = None
    parts: list[Any] = []
    try:
        read = run.dtw()
    except SectionError as exc:
        what, _, why = str(exc).partition(": ")
        run.missing(what, why)
        parts.append(tag("p", str(exc), cls="absent"))
    parts.append(guard(run, _table3, run, read))
    # Which figures to expect follows the imitated motions (the four standard ones when nothing says otherwise).
    groups = figure_groups(read.rows if read is not None else list(STUDY_TABLE3))
    for n in FIGURE_NUMBERS:
        if n in groups:
            parts.append(guard(run, _figure35_37, run, read, n, groups[n]))
        elif run.exists(f"figure{n}.png"):
            parts.append(tag("p", f"figure{n}.png is here but no imitated motion belongs to it.", cls="note"))
        else:
            parts.append(
                tag(
                    "p",
                    f"Figure {n}: not written, as this run imitated only {len(read.rows)} motion(s) "
                    "(the figures split the motions three ways).",
                    cls="note",
                )
            )
    return join(parts)


def _diagonal_checks(
    rows: list[str], cols: list[str], m: list[list[float]]
) -> list[tuple[str, bool | None, bool | None]]:
    """Per robot motion: is its own demonstration the row minimum, and is it the column minimum?"""
    out = []
    for i, label in enumerate(rows):
        if label not in cols:
            out.append((label, None, None))
            continue
        j = cols.index(label)
        d = m[i][j]
        row_min = all(d < v for k, v in enumerate(m[i]) if k != j)
        col_min = all(d < m[k][j] for k in range(len(rows)) if k != i)
        out.append((label, row_min, col_min))
    return out


def _normalisation_text(normalisation: str, scope: str) -> str:
    """How dtw.json's trajectories were normalised, in words."""
    if normalisation == "common":
        return f"every axis centred and divided by one scale, all being image pixels ({scope} statistics)"
    if normalisation == "zscore":
        return f"trajectories z-scored per axis ({scope} statistics)"
    return f"trajectories normalised by {normalisation} ({scope} statistics)"


def _matrix_table(rows: list[str], cols: list[str], m: list[list[float]]) -> Markup:
    """The robot x human matrix: own demonstration shaded, each row's minimum outlined, the two checks."""
    checks = _diagonal_checks(rows, cols, m)

    def yes_no(flag: bool | None) -> Any:
        return "-" if flag is None else ("yes" if flag else "no", "good" if flag else "bad")

    out = []
    for i, label in enumerate(rows):
        row_min = min(range(len(cols)), key=lambda j: m[i][j]) if cols else None
        cells: list[Any] = [label]
        for j, v in enumerate(m[i]):
            own = "" if cols[j] != label else "own-min" if checks[i][1] and checks[i][2] else "own-not"
            cls = " ".join(c for c in (own, "rowmin" if j == row_min else "") if c)
            cells.append((f"{v:.2f}", cls or None))
        out.append([*cells, yes_no(checks[i][1]), yes_no(checks[i][2])])
    return table(["robot \\ human", *cols, "own is row min", "own is column min"], out, cls="matrix")


def _per_label(value: Any, label: str) -> str:
    """One motion's entry of a per-motion mapping: a number, or ``key value, ...`` for a small mapping."""
    entry = value.get(label) if isinstance(value, dict) else None
    if entry is None:
        return "-"
    if isinstance(entry, dict):
        return ", ".join(f"{k} {short(v, 40)}" for k, v in entry.items())
    return short(entry, 80)


def _table3(run: RunFolder, read: DtwTable | None) -> Markup:
    shows = (
        "DTW (Euclidean local cost, divided by the warping path length K) between the robot's own observed hand "
        "trajectory (rows) and each motion's columns, named under each matrix: the robot's own retargeted targets "
        "(the tracking table, judged below) and, when dtw.json carries it, the human demonstrations mapped into the "
        "robot's view by the retargeting fit alone (the study's Table 3); own motion shaded (green: the minimum of "
        "its row and column, red: not), each row's minimum outlined."
    )
    study_text = (
        "Diagonal (each robot motion vs its own demonstration) "
        + " / ".join(f"{k} {v:.2f}" for k, v in STUDY_TABLE3.items())
        + f"; off-diagonal {STUDY_TABLE3_OFF[0]:.2f}..{STUDY_TABLE3_OFF[1]:.2f}: every motion closest to its own."
    )
    if read is None:
        why = run.problems.get("dtw.json") or run.problems.get("dtw.csv") or "absent"
        return block(
            "Table 3: DTW of robot vs human motions",
            shows,
            study_text,
            "No DTW matrix in this run.",
            Verdict("not available", f"dtw.json / dtw.csv: {why}"),
            anchor="table-3",
        )
    rows, cols, m, t3 = read.rows, read.cols, read.matrix, read.table3
    checks = _diagonal_checks(rows, cols, m)
    judged = [c for c in checks if c[1] is not None]
    both = [c for c in judged if c[1] and c[2]]
    diag = {label: m[i][cols.index(label)] for i, label in enumerate(rows) if label in cols}
    off = [m[i][j] for i in range(len(rows)) for j in range(len(cols)) if cols[j] != rows[i]]
    ours = (
        "Diagonal "
        + " / ".join(f"{k} {v:.2f}" for k, v in diag.items())
        + (f"; off-diagonal {min(off):.2f}..{max(off):.2f}" if off else "")
        + f" ({read.source})."
    )
    if not judged:
        verdict = Verdict("not available", "no robot motion has a demonstration of the same name")
    elif len(both) == len(judged):
        verdict = Verdict(
            "matched", f"every robot motion ({len(judged)}) is closest to its own demonstration in its row and column"
        )
    elif both:
        names = ", ".join(c[0] for c in judged if not (c[1] and c[2]))
        verdict = Verdict("partly", f"{len(both)} of {len(judged)} motions closest to their own; not: {names}")
    else:
        verdict = Verdict("not matched", "no robot motion is closest to its own demonstration")
    side = [
        [
            label,
            num(STUDY_TABLE3.get(label), 2),
            num(diag.get(label), 2),
            num(min((v for j, v in enumerate(m[i]) if cols[j] != label), default=None), 2),
        ]
        for i, label in enumerate(rows)
    ]
    scope = t3.scope if t3 is not None else None
    compared = t3.columns if t3 is not None else "human demonstrations"
    body: list[Any] = [
        tag(
            "p",
            f"Rows: the robot's executed motions; columns: {compared}"
            + (f"; {_normalisation_text(t3.normalisation, scope)}." if scope is not None else "."),
            cls="note",
        ),
        _matrix_table(rows, cols, m),
    ]
    if any(label in STUDY_TABLE3 for label in rows):
        body += [
            tag("h4", "Beside the study's Table 3"),
            table(["motion", "study: own", "ours: own", "ours: nearest other"], side),
        ]
    body += [
        tag(
            "p",
            f"The study's off-diagonal values lie in {STUDY_TABLE3_OFF[0]:.2f}..{STUDY_TABLE3_OFF[1]:.2f}. "
            "Absolute values depend on how the trajectories are normalised; the claim that carries over is the "
            "ordering (each motion nearest its own demonstration).",
            cls="note",
        ),
    ]
    if t3 is not None:  # dtw.csv holds the matrix only
        body += _dtw_json_parts(t3, rows, cols)
        body += _visibility_parts(run, t3, rows)
    return block("Table 3: DTW of robot vs human motions", shows, study_text, ours, verdict, body, anchor="table-3")


def _dtw_json_parts(t3: Table3File, rows: list[str], cols: list[str]) -> list[Any]:
    """What dtw.json adds to the matrix: its own check, the other normalisation, the retargeting, per-motion counts
    and every other key."""
    body: list[Any] = []
    scope = t3.scope
    if t3.every_diagonal_is_minimum is not None:
        flag = t3.every_diagonal_is_minimum
        body.append(tag("p", f"dtw.json's own check, every diagonal the minimum of its row and column: {flag}."))
    body += _human_table(t3, rows, cols)
    # The same matrix with the other normalisation, when dtw.json carries it.
    other = next((k for k in t3.matrices if k != scope), None)
    if other is not None:
        body += [
            tag("h4", f"The same with {other} normalisation (matrix_{other})"),
            _matrix_table(rows, cols, t3.matrices[other].tolist()),
        ]
    residual = as_float((t3.retargeting or {}).get("residual_px"))
    per_motion = [
        (k, title, getattr(t3, k))
        for k, title in (
            ("samples", "samples"),
            ("clamped", "targets clamped"),
            ("joint_clamped", "joints clamped"),
            ("lost_markers", "markers lost"),
        )
        if getattr(t3, k) is not None
    ]
    if residual is not None:
        body.append(tag("p", _retargeting_text(t3.retargeting or {}, residual)))
    if per_motion:
        body += [
            tag("h4", "Per motion"),
            table(
                ["motion", *(t for _, t, _ in per_motion)],
                [[label, *(_per_label(v, label) for _, _, v in per_motion)] for label in rows],
                cls="kv",
            ),
        ]
    # What the page shows above, or needs no showing (the study's own numbers, the checks' parts).
    used = {
        "matrix",
        "labels",
        "rows",
        "columns",
        "scope",
        "every_diagonal_is_minimum",
        "study_table3",
        "human",
        "diagonal",
        "off_diagonal_range",
        "nearest",
        "diagonal_is_row_minimum",
        "diagonal_is_column_minimum",
        "visibility",
        *(k for k, _, _ in per_motion),
    }
    rest = [[k, short(v)] for k, v in t3.to_dict().items() if k not in used and not k.startswith("matrix_")]
    if rest:
        body.append(
            tag(
                "details",
                join([tag("summary", "Everything else in dtw.json"), table(["key", "value"], rest, cls="kv")]),
            )
        )
    return body


def _retargeting_text(fit: dict[str, Any], residual: float) -> str:
    """The retargeting fit in words: which 8 points, its residual and the study's fit's, the smoothing."""
    points = {
        "limit_points": "the human's 8 limit points onto the robot's",
        "workspace": "the corners of each hand's 5-95 % box over the demonstrations onto those of the robot's observed "
        "samples",
    }
    kind = str(fit.get("fit", "limit_points"))
    text = f"Retargeting (2-D affine fit of {points.get(kind, kind)}): RMS residual {residual:.1f} px"
    study = as_float(fit.get("limit_points_residual_px"))
    if kind != "limit_points" and study is not None:
        text += f" (the study's fit of the 8 limit points: {study:.1f} px)"
    smoothing = fit.get("smoothing")
    if isinstance(smoothing, dict):
        method, window = smoothing.get("method"), smoothing.get("window")
        text += f"; the human's trajectories smoothed ({method}) over {window} samples"
    return text + "."


def _human_table(t3: Table3File, rows: list[str], cols: list[str]) -> list[Any]:
    """dtw.json's ``human`` object: the study's Table 3 (robot vs the mapped human) and each axis's share."""
    human = t3.human
    if not isinstance(human, dict) or "matrix" not in human:
        return [tag("p", "This dtw.json has no study table (robot vs the mapped human): written before version 2.")]
    matrix = [[float(v) for v in row] for row in human["matrix"]]
    normalisation = _normalisation_text(str(human.get("normalisation")), str(human.get("scope")))
    shares = human.get("axis_shares") or {}
    features = list(next(iter(shares.values()), {}))
    share_rows = [
        [label, *(f"{100 * float(shares[label][f]):.0f} %" for f in features)]
        for label in [*rows, "mean"]
        if isinstance(shares.get(label), dict)
    ]
    body: list[Any] = [
        tag("h4", "Table 3 as the study defines it: the robot vs the human mapped into its view (dtw.json human)"),
        tag("p", f"Columns: {human.get('columns')}; {normalisation}.", cls="note"),
        _matrix_table(rows, cols, matrix),
        tag("p", f"Every diagonal the minimum of its row and column: {human.get('every_diagonal_is_minimum')}."),
    ]
    if share_rows:
        body += [
            tag("h4", "Each axis's share of the study table's cost (each motion against its own demonstration)"),
            table(["motion", *features], share_rows, cls="kv"),
        ]
    return body


def _visibility_parts(run: RunFolder, t3: Table3File, rows: list[str]) -> list[Any]:
    """dtw.json's ``visibility``: stage 2's visibility model, what it expected of each plan, what was lost, and the
    figure of the explored poses seen and hidden per hand (visibility.png)."""
    record = t3.extra.get("visibility")
    body: list[Any] = [tag("h4", "Which poses hide a hand: stage 2's visibility model")]
    if not isinstance(record, dict):
        return [*body, tag("p", "This dtw.json has no visibility record (written before stage 3 used the model).")]
    hands = record.get("hands") or {}
    body.append(
        tag(
            "p",
            f"Source: {record.get('source')}; weight {record.get('weight')} (0 = not used in planning). Per hand a "
            "kernel classifier over the joints of the limb that moves it, learned from the exploration's frames "
            "(bhr_learning.stage2.visibility).",
            cls="note",
        )
    )
    if hands:
        body.append(
            table(
                ["hand", "joints", "frames hidden", "bandwidth", "held-out accuracy", "majority rule"],
                [
                    [
                        colour,
                        ", ".join(hand.get("joints", [])),
                        f"{hand.get('hidden')} of {hand.get('frames')}",
                        num(as_float(hand.get("bandwidth")), 2),
                        num(as_float((hand.get("cv") or {}).get("accuracy")), 2),
                        num(as_float((hand.get("cv") or {}).get("base_accuracy")), 2),
                    ]
                    for colour, hand in hands.items()
                ],
                cls="kv",
            )
        )
    planned, lost = record.get("planned_hidden_steps") or {}, record.get("lost_steps_first_pass") or {}
    if planned or lost:
        body.append(
            table(
                ["motion", "steps the model expected hidden (red / green)", "steps lost in the first pass"],
                [[label, _per_label(planned, label), _per_label(lost, label)] for label in rows],
                cls="kv",
            )
        )
    body.append(image(run, "visibility.png", "2", "Explored poses, seen and hidden, per hand"))
    return body


def _figure35_37(run: RunFolder, read: DtwTable | None, number: int, motions: list[str]) -> Markup:
    rel = f"figure{number}.png"
    img = image(run, rel, "3", f"Figure {number}")
    what = " and ".join(motions)
    shows = (
        f"Human demonstration vs the robot's imitation of {what}: both normalised trajectories (as Table 3 "
        "compared them) with the DTW alignment links between them."
    )
    standard = [k for k in motions if k in STUDY_TABLE3]
    if standard:
        study = (
            f"The robot's {what} follows the human's (Table 3: "
            + ", ".join(f"{k} {STUDY_TABLE3[k]:.2f}" for k in standard)
            + ")."
        )
    else:
        study = "The study's Figures 35-37 show its push, pull and lift; this run imitated other motions."
    if read is None:
        verdict = Verdict("not available", "no DTW matrix to judge it by")
        ours = "No DTW matrix."
    else:
        checks = {c[0]: c for c in _diagonal_checks(read.rows, read.cols, read.matrix)}
        present = [k for k in motions if k in checks and checks[k][1] is not None]
        if not present:
            verdict = Verdict("not available", f"no demonstration named {' / '.join(motions)} in Table 3")
            ours = "Nothing to compare in Table 3."
        else:
            good = [k for k in present if checks[k][1] and checks[k][2]]
            ours = ", ".join(
                f"{k} {read.matrix[read.rows.index(k)][read.cols.index(k)]:.2f} to its own demonstration"
                for k in present
            )
            if len(good) == len(motions):
                verdict = Verdict("matched", "closest to its own demonstration in Table 3 (row and column)")
            elif good:
                verdict = Verdict("partly", f"only {', '.join(good)} closest to its own demonstration")
            else:
                verdict = Verdict("not matched", "not closest to its own demonstration in Table 3")
    return block(f"Figure {number}: {what}", shows, study, ours, verdict, [img], anchor=f"figure-{number}")
