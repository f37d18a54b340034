"""The run report: one HTML page (``report.html``) beside the PNGs of a ``bhr demo`` run folder.

``bhr demo`` calls :func:`write_report` when the stages are over (finished, failed or interrupted);
``python -m bhr_ws.report RUN_DIR`` renders an old run again. Per stage the page shows every reproduced figure
and table of the study with a caption, the study's number or claim beside ours, and a verdict (``matched``,
``partly``, ``not matched`` or ``not available``) with its reason. Nothing is silently skipped: a box at the top
names every stage that did not finish and every expected file (:data:`EXPECTED`) that is absent or unreadable;
a section whose input is broken becomes a note.

:mod:`~bhr_ws.report.run_folder` reads the folder, :mod:`~bhr_ws.report.study` holds the study's numbers,
:mod:`~bhr_ws.report.stage1`, ``stage2`` and ``stage3`` build the sections (their docstrings say how each
verdict is reached), :mod:`~bhr_ws.report.page` the HTML. See docs/design.md, "The demo".
"""

from __future__ import annotations

import argparse
import sys
from datetime import datetime
from pathlib import Path

from bhr_ws.report import stage1, stage2, stage3
from bhr_ws.report.page import (
    STAGE_NAMES,
    VERDICTS,
    Markup,
    details,
    document,
    files,
    guard,
    header,
    join,
    missing_box,
    tag,
)
from bhr_ws.report.run_folder import EXPECTED, REPORT_NAME, RunFolder
from bhr_ws.report.study import CHANCE, STUDY_TABLE3, figure_groups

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


def render_report(run_dir: str | Path) -> str:
    """The report page of a run folder as HTML text (see the package docstring for what it shows).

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
    run = RunFolder.open(root)
    sections = []
    for number, builder in (("1", stage1.section), ("2", stage2.section), ("3", stage3.section)):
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
        body = guard(run, builder, run, name=f"stage{number}")
        sections.append(
            tag(
                "section",
                join([tag("h2", STAGE_NAMES[number]), note, details(run, number), body]),
                id=f"stage-{number}",
            )
        )
    nav = tag(
        "nav",
        join([*(tag("a", f"Stage {n}", href=f"#stage-{n}") for n in STAGE_NAMES), tag("a", "Files", href="#files")]),
    )
    top = header(run)
    missing = missing_box(run)  # after the sections: they add what they could not find or read
    generated = datetime.now().isoformat(timespec="seconds")
    return document(
        f"BHR run report: {root.name}",
        [
            top,
            missing,
            nav,
            *sections,
            files(run),
            tag("p", f"Generated {generated} by bhr_ws.report from {root}.", cls="note"),
        ],
    )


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
