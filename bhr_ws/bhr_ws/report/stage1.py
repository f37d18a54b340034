"""Stage 1 in the report: the body schema, Figures 14, 28-29, 32-34 and Tables 1-2, each beside the study's claim.

How the verdicts are reached (the study's claim -> what this run must show):

- Body schema: the learned limbs equal the wiring (run.json's ``truth_limbs``, else the sweep's, else the
  packaged simulated world or, on the real robot, the robot description's arms).
- Figure 14: qualitative (the study gives no number): the fixation point moves more than 2 px.
- Figure 29: k = 10 and a silhouette within ``SILHOUETTE_TOLERANCE`` of 0.386 (matched); only the score at
  k = 10 within it (partly). Figure 32: the singular values give k = 10 (matched) or our silhouette's k (partly).
- Figure 28 / Table 1: SOM's rows do not all pick a same-arm partner. Figure 33 / Table 2: every LVQS row
  does (matched), more than chance + 0.1 (partly).
- Figure 34: LVQ and LVQS >= 0.9 on every grid and SOM's mean below 0.9 (matched); LVQ/LVQS above chance + 0.1
  and above SOM (partly); else not matched. The study's babbling design decides when it was swept (full runs).

See docs/design.md, "Stage 1: babbling to a body schema".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from bhr_driver.robot_model import RobotDescription
from bhr_driver.sim.chain import load_sim_config
from bhr_ws.report.page import Markup, Verdict, block, first_verdict, guard, image, join, limbs_text, num, table, tag
from bhr_ws.report.run_folder import SWEEP, RunFolder, SectionError, as_float
from bhr_ws.report.study import CHANCE, SILHOUETTE_TOLERANCE, STUDY_K, STUDY_LIMBS, STUDY_SILHOUETTE
from bhr_ws.sim_world import truth_limbs_from_sim

__all__ = ["section"]


def _normal_limbs(limbs: Any) -> list[list[int]] | None:
    try:
        out = [sorted(int(m) for m in limb) for limb in limbs]
    except (TypeError, ValueError):
        return None
    return sorted(out) if out else None


def _truth(run: RunFolder, summary: dict[str, Any] | None) -> tuple[list[list[int]] | None, str]:
    """The wiring to score against, and where it came from."""
    limbs = _normal_limbs((run.details("1") or {}).get("truth_limbs"))
    if limbs:
        return limbs, "run.json stage 1 details.truth_limbs"
    datasets = summary.get("datasets") if isinstance(summary, dict) else None
    if isinstance(datasets, dict):
        for name, entry in datasets.items():
            limbs = _normal_limbs(entry.get("truth_limbs")) if isinstance(entry, dict) else None
            if limbs:
                return limbs, f"the simulated wiring of the sweep's {name!r} data set ({SWEEP}/summary.json)"
    try:
        description = RobotDescription.load()
        if run.robot == "sim":
            limbs, _ = truth_limbs_from_sim(load_sim_config(), description)
            return _normal_limbs(limbs), "the packaged simulated world (config/sim_robot.yaml)"
        limbs = [[description.joint(j).servo_id for j in arm.joints] for arm in description.arms.values()]
        return _normal_limbs(limbs), "the robot description's arms (config/robot.yaml)"
    except Exception as exc:  # the page must build; the reason is shown
        return None, f"no wiring to compare with ({type(exc).__name__}: {exc})"


def _same_arm(truth: list[list[int]] | None) -> Callable[[int, int], bool | None]:
    arm = {m: i for i, limb in enumerate(truth or []) for m in limb}
    return lambda a, b: (arm[a] == arm[b]) if a in arm and b in arm else None


def _datasets(run: RunFolder, summary: dict[str, Any] | None) -> list[str]:
    """The sweep's data set names: from summary.json, else from the table files, else what the mode implies."""
    names: list[str] = []
    if isinstance(summary, dict) and isinstance(summary.get("datasets"), dict):
        names = list(summary["datasets"])
    if not names:
        names = sorted({p.stem.split("_", 2)[-1] for p in (run.root / SWEEP).glob("table[12]_*_*.csv")})
    if not names:
        names = ["independent"] if run.quick else ["independent", "study"]
    # The study's own babbling design first: it is the one the study's claims are about.
    return sorted(names, key=lambda n: (n != "study", n))


