"""Byte-level tests of the simulated AX-12A chain with hand-built Protocol 1.0 packets."""

from __future__ import annotations

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from bhr_driver.sim import ManualClock, SimChain, load_sim_config


def pkt(servo_id: int, instruction: int, *params: int) -> bytes:
    """Instruction packet FF FF ID LEN INSTR P.. CHK, checksum computed here, not by the sim."""
    body = [servo_id, len(params) + 2, instruction, *params]
    return bytes([0xFF, 0xFF, *body, (~sum(body)) & 0xFF])


def status(servo_id: int, error: int, *params: int) -> bytes:
    body = [servo_id, len(params) + 2, error, *params]
    return bytes([0xFF, 0xFF, *body, (~sum(body)) & 0xFF])


def lo_hi(value: int) -> tuple[int, int]:
    return value & 0xFF, value >> 8


PING, READ, WRITE, REG_WRITE, ACTION, RESET, SYNC_WRITE = 1, 2, 3, 4, 5, 6, 0x83


@pytest.fixture
def chain() -> SimChain:
    return SimChain(load_sim_config(), clock=ManualClock())


def test_ping_reply_matches_the_emanual(chain: SimChain) -> None:
    assert pkt(1, PING) == bytes.fromhex("FFFF010201FB")
    assert chain.feed(pkt(1, PING)) == bytes.fromhex("FFFF010200FC")


def test_read_temperature_example_from_the_emanual(chain: SimChain) -> None:
    assert chain.feed(bytes.fromhex("FFFF0104022B01CC")) == bytes.fromhex("FFFF01030020DB")


def test_read_control_table_defaults(chain: SimChain) -> None:
    assert chain.feed(pkt(3, READ, 0, 6)) == status(3, 0, 12, 0, 24, 3, 1, 250)
    assert chain.feed(pkt(3, READ, 6, 4)) == status(3, 0, 0, 0, 0xFF, 0x03)
    # Torque limit initialised from max torque; goal = present position (centre) at power-on.
    assert chain.feed(pkt(3, READ, 30, 6)) == status(3, 0, 0, 2, 0, 0, 0xFF, 0x03)


def test_write_read_round_trip(chain: SimChain) -> None:
    assert chain.feed(pkt(2, WRITE, 25, 1)) == status(2, 0)
    assert chain.feed(pkt(2, READ, 25, 1)) == status(2, 0, 1)
    assert chain.feed(pkt(2, WRITE, 32, *lo_hi(300), *lo_hi(700))) == status(2, 0)
    assert chain.feed(pkt(2, READ, 32, 4)) == status(2, 0, *lo_hi(300), *lo_hi(700))


def test_read_six_bytes_across_position_speed_load(chain: SimChain) -> None:
    reply = chain.feed(pkt(5, READ, 36, 6))
    assert reply == status(5, 0, *lo_hi(512), 0, 0, 0, 0)


def test_unknown_id_and_broadcast_are_never_answered(chain: SimChain) -> None:
    assert chain.feed(pkt(42, PING)) == b""
    assert chain.feed(pkt(0xFE, PING)) == b""
    assert chain.feed(pkt(0xFE, WRITE, 25, 1)) == b""
    for sid in range(1, 7):
        assert chain.servo(sid).table[25] == 1


def test_sync_write_moves_several_servos(chain: SimChain) -> None:
    clock = chain.clock
    goals = {1: 400, 3: 600, 6: 700}
    params = [30, 4]
    for sid, goal in goals.items():
        params += [sid, *lo_hi(goal), *lo_hi(0)]
    assert chain.feed(pkt(0xFE, WRITE, 24, 1)) == b""
    assert chain.feed(pkt(0xFE, SYNC_WRITE, *params)) == b""
    clock.advance(2.0)
    for sid in range(1, 7):
        expected = goals.get(sid, 512)
        reply = chain.feed(pkt(sid, READ, 36, 2))
        assert reply == status(sid, 0, *lo_hi(expected)), sid
        assert chain.servo(sid).goals.count == (1 if sid in goals else 0)


def test_sync_write_unicast_is_an_instruction_error(chain: SimChain) -> None:
    assert chain.feed(pkt(1, SYNC_WRITE, 25, 1, 1, 1)) == status(1, 0x40)
    assert chain.servo(1).table[25] == 0


