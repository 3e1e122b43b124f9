"""Compositing a matte whose footprints are Gaussians (Zongker et al. 1999, section 5), with the box compositor.

A face's rectangle marked Gaussian in the matte's ``footprint`` member spans
3 sigma either side of the footprint's centre (:mod:`extraction.gaussian`).
Two renderers, both sums of box means, so both run on
:class:`compositing.composite.Compositor` unchanged:

- ``"shrunken"``, the paper's: one box about the same centre with the
  Gaussian's variance, ``2 sqrt(3)`` sigma wide;
- ``"nested"``: per axis the mean of two concentric boxes, half-widths
  ``sqrt(3 -+ sqrt(6))`` sigma (0.74 and 2.33), whose mixture has the
  Gaussian's variance and fourth moment; four boxes a footprint, the
  products of the two axes' boxes, a quarter of ``R`` each.

A matte without Gaussian footprints composites exactly as
:func:`compositing.composite.composite` does.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from compositing.composite import composite
from compositing.slant import slanted, splits
from extraction.gaussian import SIDES
from extraction.matte import EnvironmentMatte

#: Half-widths of the renderers' boxes, in sigmas.
SHRUNKEN = (np.sqrt(3.0),)
NESTED = (np.sqrt(3.0 - np.sqrt(6.0)), np.sqrt(3.0 + np.sqrt(6.0)))


def _boxes(A: np.ndarray, gaussian: np.ndarray, halves: tuple[float, ...]) -> list[np.ndarray]:
    """Per pair of half-widths (x, y), the rectangles with Gaussian ones replaced by that box."""
    centre = 0.5 * (A[..., 0::2] + A[..., 1::2])
    sigma = (A[..., 1::2] - A[..., 0::2]) / (2 * SIDES)
    out = []
    for hx in halves:
        for hy in halves:
            half = sigma * np.float32([hx, hy])
            box = np.clip(np.stack([centre - half, centre + half], axis=-1), 0.0, 1.0)  # (..., axis, side)
            rect = box[..., [0, 0, 1, 1], [0, 1, 0, 1]].astype(np.float32)
            out.append(np.where(gaussian[..., None], rect, A))
    return out


def render(
    matte: EnvironmentMatte, textures: Mapping[str, np.ndarray], *, renderer: str = "nested", slant: bool = True
) -> np.ndarray:
    """Equation (1) over ``textures`` with each Gaussian footprint rendered as sums of boxes.

    Parameters
    ----------
    matte : EnvironmentMatte
    textures : mapping of face name to (Ht, Wt, 3) float
    renderer : {"nested", "shrunken"}
    slant : bool
        Split the slanted boxes (:class:`compositing.composite.Compositor`).

    Returns
    -------
    (H, W, 3) float32
    """
    if matte.footprint is None or not np.any(matte.footprint):
        return composite(matte, textures, slant=slant)
    halves = {"nested": NESTED, "shrunken": SHRUNKEN}[renderer]
    gaussian = matte.footprint.astype(bool)
    rects = _boxes(matte.A, gaussian, halves)
    share = np.float32(1.0 / len(rects))
    R_gauss = np.where(gaussian[..., None], matte.R * share, 0.0).astype(np.float32)
    # The first pass carries F, alpha, the boxes and a share of each Gaussian; the others the other shares.
    first = dataclasses.replace(matte, R=np.where(gaussian[..., None], R_gauss, matte.R), A=rects[0])
    rest = dataclasses.replace(
        matte, F=np.zeros_like(matte.F), alpha=np.ones_like(matte.alpha), R=R_gauss, direct=None, A2=None, R2=None,
    )
    # Every pass's boxes are split as the matte's own rectangles say (a Gaussian's as its footprint's).
    passes = [first] + [dataclasses.replace(rest, A=rect) for rect in rects[1:]]
    chosen = splits(matte) if slant else []
    out = np.zeros((*matte.shape, 3))
    for part in passes:
        out += composite(slanted(part, chosen=chosen), textures, slant=False)
    return out.astype(np.float32)
