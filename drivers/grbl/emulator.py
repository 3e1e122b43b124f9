"""A GRBL 1.1 controller in software: the bytes a real one would send back.

:class:`GrblMachine` is the controller's behaviour, driven by the bytes the
host writes and by the clock; :mod:`drivers.grbl.protocol_grblsim` puts it
behind a pyserial URL (``grblsim://?speed=200``) so that the driver's own
serial code is what CI runs. It models what the stage driver relies on:

- the banner at power-on (the USB-serial reset of an Arduino) or only after
  a soft reset (Ctrl-X), ``ok`` and ``error:N`` to each line, ``ALARM:N``;
- real-time ``?`` (status report), ``!`` (feed hold), ``~`` (resume), Ctrl-X;
- absolute and relative moves (``G0``/``G1``, ``G90``/``G91``, ``G20``/``G21``,
  ``F``) queued like GRBL's planner and taking ``distance / speed`` seconds
  (no acceleration), ``G4`` dwell, homing (``$H``), unlock (``$X``),
  ``$I``/``$G``/``$$``;
- soft limits (``ALARM:2``) over ``[0, travel]`` in machine coordinates,
  and a hard limit switch (``ALARM:1`` mid-move), after which it ignores
  lines until a reset, as GRBL does;
- scripted faults: start in alarm, homing that never finds its switch, going
  silent, garbled status reports.

Every axis (X, Y, Z) behaves alike; the options apply to each. Times are
seconds from ``clock()`` (``time.monotonic`` in use), so the machine has no
thread of its own: it works out what has happened whenever it is asked.
"""

from __future__ import annotations

import math
import re
from collections import deque
from dataclasses import dataclass, field
from typing import Optional
from urllib.parse import parse_qs

AXES = "XYZ"
VERSION = "1.1h"
BANNER = f"\r\nGrbl {VERSION} ['$' for help]\r\n".encode()
UNLOCK_MESSAGE = b"[MSG:'$H'|'$X' to unlock]\r\n"
#: GRBL's serial line buffer (``LINE_BUFFER_SIZE``); longer lines get error:11.
MAX_LINE = 80
#: GRBL sends WCO in a status report only now and then (every 10 to 30); we use 10.
WCO_EVERY = 10


@dataclass(frozen=True)
class SimOptions:
    """What a ``grblsim://`` URL can set (its query string; see :meth:`from_query`)."""

    speed: float = 100.0  #: mm/s of rapids (G0) and the top feed rate (G1), and of homing
    travel: float = 500.0  #: machine travel of each axis: soft limits at 0 and ``travel`` mm
    pos: float = 0.0  #: machine position of every axis at power-on, mm
    wco: float = 0.0  #: work coordinate offset of every axis (work = machine - wco), mm
    limit: Optional[float] = None  #: machine position of a hard limit switch (every axis), mm
    alarm: Optional[str] = None  #: "start": power on in alarm (homing lock)
    homing: str = "ok"  #: "ok", "fail" (ALARM:9: the switch is never found), "off" ($22=0: error:5)
    banner: str = "open"  #: "open" (auto-reset on open), "reset" (only after Ctrl-X), "none"
    mute: Optional[int] = None  #: after answering this many command lines, say nothing more
    garble: frozenset[int] = field(default_factory=frozenset)  #: status reports (1 = first) sent damaged
    garble_ok: frozenset[int] = field(default_factory=frozenset)  #: answers to command lines (1 = first) sent damaged

    @classmethod
    def from_query(cls, query: str) -> "SimOptions":
        """Options from a URL query such as ``speed=200&limit=30&garble=2,3``.

        Raises
        ------
        ValueError
            Naming the option and what it accepts.
        """
        values: dict[str, object] = {}
        for key, items in parse_qs(query, keep_blank_values=True, strict_parsing=False).items():
            if key not in _OPTION_PARSERS:
                raise ValueError(f"unknown option {key!r}; options are {', '.join(_OPTION_PARSERS)}")
            if len(items) != 1:
                raise ValueError(f"option {key!r} is given {len(items)} times")
            parse, accepts = _OPTION_PARSERS[key]
            try:
                values[key] = parse(items[0])
            except ValueError:
                raise ValueError(f"option {key}={items[0]!r}: expected {accepts}") from None
        return cls(**values)  # type: ignore[arg-type]


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(text)
    return value


