"""Reading a recording: a device log's raw frames re-decoded into what the daemon processed and sent."""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from twiplab import protocol as p
from twiplab.config import Experiment, experiment_from_log_metadata
from twiplab.errors import TwiplabError
from twiplab.log import Log, read_log
from twiplab.log.reader import JoinedBytes, TopicData
from twiplab.pipeline import unwrap_time_us
from twiplab.protocol.bulk import as_messages, decode_stream_bulk, message_array

STATE_NAMES = ("wheel_angle_rad", "wheel_rate_rad_s", "pitch_rad", "pitch_rate_rad_s")
STATE_UNITS = ("rad", "rad/s", "rad", "rad/s")

# what controller and plant replay read (the other topics of a session are not needed), in two parts:
# what the device sent (the Telemetry: all the estimator needs), and the rest (what the host sent and did)
RECEIVED_TOPICS = ("/link/rx", "/wire/host_hello")
SENT_TOPICS = ("/link/tx", "/twip/state", "/twip/actuator", "/twip/event")
_WIRE_TOPICS = (*RECEIVED_TOPICS, *SENT_TOPICS)
_TRUTH_TOPIC = "/sim/truth"  # the simulated plant's true state: plant mode compares with it


@contextmanager
def gc_paused() -> Iterator[None]:
    """No cyclic garbage collection while hundreds of thousands of small acyclic objects (decoded messages,
    rows) are made: the collector would walk them again and again (about 40 % of a replay's time)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


class ReplayError(TwiplabError):
    """A log that cannot be replayed (one line: the file and what is wrong)."""


@dataclass
class Recording:
    """What a device log says happened on the wire, re-decoded from its raw bytes.

    The processed Telemetry and the Commands answering them are held as arrays of their raw field values
    (:func:`~twiplab.protocol.bulk.message_array`: one structured array per message, no object per frame);
    :attr:`telemetry` and :attr:`commands` give them as message objects when a caller wants those."""

    path: Path
    log: Log
    experiment: Experiment
    kind: str  # "device" (twiplab run) or "sim" (twiplab sim)
    link_kind: str = ""  # "serial" or "can"
    info: p.DeviceInfo | None = None  # the handshake's answer
    # processed by the daemon, in order (raw field values, one row per Telemetry)
    telemetry_array: np.ndarray = field(default_factory=lambda: message_array("Telemetry"))
    # the answers, one per processed Telemetry (raw field values, one row per Command)
    command_array: np.ndarray = field(default_factory=lambda: message_array("Command"))
    start_command: p.Command | None = None
    rx_stats: dict[str, int] = field(default_factory=dict)
    device_resets: int = 0  # DeviceInfo with handshake NO_HELLO after the handshake
    events: list[tuple[int, int, int]] = field(default_factory=list)  # device Events: (time_us, code, detail)
    first_hash: int | None = None  # the protocol hash of the first DeviceInfo received

    @cached_property
    def telemetry(self) -> list[p.Telemetry]:
        """The processed Telemetry as message objects (made on first use)."""
        return as_messages(p.Telemetry, self.telemetry_array)  # type: ignore[return-value]

    @cached_property
    def commands(self) -> list[p.Command]:
        """The Commands answering them as message objects (made on first use)."""
        return as_messages(p.Command, self.command_array)  # type: ignore[return-value]

    @property
    def samples(self) -> int:
        """Samples the session holds: Telemetry answered by a Command and logged as a state row."""
        return min(len(self.telemetry_array), len(self.command_array), len(self.log.topic("/twip/state")))

    @property
    def end_note(self) -> str:
        st = self.log.topic("/twip/state")
        end = f"t = {st.t[-1]:.3f} s" if len(st) else "its start"
        if self.log.complete:
            return f"the log is complete; it ends at {end}"
        return f"the log was cut short ({self.log.problem or 'no summary'}); it holds the session up to {end}"


def telemetry_seconds(tels: list[p.Telemetry] | np.ndarray) -> np.ndarray:
    """Experiment time [s] of each Telemetry sample (message objects, or a Telemetry array): what
    :class:`~twiplab.pipeline.DeviceClock` gives sample by sample (the device time unwrapped, t = 0 at the
    first), for all at once."""
    if isinstance(tels, np.ndarray):
        raw = tels["time_us"]
    else:
        raw = np.fromiter((tel.time_us for tel in tels), dtype=np.int64, count=len(tels))
    full = unwrap_time_us(raw)
    return (full - full[0]) * 1e-6 if len(full) else np.zeros(0)


def experiment_of(log: Log, path: Path, overrides: list[str] | None = None) -> Experiment:
    meta = log.metadata.get("twiplab.experiment", {})
    if not meta.get("resolved"):
        raise ReplayError(f"{path}: no twiplab experiment metadata: not a log written by twiplab run/sim")
    return experiment_from_log_metadata(meta, f"{path} (recorded experiment)", overrides or ())


def _decode(kind: str, chunks: Any) -> tuple[list[p.Decoded], dict[str, int]]:
    items: list[p.Decoded] = []
    if kind == "can":
        from twiplab.link import split_can_raw  # here: the link layer imports every transport (python-can)

        reasm = p.can.CanReassembler()
        for data in chunks:
            for can_id, frame in split_can_raw(bytes(data)):
                items.extend(reasm.feed(can_id, frame))
        return items, reasm.stats.as_dict()
    dec = p.StreamDecoder()
    for data in chunks:
        items.extend(dec.feed(bytes(data)))
    return items, dec.stats.as_dict()


def _recorded_hash(log: Log) -> int | None:
    text = log.metadata.get("twiplab.run", {}).get("protocol_hash")
    if text:
        try:
            return int(text, 0)
        except ValueError:
            return None
    hello = log.topics.get("/wire/host_hello")
    if hello is not None and len(hello):
        return int(hello["protocol_hash"][0])
    return None


def _take_session(received: list[p.Message], rec: Recording) -> None:
    """What the daemon processed of the received messages (in stream order): everything after the first
    DeviceInfo answering its HostHello with handshake MATCH (see the package docstring)."""
    after_handshake = False
    telemetry: list[p.Telemetry] = []
    for msg in received:
        if isinstance(msg, p.DeviceInfo):
            if rec.first_hash is None:
                rec.first_hash = msg.protocol_hash
            if not after_handshake and msg.handshake == p.Handshake.MATCH:
                after_handshake = True
                rec.info = msg
            elif after_handshake and msg.handshake == p.Handshake.NO_HELLO:
                rec.device_resets += 1
            continue
        if not after_handshake:
            continue
        if isinstance(msg, p.Telemetry):
            telemetry.append(msg)
        elif isinstance(msg, p.Event):
            rec.events.append((msg.time_us, msg.code, msg.detail))
    rec.telemetry_array = message_array("Telemetry", telemetry)


def _take_session_bulk(bulk: Any, rec: Recording) -> None:
    """:func:`_take_session` on a bulk-decoded stream: by each frame's position in the stream (the
    Telemetry stay an array; the other messages are few)."""
    infos = bulk.messages("DeviceInfo")
    if not infos:
        return
    rec.first_hash = infos[0].protocol_hash
    info_at = bulk.position["DeviceInfo"]
    match = [i for i, m in enumerate(infos) if m.handshake == p.Handshake.MATCH]
    if not match:
        return
    rec.info = infos[match[0]]
    start = int(info_at[match[0]])  # stream position of the handshake's answer
    rec.device_resets = sum(
        1
        for m, at in zip(infos, info_at.tolist(), strict=True)
        if at > start and m.handshake == p.Handshake.NO_HELLO
    )
    tel = bulk.fields.get("Telemetry")
    if tel is not None:
        after = np.flatnonzero(bulk.position["Telemetry"] > start)
        rec.telemetry_array = tel[after[0] :] if len(after) else tel[:0]
    events = bulk.messages("Event")
    for m, at in zip(events, bulk.position.get("Event", np.zeros(0, np.int64)).tolist(), strict=True):
        if at > start:
            rec.events.append((m.time_us, m.code, m.detail))


def load_recording(path: str | Path, *, need_wire: bool = True, need_truth: bool = True) -> Recording:
    """Read a log and re-decode its raw frames. Raises :class:`ReplayError` (one line) if it cannot.

    Only the topics replay uses are read (``need_wire=False``: every topic, no re-decoding);
    ``need_truth=False``: not the simulated plant's true state either (controller mode does not use it)."""
    with gc_paused():
        return _load_recording(Path(path), need_wire, need_truth)


