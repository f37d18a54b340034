"""The chain served on a pty, on loopback TCP and as the in-process ``bhrsim://`` serial port."""

from __future__ import annotations

import os
import socket
import statistics
import time
from pathlib import Path

import pytest
import serial

import bhr_driver.sim  # noqa: F401  (registers the bhrsim:// URL handler)
from bhr_driver.sim import FaultConfig, PtyServer, SimChain, TcpServer, register_chain, unregister_chain


def pkt(servo_id: int, instruction: int, *params: int) -> bytes:
    body = [servo_id, len(params) + 2, instruction, *params]
    return bytes([0xFF, 0xFF, *body, (~sum(body)) & 0xFF])


def status(servo_id: int, error: int, *params: int) -> bytes:
    body = [servo_id, len(params) + 2, error, *params]
    return bytes([0xFF, 0xFF, *body, (~sum(body)) & 0xFF])


def wait_for(predicate, timeout: float = 3.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.01)


def round_trip(port: serial.SerialBase, request: bytes, n: int) -> tuple[bytes, float]:
    t0 = time.perf_counter()
    port.write(request)
    reply = port.read(n)
    return reply, time.perf_counter() - t0


# --- pty ---------------------------------------------------------------------------------------------------
def test_pty_ping_read_and_reopen(tmp_path: Path) -> None:
    chain = SimChain()
    server = PtyServer(chain, link=tmp_path / "ax12")
    try:
        assert os.path.realpath(server.path) == server.device
        with serial.Serial(server.path, 1_000_000, timeout=1.0) as port:
            assert round_trip(port, pkt(1, 1), 6)[0] == status(1, 0)
            assert round_trip(port, bytes.fromhex("FFFF0104022B01CC"), 7)[0] == bytes.fromhex("FFFF01030020DB")
            port.write(pkt(0xFE, 1))  # broadcast: no answer
            assert port.read(1) == b"" or pytest.fail("broadcast answered")
        # The server holds the slave open, so a client can close and come back.
        with serial.Serial(server.path, 1_000_000, timeout=1.0) as port:
            assert round_trip(port, pkt(2, 2, 36, 6), 12)[0] == status(2, 0, 0, 2, 0, 0, 0, 0)
    finally:
        server.close()
    assert not (tmp_path / "ax12").exists()


def test_pty_honours_the_return_delay() -> None:
    chain = SimChain()
    server = PtyServer(chain)
    try:
        with serial.Serial(server.path, 1_000_000, timeout=1.0) as port:

            def timings(delay_register: int) -> list[float]:
                round_trip(port, pkt(1, 3, 5, delay_register), 6)
                return [round_trip(port, pkt(1, 1), 6)[1] for _ in range(30)]

            slow = timings(254)  # 508 us
            fast = timings(0)
            assert min(slow) >= 254 * 2e-6  # a reply can never come before its return delay
            assert statistics.median(slow) > statistics.median(fast)
            chain.faults = FaultConfig(delay_rate=1.0, delay_s=0.05)
            reply, dt = round_trip(port, pkt(1, 1), 6)
            assert reply == status(1, 0) and dt >= 0.05
    finally:
        server.close()


def test_pty_vanish_and_return(tmp_path: Path) -> None:
    chain = SimChain()
    link = tmp_path / "ax12"
    server = PtyServer(chain, link=link)
    try:
        port = serial.Serial(str(link), 1_000_000, timeout=0.5)
        try:
            assert round_trip(port, pkt(1, 1), 6)[0] == status(1, 0)
            old_device = server.device
            server.vanish(0.4)
            assert not link.exists() and server.device is None
            with pytest.raises((serial.SerialException, OSError)):
                port.write(pkt(1, 1))
                port.read(6)
        finally:
            port.close()
        with pytest.raises(serial.SerialException):
            serial.Serial(str(link), 1_000_000, timeout=0.5)
        wait_for(link.exists)
        assert server.device is not None and os.path.realpath(link) == server.device
        assert old_device  # the new pty may or may not reuse the number; the link is what matters
        with serial.Serial(str(link), 1_000_000, timeout=0.5) as port:
            assert round_trip(port, pkt(1, 1), 6)[0] == status(1, 0)
    finally:
        server.close()


