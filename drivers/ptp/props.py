"""Exposure settings: human values ("1/30", 0.5, 100) <-> a body's property values.

===========  ==========================================  ======================================
setting      aliases                                     accepted
===========  ==========================================  ======================================
exposure_s   shutter, exposure_time, shutter_speed       0.5, 2, "1/30", "2s", '2"' (seconds; not "1/30s")
iso          exposure_index                              100, "ISO 400", "auto"
aperture     f_number, fnumber                           8, 5.6, "f/8", "F5.6"
===========  ==========================================  ======================================

How a body encodes them is a :class:`Codec` (a property code and the
conversion of its raw values to seconds, ISO or f-number); the vendor
plugins (:mod:`drivers.ptp.vendors`) choose the codecs a body needs.
:func:`choose` maps a wanted value to the **nearest** value the body allows
(nearest in stops, i.e. in log scale), and refuses a value outside the
allowed span (by more than :data:`SNAP`) with the allowed values named.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Callable

from drivers.ptp.errors import PTPSettingError
from drivers.ptp.parser import Range

#: The settings, in the order they are applied.
SETTINGS = ("exposure_s", "iso", "aperture")
ALIASES = {
    "shutter": "exposure_s",
    "exposure_time": "exposure_s",
    "shutter_speed": "exposure_s",
    "exposure_index": "iso",
    "f_number": "aperture",
    "fnumber": "aperture",
}
AUTO = "auto"
#: How far beyond the allowed span a value may be and still take the end value (1/4000 for 1/4100).
SNAP = 0.04
_EXAMPLES = {
    "iso": "100, 'ISO 400' or 'auto'",
    "exposure_s": "seconds above 0, at most 3600: a fraction without a unit ('1/30'), or '2s', '2\"', 0.5",
    "aperture": "8, 5.6 or 'f/8'",
}


def canonical(key: str) -> str | None:
    """The setting ``key`` names (``"shutter"`` -> ``"exposure_s"``), or None for another key."""
    key = key.lower()
    key = ALIASES.get(key, key)
    return key if key in SETTINGS else None


@dataclass(frozen=True)
class Codec:
    """How one body property holds one setting.

    ``decode(raw)`` gives seconds, ISO or f-number, or None for a raw value
    that is none of these (bulb, auto); ``encode`` is its inverse, needed
    only where the body gives a range rather than a list; ``auto`` is the
    raw value meaning automatic (ISO), if the body has one.
    """

    key: str
    code: int
    decode: Callable[[int], float | None]
    encode: Callable[[float], int] | None = None
    auto: int | None = None


def wanted(device: str, key: str, value: Any, *, name: str | None = None) -> float | str:
    """The seconds, ISO or f-number ``value`` asks for (``"auto"`` for automatic ISO).

    >>> wanted("cam", "exposure_s", "1/4"), wanted("cam", "iso", "ISO 400"), wanted("cam", "aperture", "f/5.6")
    (0.25, 400.0, 5.6)
    """
    try:
        if key == "iso":
            if isinstance(value, str):
                text = value.strip().lower().removeprefix("iso").strip()
                if text == AUTO:
                    return AUTO
                value = float(text)
            iso = float(value)
            if not 1 <= iso < 0xFFFF:
                raise ValueError
            return iso
        if key == "exposure_s":
            if isinstance(value, str):
                # A fraction is of a second and takes no unit ("1/30"); whole seconds may ("2s", '2"').
                text = value.strip().lower()
                seconds = float(Fraction(text)) if "/" in text else float(text.replace('"', "").removesuffix("s").strip())
            else:
                seconds = float(value)
            if not 0 < seconds <= 3600:
                raise ValueError
            return seconds
        if key == "aperture":
            if isinstance(value, str):
                value = value.strip().lower().removeprefix("f").removeprefix("/").strip()
            f = float(value)
            if not 0.5 <= f <= 128:
                raise ValueError
            return f
    except (ValueError, ZeroDivisionError, TypeError):
        pass
    shown = name or key
    raise PTPSettingError(device, f"{shown} = {value!r} is not a valid {shown} value; use e.g. {_EXAMPLES[key]}")


def human(key: str, value: float | None) -> str:
    """How a setting's value reads to a photographer.

    >>> human("exposure_s", 1 / 30), human("exposure_s", 2), human("aperture", 5.6), human("iso", 400)
    ('1/30', '2s', 'f/5.6', '400')
    >>> human("iso", None), human("exposure_s", None)
    ('auto', 'bulb')
    """
    if value is None:
        return "bulb" if key == "exposure_s" else AUTO
    if key == "iso":
        return f"{value:g}"
    if key == "aperture":
        return f"f/{value:g}"
    if value >= 0.3:
        return f"{value:g}s"
    return f"1/{round(1 / value)}"


def _allowed_text(key: str, values: list[float]) -> str:
    return ", ".join(human(key, v) for v in sorted(set(values)))


def choose(device: str, codec: Codec, value: Any, form: None | Range | tuple, *, name: str | None = None) -> int:
    """The raw value to send for ``value``: the allowed value nearest to it, in stops.

    ``form`` is what the body allows: an enumeration of raw values, a
    :class:`~drivers.ptp.parser.Range`, or None (anything ``encode`` gives).

    Raises
    ------
    PTPSettingError
        For a value that is not a valid setting, or one outside the allowed
        span (the message names the allowed values).
    """
    key = codec.key
    shown = name or key
    want = wanted(device, key, value, name=shown)
    if want == AUTO:
        if codec.auto is None or (isinstance(form, tuple) and codec.auto not in form):
            raise PTPSettingError(device, f"{shown} = {value!r}: the camera offers no automatic ISO; give a number")
        return codec.auto
    assert isinstance(want, float)
    if isinstance(form, tuple):
        pairs = [(raw, codec.decode(raw)) for raw in form if isinstance(raw, int)]
        pairs = [(raw, v) for raw, v in pairs if v is not None and v > 0]
        if not pairs:
            raise PTPSettingError(
                device, f"the camera offers no {shown} values that are numbers now; check the mode dial (M)"
            )
        low = min(v for _, v in pairs)
        high = max(v for _, v in pairs)
        if not low / (1 + SNAP) <= want <= high * (1 + SNAP):
            raise PTPSettingError(
                device,
                f"{shown} {human(key, want)} is outside what the camera allows ({human(key, low)} .. "
                f"{human(key, high)}); allowed: {_allowed_text(key, [v for _, v in pairs])}",
            )
        return min(pairs, key=lambda p: abs(math.log(p[1] / want)))[0]
    if codec.encode is None:
        raise PTPSettingError(device, f"the camera describes {shown} without a list of values; set it on the body")
    raw = int(round(codec.encode(want)))
    if isinstance(form, Range):
        ends = [codec.decode(form.minimum), codec.decode(form.maximum)]
        if not form.minimum <= raw <= form.maximum:
            if all(e is not None for e in ends) and min(ends) / (1 + SNAP) <= want <= max(ends) * (1 + SNAP):
                return min(max(raw, form.minimum), form.maximum)
            raise PTPSettingError(
                device,
                f"{shown} {human(key, want)} is outside what the camera allows: "
                f"{human(key, ends[0])} .. {human(key, ends[1])}",
            )
        if form.step > 0:
            raw = form.minimum + round((raw - form.minimum) / form.step) * form.step
    return raw
