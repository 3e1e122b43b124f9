"""The driver registry: entry points, protocol conformance, and opening a whole rig at once."""

from __future__ import annotations

import importlib
import importlib.metadata
import logging

import pytest

from drivers import registry
from drivers.registry import KINDS, DriverContext, RigDevices, available_drivers, create_device, open_rig
from drivers.virtual.devices import VirtualWorld
from envmatte.errors import DeviceError, DevicesUnavailable, DriverNotFound, UsageError
from rigd.profile import RigProfile

TINY_CAMERA = {"scene": "glass-sphere", "resolution": 16, "spp": 2, "noise": 0.0}

#: Settings that let each registered driver be built in a test (construction does no I/O).
#: A driver not listed is built with empty settings.
EXAMPLE_SETTINGS = {
    ("camera", "virtual"): TINY_CAMERA,
    ("display", "virtual"): {"monitor": {"role": "back"}},
    ("display", "glfw"): {"monitor": {"role": "back", "resolution": (64, 64), "position": (0, 0)}},
}


def _profile(**overrides) -> RigProfile:
    """A tiny all-virtual rig: back and left monitors, camera, stage and operator."""
    data = {
        "name": "test-rig",
        "monitors": [
            {"role": "back", "driver": "virtual", "resolution": [16, 16]},
            {"role": "left", "driver": "virtual", "resolution": [16, 16]},
        ],
        "camera": {"driver": "virtual", "settings": dict(TINY_CAMERA)},
        "patterns": {"resolution": 16},
        "stage": {"driver": "virtual", "depths_mm": [0.0, 10.0]},
        "button": {"driver": "virtual"},
    }
    data.update(overrides)
    return RigProfile.model_validate(data)


class _FakeEntryPoint:
    """Quacks like importlib.metadata.EntryPoint: name, value, load()."""

    def __init__(self, name, value, target=None, error=None):
        self.name, self.value, self._target, self._error = name, value, target, error

    def load(self):
        if self._error is not None:
            raise self._error
        return self._target


# --- entry points -----------------------------------------------------------


@pytest.mark.parametrize("kind", list(KINDS))
def test_virtual_drivers_are_found_through_the_installed_entry_points(kind):
    group = KINDS[kind][0]
    installed = {ep.name: ep.value for ep in importlib.metadata.entry_points(group=group)}
    assert installed.get("virtual", "").startswith("drivers.virtual.devices:"), (
        f"no 'virtual' entry point in {group}; re-run `pip install -e .`"
    )
    assert available_drivers(kind) == sorted(installed)


def _registered_drivers():
    return [(kind, name) for kind in KINDS for name in available_drivers(kind)]


@pytest.mark.parametrize("kind, driver", _registered_drivers())
def test_every_registered_driver_satisfies_its_protocol(kind, driver):
    context = DriverContext(rig="conformance")
    # Virtual peers need the world a virtual camera defines; harmless for others.
    if (kind, driver) != ("camera", "virtual"):
        create_device("camera", "virtual", "camera", TINY_CAMERA, context)
    device = create_device(kind, driver, f"test {kind}", EXAMPLE_SETTINGS.get((kind, driver), {}), context)
    assert isinstance(device, KINDS[kind][1])
    assert device.name == f"test {kind}"
    device.close()  # idempotent, and legal before open


#: The settings model of every shipped driver, by the module that defines it.
SHIPPED_MODELS = {
    ("camera", "virtual"): "drivers.virtual.devices:CameraSettings",
    ("camera", "ptp"): "drivers.ptp.camera:PTPSettings",
    ("camera", "ptp-emulated"): "drivers.ptp.emulator:EmulatedPTPSettings",
    ("display", "virtual"): "drivers.virtual.devices:DisplaySettings",
    ("display", "glfw"): "drivers.glfw.settings:GlfwDisplaySettings",
    ("stage", "virtual"): "drivers.virtual.devices:StageSettings",
    ("stage", "grbl"): "drivers.grbl.stage:GrblSettings",
    ("button", "virtual"): "drivers.virtual.devices:OperatorSettings",
    ("button", "hid"): "drivers.hid.button:HidButtonSettings",
}


