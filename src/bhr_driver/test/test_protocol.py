"""Protocol 1.0 codec, byte for byte against the AX-12A e-Manual examples, plus round-trip properties."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bhr_driver import protocol
from bhr_driver.protocol import (
    BadChecksum,
    BadHeader,
    BadLength,
    ErrorBit,
    Instruction,
    ProtocolError,
    StatusPacket,
    StatusParser,
    WrongId,
)


def h(text: str) -> bytes:
    return bytes.fromhex(text)


# --- e-Manual examples -------------------------------------------------------------------------------


def test_ping_example():
    assert protocol.ping(1) == h("FF FF 01 02 01 FB")
    status = protocol.parse_status(h("FF FF 01 02 00 FC"), expected_id=1, expected_params=0)
    assert status == StatusPacket(1, ErrorBit(0), b"")
    assert status.ok and status.executed


def test_read_temperature_example():
    assert protocol.read(1, 0x2B, 1) == h("FF FF 01 04 02 2B 01 CC")
    status = protocol.parse_status(h("FF FF 01 03 00 20 DB"), expected_id=1, expected_params=1)
    assert status.u8() == 32  # degrees C


def test_write_broadcast_id_example():
    assert protocol.write(protocol.BROADCAST_ID, 3, b"\x01") == h("FF FF FE 04 03 03 01 F6")


def test_led_on_example():
    assert protocol.write(1, 0x19, b"\x01") == h("FF FF 01 04 03 19 01 DD")


def test_reset_example():
    assert protocol.reset(0) == h("FF FF 00 02 06 F7")


def test_sync_write_example():
    data = {
        0: bytes((0x10, 0x00, 0x50, 0x01)),
        1: bytes((0x20, 0x02, 0x60, 0x03)),
        2: bytes((0x30, 0x00, 0x70, 0x01)),
        3: bytes((0x20, 0x02, 0x80, 0x03)),
    }
    expected = h("FF FF FE 18 83 1E 04 00 10 00 50 01 01 20 02 60 03 02 30 00 70 01 03 20 02 80 03 12")
    assert protocol.sync_write(0x1E, 4, data) == expected


def test_other_encoders():
    assert protocol.action() == h("FF FF FE 02 05 FA")
    assert protocol.reg_write(1, 0x1E, b"\x00\x02") == protocol.instruction_packet(
        1, Instruction.REG_WRITE, b"\x1e\x00\x02"
    )
    assert protocol.checksum(h("01 02 01")) == 0xFB


def test_instruction_codes():
    assert [int(i) for i in Instruction] == [1, 2, 3, 4, 5, 6, 0x83]


def test_error_names():
    assert protocol.error_names(0) == []
    assert protocol.error_names(ErrorBit.OVERLOAD | ErrorBit.ANGLE_LIMIT) == ["angle_limit", "overload"]
    assert protocol.error_names(0x7F) == [
        "input_voltage",
        "angle_limit",
        "overheating",
        "range",
        "checksum",
        "overload",
        "instruction",
    ]
    status = StatusPacket(1, ErrorBit.INSTRUCTION, b"")
    assert not status.executed and status.error_names == ["instruction"]
    assert StatusPacket(1, ErrorBit.OVERHEATING).executed


# --- validation ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: protocol.ping(254), "broadcast is not allowed"),
        (lambda: protocol.ping(-1), "servo id"),
        (lambda: protocol.read(1, 256, 1), "address"),
        (lambda: protocol.read(1, 0, 0), "read length"),
        (lambda: protocol.read(1, 0, 254), "read length"),
        (lambda: protocol.write(255, 0, b"\x00"), "servo id"),
        (lambda: protocol.write(1, 0, b""), "at least one data byte"),
        (lambda: protocol.write(1, 0, bytes(253)), "too long"),
        (lambda: protocol.sync_write(30, 2, {}), "at least one servo"),
        (lambda: protocol.sync_write(30, 2, {254: b"\x00\x00"}), "servo id"),
        (lambda: protocol.sync_write(30, 2, {1: b"\x00\x00", 2: b"\x00"}), "id 2 is 1 bytes, expected 2"),
        (lambda: protocol.sync_write(30, 4, {i: bytes(4) for i in range(51)}), "too long"),
        (lambda: protocol.status_length(-1), "parameters"),
    ],
)
def test_encoders_validate(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_sync_write_largest_packet_fits():
    packet = protocol.sync_write(30, 4, {i: bytes(4) for i in range(50)})
    assert packet[3] == 254 and len(packet) == 258


# --- parse_status errors ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("buf", "kwargs", "exc", "match"),
    [
        (h("FF FE 01 02 00 FC"), {}, BadHeader, "FF FF"),
        (h("FF FF FF 02 00 FC"), {}, BadHeader, "id byte"),
        (h("FF FF 01 02 00"), {}, BadLength, "too short"),
        (h("FF FF 01 03 00 20 DB 00"), {}, BadLength, "LEN field 3"),
        (h("FF FF 01 01 00 FD"), {}, BadLength, "minimum is 2"),
        (h("FF FF 01 03 00 20 DB"), {"expected_params": 6}, BadLength, "expected 6"),
        (h("FF FF 01 03 00 20 DC"), {}, BadChecksum, "computed 0xdb"),
        (h("FF FF 01 02 00 FC"), {"expected_id": 2}, WrongId, "from id 1, expected id 2"),
    ],
)
def test_parse_status_errors(buf, kwargs, exc, match):
    with pytest.raises(exc, match=match) as info:
        protocol.parse_status(buf, **kwargs)
    assert isinstance(info.value, ProtocolError)


# --- properties ---------------------------------------------------------------------------------------

status_packets = st.builds(
    StatusPacket,
    id=st.integers(0, protocol.MAX_ID),
    error=st.integers(0, 0x7F).map(ErrorBit),
    params=st.binary(max_size=12),
)


@given(status_packets)
def test_status_round_trip(packet):
    raw = packet.to_bytes()
    assert len(raw) == protocol.status_length(len(packet.params))
    assert protocol.parse_status(raw, packet.id, len(packet.params)) == packet


@given(status_packets, st.data())
def test_any_single_flipped_byte_is_detected(packet, data):
    raw = bytearray(packet.to_bytes())
    index = data.draw(st.integers(0, len(raw) - 1))
    raw[index] ^= data.draw(st.integers(1, 255))
    with pytest.raises(ProtocolError):
        protocol.parse_status(bytes(raw), packet.id, len(packet.params))


@given(st.lists(status_packets, min_size=1, max_size=5), st.data())
def test_stream_parser_finds_packets_between_garbage(packets, data):
    stream = bytearray()
    for packet in packets:
        # Garbage never containing FF cannot fake a header; the packets must all come out.
        stream += data.draw(st.binary(max_size=8)).replace(b"\xff", b"\x00")
        stream += packet.to_bytes()
    parser = StatusParser()
    found = []
    cut = 0
    while cut < len(stream):
        step = data.draw(st.integers(1, 9))  # arrive in arbitrary chunks
        found += parser.feed(bytes(stream[cut : cut + step]))
        cut += step
    assert found == packets
    assert parser.pending == 0


def test_stream_parser_resynchronises_after_bad_checksum():
    good = protocol.encode_status(1, 0, b"\x20")
    bad = bytearray(protocol.encode_status(2, 0, b"\x10\x00"))
    bad[-1] ^= 0x01
    parser = StatusParser()
    assert parser.feed(b"\xff\xff\xff" + bytes(bad) + good) == [StatusPacket(1, ErrorBit(0), b"\x20")]
    assert parser.bad_checksums == 1


def test_stream_parser_rejects_lengths_above_max():
    parser = StatusParser(max_params=6)
    good = protocol.encode_status(3, 0, bytes(6))
    # A corrupted LEN of 200 is dropped at once instead of waiting for 204 bytes.
    assert parser.feed(h("FF FF 01 C8 00") + good) == [StatusPacket(3, ErrorBit(0), bytes(6))]


def test_stream_parser_keeps_split_header():
    parser = StatusParser()
    raw = protocol.encode_status(5, 0)
    assert parser.feed(b"\x00\x12" + raw[:1]) == []
    assert parser.feed(raw[1:]) == [StatusPacket(5, ErrorBit(0))]
