"""The Rerun worker process of the live view: ``python -m twiplab.view.worker TARGET_JSON NAME ROBOT_HZ``.

Reads pickled items from stdin, one per block (:mod:`twiplab.pipe_blocks`), written by
:class:`twiplab.view.live.RerunSink`:
``("meta", name, values)``, ``("cols", topic, field_names, t_ns, columns)``, ``("close",)``; maps them with
:class:`~twiplab.view.entities.EntityMapper` and sends them to the recording opened for the target. The
blueprint is sent again whenever the set of panels grows (a device topic appears).
"""

from __future__ import annotations

import json
import pickle
import sys
from collections.abc import Iterator
from typing import IO

from twiplab.pipe_blocks import read_block
from twiplab.view.blueprint import build_blueprint, layout
from twiplab.view.entities import EntityMapper, apply
from twiplab.view.stream import Target, open_recording


def frames(stream: IO[bytes]) -> Iterator[tuple]:
    """The items on ``stream``, each one pickle in a block (:mod:`twiplab.pipe_blocks`), to its end."""
    while (data := read_block(stream)) is not None:
        yield pickle.loads(data)


def serve(target: Target, name: str, robot_rate_hz: float, stream: IO[bytes]) -> int:
    mapper = EntityMapper(robot_rate_hz=robot_rate_hz)
    lay = layout(mapper.entities)
    rec = open_recording(target, build_blueprint(lay), name)
    signature = lay.signature()
    known = 0
    try:
        for item in frames(stream):
            kind = item[0]
            if kind == "close":
                break
            if kind == "meta":
                _, meta_name, values = item
                apply(rec, mapper.metadata(meta_name, values))
            elif kind == "cols":
                _, topic, names, t_ns, cols = item
                apply(rec, mapper.records(topic, t_ns, dict(zip(names, cols, strict=True))))
            if len(mapper.entities) != known:
                known = len(mapper.entities)
                lay = layout(mapper.entities)
                if lay.signature() != signature:
                    signature = lay.signature()
                    rec.send_blueprint(build_blueprint(lay), make_active=True, make_default=True)
    finally:
        rec.flush()
        rec.disconnect()
    return 0


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    target = Target.from_json(json.loads(args[0]))
    name = args[1] if len(args) > 1 else "twiplab live"
    robot_rate = float(args[2]) if len(args) > 2 else 50.0
    try:
        return serve(target, name, robot_rate, sys.stdin.buffer)
    except Exception as exc:  # report in one line; the control process and its log carry on
        print(f"twiplab: view worker: {exc.__class__.__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
