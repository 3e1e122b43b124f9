"""``rigctl doctor``: what this machine can see, and what a rig profile still lacks.

A technician runs it before a session (or when one will not start) to see,
in one report, every camera, monitor, serial port and HID device the machine
sees, whether the permissions a rig needs are in place, and for each device
of a profile whether its driver is installed and the hardware it names is
there, with what to check where it is not.

The work is split into small probes that return plain data
(:func:`probe_ptp_cameras`, :func:`probe_monitors`, :func:`probe_serial_ports`,
:func:`probe_hid_devices` and the permission probes), :func:`diagnose`, which
runs them and turns their data into :class:`Finding` lines, and
:func:`format_report`. Every probe runs on a daemon thread with a deadline
(:func:`run_bounded`), so a wedged USB stack or X server costs seconds, not a
hung terminal, and any exception a probe raises becomes a line of the report.
No device is held open for longer than reading its identity (a PTP camera's
DeviceInfo); nothing is configured or moved.

Only the profile's devices decide readiness: a finding is ``missing`` only
when a device the profile needs is absent or unusable. What the machine sees
besides is ``info``; problems that may matter (a permission, a probe that
failed) are ``warning``.
"""

from __future__ import annotations

import errno as errno_mod
import grp
import os
import pwd
import shutil
import textwrap
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence, TypeVar

from envmatte.errors import DaemonError, EnvMatteError

OK, MISSING, WARNING, INFO = "ok", "missing", "warning", "info"
STATUSES = (OK, MISSING, WARNING, INFO)

CAMERAS = "PTP cameras (USB still-image class 6/1/1)"
MONITORS = "monitors (GLFW)"
SERIAL = "serial ports (GRBL stage)"
HID = "HID devices (button)"
PERMISSIONS = "permissions"
SECTION_ORDER = (CAMERAS, MONITORS, SERIAL, HID, PERMISSIONS)

#: Per USB transfer while reading a camera's DeviceInfo.
PTP_TRANSFER_TIMEOUT_S = 2.0
#: GLFW initialisation and the monitor listing, each.
GLFW_TIMEOUT_S = 5.0
#: Deadline of each probe as a whole (a thread still stuck after it is abandoned).
PROBE_TIMEOUT_S = {
    "cameras": 20.0,
    "monitors": 2 * GLFW_TIMEOUT_S + 2.0,
    "serial": 5.0,
    "hid": 5.0,
    "permissions": 5.0,
    "driver": 10.0,
}

RIG_GROUP = "rig"
UDEV_RULE = "60-envmatte-ptp.rules"
UDEV_DIRS = ("/etc/udev/rules.d", "/lib/udev/rules.d", "/usr/lib/udev/rules.d")
#: /proc/PID/comm holds at most 15 characters of the program's name.
GVFS_MONITOR = "gvfs-gphoto2-volume-monitor"

INSTALL_UDEV = (
    "sudo cp systemd/60-envmatte-ptp.rules /etc/udev/rules.d/ && sudo udevadm control --reload && "
    "sudo udevadm trigger, then replug the camera (docs/install.md)"
)
JOIN_RIG = "sudo usermod -aG rig \"$USER\", then log out and in again (docs/install.md)"
NO_DISPLAY = (
    "no X display: monitors cannot be listed (DISPLAY is unset; run doctor in the rig's graphical session, "
    "or set DISPLAY=:0)"
)
PERMISSION_HINT = (
    "permission denied opening its USB device: install the udev rule ("
    + INSTALL_UDEV
    + ") and put this user in the 'rig' group ("
    + JOIN_RIG
    + ")"
)
CLAIMED_HINT = (
    "its still-image interface is claimed by another program: rigd itself if it is running (`rigctl status`), "
    "the desktop's camera volume monitor gvfs-gphoto2-volume-monitor (stop it for good: "
    "`systemctl --user mask --now gvfs-gphoto2-volume-monitor`), or gphoto2, Shotwell, digiKam, darktable; "
    "eject the camera in the file manager and run doctor again"
)
CAMERA_NOT_SEEN = (
    "check that the camera is switched on, connected with a data (not charge-only) USB cable, set to PTP / "
    "'PC connection' rather than mass storage, and listed by `lsusb`"
)

T = TypeVar("T")


