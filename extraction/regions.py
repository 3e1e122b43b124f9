"""Two regions of one face per pixel (the seed's figure 9): two rectangles with their own coefficients.

A pixel that sees one monitor both through the object and in a reflection
on it (a tilted glass plate, a glass's rim) sees two separated regions of
that monitor, each with its own colour coefficient::

    C = F + (1 - alpha) B + R_1 M(T, A_1) + R_2 M(T, A_2)

The solids fix the sum ``R_1 + R_2 = R`` (a solid is uniform over any
footprint), so the split is what the stripes must tell.

Why one axis at a time is not enough
------------------------------------
Stripes vary along one axis, so each axis' photographs see only the two
regions' projections: along ``x``, ``d^j = R_1 M(T^j, [l_1, r_1)) + R_2
M(T^j, [l_2, r_2))``, and likewise along ``y``. With ``R_1 = R_2`` the
model is symmetric in the two intervals and binary stripes admit many pairs
with the same means (a pair's sum tells which stripes both, one or neither
region sees, not which region sees which); fitted axis by axis, two boxes
explain the photographs ten times better than one and composite worse.

Pairing the axes by their coefficients
--------------------------------------
What ties the axes together is that each region has one coefficient, the
same in the ``x`` and the ``y`` profiles. The search therefore

1. finds per axis a pair of intervals and the first one's coefficient
   ``c`` (the second's ``R - c``). Each channel's profile has two levels
   (the stripes' colours), so per channel ``d`` is ``R_1 f_1 + R_2 f_2``
   in units of the stripes, ``f`` an interval's fractions of the first
   colour: where the regions' colours differ, the three channels span the
   plane of ``f_1`` and ``f_2``. The :data:`STARTS` intervals nearest that
   plane (:func:`subspace`) are tried two by two, each pair with its
   least-squares split of ``R``. (The interval that alone explains the
   most, :func:`dominant`, held one of the two planted regions in its best
   6 for a third of random two-region pixels, the plane's best 12 held
   both in all);
2. pairs the ``y`` intervals with the ``x`` ones so that the coefficients
   agree: the ``x`` axis' first region goes with whichever of the ``y``
   axis' two has its coefficient nearer ``c_x``;
3. solves ``R_1`` by least squares over both axes' photographs at once
   (``d - R M_2 = R_1 (M_1 - M_2)``, per channel), then alternates: each
   region's intervals searched again with the other region's light taken
   away and the coefficients fixed (from the pair so far and the
   :data:`ROUND_STARTS` intervals :func:`dominant` ranks best with ``R_1``),
   and ``R_1`` solved again (:data:`ROUNDS` rounds). In the last round
   every start's pair has its sides refined below a cell as one box's are
   (:func:`extraction.intervals.refine_fraction`) before the best is
   taken: where regions are a texel or two wide their sides lie within
   texels, and whole cells ranked the pairs wrongly (the tilted plate at 32
   x 32: a reflection seen over rows ``[12, 13.5)`` and a refraction over
   ``[15, 16.5)`` left the rows' photographs 0.038 at whole cells ``[12,
   14)`` and ``[15, 17)``, a wrong pair 0.009, and 0.0007 once refined;
   refining only the best pair kept the wrong one, 0.9 dB below one box
   over the checker).

On 400 random pixels of two regions (1 to 4 texels wide, random colours,
64 texels, noise 0.002) this finds both rectangles exactly at 96% of them.

A pixel takes the two boxes (:func:`two_boxes`) only where it is
unexplained by one (the caller's choice of pixels: its residual, less what
its box's sides stored to ``2**-subtexel`` of a cell must leave,
:func:`rounding`, far above the noise; on noiseless photographs of one box
a pixel whose sides are no eighths, every pixel's residual is above the
variance floor, and the rounding is all of it at 4066 of 4096 at 64 x
64: those are no longer searched), where the two rectangles are apart (a gap of at least
:data:`GAP` cells on one axis: rectangles that touch are one region, which
one box already has), where each coefficient is light, not a correction
(no channel below ``-r_min``, some channel above ``r_min``), and where the
lower error pays for the second box by the penalised residual
(:func:`extraction.tiles.box_penalty` once more: three more numbers and a
second pick among the intervals of each axis), and where they take away
most of what one box leaves (at most ``1 /`` :data:`EXPLAINS` of its
error): of the pixels that took two boxes without this gate (64 x 64),
the tilted plate's saw their error cut 8 times or more at 89%, rough
glass's, whose lobes are no boxes and which composited 0.3 dB worse with
them, at 42%.

Regions of one colour
---------------------
Clear glass reflects and refracts the backdrop in one colour. Where the
two coefficients are parallel (:func:`one_colour`), the colours' plane of
step 1 is a line and each stripe photograph says one number about the
pair, ``a f_1 + (1 - a) f_2`` in the stripes' first colour: ``Jx + Jy``
values for its 8 sides and one split, where differing colours give twice
as many values for 8 sides and 3 numbers. So a pair is taken only where
the photographs hold more values than it has unknowns and one (at 32
texels, 5 stripe photographs an axis, no pair of one colour is: its least
squares fit any photographs, the small-sample criterion AICc is infinite),
and a pair of one colour only where it explains the photographs to the
noise (the caller's ``explained``): nothing else says that it sees two
regions. Of 200 planted grey pairs (1 to 4 texels, 64 texels, noise
0.002) the search found 12% exactly, the others at about 100 times the
planted pair's error; it had taken 77%, 15% of them right, and takes 17%
now, 68% of them right. At 32 x 32 the glass sphere's pairs (clear glass)
composited 0.3 dB below one box over the smooth backgrounds: their second
boxes lay where the pixel sees nothing (a streak of light sampled by 16
rays, fitted as two boxes by 5 numbers an axis).

Where the coefficients differ they tell the pairing; where
they are equal nothing in the photographs does (each axis' stripes see only
its own intervals, so both pairings explain them alike), and the pairing
taken is right only by chance: the composite is then right over
backgrounds that vary along one axis, not over others.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from extraction.intervals import AxisGrid, interval_error, interval_means, refine_fraction, search

#: Rounds of the alternating search after the first pairing.
ROUNDS = 2
#: Intervals nearest the colours' plane tried in pairs per axis (:func:`subspace`).
STARTS = 12
#: Starts per axis of each round besides the pair so far (:func:`dominant` with the shared coefficient, :func:`_pairs`).
ROUND_STARTS = 3
#: Of :func:`subspace`'s ranking: a floor under the squared length of an interval's fractions, so that one
#: almost all in the second colour (near the origin, near any plane) does not rank first by chance.
FLOOR = 0.1
#: Axes of up to this many cells are searched exhaustively by :func:`dominant` and :func:`subspace`;
#: longer ones on a grid of about this many cells (each costs the square of its ends a pixel).
EXHAUSTIVE = 64
#: Two boxes must leave at most this fraction's inverse of the error one box leaves (module notes).
EXPLAINS = 8.0
#: Two rectangles are two regions where, on one axis at least, this many cells lie between them.
GAP = 1.0
#: Two regions' colours differ where the chi-square of the second's part across their sum exceeds this:
#: noise alone (two degrees of freedom) reaches ``2 ln 1000`` at one pair in a thousand (:func:`one_colour`).
COLOURS = 2.0 * np.log(1000.0)


@dataclass(frozen=True)
class TwoBoxes:
    """The two-box fit of some pixels of one face.

    Attributes
    ----------
    take : (n,) bool
        Where the two boxes pay for themselves (module notes).
    R1, R2 : (n, 3) float64
        The regions' coefficients, in the profiles' units; ``R1 + R2`` is the ``R`` given.
    bounds1, bounds2 : (n, 4) float64
        ``(lo_x, hi_x, lo_y, hi_y)`` of each region, in cells.
    error : (n,) float64
        The squared error of the stripe photographs with both boxes.
    """

    take: np.ndarray
    R1: np.ndarray
    R2: np.ndarray
    bounds1: np.ndarray
    bounds2: np.ndarray
    error: np.ndarray


def two_boxes(
    offsets: list[np.ndarray],
    R: np.ndarray,
    axes: list[tuple[np.ndarray, np.ndarray, AxisGrid]],
    one_error: np.ndarray,
    *,
    variance: float,
    penalty: float,
    r_min: float,
    explained: float = np.inf,
    subtexel: int = 0,
    margin: float = 0.0,
) -> TwoBoxes:
    """Two boxes of one face for each pixel, and where they pay for themselves (module notes).

    Parameters
    ----------
    offsets : [(n, Jx, 3), (n, Jy, 3)] float64
        ``d^j`` of each axis' stripe photographs (:mod:`extraction.tiles`).
    R : (n, 3) float
        The face's coefficient from the solids: the two regions' sum.
    axes : [(prefix, table, grid), (prefix, table, grid)]
        Per axis the profiles' prefix sums ``(N + 1, J * 3)``, their
        :func:`~extraction.intervals.face_table` ``(N + 1, N + 1, 3)`` and
        :class:`~extraction.intervals.AxisGrid`.
    one_error : (n,) float
        The stripe photographs' squared error with the pixel's one box.
    variance : float
        A residual value's noise variance.
    penalty : float
        What the second box costs, in squared residuals over ``variance``
        (:func:`extraction.tiles.box_penalty`).
    r_min : float
    explained : float
        A fit whose mean squared residual a value is at most this explains
        the photographs (the caller's criterion against the noise); a pair
        of one colour must (module notes).
    subtexel : int
        Halvings of a cell by which sides are refined (0: whole cells).
    margin : float
        A sub-cell move must lower the error by more than this.

    Returns
    -------
    TwoBoxes

    Examples
    --------
    A pixel that sees, on 16 texels of magenta and green Gray-code stripes,
    columns ``[3, 4)`` and rows ``[5, 7)`` with one colour and ``[12, 13)``,
    ``[1, 2)`` with another:

    >>> from extraction.intervals import axis_grid, face_table, interval_means, prefix_sums
    >>> from extraction.patterns import PatternSequence
    >>> seq = PatternSequence(16)
    >>> prefix = prefix_sums(np.stack([seq.profile(p) for p in seq.stripes("x")]).astype(float))
    >>> axis = (prefix, face_table(prefix), axis_grid(16, texels=16, coarse_cells=16, depth=None))
    >>> r1, r2 = np.array([[0.5, 0.3, 0.1]]), np.array([[0.1, 0.2, 0.4]])
    >>> def seen(lo, hi, r):
    ...     return r[:, None] * interval_means(prefix, np.array([lo]), np.array([hi])).reshape(1, -1, 3)
    >>> d = [seen(3, 4, r1) + seen(12, 13, r2), seen(5, 7, r1) + seen(1, 2, r2)]
    >>> fit = two_boxes(d, r1 + r2, [axis, axis], np.ones(1), variance=1e-6, penalty=40.0, r_min=0.01)
    >>> bool(fit.take[0]), fit.bounds1[0].tolist(), fit.bounds2[0].tolist(), np.round(fit.R1[0], 3).tolist()
    (True, [3.0, 4.0, 5.0, 7.0], [12.0, 13.0, 1.0, 2.0], [0.5, 0.3, 0.1])
    """
    R = np.asarray(R, np.float64)
    n = len(R)
    prefixes = [prefix for prefix, _, _ in axes]
    # 1. per axis the best pair of the intervals nearest the colours' plane
    first, second, coefficient = [], [], []
    for d, (prefix, table, grid) in zip(offsets, axes):
        one, two, c = _best_pair(d, R, prefix, *subspace(d, R, prefix, keep=STARTS))
        first.append(one)
        second.append(two)
        coefficient.append(c)
    # 2. pair y's intervals with x's by their coefficients
    c_x, c_y = coefficient
    swap = np.sum((c_x - (R - c_y)) ** 2, axis=1) < np.sum((c_x - c_y) ** 2, axis=1)
    (lo_y, hi_y), (lo2_y, hi2_y) = first[1], second[1]
    first[1] = (np.where(swap, lo2_y, lo_y), np.where(swap, hi2_y, hi_y))
    second[1] = (np.where(swap, lo_y, lo2_y), np.where(swap, hi_y, hi2_y))
    a = _split(offsets, R, prefixes, first, second)
    # 3. alternate: each region searched with the other's light taken away, the coefficients shared; in the
    # last round every start's pair refined below a cell before the best is taken (module notes)
    for round_ in range(ROUNDS):
        levels = subtexel if round_ == ROUNDS - 1 else 0
        for k, (d, (prefix, table, grid)) in enumerate(zip(offsets, axes)):
            lo, hi, _ = dominant(d, prefix, table, keep=ROUND_STARTS, coefficient=a)
            starts = (np.concatenate([first[k][0][:, None], lo], axis=1), np.concatenate([first[k][1][:, None], hi], axis=1))
            first[k], second[k] = _pairs(d, R, a, starts, prefix, table, grid, levels=levels, margin=margin)
        a = _split(offsets, R, prefixes, first, second)
    b = R - a
    error = sum(
        _squared(d - _light(prefix, *first[k], a, d.shape) - _light(prefix, *second[k], b, d.shape))
        for k, (d, prefix) in enumerate(zip(offsets, prefixes))
    )
    bounds1 = np.stack([*first[0], *first[1]], axis=1).astype(np.float64)
    bounds2 = np.stack([*second[0], *second[1]], axis=1).astype(np.float64)
    light = np.all(a >= -r_min, axis=1) & np.all(b >= -r_min, axis=1)
    light &= np.any(a > r_min, axis=1) & np.any(b > r_min, axis=1)
    v, one_error = max(variance, 1e-300), np.asarray(one_error, np.float64)
    take = apart(bounds1, bounds2) & light & (error / v + penalty < one_error / v) & (EXPLAINS * error <= one_error)
    # Where the colours are one, each stripe photograph says one number about the pair, and only a fit to
    # the noise tells that it sees two regions (module notes)
    single = one_colour(offsets, R, b, prefixes, bounds1, bounds2, variance=v)
    photographs = sum(d.shape[1] for d in offsets)
    values = np.where(single, 1, 2) * photographs
    unknowns = 8 + np.where(single, 1, 3)  # the sides and the split
    take &= (values > unknowns + 1) & (~single | (error <= explained * 3 * photographs))
    return TwoBoxes(take=take.reshape(n), R1=a, R2=b, bounds1=bounds1, bounds2=bounds2, error=error)


def rounding(
    offsets: list[np.ndarray], R: np.ndarray, prefixes: list[np.ndarray], bounds: np.ndarray, *, step: float
) -> np.ndarray:
    """About the most of one box's squared error that its sides' rounding to ``step`` cells leaves.

    A side's true position ``s*`` lies within ``step / 2`` of the stored
    one ``g``, and near it the error is about quadratic in the side,
    ``e(s) = e* + k (s - s*)^2``: rounding leaves ``e(g) - e* <= k step^2 /
    4``, and the larger of ``e(g +- step) - e(g) = k (step^2 +- 2 step (g -
    s*))`` is at least ``k step^2``. So each side adds a quarter of the
    larger rise of the error one step either way (other sides held; their
    cross terms left out). Where a side sits within a cell's edge the
    curvature changes there and this may fall short (1.5% of random boxes
    0.3 to 5 cells wide on 64 cells, all narrow ones with a side near an edge).

    Parameters
    ----------
    offsets : [(n, Jx, 3), (n, Jy, 3)] float64
    R : (n, 3) float
    prefixes : [(Nx + 1, Jx * 3), (Ny + 1, Jy * 3)] float64
    bounds : (n, 4) float
        ``(lo_x, hi_x, lo_y, hi_y)`` in cells.
    step : float

    Returns
    -------
    (n,) float64

    Examples
    --------
    A pixel that sees cells ``[1, 2.3)`` of a step profile, its box stored as ``[1, 2.25)``:

    >>> from extraction.intervals import prefix_sums
    >>> prof = np.zeros((1, 4, 3)); prof[0, 2:] = 1.0
    >>> pre = prefix_sums(prof)
    >>> d = interval_means(pre, np.array([1.0]), np.array([2.3])).reshape(1, 1, 3)
    >>> box = np.array([[1.0, 2.25, 1.0, 2.3]])
    >>> left = interval_error(d, np.ones((1, 3)), pre, box[:, 0], box[:, 1])
    >>> bool(left[0] <= rounding([d, d], np.ones((1, 3)), [pre, pre], box, step=0.25)[0])
    True
    """
    total = np.zeros(len(R))
    for k, (d, prefix) in enumerate(zip(offsets, prefixes)):
        lo, hi, n = bounds[:, 2 * k], bounds[:, 2 * k + 1], len(prefix) - 1
        here = interval_error(d, R, prefix, lo, hi)
        # a side moved one step each way, not past the other (the interval keeps half a step) nor the axis' ends
        los = [np.clip(lo + move, 0.0, hi - step / 2) for move in (-step, step)]
        his = [np.clip(hi + move, lo + step / 2, n) for move in (-step, step)]
        for moved in ([(a, hi) for a in los], [(lo, b) for b in his]):
            rise = np.maximum(*(interval_error(d, R, prefix, *ends) for ends in moved)) - here
            total += np.maximum(rise, 0.0) / 4.0
    return total


def one_colour(
    offsets: list[np.ndarray], R: np.ndarray, R2: np.ndarray, prefixes: list[np.ndarray],
    bounds1: np.ndarray, bounds2: np.ndarray, *, variance: float
) -> np.ndarray:
    """Where a pair's two regions have one colour: ``R_2`` parallel to ``R`` within the noise.

    The colours differ where the chi-square of ``R_2``'s part across ``R``
    (two numbers, each of least-squares variance ``v / sum (M_1 - M_2)^2``
    per channel over every stripe photograph) exceeds :data:`COLOURS`. A
    pair that misplaces regions of one colour still has coefficients of
    that colour: each channel's photographs are the same fractions of the
    stripes' colours, so the least-squares split is the same share of
    ``R`` in every channel, and only noise moves it off.

    Parameters
    ----------
    offsets : [(n, Jx, 3), (n, Jy, 3)] float64
    R, R2 : (n, 3) float64
        The face's coefficient and the second region's.
    prefixes : [(Nx + 1, Jx * 3), (Ny + 1, Jy * 3)] float64
    bounds1, bounds2 : (n, 4) float64
    variance : float

    Returns
    -------
    (n,) bool
    """
    direction = R / np.maximum(np.linalg.norm(R, axis=1, keepdims=True), 1e-300)
    across = R2 - np.sum(R2 * direction, axis=1, keepdims=True) * direction
    spread = np.zeros(len(R))
    for k, (d, prefix) in enumerate(zip(offsets, prefixes)):
        m1 = interval_means(prefix, bounds1[:, 2 * k], bounds1[:, 2 * k + 1]).reshape(d.shape)
        m2 = interval_means(prefix, bounds2[:, 2 * k], bounds2[:, 2 * k + 1]).reshape(d.shape)
        spread += np.sum((m1 - m2) ** 2, axis=(1, 2)) / 3.0
    return np.sum(across**2, axis=1) * spread / variance <= COLOURS


def apart(bounds1: np.ndarray, bounds2: np.ndarray, *, gap: float | None = None) -> np.ndarray:
    """Whether two rectangles ``(n, 4)`` ``(lo_x, hi_x, lo_y, hi_y)`` have ``gap`` cells between them on an axis.

    >>> apart(np.array([[0, 2, 0, 2.0]]), np.array([[3, 4, 1, 2.0], [2, 4, 0, 2.0]])).tolist()
    [True, False]
    """
    between = [np.maximum(bounds2[:, 2 * k] - bounds1[:, 2 * k + 1], bounds1[:, 2 * k] - bounds2[:, 2 * k + 1])
               for k in range(2)]  # fmt: skip
    gap = GAP if gap is None else gap
    return (between[0] >= gap) | (between[1] >= gap)


def dominant(
    d: np.ndarray, prefix: np.ndarray, table: np.ndarray, *, keep: int = 1, coefficient: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pixel the ``keep`` intervals that explain the most of ``d``, with a free coefficient per channel
    or a given one.

    Every interval is tried: with ``s = sum_j d^j M^j`` and ``Q = sum_j
    (M^j)^2`` per channel (O(1) per interval from the pixel's weights
    against the prefix sums and the face's
    :func:`~extraction.intervals.mean_table`), the free coefficient
    ``s / Q`` lowers the error by ``s^2 / Q``, a given ``a`` by ``2 a s - a^2 Q``.

    Parameters
    ----------
    d : (n, J, 3) float
    prefix : (N + 1, J * 3) float64
    table : (N + 1, N + 1, 3) float64
    keep : int
    coefficient : (n, 3) float or None

    Returns
    -------
    lo, hi : (n, keep) int64
        The best first.
    coefficient : (n, keep, 3) float64

    Examples
    --------
    >>> from extraction.intervals import face_table, prefix_sums
    >>> prof = np.zeros((2, 4, 3)); prof[0, 2:] = 1.0; prof[1, 1::2] = 1.0
    >>> pre = prefix_sums(prof)
    >>> lo, hi, c = dominant(0.4 * prof[:, 2][None], pre, face_table(pre))
    >>> int(lo[0, 0]), int(hi[0, 0]), np.round(c[0, 0], 3).tolist()
    (2, 3, [0.4, 0.4, 0.4])
    """
    npix, J, _ = d.shape
    flat = np.ascontiguousarray(d, dtype=np.float64).reshape(npix, J * 3)
    given = coefficient is not None
    c = np.empty((npix, keep, 3))
    if given:
        c[:] = np.asarray(coefficient, np.float64)[:, None]
    lo, hi = np.zeros((npix, keep), np.int64), np.ones((npix, keep), np.int64)
    _dominant(flat, np.ascontiguousarray(prefix, dtype=np.float64), table, _ends(len(prefix) - 1), given, lo, hi, c)
    return lo, hi, c


@njit(cache=True, nogil=True)
def _dominant(d, prefix, table, ends, given, lo_out, hi_out, c_out):
    """:func:`dominant` pixel by pixel: the weights against every interval end, then every interval."""
    n1, k = prefix.shape
    keep = lo_out.shape[1]
    g = np.empty((n1, 3))
    gains = np.empty(keep)
    for p in range(d.shape[0]):
        for x in range(n1):
            g[x, 0] = g[x, 1] = g[x, 2] = 0.0
            for i in range(k):
                g[x, i % 3] += d[p, i] * prefix[x, i]
        gains[:] = -np.inf
        for a_end in range(len(ends)):
            for b_end in range(a_end + 1, len(ends)):
                lo, hi = ends[a_end], ends[b_end]
                inv = 1.0 / (hi - lo)
                gain = 0.0
                for c in range(3):
                    q = table[lo, hi, c]
                    s = (g[hi, c] - g[lo, c]) * inv
                    if given:
                        a = c_out[p, 0, c]
                        gain += 2.0 * a * s - a * a * q
                    elif q > 1e-300:
                        gain += s * s / q
                if gain > gains[keep - 1]:
                    j = keep - 1
                    while j > 0 and gains[j - 1] < gain:
                        gains[j], lo_out[p, j], hi_out[p, j] = gains[j - 1], lo_out[p, j - 1], hi_out[p, j - 1]
                        j -= 1
                    gains[j], lo_out[p, j], hi_out[p, j] = gain, lo, hi
        if not given:
            for j in range(keep):
                blo, bhi = lo_out[p, j], hi_out[p, j]
                inv = 1.0 / (bhi - blo)
                for c in range(3):
                    q = table[blo, bhi, c]
                    c_out[p, j, c] = (g[bhi, c] - g[blo, c]) * inv / q if q > 1e-300 else 0.0


def subspace(d: np.ndarray, R: np.ndarray, prefix: np.ndarray, *, keep: int) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel the ``keep`` intervals whose stripe fractions lie nearest the plane the colours span.

    Each channel's profile is two levels, a stripe's two colours: the mean
    over an interval is ``base_c + span_c f`` with ``f^j`` the fraction of
    the interval in the first colour at photograph ``j``. So a pixel that sees two
    regions has ``z_c = (d_c - R_c base_c) / span_c = R_1c f_1 + R_2c f_2``:
    where the regions' colours differ, the three channels' ``z`` span the
    plane of ``f_1`` and ``f_2``, whose intervals lie in it (the rest of its
    top two singular directions is noise). Intervals are ranked by their
    fractions' squared distance from that plane over their squared length.

    Parameters
    ----------
    d : (n, J, 3) float
    R : (n, 3) float
    prefix : (N + 1, J * 3) float64
    keep : int

    Returns
    -------
    lo, hi : (n, keep) int64
    """
    n, J, _ = d.shape
    cells = np.diff(prefix, axis=0).reshape(-1, J, 3)
    low, high = cells.min(axis=(0, 1)), cells.max(axis=(0, 1))
    flat = cells.reshape(-1, 3) - cells.reshape(-1, 3).mean(axis=0)
    first = int(np.argmax(high - low))
    sign = np.where(flat.T @ flat[:, first] >= 0.0, 1.0, -1.0)
    base = np.where(sign > 0, low, high)
    span = np.where(high - low > 1e-9, sign * (high - low), np.inf)
    fractions = (cells[:, :, first] - base[first]) / span[first]  # (N, J)
    z = (np.asarray(d, np.float64) - R[:, None, :] * base) / span  # (n, J, 3); a flat channel gives 0
    plane = np.linalg.svd(z, full_matrices=False)[0][:, :, :2]  # (n, J, 2)
    table = np.zeros((len(fractions) + 1, J))
    table[1:] = np.cumsum(fractions, axis=0)
    lo, hi = np.zeros((n, keep), np.int64), np.ones((n, keep), np.int64)
    _nearest(table, np.ascontiguousarray(plane), _ends(len(fractions)), lo, hi)
    return lo, hi


@njit(cache=True, nogil=True)
def _nearest(table, plane, ends, lo_out, hi_out):
    """:func:`subspace`'s ranking of every interval, pixel by pixel, keeping the nearest."""
    n1, J = table.shape
    keep = lo_out.shape[1]
    f = np.empty(J)
    scores = np.empty(keep)
    for p in range(plane.shape[0]):
        scores[:] = np.inf
        for a_end in range(len(ends)):
            for b_end in range(a_end + 1, len(ends)):
                lo, hi = ends[a_end], ends[b_end]
                inv = 1.0 / (hi - lo)
                length, u, v = 0.0, 0.0, 0.0
                for j in range(J):
                    f[j] = (table[hi, j] - table[lo, j]) * inv
                    length += f[j] * f[j]
                    u += plane[p, j, 0] * f[j]
                    v += plane[p, j, 1] * f[j]
                score = max(length - u * u - v * v, 0.0) / (length + FLOOR)
                if score < scores[keep - 1]:
                    k = keep - 1
                    while k > 0 and scores[k - 1] > score:
                        scores[k], lo_out[p, k], hi_out[p, k] = scores[k - 1], lo_out[p, k - 1], hi_out[p, k - 1]
                        k -= 1
                    scores[k], lo_out[p, k], hi_out[p, k] = score, lo, hi


def _best_pair(
    d: np.ndarray, R: np.ndarray, prefix: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray], np.ndarray]:
    """Of every two of the intervals ``(n, K)``, the pair whose split of ``R`` explains ``d`` best.

    Returns the first and second intervals, ``((n,) int64, (n,) int64)`` each, and the first's coefficient ``(n, 3)``.
    """
    n, K = lo.shape
    m = interval_means(prefix, lo.reshape(-1), hi.reshape(-1)).reshape(n, K, *d.shape[1:])
    pick, coefficient = np.zeros((n, 2), np.int64), np.zeros((n, 3))
    _pair_rows(np.ascontiguousarray(d, dtype=np.float64), np.ascontiguousarray(R, dtype=np.float64), m, pick, coefficient)
    rows = np.arange(n)
    first = (lo[rows, pick[:, 0]], hi[rows, pick[:, 0]])
    second = (lo[rows, pick[:, 1]], hi[rows, pick[:, 1]])
    return first, second, coefficient


