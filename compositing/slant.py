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
rectangle is that parallelogram's bounding rectangle (its sides at most
:data:`WIDER` and at least 1 / :data:`NARROWER` times ``|J|``'s: central
steps overshoot where the map curves, on a rim), the map is smooth there
(the steps to either neighbour agree in sign and differ by at most
:data:`BEND` times their mean) and the parallelogram's
correlation is past :data:`LEAST_CORRELATION`, the box is composited as
the two half boxes on that diagonal, ``R / 2`` each: ``[l, m] x [t, c]``
and ``[m, r] x [c, b]`` (``m``, ``c`` the centre), or the other
diagonal's. Both halves' marginals sum to the box's, so the photographs
are explained exactly as well; their correlation is 3/4, near the
streaks' (0.55 to 0.93 between the quartiles on the glass sphere's rims,
traced; docs/accuracy.md, "Slanted footprints").
"""

from __future__ import annotations

import dataclasses

import numpy as np

from extraction.matte import EnvironmentMatte

#: Correlation of the neighbours' parallelogram past which a box is split: halfway from the box's, 0, to the
#: split's, 3/4.
LEAST_CORRELATION = 0.375
#: How much wider than its parallelogram's bounding side a rectangle's side may be, and how much narrower.
WIDER, NARROWER = 2.0, 4.0
#: How much the steps to a pixel's two neighbours may differ, in units of their mean, for the map to be smooth.
BEND = 1.5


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
    rho : ndarray of shape (H, W), float32
        ``J J^T``'s correlation; 0 where ``J`` is not known (:func:`_step`).
    bounds : ndarray of shape (H, W), bool
        Where ``J`` is known and both sides of the rectangle are within :data:`WIDER` and
        :data:`NARROWER` of the parallelogram's bounding sides.

    Examples
    --------
    Centres stepping down-right along columns and rows alike, rectangles as wide as their steps:

    >>> j = np.arange(3.0)
    >>> u = (j[None, :] + j[:, None]) / 10
    >>> A = np.stack([u, u + 0.2, u, u + 0.2], axis=-1)
    >>> rho, bounds = correlation(A, np.ones((3, 3), bool))
    >>> round(float(rho[1, 1]), 6), bool(bounds[1, 1])
    (1.0, True)
    """
    A = A.astype(np.float32, copy=False)
    cu, cv = (A[..., 0] + A[..., 1]) / 2, (A[..., 2] + A[..., 3]) / 2
    (uj, vj), (ui, vi) = (_step(cu, cv, used, axis) for axis in (1, 0))  # along columns, along rows: J
    known = used & ((uj != 0) | (vj != 0)) & ((ui != 0) | (vi != 0))
    suu, svv, suv = uj * uj + ui * ui, vj * vj + vi * vi, uj * vj + ui * vi
    rho = np.where(known, suv / np.sqrt(suu * svv + np.float32(1e-30)), np.float32(0))
    reach_u, reach_v = np.abs(uj) + np.abs(ui), np.abs(vj) + np.abs(vi)  # the parallelogram's bounding sides
    width, height = A[..., 1] - A[..., 0], A[..., 3] - A[..., 2]
    bounds = known
    for side, reach in ((width, reach_u), (height, reach_v)):
        bounds &= (side <= WIDER * reach) & (reach <= NARROWER * side)
    return rho, bounds


