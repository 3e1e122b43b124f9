"""The GRBL stage driver against the emulated controller, through pyserial's ``serial_for_url``.

Every test runs the driver's real serial code; the emulator's ``machine``
(kept by the opener) shows what reached the controller.
"""

from __future__ import annotations

import threading
import time

import pytest
import serial

from drivers.grbl import GrblAlarm, GrblError, GrblSettings, GrblStage, create_stage
from drivers.protocols import Stage
from envmatte.errors import DeviceError, DeviceTimeout

# Small timeouts keep the fault tests fast; a real rig keeps the defaults.
FAST = {"min_mm": 0, "max_mm": 300, "timeout_s": 0.3, "boot_s": 0.15, "poll_s": 0.01}


class Rig:
    """A stage on ``grblsim://?<query>`` and the emulated ports it opened."""

    def __init__(self, query: str = "", **settings):
        self.ports: list = []
        self.stage = GrblStage(
            "stage", GrblSettings(**{**FAST, "port": f"grblsim://?{query}", **settings}), opener=self._open
        )

    def _open(self, url, **kwargs):
        port = serial.serial_for_url(url, **kwargs)
        self.ports.append(port)
        return port

    @property
    def machine(self):
        return self.ports[-1].machine

    def gcode_sent(self) -> list[str]:
        return [line for line in self.machine.received if line.startswith("G")]


@pytest.fixture
def rig():
    made: list[Rig] = []

    def make(query: str = "", **settings) -> Rig:
        made.append(Rig(query, **settings))
        return made[-1]

    yield make
    for r in made:
        r.stage.close()


# --- construction and protocol ------------------------------------------------


def test_factory_builds_without_io_and_satisfies_the_stage_protocol():
    stage = create_stage("stage", {}, None)  # the registry's conformance check passes no settings
    assert isinstance(stage, Stage) and stage.name == "stage" and not stage.is_open
    stage.close()  # legal before open, and idempotent
    with pytest.raises(DeviceError, match="lack port, min_mm, max_mm"):
        stage.open()


@pytest.mark.parametrize(
    "settings, message",
    [
        ({"prot": "/dev/ttyACM0"}, "unknown setting 'prot', did you mean 'port'?"),
        ({"min_mm": 10, "max_mm": 5}, "min_mm (10.0) must be below max_mm (5.0)"),
        ({"axis": "Q"}, "axis must be one of X, Y, Z, A, B, C"),
        ({"timeout_s": 0}, "timeout_s"),
    ],
)
def test_bad_settings_name_the_key(settings, message):
    with pytest.raises(DeviceError, match="bad settings for the GRBL stage") as info:
        create_stage("stage", settings, None)
    assert message in str(info.value) and info.value.device == "stage"


def test_a_missing_serial_port_says_what_to_check():
    stage = create_stage("stage", {"port": "/dev/does-not-exist-grbl", "min_mm": 0, "max_mm": 100}, None)
    with pytest.raises(DeviceError, match="cannot open the serial port.*USB cable.*dialout"):
        stage.open()
    assert not stage.is_open


# --- normal operation -----------------------------------------------------------


def test_open_reads_the_banner_and_the_position(rig):
    r = rig("pos=12.5")
    r.stage.open()
    assert r.stage.is_open and r.stage.version == "1.1h"
    assert r.stage.position() == pytest.approx(12.5)
    assert r.machine.received == [] and r.machine.resets == 0  # an auto-resetting board needs nothing sent
    r.stage.open()  # idempotent
    assert len(r.ports) == 1


def test_homing(rig):
    r = rig("pos=40&speed=400")
    r.stage.open()
    start = time.monotonic()
    r.stage.home(timeout=2)
    assert time.monotonic() - start >= 0.09  # 40 mm at 400 mm/s
    assert r.stage.homed and r.stage.position() == 0.0
    assert r.machine.received == ["$H"]


