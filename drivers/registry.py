"""Find drivers by name and open every device of a rig at once.

Drivers register through package entry points, so a lab adds a driver by
installing a package, never by editing this project. One group per kind of
device::

    [project.entry-points."envmatte.cameras"]
    ptp = "mylab_drivers.ptp:create_camera"

Each entry point names a factory ::

    factory(name: str, settings: dict, context: DriverContext) -> device

that builds the device cheaply (no I/O) from the profile's ``settings``,
validated with the pydantic model the factory publishes as its
``settings_model`` (:func:`drivers.settings.publishes`; read with
:func:`settings_model`, so ``rigctl profile check`` validates a profile's
settings without building a device); the
device then follows the lifecycle of :mod:`drivers.protocols`
(``open`` -> use -> ``close``). :func:`open_rig` does that for a whole
:class:`~rigd.profile.RigProfile` and reports every device that failed in one
:class:`~envmatte.errors.DevicesUnavailable`, so a technician fixes them all
in one visit to the rig rather than one per restart.

Display factories get the monitor's own profile fields (``role``, ``match``,
``position``, ``resolution``, ``region``) in ``settings["monitor"]``, beside
the monitor's driver settings.
"""

from __future__ import annotations

import difflib
import importlib.metadata
import inspect
import logging
import threading
from dataclasses import dataclass, field
from typing import Any, Iterator, Mapping, NamedTuple, Protocol

from pydantic import BaseModel

from drivers.protocols import Button, Camera, Device, Display, DoctorCheck, Stage
from envmatte.errors import DeviceError, DevicesUnavailable, DriverNotFound, EnvMatteError, UsageError

log = logging.getLogger(__name__)

#: kind -> (entry-point group, protocol its devices implement)
KINDS: dict[str, tuple[str, type]] = {
    "camera": ("envmatte.cameras", Camera),
    "display": ("envmatte.displays", Display),
    "stage": ("envmatte.stages", Stage),
    "button": ("envmatte.buttons", Button),
}

#: The key of a display's settings that carries its monitor's profile fields.
MONITOR_KEY = "monitor"

#: The entry-point group of the drivers' parts of ``rigctl doctor``, each a :class:`~drivers.protocols.DoctorCheck`.
DOCTOR_GROUP = "envmatte.doctor"


@dataclass
class DriverContext:
    """What the devices of one rig share.

    Attributes
    ----------
    rig : str
        The rig's name (the profile's ``name``), for messages.
    shared : dict
        Free for drivers to share state between the devices of this rig;
        keys are prefixed with the driver's module. Used today:
        ``"drivers.virtual.world"`` (the one virtual world, so the virtual
        camera sees what the virtual displays show) and
        ``"drivers.screens"`` (:data:`drivers.protocols.SCREENS_KEY`: role ->
        a display that reads back its screen, so an emulated camera
        photographs what real windows show).
    """

    rig: str = ""
    shared: dict[str, Any] = field(default_factory=dict)


def _entry_points(group: str) -> list[importlib.metadata.EntryPoint]:
    """The installed entry points of a group (a seam the tests replace)."""
    return list(importlib.metadata.entry_points(group=group))


def _group(kind: str) -> str:
    try:
        return KINDS[kind][0]
    except KeyError:
        raise UsageError(f"unknown kind of device {kind!r}; kinds are {', '.join(KINDS)}") from None


def _registered(kind: str) -> dict[str, importlib.metadata.EntryPoint]:
    """Name -> entry point of a kind; one name registered by two packages is refused."""
    found: dict[str, importlib.metadata.EntryPoint] = {}
    for ep in _entry_points(_group(kind)):
        other = found.get(ep.name)
        # The same package seen twice (a stale egg-info beside an editable
        # install) names the same object; only a real clash is an error.
        if other is not None and other.value != ep.value:
            raise DeviceError(
                ep.name,
                f"two installed packages register a {kind} driver named {ep.name!r} "
                f"({other.value} and {ep.value}); uninstall one of them",
            )
        found[ep.name] = ep
    return found


def available_drivers(kind: str) -> list[str]:
    """Names of the installed drivers of one kind, sorted.

    Parameters
    ----------
    kind : {"camera", "display", "stage", "button"}

    Raises
    ------
    UsageError
        For another kind.
    """
    return sorted(_registered(kind))


