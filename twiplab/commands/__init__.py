"""Subcommands of the ``twiplab`` CLI; each module: ``add_parser(subparsers)`` and ``run(args) -> int``."""

from __future__ import annotations

import argparse

from twiplab.log.paths import output_path

__all__ = ["add_force_option", "add_set_option", "output_path"]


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
