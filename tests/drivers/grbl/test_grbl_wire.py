"""Parsing what a GRBL 1.1 controller sends, including lines damaged on the way."""

from __future__ import annotations

import random

import pytest

from drivers.grbl.codes import ALARMS, ERRORS, describe_alarm, describe_error
from drivers.grbl.wire import Alarm, Banner, Error, Feedback, Garbled, Ok, Status, parse_line, parse_status


@pytest.mark.parametrize(
    "text, expected",
    [
        ("ok", Ok()),
        ("error:9", Error(9)),
        ("ALARM:1", Alarm(1)),
        ("Grbl 1.1h ['$' for help]", Banner("1.1h")),
        ("[MSG:Caution: Unlocked]", Feedback("MSG:Caution: Unlocked")),
        ("okay", Garbled("okay")),
        ("error:", Garbled("error:")),
        ("", Garbled("")),
    ],
)
def test_responses_and_push_messages(text, expected):
    assert parse_line(text) == expected


def test_status_reports_in_their_grbl_1_1_forms():
    run = parse_status("<Run|MPos:12.500,-3.000,0.000|FS:600,0|Pn:XZ|Ov:100,100,100>")
    assert (run.state, run.mpos, run.wpos, run.pins) == ("Run", (12.5, -3.0, 0.0), None, "XZ")
    hold = parse_status("<Hold:0|WPos:1.000,2.000,3.000|Bf:15,128|FS:0,0|WCO:10.000,0.000,0.000>")
    assert (hold.state, hold.substate, hold.wpos, hold.wco) == ("Hold", 0, (1.0, 2.0, 3.0), (10.0, 0.0, 0.0))
    assert parse_status("<Door:1|MPos:0,0,0>").substate == 1
    assert parse_status("<Alarm|MPos:0.000,0.000,0.000|FS:0,0>").state == "Alarm"


@pytest.mark.parametrize(
    "text",
    [
        "<Idle|MPos:0.000,0.000,0.000|FS:0,0",  # the '>' lost
        "<Idl|MPos:0.000,0.000,0.000>",  # an unknown state
        "<Idle|MPos:0.0.0,1,2>",  # a bad number
        "<Idle|MPos:nan,0,0>",
        "<Idle|FS:0,0>",  # no position at all
        "<Idle|MPos0.000>",  # a field without ':'
        "<Hold:x|MPos:0,0,0>",
    ],
)
def test_damaged_status_reports_are_garbled_not_errors(text):
    assert parse_status(text) is None
    assert isinstance(parse_line(text), Garbled)


def test_random_damage_never_raises():
    # Noise flips, drops and inserts bytes; whatever arrives must parse to *something*.
    rng = random.Random(1999)
    good = b"<Run|MPos:12.500,0.000,0.000|FS:600,0|WCO:0.000,0.000,0.000>"
    for _ in range(2000):
        data = bytearray(good)
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(len(data))
            op = rng.choice("flip drop insert")
            if op == "flip":
                data[i] = rng.randrange(256)
            elif op == "drop":
                del data[i]
            else:
                data.insert(i, rng.randrange(256))
        line = parse_line(bytes(data).decode("ascii", errors="replace"))
        assert isinstance(line, (Status, Garbled, Feedback, Ok, Error, Alarm, Banner))
        if isinstance(line, Status):
            assert line.mpos is not None or line.wpos is not None


def test_every_code_has_a_text_and_alarms_say_what_to_check():
    assert "limit switch" in describe_alarm(1) and "$X" in describe_alarm(1)
    assert "min_mm/max_mm" in describe_alarm(2)
    assert "$X" in describe_alarm(None)
    assert "feed_mm_min" in describe_error(22)
    assert describe_error(999).startswith("error:999 (an error code this driver does not know")
    assert all(ERRORS.values()) and all(what and check for what, check in ALARMS.values())