def _load_recording(path: Path, need_wire: bool, need_truth: bool = True) -> Recording:
    topics = (*_WIRE_TOPICS, *((_TRUTH_TOPIC,) if need_truth else ())) if need_wire else None
    rec = _opened(path, topics)
    if not need_wire:
        return rec
    rx = _received_link(rec, with_tx=True)
    rx_data, tx_data = _link_bytes(rx, path), _link_bytes(rec.log.topics["/link/tx"], path)
    _take_received(rec, rx_data)
    commands = sent_commands(rec.link_kind, tx_data)
    _check_handshake(rec)
    _take_sent(rec, commands)
    return rec


def load_received(path: str | Path) -> Recording:
    """The part of :func:`load_recording` (``need_truth=False``) that the estimator needs, read alone:
    :data:`RECEIVED_TOPICS` (every frame the device sent, re-decoded: the Telemetry the daemon processed,
    the handshake's answer), without the other topics and Commands (:func:`read_sent`, joined to it by
    :func:`with_sent`). Raises :class:`ReplayError` as :func:`load_recording` does for what it reads."""
    path = Path(path)
    with gc_paused():
        rec = _opened(path, RECEIVED_TOPICS)
        _take_received(rec, _link_bytes(_received_link(rec, with_tx=False), path))
        _check_handshake(rec)
        return rec