@dataclass(frozen=True)
class Finding:
    """One line of the report.

    Attributes
    ----------
    section : str
        What the line is about: one of :data:`SECTION_ORDER`, or ``"profile NAME"``.
    item : str
        The thing checked: a device, a group, a file.
    status : {"ok", "missing", "warning", "info"}
        ``missing`` only for a device the profile needs.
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


class ProbeTimeout(EnvMatteError):
    """A probe did not finish within its deadline."""


class RigNotReady(EnvMatteError):
    """Raised by ``rigctl doctor`` after the report when a device of the profile is missing (exit status 1)."""


# ---------------------------------------------------------------------- what the probes return


@dataclass(frozen=True)
class CameraSeen:
    """A USB device with a still-image interface; its DeviceInfo when it could be read."""

    vendor_id: int
    product_id: int
    bus: int | None
    address: int | None
    manufacturer: str = ""
    model: str = ""
    serial: str = ""
    vendor_extension: str = ""
    usb_serial: str = ""
    problem: str = ""  # why the DeviceInfo could not be read, with what to do

    @property
    def usb_id(self) -> str:
        return f"{self.vendor_id:04x}:{self.product_id:04x}"

    def describe(self) -> str:
        where = f"USB {self.usb_id} bus {self.bus} address {self.address}"
        if self.problem:
            return where
        serial = f" (serial {self.serial})" if self.serial else ""
        return f"{self.manufacturer} {self.model}{serial}, vendor extension {self.vendor_extension}, {where}"


@dataclass(frozen=True)
class MonitorSeen:
    """A monitor as GLFW reports it."""

    name: str
    position: tuple[int, int]
    size: tuple[int, int]
    refresh_hz: int = 0

    def describe(self) -> str:
        rate = f"@{self.refresh_hz}Hz" if self.refresh_hz else ""
        return f"{self.name!r} at {list(self.position)} {self.size[0]}x{self.size[1]}{rate}"


@dataclass(frozen=True)
class MonitorScan:
    """The monitors GLFW lists, or (``unavailable``) why they cannot be listed."""

    monitors: tuple[MonitorSeen, ...] = ()
    unavailable: str = ""


@dataclass(frozen=True)
class SerialPortSeen:
    device: str
    description: str
    hwid: str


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


@dataclass(frozen=True)
class Probed:
    """A probe's result (``value``) or why it has none (``error``, one line)."""

    value: Any = None
    error: str = ""


# ---------------------------------------------------------------------- bounding


def run_bounded(fn: Callable[..., T], timeout_s: float, *args: Any, **kwargs: Any) -> T:
    """``fn(*args, **kwargs)`` on a daemon thread; its result, or its exception re-raised here.

    A daemon thread (not an executor's, which the interpreter joins at exit)
    so that a probe stuck in libusb or Xlib can neither hang the report nor
    the exit of ``rigctl``.

    Raises
    ------
    ProbeTimeout
        It did not finish within ``timeout_s``; it is left running.
    """
    box: dict[str, Any] = {}

    def target() -> None:
        try:
            box["value"] = fn(*args, **kwargs)
        except BaseException as exc:  # handed to the caller
            box["error"] = exc

    thread = threading.Thread(target=target, name=f"doctor-{getattr(fn, '__name__', 'probe')}", daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        raise ProbeTimeout(f"no answer within {timeout_s:g} s (the probe was abandoned)")
    if "error" in box:
        raise box["error"]
    return box["value"]


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, EnvMatteError):
        return str(getattr(exc, "reason", None) or exc)
    return f"{type(exc).__name__}: {exc}"


def _probe(fn: Callable[..., Any], timeout_s: float, *args: Any, **kwargs: Any) -> Probed:
    """Run one probe bounded; any exception becomes ``Probed(error=...)``, never a crash."""
    try:
        return Probed(run_bounded(fn, timeout_s, *args, **kwargs))
    except Exception as exc:
        return Probed(error=_one_line(exc))


# ---------------------------------------------------------------------- probes: PTP cameras


def _has_still_image(dev: Any) -> bool:
    from drivers.ptp.codes import STILL_IMAGE_CLASS

    try:
        return any(
            (i.bInterfaceClass, i.bInterfaceSubClass, i.bInterfaceProtocol) == STILL_IMAGE_CLASS
            for cfg in dev
            for i in cfg
        )
    except Exception:  # an unreadable descriptor: not provably a camera
        return False