# --- TCP -----------------------------------------------------------------------------------------------------
def test_tcp_server_with_a_real_socket_and_pyserial() -> None:
    chain = SimChain()
    server = TcpServer(chain)
    try:
        assert server.url.startswith("socket://127.0.0.1:") and server.port > 0
        with socket.create_connection(("127.0.0.1", server.port), timeout=1.0) as sock:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.sendall(pkt(1, 1) + pkt(2, 1))
            data = b""
            while len(data) < 12:
                data += sock.recv(64)
            assert data == status(1, 0) + status(2, 0)
        port = serial.serial_for_url(server.url, timeout=1.0)
        try:
            assert round_trip(port, pkt(3, 2, 43, 1), 7)[0] == status(3, 0, 32)
            server.vanish(0.3)
            with pytest.raises((serial.SerialException, OSError)):
                for _ in range(3):
                    port.write(pkt(3, 1))
                    if not port.read(6):
                        raise serial.SerialException("no reply")
        finally:
            port.close()
        deadline = time.monotonic() + 3.0
        while True:
            try:
                port = serial.serial_for_url(server.url, timeout=1.0)
                break
            except serial.SerialException:
                assert time.monotonic() < deadline
                time.sleep(0.05)
        with port:
            assert round_trip(port, pkt(3, 1), 6)[0] == status(3, 0)
    finally:
        server.close()


def test_tcp_server_refuses_non_loopback() -> None:
    with pytest.raises(ValueError, match="loopback"):
        TcpServer(SimChain(), host="0.0.0.0")


# --- bhrsim:// -------------------------------------------------------------------------------------------
@pytest.fixture
def registered():
    chain = SimChain()
    register_chain("x", chain)
    yield chain
    unregister_chain("x")


def test_bhrsim_round_trips_and_timeout(registered: SimChain) -> None:
    port = serial.serial_for_url("bhrsim://x", baudrate=1_000_000, timeout=0.05)
    try:
        assert round_trip(port, pkt(1, 1), 6)[0] == status(1, 0)
        assert round_trip(port, pkt(4, 2, 36, 6), 12)[0] == status(4, 0, 0, 2, 0, 0, 0, 0)
        port.write(pkt(4, 1))
        port.reset_output_buffer()
        port.flush()
        wait_for(lambda: port.in_waiting == 6)
        port.reset_input_buffer()
        assert port.in_waiting == 0
        reply, dt = round_trip(port, pkt(42, 1), 6)  # nobody has id 42
        assert reply == b"" and 0.04 <= dt < 0.5
    finally:
        port.close()


def test_bhrsim_delivers_replies_only_after_their_delay(registered: SimChain) -> None:
    registered.faults = FaultConfig(delay_rate=1.0, delay_s=0.1)
    with serial.serial_for_url("bhrsim://x", baudrate=1_000_000, timeout=1.0) as port:
        port.write(pkt(1, 1))
        assert port.in_waiting == 0
        t0 = time.monotonic()
        assert port.read(6) == status(1, 0)
        assert time.monotonic() - t0 >= 0.05


def test_bhrsim_wrong_baud_hears_nothing(registered: SimChain) -> None:
    with serial.serial_for_url("bhrsim://x", baudrate=57600, timeout=0.05) as port:
        assert round_trip(port, pkt(1, 1), 6)[0] == b""


def test_bhrsim_vanish(registered: SimChain) -> None:
    port = serial.serial_for_url("bhrsim://x", baudrate=1_000_000, timeout=1.0)
    try:
        registered.vanish(0.3)
        with pytest.raises(serial.SerialException):
            port.write(pkt(1, 1))
        with pytest.raises(serial.SerialException):
            port.read(6)
        with pytest.raises(serial.SerialException):
            serial.serial_for_url("bhrsim://x", baudrate=1_000_000)
        wait_for(lambda: registered.present)
        with pytest.raises(serial.SerialException):
            port.read(6)  # the old handle stays dead, like an fd to an unplugged adapter
    finally:
        port.close()
    with serial.serial_for_url("bhrsim://x", baudrate=1_000_000, timeout=1.0) as port:
        assert round_trip(port, pkt(1, 1), 6)[0] == status(1, 0)


def test_bhrsim_unknown_name_lists_the_known_ones(registered: SimChain) -> None:
    with pytest.raises(serial.SerialException, match="'x'"):
        serial.serial_for_url("bhrsim://nope")


def test_bhrsim_blocked_reader_wakes_when_the_port_vanishes(registered: SimChain) -> None:
    import threading

    port = serial.serial_for_url("bhrsim://x", baudrate=1_000_000, timeout=None)
    errors: list[BaseException] = []

    def reader() -> None:
        try:
            port.read(6)
        except serial.SerialException as exc:
            errors.append(exc)

    thread = threading.Thread(target=reader)
    thread.start()
    try:
        time.sleep(0.05)
        registered.vanish(0.1)
        thread.join(2.0)
        assert not thread.is_alive() and errors
    finally:
        port.close()
        thread.join(2.0)
