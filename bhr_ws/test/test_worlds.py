"""Worlds (bhr_ws.worlds): the overlay format and its errors, the random draw, the files a run folder records."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from bhr_driver.robot_model import RobotDescription, find_config
from bhr_driver.sim.chain import ManualClock, SimChain, load_sim_config
from bhr_perception.render import Realism
from bhr_ws import worlds
from bhr_ws.cli import main as bhr_main
from bhr_ws.sim_world import simulate_babbling
from bhr_ws.worlds import WorldError, load_world, parse_worlds, random_world, world_from_overlay

EXAMPLE = find_config("worlds/example.yaml")
JOINTS = ["r_shoulder_pitch", "l_shoulder_pitch", "r_shoulder_roll", "l_shoulder_roll", "r_elbow", "l_elbow"]


def _without_source(config):
    return dataclasses.replace(config, source="")


def test_the_default_world_is_the_packaged_one() -> None:
    world = load_world("default")
    assert _without_source(world.sim_config) == _without_source(load_sim_config())
    assert world.build_robot() == RobotDescription.load()
    assert world.realism == Realism()
    assert world.truth_limbs() == [[1, 3, 5], [2, 4, 6]] and world.mirrored() == []
    assert world_from_overlay({"world": None}).sim == world.sim


def test_the_example_overlay_rewires_remounts_reposes_and_rebuilds() -> None:
    world = load_world(EXAMPLE)
    assert world.name == "example"
    servos = {s.id: s for s in world.sim_config.servos}
    # Ids 1 and 2 swap arms; id 2 is mirrored; a servo wired to another joint takes that joint's stops.
    assert servos[1].joint == "l_shoulder_pitch" and servos[2].joint == "r_shoulder_pitch"
    assert world.truth_limbs() == [[2, 3, 5], [1, 4, 6]] and world.mirrored() == [2]
    assert (servos[1].initial_deg, servos[5].initial_deg, servos[6].stops_deg) == (-8.0, 15.0, (-45.0, 94.0))
    assert servos[3] == load_sim_config().servos[2]
    build = world.build_robot()
    assert (build.upper_arm_length, build.forearm_length) == (0.071, 0.070)
    assert build.camera.position == (0.023, 0.002, 0.072) and build.camera.tilt_deg == 28.0
    assert build.joints == RobotDescription.load().joints  # the joint table stays the belief's
    assert (world.sim_config.position_noise_ticks, world.sim_config.dead_band_ticks) == (0.5, 1.0)
    assert world.realism == Realism(noise_sigma=2.0, blur_sigma=0.5, flicker=0.03, jpeg_quality=85)


@pytest.mark.parametrize(
    ("body", "key"),
    [
        ({"colour": "red"}, "world.colour: unknown key"),
        ({"servos": {1: {"joint": "r_elbow", "speed": 3}}}, "world.servos.1.speed: unknown key"),
        ({"servos": {9: {"initial_deg": 1.0}}}, "world.servos.9: not a servo id"),
        ({"servos": {1: {"joint": "tail"}}}, "world.servos.1.joint: unknown joint 'tail'"),
        ({"servos": {1: {"mirrored": "yes"}}}, "world.servos.1.mirrored: expected true or false"),
        ({"servos": {1: {"initial_deg": 120.0}}}, "world.servos.1.initial_deg: 120.0 lies outside the stops"),
        ({"servos": {3: {"initial_deg": 10.0, "stops_deg": [20, 40]}}}, "world.servos.3.initial_deg"),
        ({"servos": {3: {"stops_deg": [40, 20]}}}, "world.servos.3.stops_deg: expected low < high"),
        (
            {"servos": {1: {"joint": "l_shoulder_pitch"}}},
            "world.servos: joint l_shoulder_pitch is driven by ids \\[1, 2\\]",
        ),
        ({"servos": [1, 2]}, "world.servos: expected a mapping"),
        ({"build": {"upper_arm_length": "long"}}, "world.build.upper_arm_length: expected a number"),
        ({"build": {"camera": {"position": [0, 0]}}}, "world.build.camera.position: expected \\[x, y, z\\]"),
        ({"build": {"camera": {"roll_deg": 3}}}, "world.build.camera.roll_deg: unknown key"),
        ({"servo": {"dead_band_ticks": -1}}, "world.servo.dead_band_ticks: expected a number in"),
        ({"camera": {"jpeg_quality": 80.5}}, "world.camera.jpeg_quality: expected an integer"),
        ({"camera": {"flicker": 1.5}}, "world.camera: Realism.flicker"),
        ({"camera": {"red_distractor": 1}}, "world.camera.red_distractor: expected true or false"),
        ({"name": ""}, "world.name: expected a non-empty string"),
    ],
)
def test_a_malformed_overlay_names_the_key(body: dict, key: str) -> None:
    with pytest.raises(WorldError, match=f"^bad.yaml: {key}"):
        world_from_overlay({"world": body}, "bad.yaml")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (None, "missing.yaml: cannot read the world overlay"),
        ("world: [unclosed\n", "not valid YAML"),
        ("sim: {}\n", "one top-level key 'world'"),
    ],
)
def test_an_unreadable_overlay_file_fails_clearly(tmp_path: Path, text: str | None, message: str) -> None:
    path = tmp_path / "missing.yaml"
    if text is not None:
        path.write_text(text)
    with pytest.raises(WorldError, match=message):
        load_world(path)


def test_an_unknown_random_spec_says_what_is_expected() -> None:
    with pytest.raises(WorldError, match="random:N"):
        load_world("random:x")


def test_parse_worlds_expands_ranges() -> None:
    assert parse_worlds("random:0-39") == [f"random:{n}" for n in range(40)]
    assert parse_worlds("default, random:7,worlds/a.yaml") == ["default", "random:7", "worlds/a.yaml"]
    for bad in ("random:5-2", "random:a-b", "random:1,,random:2"):
        with pytest.raises(WorldError):
            parse_worlds(bad)


def test_random_worlds_are_reproducible_and_differ() -> None:
    assert random_world(5).overlay == random_world(5).overlay == load_world("random:5").overlay
    assert random_world(5).overlay != random_world(6).overlay
    # One axis drawn alone is drawn as in the full world; the others stay packaged.
    wiring = random_world(5, axes=("wiring",))
    assert [s.joint for s in wiring.sim_config.servos] == [s.joint for s in random_world(5).sim_config.servos]
    assert wiring.mirrored() == [] and {s.initial_deg for s in wiring.sim_config.servos} == {0.0}
    assert wiring.build == load_world("default").build and wiring.realism == Realism()
    with pytest.raises(WorldError, match="unknown world axis 'colour'"):
        random_world(1, axes=("colour",))


def test_random_worlds_stay_inside_their_ranges_and_build_valid_robots() -> None:
    packaged = {s.joint: s for s in load_sim_config().servos}
    belief = RobotDescription.load()
    mirrored = 0
    for n in range(60):
        world = random_world(n)
        config = world.sim_config
        assert sorted(s.joint for s in config.servos) == sorted(JOINTS)
        assert sorted(s.id for s in config.servos) == [1, 2, 3, 4, 5, 6]
        for servo in config.servos:
            lo, hi = packaged[servo.joint].stops_deg
            assert servo.stops_deg == (lo, hi)
            assert abs(servo.initial_deg) <= worlds.START_POSE_MAX_DEG
            assert lo + (hi - lo) / 4 <= servo.initial_deg <= hi - (hi - lo) / 4
        mirrored += len(world.mirrored())
        build = world.build_robot()
        assert abs(build.upper_arm_length - belief.upper_arm_length) <= 0.005 + 1e-9
        assert abs(build.forearm_length - belief.forearm_length) <= 0.005 + 1e-9
        assert np.abs(np.subtract(build.camera.position, belief.camera.position)).max() <= 0.005 + 1e-9
        assert abs(build.camera.tilt_deg - belief.camera.tilt_deg) <= 4.0
        assert 0 <= config.position_noise_ticks <= 1.0 and 0 <= config.dead_band_ticks <= 2.0
        r = world.realism
        assert r.noise_sigma <= 3.0 and r.blur_sigma <= 0.8 and r.flicker <= 0.05
        assert r.jpeg_quality == 0 or 75 <= r.jpeg_quality <= 95
        assert not r.red_distractor and r.moving_patches == 0
        assert len(SimChain(config, clock=ManualClock()).servos) == 6
        assert sorted(m for limb in world.truth_limbs() for m in limb) == [1, 2, 3, 4, 5, 6]
    assert 0.2 <= mirrored / 360 <= 0.4  # p = 0.3 per servo


def test_a_written_world_is_what_the_nodes_and_load_world_read(tmp_path: Path) -> None:
    world = random_world(3)
    folder = world.write(tmp_path / "world")
    assert _without_source(load_sim_config(folder / worlds.SIM_FILE)) == _without_source(world.sim_config)
    assert RobotDescription.load(folder / worlds.BUILD_FILE) == world.build_robot()
    back = load_world(folder / worlds.WORLD_FILE)
    assert (back.name, back.sim, back.build, back.realism) == (world.name, world.sim, world.build, world.realism)
    params = world.camera_parameters(folder)
    assert params["robot_description"] == str(folder / worlds.BUILD_FILE)
    assert params["sim_config"] == str(folder / worlds.SIM_FILE)
    assert params["noise_sigma"] == world.realism.noise_sigma
    from bhr_perception.camera import CameraParams, power_on_pose

    CameraParams(**params)  # every key is a camera parameter
    pose = power_on_pose(world.build_robot(), params["sim_config"])
    assert pose == {s.joint: math.radians(s.initial_deg) for s in world.sim_config.servos}


def test_babbling_in_a_changed_build_renders_that_build() -> None:
    """The driver keeps the belief (same readings); the camera sees the world's arms and mount."""
    rebuilt = world_from_overlay(
        {"world": {"build": {"upper_arm_length": 0.073, "camera": {"tilt_deg": 29.0}}}}, "longer arms"
    )
    common = {"seed": 1, "trials": 1, "steps": 15, "estimator": "truth", "truth_noise_px": 0.0}
    default = simulate_babbling(**common)
    changed = simulate_babbling(**common, sim_config=rebuilt.sim_config, build_robot=rebuilt.build_robot())
    np.testing.assert_allclose(changed.joints, default.joints, atol=1e-9)
    assert np.abs(changed.fixation_truth - default.fixation_truth).max() > 1.0


