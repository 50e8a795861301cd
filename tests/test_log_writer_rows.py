"""The writer's row path (each fixed-layout row packed as it is written, LinkBytes-shaped records in one
pack) gives, message by message, the bytes the record's own codec encodes, in the order written: for odd
rows too (an enum value beyond one byte, numbers of another type), mixed into blocks of ordinary rows, with
metadata between them; read back through the ``mcap`` library (indexed and streamed, CRCs checked)."""

from __future__ import annotations

import io

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from twiplab import protocol as p
from twiplab.log.device_records import LINK_RX
from twiplab.log.records import CONTROLLER_STATE, PLANT_STATE
from twiplab.log.schema import RecordCodec
from twiplab.log.wire_records import log_record_specs
from twiplab.log.writer import LogWriter

WIRE = {s.name: s for s in log_record_specs()}
TELEMETRY, PARAM_VALUE = WIRE["Telemetry"], WIRE["ParamValue"]
_MODE_AT = TELEMETRY.field_names.index("device_mode")
_CONTROLLER_AT = CONTROLLER_STATE.field_names.index("controller")

_RANGE = {"i16": (-(2**15), 2**15 - 1), "i32": (-(2**31), 2**31 - 1), "u8": (0, 255), "u16": (0, 65535)}
_RANGE["u32"] = (0, 2**32 - 1)
u8_enum = st.one_of(st.integers(0, 127), st.integers(128, 255))  # 128..255: the general layout
floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0]))


@st.composite
def telemetry_rows(draw: st.DrawFn) -> tuple:
    row = [draw(st.integers(*_RANGE[f.type])) for f in TELEMETRY.fields]
    row[_MODE_AT] = draw(u8_enum)
    if draw(st.booleans()):  # a numpy integer, as bulk-decoded frames carry them
        row[1] = np.int64(abs(row[1]))
    return tuple(row)


@st.composite
def controller_rows(draw: st.DrawFn) -> tuple:
    row = [draw(floats) for _ in CONTROLLER_STATE.fields]
    row[_CONTROLLER_AT] = draw(u8_enum)
    if draw(st.booleans()):
        row[0] = draw(st.integers(-(2**40), 2**40))  # an integer where the field is a double
    return tuple(row)


param_rows = st.tuples(
    st.integers(0, 65535), st.floats(allow_nan=False, width=32), st.integers(0, 127)
)  # ParamValue: id, f32 value, status
link_rows = st.tuples(
    floats,
    st.integers(-(2**63), 2**63 - 1),
    st.sampled_from(["serial", "can", ""]),
    st.one_of(st.binary(max_size=300), st.binary(min_size=1, max_size=5).map(bytearray)),
)

rows = st.one_of(
    st.tuples(st.just(TELEMETRY), telemetry_rows()),
    st.tuples(st.just(CONTROLLER_STATE), controller_rows()),
    st.tuples(st.just(PARAM_VALUE), param_rows),
    st.tuples(st.just(LINK_RX), link_rows),
)


CODECS = {spec.topic: RecordCodec(spec) for spec in (TELEMETRY, CONTROLLER_STATE, PARAM_VALUE, LINK_RX)}


def _expected(spec, row) -> bytes:
    """The codec's message (protobuf's own encoder takes bytes where the writer also takes a bytearray)."""
    return CODECS[spec.topic].encode([bytes(v) if isinstance(v, bytearray) else v for v in row])


