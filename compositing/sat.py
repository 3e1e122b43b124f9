"""Summed-area tables and box means over texture maps (Crow 1984).

Environment compositing needs, per pixel and face, the mean of a texture over
an axis-aligned rectangle (the operator ``M(T, A)`` of Zongker et al. 1999,
section 2). A summed-area table makes each mean four look-ups whatever the
rectangle's size, which is what lets glossy or translucent pixels (large
rectangles) composite as fast as sharp ones (one texel).

The rectangle -> texel rule
---------------------------
A rectangle of the matte is given in texture fractions, columns
``l <= x < r`` and rows ``t <= y < b`` of the unit square. On a texture of
``n`` texels along an axis, texel ``k`` covers ``[k/n, (k+1)/n)`` and has its
centre at ``(k + 1/2)/n``; the rectangle takes the texels whose centres lie in
``[lo, hi)``, and never fewer than one::

    k0 = clip(ceil(lo*n - 1/2), 0, n - 1)
    k1 = clip(ceil(hi*n - 1/2), k0 + 1, n)

that is, rounding to the nearest texel boundary with ties going down, so a
boundary exactly on a texel centre keeps the half-open sense of the rectangle.
:func:`texel_bounds` is the one implementation of this rule; the compositor
uses it when built with ``fractional=False``.

Fractional rectangles
---------------------
Texels are constant cells, so the mean over a rectangle with fractional
edges is exact too: the table's integral ``I(y, x)`` of the texture over
``[0, y) x [0, x)`` is bilinear within each cell, so interpolating ``S``
bilinearly at the four fractional corners gives the exact sum
(:func:`fractional_box_mean`). A camera pixel a third of a texel wide that
straddles a texel edge then sees both texels, in proportion; a rectangle
inside one texel gets that texel's value. This is the compositor's default.
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit

from envmatte.errors import UsageError


def texel_bounds(lo: np.ndarray, hi: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Half-open texel range ``[k0, k1)`` of the fractions ``[lo, hi)``.

    Parameters
    ----------
    lo, hi : array_like of float, same shape
        Rectangle edges along one axis, as fractions of the texture
        (``l, r`` for columns or ``t, b`` for rows).
    n : int
        Texels along that axis.

    Returns
    -------
    k0, k1 : ndarray of int64, shape of ``lo``
        ``0 <= k0 < k1 <= n``: the texels whose centres lie in ``[lo, hi)``,
        at least one (see the module documentation).

    Examples
    --------
    >>> k0, k1 = texel_bounds([0.0, 0.25, 0.5, 0.6], [1.0, 0.25, 0.75, 0.6], 4)
    >>> k0.tolist(), k1.tolist()
    ([0, 1, 2, 2], [4, 2, 3, 3])
    """
    # float64 before scaling: float32 fractions times n would round first.
    k0 = np.clip(np.ceil(np.asarray(lo, np.float64) * n - 0.5), 0, n - 1).astype(np.int64)
    k1 = np.clip(np.ceil(np.asarray(hi, np.float64) * n - 0.5), k0 + 1, n).astype(np.int64)
    return k0, k1


