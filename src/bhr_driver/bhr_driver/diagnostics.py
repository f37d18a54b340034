"""What a node reports on ``diagnostics``, written without ROS.

The logic that decides a status (a servo offline, a tracker skipping frames) lives beside the thing it
describes and returns :class:`Status` records; :class:`bhr_driver.node_utils.DiagnosticsPublisher` turns them
into a diagnostic_msgs/DiagnosticArray. See docs/design.md, "Nodes".
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

__all__ = ["LEVELS", "RateMeter", "Status"]

#: Status levels, in the order of diagnostic_msgs/DiagnosticStatus (OK 0, WARN 1, ERROR 2, STALE 3).
LEVELS = ("ok", "warn", "error", "stale")


@dataclass(frozen=True)
class Status:
    """One diagnostic status.

    Parameters
    ----------
    name : str
        What it describes (``bus``, a joint name); published as ``<node name>: <name>``.
    hardware_id : str
        The device (a port URL, ``<url>#id3``, a topic).
    level : {'ok', 'warn', 'error', 'stale'}
        How healthy it is.
    message : str
        One short phrase.
    values : dict
        Counters and readings, published as strings.
    """

    name: str
    hardware_id: str
    level: str
    message: str
    values: dict[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.level not in LEVELS:
            raise ValueError(f"status level {self.level!r}: expected one of {', '.join(LEVELS)}")


class RateMeter:
    """Events per second over a sliding window of steady-clock times.

    Parameters
    ----------
    window_s : float
        Only events this recent count.
    """

    def __init__(self, window_s: float = 5.0) -> None:
        self.window_s = window_s
        self._times: deque[float] = deque()

    def tick(self, now: float) -> None:
        """Count one event at ``now`` (s, steady clock)."""
        self._times.append(now)

    def rate(self, now: float) -> float:
        """Events per second between the first and last event of the window ending at ``now``; 0 if fewer than 2."""
        while self._times and now - self._times[0] > self.window_s:
            self._times.popleft()
        if len(self._times) < 2 or self._times[-1] <= self._times[0]:
            return 0.0
        return (len(self._times) - 1) / (self._times[-1] - self._times[0])
