"""Slanted footprints: a rectangle whose light lies along one of its diagonals, composited as two half boxes.

The stripes of a face run along its columns or along its rows, so a
pixel's photographs see its footprint only through its two marginals, and
the rectangle ``A`` of a box is those marginals' extent. A footprint that is
a thin streak along a diagonal (the grazing refraction on the rim of a
sphere or a lens: the image of the pixel's square, stretched along the
radius) has the same marginals as the uniform box over its bounding
rectangle, and the same photographs; over a texture that changes within
the rectangle (a checker) the two composite differently.

What the photographs leave open the neighbours tell. A pixel's footprint is
the image of its square under the map that carries each pixel to the centre
of its rectangle; with ``J`` that map's derivative (the centres' steps
from pixel to pixel along columns and rows), the footprint is about the
parallelogram ``J [0, 1]^2``, whose covariance is ``J J^T / 12`` and whose
bounding rectangle is ``|J|`` summed along each row of ``J``. Where the
rectangle is that parallelogram's bounding rectangle (its sides within a
factor :data:`AGREE` of ``|J|``'s) and the parallelogram's correlation is
past :data:`LEAST_CORRELATION`, the box is composited as the two half boxes
on that diagonal, ``R / 2`` each:
``[l, m] x [t, c]`` and ``[m, r] x [c, b]`` (``m``, ``c`` the centre), or
the other diagonal's. Both halves' marginals sum to the box's, so the
photographs are explained exactly as well; their correlation is 3/4, near
the rims' streaks (their traced correlation is 0.6 to 0.9).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from extraction.matte import EnvironmentMatte

#: Correlation of the neighbours' parallelogram past which a box is split: half the split's own, 3/4.
LEAST_CORRELATION = 0.375
#: How much wider than its parallelogram's bounding side a rectangle's side may be, and how much narrower.
WIDER, NARROWER = 1.5, 4.0


def correlation(A: np.ndarray, used: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The correlation of each pixel's parallelogram, and whether its rectangle bounds it.

    Parameters
    ----------
    A : ndarray of shape (H, W, 4)
        One face's rectangles ``(l, r, t, b)``.
    used : ndarray of shape (H, W), bool
        The pixels whose rectangle is a box of this face.

    Returns
    -------
    rho : ndarray of shape (H, W), float64
        ``J J^T``'s correlation, 0 where a pixel has no neighbour with a box along an axis.
    bounds : ndarray of shape (H, W), bool
        Where both sides of the rectangle are within :data:`AGREE` of the parallelogram's bounding sides.

    Examples
    --------
    Centres stepping down-right along columns and rows alike, rectangles as wide as their steps:

    >>> j = np.arange(3.0)
    >>> u = (j[None, :] + j[:, None]) / 10
    >>> A = np.stack([u, u + 0.2, u, u + 0.2], axis=-1)
    >>> rho, bounds = correlation(A, np.ones((3, 3), bool))
    >>> float(rho[1, 1]), bool(bounds[1, 1])
    (1.0, True)
    """
    centre = np.stack([A[..., 0] + A[..., 1], A[..., 2] + A[..., 3]], axis=-1) / 2
    steps = [_step(centre, used, axis) for axis in (1, 0)]  # along columns, along rows: J's columns
    cov = sum(s[..., :, None] * s[..., None, :] for s in steps)
    known = np.all([np.any(s != 0, axis=-1) for s in steps], axis=0) & used
    rho = np.where(known, cov[..., 0, 1] / np.sqrt(cov[..., 0, 0] * cov[..., 1, 1] + 1e-30), 0.0)
    reach = sum(np.abs(s) for s in steps)  # the parallelogram's bounding sides along u, v
    sides = np.stack([A[..., 1] - A[..., 0], A[..., 3] - A[..., 2]], axis=-1)
    bounds = known & np.all((sides <= WIDER * reach) & (reach <= NARROWER * sides), axis=-1)
    return rho, bounds


def _step(centre: np.ndarray, used: np.ndarray, axis: int) -> np.ndarray:
    """The centres' step from pixel to pixel along ``axis``, ``(H, W, 2)``: the mean of the steps to the
    neighbours either side, where both have boxes and the two steps agree in sign along both texture axes
    (a smooth map); else 0."""
    ahead = [slice(None)] * 2
    behind = [slice(None)] * 2
    ahead[axis], behind[axis] = slice(1, None), slice(None, -1)
    ahead, behind = tuple(ahead), tuple(behind)
    delta = np.where((used[ahead] & used[behind])[..., None], centre[ahead] - centre[behind], np.nan)
    pad = [(0, 0)] * 3
    pad[axis] = (1, 0)
    before = np.pad(delta, pad, constant_values=np.nan)  # the step from the neighbour behind
    pad[axis] = (0, 1)
    after = np.pad(delta, pad, constant_values=np.nan)  # the step to the neighbour ahead
    smooth = np.all(before * after >= 0, axis=-1)  # False where either is missing (nan)
    return np.where(smooth[..., None], (before + after) / 2, 0.0)


def slanted(matte: EnvironmentMatte) -> EnvironmentMatte:
    """``matte`` with each slanted box split into its two half boxes on the diagonal (module notes).

    The first half stays in ``A`` and ``R``, the second goes to ``A2`` and
    ``R2``, which the compositors sum as one more pass of the face. Boxes of
    pixels with a second region or a Gaussian footprint on the face are left
    as they are, as is a matte with no slanted box.

    Returns
    -------
    EnvironmentMatte
        ``matte`` itself where nothing is split.
    """
    A, R = matte.A.copy(), matte.R.copy()
    A2 = np.zeros_like(A) if matte.A2 is None else matte.A2.copy()
    R2 = np.zeros_like(R) if matte.R2 is None else matte.R2.copy()
    split = False
    for i in range(len(matte.faces)):
        l, r, t, b = np.moveaxis(A[i], -1, 0)
        used = (r > l) & (b > t) & np.any(R[i] != 0, axis=-1) & ~(A2[i, ..., 1] > A2[i, ..., 0])
        if matte.footprint is not None:
            used &= matte.footprint[i] == 0
        rho, bounds = correlation(A[i], used)
        chosen = bounds & (np.abs(rho) >= LEAST_CORRELATION)
        if not chosen.any():
            continue
        split = True
        m, c = (l + r) / 2, (t + b) / 2
        down = rho > 0  # rows grow down: u and v growing together is the diagonal from top left to bottom right
        first = np.stack([l, m, np.where(down, t, c), np.where(down, c, b)], axis=-1)
        second = np.stack([m, r, np.where(down, c, t), np.where(down, b, c)], axis=-1)
        A[i][chosen], A2[i][chosen] = first[chosen], second[chosen]
        R[i][chosen] *= 0.5
        R2[i][chosen] = R[i][chosen]
    if not split:
        return matte
    return dataclasses.replace(matte, A=A, R=R, A2=A2, R2=R2)
