"""Photographs of a known environment matte, rendered with its own box model.

Equation (1) of Zongker et al. 1999 run forwards: while face ``f`` shows
pattern ``j`` (and every other face a uniform ``dark`` colour) a pixel
photographs::

    C = F + (1 - alpha) T_back(cell) + sum_i R_i M(T_i, A_i)

where ``T_back(cell)`` is the backdrop's texture over the pixel's own cell
``[x/W, (x+1)/W) x [y/H, (y+1)/H)`` (the reference photograph) and ``M`` a
box mean. Means come from two-dimensional summed-area tables of the
rendered patterns, independently of the one-dimensional profiles that
extraction uses, which makes these photographs a check of extraction and the
data of its benchmarks.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from extraction.extract import FacePhotos
from extraction.patterns import PatternSequence


def box_photos(
    sequence: PatternSequence,
    F: np.ndarray,
    alpha: np.ndarray,
    R: np.ndarray,
    A: np.ndarray,
    *,
    faces: Sequence[str] = ("back",),
    dark: tuple[float, float, float] = (0.0, 0.0, 0.0),
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
) -> list[FacePhotos]:
    """Every photograph extraction needs, for a matte given as arrays.

    Parameters
    ----------
    sequence : PatternSequence
    F : (H, W, 3) float
    alpha : (H, W) float
    R : (m, H, W, 3) float
        Per face, in the order of ``faces``.
    A : (m, H, W, 4) float
        Per face ``(l, r, t, b)`` in texture fractions; ``l == r`` or
        ``t == b`` (an empty rectangle) contributes nothing.
    faces : sequence of str
        Face names, the backdrop first.
    dark : RGB triple
        What a face shows while another face shows a pattern.
    noise : float
        Standard deviation of Gaussian noise added to every photograph.
    rng : numpy.random.Generator, optional
        Source of the noise.

    Returns
    -------
    list of FacePhotos
        The backdrop with reference and object photographs, then the
        sidedrops with object photographs, ``(H, W, 3) float32`` each.
    """
    h, w = alpha.shape
    rng = rng or np.random.default_rng(0)
    cells = np.stack(
        np.broadcast_arrays(
            np.arange(w)[None, :] / w, np.arange(w)[None, :] / w + 1 / w,
            np.arange(h)[:, None] / h, np.arange(h)[:, None] / h + 1 / h,
        ),
        axis=-1,
    )
    dark_mean = np.broadcast_to(np.float64(dark), (h, w, 3))

    def shot(image: np.ndarray) -> np.ndarray:
        if noise:
            image = image + rng.normal(0.0, noise, image.shape)
        return image.astype(np.float32)

    n = sequence.resolution
    patterns = list(sequence)
    # One table of every pattern, so each rectangle's corners are gathered once.
    table = np.concatenate([_summed_area(sequence.render(p)).reshape(-1, 3) for p in patterns], axis=1)
    direct = _mean(table, _sampler(cells, n))
    through = [_mean(table, _sampler(np.asarray(A[i], np.float64), n)) for i in range(len(faces))]
    photos = [FacePhotos(name=name, objects={}, references={} if f == 0 else None) for f, name in enumerate(faces)]
    for k, pattern in enumerate(patterns):
        for f, face in enumerate(photos):
            # Face f shows the pattern; the others are dark.
            seen = direct[..., k, :] if f == 0 else dark_mean
            image = F + (1.0 - alpha[..., None]) * seen
            for i in range(len(faces)):
                image = image + R[i] * (through[i][..., k, :] if i == f else dark_mean)
            face.objects[pattern.name] = shot(image)
            if f == 0:
                face.references[pattern.name] = shot(seen)
    return photos


def _summed_area(texture: np.ndarray) -> np.ndarray:
    """``(n + 1, n + 1, 3)`` float64 table: entry ``[y, x]`` sums texels above and left."""
    n_rows, n_cols, _ = texture.shape
    table = np.zeros((n_rows + 1, n_cols + 1, 3))
    table[1:, 1:] = texture.cumsum(0, dtype=np.float64).cumsum(1)
    return table


def _sampler(rect: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Summed-area-table entries and weights whose sum is the mean over each rectangle.

    The integral over ``[0, x) x [0, y)`` is bilinear within a texel (texels
    are of constant colour), so each corner of a rectangle is four table
    entries; a mean is sixteen, weighted by sign and ``1 / area``. An empty
    rectangle gets weight 0.

    Parameters
    ----------
    rect : (..., 4) float
        ``(l, r, t, b)`` in texture fractions of an ``n x n`` texture.

    Returns
    -------
    index : (..., 16) int64
        Flat indices into the ``(n + 1) x (n + 1)`` table.
    weight : (..., 16) float64
    """
    l, r, t, b = (rect[..., k] * n for k in range(4))
    area = (r - l) * (b - t)
    scale = np.divide(1.0, area, out=np.zeros_like(area), where=area > 0)
    index, weight = [], []
    for x, y, sign in ((r, b, 1), (l, b, -1), (r, t, -1), (l, t, 1)):
        i = np.minimum(np.floor(y).astype(np.int64), n - 1)
        j = np.minimum(np.floor(x).astype(np.int64), n - 1)
        fy, fx = y - i, x - j
        for di, dj, wt in ((0, 0, (1 - fy) * (1 - fx)), (0, 1, (1 - fy) * fx), (1, 0, fy * (1 - fx)), (1, 1, fy * fx)):
            index.append((i + di) * (n + 1) + j + dj)
            weight.append(sign * wt * scale)
    return np.stack(index, axis=-1), np.stack(weight, axis=-1)


