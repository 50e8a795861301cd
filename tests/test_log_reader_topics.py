"""Reading only some topics of a log gives exactly what reading all of it gives for those topics (with the
same damage, end and channels), also when chunks of other topics are left compressed: a log whose topics
are in chunks of their own, sound, damaged inside such a chunk, cut short, or with a channel defined in
one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from twiplab.log import Log, read_log
from twiplab.log.reader import _scan, read_bytes

TOPICS = ("/a", "/b", "/c")


def _write(path: Path, *, data_crc: bool, late_channel: bool = False, blocks: int = 12) -> None:
    """Blocks of 40 messages per topic in turn, in chunks of about 600 bytes: most chunks hold one topic.
    ``late_channel``: /c's Channel record is written while a chunk of /b is open (its messages follow)."""
    with path.open("wb") as f:
        w = Writer(f, chunk_size=600, enable_data_crcs=data_crc)
        w.start("json", "test")
        schema = w.register_schema("Row", "jsonschema", b"{}")
        ids = {t: w.register_channel(t, "json", schema) for t in TOPICS if not (late_channel and t == "/c")}
        k = 0
        for block in range(blocks):
            topic = TOPICS[block % 3]
            if topic not in ids:
                continue
            for _ in range(40):
                if late_channel and topic == "/b" and block == 4 and k % 40 == 20 and "/c" not in ids:
                    ids["/c"] = w.register_channel("/c", "json", schema)
                body = json.dumps({"k": k, "x": k * 0.5, "topic": TOPICS.index(topic)}).encode()
                w.add_message(ids[topic], log_time=k * 1000, data=body, publish_time=k * 1000)
                k += 1
        w.finish()


def _same(part: Log, full: Log, topics: tuple[str, ...]) -> None:
    assert list(part.topics) == [t for t in full.topics if t in topics]
    for name, td in part.topics.items():
        ref = full.topics[name]
        assert np.array_equal(td.log_time_ns, ref.log_time_ns)
        assert td.columns.keys() == ref.columns.keys()
        for col, values in td.columns.items():
            assert np.array_equal(values, ref.columns[col], equal_nan=True), (name, col)
    assert part.damage == full.damage
    assert (part.complete, part.problem, part.chunks_read) == (full.complete, full.problem, full.chunks_read)
    assert part.channels == full.channels and list(part.channels) == list(full.channels)
    assert part.metadata == full.metadata


@pytest.mark.parametrize("data_crc", [True, False])
def test_a_topic_of_a_log_in_chunks_per_topic_reads_as_in_the_whole_log(tmp_path, data_crc):
    path = tmp_path / "per_topic.mcap"
    _write(path, data_crc=data_crc)
    full = read_log(path)
    assert set(full.topics) == set(TOPICS) and full.damage == [] and full.complete
    for topics in (("/a",), ("/b", "/c"), ("/c",)):
        part = read_log(path, topics)
        _same(part, full, topics)
        # the chunks of the other topics were left compressed
        assert _scan(read_bytes(path), set(topics), to_columns=True).deferred


def _chunk_of(data: bytes, topic_index: int) -> int:
    """The offset of a byte inside the compressed data of a later chunk of topic ``topic_index``."""
    from twiplab.log import reader as r

    pos, found = 8, []
    while pos < len(data):
        op, length = r.struct.unpack_from("<BQ", data, pos)
        if op == r.Opcode.DATA_END:
            break
        if op == r.Opcode.CHUNK:
            h = r._chunk_header(data, pos + 9, pos + 9 + length)
            index, _, _ = r._message_indexes(data, pos + 9 + length)
            if list(index) == [topic_index + 1]:  # channel ids count from 1 in the order registered
                found.append(h.data_start + (h.data_end - h.data_start) // 2)
        pos += 9 + length
    assert len(found) > 2
    return found[2]


@pytest.mark.parametrize("data_crc", [True, False])
def test_damage_inside_a_chunk_of_another_topic_is_reported_as_by_the_whole_read(tmp_path, data_crc):
    path = tmp_path / "damaged.mcap"
    _write(path, data_crc=data_crc)
    data = bytearray(path.read_bytes())
    data[_chunk_of(bytes(data), TOPICS.index("/b"))] ^= 0x40
    path.write_bytes(bytes(data))
    full = read_log(path)
    assert any("chunk" in d.what for d in full.damage)
    for topics in (("/a",), ("/a", "/c")):
        _same(read_log(path, topics), full, topics)


def test_a_log_cut_short_reads_its_topics_as_the_whole_read_does(tmp_path):
    path = tmp_path / "cut.mcap"
    _write(path, data_crc=True)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    full = read_log(path)
    assert not full.complete
    for topics in (("/a",), ("/c",)):
        _same(read_log(path, topics), full, topics)


def test_a_channel_defined_in_a_chunk_of_another_topic_is_found(tmp_path):
    path = tmp_path / "late.mcap"
    _write(path, data_crc=True, late_channel=True)
    full = read_log(path)
    assert "/c" in full.topics
    for topics in (("/c",), ("/a", "/c")):
        _same(read_log(path, topics), full, topics)
    cut = tmp_path / "late_cut.mcap"  # without the summary that repeats the channel
    cut.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    full = read_log(cut)
    assert "/c" in full.topics and not full.complete
    _same(read_log(cut, ("/c",)), full, ("/c",))