def _step(cu: np.ndarray, cv: np.ndarray, used: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """The centres' step ``(u, v)`` from pixel to pixel along ``axis``, each ``(H, W)``: the mean of the steps
    from the neighbour behind and to the neighbour ahead where the map is smooth there (both neighbours have
    boxes, the two steps agree in sign along both texture axes and differ by at most :data:`BEND` times
    their mean); else 0."""
    ahead = (slice(None), slice(1, None)) if axis else (slice(1, None), slice(None))
    behind = (slice(None), slice(None, -1)) if axis else (slice(None, -1), slice(None))
    inner = (slice(None), slice(1, -1)) if axis else (slice(1, -1), slice(None))
    pair = used[ahead] & used[behind]
    du, dv = (np.where(pair, c[ahead] - c[behind], np.nan) for c in (cu, cv))  # pixel k to k + 1
    # At each inner pixel the step from the one behind (b) and to the one ahead (a); nan where one has no box.
    bu, au, bv, av = du[behind], du[ahead], dv[behind], dv[ahead]
    mu, mv = (bu + au) / 2, (bv + av) / 2
    smooth = (bu * au >= 0) & (bv * av >= 0) & (np.hypot(bu - au, bv - av) <= BEND * np.hypot(mu, mv))
    steps = np.zeros((2, *cu.shape), np.float32)
    steps[(slice(None), *inner)] = np.where(smooth, [mu, mv], 0.0)
    return steps[0], steps[1]


def slanted(matte: EnvironmentMatte, *, chosen: list[tuple[np.ndarray, np.ndarray]] | None = None) -> EnvironmentMatte:
    """``matte`` with each slanted box split into its two half boxes on the diagonal (module notes).

    The first half stays in ``A`` and ``R``, the second goes to ``A2`` and
    ``R2``, which the compositors sum as one more pass of the face. Boxes of
    pixels with a second region on the face are left as they are, as is a
    matte with no slanted box and one extracted with whole-texel sides
    (``meta["settings"]["subtexel"] == 0``): its rectangles are the texels
    that hold a footprint, up to a texel wider than it, and their halves are
    not the footprint's. A Gaussian footprint's rectangle (3 sigma about its
    centre) takes part like a box's: its centre is the footprint's, so it
    tells the map as a box does, and a streak's Gaussian is as slanted as
    its box would be.

    Parameters
    ----------
    matte : EnvironmentMatte
    chosen : list of ((H, W) bool, (H, W) bool), optional
        Which pixels of each face are split and along which diagonal
        (:func:`splits` of ``matte`` by default): a renderer that draws each
        Gaussian as several boxes (:mod:`compositing.footprints`) splits
        every one of them as the footprint's own rectangle says.

    Returns
    -------
    EnvironmentMatte
        ``matte`` itself where nothing is split.
    """
    chosen = splits(matte) if chosen is None else chosen
    if not any(c.any() for c, _ in chosen):
        return matte
    A, R = matte.A.copy(), matte.R.copy()
    A2 = np.zeros_like(A) if matte.A2 is None else matte.A2.copy()
    R2 = np.zeros_like(R) if matte.R2 is None else matte.R2.copy()
    for i, (split, down) in enumerate(chosen):
        l, r, t, b = A[i][split].T
        m, c = (l + r) / 2, (t + b) / 2
        down = down[split]  # rows grow down: u and v growing together is the diagonal from top left to bottom right
        A[i][split] = np.stack([l, m, np.where(down, t, c), np.where(down, c, b)], axis=-1)
        A2[i][split] = np.stack([m, r, np.where(down, c, t), np.where(down, b, c)], axis=-1)
        R[i][split] *= np.float32(0.5)
        R2[i][split] = R[i][split]
    return dataclasses.replace(matte, A=A, R=R, A2=A2, R2=R2)


def splits(matte: EnvironmentMatte) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per face, the pixels whose box is split and whether along the diagonal down to the right, ``(H, W)`` each."""
    if matte.meta.get("settings", {}).get("subtexel") == 0:
        return []
    chosen = []
    for i in range(len(matte.faces)):
        l, r, t, b = np.moveaxis(matte.A[i], -1, 0)
        used = (r > l) & (b > t) & np.any(matte.R[i] != 0, axis=-1)
        if matte.A2 is not None:
            used &= ~(matte.A2[i, ..., 1] > matte.A2[i, ..., 0])
        rho, bounds = correlation(matte.A[i], used)
        chosen.append((bounds & (np.abs(rho) >= LEAST_CORRELATION), rho > 0))
    return chosen
