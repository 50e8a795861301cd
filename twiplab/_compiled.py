"""Which of the package's modules run compiled, and the rule that keeps a compiled module from running
stale code.

``pip install`` compiles the modules of the control loop's tick with Cython from their own source
(``setup.py``) where a C compiler is at hand, and writes their names and the SHA-256 of each one's source
(:func:`digest`: and of its augmenting ``.pxd``, the static types Cython compiled it with, where it has
one) to ``twiplab/_compiled.json``. Python would import a compiled module in preference to its source, even
after the source was edited (an editable install, a lab's local change). The finder installed here
imports such a module from its source instead when

* the source differs from the one compiled (then ``pip install`` again compiles it anew), or
* ``TWIPLAB_PURE_PYTHON`` is set (not ``0``): every module from its source, e.g. for py-spy, which
  samples Python frames only.

Either way the results are the same: the compiled modules are the same code (see ``setup.py``).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Sequence
from importlib.machinery import (
    EXTENSION_SUFFIXES,
    ExtensionFileLoader,
    ModuleSpec,
    PathFinder,
    SourceFileLoader,
)
from importlib.util import spec_from_file_location
from pathlib import Path
from types import ModuleType

MANIFEST = Path(__file__).with_name("_compiled.json")
PURE_PYTHON_VARIABLE = "TWIPLAB_PURE_PYTHON"


def pure_python_asked() -> bool:
    return os.environ.get(PURE_PYTHON_VARIABLE, "") not in ("", "0")


class SourceWhenStale:
    """A meta path finder for the modules the manifest names: the compiled module when its source is the
    one compiled, else the source. Every other module is left to the usual finders."""

    def __init__(self, digests: dict[str, str], pure: bool) -> None:
        self.digests = digests
        self.pure = pure

    def find_spec(
        self, name: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> ModuleSpec | None:
        digest = self.digests.get(name)
        if digest is None:
            return None
        spec = PathFinder.find_spec(name, path, target)
        if spec is None or not isinstance(spec.loader, ExtensionFileLoader) or spec.origin is None:
            return spec
        source = Path(spec.origin).with_name(name.rpartition(".")[2] + ".py")
        if not source.is_file() or not (self.pure or changed(source, digest)):
            return spec  # (no source beside it: the compiled module is all there is)
        return spec_from_file_location(name, source, loader=SourceFileLoader(name, str(source)))


def install() -> SourceWhenStale | None:
    """Put the finder first on ``sys.meta_path`` (once) if the package has compiled modules."""
    for finder in sys.meta_path:
        if isinstance(finder, SourceWhenStale):
            return finder
    digests = _manifest()
    if not digests:
        return None  # a pure-Python install (or source tree)
    finder = SourceWhenStale(digests, pure_python_asked())
    sys.meta_path.insert(0, finder)
    return finder


def describe() -> str:
    """One line for ``twiplab --version``: how many modules were compiled and how many of them run so."""
    digests = _manifest()
    if not digests:
        return "pure Python (nothing compiled at install)"
    if pure_python_asked():
        return f"pure Python ({PURE_PYTHON_VARIABLE} is set; {len(digests)} modules compiled at install)"
    root = Path(__file__).resolve().parent.parent
    stale, missing = [], []
    for name, digest in sorted(digests.items()):
        source = root.joinpath(*name.split(".")).with_suffix(".py")
        if not any(source.with_suffix(suffix).is_file() for suffix in EXTENSION_SUFFIXES):
            missing.append(name)
        elif changed(source, digest):
            stale.append(name)
    line = f"{len(digests) - len(stale) - len(missing)} of {len(digests)} compiled tick modules in use"
    if stale:
        line += f"; from source, changed since compiled: {', '.join(stale)} (pip install again)"
    if missing:
        line += f"; from source, its compiled file gone: {', '.join(missing)}"
    return line


def digest(source: Path) -> str:
    """What the manifest records of a module compiled from ``source``: the SHA-256 of the ``.py``, and if an
    augmenting ``.pxd`` is beside it (Cython reads it, Python never does), a space and the SHA-256 of that.
    setup.py writes it with this function."""
    digests = [hashlib.sha256(source.read_bytes()).hexdigest()]
    types = source.with_suffix(".pxd")
    if types.is_file():
        digests.append(hashlib.sha256(types.read_bytes()).hexdigest())
    return " ".join(digests)


def changed(source: Path, recorded: str) -> bool:
    """Whether the source beside a compiled module is not the one compiled (none beside it: not changed).
    A ``.pxd`` counts where it is there (a source tree: one edited, or added, since the build is a change);
    where it is not, the ``.py`` alone is compared (an installed package ships no ``.pxd``)."""
    try:
        now = digest(source)
    except FileNotFoundError:
        return False
    return now != (recorded if " " in now else recorded.partition(" ")[0])  # (" ": a .pxd is beside it)


def _manifest() -> dict[str, str]:
    """The compiled modules' names and their sources' SHA-256, as the install wrote them ({}: none)."""
    try:
        digests = json.loads(MANIFEST.read_text())
    except (OSError, ValueError):
        return {}
    return {str(k): str(v) for k, v in digests.items()} if isinstance(digests, dict) else {}
