"""Worst-case stack of a firmware build from GCC's call graphs (``-fcallgraph-info=su``: one ``.ci`` file per
object). Usage: ``python firmware/tools/stack_usage.py BUILD_DIR/stm32f407``.

Worst case = the deepest path from ``main`` plus the deepest interrupt handler plus the exception frame the
Cortex-M4F pushes with the FPU context (26 words). Indirect calls (the HAL and the on-board controller are
called through function pointers) count as the deepest of the functions that are only called that way
(``hal_*``, ``onboard_*``, ``hil_*``). Library functions (newlib's libm and string functions) have no stack
figures in the call graph and count as 0: they are listed."""

from __future__ import annotations

import re
import sys
from functools import cache
from pathlib import Path

_NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
_EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
_BYTES = re.compile(r"(\d+) bytes \((static|dynamic|dynamic,bounded)\)")
EXCEPTION_FRAME_BYTES = 26 * 4  # R0-R3, R12, LR, PC, xPSR + S0-S15, FPSCR, reserved
INDIRECT_TARGETS = ("hal_", "onboard_", "hil_")
HANDLERS = ("SysTick_Handler", "USART1_IRQHandler", "USART2_IRQHandler")


def analyse(build: Path) -> dict[str, object]:
    frame: dict[str, int] = {}
    calls: dict[str, set[str]] = {}
    unknown: set[str] = set()
    for ci in sorted(build.glob("*.ci")):
        text = ci.read_text()
        for title, label in _NODE.findall(text):
            name = title.rsplit(":", 1)[-1]
            m = _BYTES.search(label)
            if m:
                frame[name] = max(frame.get(name, 0), int(m.group(1)))
            elif title != "__indirect_call":
                unknown.add(name)
        for src, dst in _EDGE.findall(text):
            calls.setdefault(src.rsplit(":", 1)[-1], set()).add(dst.rsplit(":", 1)[-1])
    indirect = [f for f in frame if f.startswith(INDIRECT_TARGETS)]

    @cache
    def depth(fn: str) -> int:
        if fn == "__indirect_call":
            return max((depth(f) for f in indirect), default=0)
        return frame.get(fn, 0) + max((depth(c) for c in calls.get(fn, ()) if c != fn), default=0)

    main = depth("main")
    isr = max((depth(h) for h in HANDLERS if h in frame), default=0)
    return {
        "main_bytes": main,
        "interrupt_bytes": isr,
        "worst_case_bytes": main + isr + EXCEPTION_FRAME_BYTES,
        "not_counted": sorted(unknown - set(frame)),
    }


if __name__ == "__main__":
    r = analyse(Path(sys.argv[1]))
    print(
        f"worst-case stack: {r['worst_case_bytes']} bytes (main path {r['main_bytes']}, interrupt "
        f"{r['interrupt_bytes']}, exception frame {EXCEPTION_FRAME_BYTES}); not counted (library): "
        + ", ".join(r["not_counted"])  # type: ignore[arg-type]
    )
