"""The names every step of stage 3 shares: PONNET's marker features, the marker colours, stage 3's error.

See docs/design.md, "Stage 3: imitation".
"""

from __future__ import annotations

__all__ = ["COLOURS", "FEATURES", "ImitationError"]


#: PONNET's feature order: red marker = right hand, green = left hand.
FEATURES = ("x_red", "y_red", "s_red", "x_green", "y_green", "s_green")
COLOURS = ("red", "green")


class ImitationError(RuntimeError):
    """Stage 3 cannot go on (a missing stage-2 file, a bad BVH file, a marker never seen); one clear message."""
