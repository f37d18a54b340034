"""Stage 2 in the report: the learned joint limits, PONNET's validation, its inverse through the world, Figure 31
and the robot's 8 limit points, each beside the study's claim.

How the verdicts are reached: the stops of the simulated world inside the software limits found within 3 deg;
the study's PONNET size (100 hidden, 1000 epochs); the re-projection error below ``stage2_check.json``'s bound;
Figure 31 (stage 2's PONNET figures): every forward error at most half its feature's spread on the validation
rows; 8 limit points. See docs/design.md, "Stage 2".
"""

from __future__ import annotations

import json
import math
from typing import Any

from bhr_driver.robot_model import RobotDescription
from bhr_driver.sim.chain import load_sim_config
from bhr_learning.stage2 import Stage2Summary
from bhr_ws.report.page import Markup, Verdict, block, guard, image, join, num, table, tag
from bhr_ws.report.run_folder import RunFolder, as_float
from bhr_ws.report.study import STUDY_PONNET

__all__ = ["section"]


def section(run: RunFolder) -> Markup:
    """Stage 2's learned limits, PONNET, the check through the world and the limit points, with verdicts."""
    run.check_expected([])
    summary = run.stage2_summary()
    parts = [
        guard(run, _limits, run),
        guard(run, _ponnet, run, summary),
        guard(run, _reprojection, run),
        guard(run, _figure31, run, summary),
        guard(run, _limit_points, run),
    ]
    return join(parts)


def _sim_stops(run: RunFolder) -> tuple[dict[str, tuple[float, float]], str]:
    """The simulated world's stops per robot joint (deg, driver angles), for a sim run; unmirrored servos only."""
    if run.robot != "sim":
        return {}, ""
    try:
        config = load_sim_config(None)
        robot = RobotDescription.load()
    except Exception as exc:  # the page must build; the reason is shown
        return {}, f"no simulated stops to compare with ({type(exc).__name__}: {exc})"
    by_id = {s.id: s for s in config.servos}
    out = {}
    for j in robot.joints:
        servo = by_id.get(j.servo_id)
        if servo is not None and not servo.mirrored and getattr(j, "direction", 1) == 1:
            out[j.name] = (float(servo.stops_deg[0]), float(servo.stops_deg[1]))
    return out, "the simulated world (config/sim_robot.yaml)"


def _limits(run: RunFolder) -> Markup:
    rel = "limits.yaml"
    limits = run.limits()
    shows = (
        "Per joint: the software limits the driver never passes, the limits learned from the servo load at "
        "the mechanical stops (source 'stop') and, on the simulated robot, where its stops really are."
    )
    study = "A joint that hits a mechanical stop shows high load; those angles are recorded as its limits."
    if limits is None:
        return block(
            "Learned joint limits (limits.yaml)",
            shows,
            study,
            "No limits in this run.",
            Verdict("not available", f"{rel}: {run.problems.get(rel, 'absent')}"),
        )
    stops, stops_source = _sim_stops(run)
    rows = []
    found = expected = hit = false_stops = 0
    for j in limits.joints:
        soft_deg = [math.degrees(v) for v in j.software]
        cells: list[Any] = [j.name, f"{num(soft_deg[0], 1)} .. {num(soft_deg[1], 1)}"]
        truth = stops.get(j.name)
        for k, side in enumerate(("min", "max")):
            learned = math.degrees(getattr(j, side))
            source = j.source(side)
            ev = getattr(j, f"{side}_evidence")
            text = f"{num(learned, 1)} ({source}" + (f", load {num(ev.effort, 2)}" if ev else "") + ")"
            cls = "good" if source == "stop" else None
            found += source == "stop"
            if truth is not None and soft_deg[k] is not None:
                inside = truth[k] > soft_deg[k] if side == "min" else truth[k] < soft_deg[k]
                if inside:
                    expected += 1
                    if source == "stop" and abs(learned - truth[k]) <= 3.0:
                        hit += 1
                    else:
                        cls = "bad"
                elif source == "stop":
                    false_stops += 1
                    cls = "bad"
            cells.append((text, cls))
        cells.append(f"{num(truth[0], 1)} .. {num(truth[1], 1)}" if truth else "-")
        rows.append(cells)
    if stops:
        ours = (
            f"{found} stop(s) found; {hit} of the {expected} stops inside the software limits found within 3 deg"
            + (f"; {false_stops} stop(s) where the world has none" if false_stops else "")
            + "."
        )
        if expected and hit == expected and not false_stops:
            verdict = Verdict("matched", f"every stop of {stops_source} inside the software limits was found")
        elif hit:
            verdict = Verdict(
                "partly", f"{hit} of {expected} stops found" + (f", {false_stops} false" if false_stops else "")
            )
        elif expected:
            verdict = Verdict("not matched", f"none of the {expected} stops of {stops_source} was found")
        else:
            verdict = Verdict(
                "matched" if not false_stops else "not matched", "the world has no stop inside the software limits"
            )
    else:
        ours = f"{found} stop(s) found by the load." + (f" {stops_source}." if stops_source else "")
        verdict = Verdict(
            "matched" if found else "not matched",
            "no ground truth on this robot: " + ("limits were learned from the load" if found else "no stop was found"),
        )
    return block(
        "Learned joint limits (limits.yaml)",
        shows,
        study,
        ours,
        verdict,
        [table(["joint", "software (deg)", "learned min (deg)", "learned max (deg)", "simulated stops (deg)"], rows)],
        anchor="limits",
    )


