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

Exposure properties (:meth:`VendorPlugin.exposure_codecs`, the values
through :meth:`~VendorPlugin.prop_state`, :meth:`~VendorPlugin.write_prop`
and :meth:`~VendorPlugin.read_prop`):

* **standard**: ExposureTime 0x500D (UINT32, 0.1 ms), ExposureIndex 0x500F
  (ISO; 0xFFFF automatic), FNumber 0x5007 (x 100), allowed values from
  GetDevicePropDesc (enumeration or range), set with SetDevicePropValue and
  read back with GetDevicePropValue;
* **Canon EOS**: ShutterSpeed 0xD102, ISOSpeed 0xD103, Aperture 0xD101, whose
  values are APEX-like codes (eight per stop; :data:`EOS_SHUTTER`,
  :data:`EOS_ISO`, :data:`EOS_APERTURE`, as libgphoto2's config.c tables).
  EOS bodies answer no GetDevicePropDesc for them: the current value and the
  allowed list arrive as PropValueChanged (0xC189) and AvailListChanged
  (0xC18A) records in GetEvent data; a value is set with
  SetDevicePropValueEx 0x9110 (``uint32 size=12, uint32 code, uint32 value``)
  and read back from the PropValueChanged record the body then reports;
* **Nikon**: the standard properties, but the shutter as Nikon's
  ExposureTime 0xD100 (``numerator << 16 | denominator``) where the body
  lists it, else 0x500D with Nikon's special values (0xFFFFFFFF bulb,
  0xFFFFFFFD time) left out. Nikon DSLRs take ISO through ExposureIndex; the
  Nikon 1 series' vendor ISO property is not supported.

The nominal values of the EOS tables are what the body displays (1/30); the
exposure such a code gives is presumably its APEX value (2^-5 s, 6 % less),
and the two differ by up to a quarter stop (the half stop 0x44 reads 0.3 s
for 0.35 s): a photometric calibration should measure, not trust, them.
"""

from __future__ import annotations

import logging
import struct
import time
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, Any

from drivers.ptp.codes import ALL, Event, Format, Op, Prop, Response, Vendor, describe
from drivers.ptp.errors import PTPResponseError, PTPSettingError, PTPTimeout
from drivers.ptp.parser import (
    DeviceInfo,
    ObjectInfo,
    Range,
    pack_value,
    parse_eos_avail_list,
    parse_eos_events,
    parse_eos_object_added,
    parse_eos_prop_value,
    parse_value,
)
from drivers.ptp.props import Codec

if TYPE_CHECKING:
    from drivers.ptp.camera import PTPCamera

log = logging.getLogger("drivers.ptp")

Found = list[tuple[int, ObjectInfo]]


def _table(entries: str) -> dict[int, float]:
    """``"0x10 30, 0x60 1/30"`` -> {0x10: 30.0, 0x60: 0.0333}."""
    pairs = (e.split() for e in entries.replace("\n", ",").split(",") if e.strip())
    out = {}
    for code, text in pairs:
        value = Fraction(text)
        out[int(code, 16)] = int(value) if value.denominator == 1 else float(value)  # ISO 100 stays an int
    return out


# Canon EOS codes -> nominal values, from libgphoto2 camlibs/ptp2/config.c (canon_shutterspeed,
# canon_isospeed, canon_aperture). Eight codes a stop: +3/+5 are thirds, +4 a half. Codes that are
# not values (0x00 auto, 0x0c bulb, 0xffff) are left out and decode to None. libgphoto2 labels
# the half/third steps 0x14, 0x1d, 0x23 "20.3", "10.3", "6.3": the nominal 20, 10, 6 here.
EOS_SHUTTER = _table("""
    0x10 30, 0x13 25, 0x14 20, 0x15 20, 0x18 15, 0x1b 13, 0x1c 10, 0x1d 10, 0x20 8, 0x23 6, 0x24 6, 0x25 5,
    0x28 4, 0x2b 16/5, 0x2c 3, 0x2d 5/2, 0x30 2, 0x33 8/5, 0x34 3/2, 0x35 13/10, 0x38 1, 0x3b 4/5, 0x3c 7/10,
    0x3d 3/5, 0x40 1/2, 0x43 2/5, 0x44 3/10, 0x45 3/10, 0x48 1/4, 0x4b 1/5, 0x4c 1/6, 0x4d 1/6, 0x50 1/8,
    0x53 1/10, 0x54 1/10, 0x55 1/13, 0x58 1/15, 0x5b 1/20, 0x5c 1/20, 0x5d 1/25, 0x60 1/30, 0x63 1/40,
    0x64 1/45, 0x65 1/50, 0x68 1/60, 0x6b 1/80, 0x6c 1/90, 0x6d 1/100, 0x70 1/125, 0x73 1/160, 0x74 1/180,
    0x75 1/200, 0x78 1/250, 0x7b 1/320, 0x7c 1/350, 0x7d 1/400, 0x80 1/500, 0x83 1/640, 0x84 1/750,
    0x85 1/800, 0x88 1/1000, 0x8b 1/1250, 0x8c 1/1500, 0x8d 1/1600, 0x90 1/2000, 0x93 1/2500, 0x94 1/3000,
    0x95 1/3200, 0x98 1/4000, 0x9b 1/5000, 0x9c 1/6000, 0x9d 1/6400, 0xa0 1/8000, 0xa8 1/16000
