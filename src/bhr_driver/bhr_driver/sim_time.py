"""Stamping readings with the simulated time they were taken at, between ``/clock`` messages.

Under ``use_sim_time`` a node's clock is the last ``/clock`` message it has processed. That value is late: by the
simulation's publishing period (10 ms of wall time for ``ax12_sim``, 20 ms of simulated time at twice real time)
and by however long the message waited in a busy executor. On a 2-core machine running the whole graph, a driver
stamping each bus cycle's readings with its node clock stamped them a median 30 ms early (and in bursts of
identical stamps after a stall). Stage 1 pairs the joints with the view by these stamps, and the babbling arms
move about 1 rad/s.

A simulation whose time runs at a steady rate against this machine's monotonic clock (``ax12_sim``'s does: it
*is* ``monotonic * real_time_factor``) can be read between messages: each ``/clock`` message ``s_i`` processed at
monotonic time ``m_i`` says the simulated time then was at least ``s_i``, so with the rate ``b`` the time now is
at least ``max_i(s_i - b m_i) + b m``, and the message processed soonest after publication makes that bound
tight. The rate comes from a least-squares line over the last minute of messages (delays of tens of ms over a
minute: under 0.1 %, under a millisecond across the half second the offset is taken from). A simulation that
pauses, slows or restarts breaks the line; the estimate then falls back to the node clock: when no message came
for a while, when the recent messages advanced at under half the rate, when the latest one lies further below
the line than any delay it could have had, when time went back. It never returns less than the latest message.

ROS-free; the driver feeds it from its own ``/clock`` subscription (``bhr_driver.driver_node``). See
docs/design.md, "Robot I/O".
"""

from __future__ import annotations

import collections
import itertools

import numpy as np

__all__ = ["SimTimeEstimate"]


class SimTimeEstimate:
    """The simulated time now, from the ``/clock`` messages seen and this machine's monotonic clock.

    Parameters
    ----------
    rate_window_s : float
        Wall seconds of messages the rate is fitted on.
    min_baseline_s : float
        Wall seconds of messages needed before the estimate is used (until then: the fallback).
    envelope_s : float
        Wall seconds of recent messages the offset is taken from.
    stale_after_s : float
        Wall seconds without a message after which the simulation is taken as paused (the fallback).
    max_delay_s : float
        Simulated seconds the latest message may lie below the line (its processing delay) before the line is taken
        as broken (a pause or a change of rate: the fallback).
    """

    def __init__(
        self,
        rate_window_s: float = 60.0,
        min_baseline_s: float = 1.0,
        envelope_s: float = 0.5,
        stale_after_s: float = 0.5,
        max_delay_s: float = 1.0,
    ) -> None:
        if not 0 < min_baseline_s <= rate_window_s:
            raise ValueError(f"need 0 < min_baseline_s <= rate_window_s, got {min_baseline_s}, {rate_window_s}")
        if not (envelope_s > 0 and stale_after_s > 0 and max_delay_s > 0):
            raise ValueError(
                "envelope_s, stale_after_s and max_delay_s must be > 0, "
                f"got {envelope_s}, {stale_after_s}, {max_delay_s}"
            )
        self._window_ns = round(rate_window_s * 1e9)
        self._baseline_ns = round(min_baseline_s * 1e9)
        self._envelope_ns = round(envelope_s * 1e9)
        self._stale_ns = round(stale_after_s * 1e9)
        self._max_delay_ns = max_delay_s * 1e9
        self._seen: collections.deque[tuple[int, int]] = collections.deque()  # (monotonic ns, simulated ns)
        self._rate: float | None = None
        self._since_fit = 0
        self.restarts = 0

    @property
    def rate(self) -> float | None:
        """Simulated seconds per wall second, once fitted."""
        return self._rate

    def observe(self, sim_ns: int, monotonic_ns: int) -> None:
        """A ``/clock`` message carrying ``sim_ns``, processed at ``monotonic_ns``."""
        if self._seen and sim_ns < self._seen[-1][1]:
            self._seen.clear()  # time went back: a new simulation
            self._rate = None
            self.restarts += 1
        self._seen.append((int(monotonic_ns), int(sim_ns)))
        while self._seen[-1][0] - self._seen[0][0] > self._window_ns:
            self._seen.popleft()
        self._since_fit += 1
        if self._rate is None or self._since_fit >= 25:
            self._fit()

    def _fit(self) -> None:
        self._since_fit = 0
        if self._seen[-1][0] - self._seen[0][0] < self._baseline_ns:
            self._rate = None
            return
        m, s = np.array(self._seen, dtype=np.float64).T
        slope = np.polyfit(m - m[-1], s - s[-1], 1)[0]
        self._rate = float(slope) if slope > 0 else None

    def now(self, monotonic_ns: int, fallback_ns: int) -> int:
        """The simulated time at ``monotonic_ns``; ``fallback_ns`` (the node clock) when it cannot tell.

        Never less than ``fallback_ns`` or the latest message.
        """
        if not self._seen:
            return int(fallback_ns)
        last_m, last_s = self._seen[-1]
        floor = max(int(fallback_ns), last_s)
        if self._rate is None or monotonic_ns - last_m > self._stale_ns:
            return floor
        b = self._rate
        # The newest messages only (a minute of them is kept for the rate): walk back from the end.
        recent = list(itertools.takewhile(lambda ms: last_m - ms[0] <= self._envelope_ns, reversed(self._seen)))
        recent.reverse()
        offset = max(s - b * m for m, s in recent)
        if offset - (last_s - b * last_m) > self._max_delay_ns:
            return floor
        first_m, first_s = recent[0]
        if last_m - first_m > self._envelope_ns // 2 and last_s - first_s < 0.5 * b * (last_m - first_m):
            return floor  # the recent messages advanced at under half the rate: a paused or slowed simulation
        return max(round(offset + b * monotonic_ns), floor)
