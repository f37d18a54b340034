"""The run report: one HTML page (``report.html``) beside the PNGs of a ``bhr demo`` run folder.

``bhr demo`` calls :func:`write_report` when the stages are over (finished, failed or interrupted);
``python -m bhr_ws.report RUN_DIR`` renders an old run again. The page reads whatever the run folder holds
(the contract: ``run.json`` with each stage's status, then the files each stage writes; see
:data:`EXPECTED`) and shows, per stage, every figure and table of the study that was reproduced, each with a
caption, the study's own number or claim beside ours, and a verdict: ``matched``, ``partly``, ``not matched``
or ``not available`` (the input is missing), with the reason.

Nothing is silently skipped: a box at the top names every stage that did not finish, every expected file that
is absent (and why, from ``run.json``'s statuses) and every file that could not be read (malformed JSON, YAML
or CSV, or content without the keys a section needs). A section whose input is broken is replaced by a note;
the page is still written.

The page works offline: images by relative path, one small inline style sheet, no scripts, no external
fonts; all text from the run folder is HTML-escaped.

How the verdicts are reached (the study's claim -> what this run must show)
--------------------------------------------------------------------------
- Body schema: the learned limbs equal the wiring (run.json's ``truth_limbs``, else the sweep's, else the
  packaged simulated world or, on the real robot, the robot description's arms).
- Figure 14: qualitative (the study gives no number): the fixation point moves more than 2 px.
- Figure 29: k = 10 and a silhouette within :data:`SILHOUETTE_TOLERANCE` of 0.386 (matched); only the score
  at k = 10 within it (partly). Figure 32: the singular values give k = 10 (matched) or our silhouette's k
  (partly).
- Figure 28 / Table 1: SOM's correlation rows do not all pick a same-arm partner (the study: SOM does not
  find the arms). Figure 33 / Table 2: every LVQS row does (matched), more than chance + 0.1 (partly).
- Figure 34: LVQ and LVQS >= 0.9 on every grid and SOM's mean below 0.9 (matched); LVQ/LVQS above chance + 0.1
  and above SOM (partly); otherwise not matched. The study's own babbling design decides when it was swept
  (full runs); the other design is named in the reason.
- Stage 2: the stops of the simulated world inside the software limits found within 3 deg; the study's PONNET
  size (100 hidden, 1000 epochs); the re-projection error below ``stage2_check.json``'s bound; Figure 31
  (stage 2's PONNET figures): every forward error at most half its feature's spread on the validation rows.
- Table 3 and Figures 35-37: each robot motion's DTW to its own demonstration is the minimum of its row and
  of its column (the study's ordering; absolute values depend on the normalisation).
"""

from __future__ import annotations

import argparse
import csv
import html
import json
import math
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any
from urllib.parse import quote

import yaml

from bhr_imitation import table3 as _imitation
from bhr_learning.stage1 import sweep as _stage1

__all__ = [
    "CHANCE",
    "EXPECTED",
    "STUDY_TABLE3",
    "VERDICTS",
    "figure_groups",
    "main",
    "render_report",
    "write_report",
]

REPORT_NAME = "report.html"
VERDICTS = ("matched", "partly", "not matched", "not available")
#: Chance level of the study's row score (two arms of three: 2 of the 5 other motors share the row's arm).
CHANCE = _stage1.CHANCE
#: What the study reports (from the stage modules, so the page shows the study's numbers even if a file lacks them).
STUDY_K = _stage1.STUDY["silhouette_k"]
STUDY_SILHOUETTE = _stage1.STUDY["silhouette_score"]
#: How close a silhouette score must be to the study's to count as the same (the curve is flat: 0.38-0.44).
SILHOUETTE_TOLERANCE = 0.02
STUDY_LIMBS = [_stage1.STUDY["limbs"]["right"], _stage1.STUDY["limbs"]["left"]]
STUDY_PONNET = {"hidden": 100, "epochs": 1000}
#: The study's Table 3: DTW of each robot motion against its own demonstration; the off-diagonal range.
STUDY_TABLE3 = dict(_imitation.STUDY_TABLE3["diagonal"])
STUDY_TABLE3_OFF = tuple(_imitation.STUDY_TABLE3["off_diagonal_range"])
#: The study's Figures 35-37, by number.
FIGURE_NUMBERS = [int(name.removeprefix("figure")) for name in _imitation.FIGURES]
STAGE_NAMES = {
    "1": "Stage 1: limb affordance through motor babbling",
    "2": "Stage 2: self-exploration, learned limits and PONNET",
    "3": "Stage 3: imitation from motion capture",
}
SWEEP = "stage1_sweep"
#: Files each stage leaves in the run folder (``{ds}``: one per swept data set; ``full``: full runs only).
EXPECTED: dict[str, list[str]] = {
    "1": [
        "bags/babbling",
        "bags/babbling_study (full)",
        "body_schema.yaml",
        "babbling_data.csv",
        *(f"{SWEEP}/figure{n}.png" for n in (14, 28, 29, 32, 33, 34)),
        f"{SWEEP}/figure34.csv",
        f"{SWEEP}/figure34.json",
        f"{SWEEP}/figure29.csv",
        f"{SWEEP}/figure32.csv",
        f"{SWEEP}/table1_som_{{ds}}.csv",
        f"{SWEEP}/table2_lvqs_{{ds}}.csv",
        f"{SWEEP}/summary.json",
    ],
    "2": [
        "bags/exploration",
        "limits.yaml",
        "limit_points.yaml",
        "ponnet_forward.safetensors",
        "ponnet_forward.json",
        "ponnet_inverse.safetensors",
        "ponnet_inverse.json",
        "ponnet_validation.csv",
        "exploration_samples.csv",
        "ponnet_learning_curves.png",
        "ponnet_forward_predictions.png",
        "ponnet_workspace.png",
        "stage2_summary.json",
        "stage2_check.json",
    ],
    # Figures 35-37 too: which of them depends on the imitated motions (see figure_groups).
    "3": ["bags/imitation", "dtw.csv", "dtw.json"],
}


# --- HTML helpers ---------------------------------------------------------------------------------------------
class Markup(str):
    """Text that is already HTML (never escaped again)."""


def esc(value: Any) -> Markup:
    """``value`` as HTML: escaped unless it is :class:`Markup` already."""
    return value if isinstance(value, Markup) else Markup(html.escape(str(value)))


def join(parts: Iterable[Any], sep: str = "") -> Markup:
    return Markup(sep.join(esc(p) for p in parts))


def tag(name: str, body: Any = "", **attrs: Any) -> Markup:
    """``<name attrs>body</name>``; ``cls`` stands for ``class``; None attributes are left out."""
    rendered = "".join(
        f' {"class" if k == "cls" else k.replace("_", "-")}="{html.escape(str(v), quote=True)}"'
        for k, v in attrs.items()
        if v is not None
    )
    return Markup(f"<{name}{rendered}>{esc(body)}</{name}>")


def table(header: Sequence[Any], rows: Iterable[Sequence[Any]], *, cls: str | None = None) -> Markup:
    """A table in a horizontally scrolling box (narrow windows); a cell may be ``(content, class)``."""

    def cell(kind: str, value: Any) -> Markup:
        if isinstance(value, tuple):
            return tag(kind, value[0], cls=value[1])
        return tag(kind, value)

    head = tag("tr", join(cell("th", h) for h in header))
    body = join(tag("tr", join(cell("td", v) for v in row)) for row in rows)
    return tag("div", tag("table", join([tag("thead", head), tag("tbody", body)]), cls=cls), cls="scroll")