def summed_area_table(
    image: np.ndarray, *, dtype: np.dtype | type = np.float64, out: np.ndarray | None = None
) -> np.ndarray:
    r"""Summed-area table of an image, with a zero first row and column.

    .. math::

        S[y, x] = \sum_{y' < y} \sum_{x' < x} T[y', x'],
        \qquad
        \sum_{y = r_0}^{r_1 - 1} \sum_{x = c_0}^{c_1 - 1} T[y, x]
        = S[r_1, c_1] - S[r_0, c_1] - S[r_1, c_0] + S[r_0, c_0]

    Parameters
    ----------
    image : ndarray, shape (Ht, Wt, C) or (Ht, Wt)
        Texture of any real numeric dtype (``uint8`` values are summed as
        they are, not rescaled).
    dtype : numpy dtype, keyword-only
        Dtype of the table. Keep the default ``float64``: in ``float32`` the
        table's large totals swamp small boxes (a 512 x 512 texture already
        loses about three digits).
    out : ndarray, keyword-only, optional
        A C-contiguous array of the table's shape and ``dtype`` to write it
        into (a compositor reuses one per face: fresh memory every frame
        costs page faults and cache misses).

    Notes
    -----
    A ``float64`` table comes from OpenCV's ``cv2.integral``, serial code
    that keeps its speed when other processes share the cores (numba's
    parallel version took 0.9 ms for a 512 x 512 texture on a quiet machine
    and 24 ms beside two busy processes, ``cv2.integral`` 1.0 and 1.1 ms);
    textures it cannot sum are first converted exactly (float16 to float32,
    other integers to float64). Other table dtypes are summed by a serial
    numba loop in the same order.

    Returns
    -------
    ndarray, shape (Ht + 1, Wt + 1, C) or (Ht + 1, Wt + 1)
        ``S`` above; ``S[0, :]`` and ``S[:, 0]`` are zero.

    Raises
    ------
    UsageError
        If ``image`` is not 2- or 3-dimensional or not real numeric, or
        ``out`` does not fit the table.

    References
    ----------
    F. C. Crow, "Summed-area tables for texture mapping", Computer Graphics
    (Proc. SIGGRAPH 84) 18(3), 207-212, 1984.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> T = rng.random((5, 7, 3))
    >>> S = summed_area_table(T)
    >>> S.shape
    (6, 8, 3)
    >>> bool(np.allclose(S[4, 6] - S[1, 6] - S[4, 2] + S[1, 2],
    ...                  T[1:4, 2:6].sum(axis=(0, 1))))
    True
    """
    image = np.asarray(image)
    shape = _table_shape(image)
    if out is None:
        # numpy's memory, not OpenCV's: numpy asks for huge pages, which
        # scattered look-ups into the table need.
        out = np.empty(shape, dtype)
    elif out.shape != shape or out.dtype != np.dtype(dtype) or not out.flags.c_contiguous:
        raise UsageError(f"a summed-area table of this image needs out of shape {shape} and dtype {np.dtype(dtype)}")
    texels, table = summable(image), out if image.ndim == 3 else out[..., None]
    if out.dtype == np.float64:
        if texels.dtype not in _INTEGRAL_DEPTHS:
            texels = texels.astype(np.float64)  # exact for the integers an image holds
        cv2.integral(texels if image.ndim == 3 else texels[..., 0], sum=out, sdepth=cv2.CV_64F)
        return out
    _fill_sat(texels, table, 1.0, 0.0)
    return out


def _table_shape(image: np.ndarray) -> tuple[int, ...]:
    """The summed-area table's shape for an image, checking the image."""
    if image.ndim not in (2, 3) or image.dtype.kind not in "uif":
        raise UsageError(
            f"a summed-area table needs a real numeric (H, W) or (H, W, C) image, "
            f"got shape {image.shape} and dtype {image.dtype}"
        )
    return (image.shape[0] + 1, image.shape[1] + 1, *image.shape[2:])


def summable(image: np.ndarray) -> np.ndarray:
    """An image as a C-contiguous ``(H, W, C)`` array of a dtype that numba sums.

    Parameters
    ----------
    image : ndarray, shape (H, W, C) or (H, W)
        Of any real numeric dtype.

    Returns
    -------
    ndarray, shape (H, W, C) (C = 1 for a 2-D image)
        The image itself where it already is one, else a copy; float16
        (which neither numba nor OpenCV sums) as float32, exactly.

    Examples
    --------
    >>> summable(np.ones((2, 3), np.float16)).shape, summable(np.ones((2, 3), np.float16)).dtype
    ((2, 3, 1), dtype('float32'))
    """
    dtype = np.float32 if image.dtype == np.float16 else image.dtype
    return np.ascontiguousarray(image if image.ndim == 3 else image[..., None], dtype)


