"""Logging: typed records, the sink interface, the MCAP writer and the one reader.

Typical use::

    from twiplab.log import LogWriter, read_log

    with LogWriter("run.mcap") as w:
        w.write(PLANT_STATE, t_ns, values)
    log = read_log("run.mcap")            # LogFormatError (one line) if nothing can be shown
    theta = log.topic("/twip/state")["pitch_rad"]
    problem = log.what_is_wrong()          # None, or the one line a command prints (exit 2)
"""

from twiplab.log.reader import ChannelInfo, Damage, Log, TopicData, read_log, what_is_wrong
from twiplab.log.sink import Sink
from twiplab.log.writer import LogWriter, experiment_metadata, run_metadata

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
