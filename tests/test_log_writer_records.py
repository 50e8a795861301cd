"""The writer's bulk-built records are the messages protobuf itself encodes: any MCAP/protobuf reader
decodes them (read back here with the ``mcap`` library, compared with the protobuf library's bytes)."""

from __future__ import annotations

import io
import math

from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from twiplab.log.device_records import LINK_RX
from twiplab.log.records import ACTUATOR, EVENT, PLANT_STATE
from twiplab.log.schema import RecordCodec
from twiplab.log.writer import LogWriter

floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0]))
texts = st.text(max_size=40)
link_rows = st.tuples(
    floats, st.integers(-(2**63), 2**63 - 1), texts, st.binary(max_size=120)
)  # t_s, host_time_ns, transport, data
event_rows = st.tuples(floats, texts, texts, texts)
plant_rows = st.tuples(floats, floats, floats, floats, floats, floats, st.booleans())
actuator_rows = st.tuples(floats, floats, floats, floats, floats, floats, st.booleans(), st.booleans())


@settings(max_examples=40, deadline=None)
@given(
    st.lists(link_rows, max_size=30),
    st.lists(event_rows, max_size=10),
    st.lists(plant_rows, max_size=30),
    st.lists(actuator_rows, max_size=30),
    st.integers(0, 255),
)
def test_every_record_reads_back_as_protobufs_own_encoding(links, events, plants, actuators, seq):
    buf = io.BytesIO()
    rows = {LINK_RX: links, EVENT: events, PLANT_STATE: plants, ACTUATOR: actuators}
    with LogWriter(buf, epoch_ns=0, foxglove=False) as log:
        for spec, values in rows.items():
            for i, row in enumerate(values):
                log.write(spec, 1_000_000 * i, row, seq)
    buf.seek(0)
    got: dict[str, list[tuple[int, int, bytes]]] = {}
    for _, channel, message in make_reader(buf).iter_messages(log_time_order=False):
        got.setdefault(channel.topic, []).append((message.log_time, message.sequence, message.data))
    for spec, values in rows.items():
        codec = RecordCodec(spec)
        want = [(1_000_000 * i, seq, codec.encode(row)) for i, row in enumerate(values)]
        assert got.get(spec.topic, []) == want, spec.name


def test_columns_and_rows_make_the_same_records():
    t = [0.0, 0.001, 0.002]
    columns = [t, [1.0, math.nan, -0.0], [2.0, 3.0, 4.0], [0.1, 0.2, 0.3], [0.0, 0.0, 1.0], [5.0, 6.0, 7.0]]
    columns.append([True, False, True])
    t_ns = [0, 1_000_000, 2_000_000]
    by_rows, by_columns = io.BytesIO(), io.BytesIO()
    with LogWriter(by_rows, epoch_ns=0) as log:
        for k, row in enumerate(zip(*columns, strict=True)):
            log.write(PLANT_STATE, t_ns[k], row)
    with LogWriter(by_columns, epoch_ns=0) as log:
        log.write_columns(PLANT_STATE, t_ns, columns)

    def messages(buf: io.BytesIO) -> list[tuple[str, int, bytes]]:
        buf.seek(0)
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(buf).iter_messages()]

    assert messages(by_rows) == messages(by_columns)
    assert [topic for topic, _, _ in messages(by_rows)].count(PLANT_STATE.topic) == 3


def test_an_enum_value_beyond_one_byte_is_logged_as_it_is():
    """Open proto3 enums: a value the enum does not declare (here 200) still reads back unchanged."""
    from twiplab.log.records import CONTROLLER_STATE
    from twiplab.recorder import controller_state_row

    rows = [
        controller_state_row(0.001 * i, "smc", (0, 0, 0, 0), (0, 0, 0, 0), None, 1.0, 1.0) for i in range(3)
    ]
    odd = list(rows[1])
    odd[CONTROLLER_STATE.field_names.index("controller")] = 200
    rows[1] = tuple(odd)
    buf = io.BytesIO()
    with LogWriter(buf, epoch_ns=0, foxglove=False) as log:
        for i, row in enumerate(rows):
            log.write(CONTROLLER_STATE, 1_000_000 * i, row)
    buf.seek(0)
    codec = RecordCodec(CONTROLLER_STATE)
    got = [m.data for _, _, m in make_reader(buf).iter_messages()]
    assert got == [codec.encode(r) for r in rows]
    assert [codec.decode(d)["controller"] for d in got] == [1, 200, 1]
