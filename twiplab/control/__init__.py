"""Controllers: the paper's sliding mode controller and two baselines, behind one small interface.

Every controller is a callable object ``step(t, x) -> ControlOutput`` on plain floats, with ``reset()``.
``twiplab.control.factory.make_controller(exp)`` (the assembly layer: it reads the experiment) picks one by
``controller.type`` (smc | lqr | pid | none).
"""

from __future__ import annotations

from twiplab.control.base import Controller, ControlOutput, NoController
from twiplab.control.lqr import LqrController
from twiplab.control.pid import PidController
from twiplab.control.smc import SlidingModeController

__all__ = [
    "ControlOutput",
    "Controller",
    "LqrController",
    "NoController",
    "PidController",
    "SlidingModeController",
]
