"""The virtual rig behind the device protocols: physics, timing, threads and injected faults."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from drivers.registry import DriverContext, create_device
from drivers.virtual.camera import VirtualCamera
from drivers.virtual.devices import VirtualWorld
from drivers.virtual.rig import VirtualRig
from envmatte.errors import DeviceError, DeviceTimeout
from extraction.patterns import PatternSequence

N = 16
CAMERA = {"scene": "glass-sphere", "resolution": N, "spp": 2, "noise": 0.002, "gamma": 2.2, "seed": 5}
SEQUENCE = PatternSequence(N, levels=2)
TIMEOUT = 5.0
SHORT = 0.05  # the timeout of calls that are meant to time out: they wait it out


class Rig:
    """Virtual devices of one context, built through the registry."""

    def __init__(self, camera=None, faces=("back", "left"), display=None, stage=None, button=None):
        self.context = DriverContext(rig="test")
        self.displays = {
            face: create_device("display", "virtual", f"{face} monitor", {**(display or {}), "monitor": {"role": face}}, self.context)
            for face in faces
        }
        self.camera = create_device("camera", "virtual", "camera", {**CAMERA, **(camera or {})}, self.context)
        self.stage = create_device("stage", "virtual", "stage", stage or {}, self.context)
        self.button = create_device("button", "virtual", "button", button or {}, self.context)
        self.world = VirtualWorld.of(self.context)

    def open(self):
        for device in self.devices:
            device.open()
        return self

    @property
    def devices(self):
        return [*self.displays.values(), self.camera, self.stage, self.button]

    def shoot(self, timeout=TIMEOUT):
        return self.camera.download(self.camera.trigger(timeout=timeout), timeout=timeout)


def _direct_rig(faces=("back", "left"), **camera) -> VirtualRig:
    """What the devices should be equivalent to: VirtualRig called directly."""
    s = {**CAMERA, **camera}
    sensor = VirtualCamera(noise=s["noise"], gamma=s["gamma"], seed=s["seed"])
    return VirtualRig(s["scene"], resolution=N, texture_resolution=N, spp=s["spp"], faces=faces, camera=sensor, seed=s["seed"])


def _solid(value):
    return np.full((N, N, 3), value, np.float32)


# --- equivalence with VirtualRig --------------------------------------------


def test_a_session_on_the_devices_stores_what_virtual_rig_photographs():
    # Noiseless: the devices draw noise per photograph (see the retake test), VirtualRig in sequence.
    rig = Rig(camera={"noise": 0.0}).open()
    direct = _direct_rig(noise=0.0)
    got, want = [], []
    # Reference pass on the backdrop, then the operator places the object, then every face.
    for pattern in SEQUENCE:
        rig.displays["back"].show(SEQUENCE.render(pattern))
        got.append(rig.shoot())
        want.append(direct.photograph({"back": SEQUENCE.render(pattern)}, with_object=False))
    assert rig.button.wait_confirm("place the object", object_present=True, timeout=TIMEOUT)
    for face in ("back", "left"):
        for other in rig.displays.values():
            other.blank()
        for pattern in SEQUENCE:
            rig.displays[face].show(SEQUENCE.render(pattern))
            got.append(rig.shoot())
            want.append(direct.photograph({face: SEQUENCE.render(pattern)}, with_object=True))
    assert len(got) == 3 * len(SEQUENCE)
    for g, w in zip(got, want):
        assert g.dtype == np.uint16 and g.shape == (N, N, 3)
        np.testing.assert_array_equal(g, w)
    assert rig.camera.response == direct.camera.response == {"kind": "gamma", "gamma": 2.2, "white": 65535}


def test_the_photograph_is_what_was_shown_at_trigger_time_not_at_download_time():
    rig = Rig(camera={"noise": 0.0}).open()
    direct = _direct_rig(noise=0.0)
    a, b = SEQUENCE.render("stripe-x-3"), SEQUENCE.render("stripe-y-3")
    back = rig.displays["back"]
    back.show(a)
    exposure = rig.camera.trigger(timeout=TIMEOUT)
    back.show(b)
    photo = rig.camera.download(exposure, timeout=TIMEOUT)
    np.testing.assert_array_equal(photo, direct.photograph({"back": a}, with_object=False))
    assert not np.array_equal(photo, direct.photograph({"back": b}, with_object=False))
    assert exposure.meta["lit"] == ("back",) and exposure.meta["object_present"] is False


def test_the_display_keeps_its_own_copy_of_the_image():
    rig = Rig(camera={"noise": 0.0}).open()
    image = _solid(1.0)
    rig.displays["back"].show(image)
    image[:] = 0.0  # the engine reuses its buffer for the next pattern
    np.testing.assert_array_equal(rig.shoot(), _direct_rig(noise=0.0).photograph({"back": _solid(1.0)}, with_object=False))


def test_downloading_in_a_worker_while_showing_the_next_frame_matches_sequential_capture():
    patterns = [SEQUENCE.render(p) for p in SEQUENCE]
    settings = {"download_s": 0.02, "exposure_s": 0.005}
    sequential = Rig(camera=settings).open()
    expected = []
    for image in patterns:
        sequential.displays["back"].show(image)
        expected.append(sequential.shoot())

    rig = Rig(camera=settings, display={"show_s": 0.01}).open()
    with ThreadPoolExecutor(max_workers=1) as pool:
        futures = []
        for image in patterns:
            rig.displays["back"].show(image)  # overlaps the download of the previous frame
            exposure = rig.camera.trigger(timeout=TIMEOUT)
            futures.append(pool.submit(rig.camera.download, exposure, timeout=TIMEOUT))
        photos = [f.result() for f in futures]
    for got, want in zip(photos, expected):
        np.testing.assert_array_equal(got, want)


def test_an_exposure_downloads_once():
    rig = Rig().open()
    exposure = rig.camera.trigger(timeout=TIMEOUT)
    rig.camera.download(exposure, timeout=TIMEOUT)
    with pytest.raises(DeviceError, match="holds no exposure 0.*downloaded already"):
        rig.camera.download(exposure, timeout=TIMEOUT)


# --- the operator -----------------------------------------------------------


def test_the_operator_places_and_removes_the_object_as_asked():
    rig = Rig(camera={"noise": 0.0}).open()
    rig.displays["back"].show(_solid(1.0))
    empty = rig.shoot()
    assert rig.button.wait_confirm("place the object", object_present=True, timeout=TIMEOUT) is True
    assert rig.world.object_present
    with_object = rig.shoot()
    assert not np.array_equal(empty, with_object)
    assert rig.button.wait_confirm("remove the object", object_present=False, timeout=TIMEOUT) is True
    assert not rig.world.object_present
    np.testing.assert_array_equal(rig.shoot(), empty)
    assert rig.button.messages == ["place the object", "remove the object"]


def test_an_operator_who_never_confirms_times_out_and_leaves_the_rig_alone():
    rig = Rig(button={"confirm": False}).open()
    start = time.monotonic()
    assert rig.button.wait_confirm("place the object", object_present=True, timeout=SHORT) is False
    assert time.monotonic() - start >= SHORT
    assert not rig.world.object_present


def test_an_operator_slower_than_the_timeout_does_not_confirm():
    rig = Rig(button={"delay_s": 1.0}).open()
    assert rig.button.wait_confirm("place it", object_present=True, timeout=SHORT) is False
    assert not rig.world.object_present


# --- latencies --------------------------------------------------------------


def _elapsed(call):
    start = time.monotonic()
    result = call()
    return time.monotonic() - start, result


def test_configured_latencies_are_slept():
    rig = Rig(
        camera={"trigger_s": 0.02, "exposure_s": 0.03, "download_s": 0.04},
        display={"show_s": 0.02},
        stage={"speed_mm_s": 200.0},
        button={"delay_s": 0.03},
    ).open()
    took, _ = _elapsed(lambda: rig.displays["back"].show(_solid(0.5)))
    assert took >= 0.02
    took, _ = _elapsed(lambda: rig.displays["back"].blank())
    assert took >= 0.02
    took, exposure = _elapsed(lambda: rig.camera.trigger(timeout=TIMEOUT))
    assert took >= 0.05
    took, _ = _elapsed(lambda: rig.camera.download(exposure, timeout=TIMEOUT))
    assert took >= 0.04
    took, _ = _elapsed(lambda: rig.stage.move_to(10.0, timeout=TIMEOUT))
    assert took >= 10.0 / 200.0 and rig.stage.position() == 10.0
    took, _ = _elapsed(lambda: rig.button.wait_confirm("go", object_present=True, timeout=TIMEOUT))
    assert took >= 0.03


def test_latencies_longer_than_the_timeout_time_out():
    rig = Rig(camera={"exposure_s": 1.0, "download_s": 1.0}).open()
    with pytest.raises(DeviceTimeout, match="exceeds the timeout"):
        rig.camera.trigger(timeout=SHORT)
    rig.camera.configure({"exposure_s": 0.0})
    exposure = rig.camera.trigger(timeout=SHORT)
    with pytest.raises(DeviceTimeout, match="download_s"):
        rig.camera.download(exposure, timeout=SHORT)


# --- faults -----------------------------------------------------------------


def test_timeout_on_times_out_that_trigger_only_and_a_retry_succeeds():
    rig = Rig(camera={"faults": {"timeout_on": [1]}}).open()
    assert rig.camera.trigger(timeout=TIMEOUT).handle == 0
    took, _ = _elapsed(lambda: pytest.raises(DeviceTimeout, rig.camera.trigger, timeout=SHORT))
    assert took >= SHORT
    retry = rig.camera.trigger(timeout=TIMEOUT)
    assert retry.handle == 2  # every call counts
    assert rig.camera.download(retry, timeout=TIMEOUT).shape == (N, N, 3)


def test_corrupt_on_downloads_a_truncated_frame():
    rig = Rig(camera={"faults": {"corrupt_on": [0]}}).open()
    bad = rig.camera.trigger(timeout=TIMEOUT)
    photo = rig.camera.download(bad, timeout=TIMEOUT)
    assert photo.shape == (N // 2, N, 3) and photo.dtype == np.uint16
    assert tuple(bad.meta["shape"]) == (N, N, 3)  # what the store compares against
    assert rig.shoot().shape == (N, N, 3)


def test_hang_after_stops_answering_until_the_camera_is_reopened():
    rig = Rig(camera={"faults": {"hang_after": 2}}).open()
    rig.shoot()
    held = rig.camera.trigger(timeout=TIMEOUT)  # trigger 1: the last one answered
    for _ in range(2):
        with pytest.raises(DeviceTimeout, match="stopped answering"):
            rig.camera.trigger(timeout=SHORT)
    with pytest.raises(DeviceTimeout, match="stopped answering"):
        rig.camera.download(held, timeout=SHORT)
    rig.camera.close()
    rig.camera.open()  # a power cycle
    assert rig.shoot().shape == (N, N, 3)


@pytest.mark.parametrize("device", ["camera", "display", "stage", "button"])
def test_fail_open_raises_the_configured_message(device):
    faults = {"faults": {"fail_open": "unplugged"}}
    rig = Rig(**{device: faults})
    target = rig.displays["back"] if device == "display" else getattr(rig, device)
    with pytest.raises(DeviceError, match="unplugged") as info:
        target.open()
    assert info.value.device == target.name
    assert not target.is_open


# --- the displays -----------------------------------------------------------


def test_the_display_checks_the_image_it_is_given():
    back = Rig().open().displays["back"]
    assert back.resolution == (N, N)
    with pytest.raises(DeviceError, match=r"shape \(32, 32, 3\).*16x16 texels.*patterns.resolution"):
        back.show(np.zeros((32, 32, 3), np.float32))
    with pytest.raises(DeviceError, match="float linear RGB.*uint8"):
        back.show(np.zeros((N, N, 3), np.uint8))
    with pytest.raises(DeviceError, match=r"\[0, 1\]"):
        back.show(_solid(2.0))
    with pytest.raises(DeviceError, match=r"\[0, 1\]"):
        back.show(_solid(np.nan))


def test_devices_refuse_work_before_open():
    rig = Rig()
    with pytest.raises(DeviceError, match="not open"):
        rig.displays["back"].show(_solid(0.5))
    with pytest.raises(DeviceError, match="not open"):
        rig.camera.trigger(timeout=TIMEOUT)


def test_a_virtual_display_needs_the_virtual_camera():
    context = DriverContext()
    display = create_device("display", "virtual", "back", {}, context)  # by hand: the name is the face
    assert display.face == "back"
    with pytest.raises(DeviceError, match="needs the virtual camera"):
        display.open()


def test_the_virtual_rig_has_only_its_three_faces_each_once():
    context = DriverContext()
    with pytest.raises(DeviceError, match="monitors back, left, right, not 'top'"):
        create_device("display", "virtual", "top monitor", {"monitor": {"role": "top"}}, context)
    create_device("display", "virtual", "back monitor", {"monitor": {"role": "back"}}, context)
    with pytest.raises(DeviceError, match="already driven"):
        create_device("display", "virtual", "another", {"monitor": {"role": "back"}}, context)


def test_a_display_created_after_the_camera_opened_is_refused():
    rig = Rig(faces=("back",)).open()
    with pytest.raises(DeviceError, match="create every device before opening any"):
        create_device("display", "virtual", "left monitor", {"monitor": {"role": "left"}}, rig.context)


def test_the_rig_traces_only_the_faces_it_has():
    rig = Rig(faces=("back", "right")).open()
    assert rig.world.rig.faces == ("back", "right")


# --- settings ---------------------------------------------------------------


def test_misspelt_or_bad_settings_are_named():
    with pytest.raises(DeviceError, match="spp_per_pixel.*known settings: scene, resolution"):
        create_device("camera", "virtual", "camera", {"spp_per_pixel": 4}, DriverContext())
    with pytest.raises(DeviceError, match="unknown scene 'teapot'"):
        create_device("camera", "virtual", "camera", {"scene": "teapot"}, DriverContext())
    with pytest.raises(DeviceError, match="faults.hang_afterr"):
        create_device("camera", "virtual", "camera", {"faults": {"hang_afterr": 3}}, DriverContext())
    with pytest.raises(DeviceError, match="start_mm 500.0 lies outside the soft limits"):
        create_device("stage", "virtual", "stage", {"start_mm": 500}, DriverContext())


def test_one_virtual_camera_per_rig():
    context = DriverContext()
    create_device("camera", "virtual", "camera", CAMERA, context)
    with pytest.raises(DeviceError, match="already has a virtual camera"):
        create_device("camera", "virtual", "camera 2", CAMERA, context)


def test_configure_changes_exposure_but_not_the_world():
    rig = Rig(camera={"noise": 0.0}).open()
    rig.displays["back"].show(_solid(0.5))
    before = rig.shoot()
    rig.camera.configure(dict(CAMERA, noise=0.0))  # the profile's own settings again: nothing changes
    np.testing.assert_array_equal(rig.shoot(), before)
    rig.camera.configure({"exposure": 0.5})
    assert rig.shoot().mean() < before.mean()
    with pytest.raises(DeviceError, match="cannot change scene"):
        rig.camera.configure({"scene": "mirror"})
    with pytest.raises(DeviceError, match="iso"):
        rig.camera.configure({"iso": 100})


# --- the stage --------------------------------------------------------------


def test_the_stage_moves_within_its_soft_limits():
    rig = Rig(stage={"min_mm": 0, "max_mm": 50, "start_mm": 20, "home_mm": 0, "speed_mm_s": 1000}).open()
    stage = rig.stage
    assert stage.position() == 20.0
    stage.move_to(35.0, timeout=TIMEOUT)
    assert stage.position() == 35.0
    with pytest.raises(DeviceError, match=r"60.0 mm lies outside the soft limits \[0.0, 50.0\]"):
        stage.move_to(60.0, timeout=TIMEOUT)
    assert stage.position() == 35.0
    stage.home(timeout=TIMEOUT)
    assert stage.position() == 0.0 and stage.homed


def test_a_stage_that_must_be_homed_refuses_to_move_before():
    stage = Rig(stage={"require_home": True, "speed_mm_s": 1000}).open().stage
    with pytest.raises(DeviceError, match="home"):
        stage.move_to(5.0, timeout=TIMEOUT)
    stage.home(timeout=TIMEOUT)
    stage.move_to(5.0, timeout=TIMEOUT)
    assert stage.position() == 5.0


def test_a_move_longer_than_its_timeout_stops_partway():
    stage = Rig(stage={"speed_mm_s": 100.0}).open().stage
    with pytest.raises(DeviceTimeout, match="stopped at"):
        stage.move_to(100.0, timeout=SHORT)  # would take 1 s
    assert 0.0 < stage.position() < 100.0


def test_the_position_is_readable_while_the_stage_moves():
    stage = Rig(stage={"speed_mm_s": 200.0}).open().stage
    mover = threading.Thread(target=stage.move_to, args=(100.0,), kwargs={"timeout": TIMEOUT})
    mover.start()
    deadline = time.monotonic() + 0.3  # the move takes 0.5 s
    while stage.position() == 0.0 and time.monotonic() < deadline:
        time.sleep(0.005)
    midway = stage.position()
    mover.join()
    assert 0.0 < midway < 100.0 and stage.position() == 100.0


def test_a_retaken_frame_is_the_same_frame_byte_for_byte():
    """Noise is drawn per photograph, so retries and resumes reproduce a session exactly."""
    from drivers.registry import open_rig
    from rigd.profile import RigProfile

    profile = RigProfile.model_validate(
        {
            "name": "t",
            "monitors": [{"role": "back", "driver": "virtual", "resolution": [16, 16]}],
            "camera": {"driver": "virtual", "settings": {"resolution": 16, "spp": 2, "noise": 0.01}},
            "patterns": {"resolution": 16},
        }
    )
    from extraction.patterns import PatternSequence

    seq = PatternSequence(16)
    with open_rig(profile) as rig:
        shots = {}
        for name in ("solid-0", "stripe-x-2", "solid-0"):
            rig.displays["back"].show(seq.render(name))
            image = rig.camera.download(rig.camera.trigger(timeout=5), timeout=5)
            shots.setdefault(name, []).append(image)
    first, again = shots["solid-0"]
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, shots["stripe-x-2"][0])
    assert first.std() > 0  # the noise is there, just reproducible
