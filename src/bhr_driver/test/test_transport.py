"""Serial transport: framing on loop://, servo-like replies on a real pty, port loss, TCP with NODELAY."""

import itertools
import socket
import threading
import time

import pytest
import serial
from fake_servos import Behaviour, PtyChain, status_bytes
from serial.urlhandler.protocol_loop import Serial as LoopSerial

from bhr_driver import transport as transport_module
from bhr_driver.transport import PortLost, ReplyTimeout, SerialTransport, TransportError

PING_1 = bytes.fromhex("FF FF 01 02 01 FB")
PING_1_REPLY = bytes.fromhex("FF FF 01 02 00 FC")


def ping_packet(servo_id: int) -> bytes:
    body = bytes((servo_id, 2, 1))
    return b"\xff\xff" + body + bytes(((~sum(body)) & 0xFF,))


@pytest.fixture
def chain(tmp_path):
    pty_chain = PtyChain(tmp_path / "ttyBHR", ids=[1, 2, 3], behaviour=Behaviour(silent={3}, delay_s={2: 0.03}))
    yield pty_chain
    pty_chain.close()


# --- loop:// -----------------------------------------------------------------------------------------


def test_loop_echo_framing():
    with SerialTransport("loop://") as t:
        assert t.is_open
        assert t.transact(PING_1, len(PING_1)) == PING_1
        with pytest.raises(ReplyTimeout) as info:
            t.transact(PING_1, len(PING_1) + 6)
        assert info.value.partial == PING_1 and info.value.expected == 12
        t.send(PING_1)
        assert t.stats.bytes_tx == 3 * len(PING_1)
        assert t.stats.transactions == 2 and t.stats.timeouts == 1
    assert not t.is_open


def test_deadline_formula():
    t = SerialTransport("loop://", baud=1_000_000, adapter_latency_s=0.005, reply_margin_s=0.002)
    assert t.reply_deadline_s(8, 12, 0.0005) == pytest.approx(20 * 10 / 1e6 + 0.0005 + 0.007)


def test_timeout_is_not_reconfigured_on_every_call(monkeypatch):
    class CountingLoop(LoopSerial):
        sets = 0

        @LoopSerial.timeout.setter
        def timeout(self, value):
            CountingLoop.sets += 1
            LoopSerial.timeout.fset(self, value)

    monkeypatch.setattr(transport_module.serial, "serial_for_url", lambda url, **kw: CountingLoop(url, **kw))
    with SerialTransport("loop://") as t:
        CountingLoop.sets = 0
        for _ in range(5):
            t.transact(PING_1, len(PING_1))
        assert CountingLoop.sets <= 1  # at most once, to the budget of this packet size
        before = CountingLoop.sets
        for _ in range(5):
            t.transact(PING_1, len(PING_1))
        assert CountingLoop.sets == before


def test_open_failure_names_port(tmp_path):
    missing = str(tmp_path / "no-such-tty")
    with pytest.raises(TransportError, match="no-such-tty"):
        SerialTransport(missing).open()
    with pytest.raises(TransportError, match="nosuchscheme"):
        SerialTransport("nosuchscheme://x").open()


def test_not_open_raises_port_lost():
    t = SerialTransport("loop://")
    with pytest.raises(PortLost, match="not open"):
        t.transact(PING_1, 6)
    with pytest.raises(PortLost):
        t.send(PING_1)


# --- pty ---------------------------------------------------------------------------------------------


def test_pty_transaction(chain):
    with SerialTransport(chain.url) as t:
        assert t.transact(PING_1, 6) == PING_1_REPLY
        # READ temperature/present position of id 1 (the fake answers from its table).
        read_pos = bytes.fromhex("FF FF 01 04 02 24 02")
        read_pos += bytes(((~sum(read_pos[2:])) & 0xFF,))
        assert t.transact(read_pos, 8) == status_bytes(1, 0, (512).to_bytes(2, "little"))
        assert t.stats.bytes_rx == 14


def test_pty_silent_servo_times_out_quickly(chain):
    with SerialTransport(chain.url) as t:
        start = time.monotonic()
        with pytest.raises(ReplyTimeout) as info:
            t.transact(ping_packet(3), 6)
        elapsed = time.monotonic() - start
        assert info.value.partial == b""
        assert elapsed < 0.2  # deadline ~7 ms; generous bound for a loaded machine
        assert t.stats.timeouts == 1


