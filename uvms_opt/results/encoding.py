"""JSON as the result files write it, and JSON-ready Python data.

:class:`MessageEncoder` turns a message (a dict of numbers, numpy arrays, strings, ...) into
compact JSON bytes: numbers with 17 significant digits (``%.17g``), which round-trips every
float64 exactly (``0.1`` is written ``0.10000000000000001``), and NaN and +-inf, which JSON
cannot express, as ``null``.  Its cost is in :mod:`uvms_opt.results.writer`'s docstring.

:func:`json_ready` is the one conversion of Python data for ``json.dumps(..., allow_nan=False)``:
numpy values to Python numbers and lists, non-finite numbers to None.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from json.encoder import encode_basestring_ascii as _json_string

import numpy as np

_CACHE_LIMIT = 4096  # entries of an encoder's key and format caches
#: the one number format of the result files: 17 significant digits, every float64 reads back exactly
FLOAT_FORMAT = "%.17g"


class MessageEncoder:
    """Message dict -> compact JSON bytes (see the module docstring for the number format).

    Field names and per-length format strings are cached, so that a message with a fixed
    layout costs one ``%`` formatting per array (``%`` formatting of a tuple is the fastest
    float formatting Python has: one call for the whole array).  Booleans inside float lists
    are written as 1/0; numpy arrays and scalars become JSON lists and numbers.
    """

    __slots__ = ("_keys", "_formats")

    def __init__(self):
        self._keys: dict[str, str] = {}
        self._formats: dict[int, str] = {}

    def encode(self, message: Mapping) -> bytes:
        """The JSON bytes of ``message`` (a mapping with str keys)."""
        if not isinstance(message, Mapping):
            raise TypeError(f"a message is a dict, not a {type(message).__name__}")
        return self._object(message).encode()

    def _object(self, d: Mapping) -> str:
        keys = self._keys
        parts = []
        for k, v in d.items():
            kj = keys.get(k)
            if kj is None:
                if not isinstance(k, str):
                    raise TypeError(f"field names are str, not {type(k).__name__} ({k!r})")
                kj = _json_string(k) + ":"
                if len(keys) < _CACHE_LIMIT:
                    keys[k] = kj
            try:
                parts.append(kj + self._value(v))
            except TypeError as e:
                raise TypeError(f"field {k!r}: {e}") from None
        return "{" + ",".join(parts) + "}"

    def _floats(self, xs) -> str:
        n = len(xs)
        fmt = self._formats.get(n)
        if fmt is None:
            fmt = "[" + ",".join((FLOAT_FORMAT,) * n) + "]"
            if len(self._formats) < _CACHE_LIMIT:
                self._formats[n] = fmt
        s = fmt % tuple(xs)  # TypeError unless all numbers
        if "n" in s:  # only "nan", "inf" contain an n
            s = "[" + ",".join(["null" if "n" in (f := FLOAT_FORMAT % x) else f for x in xs]) + "]"
        return s

    def _value(self, v) -> str:
        tp = type(v)
        if tp is np.ndarray:
            if v.dtype.kind == "f" and v.ndim == 1:
                return self._floats(v.tolist())
            return self._value(v.tolist())
        if tp is float or tp is np.float64:
            return _number(v)
        if tp is list or tp is tuple:
            if v and type(v[0]) is float:
                try:
                    return self._floats(v)
                except TypeError:
                    pass  # mixed content: element by element
            return "[" + ",".join(map(self._value, v)) + "]"
        if tp is dict:
            return self._object(v)
        if tp is str:
            return _json_string(v)
        return self._other(v)

    def _other(self, v) -> str:
        """The rarer types, after the exact-type fast paths of :meth:`_value`."""
        if v is None:
            return "null"
        if type(v) is bool or type(v) is np.bool_:
            return "true" if v else "false"
        if isinstance(v, (int, np.integer)):
            return str(int(v))
        if isinstance(v, (float, np.floating)):
            return _number(float(v))
        if isinstance(v, (np.generic, np.ndarray)):
            return self._value(np.asarray(v).tolist())
        if isinstance(v, Mapping):
            return self._object(v)
        raise TypeError(f"cannot write a {type(v).__name__} as JSON")


def _number(x: float) -> str:
    s = FLOAT_FORMAT % x
    return "null" if "n" in s else s


def json_ready(obj):
    """A copy of ``obj`` that ``json.dumps(..., allow_nan=False)`` accepts: mappings as dicts
    with str keys, lists, tuples and numpy arrays as lists, numpy scalars as Python numbers,
    NaN and +-inf as None (JSON ``null``); other values unchanged."""
    if isinstance(obj, Mapping):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, np.ndarray)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


__all__ = ["MessageEncoder", "json_ready"]
