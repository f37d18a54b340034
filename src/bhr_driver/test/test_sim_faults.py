"""Fault injection of the simulated chain: rates, determinism, silent servos and a vanished port."""

from __future__ import annotations

import pytest

from bhr_driver.sim import FaultConfig, ManualClock, SimChain, load_sim_config

N = 2000


def pkt(servo_id: int, instruction: int, *params: int) -> bytes:
    body = [servo_id, len(params) + 2, instruction, *params]
    return bytes([0xFF, 0xFF, *body, (~sum(body)) & 0xFF])


def valid_status(reply: bytes) -> bool:
    return (
        len(reply) >= 6
        and reply[:2] == b"\xff\xff"
        and len(reply) == reply[3] + 4
        and (~sum(reply[2:-1])) & 0xFF == reply[-1]
    )


def chain_with(seed: int = 1, **faults) -> SimChain:
    return SimChain(load_sim_config(), clock=ManualClock(), faults=FaultConfig(**faults), seed=seed)


def test_drop_rate_is_statistically_right() -> None:
    chain = chain_with(drop_rate=0.3)
    answered = sum(bool(chain.receive(pkt(1, 1))) for _ in range(N))
    assert answered / N == pytest.approx(0.7, abs=0.04)
    assert chain.stats.dropped == N - answered


def test_corrupted_replies_are_detectably_bad() -> None:
    chain = chain_with(corrupt_rate=0.2)
    replies = [chain.feed(pkt(2, 2, 36, 6)) for _ in range(N)]
    bad = [r for r in replies if not valid_status(r)]
    assert len(bad) / N == pytest.approx(0.2, abs=0.04)
    assert len(bad) == chain.stats.corrupted
    assert any(len(r) < 12 for r in bad) and any(len(r) == 12 for r in bad)  # truncated and flipped


def test_delayed_replies() -> None:
    chain = chain_with(delay_rate=0.5, delay_s=0.05)
    late = 0
    for i in range(N):
        (reply,) = chain.receive(pkt(1, 1), now=float(i))
        late += reply.due - i > 0.04
    assert late / N == pytest.approx(0.5, abs=0.04)


def test_same_seed_same_faults() -> None:
    def pattern(seed: int) -> list[bool]:
        chain = chain_with(seed=seed, drop_rate=0.5)
        return [bool(chain.receive(pkt(1, 1))) for _ in range(200)]

    assert pattern(7) == pattern(7)
    assert pattern(7) != pattern(8)


def test_silent_id_executes_but_never_answers() -> None:
    chain = chain_with(silent_ids={3})
    assert chain.feed(pkt(3, 1)) == b""
    assert chain.feed(pkt(3, 3, 25, 1)) == b""
    assert chain.servo(3).table[25] == 1
    assert valid_status(chain.feed(pkt(4, 1)))


def test_vanished_chain_hears_nothing_until_it_returns() -> None:
    chain = chain_with()
    seen = []
    chain.add_vanish_listener(seen.append)
    chain.vanish(0.2)
    assert seen == [0.2] and not chain.present and chain.generation == 1
    assert chain.receive(pkt(1, 1)) == []
    assert chain.receive(pkt(1, 1), now=chain.vanished_until + 0.001) != []


def test_fault_config_is_validated() -> None:
    with pytest.raises(ValueError, match="drop_rate"):
        FaultConfig(drop_rate=1.5)
    with pytest.raises(ValueError, match="delay_s"):
        FaultConfig(delay_s=-1.0)
