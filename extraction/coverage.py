"""A coarse estimate of coverage (Zongker et al. 1999, section 3.1).

Each pixel is first *covered* or not, then cleaned with morphology and split
into three classes: background (``alpha = 0``), foreground (``alpha = 1``)
and boundary, the band along the silhouette where a fractional ``alpha`` is
searched for together with the rectangle (section 3.3).

The boundary is ``covered - erode(covered)`` with a 5 x 5 box, a band two
pixels wide. The paper names no size for this erosion; 5 x 5 is its own
structuring element, and two pixels rather than one (3 x 3) allow for an
edge that a real camera's blur or a pixel of misregistration spreads over
two pixels. A boundary pixel that is in truth fully covered costs only time
(its search finds ``alpha = 1``); a partly covered pixel wrongly called
foreground would keep ``alpha = 1`` and lose its background for good.

One step the paper does not take: the open, meant to remove *isolated*
covered pixels, also trims real silhouette wherever it is too thin or too
sharp for the box (the corner of a cube, a thin rod's tip), and those
pixels would be called background (``alpha = 0``, ``F = 0``) however
covered they are. Covered pixels within the box's reach of the cleaned
object (``mask & dilate(clean)``) are therefore put back; they fall in the
boundary band and get their ``alpha`` searched. Isolated specks farther out
still go. On the virtual rig's opaque cube this lifts the composite from
about 39 dB to the alpha matte's 54 dB.
"""

from __future__ import annotations

from collections.abc import Iterable
from statistics import NormalDist

import cv2
import numpy as np
from numba import njit

#: Coverage classes, as stored in a label image.
BACKGROUND, BOUNDARY, FOREGROUND = 0, 1, 2

#: The coverage threshold is at least this many times the camera noise:
#: a reference/object difference has deviation sqrt(2) sigma, and 7 sigma
#: (4.9 of those) is crossed by chance in about 1e-6 of comparisons, so a
#: pixel's dozens of comparisons rarely mark it covered by noise alone and
#: the open removes the few that are.
NOISE_MARGIN = 7.0

#: Side of the square structuring element of the open, the close (the
#: paper's 5 x 5 box) and the boundary erosion (see the module notes).
BOX = 5


def covered(pairs: Iterable[tuple[np.ndarray, np.ndarray]], *, eps: float) -> np.ndarray:
    """Pixels where any reference and object photograph differ by more than ``eps``.

    Parameters
    ----------
    pairs : iterable of (reference, object), each (H, W, 3) float32
        One pair per pattern shown on the backdrop.
    eps : float
        Threshold on the absolute difference, per channel.

    Returns
    -------
    (H, W) bool
    """
    mask = None
    for reference, obj in pairs:
        differs = np.any(np.abs(obj - reference) > eps, axis=2)
        mask = differs if mask is None else mask | differs
    return mask


def noise_level(image: np.ndarray) -> float:
    """The camera noise of a photograph of a uniform backdrop, robustly.

    Second differences along rows, ``x[j-1] - 2 x[j] + x[j+1]``, cancel the
    picture (a solid backdrop, vignetting, any gradient) and leave sqrt(6)
    times the noise; their median absolute deviation is immune to the few edges (the object is not
    in a reference photograph anyway). A photograph clipped at the sensor's
    black or white reads as less noisy than it is, so the threshold then
    errs towards the fixed ``eps`` of the paper.

    Parameters
    ----------
    image : (H, W, 3) float32
        A reference photograph of a solid backdrop, linear.

    Returns
    -------
    float
        Estimated standard deviation of the noise, the median over channels.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> flat = 0.8 + rng.normal(0, 0.01, (200, 200, 3))
    >>> round(noise_level(flat), 3)
    0.01
    """
    d = np.diff(np.asarray(image, np.float64), n=2, axis=1).reshape(-1, image.shape[-1])
    mad = np.median(np.abs(d - np.median(d, axis=0)), axis=0)
    return float(np.median(mad) * 1.4826 / np.sqrt(6.0))


#: Fewest background pixels :func:`residual_variance` measures on.
MIN_BACKGROUND = 64


