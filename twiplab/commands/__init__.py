"""Subcommands of the ``twiplab`` CLI; each module: ``add_parser(subparsers)`` and ``run(args) -> int``."""

from __future__ import annotations

import argparse
import math

from twiplab.errors import TwiplabError
from twiplab.log.paths import output_path

__all__ = [
    "add_force_option",
    "add_set_option",
    "add_window_options",
    "check_window",
    "output_path",
    "seconds",
]


def add_set_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override an experiment setting, e.g. --set controller.rho=3.0 (repeatable)",
    )


def add_force_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--force",
        action="store_true",
        help="replace an existing output file (never one of the command's inputs)",
    )


def seconds(text: str) -> float:
    """An experiment time on the command line (``--start``/``--end``): finite, ≥ 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: not a number of seconds") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite time ≥ 0 s")
    return v


def add_window_options(p: argparse.ArgumentParser, what: str = "rows") -> None:
    """``--start S`` / ``--end S``: a window of experiment time (seconds; the records' t_s)."""
    p.add_argument(
        "--start", type=seconds, metavar="S", help=f"only {what} at experiment time t >= S seconds"
    )
    p.add_argument("--end", type=seconds, metavar="S", help=f"only {what} at experiment time t <= S seconds")


def check_window(args: argparse.Namespace) -> tuple[float | None, float | None]:
    """The --start/--end window, checked (finite, start <= end)."""
    start, end = getattr(args, "start", None), getattr(args, "end", None)
    for name, v in (("--start", start), ("--end", end)):
        if v is not None and not math.isfinite(v):
            raise TwiplabError(f"{name} {v}: must be a finite number of seconds")
    if start is not None and end is not None and end < start:
        raise TwiplabError(f"--end {end:g} is before --start {start:g}")
    return start, end