def _mean(table: np.ndarray, sampler: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Box means ``(..., k, 3)`` from flat summed-area tables ``((n + 1)^2, 3 k)``."""
    index, weight = sampler
    total = np.zeros(index.shape[:-1] + (table.shape[1],))
    for c in range(index.shape[-1]):
        total += weight[..., c, None] * table[index[..., c]]
    return total.reshape(index.shape[:-1] + (-1, 3))


def box_rows(
    sequence: PatternSequence,
    pattern: str,
    F: np.ndarray,
    alpha: np.ndarray,
    R: np.ndarray,
    A: np.ndarray,
    *,
    top: int = 0,
    height: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Some rows of the backdrop's object and reference photographs of one pattern, backdrop alone.

    The photographs of :func:`box_photos` for a matte of one face, rendered
    a band of rows at a time so that a camera-sized face needs no more
    memory than a band. Every pattern varies along one axis (a stripe) or
    not at all (a solid), so a rectangle's box mean is the mean of the
    pattern's profile over one interval.

    Parameters
    ----------
    sequence : PatternSequence
    pattern : str
    F : (h, W, 3) float
    alpha : (h, W) float
    R : (h, W, 3) float
    A : (h, W, 4) float
        Rows ``top`` to ``top + h`` of the matte, as for :func:`box_photos`.
    top : int
        The band's first row.
    height : int, optional
        Rows of the whole photograph, ``H``; the band's own if omitted.

    Returns
    -------
    object, reference : (h, W, 3) float64

    Examples
    --------
    >>> seq = PatternSequence(resolution=4, levels=1)
    >>> A = np.broadcast_to(np.float64([0.5, 1.0, 0.0, 1.0]), (1, 4, 4))
    >>> obj, ref = box_rows(seq, "stripe-x-1", np.zeros((1, 4, 3)), np.zeros((1, 4)), np.ones((1, 4, 3)), A, height=4)
    >>> obj[0, 0].round(3).tolist(), ref[0, :, 1].tolist()
    ([1.0, 1.0, 1.0], [0.0, 0.0, 1.0, 1.0])
    """
    h, w = alpha.shape
    rows = height or h
    p = sequence.pattern(pattern)
    n = sequence.resolution
    line = sequence.profile(p).astype(np.float64)
    prefix = np.concatenate([np.zeros((1, 3)), np.cumsum(line, axis=0)])

    def mean(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """The profile's mean over ``[lo, hi)`` (texture fractions), 0 where empty."""

        def integral(x: np.ndarray) -> np.ndarray:
            i = np.minimum(np.floor(x).astype(np.int64), n - 1)
            return prefix[i] + (x - i)[..., None] * line[i]

        a, b = lo * n, hi * n
        width = np.where(b > a, b - a, 1.0)[..., None]
        return np.where((b > a)[..., None], (integral(b) - integral(a)) / width, 0.0)

    # A pixel's own cell varies along the pattern's axis only: one row (or column) of means.
    y = (top + np.arange(h))[:, None] / rows
    x = np.arange(w)[None, :] / w
    own = (x, x + 1 / w) if p.axis != "y" else (y, y + 1 / rows)
    seen = np.broadcast_to(mean(*own), (h, w, 3))
    A = np.asarray(A, np.float64)
    ends = (A[..., 0], A[..., 1]) if p.axis != "y" else (A[..., 2], A[..., 3])
    empty = (A[..., 1] <= A[..., 0]) | (A[..., 3] <= A[..., 2])
    through = np.where(empty[..., None], 0.0, mean(*ends))
    return F + (1.0 - alpha[..., None]) * seen + R * through, seen
