"""HID button driver: a USB button box or foot pedal read through hidapi.

Entry point: ``envmatte.buttons: hid = drivers.hid:create_button``. The driver
reads through the small :class:`HidTransport` seam; :class:`HidapiTransport`
is the real device, :class:`~drivers.hid.emulated.EmulatedHidTransport` the
scripted one CI uses (the twin: not imported here).
"""

from drivers.hid.button import HidButton, HidButtonSettings, create_button
from drivers.hid.transport import HidapiTransport, HidTransport

__all__ = [
    "HidButton",
    "HidButtonSettings",
    "HidTransport",
    "HidapiTransport",
    "create_button",
]
