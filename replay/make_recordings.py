"""Remake the reference recordings in this directory (each NAME.mcap beside its NAME.yaml).

Each is a short session of ``experiments/paper_sil.yaml`` through the whole stack — the daemon, the wire
protocol and the simulated STM32 in lockstep (deterministic: same seed, same bytes) — at 500 Hz telemetry,
some with faults injected by the simulated board. The command that made each one is in its YAML
(``made_with``); this script runs exactly those commands:

    python replay/make_recordings.py            # all
    python replay/make_recordings.py sil_reset  # one

Remake them only when the protocol changes (the recordings must decode with this version: their protocol
hash is checked) or on purpose; a recording from a real robot is dropped in with a YAML written by hand.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

import yaml

HERE = Path(__file__).resolve().parent


def main(argv: list[str]) -> int:
    specs = sorted(HERE.glob("*.yaml"))
    wanted = set(argv)
    for spec_path in specs:
        if wanted and spec_path.stem not in wanted:
            continue
        spec = yaml.safe_load(spec_path.read_text(encoding="utf-8"))
        made_with = spec.get("made_with")
        if not made_with:
            print(f"{spec_path.name}: no made_with (a recording from elsewhere): kept as it is")
            continue
        args = shlex.split(made_with)
        if args[:2] != ["twiplab", "run"]:
            print(f"{spec_path.name}: made_with must be a `twiplab run` command", file=sys.stderr)
            return 2
        out = HERE / spec["log"]
        cmd = [sys.executable, "-m", "twiplab", *args[1:], "-o", str(out)]
        print("$", shlex.join(["twiplab", *args[1:], "-o", f"replay/{spec['log']}"]))
        done = subprocess.run(cmd, cwd=HERE.parent, check=False)
        if done.returncode not in (0, 1):  # 1: the run ended on a safety stop, which some recordings are
            return done.returncode
        print(f"  {out.name}: {out.stat().st_size / 1024:.0f} KiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
