"""Reading an ``.rrd`` back (tests, ``twiplab view --check``): which entities hold data, with what."""

from __future__ import annotations

from pathlib import Path


def rrd_contents(path: str | Path) -> dict[str, dict[str, int]]:
    """Entity path → {component: rows} of the first recording in ``path`` (static rows included).

    ``/__properties`` (recording properties) is left out.
    """
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, int]] = {}
    for chunk in RrdReader(str(path)).stream():
        entity = chunk.entity_path
        if entity.startswith("/__properties"):
            continue
        comps = out.setdefault(entity, {})
        batch = chunk.to_record_batch()
        for f in batch.schema:
            meta = f.metadata or {}
            if meta.get(b"rerun:kind") == b"data":
                name = meta.get(b"rerun:component", f.name.encode()).decode()
                comps[name] = comps.get(name, 0) + chunk.num_rows
    return out
