"""Every record type twiplab logs, found by topic: the one field table (names, types, units, meaning).

The records are defined once (:mod:`twiplab.log.records` for every run, :mod:`twiplab.log.device_records`
for the daemon's own, :mod:`twiplab.log.wire_records` for the wire messages); code that needs a field's
unit or the list of a topic's fields asks here instead of repeating the names.
"""

from __future__ import annotations

from functools import cache

from twiplab.log.device_records import DEVICE_RECORDS
from twiplab.log.records import CORE_RECORDS
from twiplab.log.schema import FieldSpec, RecordSpec
from twiplab.log.wire_records import log_record_specs


@cache
def all_specs() -> tuple[RecordSpec, ...]:
    """Every record twiplab writes: the common topics, the daemon's, and one per wire message."""
    return (*CORE_RECORDS, *DEVICE_RECORDS, *log_record_specs())


@cache
def decodable_specs() -> tuple[RecordSpec, ...]:
    """Every record layout a twiplab log may hold: today's, and each record with enums as logs written
    before enums were declared hold it (plain fixed-width integers): those logs keep their bulk decoding."""
    current = all_specs()
    return (*current, *(s.without_enums() for s in current if s.enums))


@cache
def _by_topic() -> dict[str, RecordSpec]:
    return {spec.topic: spec for spec in all_specs()}


def spec_for_topic(topic: str) -> RecordSpec:
    """The record logged on ``topic``; KeyError naming the topic if twiplab logs none there."""
    try:
        return _by_topic()[topic]
    except KeyError:
        raise KeyError(f"twiplab logs no record on {topic!r}") from None


def field_of(topic: str, name: str) -> FieldSpec:
    """The field ``name`` of the record on ``topic`` (type, unit, meaning)."""
    return spec_for_topic(topic).field(name)