def test_every_shipped_driver_is_registered():
    assert set(SHIPPED_MODELS) <= set(_registered_drivers())


@pytest.mark.parametrize("kind, driver", sorted(SHIPPED_MODELS))
def test_every_shipped_driver_publishes_the_model_its_factory_validates_with(kind, driver):
    model = registry.settings_model(kind, driver)
    module, name = SHIPPED_MODELS[kind, driver].split(":")
    assert model is getattr(importlib.import_module(module), name)
    assert model.model_config["extra"] == "forbid"
    # The factory refuses what the model refuses: a key the model lacks.
    settings = {**EXAMPLE_SETTINGS.get((kind, driver), {}), "no_such_setting": 1}
    context = DriverContext(rig="models")
    create_device("camera", "virtual", "camera", TINY_CAMERA, context)
    with pytest.raises(DeviceError, match="unknown setting 'no_such_setting'"):
        create_device(kind, driver, f"test {kind}", settings, context)


def test_a_driver_that_publishes_no_model_has_none_and_an_unknown_one_gets_a_suggestion(monkeypatch):
    monkeypatch.setattr(registry, "_entry_points", lambda group: [_FakeEntryPoint("lamp", "m:f", lambda *a: None)])
    assert registry.settings_model("button", "lamp") is None
    with pytest.raises(DriverNotFound, match=r"no button driver named 'lmap' is installed \(did you mean 'lamp'\?"):
        registry.settings_model("button", "lmap", "button")


def test_an_unknown_driver_names_the_kind_the_driver_and_those_installed():
    with pytest.raises(DriverNotFound) as info:
        create_device("camera", "nikon-z9", "camera", {}, DriverContext())
    message = str(info.value)
    assert info.value.device == "camera"
    assert "camera driver" in message and "'nikon-z9'" in message and "virtual" in message


def test_an_unknown_kind_is_a_usage_error():
    with pytest.raises(UsageError, match="kinds are camera, display, stage, button"):
        available_drivers("projector")


def test_a_driver_that_cannot_be_imported_says_so(monkeypatch):
    broken = _FakeEntryPoint("ptp", "labdrivers.ptp:create", error=ModuleNotFoundError("No module named 'usb'"))
    monkeypatch.setattr(registry, "_entry_points", lambda group: [broken])
    with pytest.raises(DeviceError, match=r"'ptp' \(labdrivers.ptp:create\) cannot be loaded.*usb.*reinstall"):
        create_device("camera", "ptp", "camera", {}, DriverContext())


def test_two_packages_claiming_one_name_are_refused_but_a_duplicate_listing_is_not(monkeypatch):
    same = [_FakeEntryPoint("x", "a:f"), _FakeEntryPoint("x", "a:f")]
    monkeypatch.setattr(registry, "_entry_points", lambda group: same)
    assert available_drivers("stage") == ["x"]
    clash = [_FakeEntryPoint("x", "a:f"), _FakeEntryPoint("x", "b:f")]
    monkeypatch.setattr(registry, "_entry_points", lambda group: clash)
    with pytest.raises(DeviceError, match="a:f and b:f.*uninstall one"):
        available_drivers("stage")


def test_a_factory_that_makes_no_device_is_refused(monkeypatch):
    class HalfCamera:
        def __init__(self, name, settings, context):
            self.name = name

        def open(self): ...

        def close(self): ...

    monkeypatch.setattr(registry, "_entry_points", lambda group: [_FakeEntryPoint("half", "m:f", HalfCamera)])
    with pytest.raises(DeviceError, match="lacks configure, download, frame, response, trigger of the Camera protocol"):
        create_device("camera", "half", "camera", {}, DriverContext())


def test_a_factory_crash_becomes_a_device_error(monkeypatch):
    def factory(name, settings, context):
        raise OSError(19, "No such device")

    monkeypatch.setattr(registry, "_entry_points", lambda group: [_FakeEntryPoint("dead", "m:f", factory)])
    with pytest.raises(DeviceError, match="camera: the camera driver 'dead' failed to set up the device: OSError"):
        create_device("camera", "dead", "camera", {}, DriverContext())


