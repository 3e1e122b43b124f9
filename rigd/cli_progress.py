"""Progress of rigctl's long commands on stderr, and the verbosity options.

On a terminal a tqdm bar redraws one line; anywhere else (a log file, a pipe,
journald) a bar's carriage returns would be noise, so one plain line is
written per change of state instead. ``-q`` turns both off: progress goes
through the ``rigctl`` logger at INFO, so the logging level decides.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import threading
from typing import Iterator, TextIO

from tqdm import tqdm

log = logging.getLogger("rigctl")


class _Stderr(logging.Handler):
    """Writes to whatever ``sys.stderr`` is at the time (tests swap it)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            print(self.format(record), file=sys.stderr)
        except Exception:  # logging must never end the command
            self.handleError(record)


_HANDLER = _Stderr()
_HANDLER.setFormatter(logging.Formatter("%(name)s: %(message)s"))


def add_verbosity_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_mutually_exclusive_group()
    group.add_argument("-q", "--quiet", action="store_true", help="errors only: no progress, no warnings")
    group.add_argument("-v", "--verbose", action="count", default=0, help="more log lines (-vv: debugging)")


@contextlib.contextmanager
def verbosity(args: argparse.Namespace) -> Iterator[None]:
    """Log to stderr while a command runs: warnings and rigctl's progress, less with ``-q``, more with ``-v``.

    The levels are put back afterwards, so that ``main`` can run many times in one process.
    """
    root = logging.getLogger()
    before = root.level, log.level
    if args.quiet:
        levels = logging.ERROR, logging.ERROR
    else:
        root_level = {0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG)
        levels = root_level, min(root_level, logging.INFO)
    root.addHandler(_HANDLER)
    root.setLevel(levels[0])
    log.setLevel(levels[1])
    try:
        yield
    finally:
        root.removeHandler(_HANDLER)
        root.setLevel(before[0])
        log.setLevel(before[1])


def _is_terminal(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # no such method, or closed
        return False


class Progress:
    """``n of N`` progress: a bar on a terminal, else a line per state (thread safe).

    Parameters
    ----------
    desc, unit : str
        ``capturing``, ``frame``: the bar's label and what it counts.
    """

    def __init__(self, desc: str, unit: str) -> None:
        self.desc, self.unit = desc, unit
        self._lock = threading.Lock()
        self._said: tuple | None = None
        shown = log.isEnabledFor(logging.INFO)
        self._bar = (
            tqdm(desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True)
            if shown and _is_terminal(sys.stderr) else None
        )

    def update(self, done: int, total: int, *, state: str = "", note: str = "") -> None:
        """``done`` of ``total``; a changed ``state`` (or the last unit) gets a line; ``note`` only on the bar."""
        with self._lock:
            if self._bar is not None:
                self._bar.total = total or None
                self._bar.n = done
                self._bar.set_postfix_str(state + note, refresh=False)
                self._bar.refresh()
                return
            said = (state, bool(total) and done >= total)
            if said != self._said:
                self._said = said
                log.info("%s%s: %d/%s %ss", self.desc, f" ({state})" if state else "", done, total or "?", self.unit)

    def __call__(self, done: int, total: int) -> None:
        self.update(done, total)

    def write(self, message: str) -> None:
        """A message on its own line, above the bar where there is one."""
        with self._lock:
            if self._bar is not None:
                self._bar.write(message, file=sys.stderr)
            else:
                print(message, file=sys.stderr, flush=True)

    def close(self) -> None:
        with self._lock:
            if self._bar is not None:
                self._bar.close()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
