"""What the study reports, as the report compares this run with it.

The numbers come from the stage modules that reproduce them (:mod:`bhr_learning.stage1` for stage 1,
:mod:`bhr_imitation.table3` for Table 3 and Figures 35-37), so the page and the learners quote one source.
See docs/design.md, "Stage 1" and "Stage 3".
"""

from __future__ import annotations

from collections.abc import Sequence

from bhr_imitation import table3
from bhr_learning import stage1

__all__ = [
    "CHANCE",
    "FIGURE_NUMBERS",
    "SILHOUETTE_TOLERANCE",
    "STUDY_K",
    "STUDY_LIMBS",
    "STUDY_PONNET",
    "STUDY_SILHOUETTE",
    "STUDY_TABLE3",
    "STUDY_TABLE3_OFF",
    "figure_groups",
]

#: Chance level of the study's row score (two arms of three: 2 of the 5 other motors share the row's arm).
CHANCE = stage1.CHANCE
STUDY_K = stage1.STUDY["silhouette_k"]
STUDY_SILHOUETTE = stage1.STUDY["silhouette_score"]
#: How close a silhouette score must be to the study's to count as the same (the curve is flat: 0.38-0.44).
SILHOUETTE_TOLERANCE = 0.02
STUDY_LIMBS = [stage1.STUDY["limbs"]["right"], stage1.STUDY["limbs"]["left"]]
#: PONNET as the study trained it (DESIGN.md: one hidden layer of 100 neurons, 1000 epochs).
STUDY_PONNET = {"hidden": 100, "epochs": 1000}
#: The study's Table 3: DTW of each robot motion against its own demonstration; the off-diagonal range.
STUDY_TABLE3 = dict(table3.STUDY_TABLE3["diagonal"])
STUDY_TABLE3_OFF = tuple(table3.STUDY_TABLE3["off_diagonal_range"])
#: The study's Figures 35-37, by number.
FIGURE_NUMBERS = [int(name.removeprefix("figure")) for name in table3.FIGURES]


def figure_groups(labels: Sequence[str]) -> dict[int, list[str]]:
    """The motions each of Figures 35-37 shows, by number: the imitator's rule
    (:func:`bhr_imitation.table3.figure_groups`), with labels instead of indices."""
    labels = list(labels)
    return {
        int(name.removeprefix("figure")): [labels[i] for i in indices]
        for name, indices in table3.figure_groups(labels).items()
    }