def probe_ptp_cameras(backend: Any = None, timeout_s: float = PTP_TRANSFER_TIMEOUT_S) -> list[CameraSeen]:
    """Every USB device with a still-image interface, with its DeviceInfo where it can be read.

    Parameters
    ----------
    backend : usb.backend.IBackend, optional
        Default libusb from the ``libusb-package`` wheel (else pyusb's search);
        tests pass an :class:`~drivers.ptp.emulator.EmulatedBackend`.
    timeout_s : float
        Per USB transfer.
    """
    import usb.core

    from drivers.ptp.transport import default_backend

    if backend is None:
        backend = default_backend()
    try:
        devices = list(usb.core.find(find_all=True, backend=backend, custom_match=_has_still_image))
    except usb.core.NoBackendError:
        raise EnvMatteError(
            "no libusb library was found for pyusb: install the 'libusb-package' wheel (pip install libusb-package) "
            "or the system's libusb-1.0"
        ) from None
    return [_camera_seen(dev, backend, timeout_s) for dev in devices]


def _camera_seen(dev: Any, backend: Any, timeout_s: float) -> CameraSeen:
    base = dict(vendor_id=dev.idVendor, product_id=dev.idProduct, bus=dev.bus, address=dev.address)
    try:
        info, usb_serial = read_device_info(dev, backend, timeout_s)
    except Exception as exc:
        return CameraSeen(**base, problem=_camera_problem(exc))
    from drivers.ptp.codes import Vendor, describe

    extension = describe(Vendor, info.vendor_extension_id)
    if info.vendor_extension_desc:
        extension += f" {info.vendor_extension_desc!r}"
    return CameraSeen(
        **base,
        manufacturer=info.manufacturer,
        model=info.model,
        serial=info.serial_number,
        vendor_extension=extension,
        usb_serial=usb_serial,
    )


def read_device_info(dev: Any, backend: Any, timeout_s: float) -> tuple[Any, str]:
    """Claim one camera, read its DeviceInfo (no session needed) and its USB serial, release it.

    One attempt per transfer and no recovery ladder: a diagnosis must not
    reset a camera someone else may be using.
    """
    from drivers.ptp.codes import Op
    from drivers.ptp.parser import DeviceInfo
    from drivers.ptp.session import Session
    from drivers.ptp.transport import USBTransport

    transport = USBTransport("camera", backend=backend)
    # The transport's own open() picks the first matching camera; the doctor names each one.
    transport.claim(dev)
    try:
        reply = Session(transport, timeout_s=timeout_s, recover=False).call(Op.GetDeviceInfo, want_data=True)
        info = DeviceInfo.parse(reply.data or b"")
        try:
            usb_serial = dev.serial_number or ""
        except Exception:  # an unreadable string descriptor is not worth a failure
            usb_serial = ""
        return info, usb_serial
    finally:
        transport.close()


def _camera_problem(exc: BaseException) -> str:
    from drivers.ptp.errors import PTPInterfaceBusy

    err = getattr(exc, "errno", None)
    if isinstance(exc, PTPInterfaceBusy) or err == errno_mod.EBUSY:
        return CLAIMED_HINT
    if err == errno_mod.EACCES or getattr(exc, "backend_error_code", None) == -3:  # LIBUSB_ERROR_ACCESS
        return PERMISSION_HINT
    return f"its DeviceInfo could not be read ({_one_line(exc)}); switch the camera off and on, and replug it"


# ---------------------------------------------------------------------- probes: monitors


def probe_monitors(timeout_s: float = GLFW_TIMEOUT_S) -> MonitorScan:
    """The monitors GLFW lists on ``$DISPLAY``; without a display, why none can be listed.

    GLFW starts on the GLFW driver's own thread (:mod:`drivers.glfw.thread`),
    whose initialisation is bounded by ``timeout_s``, and stops again after.
    """
    if not os.environ.get("DISPLAY"):
        return MonitorScan(unavailable=NO_DISPLAY)
    from drivers.glfw.thread import GlfwThread
    from drivers.glfw.window import list_monitors

    runner = GlfwThread.acquire("doctor", timeout_s)
    try:
        infos = runner.call(list_monitors, device="doctor", what="list the monitors", timeout=timeout_s)
    finally:
        runner.release()
    return MonitorScan(tuple(MonitorSeen(m.name, tuple(m.position), tuple(m.size), m.refresh_hz) for m in infos))


# ---------------------------------------------------------------------- probes: serial and HID


def probe_serial_ports() -> list[SerialPortSeen]:
    """The serial ports pyserial lists (GRBL controllers appear as /dev/ttyUSB* or /dev/ttyACM*)."""
    from serial.tools import list_ports

    return [SerialPortSeen(p.device, p.description or "", p.hwid or "") for p in sorted(list_ports.comports())]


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