#: Sample types ``cv2.integral`` sums into a float64 table.
_INTEGRAL_DEPTHS = tuple(np.dtype(t) for t in (np.uint8, np.uint16, np.int16, np.float32, np.float64))


@njit(cache=True, nogil=True)
def _fill_sat(image, out, scale, half):
    # The whole table.
    _fill_rows(image, out, scale, half, 0, image.shape[0] + 1)


@njit(cache=True, nogil=True)
def _fill_rows(image, out, scale, half, start, stop):
    # Table rows start .. stop - 1, of the texels image * scale + half cast
    # to the table's dtype (for integer tables with half = 0.5, rounded): the
    # cast is a store into the table. Row 0 is zero, and any other first row
    # is summed from the texels above it, not from the rows before it, so that
    # strips of rows fill at once on several threads; integer tables get the
    # very sums of one call. Then row by row, prefix sums along the row plus
    # the row above, as cv2.integral sums: first the texels in one flat loop
    # that the compiler vectorizes, then the running sums, for three channels
    # three at once (their additions overlap): 0.7 of the time channel after
    # channel. Unsigned row indices, and the row above always the table's:
    # with signed ones (numba checks them for negative values), or the row
    # above chosen in the loop, the rows took 1.7 times as long.
    h, w, c = image.shape
    texels, table = image.reshape(h, w * c), out.reshape(h + 1, (w + 1) * c)
    if start == 0:
        table[0, :] = 0
    elif start < stop:
        _row_above(texels, table[start], scale, half, start, c)
    for k in range(max(stop - start - 1, 0)):
        i = np.uint64(start) + np.uint64(k)
        row, above, source = table[i + np.uint64(1)], table[i], texels[i]
        row[:c] = 0
        for m in range(w * c):
            row[c + m] = source[m] * scale + half
        if c == 3:
            r0 = r1 = r2 = row[0]  # a zero of the table's dtype
            for j in range(1, w + 1):
                r0 += row[3 * j]
                r1 += row[3 * j + 1]
                r2 += row[3 * j + 2]
                row[3 * j] = above[3 * j] + r0
                row[3 * j + 1] = above[3 * j + 1] + r1
                row[3 * j + 2] = above[3 * j + 2] + r2
        else:
            for ch in range(c):
                run = row[ch]
                for m in range(c + ch, c * (w + 1), c):
                    run += row[m]
                    row[m] = above[m] + run


@njit(cache=True, nogil=True)
def _row_above(texels, row, scale, half, start, c):
    # Table row ``start`` from the texels of rows 0 .. start - 1: each
    # column's sum, then their running sums. Only for fixed-point tables,
    # whose texels (at most ``levels``) are below 2**31 once there are two:
    # cast to int32 they are what a uint32 store makes of them, and int32
    # casts vectorize (five times as fast); the sums wrap as the table's do.
    # A table of one texel has one such row, the texel, cast by a store.
    n = texels.shape[1]
    row[:c] = 0
    if texels.shape[0] * n == c:
        row[c:] = texels[0] * scale + half
        return
    columns = np.zeros(n, np.int32)
    for i in range(start):
        source = texels[i]
        for m in range(n):
            columns[m] += np.int32(source[m] * scale + half)
    row[c:] = columns
    for m in range(2 * c, n + c):
        row[m] += row[m - c]


