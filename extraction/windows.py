"""Photographs read by windows: extracting faces larger than memory.

A camera-sized face (38 photographs of 24 megapixels) does not fit in
memory as linear float32 images. Given as :class:`FaceFrames`, whose
photographs are :class:`Frame` objects that read themselves (whole, or at
a set of pixels), extraction reads a photograph whole only to prepare
(coverage, texture profiles), one or two at a time, and each tile reads
only its own pixels of every photograph, in the worker that solves it.
A tile's task (:class:`WindowTask`) then carries where to read, not the
pixels, so it can go to another process or a cluster's worker that sees
the same storage. The tile's :class:`~extraction.tiles.PixelTile` is built
by the same :func:`pixel_tile` as in memory, so the matte is the same.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from envmatte.errors import ExtractionError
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

    def at(self, pixels: np.ndarray) -> np.ndarray:
        """The photograph at flat pixel indices ``(P,) int``, ``(P, 3) float32``."""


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


class Each(Sequence):
    """The photographs ``names`` of ``photos`` as a sequence, each looked up when asked for.

    Over :class:`Whole` photographs a function that goes through them one by
    one (:func:`extraction.intervals.profiles`) holds one at a time.
    """

    def __init__(self, photos: Mapping[str, np.ndarray], names: Sequence[str]) -> None:
        self.photos = photos
        self.names = list(names)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self.photos[name] for name in self.names[i]]
        return self.photos[self.names[i]]

    def __len__(self) -> int:
        return len(self.names)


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


def bands(pixels: np.ndarray, size: int) -> list[np.ndarray]:
    """``pixels`` in consecutive pieces of at most ``size``.

    >>> [b.tolist() for b in bands(np.arange(5), 2)]
    [[0, 1], [2, 3], [4]]
    """
    return [pixels[i : i + size] for i in range(0, len(pixels), size)]
