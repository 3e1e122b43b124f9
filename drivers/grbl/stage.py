"""The backdrop's linear stage on a GRBL 1.1 controller, over pyserial.

Settings (the ``stage.settings`` of the rig profile; unknown keys are refused):

=============== ==============================================================
port            serial device, best a stable ``/dev/serial/by-id/...`` path,
                or any pyserial URL (``grblsim://?speed=200`` for the
                emulator, ``socket://host:port``...). Required.
min_mm, max_mm  soft limits in work coordinates; a move outside is refused
                before anything is sent. Required.
baud            115200 (GRBL 1.1's default)
axis            "X": the axis letter the stage is wired to
feed_mm_min     feed rate of ``G1`` moves; unset: rapid ``G0`` moves at the
                controller's max rate ($110...)
timeout_s       2.0: longest any single answer may take (``ok``, a status report)
boot_s          2.5: how long to wait for the banner an auto-resetting board
                (Arduino) prints on open before sending a soft reset
poll_s          0.05: status polling interval while moving or homing
tolerance_mm    0.05: how close to the target counts as arrived (at least
                one motor step)
unlock          false: when the controller starts in alarm (homing lock),
                send ``$X`` instead of refusing to open
=============== ==============================================================

What it sends: a soft reset (Ctrl-X) only when no banner arrives on open,
``$X`` when ``unlock`` is set, ``$H`` to home,
``G90 G21 G0 X<mm>`` (or ``G1 F<feed>``) to move, and ``?`` to poll. Positions
are GRBL's work coordinates (``WPos``, or ``MPos - WCO``), the frame the
moves are given in. Every wait is a deadline read in short slices of the
port's timeout; none spins.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from typing import Any, Callable, Mapping, Optional

import serial
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from drivers.grbl.codes import describe_alarm, describe_error
from drivers.grbl.wire import Alarm, Banner, Error, Feedback, Garbled, Line, Ok, Status, parse_line
from envmatte.errors import DeviceError, DeviceTimeout
from drivers.settings import parse_settings, publishes

log = logging.getLogger(__name__)

#: Longest one port read blocks (less when poll_s is shorter); every wait is a loop of these against its deadline.
READ_SLICE_S = 0.05
#: A '?' whose report was lost or garbled is asked again after this.
STATUS_RESEND_S = 0.25
#: After a move's 'ok', GRBL may report Idle for a moment before the planned motion starts.
IDLE_GRACE_S = 0.3
#: A "line" this long without a line ending is noise (a wrong baud rate), not GRBL.
MAX_LINE_BYTES = 256
#: Axis letters in the order GRBL reports coordinates.
AXIS_ORDER = "XYZABC"

_CHECKS = "check the controller's power and USB cable"


class GrblSettings(BaseModel):
    """The stage's settings, validated (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    port: Optional[str] = Field(None, description="serial device or pyserial URL; required to open")
    baud: int = Field(115200, gt=0)
    axis: str = Field("X", description="axis letter: X, Y, Z, A, B or C")
    min_mm: Optional[float] = Field(None, description="lower soft limit, work coordinates; required to open")
    max_mm: Optional[float] = Field(None, description="upper soft limit, work coordinates; required to open")
    feed_mm_min: Optional[float] = Field(None, gt=0, description="G1 feed rate; unset: G0 rapids")
    timeout_s: float = Field(2.0, gt=0)
    boot_s: float = Field(2.5, ge=0)
    poll_s: float = Field(0.05, gt=0)
    tolerance_mm: float = Field(0.05, gt=0)
    unlock: bool = False

    @field_validator("axis")
    @classmethod
    def _known_axis(cls, axis: str) -> str:
        if axis.upper() not in AXIS_ORDER or len(axis) != 1:
            raise ValueError(f"axis must be one of {', '.join(AXIS_ORDER)}, got {axis!r}")
        return axis.upper()

    @model_validator(mode="after")
    def _limits_ordered(self) -> "GrblSettings":
        if self.min_mm is not None and self.max_mm is not None and self.min_mm >= self.max_mm:
            raise ValueError(f"min_mm ({self.min_mm}) must be below max_mm ({self.max_mm})")
        return self

    @property
    def soft_limits(self) -> Optional[tuple[float, float]]:
        """``(min_mm, max_mm)``, or None until both are given."""
        return None if self.min_mm is None or self.max_mm is None else (self.min_mm, self.max_mm)