def num(value: Any, digits: int = 2) -> str:
    """A number for the page; ``-`` for None, NaN or anything that is not a number."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return "-"
    if not math.isfinite(value):
        return "-"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def _seconds(value: Any) -> str:
    seconds = _as_float(value)
    return "-" if seconds is None else f"{seconds:.1f} s"


def limbs_text(limbs: Any) -> str:
    try:
        return " and ".join("{" + ", ".join(str(int(m)) for m in limb) + "}" for limb in limbs)
    except (TypeError, ValueError):
        return repr(limbs)


def _as_float(value: Any) -> float | None:
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return out if math.isfinite(out) else None


# --- verdicts and blocks ------------------------------------------------------------------------------------
@dataclass
class Verdict:
    """A plain verdict (one of :data:`VERDICTS`) and why."""

    word: str
    why: str

    def __post_init__(self) -> None:
        if self.word not in VERDICTS:
            raise ValueError(f"verdict {self.word!r}: expected one of {', '.join(VERDICTS)}")

    def html(self) -> Markup:
        badge = tag("span", self.word, cls=f"verdict v-{self.word.replace(' ', '-')}")
        return tag("p", join([badge, " ", self.why]), cls="verdict-line")


def block(
    title: str,
    shows: str,
    study: Any,
    ours: Any,
    verdict: Verdict,
    body: Iterable[Any] = (),
    *,
    anchor: str | None = None,
) -> Markup:
    """One reproduced figure or table: caption, the study beside ours, the verdict, then the content."""
    claim = tag(
        "div",
        join(
            [
                tag("div", join([tag("h4", "The study"), tag("p", study)]), cls="claim-col"),
                tag("div", join([tag("h4", "This run"), tag("p", ours)]), cls="claim-col"),
            ]
        ),
        cls="claim",
    )
    parts = [tag("h3", title), tag("p", shows, cls="shows"), claim, verdict.html(), *body]
    return tag("section", join(parts), cls="item", id=anchor)


# --- reading the run folder ---------------------------------------------------------------------------------
class SectionError(Exception):
    """A file is present but lacks what a section needs; the message names the file and the key."""


@dataclass
class _Run:
    root: Path
    meta: dict[str, Any] | None = None
    problems: dict[str, str] = field(default_factory=dict)  # file or stage -> why
    stage_of: dict[str, str] = field(default_factory=dict)

    # -- run.json and statuses --
    def stage(self, number: str) -> dict[str, Any]:
        stages = self.meta.get("stages") if isinstance(self.meta, dict) else None
        entry = stages.get(number) if isinstance(stages, dict) else None
        return entry if isinstance(entry, dict) else {}

    def status(self, number: str) -> str:
        if self.meta is None:
            return "unknown"
        return str(self.stage(number).get("status", "unknown"))

    def message(self, number: str, first_line: bool = True) -> str:
        """The stage's message in run.json (its first line, at most 300 characters, unless asked for all)."""
        text = str(self.stage(number).get("message") or "").strip()
        if first_line and text:
            text = text.splitlines()[0]
            text = text if len(text) <= 300 else text[:297] + "..."
        return text

    def why_absent(self, number: str, rel: str = "") -> str:
        """Why a file ``rel`` of stage ``number`` is absent, from run.json."""
        status = self.status(number)
        message = self.message(number)
        suffix = f": {message}" if message else ""
        if self.meta is None:
            return "run.json is missing or unreadable, so why is unknown"
        details = self.stage(number).get("details")
        sweep = details.get("sweep") if isinstance(details, dict) else None
        if rel.startswith(f"{SWEEP}/") and isinstance(sweep, dict) and sweep.get("skipped"):
            return f"the stage 1 sweep was skipped: {sweep['skipped']}"
        if status == "done":
            return f"stage {number} finished but did not write it"
        if status == "running":
            return f"stage {number} was still running when run.json was last written (the run was killed?)"
        if status == "failed":
            return f"stage {number} failed{suffix}"
        if status == "interrupted":
            return f"stage {number} was interrupted before writing it{suffix}"
        if status == "not run":
            return f"stage {number} was not run{suffix}"
        return f"run.json gives no status for stage {number}"

    @property
    def quick(self) -> bool | None:
        value = self.meta.get("quick") if isinstance(self.meta, dict) else None
        return value if isinstance(value, bool) else None

    # -- files --
    def exists(self, rel: str) -> bool:
        return (self.root / rel).exists()

    def missing(self, rel: str, why: str) -> None:
        self.problems.setdefault(rel, why)

    def absent(self, rel: str, stage: str) -> None:
        self.missing(rel, self.why_absent(stage, rel))

    def read_text(self, rel: str, stage: str) -> str | None:
        path = self.root / rel
        if not path.is_file():
            self.absent(rel, stage)
            return None
        try:
            return path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            self.missing(rel, f"cannot be read ({exc})")
            return None

    def json(self, rel: str, stage: str) -> Any:
        text = self.read_text(rel, stage)
        if text is None:
            return None
        try:
            return json.loads(text)
        except json.JSONDecodeError as exc:
            self.missing(rel, f"not valid JSON ({exc})")
            return None

    def json_dict(self, rel: str, stage: str) -> dict[str, Any] | None:
        data = self.json(rel, stage)
        if data is not None and not isinstance(data, dict):
            self.missing(rel, f"expected a JSON object, found {type(data).__name__}")
            return None
        return data

    def yaml(self, rel: str, stage: str) -> Any:
        text = self.read_text(rel, stage)
        if text is None:
            return None
        try:
            return yaml.safe_load(text)
        except yaml.YAMLError as exc:
            self.missing(rel, f"not valid YAML ({' '.join(str(exc).split())})")
            return None

    def csv_rows(self, rel: str, stage: str) -> list[list[str]] | None:
        """Rows of a CSV file (``#`` comment lines dropped)."""
        text = self.read_text(rel, stage)
        if text is None:
            return None
        lines = [line for line in text.splitlines() if line.strip() and not line.startswith("#")]
        rows = list(csv.reader(lines))
        if not rows:
            self.missing(rel, "empty CSV file")
            return None
        return rows

    def image(self, rel: str, stage: str, alt: str) -> Markup:
        """``<img>`` by relative path when the file is there, else a note (and the file goes in the box)."""
        if (self.root / rel).is_file():
            return tag(
                "a",
                Markup(f'<img src="{html.escape(quote(rel), quote=True)}" alt="{esc(alt)}" loading="lazy">'),
                href=quote(rel),
            )
        self.absent(rel, stage)
        return tag("p", f"{rel} is not in this run folder: {self.problems[rel]}.", cls="absent")


# --- truth ----------------------------------------------------------------------------------------------------
def _normal_limbs(limbs: Any) -> list[list[int]] | None:
    try:
        out = [sorted(int(m) for m in limb) for limb in limbs]
    except (TypeError, ValueError):
        return None
    return sorted(out) if out else None