def read_sent(path: str | Path) -> tuple[Log, np.ndarray]:
    """The other part: :data:`SENT_TOPICS` of the log (what the host sent, its state and actuator rows), and
    the Commands in its ``/link/tx`` frames (decoded by the transport that topic names). Raises
    :class:`ReplayError` if there are none."""
    path = Path(path)
    with gc_paused():
        log = _opened(path, SENT_TOPICS).log
        tx = log.topics.get("/link/tx")
        if tx is None or not len(tx):
            raise ReplayError(f"{path}: no raw frames in /link/tx")
        return log, sent_commands(str(tx["transport"][0]), _link_bytes(tx, path))


def with_sent(rec: Recording, sent: Log, commands: np.ndarray) -> Recording | None:
    """The recording :func:`load_recording` (``need_truth=False``) gives, from its two parts read apart: a
    recording of :func:`load_received`, and the log and Commands of :func:`read_sent` of the same file
    (each part reads the whole file's structure: its metadata, chunk headers, the data section's CRC and
    the summary, and checks them). None unless both read a sound file (complete, nothing damaged, nothing
    undecodable) whose two links have the same transport: a file that is not is read whole
    (:func:`load_recording`), so what is said about it stays the same."""
    same_file = (sent.file_size, sent.metadata) == (rec.log.file_size, rec.log.metadata)
    tx = sent.topics.get("/link/tx")
    if not (same_file and _sound(rec.log) and _sound(sent)) or tx is None:
        return None
    if str(tx["transport"][0]) != rec.link_kind:
        return None
    whole = replace(rec, log=replace(rec.log, topics={**rec.log.topics, **sent.topics}))
    _take_sent(whole, commands)
    return whole


def _sound(log: Log) -> bool:
    return log.complete and log.problem is None and not log.damage and not log.undecodable


def _opened(path: Path, topics: tuple[str, ...] | None) -> Recording:
    """The recording's log (``topics`` of it; None: all, joined bytes not asked for), and its experiment."""
    if not path.exists():
        raise ReplayError(f"{path}: no such file")
    if path.is_dir():
        raise ReplayError(f"{path}: is a directory, expected an MCAP log")
    log = read_log(path, topics, need_messages=False, joined=("data",) if topics is not None else ())
    kind = log.metadata.get("twiplab.run", {}).get("kind", "")
    return Recording(path=path, log=log, experiment=experiment_of(log, path), kind=kind)


