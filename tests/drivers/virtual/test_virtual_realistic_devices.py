"""The realistic camera behind the device settings: the virtual camera's and the emulated PTP camera's."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.ptp.emulator import create_camera, make_emulator
from drivers.ptp.errors import PTPSettingError
from drivers.registry import DriverContext, create_device
from drivers.virtual.devices import VirtualWorld
from drivers.virtual.realism import PRESETS
from drivers.virtual.rig import VirtualRig
from drivers.virtual.sensor import RealisticSensor
from envmatte.errors import DeviceError

N = 16
NOISELESS = {"camera": {"read_noise": 0.0, "shot_noise": 0.0}, "monitors": {"back": {"gamma": 2.0}}}
CAMERA = {
    "camera_model": "realistic",
    "resolution": [24, 18],
    "texture_resolution": N,
    "spp": 2,
    "seed": 5,
    "imperfections": NOISELESS,
}
TIMEOUT = 5.0


def _devices(camera=None):
    context = DriverContext(rig="test")
    back = create_device("display", "virtual", "back monitor", {"monitor": {"role": "back"}}, context)
    cam = create_device("camera", "virtual", "camera", {**CAMERA, **(camera or {})}, context)
    return context, back, cam


def test_the_realistic_camera_device_photographs_what_virtual_rig_does():
    _, back, cam = _devices()
    back.open()
    cam.open()
    assert back.resolution == (N, N)
    pattern = np.random.default_rng(0).random((N, N, 3)).astype(np.float32)
    back.show(pattern)
    photo = cam.download(cam.trigger(timeout=TIMEOUT), timeout=TIMEOUT)
    assert photo.shape == (18, 24, 3) and photo.dtype == np.uint16
    direct = VirtualRig(
        "glass-sphere", resolution=(18, 24), texture_resolution=N, spp=2, faces=("back",), seed=5,
        realism=PRESETS["realistic"].updated(NOISELESS),
    )
    np.testing.assert_array_equal(photo, direct.photograph({"back": pattern}, with_object=False))
    assert cam.response == {"kind": "gamma", "gamma": 2.2, "white": 65535}
    cam.configure({**CAMERA, "exposure": 0.5})  # the whole profile's settings may be passed back
    darker = cam.download(cam.trigger(timeout=TIMEOUT), timeout=TIMEOUT)
    assert darker.astype(float).mean() < photo.astype(float).mean()


@pytest.mark.parametrize(
    "settings, words",
    [
        ({"imperfections": {"camera": {"k7": 0.1}}}, "imperfections: camera.k7"),
        ({"imperfections": {"monitors": {"back": {"gamma": -1}}}}, "monitors.back.gamma"),
        ({"noise": 0.01}, "noise apply to camera_model: texture"),
        ({"texture_resolution": None}, "give texture_resolution"),
        ({"camera_model": "texture"}, r"resolution \[W, H\] needs camera_model: realistic"),
        ({"camera_model": "texture", "resolution": N}, "imperfections apply to camera_model: realistic"),
        ({"camera_model": "fisheye"}, "camera_model"),
    ],
)
def test_bad_realistic_settings_are_refused_by_name(settings, words):
    with pytest.raises(DeviceError, match=words):
        _devices(settings)


def test_the_emulated_ptp_camera_uses_the_same_realistic_camera():
    options = {k: v for k, v in CAMERA.items() if k != "seed"}
    alone = make_emulator(options)
    assert isinstance(alone.sensor, RealisticSensor) and alone.rig.shape == (18, 24)
    assert alone.rig.realism == PRESETS["realistic"].updated(NOISELESS)
    # In a rig with virtual monitors it configures the world from the same settings.
    context = DriverContext(rig="test")
    create_device("display", "virtual", "back monitor", {"monitor": {"role": "back"}}, context)
    in_rig = make_emulator(options, context=context)
    world = VirtualWorld.of(context)
    assert in_rig.scene is world and isinstance(world.sensor, RealisticSensor)
    assert world.settings.shape == (18, 24) and world.texture_resolution == N
    with create_camera("cam", {"emulate": {**options, "image_format": "png16"}}) as cam:
        image = cam.download(cam.trigger(timeout=TIMEOUT), timeout=TIMEOUT)
        assert image.shape == (18, 24, 3) and image.max() > 0
    with pytest.raises(PTPSettingError, match="emulate: .*noise"):
        make_emulator({**options, "noise": 0.1})