def section(run: RunFolder) -> Markup:
    """Stage 1's figures and tables, each with its verdict."""
    summary = run.sweep_summary()
    datasets = _datasets(run, summary)
    run.check_expected(datasets)
    truth, truth_source = _truth(run, summary)
    entries = summary.get("datasets", {}) if isinstance(summary, dict) else {}
    if not isinstance(entries, dict):
        run.missing(f"{SWEEP}/summary.json", "its 'datasets' is not a mapping")
        entries = {}
    parts: list[Any] = []
    for builder in (_body_schema, _figure14, _figure29, _figure32, _table1, _table2, _figure34):
        parts.append(guard(run, builder, run, entries, datasets, truth, truth_source))
    return join(parts)


def _body_schema(run: RunFolder, entries, datasets, truth, truth_source) -> Markup:
    rel = "body_schema.yaml"
    data = run.body_schema()
    if data is None:
        return block(
            "Body schema (body_schema.yaml)",
            "Which motors form which limb, learned from the robot's own babbling.",
            f"Two arms: M1 = {limbs_text(STUDY_LIMBS[:1])} (right), M2 = {limbs_text(STUDY_LIMBS[1:])} (left).",
            "No body schema in this run.",
            Verdict("not available", f"{rel}: {run.problems.get(rel, 'absent')}"),
        )
    limbs = _normal_limbs(data.limbs)
    evidence = data.evidence
    readout = data.readout or "?"
    why = (evidence.get("readout") or {}).get("why", "") if isinstance(evidence.get("readout"), dict) else ""
    warnings = evidence.get("warnings") or []
    if not data.decided:
        verdict = Verdict("not matched", f"undecided, not learned: {data.why.removeprefix('undecided: ')}")
    elif limbs is None:
        verdict = Verdict("not matched", "the body schema lists no limbs")
    elif truth is None:
        verdict = Verdict("not available", f"nothing to compare with: {truth_source}")
    elif limbs == truth:
        verdict = Verdict("matched", f"the learned limbs are exactly the wiring ({truth_source})")
    else:
        verdict = Verdict("not matched", f"learned {limbs_text(limbs)}, wiring {limbs_text(truth)} ({truth_source})")
    study_rows = []
    study = evidence.get("study") if isinstance(evidence.get("study"), dict) else {}
    for method in ("SOM", "LVQ", "LVQS"):
        entry = study.get(method)
        if isinstance(entry, dict):
            study_rows.append(
                [
                    method,
                    limbs_text(entry.get("limbs_consensus", [])),
                    num(as_float(entry.get("consensus_share")), 2),
                    num(as_float(entry.get("agreement_with_schedule")), 2),
                ]
            )
    body: list[Any] = []
    if why:
        body.append(tag("p", f"Why the {readout} readout: {why}."))
    for w in warnings:
        body.append(tag("p", f"Warning: {w}", cls="warn"))
    if study_rows:
        body.append(
            tag("p", "The study's correlation readout on the same session (computed and reported, never used):")
        )
        body.append(
            table(["network", "limbs (consensus)", "share of restarts", "agreement with babbling schedule"], study_rows)
        )
    clustering = evidence.get("clustering") if isinstance(evidence.get("clustering"), dict) else {}
    if clustering:
        body.append(
            tag(
                "p",
                f"Session: {evidence.get('rows', '?')} rows, {evidence.get('trials', '?')} trials; silhouette k = "
                f"{clustering.get('k_silhouette', '?')} ({num(as_float(clustering.get('silhouette_score')), 3)}), "
                f"singular values suggest k = {clustering.get('k_singular_values', '?')}.",
            )
        )
    return block(
        "Body schema (body_schema.yaml)",
        "Which motors form which limb, learned from the robot's own babbling with no knowledge of the wiring.",
        f"Two arms: M1 = {limbs_text(STUDY_LIMBS[:1])} (right) and M2 = {limbs_text(STUDY_LIMBS[1:])} (left), "
        "found by LVQ and LVQS.",
        f"Learned {limbs_text(limbs)} from the {readout} readout; the wiring is "
        f"{limbs_text(truth) if truth else 'unknown'}.",
        verdict,
        body,
        anchor="body-schema",
    )


