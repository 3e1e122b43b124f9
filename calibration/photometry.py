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

from statistics import NormalDist
from typing import Annotated, Literal, Optional, Union

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from extraction.coverage import CLIPPED_MOST, CLIPPED_SHARE, censored_level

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


#: Standard deviation, in camera pixels, of the Gaussian window over which
#: :func:`smooth_solid` fits each pixel's quadratic.
SMOOTHING = 4.0
#: A pixel whose 3 x 3 neighbourhood spans more than this many noise
#: deviations sees an edge (of the monitor, of the room, a speck): noise
#: alone spans that much in under one window in a hundred.
EDGE = 7.0
#: The powers ``(a, b)`` of ``row**a * col**b`` of a quadratic in the pixel's offsets.
_QUADRATIC = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))


def even_pixels(image: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Pixels of ``seen`` whose 3 x 3 neighbourhood, all in ``seen``, shows one level up to the noise.

    The others see an edge (the monitor's, the room's, a bezel, a speck):
    a pixel that sees the backdrop in part is darker than its neighbours by
    what it misses, so it and the pixels up to two away are left out.

    Parameters
    ----------
    image : (H, W, C) float
        Linear.
    seen : (H, W) bool

    Returns
    -------
    (H, W) bool

    Examples
    --------
    >>> image = np.full((7, 12, 1), 0.8); image[:, 6:] = 0.2
    >>> image += np.random.default_rng(0).normal(0.0, 0.01, image.shape)
    >>> even_pixels(image, np.ones((7, 12), bool)).astype(int)[3].tolist()
    [0, 1, 1, 1, 0, 0, 0, 0, 1, 1, 1, 0]
    """
    image = np.asarray(image, np.float32)
    square = np.ones((3, 3), np.uint8)
    inner = cv2.erode(seen.astype(np.uint8), square, borderValue=0).astype(bool)
    if not np.any(inner):
        return inner
    # The channels' mean less its 3 x 3 neighbourhood's mean: noise and edges, no gradient (vignetting) left.
    grey = np.ascontiguousarray(image.mean(axis=-1))
    deviation = grey - cv2.blur(grey, (3, 3), borderType=cv2.BORDER_REPLICATE)
    noise = float(np.median(np.abs(deviation[inner]))) * 1.4826
    span = cv2.dilate(deviation, square) - cv2.erode(deviation, square)
    return inner & (span <= EDGE * max(noise, 1e-12))


def smooth_solid(image: np.ndarray, even: np.ndarray, *, sigma: float = SMOOTHING) -> np.ndarray:
    """A photograph of a solid backdrop with its noise smoothed out where the backdrop is even.

    A reference photograph of a solid (the backdrop's white or black) is a
    smooth field: the monitor's light through the camera's vignetting. Its
    pixels' noise is inherited by every value a flat field divides by it;
    a quadratic fitted to each pixel's neighbourhood (weighted by a
    Gaussian of ``sigma`` pixels, over the ``even`` pixels) removes it. A
    quadratic, not a mean or a plane, leaves the vignetting's gradient and
    curvature unbiased, up to the backdrop's edge. Pixels not ``even``
    (:func:`even_pixels`) keep their values, as do those with less than a
    quarter of their window even.

    Parameters
    ----------
    image : (H, W, C) float
        Linear.
    even : (H, W) bool
        Pixels that see the backdrop evenly.
    sigma : float
        Of the Gaussian window, in pixels; 0 returns ``image`` unchanged.

    Returns
    -------
    (H, W, C) float32

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> ramp = np.linspace(0.5, 0.9, 64)[None, :, None] * np.ones((48, 1, 3))
    >>> noisy = ramp + rng.normal(0.0, 0.01, ramp.shape)
    >>> smooth = smooth_solid(noisy, np.ones((48, 64), bool))
    >>> bool(np.std(smooth - ramp) < 0.2 * np.std(noisy - ramp))
    True
    """
    image = np.asarray(image, np.float64)
    if sigma <= 0:
        return image.astype(np.float32)
    w = even.astype(np.float64)
    radius = int(3.0 * sigma + 0.5)
    t = np.arange(-radius, radius + 1, dtype=np.float64) / sigma  # offsets in units of sigma: well conditioned
    gauss = np.exp(-0.5 * t**2)

    def moment(values: np.ndarray, a: int, b: int) -> np.ndarray:
        """Sum over the window of ``gauss * row_offset**a * col_offset**b * values``: separable, in local offsets."""
        return cv2.sepFilter2D(values, cv2.CV_64F, gauss * t**b, gauss * t**a, borderType=cv2.BORDER_CONSTANT)

    weight = moment(w, 0, 0)
    fit = even & (weight > 0.25 * gauss.sum() ** 2)  # a quarter of the window sees the backdrop evenly
    full = fit & (weight > gauss.sum() ** 2 * (1.0 - 1e-9))
    out = image.copy()
    # Where the whole window is even the fit is one fixed kernel: the quadratic's value at the centre.
    mu = [float(np.sum(gauss * t**k)) for k in range(5)]
    normal = np.array([[mu[a + c] * mu[b + d] for c, d in _QUADRATIC] for a, b in _QUADRATIC])
    e = np.linalg.solve(normal, np.eye(len(_QUADRATIC))[0])
    for c in range(image.shape[2]):
        plane = np.ascontiguousarray(image[..., c])
        kernel = sum(e[k] * moment(plane, a, b) for k, (a, b) in enumerate(_QUADRATIC) if abs(e[k]) > 1e-12)
        out[..., c][full] = kernel[full]
    part = fit & ~full  # near an edge: a quadratic of its own, from the window's even pixels
    if np.any(part):
        moments = {(a, b): moment(w, a, b)[part] for a in range(5) for b in range(5 - a)}
        normals = np.stack([np.stack([moments[a + c, b + d] for c, d in _QUADRATIC], -1) for a, b in _QUADRATIC], -2)
        rhs = np.stack([
            np.stack([moment(w * image[..., c], a, b)[part] for a, b in _QUADRATIC], -1) for c in range(image.shape[2])
        ], -1)  # fmt: skip
        out[part] = np.linalg.solve(normals, rhs)[:, 0, :]
    return out.astype(np.float32)


def smoothed_solids(white: np.ndarray, black: np.ndarray, *, guard: float) -> tuple[np.ndarray, np.ndarray]:
    """The backdrop's reference solids with their noise smoothed out (:func:`smooth_solid`) where they differ.

    Every value of a camera-frame session is divided by what its pixel sees
    of the white above the black (:func:`flat_field`), and ``R`` by the
    solids' difference again: one photograph's noise in each, inherited by
    the whole matte. Pixels where ``white - black < guard`` in a channel
    (the room) keep their values.

    Parameters
    ----------
    white, black : (H, W, 3) float
        Linear photographs of ``solid-0`` and ``solid-1``.
    guard : float

    Returns
    -------
    white, black : (H, W, 3) float32
    """
    seen = np.all(np.asarray(white, np.float32) - np.asarray(black, np.float32) >= guard, axis=-1)
    even = even_pixels(white, seen) & even_pixels(black, seen)
    both = smooth_solid(np.concatenate([white, black], axis=-1), even)  # one window's fit serves both
    return np.ascontiguousarray(both[..., :3]), unclipped_black(black, both[..., 3:], even)


def unclipped_black(black: np.ndarray, smoothed: np.ndarray, even: np.ndarray) -> np.ndarray:
    """The smoothed black solid where the sensor clipped its noise at its black: the level as if it had not.

    A black monitor sends a camera with no black level little light; the
    sensor holds the noise at its zero, so the smoothed mean sits up to
    ``0.4 sigma`` above the level, and every flat-fielded value comes out
    that much too bright over the white above the black (0.1% at a read
    noise of 0.002 against a white at 80%). Per channel where at least
    :data:`~extraction.coverage.CLIPPED_SHARE` of the ``even`` pixels sit
    at the least value (and at most :data:`~extraction.coverage.CLIPPED_MOST`),
    the noise's deviation follows from that share ``p`` and the values'
    mean ``m`` (a level nearly even over the monitor, as a black is):
    ``z = -Phi^-1(p)`` deviations above the clip and ``sigma = (m - clip) / g(z)``,
    ``g(z) = z Phi(z) + phi(z)`` the censored mean; the smoothed values of
    the ``even`` pixels are then replaced by their censored-normal levels
    (:func:`extraction.coverage.censored_level`).

    Parameters
    ----------
    black : (H, W, 3) float
        The linear photograph of ``solid-1``, as photographed.
    smoothed : (H, W, 3) float
        The same smoothed (:func:`smooth_solid`).
    even : (H, W) bool

    Returns
    -------
    (H, W, 3) float32

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> black = np.maximum(rng.normal(0.001, 0.002, (64, 64, 3)), 0.0)
    >>> smoothed = np.full(black.shape, black.mean())  # the clipped mean, 0.2 sigma above here
    >>> level = unclipped_black(black, smoothed, np.ones((64, 64), bool))
    >>> round(float(smoothed[0, 0, 0]), 4), round(float(level[0, 0, 0]), 4)
    (0.0014, 0.001)
    """
    out = np.array(smoothed, np.float32)
    unit = NormalDist()
    for c in range(out.shape[-1]):
        values = np.asarray(black[..., c], np.float64)[even]
        if values.size == 0:
            continue
        clip = values.min()
        share = float(np.mean(values == clip))
        if not CLIPPED_SHARE <= share <= CLIPPED_MOST:
            continue
        z = -unit.inv_cdf(share)
        sigma = (values.mean() - clip) / (z * unit.cdf(z) + unit.pdf(z))
        plane = out[..., c]
        plane[even] = censored_level(plane[even], sigma, clip, np.inf)
    return out
