"""``rigctl doctor``: the machine's inventory, permissions and a profile's devices, never a crash or a hang."""

from __future__ import annotations

import ast
import errno
import threading
import time
from pathlib import Path

import pytest
import usb.core
import yaml

from drivers import registry
from drivers.glfw import doctor as glfw_doctor
from drivers.glfw.doctor import SECTION as MONITORS
from drivers.glfw.doctor import MonitorScan, MonitorSeen
from drivers.grbl import doctor as grbl_doctor
from drivers.grbl.doctor import SECTION as SERIAL
from drivers.hid import doctor as hid_doctor
from drivers.hid.doctor import SECTION as HID
from drivers.hid.doctor import HidSeen
from drivers.ptp import doctor as ptp_doctor
from drivers.ptp.codes import Op
from drivers.ptp.doctor import SECTION as CAMERAS
from drivers.ptp.emulator import EmulatedBackend, EmulatedCamera
from drivers.protocols import DoctorCheck, Verdict
from drivers.virtual.devices import create_stage
from rigd import doctor
from rigd.cli import main
from rigd.doctor import (
    INFO,
    MISSING,
    OK,
    PERMISSIONS,
    WARNING,
    Finding,
    diagnose,
    format_report,
)
from rigd.profile import default_profile, load_profile

from ..drivers.test_registry import _FakeEntryPoint
from ..xvfb import running_xvfb

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
LAB = CONFIGS / "lab-3monitor.yaml"
VIRTUAL = CONFIGS / "virtual.yaml"
REAL_PTP_PROBE = ptp_doctor.probe_ptp_cameras


def rigctl(*args) -> int:
    return main([str(a) for a in args])


def flat(text: str) -> str:
    """The report with its wrapping undone, for substring checks."""
    return " ".join(text.split())


def of(findings, section=None, item=None):
    return [f for f in findings if (section is None or f.section == section) and (item is None or f.item == item)]


def only(findings, section, item) -> Finding:
    found = of(findings, section, item)
    assert len(found) == 1, f"{section} / {item}: {found}"
    return found[0]


def write_profile(tmp_path: Path, **changes) -> Path:
    """configs/virtual.yaml with some top-level sections replaced."""
    data = yaml.safe_load(VIRTUAL.read_text())
    data.update(changes)
    path = tmp_path / "profile.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(autouse=True)
