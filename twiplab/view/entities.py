"""The Rerun entity paths of a twiplab log, and the one mapping from log records to Rerun data.

:class:`EntityMapper` is fed blocks of records exactly as a sink receives them (topic, times, per-field
columns), whether the block is 20 rows of a live run or a whole column read from a file; it returns
:class:`Send` items (Arrow record batches for time-indexed data, archetypes for static data) that
:func:`apply` sends to a ``rerun.RecordingStream``. Live view and ``twiplab view`` both use it, so they
produce the same entities.

Entity paths
============

``<topic>/<field>``
    Every numeric (and boolean, as 0/1) field of every topic, at full rate, as ``Scalars``: e.g.
    ``/twip/state/pitch_rad``, ``/twip/control/sigma``, ``/wire/telemetry/gyro_x``. Each topic path part and
    the field name are escaped with ``rr.escape_entity_path_part``. ``t_s`` is not repeated: it is the
    timeline itself. Columns that are NaN throughout a block are not sent; in a column with long constant
    stretches (flags, modes, counters) the samples inside a stretch are not sent (the line drawn through
    the rest is the same, see :func:`constant_run_interiors`). String and bytes fields are not shown, except:
``/twip/event``
    ``TextLog`` of the Event records (``[code] message``, level from the severity).
``/derived/reference/x1_d`` … ``x4_d``
    The desired state x_d from the experiment (two points per block: it is constant).
``/derived/sigma_band/upper``, ``/derived/sigma_band/lower``
    ±φ, the boundary layer, when the controller's switching is ``sat`` or ``tanh``.
``/scene/robot/...``  (world: ``/scene``, ground grid ``/scene/ground``)
    The 3D robot (see :data:`ROBOT_ENTITIES`), moving with ψ and θ, the body coloured by the sign of σ.
    Its pose is decimated to ``robot_rate_hz`` (50 Hz by default): the first sample of every 20 ms.

Timeline: ``time``, a duration: the log time (experiment time, t = 0 at the first controller sample).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

from twiplab.quantities import (
    ACTUATOR_QUANTITIES,
    CONTROL_QUANTITIES,
    LEFT,
    REFERENCE,
    RIGHT,
    STATES,
    lighter,
)

TIMELINE = "time"

ROBOT = "/scene/robot"
ROBOT_BODY = "/scene/robot/body"
ROBOT_AXLE = "/scene/robot/axle"
WHEEL_LEFT = "/scene/robot/wheel_left"
WHEEL_RIGHT = "/scene/robot/wheel_right"
WHEEL_LEFT_SPIN = "/scene/robot/wheel_left/spin"
WHEEL_RIGHT_SPIN = "/scene/robot/wheel_right/spin"
GROUND = "/scene/ground"
WORLD = "/scene"
SIGMA_UPPER = "/derived/sigma_band/upper"
SIGMA_LOWER = "/derived/sigma_band/lower"
EVENT_TOPIC = "/twip/event"
STATE_TOPIC = "/twip/state"
CONTROL_TOPIC = "/twip/control"

ROBOT_ENTITIES = (ROBOT, ROBOT_BODY, ROBOT_AXLE, WHEEL_LEFT, WHEEL_RIGHT, WHEEL_LEFT_SPIN, WHEEL_RIGHT_SPIN)

TRUTH_TOPIC = "/sim/truth"
ACTUATOR_TOPIC = "/twip/actuator"

COLOR_SIGMA_POS = (230, 110, 40, 255)  # σ > 0
COLOR_SIGMA_NEG = (40, 120, 230, 255)  # σ < 0
COLOR_SIGMA_NONE = (150, 150, 150, 255)  # σ = 0 or undefined (not an SMC)

_PALETTE = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
)  # fmt: skip

# Every series: min/max aggregation when several samples share a pixel, so the chattering of u and σ and
# every peak stay visible (Rerun's default averages them away).
AGGREGATION = rr.components.AggregationPolicy.MinMax


@dataclass(frozen=True)
class SeriesStyle:
    label: str
    colour: tuple[int, int, int]
    width: float = 1.5


def _known_styles() -> dict[tuple[str, str], SeriesStyle]:
    """The paper's quantities (one colour each, :mod:`twiplab.quantities`); the truth lighter."""
    out: dict[tuple[str, str], SeriesStyle] = {}
    for q in STATES:
        out[(STATE_TOPIC, q.field)] = SeriesStyle(q.symbol, q.colour)
        out[(TRUTH_TOPIC, q.field)] = SeriesStyle(f"{q.symbol.split(' ')[0]} truth", lighter(q.colour), 1.0)
    for q in CONTROL_QUANTITIES:
        out[(CONTROL_TOPIC, q.field)] = SeriesStyle(q.symbol, q.colour)
    for q in ACTUATOR_QUANTITIES:
        out[(ACTUATOR_TOPIC, q.field)] = SeriesStyle(q.symbol, q.colour, _side_width(q.field))
    return out