def _ponnet(run: RunFolder, summary: Stage2Summary | None) -> Markup:
    shows = (
        "PONNET: a 3-layer network (one hidden layer) from the joint angles to the marker features [x, y, size] "
        "of the red (right) and green (left) hand, and its inverse; errors on the held-out validation rows."
    )
    study = f"One hidden layer of {STUDY_PONNET['hidden']} neurons, {STUDY_PONNET['epochs']} epochs of backpropagation."
    if summary is None:
        return block(
            "PONNET validation (stage2_summary.json)",
            shows,
            study,
            "No PONNET summary in this run.",
            Verdict("not available", f"stage2_summary.json: {run.problems.get('stage2_summary.json', 'absent')}"),
        )
    config = summary.config
    val = summary.validation
    samples = summary.samples
    training = summary.training
    hidden, epochs = config.get("hidden"), config.get("epochs")
    runs = ", ".join(
        f"{d} {t.get('epochs_run', '?')} epochs (best {t.get('best_epoch', '?')})"
        for d, t in training.items()
        if isinstance(t, dict)
    )
    ours = (
        f"{hidden} hidden units, up to {epochs} epochs ({runs}); {samples.get('train', '?')} training and "
        f"{samples.get('validation', '?')} validation rows of {samples.get('frames', '?')} frames."
    )
    if hidden == STUDY_PONNET["hidden"] and epochs == STUDY_PONNET["epochs"]:
        verdict = Verdict("matched", "the study's architecture and training length")
    else:
        verdict = Verdict("partly", f"trained with {hidden} hidden units and {epochs} epochs (the study: 100, 1000)")
    forward = val.get("forward_rmse_px", {})
    inverse = val.get("inverse_rmse_rad", {})
    cycle = val.get("cycle_error_px", {})
    body = [
        tag("h4", "Forward RMSE on the validation rows (px)"),
        table(list(forward), [[num(as_float(v), 1) for v in forward.values()]]),
        tag("h4", "Inverse RMSE on the validation rows"),
        table(
            ["joint", *inverse],
            [
                ["rad", *(num(as_float(v), 3) for v in inverse.values())],
                ["deg", *(num(math.degrees(v) if as_float(v) is not None else None, 1) for v in inverse.values())],
            ],
        ),
        tag(
            "p",
            "Cycle error (features -> inverse -> forward, 6 features): "
            + ", ".join(f"{k} {num(as_float(cycle.get(k)), 1)} px" for k in ("median", "p95", "max"))
            + ".",
        ),
    ]
    dropped = samples.get("dropped")
    if dropped:
        total = sum(v for v in dropped.values() if isinstance(v, int))
        listing = table(["reason", "frames"], [[k, str(v)] for k, v in dropped.items()], cls="kv")
        body.append(tag("details", join([tag("summary", f"Frames dropped before training: {total}"), listing])))
    return block("PONNET validation (stage2_summary.json)", shows, study, ours, verdict, body, anchor="ponnet")