def no_display(monkeypatch):
    """No X display unless a test provides one: GLFW must not start against whatever the shell had."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)


@pytest.fixture
def bare_machine(monkeypatch):
    """A machine with no camera on its (emulated, empty) USB bus, no serial port and no HID device."""
    monkeypatch.setattr(ptp_doctor, "probe_ptp_cameras", lambda *a, **k: REAL_PTP_PROBE(EmulatedBackend()))
    monkeypatch.setattr(grbl_doctor, "probe_serial_ports", lambda: [])
    monkeypatch.setattr(hid_doctor, "probe_hid_devices", lambda: [])


@pytest.fixture
def camera():
    """An emulated PTP camera on an emulated USB bus (it photographs nothing: doctor never captures)."""
    emulator = EmulatedCamera(serial="EMU-0042")
    return emulator, EmulatedBackend(emulator)


# ---------------------------------------------------------------------- profiles end to end


def test_the_virtual_profile_is_ready_everywhere(capsys):
    assert rigctl("doctor") == 0
    out = flat(capsys.readouterr().out)
    assert "profile virtual: every device is available" in out
    findings = diagnose(default_profile())
    profile = of(findings, "profile virtual")
    assert [f.item for f in profile] == [
        "back monitor (virtual)", "left monitor (virtual)", "right monitor (virtual)", "camera (virtual)",
        "button (virtual)",
    ]
    assert all(f.status == OK and f.detail.startswith("ok (virtual)") for f in profile)
    assert not doctor.missing(findings)


def test_every_section_is_reported_on_this_machine_and_the_exit_status_follows_the_missing_lines(capsys):
    # Real probes, whatever this machine has: the report is complete and the status agrees with it.
    status = rigctl("doctor", "--profile", LAB)
    captured = capsys.readouterr()
    for section in (CAMERAS, MONITORS, SERIAL, HID, PERMISSIONS, "profile lab-3monitor"):
        assert f"\n{section}\n" in f"\n{captured.out}"
    assert status == (1 if "MISSING" in captured.out else 0)


def test_the_lab_profile_on_a_machine_without_hardware_names_every_missing_device(bare_machine, capsys):
    if Path("/dev/ttyUSB0").exists():
        pytest.skip("this machine has a /dev/ttyUSB0, the lab profile's stage port")
    assert rigctl("doctor", "--profile", LAB) == 1
    captured = capsys.readouterr()
    out = flat(captured.out)
    err = flat(captured.err)
    assert "rigctl: error: profile lab-3monitor: not ready, 6 devices missing" in err
    for name in ("back monitor (glfw)", "camera (ptp)", "stage (grbl)", "button (hid)"):
        assert name in err and f"MISSING {name}" in out

    findings = diagnose(load_profile(LAB))
    section = "profile lab-3monitor"
    cam = only(findings, section, "camera (ptp)")
    assert cam.status == MISSING and "no PTP camera on USB" in cam.detail and "lsusb" in cam.detail
    assert "'PC connection'" in cam.detail
    stage = of(findings, section, "stage (grbl)")
    assert {f.status for f in stage} == {MISSING}
    port = next(f for f in stage if "/dev/ttyUSB0" in f.detail)
    assert "no serial port /dev/ttyUSB0" in port.detail and "/dev/serial/by-id/" in port.detail
    assert not any("min_mm" in f.detail for f in stage)  # the shipped profile sets the soft limits
    button = only(findings, section, "button (hid)")
    assert button.status == MISSING and "0c45:7403" in button.detail and "lsusb" in button.detail
    for role in ("back", "left", "right"):
        monitor = only(findings, section, f"{role} monitor ({'glfw'})")
        assert monitor.status == MISSING and "no X display" in monitor.detail


def test_a_profile_file_that_does_not_load_is_one_error_line(tmp_path, capsys):
    assert rigctl("doctor", "--profile", tmp_path / "nope.yaml") == 1
    assert "no such profile file" in capsys.readouterr().err


def test_a_driver_that_is_not_installed_or_refuses_its_settings_is_missing(tmp_path):
    path = write_profile(
        tmp_path,
        camera={"driver": "no-such-camera"},
        button={"driver": "hid", "settings": {"vendor_id": 1, "product_id": 2, "colour": "red"}},
    )
    findings = diagnose(load_profile(path))
    cam = only(findings, "profile virtual", "camera (no-such-camera)")
    assert cam.status == MISSING and "no camera driver 'no-such-camera' is installed" in cam.detail
    assert "ptp" in cam.detail and "virtual" in cam.detail  # the ones that are
    button = only(findings, "profile virtual", "button (hid)")
    assert button.status == MISSING and "refuses its settings" in button.detail and "colour" in button.detail


# ---------------------------------------------------------------------- PTP cameras, emulated


def test_an_emulated_camera_is_listed_with_its_device_info_and_released(camera):
    emulator, backend = camera
    (seen,) = ptp_doctor.probe_ptp_cameras(backend)
    assert (seen.usb_id, seen.bus, seen.address) == ("f0ca:0001", 1, emulator.address)
    assert (seen.manufacturer, seen.model, seen.serial, seen.usb_serial) == (
        "envmatte", "Emulated PTP camera", "EMU-0042", "EMU-0042",
    )
    assert seen.vendor_extension.startswith("NONE (0x0000)") and not seen.problem
    # Only the identity was read: no session opened, nothing configured, the interface let go.
    assert emulator.ops == [Op.GetDeviceInfo]
    assert emulator.session_id is None and emulator.claimed_by is None


def test_the_profiles_camera_is_found_by_its_usb_ids(tmp_path, camera):
    emulator, backend = camera
    path = write_profile(tmp_path, camera={"driver": "ptp", "settings": {"vendor_id": 0xF0CA, "product_id": "0x0001"}})
    findings = diagnose(load_profile(path), usb_backend=backend)
    listed = only(findings, CAMERAS, "f0ca:0001")
    assert listed.status == OK and "envmatte Emulated PTP camera (serial EMU-0042)" in listed.detail
    assert "bus 1 address" in listed.detail
    cam = only(findings, "profile virtual", "camera (ptp)")
    assert cam.status == OK and "Emulated PTP camera" in cam.detail
    assert not doctor.missing(findings)


def test_an_emulated_camera_in_a_profile_needs_nothing_plugged_in(tmp_path):
    path = write_profile(tmp_path, camera={"driver": "ptp-emulated", "settings": {"emulate": {"resolution": 16}}})
    findings = diagnose(load_profile(path), usb_backend=EmulatedBackend())  # an empty bus: no camera attached
    cam = only(findings, "profile virtual", "camera (ptp-emulated)")
    assert cam.status == OK and cam.detail.startswith("ok (ptp-emulated)")
    assert not doctor.missing(findings)


def test_a_camera_with_other_ids_does_not_count_and_the_report_says_what_it_saw(tmp_path, camera):
    _, backend = camera
    path = write_profile(tmp_path, camera={"driver": "ptp", "settings": {"vendor_id": 0x04A9}})
    cam = only(diagnose(load_profile(path), usb_backend=backend), "profile virtual", "camera (ptp)")
    assert cam.status == MISSING
    assert "no PTP camera with vendor 0x04a9" in cam.detail and "Emulated PTP camera" in cam.detail
    assert "correct vendor_id/product_id/serial" in cam.detail


def test_a_claimed_camera_is_reported_with_the_volume_monitor_to_stop(tmp_path, camera):
    emulator, backend = camera
    emulator.add_fault("claimed", count=10)
    (seen,) = ptp_doctor.probe_ptp_cameras(backend)
    assert "gvfs-gphoto2-volume-monitor" in seen.problem and "systemctl --user mask" in seen.problem
    path = write_profile(tmp_path, camera={"driver": "ptp"})
    findings = diagnose(load_profile(path), usb_backend=backend)
    assert only(findings, CAMERAS, "f0ca:0001").status == WARNING
    cam = only(findings, "profile virtual", "camera (ptp)")
    assert cam.status == MISSING and "is there, but" in cam.detail and "rigctl status" in cam.detail


def test_a_camera_without_permission_is_reported_with_the_udev_rule_and_the_group(monkeypatch, camera):
    _, backend = camera

    def denied(self, dev):
        raise usb.core.USBError("Access denied (insufficient permissions)", -3, errno.EACCES)

    monkeypatch.setattr(EmulatedBackend, "open_device", denied)
    (seen,) = ptp_doctor.probe_ptp_cameras(backend)
    assert seen.usb_id == "f0ca:0001"  # enumeration needs no permission; opening does
    assert "permission denied" in seen.problem
    assert "60-envmatte-ptp.rules" in seen.problem and "'rig' group" in seen.problem


# ---------------------------------------------------------------------- monitors


def test_without_a_display_the_monitor_line_says_so(capsys):
    findings = diagnose(default_profile())
    line = only(findings, MONITORS, "X display")
    assert line.status == INFO and line.detail.startswith("no X display: monitors cannot be listed")
    assert rigctl("doctor") == 0
    assert "no X display: monitors cannot be listed" in flat(capsys.readouterr().out)


def test_a_display_that_does_not_answer_is_a_line_not_a_crash(monkeypatch):
    monkeypatch.setenv("DISPLAY", ":987")  # no X server there: GLFW's init fails at once
    findings = diagnose(load_profile(LAB))
    line = only(findings, MONITORS, "X display")
    assert line.status == WARNING and "cannot start GLFW" in line.detail and "DISPLAY=':987'" in line.detail
    back = only(findings, "profile lab-3monitor", "back monitor (glfw)")
    assert back.status == MISSING and "could not be listed" in back.detail


def _lab_screens(*, left_mode=(1920, 1200)):
    return MonitorScan((
        MonitorSeen("DP-1", (0, 0), left_mode, 60),
        MonitorSeen("DP-2", (1920, 0), (1920, 1200), 60),
        MonitorSeen("DP-3", (3840, 0), (1920, 1200), 60),
    ))


def test_monitors_are_matched_by_name_as_the_glfw_driver_matches_them(monkeypatch):
    monkeypatch.setattr(glfw_doctor, "probe_monitors", lambda *a: _lab_screens())
    findings = diagnose(load_profile(LAB))
    assert [f.item for f in of(findings, MONITORS)] == ["DP-1", "DP-2", "DP-3"]
    for role, name in (("back", "DP-2"), ("left", "DP-1"), ("right", "DP-3")):
        line = only(findings, "profile lab-3monitor", f"{role} monitor (glfw)")
        assert line.status == OK and f"'{name}' at" in line.detail


def test_a_monitor_in_another_mode_or_absent_is_missing_with_what_to_do(monkeypatch):
    scan = _lab_screens(left_mode=(1920, 1080))
    monkeypatch.setattr(glfw_doctor, "probe_monitors", lambda *a: MonitorScan(scan.monitors[:2]))
    findings = diagnose(load_profile(LAB))
    left = only(findings, "profile lab-3monitor", "left monitor (glfw)")
    assert left.status == MISSING and "runs at 1920x1080" in left.detail and "xrandr --output DP-1" in left.detail
    right = only(findings, "profile lab-3monitor", "right monitor (glfw)")
    assert right.status == MISSING and "no monitor has a name containing 'DP-3'" in right.detail
    assert "'DP-1' at [0, 0]" in right.detail  # what was seen instead


@pytest.fixture(scope="module")
def xvfb(tmp_path_factory):
    """A private Xvfb (1600x600, tests/xvfb.py); skipped where Xvfb is not installed."""
    with running_xvfb(tmp_path_factory.mktemp("xvfb"), (1600, 600)) as screen:
        yield screen.display


def test_glfw_lists_the_monitors_of_a_real_x_server(xvfb, monkeypatch, tmp_path):
    from drivers.glfw.thread import GlfwThread

    monkeypatch.setenv("DISPLAY", xvfb)
    glfw_monitor = {"driver": "glfw", "match": "screen", "resolution": [1600, 600]}
    path = write_profile(tmp_path, monitors=[
        {**glfw_monitor, "role": "back"},
        {**glfw_monitor, "role": "left", "match": "DP-9", "position": [5000, 0]},
    ])
    findings = diagnose(load_profile(path))
    screen = only(findings, MONITORS, "screen")
    assert screen.status == OK and "at [0, 0], mode 1600x600" in screen.detail
    assert only(findings, "profile virtual", "back monitor (glfw)").status == OK
    left = only(findings, "profile virtual", "left monitor (glfw)")
    assert left.status == MISSING and "'DP-9'" in left.detail
    assert not GlfwThread.running()  # GLFW was stopped again


# ---------------------------------------------------------------------- serial port and HID button


def test_a_stage_on_a_pyserial_url_and_a_button_that_is_plugged_in_are_ok(tmp_path, bare_machine, monkeypatch):
    pedal = HidSeen(0x0C45, 0x7403, "FootSwitch", "PCsensor", "", "/dev/hidraw3")
    monkeypatch.setattr(hid_doctor, "probe_hid_devices", lambda: [pedal])
    path = write_profile(
        tmp_path,
        stage={"driver": "grbl", "settings": {"port": "grblsim://", "min_mm": 0, "max_mm": 100}, "depths_mm": [0]},
        button={"driver": "hid", "settings": {"vendor_id": 0x0C45, "product_id": 0x7403}},
    )
    findings = diagnose(load_profile(path))
    stage = only(findings, "profile virtual", "stage (grbl)")
    assert stage.status == OK and "emulated GRBL controller" in stage.detail
    button = only(findings, "profile virtual", "button (hid)")
    assert button.status == OK and "0c45:7403 'PCsensor' 'FootSwitch' at /dev/hidraw3" in button.detail
    assert only(findings, HID, "0c45:7403").status == INFO


def test_a_stage_without_soft_limits_is_missing(tmp_path, bare_machine):
    path = write_profile(tmp_path, stage={"driver": "grbl", "settings": {"port": "grblsim://"}, "depths_mm": [0]})
    stage = of(diagnose(load_profile(path)), "profile virtual", "stage (grbl)")
    assert any(f.status == MISSING and "min_mm, max_mm" in f.detail for f in stage)


def test_a_stage_port_that_exists_is_ok(tmp_path, bare_machine):
    port = tmp_path / "ttyUSB9"
    port.write_text("")
    path = write_profile(
        tmp_path, stage={"driver": "grbl", "settings": {"port": str(port), "min_mm": 0, "max_mm": 10}, "depths_mm": [0]}
    )
    stage = only(diagnose(load_profile(path)), "profile virtual", "stage (grbl)")
    assert stage.status == OK and str(port) in stage.detail


# ---------------------------------------------------------------------- failures are lines, never crashes or hangs


def test_a_probe_that_raises_becomes_a_line_of_the_report(monkeypatch, capsys):
    def broken():
        raise RuntimeError("hidapi went away")

    monkeypatch.setattr(hid_doctor, "probe_hid_devices", broken)
    monkeypatch.setattr(doctor, "probe_rig_group", lambda: 1 / 0)
    findings = diagnose(load_profile(LAB))
    hid = only(findings, HID, "hidapi")
    assert hid.status == WARNING and hid.detail == "HID devices could not be listed: RuntimeError: hidapi went away"
    group = only(findings, PERMISSIONS, "group 'rig'")
    assert group.status == WARNING and "ZeroDivisionError" in group.detail
    button = only(findings, "profile lab-3monitor", "button (hid)")
    assert button.status == MISSING and "cannot be checked" in button.detail
    assert rigctl("doctor") == 0  # the virtual profile needs no HID device
    assert "RuntimeError: hidapi went away" in flat(capsys.readouterr().out)


def test_a_probe_that_hangs_is_abandoned_at_its_deadline(monkeypatch):
    release = threading.Event()
    monkeypatch.setattr(grbl_doctor, "probe_serial_ports", lambda: release.wait(30) or [])
    monkeypatch.setattr(grbl_doctor.CHECK, "timeout_s", 0.2)
    try:
        start = time.monotonic()
        findings = diagnose(default_profile())
        assert time.monotonic() - start < 5
    finally:
        release.set()
    line = only(findings, SERIAL, "serial")
    assert line.status == WARNING and "no answer within 0.2 s" in line.detail


# ---------------------------------------------------------------------- the report


def test_the_report_groups_by_section_marks_each_line_and_wraps_long_details():
    findings = [
        Finding("serial ports", "/dev/ttyS0", INFO, "a built-in port"),
        Finding("profile lab", "camera (ptp)", MISSING, "word " * 40),
        Finding("profile lab", "stage (grbl)", OK, "fine"),
    ]
    text = format_report(findings, width=72)
    lines = text.splitlines()
    assert lines[0] == "serial ports" and lines[1].split() == ["info", "/dev/ttyS0", "a", "built-in", "port"]
    assert lines[3] == "profile lab" and lines[4].startswith("  MISSING  camera (ptp)")
    assert all(len(line) <= 72 for line in lines)
    continued = [line for line in lines if line.startswith(" " * 10) and "word" in line]
    assert continued and all(line.index("word") == lines[4].index("word") for line in continued)
    with pytest.raises(ValueError, match="status"):
        Finding("x", "y", "fine")


# ---------------------------------------------------------------------- the drivers bring the checks


def _install(monkeypatch, extra):
    """Besides the installed entry points, those of ``extra`` (group -> fake entry points), as a lab's package adds."""
    installed = registry._entry_points
    monkeypatch.setattr(registry, "_entry_points", lambda group: installed(group) + extra.get(group, []))