# ---------------------------------------------------------------------- probes: permissions


def probe_user() -> Finding:
    uid = os.getuid()
    try:
        name = pwd.getpwuid(uid).pw_name
    except KeyError:
        name = str(uid)
    if uid == 0:
        return Finding(
            PERMISSIONS, "user", WARNING,
            "running as root: root may open every device, so permission problems of the rig user do not show; "
            "run doctor as the user rigd runs as",
        )
    return Finding(PERMISSIONS, "user", INFO, f"{name} (uid {uid})")


def probe_rig_group(group: str = RIG_GROUP) -> Finding:
    """Whether this login session has the ``rig`` group (cameras and the control socket)."""
    item = f"group {group!r}"
    try:
        entry = grp.getgrnam(group)
    except KeyError:
        return Finding(
            PERMISSIONS, item, WARNING,
            f"no group {group!r} on this machine: it gives technicians the camera and rigd's control socket; "
            f"create it: sudo groupadd --system {group} && {JOIN_RIG}",
        )
    if entry.gr_gid in os.getgroups() or entry.gr_gid == os.getgid():
        return Finding(PERMISSIONS, item, OK, "this session is in the group")
    try:
        name = pwd.getpwuid(os.getuid()).pw_name
    except KeyError:
        name = ""
    if name and name in entry.gr_mem:
        return Finding(
            PERMISSIONS, item, WARNING,
            f"{name} was added to {group!r} after this login session started: log out and in again",
        )
    return Finding(PERMISSIONS, item, WARNING, f"this user is not in {group!r}: {JOIN_RIG}")


def probe_udev_rule(dirs: Sequence[str] = UDEV_DIRS) -> Finding:
    """Whether the udev rule giving the ``rig`` group the PTP cameras is installed."""
    for folder in dirs:
        path = Path(folder) / UDEV_RULE
        if path.is_file():
            return Finding(PERMISSIONS, "udev rule", OK, f"{path} is installed")
    return Finding(
        PERMISSIONS, "udev rule", WARNING,
        f"{UDEV_RULE} is not installed (looked in {', '.join(dirs)}): without it only root may open the camera; "
        + INSTALL_UDEV,
    )


def probe_gvfs_monitor(proc: str = "/proc") -> Finding:
    """Whether the desktop's camera volume monitor runs (it claims cameras as they are plugged in)."""
    pids = []
    for entry in Path(proc).iterdir():
        if not entry.name.isdigit():
            continue
        try:
            comm = (entry / "comm").read_text().strip()
        except OSError:  # gone, or not ours to read
            continue
        if comm and GVFS_MONITOR.startswith(comm) and len(comm) >= 15:
            pids.append(entry.name)
    if not pids:
        return Finding(PERMISSIONS, "camera volume monitor", OK, f"{GVFS_MONITOR} is not running")
    return Finding(
        PERMISSIONS, "camera volume monitor", WARNING,
        f"{GVFS_MONITOR} is running (pid {', '.join(pids)}): it claims cameras as they are plugged in; stop it for "
        "good: systemctl --user mask --now gvfs-gphoto2-volume-monitor",
    )


def probe_socket_dir() -> Finding:
    """Whether rigd's control socket can be created where it will be."""
    from rigd.ipc import daemon_socket_path

    try:
        path = daemon_socket_path()
    except DaemonError as exc:
        return Finding(PERMISSIONS, "control socket", WARNING, str(exc))
    folder = path.parent if path.parent.is_dir() else path.parent.parent  # rigd makes its own directory
    note = "" if os.environ.get("XDG_RUNTIME_DIR") else " (XDG_RUNTIME_DIR is unset: rigd's systemd user unit sets it)"
    if not folder.is_dir():
        return Finding(PERMISSIONS, "control socket", WARNING, f"{folder} does not exist, so rigd cannot create {path}{note}")
    if not os.access(folder, os.W_OK | os.X_OK):
        return Finding(
            PERMISSIONS, "control socket", WARNING,
            f"{folder} is not writable by this user, so rigd cannot create {path}{note}",
        )
    there = "; a socket is there already (rigd may be running and holding the devices)" if path.exists() else ""
    return Finding(PERMISSIONS, "control socket", OK, f"{folder} is writable: rigd listens at {path}{note}{there}")


#: Probe name -> the item its line names; looked up by name when run, so a test can replace one.
PERMISSION_PROBES = {
    "probe_user": "user",
    "probe_rig_group": f"group {RIG_GROUP!r}",
    "probe_udev_rule": "udev rule",
    "probe_gvfs_monitor": "camera volume monitor",
    "probe_socket_dir": "control socket",
}