def fixed_point_table(image: np.ndarray, *, out: np.ndarray | None = None) -> tuple[np.ndarray, float] | None:
    r"""Summed-area table of a non-negative texture in ``uint32`` fixed point.

    Each texel is rounded to the nearest multiple of ``step``,
    ``q = round(T / step)``, and the table sums the integers ``q`` exactly;
    ``step`` is the finest for which the whole table stays below ``2**32``
    (the largest texel becomes ``levels = (2**32 - 1) // (Ht Wt)``), or 1
    for an integer texture that fits (:func:`fixed_point_step`).
    A box sum of the texture is then ``step`` times the integer
    ``(S[r1, c1] - S[r0, c1]) - (S[r1, c0] - S[r0, c0])``, in which neither
    bracket can be negative, and a box mean is within ``step / 2`` of the
    true mean (and exactly the true mean for integer texels with ``step`` 1:
    8-bit images up to 4096 x 4096 texels, 16-bit up to 256 x 256). A
    512 x 512 texture of values up to 1 gets ``step = 1 / 16383``.

    Parameters
    ----------
    image : ndarray, shape (Ht, Wt, C) or (Ht, Wt)
        Texture of any real numeric dtype.
    out : ndarray, keyword-only, optional
        A C-contiguous ``uint32`` array of the table's shape to write it into.

    Returns
    -------
    (table, step) or None
        ``table``, ``uint32`` of shape (Ht + 1, Wt + 1, C) or (Ht + 1, Wt + 1),
        zero in its first row and column, and ``step``; None where fixed point
        cannot hold the texture: a negative or non-finite texel, or ``2**32``
        texels or more. Half the table's bytes of a float64 one, and exact
        integers: a box of one texel keeps its precision on a large texture,
        where a float32 table's large totals swamp it (a 512 x 512 texture of
        values up to 1 loses about three digits).

    Raises
    ------
    UsageError
        As for :func:`summed_area_table`.

    Examples
    --------
    >>> S, step = fixed_point_table(np.arange(12, dtype=np.uint8).reshape(3, 4))
    >>> step, int(S[-1, -1])
    (1.0, 66)
    >>> T = np.random.default_rng(0).random((512, 512, 3))
    >>> S, step = fixed_point_table(T)
    >>> q = (S[9, 5] - S[8, 5]) - (S[9, 4] - S[8, 4])  # the box of texel (8, 4)
    >>> bool(np.all(abs(q * step - T[8, 4]) <= step / 2)), round(T.max() / step)
    (True, 16383)
    """
    image = np.asarray(image)
    out = _fixed_point_out(image, out)
    step = fixed_point_step(image)
    if step is None:
        return None
    fixed_point_rows(image, step, 0, image.shape[0] + 1, out=out)
    return out, step


def _fixed_point_out(image: np.ndarray, out: np.ndarray | None) -> np.ndarray:
    """``out``, checked to fit the image's fixed-point table, or a new array for it."""
    shape = _table_shape(image)
    if out is None:
        return np.empty(shape, np.uint32)
    if out.shape != shape or out.dtype != np.uint32 or not out.flags.c_contiguous:
        raise UsageError(f"a fixed-point table of this image needs out of shape {shape} and dtype uint32")
    return out


def fixed_point_step(image: np.ndarray) -> float | None:
    """The step of a texture's fixed-point table (:func:`fixed_point_table`), or None where it has none.

    Parameters
    ----------
    image : ndarray, shape (Ht, Wt, C) or (Ht, Wt)
        Texture of any real numeric dtype.

    Returns
    -------
    float or None
        1 for an integer texture whose largest texel is at most ``levels =
        (2**32 - 1) // (Ht Wt)``, else the largest texel over ``levels``
        (1 for a texture of zeros); None for an empty texture, a negative or
        non-finite texel, or ``2**32`` texels or more.

    Examples
    --------
    >>> fixed_point_step(np.full((512, 512), 0.5)) * 16383, fixed_point_step(np.full((2, 2), -1.0))
    (0.5, None)
    """
    image = np.asarray(image)
    if image.size == 0:
        return None
    levels = (2**32 - 1) // (image.shape[0] * image.shape[1])  # the largest q a texel may have
    if image.dtype.kind == "u" and np.iinfo(image.dtype).max <= levels:
        return 1.0  # 8-bit textures up to 4096 x 4096: nothing to read
    top = _finite_non_negative_top(image)
    if top is None:  # some texel may be negative, infinite or NaN: both ends, by value
        top, least = float(image.max()), float(image.min())  # NaN fails both tests below
        if not (least >= 0 and np.isfinite(top)):
            return None
    if levels < 1:
        return None
    # Integers that fit stay integers; otherwise the largest texel becomes ``levels``.
    return 1.0 if top == 0 or (image.dtype.kind in "ui" and top <= levels) else top / levels