def _figure14(run: RunFolder, entries, datasets, truth, truth_source) -> Markup:
    img = image(run, f"{SWEEP}/figure14.png", "1", "Figure 14: fixation path")
    rel = "babbling_data.csv"
    read = run.babbling_fixations()
    if read is None:
        here = f"cannot be read ({run.problems[rel]})" if run.exists(rel) and rel in run.problems else "is not here"
        ours = f"The fixation path is drawn from the sweep's babbling sessions; {rel} {here}."
        verdict = Verdict(
            "partly" if run.exists(f"{SWEEP}/figure14.png") else "not available",
            "the study shows the path as a picture with no number; without the robot's data matrix there is "
            "nothing to measure",
        )
    else:
        points, trials = read
        xs, ys = [p[0] for p in points], [p[1] for p in points]
        width, height = max(xs) - min(xs), max(ys) - min(ys)
        ours = (
            f"The robot's session: {len(points)} steps in {trials} trials; the fixation point spans "
            f"{width:.0f} x {height:.0f} px (x {min(xs):.0f}..{max(xs):.0f}, y {min(ys):.0f}..{max(ys):.0f})."
        )
        moved = width > 2.0 or height > 2.0
        verdict = Verdict(
            "matched" if moved else "not matched",
            "qualitative (the study gives no number): the view shifts as the arms bend"
            if moved
            else "the fixation point hardly moves: the camera did not see the arms' effect",
        )
    return block(
        "Figure 14: the fixation path",
        "The fixation point f' = A f + b of the egomotion, from the image centre (0, 0), over the babbling "
        "steps (colour = trial), one panel per babbling data set.",
        "The head camera's view shifts as the arms bend; the fixation point traces the body's movement.",
        ours,
        verdict,
        [img],
        anchor="figure-14",
    )


def _clustering(entries: Mapping[str, Any], name: str) -> dict[str, Any]:
    entry = entries.get(name)
    c = entry.get("clustering") if isinstance(entry, dict) else None
    if not isinstance(c, dict):
        raise SectionError(f"{SWEEP}/summary.json: datasets.{name}.clustering is missing")
    return c


def _figure29(run: RunFolder, entries, datasets, truth, truth_source) -> Markup:
    img = image(run, f"{SWEEP}/figure29.png", "1", "Figure 29: silhouette vs k")
    rows, verdicts = [], []
    for name in datasets:
        if name not in entries:
            continue
        c = _clustering(entries, name)
        curve = {int(k): as_float(v) for k, v in (c.get("silhouette_curve") or {}).items()}
        k = c.get("k_silhouette")
        score = as_float(c.get("silhouette_score"))
        at10 = curve.get(STUDY_K)
        spread = [v for kk, v in curve.items() if 5 <= kk <= 25 and v is not None]
        flat = f"{min(spread):.3f}-{max(spread):.3f}" if spread else "-"
        rows.append([name, str(k), num(score, 3), num(at10, 3), flat])
        if k == STUDY_K and score is not None and abs(score - STUDY_SILHOUETTE) <= SILHOUETTE_TOLERANCE:
            verdicts.append(("matched", f"{name}: k = {k}, {score:.3f}"))
        elif at10 is not None and abs(at10 - STUDY_SILHOUETTE) <= SILHOUETTE_TOLERANCE:
            verdicts.append(
                (
                    "partly",
                    f"{name}: the score at k = 10 is {at10:.3f}, within {SILHOUETTE_TOLERANCE} of the study's 0.386, "
                    f"but the curve peaks at k = {k}",
                )
            )
        else:
            verdicts.append(("not matched", f"{name}: k = {k} ({num(score, 3)}), at k = 10: {num(at10, 3)}"))
    verdict = first_verdict(verdicts, "no clustering numbers in summary.json")
    return block(
        "Figure 29: silhouette of k-means on the fixation points",
        "Mean silhouette score of k-means on the fixation points for each k; the chosen k is the highest.",
        f"k = {STUDY_K}, mean silhouette {STUDY_SILHOUETTE}.",
        "; ".join(f"{r[0]}: k = {r[1]} ({r[2]}), at k = 10: {r[3]}" for r in rows) or "no numbers",
        verdict,
        [
            img,
            table(["data set", "chosen k", "silhouette at k", "silhouette at k = 10", "range over k = 5..25"], rows),
        ],
        anchor="figure-29",
    )


