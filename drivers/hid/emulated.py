"""An emulated HID button box for CI: scripted reports behind the :class:`HidTransport` calls.

A script is a list of ``(t, event)`` pairs, ``t`` in seconds after
:meth:`EmulatedHidTransport.open`; an event is ``True`` (button down: a
report with the button's bit set), ``False`` (button up), raw ``bytes``
(a report as given), or ``"unplug"`` (every later ``read`` fails as
hidapi's does). The helpers build the usual ones::

    EmulatedHidTransport(press(0.05) + bounce(0.5) + unplug(1.0))

``read`` waits in real time (sleeping, never spinning) for the next scripted
report or its timeout, exactly as ``hid.device.read(size, timeout_ms)``
does, and raises the same :class:`OSError` messages ("open failed",
"read error"), so the driver's error handling is what the tests exercise.
"""

from __future__ import annotations

import threading
import time
from typing import Any, Iterable, Optional, Union

Event = Union[bool, bytes, str]

#: What ``enumerate`` lists besides the emulated device (and instead of it when absent).
OTHER_DEVICES = (
    {"vendor_id": 0x046D, "product_id": 0xC52B, "manufacturer_string": "Logitech", "product_string": "USB Receiver",
     "serial_number": "", "path": b"/dev/hidraw0", "interface_number": 2},
)


def press(at: float, hold: float = 0.2) -> list[tuple[float, Event]]:
    """A clean press at ``at``, released ``hold`` seconds later."""
    return [(at, True), (at + hold, False)]


def bounce(at: float, *, chatter: int = 3, gap: float = 0.002, hold: float = 0.2) -> list[tuple[float, Event]]:
    """A press whose contacts chatter: ``chatter`` short down/up blips ``gap`` apart, then a held press."""
    events: list[tuple[float, Event]] = []
    t = at
    for _ in range(chatter):
        events += [(t, True), (t + gap, False)]
        t += 2 * gap
    return events + press(t, hold)


def unplug(at: float) -> list[tuple[float, Event]]:
    """The cable pulled at ``at``."""
    return [(at, "unplug")]


class EmulatedHidTransport:
    """A button box that plays ``events`` (see the module docstring).

    Parameters
    ----------
    events : iterable of (t, event)
        The script; sorted by time here.
    report_size, byte, mask, report_id, active_low
        The report layout, as the driver's settings give it: ``True``/``False``
        events set or clear ``mask`` in ``byte`` of a ``report_size``-byte
        report (led by ``report_id`` when set, as hidapi returns numbered reports).
    present : bool
        False: ``open`` fails as for a device that is not plugged in.
    vendor_id, product_id : int
        What ``enumerate`` lists it as (when present).
    visible : bool
        Whether ``enumerate`` lists it; ``present=False, visible=True`` is a
        device the user may not open (udev permissions).

    Attributes
    ----------
    opened, closed : int
        Counts of the calls, for tests.
    """

    def __init__(
        self,
        events: Iterable[tuple[float, Event]] = (),
        *,
        report_size: int = 8,
        byte: int = 0,
        mask: int = 0x01,
        report_id: Optional[int] = None,
        active_low: bool = False,
        present: bool = True,
        visible: Optional[bool] = None,
        vendor_id: int = 0x05F3,
        product_id: int = 0x00FF,
    ) -> None:
        self.events = sorted(events, key=lambda e: e[0])
        self.report_size, self.byte, self.mask = report_size, byte, mask
        self.report_id, self.active_low = report_id, active_low
        self.present = present
        self.visible = present if visible is None else visible
        self.vendor_id, self.product_id = vendor_id, product_id
        self.opened = self.closed = 0
        self._t0: Optional[float] = None
        self._next = 0
        self._unplugged = False
        self._cond = threading.Condition()

    def report(self, down: bool) -> bytes:
        """The report the box sends with the button down or up."""
        data = bytearray(self.report_size)
        if down != self.active_low:
            data[self.byte] |= self.mask
        if self.report_id is not None:
            data[0] = self.report_id
        return bytes(data)

    def open(self) -> None:
        if not self.present:
            raise OSError("open failed")
        with self._cond:
            self.opened += 1
            self._t0 = time.monotonic()
            self._next = 0
            self._unplugged = False

    def close(self) -> None:
        with self._cond:
            if self._t0 is not None:
                self.closed += 1
            self._t0 = None
            self._cond.notify_all()

    def read(self, size: int, timeout_ms: int) -> bytes:
        with self._cond:
            if self._t0 is None:
                raise ValueError("not open")  # as hid.device.read before open
            deadline = None if timeout_ms < 0 else time.monotonic() + timeout_ms / 1000.0
            while True:
                now = time.monotonic() - self._t0
                if self._unplugged:
                    raise OSError("read error")
                if self._next < len(self.events) and self.events[self._next][0] <= now:
                    _, event = self.events[self._next]
                    self._next += 1
                    if event == "unplug":
                        self._unplugged = True
                        continue
                    data = event if isinstance(event, bytes) else self.report(bool(event))
                    return data[:size]
                wait = None if deadline is None else deadline - time.monotonic()
                if self._next < len(self.events):
                    due = self.events[self._next][0] - now
                    wait = due if wait is None else min(wait, due)
                if wait is not None and wait <= 0:
                    return b""
                self._cond.wait(wait)
                if self._t0 is None:
                    raise OSError("read error")  # closed from another thread

    def enumerate(self) -> list[dict[str, Any]]:
        devices = [dict(d) for d in OTHER_DEVICES]
        if self.visible:
            devices.append({
                "vendor_id": self.vendor_id, "product_id": self.product_id, "manufacturer_string": "Emulated",
                "product_string": "Foot pedal", "serial_number": "EMU-1", "path": b"/dev/hidraw9", "interface_number": 0,
            })
        return devices