def test_move_reaches_the_target_polling_until_idle(rig):
    r = rig("speed=200")
    r.stage.open()
    reports = r.machine.reports
    start = time.monotonic()
    r.stage.move_to(40.0, timeout=2)
    elapsed = time.monotonic() - start
    assert 0.18 < elapsed < 0.7  # 40 mm at 200 mm/s = 0.2 s
    assert r.machine.reports - reports > 5  # polled with '?' throughout
    assert r.stage.position() == pytest.approx(40.0)
    assert r.gcode_sent() == ["G90 G21 G0 X40.000"]
    r.stage.move_to(12.25, timeout=2)
    assert r.stage.position() == pytest.approx(12.25)


def test_feed_rate_moves_use_g1(rig):
    r = rig("speed=1000", feed_mm_min=6000)  # 100 mm/s, below the controller's rapid rate
    r.stage.open()
    start = time.monotonic()
    r.stage.move_to(20, timeout=2)
    assert time.monotonic() - start >= 0.18
    assert r.gcode_sent() == ["G90 G21 G1 F6000 X20.000"]


def test_another_axis_and_work_offsets(rig):
    r = rig("wco=10&pos=10&speed=500", axis="Y")
    r.stage.open()
    assert r.stage.position() == 0.0  # work = machine - WCO
    r.stage.move_to(5, timeout=2)
    assert r.gcode_sent() == ["G90 G21 G0 Y5.000"]
    assert r.machine.position(time.monotonic()) == (10.0, 15.0, 10.0)
    assert r.stage.position() == pytest.approx(5.0)


def test_board_without_auto_reset_is_woken_by_a_soft_reset(rig):
    r = rig("banner=reset")
    r.stage.open()
    assert r.machine.resets == 1 and r.stage.version == "1.1h"


def test_position_during_a_move_in_another_thread_does_not_wait(rig):
    r = rig("speed=100")
    r.stage.open()
    mover = threading.Thread(target=r.stage.move_to, args=(50,), kwargs={"timeout": 2})
    mover.start()
    time.sleep(0.1)
    start = time.monotonic()
    at = r.stage.position()
    assert time.monotonic() - start < 0.2 and 0 < at < 50  # the move itself has 0.4 s to go
    mover.join()
    assert r.stage.position() == pytest.approx(50)


# --- refusals and faults --------------------------------------------------------------


@pytest.mark.parametrize("target", [300.5, -0.1, float("nan")])
def test_soft_limits_are_refused_before_anything_is_sent(rig, target):
    r = rig()
    r.stage.open()
    with pytest.raises(DeviceError, match=r"outside the soft limits \[0, 300\] mm; nothing was sent"):
        r.stage.move_to(target, timeout=1)
    assert r.gcode_sent() == []


def test_controller_soft_limit_points_at_the_profile_limits(rig):
    r = rig("travel=100")
    r.stage.open()
    with pytest.raises(GrblAlarm, match="ALARM:2.*min_mm/max_mm") as info:
        r.stage.move_to(150, timeout=1)
    assert info.value.code == 2


def test_limit_switch_mid_move_is_a_clear_alarm(rig):
    r = rig("limit=30&speed=500")
    r.stage.open()
    r.stage.home(timeout=1)
    with pytest.raises(GrblAlarm) as info:
        r.stage.move_to(50, timeout=2)
    error = info.value
    assert error.code == 1 and error.device == "stage"
    message = str(error)
    assert message.startswith("stage: the move to 50.000 mm: ALARM:1 (hard limit")
    assert "limit switch" in message and "send $X to unlock after checking" in message
    assert "stage at 30.000 mm; switch inputs active: X" in message
    assert not r.stage.homed
    start = time.monotonic()
    with pytest.raises(GrblAlarm, match="in alarm"):  # still locked: refused at once, not after a timeout
        r.stage.move_to(10, timeout=2)
    assert time.monotonic() - start < 1.0


def test_start_in_alarm_is_refused_unless_unlock_is_set(rig):
    r = rig("alarm=start")
    with pytest.raises(GrblAlarm) as info:
        r.stage.open()
    message = str(info.value)
    assert "starts in alarm (homing lock" in message and "send $X to unlock after checking" in message
    assert "unlock: true" in message
    assert not r.stage.is_open and r.machine.received == []

    r = rig("alarm=start", unlock=True)
    r.stage.open()
    assert r.machine.received == ["$X"]
    r.stage.move_to(1, timeout=1)