def _figure32(run: RunFolder, entries, datasets, truth, truth_source) -> Markup:
    img = image(run, f"{SWEEP}/figure32.png", "1", "Figure 32: singular values")
    rows, verdicts = [], []
    for name in datasets:
        if name not in entries:
            continue
        c = _clustering(entries, name)
        k_sv, k_sil = c.get("k_singular_values"), c.get("k_silhouette")
        values = [as_float(v) for v in c.get("singular_values") or []]
        rows.append([name, str(k_sv), str(k_sil), ", ".join(num(v, 3) for v in values[:6])])
        if k_sv == STUDY_K:
            verdicts.append(("matched", f"{name}: the singular values give k = {k_sv}"))
        elif k_sv == k_sil:
            verdicts.append(("partly", f"{name}: k = {k_sv} agrees with our silhouette, not with the study's 10"))
        else:
            verdicts.append(
                ("not matched", f"{name}: k = {k_sv} from the singular values, {k_sil} from the silhouette")
            )
    return block(
        "Figure 32: singular values of the similarity matrix",
        "Singular values of s(i, j) = exp(-d(i, j)^2 / 2) over the standardised fixation points; the count "
        "before the gap estimates the number of clusters.",
        f"A cross-check of the silhouette's k = {STUDY_K}.",
        "; ".join(f"{r[0]}: k = {r[1]} (silhouette: {r[2]})" for r in rows) or "no numbers",
        first_verdict(verdicts, "no singular values in summary.json"),
        [img, table(["data set", "k from the singular values", "k from the silhouette", "first values"], rows)],
        anchor="figure-32",
    )


def _correlation_table(ids: list[int], matrix: list[list[float]], truth) -> tuple[Markup, int, int]:
    """The matrix with each row's best partner highlighted (green: same arm, red: other arm); rows passing."""
    same = _same_arm(truth)
    out, passed, judged = [], 0, 0
    for i, row in enumerate(matrix):
        others = [j for j in range(len(row)) if j != i]
        best = max(others, key=lambda j: row[j]) if others else None
        verdict = same(ids[i], ids[best]) if best is not None else None
        if verdict is not None:
            judged += 1
            passed += int(verdict)
        cells: list[Any] = [f"M{ids[i]}"]
        for j, v in enumerate(row):
            if j == i:
                cells.append((f"{v:.2f}", "diag"))
            elif j == best:
                cells.append((f"{v:.2f}", "best-same" if verdict else "best-other" if verdict is False else "best"))
            else:
                cells.append(f"{v:.2f}")
        partner = f"M{ids[best]}" if best is not None else "-"
        cells.append((partner + (" (same arm)" if verdict else " (other arm)" if verdict is False else ""), None))
        out.append(cells)
    return table(["", *[f"M{m}" for m in ids], "best partner"], out, cls="matrix"), passed, judged


def _matrix_section(
    run: RunFolder,
    kind: str,
    datasets: Sequence[str],
    entries: Mapping[str, Any],
    truth,
) -> tuple[list[Any], list[tuple[str, float]]]:
    body: list[Any] = []
    scores: list[tuple[str, float]] = []
    for name in datasets:
        rel = f"{SWEEP}/{kind}_{name}.csv"
        read = run.correlation_matrix(rel)
        if read is None:
            body.append(tag("p", f"{rel}: {run.problems.get(rel, 'absent')}", cls="absent"))
            continue
        ids, matrix = read
        ds_truth = _normal_limbs((entries.get(name) or {}).get("truth_limbs")) if isinstance(entries, dict) else None
        rendered, passed, judged = _correlation_table(ids, matrix, ds_truth or truth)
        score = passed / judged if judged else float("nan")
        scores.append((name, score))
        body.append(tag("h4", f"{name} babbling: {passed} of {judged} rows pass (score {num(score, 2)})"))
        body.append(rendered)
    return body, scores


