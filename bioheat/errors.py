"""Errors of the bioheat stage; each carries the CLI exit code it maps to."""

from __future__ import annotations


class BioheatError(Exception):
    """Base of user-facing bioheat errors; ``str(exc)`` is one line."""

    exit_code = 1


class BioheatInputError(BioheatError, ValueError):
    """Bad parameters or inputs (including a time step above the stability limit)."""

    exit_code = 2


class SolverFailed(BioheatError):
    """The simulation produced non-finite or out-of-range temperatures."""

    exit_code = 4

    def __init__(self, message: str, status: int):
        super().__init__(message)
        self.status = status