def test_homing_faults(rig):
    r = rig("homing=fail&speed=5000&travel=300")
    r.stage.open()
    with pytest.raises(GrblAlarm, match="ALARM:9.*limit switch") as info:
        r.stage.home(timeout=2)
    assert info.value.code == 9 and not r.stage.homed

    r = rig("homing=off")
    r.stage.open()
    with pytest.raises(GrblError, match=r"homing was refused: error:5 .*\$22") as info:
        r.stage.home(timeout=1)
    assert info.value.code == 5


@pytest.mark.parametrize(
    "query, match",
    [
        ("mute=0", r"no answer to a status query \('\?'\) within 0.3 s while opening"),
        ("banner=none&mute=0", r"no GRBL banner .* not even after a soft reset.*baud \(115200\)"),
    ],
)
def test_a_silent_controller_times_out_on_open(rig, query, match):
    r = rig(query)
    start = time.monotonic()
    with pytest.raises(DeviceTimeout, match=match):
        r.stage.open()
    assert time.monotonic() - start < 1.0
    assert not r.stage.is_open and not r.ports[-1].is_open


def test_a_controller_that_stops_answering_mid_move_times_out(rig):
    r = rig("mute=1&speed=100")  # answers the move's line, then nothing
    r.stage.open()
    start = time.monotonic()
    with pytest.raises(DeviceTimeout, match="stopped answering during the move to 50.000 mm.*power and USB cable"):
        r.stage.move_to(50, timeout=5)
    assert time.monotonic() - start < 1.5  # timeout_s, not the move's own timeout


def test_garbled_lines_are_skipped(rig):
    r = rig("garble=1,3,4&speed=400")  # the first report (on open) and two during the move
    r.stage.open()
    r.stage.move_to(20, timeout=2)
    assert r.stage.position() == pytest.approx(20)


@pytest.mark.parametrize("command", ["move", "home"])
def test_a_lost_ok_does_not_lose_the_command(rig, command):
    r = rig("garble_ok=1&pos=40&speed=400")  # the answer to the first line arrives as "o\xffk"
    r.stage.open()
    if command == "move":
        r.stage.move_to(10, timeout=2)
        assert r.stage.position() == pytest.approx(10)
    else:
        r.stage.home(timeout=2)
        assert r.stage.homed and r.stage.position() == 0.0


def test_a_timeout_after_garbage_mentions_it(rig):
    r = rig("speed=100&garble=" + ",".join(str(n) for n in range(2, 200)))  # every report after the first
    r.stage.open()
    with pytest.raises(DeviceTimeout, match=r"unreadable data was received .*wrong baud rate, or noise"):
        r.stage.move_to(50, timeout=5)


def test_a_move_that_takes_too_long_is_stopped_and_keeps_its_position(rig):
    r = rig("speed=50")
    r.stage.open()
    stopped = r"did not finish within 0.2 s .*stopped \(feed hold, then soft reset; the position is kept\)"
    with pytest.raises(DeviceTimeout, match=stopped):
        r.stage.move_to(100, timeout=0.2)
    at = r.stage.position()
    assert 5 < at < 40  # 10 mm at 0.2 s, plus however late a loaded machine stops it
    time.sleep(0.05)
    assert r.stage.position() == at  # it really stopped
    r.stage.move_to(at + 1, timeout=1)  # and moves again: no alarm, no reset surprise
    assert r.machine.resets == 1


def test_a_controller_reset_behind_the_drivers_back_is_reported(rig):
    r = rig()
    r.stage.open()
    r.ports[-1].write(b"\x18")  # someone pressed its reset button
    with pytest.raises(DeviceError, match="reset itself.*home the stage again"):
        r.stage.move_to(10, timeout=1)


def test_an_unplugged_cable_is_a_device_error(rig):
    r = rig()
    r.stage.open()
    r.ports[-1].close()  # the USB-serial adapter vanished
    with pytest.raises(DeviceError, match="failed during the move to 10.000 mm.*was it unplugged"):
        r.stage.move_to(10, timeout=1)
