"""Changing settings in an experiment file's text while keeping its comments, order and layout (ruamel.yaml
round trip): what ``twiplab fit -o`` writes is the source experiment with only what changed."""

from __future__ import annotations

import io
from collections.abc import Mapping
from typing import Any

from ruamel.yaml import YAML
from ruamel.yaml.comments import CommentedMap, CommentedSeq


def _value(v: Any) -> Any:
    if isinstance(v, list | tuple):
        seq = CommentedSeq([_value(x) for x in v])
        seq.fa.set_flow_style()
        return seq
    if isinstance(v, dict):
        m = CommentedMap((k, _value(x)) for k, x in v.items())
        m.fa.set_flow_style()
        return m
    return v


def _merge(node: Any, changes: Mapping[str, Any]) -> None:
    for key, value in changes.items():
        current = node.get(key)
        if isinstance(value, dict) and value and isinstance(current, dict):
            _merge(current, value)
        elif isinstance(value, dict) and value and current is None:
            node[key] = CommentedMap()
            _merge(node[key], value)
        else:
            node[key] = _value(value)


def edit_experiment_text(text: str, changes: Mapping[str, Any]) -> str:
    """``text`` (an experiment file that loads) with ``changes`` (nested plain data, e.g. from
    :func:`twiplab.config.template.differences`) set, everything else as written."""
    yaml = YAML(typ="rt")
    yaml.preserve_quotes = True
    yaml.width = 4096
    doc = yaml.load(text)
    if doc is None:
        doc = CommentedMap()
    _merge(doc, changes)
    out = io.StringIO()
    yaml.dump(doc, out)
    return out.getvalue()
