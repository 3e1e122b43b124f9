"""The operator's confirmation button: a USB HID button box or foot pedal, through hidapi.

Settings (the ``button.settings`` of the rig profile; unknown keys are refused):

============== ===============================================================
vendor_id      USB vendor id (``lsusb``: the part before the colon); an int
               (YAML reads ``0x05f3`` as one) or a string "05f3"/"0x05f3".
               Required unless ``path`` is given.
product_id     USB product id, likewise
serial         the device's serial number, to pick one of several alike
path           hidapi's device path (from ``hid.enumerate()``), instead of ids
backend        "hid" (hidapi over libusb, the default) or "hidraw"
report_size    8: bytes of one input report to read
byte           0: index of the report byte holding the button (count the
               report id as byte 0 when the device numbers its reports)
mask           0x01: the button's bit(s) in that byte
active_low     false: true when the bit is clear while pressed
report_id      unset: only reports starting with this id are looked at
debounce_ms    30: a press must stay down this long to count
============== ===============================================================

A confirmation is a press *during* the prompt: reports queued before it
(a tap while the monitor still showed the previous instruction) are read
and dropped, and a button held down since before the prompt must be released
and pressed again. A press counts once it has stayed down ``debounce_ms``;
contact chatter shorter than that is ignored.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any, Mapping, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from drivers.hid.transport import HidapiTransport, HidTransport
from envmatte.errors import DeviceError
from drivers.settings import parse_settings, publishes

log = logging.getLogger(__name__)

#: Reports read without waiting at the start of a prompt, at most (a device reporting
#: continuously must not hold the prompt up).
DRAIN_MAX = 64
#: Longest single read: a prompt may wait an hour, and close() from another thread
#: must not (hidapi must not close a device another thread is reading).
READ_SLICE_MS = 100


def _usb_id(value: Union[int, str, None]) -> Optional[int]:
    if value is None or isinstance(value, int):
        number = value
    else:
        text = value.strip().lower()
        number = int(text, 16)  # USB ids are always written in hex (lsusb, udev, datasheets)
    if number is not None and not 0 <= number <= 0xFFFF:
        raise ValueError(f"a USB id is 0..0xffff, got {value!r}")
    return number


class HidButtonSettings(BaseModel):
    """The button's settings, validated (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    vendor_id: Optional[int] = None
    product_id: Optional[int] = None
    serial: Optional[str] = None
    path: Optional[str] = None
    backend: str = Field("hid", pattern=r"^(hid|hidraw)$")
    report_size: int = Field(8, ge=1, le=1024)
    byte: int = Field(0, ge=0)
    mask: int = Field(0x01, ge=1, le=0xFF)
    active_low: bool = False
    report_id: Optional[int] = Field(None, ge=0, le=0xFF)
    debounce_ms: float = Field(30.0, ge=0, allow_inf_nan=False)

    @field_validator("vendor_id", "product_id", mode="before")
    @classmethod
    def _hex_ids(cls, value: Any) -> Optional[int]:
        if isinstance(value, bool) or not isinstance(value, (int, str, type(None))):
            raise ValueError(f"expected a USB id such as 0x05f3, got {value!r}")
        return _usb_id(value)

    @model_validator(mode="after")
    def _byte_in_report(self) -> "HidButtonSettings":
        if self.byte >= self.report_size:
            raise ValueError(f"byte {self.byte} lies beyond a report of report_size {self.report_size} bytes")
        return self


def _path(device: Mapping[str, Any]) -> str:
    path = device.get("path") or ""
    return path.decode(errors="replace") if isinstance(path, bytes) else str(path)


def _describe(device: Mapping[str, Any]) -> str:
    words = [f"{device.get('vendor_id', 0):04x}:{device.get('product_id', 0):04x}"]
    words += [str(device[k]) for k in ("manufacturer_string", "product_string") if device.get(k)]
    if device.get("serial_number"):
        words.append(f"serial {device['serial_number']}")
    if _path(device):
        words.append(f"at {_path(device)}")
    return " ".join(words)


