"""Every exception designopt raises on purpose, each turned by `designopt.cli.main` into one line
and an exit status (0 success, 2 bad input, 3 a failed computation, 4 an optimizer that did not
converge, 130/143 interrupted: ``designopt.engine.interrupts``). Library code raises them; only the
CLI prints them. A leaf module: every layer imports it.

- ``ConfigError``: a config value, located by file and key path: exit 2;
- ``RunDirError``: the run directory: exit 2;
- ``CannotStand``: the robot has no admissible rest state: exit 2;
- ``SimulationError``: an integrator or event search failed: exit 3;
- ``CommandFailed``: a computation that ran but did not succeed, with its status.
"""
from __future__ import annotations

import reprlib
from typing import Any


class ConfigError(Exception):
    """A config problem located by file and dotted key path; `str()` is one line.

    `value` is what the config held (None when not applicable, e.g. a missing key) and
    `expected` says what would have been accepted. `reason`, when given, replaces the default
    "got <value>; expected <expected>" wording (unknown key, missing key, YAML syntax).
    """

    def __init__(self, file, key: str, value: Any = None, expected: str = "", reason: str | None = None):
        # All positional, so the exception survives pickling (multiprocessing workers).
        super().__init__(file, key, value, expected, reason)
        self.file, self.key, self.value, self.expected, self.reason = file, key, value, expected, reason

    def __str__(self) -> str:
        detail = self.reason or f"got {_short_repr(self.value)}; expected {self.expected}"
        where = f"{self.file}: {self.key}" if self.key else str(self.file)
        return f"config error: {where}: {detail}".replace("\n", " ")


class RunDirError(Exception):
    """A run directory cannot be used; the message is one line for the CLI."""


class CannotStand(ValueError):
    """The robot has no admissible rest state (no equilibrium, a wheel off the ground, a unit or the
    mount beyond its travel, too deep a sinkage): a property of the config, reported as bad input."""


class SimulationError(RuntimeError):
    """An integration or event search failed; the message names the phase, time and state."""


class CommandFailed(Exception):
    """A computation ran but did not succeed; ``status`` is the exit code."""

    def __init__(self, message: str, status: int = 4):
        super().__init__(message)
        self.status = status


_REPR = reprlib.Repr()   # attributes, not keywords: Python 3.11's Repr takes none
_REPR.maxlevel, _REPR.maxdict, _REPR.maxlist, _REPR.maxtuple, _REPR.maxstring, _REPR.maxother = 3, 6, 6, 6, 60, 60


def _short_repr(value, limit: int = 80) -> str:
    """At most ``limit`` characters, computed without rendering the whole value (an aliased YAML
    value can be huge once expanded)."""
    text = _REPR.repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
