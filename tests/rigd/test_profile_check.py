"""``rigctl profile check`` refuses what a session's start would: drivers' settings and the rig as a whole."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
import yaml

from drivers import registry
from envmatte.errors import ProfileError
from rigd.cli import main
from rigd.daemon import Daemon
from rigd.daemon import main as rigd_main
from rigd.profile import check_profile, checked_profile, load_profile

from .conftest import write_profile

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
LAB = CONFIGS / "lab-3monitor.yaml"


def variant(tmp_path: Path, source: Path, old: str, new: str) -> Path:
    """``source`` with one fragment replaced (the text, comments and lines kept)."""
    text = source.read_text()
    assert text.count(old) == 1, old
    path = tmp_path / source.name
    path.write_text(text.replace(old, new))
    return path


def line_of(path: Path, fragment: str) -> int:
    return next(i for i, line in enumerate(path.read_text().splitlines(), 1) if fragment in line)


def refused(path: Path, capsys) -> str:
    """What ``rigctl profile check`` says of a profile it refuses."""
    assert main(["profile", "check", str(path)]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    return captured.err


@pytest.mark.parametrize(
    "old, new, at, words",
    [
        ("driver: ptp", "driver: ptpp", "driver: ptpp",
         "camera.driver: no camera driver named 'ptpp' is installed (did you mean 'ptp'? installed camera drivers: "),
        ("    iso: 100", "    isso: 100", "isso:", "camera.settings.isso: unknown setting, did you mean 'iso'?"),
        ("port: /dev/ttyUSB0", "port: 5", "port: 5", "stage.settings.port: Input should be a valid string"),
        ("depths_mm: [0, 40]", "depths_mm: [0, 400]", "depths_mm: [",
         "stage.depths_mm.1: 400 mm lies outside the stage's soft limits [0, 250] mm"),
        ('match: "DP-1"', 'match: "dp-2"', '"dp-2"',
         "monitors.1.match: 'dp-2' is also the back monitor's (monitors.0.match); each monitor needs its own connector"),
        ('shutter: "1/30"', 'shutter: "1/30s"', "shutter:",
         "camera.settings.shutter: shutter = '1/30s' is not a valid shutter value; use e.g. seconds above 0, "
         "at most 3600: a fraction without a unit ('1/30'), or '2s'"),
        ('shutter: "1/30"', "exposure_s: -5", "exposure_s:", "camera.settings.exposure_s: exposure_s = -5 is not a valid"),
        ("mask: 0x01", "mask: 0x100", "mask:", "button.settings.mask: Input should be less than or equal to 255"),
        ("    aperture: 8.0", "    aperture: 8.0\n    vendor: sony", "vendor:",
         "camera.settings.vendor: use one of auto, canon, nikon, standard"),
        ("  workers: 2\n", "  workers: 2\n  regions: true\n", "regions:",
         "extraction.regions: second regions cannot be joined over the stage's depths yet"),
    ],
    ids=["driver", "key", "type", "depth", "match", "shutter-unit", "exposure", "button-range", "vendor", "regions"],
)
def test_a_lab_profile_its_drivers_would_refuse_is_refused_with_file_line_and_field(tmp_path, capsys, old, new, at, words):
    path = variant(tmp_path, LAB, old, new)
    err = refused(path, capsys)
    assert err.startswith(f"rigctl: error: {path}:{line_of(path, at)}: {words}"), err
    assert err.count("\n") == 1  # that problem only


def test_every_problem_is_reported_at_once_in_line_order(tmp_path):
    path = variant(tmp_path, LAB, "    iso: 100", "    isso: 100")
    path.write_text(path.read_text().replace('match: "DP-3"', 'match: "DP-1"').replace("baud: 115200", "bd: 1"))
    with pytest.raises(ProfileError) as exc:
        check_profile(load_profile(path), path)
    lines = [int(line.split(":")[1]) for line in str(exc.value).splitlines()]
    second_dp1 = [i for i, line in enumerate(path.read_text().splitlines(), 1) if 'match: "DP-1"' in line][1]
    assert lines == [second_dp1, line_of(path, "isso"), line_of(path, "bd: 1")]
    assert "stage.settings.bd: unknown setting, did you mean 'baud'?" in str(exc.value)


def test_a_display_error_on_the_monitors_own_field_points_at_it(tmp_path):
    """The GLFW model sees the monitor's ``match``/``position`` too: with neither, the monitor is named."""
    path = variant(tmp_path, LAB, '    match: "DP-3"\n    position: [3840, 0]\n', "")
    with pytest.raises(ProfileError) as exc:
        check_profile(load_profile(path), path)
    role_line = next(i for i, line in enumerate(path.read_text().splitlines(), 1) if "role: right" in line)
    assert str(exc.value) == (
        f"{path}:{role_line}: monitors.2: give match (monitor name) or position [x, y] to pick the monitor"
    )


