"""Every node's config/<node>.yaml matches the parameters it declares, and a bad value is a clear error."""

from __future__ import annotations

import time

import pytest
import yaml
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import GetParameters, ListParameters
from sensor_msgs.msg import JointState

from bhr_driver.robot_model import find_config

pytestmark = pytest.mark.integration

# (executable, node name, parameters needed to start it here without hardware)
NODES = [
    ("dynamixel_driver", "dynamixel_driver", {"port": "sim"}),
    ("ax12_sim", "ax12_sim", {}),
    ("camera", "camera", {}),
    ("egomotion", "egomotion", {}),
    ("marker_tracker", "marker_tracker", {}),
    # An explicit topic list: recording everything would leave a bag in the working directory.
    ("recorder", "recorder", {"topics": ["bhr_param_check_unused"]}),
    ("babbler", "babbler", {}),
    ("learner", "learner", {}),
    # Without a driver the explorer gives up after start_timeout_s: give it longer than the check takes.
    ("explorer", "explorer", {"start_timeout_s": 300.0}),
    # The imitator needs stage 2's files to start (STAGE2_RUN: the stage2_run fixture's folder) and waits for
    # joint_states longer than the check takes.
    ("imitator", "imitator", {"run_dir": "STAGE2_RUN", "start_timeout_s": 300.0}),
]
# Parameters every rclpy node declares for itself.
BUILTIN = {"use_sim_time", "start_type_description_service"}


def parameter_value(value):
    kind = value.type
    return {
        ParameterType.PARAMETER_BOOL: lambda: value.bool_value,
        ParameterType.PARAMETER_INTEGER: lambda: value.integer_value,
        ParameterType.PARAMETER_DOUBLE: lambda: value.double_value,
        ParameterType.PARAMETER_STRING: lambda: value.string_value,
        ParameterType.PARAMETER_INTEGER_ARRAY: lambda: list(value.integer_array_value),
        ParameterType.PARAMETER_DOUBLE_ARRAY: lambda: list(value.double_array_value),
        ParameterType.PARAMETER_STRING_ARRAY: lambda: list(value.string_array_value),
        ParameterType.PARAMETER_BOOL_ARRAY: lambda: list(value.bool_array_value),
        # An empty list default has no element type in ROS parameters; it comes back as a byte array.
        ParameterType.PARAMETER_BYTE_ARRAY: lambda: list(value.byte_array_value),
    }[kind]()


@pytest.mark.parametrize(("executable", "node", "needed"), NODES)
def test_config_yaml_matches_declared_defaults(ros_graph, request, executable, node, needed):
    if "STAGE2_RUN" in needed.values():
        run = str(request.getfixturevalue("stage2_run"))
        needed = {k: run if v == "STAGE2_RUN" else v for k, v in needed.items()}
    config = yaml.safe_load(find_config(f"{executable}.yaml").read_text())[node]["ros__parameters"]
    ros_graph.start(executable, needed)
    listed = ros_graph.probe.call(
        ListParameters, f"/{node}/list_parameters", ListParameters.Request(), timeout=30, resend_s=5.0
    )
    declared = set(listed.result.names) - BUILTIN
    assert declared == set(config), (
        f"declared but not in the YAML: {declared - set(config)}; "
        f"in the YAML but not declared: {set(config) - declared}"
    )
    names = sorted(declared)
    got = ros_graph.probe.call(
        GetParameters, f"/{node}/get_parameters", GetParameters.Request(names=names), resend_s=5.0
    )
    values = {n: parameter_value(v) for n, v in zip(names, got.values, strict=True)}
    for name in names:
        expected = needed.get(name, config[name])
        assert values[name] == expected, f"{node}.{name}: declared default {values[name]!r}, YAML {expected!r}"


def test_out_of_range_parameter_names_itself(ros_graph):
    driver = ros_graph.start("dynamixel_driver", {"port": "sim", "rate_hz": -5.0})
    assert driver.popen.wait(timeout=30) == 1
    err = driver.stderr()
    assert "rate_hz" in err and "Traceback" not in err


def test_unopenable_port_is_a_clear_error(ros_graph, tmp_path):
    driver = ros_graph.start("dynamixel_driver", {"port": str(tmp_path / "ttyUSB9")})
    assert driver.popen.wait(timeout=30) == 1
    err = driver.stderr()
    assert "ttyUSB9" in err and "Traceback" not in err


def test_driver_follows_sim_time(ros_graph):
    """With use_sim_time the driver's cycle and stamps follow /clock from the simulation."""
    ros_graph.start(
        "dynamixel_driver",
        {"port": "sim", "publish_clock": True, "real_time_factor": 3.0, "use_sim_time": True, "rate_hz": 20.0},
    )
    states = ros_graph.probe.subscribe("joint_states", JointState)
    states.wait(5, timeout=30)
    states.clear()
    time.sleep(2.0)
    msgs = list(states.messages)
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in msgs]
    wall = states.receive_times[-1] - states.receive_times[0]
    # 20 Hz in sim time at 3x real time: about 60 messages per wall second, stamped 3 s apart per wall s.
    assert (stamps[-1] - stamps[0]) / wall == pytest.approx(3.0, rel=0.2)
    assert len(msgs) / wall == pytest.approx(60.0, rel=0.25)
