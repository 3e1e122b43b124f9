"""The PTP camera driver: :class:`PTPCamera` implements :class:`drivers.protocols.Camera`.

One thread owns the device: every public method hands a job to it and waits
(bounded by the call's ``timeout``), so transactions never interleave; while
idle, that thread polls the interrupt endpoint and queues events, and the
queue is drained before each capture so a late event from one picture
cannot be mistaken for the next.

A capture is complete when both ObjectAdded (of a non-folder object) and
CaptureComplete have arrived. Bodies that send only one of them are handled
(``capture_events`` setting): in ``auto`` mode a missing CaptureComplete is
accepted after ``event_grace_s``, a missing ObjectAdded is made up for by
diffing the object handles listed before and after, and the quirk is
remembered for the next pictures. A StoreFull event or response is an error.

Settings (profile ``camera.settings``; every key optional):

==========================  ==========================================================
``vendor_id``, ``product_id``  match this USB id (int or "0x04a9")
``serial``                  match this USB serial number
``exposure_s``, ``iso``, ``aperture``  exposure applied at open (see :mod:`drivers.ptp.props`;
                            ``shutter`` is another name for ``exposure_s``)
``timeout_s``               per-transfer timeout (5)
``capture_timeout_s``       longest from trigger to picture on the card (30)
``capture_events``          auto | both | object-added | capture-complete | poll
``event_grace_s``           how long auto waits for the second event (0.5)
``vendor``                  auto | standard | canon | nikon
``delete_after_download``   delete the object from the card once downloaded (true)
``download_dir``            keep each downloaded file there (default: a temporary file)
``response``                the photometric response for the manifest
``busy_retries``, ``reset_timeout_s``, ``reconnect_timeout_s``, ``recover``  recovery limits
``poll_interval_s``         idle event polling and EOS GetEvent polling (0.05)
``chunk_bytes``             objects larger than this are downloaded with GetPartialObject in
                            pieces of this size, where the body has it (4 MiB)
``chunk_retries``           a failed piece is fetched again this many times (2)
==========================  ==========================================================

The emulated body (:mod:`drivers.ptp.emulator`) is a separate driver,
``ptp-emulated``: its factory builds this class over the emulated pyusb
backend, so this module never imports its twin.

:meth:`PTPCamera.configure` takes exposure settings; it also accepts the
camera's whole profile ``settings`` (the engine passes them), where every
other key must repeat the value the camera was created with. Each value is
mapped to the nearest one the body allows (its GetDevicePropDesc list or
range, or the Canon EOS allowed lists), set, and read back; what the body
then holds is what :meth:`PTPCamera.exposure_settings` returns and what
each capture's :class:`~drivers.protocols.Exposure` meta reports
(``exposure_s``, ``iso``, ``aperture``: seconds, ISO, f-number, None where
automatic or unknown), with ``capture_date`` (ISO 8601, from ObjectInfo).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import queue
import tempfile
import threading
import time
from collections import deque
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path
from typing import Annotated, Any, BinaryIO, Callable, Literal, Mapping, Optional, Union

import numpy as np
import usb.core
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from drivers.protocols import Exposure
from drivers.ptp.codes import ALL, DECODABLE_FORMATS, Event, Format, Op, Response, describe
from drivers.ptp.errors import (
    PTPCaptureError,
    PTPError,
    PTPImageError,
    PTPProtocolError,
    PTPResponseError,
    PTPSettingError,
    PTPTimeout,
    PTPTransportError,
    relabel,
)
from drivers.ptp.parser import (
    Container,
    DeviceInfo,
    ObjectInfo,
    PropDesc,
    parse_ptp_datetime,
    parse_u32_array,
)
from drivers.ptp.props import SETTINGS, canonical, choose, human, wanted
from drivers.ptp.session import Session
from drivers.ptp.transport import USBTransport
from drivers.ptp.vendors import PLUGINS, VendorPlugin, select
from drivers.settings import parse_settings, publishes
from envmatte.errors import DeviceError, ImageReadError
from envmatte.images import read_image

log = logging.getLogger("drivers.ptp")

CaptureMode = Literal["auto", "both", "object-added", "capture-complete", "poll"]
#: The largest object GetObject will stream when the camera does not say its size.
MAX_OBJECT = 4 << 30
#: GetPartialObject pieces: 4 MiB, as a compromise between few transactions and little to redo.
CHUNK_BYTES = 4 << 20

DEFAULT_RESPONSE = {"kind": "gamma", "gamma": 2.2, "white": 255}

def _seconds(value: Any) -> float:
    try:
        seconds = float(value)
    except (TypeError, ValueError):
        seconds = float("nan")
    if not seconds > 0:
        raise ValueError("it must be a positive number of seconds")
    return seconds


def _usb_id(value: Any) -> int | None:
    if value is None:
        return None
    try:
        out = int(value, 0) if isinstance(value, str) else int(value)
    except (TypeError, ValueError):
        raise ValueError("not a USB id; use e.g. 0x04a9") from None
    if not 0 <= out <= 0xFFFF:
        raise ValueError("outside 0x0000..0xffff")
    return out


Seconds = Annotated[float, BeforeValidator(_seconds)]
UsbId = Annotated[Optional[int], BeforeValidator(_usb_id)]


class PTPSettings(BaseModel):
    """The camera's settings (profile ``camera.settings``), validated; see the module docstring."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    vendor_id: UsbId = None
    product_id: UsbId = None
    serial: Optional[Union[str, int]] = None
    exposure_s: Any = None
    iso: Any = None
    shutter: Any = None
    aperture: Any = None
    timeout_s: Seconds = 5.0
    capture_timeout_s: Seconds = 30.0
    capture_events: CaptureMode = "auto"
    event_grace_s: Seconds = 0.5
    vendor: str = "auto"
    delete_after_download: bool = True
    download_dir: Optional[str] = None
    response: Optional[dict[str, Any]] = None
    busy_retries: int = Field(20, ge=0)
    reset_timeout_s: Seconds = 5.0
    reconnect_timeout_s: Seconds = 5.0
    recover: bool = True
    poll_interval_s: Seconds = 0.05
    chunk_bytes: int = Field(CHUNK_BYTES, ge=512)
    chunk_retries: int = Field(2, ge=0)

    @field_validator("exposure_s", "iso", "shutter", "aperture")
    @classmethod
    def _exposure(cls, value: Any, info: ValidationInfo) -> Any:
        # Kept as given (configure maps it onto what the body offers); refused here if it is no value at all.
        if value is not None:
            try:
                wanted("", canonical(info.field_name), value, name=info.field_name)
            except PTPSettingError as exc:
                raise ValueError(exc.reason) from None
        return value

    @field_validator("vendor")
    @classmethod
    def _known_vendor(cls, vendor: str) -> str:
        if vendor != "auto" and vendor not in PLUGINS:
            raise ValueError(f"use one of auto, {', '.join(PLUGINS)}")
        return vendor

    @field_validator("response", mode="before")
    @classmethod
    def _response_mapping(cls, response: Any) -> Any:
        if response is not None and not isinstance(response, Mapping):
            raise ValueError("response must be a mapping such as {kind: gamma, gamma: 2.2, white: 255}")
        return response

    @model_validator(mode="after")
    def _one_exposure_time(self) -> "PTPSettings":
        if self.shutter is not None and self.exposure_s is not None:
            raise ValueError("give exposure_s or shutter (the same setting), not both")
        return self