def _side_width(name: str) -> float:
    """Left wide, right narrow: where both wheels get the same value, the left shows either side of the
    right instead of vanishing under it."""
    return 3.5 if "left" in name else (1.2 if "right" in name else 1.5)


KNOWN_STYLES = _known_styles()


def series_style(topic: str, name: str, index: int = 0) -> SeriesStyle:
    """Label and colour of the series ``topic``/``name``: the table above, else left blue / right red, else
    a palette colour by field position."""
    known = KNOWN_STYLES.get((topic, name))
    if known is not None:
        return known
    if "left" in name or "right" in name:  # per wheel; what was applied paler than what was asked
        colour = LEFT if "left" in name else RIGHT
        return SeriesStyle(name, lighter(colour) if "applied" in name else colour, _side_width(name))
    return SeriesStyle(name, _PALETTE[index % len(_PALETTE)])


_SCALAR_META = {
    b"rerun:kind": b"data",
    b"rerun:archetype": b"rerun.archetypes.Scalars",
    b"rerun:component": b"Scalars:scalars",
    b"rerun:component_type": b"rerun.components.Scalar",
}
_INDEX_META = {b"rerun:kind": b"index", b"rerun:index_name": TIMELINE.encode()}
_LEVELS = {"info": "INFO", "warning": "WARN", "warn": "WARN", "error": "ERROR", "debug": "DEBUG"}


def series_lines(style: SeriesStyle) -> rr.SeriesLines:
    return rr.SeriesLines(
        names=[style.label], colors=[style.colour], widths=[style.width], aggregation_policy=AGGREGATION
    )


def topic_entity(topic: str) -> str:
    """The entity path of a topic: its parts, escaped (``/twip/state`` stays ``/twip/state``)."""
    parts = [rr.escape_entity_path_part(p) for p in topic.split("/") if p]
    return "/" + "/".join(parts) if parts else "/_root"


def field_entity(topic: str, name: str) -> str:
    return f"{topic_entity(topic)}/{rr.escape_entity_path_part(name)}"


def reference_entity(i: int) -> str:
    return f"/derived/reference/x{i + 1}_d"


# =========================================================================================================
# What is known about the run (from the log's metadata)
# =========================================================================================================


@dataclass
class ViewContext:
    """Geometry and controller settings the view needs, from the ``twiplab.experiment`` metadata.

    Defaults are Table 1 (R = 0.06 m, L = 0.09 m) and Section 4.2's 0.29 m overall width (the track width is
    not in Table 1), used when a log has no experiment metadata (e.g. written by another tool).
    """

    name: str = ""
    controller: str = ""
    R: float = 0.06
    L: float = 0.09
    track_width_m: float = 0.26  # wheel centre to wheel centre (0.29 m overall minus a wheel width)
    wheel_width_m: float = 0.03
    x_d: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    switching: str = ""
    boundary_layer: float | None = None  # φ, only when switching is sat or tanh
    from_experiment: bool = False

    def update(self, metadata: Mapping[str, Mapping[str, str]]) -> bool:
        """Take what ``metadata`` says; True if anything the view draws changed."""
        before = self.signature()
        exp_meta = metadata.get("twiplab.experiment")
        if exp_meta:
            exp: dict[str, Any] = {}
            if "resolved" in exp_meta:
                try:
                    exp = json.loads(exp_meta["resolved"])
                except (TypeError, ValueError):
                    exp = {}
            self.name = str(exp.get("name") or exp_meta.get("name") or self.name)
            plant = exp.get("plant") or {}
            params = plant.get("params") or {}
            self.R = _positive(params.get("R"), self.R)
            self.L = _positive(params.get("L"), self.L)
            ctrl = exp.get("controller") or {}
            self.controller = str(ctrl.get("type") or self.controller)
            self.switching = str(ctrl.get("switching") or "")
            phi = ctrl.get("boundary_layer")
            self.boundary_layer = (
                float(phi) if self.switching in ("sat", "tanh") and isinstance(phi, int | float) else None
            )
            xd = (exp.get("reference") or {}).get("x_d")
            if isinstance(xd, list | tuple) and len(xd) == 4:
                self.x_d = tuple(float(v) for v in xd)  # type: ignore[assignment]
            self.from_experiment = bool(exp)
        run_meta = metadata.get("twiplab.run")
        if run_meta and run_meta.get("controller"):
            self.controller = run_meta["controller"]
        return self.signature() != before

    def signature(self) -> tuple[Any, ...]:
        return (self.R, self.L, self.track_width_m, self.x_d, self.boundary_layer, self.name, self.controller)

    @property
    def recording_name(self) -> str:
        parts = [p for p in (self.name, self.controller) if p]
        return " · ".join(parts) if parts else "twiplab log"


