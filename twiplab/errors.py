"""Errors a user can act on: each renders as one line naming the file, key or port and the problem."""

from __future__ import annotations

from typing import Any


class TwiplabError(Exception):
    """Base of all errors the CLI reports as one line with exit code 2."""

    exit_code = 2


class ConfigError(TwiplabError):
    """A problem in an experiment file: the file, the dotted key and what is wrong."""

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source = source
        self.key = key
        self.problem = problem
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {problem}")


class DesignError(TwiplabError):
    """The controller design is refused (e.g. Lemma 1's inequality (22) does not hold); ``key`` is the
    experiment setting it refers to (e.g. ``controller.delta``)."""

    def __init__(self, problem: str, key: str = "controller") -> None:
        self.key = key
        self.problem = problem
        super().__init__(problem)


class ExpressionError(TwiplabError):
    """An experiment expression (β, γ, τ_B, τ_W) gave NaN, ±inf or a math error during a run: the key,
    the time and what happened. A run that meets one stops cleanly (disarmed, log finalised)."""

    def __init__(self, key: str, t: float, problem: str, runs: Any = None) -> None:
        self.key = key
        self.t = t
        self.problem = problem
        self.runs = runs  # evaluated on arrays of runs: a boolean mask of the runs whose value was not finite
        super().__init__(f"{key or 'expression'}: {problem} at t = {t:.6g} s")


class LogFormatError(TwiplabError):
    """A log file that is not MCAP, is truncated beyond use, or lacks what a command needs."""
