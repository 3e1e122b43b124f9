"""Gray-code decoding of camera photographs of the backdrop, per pixel.

The reference photographs (object absent) of a face, taken by a camera that
sees the monitor in perspective, say for each camera pixel which texel it
sees. Per pixel this module finds

* whether it is on the backdrop: the two solids differ well above noise;
* per stripe photograph the *fraction* of the pixel's light that comes from
  ``stripe_colors[1]``: the photograph projected onto the difference of the
  pixel's own two stripe colours (its levels vary with vignetting, monitor
  colour and camera crosstalk, so they are estimated per pixel);
* per axis the Gray bits (fraction above one half), the integer texel cell and
  a sub-texel position. Every cell boundary is the stripe edge of exactly one
  Gray bit, so a pixel straddling a boundary sees a mixture in that bit's
  photograph, and the mixed fraction places the boundary inside the pixel's
  footprint (a box filter, whose width comes from the geometric model).

Levels whose stripes are narrower than about two camera pixels blur to
mixtures and carry no bit; :func:`resolved_bits` says which levels a
footprint allows, and only those are decoded.

Coordinates: texel column ``u`` and row ``v`` are continuous, texel ``c``
covering ``[c, c + 1)``, so a texel's centre is at ``c + 0.5``; camera pixel
``(i, j)`` has its centre at ``x = j, y = i`` (OpenCV's convention).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from envmatte.errors import RegistrationError
from extraction.patterns import FIRST_SOLID, SECOND_SOLID, Axis, PatternSequence

#: Stripe photographs of this many of the coarsest levels per axis refine the
#: per-pixel stripe colours: there nearly every pixel sees both colours pure.
_REFINE_LEVELS = 3
#: A fraction below this (or above one minus it) counts as a pure colour.
_PURE = 0.1


@dataclass(frozen=True)
class AxisDecoding:
    """The decoded position of each camera pixel along one texture axis.

    Attributes
    ----------
    bits : tuple of int
        Gray-code bits decoded, the coarsest first (a prefix of the
        sequence's bits).
    fraction : ndarray of shape (len(bits), H, W), float32
        Per bit the share of the pixel's light from ``stripe_colors[1]``;
        ``|2 fraction - 1|`` is the bit's confidence (0: a full mixture).
    cell : ndarray of shape (H, W), int32
        Texel index of the pixel's centre (-1 off the backdrop).
    position : ndarray of shape (H, W), float32
        Sub-texel coordinate of the pixel's centre (NaN off the backdrop).
    variance : ndarray of shape (H, W), float32
        Expected squared error of ``position``, texels² (inf off the backdrop).
    """

    bits: tuple[int, ...]
    fraction: np.ndarray
    cell: np.ndarray
    position: np.ndarray
    variance: np.ndarray


def _photo(photos: Mapping[str, np.ndarray], name: str, shape: tuple[int, ...] | None) -> np.ndarray:
    try:
        image = np.asarray(photos[name], dtype=np.float32)
    except KeyError:
        raise RegistrationError(
            f"the reference photograph {name!r} is missing; photograph every pattern of the sequence"
        ) from None
    if image.ndim != 3 or image.shape[2] != 3 or (shape is not None and image.shape != shape):
        want = f"{shape}" if shape is not None else "(H, W, 3)"
        raise RegistrationError(f"photograph {name!r} has shape {image.shape}, expected {want}")
    return image


def _channel_mean(image: np.ndarray) -> np.ndarray:
    """(H, W) float32 mean of an (H, W, 3) image's channels (faster than ``mean(axis=2)``)."""
    return (image[..., 0] + image[..., 1] + image[..., 2]) * np.float32(1 / 3)


def estimate_noise(image: np.ndarray) -> float:
    """Standard deviation of pixel noise, from the image's finest-scale detail.

    Parameters
    ----------
    image : ndarray of shape (H, W, 3), float32

    Returns
    -------
    float
        The median absolute deviation of the difference between each pixel
        and the mean of its 3x3 neighbours, scaled to a Gaussian's sigma.
    """
    grey = _channel_mean(image)
    # every third row and column is plenty for a median
    detail = (grey - cv2.blur(grey, (3, 3), borderType=cv2.BORDER_REFLECT))[::3, ::3]
    # detail = n - mean of 9 (n included): its variance is (1 - 1/9) sigma², and the
    # channel mean divides sigma² by 3
    mad = float(np.median(np.abs(detail - np.median(detail))))
    return 1.4826 * mad / np.sqrt(8.0 / 9.0) * np.sqrt(3.0)


def backdrop_mask(white: np.ndarray, black: np.ndarray, *, noise: float, snr: float = 10.0) -> np.ndarray:
    """Camera pixels that see the backdrop.

    Parameters
    ----------
    white, black : ndarray of shape (H, W, 3), float32
        Photographs of the solids ``solid-0`` and ``solid-1``.
    noise : float
        Pixel noise (standard deviation), see :func:`estimate_noise`.
    snr : float, keyword-only
        How many noise sigmas the solids must differ by.

    Returns
    -------
    ndarray of shape (H, W), bool
        Where the solids differ by more than ``snr`` noise sigmas and by more
        than half the difference nearby (so a pixel at the monitor's border
        belongs to it when most of it does).
    """
    gap = _channel_mean(white) - _channel_mean(black)
    nearby = cv2.dilate(gap, np.ones((5, 5), np.uint8))
    return (gap > snr * noise * np.sqrt(2.0)) & (gap > 0.5 * nearby)


@dataclass(frozen=True)
class StripeColours:
    """Each pixel's records of the two stripe colours, as a projection.

    ``share(image) = image . weights - offset`` is the least-squares share of
    ``stripe_colors[1]`` on the segment between the pixel's two records;
    ``contrast`` is that segment's length (linear units). Arrays are
    ``(H, W, 3)`` and ``(H, W)``, or ``(n, 3)`` and ``(n,)`` for a set of
    pixels (:meth:`at`); zero off the backdrop.
    """

    weights: np.ndarray
    offset: np.ndarray
    contrast: np.ndarray

    def share(self, image: np.ndarray) -> np.ndarray:
        """Share of ``stripe_colors[1]`` in ``image`` (same leading shape), float32."""
        return np.einsum("...k,...k->...", image, self.weights) - self.offset

    def at(self, index: tuple[np.ndarray, np.ndarray]) -> "StripeColours":
        """The records of the pixels ``(rows, columns)``."""
        return StripeColours(self.weights[index], self.offset[index], self.contrast[index])


def stripe_colours(photos: Mapping[str, np.ndarray], sequence: PatternSequence, mask: np.ndarray) -> StripeColours:
    """Estimate how each pixel records the two stripe colours.

    The camera is linear in the displayed colour ``c``: a pixel records
    ``K + T c``, with ``T`` estimated first as a diagonal from the two solids;
    the two stripe colours' records are then re-estimated from the coarsest
    stripe photographs where the pixel sees one colour alone, which absorbs
    crosstalk between the camera's and the monitor's channels.

    Parameters
    ----------
    photos : mapping of pattern name to ndarray of shape (H, W, 3), float32
        Linear reference photographs.
    sequence : PatternSequence
    mask : ndarray of shape (H, W), bool
        Pixels on the backdrop.

    Returns
    -------
    StripeColours
    """
    white = _photo(photos, FIRST_SOLID, None)
    black = _photo(photos, SECOND_SOLID, white.shape)
    s0, s1 = (np.float32(c) for c in sequence.solid_colors)
    c0, c1 = (np.float32(c) for c in sequence.stripe_colors)
    gain = (white - black) * (1 / (s0 - s1))
    offset = black - gain * s1
    colours = [offset + gain * c0, offset + gain * c1]
    first = _projection(*colours, mask)
    sums = [np.zeros_like(white), np.zeros_like(white)]
    counts = [np.zeros(mask.shape, np.float32), np.zeros(mask.shape, np.float32)]
    for axis in ("x", "y"):
        for pattern in sequence.stripes(axis)[:_REFINE_LEVELS]:
            image = _photo(photos, pattern.name, white.shape)
            share = first.share(image)
            # off the backdrop the share is 0: counted, never used
            for k, pure in enumerate((share < _PURE, share > 1 - _PURE)):
                pure = pure.view(np.uint8)
                cv2.accumulate(image, sums[k], mask=pure)
                counts[k] += pure
    seen = [counts[k][..., None] > 0 for k in (0, 1)]
    for k in (0, 1):
        np.divide(sums[k], counts[k][..., None], out=colours[k], where=seen[k])
    if np.allclose(c0 + c1, s0 + s1):
        # complementary colours (magenta + green = white + black): by linearity a
        # pixel that saw only one of them pure knows the other too
        both = white + black
        for k in (0, 1):
            np.subtract(both, colours[k], out=colours[1 - k], where=seen[k] & ~seen[1 - k])
    return _projection(*colours, mask)


def _projection(colour0: np.ndarray, colour1: np.ndarray, mask: np.ndarray) -> StripeColours:
    diff = colour1 - colour0
    norm = np.einsum("ijk,ijk->ij", diff, diff)
    weights = np.zeros_like(diff)
    np.divide(diff, norm[..., None], out=weights, where=mask[..., None] & (norm[..., None] > 0))
    offset = np.einsum("ijk,ijk->ij", colour0, weights)
    return StripeColours(weights, offset, np.where(mask, np.sqrt(norm), np.float32(0)))


def stripe_fractions(
    photos: Mapping[str, np.ndarray],
    sequence: PatternSequence,
    colours: StripeColours,
    bits: Sequence[int],
    axis: Axis,
    *,
    index: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Share of ``stripe_colors[1]`` per pixel in the stripe photographs of some bits.

    Parameters
    ----------
    photos : mapping of pattern name to ndarray of shape (H, W, 3), float32
    sequence : PatternSequence
    colours : StripeColours
        Of the whole image, from :func:`stripe_colours`.
    bits : sequence of int
        The Gray bits wanted, the coarsest first.
    axis : {"x", "y"}
    index : pair of ndarray, keyword-only
        Only these pixels ``(rows, columns)``.

    Returns
    -------
    ndarray of shape (len(bits), H, W) or (len(bits), n), float32
        ``|2 share - 1|`` is a bit's confidence (0: a full mixture).
    """
    shape = colours.offset.shape + (3,)
    if index is not None:
        colours = colours.at(index)
    out = np.empty((len(bits),) + colours.offset.shape, np.float32)
    for row, bit in enumerate(bits):
        image = _photo(photos, f"stripe-{axis}-{bit}", shape)
        out[row] = colours.share(image if index is None else image[index])
    return out


def resolved_bits(sequence: PatternSequence, extent: float, *, min_stripe_px: float = 2.0) -> tuple[int, ...]:
    """The Gray bits whose stripes the camera resolves.

    Parameters
    ----------
    sequence : PatternSequence
    extent : float
        Texels one camera pixel spans along the axis (a high percentile over
        the backdrop, so the farthest pixels count).
    min_stripe_px : float, keyword-only
        Narrowest stripe, in camera pixels, that still carries a bit.

    Returns
    -------
    tuple of int
        The coarsest bits of the sequence down to the finest resolved one
        (at least the coarsest).

    Examples
    --------
    >>> resolved_bits(PatternSequence(64), 0.6)
    (5, 4, 3, 2, 1, 0)
    >>> resolved_bits(PatternSequence(256), 2.5)
    (7, 6, 5, 4, 3, 2)
    """
    # bit b has stripes 2^(b+1) texels wide
    kept = tuple(b for b in sequence.bits if 2.0 ** (b + 1) >= min_stripe_px * extent)
    return kept or (sequence.bits[0],)


def _inside(fraction: np.ndarray, wide: np.ndarray, narrow: np.ndarray) -> np.ndarray:
    """Distance from the footprint's near end to a boundary cutting off ``fraction`` of it.

    A square pixel mapped into the texture spreads along one axis as the sum of
    two uniform spreads ``wide >= narrow`` wide (a trapezoid); this inverts its
    cumulative share for ``fraction <= 1/2``.
    """
    corner = fraction * (2 * wide) <= narrow
    return np.where(corner, np.sqrt(2 * wide * narrow * fraction), fraction * wide + narrow / 2)


def decode_axis(
    fraction: np.ndarray,
    bits: Sequence[int],
    mask: np.ndarray,
    spread: tuple[np.ndarray, np.ndarray],
    *,
    resolution: int,
    fraction_noise: np.ndarray,
) -> AxisDecoding:
    """Integer cell and sub-texel position along one axis.

    Parameters
    ----------
    fraction : ndarray of shape (len(bits), H, W) or (len(bits), n), float32
        :func:`stripe_fractions` of the decoded bits, the coarsest first;
        the other arrays have its trailing shape.
    bits : sequence of int
        Those bits: the coarsest of the sequence down to the finest decoded.
    mask : ndarray of shape (H, W), bool
    spread : pair of ndarray of shape (H, W)
        Texels the pixel's square spans along this axis per camera column and
        per camera row, ``(|du/dx|, |du/dy|)`` (from a geometric model).
    resolution : int, keyword-only
        Texels along the axis.
    fraction_noise : ndarray of shape (H, W), keyword-only
        Standard deviation of a fraction (noise over the colour contrast).

    Returns
    -------
    AxisDecoding
    """
    bits = tuple(bits)
    finest = bits[-1]
    width = 1 << finest
    fraction = np.asarray(fraction, np.float32)
    n = np.zeros(mask.shape, np.int32)
    binary = np.zeros(mask.shape, bool)
    for level in fraction:
        np.logical_xor(binary, level > 0.5, out=binary)
        n = (n << 1) | binary
    wide = np.maximum(*spread).astype(np.float32)
    narrow = np.minimum(*spread).astype(np.float32)
    half = (wide + narrow) / 2
    threshold = np.clip(3 * fraction_noise, 0.02, 0.25).astype(np.float32)
    # the boundary at m * width is the edge of bit finest + trailing zeros of m:
    # tables over m of whether it is an edge and of that bit's row in fraction
    m = np.arange((1 << len(bits)) + 1)
    edge_of = (m > 0) & (m * width < min(resolution, 1 << (bits[0] + 1)))
    zeros = np.log2(np.where(edge_of, m & -m, 1)).astype(np.intp)
    row_of = np.clip(bits[0] - finest - zeros, 0, len(bits) - 1)
    ends = []
    for k in (n, n + 1):
        a = np.take_along_axis(fraction, row_of[k][None], axis=0)[0]
        beyond = np.where(edge_of[k], np.clip(0.5 - np.abs(a - 0.5), 0, 0.5), 0).astype(np.float32)
        ends.append(((k * width).astype(np.float32), beyond, beyond > threshold))
    (left, f_left, cut_left), (right, f_right, cut_right) = ends
    from_left = left + half - _inside(f_left, wide, narrow)
    from_right = right - half + _inside(f_right, wide, narrow)
    # a pixel cut by neither boundary lies anywhere that keeps both cuts below the threshold
    slack = half - _inside(threshold, wide, narrow)
    lo, hi = left + slack, right - slack
    measured = (2 * half * fraction_noise) ** 2 + np.float32(0.02**2)
    position = np.select(
        [cut_left & cut_right, cut_left, cut_right],
        [(from_left + from_right) / 2, from_left, from_right],
        (lo + hi) / 2,
    )
    variance = np.where(cut_left | cut_right, measured, np.maximum(hi - lo, 0) ** 2 / 12 + measured)
    position = np.clip(position, left, right)
    cell = np.clip(np.floor(position), 0, resolution - 1).astype(np.int32)
    return AxisDecoding(
        bits=bits,
        fraction=fraction,
        cell=np.where(mask, cell, -1).astype(np.int32),
        position=np.where(mask, position, np.nan).astype(np.float32),
        variance=np.where(mask, variance, np.inf).astype(np.float32),
    )
