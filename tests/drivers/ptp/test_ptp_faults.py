"""Every scripted fault is recovered from (the rung of the ladder named in the log) or reported clearly, never a hang."""

from __future__ import annotations

import io
import time

import pytest

from drivers.ptp.codes import Event, Op, Response
from drivers.ptp.errors import (
    PTPCaptureError,
    PTPDisconnected,
    PTPInterfaceBusy,
    PTPResponseError,
    PTPTimeout,
)

#: No fault may take longer than this to resolve, either way.
BOUNDED_S = 4.0


@pytest.fixture
def shot(opened):
    """An open camera with one picture already taken (so its folder exists) and a big object on the card."""
    cam, emu = opened
    cam.trigger(timeout=3)
    big = emu.add_object(bytes(range(256)) * 4000, filename="BIG.JPG")  # ~1 MB, several reads
    return cam, emu, big


def _fetch(cam, handle):
    buf = io.BytesIO()
    cam.download_to(handle, buf, timeout=BOUNDED_S)
    return buf.getvalue()


class _Clock:
    def __enter__(self):
        self.t0 = time.monotonic()
        return self

    def __exit__(self, *exc):
        self.elapsed = time.monotonic() - self.t0
        assert self.elapsed < BOUNDED_S, f"took {self.elapsed:.2f} s"


# --------------------------------------------------------------------------- recovered


@pytest.mark.parametrize(
    "kind, kw, logged",
    [
        ("stall", {}, "clear halt"),
        ("timeout", {}, "class Device Reset (0x66)"),
        ("hang", {}, "Get Device Status (0x67) answered OK"),
        ("wedge", {}, "USB reset and reopen"),
        ("corrupt", {"phase": "data"}, "class Device Reset"),
        ("corrupt", {"phase": "response"}, "class Device Reset"),
        ("truncate", {}, "truncated"),
        ("stale", {}, "skipping stale response container"),
        ("busy", {"count": 3}, "DeviceBusy, retry 3/"),
        ("restart", {}, "SessionNotOpen (the camera restarted?); opening a new session"),
        ("unplug", {"after_bytes": 300_000, "delay_s": 0.1}, "USB reset and reopen"),
    ],
)
def test_a_download_recovers_from(shot, ptplog, kind, kw, logged):
    cam, emu, big = shot
    emu.add_fault(kind, op=Op.GetObject, **kw)
    with _Clock():
        data = _fetch(cam, big)
    assert data == emu.stored(big)
    assert logged in ptplog.text
    assert all(f.spent for f in emu.faults)


def test_a_stall_twice_climbs_from_clear_halt_to_device_reset(shot, ptplog):
    cam, emu, big = shot
    emu.add_fault("stall", op=Op.GetObjectInfo, count=2)
    with _Clock():
        assert _fetch(cam, big) == emu.stored(big)
    text = ptplog.text
    assert text.index("clear halt") < text.index("class Device Reset") < text.index("new session")


def test_a_wedged_camera_climbs_every_rung(shot, ptplog):
    cam, emu, big = shot
    emu.add_fault("wedge", op=Op.GetObjectInfo)
    with _Clock():
        assert _fetch(cam, big) == emu.stored(big)
    text = ptplog.text
    assert "Device Reset did not help" in text
    assert text.index("class Device Reset") < text.index("USB reset and reopen") < text.rindex("new session")


def test_session_already_opened_counts_as_success(make, ptplog):
    cam, emu = make()
    emu.add_fault("session-already-open")
    cam.open()
    assert "SessionAlreadyOpened counts as success" in ptplog.text
    cam.trigger(timeout=3)


@pytest.mark.parametrize(
    "kind, op",
    [("busy", Op.InitiateCapture), ("stall", Op.GetObjectHandles), ("restart", Op.InitiateCapture), ("stale", Op.GetObjectInfo)],
)
def test_a_capture_recovers_from(opened, ptplog, kind, op):
    cam, emu = opened
    emu.add_fault(kind, op=op, count=2 if kind == "busy" else 1)
    with _Clock():
        exposure = cam.trigger(timeout=3)
        image = cam.download(exposure, timeout=3)
    assert image.shape == (32, 32, 3)
    assert "recovery:" in ptplog.text


def test_a_malformed_event_packet_is_dropped(opened, ptplog):
    cam, emu = opened
    emu.emit_raw_event(b"\x10\x00\x00\x00\x04\x00")  # declares 16 bytes, 6 arrive
    with _Clock():
        cam.trigger(timeout=3)
    assert "dropped a malformed event packet" in ptplog.text


# --------------------------------------------------------------------------- capture events


def test_a_dropped_object_added_is_found_by_diffing_handles(shot, ptplog):
    cam, emu, _ = shot
    emu.add_fault("drop-event", event=Event.ObjectAdded)
    with _Clock():
        exposure = cam.trigger(timeout=3)
    assert emu.stored(exposure.handle)[:2] == b"\xff\xd8"
    assert "CaptureComplete but no ObjectAdded; found the picture by diffing object handles" in ptplog.text


def test_a_dropped_capture_complete_is_accepted_after_the_grace(shot, ptplog):
    cam, emu, _ = shot
    emu.add_fault("drop-event", event=Event.CaptureComplete)
    with _Clock():
        cam.trigger(timeout=3)
    assert "ObjectAdded but no CaptureComplete" in ptplog.text


