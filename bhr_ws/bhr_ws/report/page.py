"""The report page's HTML: escaping helpers, tables, one block per reproduced figure with its verdict, the header,
the box of what is missing, the files appendix and the page itself.

Everything from the run folder is HTML-escaped (:func:`esc`) unless it is :class:`Markup` built here; the page
needs no network (one inline style sheet, images by relative path, no scripts). See docs/design.md, "The demo".
"""

from __future__ import annotations

import html
import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

from bhr_ws.report.run_folder import REPORT_NAME, SECTION_SOURCES, RunFolder, SectionError, as_float
from bhr_ws.run_folders import RunRecord

VERDICTS = ("matched", "partly", "not matched", "not available")
STAGE_NAMES = {
    "1": "Stage 1: limb affordance through motor babbling",
    "2": "Stage 2: self-exploration, learned limits and PONNET",
    "3": "Stage 3: imitation from motion capture",
}


class Markup(str):
    """Text that is already HTML (never escaped again)."""


def esc(value: Any) -> Markup:
    """``value`` as HTML: escaped unless it is :class:`Markup` already."""
    return value if isinstance(value, Markup) else Markup(html.escape(str(value)))


def join(parts: Iterable[Any], sep: str = "") -> Markup:
    """The parts as HTML, each escaped unless it is :class:`Markup`, joined by ``sep``."""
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


def seconds(value: Any) -> str:
    """A duration for the page (``12.3 s``; ``-`` when not a number)."""
    seconds = as_float(value)
    return "-" if seconds is None else f"{seconds:.1f} s"


def limbs_text(limbs: Any) -> str:
    """Limbs as ``{1, 3, 5} and {2, 4, 6}``."""
    try:
        return " and ".join("{" + ", ".join(str(int(m)) for m in limb) + "}" for limb in limbs)
    except (TypeError, ValueError):
        return repr(limbs)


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


def first_verdict(verdicts: list[tuple[str, str]], none: str) -> Verdict:
    """The verdict of the first data set (the study's design when swept), the others named in the reason."""
    if not verdicts:
        return Verdict("not available", none)
    word, why = verdicts[0]
    others = "; ".join(f"{w} on {y}" for w, y in verdicts[1:])
    return Verdict(word, why + (f" (also {others})" if others else ""))


def short(value: Any, limit: int = 400) -> str:
    """``value`` as text (JSON unless a string), cut to ``limit`` characters."""
    text = value if isinstance(value, str) else json.dumps(value, separators=(", ", ": "))
    return text if len(text) <= limit else text[: limit - 3] + "..."


def image(run: RunFolder, rel: str, stage: str, alt: str) -> Markup:
    """``<img>`` by relative path when the file is there, else a note (and the file goes in the box)."""
    if (run.root / rel).is_file():
        return tag(
            "a",
            Markup(f'<img src="{html.escape(quote(rel), quote=True)}" alt="{esc(alt)}" loading="lazy">'),
            href=quote(rel),
        )
    run.absent(rel, stage)
    return tag("p", f"{rel} is not in this run folder: {run.problems[rel]}.", cls="absent")


def guard(run: RunFolder, builder: Callable[..., Markup], *args: Any, name: str | None = None) -> Markup:
    """Run one section builder (``name``: its own name without underscores); a file with unexpected content
    becomes a note here and a line in the box."""
    name = name or builder.__name__.strip("_")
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


def header(run: RunFolder) -> Markup:
    """The page's top: what the run was (run.json), each stage's status, how to reproduce and re-render it."""
    record = run.record if run.record is not None else RunRecord(stages=None, invocations=[])
    seed = record.seed
    quick = run.quick
    robot = "?" if record.robot is None else record.robot
    facts = [
        ("run folder", str(run.root)),
        ("started", str("?" if record.started is None else record.started)),
        ("seed", str(seed if seed is not None else "?")),
        ("mode", "quick" if quick else "full" if quick is False else "?"),
        ("robot", str(robot)),
        ("wall time", seconds(record.wall_s)),
        ("command", str("?" if record.command is None else record.command)),
    ]
    plan = record.plan
    if isinstance(plan, dict) and plan:
        facts.append(("plan", ", ".join(f"{k} {short(v, 80)}" for k, v in plan.items())))
    rows = []
    for number, name in STAGE_NAMES.items():
        status = run.status(number)
        rows.append(
            [
                name,
                (status, f"status s-{status.replace(' ', '-')}"),
                seconds(run.stage(number).wall_s),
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


def missing_box(run: RunFolder) -> Markup:
    """The box of every stage not finished and every file absent or unreadable (call it after the sections)."""
    items = []
    for number, name in STAGE_NAMES.items():
        status = run.status(number)
        if status != "done" and run.record is not None:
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


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def files(run: RunFolder) -> Markup:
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


def details(run: RunFolder, number: str) -> Markup:
    """run.json's details of stage ``number`` as a folded table (nothing when there are none)."""
    details = run.details(number)
    if not details:
        return Markup("")
    rows = [[k, short(v)] for k, v in details.items()]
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


def document(title: str, parts: Iterable[Any]) -> str:
    """The whole page: head (title, viewport, :data:`STYLE`) and ``parts`` as the body."""
    page = join(
        [
            Markup('<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'),
            Markup('<meta name="viewport" content="width=device-width, initial-scale=1">'),
            tag("title", title),
            tag("style", Markup(STYLE)),
            Markup("</head><body>"),
            *parts,
            Markup("</body></html>\n"),
        ]
    )
    return str(page)