def _pump_profile(tmp_path):
    return load_profile(write_profile(tmp_path, stage={"driver": "pump", "depths_mm": [0, 10]}))


def test_a_lab_driver_brings_its_own_check_and_the_report_places_it_by_kind(monkeypatch, tmp_path, bare_machine):
    # A lab's stage driver "pump" (the virtual stage under another name) with a check of its own.
    pump = _FakeEntryPoint("pump", "labdrivers.pump:create_stage", create_stage)
    _install(monkeypatch, {"envmatte.stages": [pump]})
    before = only(diagnose(_pump_profile(tmp_path)), "profile virtual", "stage (pump)")
    assert before.status == WARNING and "doctor has no check for its hardware" in before.detail

    given = []

    def probe(**options):
        given.append(options)
        return ["/dev/pump0"]

    def check(specs, probed):
        return [[Verdict(OK, f"{spec.name} on {probed.value[0]}")] for spec in specs]

    check_ep = _FakeEntryPoint("pump", "labdrivers.pump:CHECK", DoctorCheck(
        devices=(("stage", "pump"),), section="pumps", probe=probe, check=check,
        machine=lambda probed: [Finding("pumps", p, INFO, "a pump") for p in probed.value],
    ))
    _install(monkeypatch, {"envmatte.stages": [pump], "envmatte.doctor": [check_ep]})
    backend = EmulatedBackend()
    findings = diagnose(_pump_profile(tmp_path), usb_backend=backend)
    assert given == [{"usb_backend": backend}]  # the doctor's options reach every probe
    sections = list(dict.fromkeys(f.section for f in findings))
    assert sections == [CAMERAS, MONITORS, SERIAL, "pumps", HID, PERMISSIONS, "profile virtual"]  # stages before buttons
    assert only(findings, "pumps", "/dev/pump0").status == INFO
    stage = only(findings, "profile virtual", "stage (pump)")
    assert (stage.status, stage.detail) == (OK, "stage on /dev/pump0")


