"""pyserial URL handler ``grblsim://``: a serial port with an emulated GRBL controller behind it.

pyserial's :func:`serial.serial_for_url` imports ``protocol_<scheme>`` from
each package in ``serial.protocol_handler_packages``; importing
:mod:`drivers.grbl` adds this package, so ::

    serial.serial_for_url("grblsim://?speed=200&limit=30", timeout=0.05)

gives a port that answers like a GRBL 1.1 board (see
:class:`drivers.grbl.emulator.GrblMachine`), and a stage profile can name
the same URL as its ``port``. The query options (all optional):

========== ===================================================================
speed      mm/s of rapids, the top feed rate and homing (100)
travel     machine travel per axis, soft limits at 0 and ``travel`` mm (500)
pos        machine position of every axis at power-on, mm (0)
wco        work coordinate offset, work = machine - wco, mm (0)
limit      a hard limit switch at this machine position: ALARM:1 mid-move
alarm      ``start``: power on in alarm (homing lock, needs $H or $X)
homing     ``ok``; ``fail`` (ALARM:9, the switch is never found); ``off`` (error:5)
banner     ``open`` (printed on open); ``reset`` (only after Ctrl-X); ``none``
mute       after answering this many command lines it says nothing more
           (``mute=0``: silent after the banner, even to ``?``)
garble     status reports sent damaged, counted from 1: ``garble=2,3``
garble_ok  answers to command lines (``ok``, ``error:N``) sent damaged, from 1
========== ===================================================================

The port honours pyserial's ``timeout`` (reads wait for the controller's
next event or a write, never spin) and keeps the emulator in
:attr:`Serial.machine` for tests.
"""

from __future__ import annotations

import threading
import time
from typing import Optional
from urllib.parse import urlsplit

from serial.serialutil import PortNotOpenError, SerialBase, SerialException, to_bytes

from drivers.grbl.emulator import GrblMachine, SimOptions

SCHEME = "grblsim"
#: Shortest wait between looks at the machine; guards against a zero wait spinning.
_MIN_WAIT_S = 0.0005


class Serial(SerialBase):
    """A serial port whose other end is a :class:`~drivers.grbl.emulator.GrblMachine`."""

    def __init__(self, *args, **kwargs) -> None:
        self.machine: Optional[GrblMachine] = None
        self._cond = threading.Condition()
        super().__init__(*args, **kwargs)

    # --- SerialBase hooks ---------------------------------------------------------

    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        options = self.from_url(self.port)
        self._reconfigure_port()
        with self._cond:
            self.machine = GrblMachine(options)
            self.machine.power_on(time.monotonic())
        self.is_open = True

    def from_url(self, url: str) -> SimOptions:
        """The emulator's options from ``grblsim://?option=value&...``."""
        parts = urlsplit(url)
        if parts.scheme.lower() != SCHEME:
            raise SerialException(f"expected a URL of the form {SCHEME}://?option=value&..., got {url!r}")
        try:
            return SimOptions.from_query(parts.query)
        except ValueError as exc:
            raise SerialException(f"bad {SCHEME}:// URL {url!r}: {exc}") from None

    def close(self) -> None:
        self.is_open = False
        with self._cond:
            self._cond.notify_all()  # a read waiting in another thread returns what it has

    def _reconfigure_port(self) -> None:
        if not isinstance(self._baudrate, int) or self._baudrate <= 0:
            raise ValueError(f"invalid baudrate: {self._baudrate!r}")

    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        pass

    def _update_break_state(self) -> None:
        pass

    # --- I/O --------------------------------------------------------------------------

    def _machine(self) -> GrblMachine:
        if not self.is_open or self.machine is None:
            raise PortNotOpenError()
        return self.machine

    @property
    def in_waiting(self) -> int:
        with self._cond:
            return self._machine().waiting(time.monotonic())

    def read(self, size: int = 1) -> bytes:
        """Up to ``size`` bytes; waits at most ``timeout`` seconds (forever if None) for all of them."""
        machine = self._machine()
        start = time.monotonic()
        deadline = None if self._timeout is None else start + self._timeout
        data = bytearray()
        with self._cond:
            while len(data) < size and self.is_open:
                now = time.monotonic()
                data += machine.take(size - len(data), now)
                if len(data) >= size or (deadline is not None and now >= deadline):
                    break
                # Sleep until the controller acts on its own, a write arrives, or the timeout.
                wake = machine.next_event(now)
                limits = [t - now for t in (wake, deadline) if t is not None]
                self._cond.wait(max(_MIN_WAIT_S, min(limits)) if limits else None)
        return bytes(data)

    def write(self, data) -> int:
        payload = to_bytes(data)
        with self._cond:
            self._machine().feed(payload, time.monotonic())
            self._cond.notify_all()
        return len(payload)

    def reset_input_buffer(self) -> None:
        with self._cond:
            self._machine().discard_output()

    def reset_output_buffer(self) -> None:
        self._machine()  # nothing is ever waiting to go out

    @property
    def out_waiting(self) -> int:
        self._machine()
        return 0

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True
