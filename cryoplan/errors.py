"""Errors raised by the cryo stage; each carries the CLI exit code it maps to."""

from __future__ import annotations


class IsurError(Exception):
    """Base of user-facing errors. ``str(exc)`` is one line naming the file and the problem."""

    exit_code = 1


class CaseError(IsurError, ValueError):
    """A case file or one of its inputs is missing, malformed or implausible."""

    exit_code = 2


class PlanError(IsurError, ValueError):
    """A plan file is missing or malformed."""

    exit_code = 2


class InfeasibleError(IsurError):
    """No admissible plan exists; ``blocking`` names the constraint that blocks it."""

    exit_code = 3

    def __init__(self, message: str, blocking: str | None = None):
        super().__init__(message)
        self.blocking = blocking


class CheckFailed(IsurError):
    """An independent check found constraint violations."""

    exit_code = 4
