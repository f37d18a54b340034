"""Stage 1: motor babbling to a body schema (which motors form which limb).

Modules in the order the data flow through them: :mod:`~bhr_learning.stage1.babbling` (references, plan,
session data) and the ``babbler`` node :mod:`~bhr_learning.stage1.babbler_node`;
:mod:`~bhr_learning.stage1.clustering`, :mod:`~bhr_learning.stage1.som` and :mod:`~bhr_learning.stage1.lvq`
(the study's models); :mod:`~bhr_learning.stage1.body_schema` (readouts); :mod:`~bhr_learning.stage1.learn`
(one session to ``body_schema.yaml``) and :mod:`~bhr_learning.stage1.sweep` (the study's Figure-34 sweep).
See docs/design.md, "Stage 1".
"""

from bhr_learning.stage1.body_schema import score_against_truth, study_score
from bhr_learning.stage1.learn import (
    AUTO_READOUTS,
    BODY_SCHEMA_VERSION,
    METHODS,
    BodySchema,
    Stage1Result,
    learn_body_schema,
    read_body_schema,
    write_body_schema,
)
from bhr_learning.stage1.sweep import CHANCE, STUDY, SweepSummary, read_sweep_summary, run_sweep

__all__ = [
    "AUTO_READOUTS",
    "BODY_SCHEMA_VERSION",
    "CHANCE",
    "METHODS",
    "STUDY",
    "BodySchema",
    "Stage1Result",
    "SweepSummary",
    "learn_body_schema",
    "read_body_schema",
    "read_sweep_summary",
    "run_sweep",
    "score_against_truth",
    "study_score",
    "write_body_schema",
]
