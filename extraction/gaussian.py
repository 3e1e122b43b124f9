"""Gaussian footprints (Zongker et al. 1999, section 5): a texture operator weighted by an axis-aligned Gaussian.

Rough glass scatters each pixel over a peaked lobe that no box fits well.
The seed's section 5 replaces the box average ``M(T, A)`` by a mean weighted
with an axis-aligned Gaussian whose rectangle ``A`` spans 3 sigma either side
of its centre. Stripes vary along one axis, so as for boxes the search is
separable: along each axis, a pixel's ``d^j`` is fitted by ``R`` times the
Gaussian-weighted mean of the profile ``T^j``::

    E(mu, sigma) = sum_j || d^j - R * W_sigma(T^j)(mu) ||^2

``W_sigma(T)`` is tabulated once per face (:func:`blurred_table`) for
``sigma`` on a geometric ladder and ``mu`` on a quarter-cell grid (the
profiles filtered by truncated, renormalised Gaussians), so a candidate
costs as little as a box's. :func:`search` starts from a pixel's box,
``[lo, hi)``: the Gaussian of the same variance has ``sigma = (hi - lo) /
sqrt(12)``, and centres within half the box and sigmas within a factor two
of it are tried. From the best of those the search steps down the table to
a local minimum and then puts the centre and sigma at the vertices of the
parabolas through it and its neighbours: the table's steps (a quarter cell,
19% in sigma) cost rough glass 0.6 dB where its lobe is sampled finely
enough to matter (``benchmarks/bench_models.py --rays``), and finer tables
would cost four times their memory.

Extraction searches only the pixels whose box leaves their photographs
unexplained beyond its sides' rounding
(:func:`extraction.tiles._gaussian_sides`): where the box fits to the
noise, a Gaussian of the same four numbers cannot be told from it. A box
narrower than :data:`MIN_CELLS` is left alone: such a footprint is below
what the stripes resolve, and a box and a Gaussian of it composite alike.
Nor is a Gaussian tried whose :data:`SIDES` sigmas cross either end of the
axis: its rectangle would be cut at the texture's edge, and a
renderer would take the cut rectangle's centre and width for the
Gaussian's (on the glass sphere at 16 rays a pixel, such rim pixels cost
the Gaussians 0.4 dB).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy import fft as sp_fft

#: Quarter-cell grid of tabulated centres.
STEPS_PER_CELL = 4
#: Sigmas grow by this factor from rung to rung of the ladder.
RUNG = 2.0**0.25
#: Boxes narrower than this many cells keep their box (module notes).
MIN_CELLS = 2.0
#: The rectangle of a Gaussian footprint spans this many sigmas either side of its centre.
SIDES = 3.0


def sigmas(n: int) -> np.ndarray:
    """The ladder of sigmas, in cells, for an axis of ``n`` cells: from a quarter cell to ``n / 6``.

    Examples
    --------
    >>> s = sigmas(64)
    >>> round(float(s[0]), 2), bool(s[-1] >= 64 / 6)
    (0.25, True)
    """
    count = math.ceil(math.log(max(n / 6 / 0.25, 1.0)) / math.log(RUNG)) + 1
    return 0.25 * RUNG ** np.arange(count)


def blurred_table(profile: np.ndarray, ladder: np.ndarray) -> np.ndarray:
    """Gaussian-weighted means of the profiles for every sigma of the ladder and centre of the grid.

    Parameters
    ----------
    profile : (J, n, 3) float
        Texture profiles (:func:`extraction.intervals.profiles`).
    ladder : (K,) float
        Sigmas in cells (:func:`sigmas`).

    Returns
    -------
    (K, STEPS_PER_CELL * n + 1, J * 3) float64
        Entry ``[k, m]`` is the mean at centre ``m / STEPS_PER_CELL`` cells
        under a Gaussian of sigma ``ladder[k]`` truncated at :data:`SIDES`
        sigmas and to the axis, renormalised (the samples' discrete kernel
        of ``scipy.ndimage.gaussian_filter1d``, by FFT).
    """
    J, n, _ = profile.shape
    s = STEPS_PER_CELL
    # Each cell repeated s times: samples at quarter-cell centres, then the grid's ends by averaging neighbours.
    # The last column, ones, gives each centre its kernel's weight within the axis (the renormalisation).
    fine = np.repeat(np.asarray(profile, np.float64).transpose(1, 0, 2).reshape(n, J * 3), s, axis=0)
    fine = np.concatenate([fine, np.ones((n * s, 1))], axis=1)
    radii = [int(SIDES * sigma * s + 0.5) for sigma in ladder]  # the kernel's reach, as scipy.ndimage truncates it
    # One transform of the samples for every rung (a wide rung's direct sum costs its width per sample); zeros
    # beyond the axis, and room for the widest kernel, so the circular convolution wraps onto zeros only.
    size = sp_fft.next_fast_len(n * s + max(radii) + 1, real=True)
    spectrum = sp_fft.rfft(fine, size, axis=0)
    out = np.empty((len(ladder), n * s + 1, J * 3))
    for k, (sigma, r) in enumerate(zip(ladder, radii)):
        kernel = np.zeros(size)
        x = np.arange(-r, r + 1)
        kernel[x % size] = np.exp(-0.5 * (x / (sigma * s)) ** 2)
        blurred = sp_fft.irfft(spectrum * sp_fft.rfft(kernel)[:, None], size, axis=0)[: n * s]
        mean = blurred[:, :-1] / blurred[:, -1:]
        out[k, 1:-1] = 0.5 * (mean[:-1] + mean[1:])
        out[k, 0], out[k, -1] = mean[0], mean[-1]
    return out


@njit(cache=True, nogil=True, fastmath=True)
def _search(d, R, table, ladder, lo, hi, error, mu_out, sigma_out, e_out):
    """Every pixel's best Gaussian near its box; see :func:`search`."""
    npix = d.shape[0]
    K, grid, _ = table.shape
    steps = STEPS_PER_CELL
    for p in range(npix):
        width = hi[p] - lo[p]
        mu_out[p], sigma_out[p], e_out[p] = -1.0, -1.0, error[p]
        if width < MIN_CELLS:
            continue
        s0 = width / math.sqrt(12.0)
        centre = 0.5 * (lo[p] + hi[p])
        shift = max(width / 16.0, 1.0 / steps)
        best, kb, mb = np.inf, -1, -1
        for kk in range(K):
            if ladder[kk] < 0.5 * s0 or ladder[kk] > 2.0 * s0:
                continue
            for a in range(-8, 9):
                m = int(round((centre + a * shift) * steps))
                if not _inside(m, ladder[kk], grid):
                    continue
                e = _error(d, R, table, p, kk, m)
                if e < best:
                    best, kb, mb = e, kk, m
        if kb < 0:
            e_out[p] = best
            continue
        # The centres tried are up to width / 16 apart: down the table's finer steps to a local minimum first.
        moved = True
        while moved:
            moved = False
            for dk, dm in ((0, -1), (0, 1), (-1, 0), (1, 0)):
                kk, m = kb + dk, mb + dm
                if 0 <= kk < K and _inside(m, ladder[kk], grid):
                    e = _error(d, R, table, p, kk, m)
                    if e < best:
                        best, kb, mb, moved = e, kk, m, True
        e_out[p] = best
        # Between the table's entries: the vertex of the parabola through the best one and its neighbours.
        mu = (mb + _vertex(d, R, table, p, kb, mb, best, 0)) / steps
        mu_out[p] = mu
        sigma_out[p] = min(ladder[kb] * RUNG ** _vertex(d, R, table, p, kb, mb, best, 1), _edge(mu, grid) / SIDES)


