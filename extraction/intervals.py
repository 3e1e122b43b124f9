"""The area extents: one-dimensional interval search (Zongker et al. 1999, section 3.3).

Stripes that vary along one axis make the rectangle search separable: the
vertical stripes (``stripe-x-*``) find a pixel's columns ``[l, r)`` and the
horizontal ones its rows ``[t, b)``. Along one axis of ``n`` photograph
pixels, for a pixel with reflectance ``R`` and, per stripe photograph ``j``,
the colour ``d^j`` left once the foreground and the directly seen backdrop
are taken away, the search minimises over intervals ``[lo, hi)``::

    E(lo, hi) = sum_j || d^j - R * M(T^j, [lo, hi)) ||^2

where ``M`` is the mean of the texture profile ``T^j`` (the reference
photograph of stripe ``j`` averaged over the other axis) over the interval.

Cost
----
Expanding the square, with prefix sums ``P^j_c`` of the profiles::

    E = sum ||d||^2 - 2 (G[hi] - G[lo]) / (hi - lo) + sum_c R_c^2 Q_c(lo, hi)
    G[x] = sum_{j,c} R_c d^j_c P^j_c[x]
    Q_c(lo, hi) = sum_j mean^j_c(lo, hi)^2

``Q`` is the same for every pixel (one ``(n + 1, n + 1, 3)`` table), so a
candidate interval costs O(1) once ``G`` is known at its two ends.

Search
------
First an exhaustive search over every interval whose ends lie on a coarse
grid, then levels that halve the grid step and try each end within two steps
of its best value so far (the previous step either side), down to one pixel.
A small beam (the two best distinct intervals) is carried from level to
level, since with noise the coarse best is not always in the basin of the
global one. Only the best at the first level below the coarse grid (where
the coarse best may be a whole coarse cell off) tries two steps either side;
every other end tries one step either side (9 candidates, not 25): below
that level an end is within a step of where the level before put it. On
the virtual rig's scenes at 32 texels this moved no score by more than
0.02 dB (two steps either side for the best at every level gave the same
scores; one step at the first level as well lost 0.1 dB on the magnifier),
and took up to a quarter off the search's CPU on a 4096-cell face.

The coarse cells are power-of-two blocks of texels, the blocks on which the
Gray-code stripes of the coarsest bits are constant: every coarse interval is
then one the coarse stripes can tell apart from its neighbours, and each
level's step matches the next finer bit. On noiseless box data this search
finds the planted interval exactly for every width from one texel to the
whole axis (``tests/extraction/test_intervals.py`` checks many thousand);
an evenly divided grid that ignores the stripes does not.

Sub-texel ends
--------------
The search above ends at one cell, but a pixel whose footprint is smaller
than a texel (a magnifying object) still says where its footprint lies
when it straddles a stripe edge: it sees a fraction of each colour, and a
pixel that sees 3/4 of texel 39 and 1/4 of texel 40 is explained by
``[39.25, 40.25)``, not by any whole-cell interval. :func:`refine_fraction`
therefore goes on below one cell, halving the step as above, with the
profiles' prefix sums interpolated linearly between cell ends (exact: a
profile is constant within a cell). Inside one cell the photographs cannot
tell where a footprint lies or how wide it is (every sub-interval sees the
same colours), so a finer interval is taken only where it lowers ``E`` by
more than ``margin``, a few times the camera's noise: a footprint that
crosses no edge keeps its whole cell instead of a width the noise picked.
"""

from __future__ import annotations

import hashlib
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

#: Each end tries this many steps either side of its best value so far.
WINDOW = 2
#: :func:`face_table` keeps this many tables per process: a face's two axes
#: (every face of a session shares the backdrop's profiles).
KEPT_TABLES = 2


