"""A simulated bus of AX-12A servos: byte framing, fault injection, clocks and the sim configuration.

The chain is the "real world" behind the driver: it consumes the bytes a host writes (partial packets,
garbage, several packets at once), executes the complete packets on every servo that hears them and
returns the status packets together with the wall-clock time each one appears on the wire (the
servo's return delay, plus any injected delay). Transports (:mod:`bhr_driver.sim.ports`,
:mod:`bhr_driver.sim.protocol_bhrsim`) use those times to deliver the bytes.
"""

from __future__ import annotations

import math
import os
import random
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import yaml

from bhr_driver.robot_model import find_config
from bhr_driver.sim.control_table import BROADCAST_ID, baud_from_register, checksum
from bhr_driver.sim.servo import SimServo

#: A real AX-12A drops a partial packet when no byte follows for about this long.
PACKET_TIMEOUT_S = 0.010


# --- configuration ------------------------------------------------------------------------------------
class SimConfigError(ValueError):
    """The simulation configuration file is malformed; the message names the offending key."""


@dataclass(frozen=True)
class ServoSpec:
    """One simulated servo: its ID, the physical joint it turns, its mounting and stops."""

    id: int
    joint: str
    mirrored: bool
    stops_deg: tuple[float, float]
    initial_deg: float


@dataclass(frozen=True)
class SimConfig:
    """The simulated robot's physical truth (``sim:`` in config/sim_robot.yaml).

    Optional keys (defaults in brackets): ``temperature_c`` [32], ``voltage_v`` [12.0],
    ``free_load_fraction`` [0.1], and the servos' imperfections ``position_noise_ticks`` [0] (standard
    deviation of the present position's read noise) and ``dead_band_ticks`` [0] (how far short of its goal a
    servo stops correcting); see :class:`~bhr_driver.sim.servo.SimServo`.
    """

    baud: int
    no_load_speed_rpm: float
    tracking_time_constant_s: float
    overload_trip_s: float
    servos: tuple[ServoSpec, ...]
    temperature_c: int = 32
    voltage_v: float = 12.0
    free_load_fraction: float = 0.1
    position_noise_ticks: float = 0.0
    dead_band_ticks: float = 0.0
    source: str = "<dict>"


def default_config_dir() -> Path:
    """Folder holding the packaged YAML configuration (the one :func:`~bhr_driver.robot_model.find_config` finds).

    Resolution order: ``$BHR_CONFIG_DIR``; the ament share folder ``bhr_driver/config`` when the package
    is installed in an ament prefix; the repository's ``config/`` folder.
    """
    return find_config("sim_robot.yaml").parent


