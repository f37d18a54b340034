"""Serial I/O for the Dynamixel bus on pyserial: one packet out, a fixed-size reply back, before a deadline.

The transport frames by size and time only (contents: :mod:`bhr_driver.protocol`). It accepts anything
:func:`serial.serial_for_url` does: a device (``/dev/ttyUSB0``), a pty path, ``socket://host:port``,
``loop://``, or a registered handler such as the simulator's ``bhrsim://``. A transaction waits at most::

    (len(packet) + reply_len) * 10 / baud    # both packets on the wire, 10 bits per byte (8N1)
    + return_delay_s                         # the servo's programmed return delay
    + adapter_latency_s                      # USB adapter buffering (FTDI latency timer, default 5 ms)
    + reply_margin_s                         # servo processing and scheduling jitter

counted from when the read starts, right after the packet is handed to the OS. Reads block in pyserial
(select/poll), never spin. See docs/design.md, "Robot I/O".
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import serial

try:  # termios raises its own error type (not OSError) when a tty vanishes under tcflush.
    import termios

    _TERMIOS_ERRORS: tuple[type[BaseException], ...] = (termios.error,)
except ImportError:  # pragma: no cover - non-posix
    _TERMIOS_ERRORS = ()

_IO_ERRORS = (OSError, serial.SerialException, *_TERMIOS_ERRORS)

BITS_PER_BYTE = 10
"""8 data bits plus start and stop bit."""
_TIMEOUT_QUANTUM_S = 0.0005
"""Read timeouts are rounded up to this step so that transactions of similar size share one setting."""


class TransportError(Exception):
    """The serial port cannot be used (open failed, not open)."""


class PortLost(TransportError):  # noqa: N818 - the name is the interface other modules use
    """The port failed during I/O (device unplugged, EIO); it has been closed and marked disconnected."""


class ReplyTimeout(TransportError):  # noqa: N818 - the name is the interface other modules use
    """The reply did not arrive in full before the deadline.

    Attributes
    ----------
    partial : bytes
        The bytes that did arrive (possibly empty).
    expected : int
        The reply length that was waited for.
    """

    def __init__(self, message: str, partial: bytes, expected: int) -> None:
        super().__init__(message)
        self.partial = partial
        self.expected = expected


class Transport(Protocol):
    """What :class:`bhr_driver.bus.ServoBus` needs from a transport (a fake implements all of it)."""

    @property
    def is_open(self) -> bool: ...

    def open(self) -> None: ...

    def close(self) -> None: ...

    def ensure_open(self, now: float | None = None) -> bool: ...

    def transact(self, packet: bytes, reply_len: int, return_delay_s: float = 0.0) -> bytes: ...

    def send(self, packet: bytes) -> None: ...


@dataclass
class TransportStats:
    """Counters since the transport was created."""

    bytes_tx: int = 0
    bytes_rx: int = 0
    transactions: int = 0
    timeouts: int = 0
    port_losses: int = 0
    reopen_attempts: int = 0
    reopens: int = 0


class SerialTransport:
    """A Dynamixel half-duplex bus on a pyserial port.

    Parameters
    ----------
    url : str
        Device path or pyserial URL (``socket://127.0.0.1:PORT`` gets TCP_NODELAY after opening).
    baud : int
        Bus rate, bps.
    adapter_latency_s : float
        USB adapter latency added to every reply deadline (FTDI latency timer; 1 ms when tuned).
    reply_margin_s : float
        Extra slack added to every reply deadline.
    reconnect_min_s, reconnect_max_s : float
        Exponential backoff bounds between reopen attempts in :meth:`ensure_open`.
    clock : callable
        Monotonic clock, seconds, that schedules reopen attempts (injectable for tests). Reply deadlines
        always use :func:`time.monotonic`.

    Notes
    -----
    One caller at a time: a lock serialises open/close/transact/send, so a diagnostics thread may share
    the transport with the driver loop, but transactions never interleave.
    """

    def __init__(
        self,
        url: str,
        baud: int = 1_000_000,
        adapter_latency_s: float = 0.005,
        reply_margin_s: float = 0.002,
        reconnect_min_s: float = 0.05,
        reconnect_max_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not url:
            raise ValueError("serial port url must not be empty")
        if baud <= 0:
            raise ValueError(f"baud must be positive, got {baud}")
        for name, value in (
            ("adapter_latency_s", adapter_latency_s),
            ("reply_margin_s", reply_margin_s),
            ("reconnect_min_s", reconnect_min_s),
        ):
            if value < 0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        if reconnect_max_s < reconnect_min_s:
            raise ValueError(f"reconnect_max_s ({reconnect_max_s}) must be >= reconnect_min_s ({reconnect_min_s})")
        self.url = url
        self.baud = int(baud)
        self.adapter_latency_s = float(adapter_latency_s)
        self.reply_margin_s = float(reply_margin_s)
        self.reconnect_min_s = float(reconnect_min_s)
        self.reconnect_max_s = float(reconnect_max_s)
        self.stats = TransportStats()
        self._clock = clock
        self._lock = threading.RLock()
        self._port: serial.SerialBase | None = None
        self._timeout: float | None = None
        self._backoff_s = self.reconnect_min_s
        self._next_attempt = -float("inf")
        self.last_error: str | None = None

    # --- state ---------------------------------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        """True while the port is open and has not failed."""
        return self._port is not None

    def reply_deadline_s(self, packet_len: int, reply_len: int, return_delay_s: float = 0.0) -> float:
        """The reply deadline of a transaction, seconds (see the module docstring)."""
        wire = (packet_len + reply_len) * BITS_PER_BYTE / self.baud
        return wire + return_delay_s + self.adapter_latency_s + self.reply_margin_s

    # --- open / close --------------------------------------------------------------------------------

    def open(self) -> None:
        """Open the port (no-op when already open).

        Raises
        ------
        TransportError
            Naming the port and the cause when it cannot be opened.
        """
        with self._lock:
            if self._port is not None:
                return
            initial_timeout = self._quantize(self.reply_deadline_s(8, 12))
            try:
                port = serial.serial_for_url(
                    self.url,
                    baudrate=self.baud,
                    timeout=initial_timeout,
                    # A small packet that cannot be written within this time means a stuck adapter.
                    write_timeout=0.5,
                )
            except (ValueError, *_IO_ERRORS) as exc:
                self.last_error = f"cannot open serial port {self.url!r} at {self.baud} bps: {exc}"
                raise TransportError(self.last_error) from exc
            self._enable_nodelay(port)
            self._port = port
            self._timeout = initial_timeout
            self._backoff_s = self.reconnect_min_s
            self.last_error = None

    @staticmethod
    def _enable_nodelay(port: serial.SerialBase) -> None:
        # pyserial's socket:// handler leaves Nagle on, which holds small packets back for up to 40 ms
        # waiting for an ACK; a request/reply bus needs every packet sent at once.
        sock = getattr(port, "_socket", None)
        if isinstance(sock, socket.socket) and sock.family in (socket.AF_INET, socket.AF_INET6):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def close(self) -> None:
        """Close the port (idempotent); a later :meth:`open` or :meth:`ensure_open` reopens it."""
        with self._lock:
            self._close_port()

    def _close_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            # Closing a vanished device may fail; it is gone either way.
            with contextlib.suppress(*_IO_ERRORS):
                port.close()

    def _lose_port(self, exc: BaseException, during: str) -> PortLost:
        self._close_port()
        self.stats.port_losses += 1
        self._backoff_s = self.reconnect_min_s
        self._next_attempt = self._clock()  # first reopen attempt may happen immediately
        self.last_error = f"serial port {self.url!r} lost during {during}: {exc}"
        return PortLost(self.last_error)

    def ensure_open(self, now: float | None = None) -> bool:
        """Make sure the port is open, reopening it with exponential backoff; never raises.

        Parameters
        ----------
        now : float, optional
            Current time on the transport's clock (defaults to the clock itself).

        Returns
        -------
        bool
            Whether the port is open after the call. When closed and the backoff has not elapsed, no
            attempt is made; each failed attempt doubles the wait, from ``reconnect_min_s`` up to
            ``reconnect_max_s``.
        """
        with self._lock:
            if self._port is not None:
                return True
            now = self._clock() if now is None else now
            if now < self._next_attempt:
                return False
            self.stats.reopen_attempts += 1
            try:
                self.open()
            except TransportError:
                self._next_attempt = now + self._backoff_s
                self._backoff_s = min(self._backoff_s * 2.0, self.reconnect_max_s)
                return False
            self.stats.reopens += 1
            return True

    @property
    def next_reopen_at(self) -> float:
        """Clock time from which :meth:`ensure_open` will try to reopen a closed port."""
        return self._next_attempt

    # --- I/O -----------------------------------------------------------------------------------------

    @staticmethod
    def _quantize(seconds: float) -> float:
        steps = -(-seconds // _TIMEOUT_QUANTUM_S)  # ceil, so the quantised timeout is never shorter
        return max(steps, 1.0) * _TIMEOUT_QUANTUM_S

    def _port_or_raise(self) -> serial.SerialBase:
        if self._port is None:
            raise PortLost(
                f"serial port {self.url!r} is not open" + (f" ({self.last_error})" if self.last_error else "")
            )
        return self._port

    def _set_timeout(self, port: serial.SerialBase, seconds: float) -> None:
        # On posix, assigning pyserial's timeout reconfigures the tty (tcsetattr); only do it on change.
        if self._timeout != seconds:
            port.timeout = seconds
            self._timeout = seconds

    def send(self, packet: bytes) -> None:
        """Write a packet that gets no reply (broadcast, SYNC_WRITE, status return level < 2).

        Raises
        ------
        PortLost
            If the port is not open or fails.
        """
        with self._lock:
            port = self._port_or_raise()
            try:
                port.write(packet)
            except _IO_ERRORS as exc:
                raise self._lose_port(exc, "write") from exc
            self.stats.bytes_tx += len(packet)

    def transact(self, packet: bytes, reply_len: int, return_delay_s: float = 0.0) -> bytes:
        """Write a packet and read exactly ``reply_len`` reply bytes before the deadline.

        Stale input (a late reply to an earlier packet) is discarded before writing.

        Parameters
        ----------
        packet : bytes
            The instruction packet.
        reply_len : int
            Bytes expected back (``protocol.status_length(n)``); 0 behaves like :meth:`send`.
        return_delay_s : float
            The addressed servo's return delay, added to the deadline.

        Returns
        -------
        bytes
            Exactly ``reply_len`` bytes.

        Raises
        ------
        ReplyTimeout
            If fewer bytes arrived before the deadline (they are in ``partial``).
        PortLost
            If the port is not open or fails (it is then closed and marked disconnected).
        """
        if reply_len < 0:
            raise ValueError(f"reply_len must be >= 0, got {reply_len}")
        with self._lock:
            port = self._port_or_raise()
            budget = self.reply_deadline_s(len(packet), reply_len, return_delay_s)
            timeout = self._quantize(budget)
            try:
                port.reset_input_buffer()
                self._set_timeout(port, timeout)
                port.write(packet)
                self.stats.bytes_tx += len(packet)
                self.stats.transactions += 1
                if reply_len == 0:
                    return b""
                start = time.monotonic()
                reply = port.read(reply_len)
                # pyserial returns short only on timeout; guard against an early return (e.g. a handler
                # with per-byte timeouts) by waiting out the rest of the budget once more.
                remaining = start + timeout - time.monotonic()
                if len(reply) < reply_len and remaining > _TIMEOUT_QUANTUM_S:
                    self._set_timeout(port, self._quantize(remaining))
                    reply += port.read(reply_len - len(reply))
            except _IO_ERRORS as exc:
                raise self._lose_port(exc, "transaction") from exc
            self.stats.bytes_rx += len(reply)
            if len(reply) < reply_len:
                self.stats.timeouts += 1
                raise ReplyTimeout(
                    f"reply timeout on {self.url!r}: got {len(reply)} of {reply_len} bytes within "
                    f"{timeout * 1e3:.1f} ms",
                    partial=bytes(reply),
                    expected=reply_len,
                )
            return bytes(reply)

    def __enter__(self) -> SerialTransport:
        self.open()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
