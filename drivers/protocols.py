"""What the rest of the system may ask of a device: one small protocol per kind.

A real driver and its virtual twin implement the same protocol and live side
by side (``drivers/<kind>/...`` and ``drivers/virtual/...``); nothing outside
``drivers`` checks which one it has. Every blocking call takes a timeout in
seconds and raises a :class:`envmatte.errors.DeviceError` subclass naming the
device when it expires or the device fails.

Lifecycle: construct (cheap, no I/O) -> ``open()`` -> use -> ``close()``
(idempotent). ``open`` failures are collected by the caller so that every
device's problem is reported at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Protocol, runtime_checkable

import numpy as np

#: The key of ``DriverContext.shared`` under which a display that draws real pixels publishes
#: itself: a dict, face (the monitor's role) -> :class:`ScreenSource`. Whatever photographs the
#: rig's screens reads it (the virtual rig's world does); the display drivers never know who.
SCREENS_KEY = "drivers.screens"


@dataclass(frozen=True)
class Exposure:
    """A picture taken and held by the camera, not yet downloaded.

    ``handle`` is the driver's own reference (a PTP object handle, an index).
    """

    camera: str
    handle: Any
    meta: Mapping[str, Any] = field(default_factory=dict)


@runtime_checkable
class Device(Protocol):
    """What every device has."""

    name: str

    def open(self) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class Camera(Device, Protocol):
    """Takes pictures. Triggering and downloading are separate so that the
    download of frame k can overlap the display of frame k + 1."""

    def configure(self, settings: Mapping[str, Any]) -> None:
        """Apply exposure settings (ISO, shutter, aperture...); unknown keys raise."""
        ...

    def trigger(self, *, timeout: float) -> Exposure:
        """Expose now; return when the sensor has finished (the scene may change)."""
        ...

    def download(self, exposure: Exposure, *, timeout: float) -> np.ndarray:
        """The exposed image, ``(H, W, 3) uint16`` (or ``uint8``), RGB, row 0 at the top."""
        ...

    @property
    def response(self) -> Mapping[str, Any]:
        """The photometric response, as a session manifest records it."""
        ...

    @property
    def frame(self) -> str:
        """``"camera"``: photographs as a camera takes them, to be registered to the backdrop;
        ``"texture"``: already in the backdrop's texture frame (a renderer that frames it texel for texel)."""
        ...


@runtime_checkable
class ExposureTime(Protocol):
    """A camera whose exposure can be set in seconds while it is open (optional, beside :class:`Camera`).

    Photometric calibration brackets exposures through it, whatever the
    driver calls the setting: a PTP body's shutter speed, the virtual
    sensor's gain (one virtual second is a gain of 1).
    """

    def exposure_time(self) -> float:
        """The exposure the camera holds now, in seconds."""
        ...

    def set_exposure_time(self, seconds: float) -> float:
        """Expose for ``seconds`` from the next trigger on; return the time set (the nearest allowed)."""
        ...


@runtime_checkable
class Display(Device, Protocol):
    """A monitor showing full-screen patterns."""

    @property
    def resolution(self) -> tuple[int, int]:
        """``(width, height)`` of the pattern region, in pixels."""
        ...

    def show(self, image: np.ndarray) -> None:
        """Show ``(h, w, 3) float32`` linear RGB in [0, 1], texel-exact; return once it is on screen."""
        ...

    def blank(self) -> None:
        """Show black."""
        ...


@runtime_checkable
class ScreenSource(Protocol):
    """A display that can read back what it has on screen (published under :data:`SCREENS_KEY`)."""

    name: str

    @property
    def resolution(self) -> tuple[int, int]:
        """``(width, height)`` of the pattern region in pixels (no I/O)."""
        ...

    def texels(self, resolution: int) -> np.ndarray | None:
        """What the pattern region shows now as ``(N, N, 3)`` float linear RGB in [0, 1]; None while closed."""
        ...


@runtime_checkable
class Stage(Device, Protocol):
    """A linear stage moving the backdrop between depths."""

    def home(self, *, timeout: float) -> None: ...

    def move_to(self, position_mm: float, *, timeout: float) -> None:
        """Absolute move; return once the stage is idle at the position."""
        ...

    def position(self) -> float:
        """Current position in millimetres."""
        ...


@runtime_checkable
class Button(Device, Protocol):
    """The operator's confirmation (a foot pedal, a button box)."""

    def wait_confirm(self, message: str, *, object_present: bool, timeout: float) -> bool:
        """Block until the operator confirms ``message`` (True) or ``timeout`` passes (False).

        ``object_present`` says what the operator is asked to leave in the
        rig; a virtual operator acts on it, a real button ignores it.
        """
        ...
