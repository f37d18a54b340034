"""Bus client: scripted replies through a fake transport, then once against servos on a real pty."""

from collections import deque

import pytest
from fake_servos import Behaviour, PtyChain

from bhr_driver import ax12, protocol
from bhr_driver.bus import BusError, CorruptReply, InstructionRejected, NoReply, ServoBus, ServoState
from bhr_driver.protocol import ErrorBit, encode_status
from bhr_driver.transport import PortLost, ReplyTimeout, SerialTransport


class FakeTransport:
    """Scripted transport with the whole interface of SerialTransport.

    Each transact pops the next scripted item: bytes (returned, or raised as a ReplyTimeout carrying them
    when shorter than the reply asked for) or an exception instance (raised).
    """

    def __init__(self, *script):
        self.script = deque(script)
        self.transactions: list[tuple[bytes, int, float]] = []
        self.sent: list[bytes] = []
        self._open = True

    @property
    def is_open(self) -> bool:
        return self._open

    def open(self) -> None:
        self._open = True

    def close(self) -> None:
        self._open = False

    def ensure_open(self, now=None) -> bool:
        return self._open

    def transact(self, packet: bytes, reply_len: int, return_delay_s: float = 0.0) -> bytes:
        self.transactions.append((packet, reply_len, return_delay_s))
        item = self.script.popleft() if self.script else b""
        if isinstance(item, Exception):
            raise item
        if len(item) < reply_len:
            raise ReplyTimeout("scripted timeout", partial=item, expected=reply_len)
        return item[:reply_len]

    def send(self, packet: bytes) -> None:
        self.sent.append(packet)


STATE = bytes((0x00, 0x02, 0x10, 0x04, 0x20, 0x00))  # position 512, speed 1040 (CW 16), load 32


def test_ping():
    fake = FakeTransport(encode_status(1, 0), b"", encode_status(2, 0))
    bus = ServoBus(fake)
    assert bus.ping(1).id == 1
    assert bus.ping(1) is None
    with pytest.raises(CorruptReply, match="WrongId"):
        bus.ping(1)
    assert fake.transactions[0] == (protocol.ping(1), 6, 0.0005)  # factory return delay assumed
    # An id that never answered is not tracked; one that did, is.
    assert bus.ping(9) is None and 9 not in bus.stats
    assert bus.stats[1].ok == 1 and bus.stats[1].no_reply == 1 and bus.stats[1].corrupt == 1


def test_read_returns_params_and_alarm_bits():
    fake = FakeTransport(encode_status(1, 0, b"\x20"), encode_status(1, ErrorBit.OVERLOAD, b"\x21"))
    bus = ServoBus(fake)
    assert bus.read(1, ax12.PRESENT_TEMPERATURE, 1).u8() == 32
    status = bus.read(1, ax12.PRESENT_TEMPERATURE, 1)
    assert status.error == ErrorBit.OVERLOAD and status.u8() == 33
    assert fake.transactions[0][:2] == (protocol.read(1, 43, 1), 7)
    stats = bus.stats_for(1)
    assert (stats.ok, stats.alarms, stats.last_error) == (2, 1, ErrorBit.OVERLOAD)


@pytest.mark.parametrize(
    ("reply", "exc", "match"),
    [
        (b"", NoReply, "no reply"),
        (encode_status(1, 0, b"\x20\x00")[:5], CorruptReply, "truncated reply, 5 of 8"),
        (encode_status(1, 0, b"\x20\x00")[:-1] + b"\x00", CorruptReply, "BadChecksum"),
        (b"\xff\x00" + encode_status(1, 0, b"\x20\x00")[2:], CorruptReply, "BadHeader"),
        (encode_status(1, 0, b"\x20\x00\x00")[:8], CorruptReply, "BadLength"),
        (encode_status(4, 0, b"\x20\x00"), CorruptReply, "from id 4, expected id 1"),
        (encode_status(1, ErrorBit.INSTRUCTION, b"\x00\x00"), InstructionRejected, "instruction error"),
        (encode_status(1, ErrorBit.CHECKSUM, b"\x00\x00"), InstructionRejected, "checksum error"),
        # A refusal without parameters arrives short: the error is still named.
        (encode_status(1, ErrorBit.RANGE | ErrorBit.INSTRUCTION), InstructionRejected, "range, instruction"),
        (encode_status(1, ErrorBit.RANGE), CorruptReply, r"short reply .* with error range"),
    ],
)
def test_read_failures(reply, exc, match):
    bus = ServoBus(FakeTransport(reply))
    with pytest.raises(exc, match=match) as info:
        bus.read(1, ax12.PRESENT_POSITION, 2)
    assert info.value.servo_id == 1
    stats = bus.stats_for(1)
    assert stats.ok == 0 and stats.no_reply + stats.corrupt == 1


def test_instruction_rejected_is_a_corrupt_reply_carrying_the_error():
    bus = ServoBus(FakeTransport(encode_status(1, ErrorBit.INSTRUCTION | ErrorBit.OVERLOAD)))
    with pytest.raises(CorruptReply) as info:
        bus.write(1, ax12.LED, b"\x01")
    assert isinstance(info.value, InstructionRejected)
    assert info.value.error == ErrorBit.INSTRUCTION | ErrorBit.OVERLOAD


def test_read_state():
    fake = FakeTransport(encode_status(1, 0, STATE), encode_status(1, 0, bytes((0x00, 0x04, 0, 0, 0, 0))))
    bus = ServoBus(fake)
    assert bus.read_state(1) == ServoState(512, 1040, 32, ErrorBit(0))
    with pytest.raises(CorruptReply, match=r"bad value.*present position 1024"):
        bus.read_state(1)
    stats = bus.stats_for(1)
    assert (stats.ok, stats.corrupt) == (1, 1)


