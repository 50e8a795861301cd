"""``twiplab init [--from NAME|FILE] [-o EXP.yaml]``: a commented experiment template with every key."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from twiplab.commands import add_set_option, output_path
from twiplab.config import Experiment, experiment_from_data, load_experiment
from twiplab.config.template import template
from twiplab.errors import TwiplabError
from twiplab.log.paths import write_text_atomically

SHIPPED = Path(__file__).resolve().parents[2] / "experiments"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "init",
        help="write a commented experiment template with every key",
        description="Write an experiment file with every key, its value, its documentation and its domain as "
        "comments: the defaults, or a shipped experiment (--from paper_sim | lab_serial | lab_can) or any "
        "experiment file. Example: twiplab init --from lab_serial -o my_robot.yaml",
    )
    p.add_argument(
        "--from",
        dest="origin",
        metavar="NAME|FILE",
        help="start from a shipped experiment (paper_sim, paper_sil, lab_serial, lab_can, ...) or a file",
    )
    p.add_argument("-o", "--output", metavar="EXP.yaml", help="write here (default: print to stdout)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    add_set_option(p)
    return p


def _source(origin: str | None, overrides: list[str]) -> tuple[Experiment, str]:
    if origin is None:
        return experiment_from_data(
            {"controller": {"type": "smc"}}, "the defaults", overrides
        ), "the defaults"
    shipped = SHIPPED / f"{origin}.yaml"
    if "/" not in origin and not origin.endswith((".yaml", ".yml")):
        if not shipped.is_file():
            stems = (p.stem for p in SHIPPED.glob("*.yaml") if not p.stem.startswith("sweep_"))
            names = ", ".join(sorted(stems)) or "none found"
            raise TwiplabError(f"--from {origin}: no shipped experiment of that name (shipped: {names})")
        return load_experiment(shipped, overrides), f"experiments/{origin}.yaml"
    return load_experiment(origin, overrides), origin


def run(args: argparse.Namespace) -> int:
    inputs = [args.origin] if args.origin else []
    out = output_path(args.output, force=args.force, inputs=inputs) if args.output else None
    exp, origin = _source(args.origin, args.overrides)
    text = template(exp, origin)
    if out is None:
        sys.stdout.write(text)
        return 0
    write_text_atomically(out, text)
    print(f"wrote {out}")
    return 0
