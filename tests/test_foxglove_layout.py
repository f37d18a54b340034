"""docs/foxglove_layout.json: a well-formed Foxglove layout whose panels show topics our bags hold.

Foxglove is not installed here, so the layout is checked for its structure (every panel of the layout tree
configured, every configured panel placed), for its topics (what ``bhr demo --record-images`` bags carry) and for
its message paths (fields that exist in the ROS messages, the joint plot's labels in the driver's joint order).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from geometry_msgs.msg import PointStamped

from bhr_driver.robot_model import RobotDescription

LAYOUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove_layout.json"
#: What the images bags of stages 1 and 2 record (bhr_ws.pipeline), as absolute topic names.
RECORDED = {"/camera/image_raw", "/markers", "/joint_states", "/egomotion/fixation"}


def leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) <= {"direction", "first", "second", "splitPercentage"}, node
    assert node["direction"] in ("row", "column")
    return leaves(node["first"]) + leaves(node["second"])


def test_every_panel_is_placed_and_configured():
    layout = json.loads(LAYOUT.read_text())
    assert {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"} <= set(layout)
    placed = leaves(layout["layout"])
    assert sorted(placed) == sorted(layout["configById"])
    assert all(re.fullmatch(r"(Image|Plot)![a-z0-9]+", panel) for panel in placed), placed


def test_the_panels_show_recorded_topics_and_existing_fields():
    config = json.loads(LAYOUT.read_text())["configById"]
    image = config["Image!bhrcamera"]["imageMode"]
    assert image["imageTopic"] == "/camera/image_raw"
    assert set(image["annotations"]) == {"/markers"}
    joints = config["Plot!bhrjoints"]["paths"]
    # The driver publishes the joints in config/robot.yaml's order (when every servo answered the cycle).
    assert [p["label"] for p in joints] == RobotDescription.load().joint_names
    assert [p["value"] for p in joints] == [f"/joint_states.position[{i}]" for i in range(len(joints))]
    fixation = [p["value"] for p in config["Plot!bhrfixation"]["paths"]]
    point = PointStamped().point
    for path in fixation:
        topic, _, field = path.partition(".point.")
        assert topic in RECORDED and hasattr(point, field), path
    topics = {image["imageTopic"], *image["annotations"]}
    topics |= {p["value"].split(".")[0] for panel in config.values() for p in panel.get("paths", [])}
    assert topics <= RECORDED, topics - RECORDED
