"""Worlds: the simulated robot's physical truth, as a small overlay on ``config/sim_robot.yaml``.

A world varies the simulated robot along documented axes (:data:`AXES`): the crawl start pose, the wiring (which
id drives which joint), the mounting (mirrored servos), the body build (segment lengths, the head camera's mount),
the servos' imperfections (read noise, dead band) and the camera's (the render's :class:`Realism` knobs). The
robot description the driver and the learners use stays the user's belief, ``config/robot.yaml``; only the
simulator (``ax12_sim``, :class:`~bhr_driver.sim.SimChain`) and the renderer (the ``camera`` node,
:mod:`bhr_perception.render`) see the world. Only the offline harness, the demo and the evaluation build worlds
(docs/design.md, "How results are judged"); the overlay format is in ``config/worlds/example.yaml``.

:func:`load_world` reads a world (``default``, ``random:N`` or an overlay file, such as the ``world.yaml`` that
:meth:`World.write` puts in a run folder), :func:`random_world` draws world N, :func:`parse_worlds` expands
``random:0-39`` into world specs.
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bhr_driver.robot_model import RobotDescription, find_config
from bhr_driver.sim.chain import SimConfig, SimConfigError, sim_config_from_dict
from bhr_perception.render import Realism
from bhr_ws.sim_world import truth_limbs_from_sim

__all__ = [
    "AXES",
    "BUILD_FILE",
    "SIM_FILE",
    "WORLD_FILE",
    "World",
    "WorldError",
    "load_world",
    "parse_worlds",
    "random_world",
    "world_from_overlay",
]

#: The axes a world varies along, in the order :func:`random_world` draws them.
AXES = ("wiring", "mounting", "start_pose", "build", "servo", "camera")
#: Files :meth:`World.write` puts in its folder: the simulator's configuration, the renderer's (physical) robot
#: description, and the overlay itself (so a run folder records its world; :func:`load_world` reads it back).
SIM_FILE = "sim_robot.yaml"
BUILD_FILE = "robot_build.yaml"
WORLD_FILE = "world.yaml"

# The ranges of random_world (each plausible for a real Bioloid: see the notes on world axes in the docs).
MIRROR_PROBABILITY = 0.3
START_POSE_MAX_DEG = 20.0  # and inside the middle half of the joint's stops
SEGMENT_MAX_M = 0.005
CAMERA_POSITION_MAX_M = 0.005
CAMERA_TILT_MAX_DEG = 4.0
READ_NOISE_MAX_TICKS = 1.0
DEAD_BAND_MAX_TICKS = 2.0
CAMERA_NOISE_MAX = 3.0  # grey levels
CAMERA_BLUR_MAX_PX = 0.8
CAMERA_FLICKER_MAX = 0.05
JPEG_PROBABILITY = 0.5
JPEG_QUALITY = (75, 95)
#: Mixed into every random world's seed, so its draws are independent of any other seeded stream.
_WORLD_STREAM = 0x5EED_B0D1

_SERVO_KEYS = ("joint", "mirrored", "initial_deg", "stops_deg")
_BUILD_KEYS = ("upper_arm_length", "forearm_length", "camera")
_CAMERA_MOUNT_KEYS = ("position", "tilt_deg")
_SERVO_IMPERFECTION_KEYS = ("position_noise_ticks", "dead_band_ticks")
_REALISM_KEYS = tuple(f.name for f in fields(Realism))
_TOP_KEYS = ("name", "servos", "build", "servo", "camera")


class WorldError(ValueError):
    """A world spec or overlay is malformed; the message names the offending key and what was expected."""


# -- reading an overlay -----------------------------------------------------------------------------------
def _mapping(value: Any, key: str, allowed: Iterable[str]) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise WorldError(f"{key}: expected a mapping, got {value!r}")
    allowed = tuple(allowed)
    unknown = [k for k in value if k not in allowed]
    if unknown:
        first = unknown[0]
        shown = first if isinstance(first, str) and first.isidentifier() else repr(first)  # e.g. a key holding "\n"
        raise WorldError(f"{key}.{shown}: unknown key; expected one of {', '.join(allowed)}")
    return value


def _number(value: Any, key: str, low: float | None = None, high: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise WorldError(f"{key}: expected a number, got {value!r}")
    if (low is not None and value < low) or (high is not None and value > high):
        raise WorldError(f"{key}: expected a number in [{low}, {high}], got {value!r}")
    return float(value)


def _packaged(name: str) -> dict[str, Any]:
    return yaml.safe_load(find_config(name).read_text(encoding="utf-8"))


def _apply_servos(sim: dict[str, Any], servos: Any) -> None:
    """Rewire / remount / repose ``sim["servos"]`` in place from the overlay's ``servos`` mapping."""
    base = {s["id"]: s for s in sim["servos"]}
    by_joint = {s["joint"]: s for s in sim["servos"]}
    if not isinstance(servos, Mapping):
        raise WorldError(f"world.servos: expected a mapping of servo id -> settings, got {servos!r}")
    result = {sid: dict(entry) for sid, entry in base.items()}
    for sid, raw in servos.items():
        key = f"world.servos.{sid}"
        if isinstance(sid, bool) or not isinstance(sid, int) or sid not in base:
            raise WorldError(f"{key}: not a servo id of {SIM_FILE} (ids {sorted(base)})")
        raw = _mapping(raw, key, _SERVO_KEYS)
        entry = result[sid]
        joint = raw.get("joint", entry["joint"])
        if joint not in by_joint:
            raise WorldError(f"{key}.joint: unknown joint {joint!r}; joints are {', '.join(by_joint)}")
        # What the overlay does not give comes from the joint's own entry: stops and power-on angle belong to
        # the joint, so a servo wired to another joint takes that joint's.
        entry.update(joint=joint, stops_deg=list(by_joint[joint]["stops_deg"]))
        entry.update(initial_deg=by_joint[joint]["initial_deg"], mirrored=by_joint[joint]["mirrored"])
        if "mirrored" in raw:
            if not isinstance(raw["mirrored"], bool):
                raise WorldError(f"{key}.mirrored: expected true or false, got {raw['mirrored']!r}")
            entry["mirrored"] = raw["mirrored"]
        if "stops_deg" in raw:
            stops = raw["stops_deg"]
            if not isinstance(stops, list | tuple) or len(stops) != 2:
                raise WorldError(f"{key}.stops_deg: expected [low, high] in degrees, got {stops!r}")
            lo, hi = (_number(v, f"{key}.stops_deg[{i}]", -150.0, 150.0) for i, v in enumerate(stops))
            if lo >= hi:
                raise WorldError(f"{key}.stops_deg: expected low < high, got {stops!r}")
            entry["stops_deg"] = [lo, hi]
        if "initial_deg" in raw:
            entry["initial_deg"] = _number(raw["initial_deg"], f"{key}.initial_deg")
        lo, hi = entry["stops_deg"]
        if not lo <= entry["initial_deg"] <= hi:
            raise WorldError(f"{key}.initial_deg: {entry['initial_deg']} lies outside the stops [{lo}, {hi}]")
    drivers: dict[str, list[int]] = {}
    for sid, entry in result.items():
        drivers.setdefault(entry["joint"], []).append(sid)
    for joint, ids in drivers.items():
        if len(ids) > 1:
            raise WorldError(
                f"world.servos: joint {joint} is driven by ids {ids}; a rewiring must give every servo whose joint "
                f"changes"
            )
    sim["servos"] = [result[s["id"]] for s in sim["servos"]]