def residual_variance(
    pairs: Iterable[tuple[np.ndarray, np.ndarray]], background: np.ndarray, *, noise: float
) -> float:
    """The variance a correct model leaves per value: object minus reference where nothing is in front.

    On background pixels the empty model is exact, so what the object and
    reference photographs of every pattern still differ by is the camera's
    noise, at the intensities the patterns show, in the units of every
    residual of extraction (each also a difference of about two
    photographs). Their median squared difference is that variance,
    robustly; with fewer than :data:`MIN_BACKGROUND` background pixels it
    is ``2 noise^2``, from one solid.

    A sensor clipped at its black or white (the patterns' full-scale
    channels can sit right there) holds part of the noise at the clip and
    varies less than it would between them, where an object's pixels are: a
    normal clipped at its mean varies 0.34 times as much. Each photograph's
    values near its darkest and near its brightest value are a group (one
    group where they lie close, as in a solid's photograph); where
    at least :data:`CLIPPED_SHARE` of a group sits exactly at the clip, its
    squared differences are divided by the variance ratio of a normal of
    which that share lies beyond the clip (:func:`clipped_variance_ratio`).

    Parameters
    ----------
    pairs : iterable of (reference, object), each (H, W, 3) float32
    background : (H, W) bool
    noise : float
        From :func:`noise_level`.

    Returns
    -------
    float

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> shots = [(rng.normal(0.5, 0.01, (40, 40, 3)), rng.normal(0.5, 0.01, (40, 40, 3))) for _ in range(4)]
    >>> round(residual_variance(shots, np.ones((40, 40), bool), noise=0.0) / (2 * 0.01**2), 1)
    1.0
    >>> clipped = [(np.clip(a + 0.5, 0, 1), np.clip(b + 0.5, 0, 1)) for a, b in shots]  # white at the clip
    >>> round(residual_variance(clipped, np.ones((40, 40), bool), noise=0.0) / (2 * 0.01**2), 2)
    0.93
    """
    squares = np.mean([unclipped_squares(ref[background], obj[background]) for ref, obj in pairs], axis=0)
    return squares_variance(squares, noise=noise)


def squares_variance(squares: np.ndarray, *, noise: float) -> float:
    """:func:`residual_variance` from its squares, one per background pixel, in any order.

    A pixel's square (object minus reference, squared, corrected for the
    clip by :func:`unclipped_squares`, the mean over channels and
    photographs) is its own, so a camera-sized face's are gathered band by
    band (:func:`extraction.windows.prepare_band`).
    """
    if len(squares) < MIN_BACKGROUND:
        return 2.0 * noise**2
    # The median of a mean of chi-square values sits a little below their mean; 1.05 undoes it at ~60 values.
    return float(np.median(squares)) * 1.05


#: Share of a group of values at the photograph's extreme from which it is taken for the sensor's clip.
CLIPPED_SHARE = 0.01
#: A photograph's values form two groups (stripes) where its extremes lie this many r.m.s. differences apart.
LEVELS_APART = 12.0
#: Most share of a group taken as clipped: beyond it the group says little about the noise.
CLIPPED_MOST = 0.9


def clipped_variance_ratio(share: float) -> float:
    """Variance of a normal clipped where ``share`` of it lies beyond the clip, over the normal's variance.

    Examples
    --------
    >>> round(clipped_variance_ratio(0.5), 3)  # clipped at its mean: 1/2 - 1/(2 pi)
    0.341
    >>> clipped_variance_ratio(0.0)
    1.0
    """
    if share < CLIPPED_SHARE:
        return 1.0
    unit = NormalDist()
    z = unit.inv_cdf(1.0 - min(share, CLIPPED_MOST))  # the mean's distance from the clip, in deviations
    cdf, pdf = unit.cdf(z), unit.pdf(z)
    return (z * z + 1.0) * cdf + z * pdf - (z * cdf + pdf) ** 2


def unclipped_squares(ref: np.ndarray, obj: np.ndarray, *, where: np.ndarray | None = None) -> np.ndarray:
    """``(N,)`` mean over channels of ``(obj - ref)^2``, each group's corrected for clipping (see above).

    ``ref`` and ``obj`` are ``(N, 3)``; the groups' levels and clipped
    shares are measured on the rows ``where`` (all where None: the
    background's), and every row is corrected by its group's.
    """
    # This runs on every photograph of every band: a few compiled passes, no full-size temporaries.
    dtype = np.result_type(ref, obj)
    ref, obj = (np.ascontiguousarray(a, dtype=dtype).reshape(-1, 3) for a in (ref, obj))
    where = np.ones(len(ref), bool) if where is None else np.ascontiguousarray(where, dtype=bool)
    lo, hi, total = np.zeros(3, dtype), np.zeros(3, dtype), np.zeros(3)
    rows = _clip_levels(ref, obj, where, lo, hi, total)
    # two levels (stripes) only where they lie far apart against the noise; one (a solid) else
    two = np.zeros(3, bool)
    for c in range(3 if rows else 0):
        apart, noise = hi[c] - lo[c], LEVELS_APART * np.sqrt(total[c] / rows)
        if abs(apart - noise) <= 1e-6 * noise:  # too close to call on a sum in row order: numpy's mean
            noise = LEVELS_APART * np.sqrt(_exact_mean(ref, obj, where, c))
        two[c] = apart > noise
    group = np.empty(len(ref), np.uint8)
    _groups(ref, obj, two, lo, hi, group)
    sizes, at_clip = np.zeros((3, 2), np.int64), np.zeros((3, 2), np.int64)
    _clip_counts(ref, obj, where, group, lo, hi, sizes, at_clip)
    ratio = np.ones((3, 2))
    for c, g in zip(*np.nonzero(sizes)):
        ratio[c, g] = clipped_variance_ratio(at_clip[c, g] / (2 * sizes[c, g]))
    squares = np.empty(len(ref))
    _corrected_mean(ref, obj, group, ratio, squares)
    return squares