def test_reg_write_then_action(chain: SimChain) -> None:
    assert chain.feed(pkt(4, REG_WRITE, 25, 1)) == status(4, 0)
    assert chain.feed(pkt(4, READ, 44, 1)) == status(4, 0, 1)
    assert chain.feed(pkt(4, READ, 25, 1)) == status(4, 0, 0)  # not yet executed
    assert chain.feed(pkt(0xFE, ACTION)) == b""
    assert chain.feed(pkt(4, READ, 25, 1)) == status(4, 0, 1)
    assert chain.feed(pkt(4, READ, 44, 1)) == status(4, 0, 0)
    # Nothing registered any more: ACTION is an instruction error.
    assert chain.feed(pkt(4, ACTION)) == status(4, 0x40)


def test_status_return_level(chain: SimChain) -> None:
    # The level is applied once the write has executed, so the write that lowers it is not answered.
    assert chain.feed(pkt(1, WRITE, 16, 1)) == b""
    assert chain.feed(pkt(1, PING)) == status(1, 0)
    assert chain.feed(pkt(1, READ, 16, 1)) == status(1, 0, 1)
    assert chain.feed(pkt(1, WRITE, 25, 1)) == b""
    assert chain.feed(pkt(1, WRITE, 16, 0)) == b""
    assert chain.feed(pkt(1, READ, 16, 1)) == b""
    assert chain.feed(pkt(1, PING)) == status(1, 0)
    assert chain.servo(1).table[25] == 1  # silent writes are still executed


def test_bad_checksum_gets_checksum_error_and_is_not_executed(chain: SimChain) -> None:
    bad = bytearray(pkt(2, WRITE, 25, 1))
    bad[-1] ^= 0x55
    assert chain.feed(bytes(bad)) == status(2, 0x10)
    assert chain.servo(2).table[25] == 0
    bad_broadcast = bytearray(pkt(0xFE, PING))
    bad_broadcast[-1] ^= 1
    assert chain.feed(bytes(bad_broadcast)) == b""


def test_unknown_instruction_is_an_instruction_error(chain: SimChain) -> None:
    assert chain.feed(pkt(1, 0x42)) == status(1, 0x40)
    assert chain.feed(pkt(1, READ, 36)) == status(1, 0x40)  # READ needs (address, length)


@pytest.mark.parametrize(
    "params",
    [
        (30, *lo_hi(1024)),  # goal > 1023
        (34, *lo_hi(1100)),  # torque limit > 1023
        (36, 0, 0),  # present position is read-only
        (0, 5),  # model number is read-only
        (16, 3),  # status return level 0..2
        (10, 0),  # reserved address
        (49, 0, 0),  # past the end of the table
        (32, *lo_hi(1500)),  # moving speed > 1023 in joint mode
    ],
)
def test_out_of_range_write_is_a_range_error_and_changes_nothing(chain: SimChain, params: tuple[int, ...]) -> None:
    before = bytes(chain.servo(1).table)
    assert chain.feed(pkt(1, WRITE, *params)) == status(1, 0x08)
    assert bytes(chain.servo(1).table) == before


def test_read_past_the_table_is_a_range_error(chain: SimChain) -> None:
    assert chain.feed(pkt(1, READ, 48, 4)) == status(1, 0x08)


def test_goal_outside_angle_limits_is_flagged_and_clamped(chain: SimChain) -> None:
    assert chain.feed(pkt(1, WRITE, 6, *lo_hi(300), *lo_hi(700))) == status(1, 0)
    assert chain.feed(pkt(1, WRITE, 30, *lo_hi(900))) == status(1, 0x02)
    assert chain.feed(pkt(1, READ, 30, 2)) == status(1, 0, *lo_hi(700))
    assert chain.feed(pkt(1, WRITE, 30, *lo_hi(100))) == status(1, 0x02)
    assert chain.feed(pkt(1, READ, 30, 2)) == status(1, 0, *lo_hi(300))
    record = chain.servo(1).goals
    # The record keeps what arrived on the wire, before clamping.
    assert (record.count, record.min, record.max) == (2, 100, 900)


