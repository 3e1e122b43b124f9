"""The lines a GRBL 1.1 controller sends, parsed into small values.

Every line GRBL sends is one of: a response to a command line (``ok``,
``error:N``), a push message (``ALARM:N``, ``[MSG:...]`` and other
``[...]`` feedback, the ``Grbl 1.1h ['$' for help]`` banner printed at every
reset) or a real-time status report (``<Idle|MPos:0.000,0.000,0.000|FS:0,0>``).
:func:`parse_line` never raises: a line damaged by noise or a wrong baud rate
becomes :class:`Garbled`, so the driver can skip it and say so if it then
times out.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Optional, Union

#: GRBL's state names (``Hold``, ``Door`` carry a ``:N`` sub-state in reports).
STATES = frozenset({"Idle", "Run", "Hold", "Jog", "Alarm", "Door", "Check", "Home", "Sleep"})

_BANNER = re.compile(r"^Grbl\s+(\S+)\s+\['\$' for help\]$")
_RESPONSE = re.compile(r"^(error|ALARM):(\d{1,3})$")
_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)$")


@dataclass(frozen=True)
class Ok:
    """``ok``: the previous command line was accepted."""


@dataclass(frozen=True)
class Error:
    """``error:N``: the previous command line was refused."""

    code: int


@dataclass(frozen=True)
class Alarm:
    """``ALARM:N``: the controller stopped and locked itself."""

    code: int


@dataclass(frozen=True)
class Banner:
    """The welcome line GRBL prints after every (soft or hard) reset."""

    version: str


@dataclass(frozen=True)
class Feedback:
    """A bracketed push message: ``[MSG:...]``, ``[GC:...]``, ``[VER:...]``... ``text`` without the brackets."""

    text: str


@dataclass(frozen=True)
class Status:
    """A real-time status report.

    ``state`` is the bare state name (``Hold``), ``substate`` its ``:N``
    (``Hold:0`` = hold complete); positions are tuples of millimetres (or
    ``None`` where the report has no such field). GRBL sends either ``MPos``
    or ``WPos`` (``$10``) and ``WCO`` only now and then, so the work
    position is ``MPos - WCO`` with the last ``WCO`` seen.
    """

    state: str
    substate: Optional[int] = None
    mpos: Optional[tuple[float, ...]] = None
    wpos: Optional[tuple[float, ...]] = None
    wco: Optional[tuple[float, ...]] = None
    pins: str = ""
    raw: str = ""


@dataclass(frozen=True)
class Garbled:
    """A line that is none of the above (noise, a wrong baud rate, another device on the port)."""

    text: str


Line = Union[Ok, Error, Alarm, Banner, Feedback, Status, Garbled]


def _coords(value: str) -> Optional[tuple[float, ...]]:
    parts = value.split(",")
    if not parts or not all(_NUMBER.match(p) for p in parts):
        return None
    numbers = tuple(float(p) for p in parts)
    return numbers if all(math.isfinite(n) for n in numbers) else None


def parse_status(text: str) -> Optional[Status]:
    """A status report, or ``None`` when ``text`` is not a well-formed one.

    >>> report = parse_status("<Run|MPos:12.500,0.000,0.000|FS:600,0|Pn:X>")
    >>> report.state, report.mpos, report.wpos, report.pins
    ('Run', (12.5, 0.0, 0.0), None, 'X')
    >>> parse_status("<Idl") is None
    True
    """
    if not (text.startswith("<") and text.endswith(">")):
        return None
    fields = text[1:-1].split("|")
    state, _, sub = fields[0].partition(":")
    if state not in STATES or (sub and not sub.isdigit()):
        return None
    values: dict[str, object] = {}
    for item in fields[1:]:
        key, sep, value = item.partition(":")
        if not sep:
            return None
        if key in ("MPos", "WPos", "WCO"):
            coords = _coords(value)
            if coords is None:
                return None
            values[key] = coords
        elif key == "Pn":
            values[key] = value
        # FS, F, Bf, Ln, Ov, A... are not needed here and are ignored.
    if "MPos" not in values and "WPos" not in values:
        return None  # every GRBL 1.1 report has one of them; a report without is damaged
    return Status(
        state=state,
        substate=int(sub) if sub else None,
        mpos=values.get("MPos"),  # type: ignore[arg-type]
        wpos=values.get("WPos"),  # type: ignore[arg-type]
        wco=values.get("WCO"),  # type: ignore[arg-type]
        pins=str(values.get("Pn", "")),
        raw=text,
    )


def parse_line(text: str) -> Line:
    """Classify one received line (without its line ending).

    >>> parse_line("ok"), parse_line("error:22"), parse_line("ALARM:1")
    (Ok(), Error(code=22), Alarm(code=1))
    >>> parse_line("Grbl 1.1h ['$' for help]")
    Banner(version='1.1h')
    >>> parse_line("[MSG:'$H'|'$X' to unlock]")
    Feedback(text="MSG:'$H'|'$X' to unlock")
    >>> parse_line("o\\ufffdk")
    Garbled(text='o\\ufffdk')
    """
    text = text.strip()
    if text == "ok":
        return Ok()
    match = _RESPONSE.match(text)
    if match:
        kind, code = match.group(1), int(match.group(2))
        return Error(code) if kind == "error" else Alarm(code)
    if text.startswith("<"):
        status = parse_status(text)
        return status if status is not None else Garbled(text)
    if text.startswith("[") and text.endswith("]") and len(text) > 2:
        return Feedback(text[1:-1])
    match = _BANNER.match(text)
    if match:
        return Banner(match.group(1))
    return Garbled(text)