def _truth(run: _Run, summary: dict[str, Any] | None) -> tuple[list[list[int]] | None, str]:
    """The wiring to score against, and where it came from."""
    details = run.stage("1").get("details")
    if isinstance(details, dict):
        for key in ("truth_limbs", "truth", "wiring"):
            limbs = _normal_limbs(details.get(key)) if key in details else None
            if limbs:
                return limbs, f"run.json stage 1 details.{key}"
    datasets = summary.get("datasets") if isinstance(summary, dict) else None
    if isinstance(datasets, dict):
        for name, entry in datasets.items():
            limbs = _normal_limbs(entry.get("truth_limbs")) if isinstance(entry, dict) else None
            if limbs:
                return limbs, f"the simulated wiring of the sweep's {name!r} data set ({SWEEP}/summary.json)"
    robot = run.meta.get("robot") if isinstance(run.meta, dict) else None
    try:
        from bhr_driver.robot_model import RobotDescription

        description = RobotDescription.load()
        if robot == "sim":
            from bhr_driver.sim.chain import load_sim_config
            from bhr_ws.sim_world import truth_limbs_from_sim

            limbs, _ = truth_limbs_from_sim(load_sim_config(), description)
            return _normal_limbs(limbs), "the packaged simulated world (config/sim_robot.yaml)"
        limbs = [[description.joint(j).servo_id for j in arm.joints] for arm in description.arms.values()]
        return _normal_limbs(limbs), "the robot description's arms (config/robot.yaml)"
    except Exception as exc:  # the page must build; the reason is shown
        return None, f"no wiring to compare with ({type(exc).__name__}: {exc})"


def _same_arm(truth: list[list[int]] | None) -> Callable[[int, int], bool | None]:
    arm = {m: i for i, limb in enumerate(truth or []) for m in limb}
    return lambda a, b: (arm[a] == arm[b]) if a in arm and b in arm else None


# --- header ------------------------------------------------------------------------------------------------
def _header(run: _Run) -> Markup:
    meta = run.meta if isinstance(run.meta, dict) else {}
    seed = meta.get("seed")
    quick = run.quick
    robot = meta.get("robot", "?")
    facts = [
        ("run folder", str(run.root)),
        ("started", str(meta.get("started", "?"))),
        ("seed", str(seed if seed is not None else "?")),
        ("mode", "quick" if quick else "full" if quick is False else "?"),
        ("robot", str(robot)),
        ("wall time", _seconds(meta.get("wall_s"))),
        ("command", str(meta.get("command", "?"))),
    ]
    plan = meta.get("plan")
    if isinstance(plan, dict) and plan:
        facts.append(("plan", ", ".join(f"{k} {_short(v, 80)}" for k, v in plan.items())))
    rows = []
    for number, name in STAGE_NAMES.items():
        entry = run.stage(number)
        status = run.status(number)
        rows.append(
            [
                name,
                (status, f"status s-{status.replace(' ', '-')}"),
                _seconds(entry.get("wall_s")),
                run.message(number),
            ]
        )
    reproduce = ["bhr demo"]
    if seed is not None:
        reproduce.append(f"--seed {seed}")
    if quick:
        reproduce.append("--quick")
    if robot not in ("sim", "?", None):
        reproduce.append(f"--robot {robot} --port PORT --camera N")
    return join(
        [
            tag("h1", "BHR run report"),
            tag(
                "p",
                "A Bioloid humanoid that learns like an infant: the study's three stages, reproduced on "
                + ("the simulated robot." if robot == "sim" else f"the {robot} robot."),
                cls="lede",
            ),
            tag("dl", join(join([tag("dt", k), tag("dd", v)]) for k, v in facts), cls="facts"),
            table(["stage", "status", "wall time", "message"], rows, cls="stages"),
            tag(
                "p",
                join(
                    [
                        "Reproduce: ",
                        tag("code", " ".join(reproduce)),
                        " (same seed, same results). Re-render this page: ",
                        tag("code", f"python -m bhr_ws.report {run.root}"),
                        ".",
                    ]
                ),
            ),
        ]
    )


def _missing_box(run: _Run) -> Markup:
    items = []
    for number, name in STAGE_NAMES.items():
        status = run.status(number)
        if status != "done" and run.meta is not None:
            message = run.message(number)
            items.append(tag("li", join([tag("b", f"{name}: {status}"), f" ({message})" if message else ""])))
    unfinished = len(items)
    counts = [f"{unfinished} stage(s) not finished"] if unfinished else []
    counts += [f"{len(run.problems)} file(s) absent or unreadable"] if run.problems else []
    # One line per reason: an interrupted stage leaves many files missing for the same reason.
    by_reason: dict[str, list[str]] = {}
    for what, why in run.problems.items():
        by_reason.setdefault(why, []).append(what)
    for why, files in by_reason.items():
        items.append(tag("li", join([join((tag("code", f) for f in files), ", "), f": {why}"])))
    if not items:
        return tag("div", "Nothing is missing: every stage finished and every expected file is here.", cls="ok-box")
    return tag(
        "div",
        join(
            [
                tag("h2", "Missing: " + ", ".join(counts)),
                tag("ul", join(items)),
            ]
        ),
        cls="missing-box",
        id="missing",
    )


def _check_expected(run: _Run, datasets: Sequence[str]) -> None:
    for stage, files in EXPECTED.items():
        for pattern in files:
            full_only = pattern.endswith(" (full)")
            rel = pattern.removesuffix(" (full)")
            if full_only and run.quick is not False:
                continue
            for ds in datasets if "{ds}" in rel else [None]:
                path = rel.format(ds=ds) if ds else rel
                if not run.exists(path):
                    run.absent(path, stage)


def _datasets(run: _Run, summary: dict[str, Any] | None) -> list[str]:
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


# --- stage 1 ----------------------------------------------------------------------------------------------
def _stage1(run: _Run) -> Markup:
    summary = run.json_dict(f"{SWEEP}/summary.json", "1")
    datasets = _datasets(run, summary)
    _check_expected(run, datasets)
    truth, truth_source = _truth(run, summary)
    entries = summary.get("datasets", {}) if isinstance(summary, dict) else {}
    if not isinstance(entries, dict):
        run.missing(f"{SWEEP}/summary.json", "its 'datasets' is not a mapping")
        entries = {}
    parts: list[Any] = []
    for builder in (_body_schema, _figure14, _figure29, _figure32, _table1, _table2, _figure34):
        parts.append(_guard(run, builder, run, entries, datasets, truth, truth_source))
    return join(parts)


#: The file(s) each section builder reads, to name in the box when their content is not what it expects.
SECTION_SOURCES = {
    "stage1": f"{SWEEP}/summary.json",
    "body_schema": "body_schema.yaml",
    "figure14": "babbling_data.csv",
    "figure29": f"{SWEEP}/summary.json",
    "figure32": f"{SWEEP}/summary.json",
    "table1": f"{SWEEP}/table1_som_*.csv",
    "table2": f"{SWEEP}/table2_lvqs_*.csv",
    "figure34": f"{SWEEP}/figure34.csv / summary.json",
    "limits": "limits.yaml",
    "ponnet": "stage2_summary.json",
    "reprojection": "stage2_check.json",
    "figure31": "stage2_summary.json / ponnet_validation.csv",
    "limit_points": "limit_points.yaml",
    "table3": "dtw.json",
    "figure35_37": "dtw.json",
}