class GrblError(DeviceError):
    """The controller refused a command with ``error:N`` (``code``)."""

    def __init__(self, device: str, code: int, message: str) -> None:
        super().__init__(device, message)
        self.code = code


class GrblAlarm(DeviceError):
    """The controller is in alarm; ``code`` is its ``ALARM:N`` (None when the line was not seen)."""

    def __init__(self, device: str, code: Optional[int], message: str) -> None:
        super().__init__(device, message)
        self.code = code


class GrblStage:
    """A :class:`~drivers.protocols.Stage` driving one axis of a GRBL 1.1 controller.

    Thread safety: one command at a time; :meth:`position` called while
    another thread moves the stage returns the last reported position
    instead of waiting for the move.
    """

    def __init__(
        self,
        name: str,
        settings: GrblSettings,
        *,
        opener: Callable[..., Any] = serial.serial_for_url,
    ) -> None:
        self.name = name
        self.settings = settings
        self.version: Optional[str] = None  # GRBL's version, from the banner
        self.homed = False
        self._opener = opener  # a seam: tests keep the port (and its emulator) they are given
        self._port: Any = None
        self._rx = bytearray()
        self._lock = threading.RLock()
        self._status: Optional[Status] = None
        self._wco: Optional[tuple[float, ...]] = None
        self._feedback: deque[str] = deque(maxlen=8)
        self._garbled: Optional[str] = None
        self._expect_banner = False
        self._doing = "idle"

    # --- lifecycle ----------------------------------------------------------

    @property
    def is_open(self) -> bool:
        return self._port is not None

    def open(self) -> None:
        """Open the port, read the banner, and check the controller can move.

        Raises
        ------
        DeviceError
            A required setting is missing, the port cannot be opened, or the
            controller is in alarm (and ``unlock`` is not set).
        DeviceTimeout
            No banner or no status report.
        """
        with self._lock:
            if self._port is not None:
                return
            s = self.settings
            missing = [k for k in ("port", "min_mm", "max_mm") if getattr(s, k) is None]
            if missing:
                raise DeviceError(
                    self.name,
                    f"the GRBL stage's settings lack {', '.join(missing)}: set port (e.g. /dev/serial/by-id/usb-..., "
                    "or grblsim:// for the emulator) and the soft limits min_mm and max_mm in the rig profile",
                )
            try:
                # The port's read timeout is the slice every wait is cut into: short enough to poll at poll_s.
                slice_s = min(READ_SLICE_S, s.poll_s)
                self._port = self._opener(s.port, baudrate=s.baud, timeout=slice_s, write_timeout=s.timeout_s)
            except (serial.SerialException, OSError, ValueError) as exc:
                raise DeviceError(
                    self.name,
                    f"cannot open the serial port {s.port!r}: {exc}; {_CHECKS}, that the port exists "
                    "(ls -l /dev/serial/by-id/) and that this user may use it (member of the 'dialout' group)",
                ) from exc
            self._rx.clear()
            self._status, self._wco, self._garbled = None, None, None
            self._feedback.clear()
            self.homed = False
            try:
                self._handshake()
            except BaseException:
                self._close_port()
                raise

    def close(self) -> None:
        """Close the port (the controller keeps its state); idempotent."""
        with self._lock:
            self._close_port()

    def _close_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError) as exc:
                log.warning("%s: closing %s: %s", self.name, self.settings.port, exc)

    def _handshake(self) -> None:
        s = self.settings
        self._doing = "opening"
        self._expect_banner = True
        try:
            banner = self._wait_banner(s.boot_s)
            if banner is None:
                # Boards that do not reset when the port opens print their banner after a soft reset.
                log.info("%s: no banner within %g s of opening; sending a soft reset", self.name, s.boot_s)
                self._write(b"\x18")
                banner = self._wait_banner(s.timeout_s)
            if banner is None:
                raise DeviceTimeout(
                    self.name,
                    f"no GRBL banner (\"Grbl 1.1h ['$' for help]\") on {s.port} within {s.boot_s + s.timeout_s:g} s, "
                    f"not even after a soft reset; {_CHECKS}, that this port is the GRBL controller, "
                    f"and that baud ({s.baud}) matches its firmware (115200 for GRBL 1.1){self._garbled_hint()}",
                )
            self.version = banner.version
            if not banner.version.startswith("1.1"):
                log.warning("%s: GRBL %s; this driver is written for GRBL 1.1", self.name, banner.version)
            status = self._query_status(s.timeout_s, "the first status report")
        finally:
            self._expect_banner = False
        if status.state == "Alarm":
            why = self._alarm_reason()
            if not s.unlock:
                raise GrblAlarm(
                    self.name,
                    None,
                    f"the controller starts in alarm ({why}): check that the stage is clear of its limit switches "
                    "and nothing is in its path, then send $X to unlock after checking, or home it; "
                    "set unlock: true in the stage's settings to have the driver send $X on open",
                )
            log.warning("%s: controller in alarm (%s); unlocking with $X as the profile asks", self.name, why)
            self._command("$X", "unlocking ($X)")
            status = self._query_status(s.timeout_s, "a status report after $X")
        self._check_state(status, "opening")
        log.info("%s: GRBL %s on %s, %s at %.3f mm", self.name, self.version, s.port, status.state, self._axis(status))

    def _alarm_reason(self) -> str:
        alarms = [f for f in self._feedback if f.startswith("ALARM:")]
        if alarms:
            return describe_alarm(int(alarms[-1].partition(":")[2]))
        if any("Reset to continue" in f for f in self._feedback):
            return "a limit was hit before the port was opened"
        if any("'$H'|'$X' to unlock" in f for f in self._feedback):
            return ("homing lock: with homing enabled ($22=1) GRBL starts locked, and stays locked after an alarm, "
                    "until homed or unlocked")
        return "a previous alarm"

    # --- the Stage protocol -----------------------------------------------------

    def home(self, *, timeout: float) -> None:
        """Run GRBL's homing cycle (``$H``); return once the controller is idle again.

        Raises
        ------
        GrblError
            ``error:5`` when homing is not enabled on the controller.
        GrblAlarm
            Homing failed (switch not found, not cleared...).
        DeviceTimeout
            Homing took longer than ``timeout`` (it is then aborted with a soft reset).
        """
        with self._lock:
            self._require_open()
            self._doing = "homing"
            self._drain()
            self._write(b"$H\n")
            self._run_until_idle("homing", timeout, target=None)
            self.homed = True
            log.info("%s: homed; at %.3f mm", self.name, self._axis(self._status))  # type: ignore[arg-type]

    def move_to(self, position_mm: float, *, timeout: float) -> None:
        """Absolute move in millimetres; return once the controller is idle at the position.

        Raises
        ------
        DeviceError
            ``position_mm`` outside ``[min_mm, max_mm]`` (nothing is sent), or the
            controller refused the move or stopped short.
        GrblAlarm
            An alarm during the move (a limit switch...).
        DeviceTimeout
            The controller stopped answering, or the move took longer than
            ``timeout`` (it is then stopped: feed hold, soft reset; the position is kept).
        """
        with self._lock:
            self._require_open()
            s = self.settings
            target = float(position_mm)
            if not (math.isfinite(target) and s.min_mm <= target <= s.max_mm):  # type: ignore[operator]
                raise DeviceError(
                    self.name,
                    f"{position_mm} mm lies outside the soft limits [{s.min_mm:g}, {s.max_mm:g}] mm; nothing was sent; "
                    "correct stage.depths_mm, or min_mm/max_mm if the stage really travels that far",
                )
            if not self.homed:
                log.debug("%s: moving without having homed since open", self.name)
            motion = "G0" if s.feed_mm_min is None else f"G1 F{s.feed_mm_min:g}"
            what = f"the move to {target:.3f} mm"
            self._doing = what
            self._drain()
            self._write(f"G90 G21 {motion} {s.axis}{target:.3f}\n".encode())
            self._run_until_idle(what, timeout, target=target)

    def position(self) -> float:
        """Current position in millimetres (work coordinates), from a fresh status report."""
        if not self._lock.acquire(blocking=False):
            # Another thread is moving the stage; its polling keeps this fresh to within poll_s.
            status = self._status
            if status is None:
                raise DeviceError(self.name, "no position reported yet")
            return self._axis(status)
        try:
            self._require_open()
            self._doing = "reading the position"
            self._drain()
            return self._axis(self._query_status(self.settings.timeout_s, "a status report"))
        finally:
            self._lock.release()

    # --- waiting for the controller ---------------------------------------------

    def _run_until_idle(self, what: str, timeout: float, *, target: Optional[float]) -> None:
        """After a move or ``$H`` was sent: poll ``?`` until the controller is done with it.

        Done is Idle (at ``target`` for a move) after the line's ``ok`` or
        after it was seen moving; a move whose ``ok`` was lost to noise also
        counts once the controller has stayed idle at the target a moment.
        """
        s = self.settings
        sent = time.monotonic()
        deadline = sent + timeout
        ok_seen = busy_seen = False
        next_ask = 0.0
        unanswered_since: Optional[float] = None  # when the oldest unanswered '?' went out
        idle_since: Optional[float] = None  # idle, but not (yet) done
        while True:
            now = time.monotonic()
            if unanswered_since is not None and now - unanswered_since > s.timeout_s:
                raise self._silent(what)
            if now >= deadline:
                self._give_up(what, timeout, homing=target is None)
            if now >= next_ask:
                self._write(b"?")
                next_ask = now + s.poll_s
                unanswered_since = unanswered_since or now
            line = self._next(min(deadline, next_ask))
            if isinstance(line, Ok):
                ok_seen = True
            elif isinstance(line, Error):
                raise GrblError(self.name, line.code, f"{what} was refused: {describe_error(line.code)}")
            elif isinstance(line, Status):
                unanswered_since = None
                self._check_state(line, what)
                if line.state in ("Run", "Jog", "Home"):
                    busy_seen, idle_since = True, None
                if line.state != "Idle":
                    continue
                at = self._axis(line)
                arrived = target is None or abs(at - target) <= s.tolerance_mm
                if arrived and (ok_seen or busy_seen):
                    return
                # Right after 'ok' GRBL may still report Idle before the planned motion starts: give it a moment.
                idle_since = idle_since or now
                if now - idle_since <= IDLE_GRACE_S:
                    continue
                if arrived and target is not None:
                    return  # staying idle at the target: the 'ok' was lost (a garbled line)
                if ok_seen and target is not None:
                    raise DeviceError(
                        self.name,
                        f"{what}: the controller is idle at {at:.3f} mm, not at {target:.3f} mm; it did not carry out "
                        f"the move (check mode, a feed hold released by reset?); if {abs(at - target):.3f} mm is "
                        "within a motor step, raise tolerance_mm",
                    )
                if now - sent > s.timeout_s:
                    raise DeviceTimeout(
                        self.name,
                        f"{what}: the controller neither acknowledged the command nor started moving within "
                        f"{s.timeout_s:g} s (the line was lost on the way); check the USB cable and noise near it"
                        f"{self._garbled_hint()}",
                    )

    def _check_state(self, status: Status, what: str) -> None:
        """Refuse the states in which waiting longer cannot help."""
        if status.state == "Alarm":
            self.homed = False
            raise GrblAlarm(self.name, None, f"{what}: {describe_alarm(None)}{self._where(status)}")
        if status.state == "Check":
            raise DeviceError(self.name, f"{what}: the controller is in check mode ($C) and parses G-code without "
                              "moving; send $C to leave it")
        if status.state == "Sleep":
            raise DeviceError(self.name, f"{what}: the controller is asleep ($SLP); reset it (Ctrl-X) or power-cycle it")

    def _give_up(self, what: str, timeout: float, *, homing: bool) -> None:
        """The caller's timeout passed while the controller was still answering: stop it, then raise."""
        last = self._status
        state = "no report" if last is None else f"{last.state} at {self._axis(last):.3f} mm"
        if last is not None and last.state == "Hold":
            cause = "the controller is in feed hold (a hold button, or '!'): release it or send '~'"
        elif last is not None and last.state == "Door":
            cause = "the safety-door input is open: close the door"
        else:
            cause = ("check that nothing blocks the stage, that the motor turns, and that the feed rate "
                     "(feed_mm_min, or $110 for rapids) and the timeout suit the distance")
        stopped = self._stop(homing)
        raise DeviceTimeout(
            self.name, f"{what} did not finish within {timeout:g} s (last report: {state}); {stopped}; {cause}"
        )

    def _stop(self, homing: bool) -> str:
        """Stop a motion the caller gave up on, so the stage does not go on unattended; say how."""
        s = self.settings
        try:
            held = homing  # GRBL ignores a feed hold while homing; only the reset stops it
            if not homing:
                # A feed hold decelerates without losing steps; the reset after it then keeps the position.
                self._write(b"!")
                deadline = time.monotonic() + s.timeout_s
                while not held and time.monotonic() < deadline:
                    self._write(b"?")
                    line = self._next(min(deadline, time.monotonic() + s.poll_s))
                    held = isinstance(line, Status) and (
                        line.state == "Idle" or (line.state == "Hold" and line.substate == 0)
                    )
            self._expect_banner = True
            self._write(b"\x18")
            if self._wait_banner(s.timeout_s) is None:
                return ("the controller did not answer the stop (feed hold, soft reset), so the stage may still be "
                        "moving: use the controller's stop button")
            if homing:
                return ("homing was aborted with a soft reset, so the controller is in alarm: check the limit "
                        "switches and that the motor turns, then home again")
            if held:
                return "the stage was stopped (feed hold, then soft reset; the position is kept)"
            self.homed = False
            return "the stage was stopped with a soft reset before its feed hold completed: home it again"
        except DeviceError as exc:
            log.warning("%s: could not stop the motion: %s", self.name, exc)
            return f"stopping it failed too ({exc.reason}); the stage may still be moving: use the controller's stop button"
        finally:
            self._expect_banner = False
            self.homed = self.homed and not homing

    def _silent(self, what: str) -> DeviceTimeout:
        return DeviceTimeout(
            self.name,
            f"the controller stopped answering during {what}: no status report within {self.settings.timeout_s:g} s; "
            f"{_CHECKS} (a power dip or an unplugged cable), and whether the stage is still moving{self._garbled_hint()}",
        )

    def _command(self, text: str, what: str) -> None:
        """Send one line and wait for its ``ok`` (``error:N`` raises)."""
        self._write(text.encode() + b"\n")
        deadline = time.monotonic() + self.settings.timeout_s
        while True:
            line = self._next(deadline)
            if line is None or (time.monotonic() >= deadline and not isinstance(line, (Ok, Error))):
                raise DeviceTimeout(
                    self.name, f"no answer to {text!r} within {self.settings.timeout_s:g} s while {what}; {_CHECKS}"
                    f"{self._garbled_hint()}"
                )
            if isinstance(line, Ok):
                return
            if isinstance(line, Error):
                raise GrblError(self.name, line.code, f"{what}: {text!r} was refused: {describe_error(line.code)}")

    def _query_status(self, timeout: float, what: str) -> Status:
        """Ask ``?`` (again every STATUS_RESEND_S, as a report can be lost) until a report arrives."""
        deadline = time.monotonic() + timeout
        while True:
            now = time.monotonic()
            if now >= deadline:
                raise DeviceTimeout(
                    self.name,
                    f"no answer to a status query ('?') within {timeout:g} s while {self._doing}; {_CHECKS}, "
                    f"and that the port is the GRBL controller{self._garbled_hint()}",
                )
            self._write(b"?")
            resend = min(deadline, now + STATUS_RESEND_S)
            while (line := self._next(resend)) is not None:
                if isinstance(line, Status):
                    return line
                if time.monotonic() >= resend:
                    break

    def _wait_banner(self, timeout: float) -> Optional[Banner]:
        deadline = time.monotonic() + timeout
        while (line := self._next(deadline)) is not None:
            if isinstance(line, Banner):
                return line
            if time.monotonic() >= deadline:
                break
        return None

    def _drain(self) -> None:
        """Handle what arrived since the last command (a late report, or an alarm pushed meanwhile)."""
        for _ in range(1000):  # bounded: a chattering port must not hold the caller
            if self._next(time.monotonic()) is None:
                return

    # --- lines ------------------------------------------------------------------

    def _next(self, deadline: float) -> Optional[Line]:
        """The next line received by ``deadline`` (None if none), after acting on push messages.

        Raises
        ------
        GrblAlarm
            On ``ALARM:N``.
        DeviceError
            On a banner nobody asked for: the controller reset itself.
        """
        text = self._read_line(deadline)
        if text is None:
            return None
        line = parse_line(text)
        log.debug("%s <- %s", self.name, text)
        if isinstance(line, Status):
            self._status = line
            if line.wco is not None:
                self._wco = line.wco
        elif isinstance(line, Feedback):
            self._feedback.append(line.text)
        elif isinstance(line, Garbled):
            self._garbled = text[:80]
            log.warning("%s: skipped an unreadable line from the controller: %r", self.name, text[:80])
        elif isinstance(line, Alarm) and self._expect_banner:
            # Around a reset an alarm line is expected (ALARM:3 after a reset in motion, or one left over from
            # before); the status report that follows the banner says whether the controller is still in alarm.
            self.homed = False
            self._feedback.append(f"ALARM:{line.code}")
        elif isinstance(line, Alarm):
            self.homed = False
            where = self._fresh_where()
            raise GrblAlarm(self.name, line.code, f"{self._doing}: {describe_alarm(line.code)}{where}")
        elif isinstance(line, Banner) and not self._expect_banner:
            self.homed = False
            raise DeviceError(
                self.name,
                f"the controller reset itself during {self._doing} (it printed its banner again): a power dip, "
                "the USB cable, or its reset button; the position is lost: home the stage again",
            )
        return line

    def _read_line(self, deadline: float) -> Optional[str]:
        """One line (decoded, stripped) by ``deadline``; past it, only what had already arrived."""
        late = False
        while True:
            end = self._rx.find(b"\n")
            if end >= 0:
                raw = bytes(self._rx[:end])
                del self._rx[: end + 1]
                text = raw.decode("ascii", errors="replace").strip()
                if text:
                    return text
                continue
            if len(self._rx) > MAX_LINE_BYTES:
                raw = bytes(self._rx)
                self._rx.clear()
                return raw.decode("ascii", errors="replace").strip()
            if late:
                return None
            try:
                waiting = self._port.in_waiting
                if time.monotonic() >= deadline:
                    if not waiting:
                        return None
                    late = True  # take what is there, once: a chattering port must not hold a caller past its deadline
                # read(1) blocks at most READ_SLICE_S (the port's timeout), so deadlines hold to within that.
                self._rx += self._port.read(waiting or 1)
            except (serial.SerialException, OSError) as exc:
                raise self._port_failed("reading from", exc) from exc

    def _write(self, data: bytes) -> None:
        log.debug("%s -> %r", self.name, data)
        try:
            self._port.write(data)
        except (serial.SerialException, OSError) as exc:
            raise self._port_failed("writing to", exc) from exc

    def _port_failed(self, doing: str, exc: Exception) -> DeviceError:
        return DeviceError(
            self.name,
            f"{doing} {self.settings.port} failed during {self._doing}: {exc}; {_CHECKS} "
            "(was it unplugged?), then open the stage again",
        )

    # --- helpers ----------------------------------------------------------------

    def _require_open(self) -> None:
        if self._port is None:
            raise DeviceError(self.name, "the GRBL stage is not open; open() it first")

    def _axis(self, status: Status) -> float:
        """The configured axis' work position in a report."""
        index = AXIS_ORDER.index(self.settings.axis)
        if status.wpos is not None:
            coords = status.wpos
        else:
            assert status.mpos is not None  # parse_status guarantees one of them
            wco = self._wco or (0.0,) * len(status.mpos)
            coords = tuple(m - w for m, w in zip(status.mpos, wco))
        if index >= len(coords):
            raise DeviceError(
                self.name,
                f"the controller reports {len(coords)} axes, so there is no axis {self.settings.axis}; "
                "correct 'axis' in the stage's settings",
            )
        return coords[index]

    def _where(self, status: Status) -> str:
        text = f" (stage at {self._axis(status):.3f} mm"
        if status.pins:
            text += f"; switch inputs active: {status.pins}"
        return text + ")"

    def _fresh_where(self) -> str:
        """Where the stage is now, for an alarm's message (GRBL answers '?' even when locked by an alarm)."""
        try:
            self._write(b"?")
            deadline = time.monotonic() + min(self.settings.timeout_s, 0.5)
            while (text := self._read_line(deadline)) is not None:
                line = parse_line(text)
                if isinstance(line, Status):
                    self._status = line
                    break
                if time.monotonic() >= deadline:
                    break
        except DeviceError:
            pass  # the alarm is the news; where the stage stands is a detail
        return "" if self._status is None else self._where(self._status)

    def _garbled_hint(self) -> str:
        if self._garbled is None:
            return ""
        return f"; unreadable data was received ({self._garbled!r}): a wrong baud rate, or noise on the cable"


@publishes(GrblSettings)
def create_stage(name: str, settings: Mapping[str, Any], context: Any = None) -> GrblStage:
    """Entry point ``envmatte.stages: grbl``. No I/O; ``context`` is not needed."""
    return GrblStage(name, parse_settings(GrblSettings, name, "GRBL stage", settings))
