"""Logging: typed records, the sink interface, the MCAP writer and the one reader.

Typical use::

    from twiplab.log import LogWriter, read_log

    with LogWriter("run.mcap") as w:
        w.write(PLANT_STATE, t_ns, values)
    log = read_log("run.mcap")            # LogFormatError (one line) if nothing can be shown
    theta = log.topic("/twip/state")["pitch_rad"]
    problem = log.what_is_wrong()          # None, or the one line a command prints (exit 2)
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from twiplab.log.reader import ChannelInfo, Damage, Log, TopicData, read_log, what_is_wrong
    from twiplab.log.sink import Sink
    from twiplab.log.writer import LogWriter, experiment_metadata, run_metadata

# Imported on first use: `twiplab log info` and twiplab.log.paths need neither numpy nor the protocol.
_WHERE = {
    "ChannelInfo": "reader",
    "Damage": "reader",
    "Log": "reader",
    "TopicData": "reader",
    "read_log": "reader",
    "what_is_wrong": "reader",
    "Sink": "sink",
    "LogWriter": "writer",
    "experiment_metadata": "writer",
    "run_metadata": "writer",
}


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'twiplab.log' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"twiplab.log.{module}"), name)
    globals()[name] = value
    return value


__all__ = [
    "ChannelInfo",
    "Damage",
    "Log",
    "LogWriter",
    "Sink",
    "TopicData",
    "experiment_metadata",
    "read_log",
    "run_metadata",
    "what_is_wrong",
]