def _number(value: Any, key: str, *, positive: bool = False, minimum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise SimConfigError(f"{key}: expected a number, got {value!r}")
    if positive and value <= 0:
        raise SimConfigError(f"{key}: expected a number > 0, got {value!r}")
    if minimum is not None and value < minimum:
        raise SimConfigError(f"{key}: expected a number >= {minimum}, got {value!r}")
    return float(value)


def sim_config_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> SimConfig:
    """Validate a parsed sim configuration (the whole file, with its top-level ``sim:`` key).

    Raises
    ------
    SimConfigError
        With the offending key (e.g. ``sim.servos[2].stops_deg``) and what was expected.
    """
    where = f"{source}: "
    if not isinstance(data, Mapping) or not isinstance(data.get("sim"), Mapping):
        raise SimConfigError(f"{where}expected a top-level mapping with key 'sim'")
    sim = data["sim"]

    def need(key: str) -> Any:
        if key not in sim:
            raise SimConfigError(f"{where}missing key sim.{key}")
        return sim[key]

    try:
        baud = need("baud")
        if isinstance(baud, bool) or not isinstance(baud, int) or baud <= 0:
            raise SimConfigError(f"sim.baud: expected a positive integer (bit/s), got {baud!r}")
        register = round(2_000_000 / baud) - 1
        if not 0 <= register <= 254 or abs(baud_from_register(register) - baud) / baud > 0.03:
            raise SimConfigError(f"sim.baud: {baud} is not reachable by an AX-12A (2 Mbps / (n + 1))")
        speed = _number(need("no_load_speed_rpm"), "sim.no_load_speed_rpm", positive=True)
        tau = _number(need("tracking_time_constant_s"), "sim.tracking_time_constant_s", positive=True)
        trip = _number(need("overload_trip_s"), "sim.overload_trip_s", minimum=0.0)
        temperature = _number(sim.get("temperature_c", 32), "sim.temperature_c", minimum=0.0)
        voltage = _number(sim.get("voltage_v", 12.0), "sim.voltage_v", minimum=0.0)
        free = _number(sim.get("free_load_fraction", 0.1), "sim.free_load_fraction", minimum=0.0)
        noise = _number(sim.get("position_noise_ticks", 0.0), "sim.position_noise_ticks", minimum=0.0)
        dead_band = _number(sim.get("dead_band_ticks", 0.0), "sim.dead_band_ticks", minimum=0.0)
        servos_raw = need("servos")
        if not isinstance(servos_raw, list) or not servos_raw:
            raise SimConfigError("sim.servos: expected a non-empty list of servo mappings")
        servos = []
        for i, raw in enumerate(servos_raw):
            key = f"sim.servos[{i}]"
            if not isinstance(raw, Mapping):
                raise SimConfigError(f"{key}: expected a mapping, got {raw!r}")
            for k in ("id", "joint", "mirrored", "stops_deg", "initial_deg"):
                if k not in raw:
                    raise SimConfigError(f"missing key {key}.{k}")
            sid = raw["id"]
            if isinstance(sid, bool) or not isinstance(sid, int) or not 0 <= sid <= 253:
                raise SimConfigError(f"{key}.id: expected an integer 0..253, got {sid!r}")
            if not isinstance(raw["joint"], str) or not raw["joint"]:
                raise SimConfigError(f"{key}.joint: expected a joint name, got {raw['joint']!r}")
            if not isinstance(raw["mirrored"], bool):
                raise SimConfigError(f"{key}.mirrored: expected true or false, got {raw['mirrored']!r}")
            stops = raw["stops_deg"]
            if not isinstance(stops, list | tuple) or len(stops) != 2:
                raise SimConfigError(f"{key}.stops_deg: expected [low, high] in degrees, got {stops!r}")
            lo = _number(stops[0], f"{key}.stops_deg[0]")
            hi = _number(stops[1], f"{key}.stops_deg[1]")
            if lo >= hi:
                raise SimConfigError(f"{key}.stops_deg: expected low < high, got {stops!r}")
            initial = _number(raw["initial_deg"], f"{key}.initial_deg")
            if not lo <= initial <= hi:
                raise SimConfigError(f"{key}.initial_deg: {initial} lies outside stops_deg {stops!r}")
            servos.append(ServoSpec(sid, raw["joint"], raw["mirrored"], (lo, hi), initial))
        ids = [s.id for s in servos]
        if len(set(ids)) != len(ids):
            raise SimConfigError(f"sim.servos: duplicate servo ids in {ids}")
        joints = [s.joint for s in servos]
        if len(set(joints)) != len(joints):
            raise SimConfigError(f"sim.servos: two servos drive the same joint in {joints}")
    except SimConfigError as exc:
        if str(exc).startswith(where):
            raise
        raise SimConfigError(where + str(exc)) from None
    return SimConfig(
        baud=baud,
        no_load_speed_rpm=speed,
        tracking_time_constant_s=tau,
        overload_trip_s=trip,
        servos=tuple(servos),
        temperature_c=round(temperature),
        voltage_v=voltage,
        free_load_fraction=free,
        position_noise_ticks=noise,
        dead_band_ticks=dead_band,
        source=source,
    )


def load_sim_config(path: str | os.PathLike[str] | None = None) -> SimConfig:
    """Load and validate a sim configuration file (default: ``sim_robot.yaml`` in the config folder).

    Raises
    ------
    SimConfigError
        When the file is missing, is not YAML, or a key is missing or malformed.
    """
    p = Path(path) if path else default_config_dir() / "sim_robot.yaml"
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise SimConfigError(f"{p}: cannot read the sim configuration ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SimConfigError(f"{p}: not valid YAML ({exc})") from None
    return sim_config_from_dict(data, str(p))


# --- clocks -------------------------------------------------------------------------------------------
class Clock(Protocol):
    """What the chain needs from a clock: simulated seconds since the start."""

    def now(self) -> float:
        """Simulated seconds."""
        ...


class SimClock:
    """Simulated time advancing at ``real_time_factor`` times the wall monotonic clock.

    Parameters
    ----------
    real_time_factor : float
        Simulated seconds per wall second (> 0).
    """

    def __init__(self, real_time_factor: float = 1.0) -> None:
        if not real_time_factor > 0 or not math.isfinite(real_time_factor):
            raise ValueError(f"real_time_factor must be a finite number > 0, got {real_time_factor!r}")
        self.real_time_factor = float(real_time_factor)
        self._mono0 = time.monotonic()
        self._epoch_ns = time.time_ns()

    def now(self) -> float:
        """Simulated seconds since the clock was created."""
        return (time.monotonic() - self._mono0) * self.real_time_factor

    def now_ns(self) -> int:
        """ROS time for ``/clock``: wall time at the start plus the simulated time elapsed, in ns."""
        return self._epoch_ns + round(self.now() * 1e9)


class ManualClock:
    """A clock that only moves when told to (for deterministic tests of the physics)."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = float(t)

    def now(self) -> float:
        """Current simulated seconds."""
        return self.t

    def now_ns(self) -> int:
        """Simulated time in nanoseconds."""
        return round(self.t * 1e9)

    def advance(self, dt: float) -> None:
        """Move the clock forward by ``dt`` seconds."""
        if dt < 0:
            raise ValueError("a clock cannot go backwards")
        self.t += dt


# --- faults -------------------------------------------------------------------------------------------
@dataclass
class FaultConfig:
    """Faults injected into the status packets the chain sends back.

    Parameters
    ----------
    drop_rate : float
        Fraction of replies never sent.
    corrupt_rate : float
        Fraction of replies damaged: half get one byte flipped (checksum fails or framing breaks), half
        are truncated.
    delay_rate : float
        Fraction of replies held back by an extra ``delay_s``.
    delay_s : float
        Extra delay, wall seconds.
    silent_ids : frozenset of int
        Servos that execute instructions but never answer (a broken return line).
    """

    drop_rate: float = 0.0
    corrupt_rate: float = 0.0
    delay_rate: float = 0.0
    delay_s: float = 0.0
    silent_ids: frozenset[int] = field(default_factory=frozenset)

    def __post_init__(self) -> None:
        for name in ("drop_rate", "corrupt_rate", "delay_rate"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value!r}")
        if not self.delay_s >= 0.0:
            raise ValueError(f"delay_s must be >= 0, got {self.delay_s!r}")
        self.silent_ids = frozenset(int(i) for i in self.silent_ids)


@dataclass(frozen=True)
class Reply:
    """Bytes the chain puts on the wire, and the wall ``time.monotonic()`` at which they appear."""

    due: float
    data: bytes


@dataclass
class ChainStats:
    """Counters of what the chain saw and did (for tests and diagnostics)."""

    packets: int = 0
    bad_checksums: int = 0
    discarded_bytes: int = 0
    timed_out_partials: int = 0
    replies: int = 0
    dropped: int = 0
    corrupted: int = 0
    delayed: int = 0


# --- the chain ----------------------------------------------------------------------------------------
class SimChain:
    """A chain of simulated AX-12A servos on one half-duplex bus.

    Parameters
    ----------
    config : SimConfig, path or None
        The sim configuration (``None`` = packaged ``sim_robot.yaml``).
    clock : Clock, optional
        Source of simulated seconds (default: a new :class:`SimClock` at real time).
    faults : FaultConfig, optional
        Faults to inject into the replies.
    seed : int
        Seed of the fault generator and of each servo's position read noise (its own generator per servo).
    """

    def __init__(
        self,
        config: SimConfig | str | os.PathLike[str] | None = None,
        clock: Clock | None = None,
        faults: FaultConfig | None = None,
        seed: int = 0,
    ) -> None:
        self.config = config if isinstance(config, SimConfig) else load_sim_config(config)
        self.clock: Clock = clock if clock is not None else SimClock()
        self.faults = faults if faults is not None else FaultConfig()
        self.stats = ChainStats()
        self._rng = random.Random(seed)
        # Details of a corruption come from their own generator (see _apply_faults).
        self._detail_rng = random.Random(seed + 1)
        self._lock = threading.RLock()
        self._rx = bytearray()
        self._last_rx = -math.inf
        self._vanished_until = -math.inf
        self._generation = 0
        self._listeners: list[Callable[[float], None]] = []
        self.bus_baud = float(self.config.baud)
        baud_register = round(2_000_000 / self.config.baud) - 1
        t0 = self.clock.now()
        cfg = self.config
        self.servos: list[SimServo] = [
            SimServo(
                spec.id,
                joint=spec.joint,
                mirrored=spec.mirrored,
                stops_deg=spec.stops_deg,
                initial_deg=spec.initial_deg,
                no_load_speed_rpm=cfg.no_load_speed_rpm,
                time_constant_s=cfg.tracking_time_constant_s,
                overload_trip_s=cfg.overload_trip_s,
                temperature_c=cfg.temperature_c,
                voltage_v=cfg.voltage_v,
                free_load_fraction=cfg.free_load_fraction,
                baud_register=baud_register,
                t0=t0,
                position_noise_ticks=cfg.position_noise_ticks,
                dead_band_ticks=cfg.dead_band_ticks,
                noise_seed=f"position-noise/{seed}/{spec.id}",
            )
            for spec in cfg.servos
        ]

    # --- access -----------------------------------------------------------------------------------------
    def servo(self, servo_id: int) -> SimServo:
        """The servo that currently has ``servo_id`` (advanced to the present)."""
        with self._lock:
            self.advance()
            for s in self.servos:
                if s.id == servo_id:
                    return s
        raise KeyError(f"no simulated servo has id {servo_id}; ids are {[s.id for s in self.servos]}")

    def servo_for_joint(self, joint: str) -> SimServo:
        """The servo mounted on physical joint ``joint``."""
        for s in self.servos:
            if s.joint == joint:
                return s
        raise KeyError(f"no simulated servo drives joint {joint!r}; joints are {[s.joint for s in self.servos]}")

    def advance(self) -> None:
        """Bring every servo's motion up to the clock's present."""
        with self._lock:
            t = self.clock.now()
            for s in self.servos:
                s.advance(t)

    def physical_joint_positions(self) -> dict[str, float]:
        """Ground truth: physical joint name -> angle in radians."""
        with self._lock:
            self.advance()
            return {s.joint: s.physical_angle_rad() for s in self.servos}

    # --- vanishing port ---------------------------------------------------------------------------------
    @property
    def present(self) -> bool:
        """False while the port has vanished (cable pulled)."""
        return time.monotonic() >= self._vanished_until

    @property
    def generation(self) -> int:
        """Number of times the port has vanished; an fd opened before a vanish stays dead."""
        return self._generation

    @property
    def vanished_until(self) -> float:
        """Wall ``time.monotonic()`` at which a vanished port returns."""
        return self._vanished_until

    def add_vanish_listener(self, callback: Callable[[float], None]) -> None:
        """Call ``callback(duration_s)`` whenever :meth:`vanish` is called (transports close their port)."""
        with self._lock:
            self._listeners.append(callback)

    def remove_vanish_listener(self, callback: Callable[[float], None]) -> None:
        """Undo :meth:`add_vanish_listener`."""
        with self._lock:
            if callback in self._listeners:
                self._listeners.remove(callback)

    def vanish(self, duration_s: float) -> None:
        """Make the port disappear for ``duration_s`` wall seconds, like a USB adapter unplugged."""
        if not duration_s >= 0:
            raise ValueError(f"duration_s must be >= 0, got {duration_s!r}")
        with self._lock:
            self._vanished_until = time.monotonic() + duration_s
            self._generation += 1
            self._rx.clear()
            listeners = list(self._listeners)
        for cb in listeners:
            cb(duration_s)

    # --- bytes --------------------------------------------------------------------------------------------
    def wire_time_s(self, n_bytes: int) -> float:
        """Time to clock ``n_bytes`` over the bus (8N1: 10 bits per byte)."""
        return n_bytes * 10.0 / self.bus_baud

    def feed(self, data: bytes) -> bytes:
        """Consume host bytes and return the reply bytes at once (ignoring their timing)."""
        return b"".join(r.data for r in self.receive(data))

    def receive(self, data: bytes, now: float | None = None) -> list[Reply]:
        """Consume host bytes; execute every complete packet; return the replies with their due times.

        Parameters
        ----------
        data : bytes
            Bytes from the host, possibly partial packets, garbage or several packets.
        now : float, optional
            Wall ``time.monotonic()`` at which the host wrote the bytes (default: now).

        Returns
        -------
        list of Reply
            Each status packet with the time its last byte reaches the host: the end of the instruction
            packet on the wire, plus the servo's return delay (address 5, 2 us units), plus the status
            packet's own transmission time, plus any injected delay.
        """
        now = time.monotonic() if now is None else now
        replies: list[Reply] = []
        with self._lock:
            if now < self._vanished_until:
                return replies  # nothing is connected to hear them
            if self._rx and now - self._last_rx > PACKET_TIMEOUT_S:
                self.stats.timed_out_partials += 1
                self.stats.discarded_bytes += len(self._rx)
                self._rx.clear()
            if data:
                self._rx.extend(data)
                self._last_rx = now
            # Bytes written at once leave the host back to back: packet k is complete on the wire only
            # after the bytes before it and itself have been clocked out at the bus baud rate.
            on_wire = 0
            while True:
                packet = self._next_packet()
                if packet is None:
                    break
                on_wire += len(packet[2]) + 6
                replies.extend(self._execute(*packet, now=now + self.wire_time_s(on_wire)))
        return replies

    def _next_packet(self) -> tuple[int, int, bytes, bool] | None:
        """Frame one packet out of the receive buffer: (id, instruction, params, checksum_ok)."""
        rx = self._rx
        while True:
            start = rx.find(b"\xff\xff")
            if start < 0:
                # Keep a trailing 0xFF: it may be the first half of a header.
                keep = 1 if rx[-1:] == b"\xff" else 0
                self.stats.discarded_bytes += len(rx) - keep
                del rx[: len(rx) - keep]
                return None
            if start:
                self.stats.discarded_bytes += start
                del rx[:start]
            # A third 0xFF cannot be an ID: the header starts one byte later.
            if len(rx) >= 3 and rx[2] == 0xFF:
                self.stats.discarded_bytes += 1
                del rx[0]
                continue
            if len(rx) < 4:
                return None
            length = rx[3]
            if length < 2:
                self.stats.discarded_bytes += 2
                del rx[:2]
                continue
            total = length + 4
            if len(rx) < total:
                return None
            pkt = bytes(rx[:total])
            del rx[:total]
            ok = checksum(pkt[2:-1]) == pkt[-1]
            return pkt[2], pkt[4], pkt[5:-1], ok

    def _execute(self, pid: int, instruction: int, params: bytes, checksum_ok: bool, now: float) -> list[Reply]:
        self.stats.packets += 1
        if not checksum_ok:
            self.stats.bad_checksums += 1
        self.advance()
        broadcast = pid == BROADCAST_ID
        if broadcast and not checksum_ok:
            return []  # nobody answers a broadcast, so a damaged one is just lost
        replies = []
        for s in list(self.servos):
            if not broadcast and s.id != pid:
                continue
            if abs(baud_from_register(s.baud_register) - self.bus_baud) / self.bus_baud > 0.03:
                continue  # a servo on another baud rate hears only noise
            delay = s.return_delay_s
            status = s.execute(instruction, params, broadcast=broadcast, checksum_ok=checksum_ok)
            if status is None:
                continue
            reply = self._apply_faults(s.id, status, now + delay + self.wire_time_s(len(status)))
            if reply is not None:
                replies.append(reply)
        return replies

    def _apply_faults(self, sid: int, status: bytes, due: float) -> Reply | None:
        f = self.faults
        if sid in f.silent_ids:
            return None
        # Draw every random number for every reply, so that enabling one fault does not change
        # which replies another fault hits.
        r_drop, r_corrupt, r_delay, r_kind = (self._rng.random() for _ in range(4))
        if r_drop < f.drop_rate:
            self.stats.dropped += 1
            return None
        if r_corrupt < f.corrupt_rate:
            self.stats.corrupted += 1
            data = bytearray(status)
            if r_kind < 0.5:
                i = self._detail_rng.randrange(2, len(data))
                data[i] ^= self._detail_rng.randrange(1, 256)
            else:
                del data[self._detail_rng.randrange(1, len(data)) :]
            status = bytes(data)
        if r_delay < f.delay_rate:
            self.stats.delayed += 1
            due += f.delay_s
        self.stats.replies += 1
        return Reply(due, status)

    def __len__(self) -> int:
        return len(self.servos)

    def __iter__(self) -> Iterator[SimServo]:
        return iter(self.servos)
