"""The GRBL driver's part of ``rigctl doctor``: this machine's serial ports, and the profile's stage.

:func:`probe_serial_ports` lists the ports pyserial sees (GRBL controllers
appear as /dev/ttyUSB* or /dev/ttyACM*); :func:`check_grbl_stage` checks the
settings the stage refuses to open without and that its port is there and
may be opened. Registered as ``CHECK`` in the entry-point group
``envmatte.doctor``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Mapping

from drivers.protocols import INFO, MISSING, OK, DoctorCheck, Finding, Probed, Verdict, listing, per_device

SECTION = "serial ports (GRBL stage)"


@dataclass(frozen=True)
class SerialPortSeen:
    device: str
    description: str
    hwid: str

    def describe(self) -> str:
        # pyserial says "n/a" for ports without a USB device behind them (built-in UARTs).
        said = [part for part in (self.description, self.hwid) if part and part != "n/a"]
        return ", ".join(said) or "no USB device behind it (a built-in serial port, not a USB controller)"


def probe_serial_ports() -> list[SerialPortSeen]:
    """The serial ports pyserial lists (GRBL controllers appear as /dev/ttyUSB* or /dev/ttyACM*)."""
    from serial.tools import list_ports

    return [SerialPortSeen(p.device, p.description or "", p.hwid or "") for p in sorted(list_ports.comports())]


def _probe(**_: Any) -> list[SerialPortSeen]:
    # probe_serial_ports is looked up when called, so a test may replace it.
    return probe_serial_ports()


def machine_findings(ports: Probed) -> list[Finding]:
    """Every serial port this machine has."""
    return listing(
        SECTION, ports, what="serial ports", item="serial", nothing="pyserial lists no serial port",
        line=lambda port: Finding(SECTION, port.device, INFO, port.describe()),
    )


def check_grbl_stage(settings: Mapping[str, Any], ports: Probed) -> list[Verdict]:
    """The settings the stage needs to open, and its serial port."""
    from drivers.grbl import GrblSettings

    s = GrblSettings.model_validate(dict(settings))
    out: list[Verdict] = []
    lacking = [k for k in ("min_mm", "max_mm") if getattr(s, k) is None]
    if lacking:
        out.append(Verdict(MISSING, (
            f"its settings lack {', '.join(lacking)}: the stage refuses to open without its soft limits; set "
            "min_mm and max_mm (work coordinates, mm) in the profile's stage.settings"
        )))
    port = s.port
    if port is None:
        out.append(Verdict(MISSING, "its settings lack port: set stage.settings.port (best a /dev/serial/by-id/... path)"))
        return out
    if "://" in port:
        what = "the emulated GRBL controller" if port.startswith("grblsim://") else "a pyserial URL"
        out.append(Verdict(OK, f"port {port}: {what}, opened when a session starts"))
        return out
    # A port that cannot be listed may still be there: the checks below need no listing.
    seen: list[SerialPortSeen] = list(ports.value or ())
    listing = ", ".join(p.device for p in seen) or "none"
    if not os.path.exists(port):
        out.append(Verdict(MISSING, (
            f"no serial port {port} (ports seen: {listing}); check the controller's power and USB cable, find its "
            "stable name with `ls -l /dev/serial/by-id/` and set stage.settings.port to it"
        )))
        return out
    if not os.access(port, os.R_OK | os.W_OK):
        out.append(Verdict(MISSING, (
            f"{port} exists but this user may not open it: sudo usermod -aG dialout \"$USER\", then log in again"
        )))
        return out
    real = os.path.realpath(port)
    known = next((p for p in seen if os.path.realpath(p.device) == real), None)
    out.append(Verdict(OK, f"{port}: " + (known.describe() if known else "exists")))
    return out


CHECK = DoctorCheck(
    devices=(("stage", "grbl"),),
    section=SECTION,
    probe=_probe,
    machine=machine_findings,
    check=per_device(check_grbl_stage),
)
