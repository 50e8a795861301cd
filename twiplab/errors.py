"""Errors a user can act on: each renders as one line naming the file, key or port and the problem."""

from __future__ import annotations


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
    """The controller design is refused (e.g. Lemma 1's inequality (22) does not hold)."""


class LogFormatError(TwiplabError):
    """A log file that is not MCAP, is truncated beyond use, or lacks what a command needs."""