def _finite_non_negative_top(image: np.ndarray) -> float | None:
    """The largest texel of a float32 or float64 texture in one pass, if every texel is finite and has
    its sign bit clear; else (and for other dtypes) None.

    As unsigned integers of their width, such floats order as their values,
    and every negative, infinite or NaN one is above them all: one reduction
    where the largest and least by value take two (half the time).
    """
    bits = {np.dtype(np.float32): np.uint32, np.dtype(np.float64): np.uint64}.get(image.dtype)
    if bits is None:
        return None
    top = image.view(bits).max()
    if top >= np.array(np.inf, image.dtype).view(bits):
        return None
    return float(np.array(top, bits).view(image.dtype))


def fixed_point_rows(image: np.ndarray, step: float, start: int, stop: int, *, out: np.ndarray) -> None:
    """Fill rows ``start .. stop - 1`` of a texture's fixed-point table (:func:`fixed_point_table`).

    Strips of rows that together cover the table's ``0 .. Ht`` give the
    table of :func:`fixed_point_table`, bit for bit, in any order and on
    any threads at once: a strip sums the texels above it itself (reading
    them again, a fifth of the cost of summing them into the table).

    Parameters
    ----------
    image : ndarray, shape (Ht, Wt, C) or (Ht, Wt)
        Texture of any real numeric dtype.
    step : float
        Its :func:`fixed_point_step`.
    start, stop : int
        ``0 <= start <= stop <= Ht + 1``: the table's rows to fill.
    out : ndarray, keyword-only
        The C-contiguous ``uint32`` table, shape (Ht + 1, Wt + 1, C) or (Ht + 1, Wt + 1).

    Raises
    ------
    UsageError
        If ``out`` does not fit the image or the rows are not in the table.

    Examples
    --------
    >>> T = np.random.default_rng(1).random((6, 5, 3))
    >>> S, step = fixed_point_table(T)
    >>> strips = np.empty_like(S)
    >>> for start, stop in ((3, 7), (0, 3)):
    ...     fixed_point_rows(T, step, start, stop, out=strips)
    >>> bool(np.array_equal(strips, S))
    True
    """
    image = np.asarray(image)
    out = _fixed_point_out(image, out)
    if not 0 <= start <= stop <= image.shape[0] + 1:
        raise UsageError(f"rows {start} to {stop} are not in the table's {image.shape[0] + 1}")
    # Rounded to q <= levels, so that no sum passes 2**32 - 1.
    _fill_rows(summable(image), out if image.ndim == 3 else out[..., None], 1.0 / step, 0.5, start, stop)


def box_mean(
    sat: np.ndarray, r0: np.ndarray, r1: np.ndarray, c0: np.ndarray, c1: np.ndarray
) -> np.ndarray:
    """Means of the image over boxes, from its summed-area table.

    Parameters
    ----------
    sat : ndarray, shape (Ht + 1, Wt + 1, C) or (Ht + 1, Wt + 1)
        Table from :func:`summed_area_table`.
    r0, r1, c0, c1 : array_like of int, broadcastable to one shape ``S``
        Half-open boxes: rows ``r0 <= y < r1``, columns ``c0 <= x < c1``,
        with ``0 <= r0 < r1 <= Ht`` and ``0 <= c0 < c1 <= Wt``.

    Returns
    -------
    ndarray of float64, shape ``S + (C,)`` (``S`` for a 2-D table)
        Mean of the image over each box.

    Raises
    ------
    UsageError
        If a box is empty or reaches outside the image.

    Examples
    --------
    >>> T = np.arange(12.0).reshape(3, 4)
    >>> box_mean(summed_area_table(T), [0, 1], [3, 2], [0, 2], [4, 4]).tolist()
    [5.5, 6.5]
    """
    r0, r1, c0, c1 = np.broadcast_arrays(*(np.asarray(k, np.intp) for k in (r0, r1, c0, c1)))
    h, w = sat.shape[0] - 1, sat.shape[1] - 1
    if np.any((r0 < 0) | (r1 <= r0) | (r1 > h) | (c0 < 0) | (c1 <= c0) | (c1 > w)):
        raise UsageError(f"box_mean needs non-empty boxes inside the {h} x {w} image")
    return _corner_mean(sat, lambda y, x: sat[y, x], r0, r1, c0, c1)


