"""Vendor extensions, one small plugin each, chosen from DeviceInfo.VendorExtensionID.

A plugin prepares the body after OpenSession (:meth:`VendorPlugin.on_open`)
and takes a picture (:meth:`VendorPlugin.capture`), returning the new
objects. The standard plugin is plain ISO 15740: InitiateCapture, then the
ObjectAdded and CaptureComplete events (with the quirk handling in
:meth:`drivers.ptp.camera.PTPCamera.wait_capture`).

* **Canon EOS** (VendorExtensionID 0x0000000B with GetEvent 0x9116): remote
  mode and event mode on after opening; a picture is RemoteReleaseOn(3) /
  RemoteReleaseOff(3) (or the older RemoteRelease 0x910F), and its object is
  announced by an ObjectAddedEx (0xC181) record in GetEvent data, which EOS
  bodies must be polled for (they send no interrupt events).
* **Nikon** (0x0000000A with DeviceReady 0x90C8): Nikon Capture 0x90C0 (or
  InitiateCapture), then DeviceReady polled until it stops answering
  DeviceBusy, then ObjectAdded (Nikon bodies send no CaptureComplete).
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

from drivers.ptp.codes import ALL, Event, Format, Op, Response, Vendor, describe
from drivers.ptp.errors import PTPResponseError, PTPSettingError, PTPTimeout
from drivers.ptp.parser import DeviceInfo, ObjectInfo, parse_eos_events, parse_eos_object_added

if TYPE_CHECKING:
    from drivers.ptp.camera import PTPCamera

log = logging.getLogger("drivers.ptp")

Found = list[tuple[int, ObjectInfo]]


def effective_vendor(info: DeviceInfo) -> int:
    """The vendor extension, correcting bodies that claim MTP/Microsoft (as libgphoto2 does)."""
    vid = info.vendor_extension_id
    if vid in (Vendor.MICROSOFT, Vendor.MTP):
        maker = info.manufacturer.lower()
        if "canon" in maker:
            return Vendor.CANON
        if "nikon" in maker:
            return Vendor.NIKON
    return vid


class VendorPlugin:
    """Plain ISO 15740 capture."""

    name = "standard"

    @staticmethod
    def matches(info: DeviceInfo) -> bool:
        return True

    def on_open(self, cam: "PTPCamera") -> None:
        return None

    def capture(self, cam: "PTPCamera", deadline: float) -> Found:
        before = cam.handles()
        cam.drain_events()
        reply = cam.session.call(Op.InitiateCapture, (0, 0), check=False)
        cam.check_capture_reply(Op.InitiateCapture, reply.code)
        return cam.wait_capture(before, cam.session.last_tid, deadline)


class CanonEOS(VendorPlugin):
    name = "canon-eos"

    @staticmethod
    def matches(info: DeviceInfo) -> bool:
        return (
            effective_vendor(info) == Vendor.CANON
            and info.supports(Op.CANON_EOS_GetEvent)
            and (info.supports(Op.CANON_EOS_RemoteReleaseOn) or info.supports(Op.CANON_EOS_RemoteRelease))
        )

    def on_open(self, cam: "PTPCamera") -> None:
        cam.session.call(Op.CANON_EOS_SetRemoteMode, (1,))
        cam.session.call(Op.CANON_EOS_SetEventMode, (1,))
        self.events(cam)  # the first GetEvent dumps every property: discard
        log.info("%s: Canon EOS remote mode on; events are polled with GetEvent", cam.name)

    @staticmethod
    def events(cam: "PTPCamera"):
        reply = cam.session.call(Op.CANON_EOS_GetEvent, want_data=True)
        return parse_eos_events(reply.data or b"")

    def capture(self, cam: "PTPCamera", deadline: float) -> Found:
        before = cam.handles()
        self.events(cam)  # drain stale records
        if cam.info.supports(Op.CANON_EOS_RemoteReleaseOn):
            reply = cam.session.call(Op.CANON_EOS_RemoteReleaseOn, (3, 0), check=False)
            cam.check_capture_reply(Op.CANON_EOS_RemoteReleaseOn, reply.code)
            cam.session.call(Op.CANON_EOS_RemoteReleaseOff, (3,))
        else:
            reply = cam.session.call(Op.CANON_EOS_RemoteRelease, check=False)
            cam.check_capture_reply(Op.CANON_EOS_RemoteRelease, reply.code)
        found: Found = []
        while time.monotonic() < deadline:
            for rec in self.events(cam):
                if rec.type != Event.CANON_EOS_ObjectAddedEx:
                    continue
                added = parse_eos_object_added(rec.payload)
                if added.format == Format.Association or added.handle in before:
                    continue
                found.append((added.handle, cam.object_info(added.handle)))
            if found:
                return found
            time.sleep(cam.poll_interval_s)
        return cam.fallback_diff(before, set(), "Canon EOS GetEvent reported no ObjectAddedEx")


class Nikon(VendorPlugin):
    name = "nikon"

    @staticmethod
    def matches(info: DeviceInfo) -> bool:
        return effective_vendor(info) == Vendor.NIKON and info.supports(Op.NIKON_DeviceReady)

    def capture(self, cam: "PTPCamera", deadline: float) -> Found:
        before = cam.handles()
        cam.drain_events()
        if cam.info.supports(Op.NIKON_Capture):
            op, params = Op.NIKON_Capture, (ALL,)
        else:
            op, params = Op.InitiateCapture, (0, 0)
        reply = cam.session.call(op, params, check=False)
        cam.check_capture_reply(op, reply.code)
        tid = cam.session.last_tid
        polls = 0
        while True:
            polls += 1
            r = cam.session.call(Op.NIKON_DeviceReady, check=False, retry_busy=False)
            if r.code == Response.OK:
                break
            if r.code != Response.DeviceBusy:
                raise PTPResponseError(cam.name, Op.NIKON_DeviceReady, r.code)
            if time.monotonic() >= deadline:
                raise PTPTimeout(cam.name, f"the Nikon body still answered DeviceBusy after {polls} DeviceReady polls")
            time.sleep(min(0.02, cam.poll_interval_s))
        log.debug("%s: Nikon DeviceReady after %d poll(s)", cam.name, polls)
        return cam.wait_capture(before, tid, deadline, mode="object-added")


PLUGINS: dict[str, type[VendorPlugin]] = {"canon": CanonEOS, "nikon": Nikon, "standard": VendorPlugin}


def select(info: DeviceInfo, setting: str, device: str) -> VendorPlugin:
    """The plugin for ``setting`` ('auto', 'standard', 'canon', 'nikon')."""
    if setting == "auto":
        for cls in (CanonEOS, Nikon):
            if cls.matches(info):
                return cls()
        return VendorPlugin()
    cls = PLUGINS.get(setting)
    if cls is None:
        raise PTPSettingError(device, f"vendor = {setting!r}; use one of auto, {', '.join(PLUGINS)}")
    if not cls.matches(info):
        log.warning(
            "%s: vendor '%s' asked for, but the body reports %s (VendorExtensionID %s)",
            device,
            setting,
            info.manufacturer or "no manufacturer",
            describe(Vendor, info.vendor_extension_id),
        )
    return cls()
