"""Serve a :class:`~bhr_driver.sim.chain.SimChain` on a pseudo-terminal or a loopback TCP port.

Either way the driver talks to the simulation exactly as to a USB serial adapter: it opens a device
path (pty) or a ``socket://`` URL and exchanges Protocol 1.0 bytes. One thread per server blocks in
``select`` (woken by a self-pipe, never polling) and delivers each status packet at the wall time the
chain gives it (the servo's return delay plus injected delays).
"""

from __future__ import annotations

import contextlib
import errno
import heapq
import itertools
import os
import select
import socket
import threading
import time
import tty
from pathlib import Path

from bhr_driver.sim.chain import Reply, SimChain

_LOOPBACK = {"127.0.0.1", "localhost"}


class _ChainServer:
    """Common machinery: the server thread, its wake-up pipe, the reply queue and vanish/reappear."""

    _name = "server"

    def __init__(self, chain: SimChain) -> None:
        self.chain = chain
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._commands: list[tuple[str, float, threading.Event]] = []
        self._cmd_lock = threading.Lock()
        self._pending: list[tuple[float, int, bytes]] = []  # heap of (due, seq, data)
        self._seq = itertools.count()
        self._reappear_at: float | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"bhr-sim-{self._name}", daemon=True)

    def _start(self) -> None:
        self.chain.add_vanish_listener(self._on_vanish)
        self._thread.start()

    # --- hooks for the concrete servers -------------------------------------------------------------------
    def _read_fds(self) -> list[int]:
        raise NotImplementedError

    def _on_readable(self, fd: int) -> None:
        raise NotImplementedError

    def _send(self, data: bytes) -> None:
        raise NotImplementedError

    def _disappear(self) -> None:
        raise NotImplementedError

    def _reappear(self) -> bool:
        """Bring the port back; False to retry a little later."""
        raise NotImplementedError

    # --- thread ---------------------------------------------------------------------------------------------
    def _command(self, name: str, value: float = 0.0, wait: bool = True) -> None:
        done = threading.Event()
        with self._cmd_lock:
            self._commands.append((name, value, done))
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")
        if wait and threading.current_thread() is not self._thread and self._thread.is_alive():
            done.wait(5.0)

    def _on_vanish(self, duration_s: float) -> None:
        self._command("vanish", duration_s)

    def _queue(self, replies: list[Reply]) -> None:
        for r in replies:
            heapq.heappush(self._pending, (r.due, next(self._seq), r.data))

    def _run(self) -> None:
        try:
            while True:
                now = time.monotonic()
                deadlines = [
                    d for d in (self._pending[0][0] if self._pending else None, self._reappear_at) if d is not None
                ]
                timeout = max(0.0, min(deadlines) - now) if deadlines else None
                fds = [self._wake_r, *self._read_fds()]
                try:
                    readable, _, _ = select.select(fds, [], [], timeout)
                except (OSError, ValueError):
                    readable = []  # an fd closed under us; the next loop rebuilds the list
                if self._wake_r in readable:
                    with contextlib.suppress(BlockingIOError):
                        os.read(self._wake_r, 4096)
                with self._cmd_lock:
                    commands, self._commands = self._commands, []
                for name, value, done in commands:
                    if name == "stop":
                        self._disappear()
                        done.set()
                        return
                    if name == "vanish":
                        self._disappear()
                        self._pending.clear()
                        self._reappear_at = time.monotonic() + value
                    done.set()
                live = set(self._read_fds())
                for fd in readable:
                    if fd != self._wake_r and fd in live:
                        self._on_readable(fd)
                now = time.monotonic()
                while self._pending and self._pending[0][0] <= now:
                    _, _, data = heapq.heappop(self._pending)
                    self._send(data)
                if self._reappear_at is not None and now >= self._reappear_at:
                    self._reappear_at = None if self._reappear() else now + 0.1
        finally:
            with self._cmd_lock:
                for _, _, done in self._commands:
                    done.set()

    def close(self) -> None:
        """Stop serving and release the port (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.chain.remove_vanish_listener(self._on_vanish)
        if self._thread.is_alive():
            self._command("stop")
            self._thread.join(5.0)
        else:
            self._disappear()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def vanish(self, duration_s: float) -> None:
        """Make the port disappear for ``duration_s`` seconds (returns once it is gone)."""
        self.chain.vanish(duration_s)

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class PtyServer(_ChainServer):
    """Serve a chain on a pseudo-terminal, the faithful stand-in for a USB serial adapter.

    Parameters
    ----------
    chain : SimChain
        The simulated servos.
    link : str or Path, optional
        A symlink kept pointing at the current pty slave, so clients have a stable path across
        :meth:`vanish`.

    Notes
    -----
    The server keeps its own fd on the slave open, so the master never reads EIO when a client closes
    and a client can reopen the device. :meth:`vanish` closes both ends: the client's fd errors out, and
    after the duration a new pty (a new ``/dev/pts/N``) appears behind the symlink.
    """

    _name = "pty"

    def __init__(self, chain: SimChain, link: str | os.PathLike[str] | None = None) -> None:
        super().__init__(chain)
        self.link = Path(link) if link else None
        self._master: int | None = None
        self._slave: int | None = None
        self._device: str | None = None
        self._open_pty()
        self._start()

    @property
    def device(self) -> str | None:
        """Current pty slave path (None while vanished)."""
        return self._device

    @property
    def path(self) -> str:
        """What a client should open: the symlink if one is kept, else the slave device."""
        if self.link is not None:
            return str(self.link)
        return self._device or ""

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        # Raw mode: no echo, no line editing, no CR/LF translation; the bytes are binary packets.
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._device = os.ttyname(slave)
        if self.link is not None:
            tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}.tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            os.symlink(self._device, tmp)
            os.replace(tmp, self.link)  # atomic: a client never sees a missing or half-made link

    def _read_fds(self) -> list[int]:
        return [self._master] if self._master is not None else []

    def _on_readable(self, fd: int) -> None:
        try:
            data = os.read(fd, 4096)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno == errno.EIO:
                return  # no client side open at the moment
            raise
        if data:
            self._queue(self.chain.receive(data))

    def _send(self, data: bytes) -> None:
        if self._master is None:
            return
        # The kernel buffer is full only if nobody reads: the bytes are lost, as on a real bus.
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self._master, data)

    def _disappear(self) -> None:
        if self.link is not None and self.link.is_symlink():
            with contextlib.suppress(FileNotFoundError):
                self.link.unlink()
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        self._device = None

    def _reappear(self) -> bool:
        self._open_pty()
        return True


class TcpServer(_ChainServer):
    """Serve a chain on a loopback TCP port, one client at a time (``socket://`` URL in pyserial).

    Parameters
    ----------
    chain : SimChain
        The simulated servos.
    host : str
        Loopback address to bind (only 127.0.0.1 / localhost are accepted).
    port : int
        TCP port; 0 picks a free one (kept across :meth:`vanish`).
    """

    _name = "tcp"

    def __init__(self, chain: SimChain, host: str = "127.0.0.1", port: int = 0) -> None:
        if host not in _LOOPBACK:
            raise ValueError(f"TcpServer binds loopback only (127.0.0.1), got host {host!r}")
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be in 0..65535, got {port}")
        super().__init__(chain)
        self.host = "127.0.0.1"
        self.port = port
        self._listener: socket.socket | None = None
        self._client: socket.socket | None = None
        self._listen()
        self._start()

    @property
    def url(self) -> str:
        """pyserial URL of the server, ``socket://127.0.0.1:PORT``."""
        return f"socket://{self.host}:{self.port}"

    def _listen(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.host, self.port))
            sock.listen(1)
        except OSError:
            sock.close()
            raise
        self.port = sock.getsockname()[1]
        self._listener = sock

    def _read_fds(self) -> list[int]:
        if self._client is not None:
            # While a client is served, new connections wait in the backlog.
            return [self._client.fileno()]
        return [self._listener.fileno()] if self._listener is not None else []

    def _on_readable(self, fd: int) -> None:
        if self._client is None:
            assert self._listener is not None
            try:
                conn, _ = self._listener.accept()
            except OSError:
                return
            # Without TCP_NODELAY Nagle holds the small status packets back for tens of ms.
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.setblocking(False)
            self._client = conn
            return
        try:
            data = self._client.recv(4096)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop_client()
            return
        self._queue(self.chain.receive(data))

    def _drop_client(self) -> None:
        if self._client is not None:
            with contextlib.suppress(OSError):
                self._client.close()
            self._client = None
            self._pending.clear()

    def _send(self, data: bytes) -> None:
        if self._client is None:
            return
        try:
            self._client.send(data)
        except BlockingIOError:
            pass  # the client does not read: the reply is lost, as on a real bus
        except OSError:
            self._drop_client()

    def _disappear(self) -> None:
        self._drop_client()
        if self._listener is not None:
            with contextlib.suppress(OSError):
                self._listener.close()
            self._listener = None

    def _reappear(self) -> bool:
        try:
            self._listen()
        except OSError:
            return False
        return True
