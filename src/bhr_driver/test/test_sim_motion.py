"""Motion model of the simulated AX-12A, observed through Protocol 1.0 packets in simulated time."""

from __future__ import annotations

import math

import pytest

from bhr_driver.sim import ManualClock, SimChain, sim_config_from_dict

NO_LOAD_RPM = 59.0
TICKS_PER_S_AT_NO_LOAD = NO_LOAD_RPM * 6.0 * 1023.0 / 300.0  # about 1207 ticks/s


def pkt(servo_id: int, instruction: int, *params: int) -> bytes:
    body = [servo_id, len(params) + 2, instruction, *params]
    return bytes([0xFF, 0xFF, *body, (~sum(body)) & 0xFF])


def parse_status(reply: bytes) -> tuple[int, int, bytes]:
    """(id, error, params) of one status packet, checked byte by byte."""
    assert reply[:2] == b"\xff\xff"
    assert len(reply) == reply[3] + 4
    assert (~sum(reply[2:-1])) & 0xFF == reply[-1]
    return reply[2], reply[4], reply[5:-1]


def lo_hi(value: int) -> tuple[int, int]:
    return value & 0xFF, value >> 8


def config(servos: list[dict], **overrides) -> dict:
    sim = {
        "baud": 1000000,
        "no_load_speed_rpm": NO_LOAD_RPM,
        "tracking_time_constant_s": 0.03,
        "overload_trip_s": 0.3,
        "servos": servos,
    }
    sim.update(overrides)
    return {"sim": sim}


def make_chain(
    *, mirrored: bool = False, stops: tuple[float, float] = (-104.0, 104.0), seed: int = 0, **overrides
) -> SimChain:
    spec = {"id": 1, "joint": "j", "mirrored": mirrored, "stops_deg": list(stops), "initial_deg": 0.0}
    return SimChain(sim_config_from_dict(config([spec], **overrides)), clock=ManualClock(), seed=seed)


def read(chain: SimChain, address: int, length: int, servo_id: int = 1) -> tuple[int, bytes]:
    sid, error, params = parse_status(chain.feed(pkt(servo_id, 2, address, length)))
    assert sid == servo_id and len(params) == length
    return error, params


def present(chain: SimChain) -> tuple[int, int, int, int]:
    """(error, position, speed, load) from READ(36, 6), as the driver reads them."""
    error, p = read(chain, 36, 6)
    return error, p[0] | p[1] << 8, p[2] | p[3] << 8, p[4] | p[5] << 8


def crossing_time(chain: SimChain, level: int, rising: bool, dt: float = 0.001, limit_s: float = 3.0) -> float:
    clock = chain.clock
    t0 = clock.now()
    while clock.now() - t0 < limit_s:
        clock.advance(dt)
        _, pos, _, _ = present(chain)
        if (pos >= level) if rising else (pos <= level):
            return clock.now() - t0
    raise AssertionError(f"position never crossed {level}")


def enable(chain: SimChain) -> None:
    assert parse_status(chain.feed(pkt(1, 3, 24, 1)))[1] == 0


def test_no_load_speed_limits_a_large_move() -> None:
    chain = make_chain()
    enable(chain)
    chain.feed(pkt(1, 3, 30, *lo_hi(812)))
    t_a = crossing_time(chain, 562, rising=True)
    t_b = crossing_time(chain, 762, rising=True) + t_a
    expected = 200 / TICKS_PER_S_AT_NO_LOAD
    assert t_b - t_a == pytest.approx(expected, rel=0.10)
    # Present speed in 0.111 rpm units, CCW (no direction bit); free-motion load small, CCW.
    chain.clock.advance(0.001)
    error, pos, speed, load = present(chain)
    assert error == 0
    assert speed == pytest.approx(NO_LOAD_RPM / 0.111, abs=3)
    assert 0 < load < 200
    assert read(chain, 46, 1)[1] == b"\x01"
    chain.clock.advance(1.0)
    error, pos, speed, load = present(chain)
    assert (error, pos, speed, load) == (0, 812, 0, 0)
    assert read(chain, 46, 1)[1] == b"\x00"


