"""Errors fbtrack raises on bad input.

Every error names the file (or the setting) and the problem in one line, so that the command line
can print it as it is and exit with code 2.
"""

from __future__ import annotations

from pathlib import Path


class FbtrackError(Exception):
    """Base class of every error fbtrack raises on purpose."""


class InputError(FbtrackError):
    """Bad input: a missing, unreadable or malformed file, or an invalid setting.

    Parameters
    ----------
    problem:
        What is wrong, in words a user can act on.
    path:
        The file the problem is in, if any.
    """

    def __init__(self, problem: str, path: str | Path | None = None) -> None:
        self.problem = problem
        self.path = Path(path) if path is not None else None
        super().__init__(f"{self.path}: {problem}" if self.path is not None else problem)


class EstimationError(FbtrackError):
    """The data cannot support the requested estimate (e.g. no frame seen by two cameras)."""
