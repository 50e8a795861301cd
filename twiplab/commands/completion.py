"""``twiplab completion bash|zsh``: a shell completion script for every command and option."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "completion",
        help="print a shell completion script (bash or zsh)",
        description="Print a completion script for twiplab's commands, verbs and options.\n\n"
        "examples:\n"
        "  twiplab completion bash > ~/.local/share/bash-completion/completions/twiplab\n"
        '  twiplab completion zsh > "${fpath[1]}/_twiplab"',
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("shell", choices=("bash", "zsh"), help="the shell to complete in")
    return p


def run(args: argparse.Namespace) -> int:
    import shtab

    print(shtab.complete(args._build_parser(), shell=args.shell))
    return 0