def _apply_build(robot: dict[str, Any], build: Any) -> None:
    build = _mapping(build, "world.build", _BUILD_KEYS)
    for name in ("upper_arm_length", "forearm_length"):
        if name in build:
            robot[name] = _number(build[name], f"world.build.{name}", 0.01, 0.3)
    if "camera" in build:
        mount = _mapping(build["camera"], "world.build.camera", _CAMERA_MOUNT_KEYS)
        if "position" in mount:
            position = mount["position"]
            if not isinstance(position, list | tuple) or len(position) != 3:
                raise WorldError(f"world.build.camera.position: expected [x, y, z] in metres, got {position!r}")
            robot["camera"]["position"] = [
                _number(v, f"world.build.camera.position[{i}]", -0.3, 0.3) for i, v in enumerate(position)
            ]
        if "tilt_deg" in mount:
            robot["camera"]["tilt_deg"] = _number(mount["tilt_deg"], "world.build.camera.tilt_deg", -89.0, 89.0)


def _apply_servo_imperfection(sim: dict[str, Any], servo: Any) -> None:
    servo = _mapping(servo, "world.servo", _SERVO_IMPERFECTION_KEYS)
    for name in _SERVO_IMPERFECTION_KEYS:
        if name in servo:
            sim[name] = _number(servo[name], f"world.servo.{name}", 0.0, 50.0)


