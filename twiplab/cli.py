"""``twiplab`` command line: one subcommand per module in :mod:`twiplab.commands`.

Every user-facing error is a :class:`~twiplab.errors.TwiplabError`: it is printed as one line
(``twiplab: error: FILE: KEY: problem``) and the exit code is 2, with no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
import textwrap
from collections.abc import Sequence
from typing import Any

import twiplab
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
    "twiplab.commands.completion",
)


# One example line (or more) per command, shown under its --help; the log verbs carry their own.
EXAMPLES = {
    "design": "twiplab design experiments/paper_sim.yaml\n  twiplab design experiments/paper_sim.yaml --json",
    "sim": "twiplab sim experiments/paper_sim.yaml\n"
    "  twiplab sim experiments/paper_sim.yaml --set controller.rho=3.0 -o rho3.mcap --view off",
    "export": "twiplab export run.mcap --csv state.csv --start 1 --end 3\n"
    "  twiplab export run.mcap --topics '/twip/*' --parquet tables/",
    "run": "twiplab run experiments/paper_sil.yaml --view off\n"
    "  twiplab run experiments/lab_serial.yaml --set transport.serial.port=/dev/ttyACM1",
    "simdevice": "twiplab simdevice experiments/paper_sil.yaml --pty\n"
    "  twiplab simdevice experiments/paper_sil.yaml --tcp 5760 --clock realtime",
    "log": "twiplab log info run.mcap",
    "view": "twiplab view run.mcap\n  twiplab view run.mcap --save run.view.rrd --start 0 --end 2",
    "report": "twiplab report smc.mcap lqr.mcap -o report/\n  twiplab report run.mcap -o report/ --end 3",
    "replay": "twiplab replay run.mcap\n"
    "  twiplab replay run.mcap --mode closed-loop --set controller.rho=3.0 --report cmp/\n"
    "  twiplab replay --check replay/sil_nominal.yaml",
    "fit": "twiplab fit run1.mcap run2.mcap\n  twiplab fit run.mcap -o fitted.yaml",
    "completion": "twiplab completion bash",
    "init": "twiplab init --from lab_serial -o my_robot.yaml",
    "config": "twiplab config show experiments/lab_can.yaml --diff",
    "sweep": "twiplab sweep experiments/sweep_paper.yaml -o sweep/\n  twiplab sweep report sweep/",
    "pil": "twiplab pil experiments/pil_qemu.yaml",
}

_REST = (
    (re.compile(r":[a-z]+:`~?([^`]+)`"), r"\1"),  # :mod:`twiplab.x`, :class:`~a.B`
    (re.compile(r"``([^`]+)``"), r"\1"),  # ``literal``
    (re.compile(r"(?<![`\w])`([^`]+)`_?(?!`)"), r"\1"),  # `interpreted`
    (re.compile(r"(?<![\w/'*])\*(\w[^*\n]*\w)\*(?![\w/*])"), r"\1"),  # *emphasis*
    (re.compile(r"::\n"), ":\n"),  # a literal block's ::
)


def plain_text(text: str) -> str:
    """Help text without reST markup."""
    for pattern, repl in _REST:
        text = pattern.sub(repl, text)
    return text


def _fill(text: str, raw: bool) -> str:
    if raw:
        return text
    return "\n\n".join(textwrap.fill(" ".join(par.split()), width=100) for par in text.split("\n\n"))


def finish_help(parser: argparse.ArgumentParser, name: str | None) -> None:
    """Every (sub)parser: a description (its help line when it has none), an example, no reST markup."""
    fmt = parser.formatter_class
    raw = isinstance(fmt, type) and issubclass(fmt, argparse.RawDescriptionHelpFormatter)
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for verb, sub in action.choices.items():
                if sub.description is None and helps.get(verb):
                    sub.description = str(helps[verb])[:1].upper() + str(helps[verb])[1:] + "."
                finish_help(sub, verb if name is None else None)
        elif action.help:
            action.help = plain_text(action.help)
    if parser.description:
        parser.description = _fill(plain_text(parser.description), raw)
    example = EXAMPLES.get(name or "")
    if example and "example" not in (parser.description or "") and not parser.epilog:
        parser.epilog = f"example{'s' if chr(10) in example else ''}:\n  {example}"
    parser.formatter_class = argparse.RawDescriptionHelpFormatter


class _Version(argparse.Action):
    """``--version``: the version is looked up only when asked for (it costs start-up time)."""

    def __init__(self, option_strings: list[str], dest: str = argparse.SUPPRESS, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, *_: Any) -> None:
        print(_version_line())
        parser.exit()


def _version_line() -> str:
    from twiplab._compiled import describe

    return f"twiplab {twiplab.__version__} ({describe()})"


def _module_name(command: str) -> str:
    return f"twiplab.commands.{command}"


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The CLI's parser; ``only`` (a command name): build just that subcommand, so ``twiplab replay`` does not
    import what ``twiplab fit`` needs (start-up time is part of every command's time)."""
    parser = argparse.ArgumentParser(
        prog="twiplab",
        description="Host-side toolkit for a two-wheeled inverted pendulum balanced by regular-form SMC.",
    )
    parser.add_argument("--version", action=_Version, help="show the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    names = [_module_name(only)] if only is not None else COMMAND_MODULES
    for name in names:
        module = importlib.import_module(name)
        p = module.add_parser(sub)
        p.set_defaults(_run=module.run, _build_parser=build_parser)
    finish_help(parser, None)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv == ["--version"]:  # without building every command's parser
        print(_version_line())
        return 0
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