def _guard(run: _Run, builder: Callable[..., Markup], *args: Any) -> Markup:
    """Run one section builder; a file with unexpected content becomes a note here and a line in the box."""
    name = builder.__name__.strip("_")
    try:
        return builder(*args)
    except SectionError as exc:
        what, _, why = str(exc).partition(": ")
        run.missing(what, why or str(exc))
        return tag("p", f"{name}: {exc}", cls="absent")
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, ArithmeticError) as exc:
        source = SECTION_SOURCES.get(name, f"the {name} section's input")
        why = f"unexpected content, the {name} section is left out ({type(exc).__name__}: {exc})"
        run.missing(source, why)
        return tag(
            "p", f"The {name} section could not be built from {source}: {type(exc).__name__}: {exc}", cls="absent"
        )


def _body_schema(run: _Run, entries, datasets, truth, truth_source) -> Markup:
    rel = "body_schema.yaml"
    data = run.yaml(rel, "1")
    if data is None:
        return block(
            "Body schema (body_schema.yaml)",
            "Which motors form which limb, learned from the robot's own babbling.",
            f"Two arms: M1 = {limbs_text(STUDY_LIMBS[:1])} (right), M2 = {limbs_text(STUDY_LIMBS[1:])} (left).",
            "No body schema in this run.",
            Verdict("not available", f"{rel}: {run.problems.get(rel, 'absent')}"),
        )
    if not isinstance(data, dict) or not isinstance(data.get("body_schema"), dict):
        raise SectionError(f"{rel}: expected a mapping with key 'body_schema'")
    schema = data["body_schema"]
    limbs = _normal_limbs([li.get("motors", []) for li in schema.get("limbs", []) if isinstance(li, dict)])
    evidence = data.get("evidence") if isinstance(data.get("evidence"), dict) else {}
    readout = schema.get("readout", "?")
    why = (evidence.get("readout") or {}).get("why", "") if isinstance(evidence.get("readout"), dict) else ""
    warnings = evidence.get("warnings") or []
    if limbs is None:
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
                    num(_as_float(entry.get("consensus_share")), 2),
                    num(_as_float(entry.get("agreement_with_schedule")), 2),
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
                f"{clustering.get('k_silhouette', '?')} ({num(_as_float(clustering.get('silhouette_score')), 3)}), "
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


def _figure14(run: _Run, entries, datasets, truth, truth_source) -> Markup:
    img = run.image(f"{SWEEP}/figure14.png", "1", "Figure 14: fixation path")
    rel = "babbling_data.csv"
    rows = run.csv_rows(rel, "1")
    if rows is None:
        ours = "The fixation path is drawn from the sweep's babbling sessions; babbling_data.csv is not here."
        verdict = Verdict(
            "partly" if run.exists(f"{SWEEP}/figure14.png") else "not available",
            "the study shows the path as a picture with no number; without the robot's data matrix there is "
            "nothing to measure",
        )
    else:
        header, values = rows[0], rows[1:]
        try:
            points = [(float(r[-2]), float(r[-1])) for r in values]
        except (ValueError, IndexError) as exc:
            raise SectionError(f"{rel}: the last two columns must be the fixation x, y ({exc})") from None
        if not points:
            raise SectionError(f"{rel}: no rows")
        xs, ys = [p[0] for p in points], [p[1] for p in points]
        width, height = max(xs) - min(xs), max(ys) - min(ys)
        trials = len({r[0] for r in values}) if header and header[0] == "trial" else "?"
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


def _figure29(run: _Run, entries, datasets, truth, truth_source) -> Markup:
    img = run.image(f"{SWEEP}/figure29.png", "1", "Figure 29: silhouette vs k")
    rows, verdicts = [], []
    for name in datasets:
        if name not in entries:
            continue
        c = _clustering(entries, name)
        curve = {int(k): _as_float(v) for k, v in (c.get("silhouette_curve") or {}).items()}
        k = c.get("k_silhouette")
        score = _as_float(c.get("silhouette_score"))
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
    verdict = _first_verdict(verdicts, "no clustering numbers in summary.json")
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


def _first_verdict(verdicts: list[tuple[str, str]], none: str) -> Verdict:
    """The verdict of the first data set (the study's design when swept), the others named in the reason."""
    if not verdicts:
        return Verdict("not available", none)
    word, why = verdicts[0]
    others = "; ".join(f"{w} on {y}" for w, y in verdicts[1:])
    return Verdict(word, why + (f" (also {others})" if others else ""))


def _figure32(run: _Run, entries, datasets, truth, truth_source) -> Markup:
    img = run.image(f"{SWEEP}/figure32.png", "1", "Figure 32: singular values")
    rows, verdicts = [], []
    for name in datasets:
        if name not in entries:
            continue
        c = _clustering(entries, name)
        k_sv, k_sil = c.get("k_singular_values"), c.get("k_silhouette")
        values = [_as_float(v) for v in c.get("singular_values") or []]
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
        _first_verdict(verdicts, "no singular values in summary.json"),
        [img, table(["data set", "k from the singular values", "k from the silhouette", "first values"], rows)],
        anchor="figure-32",
    )


def _read_matrix(run: _Run, rel: str) -> tuple[list[int], list[list[float]]] | None:
    rows = run.csv_rows(rel, "1")
    if rows is None:
        return None
    try:
        ids = [int(h.lstrip("M")) for h in rows[0][1:]]
        matrix = [[float(v) for v in r[1:]] for r in rows[1:]]
    except ValueError as exc:
        raise SectionError(f"{rel}: expected motor labels M<id> and numbers ({exc})") from None
    if len(matrix) != len(ids) or any(len(r) != len(ids) for r in matrix):
        raise SectionError(f"{rel}: expected a square matrix, got {len(matrix)} rows of {len(ids)} motors")
    return ids, matrix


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
    run: _Run,
    kind: str,
    datasets: Sequence[str],
    entries: Mapping[str, Any],
    truth,
) -> tuple[list[Any], list[tuple[str, float]]]:
    body: list[Any] = []
    scores: list[tuple[str, float]] = []
    for name in datasets:
        rel = f"{SWEEP}/{kind}_{name}.csv"
        read = _read_matrix(run, rel)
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


def _table1(run: _Run, entries, datasets, truth, truth_source) -> Markup:
    img = run.image(f"{SWEEP}/figure28.png", "1", "Figure 28: SOM component planes")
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
        _first_verdict(verdicts, "no SOM correlation matrix"),
        [img, *body],
        anchor="table-1",
    )


def _table2(run: _Run, entries, datasets, truth, truth_source) -> Markup:
    img = run.image(f"{SWEEP}/figure33.png", "1", "Figure 33: LVQS prototypes")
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
        _first_verdict(verdicts, "no LVQS correlation matrix"),
        [img, *body],
        anchor="table-2",
    )