@njit(cache=True, nogil=True)
def _edge(mu, grid):
    """Cells from centre ``mu`` to the nearer end of an axis of ``(grid - 1) / STEPS_PER_CELL`` cells."""
    return min(mu, (grid - 1) / STEPS_PER_CELL - mu)


@njit(cache=True, nogil=True)
def _inside(m, sigma, grid):
    """Whether a footprint at entry ``m`` spans its :data:`SIDES` sigmas within the axis (module notes)."""
    return 0 <= m < grid and SIDES * sigma <= _edge(m / STEPS_PER_CELL, grid)


@njit(cache=True, nogil=True, fastmath=True)
def _error(d, R, table, p, kk, m):
    """``E`` of pixel ``p`` for the table's entry ``[kk, m]``."""
    e = 0.0
    for i in range(d.shape[1]):
        r = d[p, i] - R[p, i % 3] * table[kk, m, i]
        e += r * r
    return e


@njit(cache=True, nogil=True, fastmath=True)
def _vertex(d, R, table, p, kb, mb, best, axis):
    """Offset in grid steps, within half a step, of the parabola's vertex along ``axis`` (0: centre, 1: sigma)."""
    K, grid, _ = table.shape
    k0, m0, k1, m1 = (kb, mb - 1, kb, mb + 1) if axis == 0 else (kb - 1, mb, kb + 1, mb)
    if k0 < 0 or m0 < 0 or k1 >= K or m1 >= grid:
        return 0.0
    low, high = _error(d, R, table, p, k0, m0), _error(d, R, table, p, k1, m1)
    curve = low - 2.0 * best + high
    if curve <= 0.0:
        return 0.0
    return min(max(0.5 * (low - high) / curve, -0.5), 0.5)


def search(
    d: np.ndarray, R: np.ndarray, table: np.ndarray, ladder: np.ndarray, lo: np.ndarray, hi: np.ndarray,
    error: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Best Gaussian of one axis for each pixel, near its box.

    Parameters
    ----------
    d : (P, J, 3) float
    R : (P, 3) float
    table : from :func:`blurred_table`
    ladder : (K,) float
    lo, hi : (P,) float
        The pixel's box, in cells.
    error : (P,) float
        The box's ``E``, returned where no Gaussian is tried.

    Returns
    -------
    mu, sigma : (P,) float64
        Centre and sigma in cells, between the table's entries; -1 where the
        box is narrower than :data:`MIN_CELLS` or no Gaussian near it keeps
        its :data:`SIDES` sigmas within the axis.
    error : (P,) float64
        ``E`` of the Gaussian at the table's best entry (the box's where none was tried).
    """
    npix, J, _ = d.shape
    flat = np.ascontiguousarray(d, dtype=np.float64).reshape(npix, J * 3)
    out = np.empty(npix), np.empty(npix), np.empty(npix)
    _search(
        flat, np.ascontiguousarray(R, dtype=np.float64), table, ladder, np.asarray(lo, np.float64),
        np.asarray(hi, np.float64), np.asarray(error, np.float64), *out,
    )
    return out
