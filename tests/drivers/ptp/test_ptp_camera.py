"""The PTP camera driver against the emulated camera, all the way through pyusb."""

from __future__ import annotations

import io
import threading
import time

import numpy as np
import pytest
import usb.core
import usb.util

from drivers.protocols import Camera, Exposure
from drivers.ptp import PTPCamera, create_camera
from drivers.ptp.codes import Event, Format, Op, Prop, Vendor
from drivers.ptp import emulator
from drivers.ptp.emulator import EMULATED_PRODUCT, EMULATED_VENDOR, EmulatedBackend, EmulatedCamera, EmulatedPTPCamera
from drivers.ptp.errors import PTPError, PTPSettingError, PTPTimeout, PTPTransportError
from drivers.ptp.transport import USBTransport
from envmatte.images import decode_image


def test_the_driver_is_a_camera_and_builds_without_io(rig):
    emu = EmulatedCamera(rig=rig)
    cam = create_camera("cam", {"iso": 200}, {"usb_backend": EmulatedBackend(emu)})
    assert isinstance(cam, PTPCamera) and isinstance(cam, Camera)
    assert emu.ops == []  # nothing sent before open()
    with pytest.raises(PTPTransportError, match="not open"):
        cam.trigger(timeout=1)


def test_the_registry_context_can_carry_the_backend(rig):
    from drivers.registry import DriverContext

    emu = EmulatedCamera(rig=rig)
    context = DriverContext(rig="test", shared={"drivers.ptp.usb_backend": EmulatedBackend(emu)})
    with create_camera("cam", {"timeout_s": 0.3}, context) as cam:
        assert cam.device_info.serial_number == emu.serial


def test_unknown_settings_are_refused_with_the_known_ones():
    with pytest.raises(PTPSettingError, match="unknown setting .isoo.*known settings: vendor_id"):
        PTPCamera("cam", {"isoo": 100})
    with pytest.raises(PTPSettingError, match="capture_events"):
        PTPCamera("cam", {"capture_events": "sometimes"})
    with pytest.raises(PTPSettingError, match="USB id"):
        PTPCamera("cam", {"vendor_id": "canon"})


def test_pyusb_sees_the_emulated_camera_as_a_still_image_device(rig):
    backend = EmulatedBackend(EmulatedCamera(rig=rig))
    dev = usb.core.find(backend=backend, idVendor=EMULATED_VENDOR, idProduct=EMULATED_PRODUCT)
    assert dev is not None and dev.serial_number == "EMU-0001" and dev.product == "Emulated PTP camera"
    intf = dev.get_active_configuration()[(0, 0)]
    assert (intf.bInterfaceClass, intf.bInterfaceSubClass, intf.bInterfaceProtocol) == (6, 1, 1)
    kinds = sorted((usb.util.endpoint_type(e.bmAttributes), e.bEndpointAddress) for e in intf)
    assert kinds == [(usb.util.ENDPOINT_TYPE_BULK, 0x02), (usb.util.ENDPOINT_TYPE_BULK, 0x81), (usb.util.ENDPOINT_TYPE_INTR, 0x83)]
    usb.util.dispose_resources(dev)


def test_the_transport_matches_vendor_product_and_serial(rig):
    backend = EmulatedBackend(EmulatedCamera(rig=rig, serial="A"), EmulatedCamera(rig=rig, serial="B"))
    t = USBTransport("cam", serial="B", vendor_id=EMULATED_VENDOR, backend=backend)
    t.open()
    try:
        assert t.dev.serial_number == "B" and (t.ep_in, t.ep_out, t.ep_int, t.mps_in) == (0x81, 0x02, 0x83, 512)
    finally:
        t.close()
    with pytest.raises(PTPTransportError, match="no PTP camera found on USB matching serial=C.*lsusb"):
        USBTransport("cam", serial="C", backend=backend).open()
    with pytest.raises(PTPTransportError, match="product=0x0002"):
        USBTransport("cam", product_id=2, backend=backend).open()


def test_libusb_from_the_wheel_finds_no_such_camera():
    t = USBTransport("cam", vendor_id=0xF0CA, product_id=0xFFFE)
    with pytest.raises(PTPTransportError, match="no PTP camera found|libusb"):
        t.open()


def test_open_reads_the_device_info_and_opens_a_session(opened):
    cam, emu = opened
    info = cam.device_info
    assert info.model == "Emulated PTP camera" and info.manufacturer == "envmatte"
    assert info.serial_number == "EMU-0001" and info.vendor_extension_id == Vendor.NONE
    assert Op.GetObject in info.operations and Prop.ExposureIndex in info.properties
    assert emu.session_id == 1 and cam.plugin.name == "standard"
    assert cam.storage_ids == (0x00010001,)
    assert emu.ops[:3] == [Op.GetDeviceInfo, Op.OpenSession, Op.GetStorageIDs]