def _figure34_rows(run: _Run, entries: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Figure 34's numbers: figure34.csv, else summary.json."""
    rel = f"{SWEEP}/figure34.csv"
    rows = run.csv_rows(rel, "1") if run.exists(rel) else None
    out: list[dict[str, Any]] = []
    if rows is not None:
        header = rows[0]
        for r in rows[1:]:
            rec = dict(zip(header, r, strict=False))
            try:
                out.append(
                    {
                        "dataset": rec["dataset"],
                        "method": rec["method"],
                        "grid": rec["grid"],
                        "mean": float(rec["mean_score"]),
                        "std": float(rec["std"]),
                        "restarts": rec.get("restarts", "?"),
                        "abs": _as_float(rec.get("abs_corr_mean")),
                        "effects": _as_float(rec.get("network_effects_mean")),
                        "diverged": rec.get("diverged", "?"),
                    }
                )
            except (KeyError, ValueError) as exc:
                raise SectionError(f"{rel}: unexpected row {r} ({type(exc).__name__}: {exc})") from None
        return out
    for name, entry in entries.items():
        for method, grids in (entry.get("figure34") or {}).items():
            for grid, s in grids.items():
                out.append(
                    {
                        "dataset": name,
                        "method": method,
                        "grid": grid,
                        "mean": float(s["mean"]),
                        "std": float(s["std"]),
                        "restarts": len(s.get("scores", [])),
                        "abs": _as_float(
                            (entry.get("abs_correlation") or {}).get(method, {}).get(grid, {}).get("mean")
                        ),
                        "effects": _as_float(
                            (entry.get("network_effects") or {}).get(method, {}).get(grid, {}).get("mean")
                        ),
                        "diverged": s.get("diverged", "?"),
                    }
                )
    return out


def _figure34(run: _Run, entries, datasets, truth, truth_source) -> Markup:
    img = run.image(f"{SWEEP}/figure34.png", "1", "Figure 34: study score per method and grid")
    records = _figure34_rows(run, entries)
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
        for label, key in (("|corr| readout", "abs"), ("network effects", "effects")):
            for m in methods:
                vals = [by[(m, g)][key] if (m, g) in by else None for g in grids]
                if any(v is not None for v in vals):
                    rows.append([f"{m}, {label}", *(num(v, 2) for v in vals)])
        restarts = {str(r["restarts"]) for r in recs}
        schema = (entries.get(name) or {}).get("body_schema") if isinstance(entries, dict) else None
        schema_text = ""
        if isinstance(schema, dict):
            schema_text = (
                f"The body schema learned from this data set (the {schema.get('readout', '?')} readout, the one the "
                f"evidence supports): {limbs_text(schema.get('limbs', []))}, score against the wiring "
                f"{num(_as_float(schema.get('score')), 2)}."
            )
        body.append(
            tag(
                "h4",
                f"{name} babbling: mean study score over {'/'.join(sorted(restarts))} restarts (chance {CHANCE:.2f})",
            )
        )
        body.append(table(["method", *grids], rows, cls="fig34"))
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
        _first_verdict(verdicts, "no Figure 34 numbers"),
        body,
        anchor="figure-34",
    )


# --- stage 2 ----------------------------------------------------------------------------------------------
def _stage2(run: _Run) -> Markup:
    _check_expected(run, [])
    summary = run.json_dict("stage2_summary.json", "2")
    parts = [
        _guard(run, _limits, run),
        _guard(run, _ponnet, run, summary),
        _guard(run, _reprojection, run),
        _guard(run, _figure31, run, summary),
        _guard(run, _limit_points, run),
    ]
    return join(parts)


def _sim_stops(run: _Run) -> tuple[dict[str, tuple[float, float]], str]:
    """The simulated world's stops per robot joint (deg, driver angles), for a sim run; unmirrored servos only."""
    if not isinstance(run.meta, dict) or run.meta.get("robot") != "sim":
        return {}, ""
    try:
        from bhr_driver.robot_model import RobotDescription
        from bhr_driver.sim.chain import load_sim_config

        details = run.stage("2").get("details")
        path = details.get("sim_config") if isinstance(details, dict) else None
        config = load_sim_config(path)
        robot = RobotDescription.load()
    except Exception as exc:  # the page must build; the reason is shown
        return {}, f"no simulated stops to compare with ({type(exc).__name__}: {exc})"
    by_id = {s.id: s for s in config.servos}
    out = {}
    for j in robot.joints:
        servo = by_id.get(j.servo_id)
        if servo is not None and not servo.mirrored and getattr(j, "direction", 1) == 1:
            out[j.name] = (float(servo.stops_deg[0]), float(servo.stops_deg[1]))
    return out, f"the simulated world ({path or 'config/sim_robot.yaml'})"


def _limits(run: _Run) -> Markup:
    rel = "limits.yaml"
    data = run.yaml(rel, "2")
    shows = (
        "Per joint: the software limits the driver never passes, the limits learned from the servo load at "
        "the mechanical stops (source 'stop') and, on the simulated robot, where its stops really are."
    )
    study = "A joint that hits a mechanical stop shows high load; those angles are recorded as its limits."
    if data is None:
        return block(
            "Learned joint limits (limits.yaml)",
            shows,
            study,
            "No limits in this run.",
            Verdict("not available", f"{rel}: {run.problems.get(rel, 'absent')}"),
        )
    joints = (data.get("limits") or {}).get("joints") if isinstance(data, dict) else None
    if not isinstance(joints, dict) or not joints:
        raise SectionError(f"{rel}: expected a mapping limits.joints")
    stops, stops_source = _sim_stops(run)
    rows = []
    found = expected = hit = false_stops = 0
    for name, j in joints.items():
        soft = j.get("software_rad") or [None, None]
        soft_deg = [math.degrees(v) if _as_float(v) is not None else None for v in soft]
        cells: list[Any] = [name, f"{num(soft_deg[0], 1)} .. {num(soft_deg[1], 1)}"]
        truth = stops.get(name)
        for k, side in enumerate(("min", "max")):
            learned = _as_float(j.get(f"{side}_deg"))
            source = j.get(f"{side}_source", "?")
            ev = j.get(f"{side}_evidence") if isinstance(j.get(f"{side}_evidence"), dict) else None
            text = (
                f"{num(learned, 1)} ({source}" + (f", load {num(_as_float(ev.get('effort')), 2)}" if ev else "") + ")"
            )
            cls = "good" if source == "stop" else None
            found += source == "stop"
            if truth is not None and soft_deg[k] is not None:
                inside = truth[k] > soft_deg[k] if side == "min" else truth[k] < soft_deg[k]
                if inside:
                    expected += 1
                    if source == "stop" and learned is not None and abs(learned - truth[k]) <= 3.0:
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


def _ponnet(run: _Run, summary: dict[str, Any] | None) -> Markup:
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
    config = summary["config"]
    val = summary["validation"]
    samples = summary.get("samples", {})
    training = summary.get("training", {})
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
        table(list(forward), [[num(_as_float(v), 1) for v in forward.values()]]),
        tag("h4", "Inverse RMSE on the validation rows"),
        table(
            ["joint", *inverse],
            [
                ["rad", *(num(_as_float(v), 3) for v in inverse.values())],
                ["deg", *(num(math.degrees(v) if _as_float(v) is not None else None, 1) for v in inverse.values())],
            ],
        ),
        tag(
            "p",
            "Cycle error (features -> inverse -> forward, 6 features): "
            + ", ".join(f"{k} {num(_as_float(cycle.get(k)), 1)} px" for k in ("median", "p95", "max"))
            + ".",
        ),
    ]
    dropped = samples.get("dropped")
    if dropped:
        total = sum(v for v in dropped.values() if isinstance(v, int))
        listing = table(["reason", "frames"], [[k, str(v)] for k, v in dropped.items()], cls="kv")
        body.append(tag("details", join([tag("summary", f"Frames dropped before training: {total}"), listing])))
    return block("PONNET validation (stage2_summary.json)", shows, study, ours, verdict, body, anchor="ponnet")