@njit(cache=True, nogil=True)
def _pairwise_sum(a, n):
    """``np.sum`` of ``a[:n]`` float64, in numpy's own pairwise order (the same to the bit)."""
    if n < 8:
        total = 0.0
        for i in range(n):
            total += a[i]
        return total
    if n <= 128:
        r = a[:8].copy()
        i = 8
        while i < n - n % 8:
            for j in range(8):
                r[j] += a[i + j]
            i += 8
        total = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
        for k in range(i, n):
            total += a[k]
        return total
    half = n // 2
    half -= half % 8
    return _pairwise_sum(a, half) + _pairwise_sum(a[half:], n - half)


@njit(cache=True, nogil=True)
def _clip_levels(ref, obj, where, lo, hi, total):
    """Per channel, over the rows ``where``: the lowest and highest value and the sum of ``(obj - ref)^2``
    (in row order; :func:`_exact_mean` gives numpy's own); returns how many rows."""
    n = 0
    for i in range(ref.shape[0]):
        if where[i]:
            for c in range(3):
                r, o = ref[i, c], obj[i, c]
                if n == 0:
                    lo[c], hi[c] = min(r, o), max(r, o)
                else:
                    lo[c], hi[c] = min(lo[c], min(r, o)), max(hi[c], max(r, o))
                diff = np.float64(o) - np.float64(r)
                total[c] += diff * diff
            n += 1
    return n


@njit(cache=True, nogil=True)
def _exact_mean(ref, obj, where, c):
    """``np.mean`` of channel ``c``'s ``(obj - ref)^2`` over the rows ``where``, to the bit."""
    seen = np.empty(ref.shape[0])
    n = 0
    for i in range(ref.shape[0]):
        if where[i]:
            diff = np.float64(obj[i, c]) - np.float64(ref[i, c])
            seen[n] = diff * diff
            n += 1
    return _pairwise_sum(seen, n) / n


@njit(cache=True, nogil=True)
def _groups(ref, obj, two, lo, hi, group):
    """Each row's group per channel (0 dark, clipped at ``lo``; 1 bright, at ``hi``), as bit ``c`` of ``group``."""
    for i in range(ref.shape[0]):
        bits = 0
        for c in range(3):
            bright = not (two[c] and ref[i, c] + obj[i, c] < lo[c] + hi[c])
            bits |= np.uint8(bright) << c
        group[i] = bits


@njit(cache=True, nogil=True)
def _clip_counts(ref, obj, where, group, lo, hi, sizes, at_clip):
    """Per channel and group, over the rows ``where``: how many rows, and how many values sit exactly at
    the group's clip."""
    for c in range(3):
        low, high = lo[c], hi[c]
        rows = bright = dark_hits = bright_hits = 0
        for i in range(ref.shape[0]):
            if where[i]:
                rows += 1
                if (group[i] >> c) & 1:
                    bright += 1
                    bright_hits += (ref[i, c] == high) + (obj[i, c] == high)
                else:
                    dark_hits += (ref[i, c] == low) + (obj[i, c] == low)
        sizes[c, 0], sizes[c, 1] = rows - bright, bright
        at_clip[c, 0], at_clip[c, 1] = dark_hits, bright_hits


@njit(cache=True, nogil=True)
def _corrected_mean(ref, obj, group, ratio, out):
    """Every row's ``(obj - ref)^2`` divided by its group's variance ratio, the mean over channels."""
    for i in range(ref.shape[0]):
        total = 0.0
        for c in range(3):
            diff = np.float64(obj[i, c]) - np.float64(ref[i, c])
            r = ratio[c, (group[i] >> c) & 1]
            total += diff * diff if r == 1.0 else diff * diff / r  # most groups are not clipped
        out[i] = total / 3.0


#: A mean this close to a clip is taken as at it (:func:`censored_level`): prefix sums' rounding.
AT_CLIP = 1e-9


