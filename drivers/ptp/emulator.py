"""An emulated PTP camera behind pyusb's backend interface.

:class:`EmulatedBackend` implements :class:`usb.backend.IBackend`, so
``usb.core.find(backend=...)``, configuration, claiming, bulk and interrupt
transfers and class requests all run through pyusb itself; only the wire is
simulated. :class:`EmulatedCamera` is the responder: it parses the host's
containers byte by byte, answers with the bytes a still-image camera would
send (split into packets of the endpoint's size, a zero-length packet after a
phase that fills its last packet), keeps objects on a virtual card, emits
events on the interrupt endpoint, and photographs the virtual rig
(:mod:`drivers.virtual`) when asked to capture, storing JPEG, 16-bit PNG or
16-bit TIFF files. Scripted :class:`Fault` entries make it misbehave.

What it photographs (its scene), in order of precedence:

* a :class:`SceneSource` given as ``scene``: in a rig, the rig's
  :class:`~drivers.virtual.devices.VirtualWorld`, which holds what the rig's
  monitors show now (virtual displays post their images; GLFW displays are
  read back from the X screen) and whether the virtual operator has put the
  object in. :func:`make_emulator` wires it when the camera is created in a
  :class:`~drivers.registry.DriverContext` whose monitors are virtual or
  registered screens (``drivers.protocols.SCREENS_KEY``); the
  ``emulate`` settings then configure that world (scene, resolution, spp,
  noise, gamma, seed), as a virtual camera's settings would. Each photograph
  draws its noise from what it shows, so a retaken or resumed frame is the
  same file;
* otherwise a :class:`~drivers.virtual.VirtualRig` of its own (``rig``, or
  one built from the ``emulate`` settings) showing what :meth:`EmulatedCamera.show`
  last set (a sky backdrop by default), always with the object.

Example::

    cam = EmulatedCamera(image_format="jpeg")
    cam.add_fault("busy", op=Op.InitiateCapture, count=3)
    backend = EmulatedBackend(cam)
    dev = usb.core.find(backend=backend)      # a pyusb Device like any other

Fault kinds (``Fault.kind``):

``stall``       halt bulk-in instead of answering ``op`` (cleared by clear halt)
``timeout``     swallow ``op``: no data, no response (the next command is served)
``hang``        stop answering anything until a class Device Reset
``wedge``       stop answering anything until a USB port reset
``busy``        answer ``op`` DeviceBusy ``count`` times
``drop-event``  never send the next ``count`` events of code ``event``
``late-event``  send events of code ``event`` ``delay_s`` later than due
``corrupt``     garble ``op``'s response (``phase="response"``) or data header (``"data"``)
``truncate``    send only part of ``op``'s data phase, then a short packet and the response
``stale``       send a response with the previous transaction id before the real one
``restart``     lose the session just before ``op`` (it answers SessionNotOpen)
``unplug``      leave the bus after ``after_bytes`` of ``op``'s data phase; back after ``delay_s`` if given
``session-already-open``  answer OpenSession with SessionAlreadyOpened
``claimed``     claiming the interface fails with EBUSY ``count`` times (a volume monitor holds it)
``store-full``  answer InitiateCapture StoreFull and send a StoreFull event
``fail``        answer ``op`` with the response code ``response`` (GeneralError) instead of serving it

Exposure: the body's exposure properties decide the exposure of each
photograph (:meth:`EmulatedCamera.exposure_gain`, the rig's image at ISO 100,
1/30 s, f/8 times ``iso/100 * seconds*30 * (8/f)**2``). A standard body has
ExposureTime 0x500D, ExposureIndex 0x500F and FNumber 0x5007 as
enumerations; a Nikon adds ExposureTime 0xD100 (numerator << 16 |
denominator, kept in step with 0x500D, which lists Nikon's bulb value too);
a Canon EOS has ShutterSpeed 0xD102, ISOSpeed 0xD103 and Aperture 0xD101 as
APEX-like codes, dumped (value and allowed list) in GetEvent data after
SetEventMode, set with SetDevicePropValueEx and exposing for the APEX value
of the code (0x60, shown as 1/30, exposes 2^-5 s). GetPartialObject (and on
a Canon the EOS variant 0x9107) serves pieces of an object. ObjectInfo's
CaptureDate and ModificationDate are the wall-clock time of the capture as
PTP DateTime strings (``YYYYMMDDThhmmss.s``).
"""

from __future__ import annotations

import errno
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass
from datetime import datetime
from types import SimpleNamespace
from typing import Any, Callable, Mapping, Protocol, Union

import cv2
import numpy as np
import usb.backend
import usb.core
from pydantic import field_validator

from drivers.protocols import OK, DoctorCheck, Verdict
from drivers.ptp.camera import PTPCamera, PTPSettings, _from_context
from drivers.ptp.codes import ALL, ClassRequest, ContainerType, DataType, Event, Format, Op, Prop, Response, Vendor
from drivers.ptp.errors import PTPSettingError
from drivers.ptp.parser import (
    HEADER,
    HEADER_LEN,
    DeviceInfo,
    EosObjectAdded,
    EosRecord,
    ObjectInfo,
    PropDesc,
    StorageInfo,
    format_ptp_datetime,
    pack_container,
    pack_data_header,
    pack_device_status,
    pack_eos_avail_list,
    pack_eos_events,
    pack_eos_object_added,
    pack_eos_prop_value,
    pack_nikon_events,
    pack_u32_array,
    pack_value,
    parse_container,
    Reader,
)
from drivers.settings import publishes, unknown_key

STORAGE_ID = 0x00010001
EMULATED_VENDOR = 0xF0CA
EMULATED_PRODUCT = 0x0001
_VENDOR_USB_IDS = {None: (EMULATED_VENDOR, EMULATED_PRODUCT), "canon": (0x04A9, 0x32D9), "nikon": (0x04B0, 0x0441)}

EP_IN, EP_OUT, EP_INT = 0x81, 0x02, 0x83

#: Exposure the rig's image gets at ISO 100, 1/30 s, f/8 (and scales from there).
BASE_ISO, BASE_SHUTTER_S, BASE_FNUMBER = 100, 1 / 30, 8.0

ISO_VALUES = (100, 200, 400, 800, 1600, 3200, 6400)
#: ExposureTime in units of 0.1 ms (ISO 15740), 1/4000 s .. 30 s.
SHUTTER_VALUES = (
    2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 31, 40, 50, 66, 80, 100, 125, 166, 200, 250, 333, 400, 500,
    666, 769, 1000, 1250, 1666, 2000, 2500, 3333, 4000, 5000, 6250, 7692, 10000, 13000, 16000, 20000,
    25000, 30000, 40000, 50000, 60000, 80000, 100000, 130000, 150000, 200000, 250000, 300000,
)
#: FNumber in hundredths.
FNUMBER_VALUES = (280, 320, 350, 400, 450, 500, 560, 630, 710, 800, 900, 1000, 1100, 1300, 1400, 1600, 1800, 2000, 2200)
#: Nikon ExposureTime 0xD100 values, (numerator, denominator): 1/4000 s .. 30 s in thirds.
NIKON_FRACTIONS = tuple((1, d) for d in (
    4000, 3200, 2500, 2000, 1600, 1250, 1000, 800, 640, 500, 400, 320, 250, 200, 160, 125, 100, 80, 60, 50, 40, 30,
    25, 20, 15, 13, 10, 8, 6, 5, 4,
)) + ((3, 10), (4, 10), (5, 10), (6, 10), (8, 10), (1, 1), (13, 10), (16, 10), (2, 1), (25, 10)) + tuple(
    (n, 1) for n in (3, 4, 5, 6, 8, 10, 13, 15, 20, 25, 30)
)
#: Nikon's ExposureTime value for bulb (no exposure time).
NIKON_BULB = 0xFFFFFFFF


def _eos_range(first: int, last: int) -> tuple[int, ...]:
    """EOS codes in third stops (eighths +0, +3, +5) from ``first`` to ``last``."""
    return tuple(c for c in range(first, last + 1) if c % 8 in (0, 3, 5))


