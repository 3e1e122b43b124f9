"""Exposure through the driver on standard, Canon EOS and Nikon bodies: nearest allowed values, read back, reported."""

from __future__ import annotations

import pytest

from drivers.ptp.codes import Op, Prop
from drivers.ptp.errors import PTPSettingError
from drivers.ptp.parser import Range, pack_eos_prop_value
from drivers.ptp.props import choose
from drivers.ptp.vendors import EOS_APERTURE, EOS_ISO, EOS_SHUTTER, STANDARD_CODECS

EOS_SHUTTER_S, EOS_ISO_SPEED = Prop.CANON_EOS_ShutterSpeed, Prop.CANON_EOS_ISOSpeed
EOS_APERTURE_F = Prop.CANON_EOS_Aperture


def test_a_standard_body_takes_the_nearest_allowed_value_and_reports_it(opened):
    cam, emu = opened
    # 1/100 s (100 units) is nearer than 1/80, and ISO 200 nearer than 100, in stops
    cam.configure({"exposure_s": 0.011, "iso": 150})
    assert emu.props[Prop.ExposureTime].current == 100 and emu.props[Prop.ExposureIndex].current == 200
    assert cam.exposure_settings() == {"exposure_s": 0.01, "iso": 200, "aperture": 8.0}
    meta = cam.trigger(timeout=3).meta
    assert (meta["exposure_s"], meta["iso"], meta["aperture"]) == (0.01, 200, 8.0)


def test_a_change_made_on_the_body_is_what_the_next_capture_reports(opened):
    cam, emu = opened
    cam.configure({"exposure_s": 0.01})
    emu.props[Prop.ExposureTime].current = 400  # the technician turns the dial: the body says DevicePropChanged
    emu.emit_event(0x4006, (Prop.ExposureTime,))
    assert cam.trigger(timeout=3).meta["exposure_s"] == 0.04


def test_canon_eos_sets_vendor_codes_through_set_device_prop_value_ex(make):
    cam, emu = make(vendor="canon")
    cam.open()
    cam.configure({"exposure_s": 1 / 125, "iso": 400, "aperture": 5.6})
    # the codes of libgphoto2's tables: 1/125 = 0x70, ISO 400 = 0x58, f/5.6 = 0x30
    assert (emu.props[EOS_SHUTTER_S].current, emu.props[EOS_ISO_SPEED].current, emu.props[EOS_APERTURE_F].current) == (
        0x70,
        0x58,
        0x30,
    )
    assert emu.ops.count(Op.CANON_EOS_SetDevicePropValueEx) == 3 and Op.SetDevicePropValue not in emu.ops
    assert cam.exposure_settings() == {"exposure_s": 1 / 125, "iso": 400, "aperture": 5.6}
    cam.configure({"exposure_s": 0.03, "iso": "auto"})  # 1/30 (0x60) is nearer than 1/40 in stops
    assert emu.props[EOS_SHUTTER_S].current == 0x60 and emu.props[EOS_ISO_SPEED].current == 0x00
    meta = cam.trigger(timeout=3).meta
    assert meta["exposure_s"] == 1 / 30 and meta["iso"] is None


def test_a_change_made_on_an_eos_body_is_what_the_next_capture_reports(make):
    cam, emu = make(vendor="canon")
    cam.open()
    assert cam.trigger(timeout=3).meta["exposure_s"] == 1 / 30
    emu.props[EOS_SHUTTER_S].current = 0x70  # the dial turned: the body reports it in its next GetEvent data
    emu.eos_events.append((emu.clock(), pack_eos_prop_value(EOS_SHUTTER_S, 0x70)))
    assert cam.trigger(timeout=3).meta["exposure_s"] == 1 / 125


def test_canon_eos_refuses_what_the_body_does_not_list(make):
    cam, emu = make(vendor="canon")
    cam.open()
    words = r"cam: iso 12800 is outside what the camera allows \(100 \.\. 6400\); allowed: 100, 125, 160"
    with pytest.raises(PTPSettingError, match=words):
        cam.configure({"iso": 12800})
    with pytest.raises(PTPSettingError, match=r"aperture f/1.4 is outside .*f/2.8 .. f/22"):
        cam.configure({"aperture": 1.4})
    assert Op.CANON_EOS_SetDevicePropValueEx not in emu.ops  # refused before anything was sent


