"""Settings of a GLFW pattern display, and the pure geometry behind them.

Everything here is checked when the display is constructed, without touching
X or OpenGL, so a misspelt key or an impossible region fails at profile
load time with the monitor's name.

Settings: the monitor's profile fields (``match``, ``position``,
``resolution``, ``region``; the registry passes them under
``settings["monitor"]``, flat keys work too) plus the driver's own options:

``match``
    substring of the monitor's name as GLFW reports it (on X11 the RandR
    output name, e.g. ``DP-1``, ``HDMI-0``); an exact name wins over
    substrings.
``position``
    ``[x, y]``: the monitor's desktop position, used when ``match`` is not
    given or finds nothing, and to pick one of several matches.
``resolution``
    ``[w, h]``: the monitor's mode; the monitor must already run it (no mode
    switch: the driver refuses rather than let the monitor rescale).
``region``
    ``[x, y, w, h]``: the pattern's pixel rectangle in the monitor (or
    window), from its top-left corner; default the largest centred square.
``layout``
    ``fullscreen`` (default: one fullscreen window on the matched monitor)
    or ``windowed``: a borderless window at ``window_position`` of size
    ``window_size`` on a screen that spans several monitors (Xvfb, tests).
``window_position``, ``window_size``
    ``[x, y]`` and ``[w, h]`` of the windowed layout, in desktop pixels;
    ``window_position`` defaults to ``position``, ``window_size`` to
    ``resolution``.
``verify``
    ``true``: after each frame read the region back from the X screen and
    raise :class:`~envmatte.errors.DeviceError` unless it equals the
    expected 8-bit image.
``vsync``
    ``true`` / ``false`` force the swap interval; default (null) gives
    swap interval 1 to the first open window of the process, 0 to the others.
``timeout_s``, ``open_timeout_s``, ``verify_timeout_s``
    longest a ``show``/``blank``/``close`` (5 s), an ``open`` (30 s) may take;
    how long a mismatching read-back is retried before it counts (0.25 s:
    a swap may be presented at the next vblank, after ``show``'s swap call).
"""

from __future__ import annotations

from typing import Any, Literal, Mapping, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.settings import parse_settings as shared_parse_settings
from envmatte.errors import DeviceError

Size = tuple[int, int]
Rect = tuple[int, int, int, int]

#: Monitor fields a registry may pass along that this driver does not use.
_IGNORED = ("role", "driver")
#: The key under which the registry passes the monitor's profile fields.
MONITOR_KEY = "monitor"


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, (tuple, list)) else value


class GlfwDisplaySettings(BaseModel):
    """The validated settings; see the module docstring for each key."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    match: Optional[str] = None
    position: Optional[tuple[int, int]] = None
    resolution: Optional[tuple[int, int]] = None
    region: Optional[tuple[int, int, int, int]] = None
    layout: Literal["fullscreen", "windowed"] = "fullscreen"
    window_position: Optional[tuple[int, int]] = None
    window_size: Optional[tuple[int, int]] = None
    verify: bool = False
    vsync: Optional[bool] = None
    timeout_s: float = Field(5.0, gt=0)
    open_timeout_s: float = Field(30.0, gt=0)
    verify_timeout_s: float = Field(0.25, ge=0)

    @model_validator(mode="before")
    @classmethod
    def _monitor_fields(cls, data: Any) -> Any:
        """Fold the monitor's profile fields (``settings["monitor"]``) into the flat keys."""
        if not isinstance(data, Mapping):
            return data
        data = {k: v for k, v in data.items() if k not in _IGNORED}
        monitor = data.pop(MONITOR_KEY, None)
        if monitor is None:
            return data
        if not isinstance(monitor, Mapping):
            raise ValueError(f"settings[{MONITOR_KEY!r}] must be the monitor's profile fields, got {monitor!r}")
        for key, value in monitor.items():
            if key in _IGNORED or value is None:
                continue
            if key in data and _plain(data[key]) != _plain(value):
                raise ValueError(
                    f"{key} is {_plain(value)} in the monitor's profile fields but {_plain(data[key])} in its "
                    "driver settings; give it once"
                )
            data[key] = value
        return data

    @model_validator(mode="after")
    def _consistent(self) -> "GlfwDisplaySettings":
        if self.layout == "fullscreen":
            if self.resolution is None:
                raise ValueError("resolution [w, h] (the monitor's mode) is required")
            if self.match is None and self.position is None:
                raise ValueError("give match (monitor name) or position [x, y] to pick the monitor")
            if self.window_position is not None or self.window_size is not None:
                raise ValueError("window_position and window_size are for layout: windowed only")
        else:
            if self.window_size is None and self.resolution is None:
                raise ValueError("layout windowed needs window_size [w, h] (or resolution)")
            if (
                self.window_size is not None
                and self.resolution is not None
                and tuple(self.window_size) != tuple(self.resolution)
            ):
                raise ValueError(
                    f"window_size {list(self.window_size)} and resolution {list(self.resolution)} differ; "
                    "in layout windowed the window stands for the monitor, give one of them"
                )
            if self.window_position is None and self.position is None:
                raise ValueError("layout windowed needs window_position [x, y]")
        w, h = self.size
        if w <= 0 or h <= 0:
            raise ValueError(f"the window size must be positive, got {w}x{h}")
        x, y, rw, rh = self.pattern_region
        if rw <= 0 or rh <= 0 or x < 0 or y < 0 or x + rw > w or y + rh > h:
            raise ValueError(f"region {[x, y, rw, rh]} does not lie within the {w}x{h} window")
        return self

    @property
    def size(self) -> Size:
        """The window's size in pixels: the monitor mode, or the windowed size."""
        return tuple(self.window_size or self.resolution)  # type: ignore[return-value]

    @property
    def origin(self) -> Optional[tuple[int, int]]:
        """Desktop position of a windowed layout's window (None when fullscreen)."""
        if self.layout != "windowed":
            return None
        return tuple(self.window_position or self.position)  # type: ignore[return-value]

    @property
    def pattern_region(self) -> Rect:
        """``(x, y, w, h)`` of the pattern, from the window's top-left corner."""
        if self.region is not None:
            return tuple(self.region)  # type: ignore[return-value]
        return centred_square(self.size)


