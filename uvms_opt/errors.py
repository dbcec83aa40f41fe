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
        where = f"{file}: {field}" if field else file
        super().__init__(f"{where}: {reason}")