def _positive(text: str) -> float:
    value = _finite(text)
    if value <= 0:
        raise ValueError(text)
    return value


def _choice(*allowed: str):
    def parse(text: str) -> str:
        if text not in allowed:
            raise ValueError(text)
        return text

    return parse


def _count(text: str) -> int:
    value = int(text)
    if value < 0:
        raise ValueError(text)
    return value


def _indices(text: str) -> frozenset[int]:
    values = frozenset(int(t) for t in text.split(",") if t)
    if not values or min(values) < 1:
        raise ValueError(text)
    return values


_OPTION_PARSERS = {
    "speed": (_positive, "mm/s > 0"),
    "travel": (_positive, "mm > 0"),
    "pos": (_finite, "mm"),
    "wco": (_finite, "mm"),
    "limit": (_finite, "mm"),
    "alarm": (_choice("start"), "'start'"),
    "homing": (_choice("ok", "fail", "off"), "'ok', 'fail' or 'off'"),
    "banner": (_choice("open", "reset", "none"), "'open', 'reset' or 'none'"),
    "mute": (_count, "a count of lines >= 0"),
    "garble": (_indices, "status-report numbers from 1, comma-separated"),
    "garble_ok": (_indices, "answer numbers from 1, comma-separated"),
}


@dataclass
class _Segment:
    """One motion (or dwell, or homing) in progress: from ``p0`` at ``t0`` to ``p1`` at ``t1``."""

    kind: str  # "move", "dwell", "home", "homefail"
    p0: tuple[float, ...]
    p1: tuple[float, ...]
    t0: float
    t1: float
    speed: float  # mm/s, for the FS: field and for resuming after a hold

    def at(self, now: float) -> tuple[float, ...]:
        if self.kind not in ("move", "home") or now >= self.t1 or self.t1 <= self.t0:
            return self.p1 if now >= self.t1 else self.p0
        f = (now - self.t0) / (self.t1 - self.t0)
        return tuple(a + (b - a) * f for a, b in zip(self.p0, self.p1))


_WORD = re.compile(r"([A-Z])([^A-Z]*)")
_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)$")
_COMMENT = re.compile(r"\([^)]*\)|;.*$")


