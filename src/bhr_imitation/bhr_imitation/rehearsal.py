"""Rehearsal: motions that lost a hand for most of their steps, planned again away from where it was lost.

:func:`to_rehearse` picks the motions, :func:`lost_poses` the commanded poses at which each hand was lost, and
:func:`rehearsal_plans` plans them again with the refinement kept away from those poses
(:attr:`bhr_imitation.refine.PonnetInverseModel.avoid`); :class:`Rehearsal` keeps the rounds and what dtw.json's
``rehearsal`` says. Why and how well: docs/design.md, "Stage 3: imitation" (rehearsal).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bhr_imitation.execution import ExecutedTrajectory
from bhr_imitation.features import COLOURS
from bhr_imitation.planning import Demonstration, prepare_imitation
from bhr_imitation.retarget import ImitationPlan
from bhr_imitation.stage2_inputs import Stage2Model

__all__ = ["REHEARSAL_ROUNDS", "Rehearsal", "lost_poses", "rehearsal_plans", "to_rehearse"]


#: Rehearsals at most; with more than one, a repeat still losing a hand is rehearsed again (docs/design.md,
#: "Stage 3: imitation").
REHEARSAL_ROUNDS = 1


# -- rehearsal ---------------------------------------------------------------------------------------------
def to_rehearse(executed: Sequence[ExecutedTrajectory], fraction: float) -> list[int]:
    """Indices of the motions in which a hand was lost for more than ``fraction`` of the steps."""
    return [i for i, run in enumerate(executed) if len(run.lost) and run.lost.mean(axis=0).max() > fraction]


def lost_poses(plans: Sequence[ImitationPlan], executed: Sequence[ExecutedTrajectory]) -> dict[str, np.ndarray]:
    """Per colour, the commanded joint angles of every step at which that marker was lost."""
    return {
        colour: np.vstack(
            [plan.joint_angles[run.lost[:, c]] for plan, run in zip(plans, executed, strict=True)] or [np.zeros((0, 0))]
        )
        for c, colour in enumerate(COLOURS)
    }


def rehearsal_plans(
    demonstrations: Sequence[Demonstration],
    stage2: Stage2Model,
    plans: Sequence[ImitationPlan],
    executed: Sequence[ExecutedTrajectory],
    fraction: float,
    *,
    planning: Mapping[str, Any] | None = None,
    earlier: Sequence[tuple[ImitationPlan, ExecutedTrajectory]] = (),
) -> dict[int, ImitationPlan]:
    """New plans for the motions that lost a hand for more than ``fraction`` of their steps (:func:`to_rehearse`).

    They are planned as :func:`prepare_imitation` plans them (with its keywords ``planning``), with the
    refinement kept away from every pose where a hand was lost in ``executed`` and in the ``earlier`` passes
    (plan, what it executed) of a previous rehearsal (:func:`lost_poses`,
    :attr:`~bhr_imitation.refine.PonnetInverseModel.avoid`); ``fraction`` >= 1 never rehearses. Returns motion
    index -> plan (empty when nothing is to be rehearsed).
    """
    again = to_rehearse(executed, fraction)
    if not again:
        return {}
    inverse = stage2.inverse
    inverse.avoid = lost_poses([*plans, *(p for p, _ in earlier)], [*executed, *(e for _, e in earlier)])
    try:
        replanned = prepare_imitation(demonstrations, stage2, **(planning or {}))
    finally:
        inverse.avoid = None
    return {i: replanned.plans[i] for i in again}


@dataclass
class Rehearsal:
    """The rehearsals of one imitation so far: the passes they replaced and what dtw.json's ``rehearsal`` says.

    Attributes
    ----------
    lost_fraction, rounds
        The imitator's ``rehearse_lost_fraction`` and ``rehearsal_rounds`` (docs/design.md, "Stage 3: imitation").
    rounds_done
        Rounds that rehearsed at least one motion.
    motions
        Label -> ``lost_steps_first_pass`` and ``lost_steps_by_pass`` (lost steps of every replaced pass).
    replaced
        (plan, what it executed) of every replaced pass: their lost poses stay avoided.
    """

    lost_fraction: float
    rounds: int
    rounds_done: int = 0
    motions: dict[str, dict[str, Any]] = field(default_factory=dict)
    replaced: list[tuple[ImitationPlan, ExecutedTrajectory]] = field(default_factory=list)

    def next_round(
        self,
        demonstrations: Sequence[Demonstration],
        stage2: Stage2Model,
        plans: Sequence[ImitationPlan],
        executed: Sequence[ExecutedTrajectory],
        labels: Sequence[str],
        *,
        planning: Mapping[str, Any] | None = None,
    ) -> dict[int, ImitationPlan]:
        """:func:`rehearsal_plans` for the next round, recording the passes they replace; empty when none is left."""
        if self.rounds_done >= self.rounds:
            return {}
        replanned = rehearsal_plans(
            demonstrations, stage2, plans, executed, self.lost_fraction, planning=planning, earlier=self.replaced
        )
        if replanned:
            self.rounds_done += 1
        for i in sorted(replanned):
            lost = executed[i].lost_counts
            motion = self.motions.setdefault(labels[i], {"lost_steps_first_pass": lost, "lost_steps_by_pass": []})
            motion["lost_steps_by_pass"].append(lost)
            self.replaced.append((plans[i], executed[i]))
        return replanned

    def to_dict(self) -> dict[str, Any]:
        """dtw.json's ``rehearsal``."""
        return {
            "lost_fraction": self.lost_fraction,
            "rounds": self.rounds,
            "rounds_done": self.rounds_done,
            "motions": self.motions,
        }