def profiles(references: Sequence[np.ndarray], axis: str, *, keep: np.ndarray | None = None) -> np.ndarray:
    """Texture profiles ``T^j`` of one axis: reference photographs averaged across it.

    Parameters
    ----------
    references : sequence of (H, W, 3) float32
        Reference photographs of the stripe patterns of ``axis``.
    axis : {"x", "y"}
        ``"x"`` (vertical stripes) averages over rows, ``"y"`` over columns.
    keep : (H, W) bool, optional
        Pixels that show the stripes; others (the frame code) are left out
        of the averages. Every line across the axis must keep some.

    Returns
    -------
    (J, n, 3) float64
        ``n = W`` for ``"x"``, ``H`` for ``"y"``.
    """
    across = 0 if axis == "x" else 1
    if keep is None:
        return np.stack([np.mean(ref, axis=across, dtype=np.float64) for ref in references])
    weight = keep[..., None].astype(np.float64)
    count = weight.sum(axis=across)
    return np.stack([np.sum(ref * weight, axis=across) / count for ref in references])


def prefix_sums(profile: np.ndarray) -> np.ndarray:
    """Prefix sums of texture profiles, one row per interval end.

    Parameters
    ----------
    profile : (J, n, 3) float
        From :func:`profiles`.

    Returns
    -------
    (n + 1, J * 3) float64
        Row ``x`` holds the sums over pixels ``< x``; column ``3 j + c`` is
        photograph ``j``, channel ``c``. Row 0 is zero.
    """
    J, n, _ = profile.shape
    table = np.zeros((n + 1, J * 3))
    table[1:] = np.cumsum(profile, axis=1, dtype=np.float64).transpose(1, 0, 2).reshape(n, J * 3)
    return table


@dataclass(frozen=True)
class AxisGrid:
    """Where the multiresolution search looks along one axis.

    Attributes
    ----------
    coarse : (k,) int64
        Interval ends of the exhaustive coarse search, from 0 to ``n``.
    offsets : (levels, 2 * WINDOW + 1) int64
        Per refinement level, the shifts tried at each end of an interval.
    """

    coarse: np.ndarray
    offsets: np.ndarray


def axis_grid(n: int, *, texels: int, coarse_cells: int, depth: int | None) -> AxisGrid:
    """The coarse grid and refinement steps for an axis of ``n`` pixels.

    Parameters
    ----------
    n : int
        Photograph pixels along the axis.
    texels : int
        Pattern texels along the axis (the sequence's resolution); pixel
        ``k`` shows texels ``[k texels / n, (k + 1) texels / n)``.
    coarse_cells : int
        At most this many coarse cells; a cell is the smallest power-of-two
        block of texels that keeps within it.
    depth : int or None
        Refinement levels after the coarse search; ``None`` goes on until
        the step is one pixel.

    Returns
    -------
    AxisGrid

    Examples
    --------
    >>> grid = axis_grid(512, texels=512, coarse_cells=16, depth=None)
    >>> grid.coarse[:3].tolist(), len(grid.coarse), grid.offsets[:, -1].tolist()
    ([0, 32, 64], 17, [32, 16, 8, 4, 2])
    """
    block = 2 ** max(0, math.ceil(math.log2(texels / coarse_cells)))
    step = max(block * n / texels, 1.0)
    coarse = np.unique(np.minimum(np.round(np.arange(math.ceil(n / step) + 1) * step), n)).astype(np.int64)
    shifts = np.arange(-WINDOW, WINDOW + 1)
    levels = []
    while step > 1 and (depth is None or len(levels) < depth):
        step = max(step / 2, 1.0)
        levels.append(np.round(shifts * step))
    offsets = np.array(levels, dtype=np.int64).reshape(len(levels), len(shifts))
    return AxisGrid(coarse=coarse, offsets=offsets)


@njit(cache=True, nogil=True)
def mean_table(prefix: np.ndarray) -> np.ndarray:
    """``Q_c(lo, hi) = sum_j mean^j_c(lo, hi)^2`` for every interval.

    Parameters
    ----------
    prefix : (n + 1, J * 3) float64
        From :func:`prefix_sums`.

    Returns
    -------
    (n + 1, n + 1, 3) float64
        Entry ``[lo, hi]`` for ``lo < hi``; 0 elsewhere.
    """
    n1, k = prefix.shape
    table = np.zeros((n1, n1, 3))
    for lo in range(n1):
        for hi in range(lo + 1, n1):
            inv = 1.0 / (hi - lo)
            for i in range(k):
                m = (prefix[hi, i] - prefix[lo, i]) * inv
                table[lo, hi, i % 3] += m * m
    return table


