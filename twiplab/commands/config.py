"""``twiplab config show EXP [--diff] [--json]``: the resolved experiment, or what differs from defaults."""

from __future__ import annotations

import argparse
import json

from twiplab.commands import add_set_option
from twiplab.config import load_experiment
from twiplab.config.template import differences, experiment_text


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "config",
        help="show an experiment as twiplab resolves it",
        description="Inspect experiment files. Example: twiplab config show experiments/lab_can.yaml --diff",
    )
    actions = p.add_subparsers(dest="config_action", metavar="ACTION")
    actions.required = True
    show = actions.add_parser(
        "show",
        help="print the resolved experiment (every key, defaults filled in)",
        description="Print the experiment with every default filled in and every --set applied, as YAML "
        "(or --json); --diff: only the settings that differ from the defaults. "
        "Example: twiplab config show exp.yaml --diff --set controller.rho=3",
    )
    show.add_argument("experiment", help="experiment YAML file")
    show.add_argument("--diff", action="store_true", help="only what differs from the defaults")
    show.add_argument("--json", action="store_true", help="print JSON instead of YAML")
    add_set_option(show)
    return p


def run(args: argparse.Namespace) -> int:
    exp = load_experiment(args.experiment, args.overrides)
    data = differences(exp) if args.diff else exp.resolved()
    if args.json:
        print(json.dumps(data, indent=2, ensure_ascii=False, allow_nan=False))
    elif data:
        print(experiment_text(data, comments=False), end="")
    return 0