""")
EOS_ISO = _table("""
    0x28 6, 0x30 12, 0x38 25, 0x40 50, 0x43 64, 0x45 80, 0x48 100, 0x4b 125, 0x4d 160, 0x50 200, 0x53 250,
    0x55 320, 0x58 400, 0x5b 500, 0x5d 640, 0x60 800, 0x63 1000, 0x65 1250, 0x68 1600, 0x6b 2000, 0x6d 2500,
    0x70 3200, 0x73 4000, 0x75 5000, 0x78 6400, 0x7b 8000, 0x7d 10000, 0x80 12800, 0x83 16000, 0x85 20000,
    0x88 25600, 0x8b 32000, 0x8d 40000, 0x90 51200, 0x93 64000, 0x95 80000, 0x98 102400, 0xa0 204800,
    0xa8 409600, 0xb0 819200
""")
EOS_APERTURE = _table("""
    0x08 1, 0x0b 1.1, 0x0c 1.2, 0x0d 1.2, 0x10 1.4, 0x13 1.6, 0x14 1.8, 0x15 1.8, 0x18 2, 0x1b 2.2, 0x1c 2.5,
    0x1d 2.5, 0x20 2.8, 0x23 3.2, 0x24 3.5, 0x25 3.5, 0x28 4, 0x2b 4.5, 0x2c 4.5, 0x2d 5, 0x30 5.6, 0x33 6.3,
    0x34 6.7, 0x35 7.1, 0x38 8, 0x3b 9, 0x3c 9.5, 0x3d 10, 0x40 11, 0x43 13, 0x44 13, 0x45 14, 0x48 16,
    0x4b 18, 0x4c 19, 0x4d 20, 0x50 22, 0x53 25, 0x54 27, 0x55 29, 0x58 32, 0x5b 36, 0x5c 38, 0x5d 40,
    0x60 45, 0x63 51, 0x64 54, 0x65 57, 0x68 64, 0x6b 72, 0x6c 76, 0x6d 81, 0x70 91
