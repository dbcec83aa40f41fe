"""Terminal output of the command line: one-line status, progress, JSON, warnings.

Status and progress go to stderr.  On a terminal a progress line is rewritten in place; off a
terminal (a log file, CI, a pipe) :class:`Progress` writes a plain line every
``UVMS_OPT_PROGRESS_S`` seconds (default 10), so that long work is never silent; the JSON or
table on stdout stays clean either way.  Warnings go to stderr always.
"""
from __future__ import annotations

import json
import logging
import math
import os
import sys
import time

#: seconds between progress lines off a terminal (environment variable ``UVMS_OPT_PROGRESS_S``)
DEFAULT_PROGRESS_PERIOD_S = 10.0


def _period() -> float:
    try:
        v = float(os.environ.get("UVMS_OPT_PROGRESS_S", DEFAULT_PROGRESS_PERIOD_S))
    except ValueError:
        return DEFAULT_PROGRESS_PERIOD_S
    return v if math.isfinite(v) and v >= 0 else DEFAULT_PROGRESS_PERIOD_S


class Progress:
    """Progress of long work on stderr, ``label: text``.

    On a terminal the line is rewritten in place (at most ten times a second); off a terminal a
    line is written when ``UVMS_OPT_PROGRESS_S`` seconds have passed since the last one (the
    first one period after the start, so that short work, or an error, prints no progress).
    ``enabled=False``: nothing.
    """

    def __init__(self, label: str, enabled: bool = True):
        self.label, self.enabled, self.tty = label, enabled, sys.stderr.isatty()
        self.period = 0.1 if self.tty else _period()
        # off a terminal the first line comes after one period: short work (or an error) stays quiet
        self._last = -math.inf if self.tty else time.monotonic()
        self._shown = False

    def __call__(self, text: str) -> None:
        now = time.monotonic()
        if not self.enabled or now - self._last < self.period:
            return
        self._last = now
        if self.tty:
            sys.stderr.write(f"\r\033[K{self.label}: {text}")
            self._shown = True
        else:
            sys.stderr.write(f"{self.label}: {text}\n")
        sys.stderr.flush()

    def end(self) -> None:
        """Clear the terminal line (off a terminal: nothing to clear)."""
        if self._shown:
            sys.stderr.write("\r\033[K")
            sys.stderr.flush()
            self._shown = False


def status_line(label: str):
    """A status printer on stderr for long work made of named steps (``say("step")``): on a
    terminal one line rewritten in place, off it a plain ``label: step`` line at most every
    ``UVMS_OPT_PROGRESS_S`` seconds (:class:`Progress`), so that logs of a batch job show where
    it is too."""
    if not sys.stderr.isatty():
        return Progress(label)

    def say(msg: str):
        sys.stderr.write(f"\r\033[K... {msg}")
        sys.stderr.flush()
        if msg.endswith("done"):
            sys.stderr.write("\n")
    return say


def print_json(obj) -> None:
    print(json.dumps(obj, indent=2, allow_nan=False, default=float))


def progress_bar(label: str):
    """A simulation's progress (:class:`Progress`): callback(fraction, sim_t, wall_s), a bar on a
    terminal, a line now and then off it."""
    p = Progress(label)

    def cb(frac, t, wall):
        rtf = t / wall if wall > 0 else 0.0
        bar = f"[{'#' * int(30 * frac)}{'.' * (30 - int(30 * frac))}] " if p.tty else ""
        p(f"{bar}{100 * frac:3.0f}%  t = {t:6.2f} s  real-time x{rtf:5.1f}")
    cb.progress = p  # type: ignore[attr-defined]
    return cb


def end_progress_bar(cb):
    if cb is not None:
        cb.progress.end()


class _LogLine(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        level = "" if record.levelno < logging.WARNING else f"{record.levelname.lower()}: "
        return f"uvms-opt: {level}{record.getMessage()}"


def show_log() -> logging.Handler:
    """Show the toolkit's log (logger ``uvms_opt``: INFO such as "compiling ...", WARNING such as
    a compile fallback) on stderr as ``uvms-opt: [warning: ]message``; undo with :func:`hide_log`."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_LogLine())
    log = logging.getLogger("uvms_opt")
    log.addHandler(handler)
    if log.level == logging.NOTSET or log.level > logging.INFO:
        log.setLevel(logging.INFO)
    return handler


def hide_log(handler: logging.Handler) -> None:
    logging.getLogger("uvms_opt").removeHandler(handler)


def warn(lines, source: str = "") -> None:
    """Each of ``lines`` on stderr as ``uvms-opt: warning: [source: ]line``."""
    for w in lines:
        print(f"uvms-opt: warning: {source + ': ' if source else ''}{w}", file=sys.stderr)