@njit(cache=True, nogil=True)
def _pair_rows(d, R, m, pick, coefficient):
    """:func:`_best_pair` pixel by pixel: per pair and channel ``R_1`` from ``d - R M_2 = R_1 (M_1 - M_2)``."""
    npix, K, J, channels = m.shape
    a = np.empty(channels)
    for p in range(npix):
        best = np.inf
        for i in range(K):
            for j in range(i + 1, K):
                e = 0.0
                for c in range(channels):
                    top, bottom = 0.0, 0.0
                    for k in range(J):
                        diff = m[p, i, k, c] - m[p, j, k, c]
                        top += (d[p, k, c] - R[p, c] * m[p, j, k, c]) * diff
                        bottom += diff * diff
                    a[c] = top / bottom if bottom > 1e-12 else R[p, c] / 2.0
                    for k in range(J):
                        r = d[p, k, c] - R[p, c] * m[p, j, k, c] - a[c] * (m[p, i, k, c] - m[p, j, k, c])
                        e += r * r
                if e < best:
                    best = e
                    pick[p, 0], pick[p, 1] = i, j
                    coefficient[p] = a


def _free(d: np.ndarray, prefix: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, ...]:
    """Intervals ``(n, K)`` with each one's free coefficient ``(n, K, 3)``, the least-squares one per channel."""
    n, K = lo.shape
    m = interval_means(prefix, lo.reshape(-1), hi.reshape(-1)).reshape(n, K, *d.shape[1:])
    top = np.einsum("njc,nkjc->nkc", d, m)
    bottom = np.einsum("nkjc,nkjc->nkc", m, m)
    return lo, hi, np.where(bottom > 1e-12, top / np.where(bottom > 1e-12, bottom, 1.0), 0.0)


