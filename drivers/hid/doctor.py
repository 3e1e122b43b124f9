"""The HID driver's part of ``rigctl doctor``: this machine's HID devices, and the profile's button.

:func:`probe_hid_devices` lists what hidapi sees; :func:`check_hid_button`
finds the button the profile names among them. Registered as ``CHECK`` in
the entry-point group ``envmatte.doctor``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from drivers.protocols import INFO, MISSING, OK, DoctorCheck, Finding, Probed, Verdict, cannot_check, listing, per_device

SECTION = "HID devices (button)"


@dataclass(frozen=True)
class HidSeen:
    vendor_id: int
    product_id: int
    product: str
    manufacturer: str
    serial: str
    path: str

    @property
    def usb_id(self) -> str:
        return f"{self.vendor_id:04x}:{self.product_id:04x}"

    def describe(self) -> str:
        names = " ".join(repr(s) for s in (self.manufacturer, self.product) if s)
        serial = f" serial {self.serial}" if self.serial else ""
        return f"{self.usb_id} {names}{serial} at {self.path or '?'}".replace("  ", " ")


def probe_hid_devices() -> list[HidSeen]:
    """The HID devices hidapi lists."""
    import hid

    def text(value: Any) -> str:
        return value.decode(errors="replace") if isinstance(value, bytes) else str(value or "")

    return [
        HidSeen(
            int(d.get("vendor_id") or 0),
            int(d.get("product_id") or 0),
            text(d.get("product_string")),
            text(d.get("manufacturer_string")),
            text(d.get("serial_number")),
            text(d.get("path")),
        )
        for d in hid.enumerate()
    ]


def _probe(**_: Any) -> list[HidSeen]:
    # probe_hid_devices is looked up when called, so a test may replace it.
    return probe_hid_devices()


def machine_findings(devices: Probed) -> list[Finding]:
    """Every HID device this machine has."""
    return listing(
        SECTION, devices, what="HID devices", item="hidapi", nothing="hidapi lists no HID device",
        line=lambda dev: Finding(SECTION, dev.usb_id, INFO, (
            (" ".join(repr(s) for s in (dev.manufacturer, dev.product) if s) or "(no product string)")
            + f" at {dev.path or '?'}"
        )),
    )


def check_hid_button(settings: Mapping[str, Any], devices: Probed) -> Verdict:
    """The HID device the button's settings name, among those hidapi lists."""
    from drivers.hid import HidButtonSettings

    s = HidButtonSettings.model_validate(dict(settings))
    if s.path is None and (s.vendor_id is None or s.product_id is None):
        return Verdict(MISSING, (
            "its settings lack vendor_id and product_id (or path): find them with lsusb (ID vvvv:pppp) and set them"
        ))
    if devices.error:
        return Verdict(MISSING, cannot_check("the HID devices", SECTION))
    seen: list[HidSeen] = list(devices.value or ())
    if s.path is not None:
        found = [d for d in seen if d.path == s.path]
        wanted = f"at {s.path}"
    else:
        found = [
            d for d in seen
            if d.vendor_id == s.vendor_id and d.product_id == s.product_id and (s.serial is None or d.serial == s.serial)
        ]
        wanted = f"{s.vendor_id:04x}:{s.product_id:04x}" + (f" serial {s.serial}" if s.serial else "")
    if found:
        return Verdict(OK, found[0].describe())
    listing = "; ".join(d.describe() for d in seen) or "none"
    ids = "" if s.path is not None else f" (`lsusb` should list ID {s.vendor_id:04x}:{s.product_id:04x})"
    return Verdict(MISSING, (
        f"no HID device {wanted} (HID devices seen: {listing}); check the button's USB cable{ids}, and that this "
        "user may read it (a udev rule for its hidraw node; see drivers/hid/button.py)"
    ))


CHECK = DoctorCheck(
    devices=(("button", "hid"),),
    section=SECTION,
    probe=_probe,
    machine=machine_findings,
    check=per_device(check_hid_button),
)
