"""Typed errors. Every user-facing error has a one-line ``str``."""
from __future__ import annotations


class UVMSError(Exception):
    """Base class of the toolkit's errors."""


class ProblemError(UVMSError, ValueError):
    """A problem file is malformed or inconsistent.

    Attributes
    ----------
    file : str
        The file (or ``<dict>``).
    field : str
        Dotted field path, e.g. ``manipulator.links[1].joint.lower``; ``""`` for the whole file.
    reason : str
        What is wrong.
    """

    def __init__(self, file: str, field: str, reason: str):
        self.file, self.field, self.reason = file, field, reason
        where = f"{_one_line(file)}: {_one_line(field)}" if field else _one_line(file)
        super().__init__(f"{where}: {_one_line(reason)}")


def _one_line(s) -> str:
    """``s`` with control characters (newlines, ...) escaped, so that a message is one line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(s))


class RunFailed(UVMSError):
    """A run (simulation, plan) started but could not finish as asked (divergence,
    solver failure); its result file has been written.  The command line exits with 3."""