# ---------------------------------------------------------------------- the inventory


@dataclass(frozen=True)
class Inventory:
    """What every probe returned, each a :class:`Probed`."""

    cameras: Probed
    monitors: Probed
    serial_ports: Probed
    hid_devices: Probed


def take_inventory(*, usb_backend: Any = None) -> Inventory:
    """Run the hardware probes, each bounded by its :data:`PROBE_TIMEOUT_S`."""
    t = PROBE_TIMEOUT_S
    # Module globals are looked up at call time, so a test may replace any probe.
    return Inventory(
        cameras=_probe(probe_ptp_cameras, t["cameras"], usb_backend),
        monitors=_probe(probe_monitors, t["monitors"]),
        serial_ports=_probe(probe_serial_ports, t["serial"]),
        hid_devices=_probe(probe_hid_devices, t["hid"]),
    )


def inventory_findings(inv: Inventory) -> list[Finding]:
    """The machine's side of the report: what each probe saw."""
    out: list[Finding] = []

    if inv.cameras.error:
        out.append(Finding(CAMERAS, "USB", WARNING, f"cameras could not be listed: {inv.cameras.error}"))
    elif not inv.cameras.value:
        out.append(Finding(CAMERAS, "none", INFO, "no USB device with a still-image interface; " + CAMERA_NOT_SEEN))
    for cam in inv.cameras.value or ():
        if cam.problem:
            out.append(Finding(CAMERAS, cam.usb_id, WARNING, f"{cam.describe()}: {cam.problem}"))
        else:
            out.append(Finding(CAMERAS, cam.usb_id, OK, cam.describe()))

    scan: MonitorScan | None = inv.monitors.value
    if inv.monitors.error:
        out.append(Finding(MONITORS, "X display", WARNING, f"monitors could not be listed: {inv.monitors.error}"))
    elif scan.unavailable:
        out.append(Finding(MONITORS, "X display", INFO, scan.unavailable))
    elif not scan.monitors:
        out.append(Finding(MONITORS, "none", WARNING, f"GLFW lists no monitor on DISPLAY={os.environ.get('DISPLAY')}"))
    else:
        for m in scan.monitors:
            out.append(Finding(MONITORS, m.name, OK, f"at {list(m.position)}, mode {m.size[0]}x{m.size[1]}"
                               + (f" @ {m.refresh_hz} Hz" if m.refresh_hz else "")))

    if inv.serial_ports.error:
        out.append(Finding(SERIAL, "serial", WARNING, f"serial ports could not be listed: {inv.serial_ports.error}"))
    elif not inv.serial_ports.value:
        out.append(Finding(SERIAL, "none", INFO, "pyserial lists no serial port"))
    for port in inv.serial_ports.value or ():
        out.append(Finding(SERIAL, port.device, INFO, _describe_port(port)))

    if inv.hid_devices.error:
        out.append(Finding(HID, "hidapi", WARNING, f"HID devices could not be listed: {inv.hid_devices.error}"))
    elif not inv.hid_devices.value:
        out.append(Finding(HID, "none", INFO, "hidapi lists no HID device"))
    for dev in inv.hid_devices.value or ():
        names = " ".join(repr(s) for s in (dev.manufacturer, dev.product) if s) or "(no product string)"
        out.append(Finding(HID, dev.usb_id, INFO, f"{names} at {dev.path or '?'}"))
    return out


def _describe_port(port: SerialPortSeen) -> str:
    # pyserial says "n/a" for ports without a USB device behind them (built-in UARTs).
    said = [part for part in (port.description, port.hwid) if part and part != "n/a"]
    return ", ".join(said) or "no USB device behind it (a built-in serial port, not a USB controller)"


def permission_findings() -> list[Finding]:
    out = []
    for name, item in PERMISSION_PROBES.items():
        try:
            out.append(run_bounded(globals()[name], PROBE_TIMEOUT_S["permissions"]))
        except Exception as exc:
            out.append(Finding(PERMISSIONS, item, WARNING, f"the check failed: {_one_line(exc)}"))
    return out


# ---------------------------------------------------------------------- the profile's devices


def profile_section(profile: Any) -> str:
    return f"profile {profile.name}"


def _usb_id(value: Any) -> int | None:
    if value is None:
        return None
    return int(value, 0) if isinstance(value, str) else int(value)


