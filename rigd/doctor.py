"""``rigctl doctor``: what this machine can see, and what a rig profile still lacks.

A technician runs it before a session (or when one will not start) to see,
in one report, every camera, monitor, serial port and HID device the machine
sees, whether the permissions a rig needs are in place, and for each device
of a profile whether its driver is installed and the hardware it names is
there, with what to check where it is not.

This module is the frame; the drivers bring the checks. Each driver package
registers a :class:`~drivers.protocols.DoctorCheck` in the entry-point group
``envmatte.doctor`` (found by :func:`drivers.registry.doctor_checks`): a probe
that lists this machine's hardware of its kind, the report's lines on it, and
a check of the profile's devices of that driver. :func:`diagnose` runs every
probe on a daemon thread with a deadline (:func:`run_bounded`), so a wedged
USB stack or X server costs seconds, not a hung terminal, and any exception a
probe or a check raises becomes a line of the report. The permissions that
are the daemon's own (this user, the ``rig`` group, the control socket's
folder) are probed here. :func:`format_report` lays the lines out.

Only the profile's devices decide readiness: a finding is ``missing`` only
when a device the profile needs is absent or unusable. What the machine sees
besides is ``info``; problems that may matter (a permission, a probe that
failed) are ``warning``.
"""

from __future__ import annotations

import grp
import os
import pwd
import shutil
import textwrap
import threading
from typing import Any, Callable, Iterable, Sequence, TypeVar

from drivers.protocols import (
    INFO,
    MISSING,
    OK,
    PERMISSIONS,
    STATUSES,
    WARNING,
    DoctorCheck,
    Finding,
    Probed,
    Verdict,
    one_line,
)
from drivers.registry import DOCTOR_GROUP, KINDS, DriverContext, available_drivers, create_device, device_specs, doctor_checks
from envmatte.errors import DaemonError, EnvMatteError

__all__ = [
    "INFO", "MISSING", "OK", "PERMISSIONS", "STATUSES", "WARNING", "Finding", "ProbeTimeout", "RigNotReady",
    "diagnose", "format_report", "missing", "run_bounded", "summary",
]

#: The section naming driver checks that could not be loaded.
DRIVER_CHECKS = "driver checks (envmatte.doctor)"

#: Deadlines of the daemon's own probes (each driver's probe has its own, DoctorCheck.timeout_s).
PROBE_TIMEOUT_S = {
    "permissions": 5.0,
    "driver": 10.0,
}

RIG_GROUP = "rig"
JOIN_RIG = "sudo usermod -aG rig \"$USER\", then log out and in again (docs/install.md)"

T = TypeVar("T")


class ProbeTimeout(EnvMatteError):
    """A probe did not finish within its deadline."""


class RigNotReady(EnvMatteError):
    """Raised by ``rigctl doctor`` after the report when a device of the profile is missing (exit status 1)."""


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


def _probe(fn: Callable[..., Any], timeout_s: float, **options: Any) -> Probed:
    """Run one probe bounded; any exception becomes ``Probed(error=...)``, never a crash."""
    try:
        return Probed(run_bounded(fn, timeout_s, **options))
    except Exception as exc:
        return Probed(error=one_line(exc))


# ---------------------------------------------------------------------- the daemon's permissions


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


#: The daemon's permission probes, name -> the item its line names, looked up by name when run (so a
#: test can replace one). Who this is comes first, then what the drivers need, then the control socket.
USER_PROBES = {"probe_user": "user", "probe_rig_group": f"group {RIG_GROUP!r}"}
SOCKET_PROBES = {"probe_socket_dir": "control socket"}


def permission_findings(checks: dict[str, DoctorCheck]) -> list[Finding]:
    """The daemon's permission lines and the drivers' (:attr:`~drivers.protocols.DoctorCheck.permissions`)."""
    probes = [(item, globals()[name]) for name, item in USER_PROBES.items()]
    probes += [probe for check in checks.values() for probe in check.permissions]
    probes += [(item, globals()[name]) for name, item in SOCKET_PROBES.items()]
    out = []
    for item, fn in probes:
        try:
            out.append(run_bounded(fn, PROBE_TIMEOUT_S["permissions"]))
        except Exception as exc:
            out.append(Finding(PERMISSIONS, item, WARNING, f"the check failed: {one_line(exc)}"))
    return out


# ---------------------------------------------------------------------- the drivers' checks


def installed_checks() -> tuple[dict[str, DoctorCheck], list[Finding]]:
    """The installed drivers' checks in report order (by the kind they check, as in KINDS), and a line per broken one."""
    try:
        checks, broken = run_bounded(doctor_checks, PROBE_TIMEOUT_S["driver"])
    except Exception as exc:
        checks, broken = {}, [f"the installed checks cannot be listed: {one_line(exc)}"]
    if not checks and not broken:  # even the shipped drivers register theirs: the install's metadata is stale
        broken = [f"no driver registers a check in the entry-point group {DOCTOR_GROUP!r}: reinstall envmatte "
                  "(pip install -e . in its checkout) so its entry points are current"]
    order = {kind: i for i, kind in enumerate(KINDS)}

    def rank(name: str) -> tuple[int, str]:
        return min((order.get(kind, len(order)) for kind, _ in checks[name].devices), default=len(order)), name

    lines = [Finding(DRIVER_CHECKS, "check", WARNING, line) for line in broken]
    return {name: checks[name] for name in sorted(checks, key=rank)}, lines