def _reprojection(run: RunFolder) -> Markup:
    rel = "stage2_check.json"
    check = run.stage2_check()
    shows = (
        "The inverse through the world: held-out marker targets (both markers wholly in the image) -> PONNET "
        "inverse -> joint commands to the robot -> where the camera saw the hands; the pixel distance per hand "
        "(sizes not included)."
    )
    study = "The study reports no such number; this is our check that stage 3 can rely on the inverse."
    if check is None:
        return block(
            "Re-projection error through the world (stage2_check.json)",
            shows,
            study,
            "No check in this run.",
            Verdict("not available", f"{rel}: {run.problems.get(rel, 'absent')}"),
        )
    stats = check.reprojection_px
    bound = check.bound
    limits = {k: v for k, v in ((k, as_float(v)) for k, v in bound.items()) if v is not None}
    checks = []
    for key, limit in limits.items():
        value = as_float(stats.get(key.removesuffix("_px")))
        checks.append((key, value, limit, value is not None and value < limit))
    ours = (
        f"median {num(as_float(stats.get('median')), 1)} px, 95th percentile {num(as_float(stats.get('p95')), 1)} "
        f"px, max {num(as_float(stats.get('max')), 1)} px over {stats.get('n', '?')} hand positions "
        f"({stats.get('missing', '?')} not seen)."
    )
    pool = check.target_pool
    ours += (
        f" {check.targets} targets drawn from the {pool.whole_in_view} of {pool.held_out} held-out rows whose "
        f"markers lie wholly in the {pool.image_size[0]} x {pool.image_size[1]} image."
    )
    if not checks:
        verdict = Verdict("not available", f"{rel} gives no usable bound ({bound!r})")
    elif all(c[3] for c in checks):
        verdict = Verdict(
            "matched", "within the bound: " + ", ".join(f"{k} {num(v, 1)} < {num(b, 1)} px" for k, v, b, _ in checks)
        )
    elif any(c[3] for c in checks):
        verdict = Verdict(
            "partly", "; ".join(f"{k} {num(v, 1)} {'<' if ok else '>='} {num(b, 1)} px" for k, v, b, ok in checks)
        )
    else:
        verdict = Verdict("not matched", "; ".join(f"{k} {num(v, 1)} >= {num(b, 1)} px" for k, v, b, _ in checks))
    # Every statistic in the file, the re-projection error first (cycle error, targets' spread, ... beside it).
    groups = check.statistics()
    names = list(dict.fromkeys(key for g in groups.values() for key in g))

    def cell(value: Any) -> str:
        return str(value) if isinstance(value, int) and not isinstance(value, bool) else num(as_float(value), 1)

    rows = [[k, *(cell(g.get(k)) for g in groups.values()), num(limits.get(k), 1)] for k in names]
    heads = [f"{k.removesuffix('_px').replace('_', ' ')} (px)" for k in groups]
    body: list[Any] = [table(["statistic", *heads, "bound on the re-projection (px)"], rows)]
    body.append(tag("p", f"stage2_check.json's own within_bound flag: {json.dumps(check.within_bound)}."))
    return block(
        "Re-projection error through the world (stage2_check.json)",
        shows,
        study,
        ours,
        verdict,
        body,
        anchor="reprojection",
    )


def _figure31(run: RunFolder, summary: Stage2Summary | None) -> Markup:
    images = [
        image(run, "ponnet_learning_curves.png", "2", "PONNET learning curves"),
        image(run, "ponnet_workspace.png", "2", "PONNET workspace"),
        image(run, "ponnet_forward_predictions.png", "2", "PONNET forward predictions"),
    ]
    forward = summary.validation.get("forward_rmse_px", {}) if summary is not None else {}
    spread = run.feature_spread(list(forward))
    ratios = {f: as_float(forward[f]) / s for f, s in spread.items() if s > 0 and as_float(forward[f]) is not None}
    if ratios:
        worst = max(ratios, key=ratios.get)
        ours = (
            f"Forward RMSE on the validation rows is {100 * min(ratios.values()):.0f}-"
            f"{100 * max(ratios.values()):.0f} % of each feature's spread (worst: {worst})."
        )
        if ratios[worst] <= 0.5:
            verdict = Verdict("matched", "PONNET learned the map: every feature's error is at most half its spread")
        elif ratios[worst] < 1.0:
            verdict = Verdict(
                "partly",
                f"better than guessing the mean, but {worst}'s error is {100 * ratios[worst]:.0f} % of its spread",
            )
        else:
            verdict = Verdict("not matched", f"{worst}'s error is no better than guessing the mean")
    else:
        ours = "No validation numbers to judge the training by."
        verdict = Verdict("not available", "stage2_summary.json or ponnet_validation.csv is missing or empty")
    return block(
        "Figure 31: PONNET's training (stage 2's PONNET figures)",
        "In this report Figure 31 is stage 2's PONNET figures: the learning curves of both directions "
        "(training and validation loss per epoch), the explored workspace (each hand's marker as seen, with the "
        "forward model's prediction) and the forward predictions on the held-out rows.",
        "PONNET learns the joint-angle <-> hand-position map by backpropagation.",
        ours,
        verdict,
        images,
        anchor="figure-31",
    )


def _limit_points(run: RunFolder) -> Markup:
    rel = "limit_points.yaml"
    points = run.limit_points()
    shows = (
        "Each hand's leftmost, rightmost, top and bottom image point over the explored workspace: with "
        "retarget_fit limit_points (the study's fit) stage 3 maps the human's 8 limit points onto these; by default "
        "it fits the corners of each hand's 5-95 % box instead (Table 3 section)."
    )
    study = "The robot's 8 limit points (extremes of the hands) are the targets of the 2-D affine retargeting."
    if points is None:
        return block(
            "The robot's 8 limit points (limit_points.yaml)",
            shows,
            study,
            "No limit points.",
            Verdict("not available", f"{rel}: {run.problems.get(rel, 'absent')}"),
        )
    rows = [[name, *(num(float(v), 1) for v in p)] for name, p in points.items()]
    verdict = Verdict("matched" if len(rows) == 8 else "not matched", f"{len(rows)} limit points (the study: 8)")
    return block(
        "The robot's 8 limit points (limit_points.yaml)",
        shows,
        study,
        f"{len(rows)} points.",
        verdict,
        [table(["point", "x (px)", "y (px)", "size (px)"], rows)],
        anchor="limit-points",
    )