def _realism(camera: Any) -> Realism:
    camera = _mapping(camera, "world.camera", _REALISM_KEYS)
    values: dict[str, Any] = {}
    for f in fields(Realism):
        if f.name not in camera:
            continue
        value, key = camera[f.name], f"world.camera.{f.name}"
        if isinstance(f.default, bool):
            if not isinstance(value, bool):
                raise WorldError(f"{key}: expected true or false, got {value!r}")
        elif isinstance(f.default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise WorldError(f"{key}: expected an integer, got {value!r}")
        else:
            value = _number(value, key)
        values[f.name] = value
    try:
        return Realism(**values)
    except ValueError as exc:
        raise WorldError(f"world.camera: {exc}") from None


# -- the world --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class World:
    """One simulated world: the simulator's configuration, the physical build and the camera's imperfections.

    Build one with :func:`load_world`, :func:`random_world` or :func:`world_from_overlay`.

    Attributes
    ----------
    name : str
        The overlay's ``name`` (``random:N`` for a drawn world, ``default`` for the packaged one).
    spec : str
        What it was loaded from (``default``, ``random:N`` or a file path).
    overlay : dict
        The overlay itself (``{"world": {...}}``), as :data:`WORLD_FILE` records it.
    sim : dict
        ``config/sim_robot.yaml`` with the overlay applied (the whole file, ``sim:`` key included).
    build : dict
        The physical robot description: ``config/robot.yaml`` with the overlay's build applied (``robot:`` key
        included). Only the renderer and the truth use it; the driver and the learners keep ``config/robot.yaml``.
    realism : Realism
        The camera's imperfections.
    """

    name: str
    spec: str
    overlay: dict[str, Any]
    sim: dict[str, Any]
    build: dict[str, Any]
    realism: Realism

    @property
    def sim_config(self) -> SimConfig:
        """The validated simulator configuration (for :class:`~bhr_driver.sim.SimChain`)."""
        return sim_config_from_dict(self.sim, f"world {self.name}")

    def build_robot(self) -> RobotDescription:
        """The physical robot description the renderer draws (joint table as the belief's; build as the world's)."""
        return RobotDescription.from_dict(self.build["robot"])

    def truth_limbs(self) -> list[list[int]]:
        """The world's arms as servo ids, ``[right arm ids, left arm ids]``, each sorted."""
        return truth_limbs_from_sim(self.sim_config, self.build_robot())[0]

    def mirrored(self) -> list[int]:
        """Sorted ids of the servos mounted mirrored."""
        return truth_limbs_from_sim(self.sim_config, self.build_robot())[1]

    def write(self, folder: str | Path) -> Path:
        """Write :data:`SIM_FILE`, :data:`BUILD_FILE` and :data:`WORLD_FILE` into ``folder`` (created if needed).

        ``ax12_sim config:=FOLDER/sim_robot.yaml`` simulates the world, ``camera robot_description:=
        FOLDER/robot_build.yaml sim_config:=FOLDER/sim_robot.yaml`` (with the realism parameters,
        :meth:`camera_parameters`) renders it; ``load_world(FOLDER/world.yaml)`` reads the world back.

        Returns
        -------
        pathlib.Path
            ``folder``.
        """
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        header = f"# The simulated world {self.name} ({self.spec}), written by bhr_ws.worlds.\n"
        for name, data in ((SIM_FILE, self.sim), (BUILD_FILE, self.build), (WORLD_FILE, self.overlay)):
            text = header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
            (folder / name).write_text(text, encoding="utf-8")
        return folder

    def camera_parameters(self, folder: str | Path) -> dict[str, Any]:
        """The ``camera`` node parameters that render this world, given the folder :meth:`write` wrote."""
        folder = Path(folder)
        return {"robot_description": str(folder / BUILD_FILE), "sim_config": str(folder / SIM_FILE)} | asdict(
            self.realism
        )


def world_from_overlay(overlay: Any, spec: str = "<overlay>") -> World:
    """The world an overlay mapping describes (the parsed content of an overlay file).

    Parameters
    ----------
    overlay : mapping
        ``{"world": {...}}`` with optional ``name``, ``servos``, ``build``, ``servo`` and ``camera``
        (see ``config/worlds/example.yaml``); ``{"world": {}}`` or ``{"world": None}`` is the packaged world.
    spec : str
        Where it came from (kept in :attr:`World.spec` and in error messages).

    Raises
    ------
    WorldError
        Naming the key: an unknown key, a value of the wrong type or out of range, an unknown joint or id, a
        start angle outside the stops, two servos on one joint.
    """
    try:
        if not isinstance(overlay, Mapping) or "world" not in overlay or len(overlay) != 1:
            raise WorldError(f"expected one top-level key 'world', got {overlay!r}"[:200])
        body = _mapping(overlay["world"] or {}, "world", _TOP_KEYS)
        sim_file, build_file = _packaged(SIM_FILE), _packaged("robot.yaml")
        sim, robot = sim_file["sim"], build_file["robot"]
        name = body.get("name", Path(spec).stem if spec.endswith((".yaml", ".yml")) else spec)
        if not isinstance(name, str) or not name:
            raise WorldError(f"world.name: expected a non-empty string, got {name!r}")
        _apply_servos(sim, body.get("servos", {}))
        _apply_build(robot, body.get("build", {}))
        _apply_servo_imperfection(sim, body.get("servo", {}))
        realism = _realism(body.get("camera", {}))
        sim_config_from_dict(sim_file, f"world {name}")  # the simulator's own checks, as ax12_sim will run them
        RobotDescription.from_dict(robot)
    except WorldError as exc:
        raise WorldError(f"{spec}: {exc}") from None
    except (SimConfigError, ValueError, KeyError, TypeError) as exc:
        raise WorldError(f"{spec}: {exc}") from None
    return World(name, spec, copy.deepcopy(dict(overlay)), sim_file, build_file, realism)


def load_world(spec: str | Path) -> World:
    """The world ``spec`` names: ``default`` (the packaged one), ``random:N``, or an overlay YAML file.

    Raises
    ------
    WorldError
        For a malformed spec or overlay (naming the key), or an unreadable file.
    """
    text = str(spec).strip()
    if text == "default":
        return world_from_overlay({"world": {"name": "default"}}, "default")
    match = re.fullmatch(r"random:(\d+)", text)
    if match:
        return random_world(int(match.group(1)))
    if text.startswith("random"):
        raise WorldError(f"{text}: expected random:N with N a non-negative integer")
    path = Path(text)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        why = (
            f"cannot read the world overlay ({exc.strerror})" if isinstance(exc, OSError) else f"not valid YAML ({exc})"
        )
        raise WorldError(f"{path}: {why}") from None
    return world_from_overlay(data, str(path))


def parse_worlds(text: str) -> list[str]:
    """Expand a comma-separated list of world specs: ``random:A-B`` is every ``random:N`` from A to B.

    >>> parse_worlds("random:0-2,default")
    ['random:0', 'random:1', 'random:2', 'default']

    Raises
    ------
    WorldError
        For an empty list or a range whose end is before its start.
    """
    specs: list[str] = []
    for item in (part.strip() for part in str(text).split(",")):
        if not item:
            raise WorldError(f"{text!r}: an empty world spec in the list")
        match = re.fullmatch(r"random:(\d+)-(\d+)", item)
        if match:
            first, last = int(match.group(1)), int(match.group(2))
            if last < first:
                raise WorldError(f"{item}: the range ends before it starts")
            specs.extend(f"random:{n}" for n in range(first, last + 1))
        elif item == "default" or re.fullmatch(r"random:\d+", item) or not item.startswith("random"):
            specs.append(item)
        else:
            raise WorldError(f"{item}: expected random:N or random:A-B")
    return specs


# -- drawing a world ----------------------------------------------------------------------------------------
def random_world(n: int, axes: Iterable[str] = AXES) -> World:
    """World ``n`` of the random worlds: every axis drawn from its own generator seeded by ``n``.

    The draw (each axis's generator is ``numpy.random.default_rng([n, stream, axis index])``, so world ``n`` is
    the same on every machine and a change to one axis's range leaves the others' draws alone):

    - wiring: the six ids assigned to the six joints by a uniform random permutation;
    - mounting: each servo mirrored with probability :data:`MIRROR_PROBABILITY` (0.3);
    - start_pose: each joint's power-on angle uniform within +-:data:`START_POSE_MAX_DEG` (20 deg) and within the
      middle half of its stops (0.1 deg steps);
    - build: upper arm and forearm +-5 mm, the camera's position +-5 mm on each axis and its tilt +-4 deg;
    - servo: read noise 0-1 tick standard deviation, dead band 0-2 ticks;
    - camera: sensor noise 0-3 grey levels, blur 0-0.8 px, flicker 0-0.05, and with probability 0.5 a JPEG
      round trip at quality 75-95 (a webcam's MJPEG); no distractors (they are scene content, not the camera).

    Parameters
    ----------
    n : int
        The world's number (>= 0).
    axes : iterable of str
        The axes to draw (subset of :data:`AXES`); the others stay as in the packaged world.

    Returns
    -------
    World
        Named and specified ``random:N``; its overlay spells out every drawn value.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise WorldError(f"random world number must be a non-negative integer, got {n!r}")
    axes = tuple(axes)
    unknown = [a for a in axes if a not in AXES]
    if unknown:
        raise WorldError(f"unknown world axis {unknown[0]!r}; axes are {', '.join(AXES)}")
    rng = {axis: np.random.default_rng([int(n), _WORLD_STREAM, i]) for i, axis in enumerate(AXES)}
    sim, robot = _packaged(SIM_FILE)["sim"], _packaged("robot.yaml")["robot"]
    ids = [s["id"] for s in sim["servos"]]
    joints = {s["joint"]: s for s in sim["servos"]}
    names = list(joints)
    wiring = dict(zip(ids, [names[i] for i in rng["wiring"].permutation(len(names))], strict=True))
    if "wiring" not in axes:
        wiring = {s["id"]: s["joint"] for s in sim["servos"]}
    mirrored = (rng["mounting"].random(len(ids)) < MIRROR_PROBABILITY).tolist()
    start = {}
    for joint in names:
        lo, hi = joints[joint]["stops_deg"]
        quarter = (hi - lo) / 4.0
        low, high = max(lo + quarter, -START_POSE_MAX_DEG), min(hi - quarter, START_POSE_MAX_DEG)
        start[joint] = round(float(rng["start_pose"].uniform(low, high)), 1)
    servos: dict[int, dict[str, Any]] = {}
    for sid, flip in zip(ids, mirrored, strict=True):
        entry: dict[str, Any] = {"joint": wiring[sid]}
        if "mounting" in axes:
            entry["mirrored"] = bool(flip)
        if "start_pose" in axes:
            entry["initial_deg"] = start[wiring[sid]]
        servos[sid] = entry
    body: dict[str, Any] = {"name": f"random:{n}", "servos": servos}
    if "build" in axes:
        g = rng["build"]

        def off(value: float, spread: float, digits: int) -> float:
            return round(float(value + g.uniform(-spread, spread)), digits)

        body["build"] = {
            "upper_arm_length": off(robot["upper_arm_length"], SEGMENT_MAX_M, 4),
            "forearm_length": off(robot["forearm_length"], SEGMENT_MAX_M, 4),
            "camera": {
                "position": [off(v, CAMERA_POSITION_MAX_M, 4) for v in robot["camera"]["position"]],
                "tilt_deg": off(robot["camera"]["tilt_deg"], CAMERA_TILT_MAX_DEG, 1),
            },
        }
    if "servo" in axes:
        g = rng["servo"]
        body["servo"] = {
            "position_noise_ticks": round(float(g.uniform(0.0, READ_NOISE_MAX_TICKS)), 2),
            "dead_band_ticks": round(float(g.uniform(0.0, DEAD_BAND_MAX_TICKS)), 2),
        }
    if "camera" in axes:
        g = rng["camera"]
        noise, blur, flicker, jpeg = g.uniform(0, CAMERA_NOISE_MAX), g.uniform(0, CAMERA_BLUR_MAX_PX), *g.random(2)
        body["camera"] = {
            "noise_sigma": round(float(noise), 2),
            "blur_sigma": round(float(blur), 2),
            "flicker": round(float(flicker * CAMERA_FLICKER_MAX), 3),
            "jpeg_quality": int(g.integers(JPEG_QUALITY[0], JPEG_QUALITY[1] + 1)) if jpeg < JPEG_PROBABILITY else 0,
        }
    return world_from_overlay({"world": body}, f"random:{n}")
