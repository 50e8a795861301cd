"""Generate every protocol artefact from ``protocols/twip.toml``.

    python -m twiplab.protocol.generate           # write the files
    python -m twiplab.protocol.generate --check   # exit 1 if any generated file is out of date

One emitter per target, each a module with ``emit(definition) -> {relative path: text}``:

* :mod:`.python_codec` - ``twiplab/protocol/_generated.py``: message classes, enums, constants, tables
* :mod:`.c_codec` - ``protocols/c/``: the generated C99 message codec plus the fixed C runtime
  (real files in ``c_runtime/``, copied)
* :mod:`.dbc` - ``protocols/twip.dbc``: the CAN database
* :mod:`.spec` - ``protocols/README.md``: the specification (prose template + generated tables)
* :mod:`.vectors` - ``protocols/vectors/vectors.json``: test vectors
"""

from __future__ import annotations

import argparse
import difflib
import sys
from collections.abc import Sequence
from pathlib import Path

from ..definition import DEFINITION_PATH, REPO_ROOT, Definition, DefinitionError, load_definition
from . import c_codec, dbc, python_codec, spec, vectors

EMITTERS = (python_codec, c_codec, dbc, spec, vectors)


def generated_files(d: Definition, root: Path) -> dict[Path, str]:
    """Every generated file's expected content, keyed by absolute path."""
    files: dict[Path, str] = {}
    for emitter in EMITTERS:
        for rel, text in emitter.emit(d).items():
            files[root / rel] = text
    return files


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m twiplab.protocol.generate", description=(__doc__ or "").split("\n")[0]
    )
    parser.add_argument("--check", action="store_true", help="exit 1 if any generated file is out of date")
    parser.add_argument("--definition", type=Path, default=DEFINITION_PATH, help="the TOML definition")
    parser.add_argument("--root", type=Path, default=REPO_ROOT, help="repository root to write into")
    args = parser.parse_args(argv)
    try:
        definition = load_definition(args.definition)
    except (OSError, DefinitionError) as exc:
        print(f"{args.definition}: {exc}", file=sys.stderr)
        return 2
    stale: list[Path] = []
    for path, content in generated_files(definition, args.root).items():
        current = path.read_text(encoding="utf-8") if path.exists() else None
        if current == content:
            continue
        stale.append(path)
        if args.check:
            diff = difflib.unified_diff(
                (current or "").splitlines(keepends=True),
                content.splitlines(keepends=True),
                fromfile=f"{path} (on disk)",
                tofile=f"{path} (from definition)",
                n=1,
            )
            sys.stdout.writelines(list(diff)[:40])
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(content, encoding="utf-8")
            print(f"wrote {path}")
    if args.check and stale:
        print(f"\n{len(stale)} generated file(s) out of date; run: python -m twiplab.protocol.generate")
        return 1
    if args.check:
        print(f"all generated files match {args.definition} (protocol hash 0x{definition.protocol_hash:08X})")
    return 0