def _cannot_check(what: str, section: str) -> str:
    # The section's own line carries the probe's error in full.
    return f"cannot be checked: {what} could not be listed (see {section} above)"


def check_ptp_camera(settings: Mapping[str, Any], inv: Inventory) -> tuple[str, str]:
    """``(status, detail)`` for a ``ptp`` camera: a visible camera with the profile's ids, whose DeviceInfo reads."""
    if settings.get("emulate"):
        return OK, "emulated (settings.emulate): a PTP camera in software, nothing to plug in"
    if inv.cameras.error:
        return MISSING, _cannot_check("the USB cameras", CAMERAS)
    vid, pid = _usb_id(settings.get("vendor_id")), _usb_id(settings.get("product_id"))
    serial = None if settings.get("serial") is None else str(settings["serial"])
    wanted = ", ".join(
        part
        for part in (
            None if vid is None else f"vendor 0x{vid:04x}",
            None if pid is None else f"product 0x{pid:04x}",
            None if serial is None else f"serial {serial}",
        )
        if part
    )
    seen: list[CameraSeen] = list(inv.cameras.value or ())
    matches = [
        c for c in seen
        if (vid is None or c.vendor_id == vid)
        and (pid is None or c.product_id == pid)
        # A camera whose serial cannot be read (permissions) might be the one: keep it, to show its problem.
        and (serial is None or serial in (c.serial, c.usb_serial) or (c.problem and not c.serial))
    ]
    if not matches:
        others = "; ".join(c.describe() for c in seen) or "none"
        return MISSING, (
            f"no PTP camera{' with ' + wanted if wanted else ''} on USB (cameras seen: {others}); {CAMERA_NOT_SEEN}"
            + ("; or correct vendor_id/product_id/serial in the profile" if wanted and seen else "")
        )
    usable = [c for c in matches if not c.problem]
    if not usable:
        return MISSING, f"{matches[0].describe()} is there, but {matches[0].problem}"
    detail = usable[0].describe()
    if len(matches) > 1:
        return WARNING, f"{len(matches)} cameras match; the driver takes the first ({detail}): set serial to choose"
    return OK, detail


def _no_monitors(scan: MonitorScan) -> str:
    if scan.unavailable == NO_DISPLAY:
        return "no X display (DISPLAY is unset); run doctor in the rig's graphical session, or set DISPLAY=:0"
    return scan.unavailable


def check_glfw_monitors(specs: list[Any], inv: Inventory) -> list[tuple[str, str]]:
    """``(status, detail)`` per ``glfw`` monitor, matched as the GLFW driver matches them."""
    from drivers.glfw.settings import parse_settings
    from drivers.glfw.window import MonitorInfo, choose_monitor
    from envmatte.errors import DeviceError

    scan: MonitorScan | None = inv.monitors.value
    out: list[tuple[str, str]] = []
    taken: dict[str, str] = {}
    for spec in specs:
        s = parse_settings(spec.name, spec.settings)
        if inv.monitors.error:
            out.append((MISSING, _cannot_check("the monitors", MONITORS)))
            continue
        if scan.unavailable:
            out.append((MISSING, f"cannot be checked: {_no_monitors(scan)}"))
            continue
        if s.layout == "windowed":
            x, y = s.origin
            out.append((OK, f"windowed layout: a {s.size[0]}x{s.size[1]} window at [{x}, {y}] on DISPLAY="
                            f"{os.environ.get('DISPLAY')} (no monitor to match)"))
            continue
        monitors = [MonitorInfo(m.name, m.position, m.size, m.refresh_hz) for m in scan.monitors]
        try:
            chosen = choose_monitor(spec.name, monitors, s.match, s.position)
        except DeviceError as exc:
            out.append((MISSING, exc.reason + "; check the cable and `xrandr --listmonitors`, or correct match/position"))
            continue
        if chosen.size != s.size:
            out.append((MISSING, (
                f"it matches monitor {chosen.name!r} at {list(chosen.position)}, which runs at "
                f"{chosen.size[0]}x{chosen.size[1]}; the profile says resolution {s.size[0]}x{s.size[1]}: set the "
                f"mode (xrandr --output {chosen.name} --mode {s.size[0]}x{s.size[1]}) or correct the profile "
                "(the driver does not switch modes)"
            )))
            continue
        if chosen.name in taken:
            out.append((MISSING, f"matches {chosen.describe()}, which the {taken[chosen.name]} matches too; "
                                 "make match or position tell them apart"))
            continue
        taken[chosen.name] = spec.name
        out.append((OK, f"{chosen.describe()}"))
    return out


