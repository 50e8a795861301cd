"""Subcommands of the ``twiplab`` CLI; each module: ``add_parser(subparsers)`` and ``run(args) -> int``."""

from __future__ import annotations

import argparse
from pathlib import Path

from twiplab.errors import TwiplabError


def add_set_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override an experiment setting, e.g. --set controller.rho=3.0 (repeatable)",
    )


def output_path(path: str | Path) -> Path:
    """Check an output file can be created before any work is done (nothing half-written on error)."""
    p = Path(path)
    if p.is_dir():
        raise TwiplabError(f"{p}: is a directory, expected an output file name")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        raise TwiplabError(f"{p}: directory {parent} does not exist")
    return p