class KeptArrays:
    """The last :data:`KEPT_TABLES` arrays a process built, keyed by the contents they were built from.

    For what every tile of a face asks for alike (:func:`face_table`,
    :func:`extraction.tiles.unclipped_prefix`): tiles that arrive in a
    process or cluster worker with their own copies of a face's setup find
    what the worker's first tile of that face built. Threads wait for one
    build. The arrays returned are read-only.
    """

    def __init__(self) -> None:
        self._made: dict[tuple, np.ndarray] = {}
        self._lock = threading.Lock()

    def get(self, sources: Sequence[np.ndarray], build) -> np.ndarray:
        """``build()``, or what it gave for ``sources`` of the same contents before."""
        digest = hashlib.blake2b(digest_size=16)
        for a in sources:
            digest.update(np.ascontiguousarray(a).tobytes())
        key = (tuple(np.shape(a) for a in sources), digest.digest())
        with self._lock:
            made = self._made.get(key)
            if made is None:
                made = build()
                made.flags.writeable = False
                while len(self._made) >= KEPT_TABLES:
                    del self._made[next(iter(self._made))]  # the oldest
                self._made[key] = made
            return made


_tables = KeptArrays()


def face_table(prefix: np.ndarray) -> np.ndarray:
    """:func:`mean_table` of ``prefix``, built once per process and shared by every tile that asks.

    The table depends only on the face's profiles, and at 4096 cells it is
    about 400 MB and most of a second to build: every tile building its own
    dominated the cost of a camera-sized face. Keyed by the contents of
    ``prefix`` (:class:`KeptArrays`), so only the small prefix sums travel
    with a tile. The table returned is read-only.

    Examples
    --------
    >>> pre = prefix_sums(np.arange(12.0).reshape(1, 4, 3))
    >>> face_table(pre) is face_table(pre.copy()), bool(np.array_equal(face_table(pre), mean_table(pre)))
    (True, True)
    """
    prefix = np.ascontiguousarray(prefix, dtype=np.float64)
    return _tables.get([prefix], lambda: mean_table(prefix))


@njit(cache=True, nogil=True, fastmath=True)
def _end_sum(w: np.ndarray, prefix: np.ndarray, x: int) -> float:
    """``G[x]``: the pixel's weights against the prefix sums at ``x``.

    ``fastmath`` lets the sum be reordered into vector lanes; the error it
    adds is far below the gaps between candidate energies.
    """
    g = 0.0
    for i in range(w.shape[0]):
        g += w[i] * prefix[x, i]
    return g


