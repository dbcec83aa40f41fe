"""JSON messages of a fixed layout, formatted in one operation.

A channel whose messages always have the same fields, arrays of the same lengths (the closed
loop's ``/state``, ``/effort``, ...), need not be encoded field by field:
:class:`LayoutEncoder` builds the message's whole format string once, so that a message costs
one ``%`` formatting of all its numbers.  The bytes are those of
:class:`~uvms_opt.results.encoding.MessageEncoder` (same field order, ``%.17g`` numbers, no
spaces), which the tests check; a message with NaN or an infinity, which JSON writes as
``null``, is left to that encoder (:meth:`LayoutEncoder.encode` returns None).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from json.encoder import encode_basestring_ascii as _json_string

import numpy as np

from uvms_opt.results.encoding import FLOAT_FORMAT


class LayoutEncoder:
    """Encoder of the messages with the fields ``fields`` (name -> array length, or None for a
    scalar), in that order: :meth:`encode` takes the numbers, :meth:`values` flattens a message."""

    __slots__ = ("fields", "_format", "_scan")

    def __init__(self, fields: Mapping[str, int | None]):
        self.fields = dict(fields)
        parts = []
        for name, n in self.fields.items():
            number = FLOAT_FORMAT if n is None else "[" + ",".join((FLOAT_FORMAT,) * n) + "]"
            parts.append(_json_string(name) + ":" + number)
        self._format = "{" + ",".join(parts) + "}"
        names = "".join(self.fields)
        # "nan" and "inf" in the text mark a non-finite number, unless a field name has them
        self._scan = "nan" not in names and "inf" not in names

    def values(self, message: Mapping) -> list[float]:
        """The numbers of ``message`` (the layout's fields, arrays 1-D) in the layout's order."""
        out: list[float] = []
        for name in self.fields:
            v = message[name]
            if type(v) is np.ndarray:
                out.extend(v.tolist())
            else:
                out.append(v)
        return out

    def encode(self, values) -> bytes | None:
        """The JSON bytes of the message with the numbers ``values`` (a sequence in the
        layout's order), or None if one is NaN or infinite (encode that message with
        :class:`~uvms_opt.results.encoding.MessageEncoder`, which writes ``null``)."""
        s = self._format % tuple(values)
        if self._scan:
            if "nan" in s or "inf" in s:
                return None
        elif not all(math.isfinite(x) for x in values):
            return None
        return s.encode()


__all__ = ["LayoutEncoder"]
