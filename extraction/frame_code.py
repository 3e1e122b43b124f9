"""The frame code: a small mark in the backdrop monitor's margin that says which frame is on screen.

A lab monitor is larger than its pattern region (a 1920 x 1200 monitor
showing a 1024 x 1024 pattern has 88 pixels above and below it). With
``PatternSequence.frame_code`` the display draws, in the margin just below
the pattern region, a row of :data:`CELLS` square cells: white and black
guards, then eight bits of the frame's value and an even-parity bit. While a
sidedrop shows its pattern the backdrop's pattern region is dark but the
code is there, so every photograph, whichever face is lit, shows which frame
it is::

    value = 1 + (face_index * patterns_per_face + pattern_index) mod 255

The code lies outside the pattern region, so no pixel that sees the pattern
sees it change: it costs the matte nothing. The reference and object
photographs of one pattern carry the same value. It sits at the bottom
because a monitor refreshes from the top: a photograph taken while the
screen was half redrawn still shows the old code. The layout is
:mod:`envmatte.frame_code`; the display drivers draw it,
:mod:`calibration.frame_checks` reads it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from extraction.patterns import PatternSequence


def frame_value(face_index: int, pattern_index: int, patterns_per_face: int) -> int:
    """The code of a frame: 1 to 255, the same for both passes of one pattern on one face.

    Examples
    --------
    >>> frame_value(0, 0, 38), frame_value(1, 2, 38)
    (1, 41)
    """
    return 1 + (face_index * patterns_per_face + pattern_index) % 255


def backdrop_code(sequence: "PatternSequence", faces: Sequence[str], face: str, pattern: str) -> int | None:
    """The code the backdrop's margin shows while ``face`` shows ``pattern``; None without ``sequence.frame_code``.

    Examples
    --------
    >>> from extraction.patterns import PatternSequence
    >>> backdrop_code(PatternSequence(64, frame_code=True), ["back", "left"], "left", "solid-1")
    16
    """
    if not sequence.frame_code:
        return None
    names = [p.name for p in sequence]
    return frame_value(list(faces).index(face), names.index(pattern), len(names))


def screens(
    sequence: "PatternSequence", faces: Sequence[str], face: str, pattern: str, *, image: np.ndarray | None = None
) -> dict[str, np.ndarray | None]:
    """What every monitor's pattern region shows while ``face`` shows ``pattern``.

    Parameters
    ----------
    sequence : PatternSequence
    faces : sequence of str
        The rig's faces, the backdrop first.
    face, pattern : str
        The lit face and its pattern.
    image : (N, N, 3) float32, optional
        ``sequence.render(pattern)``, if the caller keeps it already (shown
        as it is, not copied).

    Returns
    -------
    dict of face name to (N, N, 3) float32 or None
        None for a dark monitor. With ``sequence.frame_code`` the backdrop
        is never dark: while a sidedrop is lit it shows black, with the code
        of :func:`backdrop_code` in its margin.
    """
    faces = list(faces)
    shown: dict[str, np.ndarray | None] = {f: None for f in faces}
    shown[face] = sequence.render(pattern) if image is None else image
    if sequence.frame_code and face != faces[0]:
        shown[faces[0]] = np.zeros_like(shown[face])
    return shown