def eos_stops(code: int) -> float:
    """Stops of an EOS code from code 0: eight codes a stop, +3/+5 a third/two thirds, +4 a half."""
    return code // 8 + {3: 1 / 3, 4: 1 / 2, 5: 2 / 3}.get(code % 8, (code % 8) / 8)


#: Canon EOS allowed codes: 1/4000 (0x98) .. 30 s (0x10); ISO 100 (0x48) .. 6400 (0x78) and auto (0x00); f/2.8 .. f/22.
EOS_SHUTTER_CODES = _eos_range(0x10, 0x98)
EOS_ISO_CODES = (0x00, *_eos_range(0x48, 0x78))
EOS_APERTURE_CODES = _eos_range(0x20, 0x50)
_EOS_PROPS = (Prop.CANON_EOS_ShutterSpeed, Prop.CANON_EOS_ISOSpeed, Prop.CANON_EOS_Aperture)

_DATA_OUT_OPS = {Op.SetDevicePropValue, Op.SendObjectInfo, Op.SendObject, Op.CANON_EOS_SetDevicePropValueEx}
_PARTIAL_OPS = {Op.GetPartialObject, Op.CANON_EOS_GetPartialObject}

_FAULT_KINDS = {
    "stall", "timeout", "hang", "wedge", "busy", "drop-event", "late-event", "corrupt", "truncate", "stale",
    "restart", "unplug", "session-already-open", "claimed", "store-full", "fail",
}


def _usb_error(message: str, code: int, err: int) -> usb.core.USBError:
    return usb.core.USBError(message, code, err)


def _timeout_error() -> usb.core.USBTimeoutError:
    return usb.core.USBTimeoutError("Operation timed out", -7, errno.ETIMEDOUT)


def _no_device() -> usb.core.USBError:
    return _usb_error("No such device (it may have been disconnected)", -4, errno.ENODEV)


def _pipe() -> usb.core.USBError:
    return _usb_error("Pipe error", -9, errno.EPIPE)


class SceneSource(Protocol):
    """What an emulated camera photographs when it has no rig of its own.

    :class:`drivers.virtual.devices.VirtualWorld` implements it: what the
    rig's monitors show at the moment of the capture, through the traced
    light transport, with the object present as the operator left it.
    """

    #: The sensor (a :class:`~drivers.virtual.VirtualCamera`): its gamma is the camera's response.
    sensor: Any

    def build_rig(self) -> Any:
        """The traced :class:`~drivers.virtual.VirtualRig` (traced once, on first call)."""
        ...

    def photograph(self, *, gain: float = 1.0) -> tuple[np.ndarray, bool, tuple[str, ...]]:
        """``(image (H, W, 3) uint16, object present, faces lit)`` of what is shown now, exposure times ``gain``."""
        ...


@dataclass
class Fault:
    """One scripted misbehaviour; see the module notes for the kinds."""

    kind: str
    op: int | None = None
    event: int | None = None
    phase: str = "response"
    count: int = 1
    skip: int = 0
    after_bytes: int = 0
    delay_s: float | None = None
    response: int = Response.GeneralError
    fired: int = 0

    def __post_init__(self) -> None:
        if self.kind not in _FAULT_KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r}; known: {', '.join(sorted(_FAULT_KINDS))}")

    @property
    def spent(self) -> bool:
        return self.fired >= self.count


@dataclass
class StoredObject:
    handle: int
    info: ObjectInfo
    data: bytes
    ready_at: float = 0.0


@dataclass
class _Prop:
    code: int
    datatype: int
    current: Any
    default: Any
    form: tuple | None


class _Marker:
    """A bulk-in queue entry that is not data: what happens when the host reads up to it."""

    def __init__(self, action: str) -> None:
        self.action = action