def _reprojection(run: _Run) -> Markup:
    rel = "stage2_check.json"
    data = run.json_dict(rel, "2")
    shows = (
        "The inverse through the world: held-out marker targets (both markers wholly in the image) -> PONNET "
        "inverse -> joint commands to the robot -> where the camera saw the hands; the pixel distance per hand "
        "(sizes not included)."
    )
    study = "The study reports no such number; this is our check that stage 3 can rely on the inverse."
    if data is None:
        return block(
            "Re-projection error through the world (stage2_check.json)",
            shows,
            study,
            "No check in this run.",
            Verdict("not available", f"{rel}: {run.problems.get(rel, 'absent')}"),
        )
    stats = data.get("reprojection_px")
    if not isinstance(stats, dict):
        raise SectionError(f"{rel}: expected a mapping reprojection_px")
    bound = data.get("bound")
    limits: dict[str, float] = {}
    if isinstance(bound, dict):
        limits = {k: v for k, v in ((k, _as_float(v)) for k, v in bound.items()) if v is not None}
    elif _as_float(bound) is not None:
        limits = {"median": float(bound)}
    checks = []
    for key, limit in limits.items():
        value = _as_float(stats.get(key.removesuffix("_px")))
        checks.append((key, value, limit, value is not None and value < limit))
    ours = (
        f"median {num(_as_float(stats.get('median')), 1)} px, 95th percentile {num(_as_float(stats.get('p95')), 1)} "
        f"px, max {num(_as_float(stats.get('max')), 1)} px over {stats.get('n', '?')} hand positions "
        f"({stats.get('missing', '?')} not seen)."
    )
    pool = data.get("target_pool")
    if isinstance(pool, dict):
        size = pool.get("image_size")
        image = f"{size[0]} x {size[1]}" if isinstance(size, list) and len(size) == 2 else "?"
        ours += (
            f" {data.get('targets', '?')} targets drawn from the {pool.get('whole_in_view', '?')} of "
            f"{pool.get('held_out', '?')} held-out rows whose markers lie wholly in the {image} image."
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
    groups = {"reprojection_px": stats}
    groups.update(
        {
            k: v
            for k, v in data.items()
            if k not in ("reprojection_px", "bound") and isinstance(v, dict) and "median" in v
        }
    )
    names = list(dict.fromkeys(key for g in groups.values() for key in g))

    def cell(value: Any) -> str:
        return str(value) if isinstance(value, int) and not isinstance(value, bool) else num(_as_float(value), 1)

    rows = [[k, *(cell(g.get(k)) for g in groups.values()), num(limits.get(k), 1)] for k in names]
    heads = [f"{k.removesuffix('_px').replace('_', ' ')} (px)" for k in groups]
    body: list[Any] = [table(["statistic", *heads, "bound on the re-projection (px)"], rows)]
    if "within_bound" in data:
        body.append(tag("p", f"stage2_check.json's own within_bound flag: {json.dumps(data['within_bound'])}."))
    return block(
        "Re-projection error through the world (stage2_check.json)",
        shows,
        study,
        ours,
        verdict,
        body,
        anchor="reprojection",
    )


def _feature_spread(run: _Run, features: Sequence[str]) -> dict[str, float]:
    rows = run.csv_rows("ponnet_validation.csv", "2")
    if not rows:
        return {}
    header = rows[0]
    out = {}
    for f in features:
        if f in header:
            k = header.index(f)
            values = [v for v in (_as_float(r[k]) for r in rows[1:] if k < len(r)) if v is not None]
            if len(values) > 1:
                mean = sum(values) / len(values)
                out[f] = math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))
    return out


def _figure31(run: _Run, summary: dict[str, Any] | None) -> Markup:
    images = [
        run.image("ponnet_learning_curves.png", "2", "PONNET learning curves"),
        run.image("ponnet_workspace.png", "2", "PONNET workspace"),
        run.image("ponnet_forward_predictions.png", "2", "PONNET forward predictions"),
    ]
    forward = (summary or {}).get("validation", {}).get("forward_rmse_px", {}) if isinstance(summary, dict) else {}
    spread = _feature_spread(run, list(forward))
    ratios = {f: _as_float(forward[f]) / s for f, s in spread.items() if s > 0 and _as_float(forward[f]) is not None}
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


def _limit_points(run: _Run) -> Markup:
    rel = "limit_points.yaml"
    data = run.yaml(rel, "2")
    shows = (
        "Each hand's leftmost, rightmost, top and bottom image point over the explored workspace: stage 3 maps "
        "the human's 8 limit points onto these."
    )
    study = "The robot's 8 limit points (extremes of the hands) are the targets of the 2-D affine retargeting."
    if data is None:
        return block(
            "The robot's 8 limit points (limit_points.yaml)",
            shows,
            study,
            "No limit points.",
            Verdict("not available", f"{rel}: {run.problems.get(rel, 'absent')}"),
        )
    points = (data.get("limit_points") or {}).get("points") if isinstance(data, dict) else None
    if not isinstance(points, dict):
        raise SectionError(f"{rel}: expected a mapping limit_points.points")
    rows = [
        [n, num(_as_float(p.get("x")), 1), num(_as_float(p.get("y")), 1), num(_as_float(p.get("s")), 1)]
        for n, p in points.items()
        if isinstance(p, dict)
    ]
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


# --- stage 3 ----------------------------------------------------------------------------------------------
def _pick(data: Mapping[str, Any], *keys: str, kind: type | tuple[type, ...] = object) -> Any:
    """The first of ``keys`` whose value is of ``kind`` (dtw.json's ``rows`` is a word, not a label list)."""
    for key in keys:
        if isinstance(data.get(key), kind):
            return data[key]
    return None


@dataclass
class _Dtw:
    """Table 3 as read: robot labels (rows), human labels (columns), the matrix, all of dtw.json, the file."""

    rows: list[str]
    cols: list[str]
    matrix: list[list[float]]
    data: dict[str, Any]
    source: str


def _as_matrix(raw: Any, rows: Any, cols: Any, where: str) -> tuple[list[str], list[str], list[list[float]]]:
    try:
        values = [[float(v) for v in r] for r in raw]
        rows, cols = [str(x) for x in rows], [str(x) for x in cols]
    except (TypeError, ValueError) as exc:
        raise SectionError(
            f"{where}: expected label lists and a numeric matrix ({type(exc).__name__}: {exc})"
        ) from None
    if len(values) != len(rows) or any(len(r) != len(cols) for r in values):
        raise SectionError(
            f"{where}: {len(rows)} row and {len(cols)} column labels, but rows of {[len(r) for r in values]} values"
        )
    return rows, cols, values


def _dtw_matrix(run: _Run) -> _Dtw | None:
    """Table 3 from dtw.json (keys read defensively), else from dtw.csv; None when neither is there."""
    data = run.json_dict("dtw.json", "3")
    if data is not None:
        labels = _pick(data, "labels", kind=list)
        rows = _pick(data, "robot_labels", "row_labels", "rows", kind=list) or labels
        cols = _pick(data, "human_labels", "column_labels", "columns", kind=list) or rows
        raw = _pick(data, "matrix", "dtw", "distances", kind=list)
        return _Dtw(*_as_matrix(raw, rows, cols, "dtw.json"), data, "dtw.json")
    csv_rows = run.csv_rows("dtw.csv", "3")
    if csv_rows is None:
        return None
    body = csv_rows[1:]
    return _Dtw(*_as_matrix([r[1:] for r in body], [r[0] for r in body], csv_rows[0][1:], "dtw.csv"), {}, "dtw.csv")