def _table1(run: RunFolder, entries, datasets, truth, truth_source) -> Markup:
    img = image(run, f"{SWEEP}/figure28.png", "1", "Figure 28: SOM component planes")
    body, scores = _matrix_section(run, "table1_som", datasets, entries, truth)
    verdicts = [
        ("matched", f"{n}: SOM's rows pass {s:.2f} < 1: it does not find the arms")
        if s < 1.0
        else ("not matched", f"{n}: SOM's best partners all lie on the same arm (score 1.0)")
        for n, s in scores
        if math.isfinite(s)
    ]
    return block(
        "Figure 28 and Table 1: the SOM",
        "Figure 28: the component planes of one trained SOM (7x7 when swept, else the first grid; columns "
        "[q1..q6, x, y], standardised). Table 1: the correlation matrix of its weight vectors' joint columns; "
        "each row's highest off-diagonal correlation is its best partner (green: same arm, red: other arm).",
        "SOM does not reveal the arms: its best partners do not pair the motors of each arm.",
        "; ".join(f"{n}: score {num(s, 2)}" for n, s in scores) or "no matrix",
        first_verdict(verdicts, "no SOM correlation matrix"),
        [img, *body],
        anchor="table-1",
    )


def _table2(run: RunFolder, entries, datasets, truth, truth_source) -> Markup:
    img = image(run, f"{SWEEP}/figure33.png", "1", "Figure 33: LVQS prototypes")
    body, scores = _matrix_section(run, "table2_lvqs", datasets, entries, truth)
    epochs = {
        n: (entries.get(n) or {}).get("lvqs_example", {}).get("epochs") for n in datasets if isinstance(entries, dict)
    }
    verdicts = []
    for n, s in scores:
        if not math.isfinite(s):
            continue
        trained = f" after {epochs.get(n)} epochs (the study: 2000)" if epochs.get(n) not in (None, 2000) else ""
        if s >= 1.0:
            verdicts.append(("matched", f"{n}: every row's best partner is on its own arm{trained}"))
        elif s > CHANCE + 0.1:
            verdicts.append(("partly", f"{n}: {s:.2f} of the rows pass, above chance {CHANCE:.2f}, below 1.0{trained}"))
        else:
            verdicts.append(("not matched", f"{n}: {s:.2f} of the rows pass, chance is {CHANCE:.2f}{trained}"))
    return block(
        "Figure 33 and Table 2: the LVQS example",
        "Figure 33: the prototypes of one LVQS network (7x7, rate 0.01, targets = the silhouette's k-means "
        "classes), sorted by class. Table 2: the correlation matrix of its prototypes' joint columns, best "
        "partner per row highlighted.",
        "7x7 LVQS, 2000 epochs: the correlation matrix reveals the two arms (score 1.0).",
        "; ".join(f"{n}: score {num(s, 2)}" for n, s in scores) or "no matrix",
        first_verdict(verdicts, "no LVQS correlation matrix"),
        [img, *body],
        anchor="table-2",
    )


