"""Strict loading of nested dataclasses from YAML mappings: see :mod:`twiplab.config.strict`."""

from twiplab.config.strict import convert, dump_dataclass, load_dataclass

__all__ = ["convert", "dump_dataclass", "load_dataclass"]