def test_eos_tables_follow_the_apex_steps():
    """Each nominal value is within a quarter stop of the APEX value of its code (eight codes a stop).

    Nominal rounding stays under that (the half stop 0x44 is "0.3" for 0.35 s); a wrong code is a third off.
    """
    import math

    def stops(code):
        return code // 8 + {3: 1 / 3, 4: 1 / 2, 5: 2 / 3}[code % 8] if code % 8 else code // 8

    for code, seconds in EOS_SHUTTER.items():
        assert abs(math.log2(seconds) - (7 - stops(code))) < 0.25, hex(code)
    for code, iso in EOS_ISO.items():
        assert abs(math.log2(iso / 100) - (stops(code) - 9)) < 0.25, hex(code)
    for code, f in EOS_APERTURE.items():
        assert abs(2 * math.log2(f) - (stops(code) - 1)) < 0.25, hex(code)


def test_nikon_sets_the_shutter_as_a_fraction(make):
    cam, emu = make(vendor="nikon")
    cam.open()
    cam.configure({"exposure_s": 1 / 250, "iso": 800})
    assert emu.props[Prop.NIKON_ExposureTime].current == (1 << 16 | 250)
    assert emu.props[Prop.ExposureTime].current == 40 and emu.props[Prop.ExposureIndex].current == 800
    assert cam.exposure_settings()["exposure_s"] == 1 / 250
    cam.configure({"shutter": "0.3"})  # Nikon writes 0.3 s as 3/10
    assert emu.props[Prop.NIKON_ExposureTime].current == (3 << 16 | 10)
    with pytest.raises(PTPSettingError, match=r"exposure_s 3600s is outside what the camera allows \(1/4000 \.\. 30s\)"):
        cam.configure({"exposure_s": 3600})  # bulb (0xFFFFFFFF) is in the list but is no exposure time


def test_nikon_without_its_vendor_property_uses_the_standard_one_without_bulb(make):
    cam, emu = make(vendor="nikon")
    del emu.props[Prop.NIKON_ExposureTime]
    cam.open()
    cam.configure({"exposure_s": 30})
    assert emu.props[Prop.ExposureTime].current == 300000
    assert cam.exposure_settings()["exposure_s"] == 30.0


def test_a_body_without_the_property_is_refused_by_name(make):
    cam, emu = make()
    del emu.props[Prop.FNumber]
    cam.open()
    words = "cam: the camera does not offer f_number over PTP.*offers: exposure_s, iso"
    with pytest.raises(PTPSettingError, match=words):
        cam.configure({"f_number": 8})


@pytest.mark.parametrize("vendor", [None, "canon", "nikon"])
def test_an_exposure_bracket_scales_the_photographs(make, vendor):
    cam, emu = make(image_format="png16", vendor=vendor)
    cam.open()
    cam.configure({"iso": 100})
    means, reported = [], []
    for seconds in (1 / 250, 1 / 125, 1 / 60):
        cam.configure({"exposure_s": seconds})
        exposure = cam.trigger(timeout=3)
        reported.append(exposure.meta["exposure_s"])
        means.append(cam.download(exposure, timeout=3).astype(float).mean())
    assert reported[0] < reported[1] < reported[2]
    # the nominal values reported (1/125) and an EOS body's APEX exposure (2^-7 s) are a few % apart
    for k in (1, 2):
        assert means[k] / means[0] == pytest.approx(reported[k] / reported[0], rel=0.08)


@pytest.mark.parametrize(
    "key, value, form, raw",
    [
        ("iso", 160, Range(100, 6400, 100), 200),  # on the range's steps
        ("iso", 6500, Range(100, 6400, 100), 6400),  # within 4 % of the end: the end
        ("exposure_s", "1/30", Range(1, 300000, 1), 333),  # 0.1 ms units
        ("exposure_s", 0.5, None, 5000),  # no form: whatever the unit gives
        ("iso", "auto", (100, 200, 0xFFFF), 0xFFFF),
        ("aperture", 6, (400, 560, 800), 560),  # f/6 is nearer f/5.6 than f/8 in stops
    ],
)
def test_choose_on_ranges_and_lists(key, value, form, raw):
    codec = {c.key: c for c in STANDARD_CODECS}[key]
    assert choose("cam", codec, value, form) == raw


@pytest.mark.parametrize(
    "key, value, form, words",
    [
        ("iso", 50, Range(100, 6400, 100), r"iso 50 is outside what the camera allows: 100 \.\. 6400"),
        ("iso", "auto", (100, 200), "offers no automatic ISO"),
        ("exposure_s", 1, (0xFFFFFFFF,), "offers no exposure_s values that are numbers"),
    ],
)
def test_choose_refuses(key, value, form, words):
    codec = {c.key: c for c in STANDARD_CODECS}[key]
    with pytest.raises(PTPSettingError, match=words):
        choose("cam", codec, value, form)
