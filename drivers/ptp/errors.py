"""The PTP driver's errors: all :class:`envmatte.errors.DeviceError` subclasses.

::

    DeviceError
    └── PTPError                  anything this package raises on purpose
        ├── PTPProtocolError      bytes that are not valid PTP (malformed, truncated, out of order)
        ├── PTPResponseError      the camera answered an operation with a failure code
        ├── PTPTransportError     the USB layer failed (``errno`` kept)
        │   ├── PTPStall          an endpoint halted (EPIPE)
        │   ├── PTPDisconnected   the camera left the bus (ENODEV)
        │   └── PTPInterfaceBusy  another program holds the interface (EBUSY)
        ├── PTPTimeout            also a DeviceTimeout: no answer in time
        ├── PTPSettingError       an unknown setting, or a value the camera does not offer
        ├── PTPCaptureError       a capture that produced no picture (card full, no object)
        └── PTPImageError         a downloaded object that is not a readable image

The pure parser has no device name and uses ``"ptp"``; the camera re-labels
errors with its own name at its boundary (:func:`relabel`).
"""

from __future__ import annotations

from envmatte.errors import DeviceError, DeviceTimeout

from drivers.ptp.codes import Op, Response, describe

PARSER = "ptp"


class PTPError(DeviceError):
    """Base class of the PTP driver's errors."""


class PTPProtocolError(PTPError):
    """Bytes from (or for) the camera that are not valid PTP."""

    def __init__(self, message: str, device: str = PARSER) -> None:
        super().__init__(device, message)


class PTPResponseError(PTPError):
    """The camera completed ``operation`` with response ``code`` other than OK."""

    def __init__(self, device: str, operation: int, code: int, message: str | None = None) -> None:
        text = message or f"{describe(Op, operation)} failed: the camera answered {describe(Response, code)}"
        super().__init__(device, text)
        self.operation = operation
        self.code = code


class PTPTransportError(PTPError):
    """The USB transfer failed; ``errno`` is the OS error number where known."""

    def __init__(self, device: str, message: str, errno: int | None = None) -> None:
        super().__init__(device, message)
        self.errno = errno


class PTPStall(PTPTransportError):
    """An endpoint is halted (the camera stalled the pipe)."""


class PTPDisconnected(PTPTransportError):
    """The camera is no longer on the bus."""


class PTPInterfaceBusy(PTPTransportError):
    """The still-image interface is claimed by another program."""


class PTPTimeout(DeviceTimeout, PTPError):
    """The camera did not answer within the timeout."""


class PTPSettingError(PTPError):
    """A setting the driver does not know, or a value the camera does not offer."""


class PTPCaptureError(PTPError):
    """A capture that did not produce a picture."""


class PTPImageError(PTPError):
    """A downloaded object that cannot be decoded as an image."""


def relabel(exc: DeviceError, device: str) -> DeviceError:
    """The same error (class and attributes) naming ``device`` instead."""
    if exc.device == device:
        return exc
    new = type(exc).__new__(type(exc))
    new.__dict__.update(exc.__dict__)
    new.device = device
    new.args = (f"{device}: {exc.reason}",)
    new.__cause__ = exc.__cause__
    new.__traceback__ = exc.__traceback__
    return new