def test_reset_restores_factory_defaults_and_id_1(chain: SimChain) -> None:
    assert chain.feed(pkt(5, WRITE, 5, 0)) == status(5, 0)
    assert chain.feed(pkt(5, RESET)) == status(5, 0)
    assert chain.feed(pkt(5, PING)) == b""
    # Two servos now answer to id 1 (the original and the reset one): both reply, as on a real bus.
    assert chain.feed(pkt(1, READ, 3, 3)) == status(1, 0, 1, 1, 250) * 2
    ids = sorted(s.id for s in chain.servos)
    assert ids == [1, 1, 2, 3, 4, 6]


def test_id_change(chain: SimChain) -> None:
    assert chain.feed(pkt(6, WRITE, 3, 20)) == status(6, 0)  # answered under the old id
    assert chain.feed(pkt(6, PING)) == b""
    assert chain.feed(pkt(20, PING)) == status(20, 0)


def test_baud_change_makes_the_servo_deaf(chain: SimChain) -> None:
    assert chain.feed(pkt(2, WRITE, 4, 34)) == status(2, 0)  # 57142 bit/s
    assert chain.feed(pkt(2, PING)) == b""


def test_framing_survives_garbage_partial_and_concatenated_packets(chain: SimChain) -> None:
    stream = b"\x00\x13\xff" + pkt(1, PING) + b"\xff\xff\xff" + pkt(2, PING) + pkt(3, READ, 43, 1)
    assert chain.feed(stream) == status(1, 0) + status(2, 0) + status(3, 0, 32)
    packet = pkt(4, PING)
    t = 100.0
    assert chain.receive(packet[:3], now=t) == []
    replies = chain.receive(packet[3:], now=t + 0.001)
    assert [r.data for r in replies] == [status(4, 0)]


def test_stale_partial_packet_is_discarded_after_the_packet_timeout(chain: SimChain) -> None:
    t = 200.0
    assert chain.receive(pkt(4, PING)[:4], now=t) == []
    # 20 ms later the half packet is gone: a fresh complete packet is framed on its own.
    replies = chain.receive(pkt(5, PING), now=t + 0.020)
    assert [r.data for r in replies] == [status(5, 0)]
    assert chain.stats.timed_out_partials == 1


def test_return_delay_is_in_the_reply_due_time(chain: SimChain) -> None:
    wire = 12 * 10 / 1e6  # PING (6 bytes) out and its status (6 bytes) back at 1 Mbps, 10 bits a byte
    (reply,) = chain.receive(pkt(1, PING), now=10.0)
    assert reply.due == pytest.approx(10.0 + 250 * 2e-6 + wire)
    chain.feed(pkt(1, WRITE, 5, 0))
    (reply,) = chain.receive(pkt(1, PING), now=11.0)
    assert reply.due == pytest.approx(11.0 + wire)
    # Two packets written at once: the second is on the wire only after the first.
    first, second = chain.receive(pkt(1, PING) + pkt(2, PING), now=12.0)
    assert second.due - first.due == pytest.approx(6 * 10 / 1e6 + 250 * 2e-6)


def test_eeprom_lock(chain: SimChain) -> None:
    assert chain.feed(pkt(1, WRITE, 47, 1)) == status(1, 0)
    assert chain.feed(pkt(1, WRITE, 5, 10)) == status(1, 0x08)
    assert chain.feed(pkt(1, WRITE, 47, 0)) == status(1, 0x08)
    assert chain.feed(pkt(1, WRITE, 25, 1)) == status(1, 0)  # RAM stays writable


def test_voltage_alarm_bit_follows_the_limits(chain: SimChain) -> None:
    assert chain.feed(pkt(1, WRITE, 13, 100)) == status(1, 0x01)  # max 10.0 V < 12.0 V present
    assert chain.feed(pkt(1, PING)) == status(1, 0x01)


@settings(max_examples=200, deadline=None)
@given(garbage=st.binary(max_size=300))
def test_garbage_never_breaks_the_chain(garbage: bytes) -> None:
    chain = SimChain(load_sim_config(), clock=ManualClock())
    chain.receive(garbage, now=1.0)
    # A valid packet hidden in the garbage may legitimately reconfigure a servo (new id, RESET...).
    assume(chain.stats.packets == chain.stats.bad_checksums)
    # After a pause longer than the packet timeout the servos frame a fresh packet correctly.
    replies = chain.receive(pkt(3, PING), now=1.05)
    assert [r.data for r in replies][-1:] == [status(3, 0)]
