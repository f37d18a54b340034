"""``bhr bag recover`` checks a whole file: damage after the messages (data CRC, summary, footer) is found and
repaired, never reported as intact; ``bhr bag info`` names a metadata.yaml that is not text.

Each damaged copy is one flipped byte of a bag written here; the rebuilt file is then read by the independent
``mcap`` library, whose message count must equal what was written.
"""

from __future__ import annotations

import shutil
import tracemalloc
from pathlib import Path

import pytest
from mcap.reader import make_reader

from bhr_learning.bags import BagError, BagWriter, bag_info, open_bag, recover_bag, topic_spec
from bhr_learning.bags.mcap_records import MAX_CHUNK_BYTES, McapError, Op, decompress

MESSAGES = 500
#: A std_msgs/String "hello" in CDR.
HELLO = b"\0\1\0\0\6\0\0\0hello\0\0\0"


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    bag = tmp_path_factory.mktemp("clean") / "bag"
    writer = BagWriter(bag, compression="zstd")
    topic = writer.add_topic(topic_spec("/chatter", "std_msgs/msg/String"))
    for i in range(MESSAGES):
        writer.write(topic, 1_000 + i * 1_000_000, HELLO)
    writer.close()
    return bag


def damaged_copy(clean: Path, tmp_path: Path, where) -> Path:
    """A copy of the bag with one byte of its file flipped at ``where(data)``."""
    bag = tmp_path / "damaged"
    shutil.copytree(clean, bag)
    path = bag / "bag_0.mcap"
    data = bytearray(path.read_bytes())
    data[where(bytes(data))] ^= 0xFF
    path.write_bytes(bytes(data))
    return bag


