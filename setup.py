"""The one part of twiplab's build that pyproject.toml cannot declare: the modules of the control loop's tick
compiled by Cython from their own source, where a C compiler is at hand.

Nothing else differs: the same ``.py`` files are installed beside the compiled modules, and the package
runs the same code either way (``twiplab._compiled``: a module edited since the build, or
``TWIPLAB_PURE_PYTHON=1``, runs from its source). Cython compiles them untyped: every value stays a Python
object and every float operation is Python's, in the source's order, so the results are the same bit for bit
(tests/test_compiled.py compares lockstep logs of both). The exceptions are the modules with an augmenting
``.pxd`` beside them (twiplab/estimation.pxd, sensors.pxd, integrate.pxd): C doubles where the source has
floats, the same IEEE operations in the same order; each file says what stays a Python object and why.
``-ffp-contract=off``: no fused multiply-add, whatever the target's default. Without Cython or a compiler the
build says so in one line and installs the package as pure Python.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import os
import sys
from pathlib import Path
from types import ModuleType

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent
MANIFEST = "_compiled.json"  # in the package: each compiled module's name and the SHA-256 of its source

# What one tick of the loop runs through (benchmarks/bench_compiled.py measures them): the simulated board,
# its server, the link, the pipe, the codec, the host's pipeline and SMC, the log rows and the log's
# hand-off, the daemon; and the host's estimator, typed by twiplab/estimation.pxd (compiled untyped it was
# slower than CPython, its float arithmetic being what CPython's specialising interpreter does best: the
# Mahony filter 3.3 against 2.5 µs; with C doubles it is several times faster, see
# benchmarks/bench_estimation.py).
COMPILED = (
    "twiplab.daemon",
    "twiplab.session",
    "twiplab.device.simstm32",
    "twiplab.device.server",
    "twiplab.sensors",
    "twiplab.motor",
    "twiplab.model",
    "twiplab.integrate",
    "twiplab.control.smc",
    "twiplab.pipeline",
    "twiplab.recorder",
    "twiplab.link",
    "twiplab.transport.pipe",
    "twiplab.protocol.codec",
    "twiplab.log.process",
    "twiplab.estimation",
)


def _source(name: str) -> Path:
    return ROOT.joinpath(*name.split(".")).with_suffix(".py")


@functools.cache
def _rule() -> ModuleType:
    """twiplab/_compiled.py, read by path (the package is not importable before it is built): the one rule
    of the manifest's digests, the one it checks at import."""
    spec = importlib.util.spec_from_file_location("_twiplab_compiled_rule", ROOT / "twiplab" / "_compiled.py")
    assert spec is not None and spec.loader is not None
    rule = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rule)
    return rule


def _digest(source: Path) -> str:
    digest: str = _rule().digest(source)
    return digest


def _say(what: str) -> None:
    print(f"twiplab: {what}", file=sys.stderr)


def _extensions() -> list[Extension]:
    if os.environ.get("TWIPLAB_PURE_PYTHON", "") not in ("", "0"):
        _say("TWIPLAB_PURE_PYTHON is set: installing the package as pure Python")
        return []
    try:
        from Cython.Build import cythonize
    except ImportError:
        _say("Cython is not available: installing the package as pure Python (the same results, slower)")
        return []
    flags = ["-O2", "-ffp-contract=off"]
    extensions = [
        Extension(name, [str(_source(name).relative_to(ROOT))], extra_compile_args=flags) for name in COMPILED
    ]
    directives = {"language_level": 3, "annotation_typing": False, "binding": True}
    compiled: list[Extension] = cythonize(
        extensions, build_dir="build/cython", compiler_directives=directives, quiet=True
    )
    return compiled


class OptionalBuildExt(build_ext):
    """build_ext that never fails the install: a module that does not compile stays pure Python. Writes
    the manifest of what it compiled (``twiplab/_compiled.json``) beside the modules."""

    def finalize_options(self) -> None:
        super().finalize_options()
        if self.parallel is None:  # type: ignore[has-type]  # (one module per core: they are independent)
            self.parallel = os.cpu_count() or 1

    def run(self) -> None:
        self._built: list[str] = []
        self._failed: list[tuple[str, str]] = []
        try:
            super().run()
        except Exception as exc:  # (no compiler at all: distutils' errors, OSError)
            self._failed.append(("build_ext", str(exc)))
        if self._failed:
            name, why = self._failed[0]
            _say(
                f"{len(COMPILED) - len(self._built)} of {len(COMPILED)} tick modules not compiled: they run "
                f"as pure Python (the same results, slower); the first failure, {name}: {why[:300]}"
            )
        self._write_manifest()

    def build_extension(self, ext: Extension) -> None:
        try:
            super().build_extension(ext)
        except Exception as exc:  # (no compiler, no Python headers: that module runs from source)
            self._failed.append((ext.name, str(exc)))
            return
        self._built.append(ext.name)

    def _write_manifest(self) -> None:
        package = ROOT / "twiplab" if self.inplace else Path(self.build_lib) / "twiplab"
        package.mkdir(parents=True, exist_ok=True)
        digests = {name: _digest(_source(name)) for name in self._built}
        (package / MANIFEST).write_text(json.dumps(digests, indent=1, sort_keys=True) + "\n")
        if self._built:
            _say(f"{len(self._built)} of {len(COMPILED)} tick modules compiled")


setup(ext_modules=_extensions(), cmdclass={"build_ext": OptionalBuildExt})