def test_babbling_with_imperfect_servos_reads_noisy_ticks() -> None:
    noisy = world_from_overlay({"world": {"servo": {"position_noise_ticks": 1.0}}})
    common = {"seed": 2, "trials": 1, "steps": 20, "estimator": "truth"}
    exact = simulate_babbling(**common)
    a = simulate_babbling(**common, sim_config=noisy.sim_config)
    b = simulate_babbling(**common, sim_config=noisy.sim_config)
    np.testing.assert_array_equal(a.X, b.X)  # the session's seed seeds the noise
    tick = math.radians(300 / 1023)
    error = np.abs(a.joints - exact.joints) / tick
    assert error.max() >= 1 and error.max() <= 8  # a few ticks at most, off by whole ticks
    np.testing.assert_allclose(error, np.round(error), atol=1e-6)


def test_demo_refuses_a_world_on_the_real_robot_or_a_bad_world(tmp_path: Path, capsys) -> None:
    assert bhr_main(["demo", "--robot", "real", "--world", "random:1", "--out", str(tmp_path)]) == 2
    assert "--robot real" in capsys.readouterr().err
    bad = tmp_path / "w.yaml"
    bad.write_text(yaml.safe_dump({"world": {"servos": {1: {"joint": "tail"}}}}))
    assert bhr_main(["demo", "--world", str(bad), "--out", str(tmp_path)]) == 2
    assert "world.servos.1.joint: unknown joint 'tail'" in capsys.readouterr().err