class GrblMachine:
    """The controller. Not thread-safe: the serial wrapper serialises calls.

    Attributes
    ----------
    received : list of str
        Every command line received, as sent (for tests: "nothing was sent").
    resets : int
        Soft resets (Ctrl-X) received.
    reports : int
        Status reports sent.
    """

    def __init__(self, options: SimOptions) -> None:
        self.options = options
        self.received: list[str] = []
        self.resets = 0
        self._pos: tuple[float, ...] = (options.pos,) * len(AXES)
        self._state = "Alarm" if options.alarm == "start" else "Idle"
        self._alarm: Optional[int] = None
        self._locked = False  # after a hard/soft limit: lines are ignored until a reset
        self._muted = False
        self._answered = 0
        self._out = bytearray()
        self._line = bytearray()
        self._pending: deque[str] = deque()  # lines held while $H or G4 runs (GRBL blocks on them)
        self._blocked = False
        self._blocks: deque[tuple] = deque()  # the planner: ("move", target, speed) / ("dwell", seconds)
        self._seg: Optional[_Segment] = None
        self.reports = 0
        self._reset_modal()

    # --- the serial side ----------------------------------------------------

    def power_on(self, now: float) -> None:
        """The port was opened: an auto-resetting board prints its banner."""
        if self.options.banner == "open":
            self._print_banner()
        if self.options.mute == 0:
            self._muted = True

    def feed(self, data: bytes, now: float) -> None:
        """Bytes from the host: real-time characters act at once, the rest form lines."""
        self._advance(now)
        for byte in data:
            if self._muted:
                return
            if byte == 0x3F:  # '?'
                self._status_report(now)
            elif byte == 0x21:  # '!'
                self._feed_hold(now)
            elif byte == 0x7E:  # '~'
                self._resume(now)
            elif byte == 0x18:  # Ctrl-X
                self._soft_reset(now)
            elif byte >= 0x80:
                pass  # GRBL 1.1's extended real-time commands (overrides): not modelled
            elif byte in (0x0A, 0x0D):
                text = self._line.decode("ascii", errors="replace")
                self._line.clear()
                self._receive_line(text, now)
            else:
                self._line.append(byte)

    def take(self, size: int, now: float) -> bytes:
        """Up to ``size`` bytes the controller has sent by ``now``."""
        self._advance(now)
        data = bytes(self._out[:size])
        del self._out[:size]
        return data

    def waiting(self, now: float) -> int:
        """Bytes sent and not yet taken."""
        self._advance(now)
        return len(self._out)

    def position(self, now: float) -> tuple[float, ...]:
        """Machine position of every axis at ``now`` (for tests; the host asks with '?')."""
        self._advance(now)
        return self._position(now)

    def discard_output(self) -> None:
        self._out.clear()

    def next_event(self, now: float) -> Optional[float]:
        """When the controller will next act on its own (a move ends, a switch trips), or None."""
        seg = self._seg
        if seg is None or self._state == "Hold":
            return None
        hit = self._limit_hit(seg)
        return min(seg.t1, hit) if hit is not None else seg.t1

    # --- output -----------------------------------------------------------------

    def _send(self, text: str | bytes) -> None:
        if not self._muted:
            self._out += text.encode() if isinstance(text, str) else text

    def _print_banner(self) -> None:
        self._send(BANNER)
        if self._state == "Alarm":
            self._send(UNLOCK_MESSAGE)

    def _answer(self, text: str) -> None:
        """The immediate answer to a command line; ``mute`` counts these."""
        self._answered += 1
        if self._answered in self.options.garble_ok:
            self._send(b"o\xffk\r\n" if text == "ok" else text.encode()[:-1] + b"\xfe\r\n")
        else:
            self._send(text + "\r\n")
        if self.options.mute is not None and self._answered >= self.options.mute:
            self._muted = True

    def _status_report(self, now: float) -> None:
        self.reports += 1
        pos = self._position(now)
        state = "Hold:0" if self._state == "Hold" else self._state
        moving = self._seg is not None and self._seg.kind in ("move", "home") and self._state != "Hold"
        feed = self._seg.speed * 60 if moving and self._seg is not None else 0
        fields = [state, "MPos:" + ",".join(f"{p:.3f}" for p in pos), f"FS:{feed:.0f},0"]
        limit = self.options.limit
        pins = "".join(a for a, p in zip(AXES, pos) if limit is not None and abs(p - limit) < 1e-6)
        if pins:
            fields.append("Pn:" + pins)
        if self.reports == 1 or self.reports % WCO_EVERY == 0:
            fields.append("WCO:" + ",".join(f"{self.options.wco:.3f}" for _ in AXES))
        report = ("<" + "|".join(fields) + ">").encode()
        if self.reports in self.options.garble:
            # As noise on the line makes it: bytes flipped, the closing '>' lost.
            report = report[:3] + b"\xff\xfe" + report[6:-1]
        self._send(report + b"\r\n")

    # --- time -------------------------------------------------------------------

    def _position(self, now: float) -> tuple[float, ...]:
        seg = self._seg
        if seg is None or self._state == "Hold":
            return self._pos
        return seg.at(now)

    def _limit_hit(self, seg: _Segment) -> Optional[float]:
        """When a move of ``seg`` reaches the hard limit switch (GRBL disables it while homing)."""
        limit = self.options.limit
        if limit is None or seg.kind != "move" or seg.t1 <= seg.t0:
            return None
        times = []
        for a, b in zip(seg.p0, seg.p1):
            if a != b and a != limit and min(a, b) <= limit <= max(a, b):
                times.append(seg.t0 + (limit - a) / (b - a) * (seg.t1 - seg.t0))
        return min(times) if times else None

    def _advance(self, now: float) -> None:
        """Play the controller forward to ``now``: finish motions, trip switches, run held lines."""
        while True:
            # Lines held behind $H or G4 run as soon as that command is over; a motion does not hold them.
            if self._pending and not self._blocked and not self._locked:
                self._execute(self._pending.popleft(), now)
                continue
            seg = self._seg
            if seg is None or self._state == "Hold":
                return
            hit = self._limit_hit(seg)
            if hit is not None and hit <= now:
                self._pos = seg.at(hit)
                self._seg = None
                self._critical_alarm(1)
                return
            if now < seg.t1:
                return
            self._pos = seg.p1
            self._seg = None
            self._finish(seg)
            self._start_next(seg.t1)

    def _finish(self, seg: _Segment) -> None:
        if seg.kind == "home":
            self._state = "Idle"
            self._blocked = False
            self._answer("ok")
        elif seg.kind == "homefail":
            self._state, self._alarm = "Alarm", 9
            self._blocked = False
            self._send("ALARM:9\r\n")
            self._answer("ok")
        elif seg.kind == "dwell":
            self._blocked = False
            self._answer("ok")

    def _start_next(self, t: float) -> None:
        """Start the next planned block at ``t`` (the end of the previous one), or go idle."""
        if self._blocks:
            block = self._blocks.popleft()
            if block[0] == "move":
                _, target, speed = block
                distance = math.dist(self._pos, target)
                self._seg = _Segment("move", self._pos, target, t, t + distance / speed, speed)
                self._state = "Run"
            else:
                self._seg = _Segment("dwell", self._pos, self._pos, t, t + block[1], 0.0)
                self._state = "Idle"
        elif self._state == "Run":
            self._state = "Idle"

    # --- real-time commands -----------------------------------------------------

    def _feed_hold(self, now: float) -> None:
        seg = self._seg
        if self._state == "Run" and seg is not None and seg.kind == "move":
            self._pos = seg.at(now)  # decelerates instantly, here
            self._blocks.appendleft(("move", seg.p1, seg.speed))
            self._seg = None
            self._state = "Hold"

    def _resume(self, now: float) -> None:
        if self._state == "Hold":
            self._state = "Run"
            self._start_next(now)

    def _soft_reset(self, now: float) -> None:
        self.resets += 1
        kind = self._seg.kind if self._seg is not None and self._state != "Hold" else None
        self._pos = self._position(now)
        self._seg = None
        self._blocks.clear()
        self._pending.clear()
        self._line.clear()
        self._blocked = self._locked = False
        self._reset_modal()
        if kind in ("move", "home", "homefail"):
            # GRBL cannot vouch for the position after stopping without deceleration.
            self._state, self._alarm = "Alarm", 3 if kind == "move" else 6
            self._send(f"ALARM:{self._alarm}\r\n")
        elif self._state == "Hold":
            self._state = "Idle"  # a completed hold keeps the position: no alarm
        if self.options.banner != "none":
            self._print_banner()

    def _critical_alarm(self, code: int) -> None:
        """Hard and soft limits: GRBL stops, reports, and ignores everything but '?' and reset."""
        self._blocks.clear()
        self._pending.clear()
        self._blocked = False
        self._locked = True
        self._state, self._alarm = "Alarm", code
        self._send(f"ALARM:{code}\r\n[MSG:Reset to continue]\r\n")

    # --- command lines ----------------------------------------------------------

    def _reset_modal(self) -> None:
        self._absolute = True
        self._inches = False
        self._rapid = True
        self._feed: Optional[float] = None  # units/min, None until an F word

    def _receive_line(self, text: str, now: float) -> None:
        self.received.append(text)
        if self._locked:
            return
        if self._blocked:
            self._pending.append(text)
            return
        self._execute(text, now)

    def _execute(self, text: str, now: float) -> None:
        if len(text) > MAX_LINE:
            self._answer("error:11")
            return
        line = _COMMENT.sub("", text).replace(" ", "").replace("\t", "").upper()
        if not line:
            self._answer("ok")
        elif line.startswith("$"):
            self._system(line, now)
        else:
            self._gcode(line, now)

    def _system(self, line: str, now: float) -> None:
        busy = self._seg is not None or bool(self._blocks) or self._state not in ("Idle", "Alarm")
        if line == "$X":
            if busy:
                self._answer("error:8")
                return
            if self._state == "Alarm":
                self._state, self._alarm = "Idle", None
                self._send("[MSG:Caution: Unlocked]\r\n")
            self._answer("ok")
        elif line == "$H":
            if self.options.homing == "off":
                self._answer("error:5")
            elif busy:
                self._answer("error:8")
            else:
                self._blocked = True  # the ok comes when homing ends
                home = (0.0,) * len(AXES)
                if self.options.homing == "fail":
                    # The motor never reaches a switch: GRBL gives up after 1.5 x max travel.
                    search_s = 1.5 * self.options.travel / self.options.speed
                    seg = _Segment("homefail", self._pos, self._pos, now, now + search_s, 0.0)
                else:
                    duration = math.dist(self._pos, home) / self.options.speed
                    seg = _Segment("home", self._pos, home, now, now + duration, self.options.speed)
                self._seg = seg
                self._state = "Home"
        elif line == "$I":
            self._send(f"[VER:{VERSION}.20190825:]\r\n[OPT:V,15,128]\r\n")
            self._answer("ok")
        elif line == "$G":
            modes = ["G0" if self._rapid else "G1", "G54", "G17", "G20" if self._inches else "G21",
                     "G90" if self._absolute else "G91", "G94", "M5", "M9", "T0"]
            self._send(f"[GC:{' '.join(modes)} F{self._feed or 0:g} S0]\r\n")
            self._answer("ok")
        elif line == "$$":
            o = self.options
            settings = {20: 1, 21: int(o.limit is not None), 22: int(o.homing != "off"), 110: o.speed * 60, 130: o.travel}
            self._send("".join(f"${k}={v:g}\r\n" for k, v in settings.items()))
            self._answer("ok")
        elif line == "$":
            self._send("[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]\r\n")
            self._answer("ok")
        else:
            self._answer("error:3")

    def _gcode(self, line: str, now: float) -> None:
        if self._state == "Alarm":
            self._answer("error:9")
            return
        if not line[0].isalpha():
            self._answer("error:1")
            return
        words: dict[str, float] = {}
        gcodes: list[float] = []
        for letter, value in _WORD.findall(line):
            if not _NUMBER.match(value):
                self._answer("error:2")
                return
            if letter == "G":
                gcodes.append(float(value))
            elif letter in words:
                self._answer("error:25")
                return
            else:
                words[letter] = float(value)
        if any(g not in (0, 1, 4, 17, 20, 21, 54, 90, 91, 94) for g in gcodes) or set(words) - set(AXES + "FPN"):
            self._answer("error:20")
            return
        for group in ({0, 1}, {20, 21}, {90, 91}):
            if sum(g in group for g in gcodes) > 1:
                self._answer("error:21")
                return
        # Modal state first, as GRBL applies a block's modes before its motion.
        for g in gcodes:
            if g in (20, 21):
                self._inches = g == 20
            elif g in (90, 91):
                self._absolute = g == 90
            elif g in (0, 1):
                self._rapid = g == 0
        scale = 25.4 if self._inches else 1.0
        if "F" in words:
            if words["F"] <= 0:
                self._answer("error:4")
                return
            self._feed = words["F"]
        axes = {a: words[a] * scale for a in AXES if a in words}
        if 4 in gcodes:
            if axes:
                self._answer("error:31")
            elif "P" not in words:
                self._answer("error:28")
            else:
                self._blocked = True  # the ok comes when the planner is empty and the dwell is over
                self._plan(("dwell", words["P"]), now)
            return
        if not axes:
            self._answer("ok")
            return
        if not self._rapid and self._feed is None:
            self._answer("error:22")
            return
        start = self._blocks[-1][1] if self._blocks and self._blocks[-1][0] == "move" else (
            self._seg.p1 if self._seg is not None else self._pos
        )
        wco = self.options.wco
        target = tuple(
            (axes[a] + wco if self._absolute else start[i] + axes[a]) if a in axes else start[i]
            for i, a in enumerate(AXES)
        )
        if any(not 0.0 <= p <= self.options.travel for p in target):
            self._critical_alarm(2)
            return
        feed_mm_s = self.options.speed if self._rapid or self._feed is None else self._feed * scale / 60.0
        speed = min(self.options.speed, feed_mm_s)
        self._plan(("move", target, speed), now)
        self._answer("ok")

    def _plan(self, block: tuple, now: float) -> None:
        self._blocks.append(block)
        if self._seg is None and self._state == "Idle":
            self._start_next(now)