def test_a_broken_check_costs_its_own_lines_only(monkeypatch, tmp_path, bare_machine):
    pump = _FakeEntryPoint("pump", "labdrivers.pump:create_stage", create_stage)

    def failing(specs, probed):
        raise RuntimeError("the pump check has a bug")

    raising = DoctorCheck(devices=(("stage", "pump"),), section="pumps", check=failing,
                          machine=lambda probed: 1 / 0)
    unloadable = _FakeEntryPoint("gauge", "labdrivers.gauge:CHECK", error=ModuleNotFoundError("No module named 'labio'"))
    _install(monkeypatch, {
        "envmatte.stages": [pump],
        "envmatte.doctor": [_FakeEntryPoint("pump", "labdrivers.pump:CHECK", raising), unloadable],
    })
    findings = diagnose(_pump_profile(tmp_path))
    line = only(findings, doctor.DRIVER_CHECKS, "check")
    assert line.status == WARNING and "gauge (labdrivers.gauge:CHECK) cannot be loaded" in line.detail
    assert "No module named 'labio'" in line.detail
    assert "ZeroDivisionError" in only(findings, "pumps", "pump").detail
    stage = only(findings, "profile virtual", "stage (pump)")
    assert stage.status == WARNING and stage.detail == "the check failed: RuntimeError: the pump check has a bug"
    # Every other driver's lines are there as ever, and the virtual profile stays ready.
    assert only(findings, CAMERAS, "none").status == INFO and only(findings, MONITORS, "X display").status == INFO
    assert only(findings, "profile virtual", "camera (virtual)").status == OK
    assert not doctor.missing(findings)


