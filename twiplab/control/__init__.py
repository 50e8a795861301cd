"""Controllers: the paper's sliding mode controller and two baselines, behind one small interface.

Every controller is a callable object ``step(t, x) -> ControlOutput`` on plain floats, with ``reset()``.
``make_controller(exp)`` picks one by the experiment's ``controller.type`` (smc | lqr | pid | none).
"""

from __future__ import annotations

from twiplab.control.base import Controller, ControlOutput, NoController
from twiplab.control.factory import make_controller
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
    "make_controller",
]
