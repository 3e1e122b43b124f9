"""Exposure settings: human values ("1/30", 8.0, 100) <-> PTP property values.

=========  ======  ===================  =========================================
setting    code    PTP unit             accepted
=========  ======  ===================  =========================================
iso        0x500F  ISO number           100, "ISO 400", "auto"
shutter    0x500D  0.1 ms               "1/30", "1/4000", 2, "2s", '2"', 0.5
aperture   0x5007  f-number x 100       8, 5.6, "f/8", "F5.6"
=========  ======  ===================  =========================================

A value the camera's DevicePropDesc does not offer is refused with the
nearest offered values named; one within 4 % of an offered value (1/30 s is
333.3 units, cameras list 333) snaps to it.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

from drivers.ptp.codes import Prop
from drivers.ptp.errors import PTPSettingError
from drivers.ptp.parser import PropDesc, Range

EXPOSURE_SETTINGS = {"iso": Prop.ExposureIndex, "shutter": Prop.ExposureTime, "aperture": Prop.FNumber}
ALIASES = {
    "exposure_index": "iso",
    "exposure_time": "shutter",
    "shutter_speed": "shutter",
    "f_number": "aperture",
    "fnumber": "aperture",
}
ISO_AUTO = 0xFFFF
SNAP = 0.04


def canonical(key: str) -> str | None:
    key = key.lower()
    key = ALIASES.get(key, key)
    return key if key in EXPOSURE_SETTINGS else None


def _number(text: str) -> float:
    return float(Fraction(text)) if "/" in text else float(text)


def ideal_raw(device: str, key: str, value: Any) -> float:
    """The exact PTP value a human value asks for (before snapping to what the camera offers)."""
    try:
        if key == "iso":
            if isinstance(value, str):
                text = value.strip().lower().removeprefix("iso").strip()
                if text == "auto":
                    return ISO_AUTO
                value = float(text)
            iso = float(value)
            if not 1 <= iso < ISO_AUTO:
                raise ValueError
            return iso
        if key == "shutter":
            if isinstance(value, str):
                text = value.strip().lower().replace('"', "").removesuffix("s").strip()
                seconds = _number(text)
            else:
                seconds = float(value)
            if not 0 < seconds <= 3600 or math.isnan(seconds):
                raise ValueError
            return seconds * 10000.0
        if key == "aperture":
            if isinstance(value, str):
                text = value.strip().lower().removeprefix("f").removeprefix("/").strip()
                f = float(text)
            else:
                f = float(value)
            if not 0.5 <= f <= 128:
                raise ValueError
            return f * 100.0
    except (ValueError, ZeroDivisionError, TypeError):
        pass
    examples = {"iso": "100, 'ISO 400' or 'auto'", "shutter": "'1/30', '2s' or 0.5 (seconds)", "aperture": "8, 5.6 or 'f/8'"}
    raise PTPSettingError(device, f"{key} = {value!r} is not a valid {key} value; use e.g. {examples[key]}")


def human(key: str, raw: int) -> str:
    """How a PTP value reads to a photographer.

    >>> human("shutter", 333), human("shutter", 20000), human("aperture", 560), human("iso", 400)
    ('1/30', '2s', 'f/5.6', '400')
    """
    if key == "iso":
        return "auto" if raw == ISO_AUTO else str(raw)
    if key == "aperture":
        return f"f/{raw / 100:g}"
    seconds = raw / 10000.0
    if seconds >= 0.3 or seconds <= 0:
        return f"{seconds:g}s"
    return f"1/{round(1 / seconds)}"


def to_raw(device: str, key: str, value: Any, desc: PropDesc) -> int:
    """The PTP value to send for ``value``, checked against the camera's offer in ``desc``."""
    want = ideal_raw(device, key, value)
    form = desc.form
    if isinstance(form, tuple) and form:
        nums = [v for v in form if isinstance(v, int)]
        if not nums:
            raise PTPSettingError(device, f"the camera's {key} values are not numbers; cannot set {value!r}")
        best = min(nums, key=lambda v: abs(v - want))
        if abs(best - want) <= SNAP * max(abs(want), 1e-9):
            return int(best)
        near = sorted(nums, key=lambda v: abs(v - want))[:4]
        offered = ", ".join(human(key, v) for v in sorted(near))
        raise PTPSettingError(
            device, f"{key} {value!r} is not offered by the camera; nearest offered: {offered} (all: {len(nums)} values)"
        )
    raw = int(round(want))
    if isinstance(form, Range):
        if not form.minimum <= raw <= form.maximum:
            raise PTPSettingError(
                device,
                f"{key} {value!r} is outside the camera's range {human(key, form.minimum)} .. {human(key, form.maximum)}",
            )
        if form.step > 0:
            raw = form.minimum + round((raw - form.minimum) / form.step) * form.step
    return raw