def _pairs(
    d: np.ndarray,
    R: np.ndarray,
    a: np.ndarray,
    starts: tuple[np.ndarray, np.ndarray],
    prefix: np.ndarray,
    table: np.ndarray,
    grid: AxisGrid,
    *,
    levels: int = 0,
    margin: float = 0.0,
) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """One axis' best pair of intervals from several starts of the first region's.

    From each start ``[lo_k, hi_k)`` with the first region's coefficient
    ``a``, the second interval that explains the rest with ``R - a``, then
    the first again with the second's light taken away; with ``levels``,
    each pair's sides are then refined below a cell (the first's with the
    second's light taken away, then the second's), and the pair of least
    error wins.

    Parameters
    ----------
    d : (n, J, 3) float64
    R, a : (n, 3) float64
    starts : (lo, hi)
        ``(n, K)`` int each: the first region's starts.
    levels : int
        Halvings of a cell by which sides are refined (0: whole cells).
    margin : float
        A sub-cell move must lower the error by more than this.

    Returns
    -------
    first, second : ((n,) int64 or float64, (n,) int64 or float64)
    """
    lo_s, hi_s = starts
    n = len(R)
    best = np.full(n, np.inf)
    first = (np.zeros(n), np.ones(n))
    second = (np.zeros(n), np.ones(n))
    for k in range(lo_s.shape[1]):
        rest = d - _light(prefix, lo_s[:, k], hi_s[:, k], a, d.shape)
        lo2, hi2, _ = search(rest, R - a, prefix, table, grid)
        rest = d - _light(prefix, lo2, hi2, R - a, d.shape)
        lo1, hi1, e = search(rest, a, prefix, table, grid)
        if levels:
            lo1, hi1, e = refine_fraction(rest, a, prefix, lo1, hi1, e, levels=levels, margin=margin)
            rest = d - _light(prefix, lo1, hi1, a, d.shape)
            lo2, hi2, e = refine_fraction(rest, R - a, prefix, lo2, hi2, e, levels=levels, margin=margin)
        better = e < best
        best[better] = e[better]
        for out, new in ((first, (lo1, hi1)), (second, (lo2, hi2))):
            for side, value in zip(out, new):
                side[better] = value[better]
    return first, second