def test_exposure_settings_are_set_and_read_back(opened):
    cam, emu = opened
    cam.configure({"iso": "ISO 400", "shutter": "1/125", "aperture": "f/5.6"})
    assert cam.exposure_settings() == {"iso": 400, "exposure_s": 0.008, "aperture": 5.6}
    assert (emu.props[Prop.ExposureIndex].current, emu.props[Prop.ExposureTime].current, emu.props[Prop.FNumber].current) == (
        400,
        80,
        560,
    )
    cam.configure({"exposure_time": 2, "f_number": 8.0, "iso": 100})
    assert cam.exposure_settings() == {"iso": 100, "exposure_s": 2.0, "aperture": 8.0}


def test_settings_given_at_construction_are_applied_at_open(make):
    cam, emu = make({"iso": 800, "shutter": "1/30", "aperture": 11})
    cam.open()
    assert emu.props[Prop.ExposureIndex].current == 800
    assert emu.props[Prop.ExposureTime].current == 333  # 1/30 s = 333.3 units of 0.1 ms
    assert emu.props[Prop.FNumber].current == 1100


@pytest.mark.parametrize(
    "settings, words",
    [
        ({"iso": 50}, "iso 50 is outside what the camera allows \\(100 .. 6400\\); allowed: 100, 200, 400"),
        ({"exposure_s": 100}, "exposure_s 100s is outside .*1/5000 .. 30s"),
        ({"aperture": "wide"}, "not a valid aperture value"),
        ({"shutter": "-1"}, "not a valid shutter value"),
        ({"focus": "near"}, "unknown exposure setting 'focus'"),
        ({"shutter": "1/30", "exposure_s": 0.5}, "shutter and exposure_s are the same setting"),
    ],
)
def test_values_the_camera_does_not_offer_are_refused(opened, settings, words):
    cam, _ = opened
    with pytest.raises(PTPSettingError, match=words) as err:
        cam.configure(settings)
    assert err.value.device == "cam"


def test_brighter_settings_give_brighter_pictures(make):
    cam, emu = make(image_format="png16")
    cam.open()
    means = []
    for iso in (100, 200):
        cam.configure({"iso": iso, "shutter": "1/60"})
        means.append(cam.download(cam.trigger(timeout=3), timeout=3).astype(float).mean())
    assert means[1] == pytest.approx(2 * means[0], rel=0.1)


@pytest.mark.parametrize("image_format, dtype", [("jpeg", np.uint8), ("png16", np.uint16), ("tiff16", np.uint16)])
def test_a_session_of_captures_downloads_byte_exact(make, image_format, dtype):
    cam, emu = make({"delete_after_download": False}, image_format=image_format)
    cam.open()
    handles = []
    for _ in range(4):
        exposure = cam.trigger(timeout=3)
        assert isinstance(exposure, Exposure) and exposure.camera == "cam"
        assert exposure.meta["object_info"]["format"] != Format.Association  # the first capture's folder is ignored
        buf = io.BytesIO()
        n = cam.download_to(exposure, buf, timeout=3)
        assert buf.getvalue() == emu.stored(exposure.handle) and n == len(buf.getvalue())
        image = cam.download(exposure, timeout=3)
        assert image.shape == (32, 32, 3) and image.dtype == dtype
        np.testing.assert_array_equal(image, decode_image(emu.stored(exposure.handle), name="stored"))
        handles.append(exposure.handle)
    assert len(set(handles)) == 4
    assert [emu.objects[h].info.filename.split(".")[0] for h in handles] == [f"IMG_{i:04d}" for i in range(1, 5)]


def test_downloaded_objects_are_deleted_from_the_card_unless_kept(make, tmp_path):
    cam, emu = make({"download_dir": str(tmp_path)})
    cam.open()
    exposure = cam.trigger(timeout=3)
    cam.download(exposure, timeout=3)
    assert exposure.handle not in emu.objects
    kept = tmp_path / exposure.meta["filename"]
    assert kept.exists() and kept.stat().st_size == exposure.meta["size"]


def test_the_response_follows_the_setting_or_the_emulated_sensor(make, rig):
    cam, _ = make({"response": {"kind": "linear", "white": 65535}})
    assert cam.response == {"kind": "linear", "white": 65535}
    cam = emulator.create_camera("cam", {"emulate": {"image_format": "png16", "gamma": 2.2, "resolution": 16}})
    assert cam.response == {"kind": "gamma", "gamma": 2.2, "white": 65535}
    given = {"kind": "linear", "white": 65535}
    assert emulator.create_camera("cam", {"response": given, "emulate": {"gamma": 2.2}}).response == given
    assert create_camera("cam", {})._response is None and create_camera("cam", {}).response["white"] == 255


def test_the_production_driver_knows_no_emulate_setting():
    with pytest.raises(PTPSettingError, match="unknown setting.*emulate"):
        create_camera("cam", {"emulate": {"resolution": 16}})


