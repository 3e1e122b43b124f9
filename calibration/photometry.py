"""Photometric linearisation: stored camera values -> linear radiance.

The extraction equations are linear in light, so photographs must be turned
back into linear units before use. A session's manifest names the camera's
response; this module inverts it. Three kinds are known:

- ``linear`` and ``gamma``: a response declared by hand (a power law);
- ``table``: a measured response (:mod:`calibration.response`), per channel a
  monotone table from stored value to relative linear exposure, and
  optionally the matrix that un-mixes the camera channels' cross-talk into
  the reference monitor's primaries (:mod:`calibration.calibrate`).
"""

from __future__ import annotations

from typing import Annotated, Literal, Optional, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

Row3 = tuple[float, float, float]


class LinearResponse(BaseModel):
    """Stored value proportional to radiance: ``linear = value / white``."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["linear"] = "linear"
    white: float = Field(65535.0, gt=0)


class GammaResponse(BaseModel):
    """Power-law response: ``value = white * linear ** (1 / gamma)``."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["gamma"] = "gamma"
    gamma: float = Field(gt=0)
    white: float = Field(65535.0, gt=0)


class ChannelTable(BaseModel):
    """One camera channel's inverse response, as a monotone lookup table.

    ``linear[k]`` is the relative linear exposure that gives stored value
    ``values[k]``; in between, the table is interpolated linearly. ``black`` is
    the stored value at zero exposure (the table's first knot), ``clip`` the
    value at which the channel saturates, and ``valid`` the range of stored
    values the table was measured over (unclipped, out of the toe's noise).
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    values: list[float] = Field(min_length=2)
    linear: list[float] = Field(min_length=2)
    black: float
    clip: float
    valid: tuple[float, float]

    @model_validator(mode="after")
    def _monotone(self) -> "ChannelTable":
        if len(self.values) != len(self.linear):
            raise ValueError(f"values has {len(self.values)} entries but linear has {len(self.linear)}")
        if np.any(np.diff(self.values) <= 0):
            raise ValueError("values must increase strictly (a damaged or hand-edited table)")
        if np.any(np.diff(self.linear) < 0):
            raise ValueError("linear must not decrease (a response is monotone; a damaged or hand-edited table)")
        lo, hi = self.valid
        if not self.values[0] <= lo < hi <= self.values[-1] <= self.clip:
            raise ValueError(
                f"valid range {list(self.valid)} must lie inside the table "
                f"[{self.values[0]}, {self.values[-1]}], below the clip point {self.clip}"
            )
        return self


class TableResponse(BaseModel):
    """A measured response: per channel a :class:`ChannelTable`, then un-mixing.

    ``unmix`` (3x3, rows = reference monitor primaries, columns = camera
    channels) turns linearised camera channels into the reference monitor's
    primaries; ``calibration`` is the id of the photometric calibration the
    tables come from, for provenance.
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    kind: Literal["table"] = "table"
    channels: tuple[ChannelTable, ChannelTable, ChannelTable]
    unmix: Optional[tuple[Row3, Row3, Row3]] = None
    calibration: Optional[str] = None


Response = Annotated[Union[LinearResponse, GammaResponse, TableResponse], Field(discriminator="kind")]


def apply_table(values: np.ndarray, table: ChannelTable) -> np.ndarray:
    """Stored values of one channel -> relative linear exposure.

    Below the first knot the first segment is extended (noise around the black
    level stays unbiased, negative values included); above the last knot the
    value is held (a clipped pixel stays at the clip exposure).

    Parameters
    ----------
    values : ndarray of any shape
    table : ChannelTable

    Returns
    -------
    ndarray of the same shape, float32

    Examples
    --------
    >>> t = ChannelTable(values=[100, 200, 300], linear=[0, 1, 3], black=100, clip=300, valid=(110, 290))
    >>> apply_table(np.array([50, 150, 250, 400]), t).tolist()
    [-0.5, 0.5, 2.0, 3.0]
    """
    z = np.asarray(values, dtype=np.float64)
    v = np.asarray(table.values, dtype=np.float64)
    x = np.asarray(table.linear, dtype=np.float64)
    out = np.interp(z, v, x)
    slope = (x[1] - x[0]) / (v[1] - v[0])
    below = z < v[0]
    out[below] = x[0] + (z[below] - v[0]) * slope
    return out.astype(np.float32)


def linearize(image: np.ndarray, response: LinearResponse | GammaResponse | TableResponse) -> np.ndarray:
    """Invert the camera response.

    Parameters
    ----------
    image : ndarray of shape (H, W, 3), integer or float
        Stored camera values.
    response : LinearResponse, GammaResponse or TableResponse

    Returns
    -------
    ndarray of shape (H, W, 3), float32
        Linear radiance: 1.0 at the response's white point (``linear``,
        ``gamma``), or in the table's units, un-mixed when it has ``unmix``.

    Examples
    --------
    >>> linearize(np.array([[[0, 16384, 65535]]]), GammaResponse(gamma=2.0)).round(4).tolist()
    [[[0.0, 0.0625, 1.0]]]
    """
    if isinstance(response, TableResponse):
        image = np.asarray(image)
        x = np.stack([apply_table(image[..., c], t) for c, t in enumerate(response.channels)], axis=-1)
        if response.unmix is not None:
            x = x @ np.asarray(response.unmix, dtype=np.float32).T
        return x
    x = np.asarray(image, dtype=np.float32) / np.float32(response.white)
    if isinstance(response, GammaResponse):
        x = np.power(np.clip(x, 0.0, None), np.float32(response.gamma))
    return x


def flat_field(image: np.ndarray, white: np.ndarray, black: np.ndarray, *, guard: float) -> np.ndarray:
    """Divide a linear photograph by what each pixel sees of the backdrop's white above its black.

    A camera's vignetting, and a monitor brighter in its middle than at its
    edges, scale everything a pixel sees alike; a camera-frame matte is kept
    in units of that pixel's own view of the backdrop, so that ``1`` is the
    backdrop's white above its black wherever the pixel is, and a new
    background (linear, ``1`` a monitor's white above its black) composites
    without them. Pixels and channels where ``white - black < guard`` (the
    room around the monitor) are left as they are.

    Parameters
    ----------
    image, white, black : (H, W, 3) float
        Linear photographs: any, and the backdrop's references of ``solid-0``
        and ``solid-1``.
    guard : float

    Returns
    -------
    (H, W, 3) float32

    Examples
    --------
    >>> white = np.full((1, 2, 3), [[0.5], [0.01]], np.float32).reshape(1, 2, 3)
    >>> flat_field(np.full((1, 2, 3), 0.25, np.float32), white, np.zeros((1, 2, 3)), guard=0.05)[0, :, 0].tolist()
    [0.5, 0.25]
    """
    gap = np.asarray(white, np.float32) - np.asarray(black, np.float32)
    gain = np.where(gap >= guard, gap, np.float32(1.0))
    return (np.asarray(image, np.float32) / gain).astype(np.float32)
