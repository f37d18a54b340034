"""Test helper: a tiny chain of servos answering Protocol 1.0 on the master side of a real pty.

Deliberately minimal and written from the packet layout, independent of ``bhr_driver.protocol``, so the
transport and bus tests check the driver side against a separate reading of the protocol. The full
simulated chain lives in ``bhr_driver.sim``.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path


def _chk(body: bytes) -> int:
    return (~sum(body)) & 0xFF


def status_bytes(servo_id: int, error: int = 0, params: bytes = b"") -> bytes:
    body = bytes((servo_id, len(params) + 2, error)) + params
    return b"\xff\xff" + body + bytes((_chk(body),))


@dataclass
class Behaviour:
    """How the fake servos misbehave, per id."""

    silent: set[int] = field(default_factory=set)
    bad_checksum: set[int] = field(default_factory=set)
    delay_s: dict[int, float] = field(default_factory=dict)
    error: dict[int, int] = field(default_factory=dict)


class ServoResponder:
    """Answers instruction packets read from ``fd`` like AX-12A servos with the given ids."""

    def __init__(self, fd: int, ids, behaviour: Behaviour | None = None) -> None:
        self.fd = fd
        self.behaviour = behaviour or Behaviour()
        self.tables = {}
        for servo_id in ids:
            table = bytearray(50)
            table[0], table[3] = 12, servo_id  # model number AX-12A, id
            table[16] = 2  # status return level: all
            table[36:38] = (512).to_bytes(2, "little")
            self.tables[servo_id] = table
        self.received: list[bytes] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> ServoResponder:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            ready, _, _ = select.select([self.fd], [], [], 0.02)
            if not ready:
                continue
            try:
                chunk = os.read(self.fd, 512)
            except OSError:
                # No slave open at the moment (EIO): wait for the transport to reopen it.
                self._stop.wait(0.01)
                continue
            buf += chunk
            while True:
                start = buf.find(b"\xff\xff")
                if start < 0 or len(buf) < start + 4:
                    break
                del buf[:start]
                total = buf[3] + 4
                if len(buf) < total:
                    break
                packet = bytes(buf[:total])
                del buf[:total]
                self.received.append(packet)
                self._answer(packet)

    def _answer(self, packet: bytes) -> None:
        servo_id, instr, params = packet[2], packet[4], packet[5:-1]
        b = self.behaviour
        if packet[-1] != _chk(packet[2:-1]):
            return
        if instr == 0x83:  # SYNC_WRITE: address, length, then (id, data) blocks; never answered
            address, length = params[0], params[1]
            for i in range(2, len(params), length + 1):
                target = params[i]
                if target in self.tables:
                    self.tables[target][address : address + length] = params[i + 1 : i + 1 + length]
            return
        if servo_id not in self.tables or servo_id in b.silent:
            return
        table = self.tables[servo_id]
        reply_params = b""
        if instr == 0x02:
            address, length = params[0], params[1]
            reply_params = bytes(table[address : address + length])
        elif instr == 0x03:
            table[params[0] : params[0] + len(params) - 1] = params[1:]
            if table[16] < 2:
                return
        elif instr != 0x01:
            return
        reply = bytearray(status_bytes(servo_id, b.error.get(servo_id, 0), reply_params))
        if servo_id in b.bad_checksum:
            reply[-1] ^= 0xFF
        if servo_id in b.delay_s:
            time.sleep(b.delay_s[servo_id])
        os.write(self.fd, bytes(reply))


class PtyChain:
    """A pty pair with a :class:`ServoResponder` on the master and a stable symlink to the slave."""

    def __init__(self, link: Path, ids, behaviour: Behaviour | None = None) -> None:
        self.master, self.slave = os.openpty()
        # Raw line discipline on the slave (pyserial also sets it on open): no echo, no CR/LF mangling.
        tty.setraw(self.slave)
        self.link = link
        if link.is_symlink():
            link.unlink()
        link.symlink_to(os.ttyname(self.slave))
        self.responder = ServoResponder(self.master, ids, behaviour).start()

    @property
    def url(self) -> str:
        return str(self.link)

    def vanish(self) -> None:
        """Unplug: stop answering, close both ends and remove the device path."""
        self.responder.stop()
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        self.master = self.slave = -1
        if self.link.is_symlink():
            self.link.unlink()

    def close(self) -> None:
        if self.master >= 0:
            self.vanish()