def test_moving_speed_register_limits_speed_and_cw_sets_direction_bits() -> None:
    chain = make_chain()
    enable(chain)
    chain.feed(pkt(1, 3, 30, *lo_hi(212), *lo_hi(300)))  # goal and moving speed 300 = 33.3 rpm
    t_a = crossing_time(chain, 462, rising=False)
    t_b = crossing_time(chain, 262, rising=False) + t_a
    v = 300 * 0.111 * 6.0 * 1023.0 / 300.0
    assert t_b - t_a == pytest.approx(200 / v, rel=0.10)
    chain.clock.advance(0.001)
    _, _, speed, load = present(chain)
    assert speed & 0x400 and (speed & 0x3FF) == pytest.approx(300, abs=3)
    assert load & 0x400 and 0 < (load & 0x3FF) < 200


def test_first_order_lag_near_the_goal() -> None:
    chain = make_chain()
    enable(chain)
    chain.feed(pkt(1, 3, 30, *lo_hi(530)))  # 18 ticks: inside the linear region of the lag
    chain.clock.advance(0.03)  # one time constant
    _, pos, _, _ = present(chain)
    assert pos == pytest.approx(512 + 18 * (1 - math.exp(-1)), abs=1)


def test_torque_off_is_limp() -> None:
    chain = make_chain()
    chain.feed(pkt(1, 3, 30, *lo_hi(800)))
    chain.clock.advance(1.0)
    assert present(chain) == (0, 512, 0, 0)
    enable(chain)
    chain.clock.advance(1.0)
    assert present(chain)[1] == 800


def test_mechanical_stop_overload_and_recovery() -> None:
    chain = make_chain(stops=(-104.0, 104.0))
    stop_ticks = 512 + 104.0 * 1023.0 / 300.0  # 866.6
    enable(chain)
    chain.feed(pkt(1, 3, 30, *lo_hi(1000)))
    chain.clock.advance(0.45)  # reaches the stop after about 0.29 s, then pushes for less than 0.3 s
    error, pos, speed, load = present(chain)
    assert pos == round(stop_ticks) or pos == int(stop_ticks)
    assert (error, speed, load) == (0, 0, 1023)
    chain.clock.advance(0.2)
    error, pos, speed, load = present(chain)
    assert error == 0x20
    assert read(chain, 34, 2)[1] == bytes(lo_hi(0))  # alarm shutdown bit 5: the servo goes limp
    assert load == 0
    assert parse_status(chain.feed(pkt(1, 1)))[1] == 0x20  # in every status
    # Rewriting the torque limit clears the alarm; with the goal moved away it just leaves the stop.
    status = parse_status(chain.feed(pkt(1, 3, 30, *lo_hi(512), *lo_hi(0), *lo_hi(1023))))
    assert status[1] == 0
    chain.clock.advance(1.0)
    assert present(chain) == (0, 512, 0, 0)


def test_pushing_the_cw_stop_reports_cw_load_and_alarm_off_keeps_torque() -> None:
    chain = make_chain(stops=(-30.0, 30.0))
    enable(chain)
    chain.feed(pkt(1, 3, 18, 0))  # alarm shutdown off: overload is reported, torque stays
    chain.feed(pkt(1, 3, 30, *lo_hi(0)))
    chain.clock.advance(0.2)
    error, pos, _, load = present(chain)
    assert pos == round(512 - 30 * 1023 / 300) and load == 1023 | 0x400 and error == 0
    chain.clock.advance(0.4)
    error, _, _, load = present(chain)
    assert error == 0x20 and load == 2047
    assert read(chain, 34, 2)[1] == bytes(lo_hi(1023))


def test_mirrored_mounting_flips_direction_and_stops() -> None:
    straight = make_chain(mirrored=False, stops=(-30.0, 90.0))
    mirrored = make_chain(mirrored=True, stops=(-30.0, 90.0))
    for chain in (straight, mirrored):
        enable(chain)
        chain.feed(pkt(1, 3, 30, *lo_hi(1000)))
        chain.clock.advance(1.0)
    assert math.degrees(straight.physical_joint_positions()["j"]) == pytest.approx(90.0, abs=0.01)
    assert math.degrees(mirrored.physical_joint_positions()["j"]) == pytest.approx(-30.0, abs=0.01)
    assert present(mirrored)[1] == round(512 + 30 * 1023 / 300)
    for chain in (straight, mirrored):
        # Goal, moving speed and torque limit: the straight one tripped its overload at the stop.
        chain.feed(pkt(1, 3, 30, *lo_hi(612), *lo_hi(0), *lo_hi(1023)))
        chain.clock.advance(1.0)
    deg = 100 * 300 / 1023
    assert math.degrees(straight.physical_joint_positions()["j"]) == pytest.approx(deg, abs=0.01)
    assert math.degrees(mirrored.physical_joint_positions()["j"]) == pytest.approx(-deg, abs=0.01)


