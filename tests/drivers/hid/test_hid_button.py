"""The HID button driver against the emulated transport (and, for errors, the real hidapi)."""

from __future__ import annotations

import threading
import time

import pytest

from drivers.hid import HidapiTransport, HidButton, HidButtonSettings, HidTransport, create_button
from drivers.hid.emulated import EmulatedHidTransport, bounce, press, unplug
from drivers.protocols import Button
from envmatte.errors import DeviceError

IDS = {"vendor_id": 0x05F3, "product_id": 0x00FF}


def _button(events=(), *, transport_kwargs=None, **settings) -> tuple[HidButton, EmulatedHidTransport]:
    config = HidButtonSettings(**{**IDS, "debounce_ms": 20, **settings})
    layout = {k: getattr(config, k) for k in ("report_size", "byte", "mask", "report_id", "active_low")}
    transport = EmulatedHidTransport(events, **{**layout, **(transport_kwargs or {})})
    button = HidButton("button", config, transport=transport)
    return button, transport


def _wait(button: HidButton, timeout: float) -> tuple[bool, float]:
    start = time.monotonic()
    result = button.wait_confirm("Place the object, then press the pedal", object_present=True, timeout=timeout)
    return result, time.monotonic() - start


# --- construction and protocol ------------------------------------------------


def test_factory_builds_without_io_and_satisfies_the_button_protocol():
    button = create_button("button", {}, None)  # the registry's conformance check passes no settings
    assert isinstance(button, Button) and button.name == "button" and not button.is_open
    button.close()
    with pytest.raises(DeviceError, match="lack vendor_id and product_id.*lsusb"):
        button.open()
    assert isinstance(EmulatedHidTransport(), HidTransport) and isinstance(HidapiTransport(1, 2), HidTransport)


@pytest.mark.parametrize(
    "settings, message",
    [
        ({"vendr_id": 1}, "unknown setting 'vendr_id', did you mean 'vendor_id'?"),
        ({"vendor_id": "zz"}, "vendor_id"),
        ({"vendor_id": 0x10000}, "a USB id is 0..0xffff"),
        ({"byte": 8}, "byte 8 lies beyond a report of report_size 8 bytes"),
        ({"backend": "usb"}, "backend"),
    ],
)
def test_bad_settings_name_the_key(settings, message):
    with pytest.raises(DeviceError, match="bad settings for the HID button") as info:
        create_button("button", settings, None)
    assert message in str(info.value)


def test_usb_ids_read_as_hex_strings_or_ints():
    assert create_button("b", {"vendor_id": "0x05f3", "product_id": "00ff"}).settings.vendor_id == 0x05F3
    assert create_button("b", {"vendor_id": 1523, "product_id": 255}).settings.product_id == 0xFF


# --- confirmations --------------------------------------------------------------


def test_a_press_confirms_after_the_debounce():
    button, transport = _button(press(0.05))
    button.open()
    confirmed, elapsed = _wait(button, 1.0)
    assert confirmed and 0.065 <= elapsed < 0.5  # the press at 0.05 s, held for the 20 ms debounce
    button.close()
    button.close()
    assert transport.closed == 1


def test_bounces_are_debounced():
    # Five 3-ms blips, then the real press: confirmed 20 ms after the press settles, not at the first blip.
    button, _ = _button(bounce(0.02, chatter=5, gap=0.003))
    button.open()
    confirmed, elapsed = _wait(button, 1.0)
    assert confirmed and elapsed >= 0.02 + 5 * 0.006 + 0.02


def test_chatter_alone_never_confirms():
    blips = [e for e in bounce(0.02, chatter=6, gap=0.003)][:12]  # the blips without the held press
    button, _ = _button(blips)
    button.open()
    assert _wait(button, 0.15)[0] is False


def test_no_press_times_out_with_false():
    button, _ = _button()
    button.open()
    confirmed, elapsed = _wait(button, 0.1)
    assert confirmed is False and 0.1 <= elapsed < 0.5


