"""PTP over USB (still-image class 6/1/1) with pyusb: find, claim, bulk and interrupt pipes.

The transport moves bytes and translates USB failures into this package's
errors; it knows containers only as far as the USB framing needs (a data
phase that is a multiple of the endpoint's packet size ends with a
zero-length packet). Transactions are :mod:`drivers.ptp.session`'s job.
"""

from __future__ import annotations

import array
import errno as errno_mod
import logging
import time
from typing import Any, Callable, Iterable

import usb.core
import usb.util

from drivers.ptp.codes import STILL_IMAGE_CLASS, ClassRequest, Event
from drivers.ptp.errors import (
    PTPDisconnected,
    PTPInterfaceBusy,
    PTPProtocolError,
    PTPStall,
    PTPTimeout,
    PTPTransportError,
)
from drivers.ptp.parser import DeviceStatus, parse_device_status

log = logging.getLogger("drivers.ptp")

# libusb error codes, as pyusb's USBError.backend_error_code carries them
_LIBUSB_NO_DEVICE = -4
_LIBUSB_BUSY = -6
_LIBUSB_TIMEOUT = -7
_LIBUSB_OVERFLOW = -8
_LIBUSB_PIPE = -9

#: What holds a camera's interface on a Linux desktop, and how to let go of it.
BUSY_HINT = (
    "the camera's still-image interface is claimed by another program, most likely the desktop's camera "
    "volume monitor (gvfs-gphoto2-volume-monitor, which mounts cameras in the file manager), or gphoto2, "
    "Shotwell, digiKam or darktable. Release it: eject/unmount the camera in the file manager, close those "
    "programs, and on a rig machine stop the monitor for good with "
    "`systemctl --user stop gvfs-gphoto2-volume-monitor.service && systemctl --user mask "
    "gvfs-gphoto2-volume-monitor.service` (or `chmod -x /usr/lib/gvfs/gvfs-gphoto2-volume-monitor`); then retry"
)

NOT_FOUND_HINT = (
    "check that the camera is switched on, connected with a data (not charge-only) USB cable, set to "
    "PTP / 'PC connection' rather than mass storage, and visible in `lsusb`; on Linux the rig user needs "
    "access to the device node (the udev rule systemd/60-envmatte-ptp.rules grants the 'rig' group; docs/install.md)"
)


def _is_still_image(dev: usb.core.Device) -> bool:
    try:
        for cfg in dev:
            for intf in cfg:
                if (intf.bInterfaceClass, intf.bInterfaceSubClass, intf.bInterfaceProtocol) == STILL_IMAGE_CLASS:
                    return True
    except (usb.core.USBError, ValueError, NotImplementedError):
        return False
    return False


def default_backend() -> Any:
    """libusb-1.0 from the ``libusb-package`` wheel if installed, else pyusb's own search (system libusb)."""
    try:
        import libusb_package
    except ImportError:
        return None
    return libusb_package.get_libusb1_backend()