def test_wheel_mode_turns_at_the_commanded_speed() -> None:
    chain = make_chain(stops=(-150.0, 150.0))
    enable(chain)
    assert parse_status(chain.feed(pkt(1, 3, 6, 0, 0, 0, 0)))[1] == 0
    chain.feed(pkt(1, 3, 32, *lo_hi(200 | 0x400)))  # CW at 200 units
    chain.clock.advance(0.1)
    _, pos, speed, _ = present(chain)
    v = 200 * 0.111 * 6.0 * 1023.0 / 300.0
    assert pos == pytest.approx(512 - 0.1 * v, abs=2)
    assert speed == 200 | 0x400


def test_position_read_noise_has_the_configured_spread_and_follows_the_seed() -> None:
    chain = make_chain(position_noise_ticks=1.0, seed=3)
    readings = [present(chain)[1] for _ in range(2000)]
    # The shaft stays at 512; each READ of it is 512 + N(0, 1) rounded to a tick.
    assert chain.servo(1).position == 512
    assert sum(readings) / len(readings) == pytest.approx(512, abs=0.1)
    spread = math.sqrt(sum((r - 512) ** 2 for r in readings) / len(readings))
    assert spread == pytest.approx(math.sqrt(1.0 + 1 / 12), rel=0.1)  # Gaussian plus rounding
    assert set(readings) <= set(range(506, 519))
    again = make_chain(position_noise_ticks=1.0, seed=3)
    assert [present(again)[1] for _ in range(2000)] == readings
    other = make_chain(position_noise_ticks=1.0, seed=4)
    assert [present(other)[1] for _ in range(50)] != readings[:50]
    # The other items of the same READ are untouched, and a READ that skips address 36 is exact.
    assert present(chain)[2:] == (0, 0)
    assert read(chain, 30, 2)[1] == bytes(lo_hi(512))


def test_without_imperfections_a_read_is_the_shaft_position() -> None:
    chain = make_chain()
    assert [present(chain)[1] for _ in range(20)] == [512] * 20


def test_dead_band_stops_short_of_the_goal_on_the_side_it_came_from() -> None:
    chain = make_chain(dead_band_ticks=2.0)
    enable(chain)
    chain.feed(pkt(1, 3, 30, *lo_hi(600)))
    chain.clock.advance(1.0)
    # The lag approaches 600 from below and stops at the first step within 2 ticks: 598.0 .. 598.1 (the lag
    # covers 1 - exp(-1 ms / 30 ms) = 3.3 % of the remaining 2 ticks in a step).
    position = chain.servo(1).position
    assert 598.0 <= position <= 598.1
    assert present(chain) == (0, 598, 0, 0)
    assert read(chain, 46, 1)[1] == b"\x00"  # not moving: it is done as far as it is concerned
    # A goal inside the dead band does nothing; one outside it moves again, now from above.
    chain.feed(pkt(1, 3, 30, *lo_hi(599)))
    chain.clock.advance(1.0)
    assert chain.servo(1).position == position
    chain.feed(pkt(1, 3, 30, *lo_hi(500)))
    chain.clock.advance(1.0)
    assert 501.9 <= chain.servo(1).position <= 502.0


def test_imperfections_are_validated() -> None:
    spec = {"id": 1, "joint": "j", "mirrored": False, "stops_deg": [-10, 10], "initial_deg": 0.0}
    for key in ("position_noise_ticks", "dead_band_ticks"):
        with pytest.raises(ValueError, match=f"sim.{key}"):
            sim_config_from_dict(config([spec], **{key: -1.0}))
        with pytest.raises(ValueError, match=f"sim.{key}"):
            sim_config_from_dict(config([spec], **{key: "some"}))
