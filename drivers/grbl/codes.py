"""GRBL 1.1 ``error:N`` and ``ALARM:N`` codes, as text a technician can act on.

GRBL itself only sends the numbers (its ``$`` help tables are not in the
firmware's serial output), so the driver carries the table. The texts follow
the GRBL 1.1 interface documentation (``doc/csv/error_codes_en_US.csv`` and
``alarm_codes_en_US.csv``); the hints are ours and say what to check on this
rig, a linear stage behind the backdrop monitor.
"""

from __future__ import annotations

#: error:N -> what GRBL refused.
ERRORS: dict[int, str] = {
    1: "G-code words consist of a letter and a value; a letter was not found",
    2: "a numeric value is missing or has a bad format",
    3: "a '$' system command was not recognised or supported",
    4: "a negative value was given for a value that must be positive",
    5: "homing is not enabled in the controller's settings ($22)",
    6: "the minimum step pulse time must be greater than 3 us",
    7: "the controller's EEPROM read failed; its settings were reset to defaults",
    8: "a '$' command was refused because the controller is not idle",
    9: "G-code is locked out while the controller is in alarm or jog state",
    10: "soft limits cannot be enabled without homing also enabled",
    11: "the line exceeded the maximum number of characters",
    12: "a setting would make the step rate exceed what the controller supports",
    13: "the safety door is open",
    14: "a build-info or startup line is too long for the EEPROM",
    15: "the jog target exceeds the machine travel",
    16: "the jog command has no '=' or contains prohibited G-code",
    17: "laser mode requires PWM output",
    20: "an unsupported or invalid G-code command was found",
    21: "more than one G-code command from the same modal group in the block",
    22: "the feed rate has not been set or is undefined",
    23: "the G-code command requires an integer value",
    24: "two G-code commands that both need axis words were in the block",
    25: "a G-code word was repeated in the block",
    26: "a G-code command that needs axis words had none",
    27: "the line number value is invalid",
    28: "a G-code command is missing a required value word",
    29: "G59.x work coordinate systems are not supported",
    30: "G53 is only allowed with G0 and G1 motion modes",
    31: "axis words were found in a block with no command or modal state that uses them",
    32: "G2 and G3 arcs require at least one in-plane axis word",
    33: "the motion command has an invalid target",
    34: "the arc radius value is invalid",
    35: "G2 and G3 arcs require at least one in-plane offset word",
    36: "unused value words were found in the block",
    37: "G43.1 dynamic tool length offset is not assigned to the configured tool length axis",
    38: "the tool number is greater than the maximum supported value",
}

#: error:N -> what to check, for the codes this driver can provoke.
ERROR_HINTS: dict[int, str] = {
    5: "enable homing on the controller ($22=1, with limit switches fitted) or do not ask the rig to home",
    8: "the controller was still busy; wait for the stage to stop, or reset the controller",
    9: "the controller is in alarm: check the limit switches and the stage's path, then home it, "
    "or send $X to unlock after checking",
    13: "close the enclosure's safety door",
    20: "the firmware is not GRBL 1.1 or was built without this command; check the banner it prints",
    22: "set feed_mm_min in the stage's settings",
}

#: ALARM:N -> (what happened, what to check).
ALARMS: dict[int, tuple[str, str]] = {
    1: (
        "hard limit: a limit switch was triggered while moving",
        "check what is at the limit switch (an obstruction, the backdrop's cable, a loose switch or noise on its wire); "
        "the position is lost: reset the controller, send $X to unlock after checking, then home the stage",
    ),
    2: (
        "soft limit: the target lies beyond the controller's machine travel ($130-$132)",
        "the profile's min_mm/max_mm reach beyond the travel the controller is set up for; correct one of them "
        "(the position is kept); reset the controller and send $X to unlock after checking",
    ),
    3: (
        "the controller was reset while moving",
        "the position is lost; home the stage again",
    ),
    4: ("probe fail: the probe was not in the expected state before the cycle", "check the probe wiring"),
    5: ("probe fail: the probe did not make contact", "check the probe wiring"),
    6: ("homing fail: the controller was reset during homing", "home the stage again"),
    7: ("homing fail: the safety door was opened during homing", "close the door and home again"),
    8: (
        "homing fail: pulling off did not clear the limit switch",
        "check the limit switch and its cable (a switch stuck closed, a broken wire on a normally-closed switch), "
        "or increase the pull-off distance ($27)",
    ),
    9: (
        "homing fail: no limit switch was found within the search distance",
        "check that the motor turns (power to the stepper driver, its cable), the limit switch and its cable, "
        "and the max-travel settings ($130-$132); send $X to unlock after checking",
    ),
    10: (
        "homing fail: the second limit switch of a dual-motor axis was not found",
        "check the second limit switch and its cable",
    ),
}


def describe_error(code: int) -> str:
    """``error:N`` as one sentence with a hint where there is one.

    >>> print(describe_error(22))
    error:22 (the feed rate has not been set or is undefined; set feed_mm_min in the stage's settings)
    """
    text = ERRORS.get(code, "an error code this driver does not know; see the GRBL documentation")
    hint = ERROR_HINTS.get(code)
    return f"error:{code} ({text}{'; ' + hint if hint else ''})"


def describe_alarm(code: int | None) -> str:
    """``ALARM:N`` as what happened and what to check (``None``: an alarm whose code was not seen)."""
    if code is None:
        return (
            "the controller is in alarm (its ALARM line was not received): check the limit switches, power and "
            "cable; then send $X to unlock after checking, and home the stage"
        )
    what, check = ALARMS.get(
        code, ("an alarm code this driver does not know", "see the GRBL documentation; send $X to unlock after checking")
    )
    return f"ALARM:{code} ({what}): {check}"
