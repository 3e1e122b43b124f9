r"""Camera response recovery from bracketed exposures of a static scene.

A camera stores ``Z = f(E t)`` per channel: exposure ``E t`` through a smooth
monotone response with a black level, a toe, a shoulder and a clip point.
From photographs of one static scene at several known exposure times the
inverse ``g = f^-1`` is recovered up to a scale per channel, with Robertson,
Borman and Stevenson's model (1999) solved in one step rather than iterated:
``g`` is piecewise linear on knots over the stored values, and

.. math::

    \min_{g, x} \sum_{ij} w(Z_{ij})^2 \left(g(Z_{ij}) - t_j x_i\right)^2
        + \lambda \lVert D_2 g \rVert^2
    \quad \text{subject to} \quad g(Z_{mid}) = 1

where ``x_i`` is scene point ``i``'s exposure per second. Each ``x_i`` is
eliminated in closed form, leaving a small linear system in the knots (the
iteration converges slowly along wobbles periodic in log exposure). Unlike
Debevec's log-domain fit, ``g`` stays in linear units, so it runs down to
zero at the black level, and 16-bit values need no 8-bit quantisation.

Exposure ratios must not all be powers of one number: if every ``t_j`` is
``2**k`` times another, ``g * p(log2 g)`` with ``p`` of period one fits as
well as ``g`` (the calibration plan's bracket steps x1.5 and x4/3 in turn).

Points are ``block`` x ``block`` pixel means (less noise); blocks touching a
clipped pixel are left out, and so, where a caller names the pixels that
see the scene evenly, are blocks of several pixels not wholly among them: a
block that straddles an edge (a monitor's against the dark room) averages
stored values of two exposures, which no one exposure gives through a
non-linear response (its pixels one by one would be consistent, but their
noise biases the table more). A final isotonic regression keeps the table
monotone.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from calibration.photometry import ChannelTable
from envmatte.errors import CalibrationError, UsageError

#: The largest value is the clip when at least this fraction of all samples pile up on it...
CLIP_FRACTION = 1e-3
#: ...and this many times as many as on each value just below it.
CLIP_PILE = 4.0
#: Fewest scene points seen unclipped at two exposures or more (only those link exposures to the response).
MIN_LINKED = 32
#: Weight of the table's curvature: from 1e-4, the worst error of the virtual rig's tables (off axis,
#: 48 x 36 to 192 x 144) fell from 2.7-4.7% to 0.8-2.5%; the filmic test camera's (a sharper shoulder)
#: rose from 0.46% to 0.6% (0.1: 1.0%).
SMOOTHING = 3e-2


def clip_point(values: np.ndarray, full_scale: float) -> float:
    """The stored value at which a channel saturates.

    The largest stored value if samples pile up on it (a clipped photograph),
    else ``full_scale`` (the data never reached the clip).

    Examples
    --------
    >>> ramp = np.repeat(np.arange(0, 201), 10)  # 8-bit values up to 200, none clipped
    >>> clip_point(ramp, 255), clip_point(np.minimum(ramp, 150), 255)
    (255.0, 150.0)
    """
    top = float(values.max())
    width = max(1.0, full_scale / 256)  # a few codes of 16 bits, one of 8
    pile = np.count_nonzero(values >= top)
    below = np.count_nonzero((values >= top - 4 * width) & (values < top)) / 4
    return top if pile >= max(CLIP_FRACTION * values.size, CLIP_PILE * below) else float(full_scale)


def _blocks(a: np.ndarray, block: int) -> np.ndarray:
    """Means of ``block`` x ``block`` tiles of the last two axes (cropped to whole tiles)."""
    h, w = (a.shape[-2] // block) * block, (a.shape[-1] // block) * block
    a = a[..., :h, :w]
    return a.reshape(a.shape[:-2] + (h // block, block, w // block, block)).mean(axis=(-3, -1))


def _pava(y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted isotonic (non-decreasing) regression, pool adjacent violators."""
    means, weights, sizes = [], [], []
    for yi, wi in zip(y, w):
        means.append(yi)
        weights.append(wi)
        sizes.append(1)
        while len(means) > 1 and means[-2] > means[-1]:
            m2, w2, s2 = means.pop(), weights.pop(), sizes.pop()
            wsum = weights[-1] + w2
            means[-1] = (means[-1] * weights[-1] + m2 * w2) / wsum
            weights[-1], sizes[-1] = wsum, sizes[-1] + s2
    return np.repeat(means, sizes)