class EmulatedCamera:
    """A PTP camera's behaviour, addressed through :class:`EmulatedBackend`.

    Parameters
    ----------
    rig : drivers.virtual.VirtualRig, optional
        What the camera photographs; default a small glass-sphere rig.
    scene : SceneSource, optional
        What the camera photographs instead of ``rig`` and :meth:`show`: in a
        rig, its virtual world (see the module notes).
    image_format : {"jpeg", "png16", "tiff16"}
        What a capture stores.
    vendor : {None, "canon", "nikon"}
        Vendor extension to emulate (Canon EOS: remote release and GetEvent
        polling, no interrupt events; Nikon: DeviceReady polling).
    no_capture_complete, no_object_added : bool
        Body quirks: leave out that event.
    send_zlp : bool
        Send a zero-length packet after an IN phase that fills its last packet.
    unknown_length_from : int, optional
        Data phases of at least this many bytes declare the length 0xFFFFFFFF
        (as for objects over 4 GiB) and end with a short or zero-length packet.
    capture_delay_s : float
        From InitiateCapture to the picture being on the card.
    serial : str
        USB and DeviceInfo serial number.
    """

    def __init__(
        self,
        *,
        rig: Any = None,
        scene: SceneSource | None = None,
        image_format: str = "jpeg",
        jpeg_quality: int = 92,
        vendor: str | None = None,
        no_capture_complete: bool = False,
        no_object_added: bool = False,
        send_zlp: bool = True,
        capture_delay_s: float = 0.01,
        event_gap_s: float = 0.002,
        serial: str = "EMU-0001",
        mps: int = 512,
        int_mps: int = 64,
        capacity_images: int = 10_000,
        unknown_length_from: int | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if image_format not in ("jpeg", "png16", "tiff16"):
            raise ValueError(f"image_format must be jpeg, png16 or tiff16, got {image_format!r}")
        if vendor not in (None, "canon", "nikon"):
            raise ValueError(f"vendor must be None, 'canon' or 'nikon', got {vendor!r}")
        if rig is not None and scene is not None:
            raise ValueError("give the emulated camera a rig or a scene, not both")
        self._rig = rig
        self.scene = scene
        self.image_format = image_format
        self.jpeg_quality = jpeg_quality
        self.vendor = vendor
        self.no_capture_complete = no_capture_complete
        self.no_object_added = no_object_added
        self.send_zlp = send_zlp
        self.capture_delay_s = capture_delay_s
        self.event_gap_s = event_gap_s
        self.serial = serial
        self.mps = mps
        self.int_mps = int_mps
        self.capacity_images = capacity_images
        self.unknown_length_from = unknown_length_from
        self.clock = clock
        self.lock = threading.RLock()
        self.faults: list[Fault] = []
        self.objects: dict[int, StoredObject] = {}
        self._next_handle = 1
        self._folder: int | None = None
        self._sequence = 0
        self.displayed: dict[str, np.ndarray] | None = None
        self.props = self._initial_props()
        self.ops: list[int] = []
        self.captures = 0
        # bus state
        self.present = True
        self.generation = 0
        self.replug_at: float | None = None
        self.claimed_by: int | None = None  # handle id holding interface 0
        self.address = 5
        self._reset_wire()
        self.session_id: int | None = None

    # ------------------------------------------------------------------ set-up

    @property
    def rig(self) -> Any:
        """The :class:`~drivers.virtual.VirtualRig` photographed (the scene's, traced on first use)."""
        if self.scene is not None:
            return self.scene.build_rig()
        if self._rig is None:
            from drivers.virtual import VirtualRig

            self._rig = VirtualRig("glass-sphere", resolution=48, spp=2)
        return self._rig

    def add_fault(self, kind: str, **kw: Any) -> Fault:
        f = Fault(kind, **kw)
        with self.lock:
            self.faults.append(f)
        return f

    @property
    def sensor(self) -> Any:
        """The virtual sensor (its gamma is the camera's response), without tracing anything."""
        if self.scene is not None:
            return self.scene.sensor
        return self.rig.camera

    def prepare(self) -> None:
        """Trace the light transport now (both the object's and the empty rig's), so no capture waits for it."""
        rig = self.rig
        rig.transport, rig.empty  # noqa: B018

    def show(self, images: Mapping[str, np.ndarray] | None) -> None:
        """What the monitors display for the next capture (face -> (N, N, 3) float in [0, 1]).

        Raises
        ------
        ValueError
            When the camera photographs a scene: there, the rig's own displays decide what is shown.
        """
        if self.scene is not None:
            raise ValueError("this emulated camera photographs its rig's scene; show patterns on the rig's displays")
        with self.lock:
            self.displayed = None if images is None else dict(images)

    def add_object(self, data: bytes, *, filename: str = "IMG.JPG", fmt: int = Format.EXIF_JPEG) -> int:
        """Put a file on the card (as if copied there); returns its handle."""
        with self.lock:
            return self._store(data, filename, fmt, ready_at=0.0).handle

    def stored(self, handle: int) -> bytes:
        """The bytes of an object on the card (what a byte-exact download must equal)."""
        with self.lock:
            return self.objects[handle].data

    def emit_event(self, code: int, params: tuple[int, ...] = (), transaction_id: int = 0) -> None:
        """Queue an event on the interrupt endpoint now."""
        with self.lock:
            self._event(code, transaction_id, tuple(params))

    def emit_raw_event(self, packet: bytes) -> None:
        """Queue arbitrary bytes on the interrupt endpoint (a malformed event)."""
        with self.lock:
            self.events.append((self.clock(), bytes(packet)))

    def unplug(self, replug_after_s: float | None = None) -> None:
        with self.lock:
            self._unplug(replug_after_s)

    def _initial_props(self) -> dict[int, _Prop]:
        u16, u32 = DataType.UINT16, DataType.UINT32
        battery = {Prop.BatteryLevel: _Prop(Prop.BatteryLevel, DataType.UINT8, 87, 100, None)}
        if self.vendor == "canon":  # values are reported through GetEvent, not DevicePropDesc
            return {
                Prop.CANON_EOS_ShutterSpeed: _Prop(Prop.CANON_EOS_ShutterSpeed, u32, 0x60, 0x60, EOS_SHUTTER_CODES),
                Prop.CANON_EOS_ISOSpeed: _Prop(Prop.CANON_EOS_ISOSpeed, u32, 0x48, 0x48, EOS_ISO_CODES),
                Prop.CANON_EOS_Aperture: _Prop(Prop.CANON_EOS_Aperture, u32, 0x38, 0x38, EOS_APERTURE_CODES),
                **battery,
            }
        props = {
            Prop.ExposureIndex: _Prop(Prop.ExposureIndex, u16, 100, 100, ISO_VALUES),
            Prop.ExposureTime: _Prop(Prop.ExposureTime, u32, 333, 333, SHUTTER_VALUES),
            Prop.FNumber: _Prop(Prop.FNumber, u16, 800, 800, FNUMBER_VALUES),
            **battery,
        }
        if self.vendor == "nikon":
            fractions = tuple(n << 16 | d for n, d in NIKON_FRACTIONS) + (NIKON_BULB,)
            props[Prop.NIKON_ExposureTime] = _Prop(Prop.NIKON_ExposureTime, u32, 1 << 16 | 30, 1 << 16 | 30, fractions)
            props[Prop.ExposureTime].form = SHUTTER_VALUES + (NIKON_BULB,)
        return props

    def device_info(self) -> DeviceInfo:
        ops = [
            Op.GetDeviceInfo, Op.OpenSession, Op.CloseSession, Op.GetStorageIDs, Op.GetStorageInfo,
            Op.GetNumObjects, Op.GetObjectHandles, Op.GetObjectInfo, Op.GetObject, Op.DeleteObject,
            Op.InitiateCapture, Op.GetDevicePropDesc, Op.GetDevicePropValue, Op.SetDevicePropValue,
            Op.GetPartialObject,
        ]
        vendor_id, desc, manufacturer = Vendor.NONE, "", "envmatte"
        if self.vendor == "canon":
            vendor_id, desc, manufacturer = Vendor.CANON, "Canon EOS (emulated)", "Canon Inc."
            ops += [
                Op.CANON_EOS_SetRemoteMode, Op.CANON_EOS_SetEventMode, Op.CANON_EOS_GetEvent,
                Op.CANON_EOS_RemoteRelease, Op.CANON_EOS_RemoteReleaseOn, Op.CANON_EOS_RemoteReleaseOff,
                Op.CANON_EOS_SetDevicePropValueEx, Op.CANON_EOS_GetPartialObject,
            ]
        elif self.vendor == "nikon":
            vendor_id, desc, manufacturer = Vendor.NIKON, "Nikon PTP Extensions (emulated)", "Nikon Corporation"
            ops += [Op.NIKON_Capture, Op.NIKON_DeviceReady, Op.NIKON_CheckEvent]
        fmt = self._format_code()
        return DeviceInfo(
            standard_version=100,
            vendor_extension_id=vendor_id,
            vendor_extension_version=100,
            vendor_extension_desc=desc,
            functional_mode=0,
            operations=tuple(int(o) for o in ops),
            events=tuple(int(e) for e in (Event.ObjectAdded, Event.CaptureComplete, Event.StoreFull, Event.DevicePropChanged)),
            properties=tuple(int(p) for p in self.props if p not in _EOS_PROPS),
            capture_formats=(fmt,),
            image_formats=(fmt, Format.Association),
            manufacturer=manufacturer,
            model="Emulated PTP camera",
            device_version="1.0",
            serial_number=self.serial,
        )

    def _format_code(self) -> int:
        return {"jpeg": Format.EXIF_JPEG, "png16": Format.PNG, "tiff16": Format.TIFF}[self.image_format]

    # ------------------------------------------------------------------ wire state

    def _reset_wire(self) -> None:
        self.bulk_in: deque = deque()
        self.events: list[tuple[float, bytes]] = []  # (due, packet), interrupt endpoint
        self.eos_events: list[tuple[float, EosRecord]] = []
        self.nikon_events: list[tuple[float, tuple[int, int]]] = []
        self.halted: set[int] = set()
        self._rx = bytearray()
        self._await_data: Any = None  # the command whose data phase is coming
        self._zlp_expected = False
        self.hung: str | None = None  # "hang" (until Device Reset) or "wedge" (until USB reset)
        self.busy_until = 0.0
        self.status_code = Response.OK

    def _unplug(self, replug_after_s: float | None) -> None:
        self.present = False
        self.generation += 1
        self.claimed_by = None
        self.session_id = None
        self._reset_wire()
        self.replug_at = None if replug_after_s is None else self.clock() + replug_after_s

    def check_present(self) -> bool:
        with self.lock:
            if not self.present and self.replug_at is not None and self.clock() >= self.replug_at:
                self.present = True
                self.replug_at = None
                self.address += 1
            return self.present

    def usb_reset(self) -> None:
        with self.lock:
            if self.hung == "wedge":
                self.hung = None
            self.session_id = None
            self.generation += 1
            self.claimed_by = None
            self._reset_wire()

    def class_device_reset(self) -> None:
        if self.hung == "hang":
            self.hung = None
        if self.hung == "wedge":
            return  # only a port reset helps
        self.session_id = None
        wedge = self.hung
        self._reset_wire()
        self.hung = wedge

    # ------------------------------------------------------------------ faults

    def _fault(self, kind: str, op: int | None = None, event: int | None = None) -> Fault | None:
        for f in self.faults:
            if f.kind != kind or f.spent:
                continue
            if f.op is not None and op is not None and f.op != op:
                continue
            if f.event is not None and event is not None and f.event != event:
                continue
            if f.skip > 0:
                f.skip -= 1
                return None
            f.fired += 1
            return f
        return None

    # ------------------------------------------------------------------ host -> device (bulk out)

    def bulk_write(self, data: bytes) -> int:
        with self.lock:
            if EP_OUT in self.halted:
                raise _pipe()
            if not data:
                self._zlp_expected = False
                return 0
            if self.hung:
                return len(data)  # accepted by the controller, never answered
            self._rx += data
            while len(self._rx) >= HEADER_LEN:
                length, ctype, code, tid = HEADER.unpack_from(self._rx, 0)
                if length < HEADER_LEN or ctype not in (ContainerType.COMMAND, ContainerType.DATA):
                    self._rx.clear()
                    self.halted.add(EP_OUT)  # garbage: a real camera stalls the pipe
                    self.status_code = Response.GeneralError
                    break
                if len(self._rx) < length:
                    break
                blob = bytes(self._rx[:length])
                del self._rx[:length]
                self._zlp_expected = length % self.mps == 0
                if ctype == ContainerType.COMMAND:
                    self._command(parse_container(blob, ContainerType.COMMAND))
                else:
                    self._data_in(code, tid, blob[HEADER_LEN:])
            return len(data)

    def _data_in(self, code: int, tid: int, payload: bytes) -> None:
        cmd = self._await_data
        self._await_data = None
        if cmd is None or cmd.code != code or cmd.transaction_id != tid:
            self._respond(tid, Response.GeneralError)
            return
        self._serve(cmd, payload)

    def _command(self, cmd: Any) -> None:
        op = cmd.code
        self.ops.append(op)
        if self._fault("restart", op):
            self.session_id = None
        if op in _DATA_OUT_OPS:
            self._await_data = cmd
            return
        self._serve(cmd, None)

    # ------------------------------------------------------------------ serving an operation

    def _serve(self, cmd: Any, payload: bytes | None) -> None:
        op, tid = cmd.code, cmd.transaction_id
        if self._fault("stall", op):
            self.halted.add(EP_IN)
            self.status_code = Response.TransactionCancelled
            return
        if self._fault("timeout", op):
            return
        for kind in ("hang", "wedge"):
            if self._fault(kind, op):
                self.hung = kind
                return
        if self._fault("busy", op):
            self._respond(tid, Response.DeviceBusy)
            return
        failed = self._fault("fail", op)
        if failed is not None:
            self._respond(tid, failed.response)
            return
        if self._fault("stale", op):
            self.bulk_in.append(memoryview(pack_container(ContainerType.RESPONSE, Response.OK, (tid - 1) & 0xFFFFFFFF)))
        corrupt = self._fault("corrupt", op)
        code, params, data = self._handle(cmd, payload)
        sent_data = data is not None and code == Response.OK
        if sent_data:
            self._send_data(op, tid, data, corrupt is not None and corrupt.phase == "data")
        if corrupt is not None and (corrupt.phase == "response" or not sent_data):
            self._queue_in(b"\xde\xad\xbe\xef" * 3)  # no valid container type
            return
        self._respond(tid, code, params)

    def _respond(self, tid: int, code: int, params: tuple[int, ...] = ()) -> None:
        self._queue_in(pack_container(ContainerType.RESPONSE, code, tid, params))

    def _queue_in(self, blob: bytes | memoryview) -> None:
        view = memoryview(blob)
        mps = self.mps
        if len(view) > mps:
            self.bulk_in.append(view[:mps])  # one full packet, then the rest: no transfer boundary between
            self.bulk_in.append(view[mps:])
        else:
            self.bulk_in.append(view)
        if len(view) % mps == 0 and self.send_zlp:
            self.bulk_in.append(memoryview(b""))

    def _send_data(self, op: int, tid: int, data: bytes, corrupt: bool = False) -> None:
        unknown = self.unknown_length_from is not None and len(data) >= self.unknown_length_from
        header = pack_data_header(op, tid, None if unknown else len(data))
        unplug = self._fault("unplug", op)
        truncate = self._fault("truncate", op)
        if corrupt:
            header = struct.pack("<IHHI", 7, 9, op, tid)  # length < 12 and an unknown type
        first = header + data[: self.mps - HEADER_LEN]
        rest = memoryview(data)[self.mps - HEADER_LEN :]
        if unplug is not None:
            cut = max(0, unplug.after_bytes - len(first))
            cut -= cut % self.mps
            self.bulk_in.append(memoryview(first))
            if cut:
                self.bulk_in.append(rest[:cut])
            self.bulk_in.append(_Marker(f"unplug:{unplug.delay_s}"))
            return
        if truncate is not None:
            if not len(rest):  # a one-packet phase: send half of it
                self.bulk_in.append(memoryview(first[: max(HEADER_LEN, len(first) // 2)]))
                return
            keep = max(0, (len(data) // 2) - len(first))
            keep -= keep % self.mps
            self.bulk_in.append(memoryview(first))
            if keep:
                self.bulk_in.append(rest[:keep])
            self.bulk_in.append(memoryview(b"\x00" * 7))  # a short packet ends the transfer early
            return
        total = len(first) + len(rest)
        if len(first) == self.mps and len(rest):
            self.bulk_in.append(memoryview(first))
            self.bulk_in.append(rest)
        else:
            self.bulk_in.append(memoryview(first))
        if total % self.mps == 0 and self.send_zlp:
            self.bulk_in.append(memoryview(b""))

    # ------------------------------------------------------------------ operations

    def _handle(self, cmd: Any, payload: bytes | None) -> tuple[int, tuple[int, ...], bytes | None]:
        op, p = cmd.code, cmd.params
        if op == Op.GetDeviceInfo:
            return Response.OK, (), self.device_info().pack()
        if op == Op.OpenSession:
            if self._fault("session-already-open", op):
                self.session_id = p[0] if p else 1
                return Response.SessionAlreadyOpened, (self.session_id,), None
            if not p or p[0] == 0:
                return Response.InvalidParameter, (), None
            if self.session_id is not None:
                return Response.SessionAlreadyOpened, (self.session_id,), None
            self.session_id = p[0]
            return Response.OK, (), None
        if self.session_id is None:
            return Response.SessionNotOpen, (), None
        if op == Op.CloseSession:
            self.session_id = None
            return Response.OK, (), None
        if op == Op.GetStorageIDs:
            return Response.OK, (), pack_u32_array([STORAGE_ID])
        if op == Op.GetStorageInfo:
            if not p or p[0] != STORAGE_ID:
                return Response.InvalidStorageId, (), None
            free = max(0, self.capacity_images - self._image_count())
            info = StorageInfo(0x0004, 0x0002, 0, 32 << 30, free * (8 << 20), free, "SD", "EMULATED")
            return Response.OK, (), info.pack()
        if op in (Op.GetObjectHandles, Op.GetNumObjects):
            handles = self._handles(p)
            if isinstance(handles, int):
                return handles, (), None
            if op == Op.GetNumObjects:
                return Response.OK, (len(handles),), None
            return Response.OK, (), pack_u32_array(handles)
        if op in (Op.GetObjectInfo, Op.GetObject, Op.DeleteObject):
            handle = p[0] if p else 0
            if op == Op.DeleteObject and handle == ALL:
                for h in [h for h, o in self.objects.items() if not o.info.is_folder]:
                    del self.objects[h]
                return Response.OK, (), None
            obj = self.objects.get(handle)
            if obj is None or obj.ready_at > self.clock():
                return Response.InvalidObjectHandle, (), None
            if op == Op.GetObjectInfo:
                return Response.OK, (), obj.info.pack()
            if op == Op.GetObject:
                return Response.OK, (), obj.data
            del self.objects[handle]
            return Response.OK, (), None
        if op == Op.GetPartialObject or (op == Op.CANON_EOS_GetPartialObject and self.vendor == "canon"):
            obj = self.objects.get(p[0] if p else 0)
            if obj is None or obj.ready_at > self.clock():
                return Response.InvalidObjectHandle, (), None
            if len(p) < 3 or p[1] > len(obj.data):
                return Response.InvalidParameter, (), None
            piece = obj.data[p[1] : p[1] + p[2]]
            return Response.OK, (len(piece),), piece  # the response's parameter: the bytes sent
        if op in (Op.GetDevicePropDesc, Op.GetDevicePropValue) and (p[0] if p else 0) in _EOS_PROPS:
            return Response.DevicePropNotSupported, (), None
        if op == Op.GetDevicePropDesc:
            prop = self.props.get(p[0] if p else 0)
            if prop is None:
                return Response.DevicePropNotSupported, (), None
            desc = PropDesc(prop.code, prop.datatype, prop.code != Prop.BatteryLevel, prop.default, prop.current, prop.form)
            return Response.OK, (), desc.pack()
        if op == Op.GetDevicePropValue:
            prop = self.props.get(p[0] if p else 0)
            if prop is None:
                return Response.DevicePropNotSupported, (), None
            return Response.OK, (), pack_value(prop.datatype, prop.current)
        if op == Op.SetDevicePropValue:
            return self._set_prop(p[0] if p else 0, payload or b"", cmd.transaction_id)
        if op in (Op.InitiateCapture, Op.NIKON_Capture):
            if op == Op.NIKON_Capture and self.vendor != "nikon":
                return Response.OperationNotSupported, (), None
            return self._capture(cmd.transaction_id)
        if self.vendor == "canon":
            if op == Op.CANON_EOS_SetEventMode:
                self._eos_dump()
                return Response.OK, (), None
            if op == Op.CANON_EOS_SetDevicePropValueEx:
                return self._eos_set_prop(payload or b"")
            if op in (Op.CANON_EOS_SetRemoteMode, Op.CANON_EOS_RemoteReleaseOff):
                return Response.OK, (), None
            if op == Op.CANON_EOS_RemoteRelease or (op == Op.CANON_EOS_RemoteReleaseOn and p and p[0] in (2, 3)):
                return self._capture(cmd.transaction_id)
            if op == Op.CANON_EOS_RemoteReleaseOn:
                return Response.OK, (), None
            if op == Op.CANON_EOS_GetEvent:
                now = self.clock()
                due = [r for t, r in self.eos_events if t <= now]
                self.eos_events = [(t, r) for t, r in self.eos_events if t > now]
                return Response.OK, (), pack_eos_events(due)
        if self.vendor == "nikon":
            if op == Op.NIKON_DeviceReady:
                return (Response.DeviceBusy if self.clock() < self.busy_until else Response.OK), (), None
            if op == Op.NIKON_CheckEvent:
                now = self.clock()
                due = [e for t, e in self.nikon_events if t <= now]
                self.nikon_events = [(t, e) for t, e in self.nikon_events if t > now]
                return Response.OK, (), pack_nikon_events(due)
        return Response.OperationNotSupported, (), None

    def _image_count(self) -> int:
        return sum(1 for o in self.objects.values() if not o.info.is_folder)

    def _handles(self, p: tuple[int, ...]) -> list[int] | int:
        storage = p[0] if p else ALL
        fmt = p[1] if len(p) > 1 else 0
        parent = p[2] if len(p) > 2 else 0
        if storage not in (ALL, STORAGE_ID):
            return Response.InvalidStorageId
        now = self.clock()
        out = []
        for h, o in sorted(self.objects.items()):
            if o.ready_at > now or (fmt and o.info.format != fmt):
                continue
            if parent == ALL and o.info.parent != 0:
                continue
            if parent not in (0, ALL) and o.info.parent != parent:
                continue
            out.append(h)
        return out

    def _eos_dump(self) -> None:
        """What an EOS body sends after SetEventMode: each property's allowed list and value."""
        now = self.clock()
        for code in _EOS_PROPS:
            prop = self.props[code]
            self.eos_events.append((now, pack_eos_avail_list(code, prop.form)))
            self.eos_events.append((now, pack_eos_prop_value(code, prop.current)))

    def _eos_set_prop(self, payload: bytes) -> tuple[int, tuple[int, ...], None]:
        """SetDevicePropValueEx data: uint32 size, uint32 property, uint32 value."""
        if len(payload) < 12 or struct.unpack_from("<I", payload)[0] != len(payload):
            return Response.InvalidDevicePropFormat, (), None
        code, value = struct.unpack_from("<II", payload, 4)
        prop = self.props.get(code)
        if code not in _EOS_PROPS or prop is None:
            return Response.DevicePropNotSupported, (), None
        if value not in prop.form:
            return Response.InvalidDevicePropValue, (), None
        prop.current = value
        self.eos_events.append((self.clock(), pack_eos_prop_value(code, value)))
        return Response.OK, (), None

    def _set_prop(self, code: int, payload: bytes, tid: int) -> tuple[int, tuple[int, ...], None]:
        prop = self.props.get(code)
        if prop is None or code in _EOS_PROPS:
            return Response.DevicePropNotSupported, (), None
        if code == Prop.BatteryLevel:
            return Response.AccessDenied, (), None
        try:
            r = Reader(payload, "SetDevicePropValue data")
            value = r.value(prop.datatype)
        except Exception:
            return Response.InvalidDevicePropFormat, (), None
        if prop.form is not None and value not in prop.form:
            return Response.InvalidDevicePropValue, (), None
        prop.current = value
        self._event(Event.DevicePropChanged, 0, (code,))
        if code in (Prop.ExposureTime, Prop.NIKON_ExposureTime) and Prop.NIKON_ExposureTime in self.props:
            self._nikon_sync(code)
        if self.vendor == "canon":
            self.eos_events.append((self.clock(), EosRecord(Event.CANON_EOS_PropValueChanged, struct.pack("<II", code, value))))
        return Response.OK, (), None

    # ------------------------------------------------------------------ capture

    def _nikon_sync(self, changed: int) -> None:
        """A Nikon's two shutter properties say the same: set the other one from ``changed``."""
        fraction, tenths = self.props[Prop.NIKON_ExposureTime], self.props[Prop.ExposureTime]
        if changed == Prop.ExposureTime:
            if tenths.current == NIKON_BULB:
                fraction.current = NIKON_BULB
            else:
                n, d = min(NIKON_FRACTIONS, key=lambda f: abs(f[0] / f[1] * 10000 - tenths.current))
                fraction.current = n << 16 | d
        else:
            n, d = fraction.current >> 16, fraction.current & 0xFFFF
            tenths.current = NIKON_BULB if fraction.current == NIKON_BULB else round(n / d * 10000)

    def exposure(self) -> tuple[float, float, float]:
        """``(ISO, seconds, f-number)`` the body exposes with now (bulb counts as 1/30 s, automatic ISO as 100)."""
        p = {code: prop.current for code, prop in self.props.items()}
        if self.vendor == "canon":  # the APEX value of the codes: Tv, Sv, Av
            iso = BASE_ISO * 2 ** (eos_stops(p[Prop.CANON_EOS_ISOSpeed]) - 9) if p[Prop.CANON_EOS_ISOSpeed] else BASE_ISO
            seconds = 2 ** (7 - eos_stops(p[Prop.CANON_EOS_ShutterSpeed]))
            return iso, seconds, 2 ** ((eos_stops(p[Prop.CANON_EOS_Aperture]) - 1) / 2)
        if Prop.NIKON_ExposureTime in p and p[Prop.NIKON_ExposureTime] != NIKON_BULB:
            seconds = (p[Prop.NIKON_ExposureTime] >> 16) / (p[Prop.NIKON_ExposureTime] & 0xFFFF)
        elif p[Prop.ExposureTime] == NIKON_BULB:
            seconds = BASE_SHUTTER_S
        else:
            seconds = p[Prop.ExposureTime] / 10000.0
        return p[Prop.ExposureIndex], seconds, p[Prop.FNumber] / 100.0

    def exposure_gain(self) -> float:
        iso, shutter_s, fnum = self.exposure()
        return (iso / BASE_ISO) * (shutter_s / BASE_SHUTTER_S) * (BASE_FNUMBER / fnum) ** 2

    def render(self) -> tuple[bytes, np.ndarray]:
        """Photograph the scene (or rig) with the current exposure; the encoded file and the stored-value image."""
        if self.scene is not None:
            shot = self.scene.photograph(gain=self.exposure_gain())[0]  # (H, W, 3) uint16 RGB
        else:
            shot = self._render_rig()
        bgr = np.ascontiguousarray(shot[..., ::-1])
        if self.image_format == "jpeg":
            eight = (bgr >> 8).astype(np.uint8)
            ok, buf = cv2.imencode(".jpg", eight, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        elif self.image_format == "png16":
            ok, buf = cv2.imencode(".png", bgr)
        else:
            ok, buf = cv2.imencode(".tiff", bgr)
        if not ok:
            raise RuntimeError("OpenCV could not encode the emulated photograph")
        return buf.tobytes(), shot

    def _render_rig(self) -> np.ndarray:
        """The own rig showing :attr:`displayed` (a sky backdrop by default), with the object."""
        rig = self.rig
        n = rig.texture_resolution
        images = self.displayed
        if images is None:
            from drivers.virtual.backgrounds import background

            images = {"back": background("sky", n)}
        saved = rig.camera.exposure
        rig.camera.exposure = saved * self.exposure_gain()
        try:
            return rig.photograph(images, with_object=True)  # (H, W, 3) uint16 RGB
        finally:
            rig.camera.exposure = saved

    def _store(self, data: bytes, filename: str, fmt: int, ready_at: float, parent: int = 0, size=(0, 0)) -> StoredObject:
        h = self._next_handle
        self._next_handle += 1
        stamp = format_ptp_datetime(datetime.now())
        self._sequence += 1
        info = ObjectInfo(
            storage_id=STORAGE_ID,
            format=fmt,
            compressed_size=len(data),
            image_width=size[1],
            image_height=size[0],
            image_bit_depth=0 if fmt == Format.Association else (8 if fmt == Format.EXIF_JPEG else 16) * 3,
            parent=parent,
            association_type=1 if fmt == Format.Association else 0,
            sequence_number=0,
            filename=filename,
            capture_date=stamp,
            modification_date=stamp,
        )
        obj = StoredObject(h, info, data, ready_at)
        self.objects[h] = obj
        return obj

    def _capture(self, tid: int) -> tuple[int, tuple[int, ...], None]:
        now = self.clock()
        if now < self.busy_until:
            return Response.DeviceBusy, (), None
        if self._fault("store-full", Op.InitiateCapture) or self._image_count() >= self.capacity_images:
            self._event(Event.StoreFull, 0, (STORAGE_ID,), due=now)
            return Response.StoreFull, (), None
        done = now + self.capture_delay_s
        self.busy_until = done
        if self._folder is None:
            folder = self._store(b"", "100EMU01", Format.Association, ready_at=done)
            self._folder = folder.handle
            self._object_added(folder, done)
        data, shot = self.render()
        self.captures += 1
        ext = {"jpeg": "JPG", "png16": "PNG", "tiff16": "TIF"}[self.image_format]
        obj = self._store(data, f"IMG_{self.captures:04d}.{ext}", self._format_code(), done, self._folder, shot.shape[:2])
        self._object_added(obj, done + self.event_gap_s)
        if self.vendor is None and not self.no_capture_complete:
            self._event(Event.CaptureComplete, tid, (), due=done + 2 * self.event_gap_s)
        return Response.OK, (), None

    def _object_added(self, obj: StoredObject, due: float) -> None:
        if self.vendor == "canon":
            added = EosObjectAdded(obj.handle, STORAGE_ID, obj.info.format, len(obj.data), obj.info.parent, obj.info.filename)
            self.eos_events.append((due, pack_eos_object_added(added)))
            return
        if self.vendor == "nikon":
            self.nikon_events.append((due, (Event.ObjectAdded, obj.handle)))
        if not self.no_object_added:
            self._event(Event.ObjectAdded, 0, (obj.handle,), due=due)

    def _event(self, code: int, tid: int, params: tuple[int, ...], due: float | None = None) -> None:
        if self.vendor == "canon":
            return  # EOS bodies report through GetEvent, not the interrupt pipe
        if self._fault("drop-event", event=code):
            return
        late = self._fault("late-event", event=code)
        when = (self.clock() if due is None else due) + (late.delay_s or 0.0 if late else 0.0)
        self.events.append((when, pack_container(ContainerType.EVENT, code, tid, params)))
        self.events.sort(key=lambda e: e[0])

    # ------------------------------------------------------------------ device -> host

    def bulk_read(self, buff: Any, timeout_ms: int) -> int:
        """Fill ``buff`` from the bulk-in queue with USB packet semantics; returns the count."""
        deadline = time.monotonic() + timeout_ms / 1000.0
        size = len(buff)
        mps = self.mps
        got = 0
        out = memoryview(buff).cast("B")
        while True:
            with self.lock:
                if not self.present:
                    raise _no_device()
                if EP_IN in self.halted:
                    raise _pipe()
                while self.bulk_in and not self.hung:
                    item = self.bulk_in[0]
                    if isinstance(item, _Marker):  # the device vanishes mid-transfer: the read fails
                        self.bulk_in.popleft()
                        kind, _, arg = item.action.partition(":")
                        if kind == "unplug":
                            self._unplug(None if arg == "None" else float(arg))
                            raise _no_device()
                        continue
                    rem = len(item)
                    if rem == 0:  # a zero-length packet ends the transfer
                        self.bulk_in.popleft()
                        return got
                    space = size - got
                    if rem >= mps:
                        take = min(rem // mps, space // mps) * mps
                        if take == 0:
                            if space:
                                raise _usb_error("Overflow", -8, errno.EOVERFLOW)
                            return got
                        out[got : got + take] = item[:take]
                        got += take
                        if take == rem:
                            self.bulk_in.popleft()
                        else:
                            self.bulk_in[0] = item[take:]
                        if got == size:
                            return got
                        continue
                    if rem > space:
                        raise _usb_error("Overflow", -8, errno.EOVERFLOW)
                    out[got : got + rem] = item
                    got += rem
                    self.bulk_in.popleft()
                    return got  # a short packet ends the transfer
            if time.monotonic() >= deadline:
                raise _timeout_error()
            time.sleep(min(0.002, max(0.0, deadline - time.monotonic())))

    def intr_read(self, buff: Any, timeout_ms: int) -> int:
        deadline = time.monotonic() + timeout_ms / 1000.0
        while True:
            with self.lock:
                if not self.present:
                    raise _no_device()
                if EP_INT in self.halted:
                    raise _pipe()
                now = self.clock()
                if self.events and self.events[0][0] <= now and not self.hung:
                    _, packet = self.events.pop(0)
                    n = min(len(packet), len(buff))
                    memoryview(buff).cast("B")[:n] = packet[:n]
                    return n
                wait = deadline - time.monotonic()
                if self.events:
                    wait = min(wait, max(0.0, self.events[0][0] - now))
            if time.monotonic() >= deadline:
                raise _timeout_error()
            time.sleep(min(0.005, max(0.0005, wait)))

    def control(self, bm: int, request: int, value: int, index: int, data: Any) -> int:
        with self.lock:
            if not self.present:
                raise _no_device()
            rtype = (bm >> 5) & 3
            device_to_host = bool(bm & 0x80)
            if rtype == 0 and request == 6 and device_to_host:  # GET_DESCRIPTOR
                dtype, idx = value >> 8, value & 0xFF
                if dtype != 3:
                    raise _pipe()
                if idx == 0:
                    blob = bytes([4, 3, 0x09, 0x04])
                else:
                    text = {1: self.device_info().manufacturer, 2: "Emulated PTP camera", 3: self.serial}.get(idx)
                    if text is None:
                        raise _pipe()
                    enc = text.encode("utf-16-le")
                    blob = bytes([2 + len(enc), 3]) + enc
                n = min(len(blob), len(data))
                data[:n] = type(data)("B", blob[:n])
                return n
            if rtype == 1:  # class
                if request == ClassRequest.DEVICE_RESET and not device_to_host:
                    self.class_device_reset()
                    return 0
                if request == ClassRequest.GET_DEVICE_STATUS and device_to_host:
                    if self.hung:
                        raise _timeout_error()
                    stalled = sorted(self.halted)
                    blob = pack_device_status(self.status_code, stalled)
                    n = min(len(blob), len(data))
                    data[:n] = type(data)("B", blob[:n])
                    return n
                if request == ClassRequest.CANCEL and not device_to_host:
                    self.bulk_in.clear()
                    self._await_data = None
                    return len(data)
            raise _pipe()

    def clear_halt(self, ep: int) -> None:
        with self.lock:
            if not self.present:
                raise _no_device()
            self.halted.discard(ep)
            if not self.halted:
                self.status_code = Response.OK

    # ------------------------------------------------------------------ descriptors

    def device_descriptor(self) -> SimpleNamespace:
        vid, pid = _VENDOR_USB_IDS[self.vendor]
        return SimpleNamespace(
            bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0, bDeviceSubClass=0, bDeviceProtocol=0,
            bMaxPacketSize0=64, idVendor=vid, idProduct=pid, bcdDevice=0x0100, iManufacturer=1, iProduct=2,
            iSerialNumber=3, bNumConfigurations=1, address=self.address, bus=1, port_number=1, port_numbers=(1,),
            speed=3,
        )

    @staticmethod
    def configuration_descriptor() -> SimpleNamespace:
        return SimpleNamespace(
            bLength=9, bDescriptorType=2, wTotalLength=39, bNumInterfaces=1, bConfigurationValue=1,
            iConfiguration=0, bmAttributes=0xC0, bMaxPower=50, extra_descriptors=[],
        )

    @staticmethod
    def interface_descriptor() -> SimpleNamespace:
        return SimpleNamespace(
            bLength=9, bDescriptorType=4, bInterfaceNumber=0, bAlternateSetting=0, bNumEndpoints=3,
            bInterfaceClass=6, bInterfaceSubClass=1, bInterfaceProtocol=1, iInterface=0, extra_descriptors=[],
        )

    def endpoint_descriptor(self, index: int) -> SimpleNamespace:
        address, attributes, size, interval = [
            (EP_IN, 2, self.mps, 0),
            (EP_OUT, 2, self.mps, 0),
            (EP_INT, 3, self.int_mps, 8),
        ][index]
        return SimpleNamespace(
            bLength=7, bDescriptorType=5, bEndpointAddress=address, bmAttributes=attributes, wMaxPacketSize=size,
            bInterval=interval, bRefresh=0, bSynchAddress=0, extra_descriptors=[],
        )


class _Handle:
    _ids = 0

    def __init__(self, camera: EmulatedCamera) -> None:
        _Handle._ids += 1
        self.id = _Handle._ids
        self.camera = camera
        self.generation = camera.generation
        self.configuration = 1


class EmulatedBackend(usb.backend.IBackend):
    """pyusb backend whose bus holds :class:`EmulatedCamera` devices."""

    def __init__(self, *cameras: EmulatedCamera) -> None:
        super().__init__()
        self.cameras = list(cameras)

    def add(self, camera: EmulatedCamera) -> EmulatedCamera:
        self.cameras.append(camera)
        return camera

    # enumeration and descriptors
    def enumerate_devices(self):
        return [c for c in self.cameras if c.check_present()]

    def get_parent(self, dev):
        return None

    def get_device_descriptor(self, dev):
        return dev.device_descriptor()

    def get_configuration_descriptor(self, dev, config):
        if config != 0:
            raise IndexError("configuration index out of range")
        return dev.configuration_descriptor()

    def get_interface_descriptor(self, dev, intf, alt, config):
        if config != 0 or intf != 0 or alt != 0:
            raise IndexError("interface index out of range")
        return dev.interface_descriptor()

    def get_endpoint_descriptor(self, dev, ep, intf, alt, config):
        if config != 0 or intf != 0 or alt != 0 or not 0 <= ep < 3:
            raise IndexError("endpoint index out of range")
        return dev.endpoint_descriptor(ep)

    # handles
    def _live(self, h: _Handle) -> EmulatedCamera:
        cam = h.camera
        if not cam.check_present() or h.generation != cam.generation:
            raise _no_device()
        return cam

    def open_device(self, dev):
        if not dev.check_present():
            raise _no_device()
        return _Handle(dev)

    def close_device(self, dev_handle):
        cam = dev_handle.camera
        with cam.lock:
            if cam.claimed_by == dev_handle.id:
                cam.claimed_by = None

    def set_configuration(self, dev_handle, config_value):
        self._live(dev_handle)
        dev_handle.configuration = config_value

    def get_configuration(self, dev_handle):
        self._live(dev_handle)
        return dev_handle.configuration

    def set_interface_altsetting(self, dev_handle, intf, altsetting):
        self._live(dev_handle)

    def claim_interface(self, dev_handle, intf):
        cam = self._live(dev_handle)
        with cam.lock:
            if cam._fault("claimed") or (cam.claimed_by not in (None, dev_handle.id)):
                raise _usb_error("Resource busy", -6, errno.EBUSY)
            cam.claimed_by = dev_handle.id

    def release_interface(self, dev_handle, intf):
        cam = dev_handle.camera
        with cam.lock:
            if cam.claimed_by == dev_handle.id:
                cam.claimed_by = None

    def is_kernel_driver_active(self, dev_handle, intf):
        return False

    def detach_kernel_driver(self, dev_handle, intf):
        pass

    def attach_kernel_driver(self, dev_handle, intf):
        pass

    # transfers
    def _claimed(self, dev_handle) -> EmulatedCamera:
        cam = self._live(dev_handle)
        if cam.claimed_by != dev_handle.id:
            raise _usb_error("Resource busy", -6, errno.EBUSY)
        return cam

    def bulk_write(self, dev_handle, ep, intf, data, timeout):
        cam = self._claimed(dev_handle)
        if ep != EP_OUT:
            raise _pipe()
        return cam.bulk_write(bytes(data))

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        cam = self._claimed(dev_handle)
        if ep != EP_IN:
            raise _pipe()
        return cam.bulk_read(buff, timeout)

    def intr_read(self, dev_handle, ep, intf, buff, timeout):
        cam = self._claimed(dev_handle)
        if ep != EP_INT:
            raise _pipe()
        return cam.intr_read(buff, timeout)

    def ctrl_transfer(self, dev_handle, bmRequestType, bRequest, wValue, wIndex, data, timeout):
        cam = self._live(dev_handle)
        return cam.control(bmRequestType, bRequest, wValue, wIndex, data)

    def clear_halt(self, dev_handle, ep):
        self._live(dev_handle).clear_halt(ep)

    def reset_device(self, dev_handle):
        self._live(dev_handle).usb_reset()


_EMULATOR_OPTIONS = {
    "image_format", "jpeg_quality", "vendor", "no_capture_complete", "no_object_added", "send_zlp",
    "capture_delay_s", "serial", "capacity_images", "unknown_length_from",
    "scene", "resolution", "spp", "gamma", "noise", "seed", "camera_model", "texture_resolution", "imperfections",
}
#: The emulate options that define what is photographed (the rest are EmulatedCamera parameters);
#: they mean what the virtual camera's settings of the same names mean.
_SCENE_OPTIONS = {"scene", "resolution", "spp", "gamma", "noise", "seed", "camera_model", "texture_resolution", "imperfections"}
#: Where they differ from the virtual camera's own defaults: a small, quick rig.
_SCENE_DEFAULTS = {"resolution": 48, "spp": 2}


def _scene_settings(options: Mapping[str, Any], device: str) -> Any:
    """The :class:`~drivers.virtual.devices.CameraSettings` of the emulate options that define the scene."""
    from pydantic import ValidationError

    from drivers.ptp.errors import PTPSettingError
    from drivers.virtual.devices import CameraSettings

    given = {k: v for k, v in options.items() if k in _SCENE_OPTIONS}
    try:
        return CameraSettings(**{**_SCENE_DEFAULTS, **given}, bit_depth=16)
    except ValidationError as exc:
        problems = "; ".join(
            ".".join(map(str, e["loc"])) + ": " * bool(e["loc"]) + e["msg"].removeprefix("Value error, ")
            for e in exc.errors()
        )
        raise PTPSettingError(device, f"emulate: {problems}") from None


def _rig_world(context: Any) -> Any:
    """The context's virtual world if the rig has monitors for an emulated camera to photograph, else None.

    Those are virtual displays (``drivers.virtual.devices.WORLD_KEY``) or
    screens registered by other display drivers (``SCREENS_KEY``); the
    registry creates every display before the camera, so they are known here.
    """
    shared = getattr(context, "shared", None)
    if not isinstance(shared, dict):
        return None
    from drivers.virtual.devices import SCREENS_KEY, WORLD_KEY, VirtualWorld

    world = shared.get(WORLD_KEY)
    if not shared.get(SCREENS_KEY) and (world is None or not world.faces):
        return None
    return VirtualWorld.of(context)


def make_emulator(options: Mapping[str, Any], rig: Any = None, device: str = "ptp", context: Any = None) -> EmulatedCamera:
    """An :class:`EmulatedCamera` from a profile's ``emulate`` mapping.

    ``scene``, ``resolution``, ``spp``, ``gamma``, ``noise``, ``seed``,
    ``camera_model``, ``texture_resolution`` and ``imperfections`` define
    what it photographs, as the virtual camera's settings of those names do
    (:class:`drivers.virtual.devices.CameraSettings`; ``camera_model:
    realistic`` for a camera and monitors like a real rig's); the other keys
    are :class:`EmulatedCamera` parameters. In order:

    * ``rig`` given: that :class:`~drivers.virtual.VirtualRig`;
    * ``context`` (the registry's :class:`~drivers.registry.DriverContext`)
      whose rig has virtual displays or registered screens: the rig's
      :class:`~drivers.virtual.devices.VirtualWorld`, configured from those
      keys as a virtual camera's settings would (the monitors' texels per
      side, ``texture_resolution`` or else ``resolution``, must equal the
      profile's ``patterns.resolution``); the camera photographs what the
      monitors show at each capture, with the object as the virtual operator
      left it;
    * otherwise a rig of its own built from those keys (a camera alone).
    """
    from drivers.ptp.errors import PTPSettingError

    unknown = sorted(set(options) - _EMULATOR_OPTIONS)
    if unknown:
        raise PTPSettingError(device, f"unknown emulate option(s) {', '.join(unknown)}; known: {', '.join(sorted(_EMULATOR_OPTIONS))}")
    kwargs = {k: v for k, v in options.items() if k not in _SCENE_OPTIONS}
    world = _rig_world(context) if rig is None else None
    if world is not None:
        settings = _scene_settings(options, device)
        try:
            camera = EmulatedCamera(**kwargs)  # its own parameters checked before the world is touched
        except (TypeError, ValueError) as exc:
            raise PTPSettingError(device, f"emulate: {exc}") from None
        world.configure(device, settings)
        camera.scene = world
        return camera
    if rig is None and _SCENE_OPTIONS & set(options):
        from drivers.virtual.geometry import FACES
        from envmatte.errors import SimulationError

        settings = _scene_settings(options, device)
        try:
            rig = settings.build_rig(tuple(FACES), settings.sensor())
        except SimulationError as exc:
            raise PTPSettingError(device, f"emulate: {exc}") from None
    try:
        return EmulatedCamera(rig=rig, **kwargs)
    except (TypeError, ValueError) as exc:
        raise PTPSettingError(device, f"emulate: {exc}") from None


#: The key of a :class:`drivers.registry.DriverContext`'s ``shared`` dict that may carry the
#: :class:`~drivers.virtual.VirtualRig` an emulated camera photographs.
CONTEXT_RIG = "drivers.ptp.virtual_rig"


class EmulatedPTPSettings(PTPSettings):
    """The settings of ``ptp-emulated``: :class:`~drivers.ptp.camera.PTPSettings` plus ``emulate``."""

    emulate: Union[bool, dict[str, Any], None] = None

    @field_validator("emulate")
    @classmethod
    def _emulate_options(cls, emulate: Any) -> Any:
        if isinstance(emulate, Mapping):
            for key in emulate:
                if key not in _EMULATOR_OPTIONS:
                    raise ValueError(f"{key}: {unknown_key(str(key), sorted(_EMULATOR_OPTIONS), what='emulate option')}")
            try:
                _scene_settings(emulate, "camera")
            except PTPSettingError as exc:
                raise ValueError(exc.reason) from None
        return emulate

    @property
    def texels(self) -> int:
        """The monitors' texels per side it photographs (the profile's ``patterns.resolution``)."""
        return _scene_settings(self.emulate if isinstance(self.emulate, Mapping) else {}, "camera").texels


class EmulatedPTPCamera(PTPCamera):
    """The PTP driver over an :class:`EmulatedCamera` on its own emulated USB bus.

    ``settings`` are :class:`~drivers.ptp.camera.PTPCamera`'s plus
    ``emulate``, the mapping :func:`make_emulator` takes (``true`` or absent:
    its defaults). The body's photometric response is its sensor's unless
    the ``response`` setting says otherwise.
    """

    def __init__(self, name: str, settings: Mapping[str, Any] | None = None, *, rig: Any = None, context: Any = None) -> None:
        settings = dict(settings or {})
        emulate = settings.pop("emulate", None)
        if emulate is not None and not isinstance(emulate, (bool, Mapping)):
            raise PTPSettingError(name, f"emulate = {emulate!r}; it must be true or a mapping of emulate options")
        self.emulate = dict(emulate) if isinstance(emulate, Mapping) else {}
        backend = EmulatedBackend()
        super().__init__(name, settings, backend=backend)  # the body's settings checked before the world is touched
        self.emulator = backend.add(make_emulator(self.emulate, rig=rig, device=name, context=context))

    @property
    def response(self) -> Mapping[str, Any]:
        if self._response is not None:
            return dict(self._response)
        white = 255 if self.emulator.image_format == "jpeg" else 65535
        return {"kind": "gamma", "gamma": self.emulator.sensor.gamma, "white": white}

    def open(self) -> None:
        if self._owner is None:
            self.emulator.prepare()  # trace the emulated rig now, not during the first capture's transfer
        super().open()

    def configure(self, settings: Mapping[str, Any]) -> None:
        """:meth:`PTPCamera.configure`; ``emulate``, fixed at creation, may be passed with its value."""
        settings = dict(settings)
        emulate = settings.pop("emulate", None)
        if emulate is not None and (dict(emulate) if isinstance(emulate, Mapping) else {}) != self.emulate:
            raise PTPSettingError(self.name, "cannot change emulate of an open camera; edit the rig profile and restart")
        super().configure(settings)


@publishes(EmulatedPTPSettings)
def create_camera(name: str, settings: Mapping[str, Any] | None = None, context: Any = None) -> EmulatedPTPCamera:
    """The ``envmatte.cameras`` entry point ``ptp-emulated``: ``factory(name, settings, context) -> device``.

    ``context`` is the registry's :class:`~drivers.registry.DriverContext`
    (or a plain mapping); its ``shared`` dict may carry :data:`CONTEXT_RIG`
    (``"drivers.ptp.virtual_rig"``), the rig the camera photographs. Without
    it, the camera in a rig of virtual displays or registered screens
    photographs the rig's virtual world, and alone a rig of its own (see
    :func:`make_emulator`). No I/O happens until :meth:`PTPCamera.open`.
    """
    return EmulatedPTPCamera(name, settings, rig=_from_context(context, "virtual_rig"), context=context)


#: What ``rigctl doctor`` says of an emulated camera: there is no hardware to look for.
EMULATED = Verdict(OK, "ok (ptp-emulated): a PTP camera in software on an emulated USB bus, nothing to plug in")

#: Its part of ``rigctl doctor`` (entry point ``ptp-emulated`` in ``envmatte.doctor``).
CHECK = DoctorCheck(devices=(("camera", "ptp-emulated"),), check=lambda specs, _: [[EMULATED] for _spec in specs])