def fractional_box_mean(
    sat: np.ndarray, left: np.ndarray, right: np.ndarray, top: np.ndarray, bottom: np.ndarray
) -> np.ndarray:
    """Exact means of an image of constant texels over rectangles with fractional edges.

    Parameters
    ----------
    sat : ndarray
        As for :func:`box_mean` (float64).
    left, right, top, bottom : array_like of float, broadcastable to one shape ``S``
        Rectangles ``left <= x < right``, ``top <= y < bottom`` as fractions
        of the image, as a matte's ``A`` gives them; clipped to the image.
        An edge pair that is empty after clipping (``right <= left``) means
        the texel at that edge, as a rectangle inside one texel does.

    Returns
    -------
    ndarray of float64, shape ``S + (C,)`` (``S`` for a 2-D table)
        The integral of the image over each rectangle over its area: the
        bilinear interpolation of ``sat`` at the four corners (see the module
        documentation).

    Examples
    --------
    >>> T = np.array([[0.0, 3.0]])  # two texels; a rectangle over the middle half
    >>> float(fractional_box_mean(summed_area_table(T), 0.25, 0.75, 0.0, 1.0))
    1.5
    >>> round(float(fractional_box_mean(summed_area_table(T), 0.6, 0.7, 0.2, 0.3)), 12)  # inside texel 1
    3.0
    """
    h, w = sat.shape[0] - 1, sat.shape[1] - 1
    y0, y1 = _cell_extent(top, bottom, h)
    x0, x1 = _cell_extent(left, right, w)
    y0, y1, x0, x1 = np.broadcast_arrays(y0, y1, x0, x1)
    return _corner_mean(sat, lambda y, x: _integral(sat, y, x), y0, y1, x0, x1)


def _corner_mean(sat: np.ndarray, at, y0, y1, x0, x1) -> np.ndarray:
    """The integral over ``[y0, y1) x [x0, x1)`` from ``at`` (the table at a corner) over the box's area."""
    total = at(y1, x1) - at(y0, x1) - at(y1, x0) + at(y0, x0)
    area = ((y1 - y0) * (x1 - x0)).astype(np.float64)
    return total / (area[..., None] if sat.ndim == 3 else area)


def _cell_extent(lo, hi, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Edges ``lo, hi`` in texels, clipped to ``[0, n]``; an empty pair becomes the texel at ``lo``."""
    x0 = np.clip(np.asarray(lo, np.float64) * n, 0, n)
    x1 = np.clip(np.asarray(hi, np.float64) * n, 0, n)
    k = np.minimum(np.floor(x0), n - 1)
    empty = x1 <= x0
    return np.where(empty, k, x0), np.where(empty, k + 1, x1)


def _integral(sat: np.ndarray, y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``sat`` interpolated bilinearly at texel coordinates ``(y, x)`` inside the image."""
    i = np.minimum(np.floor(y), sat.shape[0] - 2).astype(np.intp)
    j = np.minimum(np.floor(x), sat.shape[1] - 2).astype(np.intp)
    fy, fx = y - i, x - j
    if sat.ndim == 3:
        fy, fx = fy[..., None], fx[..., None]
    top = sat[i, j] + fx * (sat[i, j + 1] - sat[i, j])
    bottom = sat[i + 1, j] + fx * (sat[i + 1, j + 1] - sat[i + 1, j])
    return top + fy * (bottom - top)