def test_an_install_whose_entry_points_are_stale_says_to_reinstall(monkeypatch):
    installed = registry._entry_points
    monkeypatch.setattr(registry, "_entry_points", lambda group: [] if group == "envmatte.doctor" else installed(group))
    findings = diagnose(default_profile())
    line = only(findings, doctor.DRIVER_CHECKS, "check")
    assert line.status == WARNING and "reinstall envmatte" in line.detail
    assert only(findings, "profile virtual", "camera (virtual)").status == WARNING  # no check for it, not missing


def test_every_shipped_check_is_installed_and_checks_installed_drivers():
    checks, broken = registry.doctor_checks()
    assert not broken and set(checks) == {"ptp", "ptp-emulated", "glfw", "grbl", "hid", "virtual"}
    for check in checks.values():
        for kind, driver in check.devices:
            assert driver in registry.available_drivers(kind)


def test_the_doctor_imports_no_driver_internals():
    """Only the registry and the protocols: a driver's probing belongs to its own package."""
    for path in (ROOT / "rigd" / "doctor.py", ROOT / "rigd" / "cli_doctor.py"):
        imported = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                imported.add(node.module)
            elif isinstance(node, ast.Import):
                imported.update(alias.name for alias in node.names)
        from_drivers = {name for name in imported if name == "drivers" or name.startswith("drivers.")}
        assert from_drivers <= {"drivers.registry", "drivers.protocols"}, f"{path.name}: {sorted(from_drivers)}"
