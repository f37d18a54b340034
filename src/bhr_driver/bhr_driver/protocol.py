"""Dynamixel Protocol 1.0 packet codec: pure encode/decode of instruction and status packets, no I/O.

Packet layout (Dynamixel Protocol 1.0, as used by the AX-12A):

* instruction packet ``FF FF ID LEN INSTR P1..PN CHK`` with ``LEN = N + 2``;
* status packet ``FF FF ID LEN ERR P1..PN CHK`` with ``LEN = N + 2``;
* ``CHK = ~(ID + LEN + INSTR/ERR + sum(P)) & 0xFF``.

Everything here works on ``bytes``; the serial layer (:mod:`bhr_driver.transport`) and the bus client
(:mod:`bhr_driver.bus`) sit on top of it.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

HEADER = b"\xff\xff"
BROADCAST_ID = 0xFE
MAX_ID = 253
"""Highest unicast id; 254 (0xFE) is the broadcast id and 255 cannot be an id (it is the header byte)."""
MAX_LENGTH_FIELD = 255
STATUS_OVERHEAD = 6
"""Bytes of a status packet besides its parameters: two header bytes, id, length, error, checksum."""
MAX_READ_LENGTH = MAX_LENGTH_FIELD - 2
"""Most bytes one READ can return: the status LEN field (params + 2) must fit in a byte."""


class Instruction(enum.IntEnum):
    """Protocol 1.0 instruction codes."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    RESET = 0x06
    SYNC_WRITE = 0x83


class ErrorBit(enum.IntFlag):
    """Bits of the status packet's error byte."""

    INPUT_VOLTAGE = 1 << 0
    ANGLE_LIMIT = 1 << 1
    OVERHEATING = 1 << 2
    RANGE = 1 << 3
    CHECKSUM = 1 << 4
    OVERLOAD = 1 << 5
    INSTRUCTION = 1 << 6


NO_ERROR = ErrorBit(0)
NOT_EXECUTED = ErrorBit.CHECKSUM | ErrorBit.INSTRUCTION
"""Error bits meaning the servo rejected the instruction packet and did not execute it."""

_ERROR_NAMES = {
    ErrorBit.INPUT_VOLTAGE: "input_voltage",
    ErrorBit.ANGLE_LIMIT: "angle_limit",
    ErrorBit.OVERHEATING: "overheating",
    ErrorBit.RANGE: "range",
    ErrorBit.CHECKSUM: "checksum",
    ErrorBit.OVERLOAD: "overload",
    ErrorBit.INSTRUCTION: "instruction",
}


def error_names(error: int) -> list[str]:
    """Names of the error bits set in a status error byte, lowest bit first.

    Parameters
    ----------
    error : int
        The error byte (0..255). Bit 7 is unused by the AX-12A; if set it is reported as ``"bit7"``.

    Returns
    -------
    list of str
        For example ``["angle_limit", "overload"]``; empty when no bit is set.
    """
    names = [name for bit, name in _ERROR_NAMES.items() if error & bit]
    if error & 0x80:
        names.append("bit7")
    return names


# --- exceptions -------------------------------------------------------------------------------------


class ProtocolError(Exception):
    """A status packet that is not a well-formed reply."""


class BadHeader(ProtocolError):  # noqa: N818 - the name is the interface other modules use
    """The packet does not start with ``FF FF`` followed by a valid id."""


class BadChecksum(ProtocolError):  # noqa: N818 - the name is the interface other modules use
    """The checksum byte does not match the packet contents."""


class BadLength(ProtocolError):  # noqa: N818 - the name is the interface other modules use
    """The LEN field, the buffer size and the expected parameter count disagree."""


class WrongId(ProtocolError):  # noqa: N818 - the name is the interface other modules use
    """A well-formed status packet from another servo than the one addressed."""


# --- encoding ---------------------------------------------------------------------------------------


def checksum(body: Iterable[int]) -> int:
    """Protocol 1.0 checksum of a packet body.

    Parameters
    ----------
    body : iterable of int
        The bytes from ID through the last parameter (header and checksum excluded).

    Returns
    -------
    int
        ``~sum(body) & 0xFF``.
    """
    return ~sum(body) & 0xFF