class USBTransport:
    """One PTP camera's USB interface.

    Parameters
    ----------
    name : str
        The device's name, for errors.
    vendor_id, product_id : int, optional
        Match only this USB vendor / product.
    serial : str, optional
        Match only this USB serial number string.
    backend : usb.backend.IBackend, optional
        A pyusb backend; default libusb (see :func:`default_backend`).
    chunk : int
        Largest single bulk read, rounded to the packet size.
    """

    def __init__(
        self,
        name: str,
        *,
        vendor_id: int | None = None,
        product_id: int | None = None,
        serial: str | None = None,
        backend: Any = None,
        chunk: int = 1 << 20,
    ) -> None:
        self.name = name
        self.vendor_id = vendor_id
        self.product_id = product_id
        self.serial = serial
        self.backend = backend
        self.chunk = chunk
        self.dev: usb.core.Device | None = None
        self.interface = 0
        self.ep_in = self.ep_out = self.ep_int = 0
        self.mps_in = self.mps_out = 512
        self.mps_int = 64
        self.description = ""

    # ------------------------------------------------------------------ open / close

    def _backend(self) -> Any:
        if self.backend is None:
            self.backend = default_backend()
        return self.backend

    def find(self) -> list[usb.core.Device]:
        """Every still-image device matching the filters."""
        match: dict[str, int] = {}
        if self.vendor_id is not None:
            match["idVendor"] = self.vendor_id
        if self.product_id is not None:
            match["idProduct"] = self.product_id
        try:
            found = list(usb.core.find(find_all=True, backend=self._backend(), custom_match=_is_still_image, **match))
        except usb.core.NoBackendError:
            raise PTPTransportError(
                self.name,
                "no libusb library was found for pyusb; install the 'libusb-package' wheel "
                "(pip install libusb-package) or the system's libusb-1.0",
            ) from None
        except usb.core.USBError as exc:
            raise self._translate(exc, "enumerating USB devices") from exc
        if self.serial is None:
            return found
        out = []
        for dev in found:
            try:
                if dev.serial_number == self.serial:
                    out.append(dev)
            except (usb.core.USBError, ValueError):
                continue  # unreadable serial (permissions): not provably ours
        return out

    def open(self) -> None:
        found = self.find()
        if not found:
            wanted = ", ".join(
                f"{k}={v}"
                for k, v in (
                    ("vendor", None if self.vendor_id is None else f"0x{self.vendor_id:04x}"),
                    ("product", None if self.product_id is None else f"0x{self.product_id:04x}"),
                    ("serial", self.serial),
                )
                if v is not None
            )
            raise PTPTransportError(
                self.name, f"no PTP camera found on USB{' matching ' + wanted if wanted else ''}; {NOT_FOUND_HINT}"
            )
        if len(found) > 1:
            log.warning(
                "%s: %d PTP cameras match; using the first (bus %s address %s); set 'serial' to choose",
                self.name,
                len(found),
                found[0].bus,
                found[0].address,
            )
        self.claim(found[0])

    def claim(self, dev: usb.core.Device) -> None:
        try:
            try:
                cfg = dev.get_active_configuration()
            except usb.core.USBError:
                dev.set_configuration()
                cfg = dev.get_active_configuration()
            intf = usb.util.find_descriptor(
                cfg,
                custom_match=lambda i: (i.bInterfaceClass, i.bInterfaceSubClass, i.bInterfaceProtocol)
                == STILL_IMAGE_CLASS,
            )
            if intf is None:
                raise PTPTransportError(self.name, "the device's active configuration has no still-image interface")
            number = intf.bInterfaceNumber
            try:
                if dev.is_kernel_driver_active(number):
                    dev.detach_kernel_driver(number)
            except (NotImplementedError, usb.core.USBError):
                pass
            usb.util.claim_interface(dev, number)
        except usb.core.USBError as exc:
            usb.util.dispose_resources(dev)
            raise self._translate(exc, "claiming the still-image interface") from exc
        eps = {}
        for ep in intf:
            kind = usb.util.endpoint_type(ep.bmAttributes)
            direction = usb.util.endpoint_direction(ep.bEndpointAddress)
            if kind == usb.util.ENDPOINT_TYPE_BULK and direction == usb.util.ENDPOINT_IN:
                eps.setdefault("in", ep)
            elif kind == usb.util.ENDPOINT_TYPE_BULK and direction == usb.util.ENDPOINT_OUT:
                eps.setdefault("out", ep)
            elif kind == usb.util.ENDPOINT_TYPE_INTR and direction == usb.util.ENDPOINT_IN:
                eps.setdefault("int", ep)
        missing = [k for k in ("in", "out", "int") if k not in eps]
        if missing:
            usb.util.dispose_resources(dev)
            raise PTPTransportError(
                self.name, f"the still-image interface lacks its {', '.join(missing)} endpoint(s); is this a PTP camera?"
            )
        self.dev = dev
        self.interface = number
        self.ep_in, self.mps_in = eps["in"].bEndpointAddress, max(1, eps["in"].wMaxPacketSize)
        self.ep_out, self.mps_out = eps["out"].bEndpointAddress, max(1, eps["out"].wMaxPacketSize)
        self.ep_int, self.mps_int = eps["int"].bEndpointAddress, max(1, eps["int"].wMaxPacketSize)
        self.chunk = max(self.mps_in, self.chunk // self.mps_in * self.mps_in)
        self.description = f"USB {dev.idVendor:04x}:{dev.idProduct:04x} bus {dev.bus} address {dev.address}"
        log.debug("%s: claimed interface %d of %s", self.name, number, self.description)

    def close(self) -> None:
        dev, self.dev = self.dev, None
        if dev is None:
            return
        try:
            usb.util.release_interface(dev, self.interface)
        except (usb.core.USBError, ValueError):
            pass
        try:
            usb.util.dispose_resources(dev)
        except usb.core.USBError:
            pass

    @property
    def is_open(self) -> bool:
        return self.dev is not None

    # ------------------------------------------------------------------ errors

    def _translate(self, exc: Exception, what: str, timeout_s: float | None = None) -> Exception:
        code = getattr(exc, "backend_error_code", None)
        err = getattr(exc, "errno", None)
        if isinstance(exc, usb.core.USBTimeoutError) or code == _LIBUSB_TIMEOUT or err == errno_mod.ETIMEDOUT:
            within = f" within {timeout_s:g} s" if timeout_s is not None else ""
            return PTPTimeout(self.name, f"no answer{within} while {what}")
        if code == _LIBUSB_PIPE or err == errno_mod.EPIPE:
            return PTPStall(self.name, f"the camera stalled the pipe while {what}", errno_mod.EPIPE)
        if code == _LIBUSB_NO_DEVICE or err == errno_mod.ENODEV:
            return PTPDisconnected(
                self.name,
                f"the camera left the USB bus while {what}; check the cable and connectors, the camera's "
                "battery and its auto power-off setting",
                errno_mod.ENODEV,
            )
        if code == _LIBUSB_BUSY or err == errno_mod.EBUSY:
            return PTPInterfaceBusy(self.name, f"{what} failed: {BUSY_HINT}", errno_mod.EBUSY)
        if code == _LIBUSB_OVERFLOW or err == errno_mod.EOVERFLOW:
            return PTPProtocolError(f"the camera sent more than was asked for while {what} (USB overflow)", self.name)
        if err == errno_mod.EACCES:
            return PTPTransportError(
                self.name,
                f"permission denied while {what}; give the rig user access to the camera's USB device "
                "(install systemd/60-envmatte-ptp.rules, join the rig group: docs/install.md) and replug it",
                err,
            )
        return PTPTransportError(self.name, f"USB error while {what}: {exc}", err)

    def _need(self) -> usb.core.Device:
        if self.dev is None:
            raise PTPTransportError(self.name, "the camera is not open")
        return self.dev

    @staticmethod
    def _ms(timeout_s: float) -> int:
        return max(1, int(round(timeout_s * 1000)))  # 0 would mean "forever" to libusb

    # ------------------------------------------------------------------ bulk and interrupt I/O

    def write(self, data: bytes | bytearray | memoryview | array.array, timeout_s: float, what: str) -> None:
        """One bulk-out transfer; a zero-length one if ``data`` is empty."""
        dev = self._need()
        try:
            n = dev.write(self.ep_out, data, self._ms(timeout_s))
        except usb.core.USBError as exc:
            raise self._translate(exc, what, timeout_s) from exc
        if n != len(data):
            raise PTPTransportError(self.name, f"short write while {what}: {n} of {len(data)} bytes")

    def write_phase(self, chunks: Iterable[bytes], total: int, timeout_s: float, what: str) -> None:
        """A whole bulk-out phase of ``total`` bytes, ending with a zero-length packet when needed."""
        sent = 0
        for chunk in chunks:
            if chunk:
                self.write(chunk, timeout_s, what)
                sent += len(chunk)
        if sent != total:
            raise PTPProtocolError(f"data phase of {total} bytes supplied {sent} while {what}", self.name)
        if total % self.mps_out == 0:
            self.write(b"", timeout_s, what)

    def read(self, buf: array.array, size: int, timeout_s: float, what: str) -> int:
        """One bulk-in transfer of at most ``size`` bytes into ``buf``; returns the count."""
        dev = self._need()
        view = buf if size == len(buf) else array.array("B", bytes(size))
        try:
            n = dev.read(self.ep_in, view, self._ms(timeout_s))
        except usb.core.USBError as exc:
            raise self._translate(exc, what, timeout_s) from exc
        if view is not buf:
            memoryview(buf)[:n] = memoryview(view)[:n]
        return n

    def read_event(self, timeout_s: float) -> bytes | None:
        """One interrupt-endpoint packet, or None if none came within ``timeout_s``."""
        dev = self._need()
        try:
            data = dev.read(self.ep_int, max(64, self.mps_int), self._ms(timeout_s))
        except usb.core.USBTimeoutError:
            return None
        except usb.core.USBError as exc:
            err = self._translate(exc, "reading the event endpoint", timeout_s)
            if isinstance(err, PTPTimeout):
                return None
            raise err from exc
        return bytes(data)

    def clear_halt(self, endpoint: int) -> None:
        dev = self._need()
        try:
            dev.clear_halt(endpoint)
        except usb.core.USBError as exc:
            raise self._translate(exc, f"clearing the halt on endpoint 0x{endpoint:02x}") from exc

    # ------------------------------------------------------------------ still-image class requests

    def _class_out(self, request: int, data: bytes, what: str, timeout_s: float) -> None:
        dev = self._need()
        bm = usb.util.build_request_type(usb.util.CTRL_OUT, usb.util.CTRL_TYPE_CLASS, usb.util.CTRL_RECIPIENT_INTERFACE)
        try:
            dev.ctrl_transfer(bm, request, 0, self.interface, data or None, self._ms(timeout_s))
        except usb.core.USBError as exc:
            raise self._translate(exc, what, timeout_s) from exc

    def cancel(self, transaction_id: int, timeout_s: float = 1.0) -> None:
        """Class request Cancel (0x64) for a transaction."""
        import struct

        self._class_out(
            ClassRequest.CANCEL, struct.pack("<HI", Event.CancelTransaction, transaction_id), "sending Cancel", timeout_s
        )

    def device_reset(self, timeout_s: float = 2.0) -> None:
        """Class request Device Reset (0x66)."""
        self._class_out(ClassRequest.DEVICE_RESET, b"", "sending the class Device Reset request", timeout_s)

    def device_status(self, timeout_s: float = 1.0) -> DeviceStatus:
        """Class request Get Device Status (0x67)."""
        dev = self._need()
        bm = usb.util.build_request_type(usb.util.CTRL_IN, usb.util.CTRL_TYPE_CLASS, usb.util.CTRL_RECIPIENT_INTERFACE)
        try:
            data = dev.ctrl_transfer(bm, ClassRequest.GET_DEVICE_STATUS, 0, self.interface, 64, self._ms(timeout_s))
        except usb.core.USBError as exc:
            raise self._translate(exc, "asking the camera's status (Get Device Status)", timeout_s) from exc
        status = parse_device_status(bytes(data))
        return status

    # ------------------------------------------------------------------ USB reset and reopen

    def usb_reset(self) -> None:
        """Reset the USB port and forget the handle (the device re-enumerates)."""
        dev = self._need()
        try:
            dev.reset()
        except usb.core.USBError as exc:
            err = self._translate(exc, "resetting the USB port")
            if not isinstance(err, PTPDisconnected):
                raise err from exc
        finally:
            self.dev = None
            try:
                usb.util.dispose_resources(dev)
            except usb.core.USBError:
                pass

    def reopen(self, timeout_s: float, sleep: Callable[[float], None] = time.sleep) -> None:
        """Find and claim the camera again, waiting up to ``timeout_s`` for it to re-enumerate."""
        self.close()
        deadline = time.monotonic() + timeout_s
        while True:
            found = self.find()
            if found:
                self.claim(found[0])
                return
            if time.monotonic() >= deadline:
                raise PTPDisconnected(
                    self.name,
                    f"the camera did not come back on the USB bus within {timeout_s:g} s; {NOT_FOUND_HINT}",
                    errno_mod.ENODEV,
                )
            sleep(0.1)