def test_emulate_from_settings_photographs_a_scene():
    with emulator.create_camera("cam", {"emulate": {"scene": "magnifier", "resolution": 16, "image_format": "png16"}}) as cam:
        assert isinstance(cam, PTPCamera) and isinstance(cam, Camera)
        image = cam.download(cam.trigger(timeout=5), timeout=5)
        assert image.shape == (16, 16, 3) and image.dtype == np.uint16 and image.max() > 0
        cam.configure({"emulate": {"scene": "magnifier", "resolution": 16, "image_format": "png16"}, "iso": 200})
        with pytest.raises(PTPSettingError, match="cannot change emulate"):
            cam.configure({"emulate": {"scene": "mirror"}})
    with pytest.raises(PTPSettingError, match="unknown emulate option"):
        emulator.create_camera("cam", {"emulate": {"scenery": "x"}})


def test_what_the_monitors_show_is_what_is_photographed(make, rig):
    cam, emu = make(image_format="png16")
    cam.open()
    n = rig.texture_resolution
    emu.show({"back": np.zeros((n, n, 3))})
    dark = cam.download(cam.trigger(timeout=3), timeout=3).astype(float).mean()
    emu.show({"back": np.ones((n, n, 3))})
    bright = cam.download(cam.trigger(timeout=3), timeout=3).astype(float).mean()
    assert bright > 5 * dark


def test_stray_events_are_drained_before_the_next_capture(opened):
    cam, emu = opened
    old = emu.add_object(b"\xff\xd8 not really a jpeg", filename="OLD.JPG")
    emu.emit_event(Event.ObjectAdded, (old,))
    emu.emit_event(Event.CaptureComplete, (), transaction_id=1)
    time.sleep(0.1)  # the owner thread polls the interrupt endpoint while idle
    exposure = cam.trigger(timeout=3)
    assert exposure.handle != old and exposure.meta["filename"].startswith("IMG_")


def test_calls_from_many_threads_are_serialised(opened):
    cam, emu = opened
    results, errors = [], []

    def shoot():
        try:
            e = cam.trigger(timeout=5)
            results.append((e.handle, cam.download(e, timeout=5).shape))
        except PTPError as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=shoot) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert not errors and len({h for h, _ in results}) == 4


def test_a_call_that_outlasts_its_timeout_raises_device_timeout(make):
    cam, emu = make(capture_delay_s=0.5)
    cam.open()
    t0 = time.monotonic()
    with pytest.raises(PTPTimeout, match="did not finish within|no picture"):
        cam.trigger(timeout=0.1)
    assert time.monotonic() - t0 < 1.5


def test_close_is_idempotent_and_closes_the_session(opened):
    cam, emu = opened
    cam.close()
    cam.close()
    assert emu.session_id is None and emu.claimed_by is None
    assert Op.CloseSession in emu.ops
    cam.open()  # and it opens again
    assert emu.session_id is not None


def test_a_raw_only_picture_is_refused_with_what_to_change(opened):
    cam, emu = opened
    h = emu.add_object(b"II*\x00raw", filename="IMG_0001.CR2", fmt=Format.CANON_CR2)
    exposure = Exposure("cam", h, {"format": Format.CANON_CR2, "filename": "IMG_0001.CR2"})
    with pytest.raises(PTPError, match="set the camera to JPEG"):
        cam.download(exposure, timeout=2)


def test_list_objects_shows_the_card(opened):
    cam, emu = opened
    h = emu.add_object(b"abc", filename="A.JPG")
    assert cam.list_objects()[h].filename == "A.JPG"


@pytest.mark.parametrize(
    "settings, words",
    [
        ({"timeout_s": "soon"}, "timeout_s = 'soon'"),
        ({"capture_timeout_s": 0}, "positive"),
        ({"busy_retries": -1}, "busy_retries"),
        ({"response": "gamma"}, "response must be a mapping"),
        ({"emulate": {"scene": "teapot"}}, "emulate: unknown scene"),
        ({"emulate": {"image_format": "gif"}}, "emulate: image_format"),
        ({"emulate": "yes"}, "emulate = 'yes'"),
    ],
)
def test_bad_setting_values_name_the_setting(settings, words):
    with pytest.raises(PTPSettingError, match=words) as info:
        EmulatedPTPCamera("cam", settings)
    assert info.value.device == "cam"


def test_the_registry_builds_it_from_the_entry_point(monkeypatch, rig):
    """What ``ptp = "drivers.ptp:create_camera"`` in ``envmatte.cameras`` gives the registry."""
    import importlib.metadata

    from drivers import registry

    ep = importlib.metadata.EntryPoint("ptp", "drivers.ptp:create_camera", "envmatte.cameras")
    monkeypatch.setattr(registry, "_entry_points", lambda group: [ep] if group == "envmatte.cameras" else [])
    emu = EmulatedCamera(rig=rig)
    context = registry.DriverContext(rig="test", shared={"drivers.ptp.usb_backend": EmulatedBackend(emu)})
    cam = registry.create_device("camera", "ptp", "camera", {"iso": 400, "timeout_s": 0.3}, context)
    assert isinstance(cam, Camera) and registry.missing_members(cam, Camera) == []
    with cam:
        assert cam.download(cam.trigger(timeout=3), timeout=3).dtype == np.uint8
    assert emu.props[Prop.ExposureIndex].current == 400
