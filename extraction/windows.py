"""Photographs read by windows: extracting faces larger than memory.

A camera-sized face (38 photographs of 24 megapixels) does not fit in
memory as linear float32 images. Given as :class:`FaceFrames`, whose
photographs are :class:`Frame` objects that read themselves (whole, or at
a set of pixels), extraction prepares the backdrop band by band of rows
(:func:`prepare_band`: coverage, texture profiles, residuals; only the
noise level, and a camera frame's stripe colours, read a photograph
whole), and each tile reads only its own pixels of every photograph, in
the worker that solves it. A band's or tile's task (:class:`BandTask`,
:class:`WindowTask`) carries where to read, not the pixels, so it can go
to another process or a cluster's worker that sees the same storage. The tile's :class:`~extraction.tiles.PixelTile` is built
by the same :func:`pixel_tile` as in memory, so the matte is the same.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numba import njit

from envmatte.errors import ExtractionError
from extraction.coverage import unclipped_squares
from extraction.patterns import FIRST_SOLID, SECOND_SOLID
from extraction.tiles import FaceSetup, PixelTile, TileResult, solve_tile


class Frame(Protocol):
    """One photograph that reads itself as linear float32, whole or at some pixels.

    Implementations must be picklable (a process or cluster worker reads
    its tile's pixels itself) and give, at any pixels, exactly the values
    of the whole image there.
    """

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""

    def whole(self) -> np.ndarray:
        """The photograph, ``(H, W, 3) float32``, linear."""

    def at(self, pixels: np.ndarray | slice) -> np.ndarray:
        """The photograph at flat pixel indices ``(P,) int``, ``(P, 3) float32``; a ``slice`` of them
        (step 1) reads a band of whole rows."""


@dataclass(frozen=True)
class FaceFrames:
    """The photographs of one face as :class:`Frame` objects, by pattern name.

    As :class:`extraction.extract.FacePhotos`, with frames that read
    themselves instead of arrays in memory.
    """

    name: str
    objects: Mapping[str, Frame]
    references: Mapping[str, Frame] | None = None


class Whole(Mapping):
    """Pattern name -> the whole photograph, read when asked for and not kept.

    Parameters
    ----------
    frames : mapping of pattern name to Frame
    check : callable
        ``check(name, image)`` returns the image checked (float32, finite).
    """

    def __init__(self, frames: Mapping[str, Frame], check: Callable[[str, np.ndarray], np.ndarray]) -> None:
        self.frames = frames
        self._check = check

    def __getitem__(self, name: str) -> np.ndarray:
        return self._check(name, self.frames[name].whole())

    def __iter__(self):
        return iter(self.frames)

    def __len__(self) -> int:
        return len(self.frames)


def pixel_tile(
    gather: Callable[[Mapping, str], np.ndarray],
    objects: Mapping,
    refs: Mapping,
    stripes: tuple[tuple[str, ...], tuple[str, ...]],
    *,
    boundary: np.ndarray | None,
    own: np.ndarray,
    camera: bool,
) -> PixelTile:
    """A face's :class:`PixelTile` from its photographs at one tile's pixels.

    Parameters
    ----------
    gather : callable
        ``gather(photos, name)``: photograph ``name`` of ``photos`` at the
        tile's ``P`` pixels, ``(P, 3) float32``.
    objects, refs : mappings of pattern name to photograph
        The face's object photographs and the backdrop's references.
    stripes : (x names, y names)
        The stripe patterns of each axis, the coarsest first.
    boundary : (P,) bool or None
        The backdrop's boundary pixels; None for a sidedrop.
    own : (P, 4) int64
    camera : bool
        Whether the profiles are the camera's stripe fractions.
    """

    def stack(photos: Mapping) -> tuple[np.ndarray, np.ndarray]:
        return tuple(np.stack([gather(photos, name) for name in names], axis=1) for names in stripes)

    white, black = gather(refs, FIRST_SOLID), gather(refs, SECOND_SOLID)
    return PixelTile(
        C=gather(objects, FIRST_SOLID),
        C2=gather(objects, SECOND_SOLID),
        S=white,
        S2=black,
        objects=stack(objects),
        references=None if boundary is None else stack(refs),
        boundary=np.zeros(len(own), bool) if boundary is None else boundary,
        own=own,
        gain=white - black if camera else None,
        offset=black if camera else None,
    )


@dataclass(frozen=True)
class WindowTask:
    """Where one tile of one face reads its photographs: frames and pixels, no pixel values.

    Attributes
    ----------
    face : str
    objects : mapping of pattern name to Frame
        The face's object photographs.
    references : mapping of pattern name to Frame
        The backdrop's references: the solids, and for the backdrop the stripes.
    stripes : (x names, y names)
    pixels : (P,) int64
        The tile's flat pixel indices.
    boundary : (P,) bool or None
        None for a sidedrop.
    own : (P, 4) int64
    camera : bool
    """

    face: str
    objects: Mapping[str, Frame]
    references: Mapping[str, Frame]
    stripes: tuple[tuple[str, ...], tuple[str, ...]]
    pixels: np.ndarray
    boundary: np.ndarray | None
    own: np.ndarray
    camera: bool


def solve_window(setup: FaceSetup, task: WindowTask) -> TileResult:
    """Read one tile's pixels of every photograph it needs, then :func:`~extraction.tiles.solve_tile`.

    Raises
    ------
    ExtractionError
        If a photograph holds NaN or infinite values at the tile's pixels.
    """

    def gather(photos: Mapping[str, Frame], name: str) -> np.ndarray:
        values = photos[name].at(task.pixels)
        if not np.all(np.isfinite(values)):
            kind = "reference" if photos is task.references else "object"
            raise ExtractionError(f"the {kind} photograph of pattern {name!r} of face {task.face!r} holds NaN or infinite values")
        return values

    tile = pixel_tile(
        gather, task.objects, task.references, task.stripes, boundary=task.boundary, own=task.own, camera=task.camera
    )
    return solve_tile(setup, tile)


@dataclass(frozen=True)
class BandTask:
    """One band of rows of the backdrop's photographs, for :func:`prepare_band`.

    Attributes
    ----------
    face : str
    objects, references : mapping of pattern name to Frame or (H, W, 3) float32
        The backdrop's photographs: frames read themselves (in the worker
        that runs the band), arrays are sliced.
    names : tuple of str
        Every pattern, in the sequence's order (the order of the sums).
    stripes : (x names, y names)
        The stripe patterns whose profiles to sum; empty where the profiles
        come from elsewhere (a camera's frame).
    rows : (top, bottom)
    width : int
    eps : float
        The coverage threshold (:func:`extraction.coverage.covered`).
    """

    face: str
    objects: Mapping[str, Frame | np.ndarray]
    references: Mapping[str, Frame | np.ndarray]
    names: tuple[str, ...]
    stripes: tuple[tuple[str, ...], tuple[str, ...]]
    rows: tuple[int, int]
    width: int
    eps: float


@dataclass(frozen=True)
class BandStatistics:
    """What :func:`prepare_band` found in one band of ``h`` rows.

    Attributes
    ----------
    covered : (h, W) bool
        :func:`extraction.coverage.covered`.
    sums : ((Jx, W, 3), (Jy, h, 3)) float64 or (None, None)
        The stripe references summed over the band's rows (``x``) and
        averaged over each row (``y``): the profiles' pieces
        (:func:`extraction.intervals.profiles`); None without stripes.
    squares : (h * W,) float64
        :func:`extraction.coverage.residual_variance`'s square of every pixel,
        corrected for the clip (:func:`extraction.coverage.unclipped_squares`).
    empty : (h * W,) float32
        The empty model's residual of every pixel: the backdrop seen
        straight through, ``C^j = B^j``, the mean over photographs of the
        squared difference summed over channels.
    """

    covered: np.ndarray
    sums: tuple[np.ndarray, np.ndarray]
    squares: np.ndarray
    empty: np.ndarray


def prepare_band(task: BandTask) -> BandStatistics:
    """Coverage, profile sums and residuals of one band, each photograph read once.

    Every value but the profile sums is per pixel, so bands give the
    whole image's; the sums over rows are added band after band, in order.

    Raises
    ------
    ExtractionError
        If a photograph holds NaN or infinite values in the band.
    """
    top, bottom = task.rows
    pixels = slice(top * task.width, bottom * task.width)

    def read(photos: Mapping, name: str) -> np.ndarray:
        photo = photos[name]
        return np.ascontiguousarray(photo[top:bottom] if isinstance(photo, np.ndarray) else photo.at(pixels)).reshape(-1, 3)

    n = (bottom - top) * task.width
    mask, background, sums = np.zeros(n, bool), np.empty(n, bool), {}
    squares, empty = np.zeros(n), None
    for name in task.names:
        ref, obj = read(task.references, name), read(task.objects, name)
        if empty is None:
            empty = np.zeros(n, ref.dtype)
        bad = _difference(ref, obj, ref.dtype.type(task.eps), mask, background, empty)
        if bad:
            kind = "reference" if bad == 1 else "object"
            raise ExtractionError(f"the {kind} photograph of pattern {name!r} of face {task.face!r} holds NaN or infinite values")
        # the clip's share measured where this photograph shows no object (the band's background)
        squares += unclipped_squares(ref, obj, where=background)
        if name in task.stripes[0]:
            sums[name] = np.sum(ref.reshape(-1, task.width, 3), axis=0, dtype=np.float64)
        elif name in task.stripes[1]:
            sums[name] = _row_means(ref.reshape(-1, task.width, 3))
    count = len(task.names)
    return BandStatistics(
        covered=mask.reshape(bottom - top, task.width),
        sums=tuple(np.stack([sums[name] for name in names]) if names else None for names in task.stripes),
        squares=squares / count,
        empty=empty / empty.dtype.type(count),
    )


@njit(cache=True, nogil=True)
def _row_means(band):
    """``np.mean(band, axis=1, dtype=np.float64)`` of an ``(h, W, 3)`` band, to the bit: numpy's own casts
    in buffers and takes several times as long."""
    out = np.empty((band.shape[0], 3))
    for r in range(band.shape[0]):
        for c in range(3):
            total = 0.0
            for w in range(band.shape[1]):
                total += band[r, w, c]
            out[r, c] = total / band.shape[1]
    return out


@njit(cache=True, nogil=True)
def _difference(ref, obj, eps, covered, background, empty):
    """One photograph's ``obj - ref`` of ``(N, 3)``: pixels it differs at by more than ``eps`` in a channel
    (or-ed into ``covered``; ``background`` the others) and its squared sum over channels (added to ``empty``).

    In the photographs' own precision, as the same steps in numpy: the sums are the same to the bit.
    Returns 0, or 1 (``ref``) or 2 (``obj``) where one holds a NaN or an infinity (the outputs are then
    part written): the one pass finds those too, where a difference is not finite.
    """
    for i in range(ref.shape[0]):
        differs = False
        total = ref.dtype.type(0.0)
        for c in range(3):
            d = obj[i, c] - ref[i, c]
            if not np.isfinite(d):
                if not np.isfinite(ref[i, c]):
                    return 1
                if not np.isfinite(obj[i, c]):
                    return 2
            differs |= abs(d) > eps
            total = d * d if c == 0 else total + d * d
        covered[i] |= differs
        background[i] = not differs
        empty[i] += total
    return 0


def bands(pixels: np.ndarray, size: int) -> list[np.ndarray]:
    """``pixels`` in consecutive pieces of at most ``size``.

    >>> [b.tolist() for b in bands(np.arange(5), 2)]
    [[0, 1], [2, 3], [4]]
    """
    return [pixels[i : i + size] for i in range(0, len(pixels), size)]
