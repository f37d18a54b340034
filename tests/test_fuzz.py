"""Property-based fuzzing of what users hand the project: BVH files, bags and world overlays.

Each property takes a valid input, mutates it (truncation, a byte or token replaced, junk inserted, values
pushed to extremes) and asserts the one contract of the boundary: the input is either accepted and yields
something usable, or refused with the module's own error naming what was wrong -- never another exception.
``BHR_FUZZ_EXAMPLES`` sets the examples per property (60, the same ones on every run, in CI; benchmarks/fuzz.py
runs thousands of fresh ones).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bhr_imitation.bvh import BvhError, parse_bvh
from bhr_learning.bags import BagError, BagWriter, bag_info, open_bag, recover_bag, topic_spec
from bhr_ws.worlds import WorldError, world_from_overlay

EXAMPLES = int(os.environ.get("BHR_FUZZ_EXAMPLES", "60"))
FUZZ = settings(
    max_examples=EXAMPLES,
    # CI's examples are the same on every run (a test passes or fails for the code, not the draw); the longer
    # runs of benchmarks/fuzz.py draw afresh each time.
    derandomize="BHR_FUZZ_EXAMPLES" not in os.environ,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Chest
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT RightHand
    {
      OFFSET -5 5 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET -2 0 0
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.033333
0 90 0 0 0 0 0 0 0 10 0 0
1 90 0 5 0 0 0 0 0 20 0 0
2 90 0 10 0 0 0 0 0 30 0 0
"""

JUNK = st.sampled_from(
    ["", "{", "}", "JOINT", "End", "Site", "ROOT", "OFFSET", "CHANNELS", "MOTION", "Frames:", "nan", "inf",
     "-inf", "1e308", "-1e309", "1_000", "0x10", "9" * 40, "Xrotation", "Wrotation", "\t", "\n", "\x00", "é"]
)  # fmt: skip


def _mutate_text(text: str, data) -> str:
    tokens = re.split(r"(\s+)", text)
    for _ in range(data.draw(st.integers(1, 4), label="edits")):
        kind = data.draw(st.sampled_from(["truncate", "replace", "insert", "delete", "number"]), label="kind")
        if not tokens:
            break
        k = data.draw(st.integers(0, len(tokens) - 1), label="at")
        if kind == "truncate":
            tokens = tokens[:k]
        elif kind == "replace":
            tokens[k] = data.draw(JUNK | st.text(max_size=6), label="token")
        elif kind == "insert":
            tokens.insert(k, data.draw(JUNK, label="token") + " ")
        elif kind == "delete":
            del tokens[k]
        else:
            tokens[k] = repr(data.draw(st.floats(allow_nan=True, allow_infinity=True), label="number"))
    return "".join(tokens)


@FUZZ
@given(st.data())
def test_a_mutated_bvh_parses_or_is_one_error_naming_the_line(data):
    text = _mutate_text(BVH, data)
    try:
        motion = parse_bvh(text, source="fuzz.bvh")
    except BvhError as exc:
        assert re.match(r"fuzz\.bvh:\d+: \S", str(exc)), str(exc)
        assert "\n" not in str(exc)
        return
    assert np.isfinite(motion.frames).all()
    assert np.isfinite(motion.world_positions()).all()


@FUZZ
@given(depth=st.integers(1, 600), frames=st.integers(1, 5), junk=st.sampled_from(["", "}", "{", "JOINT x"]))
def test_deep_or_broken_hierarchies_never_recurse_or_crash(depth, frames, junk):
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 1 Zrotation"]
    for k in range(1, depth):
        lines += [f"JOINT j{k}", "{", "OFFSET 0 1 0", "CHANNELS 1 Zrotation"]
    lines += [junk, "End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * depth
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.01"] + [" ".join(["1"] * depth)] * frames
    try:
        motion = parse_bvh("\n".join(lines))
    except BvhError as exc:
        assert re.match(r"<string>:\d+: ", str(exc)), str(exc)
        return
    assert len(motion.joints) == depth + 1


HELLO = b"\0\1\0\0\6\0\0\0hello\0\0\0"


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory) -> Path:
    bag = tmp_path_factory.mktemp("fuzzbag") / "bag"
    writer = BagWriter(bag, compression="zstd", chunk_size=2048)
    topic = writer.add_topic(topic_spec("/chatter", "std_msgs/msg/String"))
    for i in range(300):
        writer.write(topic, 1_000 + i * 1_000_000, HELLO)
    writer.close()
    return bag


@FUZZ
@given(st.data())
def test_a_damaged_bag_is_recovered_or_refused_and_then_reads(small_bag, tmp_path_factory, data):
    bag = tmp_path_factory.mktemp("damaged") / "bag"
    shutil.copytree(small_bag, bag)
    path = bag / "bag_0.mcap"
    raw = bytearray(path.read_bytes())
    kind = data.draw(st.sampled_from(["flip", "truncate", "zero", "metadata"]), label="kind")
    if kind == "flip":
        for at in data.draw(st.lists(st.integers(0, len(raw) - 1), min_size=1, max_size=8), label="at"):
            raw[at] ^= data.draw(st.integers(1, 255), label="mask")
    elif kind == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw) - 1), label="length")]
    elif kind == "zero":
        start = data.draw(st.integers(0, len(raw) - 1), label="start")
        raw[start : start + data.draw(st.integers(1, 512), label="length")] = b"\0" * 512
    else:
        (bag / "metadata.yaml").write_bytes(data.draw(st.binary(max_size=200), label="metadata"))
    path.write_bytes(bytes(raw))
    with contextlib.suppress(BagError):
        bag_info(bag)
    try:
        report = recover_bag(bag)
    except BagError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert 0 <= report.messages <= 300
    with open_bag(bag) as reader:
        assert sum(1 for _ in reader.messages()) == report.messages
    assert bag_info(bag).message_count == report.messages


OVERLAY = yaml.safe_load((Path(__file__).parents[1] / "config" / "worlds" / "example.yaml").read_text())
VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.lists(st.floats(allow_nan=True), max_size=4),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=2),
)


def _paths(tree, prefix=()):
    if isinstance(tree, dict):
        for key, value in tree.items():
            yield (*prefix, key)
            yield from _paths(value, (*prefix, key))


@FUZZ
@given(st.data())
def test_a_mutated_world_overlay_loads_or_names_its_key(data):
    overlay = yaml.safe_load(yaml.safe_dump(OVERLAY))
    paths = list(_paths(overlay))
    for _ in range(data.draw(st.integers(1, 3), label="edits")):
        path = data.draw(st.sampled_from(paths), label="key")
        node = overlay
        for key in path[:-1]:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict) and path[-1] in node:
            if data.draw(st.booleans(), label="delete"):
                del node[path[-1]]
            else:
                node[path[-1]] = data.draw(VALUES, label="value")
    try:
        world = world_from_overlay(overlay, "fuzz.yaml")
    except WorldError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert sorted(sorted(limb) for limb in world.truth_limbs())