@njit(cache=True, nogil=True, fastmath=True)
def _end_sums(w: np.ndarray, prefix: np.ndarray, x: int, y: int) -> tuple[float, float]:
    """``G[x]`` and ``G[y]`` in one loop: two independent sums, each running while the other waits on an addition."""
    g = h = 0.0
    for i in range(w.shape[0]):
        g += w[i] * prefix[x, i]
        h += w[i] * prefix[y, i]
    return g, h


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract", "arcp", "nsz"})
def _search(d, R, prefix, table, coarse, offsets, lo_out, hi_out, e_out):
    """The multiresolution search of every pixel; see :func:`search`.

    Its sums may be reordered and its divisions taken as products by the
    reciprocal (up to a sixth less CPU; errors off in their last bits); not
    ``fastmath=True``, which would let the compiler take the beam's
    infinite energies for finite ones.

    The beam is two scalar slots, ``(e0, lo0, hi0)`` the best; a candidate
    enters where it beats the second and is neither, and ties keep the
    one found first. Each end's ``G`` is computed once per pixel: the
    beam's centres and the levels come back to the same ends (a quarter of
    those tried are new).
    """
    npix, k = d.shape
    n = prefix.shape[0] - 1
    nc = coarse.shape[0]
    levels, nshift = offsets.shape
    # The coarse candidates' widths and table entries, contiguous: the same for every pixel.
    width = np.ones((nc, nc))
    cq = np.zeros((3, nc, nc))
    for a in range(nc):
        for b in range(a + 1, nc):
            width[a, b] = coarse[b] - coarse[a]
            for c in range(3):
                cq[c, a, b] = table[coarse[a], coarse[b], c]
    e_coarse = np.empty(nc)
    w = np.empty(k)
    g_coarse = np.empty(nc)
    g_end = np.empty(n + 1)
    g_pixel = np.full(n + 1, -1, np.int64)  # the pixel whose G is in g_end
    xlo = np.empty(nshift, np.int64)
    xhi = np.empty(nshift, np.int64)
    glo = np.empty(nshift)
    ghi = np.empty(nshift)
    for p in range(npix):
        dd = 0.0
        for i in range(k):
            w[i] = R[p, i % 3] * d[p, i]
            dd += d[p, i] * d[p, i]
        r0, r1, r2 = R[p, 0] ** 2, R[p, 1] ** 2, R[p, 2] ** 2
        for a in range(0, nc - 1, 2):
            g_coarse[a], g_coarse[a + 1] = _end_sums(w, prefix, coarse[a], coarse[a + 1])
        if nc % 2:
            g_coarse[nc - 1] = _end_sum(w, prefix, coarse[nc - 1])
        for a in range(nc):
            g_end[coarse[a]], g_pixel[coarse[a]] = g_coarse[a], p
        e0, e1, lo0, hi0, lo1, hi1 = np.inf, np.inf, -1, -1, -1, -1
        for a in range(nc):
            for b in range(a + 1, nc):
                e_coarse[b] = (
                    dd - 2.0 * (g_coarse[b] - g_coarse[a]) / width[a, b]
                    + r0 * cq[0, a, b] + r1 * cq[1, a, b] + r2 * cq[2, a, b]
                )
            for b in range(a + 1, nc):  # the coarse candidates are distinct
                e = e_coarse[b]
                if e < e1:
                    if e < e0:
                        e1, lo1, hi1 = e0, lo0, hi0
                        e0, lo0, hi0 = e, coarse[a], coarse[b]
                    else:
                        e1, lo1, hi1 = e, coarse[a], coarse[b]
        for level in range(levels):
            centres = (lo0, hi0, lo1, hi1)
            e0, e1, lo0, hi0, lo1, hi1 = np.inf, np.inf, -1, -1, -1, -1
            for c in range(2):
                clo, chi = centres[2 * c], centres[2 * c + 1]
                if clo < 0:
                    break
                # One step either side but for the best below the coarse grid (module notes): 9 candidates, not 25.
                first, last = (0, nshift) if c == 0 and level == 0 else (WINDOW // 2, nshift - WINDOW // 2)
                for s in range(first, last):
                    xlo[s] = x = min(max(clo + offsets[level, s], 0), n)
                    xhi[s] = y = min(max(chi + offsets[level, s], 0), n)
                    if g_pixel[x] != p and g_pixel[y] != p and x != y:
                        g_end[x], g_end[y] = _end_sums(w, prefix, x, y)
                        g_pixel[x] = g_pixel[y] = p
                    else:
                        if g_pixel[x] != p:
                            g_end[x], g_pixel[x] = _end_sum(w, prefix, x), p
                        if g_pixel[y] != p:
                            g_end[y], g_pixel[y] = _end_sum(w, prefix, y), p
                    glo[s] = g_end[x]
                    ghi[s] = g_end[y]
                for a in range(first, last):
                    lo = xlo[a]
                    for b in range(first, last):
                        hi = xhi[b]
                        if lo >= hi:
                            continue
                        q = table[lo, hi]
                        e = dd - 2.0 * (ghi[b] - glo[a]) / (hi - lo) + r0 * q[0] + r1 * q[1] + r2 * q[2]
                        if e < e1 and not (lo == lo0 and hi == hi0) and not (lo == lo1 and hi == hi1):
                            if e < e0:
                                e1, lo1, hi1 = e0, lo0, hi0
                                e0, lo0, hi0 = e, lo, hi
                            else:
                                e1, lo1, hi1 = e, lo, hi
        lo, hi = lo0, hi0
        # The expanded form cancels large terms; report the error summed directly.
        inv = 1.0 / (hi - lo)
        e = 0.0
        for i in range(k):
            r = d[p, i] - R[p, i % 3] * (prefix[hi, i] - prefix[lo, i]) * inv
            e += r * r
        lo_out[p], hi_out[p], e_out[p] = lo, hi, e


def search(
    d: np.ndarray, R: np.ndarray, prefix: np.ndarray, table: np.ndarray, grid: AxisGrid
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Best interval ``[lo, hi)`` of one axis for each pixel.

    Parameters
    ----------
    d : (P, J, 3) float
        Per pixel and stripe photograph, ``d^j`` (see the module notes).
    R : (P, 3) float
        Reflectance coefficient per pixel.
    prefix : (n + 1, J * 3) float64
        From :func:`prefix_sums`.
    table : (n + 1, n + 1, 3) float64
        From :func:`mean_table` of ``prefix``.
    grid : AxisGrid
        From :func:`axis_grid`.

    Returns
    -------
    lo, hi : (P,) int64
        The interval, ``0 <= lo < hi <= n``, in photograph pixels.
    error : (P,) float64
        ``E(lo, hi)``, summed over the photographs.
    """
    npix, J, _ = d.shape
    lo = np.empty(npix, np.int64)
    hi = np.empty(npix, np.int64)
    error = np.empty(npix)
    flat = np.ascontiguousarray(d, dtype=np.float64).reshape(npix, J * 3)
    R = np.ascontiguousarray(R, dtype=np.float64)
    _search(flat, R, prefix, table, grid.coarse, grid.offsets, lo, hi, error)
    return lo, hi, error


def interval_means(prefix: np.ndarray, lo: np.ndarray, hi: np.ndarray, *, out: np.ndarray | None = None) -> np.ndarray:
    """Mean of every profile over given intervals, fractional ends interpolated linearly.

    Parameters
    ----------
    prefix : (n + 1, J * 3) float64
    lo, hi : (P,) int or float
        In cells; an empty interval has mean 0.
    out : (P, J * 3) float64, optional
        Written instead of a new array (a view into a larger one: no copy after).

    Returns
    -------
    (P, J * 3) float64
        ``out`` where given.
    """

    lo, hi = (np.ascontiguousarray(x, dtype=np.float64).reshape(-1) for x in (lo, hi))
    if out is None:
        out = np.zeros((len(lo), prefix.shape[1]))
    else:
        out[:] = 0.0
    _means(np.ascontiguousarray(prefix, dtype=np.float64), lo, hi, out)
    return out


@njit(cache=True, nogil=True)
def _means(prefix, lo, hi, out):
    """:func:`interval_means` into ``out``, pixel by pixel (the same steps as in numpy, the same bits)."""
    top = prefix.shape[0] - 2
    for p in range(lo.shape[0]):
        width = hi[p] - lo[p]
        if width > 0:
            a, b = min(int(np.floor(lo[p])), top), min(int(np.floor(hi[p])), top)
            fa, fb = lo[p] - a, hi[p] - b
            for c in range(prefix.shape[1]):
                start = prefix[a, c] + fa * (prefix[a + 1, c] - prefix[a, c])
                end = prefix[b, c] + fb * (prefix[b + 1, c] - prefix[b, c])
                out[p, c] = (end - start) / width


def interval_error(d: np.ndarray, R: np.ndarray, prefix: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``E(lo, hi)`` of given intervals, summed directly.

    Parameters
    ----------
    d : (P, J, 3) float
    R : (P, 3) float
    prefix : (n + 1, J * 3) float64
    lo, hi : (P,) int or float
        In cells (:func:`interval_means`). An empty interval explains
        nothing: ``E = sum ||d||^2``.

    Returns
    -------
    (P,) float64
    """
    means = interval_means(prefix, lo, hi)
    out = np.empty(len(d))
    _residual_squares(np.ascontiguousarray(d, np.float64), np.ascontiguousarray(R, np.float64), means, out)
    return out


@njit(cache=True, nogil=True)
def _residual_squares(d, R, means, out):
    """``np.sum((d - R[:, None, :] * means.reshape(d.shape)) ** 2, axis=(1, 2))`` into ``out``, numpy's to the bit
    (its operations, then its pairwise sum of each pixel's squares), without its temporaries."""
    npix, J, channels = d.shape
    squares = np.empty(J * channels)
    for p in range(npix):
        for j in range(J):
            for c in range(channels):
                r = d[p, j, c] - R[p, c] * means[p, j * channels + c]
                squares[j * channels + c] = r * r
        out[p] = pairwise_sum(squares)


@njit(cache=True, nogil=True)
def pairwise_sum(a):
    """numpy's pairwise sum of ``a`` ``(n,)``, in its order: halves (of multiples of 8) down to 128 values.

    Without recursion (a cached recursive function crashes numba on loading); a stack of ranges, each
    split in two, then their sums joined.
    """
    if len(a) <= 128:
        return _block_sum(a, 0, len(a))
    ranges = np.empty((128, 3), np.int64)  # start, length, 1 once split
    sums = np.empty(64)
    top, done = 0, 0
    ranges[0] = 0, len(a), 0
    while top >= 0:
        start, n, split = ranges[top]
        top -= 1
        if n <= 128:
            sums[done] = _block_sum(a, start, n)
            done += 1
        elif split:
            done -= 1
            sums[done - 1] += sums[done]
        else:
            half = n // 2 - (n // 2) % 8
            ranges[top + 1] = start, n, 1
            ranges[top + 2] = start + half, n - half, 0
            ranges[top + 3] = start, half, 0
            top += 3
    return sums[0]


@njit(cache=True, nogil=True)
def _block_sum(a, start, n):
    """numpy's sum of at most 128 values ``a[start:start + n]``: eight partial sums from 8 values up."""
    if n < 8:
        total = 0.0
        for i in range(start, start + n):
            total += a[i]
        return total
    r0, r1, r2, r3, r4, r5, r6, r7 = a[start : start + 8]
    blocks = n - n % 8
    for i in range(start + 8, start + blocks, 8):
        r0, r1, r2, r3 = r0 + a[i], r1 + a[i + 1], r2 + a[i + 2], r3 + a[i + 3]
        r4, r5, r6, r7 = r4 + a[i + 4], r5 + a[i + 5], r6 + a[i + 6], r7 + a[i + 7]
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for i in range(start + blocks, start + n):
        total += a[i]
    return total


@njit(cache=True, nogil=True)
def _interpolate(prefix, x, out):
    """The prefix sums at a fractional end ``x``, into ``out``: exact, a profile is constant within a cell."""
    n = prefix.shape[0] - 1
    i = min(int(x), n - 1)
    f = x - i
    for c in range(prefix.shape[1]):
        out[c] = prefix[i, c] + f * (prefix[i + 1, c] - prefix[i, c])


@njit(cache=True, nogil=True, fastmath=True)
def _refine(d, R, prefix, lo, hi, error, steps, margin, lo_out, hi_out, e_out):
    """Sub-cell refinement of every pixel's interval; see :func:`refine_fraction`.

    The five hi ends (``WINDOW = 2``) of one lo end are scored in one pass
    over the values: five independent sums in flight, and ``d``, ``R`` and
    the lo end's sums loaded once for all of them (a quarter less CPU at
    4096 cells; the same intervals, errors to the last bits).
    """
    n = float(prefix.shape[0] - 1)
    k = d.shape[1]
    nshift = 2 * WINDOW + 1
    plo = np.empty((nshift, k))
    phi = np.empty((nshift, k))
    xlo = np.empty(nshift)
    xhi = np.empty(nshift)
    inv = np.empty(nshift)
    found = np.empty(nshift)
    rk = np.empty(k)
    for p in range(d.shape[0]):
        for i in range(k):  # R per value, so the sums below run in vector lanes
            rk[i] = R[p, i % 3]
        dp = d[p]
        blo, bhi, be = float(lo[p]), float(hi[p]), error[p]
        for s in range(steps.shape[0]):
            step = steps[s]
            clo, chi = blo, bhi
            for a in range(nshift):
                xlo[a] = min(max(clo + (a - WINDOW) * step, 0.0), n)
                xhi[a] = min(max(chi + (a - WINDOW) * step, 0.0), n)
                _interpolate(prefix, xlo[a], plo[a])
                _interpolate(prefix, xhi[a], phi[a])
            for a in range(nshift):
                x0 = xlo[a]
                for b in range(nshift):  # 0 where a candidate is not tried: no division by 0
                    inv[b] = 1.0 / (xhi[b] - x0) if xhi[b] - x0 >= 0.5 * step else 0.0
                e0 = e1 = e2 = e3 = e4 = 0.0
                for i in range(k):
                    t, u = dp[i], rk[i]
                    q = plo[a, i]
                    r0 = t - u * (phi[0, i] - q) * inv[0]
                    r1 = t - u * (phi[1, i] - q) * inv[1]
                    r2 = t - u * (phi[2, i] - q) * inv[2]
                    r3 = t - u * (phi[3, i] - q) * inv[3]
                    r4 = t - u * (phi[4, i] - q) * inv[4]
                    e0 += r0 * r0
                    e1 += r1 * r1
                    e2 += r2 * r2
                    e3 += r3 * r3
                    e4 += r4 * r4
                found[0], found[1], found[2], found[3], found[4] = e0, e1, e2, e3, e4
                for b in range(nshift):
                    if inv[b] == 0.0 or (a == WINDOW and b == WINDOW):
                        continue
                    if found[b] < be - margin[p]:
                        blo, bhi, be = x0, xhi[b], found[b]
        lo_out[p], hi_out[p], e_out[p] = blo, bhi, be


def refine_fraction(
    d: np.ndarray,
    R: np.ndarray,
    prefix: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    error: np.ndarray,
    *,
    levels: int,
    margin: np.ndarray | float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intervals of :func:`search` refined to fractions of a cell (see the module notes).

    Parameters
    ----------
    d, R, prefix
        As for :func:`interval_error`.
    lo, hi : (P,) int or float
        Intervals from :func:`search`, in cells.
    error : (P,) float
        Their ``E``.
    levels : int
        Halvings below one cell: ends land on multiples of ``2**-levels``.
    margin : float or (P,) float
        A move is taken only where it lowers ``E`` by more than this.

    Returns
    -------
    lo, hi : (P,) float64
        ``0 <= lo < hi <= n`` in cells.
    error : (P,) float64

    Examples
    --------
    A pixel that sees 3/4 of cell 1 and 1/4 of cell 2 of a step profile:

    >>> prof = np.zeros((1, 4, 3)); prof[0, 2:] = 1.0
    >>> pre = prefix_sums(prof)
    >>> d = np.full((1, 1, 3), 0.25)
    >>> lo, hi, e = refine_fraction(d, np.ones((1, 3)), pre, np.array([1]), np.array([3]),
    ...                              interval_error(d, np.ones((1, 3)), pre, np.array([1]), np.array([3])),
    ...                              levels=2, margin=0.0)
    >>> float(hi[0] - lo[0]) > 0, round(float((2 - lo[0]) / (hi[0] - lo[0])), 2), float(e[0])
    (True, 0.75, 0.0)
    """
    npix, J, _ = d.shape
    flat = np.ascontiguousarray(d, dtype=np.float64).reshape(npix, J * 3)
    steps = 0.5 ** np.arange(1, levels + 1, dtype=np.float64)
    margin = np.broadcast_to(np.asarray(margin, np.float64), (npix,)).copy()
    out = np.empty(npix), np.empty(npix), np.empty(npix)
    _refine(
        flat, np.ascontiguousarray(R, dtype=np.float64), prefix, np.asarray(lo, np.float64),
        np.asarray(hi, np.float64), np.asarray(error, np.float64), steps, margin, *out,
    )
    return out