def check_grbl_stage(settings: Mapping[str, Any], inv: Inventory) -> list[tuple[str, str]]:
    """The settings the stage needs to open, and its serial port."""
    from drivers.grbl import GrblSettings

    s = GrblSettings.model_validate(dict(settings))
    out: list[tuple[str, str]] = []
    lacking = [k for k in ("min_mm", "max_mm") if getattr(s, k) is None]
    if lacking:
        out.append((MISSING, (
            f"its settings lack {', '.join(lacking)}: the stage refuses to open without its soft limits; set "
            "min_mm and max_mm (work coordinates, mm) in the profile's stage.settings"
        )))
    port = s.port
    if port is None:
        out.append((MISSING, "its settings lack port: set stage.settings.port (best a /dev/serial/by-id/... path)"))
        return out
    if "://" in port:
        what = "the emulated GRBL controller" if port.startswith("grblsim://") else "a pyserial URL"
        out.append((OK, f"port {port}: {what}, opened when a session starts"))
        return out
    seen: list[SerialPortSeen] = list(inv.serial_ports.value or ())
    listing = ", ".join(p.device for p in seen) or "none"
    if not os.path.exists(port):
        out.append((MISSING, (
            f"no serial port {port} (ports seen: {listing}); check the controller's power and USB cable, find its "
            "stable name with `ls -l /dev/serial/by-id/` and set stage.settings.port to it"
        )))
        return out
    if not os.access(port, os.R_OK | os.W_OK):
        out.append((MISSING, (
            f"{port} exists but this user may not open it: sudo usermod -aG dialout \"$USER\", then log in again"
        )))
        return out
    real = os.path.realpath(port)
    known = next((p for p in seen if os.path.realpath(p.device) == real), None)
    out.append((OK, f"{port}: " + (_describe_port(known) if known else "exists")))
    return out


def check_hid_button(settings: Mapping[str, Any], inv: Inventory) -> tuple[str, str]:
    """The HID device the button's settings name, among those hidapi lists."""
    from drivers.hid import HidButtonSettings

    s = HidButtonSettings.model_validate(dict(settings))
    if s.path is None and (s.vendor_id is None or s.product_id is None):
        return MISSING, (
            "its settings lack vendor_id and product_id (or path): find them with lsusb (ID vvvv:pppp) and set them"
        )
    if inv.hid_devices.error:
        return MISSING, _cannot_check("the HID devices", HID)
    seen: list[HidSeen] = list(inv.hid_devices.value or ())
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
        return OK, found[0].describe()
    listing = "; ".join(d.describe() for d in seen) or "none"
    ids = "" if s.path is not None else f" (`lsusb` should list ID {s.vendor_id:04x}:{s.product_id:04x})"
    return MISSING, (
        f"no HID device {wanted} (HID devices seen: {listing}); check the button's USB cable{ids}, and that this "
        "user may read it (a udev rule for its hidraw node; see drivers/hid/button.py)"
    )


#: Hardware checks by (kind, driver); each returns (status, detail) or a list of them.
CHECKS: dict[tuple[str, str], Callable[[Mapping[str, Any], Inventory], Any]] = {
    ("camera", "ptp"): check_ptp_camera,
    ("stage", "grbl"): check_grbl_stage,
    ("button", "hid"): check_hid_button,
}


def _driver_problem(spec: Any, context: Any) -> str:
    """Why the profile's driver cannot make this device (not installed, settings refused), or ``""``."""
    from drivers.registry import available_drivers, create_device

    try:
        installed = run_bounded(available_drivers, PROBE_TIMEOUT_S["driver"], spec.kind)
    except Exception as exc:
        return f"the installed {spec.kind} drivers cannot be listed: {_one_line(exc)}"
    if spec.driver not in installed:
        return (
            f"no {spec.kind} driver {spec.driver!r} is installed (installed: {', '.join(installed) or 'none'}); "
            "install the package that provides it, or correct 'driver' in the profile"
        )
    if spec.problem is not None:
        return spec.problem.reason
    try:
        # Building a device validates its settings and does no I/O (the registry's contract).
        device = run_bounded(
            create_device, PROBE_TIMEOUT_S["driver"], spec.kind, spec.driver, spec.name, spec.settings, context
        )
    except Exception as exc:
        return f"the driver refuses its settings: {_one_line(exc)}"
    try:
        device.close()  # never opened; closing keeps the lifecycle honest
    except Exception:
        pass
    return ""


