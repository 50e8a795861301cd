"""Foxglove's own schemas on three extra channels, so Foxglove (and anything that knows them) shows events,
the robot's pose and a 3D model without knowing twiplab's records.

* ``/foxglove/log`` (``foxglove.Log``): every ``/twip/event``, with its severity as the log level;
* ``/tf`` (``foxglove.FrameTransforms``): ``world → axle`` (wheel travel along x, at wheel radius height)
  and ``axle → body`` (pitch θ_p about y, positive leaning forward), at most every 20 ms of log time;
* ``/foxglove/scene`` (``foxglove.SceneUpdate``): the body (a box to the centre-of-mass height 2·L) and
  both wheels (radius R), once, locked to the frames above; R and L come from the recorded experiment.

The schemas are the published definitions (the ``foxglove-schemas-protobuf`` package) copied into
:mod:`twiplab.log.foxglove_schemas` by ``python -m twiplab.log.foxglove`` (a test checks the copy).
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Iterator, Sequence
from typing import Any

from twiplab.log.records import EVENT, META_EXPERIMENT, PLANT_STATE
from twiplab.log.schema import message_class_from_schema

LOG_TOPIC = "/foxglove/log"
TF_TOPIC = "/tf"
SCENE_TOPIC = "/foxglove/scene"
TOPICS = {
    LOG_TOPIC: "foxglove.Log",
    TF_TOPIC: "foxglove.FrameTransforms",
    SCENE_TOPIC: "foxglove.SceneUpdate",
}
TF_PERIOD_NS = 20_000_000
_TRAVEL = PLANT_STATE.field_names.index("wheel_travel_m")
_PITCH = PLANT_STATE.field_names.index("pitch_rad")
_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}


def schema_data(name: str) -> bytes:
    """The serialized FileDescriptorSet of Foxglove schema ``name`` (e.g. ``foxglove.Log``)."""
    from twiplab.log.foxglove_schemas import SCHEMAS

    return base64.b64decode("".join(SCHEMAS[name]))


def _timestamp(msg: Any, t_ns: int) -> None:
    msg.seconds, msg.nanos = divmod(int(t_ns), 1_000_000_000)


class FoxgloveMirror:
    """Turns twiplab rows into Foxglove messages: ``(topic, log_time_ns, payload)``."""

    def __init__(self) -> None:
        self._cls = {
            topic: message_class_from_schema(name, schema_data(name)) for topic, name in TOPICS.items()
        }
        self._radius_m = 0.06
        self._com_m = 0.09
        self._next_tf_ns: int | None = None
        self._scene_sent = False
        self._tf_message: Any = None

    def metadata(self, name: str, values: dict[str, str]) -> None:
        if name != META_EXPERIMENT:
            return
        try:
            params = json.loads(values.get("resolved", "{}"))["plant"]["params"]
            radius, com = float(params["R"]), float(params["L"])
        except (ValueError, KeyError, TypeError):
            return
        if math.isfinite(radius) and math.isfinite(com) and radius > 0 and com > 0:
            self._radius_m, self._com_m = radius, com

    def rows(
        self, topic: str, log_times: Sequence[int], rows: Sequence[Sequence[Any]]
    ) -> Iterator[tuple[str, int, bytes]]:
        """The Foxglove messages of some rows of ``topic`` (log times are wall-clock ns)."""
        if topic == EVENT.topic:
            for t, (_, severity, code, text) in zip(log_times, rows, strict=True):
                yield LOG_TOPIC, t, self._log(t, str(severity), str(code), str(text))
        elif topic == PLANT_STATE.topic:
            columns = list(zip(*rows, strict=True)) if rows else [()] * len(PLANT_STATE.fields)
            yield from self.poses(log_times, columns)

    def poses(self, log_times: Sequence[int], columns: Sequence[Any]) -> Iterator[tuple[str, int, bytes]]:
        """The scene (once) and the pose (at most every TF_PERIOD_NS) of PlantState rows given as
        per-field columns."""
        travel = columns[_TRAVEL]
        pitch = columns[_PITCH]
        next_tf = self._next_tf_ns
        for i, t in enumerate(log_times):
            if next_tf is not None and t < next_tf:
                continue
            if not self._scene_sent:
                self._scene_sent = True
                yield SCENE_TOPIC, t, self._scene(t)
            next_tf = self._next_tf_ns = t + TF_PERIOD_NS
            yield TF_TOPIC, t, self._tf(t, float(travel[i]), float(pitch[i]))

    def _log(self, t: int, severity: str, code: str, text: str) -> bytes:
        msg = self._cls[LOG_TOPIC]()
        _timestamp(msg.timestamp, t)
        msg.level = _LEVELS.get(severity, 0)
        msg.message = text
        msg.name = code
        return msg.SerializeToString()

    def _tf(self, t: int, travel_m: float, pitch_rad: float) -> bytes:
        msg = self._tf_message
        if msg is None:  # one message, refilled per pose (proto3: the same bytes as a fresh one)
            msg = self._tf_message = self._cls[TF_TOPIC]()
            axle = msg.transforms.add(parent_frame_id="world", child_frame_id="axle")
            axle.rotation.w = 1.0
            msg.transforms.add(parent_frame_id="axle", child_frame_id="body")
        axle, body = msg.transforms
        _timestamp(axle.timestamp, t)
        axle.translation.x = travel_m if math.isfinite(travel_m) else 0.0
        axle.translation.z = self._radius_m
        _timestamp(body.timestamp, t)
        half = 0.5 * pitch_rad if math.isfinite(pitch_rad) else 0.0
        body.rotation.y, body.rotation.w = math.sin(half), math.cos(half)
        return msg.SerializeToString()

    def _scene(self, t: int) -> bytes:
        msg = self._cls[SCENE_TOPIC]()
        r, com = self._radius_m, self._com_m
        body = msg.entities.add(frame_id="body", id="body", frame_locked=True)
        _timestamp(body.timestamp, t)
        cube = body.cubes.add()
        cube.pose.position.z = com
        cube.pose.orientation.w = 1.0
        cube.size.x, cube.size.y, cube.size.z = 0.6 * r, 3.0 * r, 2.0 * com
        cube.color.r, cube.color.g, cube.color.b, cube.color.a = 0.2, 0.4, 0.8, 0.9
        wheels = msg.entities.add(frame_id="axle", id="wheels", frame_locked=True)
        _timestamp(wheels.timestamp, t)
        for side in (-1.0, 1.0):
            cyl = wheels.cylinders.add()
            cyl.pose.position.y = side * 1.8 * r
            cyl.pose.orientation.x, cyl.pose.orientation.w = math.sqrt(0.5), math.sqrt(0.5)  # axis along y
            cyl.size.x, cyl.size.y, cyl.size.z = 2 * r, 2 * r, 0.4 * r
            cyl.bottom_scale = cyl.top_scale = 1.0
            cyl.color.r, cyl.color.g, cyl.color.b, cyl.color.a = 0.15, 0.15, 0.15, 1.0
        return msg.SerializeToString()


def _copy_from_package() -> str:
    """The source of :mod:`twiplab.log.foxglove_schemas`, from the installed ``foxglove-schemas-protobuf``."""
    lines = [
        '"""Foxglove\'s published schemas (FileDescriptorSets, base64). Generated by ``python -m',
        'twiplab.log.foxglove`` from the foxglove-schemas-protobuf package: do not edit."""',
        "",
        "SCHEMAS: dict[str, tuple[str, ...]] = {",
    ]
    for name in TOPICS.values():
        lines.append(f'    "{name}": (')
        blob = base64.b64encode(package_schema(name)).decode()
        lines.extend(f'        "{blob[i : i + 96]}",' for i in range(0, len(blob), 96))
        lines.append("    ),")
    lines.append("}")
    return "\n".join(lines) + "\n"


def package_schema(name: str) -> bytes:
    """Schema ``name`` as the ``foxglove-schemas-protobuf`` package defines it (with its dependencies)."""
    import importlib

    from google.protobuf import descriptor_pb2

    module = importlib.import_module(f"foxglove_schemas_protobuf.{name.split('.')[1]}_pb2")
    files: dict[str, descriptor_pb2.FileDescriptorProto] = {}

    def add(fd: Any) -> None:
        for dep in fd.dependencies:
            add(dep)
        if fd.name not in files:
            proto = descriptor_pb2.FileDescriptorProto()
            fd.CopyToProto(proto)
            files[fd.name] = proto

    add(module.DESCRIPTOR)
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.extend(files.values())
    return fds.SerializeToString(deterministic=True)


if __name__ == "__main__":
    from pathlib import Path

    Path(__file__).with_name("foxglove_schemas.py").write_text(_copy_from_package())