""")
#: EOS ISOSpeed 0x00: automatic.
EOS_ISO_AUTO = 0x00
#: Nikon's ExposureTime special values (bulb, x 200 flash sync, time), libgphoto2 _get_Nikon_ShutterSpeed.
NIKON_SPECIAL = frozenset({0xFFFFFFFF, 0xFFFFFFFE, 0xFFFFFFFD})
#: Standard ExposureIndex 0xFFFF: automatic (as libgphoto2 and most bodies use it).
ISO_AUTO = 0xFFFF


def _nikon_fraction(raw: int) -> float | None:
    num, den = raw >> 16, raw & 0xFFFF
    return None if raw in NIKON_SPECIAL or not num or not den else num / den


STANDARD_CODECS = (
    Codec("exposure_s", Prop.ExposureTime, lambda r: r / 10000.0 if 0 < r < 0xFFFFFFFD else None, lambda s: s * 10000.0),
    Codec("iso", Prop.ExposureIndex, lambda r: r if 0 < r < ISO_AUTO else None, float, ISO_AUTO),
    Codec("aperture", Prop.FNumber, lambda r: r / 100.0 if r > 0 else None, lambda f: f * 100.0),
)
NIKON_EXPOSURE = Codec("exposure_s", Prop.NIKON_ExposureTime, _nikon_fraction)
EOS_CODECS = (
    Codec("exposure_s", Prop.CANON_EOS_ShutterSpeed, EOS_SHUTTER.get),
    Codec("iso", Prop.CANON_EOS_ISOSpeed, EOS_ISO.get, auto=EOS_ISO_AUTO),
    Codec("aperture", Prop.CANON_EOS_Aperture, EOS_APERTURE.get),
)


@dataclass(frozen=True)
class PropState:
    """What a body says of one property now: its allowed values, whether it may be set, its value."""

    form: None | Range | tuple
    writable: bool
    current: Any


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

    def refresh(self, cam: "PTPCamera") -> None:
        """Take note of the changes the body reported (a standard body's events are pumped already)."""
        return None

    def exposure_codecs(self, cam: "PTPCamera") -> dict[str, Codec]:
        """The exposure settings this body offers, each with its codec."""
        return {c.key: c for c in STANDARD_CODECS if c.code in cam.info.properties}

    def prop_state(self, cam: "PTPCamera", codec: Codec) -> PropState:
        desc = cam.prop_desc(codec.code)
        return PropState(desc.form, desc.writable, desc.current)

    def write_prop(self, cam: "PTPCamera", codec: Codec, raw: int) -> tuple[int, int]:
        """Set the property; returns the operation used and the response code."""
        dtype = cam.prop_desc(codec.code).datatype
        reply = cam.session.call(Op.SetDevicePropValue, (codec.code,), data_out=pack_value(dtype, raw), check=False)
        return Op.SetDevicePropValue, reply.code

    def read_prop(self, cam: "PTPCamera", codec: Codec) -> int:
        """The property's value, read back after a write."""
        dtype = cam.prop_desc(codec.code).datatype
        data = cam.session.call(Op.GetDevicePropValue, (codec.code,), want_data=True).data or b""
        return parse_value(data, dtype)

    def current(self, cam: "PTPCamera", codec: Codec) -> int:
        """The property's value now."""
        return self.read_prop(cam, codec)

    def capture(self, cam: "PTPCamera", deadline: float) -> Found:
        before = cam.handles()
        cam.drain_events()
        reply = cam.session.call(Op.InitiateCapture, (0, 0), check=False)
        cam.check_capture_reply(Op.InitiateCapture, reply.code)
        return cam.wait_capture(before, cam.session.last_tid, deadline)


class CanonEOS(VendorPlugin):
    name = "canon-eos"

    def __init__(self) -> None:
        self.values: dict[int, int] = {}  # property -> value, from PropValueChanged records
        self.allowed: dict[int, tuple[int, ...]] = {}  # property -> allowed values, from AvailListChanged
        self.fresh: set[int] = set()  # properties reported since the last write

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
        self.events(cam)  # the first GetEvent dumps every property's value and allowed list
        log.info("%s: Canon EOS remote mode on; events are polled with GetEvent", cam.name)

    def events(self, cam: "PTPCamera"):
        """One GetEvent: its records, with property values and allowed lists noted."""
        reply = cam.session.call(Op.CANON_EOS_GetEvent, want_data=True)
        records = parse_eos_events(reply.data or b"")
        for rec in records:
            if rec.type == Event.CANON_EOS_PropValueChanged:
                code, value = parse_eos_prop_value(rec.payload)
                self.values[code] = value
                self.fresh.add(code)
                cam.property_changed(code)
            elif rec.type == Event.CANON_EOS_AvailListChanged:
                code, allowed = parse_eos_avail_list(rec.payload)
                self.allowed[code] = allowed
        return records

    def refresh(self, cam: "PTPCamera") -> None:
        self.events(cam)

    def exposure_codecs(self, cam: "PTPCamera") -> dict[str, Codec]:
        return {c.key: c for c in EOS_CODECS if c.code in self.values or c.code in cam.info.properties}

    def prop_state(self, cam: "PTPCamera", codec: Codec) -> PropState:
        self.events(cam)
        allowed = self.allowed.get(codec.code)
        if not allowed:
            raise PTPSettingError(
                cam.name,
                f"the Canon body reports no allowed {codec.key} values (property 0x{codec.code:04x}); turn the mode "
                "dial to M (manual) and retry",
            )
        return PropState(allowed, True, self.values.get(codec.code))

    def write_prop(self, cam: "PTPCamera", codec: Codec, raw: int) -> tuple[int, int]:
        self.fresh.discard(codec.code)
        data = struct.pack("<III", 12, codec.code, raw)  # as libgphoto2's ptp_canon_eos_setdevicepropvalue
        op = Op.CANON_EOS_SetDevicePropValueEx
        return op, cam.session.call(op, data_out=data, check=False).code

    def current(self, cam: "PTPCamera", codec: Codec) -> int:
        self.events(cam)
        return self.values.get(codec.code, -1)

    def read_prop(self, cam: "PTPCamera", codec: Codec) -> int:
        """The value the body reports after a write (polled from GetEvent, at most ``timeout_s``)."""
        deadline = time.monotonic() + cam.timeout_s
        while True:
            self.events(cam)
            if codec.code in self.fresh or time.monotonic() >= deadline:
                return self.values.get(codec.code, -1)
            time.sleep(cam.poll_interval_s)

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

    def exposure_codecs(self, cam: "PTPCamera") -> dict[str, Codec]:
        codecs = super().exposure_codecs(cam)
        if NIKON_EXPOSURE.code in cam.info.properties:
            codecs["exposure_s"] = NIKON_EXPOSURE  # exact fractions, where the body has them
        return codecs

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