class HidButton:
    """A :class:`~drivers.protocols.Button` on one bit of a HID input report.

    Parameters
    ----------
    name : str
        The device's name in messages.
    settings : HidButtonSettings
    transport : HidTransport, optional
        The device to read (tests pass an emulated one); by default a
        :class:`HidapiTransport` made from the settings at ``open``.
    """

    def __init__(self, name: str, settings: HidButtonSettings, *, transport: Optional[HidTransport] = None) -> None:
        self.name = name
        self.settings = settings
        self._transport = transport
        self._given_transport = transport is not None
        self._open = False
        self._closing = False  # close() asked while a prompt waits
        self._down = False  # the debounced state, kept between prompts
        self._lock = threading.Lock()

    @property
    def is_open(self) -> bool:
        return self._open

    def _target(self) -> str:
        s = self.settings
        if s.path is not None:
            return f"the HID device at {s.path}"
        ids = f"{s.vendor_id or 0:04x}:{s.product_id or 0:04x}"
        return f"HID device {ids}" + (f" (serial {s.serial})" if s.serial else "")

    def open(self) -> None:
        """Open the device.

        Raises
        ------
        DeviceError
            Ids missing from the settings, or the device cannot be opened; the
            message lists the HID devices that are visible and says whether
            udev permissions are the likely cause.
        """
        with self._lock:
            if self._open:
                return
            s = self.settings
            if s.path is None and (s.vendor_id is None or s.product_id is None):
                raise DeviceError(
                    self.name,
                    "the HID button's settings lack vendor_id and product_id (or path): find them with lsusb "
                    "(ID vvvv:pppp) and set them in the rig profile",
                )
            if self._transport is None or not self._given_transport:
                self._transport = HidapiTransport(
                    s.vendor_id or 0, s.product_id or 0, serial=s.serial, path=s.path, backend=s.backend
                )
            try:
                self._transport.open()
            except OSError as exc:
                raise DeviceError(self.name, self._not_opened(exc)) from exc
            self._open = True
            self._down = False
            log.info("%s: opened %s", self.name, self._target())

    def _not_opened(self, exc: OSError) -> str:
        s = self.settings
        try:
            devices = self._transport.enumerate()  # type: ignore[union-attr]
        except Exception as list_exc:  # the listing is only for the message; never hide the real failure
            devices, listing = [], f"(the devices could not be listed: {list_exc})"
        else:
            listing = "; ".join(_describe(d) for d in devices) or "none"
        if s.path is not None:
            present = any(_path(d) == s.path for d in devices)
        else:
            present = any(d.get("vendor_id") == s.vendor_id and d.get("product_id") == s.product_id
                          and (s.serial is None or d.get("serial_number") == s.serial) for d in devices)
        rule = (
            f'SUBSYSTEM=="hidraw", ATTRS{{idVendor}}=="{s.vendor_id or 0:04x}", '
            f'ATTRS{{idProduct}}=="{s.product_id or 0:04x}", MODE="0660", GROUP="plugdev"'
        )
        udev = (
            f"a udev rule such as /etc/udev/rules.d/70-envmatte-button.rules: {rule} (and the same with "
            'SUBSYSTEM=="usb" for the libusb backend), then `udevadm control --reload; udevadm trigger` and replug'
        )
        if present:
            return (
                f"{self._target()} is connected but could not be opened ({exc}): this user lacks permission on it, "
                f"or another program holds it; add {udev}. HID devices seen: {listing}"
            )
        return (
            f"{self._target()} not found ({exc}); HID devices seen: {listing}. Check the USB cable, and vendor_id/"
            f"product_id against lsusb; a device this user may not access can be missing from that list, so check "
            f"udev permissions too ({udev})"
        )

    def close(self) -> None:
        """Close the device; idempotent. A prompt waiting in another thread ends with a DeviceError."""
        self._closing = True  # the waiting prompt sees it within READ_SLICE_MS and lets go of the lock
        with self._lock:
            self._closing = False
            if self._open:
                self._open = False
                try:
                    self._transport.close()  # type: ignore[union-attr]
                except OSError as exc:
                    log.warning("%s: closing: %s", self.name, exc)

    # --- the Button protocol ----------------------------------------------------

    def wait_confirm(self, message: str, *, object_present: bool, timeout: float) -> bool:
        """Block until the operator presses the button (True) or ``timeout`` seconds pass (False).

        ``message`` is logged (the box has no display); ``object_present`` is
        ignored: the operator, not the button, handles the object.

        Raises
        ------
        DeviceError
            The device is not open, failed (unplugged), or sends reports that
            do not fit the configured layout.
        """
        with self._lock:
            if not self._open:
                raise DeviceError(self.name, "the HID button is not open; open() it first")
            log.info("%s: waiting up to %g s for the operator: %s", self.name, timeout, message)
            deadline = time.monotonic() + timeout
            debounce = self.settings.debounce_ms / 1000.0
            self._drain()
            down_since: Optional[float] = None  # a press seen, not yet debounced
            while True:
                now = time.monotonic()
                if down_since is not None and now - down_since >= debounce:
                    self._down = True
                    log.info("%s: confirmed", self.name)
                    return True
                if now >= deadline:
                    return False
                if self._closing:
                    raise DeviceError(self.name, f"the button was closed while waiting for the operator ({message!r})")
                until = deadline if down_since is None else min(deadline, down_since + debounce)
                wait_ms = min(READ_SLICE_MS, max(1, math.ceil((until - now) * 1000)))  # >= 1 ms: 0 would not wait
                pressed = self._read(wait_ms)
                if pressed is None:
                    continue
                if not pressed:
                    self._down = False  # released, or a bounce that did not last
                    down_since = None
                elif not self._down and down_since is None:
                    down_since = time.monotonic()

    def _drain(self) -> None:
        """Read what was queued before the prompt, keeping only the button's state from it."""
        for _ in range(DRAIN_MAX):
            pressed = self._read(0)
            if pressed is None:
                return
            self._down = pressed

    def _read(self, timeout_ms: int) -> Optional[bool]:
        """The button's state in the next report, or None (no report in time, or another report id)."""
        s = self.settings
        try:
            report = self._transport.read(s.report_size, timeout_ms)  # type: ignore[union-attr]
        except OSError as exc:
            self._open = False
            try:
                self._transport.close()  # type: ignore[union-attr]
            except OSError:
                pass
            raise DeviceError(
                self.name,
                f"reading {self._target()} failed ({exc}): it was probably unplugged; check its USB cable, "
                "then open the rig again",
            ) from exc
        if not report:
            return None
        if s.report_id is not None and report[0] != s.report_id:
            return None
        if len(report) <= s.byte:
            raise DeviceError(
                self.name,
                f"a {len(report)}-byte report ({bytes(report).hex(' ')}) has no byte {s.byte}: check report_size, "
                "byte and report_id against the reports the device sends (e.g. with hidapitester or usbhid-dump)",
            )
        return bool(report[s.byte] & s.mask) != s.active_low


@publishes(HidButtonSettings)
def create_button(name: str, settings: Mapping[str, Any], context: Any = None) -> HidButton:
    """Entry point ``envmatte.buttons: hid``. No I/O; ``context`` is not needed."""
    return HidButton(name, parse_settings(HidButtonSettings, name, "HID button", settings))