def test_pty_stale_reply_is_flushed(chain):
    with SerialTransport(chain.url) as t:
        with pytest.raises(ReplyTimeout):
            t.transact(ping_packet(2), 6)  # id 2 answers 30 ms late
        time.sleep(0.06)  # the late reply is now waiting in the input buffer
        assert t.transact(PING_1, 6) == PING_1_REPLY


def test_pty_port_loss_and_backoff(tmp_path):
    now = [100.0]
    pty_chain = PtyChain(tmp_path / "ttyBHR", ids=[1])
    t = SerialTransport(pty_chain.url, reconnect_min_s=0.05, reconnect_max_s=0.2, clock=lambda: now[0])
    try:
        t.open()
        assert t.transact(PING_1, 6) == PING_1_REPLY
        pty_chain.vanish()
        with pytest.raises(PortLost, match="ttyBHR"):
            t.transact(PING_1, 6)
        assert not t.is_open and t.stats.port_losses == 1
        with pytest.raises(PortLost, match="not open"):
            t.send(PING_1)

        # First attempt right away, then waits of 0.05, 0.1, 0.2, 0.2 (doubling, capped) between attempts.
        attempts_at = []
        for step in range(120):  # 1.2 s of fake time in 10 ms steps
            now[0] = 100.0 + step / 100
            before = t.stats.reopen_attempts
            assert t.ensure_open() is False
            if t.stats.reopen_attempts > before:
                attempts_at.append(now[0] - 100.0)
        assert attempts_at[0] == 0.0
        gaps = [b - a for a, b in itertools.pairwise(attempts_at)]
        # Each gap is the backoff rounded up to the next 10 ms step.
        assert gaps[:4] == pytest.approx([0.05, 0.1, 0.2, 0.2], abs=0.0101)
        assert all(0.2 - 1e-9 <= gap <= 0.2101 for gap in gaps[2:])

        # The device comes back under the same path: the next allowed attempt reopens it.
        pty_chain = PtyChain(tmp_path / "ttyBHR", ids=[1])
        now[0] = t.next_reopen_at
        assert t.ensure_open() is True and t.is_open
        assert t.stats.reopens == 1
        assert t.transact(PING_1, 6) == PING_1_REPLY
        assert t.ensure_open() is True  # already open: no attempt
    finally:
        t.close()
        pty_chain.close()


# --- socket:// ---------------------------------------------------------------------------------------


class PingServer:
    """A one-connection TCP server on 127.0.0.1 answering PING 1 like a servo."""

    def __init__(self) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.hang_up = threading.Event()
        self.hung_up = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            conn, _ = self.sock.accept()
        except OSError:  # closed before anyone connected
            return
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.settimeout(0.02)
        with conn:
            buf = b""
            while not self.hang_up.is_set():
                try:
                    data = conn.recv(64)
                except TimeoutError:
                    continue
                if not data:
                    break
                buf += data
                while len(buf) >= 6:
                    packet, buf = buf[:6], buf[6:]
                    if packet == PING_1:
                        conn.sendall(PING_1_REPLY)
        self.hung_up.set()

    def close(self) -> None:
        self.hang_up.set()
        self.sock.close()
        self.thread.join(timeout=2.0)


def test_socket_transport_sets_nodelay_and_transacts():
    server = PingServer()
    try:
        with SerialTransport(f"socket://127.0.0.1:{server.port}") as t:
            sock = t._port._socket
            assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0
            for _ in range(20):
                assert t.transact(PING_1, 6) == PING_1_REPLY
    finally:
        server.close()


def test_socket_server_gone_raises_port_lost():
    server = PingServer()
    t = SerialTransport(f"socket://127.0.0.1:{server.port}")
    t.open()
    try:
        assert t.transact(PING_1, 6) == PING_1_REPLY
        server.hang_up.set()  # the simulator (or a TCP serial bridge) goes away
        assert server.hung_up.wait(2.0)
        with pytest.raises(PortLost):
            t.transact(PING_1, 6)
        assert not t.is_open
    finally:
        t.close()
        server.close()


def test_serial_exception_types_are_covered():
    # PortLost handling relies on pyserial's exceptions (write timeout included) deriving from these.
    assert issubclass(serial.SerialTimeoutException, serial.SerialException)
