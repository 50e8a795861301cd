"""``twiplab`` command line: one subcommand per module in :mod:`twiplab.commands`.

Every user-facing error is a :class:`~twiplab.errors.TwiplabError`: it is printed as one line
(``twiplab: error: FILE: KEY: problem``) and the exit code is 2, with no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from twiplab import __version__
from twiplab.errors import TwiplabError

# Each module defines add_parser(subparsers) -> ArgumentParser and run(args) -> int.
COMMAND_MODULES = (
    "twiplab.commands.design",
    "twiplab.commands.sim",
    "twiplab.commands.export",
    "twiplab.commands.run",
    "twiplab.commands.simdevice",
    "twiplab.commands.log",
    "twiplab.commands.view",
    "twiplab.commands.report",
    "twiplab.commands.replay",
    "twiplab.commands.fit",
    "twiplab.commands.init",
    "twiplab.commands.config",
    "twiplab.commands.sweep",
    "twiplab.commands.pil",
)


def _module_name(command: str) -> str:
    return f"twiplab.commands.{command}"


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The CLI's parser; ``only`` (a command name): build just that subcommand, so ``twiplab replay`` does not
    import what ``twiplab fit`` needs (start-up time is part of every command's time)."""
    parser = argparse.ArgumentParser(
        prog="twiplab",
        description="Host-side toolkit for a two-wheeled inverted pendulum balanced by regular-form SMC.",
    )
    parser.add_argument("--version", action="version", version=f"twiplab {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    names = [_module_name(only)] if only is not None else COMMAND_MODULES
    for name in names:
        module = importlib.import_module(name)
        p = module.add_parser(sub)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    first = next((a for a in argv if not a.startswith("-")), None)
    known = first is not None and _module_name(first) in COMMAND_MODULES and argv.index(first) == 0
    parser = build_parser(first if known else None)
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except TwiplabError as exc:
        print(f"twiplab: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("twiplab: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