def take_inventory(checks: dict[str, DoctorCheck], **options: Any) -> dict[str, Probed]:
    """Run each check's probe, bounded by its ``timeout_s``; a check without a probe has an empty one."""
    return {
        name: _probe(check.probe, check.timeout_s, **options) if check.probe is not None else Probed()
        for name, check in checks.items()
    }


def machine_findings(checks: dict[str, DoctorCheck], inventory: dict[str, Probed]) -> list[Finding]:
    """The machine's side of the report: what each probe saw, as its driver tells it."""
    out: list[Finding] = []
    for name, check in checks.items():
        try:
            out.extend(check.machine(inventory[name]))
        except Exception as exc:
            out.append(Finding(check.section or DRIVER_CHECKS, name, WARNING, f"the check failed: {one_line(exc)}"))
    return out


# ---------------------------------------------------------------------- the profile's devices


def profile_section(profile: Any) -> str:
    return f"profile {profile.name}"


def _driver_problem(spec: Any, context: Any) -> str:
    """Why the profile's driver cannot make this device (not installed, settings refused), or ``""``."""
    try:
        installed = run_bounded(available_drivers, PROBE_TIMEOUT_S["driver"], spec.kind)
    except Exception as exc:
        return f"the installed {spec.kind} drivers cannot be listed: {one_line(exc)}"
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
        return f"the driver refuses its settings: {one_line(exc)}"
    try:
        device.close()  # never opened; closing keeps the lifecycle honest
    except Exception:
        pass
    return ""


def _verdicts(check: DoctorCheck, specs: list[Any], probed: Probed) -> list[list[Verdict]]:
    """The check's verdicts, one list per device; a check that fails is a warning on each of its devices."""
    try:
        got = [[Verdict(*verdict) for verdict in verdicts] for verdicts in check.check(specs, probed)]
        if len(got) != len(specs) or not all(got) or any(v.status not in STATUSES for vs in got for v in vs):
            raise ValueError(f"it did not give each of its {len(specs)} devices verdicts of {', '.join(STATUSES)}")
        return got
    except Exception as exc:
        return [[Verdict(WARNING, f"the check failed: {one_line(exc)}")]] * len(specs)


def profile_findings(profile: Any, checks: dict[str, DoctorCheck], inventory: dict[str, Probed]) -> list[Finding]:
    """Per device of ``profile``, in profile order: driver installed, settings accepted, hardware visible."""
    section = profile_section(profile)
    context = DriverContext(rig=profile.name)
    specs = device_specs(profile)
    owner: dict[tuple[str, str], str] = {}
    for name, check in checks.items():
        for device in check.devices:
            owner.setdefault(device, name)
    results: dict[int, list[Verdict]] = {}
    batches: dict[str, list[int]] = {}  # a check sees all its devices at once: two monitors must not match one screen
    for i, spec in enumerate(specs):
        problem = _driver_problem(spec, context)
        if problem:
            results[i] = [Verdict(MISSING, problem)]
        elif (spec.kind, spec.driver) in owner:
            batches.setdefault(owner[spec.kind, spec.driver], []).append(i)
        else:
            results[i] = [Verdict(WARNING, (
                f"the {spec.kind} driver {spec.driver!r} is installed and accepts its settings; doctor has no check "
                "for its hardware"
            ))]
    for name, indices in batches.items():
        results.update(zip(indices, _verdicts(checks[name], [specs[i] for i in indices], inventory[name])))
    return [
        Finding(section, f"{specs[i].name} ({specs[i].driver})", status, detail)
        for i in sorted(results)
        for status, detail in results[i]
    ]


# ---------------------------------------------------------------------- diagnose and report


def diagnose(profile: Any, **options: Any) -> list[Finding]:
    """Everything the machine sees, its permissions, and what ``profile`` needs.

    Parameters
    ----------
    profile : rigd.profile.RigProfile
    **options
        Handed to every driver's probe, which takes those it knows: the
        ``ptp`` driver's takes ``usb_backend`` (a ``usb.backend.IBackend``;
        default libusb).

    Returns
    -------
    list of Finding
        In report order: the drivers' hardware sections, permissions, then
        ``profile NAME``; never raises for a failing probe or check.
    """
    checks, broken = installed_checks()
    inventory = take_inventory(checks, **options)
    return (
        machine_findings(checks, inventory) + broken + permission_findings(checks)
        + profile_findings(profile, checks, inventory)
    )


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