def profile_findings(profile: Any, inv: Inventory) -> list[Finding]:
    """Per device of ``profile``, in profile order: driver installed, settings accepted, hardware visible."""
    from drivers.registry import DriverContext, device_specs

    section = profile_section(profile)
    context = DriverContext(rig=profile.name)
    specs = device_specs(profile)
    results: dict[int, list[tuple[str, str]]] = {}
    glfw: list[int] = []
    for i, spec in enumerate(specs):
        problem = _driver_problem(spec, context)
        if problem:
            results[i] = [(MISSING, problem)]
        elif spec.driver == "virtual":
            results[i] = [(OK, "ok (virtual): simulated by drivers/virtual, nothing to plug in")]
        elif (spec.kind, spec.driver) == ("display", "glfw"):
            glfw.append(i)  # checked together: two monitors must not match one screen
        elif (spec.kind, spec.driver) in CHECKS:
            try:
                got = CHECKS[spec.kind, spec.driver](spec.settings, inv)
            except Exception as exc:
                got = (WARNING, f"the check failed: {_one_line(exc)}")
            results[i] = got if isinstance(got, list) else [got]
        else:
            results[i] = [(WARNING, (
                f"the {spec.kind} driver {spec.driver!r} is installed and accepts its settings; doctor has no check "
                "for its hardware"
            ))]
    if glfw:
        try:
            checked = check_glfw_monitors([specs[i] for i in glfw], inv)
        except Exception as exc:
            checked = [(WARNING, f"the check failed: {_one_line(exc)}")] * len(glfw)
        results.update({i: [r] for i, r in zip(glfw, checked)})
    return [
        Finding(section, f"{specs[i].name} ({specs[i].driver})", status, detail)
        for i in sorted(results)
        for status, detail in results[i]
    ]


# ---------------------------------------------------------------------- diagnose and report


def diagnose(profile: Any, *, usb_backend: Any = None) -> list[Finding]:
    """Everything the machine sees, its permissions, and what ``profile`` needs.

    Parameters
    ----------
    profile : rigd.profile.RigProfile
    usb_backend : usb.backend.IBackend, optional
        The pyusb backend the camera probe uses (default libusb).

    Returns
    -------
    list of Finding
        In report order: the hardware sections, permissions, then
        ``profile NAME``; never raises for a failing probe.
    """
    inventory = take_inventory(usb_backend=usb_backend)
    return inventory_findings(inventory) + permission_findings() + profile_findings(profile, inventory)


def missing(findings: Iterable[Finding]) -> list[Finding]:
    """The findings that make the rig not ready (exit status 1)."""
    return [f for f in findings if f.status == MISSING]


_MARKS = {OK: "ok", MISSING: "MISSING", WARNING: "warning", INFO: "info"}


def format_report(findings: Sequence[Finding], *, width: int | None = None) -> str:
    """The report: one block per section, one mark, item and detail per line, wrapped to ``width``."""
    if width is None:
        width = max(72, min(120, shutil.get_terminal_size((100, 24)).columns))
    sections: dict[str, list[Finding]] = {}
    for f in findings:
        sections.setdefault(f.section, []).append(f)
    mark_w = max(len(m) for m in _MARKS.values())
    blocks = []
    for section, items in sections.items():
        item_w = min(28, max(len(f.item) for f in items))
        lines = [section]
        for f in items:
            head = f"  {_MARKS[f.status]:<{mark_w}}  {f.item:<{item_w}}  "
            indent = " " * (2 + mark_w + 2 + item_w + 2)
            if len(f.item) > item_w:  # a long item gets its own line
                lines.append(head.rstrip())
                head = indent
            lines.append(textwrap.fill(f.detail or "-", width, initial_indent=head, subsequent_indent=indent,
                                       break_on_hyphens=False, break_long_words=False))
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def summary(profile: Any, findings: Sequence[Finding]) -> str:
    """One line: whether the profile's devices are all available, else which are missing."""
    gaps = missing(findings)
    warnings = sum(f.status == WARNING for f in findings)
    note = f"{warnings} warning{'s' * (warnings != 1)}" if warnings else ""
    if not gaps:
        return f"profile {profile.name}: every device is available" + (f" ({note} above)" if note else "")
    names = list(dict.fromkeys(f.item for f in gaps))
    return (
        f"profile {profile.name}: not ready, {len(names)} device{'s' * (len(names) != 1)} missing or unusable: "
        f"{', '.join(names)}; see the MISSING lines above" + (f" (and {note})" if note else "")
    )
