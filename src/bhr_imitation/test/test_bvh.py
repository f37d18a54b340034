"""BVH parsing and forward kinematics: hand-checkable chains, every malformed-file error, real files vs bvhio."""

from __future__ import annotations

import re

import numpy as np
import pytest

from bhr_imitation.bvh import BvhError, Joint, format_bvh, forward_kinematics, parse_bvh, read_bvh

CHAIN = """HIERARCHY
ROOT base
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT link
\t{
\t\tOFFSET 0 1 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 2 0
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.5
1 2 3 0 0 0 0 0 0
0 0 0 90 0 0 0 0 0
0 0 0 0 0 0 90 0 0
"""


def test_two_joint_chain_rotated_90_degrees():
    motion = parse_bvh(CHAIN)
    assert motion.names == ["base", "link", "link_end"]
    assert motion.frame_count == 3 and motion.frame_time == 0.5
    np.testing.assert_allclose(motion.times, [0.0, 0.5, 1.0])
    p = motion.world_positions()
    # Frame 0: translated root, chain straight up.
    np.testing.assert_allclose(p[0], [[1, 2, 3], [1, 3, 3], [1, 5, 3]], atol=1e-12)
    # Frame 1: the root turned 90 degrees about Z takes +Y to -X for the whole chain.
    np.testing.assert_allclose(p[1], [[0, 0, 0], [-1, 0, 0], [-3, 0, 0]], atol=1e-12)
    # Frame 2: only the link turned: it stays at (0, 1, 0), its end swings to -X.
    np.testing.assert_allclose(p[2], [[0, 0, 0], [0, 1, 0], [-2, 1, 0]], atol=1e-12)
    _, rotations = forward_kinematics(motion)
    np.testing.assert_allclose(rotations[1, 1], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


def one_joint(channels: str, values: str, offset: str = "0 1 0") -> str:
    count = len(channels.split())
    return (
        "HIERARCHY\nROOT base\n{\n OFFSET 0 0 0\n CHANNELS 0\n JOINT link\n {\n"
        f"  OFFSET {offset}\n  CHANNELS {count} {channels}\n  End Site\n  {{\n   OFFSET 0 2 0\n  }}\n }}\n}}\n"
        f"MOTION\nFrames: 1\nFrame Time: 0.1\n{values}\n"
    )


def test_rotation_channels_apply_in_file_order():
    # Z then X: Rz(90) @ Rx(90) takes the end's (0, 2, 0) to (0, 0, 2); X then Z takes it to (-2, 0, 0).
    zx = parse_bvh(one_joint("Zrotation Xrotation", "90 90")).world_positions()[0]
    xz = parse_bvh(one_joint("Xrotation Zrotation", "90 90")).world_positions()[0]
    np.testing.assert_allclose(zx[2], [0, 1, 2], atol=1e-12)
    np.testing.assert_allclose(xz[2], [-2, 1, 0], atol=1e-12)
    # A single Y rotation leaves a Y bone where it is; Rx(+90) takes +Y to +Z (right-handed).
    np.testing.assert_allclose(parse_bvh(one_joint("Yrotation", "45")).world_positions()[0][2], [0, 3, 0], atol=1e-12)
    np.testing.assert_allclose(parse_bvh(one_joint("Xrotation", "90")).world_positions()[0][2], [0, 1, 2], atol=1e-12)


def test_position_channels_replace_the_offset_not_add_to_it():
    full = parse_bvh(one_joint("Xposition Yposition Zposition", "0 5 0", offset="7 1 0")).world_positions()[0]
    np.testing.assert_allclose(full[1], [0, 5, 0])
    # Only Yposition: x and z keep the OFFSET's values.
    partial = parse_bvh(one_joint("Yposition", "5", offset="7 1 4")).world_positions()[0]
    np.testing.assert_allclose(partial[1], [7, 5, 4])


def test_scale_applies_to_lengths_only():
    metres = parse_bvh(CHAIN, scale=0.01).world_positions()
    np.testing.assert_allclose(metres, parse_bvh(CHAIN).world_positions() * 0.01, atol=1e-14)
    with pytest.raises(ValueError, match="scale"):
        parse_bvh(CHAIN, scale=0.0)


def test_layout_free_tokens_crlf_tabs_and_spaced_names():
    text = CHAIN.replace("\n", "\r\n").replace("Frames: 3", "Frames:\t3").replace("ROOT base", "ROOT my base")
    motion = parse_bvh(text)
    assert motion.names == ["my base", "link", "link_end"]
    np.testing.assert_allclose(motion.world_positions(), parse_bvh(CHAIN).world_positions())


def test_format_bvh_round_trip_is_exact_at_its_decimals():
    motion = parse_bvh(CHAIN)
    text = format_bvh(motion.joints, motion.frames, motion.frame_time)
    again = parse_bvh(text)
    assert again.names == motion.names
    np.testing.assert_array_equal(again.frames, motion.frames)
    assert format_bvh(again.joints, again.frames, again.frame_time) == text
    with pytest.raises(ValueError, match="shape"):
        format_bvh(motion.joints, motion.frames[:, :3], 0.1)


def test_unknown_joint_lists_the_joints():
    with pytest.raises(KeyError, match="its joints are: base, link, link_end"):
        parse_bvh(CHAIN).index("elbow")


# (description, transform of CHAIN, line expected in the message, words expected in the message)
MALFORMED = [
    ("missing opening brace", lambda t: t.replace("\tJOINT link\n\t{\n", "\tJOINT link\n"), 7, "'{' opening joint"),
    ("missing closing brace", lambda t: t.replace("\t}\n}\nMOTION", "\t}\nMOTION"), 15, "closing joint 'base'"),
    ("bad channel name", lambda t: t.replace("3 Zrotation", "3 Wrotation"), 9, "bad channel name 'Wrotation'"),
    ("channel count", lambda t: t.replace("3 Zrotation Xrotation Yrotation", "3 Zrotation Xrotation"), 9, "declares 3"),
    (
        "repeated channel",
        lambda t: t.replace("3 Zrotation Xrotation Yrotation", "3 Zrotation Xrotation Zrotation"),
        9,
        "twice",
    ),
    ("offset not a number", lambda t: t.replace("OFFSET 0 1 0", "OFFSET 0 one 0"), 8, "OFFSET y"),
    ("offset too short", lambda t: t.replace("OFFSET 0 1 0", "OFFSET 0 1"), 9, "OFFSET z"),
    ("end without site", lambda t: t.replace("End Site", "End Point"), 10, "'Site'"),
    ("stray token", lambda t: t.replace("\t\tEnd Site", "\t\tBone\n\t\tEnd Site"), 10, "found 'Bone'"),
    ("duplicate joint", lambda t: t.replace("JOINT link", "JOINT base"), 6, "already used at line 2"),
    ("no MOTION", lambda t: t.replace("MOTION\n", ""), 16, "MOTION"),
    ("no hierarchy", lambda t: t.replace("HIERARCHY\n", ""), 1, "'HIERARCHY'"),
    ("bad frames header", lambda t: t.replace("Frames: 3", "Frames three"), 17, "Frames: <count>"),
    ("non-integer frames", lambda t: t.replace("Frames: 3", "Frames: 3.5"), 17, "integer frame count"),
    ("zero frames", lambda t: t.replace("Frames: 3", "Frames: 0").split("1 2 3")[0], 17, "0 frames"),
    ("bad frame time", lambda t: t.replace("Frame Time: 0.5", "Frame Time: -1"), 18, "positive frame time"),
    ("missing frame time", lambda t: t.replace("Frame Time: 0.5", "Time 0.5"), 18, "Frame Time"),
    ("too few values", lambda t: t.replace("0 0 0 90 0 0 0 0 0", "0 0 0 90 0 0 0 0"), 20, "expected 9 values"),
    ("too many values", lambda t: t.replace("0 0 0 90 0 0 0 0 0", "0 0 0 90 0 0 0 0 0 1"), 20, "found 10"),
    ("non-numeric value", lambda t: t.replace("0 0 0 90 0 0 0 0 0", "0 0 0 ninety 0 0 0 0 0"), 20, "'ninety'"),
    ("NaN value", lambda t: t.replace("0 0 0 90 0 0 0 0 0", "0 0 0 nan 0 0 0 0 0"), 20, "finite"),
    ("inf value", lambda t: t.replace("1 2 3 0", "1 2 inf 0"), 19, "finite values, found 'inf'"),
    ("more frames than declared", lambda t: t.replace("Frames: 3", "Frames: 2"), 21, "says 2 frames"),
    ("truncated frames", lambda t: t.replace("Frames: 3", "Frames: 5"), 21, "ends after 3"),
    ("truncated hierarchy", lambda t: t[: t.index("End Site")], 9, "end of the file"),
    ("empty file", lambda t: "", 1, "'HIERARCHY'"),
    # Implausible content: refused where it is, before anything downstream sizes an array by it.
    ("frame time in ms", lambda t: t.replace("Frame Time: 0.5", "Frame Time: 8.333"), 18, "milliseconds instead"),
    ("frame time too small", lambda t: t.replace("Frame Time: 0.5", "Frame Time: 1e-9"), 18, "outside 0.0001-1 s"),
    ("huge frame count", lambda t: t.replace("Frames: 3", "Frames: 99999999999"), 17, "not a plausible capture"),
    ("huge offset", lambda t: t.replace("OFFSET 0 1 0", "OFFSET 0 1e300 0"), 8, "OFFSET y 1e300 is beyond 1e+07"),
    ("huge value", lambda t: t.replace("1 2 3 0", "1 2 3e12 0"), 19, "value 3e12 (channel 3) is beyond"),
    ("underscore in a value", lambda t: t.replace("1 2 3 0", "1_000 2 3 0"), 19, "found '1_000'"),
    ("underscore in an offset", lambda t: t.replace("OFFSET 0 1 0", "OFFSET 0 1_0 0"), 8, "found '1_0'"),
    ("underscore in the frame count", lambda t: t.replace("Frames: 3", "Frames: 0_3"), 17, "integer frame count"),
    ("hex value", lambda t: t.replace("1 2 3 0", "0x1 2 3 0"), 19, "found '0x1'"),
    ("word infinity", lambda t: t.replace("1 2 3 0", "1 2 Infinity 0"), 19, "finite values, found 'Infinity'"),
]


@pytest.mark.parametrize(("case", "mutate", "line", "words"), MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_files_name_the_line_and_what_was_expected(case, mutate, line, words):
    with pytest.raises(BvhError) as info:
        parse_bvh(mutate(CHAIN), source="demo.bvh")
    message = str(info.value)
    assert message.startswith(f"demo.bvh:{line}: "), message
    assert words in message, message


def deep_chain(depth: int) -> str:
    """A chain of ``depth`` nested joints of one Zrotation each, under a root, one frame of zeros."""
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 1 Zrotation"]
    for k in range(1, depth):
        lines += [f"JOINT j{k}", "{", "OFFSET 0 1 0", "CHANNELS 1 Zrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * depth
    lines += ["MOTION", "Frames: 1", "Frame Time: 0.01", " ".join(["0"] * depth)]
    return "\n".join(lines) + "\n"


def test_a_deep_hierarchy_parses_without_recursion_up_to_the_limit():
    from bhr_imitation.bvh import MAX_DEPTH

    motion = parse_bvh(deep_chain(MAX_DEPTH))
    assert len(motion.joints) == MAX_DEPTH + 1
    assert [j.parent for j in motion.joints[:4]] == [-1, 0, 1, 2]
    # Straight up the y axis, one unit per joint: the End Site sits at MAX_DEPTH.
    np.testing.assert_allclose(motion.world_positions()[0, -1], [0.0, MAX_DEPTH, 0.0])
    # A thousand deep (what once overflowed the parser's recursion) is one line naming where.
    with pytest.raises(BvhError, match=rf"^<string>:\d+: joints nested deeper than {MAX_DEPTH}"):
        parse_bvh(deep_chain(1000))


def test_read_bvh_units_and_errors(tmp_path):
    path = tmp_path / "chain.bvh"
    path.write_text(CHAIN)
    np.testing.assert_allclose(read_bvh(path, scale="cm").world_positions()[0, 1], [0.01, 0.03, 0.03])
    with pytest.raises(ValueError, match="unknown unit 'furlong'"):
        read_bvh(path, scale="furlong")
    path.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(BvhError, match="not a text file"):
        read_bvh(path)


# ------------------------------------------------------------------------------------------- real files

REAL = {
    "dataset-2_raise-up-left-hand_normal_001.bvh": 0.01,
    "dataset-2_raise-up-right-hand_normal_001.bvh": 0.01,
    "dataset-2_wave-right-hand_normal_001.bvh": 0.01,
    "cmu_12_01_walk.bvh": 0.05644,
}


def bvhio_world_positions(path) -> tuple[list[str], np.ndarray]:
    """World joint positions from bvhio (its Joint.PositionWorld after loadPose), in file units."""
    import bvhio

    root = bvhio.readAsHierarchy(str(path))
    layout = [joint for joint, _, _ in root.layout()]
    count = root.getKeyframeRange()[1] + 1
    out = np.zeros((count, len(layout), 3))
    for frame in range(count):
        root.loadPose(frame)
        for k, joint in enumerate(layout):
            out[frame, k] = tuple(joint.PositionWorld)
    return [joint.Name for joint in layout], out


@pytest.mark.parametrize("name", sorted(REAL))
def test_real_files_match_bvhio(shared_data, name):
    path = shared_data / "bvh" / name
    scale = REAL[name]
    motion = read_bvh(path, scale=scale)
    names, reference = bvhio_world_positions(path)
    # bvhio keeps End Sites out of its joints and computes in float32; compare in metres.
    ours = motion.world_positions()[:, [motion.index(n) for n in names]]
    assert ours.shape == reference.shape
    np.testing.assert_allclose(ours, reference * scale, atol=1e-4, rtol=0)


def test_bandai_position_channels_are_not_double_counted(shared_data):
    motion = read_bvh(shared_data / "bvh" / "dataset-2_raise-up-left-hand_normal_001.bvh", scale="cm")
    positions = motion.world_positions()
    head = positions[:, motion.index("Head"), 1]
    toes = positions[:, motion.index("Toes_L"), 1]
    # An adult stands about 1.6-1.8 m tall with the head joint near 1.4-1.6 m; adding the position
    # channels to the offsets would put it near 2.4 m.
    assert np.all((head > 1.2) & (head < 1.8)), head.min()
    assert np.all(np.abs(toes) < 0.15)
    # The left wrist rises by about 64 cm (dataset README).
    rise = np.ptp(positions[:, motion.index("Hand_L"), 1])
    assert 0.55 < rise < 0.75, rise


def test_cmu_file_layout(shared_data):
    motion = read_bvh(shared_data / "bvh" / "cmu_12_01_walk.bvh", scale="cmu")
    assert motion.frame_count == 524
    assert motion.frame_time == pytest.approx(1 / 120, rel=1e-3)
    joints = [j for j in motion.joints if not j.end_site]
    assert joints[0].channels[3:] == ("Zrotation", "Yrotation", "Xrotation")
    assert all(len(j.channels) == 3 for j in joints[1:])
    assert re.search(r"LeftHand\b", " ".join(motion.names))


def test_joint_dataclass_defaults():
    joint = Joint("tip", 0, np.zeros(3), end_site=True)
    assert joint.channels == () and joint.first_column == 0
