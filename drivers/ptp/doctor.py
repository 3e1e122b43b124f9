"""The PTP driver's part of ``rigctl doctor``: the USB cameras this machine has, and the profile's camera.

:func:`probe_ptp_cameras` lists every USB device with a still-image
interface and reads each one's DeviceInfo (no session, nothing configured);
:func:`check_ptp_camera` finds the profile's camera among them by its ids.
The permissions a camera needs (the udev rule, no desktop volume monitor
claiming it) are checked here too. Registered as ``CHECK`` in the entry-point
group ``envmatte.doctor``.
"""

from __future__ import annotations

import errno as errno_mod
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from drivers.protocols import (
    MISSING,
    OK,
    PERMISSIONS,
    WARNING,
    DoctorCheck,
    Finding,
    Probed,
    Verdict,
    cannot_check,
    listing,
    one_line,
    per_device,
)
from envmatte.errors import EnvMatteError

SECTION = "PTP cameras (USB still-image class 6/1/1)"

#: Per USB transfer while reading a camera's DeviceInfo.
PTP_TRANSFER_TIMEOUT_S = 2.0

UDEV_RULE = "60-envmatte-ptp.rules"
UDEV_DIRS = ("/etc/udev/rules.d", "/lib/udev/rules.d", "/usr/lib/udev/rules.d")
#: /proc/PID/comm holds at most 15 characters of the program's name.
GVFS_MONITOR = "gvfs-gphoto2-volume-monitor"

INSTALL_UDEV = (
    "sudo cp systemd/60-envmatte-ptp.rules /etc/udev/rules.d/ && sudo udevadm control --reload && "
    "sudo udevadm trigger, then replug the camera (docs/install.md)"
)
# The group the udev rule gives the cameras to; the daemon's control socket uses it too (rigd.doctor).
JOIN_RIG = "sudo usermod -aG rig \"$USER\", then log out and in again (docs/install.md)"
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


# ---------------------------------------------------------------------- the probe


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
    return f"its DeviceInfo could not be read ({one_line(exc)}); switch the camera off and on, and replug it"


def _probe(*, usb_backend: Any = None, **_: Any) -> list[CameraSeen]:
    # probe_ptp_cameras is looked up when called, so a test may replace it.
    return probe_ptp_cameras(usb_backend)


# ---------------------------------------------------------------------- the report


def machine_findings(cameras: Probed) -> list[Finding]:
    """The cameras this machine has, each with its identity or its problem."""
    return listing(
        SECTION, cameras, what="cameras", item="USB",
        nothing="no USB device with a still-image interface; " + CAMERA_NOT_SEEN,
        line=lambda cam: Finding(SECTION, cam.usb_id, WARNING, f"{cam.describe()}: {cam.problem}") if cam.problem
        else Finding(SECTION, cam.usb_id, OK, cam.describe()),
    )


def _usb_id(value: Any) -> int | None:
    if value is None:
        return None
    return int(value, 0) if isinstance(value, str) else int(value)


def check_ptp_camera(settings: Mapping[str, Any], cameras: Probed) -> Verdict:
    """A visible camera with the profile's ids, whose DeviceInfo reads."""
    if cameras.error:
        return Verdict(MISSING, cannot_check("the USB cameras", SECTION))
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
    seen: list[CameraSeen] = list(cameras.value or ())
    matches = [
        c for c in seen
        if (vid is None or c.vendor_id == vid)
        and (pid is None or c.product_id == pid)
        # A camera whose serial cannot be read (permissions) might be the one: keep it, to show its problem.
        and (serial is None or serial in (c.serial, c.usb_serial) or (c.problem and not c.serial))
    ]
    if not matches:
        others = "; ".join(c.describe() for c in seen) or "none"
        return Verdict(MISSING, (
            f"no PTP camera{' with ' + wanted if wanted else ''} on USB (cameras seen: {others}); {CAMERA_NOT_SEEN}"
            + ("; or correct vendor_id/product_id/serial in the profile" if wanted and seen else "")
        ))
    usable = [c for c in matches if not c.problem]
    if not usable:
        return Verdict(MISSING, f"{matches[0].describe()} is there, but {matches[0].problem}")
    detail = usable[0].describe()
    if len(matches) > 1:
        return Verdict(WARNING, f"{len(matches)} cameras match; the driver takes the first ({detail}): set serial to choose")
    return Verdict(OK, detail)


# ---------------------------------------------------------------------- permissions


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


CHECK = DoctorCheck(
    devices=(("camera", "ptp"),),
    section=SECTION,
    probe=_probe,
    # Several cameras, each with a few transfers of PTP_TRANSFER_TIMEOUT_S.
    timeout_s=20.0,
    machine=machine_findings,
    check=per_device(check_ptp_camera),
    permissions=(("udev rule", probe_udev_rule), ("camera volume monitor", probe_gvfs_monitor)),
)
