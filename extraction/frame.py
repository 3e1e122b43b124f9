"""Where the photographs' pixels are on the backdrop: the texture frame of extraction.

A photograph in the backdrop's texture frame (session format version 1)
has pixel ``(i, j)`` on backdrop cell ``[j/W, (j+1)/W) x [i/H, (i+1)/H)``:
its reference photographs are the texture maps ``T^j`` of the paper's
equation for ``E_1`` themselves. A camera's photograph is not: the camera
sees the backdrop in perspective, through its lens, with the room around
it. Extraction then works on the camera's pixel grid, as the paper does
(its rectangles are in texture coordinates, its pixels the camera's), and
needs two facts per pixel, both from registration
(:mod:`calibration.registration`):

* its **direct footprint**: the rectangle of the backdrop it sees straight
  on, ``(l, r, t, b)`` in texture fractions; the ``(1 - alpha) B`` term of
  compositing looks the new background up there;
* the texture profiles ``T^j`` in texels, as the camera would photograph
  them: the displayed Gray-code stripes in the camera's own colours. Each
  pixel's photograph of the white and black solids, ``B`` and ``B'``, is its
  gain and offset, and the stripe colours are measured once per face as
  fractions of ``B - B'`` (:func:`stripe_fractions`), so for pixel ``p``::

      T^j_p(x) = B'_p + (B_p - B'_p) k[bit_j(x)]

  This keeps what the reference photographs gave in the texture frame (the
  camera's colours, vignetting, the monitor's black) without resampling any
  photograph across a stripe edge, which would blur the codes.

:class:`CameraFrame` carries the footprints; :func:`own_cells` is the
footprint of a texture-frame photograph, so both kinds take one path.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from envmatte.errors import ExtractionError
from extraction.patterns import FIRST_SOLID, SECOND_SOLID, Axis, PatternSequence

#: A pixel counts as inside one stripe if at least this fraction of the
#: stripe's width separates its footprint from either edge: edge pixels mix
#: both colours and must not bias the measured colour.
_MARGIN = 0.25


@dataclass(frozen=True)
class CameraFrame:
    """The backdrop as the camera's pixels see it directly.

    Attributes
    ----------
    direct : (H, W, 4) float32
        Per pixel ``(l, r, t, b)`` in texture fractions of the backdrop: the
        axis-aligned rectangle its footprint covers. ``l == r`` where the
        pixel does not see the backdrop (the room around the monitor).
    """

    direct: np.ndarray

    def __post_init__(self) -> None:
        d = np.asarray(self.direct)
        if d.ndim != 3 or d.shape[2] != 4 or not np.issubdtype(d.dtype, np.floating):
            raise ExtractionError(f"a camera frame's direct footprints must be (H, W, 4) floats, got {d.shape} {d.dtype}")
        if not np.all(np.isfinite(d)) or d.min(initial=0) < 0 or d.max(initial=0) > 1:
            raise ExtractionError("a camera frame's direct footprints must be finite texture fractions in [0, 1]")
        object.__setattr__(self, "direct", np.ascontiguousarray(d, dtype=np.float32))

    @property
    def shape(self) -> tuple[int, int]:
        return self.direct.shape[:2]

    @property
    def seen(self) -> np.ndarray:
        """``(H, W) bool``: pixels that see the backdrop directly."""
        d = self.direct
        return (d[..., 1] > d[..., 0]) & (d[..., 3] > d[..., 2])


def own_cells(shape: tuple[int, int]) -> np.ndarray:
    """Direct footprints of a photograph in the backdrop's texture frame.

    Parameters
    ----------
    shape : (H, W)

    Returns
    -------
    (H, W, 4) float32
        Pixel ``(i, j)`` sees ``[j/W, (j+1)/W) x [i/H, (i+1)/H)``.

    Examples
    --------
    >>> own_cells((1, 2))[0].tolist()
    [[0.0, 0.5, 0.0, 1.0], [0.5, 1.0, 0.0, 1.0]]
    """
    h, w = shape
    cols = np.arange(w + 1, dtype=np.float64) / w
    rows = np.arange(h + 1, dtype=np.float64) / h
    out = np.empty((h, w, 4), np.float32)
    out[..., 0], out[..., 1] = cols[None, :-1], cols[None, 1:]
    out[..., 2], out[..., 3] = rows[:-1, None], rows[1:, None]
    return out


def cell_bounds(direct: np.ndarray, cells: tuple[int, int]) -> np.ndarray:
    """Footprints as whole cells of the profiles: the smallest box of cells holding each.

    Parameters
    ----------
    direct : (P, 4) float
        ``(l, r, t, b)`` texture fractions.
    cells : (nx, ny)
        Cells of the profiles along ``x`` and ``y`` (texels, or photograph
        pixels in the texture frame).

    Returns
    -------
    (P, 4) int64
        ``(lo_x, hi_x, lo_y, hi_y)``, each at least one cell wide; all 0
        where the footprint is empty.

    Examples
    --------
    >>> cell_bounds(own_cells((2, 3)).reshape(-1, 4), (3, 2))[4].tolist()
    [1, 2, 1, 2]
    """
    direct = np.asarray(direct, dtype=np.float64)
    n = np.float64([cells[0], cells[0], cells[1], cells[1]])
    scaled = direct * n
    # Footprints computed as k/n land on cell edges up to rounding: snap them.
    scaled = np.where(np.abs(scaled - np.rint(scaled)) < 1e-4, np.rint(scaled), scaled)
    lo = np.floor(scaled[:, 0::2]).astype(np.int64)
    hi = np.maximum(np.ceil(scaled[:, 1::2]).astype(np.int64), lo + 1)
    top = np.int64(cells)
    lo, hi = np.clip(lo, 0, top - 1), np.clip(hi, 1, top)
    out = np.stack([lo[:, 0], hi[:, 0], lo[:, 1], hi[:, 1]], axis=1)
    out[(direct[:, 1] <= direct[:, 0]) | (direct[:, 3] <= direct[:, 2])] = 0
    return out


def stripe_fractions(
    sequence: PatternSequence, references: Mapping[str, np.ndarray], frame: CameraFrame, *, guard: float
) -> np.ndarray:
    """The two stripe colours as the camera sees them, as fractions of white minus black.

    For every stripe photograph and every pixel whose footprint lies well
    inside one stripe, ``(T - B') / (B - B')`` per channel; the median over
    those pixels, per stripe colour, pooled over all stripe photographs.

    Parameters
    ----------
    sequence : PatternSequence
    references : mapping of pattern name to (H, W, 3) float32
        The backdrop's reference photographs, linear.
    frame : CameraFrame
    guard : float
        Channels where ``B - B' < guard`` say nothing and are left out.

    Returns
    -------
    (2, 3) float64
        Row ``b``: the colour of a stripe whose Gray-code bit is ``b``.

    Raises
    ------
    ExtractionError
        If too few pixels see the inside of both stripe colours.
    """
    white, black = references[FIRST_SOLID], references[SECOND_SOLID]
    gap = white - black
    samples: list[list[np.ndarray]] = [[], []]
    n = sequence.resolution
    for axis in ("x", "y"):
        for p in sequence.stripes(axis):
            bit, inside = _stripe_at(sequence, p.bit, axis, frame.direct, n)
            fraction = np.where(gap >= guard, (references[p.name] - black) / np.where(gap >= guard, gap, 1), np.nan)
            for b in (0, 1):
                samples[b].append(fraction[inside & (bit == b)])
    colors = np.empty((2, 3))
    for b in (0, 1):
        pooled = np.concatenate(samples[b])
        counts = np.sum(np.isfinite(pooled), axis=0)
        if pooled.size == 0 or counts.min() < 16:
            raise ExtractionError(
                "too few backdrop pixels see the inside of a stripe to measure the stripe colours "
                f"({int(counts.min()) if pooled.size else 0}); check that the camera sees the backdrop and "
                "that the registration covers it"
            )
        colors[b] = np.nanmedian(pooled, axis=0)
    return colors


def _stripe_at(
    sequence: PatternSequence, bit: int, axis: Axis, direct: np.ndarray, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the stripe bit under its footprint and whether the footprint lies inside one stripe.

    A Gray-code bit's stripes are at least ``2**bit`` texels wide, so a
    footprint (widened by the margin) narrower than that is inside one
    stripe exactly when its two ends show the same bit.
    """
    lo, hi = (direct[..., 0], direct[..., 1]) if axis == "x" else (direct[..., 2], direct[..., 3])
    width = 2.0**bit / n
    margin = _MARGIN * width
    bits = sequence.stripe_bits(bit)
    first, last = (bits[np.clip(np.floor(x * n).astype(np.int64), 0, n - 1)] for x in (lo - margin, hi + margin - 1e-9))
    inside = (hi > lo) & (first == last) & (hi - lo + 2 * margin < width)
    return first, inside


def camera_profiles(sequence: PatternSequence, axis: Axis, colors: np.ndarray) -> np.ndarray:
    """Texture profiles of one axis' stripes in the camera's colours, per texel.

    Parameters
    ----------
    sequence : PatternSequence
    axis : {"x", "y"}
    colors : (2, 3) float
        From :func:`stripe_fractions`.

    Returns
    -------
    (J, n, 3) float64
        ``k[bit_j(x)]`` for the ``J`` stripes of the axis, ``n`` texels.

    Examples
    --------
    >>> seq = PatternSequence(resolution=4, levels=1)
    >>> camera_profiles(seq, "x", np.array([[1.0, 0, 1], [0, 1, 0]]))[0, :, 1].tolist()
    [0.0, 0.0, 1.0, 1.0]
    """
    return np.stack([np.asarray(colors, np.float64)[sequence.stripe_bits(p.bit)] for p in sequence.stripes(axis)])