def _messages(data: bytes) -> dict[str, list[tuple[int, int, bytes]]]:
    got: dict[str, list[tuple[int, int, bytes]]] = {}
    for _, channel, message in make_reader(io.BytesIO(data)).iter_messages(log_time_order=False):
        got.setdefault(channel.topic, []).append((message.log_time, message.sequence, message.data))
    return got


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(rows, st.integers(0, 255)), min_size=1, max_size=300), st.integers(1, 97))
def test_every_row_is_its_codecs_message_in_the_order_written(written, metadata_every):
    buf = io.BytesIO()
    want: dict[str, list[tuple[int, int, bytes]]] = {}
    # a block of rows every 0.1 s of log time, a closed chunk every 0.4 s: 2.5 ms a row crosses several
    with LogWriter(buf, epoch_ns=0, foxglove=False) as log:
        for i, ((spec, row), seq) in enumerate(written):
            t_ns = 2_500_000 * i
            log.write(spec, t_ns, row, seq)
            want.setdefault(spec.topic, []).append((t_ns, seq, _expected(spec, row)))
            if i % metadata_every == 0:  # metadata between the rows (buffered before a chunk)
                log.metadata(f"note{i}", {"i": str(i)})
    data = buf.getvalue()
    assert _messages(data) == want
    # streamed: every record, with the chunks' CRCs checked, and the summary's chunk offsets are chunks
    records = list(StreamReader(io.BytesIO(data), emit_chunks=True, validate_crcs=True).records)
    chunks = [r for r in records if type(r).__name__ == "Chunk"]
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None and len(summary.chunk_indexes) == len(chunks)
    for index in summary.chunk_indexes:
        assert data[index.chunk_start_offset] == 0x06  # the Chunk opcode
        assert index.chunk_length == int.from_bytes(data[index.chunk_start_offset + 1 :][:8], "little") + 9


def test_an_enum_value_no_protobuf_enum_takes_stops_the_block_with_the_codecs_error():
    row = [0] * len(TELEMETRY.fields)
    row[_MODE_AT] = -1
    codec = RecordCodec(TELEMETRY)
    with pytest.raises(ValueError, match=r"Telemetry\.device_mode: -1 is not a u8 value"):
        codec.encode(row)
    log = LogWriter(io.BytesIO(), epoch_ns=0, foxglove=False)
    log.write(TELEMETRY, 0, [1] * len(TELEMETRY.fields))
    log.write(TELEMETRY, 1_000_000, row)
    with pytest.raises(ValueError, match=r"Telemetry\.device_mode: -1 is not a u8 value"):
        log.close()


def test_a_value_of_the_wrong_type_is_refused_as_the_codec_refuses_it():
    log = LogWriter(io.BytesIO(), epoch_ns=0, foxglove=False)
    with pytest.raises(TypeError, match="a bytes field takes text or bytes, not int"):
        log.write(LINK_RX, 0, (0.5, 7, "serial", 3))


def test_the_wire_messages_as_the_daemon_logs_them():
    """Telemetry and Command tuples as decoded (the message is the row) are their codec's messages."""
    tel = p.Telemetry(*range(1, len(p.Telemetry._fields) + 1))
    cmd = p.Command(-300, 300, int(p.Mode.ARMED), 7)
    buf = io.BytesIO()
    with LogWriter(buf, epoch_ns=5) as log:
        log.write(TELEMETRY, 0, tel, 3)
        log.write(WIRE["Command"], 0, cmd, 4)
    got = _messages(buf.getvalue())
    assert got["/wire/telemetry"] == [(5, 3, RecordCodec(TELEMETRY).encode(tel))]
    assert got["/wire/command"] == [(5, 4, RecordCodec(WIRE["Command"]).encode(cmd))]


def _state_row(k: int) -> tuple:
    return (k * 1e-3, 0.5 * k, -0.25 * k, k * 1e-6, 0.0, 1.0, k % 2 == 0)


def _link_row(k: int) -> tuple:
    return (k * 1e-3, 10 * k, "pty", bytes([k % 256]) * (k % 7))


@pytest.mark.parametrize(
    "spec, row", [(PLANT_STATE, _state_row), (LINK_RX, _link_row)], ids=["fixed", "bytes"]
)
def test_columns_after_rows_of_the_same_topic_come_after_them_on_the_file(spec, row):
    # rows still held in the writer's block when a block of columns of the same topic arrives
    buf = io.BytesIO()
    with LogWriter(buf, epoch_ns=0, foxglove=False) as log:
        for k in range(10):
            log.write(spec, 1_000_000 * k, row(k))
        ks = range(10, 20)
        columns = [list(c) for c in zip(*map(row, ks), strict=True)]
        log.write_columns(spec, [1_000_000 * k for k in ks], columns)
    codec = RecordCodec(spec)
    got = _messages(buf.getvalue())[spec.topic]  # in file order
    assert [(t, m) for t, _, m in got] == [(1_000_000 * k, codec.encode(list(row(k)))) for k in range(20)]
