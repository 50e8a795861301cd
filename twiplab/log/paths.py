"""Where a command writes: the one policy that keeps every log and every output file from being overwritten.

* Default names are unique: ``runs/<name>_<YYYYmmdd-HHMMSS>.mcap``, and when that file exists (a second run in
  the same second, or another process at the same moment) ``..._2.mcap``, ``..._3.mcap``, ... Each name is
  claimed by creating the file with ``O_CREAT | O_EXCL``, so two processes never get the same name. A claimed
  file that is still empty when the process exits (the command failed before writing) is removed again.
* ``-o FILE`` refuses a file that exists unless ``--force`` is given (as ``ros2 bag record`` refuses an
  existing output), and never, not even with ``--force``, writes over one of the command's own inputs (``-o``
  naming the experiment file or the log being read).
* An output directory (``report -o DIR``, ``export --topics``) refuses to replace any file it would write.
"""

from __future__ import annotations

import atexit
import os
import time
from collections.abc import Iterable
from pathlib import Path

from twiplab.errors import TwiplabError

_claimed: set[Path] = set()


def _remove_unused_claims() -> None:
    """At exit: remove the default-named files this process claimed but never wrote (it failed first)."""
    for p in list(_claimed):
        try:
            if p.stat().st_size == 0:
                p.unlink()
        except OSError:
            pass
    _claimed.clear()


atexit.register(_remove_unused_claims)


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether two paths name one file (symlinks and hard links included)."""
    pa, pb = Path(a), Path(b)
    try:
        return os.path.samefile(pa, pb)
    except OSError:
        return pa.resolve() == pb.resolve()


def _check_not_input(p: Path, inputs: Iterable[str | Path]) -> None:
    for src in inputs:
        if src is not None and same_file(p, src):
            raise TwiplabError(f"{p}: is an input of this command; refusing to write over it")


def _check_parent(p: Path) -> None:
    if p.is_dir():
        raise TwiplabError(f"{p}: is a directory, expected an output file name")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        raise TwiplabError(f"{p}: directory {parent} does not exist")


def output_path(path: str | Path, *, force: bool = False, inputs: Iterable[str | Path] = ()) -> Path:
    """Check an output file named by the user before any work is done (nothing half-written on error).

    Refuses a directory, a missing parent directory, any of ``inputs``, and an existing file unless ``force``.
    """
    p = Path(path)
    _check_parent(p)
    _check_not_input(p, inputs)
    if p.exists() and not force:
        raise TwiplabError(f"{p}: exists; refusing to overwrite it (give --force to replace it)")
    return p


def output_dir(
    path: str | Path, names: Iterable[str], *, force: bool = False, inputs: Iterable[str | Path] = ()
) -> Path:
    """Check an output directory: it may exist, but none of the files ``names`` in it unless ``force``."""
    d = Path(path)
    if d.exists() and not d.is_dir():
        raise TwiplabError(f"{d}: exists and is not a directory")
    _check_not_input(d, inputs)
    inputs = list(inputs)
    clash = []
    for name in names:
        f = d / name
        _check_not_input(f, inputs)
        if f.exists():
            clash.append(name)
    if clash and not force:
        more = f" and {len(clash) - 3} more" if len(clash) > 3 else ""
        raise TwiplabError(
            f"{d}: already holds {', '.join(clash[:3])}{more}; refusing to overwrite them "
            "(give --force to replace)"
        )
    return d


def claim_new(path: str | Path) -> Path:
    """``path``, or ``<stem>_2<suffix>``, ``<stem>_3<suffix>``, ...: the first that did not exist, created
    empty with ``O_EXCL`` (so no other process can take it). Removed at exit if still empty."""
    base = Path(path)
    suffix = "".join(base.suffixes[-1:])
    stem = base.name[: len(base.name) - len(suffix)] if suffix else base.name
    for n in range(1, 100_000):
        p = base if n == 1 else base.with_name(f"{stem}_{n}{suffix}")
        try:
            fd = os.open(p, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            continue
        except OSError as exc:
            raise TwiplabError(f"{p}: cannot create: {exc.strerror or exc}") from None
        os.close(fd)
        _claimed.add(p)
        return p
    raise TwiplabError(f"{base}: no free name (100000 files of that name exist)")


def default_log_path(name: str, directory: str | Path = "runs", suffix: str = ".mcap") -> Path:
    """A new, unique log file ``<directory>/<name>_<YYYYmmdd-HHMMSS>[_N].mcap`` (created, claimed)."""
    d = Path(directory)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TwiplabError(f"{d}: cannot create the log directory: {exc.strerror or exc}") from None
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return claim_new(d / f"{name}_{stamp}{suffix}")


def derived_path(source: str | Path, suffix: str) -> Path:
    """A new file beside ``source`` named ``<source stem><suffix>`` (``run.mcap`` → ``run.recovered.mcap``),
    numbered when taken (``run.recovered_2.mcap``); created, claimed."""
    src = Path(source)
    return claim_new(src.with_name(src.stem + suffix))


def write_text_atomically(out: Path, text: str) -> None:
    """Write ``text`` to ``out`` through a temporary file beside it: a reader never sees half a file."""
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise TwiplabError(f"{out}: cannot write: {exc.strerror or exc}") from None
