"""The emulated GRBL controller behind ``grblsim://``: the bytes a GRBL 1.1 board sends back."""

from __future__ import annotations

import time

import pytest
import serial

import drivers.grbl  # registers the grblsim:// URL handler with pyserial
from drivers.grbl.emulator import SimOptions


def _port(query: str = "", timeout: float = 0.05):
    return serial.serial_for_url(f"grblsim://?{query}", timeout=timeout)


def _lines(port, command: bytes, count: int, timeout: float = 0.5) -> list[bytes]:
    """Send ``command`` and read ``count`` non-empty lines."""
    port.write(command)
    lines: list[bytes] = []
    deadline = time.monotonic() + timeout
    while len(lines) < count and time.monotonic() < deadline:
        line = port.readline().strip()
        if line:
            lines.append(line)
    return lines


def test_importing_the_driver_registers_the_url_handler():
    assert serial.protocol_handler_packages.count(drivers.grbl.__name__) == 1


def test_banner_status_and_ok():
    port = _port()
    assert _lines(port, b"", 1) == [b"Grbl 1.1h ['$' for help]"]
    assert _lines(port, b"?", 1) == [b"<Idle|MPos:0.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>"]
    assert _lines(port, b"$I\n", 3) == [b"[VER:1.1h.20190825:]", b"[OPT:V,15,128]", b"ok"]
    assert _lines(port, b"\n", 1) == [b"ok"]
    port.close()


@pytest.mark.parametrize(
    "line, answer",
    [
        (b"$Q\n", b"error:3"),
        (b"G2 X1\n", b"error:20"),
        (b"G1 X5\n", b"error:22"),  # no feed rate yet
        (b"G0 G1 X5\n", b"error:21"),
        (b"X1.2.3\n", b"error:2"),
        (b"1 X1\n", b"error:1"),
        (b"G0 X1 X2\n", b"error:25"),
        (b"G0 X" + b"1" * 90 + b"\n", b"error:11"),
    ],
)
def test_refused_lines_get_grbl_error_codes(line, answer):
    port = _port()
    _lines(port, b"", 1)
    assert _lines(port, line, 1) == [answer]


def test_a_move_runs_at_the_configured_speed_then_idles():
    port = _port("speed=200")
    _lines(port, b"", 1)
    start = time.monotonic()
    assert _lines(port, b"G90 G21 G0 X20\n", 1) == [b"ok"]  # accepted at once, as GRBL's planner does
    assert _lines(port, b"?", 1)[0].startswith(b"<Run|MPos:")
    while not _lines(port, b"?", 1)[0].startswith(b"<Idle|MPos:20.000,"):
        time.sleep(0.01)
    assert 0.08 < time.monotonic() - start < 0.5  # 20 mm at 200 mm/s = 0.1 s
    assert port.machine.received == ["G90 G21 G0 X20"]


def test_start_in_alarm_locks_gcode_until_unlocked():
    port = _port("alarm=start")
    assert _lines(port, b"", 2) == [b"Grbl 1.1h ['$' for help]", b"[MSG:'$H'|'$X' to unlock]"]
    assert _lines(port, b"G0 X1\n", 1) == [b"error:9"]
    assert _lines(port, b"$X\n", 2) == [b"[MSG:Caution: Unlocked]", b"ok"]
    assert _lines(port, b"G0 X1\n", 1) == [b"ok"]


def test_a_limit_switch_stops_a_move_with_alarm_1_until_reset():
    port = _port("speed=500&limit=10")
    _lines(port, b"", 1)
    assert _lines(port, b"G0 X50\n", 3) == [b"ok", b"ALARM:1", b"[MSG:Reset to continue]"]
    assert _lines(port, b"?", 1)[0].startswith(b"<Alarm|MPos:10.000,0.000,0.000|FS:0,0|Pn:X")
    assert _lines(port, b"G0 X0\n", 1, timeout=0.1) == []  # lines are ignored until a reset
    assert _lines(port, b"\x18", 2) == [b"Grbl 1.1h ['$' for help]", b"[MSG:'$H'|'$X' to unlock]"]


def test_soft_limits_alarm_before_moving():
    port = _port("travel=100")
    _lines(port, b"", 1)
    assert _lines(port, b"G0 X150\n", 2) == [b"ALARM:2", b"[MSG:Reset to continue]"]
    assert port.machine.position(time.monotonic())[0] == 0.0


def test_homing_feed_hold_and_resume():
    port = _port("speed=400&pos=40")
    _lines(port, b"", 1)
    start = time.monotonic()
    assert _lines(port, b"$H\n", 1) == [b"ok"]  # the ok comes when homing is over
    assert time.monotonic() - start >= 0.09  # 40 mm at 400 mm/s
    _lines(port, b"G0 X100\n", 1)
    time.sleep(0.05)
    held = _lines(port, b"!?", 1)[0]
    assert held.startswith(b"<Hold:0|")
    time.sleep(0.05)
    assert _lines(port, b"?", 1)[0] == held.replace(b"|WCO:0.000,0.000,0.000", b"")  # stays put while held
    _lines(port, b"~", 0)
    assert _lines(port, b"?", 1)[0].startswith(b"<Run|")


def test_scripted_faults_mute_and_garble():
    port = _port("mute=1&garble=1")
    _lines(port, b"", 1)
    assert _lines(port, b"?", 1)[0].startswith(b"<Id\xff\xfe")  # damaged, and without its '>'
    assert _lines(port, b"G0 X1\n", 1) == [b"ok"]
    assert _lines(port, b"?", 1, timeout=0.1) == []  # silent from here on


def test_banner_only_after_a_soft_reset():
    port = _port("banner=reset")
    assert port.read(100) == b""
    assert _lines(port, b"\x18", 1) == [b"Grbl 1.1h ['$' for help]"]
    assert port.machine.resets == 1


def test_reads_wait_out_their_timeout_without_spinning():
    port = _port("mute=0", timeout=0.2)
    port.read(100)  # the banner
    wall, cpu = time.monotonic(), time.process_time()
    assert port.read(10) == b""
    assert 0.19 < time.monotonic() - wall < 0.4
    assert time.process_time() - cpu < 0.05


@pytest.mark.parametrize(
    "query, message",
    [("sped=3", "unknown option 'sped'; options are speed"), ("speed=-1", "speed='-1': expected mm/s > 0"),
     ("homing=maybe", "expected 'ok', 'fail' or 'off'"), ("garble=0", "status-report numbers from 1")],
)
def test_bad_urls_say_what_is_accepted(query, message):
    with pytest.raises(serial.SerialException, match="bad grblsim:// URL") as info:
        _port(query)
    assert message in str(info.value)


def test_options_parse():
    assert SimOptions.from_query("speed=2.5&garble=2,3&alarm=start") == SimOptions(
        speed=2.5, garble=frozenset({2, 3}), alarm="start"
    )
