"""The GLFW driver's part of ``rigctl doctor``: the monitors of this machine's X display, and the profile's.

:func:`probe_monitors` lists the monitors GLFW sees on ``$DISPLAY`` (GLFW
starts on the driver's own thread and stops again after);
:func:`check_glfw_monitors` matches the profile's monitors to them as the
driver will when a session opens. Registered as ``CHECK`` in the entry-point
group ``envmatte.doctor``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Sequence

from drivers.protocols import INFO, MISSING, OK, WARNING, DoctorCheck, Finding, Probed, Verdict, cannot_check

SECTION = "monitors (GLFW)"

#: GLFW initialisation and the monitor listing, each.
GLFW_TIMEOUT_S = 5.0

NO_DISPLAY = (
    "no X display: monitors cannot be listed (DISPLAY is unset; run doctor in the rig's graphical session, "
    "or set DISPLAY=:0)"
)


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


def _probe(**_: Any) -> MonitorScan:
    # probe_monitors is looked up when called, so a test may replace it.
    return probe_monitors()


def machine_findings(monitors: Probed) -> list[Finding]:
    """The monitors of this machine's display, or why there are none to list."""
    scan: MonitorScan | None = monitors.value
    if monitors.error:
        return [Finding(SECTION, "X display", WARNING, f"monitors could not be listed: {monitors.error}")]
    if scan.unavailable:
        return [Finding(SECTION, "X display", INFO, scan.unavailable)]
    if not scan.monitors:
        return [Finding(SECTION, "none", WARNING, f"GLFW lists no monitor on DISPLAY={os.environ.get('DISPLAY')}")]
    return [
        Finding(SECTION, m.name, OK, f"at {list(m.position)}, mode {m.size[0]}x{m.size[1]}"
                + (f" @ {m.refresh_hz} Hz" if m.refresh_hz else ""))
        for m in scan.monitors
    ]


def _no_monitors(scan: MonitorScan) -> str:
    if scan.unavailable == NO_DISPLAY:
        return "no X display (DISPLAY is unset); run doctor in the rig's graphical session, or set DISPLAY=:0"
    return scan.unavailable


def check_glfw_monitors(specs: Sequence[Any], monitors: Probed) -> list[list[Verdict]]:
    """A verdict per ``glfw`` monitor of the profile, matched as the GLFW driver matches them."""
    from drivers.glfw.settings import parse_settings
    from drivers.glfw.window import MonitorInfo, choose_monitor
    from envmatte.errors import DeviceError

    scan: MonitorScan | None = monitors.value
    out: list[Verdict] = []
    taken: dict[str, str] = {}
    for spec in specs:
        s = parse_settings(spec.name, spec.settings)
        if monitors.error:
            out.append(Verdict(MISSING, cannot_check("the monitors", SECTION)))
            continue
        if scan.unavailable:
            out.append(Verdict(MISSING, f"cannot be checked: {_no_monitors(scan)}"))
            continue
        if s.layout == "windowed":
            x, y = s.origin
            out.append(Verdict(OK, f"windowed layout: a {s.size[0]}x{s.size[1]} window at [{x}, {y}] on DISPLAY="
                                   f"{os.environ.get('DISPLAY')} (no monitor to match)"))
            continue
        seen = [MonitorInfo(m.name, m.position, m.size, m.refresh_hz) for m in scan.monitors]
        try:
            chosen = choose_monitor(spec.name, seen, s.match, s.position)
        except DeviceError as exc:
            out.append(Verdict(MISSING, exc.reason + "; check the cable and `xrandr --listmonitors`, or correct "
                                                     "match/position"))
            continue
        if chosen.size != s.size:
            out.append(Verdict(MISSING, (
                f"it matches monitor {chosen.name!r} at {list(chosen.position)}, which runs at "
                f"{chosen.size[0]}x{chosen.size[1]}; the profile says resolution {s.size[0]}x{s.size[1]}: set the "
                f"mode (xrandr --output {chosen.name} --mode {s.size[0]}x{s.size[1]}) or correct the profile "
                "(the driver does not switch modes)"
            )))
            continue
        if chosen.name in taken:
            out.append(Verdict(MISSING, f"matches {chosen.describe()}, which the {taken[chosen.name]} matches too; "
                                        "make match or position tell them apart"))
            continue
        taken[chosen.name] = spec.name
        out.append(Verdict(OK, f"{chosen.describe()}"))
    return [[verdict] for verdict in out]


CHECK = DoctorCheck(
    devices=(("display", "glfw"),),
    section=SECTION,
    probe=_probe,
    timeout_s=2 * GLFW_TIMEOUT_S + 2.0,  # initialisation and listing, each bounded
    machine=machine_findings,
    check=check_glfw_monitors,
)
