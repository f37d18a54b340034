"""The simulated time between /clock messages (bhr_driver.sim_time), on message streams built by hand.

A simulation at twice real time publishes its time every 10 ms of wall time; each message reaches the driver
after a delay. The estimate must come within a millisecond of the true time when some messages are prompt,
never fall below the latest message, and give up (the node clock) when the simulation pauses or restarts.
"""

from __future__ import annotations

import numpy as np
import pytest

from bhr_driver.sim_time import SimTimeEstimate

MS = 1_000_000
EPOCH = 1_700_000_000_000_000_000  # the simulation's time at wall time 0 (ns)


def true_sim(mono_ns: float, rate: float = 2.0) -> int:
    return EPOCH + round(rate * mono_ns)


def feed(estimate: SimTimeEstimate, delays_ms, *, start_ns: int = 0, period_ns: int = 10 * MS, rate: float = 2.0):
    """Publish every ``period_ns`` from ``start_ns``, each message processed ``delay`` ms later; the wall time then."""
    mono = start_ns
    for delay in delays_ms:
        estimate.observe(true_sim(mono, rate), mono + round(delay * MS))
        mono += period_ns
    return mono


def test_late_messages_are_read_between_to_within_a_millisecond():
    rng = np.random.default_rng(0)
    estimate = SimTimeEstimate()
    # 3 s of messages, mostly 5-40 ms late (a busy executor), one in ten prompt (0.2 ms).
    delays = np.where(rng.random(300) < 0.1, 0.2, rng.uniform(5, 40, 300))
    end = feed(estimate, delays)
    assert estimate.rate == pytest.approx(2.0, rel=0.01)
    for wall in (end + 3 * MS, end + 7 * MS):
        node_clock = true_sim(end - 10 * MS)  # the last message, as the node clock has it
        got = estimate.now(wall, node_clock)
        # The node clock alone would be 26-34 ms of simulated time behind.
        assert abs(got - true_sim(wall)) < 1 * MS


def test_until_a_second_of_messages_the_node_clock_stands():
    estimate = SimTimeEstimate()
    end = feed(estimate, [1.0] * 50)  # half a second
    assert estimate.rate is None
    assert estimate.now(end, 123) == true_sim(end - 10 * MS)  # the latest message beats the older node clock
    assert SimTimeEstimate().now(5, 42) == 42  # nothing seen: the node clock


def test_never_behind_the_node_clock_or_the_latest_message():
    estimate = SimTimeEstimate()
    end = feed(estimate, [0.5] * 200)
    ahead = true_sim(end) + 50 * MS  # a node clock somehow ahead of every estimate
    assert estimate.now(end, ahead) == ahead


def test_a_paused_simulation_falls_back_to_the_node_clock():
    estimate = SimTimeEstimate()
    end = feed(estimate, [0.5] * 200)
    last = true_sim(end - 10 * MS)
    # No message for a second of wall time: the simulation may be paused, so nothing is extrapolated.
    assert estimate.now(end + 1000 * MS, last) == last
    # A paused simulation that keeps publishing the same time: the line breaks once it lags by a second.
    mono = end
    for _ in range(60):
        estimate.observe(last, mono)
        mono += 10 * MS
    assert estimate.now(mono, last) == last


def test_time_going_back_starts_afresh():
    estimate = SimTimeEstimate()
    end = feed(estimate, [0.5] * 200)
    estimate.observe(5 * MS, end)  # a new simulation from t = 5 ms
    assert estimate.restarts == 1
    assert estimate.rate is None
    assert estimate.now(end + 2 * MS, 5 * MS) == 5 * MS


def test_the_fitted_rate_follows_the_simulation():
    estimate = SimTimeEstimate()
    end = feed(estimate, [1.0] * 300, rate=0.5)
    assert estimate.rate == pytest.approx(0.5, rel=0.01)
    assert abs(estimate.now(end, 0) - true_sim(end, 0.5)) < 1 * MS


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="min_baseline_s"):
        SimTimeEstimate(rate_window_s=1.0, min_baseline_s=2.0)
    with pytest.raises(ValueError, match="max_delay_s"):
        SimTimeEstimate(max_delay_s=0.0)