def figure_groups(labels: Sequence[str]) -> dict[int, list[str]]:
    """The motions each of Figures 35-37 shows, by number: the imitator's rule
    (:func:`bhr_imitation.imitation.figure_groups`), with labels instead of indices."""
    labels = list(labels)
    return {
        int(name.removeprefix("figure")): [labels[i] for i in indices]
        for name, indices in _imitation.figure_groups(labels).items()
    }


def _stage3(run: _Run) -> Markup:
    _check_expected(run, [])
    read = None
    parts: list[Any] = []
    try:
        read = _dtw_matrix(run)
    except SectionError as exc:
        what, _, why = str(exc).partition(": ")
        run.missing(what, why)
        parts.append(tag("p", str(exc), cls="absent"))
    parts.append(_guard(run, _table3, run, read))
    # Which figures to expect follows the imitated motions (the four standard ones when nothing says otherwise).
    groups = figure_groups(read.rows if read is not None else list(STUDY_TABLE3))
    for n in FIGURE_NUMBERS:
        if n in groups:
            parts.append(_guard(run, _figure35_37, run, read, n, groups[n]))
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


def _normalisation_text(normalisation: Any, scope: str) -> str:
    """How dtw.json's trajectories were normalised, in words (files without the key: per-axis z-scores)."""
    if normalisation == "common":
        return f"every axis centred and divided by one scale, all being image pixels ({scope} statistics)"
    if normalisation in (None, "zscore"):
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
        return ", ".join(f"{k} {_short(v, 40)}" for k, v in entry.items())
    return _short(entry, 80)