def _ends(n: int) -> np.ndarray:
    """The interval ends :func:`dominant` and :func:`subspace` try on an axis of ``n`` cells: every cell's
    up to :data:`EXHAUSTIVE` cells, else a grid of about that many (the rounds' searches refine them).

    >>> _ends(8).tolist(), _ends(512)[:3].tolist(), len(_ends(512))
    ([0, 1, 2, 3, 4, 5, 6, 7, 8], [0, 8, 16], 65)
    """
    step = -(-n // EXHAUSTIVE)
    return np.unique(np.append(np.arange(0, n, step), n)).astype(np.int64)


def _light(prefix: np.ndarray, lo: np.ndarray, hi: np.ndarray, R: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """``R M(T^j, [lo, hi))`` of every stripe photograph, ``shape`` ``(n, J, 3)``."""
    return R[:, None, :] * interval_means(prefix, lo, hi).reshape(shape)


def _squared(e: np.ndarray) -> np.ndarray:
    return np.sum(e * e, axis=(1, 2))


def _split(
    offsets: list[np.ndarray], R: np.ndarray, prefixes: list[np.ndarray], first: list, second: list
) -> np.ndarray:
    """The first region's coefficient ``(n, 3)``: per channel least squares over both axes' photographs.

    ``d - R M_2 = R_1 (M_1 - M_2)``, the same ``R_1`` for both axes (module notes).
    """
    top = np.zeros_like(R)
    bottom = np.zeros_like(R)
    for d, prefix, one, two in zip(offsets, prefixes, first, second):
        m1 = interval_means(prefix, *one).reshape(d.shape)
        m2 = interval_means(prefix, *two).reshape(d.shape)
        diff = m1 - m2
        top += np.sum((d - R[:, None, :] * m2) * diff, axis=1)
        bottom += np.sum(diff * diff, axis=1)
    return np.where(bottom > 1e-12, top / np.where(bottom > 1e-12, bottom, 1.0), R / 2.0)