def test_a_press_before_the_prompt_does_not_count_and_a_held_button_must_be_released():
    # Tapped at 0 (queued before the prompt), pressed at 0.03 and held through the first prompt,
    # then released and pressed again.
    events = press(0.0, hold=0.01) + [(0.03, True), (0.25, False)] + press(0.3)
    button, _ = _button(events)
    button.open()
    time.sleep(0.02)  # the tap is queued before the prompt
    confirmed, elapsed = _wait(button, 1.0)
    assert confirmed and elapsed < 0.1  # the press at 0.03, not the tap
    confirmed, elapsed = _wait(button, 0.1)
    assert confirmed is False  # still held from the first prompt: not a new press
    confirmed, _ = _wait(button, 1.0)
    assert confirmed  # released at 0.25, pressed at 0.3


def test_report_layout_mask_byte_report_id_and_active_low():
    layout = {"report_size": 4, "byte": 2, "mask": 0x04, "report_id": 3, "active_low": True}
    foreign = bytes([7, 0, 0, 0])  # another report id of the same device: ignored
    button, transport = _button([(0.01, foreign), (0.02, False), (0.03, True)], **layout)
    assert transport.report(True) == bytes([3, 0, 0, 0]) and transport.report(False) == bytes([3, 0, 4, 0])
    button.open()
    assert _wait(button, 1.0)[0]


def test_a_report_shorter_than_the_layout_says_what_to_check():
    button, _ = _button([(0.01, b"\x01")], byte=3)
    button.open()
    with pytest.raises(DeviceError, match="a 1-byte report \\(01\\) has no byte 3: check report_size, byte and report_id"):
        _wait(button, 1.0)


# --- faults ---------------------------------------------------------------------------


def test_unplugging_is_a_device_error():
    button, _ = _button(unplug(0.03))
    button.open()
    with pytest.raises(DeviceError, match="read error.*probably unplugged; check its USB cable") as info:
        _wait(button, 1.0)
    assert info.value.device == "button" and not button.is_open
    with pytest.raises(DeviceError, match="not open"):
        _wait(button, 0.1)


def test_not_found_lists_the_devices_seen_and_mentions_udev():
    button, _ = _button(transport_kwargs={"present": False})
    with pytest.raises(DeviceError) as info:
        button.open()
    message = str(info.value)
    assert "HID device 05f3:00ff not found (open failed)" in message
    assert "HID devices seen: 046d:c52b Logitech USB Receiver at /dev/hidraw0" in message
    assert "USB cable" in message and "udev" in message and 'ATTRS{idVendor}=="05f3"' in message
    assert not button.is_open


def test_present_but_not_openable_is_a_permission_problem():
    button, _ = _button(transport_kwargs={"present": False, "visible": True})
    with pytest.raises(DeviceError, match="is connected but could not be opened.*lacks permission.*udev rule"):
        button.open()


def test_the_real_hidapi_reports_an_absent_device_the_same_way():
    button = create_button("button", {"vendor_id": "dead", "product_id": "beef"})  # no such device here
    with pytest.raises(DeviceError, match="HID device dead:beef not found .*HID devices seen: .*udev"):
        button.open()


def test_closing_from_another_thread_ends_a_waiting_prompt_promptly():
    button, transport = _button()
    button.open()
    outcome: list = []

    def prompt():
        try:
            outcome.append(_wait(button, 30.0))
        except DeviceError as exc:
            outcome.append(exc)

    waiter = threading.Thread(target=prompt)
    waiter.start()
    time.sleep(0.05)
    start = time.monotonic()
    button.close()
    waiter.join(2.0)
    assert time.monotonic() - start < 0.5 and not waiter.is_alive()
    assert isinstance(outcome[0], DeviceError) and "closed while waiting" in str(outcome[0])
    assert transport.closed == 1 and not button.is_open