class _FakeGraph:
    """Records what start_robot starts; ax12_sim "serves" at once by writing its port file."""

    def __init__(self, work_dir: Path) -> None:
        self.work_dir = work_dir
        self.started: dict[str, dict] = {}
        self.namespaces: dict[str, str] = {}

    def start(self, executable: str, params: dict, namespace: str = "/"):
        self.started[executable] = params
        self.namespaces[executable] = namespace
        if executable == "ax12_sim":
            Path(params["port_file"]).write_text("/dev/pts/99\n")
        return type("Child", (), {"alive": lambda self: True, "name": executable})()


def test_start_robot_gives_the_world_to_the_simulator_and_the_camera_only(tmp_path: Path) -> None:
    from bhr_ws.robot import start_robot

    world = random_world(2)
    graph = _FakeGraph(tmp_path)
    start_robot(graph, scene="crawl", seed=7, world=world, world_dir=tmp_path / "run" / "world")
    folder = tmp_path / "run" / "world"
    assert graph.started["ax12_sim"]["config"] == str(folder / worlds.SIM_FILE)
    camera = graph.started["camera"]
    assert camera["robot_description"] == str(folder / worlds.BUILD_FILE)
    assert camera["sim_config"] == str(folder / worlds.SIM_FILE)
    assert camera["noise_sigma"] == world.realism.noise_sigma and camera["seed"] == 7
    # The belief (config/robot.yaml): no robot description or world file reaches the driver.
    assert set(graph.started["dynamixel_driver"]) == {"port", "use_sim_time", "reply_margin_s", "startup_ping_attempts"}
    assert load_world(folder / worlds.WORLD_FILE).sim == world.sim
    assert set(graph.namespaces.values()) == {"/"}
    plain = _FakeGraph(tmp_path / "plain")
    (tmp_path / "plain").mkdir()
    start_robot(plain, scene="crawl")
    assert "config" not in plain.started["ax12_sim"] and "robot_description" not in plain.started["camera"]
    with pytest.raises(ValueError, match="real robot"):
        start_robot(_FakeGraph(tmp_path), robot="real", world=world)