def parse_settings(name: str, settings: Mapping[str, Any]) -> GlfwDisplaySettings:
    """Validate ``settings``; a :class:`DeviceError` naming every bad key otherwise.

    The registry passes the monitor's profile fields (``role``, ``match``,
    ``position``, ``resolution``, ``region``) under ``settings["monitor"]``
    beside the driver's own settings; they may also be given flat. A field
    given both ways must agree.

    >>> s = parse_settings("back monitor", {"monitor": {"role": "back", "match": "DP-1", "position": None,
    ...     "resolution": (1920, 1080), "region": None}, "verify": True})
    >>> s.match, s.pattern_region, s.verify
    ('DP-1', (420, 0, 1080, 1080), True)
    """
    return shared_parse_settings(GlfwDisplaySettings, name, "glfw display", settings)


def centred_square(size: Size) -> Rect:
    """The largest square centred in ``size``, as ``(x, y, w, h)``.

    >>> centred_square((1920, 1080))
    (420, 0, 1080, 1080)
    """
    w, h = size
    s = min(w, h)
    return ((w - s) // 2, (h - s) // 2, s, s)


def integer_scale(name: str, region: Rect, shape: tuple[int, ...]) -> int:
    """The integer factor that maps an ``(n_rows, n_cols)`` image onto ``region`` exactly.

    >>> integer_scale("back", (0, 0, 512, 512), (64, 64, 3))
    8
    """
    rows, cols = int(shape[0]), int(shape[1])
    w, h = region[2], region[3]
    if cols > 0 and rows > 0 and w % cols == 0 and h % rows == 0 and w // cols == h // rows:
        return w // cols
    raise DeviceError(
        name,
        f"a {cols}x{rows} pattern does not fill the {w}x{h} region by a whole factor; "
        "patterns are shown texel-exact (1 texel -> k x k pixels), so set the region to a "
        f"multiple of {cols}x{rows} or the pattern resolution to a divisor of the region",
    )


def to_uint8(name: str, image: np.ndarray) -> np.ndarray:
    """The 8-bit RGB image a float ``[0, 1]`` (or uint8) image is shown as, C-contiguous.

    >>> to_uint8("back", np.array([[[0.0, 0.5, 1.0]]], np.float32)).tolist()
    [[[0, 128, 255]]]
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise DeviceError(name, f"a pattern must be an (h, w, 3) RGB image, got shape {image.shape}")
    if image.dtype == np.uint8:
        return np.ascontiguousarray(image)
    if image.dtype.kind != "f":
        raise DeviceError(name, f"a pattern must be float in [0, 1] (or uint8), got {image.dtype}")
    if not np.isfinite(image).all() or image.min() < 0.0 or image.max() > 1.0:
        raise DeviceError(name, "a pattern's values must be finite and within [0, 1]")
    return np.ascontiguousarray(np.rint(image.astype(np.float64) * 255.0).astype(np.uint8))
