"""The log reader's bulk paths give what was written: records with variable-length fields (``/link/rx``)
parsed for all messages at once, fixed-layout records split into columns as each chunk is read, a file
mapped rather than read, and only the topics asked for."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from twiplab.log import LogWriter, read_log
from twiplab.log.device_records import LINK_RX
from twiplab.log.records import PLANT_STATE
from twiplab.log.schema import schema_bytes

# (t_s, host_time_ns, transport, data): zeros and empty values (which protobuf leaves out of the message),
# a length of two varint bytes, text beyond ASCII
LINK_ROWS = [
    (0.0, 0, "", b""),
    (0.001, 17, "serial", b"\x00\x01\x02"),
    (0.002, -5, "can", bytes(range(256)) * 3),
    (1e300, 2**62, "sérial ✓", b"\x00" * 127),
    (-0.5, 0, "serial", b"\xff" * 128),
]


def test_records_with_variable_fields_read_back_as_written(tmp_path):
    path = tmp_path / "link.mcap"
    with LogWriter(path, epoch_ns=0) as w:
        for k, row in enumerate(LINK_ROWS * 40):
            w.write(LINK_RX, k * 1_000_000, row)
    log = read_log(path)
    td = log.topic("/link/rx")
    rows = LINK_ROWS * 40
    assert td["t_s"].dtype == np.float64 and td["t_s"].tolist() == [r[0] for r in rows]
    assert td["host_time_ns"].dtype == np.int64 and td["host_time_ns"].tolist() == [r[1] for r in rows]
    assert td["transport"].tolist() == [r[2] for r in rows]
    assert td["data"].tolist() == [r[3] for r in rows]
    assert log.what_is_wrong() is None


def _field(number: int, wire: int, body: bytes) -> bytes:
    return bytes([(number << 3) | wire]) + body


def _link_rx_log(path: Path, payloads: list[bytes]) -> Path:
    """An MCAP file (written by the mcap library) of /link/rx messages with these protobuf payloads."""
    with path.open("wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema(LINK_RX.full_name, "protobuf", schema_bytes(LINK_RX))
        cid = w.register_channel(LINK_RX.topic, "protobuf", sid)
        for k, payload in enumerate(payloads):
            w.add_message(cid, log_time=k, publish_time=k, data=payload)
        w.finish()
    return path


def test_messages_the_bulk_parser_does_not_take_are_decoded_by_protobuf(tmp_path):
    """Fields in another order, repeated (the last one counts) or unknown: valid protobuf, decoded as the
    protobuf runtime does (here: by hand, from the wire format)."""
    data = _field(4, 2, b"\x02hi")
    reordered = data + _field(2, 1, struct.pack("<q", 7)) + _field(1, 1, struct.pack("<d", 2.5))
    repeated = _field(1, 1, struct.pack("<d", 1.0)) + _field(1, 1, struct.pack("<d", 3.0))
    unknown = _field(1, 1, struct.pack("<d", 4.0)) + _field(9, 0, b"\x05")
    path = _link_rx_log(tmp_path / "odd.mcap", [reordered, repeated, unknown])
    td = read_log(path).topic("/link/rx")
    assert td["t_s"].tolist() == [2.5, 3.0, 4.0]
    assert td["host_time_ns"].tolist() == [7, 0, 0]
    assert td["data"].tolist() == [b"hi", b"", b""]


def test_fixed_layout_records_across_many_chunks_read_back_as_written(tmp_path):
    """More rows than one split of columns holds, in many chunks, with rows of a second topic between."""
    path = tmp_path / "state.mcap"
    n = 40_000
    rng = np.random.default_rng(3)
    values = rng.standard_normal((n, 6))
    with LogWriter(path, epoch_ns=0) as w:
        for k in range(n):
            w.write(PLANT_STATE, k * 1_000_000, (*values[k].tolist(), bool(k % 3)))
            if k % 1000 == 0:
                w.write(LINK_RX, k * 1_000_000, (k * 1e-3, k, "serial", b"\x01"))
    log = read_log(path)
    st = log.topic("/twip/state")
    names = [f.name for f in PLANT_STATE.fields]
    for i, name in enumerate(names[:6]):
        assert np.array_equal(st[name], values[:, i]), name
    assert st["is_estimate"].tolist() == [bool(k % 3) for k in range(n)]
    assert np.array_equal(st.log_time_ns, np.arange(n, dtype=np.int64) * 1_000_000)
    assert len(log.topic("/link/rx")) == n // 1000
    only = read_log(path, ["/link/rx"])  # a topic asked for: the others are not kept, nothing is damaged
    assert set(only.topics) == {"/link/rx"} and only.what_is_wrong() is None and only.complete


def test_a_text_field_read_in_bulk_holds_each_message_s_own_text(tmp_path):
    """One text in every message, none (protobuf leaves an empty text out), or texts of one length that
    differ: each message reads back with its own."""
    for texts in (["serial"] * 300, [""] * 300, ["can", "abc", "can", "cañ"] * 75, ["x"] * 299 + ["y"]):
        path = tmp_path / "texts.mcap"
        with LogWriter(path, epoch_ns=0) as w:
            for k, text in enumerate(texts):
                w.write(LINK_RX, k * 1_000_000, (k * 1e-3, k, text, bytes([k % 256])))
        td = read_log(path).topic("/link/rx")
        assert td["transport"].tolist() == texts
        assert td["data"].tolist() == [bytes([k % 256]) for k in range(len(texts))]


def _joined_matches_columns(path, topic: str = "/link/rx") -> None:
    """read_log(joined=("data",)) holds every message's data back to back: what the plain read's column
    of one bytes object per message holds, with the same other columns and times, and the same faults."""
    plain, joined = read_log(path, [topic]), read_log(path, [topic], joined=("data",))
    a, b = plain.topic(topic), joined.topic(topic)
    values = a["data"].tolist()
    assert "data" not in b.columns and b.joined["data"].data == b"".join(values)
    assert (
        b.joined["data"].lengths.tolist() == [len(v) for v in values] and b.joined["data"].split() == values
    )
    assert np.array_equal(a.log_time_ns, b.log_time_ns) and set(a.columns) - {"data"} == set(b.columns)
    for name in b.columns:
        assert a[name].tolist() == b[name].tolist(), name
    assert (plain.damage, plain.complete, plain.what_is_wrong()) == (
        joined.damage,
        joined.complete,
        joined.what_is_wrong(),
    )


def test_a_bytes_field_read_joined_is_the_column_joined(tmp_path):
    path = tmp_path / "link.mcap"
    rows = LINK_ROWS * 40 + [(k * 1e-3, k, "serial", bytes([k % 7]) * (k % 5)) for k in range(3000)]
    with LogWriter(path, epoch_ns=0) as w:
        for k, row in enumerate(rows):
            w.write(LINK_RX, k * 1_000_000, row)
    _joined_matches_columns(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"  # cut short by a crash: what its complete chunks hold
    cut.write_bytes(data[: len(data) * 2 // 3])
    _joined_matches_columns(cut)
    damaged = tmp_path / "damaged.mcap"  # a byte flipped inside a chunk: that chunk skipped, named
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0x20
    damaged.write_bytes(bytes(flipped))
    assert read_log(damaged, ["/link/rx"]).damage
    _joined_matches_columns(damaged)


def test_a_bytes_field_the_runtime_decodes_is_joined_too(tmp_path):
    """Messages the bulk parser leaves to the protobuf runtime (fields out of order): joined the same."""
    payloads = [_field(4, 2, bytes([k]) + b"\xab" * k) + _field(1, 1, struct.pack("<d", k)) for k in range(5)]
    path = _link_rx_log(tmp_path / "odd.mcap", payloads)
    td = read_log(path, joined=("data",)).topic("/link/rx")
    assert td.joined["data"].split() == [b"\xab" * k for k in range(5)]
    assert td["t_s"].tolist() == [0, 1, 2, 3, 4]
    _joined_matches_columns(path)