def doctor_checks() -> tuple[dict[str, DoctorCheck], list[str]]:
    """The installed drivers' checks for ``rigctl doctor`` by entry-point name, and a line per one that cannot be used.

    A broken check costs its own lines of the report, never the others'.
    """
    checks: dict[str, DoctorCheck] = {}
    broken: list[str] = []
    for ep in _entry_points(DOCTOR_GROUP):
        try:
            check = ep.load()
        except Exception as exc:  # as for a driver's factory: an ImportError deep in its dependencies
            broken.append(f"{ep.name} ({ep.value}) cannot be loaded: {type(exc).__name__}: {exc}; "
                          "reinstall the package that provides it")
            continue
        if not isinstance(check, DoctorCheck):
            broken.append(f"{ep.name} ({ep.value}) is a {type(check).__name__}, not a DoctorCheck; "
                          "the driver package is broken or too old")
        elif checks.setdefault(ep.name, check) is not check:  # the same check seen twice is no clash
            broken.append(f"two installed packages register a doctor check named {ep.name!r}; uninstall one of them")
    return checks, broken


def _protocol_members(protocol: type) -> set[str]:
    names: set[str] = set()
    for base in protocol.__mro__:
        if base is Protocol or not getattr(base, "_is_protocol", False):
            continue
        names.update(n for n in vars(base) if not n.startswith("_"))
        names.update(getattr(base, "__annotations__", {}))
    return names


def missing_members(device: object, protocol: type) -> list[str]:
    """Members of ``protocol`` that ``device`` lacks, sorted.

    Looked up statically: unlike ``isinstance`` on Python 3.11 this never
    evaluates a property, which for a real driver may talk to hardware that
    is not open yet.
    """
    absent = object()
    return sorted(n for n in _protocol_members(protocol) if inspect.getattr_static(device, n, absent) is absent)


def _load(kind: str, driver: str, name: str) -> Any:
    """The factory of the installed ``driver`` of ``kind``, loaded from its entry point."""
    registered = _registered(kind)  # refuses an unknown kind first
    ep = registered.get(driver)
    if ep is None:
        known = ", ".join(sorted(registered)) or "none"
        close = difflib.get_close_matches(driver, list(registered), n=1)
        guess = f"did you mean {close[0]!r}? " if close else ""
        raise DriverNotFound(
            name,
            f"no {kind} driver named {driver!r} is installed ({guess}installed {kind} drivers: {known}); "
            f"correct 'driver' in the profile or install the package that provides it",
        )
    try:
        return ep.load()
    except Exception as exc:  # an ImportError deep in a driver's dependencies, a typo in its entry point
        raise DeviceError(
            name,
            f"the {kind} driver {driver!r} ({ep.value}) cannot be loaded: {type(exc).__name__}: {exc}; "
            "reinstall the package that provides it",
        ) from exc


def settings_model(kind: str, driver: str, name: str | None = None) -> type[BaseModel] | None:
    """The pydantic model of the settings the installed ``driver`` takes, or None where it publishes none.

    A driver publishes it as its factory's ``settings_model`` attribute
    (:func:`drivers.settings.publishes`); the model is checked without
    building a device.

    Raises
    ------
    DriverNotFound
        No installed package provides that driver (the message suggests the nearest name).
    DeviceError
        The driver cannot be imported.
    """
    model = getattr(_load(kind, driver, name or kind), "settings_model", None)
    return model if isinstance(model, type) and issubclass(model, BaseModel) else None


def create_device(kind: str, driver: str, name: str, settings: Mapping[str, Any], context: DriverContext) -> Device:
    """Build one device (not yet opened) with the installed driver of that name.

    Parameters
    ----------
    kind : {"camera", "display", "stage", "button"}
    driver : str
        The entry-point name, e.g. ``"virtual"``.
    name : str
        The device's name in messages, e.g. ``"camera"``, ``"back monitor"``.
    settings : mapping
        The driver's own settings from the profile.
    context : DriverContext
        Shared by every device of the rig.

    Raises
    ------
    DriverNotFound
        No installed package provides that driver; the message lists those that are installed.
    DeviceError
        The driver cannot be imported, refuses the settings, or makes something
        that does not implement the kind's protocol.
    """
    factory = _load(kind, driver, name)
    protocol = KINDS[kind][1]
    try:
        device = factory(name, dict(settings), context)
    except EnvMatteError:
        raise
    except Exception as exc:
        raise DeviceError(
            name, f"the {kind} driver {driver!r} failed to set up the device: {type(exc).__name__}: {exc}"
        ) from exc
    missing = missing_members(device, protocol)
    if missing:
        raise DeviceError(
            name,
            f"the {kind} driver {driver!r} made a {type(device).__name__}, which lacks {', '.join(missing)} "
            f"of the {protocol.__name__} protocol; the driver package is broken or too old",
        )
    return device