def _positive(v: Any, default: float) -> float:
    return float(v) if isinstance(v, int | float) and v > 0 else default


# =========================================================================================================
# Sends
# =========================================================================================================


@dataclass
class Send:
    """One thing to send: a time-indexed Arrow batch, or a static archetype for ``entity``."""

    batch: pa.RecordBatch | None = None
    entity: str = ""
    static: Any = None


def apply(
    rec: rr.RecordingStream,
    sends: Iterable[Send],
    *,
    chunk_rows: int | None = None,
    flush_every_bytes: int | None = None,
) -> None:
    """Send ``sends`` in order.

    For a whole log: ``chunk_rows`` splits each time-indexed batch into one batch per entity of at most
    that many rows (Rerun's chunks; what it holds at once while encoding one), and ``flush_every_bytes``
    waits for the recording to write out what was sent whenever that much has been handed over, so Rerun
    never holds more than about that much of the log in memory.
    """
    pending = 0
    for s in sends:
        if s.batch is None:
            rec.log(s.entity, s.static, static=True)
            continue
        for batch in _pieces(s.batch, chunk_rows) if chunk_rows else (s.batch,):
            rr.send_record_batch(batch, recording=rec)
            pending += batch.nbytes
            if flush_every_bytes is not None and pending >= flush_every_bytes:
                rec.flush()
                pending = 0


def _pieces(batch: pa.RecordBatch, rows: int) -> Iterable[pa.RecordBatch]:
    """``batch`` (a time column, then columns of one or more entities) as one batch per entity, in slices
    of at most ``rows`` rows (no copy: Arrow slices)."""
    time_field, time_column = batch.schema.field(0), batch.column(0)
    by_entity: dict[bytes, list[int]] = {}
    for i in range(1, batch.num_columns):
        meta = batch.schema.field(i).metadata or {}
        by_entity.setdefault(meta.get(b"rerun:entity_path", b""), []).append(i)
    for columns in by_entity.values():
        fields = [time_field, *(batch.schema.field(i) for i in columns)]
        one = pa.RecordBatch.from_arrays(
            [time_column, *(batch.column(i) for i in columns)], schema=pa.schema(fields)
        )
        for start in range(0, max(one.num_rows, 1), rows):
            yield one.slice(start, rows)


def _time_array(t_ns: np.ndarray) -> pa.Array:
    t = np.ascontiguousarray(t_ns, dtype=np.int64)
    return pa.array(t.view("timedelta64[ns]"), pa.duration("ns"))  # the same bits: no copy


class _BatchBuilder:
    """Columns of one Arrow record batch sharing one time column (one chunk per entity on the Rerun side)."""

    def __init__(self, t_ns: np.ndarray) -> None:
        self.fields = [pa.field(TIMELINE, pa.duration("ns"), metadata=_INDEX_META)]
        self.arrays: list[pa.Array] = [_time_array(t_ns)]

    def scalars(self, entity: str, values: np.ndarray) -> None:
        meta = dict(_SCALAR_META)
        meta[b"rerun:entity_path"] = entity.encode()
        self.fields.append(pa.field(f"{entity}:Scalars:scalars", pa.float64(), metadata=meta))
        self.arrays.append(pa.array(values, type=pa.float64()))

    def columns(self, entity: str, cols: Iterable[Any]) -> None:
        """Any archetype's ``.columns(...)`` output, with its descriptors as Rerun's Arrow metadata."""
        for col in cols:
            d = col.component_descriptor()
            meta = {b"rerun:kind": b"data", b"rerun:entity_path": entity.encode()}
            meta[b"rerun:component"] = d.component.encode()
            if d.archetype:
                meta[b"rerun:archetype"] = d.archetype.encode()
            if d.component_type:
                meta[b"rerun:component_type"] = d.component_type.encode()
            arr = col.as_arrow_array()
            self.fields.append(pa.field(f"{entity}:{d.component}", arr.type, metadata=meta))
            self.arrays.append(arr)

    def build(self) -> Send | None:
        if len(self.arrays) < 2:
            return None
        return Send(batch=pa.RecordBatch.from_arrays(self.arrays, schema=pa.schema(self.fields)))