def _hat_rows(z: np.ndarray, knots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of knot values at ``z``: left knot index and the weight of the right one."""
    k = np.clip(np.searchsorted(knots, z, side="right") - 1, 0, len(knots) - 2)
    return k, (z - knots[k]) / (knots[k + 1] - knots[k])


def _black_level(grid: np.ndarray, g: np.ndarray) -> float:
    """The stored value at zero exposure: where the table's lowest rise, extended down, reaches zero.

    The lowest rise is the chord from the first knot to the first knot above
    it: the isotonic regression often pools the first knots of a noisy toe
    into a flat step, and a flat segment reaches zero nowhere. (Putting the
    black level just below the first knot instead made a segment so steep
    that a dark pixel read thousands of times the white below it.) Not below
    0, and at least 1e-3 below the first knot (the table's values increase
    strictly); where ``g`` starts at zero the table is 0 up to that knot.
    """
    lo = float(grid[0])
    rises = np.nonzero(g > g[0])[0]
    if g[0] <= 0 or rises.size == 0:
        return lo - 1e-3
    slope = (g[rises[0]] - g[0]) / (grid[rises[0]] - lo)
    return float(np.clip(lo - g[0] / slope, 0.0, lo - 1e-3))


def recover_channel(
    stack: np.ndarray,
    exposures_s: np.ndarray,
    *,
    full_scale: float,
    block: int = 4,
    points: int = 4096,
    knots: int = 128,
    smoothing: float = SMOOTHING,
    seen: np.ndarray | None = None,
) -> ChannelTable:
    """One channel's inverse response from a bracket.

    Parameters
    ----------
    stack : ndarray of shape (J, H, W)
        Stored values of the channel, one image per exposure.
    exposures_s : ndarray of shape (J,)
    full_scale : float
        The largest storable value (65535 for 16 bits).
    block : int
        Smallest side of the pixel tiles averaged into one scene point; it
        grows so that there are at most ``points`` points.
    knots : int
        Knots of the table, evenly spaced over the valid range.
    smoothing : float
        Weight of the table's curvature against the data.
    seen : ndarray of shape (H, W), bool, optional
        The pixels that see one level each, away from any edge: blocks of
        several pixels are points only wholly among them (by default every
        block is).

    Returns
    -------
    ChannelTable
        ``linear`` normalised to 1 at the middle of the valid range.

    Raises
    ------
    CalibrationError
        When fewer than ``MIN_LINKED`` scene points are unclipped at two exposures or more.
    """
    z = stack.astype(np.float64)
    clip = clip_point(z, full_scale)
    floor = float(z.min())
    # A pixel on the clip (or on zero, where a black level of 0 cuts noise off) carries no exposure.
    bad = (z >= clip) | ((z <= floor) & (floor <= 0))
    block = max(block, int(np.ceil(np.sqrt(z.shape[1] * z.shape[2] / points))))
    if seen is not None and block > 1:  # one pixel sums its light linearly: a point even on an edge
        bad |= ~np.asarray(seen, bool)
    zb = _blocks(z, block).reshape(len(z), -1).T  # (points, J)
    ok = _blocks(bad.astype(np.float64), block).reshape(len(z), -1).T == 0
    t = np.broadcast_to(np.asarray(exposures_s, dtype=np.float64), zb.shape)[ok]
    zs, point = zb[ok], np.nonzero(ok)[0]
    linked = int(np.count_nonzero(ok.sum(axis=1) >= 2))
    if linked < MIN_LINKED:
        raise CalibrationError(
            f"only {linked} of {len(zb)} scene points are unclipped at two exposures or more (at least "
            f"{MIN_LINKED} needed): the bracket cannot determine the response; lower the base exposure "
            "if the reference face's grey ramp clips, or photograph more stops"
        )
    lo, hi = float(zs.min()), float(zs.max())
    if hi - lo < 1e-3 * full_scale:
        raise UsageError("the bracket shows one stored value only; photograph a scene with light in it")
    grid = np.linspace(lo, hi, knots)
    k, u = _hat_rows(zs, grid)
    # A hat that trusts mid-range values most: the toe is noisy, the shoulder flat.
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    w2 = (np.exp(-4.0 * ((zs - mid) / half) ** 2) + 1e-2) ** 2
    # Least squares of g(Z_ij) = t_j x_i with each x_i eliminated (its optimum for a given g):
    # minimise g' Q g, Q = sum w2 a a' - sum_i v_i v_i' / s_i, v_i = sum_j w2 t_j a_ij, s_i = sum_j w2 t_j^2.
    q = np.zeros((knots, knots))
    for ka, ua in ((k, 1 - u), (k + 1, u)):
        for kb, ub in ((k, 1 - u), (k + 1, u)):
            np.add.at(q, (ka, kb), w2 * ua * ub)
    v = np.zeros((len(zb), knots))
    np.add.at(v, (point, k), w2 * t * (1 - u))
    np.add.at(v, (point, k + 1), w2 * t * u)
    s = np.bincount(point, w2 * t * t, len(zb))
    seen = s > 0
    q -= (v[seen] / s[seen, None]).T @ v[seen]
    d2 = np.diff(np.eye(knots), 2, axis=0)
    q += smoothing * np.trace(q) / knots * (d2.T @ d2)
    # The homogeneous problem fixed by one constraint, g(mid) = 1: g is proportional to Q^-1 c.
    kc, uc = _hat_rows(np.array([mid]), grid)
    c = np.zeros(knots)
    c[kc[0]], c[kc[0] + 1] = 1 - uc[0], uc[0]
    g = np.linalg.solve(q, c)
    g /= c @ g
    g = _pava(g, np.bincount(k, minlength=knots) + np.bincount(k + 1, minlength=knots) + 1.0)
    black = _black_level(grid, g)
    return ChannelTable(
        values=[black, *grid.tolist()],
        linear=[0.0, *np.maximum(g, 0.0).tolist()],
        black=black,
        clip=clip,
        valid=(lo, hi),
    )


def recover_response(
    images: Sequence[np.ndarray], exposures_s: Sequence[float], *, seen: np.ndarray | None = None, **options
) -> tuple[ChannelTable, ChannelTable, ChannelTable]:
    """Each channel's inverse response from photographs of one static scene.

    Parameters
    ----------
    images : sequence of ndarray of shape (H, W, 3), uint8 or uint16
        The same scene at each exposure; several scenes (the grey ramp's
        steps) may be laid side by side in one image.
    exposures_s : sequence of float
        Exposure time of each image, seconds (only ratios matter).
    seen : ndarray of shape (H, W), bool, optional
        The pixels that see one level each, away from any edge (see
        :func:`recover_channel`).
    **options
        ``block``, ``points``, ``knots``, ``smoothing`` of :func:`recover_channel`.

    Returns
    -------
    tuple of three ChannelTable
        Red, green, blue; each scaled to 1 at its mid-range value.

    Raises
    ------
    CalibrationError
        Naming the channel whose response the photographs cannot determine.
    """
    if len(images) != len(exposures_s) or len(images) < 2:
        raise UsageError(f"need at least two images with one exposure each, got {len(images)} and {len(exposures_s)}")
    stack = np.stack([np.asarray(im) for im in images])
    if stack.ndim != 4 or stack.shape[-1] != 3 or stack.dtype not in (np.uint8, np.uint16):
        raise UsageError(f"expected (H, W, 3) uint8 or uint16 images of one shape, got {stack.shape} {stack.dtype}")
    full_scale = float(np.iinfo(stack.dtype).max)
    if seen is not None and np.shape(seen) != stack.shape[1:3]:
        raise UsageError(f"seen must be one (H, W) mask of the images' shape {stack.shape[1:3]}, got {np.shape(seen)}")
    t = np.asarray(exposures_s, dtype=np.float64)
    tables = []
    for c, name in enumerate("RGB"):
        try:
            tables.append(recover_channel(stack[..., c], t, full_scale=full_scale, seen=seen, **options))
        except CalibrationError as exc:
            raise CalibrationError(f"camera channel {name}: {exc}") from None
    return tuple(tables)


def scaled(table: ChannelTable, factor: float) -> ChannelTable:
    """The same table with its linear exposure multiplied by ``factor`` (> 0)."""
    # model_copy does not validate: keep the table plain floats, as a loaded one is.
    return table.model_copy(update={"linear": [float(v) * float(factor) for v in table.linear]})

