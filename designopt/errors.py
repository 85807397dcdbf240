"""Exceptions designopt raises on purpose, each turned by `designopt.cli.main` into one line and
an exit status (0 success, 2 bad input, 3 a failed computation, 4 an optimizer that did not
converge, 130/143 interrupted). Library code raises them; only the CLI prints them.

- ``ConfigError`` (designopt.schema): a config value, located by file and key path: exit 2;
- ``RunDirError`` (designopt.io.rundir): the run directory: exit 2;
- ``CannotStand`` (designopt.model.robot): no admissible rest state: exit 2;
- ``SimulationError`` (designopt.engine.hybrid): an integrator or event search failed: exit 3;
- ``CommandFailed`` (here): a computation that ran but did not succeed, with its status.
"""
from __future__ import annotations


class CommandFailed(Exception):
    """A computation ran but did not succeed; ``status`` is the exit code."""

    def __init__(self, message: str, status: int = 4):
        super().__init__(message)
        self.status = status
