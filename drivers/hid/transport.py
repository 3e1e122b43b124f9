"""The few calls the button driver makes of a HID device, and the real hidapi behind them.

:class:`HidTransport` is the seam between :class:`drivers.hid.button.HidButton`
and hardware: :class:`HidapiTransport` wraps ``hid.device`` (the ``hidapi``
package), :class:`drivers.hid.emulated.EmulatedHidTransport` replays a
script for CI. Both follow hidapi's conventions, so the driver's code is the
same for both: ``read`` returns the bytes of one input report, or nothing
when ``timeout_ms`` passes; a failed ``open`` or ``read`` (the device is
absent, unreadable or was unplugged) raises :class:`OSError`.
"""

from __future__ import annotations

import importlib
from typing import Any, Optional, Protocol, runtime_checkable


@runtime_checkable
class HidTransport(Protocol):
    """One HID device, as the button driver uses it."""

    def open(self) -> None:
        """Open the device; :class:`OSError` when it is absent or not accessible."""
        ...

    def read(self, size: int, timeout_ms: int) -> bytes:
        """One input report (at most ``size`` bytes), or ``b""`` after ``timeout_ms`` (0: do not wait).

        Raises :class:`OSError` when the device fails (unplugged).
        """
        ...

    def close(self) -> None:
        """Close the device; idempotent."""
        ...

    def enumerate(self) -> list[dict[str, Any]]:
        """The HID devices this user can see, as ``hid.enumerate()`` lists them (for error messages)."""
        ...


class HidapiTransport:
    """A real HID device through hidapi.

    Parameters
    ----------
    vendor_id, product_id : int
        USB ids (``lsusb``); ignored when ``path`` is given.
    serial : str, optional
        Picks one of several identical devices.
    path : str, optional
        hidapi's device path (from ``hid.enumerate()``: ``/dev/hidraw3`` or a
        libusb ``1-2:1.0``); opens exactly that interface.
    backend : {"hid", "hidraw"}
        The ``hidapi`` package's module: ``hid`` (libusb on Linux) or ``hidraw``
        (the kernel's hidraw nodes, which udev rules on ``SUBSYSTEM=="hidraw"`` govern).
    """

    def __init__(
        self,
        vendor_id: int = 0,
        product_id: int = 0,
        *,
        serial: Optional[str] = None,
        path: Optional[str] = None,
        backend: str = "hid",
    ) -> None:
        self.vendor_id, self.product_id, self.serial, self.path, self.backend = (
            vendor_id, product_id, serial, path, backend,
        )
        self._device: Any = None

    def _module(self) -> Any:
        return importlib.import_module(self.backend)

    def open(self) -> None:
        device = self._module().device()
        if self.path is not None:
            device.open_path(self.path.encode())
        else:
            device.open(self.vendor_id, self.product_id, self.serial)
        self._device = device

    def read(self, size: int, timeout_ms: int) -> bytes:
        if self._device is None:
            raise OSError("the HID device is not open")
        return bytes(self._device.read(size, timeout_ms))

    def close(self) -> None:
        device, self._device = self._device, None
        if device is not None:
            device.close()

    def enumerate(self) -> list[dict[str, Any]]:
        return list(self._module().enumerate())