@dataclass
class RigDevices:
    """The opened devices of a rig; a context manager that closes them all.

    Attributes
    ----------
    displays : dict of role to Display
        One per monitor, in profile order (the backdrop first).
    camera : Camera
    stage : Stage or None
    button : Button or None
    context : DriverContext
        What the devices share.
    """

    displays: dict[str, Display]
    camera: Camera
    stage: Stage | None = None
    button: Button | None = None
    context: DriverContext = field(default_factory=DriverContext)
    _closed: bool = field(default=False, init=False, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)

    def __iter__(self) -> Iterator[Device]:
        """Every device, in the order they were opened."""
        yield from self.displays.values()
        yield self.camera
        yield from (d for d in (self.stage, self.button) if d is not None)

    def close(self) -> None:
        """Close every device, the last opened first; idempotent.

        Every device is closed even when one fails.

        Raises
        ------
        DeviceError
            Naming each device that did not close cleanly.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
        failures = _close_all(list(self))
        if failures:
            raise DeviceError(
                ", ".join(failures),
                "did not close cleanly: " + "; ".join(f"{n}: {getattr(e, 'reason', e)}" for n, e in failures.items()),
            )

    def __enter__(self) -> "RigDevices":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
            return
        # Do not let a close failure hide the error that ended the session.
        try:
            self.close()
        except EnvMatteError as close_exc:
            log.warning("while handling %s: %s", exc_type.__name__, close_exc)


def _close_all(devices: list[Device]) -> dict[str, Exception]:
    failures: dict[str, Exception] = {}
    for device in reversed(devices):
        try:
            device.close()
        except Exception as exc:
            failures[getattr(device, "name", repr(device))] = exc
    return failures


class DeviceSpec(NamedTuple):
    """What to create for one device of a profile: kind, driver, name and the settings its factory gets."""

    kind: str
    driver: str
    name: str
    settings: dict[str, Any]
    role: str | None = None
    problem: DeviceError | None = None  # found in the profile before any driver is asked


def device_specs(profile: Any) -> list[DeviceSpec]:
    """Every device of a profile, displays first."""
    specs = []
    for monitor in profile.monitors:
        name = f"{monitor.role} monitor"
        settings = dict(monitor.settings)
        problem = None
        if MONITOR_KEY in settings:
            problem = DeviceError(
                name,
                f"its settings use the key {MONITOR_KEY!r}, which carries the monitor's own profile fields "
                "to the driver; rename that setting",
            )
        settings[MONITOR_KEY] = monitor.model_dump(mode="python", exclude={"driver", "settings"})
        specs.append(DeviceSpec("display", monitor.driver, name, settings, monitor.role, problem))
    specs.append(DeviceSpec("camera", profile.camera.driver, "camera", dict(profile.camera.settings)))
    for kind in ("stage", "button"):
        config = getattr(profile, kind)
        if config is not None:
            specs.append(DeviceSpec(kind, config.driver, kind, dict(config.settings)))
    return specs


def _as_device_error(name: str, what: str, exc: Exception) -> Exception:
    if isinstance(exc, EnvMatteError):
        return exc
    error = DeviceError(name, f"{what}: {type(exc).__name__}: {exc}")
    error.__cause__ = exc
    return error


def open_rig(profile: Any, *, context: DriverContext | None = None) -> RigDevices:
    """Create and open every device of a rig profile.

    Every device is created first, then every one is opened (displays in
    profile order, the camera, the stage, the button), so drivers that share
    state through the context see all their peers before any opens.

    Parameters
    ----------
    profile : rigd.profile.RigProfile
        Its ``monitors``, ``camera`` and optional ``stage`` and ``button``.
    context : DriverContext, optional
        Shared by the devices; a fresh one named after the profile if omitted.

    Returns
    -------
    RigDevices
        Open; use it as a context manager to close everything.

    Raises
    ------
    DevicesUnavailable
        If any device could not be created or opened; it lists every one of
        them (``failures`` maps device names to errors), and the devices that
        did open have been closed again.
    """
    context = DriverContext(rig=profile.name) if context is None else context
    failures: dict[str, Exception] = {}
    created: list[tuple[str, str | None, Device]] = []
    for spec in device_specs(profile):
        if spec.problem is not None:
            failures[spec.name] = spec.problem
            continue
        try:
            device = create_device(spec.kind, spec.driver, spec.name, spec.settings, context)
        except Exception as exc:
            failures[spec.name] = _as_device_error(spec.name, "could not be set up", exc)
        else:
            created.append((spec.kind, spec.role, device))
    for _, _, device in created:
        try:
            device.open()
        except Exception as exc:
            failures[device.name] = _as_device_error(device.name, "failed to open", exc)
    if failures:
        # Every created device, the failed ones too: close is idempotent, and
        # a half-opened device may hold a port or a window.
        for name, exc in _close_all([device for _, _, device in created]).items():
            log.warning("%s did not close after a failed start: %s", name, exc)
        raise DevicesUnavailable(failures)
    by_kind: dict[str, Device] = {kind: device for kind, _, device in created if kind != "display"}
    return RigDevices(
        displays={role: device for kind, role, device in created if kind == "display"},
        camera=by_kind["camera"],
        stage=by_kind.get("stage"),
        button=by_kind.get("button"),
        context=context,
    )