def count_with_mcap(path: Path) -> int:
    with open(path, "rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages())


def data_end_crc(data: bytes) -> int:
    """Offset of the first byte of the data end record's CRC."""
    return data.rfind(bytes([Op.DATA_END, 4, 0, 0, 0, 0, 0, 0, 0])) + 9


CASES = [
    ("summary byte", lambda d: len(d) - 300, "the summary's CRC does not match"),
    ("footer's summary_start", lambda d: len(d) - 8 - 20 + 3, "the footer points outside"),
    ("footer's summary CRC", lambda d: len(d) - 8 - 2, "the summary's CRC does not match"),
    ("footer opcode", lambda d: len(d) - 8 - 29, "the footer record is damaged"),
    ("data end CRC", data_end_crc, "the data section's CRC does not match"),
]


@pytest.mark.parametrize(("case", "where", "words"), CASES, ids=[c[0] for c in CASES])
def test_damage_after_the_messages_is_repaired_not_called_intact(clean, tmp_path, case, where, words):
    bag = damaged_copy(clean, tmp_path, where)
    report = recover_bag(bag)
    (found,) = report.files
    assert found.rewritten and any(words in p for p in found.damaged_end), report.format()
    assert "intact, left as it was" not in report.format()
    assert f"damaged, rebuilt: {words}" in report.format()
    assert report.messages == MESSAGES
    assert count_with_mcap(bag / "bag_0.mcap") == MESSAGES
    assert bag_info(bag).message_count == MESSAGES
    again = recover_bag(bag)  # the rebuilt file is whole
    assert not again.files[0].rewritten and not again.files[0].damaged_end, again.format()


def test_a_damaged_chunk_is_lost_and_said(clean, tmp_path):
    bag = damaged_copy(clean, tmp_path, lambda d: 1000)
    report = recover_bag(bag)
    assert report.files[0].chunks_damaged == 1 and report.files[0].rewritten
    assert "lost: 1 damaged chunk(s)" in report.format()
    assert count_with_mcap(bag / "bag_0.mcap") == report.messages < MESSAGES


def test_an_undamaged_bag_is_left_as_it_was(clean, tmp_path):
    bag = tmp_path / "copy"
    shutil.copytree(clean, bag)
    before = (bag / "bag_0.mcap").read_bytes()
    report = recover_bag(bag)
    assert not report.files[0].rewritten and not report.files[0].damaged_end, report.format()
    assert (bag / "bag_0.mcap").read_bytes() == before


def test_a_real_rosbag2_bag_is_intact(shared_data, tmp_path):
    bag = tmp_path / "talker"
    shutil.copytree(shared_data / "bags" / "talker", bag)
    report = recover_bag(bag)
    assert all(not f.rewritten and not f.damaged_end for f in report.files), report.format()


def test_a_binary_metadata_yaml_is_one_clear_error(clean, tmp_path):
    bag = tmp_path / "binary"
    shutil.copytree(clean, bag)
    (bag / "metadata.yaml").write_bytes(bytes(range(256)))
    with pytest.raises(BagError, match=r"metadata.yaml: not rosbag2 metadata \(not UTF-8 text"):
        bag_info(bag)


def test_compressed_bytes_that_do_not_decompress_are_a_damaged_chunk(tmp_path):
    """The case the fuzz suite found: a flip inside zstd data made the decompressor raise out of recover."""
    bag = tmp_path / "bag"
    writer = BagWriter(bag, compression="zstd", chunk_size=2048)
    topic = writer.add_topic(topic_spec("/chatter", "std_msgs/msg/String"))
    for i in range(300):
        writer.write(topic, 1_000 + i * 1_000_000, HELLO)
    writer.close()
    path = bag / "bag_0.mcap"
    data = bytearray(path.read_bytes())
    data[967] ^= 0x01
    path.write_bytes(bytes(data))
    report = recover_bag(bag)
    assert report.files[0].chunks_damaged >= 1 and "does not decompress" in report.format(), report.format()
    assert count_with_mcap(path) == report.messages < 300


def fuzz_bag(tmp_path: Path) -> Path:
    """The fuzz suite's bag: 300 messages, zstd chunks of 2 kB."""
    bag = tmp_path / "bag"
    writer = BagWriter(bag, compression="zstd", chunk_size=2048)
    topic = writer.add_topic(topic_spec("/chatter", "std_msgs/msg/String"))
    for i in range(300):
        writer.write(topic, 1_000 + i * 1_000_000, HELLO)
    writer.close()
    return bag


@pytest.mark.parametrize(("at", "mask"), [(576, 0x80), (565, 0x01)], ids=["definition", "encoding"])
def test_a_damaged_schema_record_is_rebuilt_from_the_type_the_metadata_names(tmp_path, at, mask):
    """Cases the fuzz suite found: a schema record (no CRC of its own) damaged so the rebuilt bag did not open."""
    bag = fuzz_bag(tmp_path)
    path = bag / "bag_0.mcap"
    data = bytearray(path.read_bytes())
    data[at] ^= mask
    path.write_bytes(bytes(data))
    report = recover_bag(bag)
    assert report.messages == 300 and "its definition is the type store's std_msgs/msg/String" in report.format()
    with open_bag(bag) as reader:
        texts = [m.data for _, m in reader.decoded(["/chatter"])]
    assert texts == ["hello"] * 300
    assert count_with_mcap(path) == 300


def test_a_damaged_schema_of_an_unknown_type_loses_its_messages_and_says_so(tmp_path):
    from bhr_learning.bags.recover import _repair_schemas, _scan_file

    bag = fuzz_bag(tmp_path)
    path = bag / "bag_0.mcap"
    data = bytearray(path.read_bytes())
    data[565] ^= 0x01  # the schema's encoding
    path.write_bytes(bytes(data))
    found = _scan_file(path)
    _repair_schemas(found, {})  # no metadata naming /chatter's type
    assert found.result.messages == 0 and found.result.rewritten
    assert any("300 messages on /chatter: its schema record is damaged" in p for p in found.result.problems)


def zstd_frame(data: bytes) -> bytes:
    from backports import zstd

    return zstd.compress(data)


def lz4_frame(data: bytes) -> bytes:
    import lz4.frame

    return lz4.frame.compress(data)


@pytest.mark.parametrize(("name", "compress"), [("zstd", zstd_frame), ("lz4", lz4_frame)])
def test_chunks_decompress_whole_across_steps_and_frames(name, compress):
    records = bytes(range(256)) * 12_000  # 3 MB: several decompression steps
    assert decompress(name, compress(records), len(records)) == records
    two_frames = compress(records[:1000]) + compress(records[1000:])
    assert decompress(name, two_frames, len(records)) == records
    with pytest.raises(McapError, match="decompresses to 1000 bytes, the chunk says 2000"):
        decompress(name, compress(records[:1000]), 2000)


@pytest.mark.parametrize(("name", "compress"), [("zstd", zstd_frame), ("lz4", lz4_frame)])
def test_a_chunk_that_unpacks_to_more_than_it_states_stops_at_once(name, compress):
    """A decompression bomb: 256 MB of zeros in about 1 MB or less, in a chunk that states 1000 bytes."""
    bomb = compress(bytes(256 << 20))
    assert len(bomb) < (256 << 20) // 100
    tracemalloc.start()
    try:
        with pytest.raises(McapError, match="decompresses to more than the 1000 bytes the chunk says"):
            decompress(name, bomb, 1000)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 16 << 20  # one step of output, never the 256 MB


def test_a_chunk_stating_an_implausible_size_is_refused_before_unpacking():
    with pytest.raises(McapError, match=f"more than the {MAX_CHUNK_BYTES} a chunk may hold"):
        decompress("zstd", b"", MAX_CHUNK_BYTES + 1)


def test_a_chunk_whose_stated_size_is_damaged_is_lost_and_said(tmp_path):
    """The chunk's uncompressed size set to 2**62: no allocation of it, the chunk counted damaged."""
    bag = fuzz_bag(tmp_path)
    path = bag / "bag_0.mcap"
    data = bytearray(path.read_bytes())
    chunk = data.index(bytes([Op.CHUNK]), 8)
    data[chunk + 9 + 16 : chunk + 9 + 24] = (1 << 62).to_bytes(8, "little")
    path.write_bytes(bytes(data))
    report = recover_bag(bag)
    assert report.files[0].chunks_damaged == 1 and "more than the" in report.format(), report.format()
    assert 0 < count_with_mcap(path) == report.messages < 300