def _received_link(rec: Recording, *, with_tx: bool) -> TopicData:
    """The recording's /link/rx, its transport noted (``link_kind``), once the log is known to speak this
    protocol and to hold frames (and, ``with_tx``, a /link/tx); else ReplayError."""
    _check_protocol(rec)
    rx = rec.log.topics.get("/link/rx")
    if rx is None or not len(rx) or (with_tx and rec.log.topics.get("/link/tx") is None):
        raise _no_frames(rec)
    rec.link_kind = str(rx["transport"][0])
    return rx


def _check_protocol(rec: Recording) -> None:
    recorded = _recorded_hash(rec.log)
    if recorded is not None and recorded != p.PROTOCOL_HASH:
        raise ReplayError(
            f"{rec.path}: recorded with protocol 0x{recorded:08x}, this twiplab speaks "
            f"0x{p.PROTOCOL_HASH:08x}: its frames do not decode with this version (replay it with the "
            "twiplab that recorded it)"
        )


def _no_frames(rec: Recording) -> ReplayError:
    return ReplayError(
        f"{rec.path}: no raw frames (/link/rx, /link/tx): a log of `twiplab {rec.kind or '?'}`, "
        "not of `twiplab run` (controller and plant replay need a device session)"
    )


def _take_received(rec: Recording, rx_data: JoinedBytes) -> None:
    """The session in the received frames: the Telemetry processed, the handshake's answer, events."""
    if rec.link_kind == "can":
        received, rec.rx_stats = _decode(rec.link_kind, rx_data.split())
        _take_session([it.message for it in received], rec)
    else:  # serial: the whole recorded stream at once, one numpy array per message
        rx_bulk = decode_stream_bulk(rx_data.data)
        rec.rx_stats = rx_bulk.stats.as_dict()
        _take_session_bulk(rx_bulk, rec)


def sent_commands(link_kind: str, tx_data: JoinedBytes) -> np.ndarray:
    """The Commands in the frames the host sent (``/link/tx``), as a Command array."""
    if link_kind == "can":
        sent, _ = _decode(link_kind, tx_data.split())
        return message_array("Command", [it.message for it in sent if isinstance(it.message, p.Command)])
    return decode_stream_bulk(tx_data.data).fields.get("Command", message_array("Command"))


def _check_handshake(rec: Recording) -> None:
    if rec.info is None:
        if rec.first_hash is not None and rec.first_hash != p.PROTOCOL_HASH:
            raise ReplayError(
                f"{rec.path}: the device answered with protocol 0x{rec.first_hash:08x}, this twiplab speaks "
                f"0x{p.PROTOCOL_HASH:08x}: the session never armed"
            )
        raise ReplayError(f"{rec.path}: no handshake answer (DeviceInfo with handshake MATCH) in /link/rx")


def _take_sent(rec: Recording, commands: np.ndarray) -> None:
    """The first Command (DISARMED, sent before the session) and the ones answering each Telemetry."""
    if len(commands):
        rec.start_command = as_messages(p.Command, commands[:1])[0]  # type: ignore[assignment]
        rec.command_array = commands[1:]


def _link_bytes(td: TopicData, path: Path) -> JoinedBytes:
    """The bytes a link topic (``/link/rx``, ``/link/tx``) carried, every message's back to back."""
    data = td.joined.get("data")
    if data is None:
        raise ReplayError(f"{path}: {td.topic} holds no raw bytes (its records have no data field)")
    return data


def recording_facts(rec: Recording) -> dict[str, Any]:
    """What a recording holds, for ``recording:`` expectations: how it ended, device events, errors."""
    ev = rec.log.topics.get("/twip/event")
    outcome = "end"
    if ev is not None and len(ev):
        error_codes = [str(c) for c, s in zip(ev["code"], ev["severity"], strict=True) if str(s) == "error"]
        if error_codes:
            outcome = error_codes[-1]
    names = sorted(
        {p.EventCode(code).name for _, code, _ in rec.events if code in p.EventCode._value2member_map_}
        | ({"RESET"} if rec.device_resets else set())
    )
    s = rec.rx_stats
    errors = sum(
        s.get(k, 0)
        for k in (
            "crc_errors",
            "framing_errors",
            "unknown_ids",
            "oversize_frames",
            "length_errors",
            "torn_samples",
        )
    )
    return {"outcome": outcome, "events": names, "rx_errors": errors, "samples": rec.samples}