#: Every setting's default.
_SETTINGS: dict[str, Any] = {key: field.default for key, field in PTPSettings.model_fields.items()}


class _Owner(threading.Thread):
    """The one thread that talks to the device."""

    def __init__(self, name: str, idle: Callable[[], None], interval: float) -> None:
        super().__init__(name=f"ptp-{name}", daemon=True)
        self.jobs: queue.Queue = queue.Queue()
        self.idle = idle
        self.interval = interval
        self.idle_enabled = False

    def submit(self, fn: Callable[[], Any]) -> Future:
        fut: Future = Future()
        self.jobs.put((fn, fut))
        return fut

    def stop(self) -> None:
        self.jobs.put(None)

    def run(self) -> None:
        while True:
            try:
                job = self.jobs.get(timeout=self.interval)
            except queue.Empty:
                if self.idle_enabled:
                    try:
                        self.idle()
                    except Exception as exc:  # never let idle polling kill the owner
                        log.debug("%s: idle event poll: %s", self.name, exc)
                continue
            if job is None:
                return
            fn, fut = job
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn())
            except BaseException as exc:
                fut.set_exception(exc)


class PTPCamera:
    """A PTP/USB camera. Construct cheaply; :meth:`open` does the I/O.

    ``backend`` (a pyusb backend) overrides libusb, e.g. an
    :class:`~drivers.ptp.emulator.EmulatedBackend`.
    """

    def __init__(
        self,
        name: str,
        settings: Mapping[str, Any] | None = None,
        *,
        backend: Any = None,
    ) -> None:
        self.name = name
        settings = dict(settings or {})
        parsed = parse_settings(PTPSettings, name, "PTP camera", settings, error=PTPSettingError)
        # As given, for configure() to compare the profile's settings with; ``parsed`` for the values.
        self.settings = {**_SETTINGS, **settings}
        self.timeout_s = parsed.timeout_s
        self.capture_timeout_s = parsed.capture_timeout_s
        self.capture_events = parsed.capture_events
        self.event_grace_s = parsed.event_grace_s
        self.poll_interval_s = parsed.poll_interval_s
        self.chunk_bytes = parsed.chunk_bytes
        self.chunk_retries = parsed.chunk_retries
        self.delete_after_download = parsed.delete_after_download
        self.download_dir = None if parsed.download_dir is None else Path(parsed.download_dir)
        # setting -> (its name as given, value), applied at open
        given = ("exposure_s", "shutter", "iso", "aperture")
        self._exposure = {canonical(k): (k, getattr(parsed, k)) for k in given if getattr(parsed, k) is not None}
        self._response = parsed.response
        self.transport = USBTransport(
            name,
            vendor_id=parsed.vendor_id,
            product_id=parsed.product_id,
            serial=None if parsed.serial is None else str(parsed.serial),
            backend=backend,
        )
        self.session = Session(
            self.transport,
            timeout_s=self.timeout_s,
            busy_retries=parsed.busy_retries,
            reset_timeout_s=parsed.reset_timeout_s,
            reconnect_timeout_s=parsed.reconnect_timeout_s,
            recover=parsed.recover,
        )
        self.info: DeviceInfo | None = None
        self.plugin: VendorPlugin = VendorPlugin()
        self.storage_ids: tuple[int, ...] = ()
        self._owner: _Owner | None = None
        self._events: deque[Container] = deque(maxlen=1024)
        self._descs: dict[int, PropDesc] = {}
        self._settled: dict[int, float | None] = {}  # property code -> what the body holds (seconds, ISO, f-number)
        self._learned: str | None = None
        self._store_full = False

    # ------------------------------------------------------------------ plumbing

    def __repr__(self) -> str:
        return f"PTPCamera({self.name!r}, {'open' if self._owner else 'closed'})"

    def _run(self, fn: Callable[[], Any], timeout: float, what: str, *, drain: bool = True) -> Any:
        owner = self._owner
        if owner is None:
            raise PTPTransportError(self.name, f"cannot {what}: the camera is not open (call open() first)")
        if threading.current_thread() is owner:
            return self._guard(fn)

        def job() -> Any:
            if drain and self.transport.is_open:
                try:
                    self._pump(0.001)  # events first, then the operation
                except (PTPError, usb.core.USBError) as exc:
                    log.debug("%s: event poll before %s: %s", self.name, what, exc)  # the operation meets it too
            return self._guard(fn)

        fut = owner.submit(job)
        try:
            return fut.result(timeout=timeout)
        except FutureTimeout:
            fut.cancel()
            raise PTPTimeout(self.name, f"{what} did not finish within {timeout:g} s") from None

    def _budget(self) -> float:
        """Worst case of one transaction through the whole recovery ladder."""
        s = self.session
        return 6 * self.timeout_s + s.reset_timeout_s + 2 * s.reconnect_timeout_s + 1.0

    def _guard(self, fn: Callable[[], Any]) -> Any:
        try:
            return fn()
        except DeviceError as exc:
            raise relabel(exc, self.name) from exc.__cause__
        except usb.core.USBError as exc:  # anything the transport did not translate
            raise PTPTransportError(self.name, f"USB error: {exc}", getattr(exc, "errno", None)) from exc

    @property
    def frame(self) -> str:
        """A body's photographs see the rig in perspective: always registered."""
        return "camera"

    @property
    def response(self) -> Mapping[str, Any]:
        if self._response is not None:
            return dict(self._response)
        return dict(DEFAULT_RESPONSE)

    @property
    def device_info(self) -> DeviceInfo | None:
        return self.info

    # ------------------------------------------------------------------ lifecycle

    def open(self) -> None:
        if self._owner is not None:
            return
        owner = _Owner(self.name, self._idle_poll, self.poll_interval_s)
        owner.start()
        self._owner = owner
        limit = 4 * self._budget()
        try:
            self._run(self._open_job, limit, "open the camera", drain=False)
        except BaseException:
            self._shutdown(owner, close_session=False)
            raise
        owner.idle_enabled = True

    def _open_job(self) -> None:
        self.transport.open()
        try:
            reply = self.session.call(Op.GetDeviceInfo, want_data=True)
            self.info = DeviceInfo.parse(reply.data or b"")
            log.info(
                "%s: %s %s (serial %s, %s, vendor extension %s)",
                self.name,
                self.info.manufacturer,
                self.info.model,
                self.info.serial_number or "none",
                self.transport.description,
                f"0x{self.info.vendor_extension_id:08x}",
            )
            self.session.open_session()
            self.session.on_reopen = self._after_reopen
            self.plugin = select(self.info, str(self.settings["vendor"]), self.name)
            log.info("%s: vendor plugin %s", self.name, self.plugin.name)
            self.plugin.on_open(self)
            ids = parse_u32_array(self.session.call(Op.GetStorageIDs, want_data=True).data or b"", "StorageIDs")
            self.storage_ids = tuple(i for i in ids if i & 0xFFFF)  # low half 0: no medium in the slot
            if not self.storage_ids:
                log.warning("%s: no storage (memory card) reported; captures may fail with StoreFull", self.name)
            if self._exposure:
                self._configure_job(self._exposure)
        except BaseException:
            self.transport.close()
            raise

    def _after_reopen(self) -> None:
        self._descs.clear()
        self._settled.clear()

    def close(self) -> None:
        owner, self._owner = self._owner, None
        if owner is None:
            return
        self._shutdown(owner, close_session=True)

    def _shutdown(self, owner: _Owner, *, close_session: bool) -> None:
        owner.idle_enabled = False

        def job() -> None:
            try:
                if close_session and self.transport.is_open:
                    self.session.close_session()
            except PTPError as exc:
                log.debug("%s: CloseSession: %s", self.name, exc.reason)
            finally:
                self.transport.close()

        fut = owner.submit(job)
        try:
            fut.result(timeout=max(2.0, self.timeout_s) + 1.0)
        except FutureTimeout:
            log.warning("%s: the device thread did not finish closing in time", self.name)
        except PTPError:
            pass
        owner.stop()
        owner.join(timeout=5.0)
        self._owner = None

    def __enter__(self) -> "PTPCamera":
        self.open()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------------ events

    def _idle_poll(self) -> None:
        if self.transport.is_open:
            self._pump(0.001)

    def _pump(self, timeout: float, limit: int = 32) -> None:
        """Move what the interrupt endpoint has into the event queue."""
        for _ in range(limit):
            ev = self.session.poll_event(timeout)
            if ev is None:
                return
            self._note(ev)
            self._events.append(ev)
            timeout = 0.001

    def _note(self, ev: Container) -> None:
        if ev.code == Event.DevicePropChanged and ev.params:
            self.property_changed(ev.params[0])
        elif ev.code == Event.StoreFull:
            self._store_full = True
        elif ev.code in (Event.DeviceReset, Event.UnreportedStatus):
            log.warning("%s: the camera sent %s", self.name, describe(Event, ev.code))

    def property_changed(self, code: int) -> None:
        """Forget what is known of property ``code``: the body reported a change."""
        self._descs.pop(code, None)
        self._settled.pop(code, None)

    def drain_events(self) -> list[Container]:
        """Empty the interrupt endpoint and the queue; returns what was pending."""
        self._pump(0.001)
        out = list(self._events)
        self._events.clear()
        if out:
            log.debug("%s: drained %d pending event(s) before the next operation", self.name, len(out))
        return out

    def _next_event(self, timeout: float) -> Container | None:
        if self._events:
            return self._events.popleft()
        ev = self.session.poll_event(timeout)
        if ev is not None:
            self._note(ev)
        return ev

    # ------------------------------------------------------------------ objects

    def handles(self) -> set[int]:
        data = self.session.call(Op.GetObjectHandles, (ALL, 0, 0), want_data=True).data or b""
        return set(parse_u32_array(data, "ObjectHandles"))

    def object_info(self, handle: int) -> ObjectInfo:
        data = self.session.call(Op.GetObjectInfo, (handle,), want_data=True).data or b""
        return ObjectInfo.parse(data)

    def check_capture_reply(self, op: int, code: int) -> None:
        if code == Response.OK:
            return
        if code == Response.StoreFull or self._store_full:
            raise PTPCaptureError(
                self.name, "the camera's memory card is full (StoreFull); free space on it or insert another card"
            )
        if code == Response.StoreNotAvailable:
            raise PTPCaptureError(self.name, "the camera has no usable memory card (StoreNotAvailable); insert one")
        raise PTPResponseError(self.name, op, code)

    def _diff(self, before: set[int], seen: set[int]) -> list[tuple[int, ObjectInfo]]:
        out = []
        for h in sorted(self.handles() - before - seen):
            seen.add(h)
            info = self.object_info(h)
            if not info.is_folder:
                out.append((h, info))
        return out

    def fallback_diff(self, before: set[int], seen: set[int], why: str) -> list[tuple[int, ObjectInfo]]:
        found = self._diff(before, seen)
        if found:
            log.warning("%s: recovery: %s; found the picture by diffing object handles", self.name, why)
            return found
        raise PTPTimeout(
            self.name,
            f"no picture within {self.capture_timeout_s:g} s of the trigger ({why}); check that the lens is on manual "
            "focus (autofocus that cannot lock blocks the shutter), that a card is in and unlocked, and "
            "capture_timeout_s for long exposures",
        )

    def _mode(self) -> str:
        return self._learned or self.capture_events

    def wait_capture(
        self, before: set[int], tid: int, deadline: float, mode: str | None = None
    ) -> list[tuple[int, ObjectInfo]]:
        """Wait for the events of the capture started in transaction ``tid``; returns its new objects."""
        mode = mode or self._mode()
        found: list[tuple[int, ObjectInfo]] = []
        seen = set(before)
        complete = False
        t_added = t_complete = None
        last_diff = 0.0
        while True:
            now = time.monotonic()
            if found and (complete or mode == "object-added"):
                break
            if found and mode == "auto" and now - t_added >= self.event_grace_s:
                log.warning(
                    "%s: quirk: ObjectAdded but no CaptureComplete within %.2f s; accepting the picture "
                    "(capture_events: object-added from now on)",
                    self.name,
                    self.event_grace_s,
                )
                self._learned = "object-added"
                break
            diff_due = now - last_diff >= 0.1
            wants_diff = (complete and not found and mode in ("capture-complete", "poll")) or (
                complete and not found and mode == "auto" and now - t_complete >= self.event_grace_s
            ) or (mode == "poll" and not found)
            if wants_diff and diff_due:
                last_diff = now
                new = self._diff(before, seen)
                if new:
                    found += new
                    if mode == "auto":
                        log.warning(
                            "%s: quirk: CaptureComplete but no ObjectAdded; found the picture by diffing object "
                            "handles (capture_events: capture-complete from now on)",
                            self.name,
                        )
                        self._learned = "capture-complete"
                    break
            if now >= deadline:
                break
            ev = self._next_event(max(0.001, min(0.05, deadline - now)))
            if ev is None:
                continue
            if ev.code == Event.ObjectAdded and ev.params:
                h = ev.params[0]
                if h in seen:
                    continue
                seen.add(h)
                info = self.object_info(h)
                if info.is_folder:
                    log.debug("%s: ignoring ObjectAdded for folder %s", self.name, info.filename)
                    continue
                found.append((h, info))
                t_added = t_added or time.monotonic()
            elif ev.code == Event.CaptureComplete:
                if ev.transaction_id in (0, tid):
                    complete = True
                    t_complete = time.monotonic()
                else:
                    log.debug("%s: ignoring CaptureComplete of transaction %d", self.name, ev.transaction_id)
            elif ev.code == Event.StoreFull:
                raise PTPCaptureError(
                    self.name, "the camera's memory card is full (StoreFull event); free space or insert another card"
                )
        if not found:
            why = "CaptureComplete arrived but no ObjectAdded" if complete else "no capture event arrived"
            return self.fallback_diff(before, seen, why)
        if not complete and mode == "both":
            log.warning("%s: no CaptureComplete before the deadline; using the ObjectAdded picture", self.name)
        return found

    # ------------------------------------------------------------------ Camera protocol

    def configure(self, settings: Mapping[str, Any]) -> None:
        """Apply exposure settings (``exposure_s``, ``iso``, ``aperture``) on the open camera.

        Each value becomes the nearest one the body allows; what the body
        then holds is logged and returned by :meth:`exposure_settings`. The
        camera's other settings may be passed too, as the engine passes the
        profile's whole camera ``settings``, but only with the value the
        camera was created with.

        Raises
        ------
        PTPSettingError
            For an unknown key, a change to a setting fixed at creation, a
            setting the body does not offer, or a value outside what it allows
            (the message names the allowed values).
        """
        keys: dict[str, tuple[str, Any]] = {}
        for key, value in settings.items():
            canon = canonical(str(key))
            if canon is None or (key in _SETTINGS and value is None):
                if key in _SETTINGS:
                    if value == self.settings[key]:
                        continue
                    raise PTPSettingError(
                        self.name,
                        f"cannot change {key} of an open camera ({self.settings[key]!r} -> {value!r}); only "
                        f"{', '.join(SETTINGS)} can be; edit the rig profile and restart",
                    )
                raise PTPSettingError(self.name, f"unknown exposure setting {key!r}; known: {', '.join(SETTINGS)}")
            if canon in keys and keys[canon][1] != value:
                raise PTPSettingError(self.name, f"{keys[canon][0]} and {key} are the same setting; give one of them")
            keys[canon] = (str(key), value)
        if not keys:
            return
        self._run(lambda: self._configure_job(keys), 3 * self._budget() * max(1, len(keys)), "configure the camera")
        self._exposure.update(keys)

    def prop_desc(self, code: int) -> PropDesc:
        """The body's DevicePropDesc of ``code`` (cached until a DevicePropChanged or a write)."""
        if code not in self._descs:
            data = self.session.call(Op.GetDevicePropDesc, (code,), want_data=True).data or b""
            desc = PropDesc.parse(data)
            if desc.code != code:
                raise PTPProtocolError(f"asked for property 0x{code:04x}, the camera described 0x{desc.code:04x}", self.name)
            self._descs[code] = desc
        return self._descs[code]

    def _configure_job(self, keys: Mapping[str, tuple[str, Any]]) -> None:
        """Set each setting (``{setting: (its name as given, value)}``) in :data:`SETTINGS` order."""
        assert self.info is not None
        codecs = self.plugin.exposure_codecs(self)
        for key in (k for k in SETTINGS if k in keys):
            name, value = keys[key]
            codec = codecs.get(key)
            if codec is None:
                offered = ", ".join(codecs) or "none"
                raise PTPSettingError(
                    self.name,
                    f"the camera does not offer {name} over PTP ({self.plugin.name} properties; it offers: {offered}); "
                    "set it on the body",
                )
            state = self.plugin.prop_state(self, codec)
            if not state.writable:
                raise PTPSettingError(
                    self.name, f"{name} is read-only on the camera now; turn the mode dial to M (manual) and retry"
                )
            raw = choose(self.name, codec, value, state.form, name=name)
            op, code = self.plugin.write_prop(self, codec, raw)
            if code in (Response.InvalidDevicePropValue, Response.InvalidDevicePropFormat, Response.AccessDenied):
                raise PTPSettingError(
                    self.name,
                    f"the camera refused {name} = {human(key, codec.decode(raw))} ({describe(Response, code)}); "
                    "check the mode dial (M) and the lens",
                )
            if code != Response.OK:
                raise PTPResponseError(self.name, op, code)
            now = self.plugin.read_prop(self, codec)
            self._descs.pop(codec.code, None)
            if now != raw:
                raise PTPSettingError(
                    self.name,
                    f"{name} reads back {human(key, codec.decode(now))} (0x{now & 0xFFFFFFFF:x}) after setting "
                    f"{human(key, codec.decode(raw))}; check the mode dial (M)",
                )
            self._settled[codec.code] = codec.decode(now)
            log.info("%s: %s = %s (asked for %r)", self.name, key, human(key, codec.decode(now)), value)

    def _exposure_now(self) -> dict[str, float | None]:
        """What the body holds now, by setting; read from the body only where not known since the last change."""
        out = {}
        self.plugin.refresh(self)
        for key, codec in self.plugin.exposure_codecs(self).items():
            if codec.code not in self._settled:
                self._settled[codec.code] = codec.decode(self.plugin.current(self, codec))
            out[key] = self._settled[codec.code]
        return out

    def exposure_settings(self) -> dict[str, float | None]:
        """The exposure the body holds now: ``exposure_s`` (seconds), ``iso``, ``aperture`` (f-number).

        Only the settings the body offers; None where automatic (or bulb).
        """
        return self._run(self._exposure_now, 3 * self._budget(), "read the exposure settings")

    def exposure_time(self) -> float:
        """The shutter speed the body holds, in seconds (:class:`~drivers.protocols.ExposureTime`).

        Raises
        ------
        PTPSettingError
            Where the body reports none (automatic, bulb, or not offered over PTP).
        """
        seconds = self.exposure_settings().get("exposure_s")
        if seconds is None:
            raise PTPSettingError(
                self.name, "the body reports no shutter speed (automatic or bulb); turn the mode dial to M and set one"
            )
        return float(seconds)

    def set_exposure_time(self, seconds: float) -> float:
        """Set the shutter speed to the allowed value nearest ``seconds``; return the one the body holds."""
        self.configure({"exposure_s": float(seconds)})
        return self.exposure_time()

    def _capture_date(self, info: ObjectInfo) -> str | None:
        try:
            when = parse_ptp_datetime(info.capture_date)
        except PTPProtocolError as exc:
            log.warning("%s: %s: %s", self.name, info.filename, exc.reason)
            return None
        return None if when is None else when.isoformat()

    def trigger(self, *, timeout: float) -> Exposure:
        def job() -> Exposure:
            deadline = time.monotonic() + min(timeout, self.capture_timeout_s)
            exposure = self._exposure_now()
            self._store_full = False
            found = self.plugin.capture(self, deadline)
            found.sort(key=lambda f: (f[1].format not in DECODABLE_FORMATS, f[0]))
            handle, info = found[0]
            log.info("%s: captured %s (handle %d, %d bytes)", self.name, info.filename, handle, info.compressed_size)
            return Exposure(
                camera=self.name,
                handle=handle,
                meta={
                    "filename": info.filename,
                    "format": info.format,
                    "size": info.compressed_size,
                    "width": info.image_width,
                    "height": info.image_height,
                    "storage_id": info.storage_id,
                    "capture_date": self._capture_date(info),
                    **exposure,
                    "object_info": dataclasses.asdict(info),
                    "extra_handles": tuple(h for h, _ in found[1:]),
                },
            )

        return self._run(job, timeout + 2 * self.timeout_s, "take a picture")

    def download_to(self, exposure: Exposure | int, file: BinaryIO, *, timeout: float) -> int:
        """Stream an object's bytes into a binary file object (in chunks); returns the byte count.

        An object larger than ``chunk_bytes`` comes in GetPartialObject pieces
        where the body has the operation (Canon EOS: 0x9107 if not 0x101B),
        each piece fetched again up to ``chunk_retries`` times if it fails.
        """
        handle = exposure.handle if isinstance(exposure, Exposure) else int(exposure)
        return self._run(lambda: self._download_job(handle, file), timeout, "download the picture")

    def _partial_op(self) -> int | None:
        assert self.info is not None
        if self.info.supports(Op.GetPartialObject):
            return Op.GetPartialObject
        if self.plugin.name == "canon-eos" and self.info.supports(Op.CANON_EOS_GetPartialObject):
            return Op.CANON_EOS_GetPartialObject
        return None

    def _download_job(self, handle: int, file: BinaryIO) -> int:
        info = self.object_info(handle)
        size = info.compressed_size
        known = size not in (0, 0xFFFFFFFF)  # 0xFFFFFFFF: 4 GiB or more, beyond GetPartialObject's offsets
        op = self._partial_op()
        if known and size > self.chunk_bytes and op is not None and file.seekable():
            return self._download_partial(op, handle, info, file)
        reply = self.session.call(Op.GetObject, (handle,), sink=file, max_in=size if known else MAX_OBJECT)
        if known and reply.data_length != size:
            raise PTPProtocolError(f"{info.filename}: received {reply.data_length} bytes of {size}", self.name)
        return reply.data_length

    def _download_partial(self, op: int, handle: int, info: ObjectInfo, file: BinaryIO) -> int:
        """The object in pieces of ``chunk_bytes``; the total checked against ObjectInfo's ObjectCompressedSize."""
        size = info.compressed_size
        start = file.tell()
        offset = 0
        while offset < size:
            want = min(self.chunk_bytes, size - offset)
            for attempt in range(self.chunk_retries + 1):
                file.seek(start + offset)
                file.truncate()
                try:
                    reply = self.session.call(op, (handle, offset, want), sink=file, max_in=want)
                    if reply.data_length != want or (reply.params and reply.params[0] != want):
                        raise PTPProtocolError(
                            f"{info.filename}: the piece at byte {offset} brought {reply.data_length} of {want} bytes "
                            f"(ObjectInfo gives {size} bytes)",
                            self.name,
                        )
                    break
                except (PTPProtocolError, PTPResponseError, PTPTimeout, PTPTransportError) as exc:
                    if attempt == self.chunk_retries:
                        raise
                    log.warning(
                        "%s: recovery: %s of %s at byte %d failed (%s); fetching that piece again (%d/%d)",
                        self.name, describe(Op, op), info.filename, offset, exc.reason, attempt + 1, self.chunk_retries,
                    )
            offset += want
        got = file.tell() - start
        if got != size:
            raise PTPProtocolError(f"{info.filename}: received {got} bytes of {size}", self.name)
        log.debug("%s: %s downloaded in %d pieces", self.name, info.filename, -(-size // self.chunk_bytes))
        return got

    def download(self, exposure: Exposure, *, timeout: float) -> np.ndarray:
        fmt = exposure.meta.get("format") if exposure.meta else None
        if fmt is not None and fmt not in DECODABLE_FORMATS:
            raise PTPImageError(
                self.name,
                f"{exposure.meta.get('filename')} is {describe(Format, fmt)}, not JPEG/TIFF/PNG; set the camera to "
                "JPEG (or RAW+JPEG) image quality",
            )
        filename = (exposure.meta or {}).get("filename") or f"object-{exposure.handle}"
        if self.download_dir is not None:
            self.download_dir.mkdir(parents=True, exist_ok=True)
            path = self.download_dir / Path(str(filename)).name
            keep = True
        else:
            fd, tmp = tempfile.mkstemp(prefix="ptp-", suffix=Path(str(filename)).suffix)
            os.close(fd)
            path, keep = Path(tmp), False
        try:
            with open(path, "wb") as f:
                self.download_to(exposure, f, timeout=timeout)
            try:
                image = read_image(path)
            except ImageReadError as exc:
                raise PTPImageError(self.name, f"{filename} did not decode as an image: {exc}") from exc
        finally:
            if not keep:
                try:
                    path.unlink()
                except OSError:
                    pass
        if self.delete_after_download:
            self._delete([exposure.handle, *((exposure.meta or {}).get("extra_handles") or ())], timeout)
        return image

    def _delete(self, handles: list[int], timeout: float) -> None:
        def job() -> None:
            for h in handles:
                try:
                    self.session.call(Op.DeleteObject, (h,))
                except PTPError as exc:
                    log.warning("%s: could not delete object %d from the card: %s", self.name, h, exc.reason)

        self._run(job, max(timeout, 2 * self.timeout_s), "delete the downloaded picture")

    def delete(self, exposure: Exposure | int, *, timeout: float = 10.0) -> None:
        handle = exposure.handle if isinstance(exposure, Exposure) else int(exposure)
        self._run(lambda: self.session.call(Op.DeleteObject, (handle,)), timeout, "delete an object")

    def list_objects(self, *, timeout: float = 10.0) -> dict[int, ObjectInfo]:
        """Every object on the camera's storage, by handle."""
        return self._run(lambda: {h: self.object_info(h) for h in sorted(self.handles())}, timeout, "list objects")


#: Keys a :class:`drivers.registry.DriverContext`'s ``shared`` dict may carry for this driver.
CONTEXT_BACKEND = "drivers.ptp.usb_backend"


def _from_context(context: Any, key: str) -> Any:
    if context is None:
        return None
    shared = getattr(context, "shared", None)
    if isinstance(shared, Mapping) and f"drivers.ptp.{key}" in shared:
        return shared[f"drivers.ptp.{key}"]
    if isinstance(context, Mapping):
        return context.get(key)
    return None


@publishes(PTPSettings)
def create_camera(name: str, settings: Mapping[str, Any] | None = None, context: Any = None) -> PTPCamera:
    """The ``envmatte.cameras`` entry point ``ptp``: ``factory(name, settings, context) -> device``.

    ``context`` is the registry's :class:`~drivers.registry.DriverContext`
    (or a plain mapping); its ``shared`` dict may carry
    ``"drivers.ptp.usb_backend"`` (:data:`CONTEXT_BACKEND`: a pyusb backend
    to use instead of libusb). No I/O happens until :meth:`PTPCamera.open`.
    """
    return PTPCamera(name, settings, backend=_from_context(context, "usb_backend"))