def _y_rotation(angle: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w) of rotations about +y: positive tips +z towards +x (forward)."""
    a = 0.5 * np.nan_to_num(np.asarray(angle, dtype=np.float64))
    q = np.zeros((a.size, 4), dtype=np.float32)
    q[:, 1] = np.sin(a)
    q[:, 3] = np.cos(a)
    return q


def numeric_column(values: Any) -> np.ndarray | None:
    """A float64 view of a column if it is numeric or boolean; None for strings, bytes, nested messages."""
    arr = np.asarray(values)
    if arr.ndim != 1:
        return None
    if arr.dtype.kind in "fiu":
        return arr.astype(np.float64, copy=False)
    if arr.dtype.kind == "b":
        return arr.astype(np.float64)
    head = arr[: min(arr.size, 64)]
    if arr.dtype.kind == "O" and arr.size and all(isinstance(v, bool | int | float) for v in head):
        try:
            return arr.astype(np.float64)
        except (TypeError, ValueError):
            return None
    return None


def constant_run_interiors(col: np.ndarray, min_saving: float = 0.25) -> np.ndarray | None:
    """Indices to keep when the interior samples of constant stretches are dropped, or None (keep all).

    A sample whose neighbours on both sides have the same value lies on the straight line between them, so
    a line plot through the kept samples is identical, and a latest-at query at a dropped time returns the
    same value. Only worth it (and only done) when it saves at least ``min_saving`` of the samples.
    """
    n = col.size
    if n < 8:
        return None
    interior = (col[1:-1] == col[:-2]) & (col[1:-1] == col[2:])
    dropped = int(np.count_nonzero(interior))
    if dropped < min_saving * n:
        return None
    keep = np.ones(n, dtype=bool)
    keep[1:-1] = ~interior
    return np.flatnonzero(keep)


# =========================================================================================================
# The mapping
# =========================================================================================================


@dataclass
class EntityMapper:
    """Blocks of log records in, Rerun sends out; keeps what must carry over from one block to the next.

    Call :meth:`metadata` for every metadata record and :meth:`records` for every block, in log order.
    ``entities`` collects every entity path that received data (what the blueprint is built from).
    """

    robot_rate_hz: float = 50.0
    context: ViewContext = field(default_factory=ViewContext)
    entities: set[str] = field(default_factory=set)
    ranges: dict[str, tuple[float, float]] = field(default_factory=dict)  # entity → finite (min, max)
    _styled: set[str] = field(default_factory=set)
    _last_bucket: dict[str, int] = field(default_factory=dict)
    _geometry_sent: tuple[Any, ...] | None = None
    _topic_fields: dict[str, tuple[str, ...]] = field(default_factory=dict)

    # -- metadata ------------------------------------------------------------------------------------------

    def metadata(self, name: str, values: Mapping[str, str]) -> list[Send]:
        self.context.update({name: values})
        return self.static_sends()

    def static_sends(self) -> list[Send]:
        """The robot's geometry and the world frame (sent again if the experiment changes R, L, …)."""
        sig = (self.context.R, self.context.L, self.context.track_width_m)
        if self._geometry_sent == sig:
            return []
        self._geometry_sent = sig
        c = self.context
        R, L, half_track, w = c.R, c.L, c.track_width_m / 2.0, c.wheel_width_m
        body_half_width = max(half_track - w, 0.02)
        upright = [0.7071068, 0.0, 0.0, 0.7071068]  # cylinder axis z → y (rotation about x by 90°)
        sends = [
            Send(entity=WORLD, static=rr.ViewCoordinates.RIGHT_HAND_Z_UP),
            Send(
                entity=GROUND,
                static=rr.LineStrips3D(
                    [[[x, -0.3, 0.0], [x, 0.3, 0.0]] for x in np.arange(-2.0, 2.01, 0.1)]
                    + [[[-2.0, 0.0, 0.0], [2.0, 0.0, 0.0]]],
                    colors=[(90, 90, 90, 255)],
                    radii=[0.001],
                ),
            ),
            Send(
                entity=ROBOT_BODY,
                static=rr.Boxes3D(
                    centers=[[0.0, 0.0, L]], half_sizes=[[0.03, body_half_width, L]], fill_mode="solid"
                ),
            ),
            Send(
                entity=ROBOT_AXLE,
                static=rr.LineStrips3D([[[0.0, -half_track, 0.0], [0.0, half_track, 0.0]]], radii=[0.004]),
            ),
        ]
        for side, sign in ((WHEEL_LEFT, 1.0), (WHEEL_RIGHT, -1.0)):
            sends.append(Send(entity=side, static=rr.Transform3D(translation=[0.0, sign * half_track, 0.0])))
            spin = f"{side}/spin"
            sends.append(
                Send(
                    entity=f"{spin}/tyre",
                    static=rr.Cylinders3D(
                        lengths=[w], radii=[R], quaternions=[upright], colors=[(60, 60, 60, 255)]
                    ),
                )
            )
            sends.append(  # a spoke, so the wheel's rotation ψ is visible
                Send(
                    entity=f"{spin}/spoke",
                    static=rr.LineStrips3D(
                        [[[0.0, sign * (w / 2 + 0.002), 0.0], [0.0, sign * (w / 2 + 0.002), R]]],
                        colors=[(240, 200, 40, 255)],
                        radii=[0.004],
                    ),
                )
            )
        self.entities.update(ROBOT_ENTITIES)
        self.entities.update({GROUND, WORLD, f"{WHEEL_LEFT_SPIN}/tyre", f"{WHEEL_RIGHT_SPIN}/tyre"})
        self.entities.update({f"{WHEEL_LEFT_SPIN}/spoke", f"{WHEEL_RIGHT_SPIN}/spoke"})
        return sends

    # -- records -------------------------------------------------------------------------------------------

    def records(self, topic: str, t_ns: Sequence[int] | np.ndarray, columns: Mapping[str, Any]) -> list[Send]:
        """A block of records of ``topic``: ``columns`` maps field name → values (one per time)."""
        t = np.asarray(t_ns, dtype=np.int64)
        if t.size == 0:
            return []
        sends: list[Send] = []
        if topic == EVENT_TOPIC and "message" in columns:
            sends.extend(self._events(t, columns))
        scal = _BatchBuilder(t)
        sparse: list[Send] = []
        for i, (name, values) in enumerate(columns.items()):
            if name == "t_s":
                continue
            col = numeric_column(values)
            if col is None or col.size != t.size or not np.isfinite(col).any():
                continue
            entity = field_entity(topic, name)
            self._widen(entity, col)
            keep = constant_run_interiors(col)
            if keep is None:
                scal.scalars(entity, col)
            else:  # a column with long constant stretches: send only the points the line needs
                b = _BatchBuilder(t[keep])
                b.scalars(entity, col[keep])
                built_sparse = b.build()
                if built_sparse is not None:
                    sparse.append(built_sparse)
            self.entities.add(entity)
            if entity not in self._styled:
                self._styled.add(entity)
                sends.append(Send(entity=entity, static=self._series_style(topic, name, i)))
        built = scal.build()
        if built is not None:
            sends.insert(0, built)
        sends[1 if built is not None else 0 : 1 if built is not None else 0] = sparse
        if topic == STATE_TOPIC:
            sends.extend(self._state_extras(t, columns))
        elif topic == CONTROL_TOPIC:
            sends.extend(self._control_extras(t, columns))
        return sends

    def _widen(self, entity: str, col: np.ndarray) -> None:
        lo, hi = float(np.nanmin(col)), float(np.nanmax(col))  # finite: col has a finite value
        if math.isinf(lo) or math.isinf(hi):
            fin = col[np.isfinite(col)]
            lo, hi = float(fin.min()), float(fin.max())
        old = self.ranges.get(entity)
        self.ranges[entity] = (lo, hi) if old is None else (min(old[0], lo), max(old[1], hi))

    def _series_style(self, topic: str, name: str, index: int) -> Any:
        return series_lines(series_style(topic, name, index))

    def _decimate(self, key: str, t: np.ndarray) -> np.ndarray:
        """Indices of the first sample in each 1/robot_rate_hz bucket (carries over between blocks)."""
        if self.robot_rate_hz <= 0:
            return np.arange(t.size)
        period = max(int(round(1e9 / self.robot_rate_hz)), 1)
        b = t // period
        keep = np.empty(t.size, dtype=bool)
        keep[0] = b[0] != self._last_bucket.get(key, None)
        keep[1:] = b[1:] != b[:-1]
        self._last_bucket[key] = int(b[-1])
        return np.flatnonzero(keep)

    def _edges(self, t: np.ndarray) -> np.ndarray:
        return t[[0, -1]] if t.size > 1 else t[:1]

    def _state_extras(self, t: np.ndarray, columns: Mapping[str, Any]) -> list[Send]:
        sends: list[Send] = []
        edge_t = self._edges(t)
        ref = _BatchBuilder(edge_t)
        for i in range(4):
            entity = reference_entity(i)
            ref.scalars(entity, np.full(edge_t.size, self.context.x_d[i]))
            self.entities.add(entity)
            if entity not in self._styled:
                self._styled.add(entity)
                sends.append(
                    Send(
                        entity=entity,
                        static=series_lines(SeriesStyle(f"x{i + 1},d", REFERENCE, 1.0)),
                    )
                )
        built = ref.build()
        if built is not None:
            sends.append(built)
        psi = numeric_column(columns.get("wheel_angle_rad", []))
        theta = numeric_column(columns.get("pitch_rad", []))
        if psi is None or theta is None or psi.size != t.size or theta.size != t.size:
            return sends
        sends.extend(self.static_sends())
        idx = self._decimate("pose", t)
        if idx.size == 0:
            return sends
        ps, th = psi[idx], theta[idx]
        travel = np.zeros((idx.size, 3), dtype=np.float32)
        travel[:, 0] = np.nan_to_num(self.context.R * ps)
        travel[:, 2] = self.context.R  # the axle is R above the ground
        pose = _BatchBuilder(t[idx])
        pose.columns(ROBOT, rr.Transform3D.columns(translation=travel))
        pose.columns(ROBOT_BODY, rr.Transform3D.columns(quaternion=_y_rotation(th)))
        spin = _y_rotation(ps)
        pose.columns(WHEEL_LEFT_SPIN, rr.Transform3D.columns(quaternion=spin))
        pose.columns(WHEEL_RIGHT_SPIN, rr.Transform3D.columns(quaternion=spin))
        built = pose.build()
        if built is not None:
            sends.append(built)
        return sends

    def _control_extras(self, t: np.ndarray, columns: Mapping[str, Any]) -> list[Send]:
        sends: list[Send] = []
        sigma = numeric_column(columns.get("sigma", []))
        if sigma is None or sigma.size != t.size:
            return sends
        phi = self.context.boundary_layer
        if phi is not None:
            edge_t = self._edges(t)
            band = _BatchBuilder(edge_t)
            for entity, value in ((SIGMA_UPPER, phi), (SIGMA_LOWER, -phi)):
                band.scalars(entity, np.full(edge_t.size, value))
                self.entities.add(entity)
                self.ranges[entity] = (value, value)
                if entity not in self._styled:
                    self._styled.add(entity)
                    sends.append(
                        Send(
                            entity=entity,
                            static=series_lines(SeriesStyle("+φ" if value > 0 else "−φ", REFERENCE, 1.0)),
                        )
                    )
            built = band.build()
            if built is not None:
                sends.append(built)
        idx = self._decimate("sigma_colour", t)
        if idx.size:
            s = sigma[idx]
            colors = np.empty((idx.size, 4), dtype=np.uint8)
            colors[:] = COLOR_SIGMA_NONE
            colors[s > 0] = COLOR_SIGMA_POS
            colors[s < 0] = COLOR_SIGMA_NEG
            body = _BatchBuilder(t[idx])
            body.columns(ROBOT_BODY, rr.Boxes3D.columns(colors=colors))
            built = body.build()
            if built is not None:
                sends.append(built)
        return sends

    def _events(self, t: np.ndarray, columns: Mapping[str, Any]) -> list[Send]:
        messages = [str(m) for m in columns.get("message", [])]
        codes = [str(c) for c in columns.get("code", [""] * len(messages))]
        sev = [str(s) for s in columns.get("severity", ["info"] * len(messages))]
        if len(messages) != t.size:
            return []
        text = [f"[{c}] {m}" if c else m for c, m in zip(codes, messages, strict=True)]
        levels = [_LEVELS.get(s.lower(), s.upper() or "INFO") for s in sev]
        b = _BatchBuilder(t)
        entity = topic_entity(EVENT_TOPIC)
        b.columns(entity, rr.TextLog.columns(text=text, level=levels))
        self.entities.add(entity)
        built = b.build()
        return [built] if built is not None else []