def test_port_lost_propagates():
    bus = ServoBus(FakeTransport(PortLost("serial port '/dev/ttyUSB0' lost")))
    with pytest.raises(PortLost):
        bus.read_state(1)


def test_write_reply_rules():
    fake = FakeTransport(encode_status(1, 0), encode_status(1, ErrorBit.ANGLE_LIMIT))
    bus = ServoBus(fake)
    assert bus.write(1, ax12.LED, b"\x01").ok
    assert bus.write(1, ax12.GOAL_POSITION, ax12.goal_bytes(0)).error == ErrorBit.ANGLE_LIMIT
    assert bus.write(1, ax12.LED, b"\x00", expect_reply=False) is None
    assert bus.write(protocol.BROADCAST_ID, ax12.TORQUE_ENABLE, b"\x01") is None
    bus.set_status_return_level_known(2, 1)
    assert bus.write(2, ax12.LED, b"\x01") is None
    assert fake.sent == [
        protocol.write(1, ax12.LED, b"\x00"),
        protocol.write(254, ax12.TORQUE_ENABLE, b"\x01"),
        protocol.write(2, ax12.LED, b"\x01"),
    ]
    bus.set_status_return_level_known(3, 0)
    with pytest.raises(BusError, match="status return level 0"):
        bus.read(3, 0, 2)
    with pytest.raises(ValueError, match="0, 1 or 2"):
        bus.set_status_return_level_known(3, 3)


def test_return_delay_knowledge_sets_the_deadline():
    fake = FakeTransport(encode_status(1, 0), encode_status(1, 0), encode_status(1, 0, b"\x00\x00"))
    bus = ServoBus(fake)
    bus.write(1, ax12.RETURN_DELAY_TIME, b"\x00")
    assert fake.transactions[0][2] == 0.0005  # the reply to this write may still use the old delay
    assert bus.return_delay(1) == 0.0
    bus.set_return_delay_known(1, 0.0001)
    bus.ping(1)
    assert fake.transactions[1][2] == 0.0001
    assert bus.return_delay(2) == 0.0005
    with pytest.raises(ValueError, match="return delay"):
        bus.set_return_delay_known(1, 0.01)


def test_status_return_level_write_tolerates_missing_reply():
    bus = ServoBus(FakeTransport(b""))
    assert bus.write(1, ax12.STATUS_RETURN_LEVEL, b"\x01") is None
    assert bus.status_return_level(1) == 1


def test_sync_write_and_action():
    fake = FakeTransport()
    bus = ServoBus(fake)
    goals = {1: ax12.goal_bytes(512, 100), 2: ax12.goal_bytes(600, 100)}
    bus.sync_write(ax12.GOAL_POSITION, goals)
    assert bus.action() is None
    assert fake.sent == [protocol.sync_write(30, 4, goals), protocol.action()]
    assert fake.transactions == []
    with pytest.raises(ValueError, match="at least one servo"):
        bus.sync_write(30, {})
    with pytest.raises(ValueError, match="expected 4"):
        bus.sync_write(30, {1: b"\x00\x00\x00\x00", 2: b"\x00"})


def test_reg_write_then_action():
    fake = FakeTransport(encode_status(1, 0))
    bus = ServoBus(fake)
    assert bus.reg_write(1, ax12.GOAL_POSITION, ax12.goal_bytes(700)).ok
    bus.action()
    assert fake.transactions[0][0] == protocol.reg_write(1, 30, b"\xbc\x02")


def test_scan_retries_corrupt_replies():
    fake = FakeTransport(
        encode_status(1, 0),  # 1 answers
        b"",  # 2 is absent
        encode_status(3, 0)[:-1] + b"\x00",  # 3 garbled once, then fine
        encode_status(3, 0),
        encode_status(5, 0),  # 4 answered as 5 twice: never valid
        encode_status(5, 0),
    )
    bus = ServoBus(fake)
    assert bus.scan([1, 2, 3, 4]) == [1, 3]
    assert bus.stats[4].corrupt == 2


# --- against servos on a pty -------------------------------------------------------------------------


def test_bus_on_pty(tmp_path):
    chain = PtyChain(tmp_path / "ttyBHR", ids=[1, 2, 4], behaviour=Behaviour(bad_checksum={4}))
    transport = SerialTransport(chain.url)
    try:
        transport.open()
        bus = ServoBus(transport)
        assert bus.scan(range(1, 6)) == [1, 2]
        assert bus.read(1, ax12.MODEL_NUMBER, 2).u16() == ax12.MODEL_NUMBER_AX12A
        assert bus.read_state(2) == ServoState(512, 0, 0, ErrorBit(0))
        bus.sync_write(ax12.GOAL_POSITION, {1: ax12.goal_bytes(300), 2: ax12.goal_bytes(700)})
        assert bus.read(2, ax12.GOAL_POSITION, 2).u16() == 700
        assert bus.write(1, ax12.GOAL_POSITION, ax12.goal_bytes(400)).ok
        assert bus.read(1, ax12.GOAL_POSITION, 2).u16() == 400
        with pytest.raises(CorruptReply, match="BadChecksum"):
            bus.read(4, ax12.PRESENT_POSITION, 2)
        with pytest.raises(NoReply):
            bus.read(3, ax12.PRESENT_POSITION, 2)
        assert bus.stats[1].ok >= 3 and bus.stats[4].corrupt >= 1
    finally:
        transport.close()
        chain.close()