def _check_byte(name: str, value: int, low: int = 0, high: int = 255) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
        raise ValueError(f"{name} must be an integer in {low}..{high}, got {value!r}")


def _check_id(servo_id: int, allow_broadcast: bool) -> None:
    if allow_broadcast and servo_id == BROADCAST_ID:
        return
    hint = f" or {BROADCAST_ID} (broadcast)" if allow_broadcast else " (broadcast is not allowed here)"
    if not isinstance(servo_id, int) or isinstance(servo_id, bool) or not 0 <= servo_id <= MAX_ID:
        raise ValueError(f"servo id must be an integer in 0..{MAX_ID}{hint}, got {servo_id!r}")


def instruction_packet(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    """Encode any instruction packet.

    Parameters
    ----------
    servo_id : int
        Target id, 0..253, or 254 for broadcast.
    instruction : int
        Instruction code (see :class:`Instruction`).
    params : bytes
        Parameter bytes.

    Returns
    -------
    bytes
        ``FF FF ID LEN INSTR P1..PN CHK``.

    Raises
    ------
    ValueError
        If an argument is out of range or the packet would not fit the one-byte LEN field.
    """
    _check_id(servo_id, allow_broadcast=True)
    _check_byte("instruction", int(instruction))
    params = bytes(params)
    length = len(params) + 2
    if length > MAX_LENGTH_FIELD:
        raise ValueError(f"packet too long: LEN would be {length} (parameters {len(params)} + 2), the maximum is 255")
    body = bytes((servo_id, length, int(instruction))) + params
    return HEADER + body + bytes((checksum(body),))


def ping(servo_id: int) -> bytes:
    """Encode PING to one servo (0..253); the servo answers with an empty status packet."""
    _check_id(servo_id, allow_broadcast=False)
    return instruction_packet(servo_id, Instruction.PING)


def read(servo_id: int, address: int, length: int) -> bytes:
    """Encode READ of ``length`` bytes of the control table from ``address``.

    Parameters
    ----------
    servo_id : int
        Target id, 0..253 (a broadcast READ cannot be answered).
    address : int
        Start address, 0..255.
    length : int
        Number of bytes, 1..253 (the reply's LEN field must fit in a byte).

    Returns
    -------
    bytes
        The instruction packet; the reply is ``status_length(length)`` bytes long.
    """
    _check_id(servo_id, allow_broadcast=False)
    _check_byte("address", address)
    _check_byte("read length", length, 1, MAX_READ_LENGTH)
    return instruction_packet(servo_id, Instruction.READ, bytes((address, length)))


def _write_like(instruction: Instruction, servo_id: int, address: int, data: bytes) -> bytes:
    _check_id(servo_id, allow_broadcast=True)
    _check_byte("address", address)
    data = bytes(data)
    if not data:
        raise ValueError(f"{instruction.name} needs at least one data byte")
    return instruction_packet(servo_id, instruction, bytes((address,)) + data)


def write(servo_id: int, address: int, data: bytes) -> bytes:
    """Encode WRITE of ``data`` into the control table at ``address`` (id 0..253 or 254 broadcast)."""
    return _write_like(Instruction.WRITE, servo_id, address, data)


def reg_write(servo_id: int, address: int, data: bytes) -> bytes:
    """Encode REG_WRITE: like WRITE, but the servo holds the data until an ACTION arrives."""
    return _write_like(Instruction.REG_WRITE, servo_id, address, data)


def action(servo_id: int = BROADCAST_ID) -> bytes:
    """Encode ACTION, which executes registered REG_WRITEs; broadcast by default."""
    return instruction_packet(servo_id, Instruction.ACTION)


def reset(servo_id: int) -> bytes:
    """Encode RESET (factory defaults: id becomes 1, baud 57600). Use with care."""
    return instruction_packet(servo_id, Instruction.RESET)


def sync_write(address: int, length: int, data: Mapping[int, bytes]) -> bytes:
    """Encode SYNC_WRITE: the same ``length`` bytes at ``address`` on several servos in one broadcast packet.

    Parameters
    ----------
    address : int
        Start address, 0..255.
    length : int
        Bytes per servo, 1..255.
    data : mapping of int to bytes
        Per servo id (0..253) its ``length`` data bytes; written in the mapping's order.

    Returns
    -------
    bytes
        ``FF FF FE LEN 83 addr L id1 d1.. id2 d2.. CHK`` with ``LEN = (L + 1) * N + 4``. No servo replies.

    Raises
    ------
    ValueError
        On an empty mapping, an id outside 0..253, a data length different from ``length``, or a packet
        whose LEN would exceed 255.
    """
    _check_byte("address", address)
    _check_byte("sync_write length", length, 1, 255)
    if not data:
        raise ValueError("sync_write needs at least one servo")
    params = bytearray((address, length))
    for servo_id, values in data.items():
        _check_id(servo_id, allow_broadcast=False)
        values = bytes(values)
        if len(values) != length:
            raise ValueError(
                f"sync_write data for id {servo_id} is {len(values)} bytes, expected {length} "
                "(every servo must get the same number of bytes)"
            )
        params.append(servo_id)
        params += values
    packet_len = len(params) + 2
    if packet_len > MAX_LENGTH_FIELD:
        raise ValueError(
            f"sync_write packet too long: LEN would be {packet_len} for {len(data)} servos x "
            f"{length} bytes, the maximum is 255; split it"
        )
    return instruction_packet(BROADCAST_ID, Instruction.SYNC_WRITE, bytes(params))


# --- status packets ---------------------------------------------------------------------------------


def status_length(n_params: int) -> int:
    """Total bytes of a status packet carrying ``n_params`` parameter bytes (``n_params + 6``)."""
    if n_params < 0 or n_params > MAX_READ_LENGTH:
        raise ValueError(f"a status packet carries 0..{MAX_READ_LENGTH} parameters, got {n_params}")
    return n_params + STATUS_OVERHEAD


@dataclass(frozen=True)
class StatusPacket:
    """A decoded status packet.

    Attributes
    ----------
    id : int
        The replying servo's id.
    error : ErrorBit
        The error byte as flags (0 when all is well).
    params : bytes
        The parameter bytes (the data read, for a READ).
    """

    id: int
    error: ErrorBit
    params: bytes = b""

    @property
    def ok(self) -> bool:
        """True when no error bit is set."""
        return not self.error

    @property
    def executed(self) -> bool:
        """False when the servo reports it rejected the instruction (checksum or instruction error)."""
        return not self.error & NOT_EXECUTED

    @property
    def error_names(self) -> list[str]:
        """Names of the set error bits (see :func:`error_names`)."""
        return error_names(int(self.error))

    def u8(self, offset: int = 0) -> int:
        """One parameter byte."""
        return self.params[offset]

    def u16(self, offset: int = 0) -> int:
        """A little-endian 16-bit value starting at parameter ``offset`` (control-table word order)."""
        return self.params[offset] | (self.params[offset + 1] << 8)

    def to_bytes(self) -> bytes:
        """Encode this packet back to bytes (see :func:`encode_status`)."""
        return encode_status(self.id, int(self.error), self.params)


def encode_status(servo_id: int, error: int, params: bytes = b"") -> bytes:
    """Encode a status packet ``FF FF ID LEN ERR P1..PN CHK`` (what a servo sends back).

    Parameters
    ----------
    servo_id : int
        The replying servo's id, 0..253.
    error : int
        Error byte, 0..255.
    params : bytes
        Parameter bytes, at most 253.
    """
    _check_id(servo_id, allow_broadcast=False)
    _check_byte("error", int(error))
    params = bytes(params)
    if len(params) > MAX_READ_LENGTH:
        raise ValueError(f"a status packet carries at most {MAX_READ_LENGTH} parameters, got {len(params)}")
    body = bytes((servo_id, len(params) + 2, int(error))) + params
    return HEADER + body + bytes((checksum(body),))


def parse_status(buf: bytes, expected_id: int | None = None, expected_params: int | None = None) -> StatusPacket:
    """Decode exactly one status packet.

    Checks, in this order: header and id byte, length (LEN field against the buffer size and against
    ``expected_params``), checksum, then that the id is the one addressed. A corrupted id therefore shows
    as a bad checksum, while a valid reply from another servo shows as :class:`WrongId`.

    Parameters
    ----------
    buf : bytes
        The whole packet, header to checksum, nothing more.
    expected_id : int, optional
        The id that was addressed.
    expected_params : int, optional
        The number of parameter bytes expected (the READ length, 0 for PING/WRITE).

    Returns
    -------
    StatusPacket

    Raises
    ------
    BadHeader, BadLength, BadChecksum, WrongId
        Each a :class:`ProtocolError` whose message says what was wrong.
    """
    buf = bytes(buf)
    if len(buf) < STATUS_OVERHEAD:
        raise BadLength(f"status packet too short: {len(buf)} bytes, a status packet has at least 6")
    if buf[:2] != HEADER:
        raise BadHeader(f"status packet does not start with FF FF: starts with {buf[:2].hex(' ').upper()}")
    servo_id, length, error = buf[2], buf[3], buf[4]
    if servo_id > MAX_ID:
        raise BadHeader(f"status packet id byte is {servo_id:#04x}, not a servo id (0..{MAX_ID})")
    if length < 2:
        raise BadLength(f"status packet LEN field is {length}, the minimum is 2")
    if len(buf) != length + 4:
        raise BadLength(f"status packet LEN field {length} means {length + 4} bytes, but the buffer has {len(buf)}")
    if expected_params is not None and length - 2 != expected_params:
        raise BadLength(f"status packet carries {length - 2} parameters, expected {expected_params}")
    expected_chk = checksum(buf[2:-1])
    if buf[-1] != expected_chk:
        raise BadChecksum(f"status packet checksum is {buf[-1]:#04x}, computed {expected_chk:#04x}")
    if expected_id is not None and servo_id != expected_id:
        raise WrongId(f"status packet from id {servo_id}, expected id {expected_id}")
    return StatusPacket(servo_id, ErrorBit(error), buf[5:-1])


class StatusParser:
    """Incremental status-packet finder for a byte stream that may carry garbage.

    Feed it bytes as they arrive; it returns every complete, checksum-valid status packet. Bytes that
    cannot start a packet are dropped, and after a bad checksum it resynchronises on the next ``FF FF``
    after the false header, so one corrupted packet never swallows the valid ones that follow.

    Attributes
    ----------
    discarded : int
        Bytes dropped while searching for a header.
    bad_checksums : int
        Candidate packets rejected by their checksum.

    Parameters
    ----------
    max_params : int
        Largest parameter count accepted. A corrupted LEN byte would otherwise make the parser wait for
        up to 255 bytes before it can reject the packet; the driver knows its longest read and can pass it.
    """

    def __init__(self, max_params: int = MAX_READ_LENGTH) -> None:
        _check_byte("max_params", max_params, 0, MAX_READ_LENGTH)
        self._max_length = max_params + 2
        self._buf = bytearray()
        self.discarded = 0
        self.bad_checksums = 0

    @property
    def pending(self) -> int:
        """Bytes held back, waiting for the rest of a packet."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget any partial packet (e.g. after a timeout)."""
        self._buf.clear()

    def _drop(self, n: int) -> None:
        del self._buf[:n]
        self.discarded += n

    def feed(self, data: bytes) -> list[StatusPacket]:
        """Add received bytes; return the packets completed by them, in order."""
        self._buf += data
        packets: list[StatusPacket] = []
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # Keep a trailing FF: it may be the first half of the next header.
                keep = 1 if buf[-1:] == b"\xff" else 0
                self._drop(len(buf) - keep)
                return packets
            if start:
                self._drop(start)
            if len(buf) < 4:
                return packets
            servo_id, length = buf[2], buf[3]
            if servo_id > MAX_ID or not 2 <= length <= self._max_length:
                # FF FF FF ..: the real header may start one byte later; an invalid LEN cannot be a packet.
                self._drop(1)
                continue
            total = length + 4
            if len(buf) < total:
                return packets
            if buf[total - 1] != checksum(buf[2 : total - 1]):
                self.bad_checksums += 1
                self._drop(1)
                continue
            packets.append(StatusPacket(servo_id, ErrorBit(buf[4]), bytes(buf[5 : total - 1])))
            del buf[:total]