def _censored_table() -> tuple[np.ndarray, np.ndarray]:
    """``g(z) = z Phi(z) + phi(z)``, the mean of a unit normal of mean ``z`` clipped below at 0, on a grid
    of ``z`` from where :data:`CLIPPED_MOST` of it sits at the clip to where the clip no longer counts."""
    unit = NormalDist()
    z = np.linspace(unit.inv_cdf(1.0 - CLIPPED_MOST), 8.0, 2048)
    g = np.array([x * unit.cdf(x) + unit.pdf(x) for x in z])
    return g, z


_CENSORED = _censored_table()


def censored_level(mean: np.ndarray, sigma: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The level whose noise clipped to ``[lo, hi]`` has ``mean``, elementwise.

    A clipped sensor holds the noise at its clip, so the mean of values
    near a clip sits inside it by up to ``0.4 sigma`` (0.008 at a noise of
    0.02 where the light is at the clip). Per value the nearer clip
    counts (the clips lie many deviations apart): the mean, in deviations
    inside it, is ``g`` of the level's (:func:`_censored_table`), inverted
    by interpolation; no further beyond a clip than where
    :data:`CLIPPED_MOST` of the values sit at it; a mean at the clip itself
    (every value there) is kept.

    Parameters
    ----------
    mean : (...) float
        Means of clipped values, each over many values of one level.
    sigma : float
        The noise of one value, as if unclipped.
    lo, hi : float or (...) float
        The clips, broadcast against ``mean``; ``-inf``, ``inf`` where none.

    Examples
    --------
    >>> round(float(censored_level(np.array(0.4 * 0.02), 0.02, 0.0, np.inf)), 4)  # a black at the clip
    0.0
    >>> round(float(censored_level(np.array(1 - 0.4 * 0.02), 0.02, 0.0, 1.0)), 4)  # a white at the clip
    1.0
    >>> round(float(censored_level(np.array(0.5), 0.02, 0.0, 1.0)), 6)
    0.5
    """
    mean = np.asarray(mean, np.float64)
    lo, hi = np.broadcast_to(lo, mean.shape), np.broadcast_to(hi, mean.shape)
    if sigma <= 0:
        return mean.copy()
    low = mean - lo <= hi - mean
    inside = np.where(low, mean - lo, hi - mean) / sigma  # deviations from the nearer clip, inwards
    g, z = _CENSORED
    # Every value at the clip (a noiseless camera, or light far beyond it; to the rounding of sums of
    # them) tells no level: the clip's own. Far from both clips (none: infinite) the mean is the level.
    keep = (inside <= AT_CLIP / sigma) | ~np.isfinite(inside)
    near = np.where(keep, 0.0, np.where(low, lo, hi))  # finite wherever the level is taken from a clip
    depth = np.where(inside >= g[-1], inside, np.interp(np.where(keep, 0.0, inside), g, z))
    level = np.where(low, near + depth * sigma, near - depth * sigma)
    return np.where(keep, mean, level)


def coverage_threshold(eps: float, noise: float) -> float:
    """The threshold :func:`covered` uses: ``eps``, raised above the noise where the camera is noisier."""
    return max(eps, NOISE_MARGIN * noise)


def classify(mask: np.ndarray, *, box: int = BOX) -> np.ndarray:
    """Clean a coverage mask and label background, boundary and foreground.

    An open then a close with a ``box x box`` square remove isolated covered
    and uncovered specks; covered pixels the open trimmed from the
    silhouette are put back (see the module notes); the boundary is what an
    erosion by the same square takes away. Outside the image counts as
    covered for the erosion, so a fully covered image has no boundary.

    Parameters
    ----------
    mask : (H, W) bool
        Covered pixels, from :func:`covered`.
    box : int
        Side of the structuring element.

    Returns
    -------
    (H, W) uint8
        :data:`BACKGROUND`, :data:`BOUNDARY` or :data:`FOREGROUND` per pixel.

    Examples
    --------
    >>> m = np.zeros((15, 15), bool); m[4:11, 4:11] = True; m[0, 0] = True
    >>> labels = classify(m)
    >>> int(labels[0, 0]), int(labels[4, 4]), int(labels[7, 7])
    (0, 1, 2)
    """
    kernel = np.ones((box, box), np.uint8)
    raw = mask.astype(np.uint8)
    clean = cv2.morphologyEx(raw, cv2.MORPH_OPEN, kernel)
    clean = cv2.morphologyEx(clean, cv2.MORPH_CLOSE, kernel)
    clean |= raw & cv2.dilate(clean, kernel)
    core = cv2.erode(clean, kernel)
    return (clean + core).astype(np.uint8)
