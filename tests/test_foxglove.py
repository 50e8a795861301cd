"""Foxglove and PlotJuggler: events, pose and a 3D model on Foxglove's published schemas; the shipped layouts.

The messages are decoded with the ``foxglove-schemas-protobuf`` package's own classes (not twiplab's
descriptors), and the schemas twiplab stores are compared with the package's.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader

from twiplab.log import LogWriter, read_log
from twiplab.log.catalog import spec_for_topic
from twiplab.log.foxglove import TOPICS, package_schema, schema_data
from twiplab.log.records import EVENT, META_EXPERIMENT, PLANT_STATE

LAYOUTS = Path(__file__).resolve().parents[1] / "layouts"


@pytest.mark.parametrize("name", sorted(TOPICS.values()))
def test_the_stored_schemas_are_the_published_ones(name):
    assert schema_data(name) == package_schema(name)


@pytest.fixture(scope="module")
def fox_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("fox") / "fox.mcap"
    resolved = {"plant": {"params": {"R": 0.05, "L": 0.12}}}
    with LogWriter(path, epoch_ns=1_700_000_000_000_000_000) as w:
        w.metadata(META_EXPERIMENT, {"name": "fox", "resolved": json.dumps(resolved)})
        for k in range(500):  # 0.5 s at 1 kHz
            t = k * 1e-3
            w.write(PLANT_STATE, k * 1_000_000, (t, t / 0.05, 0.0, 0.2 - 0.4 * t, 0.0, t, True))
        w.write(EVENT, 250_000_000, (0.25, "warning", "tilt_limit", "θ beyond 0.6 rad"))
    return path


def messages(path: Path, topic: str) -> list:
    with open(path, "rb") as f:
        return [(m.log_time, m.data) for _, _, m in make_reader(f).iter_messages(topics=[topic])]


def test_events_are_on_a_foxglove_log_channel(fox_log):
    ((log_time, data),) = messages(fox_log, "/foxglove/log")
    msg = Log.FromString(data)
    assert msg.level == Log.WARNING and msg.name == "tilt_limit" and msg.message == "θ beyond 0.6 rad"
    assert msg.timestamp.seconds * 10**9 + msg.timestamp.nanos == log_time == 1_700_000_000_250_000_000


def test_the_pose_is_on_frame_transforms_at_50_hz(fox_log):
    tfs = messages(fox_log, "/tf")
    assert len(tfs) == 25  # 0.5 s, one every 20 ms
    state = read_log(fox_log).topic("/twip/state")
    for log_time, data in tfs:
        msg = FrameTransforms.FromString(data)
        axle, body = msg.transforms
        k = (log_time - 1_700_000_000_000_000_000) // 1_000_000
        assert (axle.parent_frame_id, axle.child_frame_id, body.parent_frame_id) == ("world", "axle", "axle")
        assert axle.translation.x == pytest.approx(state["wheel_travel_m"][k]) and axle.translation.z == 0.05
        pitch = 2 * math.atan2(body.rotation.y, body.rotation.w)  # about y: positive leaning forward
        assert pitch == pytest.approx(state["pitch_rad"][k])


def test_the_scene_has_the_body_and_both_wheels_of_the_recorded_plant(fox_log):
    ((_, data),) = messages(fox_log, "/foxglove/scene")
    scene = SceneUpdate.FromString(data)
    body, wheels = scene.entities
    assert body.frame_id == "body" and body.cubes[0].size.z == pytest.approx(2 * 0.12)
    assert wheels.frame_id == "axle" and len(wheels.cylinders) == 2
    assert all(c.size.x == pytest.approx(2 * 0.05) for c in wheels.cylinders)


def test_twiplab_readers_leave_the_foxglove_channels_out_and_say_nothing_of_them(fox_log):
    log = read_log(fox_log)
    assert log.what_is_wrong() is None and set(log.topics) == {"/twip/state", "/twip/event"}


def _fields(path: str, sep: str) -> tuple[str, str]:
    topic, _, name = path.rpartition(sep)
    return topic, name


def test_the_layouts_plot_fields_twiplab_logs():
    fox = json.loads((LAYOUTS / "foxglove.json").read_text())
    paths = [p["value"] for cfg in fox["configById"].values() for p in cfg.get("paths", [])]
    pj = re.findall(r'<curve name="([^"]+)"', (LAYOUTS / "plotjuggler.xml").read_text())
    assert len(paths) == len(pj) == 13  # Figures 2-4 (4 each) and σ
    for path, sep in [(p, ".") for p in paths] + [(p, "/") for p in pj]:
        topic, name = _fields(path, sep)
        spec_for_topic(topic).field(name)  # KeyError if the layout names a field that is not logged
    titles = " ".join(cfg.get("title", "") for cfg in fox["configById"].values())
    assert all(f"Figure {n}" in titles for n in (2, 3, 4)) and "sigma" in titles
