"""The sim configuration loader and the wiring it describes."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
import yaml

from bhr_driver.sim import (
    ManualClock,
    SimChain,
    SimConfigError,
    default_config_dir,
    load_sim_config,
    sim_config_from_dict,
)

REPO_CONFIG = Path(__file__).resolve().parents[3] / "config"


def pkt(servo_id: int, instruction: int, *params: int) -> bytes:
    body = [servo_id, len(params) + 2, instruction, *params]
    return bytes([0xFF, 0xFF, *body, (~sum(body)) & 0xFF])


def base() -> dict:
    return yaml.safe_load((REPO_CONFIG / "sim_robot.yaml").read_text())


def test_packaged_config_loads() -> None:
    cfg = load_sim_config()
    assert [s.id for s in cfg.servos] == [1, 2, 3, 4, 5, 6]
    assert cfg.servos[0].joint == "r_shoulder_pitch"
    assert cfg.no_load_speed_rpm == 59.0
    chain = SimChain(cfg, clock=ManualClock())
    assert set(chain.physical_joint_positions()) == {s.joint for s in cfg.servos}


def test_config_dir_from_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("BHR_CONFIG_DIR", str(tmp_path))
    # A folder that does not hold the file does not shadow the packaged one ...
    assert default_config_dir() != tmp_path
    # ... one that does, wins.
    (tmp_path / "sim_robot.yaml").write_text("sim: {}\n")
    assert default_config_dir() == tmp_path
    monkeypatch.delenv("BHR_CONFIG_DIR")
    assert (default_config_dir() / "sim_robot.yaml").is_file()


@pytest.mark.parametrize(
    ("mutate", "key"),
    [
        (lambda d: d["sim"].pop("overload_trip_s"), "sim.overload_trip_s"),
        (lambda d: d["sim"].update(baud=123), "sim.baud"),
        (lambda d: d["sim"].update(no_load_speed_rpm="fast"), "sim.no_load_speed_rpm"),
        (lambda d: d["sim"]["servos"][2].pop("joint"), "sim.servos[2].joint"),
        (lambda d: d["sim"]["servos"][1].update(stops_deg=[10, -10]), "sim.servos[1].stops_deg"),
        (lambda d: d["sim"]["servos"][1].update(stops_deg=[10]), "sim.servos[1].stops_deg"),
        (lambda d: d["sim"]["servos"][0].update(initial_deg=200.0), "sim.servos[0].initial_deg"),
        (lambda d: d["sim"]["servos"][4].update(id=1), "duplicate servo ids"),
        (lambda d: d["sim"]["servos"][3].update(mirrored="yes"), "sim.servos[3].mirrored"),
        (lambda d: d["sim"]["servos"][5].update(id=300), "sim.servos[5].id"),
        (lambda d: d.pop("sim"), "'sim'"),
    ],
)
def test_malformed_config_names_the_key(mutate, key: str) -> None:
    data = copy.deepcopy(base())
    mutate(data)
    with pytest.raises(SimConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
        sim_config_from_dict(data, "test.yaml")


def test_unreadable_or_invalid_files_fail_clearly(tmp_path: Path) -> None:
    with pytest.raises(SimConfigError, match="cannot read"):
        load_sim_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("sim: [unclosed\n")
    with pytest.raises(SimConfigError, match="not valid YAML"):
        load_sim_config(bad)


def test_different_wiring_is_what_the_bus_sees(tmp_path: Path) -> None:
    # Left arm on ids 1, 2, 5 instead of 2, 4, 6; the servo with id 1 must now turn l_shoulder_pitch.
    data = base()
    wiring = {1: "l_shoulder_pitch", 2: "l_shoulder_roll", 5: "l_elbow", 3: "r_shoulder_pitch"}
    wiring |= {4: "r_shoulder_roll", 6: "r_elbow"}
    for servo in data["sim"]["servos"]:
        servo["joint"] = wiring[servo["id"]]
    data["sim"]["servos"][0]["initial_deg"] = 10.0
    path = tmp_path / "sim.yaml"
    path.write_text(yaml.safe_dump(data))
    chain = SimChain(path, clock=ManualClock())
    assert chain.servo_for_joint("l_shoulder_pitch").id == 1
    truth = chain.physical_joint_positions()
    assert math.degrees(truth["l_shoulder_pitch"]) == pytest.approx(10.0, abs=0.01)
    # Initial physical 10 deg = 512 + 34.1 ticks: READ present position says so.
    reply = chain.feed(pkt(1, 2, 36, 2))
    assert reply[5] | reply[6] << 8 == round(512 + 10 * 1023 / 300)
    chain.feed(pkt(1, 3, 24, 1))  # torque on
    chain.feed(pkt(1, 3, 30, 0x00, 0x03))  # goal 768
    chain.clock.advance(1.0)
    truth = chain.physical_joint_positions()
    assert math.degrees(truth["l_shoulder_pitch"]) == pytest.approx(256 * 300 / 1023, abs=0.01)
    assert truth["r_shoulder_pitch"] == 0.0


def test_ax12_sim_yaml_defaults_equal_the_node_declarations() -> None:
    from bhr_driver.params import param_specs
    from bhr_driver.sim.ax12_sim_node import Ax12SimParams

    params = yaml.safe_load((REPO_CONFIG / "ax12_sim.yaml").read_text())["ax12_sim"]["ros__parameters"]
    declared = {spec.name: spec.default for spec in param_specs(Ax12SimParams)}
    assert params == declared
    for name, value in params.items():
        assert type(value) is type(declared[name]), name
