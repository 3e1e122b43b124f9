"""What the rest of the system may ask of a device: one small protocol per kind.

A real driver and its virtual twin implement the same protocol and live side
by side (``drivers/<kind>/...`` and ``drivers/virtual/...``); nothing outside
``drivers`` checks which one it has. Every blocking call takes a timeout in
seconds and raises a :class:`envmatte.errors.DeviceError` subclass naming the
device when it expires or the device fails.

Lifecycle: construct (cheap, no I/O) -> ``open()`` -> use -> ``close()``
(idempotent). ``open`` failures are collected by the caller so that every
device's problem is reported at once.

A driver package may also bring its part of ``rigctl doctor``: a
:class:`DoctorCheck` registered in the entry-point group ``envmatte.doctor``
(found by :func:`drivers.registry.doctor_checks`), which lists the hardware of
its kind this machine has and checks a profile's devices of that driver, as
:class:`Finding` lines and :class:`Verdict` pairs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, NamedTuple, Protocol, Sequence, runtime_checkable

import numpy as np

from envmatte.errors import EnvMatteError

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

    def show(self, image: np.ndarray, *, code: int | None = None) -> None:
        """Show ``(h, w, 3) float32`` linear RGB in [0, 1], texel-exact; return once it is on screen.

        ``code`` (1 to 255), where given, is the frame code to draw in the
        same frame in the margin below the pattern region
        (:mod:`envmatte.frame_code` lays it out); the engine passes it only to
        the backdrop and only when the patterns carry it, so a display that
        has no margin need not take it.
        """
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

    def margin_code(self, resolution: int) -> int | None:
        """The frame code the margin shows now, read back from the screen; None where there is none (optional)."""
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


# ---------------------------------------------------------------------- diagnosis (rigctl doctor)

OK, MISSING, WARNING, INFO = "ok", "missing", "warning", "info"
STATUSES = (OK, MISSING, WARNING, INFO)
#: The section of the lines on what this user may open.
PERMISSIONS = "permissions"


@dataclass(frozen=True)
class Finding:
    """One line of the doctor's report.

    Attributes
    ----------
    section : str
        What the line is about: a driver's :attr:`DoctorCheck.section`,
        :data:`PERMISSIONS`, or ``"profile NAME"``.
    item : str
        The thing checked: a device, a group, a file.
    status : {"ok", "missing", "warning", "info"}
        ``missing`` only for a device the profile needs; what the machine
        sees besides is ``info``; problems that may matter are ``warning``.
    detail : str
        What was found, and where something is wrong, what to do.
    """

    section: str
    item: str
    status: str
    detail: str = ""

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {', '.join(STATUSES)}, got {self.status!r}")


class Verdict(NamedTuple):
    """A driver's word on one device of a profile: a status of :data:`STATUSES` and what was found."""

    status: str
    detail: str


@dataclass(frozen=True)
class Probed:
    """A probe's result (``value``) or why it has none (``error``, one line)."""

    value: Any = None
    error: str = ""


@dataclass
class DoctorCheck:
    """A driver's part of ``rigctl doctor``, registered in the entry-point group ``envmatte.doctor``::

        [project.entry-points."envmatte.doctor"]
        ptp = "mylab_drivers.ptp.doctor:CHECK"

    The doctor runs ``probe`` once on a thread bounded by ``timeout_s`` (an
    exception or a hang becomes ``Probed.error``), hands the result to
    ``machine`` for the lines on this machine, and to ``check`` with the
    profile's devices of this driver whose driver accepted their settings.

    Attributes
    ----------
    devices : tuple of (kind, driver)
        The profile's devices it checks, e.g. ``(("camera", "ptp"),)``.
    section : str
        The heading of its lines on this machine; ``""`` if it probes nothing.
    probe : callable(**options) -> object, optional
        Lists this machine's hardware of its kind as plain data. It holds no
        device open longer than reading its identity, and configures or moves
        nothing. ``options`` are those given to the doctor (the ``ptp``
        driver's takes ``usb_backend``); a probe ignores those it does not know.
    timeout_s : float
        The probe's deadline as a whole.
    machine : callable(Probed) -> list of Finding
        The lines on this machine, from the probe's result or its error.
    check : callable(devices, Probed) -> list of list of Verdict
        One list of verdicts per device (:class:`drivers.registry.DeviceSpec`,
        in profile order), checked together so that, say, two monitors cannot
        both match one screen unnoticed.
    permissions : tuple of (item, callable() -> Finding)
        Checks of what this user may open for this driver (a udev rule),
        reported among the permissions; each bounded like a probe.
    """

    devices: tuple[tuple[str, str], ...]
    check: Callable[[Sequence[Any], Probed], list[list[Verdict]]]
    section: str = ""
    probe: Callable[..., Any] | None = None
    timeout_s: float = 5.0
    machine: Callable[[Probed], list[Finding]] = lambda probed: []
    permissions: tuple[tuple[str, Callable[[], Finding]], ...] = ()


def listing(
    section: str, probed: Probed, *, what: str, item: str, nothing: str, line: Callable[[Any], Finding]
) -> list[Finding]:
    """The lines of a probe that lists things: ``line(thing)`` for each.

    A warning on ``item`` when ``what`` could not be listed, and the info line
    ``nothing`` when the list is empty.
    """
    if probed.error:
        return [Finding(section, item, WARNING, f"{what} could not be listed: {probed.error}")]
    if not probed.value:
        return [Finding(section, "none", INFO, nothing)]
    return [line(thing) for thing in probed.value]


def per_device(
    check: Callable[[Mapping[str, Any], Probed], Verdict | list[Verdict]],
) -> Callable[[Sequence[Any], Probed], list[list[Verdict]]]:
    """A :attr:`DoctorCheck.check` from a check of one device's settings (for drivers whose devices are checked apart)."""

    def each(specs: Sequence[Any], probed: Probed) -> list[list[Verdict]]:
        verdicts = (check(spec.settings, probed) for spec in specs)
        return [got if isinstance(got, list) else [got] for got in verdicts]

    return each


def one_line(exc: BaseException) -> str:
    """An exception as one line of a report: the project's reason, else its type and message."""
    if isinstance(exc, EnvMatteError):
        return str(getattr(exc, "reason", None) or exc)
    return f"{type(exc).__name__}: {exc}"


def cannot_check(what: str, section: str) -> str:
    """The detail of a device whose hardware could not be listed; ``section``'s own line carries the error."""
    return f"cannot be checked: {what} could not be listed (see {section} above)"