def _figure34(run: RunFolder, entries, datasets, truth, truth_source) -> Markup:
    img = image(run, f"{SWEEP}/figure34.png", "1", "Figure 34: study score per method and grid")
    records = run.figure34_rows(entries)
    body: list[Any] = [img]
    verdicts, ours = [], []
    methods = ("SOM", "LVQ", "LVQS")
    for name in datasets:
        recs = [r for r in records if r["dataset"] == name]
        if not recs:
            continue
        grids = list(dict.fromkeys(r["grid"] for r in recs))
        by = {(r["method"], r["grid"]): r for r in recs}
        rows = []
        means: dict[str, list[float]] = {}
        for m in methods:
            cells: list[Any] = [m]
            for g in grids:
                r = by.get((m, g))
                if r is None:
                    cells.append("-")
                    continue
                means.setdefault(m, []).append(r["mean"])
                cls = "good" if r["mean"] >= 0.9 else "chance" if r["mean"] <= CHANCE + 0.1 else None
                div = f", {r['diverged']} diverged" if str(r["diverged"]) not in ("0", "?") else ""
                cells.append((f"{r['mean']:.2f} ± {r['std']:.2f}{div}", cls))
            rows.append(cells)
        unable: dict[str, str] = {}
        for label, key in (("|corr| readout", "abs"), ("network effects", "effects")):
            for m in methods:
                vals = [by[(m, g)][key] if (m, g) in by else None for g in grids]
                if not any(v is not None for v in vals):
                    continue
                cells = []
                for g, v in zip(grids, vals, strict=True):
                    why = by[(m, g)].get("effects_unable") if key == "effects" and (m, g) in by else None
                    if why:
                        unable.setdefault(m, why)
                        cells.append(("unable", "chance"))
                    else:
                        cells.append(num(v, 2))
                rows.append([f"{m}, {label}", *cells])
        restarts = {str(r["restarts"]) for r in recs}
        schema = (entries.get(name) or {}).get("body_schema") if isinstance(entries, dict) else None
        schema_text = ""
        if isinstance(schema, dict):
            schema_text = (
                f"The body schema learned from this data set (the {schema.get('readout', '?')} readout, the one the "
                f"evidence supports): {limbs_text(schema.get('limbs', []))}, score against the wiring "
                f"{num(as_float(schema.get('score')), 2)}."
            )
        body.append(
            tag(
                "h4",
                f"{name} babbling: mean study score over {'/'.join(sorted(restarts))} restarts (chance {CHANCE:.2f})",
            )
        )
        body.append(table(["method", *grids], rows, cls="fig34"))
        for m, why in unable.items():
            body.append(tag("p", f"{m} network effects: {why}, so this readout cannot separate two arms."))
        if schema_text:
            body.append(tag("p", schema_text.strip()))
        avg = {m: sum(v) / len(v) for m, v in means.items() if v}
        ours.append(f"{name}: " + ", ".join(f"{m} {avg[m]:.2f}" for m in methods if m in avg))
        lvq = [v for m in ("LVQ", "LVQS") for v in means.get(m, [])]
        som = avg.get("SOM")
        lvq_avg = sum(lvq) / len(lvq) if lvq else float("nan")
        lvq_ok = bool(lvq) and min(lvq) >= 0.9
        som_fails = som is not None and som < 0.9
        detail = f"{name}: LVQ/LVQS mean {lvq_avg:.2f}, SOM {num(som, 2)}, chance {CHANCE:.2f}"
        if lvq_ok and som_fails:
            verdicts.append(("matched", f"{detail}: LVQ and LVQS find the arms on every grid and SOM does not"))
        elif lvq_ok or (lvq and lvq_avg > CHANCE + 0.1 and (som is None or lvq_avg > som)):
            verdicts.append(("partly", f"{detail}: LVQ/LVQS do better than chance but not as the study claims"))
        else:
            verdicts.append(("not matched", f"{detail}: LVQ and LVQS score at chance, no better than SOM"))
    caveat = ""
    if "study" not in datasets:
        caveat = " (quick run: only the independent babbling design was swept; the study's design runs in a full run)"
    return block(
        "Figure 34: do the networks find the arms?",
        "For SOM, LVQ (k random in 5..15) and LVQS (the silhouette's k) on each grid: the mean over restarts of "
        "the study's score, the fraction of correlation rows whose best partner is a motor of the same arm. "
        "Chance is 0.40. Below: the same test on |corr|, and the map from each network's joints to the view "
        "(network effects), which the study did not use." + caveat,
        "LVQ and LVQS find the arms (score 1.0: M1 = {1, 3, 5}, M2 = {2, 4, 6}); SOM does not.",
        "; ".join(ours) or "no numbers",
        first_verdict(verdicts, "no Figure 34 numbers"),
        body,
        anchor="figure-34",
    )