def _table3(run: _Run, read: _Dtw | None) -> Markup:
    shows = (
        "DTW (Euclidean local cost, divided by the warping path length K) between the robot's own observed hand "
        "trajectory (rows) and each human demonstration (columns); own demonstration shaded (green: the minimum of "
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
    rows, cols, m, data = read.rows, read.cols, read.matrix, read.data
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
    scope = data.get("scope")
    compared = data.get("columns") if isinstance(data.get("columns"), str) else "human demonstrations"
    body: list[Any] = [
        tag(
            "p",
            f"Rows: the robot's executed motions; columns: {compared}"
            + (f"; {_normalisation_text(data.get('normalisation'), scope)}." if isinstance(scope, str) else "."),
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
    flag = _pick(data, "every_diagonal_is_minimum", "diagonal_minimal", "diagonal_is_minimal", kind=bool)
    if flag is not None:
        body.append(tag("p", f"dtw.json's own check, every diagonal the minimum of its row and column: {flag}."))
    # The same matrix with the other normalisation, when dtw.json carries it.
    other = next((k for k in data if k.startswith("matrix_") and k != f"matrix_{scope}"), None)
    if other is not None:
        try:
            o_rows, o_cols, o_m = _as_matrix(data[other], rows, cols, f"dtw.json {other}")
            body += [
                tag("h4", f"The same with {other.removeprefix('matrix_')} normalisation ({other})"),
                _matrix_table(o_rows, o_cols, o_m),
            ]
        except SectionError as exc:
            body.append(tag("p", str(exc), cls="absent"))
    retarget = data.get("retargeting") if isinstance(data.get("retargeting"), dict) else {}
    residual = _as_float(retarget.get("residual_px", data.get("retargeting_residual_px")))
    per_motion_keys = [
        (k, title)
        for k, title in (
            ("samples", "samples"),
            ("clamped", "targets clamped"),
            ("joint_clamped", "joints clamped"),
            ("lost_markers", "markers lost"),
            ("lost", "markers lost"),
        )
        if isinstance(data.get(k), dict)
    ]
    if residual is not None:
        body.append(
            tag(
                "p",
                f"Retargeting (2-D affine fit of the human's 8 limit points onto the robot's): RMS "
                f"residual {residual:.1f} px.",
            )
        )
    if per_motion_keys:
        body += [
            tag("h4", "Per motion"),
            table(
                ["motion", *(t for _, t in per_motion_keys)],
                [[label, *(_per_label(data[k], label) for k, _ in per_motion_keys)] for label in rows],
                cls="kv",
            ),
        ]
    used = {
        "matrix",
        "dtw",
        "distances",
        "labels",
        "robot_labels",
        "human_labels",
        "row_labels",
        "column_labels",
        "rows",
        "columns",
        "scope",
        "every_diagonal_is_minimum",
        "diagonal_minimal",
        "diagonal_is_minimal",
        "retargeting_residual_px",
        "study_table3",
        "diagonal",
        "off_diagonal_range",
        "nearest",
        "diagonal_is_row_minimum",
        "diagonal_is_column_minimum",
        *(k for k, _ in per_motion_keys),
    }
    rest = [[k, _short(v)] for k, v in data.items() if k not in used and not k.startswith("matrix_")]
    if rest:
        body.append(
            tag(
                "details",
                join([tag("summary", "Everything else in dtw.json"), table(["key", "value"], rest, cls="kv")]),
            )
        )
    return block("Table 3: DTW of robot vs human motions", shows, study_text, ours, verdict, body, anchor="table-3")


def _short(value: Any, limit: int = 400) -> str:
    text = value if isinstance(value, str) else json.dumps(value, separators=(", ", ": "))
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _figure35_37(run: _Run, read: _Dtw | None, number: int, motions: list[str]) -> Markup:
    rel = f"figure{number}.png"
    img = run.image(rel, "3", f"Figure {number}")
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


# --- files appendix ---------------------------------------------------------------------------------------
def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def _files(run: _Run) -> Markup:
    """Every file of the run folder, one level into its subfolders (bags, sweep, node logs), with sizes."""
    rows = []
    try:
        for path in sorted(run.root.iterdir()):
            if path.name in (REPORT_NAME, REPORT_NAME + ".tmp"):
                continue
            entries = sorted(path.iterdir()) if path.is_dir() else [path]
            for entry in entries:
                name = entry.relative_to(run.root).as_posix() + ("/" if entry.is_dir() else "")
                rows.append([name, f"{_size(entry) / 1024:.1f} KiB"])
    except OSError as exc:  # a folder that vanishes or cannot be listed: say so, keep the page
        rows.append([f"(listing stopped: {exc})", ""])
    return tag("section", join([tag("h2", "Files in this run"), table(["file", "size"], rows, cls="kv")]), id="files")


def _details(run: _Run, number: str) -> Markup:
    details = run.stage(number).get("details")
    if not isinstance(details, dict) or not details:
        return Markup("")
    rows = [[k, _short(v)] for k, v in details.items()]
    return tag(
        "details", join([tag("summary", f"run.json: stage {number} details"), table(["key", "value"], rows, cls="kv")])
    )


STYLE = """
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;margin:0 auto;max-width:1100px;padding:0 1em 3em;
line-height:1.45;color:#1d1f21;background:#fff}
h1{margin:.6em 0 .1em}h2{border-bottom:2px solid #ccd;padding-bottom:.2em;margin-top:2em}h3{margin:.2em 0}
h4{margin:.8em 0 .3em}.lede{color:#555;margin-top:0}
img{max-width:100%;height:auto;border:1px solid #ddd;margin:.4em 0}
.scroll{overflow-x:auto;max-width:100%}table{border-collapse:collapse;margin:.4em 0;font-size:.9em}
th,td{border:1px solid #ccd;padding:.25em .5em;text-align:right;white-space:nowrap}
th:first-child,td:first-child{text-align:left}th{background:#f0f1f5}
.kv th{text-align:left}.matrix th{white-space:normal;overflow-wrap:anywhere;min-width:4em}
.kv td{white-space:normal;text-align:left;max-width:60em;word-break:break-word}
.stages td{white-space:normal;text-align:left}
dl.facts{display:grid;grid-template-columns:max-content 1fr;gap:.1em 1em;margin:.5em 0}
dl.facts dt{font-weight:600}dl.facts dd{margin:0;overflow-wrap:anywhere}
.item{border:1px solid #dde;border-radius:6px;padding:.8em 1em;margin:1em 0;background:#fcfcfe}
.shows{color:#444;margin:.3em 0}
.claim{display:flex;flex-wrap:wrap;gap:1em}.claim-col{flex:1 1 18em;background:#f3f4f8;border-radius:4px;padding:0 .8em}
.claim-col p{margin:.2em 0 .6em}.claim-col h4{margin:.5em 0 .1em;font-size:.85em;text-transform:uppercase;color:#666}
.verdict-line{margin:.6em 0}.verdict{display:inline-block;padding:.05em .6em;border-radius:1em;font-weight:700;
color:#fff}.v-matched{background:#2e7d32}.v-partly{background:#b26a00}.v-not-matched{background:#c62828}
.v-not-available{background:#757575}
.missing-box{border:2px solid #c62828;background:#fff4f4;border-radius:6px;padding:.2em 1em;margin:1em 0}
.missing-box h2{border:0;margin:.4em 0;color:#c62828}.missing-box li{margin:.2em 0;word-break:break-word}
.ok-box{border:2px solid #2e7d32;background:#f3fbf3;border-radius:6px;padding:.6em 1em;margin:1em 0}
.absent{color:#c62828;font-style:italic}pre.msg{white-space:pre-wrap;word-break:break-word;background:#fff4f4;
padding:.5em;border-radius:4px;font-size:.85em;max-height:20em;overflow:auto}.warn{color:#b26a00}.note{color:#555;font-size:.9em}
td.diag{background:#eee;color:#777}td.best-same,td.good{background:#c8e6c9;font-weight:600}
td.best-other,td.bad{background:#ffcdd2;font-weight:600}td.best{background:#fff3c4}td.chance{background:#fff3c4}
td.rowmin{font-weight:700;outline:2px solid #1565c0;outline-offset:-2px}td.own-min{background:#c8e6c9;font-weight:700}
td.own-not{background:#ffcdd2;font-weight:700}
.status{font-weight:700}.s-done{color:#2e7d32}.s-failed,.s-interrupted{color:#c62828}.s-not-run,.s-unknown{color:#757575}
code{background:#f0f1f5;padding:.05em .3em;border-radius:3px;overflow-wrap:anywhere}
nav a{margin-right:.8em}
@media (max-width:600px){body{padding:0 .5em}th,td{padding:.2em .3em}}
"""


# --- the page ---------------------------------------------------------------------------------------------
def _load_meta(run: _Run) -> None:
    rel = "run.json"
    path = run.root / rel
    if not path.is_file():
        run.missing(rel, "absent: the run did not record what ran (stage statuses unknown)")
        return
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        run.missing(rel, f"cannot be read as JSON ({exc}); stage statuses unknown")
        return
    if not isinstance(data, dict):
        run.missing(rel, f"expected a JSON object, found {type(data).__name__}; stage statuses unknown")
        return
    run.meta = data
    if not isinstance(data.get("stages"), dict):
        run.missing(f"{rel} stages", "run.json has no 'stages' mapping; stage statuses unknown")


def render_report(run_dir: str | Path) -> str:
    """The report page of a run folder as HTML text (see the module docstring for what it shows).

    Parameters
    ----------
    run_dir : path
        A ``bhr demo`` run folder (complete, partial or interrupted).

    Returns
    -------
    str
        The page.

    Raises
    ------
    FileNotFoundError
        If ``run_dir`` is not a folder.
    """
    root = Path(run_dir).resolve()
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: not a run folder (no such directory)")
    run = _Run(root)
    _load_meta(run)
    sections = []
    for number, builder in (("1", _stage1), ("2", _stage2), ("3", _stage3)):
        status = run.status(number)
        note = Markup("")
        if status != "done":
            full = run.message(number, first_line=False)
            note = join(
                [
                    tag(
                        "p",
                        f"run.json: this stage's status is '{status}'. What it left in the folder is shown below.",
                        cls="absent",
                    ),
                    tag("pre", full, cls="msg") if full else "",
                ]
            )
        body = _guard(run, builder, run)
        sections.append(
            tag(
                "section",
                join([tag("h2", STAGE_NAMES[number]), note, _details(run, number), body]),
                id=f"stage-{number}",
            )
        )
    nav = tag(
        "nav",
        join([*(tag("a", f"Stage {n}", href=f"#stage-{n}") for n in STAGE_NAMES), tag("a", "Files", href="#files")]),
    )
    header = _header(run)
    missing = _missing_box(run)  # after the sections: they add what they could not find or read
    generated = datetime.now().isoformat(timespec="seconds")
    page = join(
        [
            Markup('<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'),
            Markup('<meta name="viewport" content="width=device-width, initial-scale=1">'),
            tag("title", f"BHR run report: {root.name}"),
            tag("style", Markup(STYLE)),
            Markup("</head><body>"),
            header,
            missing,
            nav,
            *sections,
            _files(run),
            tag("p", f"Generated {generated} by bhr_ws.report from {root}.", cls="note"),
            Markup("</body></html>\n"),
        ]
    )
    return str(page)


def write_report(run_dir: Path) -> Path:
    """Write ``<run_dir>/report.html`` from whatever the run folder holds; returns its path.

    Usable after a partial or interrupted run: missing stages and files are named at the top of the page.

    Raises
    ------
    FileNotFoundError
        If ``run_dir`` is not a folder.
    """
    root = Path(run_dir)
    page = render_report(root)
    path = root / REPORT_NAME
    tmp = root / (REPORT_NAME + ".tmp")
    tmp.write_text(page, encoding="utf-8")
    tmp.replace(path)  # a reader never sees half a page
    return path


def main(argv: list[str] | None = None) -> int:
    """``python -m bhr_ws.report RUN_DIR``: (re)write a run folder's report; exit 1 if it is not a folder."""
    parser = argparse.ArgumentParser(prog="python -m bhr_ws.report", description="Write RUN_DIR/report.html.")
    parser.add_argument("run_dir", type=Path, help="a bhr demo run folder")
    args = parser.parse_args(argv)
    try:
        path = write_report(args.run_dir)
    except FileNotFoundError as exc:
        print(f"bhr report: {exc}", file=sys.stderr)
        return 1
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