# --- open_rig ---------------------------------------------------------------


def test_open_rig_opens_every_device_and_closes_them_once():
    with open_rig(_profile()) as rig:
        assert isinstance(rig, RigDevices)
        assert list(rig.displays) == ["back", "left"]
        assert [d.name for d in rig] == ["back monitor", "left monitor", "camera", "stage", "button"]
        assert all(d.is_open for d in rig)
        assert rig.context.rig == "test-rig"
        assert rig.displays["back"].resolution == (16, 16)
    assert not any(d.is_open for d in rig)
    rig.close()  # idempotent
    world = VirtualWorld.of(rig.context)
    assert [e[1] for e in world.events if e[2] == "close"].count("camera") == 1


def test_open_rig_without_stage_or_button():
    profile = _profile(stage=None, button=None)
    with open_rig(profile) as rig:
        assert rig.stage is None and rig.button is None
        assert [d.name for d in rig] == ["back monitor", "left monitor", "camera"]


def test_open_rig_reports_every_failure_at_once_and_closes_what_opened():
    profile = _profile(
        monitors=[
            {"role": "back", "driver": "virtual", "resolution": [16, 16]},
            {"role": "left", "driver": "virtual", "resolution": [16, 16], "settings": {"faults": {"fail_open": "HDMI cable unplugged"}}},
        ],
        camera={"driver": "virtual", "settings": {**TINY_CAMERA, "faults": {"fail_open": "no camera on USB"}}},
    )
    context = DriverContext(rig="test-rig")
    with pytest.raises(DevicesUnavailable) as info:
        open_rig(profile, context=context)
    error = info.value
    assert set(error.failures) == {"left monitor", "camera"}
    assert "2 device(s)" in str(error)
    assert "left monitor: HDMI cable unplugged" in str(error) and "camera: no camera on USB" in str(error)
    events = VirtualWorld.of(context).events
    opened = [name for _, name, what in events if what == "open"]
    closed = [name for _, name, what in events if what == "close"]
    assert sorted(opened) == sorted(closed) == ["back monitor", "button", "stage"]


def test_open_rig_lists_setup_failures_beside_open_failures():
    profile = _profile(
        stage={"driver": "thorlabs", "depths_mm": [0.0]},
        button={"driver": "virtual", "settings": {"dleay_s": 1}},
        monitors=[
            {"role": "back", "driver": "virtual", "resolution": [16, 16], "settings": {"faults": {"fail_open": "no signal"}}}
        ],
    )
    with pytest.raises(DevicesUnavailable) as info:
        open_rig(profile)
    failures = info.value.failures
    assert set(failures) == {"back monitor", "stage", "button"}
    assert isinstance(failures["stage"], DriverNotFound)
    assert "dleay_s" in str(failures["button"])


def test_a_display_setting_named_monitor_is_refused():
    profile = _profile(monitors=[{"role": "back", "driver": "virtual", "resolution": [16, 16], "settings": {"monitor": 1}}])
    with pytest.raises(DevicesUnavailable, match="back monitor: its settings use the key 'monitor'"):
        open_rig(profile)


def test_closing_continues_past_a_failing_device_and_names_it():
    class Sticky:
        def __init__(self, name, fail):
            self.name, self.fail, self.closed = name, fail, False

        def close(self):
            self.closed = True
            if self.fail:
                raise OSError("device busy")

    back, camera = Sticky("back monitor", False), Sticky("camera", True)
    rig = RigDevices(displays={"back": back}, camera=camera)
    with pytest.raises(DeviceError, match="camera: device busy"):
        rig.close()
    assert back.closed and camera.closed


def test_a_close_failure_does_not_hide_the_error_that_ended_the_session(caplog):
    class Sticky:
        name = "camera"

        def close(self):
            raise DeviceError("camera", "device busy")

    rig = RigDevices(displays={}, camera=Sticky())
    with caplog.at_level(logging.WARNING, logger="drivers.registry"):
        with pytest.raises(KeyError):
            with rig:
                raise KeyError("the session's own error")
    assert "device busy" in caplog.text
