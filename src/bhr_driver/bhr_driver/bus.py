"""Dynamixel bus client the driver node uses: PING/READ/WRITE/SYNC_WRITE with replies checked and counted.

It sits on a transport (:class:`bhr_driver.transport.SerialTransport`, or any object with the same
interface) and turns every failure into one specific exception: :class:`NoReply`, :class:`CorruptReply`
(with :class:`InstructionRejected` for a servo that refused the packet), or the transport's
:class:`~bhr_driver.transport.PortLost`, which propagates unchanged so the caller can reconnect.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import NamedTuple

from bhr_driver import ax12, protocol
from bhr_driver.protocol import BROADCAST_ID, NO_ERROR, NOT_EXECUTED, ErrorBit, ProtocolError, StatusPacket
from bhr_driver.transport import ReplyTimeout, Transport


class BusError(Exception):
    """A servo transaction failed.

    Attributes
    ----------
    servo_id : int
        The servo addressed.
    """

    def __init__(self, servo_id: int, message: str) -> None:
        super().__init__(message)
        self.servo_id = servo_id


class NoReply(BusError):  # noqa: N818 - the name is the interface other modules use
    """Nothing came back before the reply deadline."""


class CorruptReply(BusError):  # noqa: N818 - the name is the interface other modules use
    """A reply came back but cannot be trusted: truncated, bad header/length/checksum, wrong id, bad value."""


class InstructionRejected(CorruptReply):
    """The servo answered with the checksum or instruction error bit: it did not execute the instruction.

    Attributes
    ----------
    error : ErrorBit
        The reply's error byte.
    """

    def __init__(self, servo_id: int, message: str, error: ErrorBit) -> None:
        super().__init__(servo_id, message)
        self.error = error


@dataclass
class ServoStats:
    """Per-servo transaction counters for diagnostics.

    Attributes
    ----------
    ok : int
        Valid replies (including ones carrying alarm bits).
    no_reply : int
        Transactions with no reply at all.
    corrupt : int
        Replies rejected (CorruptReply, including InstructionRejected).
    alarms : int
        Valid replies whose error byte had alarm bits (overload, angle limit, overheating, voltage, range).
    last_error : ErrorBit
        The most recent non-zero error byte seen.
    """

    ok: int = 0
    no_reply: int = 0
    corrupt: int = 0
    alarms: int = 0
    last_error: ErrorBit = NO_ERROR


class ServoState(NamedTuple):
    """Raw result of READ(36, 6): convert with :mod:`bhr_driver.ax12`."""

    position: int
    """Present position, ticks 0..1023."""
    speed_raw: int
    """Present speed register, 0..2047 (bit 10 = CW)."""
    load_raw: int
    """Present load register, 0..2047 (bit 10 = CW)."""
    error: ErrorBit
    """Alarm bits of the reply (0 when all is well)."""


class ServoBus:
    """Client for a chain of Protocol 1.0 servos on one transport.

    Parameters
    ----------
    transport : Transport
        An open-able transport; the bus never opens or closes it.
    default_return_delay_s : float
        Return delay assumed for servos whose delay has not been declared with
        :meth:`set_return_delay_known`: the AX-12A factory setting, 0.5 ms, so that an unconfigured servo
        is not mistaken for a missing one.

    Notes
    -----
    One caller at a time (the transport serialises I/O, the counters here are not locked).
    """

    def __init__(self, transport: Transport, default_return_delay_s: float = 0.0005) -> None:
        if default_return_delay_s < 0:
            raise ValueError(f"default_return_delay_s must be >= 0, got {default_return_delay_s}")
        self.transport = transport
        self.default_return_delay_s = float(default_return_delay_s)
        self._return_delay: dict[int, float] = {}
        self._status_level: dict[int, int] = {}
        self._stats: dict[int, ServoStats] = {}

    # --- knowledge about servos ----------------------------------------------------------------------

    def set_return_delay_known(self, servo_id: int, seconds: float) -> None:
        """Declare a servo's return delay (e.g. after writing RETURN_DELAY_TIME); used in its deadlines."""
        if not 0.0 <= seconds <= 254 * ax12.RETURN_DELAY_UNIT_S + 1e-9:
            raise ValueError(f"return delay must be 0..0.508 ms, got {seconds} s")
        self._return_delay[servo_id] = float(seconds)

    def return_delay(self, servo_id: int) -> float:
        """The return delay used for a servo's reply deadline, seconds."""
        return self._return_delay.get(servo_id, self.default_return_delay_s)

    def set_status_return_level_known(self, servo_id: int, level: int) -> None:
        """Declare a servo's status return level: 0 = only PING answers, 1 = PING and READ, 2 = all."""
        if level not in (0, 1, 2):
            raise ValueError(f"status return level must be 0, 1 or 2, got {level!r}")
        self._status_level[servo_id] = level

    def status_return_level(self, servo_id: int) -> int:
        """The status return level assumed for a servo (2, the factory setting, unless declared)."""
        return self._status_level.get(servo_id, ax12.STATUS_RETURN_ALL)

    # --- statistics ----------------------------------------------------------------------------------

    @property
    def stats(self) -> dict[int, ServoStats]:
        """Counters per servo id (ids only pinged without answer are not listed)."""
        return self._stats

    def stats_for(self, servo_id: int) -> ServoStats:
        """Counters of one servo (created empty if needed)."""
        return self._stats.setdefault(servo_id, ServoStats())

    def reset_stats(self) -> None:
        """Forget all counters."""
        self._stats.clear()

    # --- core transaction ----------------------------------------------------------------------------

    def _transact(self, servo_id: int, packet: bytes, n_params: int, track: bool = True) -> StatusPacket:
        reply_len = protocol.status_length(n_params)
        stats = self.stats_for(servo_id) if track else None
        try:
            raw = self.transport.transact(packet, reply_len, self.return_delay(servo_id))
        except ReplyTimeout as exc:
            if not exc.partial:
                if stats is not None:
                    stats.no_reply += 1
                raise NoReply(
                    servo_id, f"servo {servo_id}: no reply within the deadline ({reply_len} bytes expected)"
                ) from exc
            raise self._short_reply_error(servo_id, exc.partial, reply_len) from exc
        try:
            status = protocol.parse_status(raw, expected_id=servo_id, expected_params=n_params)
        except ProtocolError as exc:
            self._count_corrupt(servo_id)
            raise CorruptReply(servo_id, f"servo {servo_id}: {type(exc).__name__}: {exc}") from exc
        self._check_executed(servo_id, status)
        return status

    def _count_corrupt(self, servo_id: int) -> None:
        self.stats_for(servo_id).corrupt += 1

    def _short_reply_error(self, servo_id: int, partial: bytes, reply_len: int) -> CorruptReply:
        self._count_corrupt(servo_id)
        # A servo that refuses an instruction may answer with an error status and no parameters: report
        # that error rather than a bare "truncated".
        try:
            status = protocol.parse_status(partial, expected_id=servo_id)
        except ProtocolError:
            status = None
        if status is not None and status.error:
            names = ", ".join(status.error_names)
            message = f"servo {servo_id}: short reply ({len(partial)} of {reply_len} bytes) with error {names}"
            if status.error & NOT_EXECUTED:
                return InstructionRejected(servo_id, message + ": instruction not executed", status.error)
            return CorruptReply(servo_id, message)
        return CorruptReply(
            servo_id,
            f"servo {servo_id}: truncated reply, {len(partial)} of {reply_len} bytes: {partial.hex(' ')}",
        )

    def _check_executed(self, servo_id: int, status: StatusPacket) -> None:
        stats = self.stats_for(servo_id)
        if status.error:
            stats.last_error = status.error
        if not status.executed:
            stats.corrupt += 1
            which = " and ".join(n for n in status.error_names if n in ("checksum", "instruction"))
            raise InstructionRejected(
                servo_id,
                f"servo {servo_id} rejected the instruction ({which} error, error byte "
                f"{int(status.error):#04x}: {', '.join(status.error_names)}): not executed",
                status.error,
            )
        stats.ok += 1
        if status.error:
            stats.alarms += 1

    # --- instructions --------------------------------------------------------------------------------

    def ping(self, servo_id: int) -> StatusPacket | None:
        """PING a servo (it answers whatever its status return level).

        Returns
        -------
        StatusPacket or None
            The reply, or None when nothing came back before the deadline.

        Raises
        ------
        CorruptReply
            If something came back but it is not a valid reply from ``servo_id``.
        PortLost
            From the transport.
        """
        packet = protocol.ping(servo_id)
        try:
            return self._transact(servo_id, packet, 0, track=servo_id in self._stats)
        except NoReply:
            return None

    def read(self, servo_id: int, address: int, length: int) -> StatusPacket:
        """READ ``length`` bytes of the control table from ``address``.

        Returns
        -------
        StatusPacket
            ``params`` holds the bytes read; ``error`` may carry alarm bits for the caller to report.

        Raises
        ------
        NoReply, CorruptReply, InstructionRejected
            See the module docstring.
        BusError
            If the servo is known to have status return level 0 (it never answers READ).
        PortLost
            From the transport.
        """
        if self.status_return_level(servo_id) == ax12.STATUS_RETURN_NONE:
            raise BusError(servo_id, f"servo {servo_id} has status return level 0: it does not answer READ")
        return self._transact(servo_id, protocol.read(servo_id, address, length), length)

    def read_state(self, servo_id: int) -> ServoState:
        """READ(36, 6): present position, speed and load, range-checked.

        Raises
        ------
        CorruptReply
            Also when a value is out of its register's range (a second guard after the checksum).
        NoReply, InstructionRejected, PortLost
            As :meth:`read`.
        """
        status = self.read(servo_id, ax12.STATE_ADDRESS, ax12.STATE_LENGTH)
        try:
            position, speed, load = ax12.decode_state(status.params)
        except ValueError as exc:
            stats = self.stats_for(servo_id)
            stats.ok -= 1  # it was counted as valid before the values were checked
            stats.corrupt += 1
            raise CorruptReply(servo_id, f"servo {servo_id}: bad value in state reply: {exc}") from exc
        return ServoState(position, speed, load, status.error)

    def _expects_reply(self, servo_id: int, expect_reply: bool) -> bool:
        return (
            expect_reply and servo_id != BROADCAST_ID and self.status_return_level(servo_id) >= ax12.STATUS_RETURN_ALL
        )

    def _write_like(
        self, packet: bytes, servo_id: int, address: int, data: bytes, expect_reply: bool
    ) -> StatusPacket | None:
        covers = range(address, address + len(data))
        new_delay = None
        if ax12.RETURN_DELAY_TIME in covers:
            new_delay = ax12.return_delay_from_register(data[ax12.RETURN_DELAY_TIME - address])
        new_level = data[ax12.STATUS_RETURN_LEVEL - address] if ax12.STATUS_RETURN_LEVEL in covers else None
        if not self._expects_reply(servo_id, expect_reply):
            self.transport.send(packet)
            status = None
        else:
            old_delay = self.return_delay(servo_id)
            if new_delay is not None:
                # The reply to this very write may come with the old or the new delay: wait for the longer.
                self._return_delay[servo_id] = max(old_delay, new_delay)
            try:
                status = self._transact(servo_id, packet, 0)
            except NoReply:
                self._return_delay[servo_id] = old_delay
                if new_level is None:
                    raise
                status = None  # the new status return level may already suppress this reply
            except BusError:
                self._return_delay[servo_id] = old_delay
                raise
        # The write went out (and was not rejected): keep the deadlines in step with the servo.
        if packet[4] == protocol.Instruction.WRITE:
            targets = list(self._stats) if servo_id == BROADCAST_ID else [servo_id]
            for target in targets:
                if new_delay is not None:
                    self._return_delay[target] = new_delay
                if new_level is not None and new_level in (0, 1, 2):
                    self._status_level[target] = new_level
        return status

    def write(self, servo_id: int, address: int, data: bytes, expect_reply: bool = True) -> StatusPacket | None:
        """WRITE ``data`` to the control table at ``address``.

        A write to RETURN_DELAY_TIME or STATUS_RETURN_LEVEL updates what the bus assumes about the servo
        (for a broadcast write: about every servo it has counters for).

        Parameters
        ----------
        servo_id : int
            0..253, or 254 (broadcast: never answered).
        address : int
            Control table address.
        data : bytes
            Bytes to write (words little-endian, see :func:`bhr_driver.ax12.u16_bytes`).
        expect_reply : bool
            False to not wait for a status; also no wait when the servo's status return level is below 2.

        Returns
        -------
        StatusPacket or None
            The status (its ``error`` may carry alarm bits), or None when no reply was expected.

        Raises
        ------
        NoReply, CorruptReply, InstructionRejected, PortLost
        """
        packet = protocol.write(servo_id, address, data)
        return self._write_like(packet, servo_id, address, bytes(data), expect_reply)

    def reg_write(self, servo_id: int, address: int, data: bytes, expect_reply: bool = True) -> StatusPacket | None:
        """REG_WRITE: like :meth:`write`, but the servo waits for :meth:`action` to apply it."""
        packet = protocol.reg_write(servo_id, address, data)
        return self._write_like(packet, servo_id, address, bytes(data), expect_reply)

    def action(self, servo_id: int = BROADCAST_ID, expect_reply: bool = True) -> StatusPacket | None:
        """ACTION: apply registered writes (broadcast by default, which is never answered)."""
        packet = protocol.action(servo_id)
        if not self._expects_reply(servo_id, expect_reply):
            self.transport.send(packet)
            return None
        return self._transact(servo_id, packet, 0)

    def sync_write(self, address: int, data: Mapping[int, bytes]) -> None:
        """SYNC_WRITE the same-size ``data`` per servo id at ``address`` in one broadcast packet (no reply).

        Raises
        ------
        ValueError
            On an empty mapping, unequal data lengths, a bad id, or a packet longer than LEN 255.
        PortLost
            From the transport.
        """
        if not data:
            raise ValueError("sync_write needs at least one servo")
        length = len(next(iter(data.values())))
        self.transport.send(protocol.sync_write(address, length, data))

    def scan(self, ids: Iterable[int], retries: int = 1) -> list[int]:
        """PING each id and return those that answer validly, in the order given.

        A corrupt reply (e.g. two servos sharing an id and colliding) is retried ``retries`` times; an id
        that never gives a valid reply is left out (its corrupt count shows why).
        """
        found = []
        for servo_id in ids:
            for _ in range(1 + retries):
                try:
                    status = self.ping(servo_id)
                except CorruptReply:
                    continue
                if status is not None:
                    found.append(servo_id)
                break
        return found