def test_a_late_event_within_the_grace_is_waited_for(shot, ptplog):
    cam, emu, _ = shot
    emu.add_fault("late-event", event=Event.CaptureComplete, delay_s=0.05)
    cam.trigger(timeout=3)
    assert "quirk" not in ptplog.text


def test_an_event_later_than_the_grace_does_not_confuse_the_next_capture(shot, ptplog):
    cam, emu, _ = shot
    emu.add_fault("late-event", event=Event.CaptureComplete, delay_s=0.4)
    first = cam.trigger(timeout=3)
    time.sleep(0.5)  # the late CaptureComplete arrives now, between captures
    second = cam.trigger(timeout=3)
    assert first.handle != second.handle
    assert "no CaptureComplete" in ptplog.text


def test_no_capture_event_at_all_falls_back_to_the_handle_diff(shot, ptplog):
    cam, emu, _ = shot
    emu.add_fault("drop-event", event=Event.ObjectAdded)
    emu.add_fault("drop-event", event=Event.CaptureComplete)
    exposure = cam.trigger(timeout=0.8)
    assert exposure.meta["filename"].startswith("IMG_")
    assert "no capture event arrived; found the picture by diffing object handles" in ptplog.text


@pytest.mark.parametrize("quirk, logged", [("no_capture_complete", "no CaptureComplete"), ("no_object_added", "no ObjectAdded")])
def test_bodies_missing_an_event_are_learned_once(make, ptplog, quirk, logged):
    cam, emu = make(**{quirk: True})
    cam.open()
    with _Clock() as clock:
        for _ in range(4):
            cam.download(cam.trigger(timeout=3), timeout=3)
    assert ptplog.text.count(logged) == 1  # learned on the first picture, not waited for again
    assert clock.elapsed < 4 * 0.15 + 1.0


# --------------------------------------------------------------------------- reported clearly


@pytest.mark.parametrize(
    "fault, where, error, said",
    [
        # unplugged and never replugged: reported, not hung
        (
            "unplug",
            {"op": Op.GetObject, "after_bytes": 200_000},
            PTPDisconnected,
            ("cam: GetObject (0x1009) failed (tried: USB reset and reopen)", "did not come back on the USB bus", "cable"),
        ),
        # never answers: what was tried, and what to check
        (
            "timeout",
            {"op": Op.GetObjectInfo, "count": 10},
            PTPTimeout,
            ("tried: Device Reset, USB reset and reopen", "check the USB cable", "power-cycle"),
        ),
    ],
)
def test_a_lost_camera_is_reported_with_what_was_tried_and_what_to_check(shot, fault, where, error, said):
    cam, emu, big = shot
    emu.add_fault(fault, **where)
    with _Clock(), pytest.raises(error) as info:
        _fetch(cam, big)
    message = str(info.value)
    assert all(part in message for part in said), message


def test_without_recovery_a_fault_is_a_single_attempt(make, ptplog):
    cam, emu = make({"recover": False})
    cam.open()
    emu.add_fault("stall", op=Op.InitiateCapture)
    with pytest.raises(Exception) as info:
        cam.trigger(timeout=2)
    assert "stalled" in str(info.value) and "recovery:" not in ptplog.text


def test_a_claimed_interface_names_the_volume_monitor(make):
    cam, emu = make()
    emu.add_fault("claimed")
    with pytest.raises(PTPInterfaceBusy) as info:
        cam.open()
    message = str(info.value)
    assert info.value.errno == 16
    assert "gvfs-gphoto2-volume-monitor" in message and "systemctl --user stop" in message
    cam.open()  # once released, it opens


def test_another_program_holding_the_interface(make, rig):
    import usb.core
    import usb.util

    cam, emu = make()
    backend = cam.transport.backend
    other = usb.core.find(backend=backend)
    usb.util.claim_interface(other, 0)  # e.g. gphoto2 holding the camera
    with pytest.raises(PTPInterfaceBusy, match="claimed by another program"):
        cam.open()
    usb.util.dispose_resources(other)
    cam.open()


def test_a_full_card_is_a_capture_error(opened):
    cam, emu = opened
    emu.add_fault("store-full")
    with pytest.raises(PTPCaptureError, match="memory card is full"):
        cam.trigger(timeout=2)


def test_a_full_card_by_capacity(make):
    cam, emu = make(capacity_images=1)
    cam.open()
    cam.trigger(timeout=2)
    with pytest.raises(PTPCaptureError, match="full"):
        cam.trigger(timeout=2)


def test_busy_for_longer_than_the_retries_is_a_response_error(make):
    cam, emu = make({"busy_retries": 2})
    cam.open()
    emu.add_fault("busy", op=Op.InitiateCapture, count=5)
    with pytest.raises(PTPResponseError) as info:
        cam.trigger(timeout=3)
    assert info.value.code == Response.DeviceBusy and "DeviceBusy (0x2019)" in str(info.value)


def test_a_truncated_dataset_is_recovered(opened, ptplog):
    cam, emu = opened
    emu.add_fault("truncate", op=Op.GetDeviceInfo)
    info = cam._run(lambda: cam.session.call(Op.GetDeviceInfo, want_data=True), 3, "info")
    assert info.ok and "truncated" in ptplog.text and "new session" in ptplog.text
