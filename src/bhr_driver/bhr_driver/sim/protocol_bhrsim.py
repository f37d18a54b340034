"""pyserial URL handler ``bhrsim://NAME``: an in-process serial port wired to a registered SimChain.

``import bhr_driver.sim`` adds this package to ``serial.protocol_handler_packages``; after
``register_chain("x", chain)``, ``serial.serial_for_url("bhrsim://x", timeout=0.01)`` returns a port
that behaves like a USB adapter on a bus of simulated servos: bytes written are heard by the chain,
each status packet becomes readable only at its due time (return delay, injected delays), reads block
on a condition variable until bytes arrive or the timeout expires, and a vanished chain makes the
open port fail for good (like an unplugged adapter) and ``open`` fail until the chain returns.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
import urllib.parse

from serial.serialutil import PortNotOpenError, SerialBase, SerialException, Timeout

from bhr_driver.sim.chain import SimChain

_registry: dict[str, SimChain] = {}
_registry_lock = threading.Lock()


def register_chain(name: str, chain: SimChain) -> None:
    """Make ``chain`` reachable as ``bhrsim://name``.

    Raises
    ------
    ValueError
        If ``name`` is empty or already taken by another chain.
    """
    if not name or "/" in name:
        raise ValueError(f"a bhrsim chain name must be non-empty without '/', got {name!r}")
    with _registry_lock:
        if _registry.get(name, chain) is not chain:
            raise ValueError(f"bhrsim://{name} is already registered to another chain")
        _registry[name] = chain


def unregister_chain(name: str) -> None:
    """Forget ``bhrsim://name`` (no error if it is not registered)."""
    with _registry_lock:
        _registry.pop(name, None)


def registered_chains() -> dict[str, SimChain]:
    """A copy of the name -> chain registry."""
    with _registry_lock:
        return dict(_registry)


def _chain_name(url: str) -> str:
    parts = urllib.parse.urlsplit(url)
    if parts.scheme.lower() != "bhrsim":
        raise SerialException(f"expected a URL of the form bhrsim://NAME, got {url!r}")
    return (parts.netloc + parts.path).strip("/")


class Serial(SerialBase):
    """In-process serial port on a simulated AX-12A chain (see the module docstring)."""

    def __init__(self, *args, **kwargs) -> None:
        self._chain: SimChain | None = None
        self._cond = threading.Condition()
        self._rx = bytearray()
        self._inflight: list[tuple[float, int, bytes]] = []  # heap of (due, seq, data)
        self._seq = itertools.count()
        self._generation = -1
        self._cancel_read = False
        super().__init__(*args, **kwargs)

    # --- life cycle -------------------------------------------------------------------------------------------
    def open(self) -> None:
        """Connect to the registered chain; fails while it has vanished or if the name is unknown."""
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        if self.is_open:
            raise SerialException("Port is already open.")
        name = _chain_name(self._port)
        with _registry_lock:
            chain = _registry.get(name)
            known = sorted(_registry)
        if chain is None:
            raise SerialException(f"could not open port {self._port}: no chain registered as {name!r} (known: {known})")
        if not chain.present:
            raise SerialException(f"could not open port {self._port}: [Errno 2] No such file or directory")
        with self._cond:
            self._chain = chain
            self._generation = chain.generation
            self._rx.clear()
            self._inflight.clear()
        chain.add_vanish_listener(self._on_vanish)
        self.is_open = True

    def close(self) -> None:
        """Disconnect (idempotent)."""
        if self._chain is not None:
            self._chain.remove_vanish_listener(self._on_vanish)
        with self._cond:
            self._chain = None
            self._rx.clear()
            self._inflight.clear()
            self._cond.notify_all()
        self.is_open = False

    def _reconfigure_port(self) -> None:
        """Nothing to configure: the baud rate is checked against the bus on every write."""

    def _on_vanish(self, duration_s: float) -> None:
        with self._cond:
            self._cond.notify_all()  # wake blocked readers so they see the port is gone

    def _check(self) -> SimChain:
        if not self.is_open or self._chain is None:
            raise PortNotOpenError()
        chain = self._chain
        if chain.generation != self._generation or not chain.present:
            raise SerialException("device disconnected (the simulated port vanished); reopen it")
        return chain

    def _collect(self) -> None:
        """Move replies whose due time has come into the receive buffer (caller holds the condition)."""
        now = time.monotonic()
        while self._inflight and self._inflight[0][0] <= now:
            self._rx.extend(heapq.heappop(self._inflight)[2])

    # --- I/O ------------------------------------------------------------------------------------------------------
    @property
    def in_waiting(self) -> int:
        """Bytes readable now."""
        self._check()
        with self._cond:
            self._collect()
            return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        """Read up to ``size`` bytes, blocking until they arrive or the timeout expires."""
        self._check()
        timeout = Timeout(self._timeout)
        out = bytearray()
        with self._cond:
            self._cancel_read = False
            while len(out) < size:
                self._check()
                self._collect()
                if self._rx:
                    take = min(size - len(out), len(self._rx))
                    out += self._rx[:take]
                    del self._rx[:take]
                    if len(out) >= size:
                        break
                    if self._inter_byte_timeout is not None:
                        timeout.restart(self._inter_byte_timeout)
                    continue
                if timeout.expired() or self._cancel_read:
                    break
                waits = []
                if not timeout.is_infinite:
                    waits.append(timeout.time_left())
                if self._inflight:
                    waits.append(max(0.0, self._inflight[0][0] - time.monotonic()))
                self._cond.wait(min(waits) if waits else None)
        return bytes(out)

    def write(self, data: bytes) -> int:
        """Put bytes on the bus; the chain executes complete packets and schedules its replies."""
        chain = self._check()
        data = bytes(data)
        if abs(self._baudrate - chain.bus_baud) / chain.bus_baud > 0.03:
            # At the wrong baud rate the servos see framing garbage and never answer.
            return len(data)
        replies = chain.receive(data)
        if replies:
            with self._cond:
                for r in replies:
                    heapq.heappush(self._inflight, (r.due, next(self._seq), r.data))
                self._cond.notify_all()
        return len(data)

    def flush(self) -> None:
        """Bytes are delivered to the chain inside :meth:`write`; nothing is buffered."""
        self._check()

    def reset_input_buffer(self) -> None:
        """Discard bytes already received (replies still on their way arrive later, as on a real bus)."""
        self._check()
        with self._cond:
            self._collect()
            self._rx.clear()

    def reset_output_buffer(self) -> None:
        """Nothing is buffered on the way out."""
        self._check()

    def cancel_read(self) -> None:
        """Make a blocked :meth:`read` return what it has."""
        with self._cond:
            self._cancel_read = True
            self._cond.notify_all()

    def cancel_write(self) -> None:
        """Writes never block."""

    def send_break(self, duration: float = 0.25) -> None:
        """A break is just silence on this bus."""
        self._check()

    def _update_break_state(self) -> None:
        pass

    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        pass

    @property
    def cts(self) -> bool:
        """Always asserted."""
        self._check()
        return True

    @property
    def dsr(self) -> bool:
        """Always asserted."""
        self._check()
        return True

    @property
    def ri(self) -> bool:
        """Never ringing."""
        self._check()
        return False

    @property
    def cd(self) -> bool:
        """Always asserted."""
        self._check()
        return True
