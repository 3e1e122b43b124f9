"""Vendor extensions: chosen from DeviceInfo, Canon EOS remote release with GetEvent polling, Nikon DeviceReady."""

from __future__ import annotations

import io

import pytest

from drivers.ptp.codes import Op, Vendor
from drivers.ptp.errors import PTPSettingError
from drivers.ptp.parser import DeviceInfo
from drivers.ptp.vendors import CanonEOS, Nikon, VendorPlugin, effective_vendor, select


def test_canon_eos_captures_by_remote_release_and_get_event(make):
    cam, emu = make(vendor="canon")
    cam.open()
    assert cam.plugin.name == "canon-eos" and cam.device_info.vendor_extension_id == Vendor.CANON
    assert Op.CANON_EOS_SetRemoteMode in emu.ops and Op.CANON_EOS_SetEventMode in emu.ops
    for _ in range(2):
        exposure = cam.trigger(timeout=3)
        buf = io.BytesIO()
        cam.download_to(exposure, buf, timeout=3)
        assert buf.getvalue() == emu.stored(exposure.handle)
    assert Op.InitiateCapture not in emu.ops
    assert emu.ops.count(Op.CANON_EOS_RemoteReleaseOn) == 2 and emu.ops.count(Op.CANON_EOS_RemoteReleaseOff) == 2
    assert emu.ops.count(Op.CANON_EOS_GetEvent) >= 4
    assert not emu.events  # EOS bodies send nothing on the interrupt pipe


def test_nikon_polls_device_ready_until_the_body_is_free(make, ptplog):
    cam, emu = make(vendor="nikon", capture_delay_s=0.1)
    cam.open()
    assert cam.plugin.name == "nikon"
    exposure = cam.trigger(timeout=3)
    assert emu.ops.count(Op.NIKON_Capture) == 1 and Op.InitiateCapture not in emu.ops
    assert emu.ops.count(Op.NIKON_DeviceReady) >= 2  # busy at least once, then OK
    assert "DeviceBusy, retry" not in ptplog.text  # DeviceReady's busy answers are the poll, not a fault
    assert cam.download(exposure, timeout=3).shape == (32, 32, 3)


def test_a_forced_standard_plugin_on_an_eos_body_still_finds_the_picture(make, ptplog):
    cam, emu = make({"vendor": "standard"}, vendor="canon")
    cam.open()
    assert cam.plugin.name == "standard"
    exposure = cam.trigger(timeout=0.6)  # no interrupt events from EOS: the handle diff finds it
    assert exposure.meta["filename"].startswith("IMG_")
    assert "found the picture by diffing object handles" in ptplog.text


def test_plugin_selection():
    canon = DeviceInfo(vendor_extension_id=Vendor.CANON, operations=(Op.CANON_EOS_GetEvent, Op.CANON_EOS_RemoteRelease))
    nikon_as_mtp = DeviceInfo(vendor_extension_id=Vendor.MICROSOFT, manufacturer="Nikon Corporation", operations=(Op.NIKON_DeviceReady,))
    old_canon = DeviceInfo(vendor_extension_id=Vendor.CANON, operations=(Op.InitiateCapture,))
    assert isinstance(select(canon, "auto", "cam"), CanonEOS)
    assert effective_vendor(nikon_as_mtp) == Vendor.NIKON and isinstance(select(nikon_as_mtp, "auto", "cam"), Nikon)
    assert type(select(old_canon, "auto", "cam")) is VendorPlugin
    assert type(select(canon, "standard", "cam")) is VendorPlugin
    with pytest.raises(PTPSettingError, match="vendor = 'sony'"):
        select(canon, "sony", "cam")
