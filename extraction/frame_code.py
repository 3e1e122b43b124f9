"""The frame code: a small mark on the backdrop that says which frame is on screen.

Every pattern the rig displays (with ``PatternSequence.frame_code``) carries
a row of :data:`CELLS` square cells in the bottom-left corner of the
backdrop: white and black guards, then eight bits of the frame's value and
an even-parity bit. While a sidedrop shows its pattern the backdrop is dark
but for the code, so every photograph, whichever face is lit, shows which
frame it is::

    value = 1 + (face_index * patterns_per_face + pattern_index) mod 255

The reference and object photographs of one pattern carry the same value,
so the code never looks like coverage. It sits at the bottom because a
monitor refreshes from the top: a photograph taken while the screen was
half redrawn still shows the old code. :mod:`calibration.frame_checks`
reads it; extraction leaves its texels out of the texture profiles.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # patterns.py asks this module whether the code fits
    from extraction.patterns import PatternSequence

#: White guard, black guard, eight value bits (most significant first), parity.
CELLS = 11
BITS = 8


def cell_size(resolution: int) -> int:
    """Side of a code cell in texels: three at least, so each cell keeps an inside away from its edges.

    Small, because pixels that see the code through the object see it change
    from frame to frame: with 3-texel cells the glass sphere loses 0.1-0.3 dB
    at 128 texels (measured), at 64 texels, where the code spans half the
    bottom edge, 1.5 dB.
    """
    return max(3, resolution // 64)


def fits(resolution: int) -> bool:
    """Whether the code fits on a backdrop of ``resolution`` texels (it needs 33 at least).

    Examples
    --------
    >>> fits(32), fits(64)
    (False, True)
    """
    return CELLS * cell_size(resolution) <= resolution


def code_box(resolution: int) -> tuple[int, int, int, int]:
    """``(row0, row1, col0, col1)``: the texels the code covers, bottom-left of the backdrop."""
    c = cell_size(resolution)
    return resolution - c, resolution, 0, min(CELLS * c, resolution)


def frame_value(face_index: int, pattern_index: int, patterns_per_face: int) -> int:
    """The code of a frame: 1 to 255, the same for both passes of one pattern on one face.

    Examples
    --------
    >>> frame_value(0, 0, 38), frame_value(1, 2, 38)
    (1, 41)
    """
    return 1 + (face_index * patterns_per_face + pattern_index) % 255


def _levels(value: int) -> np.ndarray:
    """(CELLS,) float32: each cell's grey level, guards first."""
    if not 1 <= value <= 255:
        raise ValueError(f"a frame code is 1 to 255, got {value}")
    bits = [(value >> k) & 1 for k in range(BITS - 1, -1, -1)]
    return np.float32([1, 0, *bits, sum(bits) % 2])


def stamp(image: np.ndarray, value: int) -> np.ndarray:
    """``image`` with the code of ``value`` drawn in its bottom-left corner.

    Parameters
    ----------
    image : (N, N, 3) float
        A pattern (or a dark backdrop), linear display values.
    value : int
        From :func:`frame_value`.

    Returns
    -------
    (N, N, 3) float32
        A new image; ``image`` is not changed.
    """
    out = np.array(image, dtype=np.float32, copy=True)
    n = out.shape[0]
    c = cell_size(n)
    r0, r1, c0, c1 = code_box(n)
    row = np.repeat(_levels(value), c)[: c1 - c0]
    out[r0:r1, c0:c1] = row[None, :, None]
    return out


def code_pixels(shape: tuple[int, int], resolution: int) -> np.ndarray:
    """``(H, W) bool``: pixels of a texture-frame photograph that overlap the code's texels.

    Examples
    --------
    >>> mask = code_pixels((64, 64), 64)
    >>> bool(mask[61:, :33].all()), bool(mask[:61].any())
    (True, False)
    """
    h, w = shape
    r0, r1, c0, c1 = code_box(resolution)
    rows = (np.arange(h + 1) * resolution / h)
    cols = (np.arange(w + 1) * resolution / w)
    on_rows = (rows[1:] > r0) & (rows[:-1] < r1)
    on_cols = (cols[1:] > c0) & (cols[:-1] < c1)
    return on_rows[:, None] & on_cols[None, :]


def screens(
    sequence: "PatternSequence", faces: Sequence[str], face: str, pattern: str, *, image: np.ndarray | None = None
) -> dict[str, np.ndarray | None]:
    """What every monitor shows while ``face`` shows ``pattern``.

    Parameters
    ----------
    sequence : PatternSequence
    faces : sequence of str
        The rig's faces, the backdrop first.
    face, pattern : str
        The lit face and its pattern.
    image : (N, N, 3) float32, optional
        ``sequence.render(pattern)``, if the caller keeps it already (it is
        shown as it is, not copied, where no code is drawn on it).

    Returns
    -------
    dict of face name to (N, N, 3) float32 or None
        None for a dark monitor. With ``sequence.frame_code`` the backdrop
        carries the frame's code, on its pattern or, while a sidedrop is
        lit, on black.
    """
    faces = list(faces)
    shown: dict[str, np.ndarray | None] = {f: None for f in faces}
    shown[face] = sequence.render(pattern) if image is None else image
    if sequence.frame_code:
        names = [p.name for p in sequence]
        value = frame_value(faces.index(face), names.index(pattern), len(names))
        back = faces[0]
        base = shown[face] if face == back else np.zeros_like(shown[face])
        shown[back] = stamp(base, value)
    return shown