def test_the_demo_scores_stage_1_against_its_world(tmp_path: Path) -> None:
    from bhr_ws.pipeline import DemoOptions, simulated_truth

    assert simulated_truth(DemoOptions(out=tmp_path, world=load_world(EXAMPLE))) == [[1, 4, 6], [2, 3, 5]]
    assert simulated_truth(DemoOptions(out=tmp_path)) == [[1, 3, 5], [2, 4, 6]]
    assert DemoOptions(out=tmp_path).world_dir == tmp_path / "world"


def test_demo_takes_a_world_and_a_continued_run_keeps_it(tmp_path: Path, monkeypatch) -> None:
    from bhr_ws import pipeline

    seen = []
    monkeypatch.setattr(pipeline, "run_demo", lambda options, argv: seen.append(options) or 0)
    run = tmp_path / "run"
    assert bhr_main(["demo", "--world", "random:4", "--out", str(run), "--stage", "1"]) == 0
    assert seen[-1].world.overlay == random_world(4).overlay
    random_world(4).write(run / "world")  # as run_demo records it
    assert bhr_main(["demo", "--out", str(run), "--stage", "2"]) == 0
    assert seen[-1].world.name == "random:4"
    assert bhr_main(["demo", "--out", str(tmp_path / "fresh"), "--stage", "1"]) == 0
    assert seen[-1].world is None


def test_an_unknown_key_with_a_newline_is_named_on_one_line() -> None:
    """The fuzz suite's case: a key holding a newline broke the one-line message."""
    with pytest.raises(WorldError) as info:
        world_from_overlay({"world": {"\n": 0}}, "odd.yaml")
    assert str(info.value) == "odd.yaml: world.'\\n': unknown key; expected one of name, servos, build, servo, camera"