def test_a_monitor_setting_named_like_the_registrys_own_key_is_refused(tmp_path, capsys):
    path = variant(tmp_path, CONFIGS / "virtual-ptp.yaml", "      layout: windowed\n      verify: true\n  - role: left",
                   "      layout: windowed\n      monitor: DP-1\n  - role: left")
    assert refused(path, capsys).startswith(
        f"rigctl: error: {path}:{line_of(path, 'monitor: DP-1')}: monitors.0.settings.monitor: its settings use the key "
    )


def test_a_virtual_monitor_must_be_a_face_of_the_virtual_rig(tmp_path, capsys):
    path = variant(tmp_path, CONFIGS / "virtual.yaml", "  - role: right", "  - role: top")
    assert refused(path, capsys) == (
        f"rigctl: error: {path}:{line_of(path, 'role: top')}: monitors.2: the virtual rig has monitors back, left, "
        "right, not 'top'; correct the monitor's role\n"
    )


def test_the_virtual_cameras_texels_must_be_the_pattern_resolution(tmp_path, capsys):
    path = variant(tmp_path, CONFIGS / "virtual.yaml", "texture_resolution: 128", "texture_resolution: 64")
    err = refused(path, capsys)
    assert err == (
        f"rigctl: error: {path}:{line_of(path, '  settings:')}: camera.settings: the camera photographs monitors of "
        "64 texels per side (its texture_resolution, else resolution) but patterns.resolution is 128; make them equal\n"
    )


def test_an_emulated_ptp_cameras_texels_and_options_are_checked(tmp_path, capsys):
    path = variant(tmp_path, CONFIGS / "virtual-ptp.yaml", "      resolution: 64", "      resolution: 32")
    assert "camera photographs monitors of 32 texels per side" in refused(path, capsys)
    path = variant(tmp_path, CONFIGS / "virtual-ptp.yaml", "      spp: 16", "      spps: 16")
    err = refused(path, capsys)
    assert f"{path}:{line_of(path, 'emulate:')}: camera.settings.emulate: spps: unknown emulate option, did you mean 'spp'?" in err


def test_a_driver_without_a_settings_model_is_accepted_with_a_note(tmp_path, monkeypatch, capsys):
    def create_lamp(name, settings, context):  # publishes no model
        raise AssertionError("the check builds no device")

    real = registry._entry_points

    class EntryPoint:
        name, value = "lamp", "lab.lamp:create_lamp"

        def load(self):
            return create_lamp

    monkeypatch.setattr(
        registry, "_entry_points", lambda group: [*real(group), EntryPoint()] if group == "envmatte.buttons" else real(group)
    )
    path = variant(tmp_path, CONFIGS / "virtual.yaml", "button:\n  driver: virtual", "button:\n  driver: lamp\n  settings: {watts: 60}")
    assert main(["profile", "check", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.endswith(
        "  note: button: the button driver 'lamp' publishes no settings model; its settings are checked when the session starts\n"
    )


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.yaml")), ids=lambda p: p.name)
def test_the_shipped_profiles_pass_the_check(path):
    assert check_profile(load_profile(path), path) == []


def test_the_embedded_default_passes_the_check():
    assert checked_profile(None).name == "virtual"


def test_start_session_refuses_the_profile_before_any_device_opens(tmp_path, capsys, caplog):
    path = write_profile(tmp_path, camera={"settings": {"spps": 2}})
    with caplog.at_level(logging.INFO):
        assert main(["start-session", "--profile", str(path)]) == 1
    err = capsys.readouterr().err
    line = line_of(path, "spps")
    assert f"{path}:{line}: camera.settings.spps: unknown setting, did you mean 'spp'?" in err
    assert not (tmp_path / "sessions").exists()  # nothing was captured or stored
    assert yaml.safe_load(path.read_text())["camera"]["settings"]["spps"] == 2


def test_rigd_refuses_such_a_profile_at_start_and_in_a_start_session_request(tmp_path, capsys):
    path = variant(tmp_path, CONFIGS / "virtual.yaml", "texture_resolution: 128", "texture_resolution: 64")
    assert rigd_main(["--profile", str(path), "--socket", str(tmp_path / "rigd.sock")]) != 0
    assert f"{path}:{line_of(path, '  settings:')}: camera.settings: the camera photographs monitors of 64" in capsys.readouterr().err
    daemon = Daemon(checked_profile(None))
    with pytest.raises(ProfileError, match="camera photographs monitors of 64 texels"):
        daemon.start_session(str(path))
    assert daemon.status()["state"] == "idle"
