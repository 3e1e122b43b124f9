"""PTP (ISO 15740) cameras over USB, and an emulated PTP camera to test against.

Layers, bottom up:

* :mod:`~drivers.ptp.parser` - pure, bounds-checked containers and datasets;
* :mod:`~drivers.ptp.transport` - pyusb: find the still-image interface (class
  6/1/1), claim it, bulk and interrupt pipes, class requests;
* :mod:`~drivers.ptp.session` - transactions and the recovery ladder;
* :mod:`~drivers.ptp.camera` - :class:`PTPCamera`, the
  :class:`drivers.protocols.Camera` implementation (one owner thread, events,
  capture completion, downloads);
* :mod:`~drivers.ptp.vendors` - Canon EOS and Nikon plugins;
* :mod:`~drivers.ptp.emulator` - a camera behind pyusb's backend interface,
  the driver's twin (not imported here).

The registry's factory is :func:`create_camera` (entry point ``ptp`` in the
``envmatte.cameras`` group); the twin's is
:func:`drivers.ptp.emulator.create_camera` (entry point ``ptp-emulated``: the
same :class:`PTPCamera` over the emulated bus).
"""

from drivers.ptp.camera import PTPCamera, create_camera
from drivers.ptp.errors import (
    PTPCaptureError,
    PTPDisconnected,
    PTPError,
    PTPImageError,
    PTPInterfaceBusy,
    PTPProtocolError,
    PTPResponseError,
    PTPSettingError,
    PTPStall,
    PTPTimeout,
    PTPTransportError,
)

__all__ = [
    "PTPCamera",
    "PTPCaptureError",
    "PTPDisconnected",
    "PTPError",
    "PTPImageError",
    "PTPInterfaceBusy",
    "PTPProtocolError",
    "PTPResponseError",
    "PTPSettingError",
    "PTPStall",
    "PTPTimeout",
    "PTPTransportError",
    "create_camera",
]
