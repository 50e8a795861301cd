"""The package's layering (README, "Layout"): nothing imports upward.

Bottom to top: core → config → assembly · protocol → transport → link → log → device → session → apps →
view → commands. A module may import twiplab modules of its own layer or below, never above; the protocol
package imports nothing of twiplab outside itself (a firmware engineer's generator runs without the rest).
Imports inside functions count too: a lazy import upward is still an upward dependency. A module this
table does not place fails the test, so a new module has to be given its layer.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "twiplab"

# (layer rank, module prefixes); the longest matching prefix places a module.
LAYERS: list[tuple[int, str, tuple[str, ...]]] = [
    (
        0,
        "core",
        (
            "twiplab",
            "twiplab.__main__",
            "twiplab.errors",
            "twiplab.model",
            "twiplab.integrate",
            "twiplab.design",
            "twiplab.control",
            "twiplab.estimation",
            "twiplab.sensors",
            "twiplab.motor",
            "twiplab.analysis",
            "twiplab.expr",
            "twiplab.progress",
            "twiplab.realtime",
            "twiplab.pipe_blocks",
            "twiplab._compiled",
        ),
    ),
    (1, "config", ("twiplab.config", "twiplab.schema_load")),
    (2, "assembly", ("twiplab.control.factory", "twiplab.pipeline", "twiplab.sim")),
    (2, "protocol", ("twiplab.protocol",)),
    (3, "transport", ("twiplab.transport",)),
    (4, "link", ("twiplab.link",)),
    (5, "log", ("twiplab.log", "twiplab.recorder")),
    (6, "device", ("twiplab.device",)),
    (7, "session", ("twiplab.session", "twiplab.daemon")),
    (
        8,
        "apps",
        (
            "twiplab.replay",
            "twiplab.fit",
            "twiplab.report",
            "twiplab.sweep",
            "twiplab.emit_c",
            "twiplab.firmware_build",
            "twiplab.quantities",
        ),
    ),
    (9, "view", ("twiplab.view",)),
    (10, "commands", ("twiplab.commands", "twiplab.cli")),
]
# `twiplab/__main__.py` only starts the CLI: it is the top, like the CLI itself.
TOP_ONLY = {"twiplab.__main__"}


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _place(module: str) -> tuple[int, str] | None:
    best: tuple[int, int, str] | None = None
    for rank, name, prefixes in LAYERS:
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and (
                best is None or len(prefix) > best[0]
            ):
                best = (len(prefix), rank, name)
    return None if best is None else (best[1], best[2])


def _imports(path: Path, module: str) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "twiplab"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join([*base, node.module] if node.module else base)
            else:
                target = node.module or ""
            if target.split(".")[0] != "twiplab":
                continue
            # `from twiplab import protocol` imports the submodule, `from x import name` the module x
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                found.append((node.lineno, sub if _is_module(sub) else target))
    return found


def _is_module(name: str) -> bool:
    rel = Path(*name.split("."))
    return (PACKAGE.parent / rel).with_suffix(".py").exists() or (
        PACKAGE.parent / rel / "__init__.py"
    ).exists()


SOURCES = sorted(PACKAGE.rglob("*.py"))


def test_every_module_has_a_layer() -> None:
    unplaced = [_module_name(f) for f in SOURCES if _place(_module_name(f)) is None]
    assert not unplaced, f"modules with no layer in tests/test_layering.py: {unplaced}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda f: _module_name(f))
def test_no_upward_import(path: Path) -> None:
    module = _module_name(path)
    if module in TOP_ONLY:
        return
    placed = _place(module)
    assert placed is not None
    rank, layer = placed
    bad = []
    for line, target in _imports(path, module):
        if target == module:
            continue
        where = _place(target)
        assert where is not None, f"{path.name}:{line} imports {target}, which has no layer"
        t_rank, t_layer = where
        if layer == "protocol" and t_layer != "protocol":
            bad.append(f"line {line}: {target} (protocol imports nothing of twiplab)")
        elif t_rank > rank:
            bad.append(f"line {line}: {target} ({t_layer} is above {layer})")
    assert not bad, f"{module} imports upward: " + "; ".join(bad)
