"""Checks that a photograph shows the frame it is filed under, where it should be.

Two checks, both pure functions of linear photographs:

* **identity**, by the frame code on the backdrop (:func:`read_code`);
* **alignment** of the backdrop's object photographs, against the reference
  photograph of the same pattern over the pixels the object leaves alone
  (:func:`background_mask`, :func:`disagreement`): a camera or monitor
  knocked by a texel changes every stripe edge there.

Reading the code
----------------
The code's layout is :mod:`extraction.frame_code`. Reading needs only where each camera pixel's centre lies on the backdrop, in
texels (``u`` columns, ``v`` rows): for photographs in the texture frame
:func:`texture_coordinates`, for a camera's the registration. A cell is read
as the mean of the pixels well inside it, between the two guards; a torn,
blurred or badly shifted code reads as unsure.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from extraction.frame_code import CELLS, cell_size, code_box

#: A read bit must lie at least this far from the half-way level between the guards.
SURE = 0.25

def texture_coordinates(shape: tuple[int, int], resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """``u, v`` (H, W) float32: texel coordinates of each pixel centre of a texture-frame photograph."""
    h, w = shape
    v, u = np.mgrid[:h, :w].astype(np.float32)
    return (u + 0.5) * (resolution / w), (v + 0.5) * (resolution / h)


@dataclass(frozen=True)
class CodeReading:
    """What a photograph's code says.

    Attributes
    ----------
    value : int or None
        The frame's value, or None where the code cannot be read surely.
    contrast : float
        White guard minus black guard, linear units.
    why : str
        Empty for a sure read; else what made it unsure.
    """

    value: int | None
    contrast: float
    why: str = ""


def read_code(photo: np.ndarray, u: np.ndarray, v: np.ndarray, resolution: int, *, min_contrast: float = 0.05) -> CodeReading:
    """Read the code of a linear photograph.

    Parameters
    ----------
    photo : (H, W, 3) float
        Linear camera values.
    u, v : (H, W) float
        Texel coordinates of each pixel's centre on the backdrop (NaN off it).
    resolution : int
        Texels per side of the backdrop's patterns.
    min_contrast : float
        Guards closer than this mean the code is not on screen.

    Returns
    -------
    CodeReading
    """
    c = cell_size(resolution)
    r0, r1, _, _ = code_box(resolution)
    grey = np.asarray(photo, np.float32).mean(axis=-1)
    inside_rows = (v >= r0 + 0.5) & (v < r1 - 0.5)
    means = np.empty(CELLS, np.float64)
    for k in range(CELLS):
        cell = inside_rows & (u >= k * c + 0.5) & (u < (k + 1) * c - 0.5)
        if not cell.any():
            return CodeReading(None, 0.0, f"the camera sees no pixel inside code cell {k}")
        means[k] = grey[cell].mean()
    white, black = means[0], means[1]
    contrast = float(white - black)
    if contrast < min_contrast:
        return CodeReading(None, contrast, f"no frame code on screen (guard contrast {contrast:.3f})")
    level = (means[2:] - black) / contrast
    unsure = np.abs(level - 0.5) < SURE
    if unsure.any():
        return CodeReading(None, contrast, f"{int(unsure.sum())} code cell(s) half-way between black and white")
    bits = (level > 0.5).astype(int)
    if bits[:-1].sum() % 2 != bits[-1]:
        return CodeReading(None, contrast, "the code's parity does not hold")
    return CodeReading(int("".join(map(str, bits[:-1])), 2), contrast)


def background_mask(
    objects: tuple[np.ndarray, np.ndarray], references: tuple[np.ndarray, np.ndarray], *, threshold: float, margin: int = 2
) -> np.ndarray:
    """Pixels that see the backdrop straight past the object, from the two solids.

    Parameters
    ----------
    objects, references : pairs of (H, W, 3) float
        The object and reference photographs of ``solid-0`` and ``solid-1``.
    threshold : float
        Differences up to this are noise (the coverage threshold).
    margin : int
        Pixels this close to a difference are left out too (blurred edges).

    Returns
    -------
    (H, W) bool
    """
    differs = np.zeros(objects[0].shape[:2], bool)
    for obj, ref in zip(objects, references):
        differs |= np.any(np.abs(np.asarray(obj) - np.asarray(ref)) > threshold, axis=-1)
    size = 2 * margin + 1
    grown = cv2.dilate(differs.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
    return ~grown


def disagreement(photo: np.ndarray, reference: np.ndarray, mask: np.ndarray, *, threshold: float) -> float:
    """Fraction of ``mask`` pixels where ``photo`` and ``reference`` differ by more than ``threshold``.

    Parameters
    ----------
    photo, reference : (H, W, 3) float
        An object photograph of the backdrop and the reference photograph of
        the same pattern.
    mask : (H, W) bool
        From :func:`background_mask`.

    Returns
    -------
    float
        0 for an aligned photograph up to noise; a photograph shifted by a
        texel disagrees along every stripe edge.
    """
    if not mask.any():
        return 0.0
    differs = np.any(np.abs(np.asarray(photo)[mask] - np.asarray(reference)[mask]) > threshold, axis=-1)
    return float(differs.mean())
