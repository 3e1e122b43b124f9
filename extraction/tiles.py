"""The per-pixel solve of one face over a tile of pixels (Zongker et al. 1999, sections 3.2-3.4).

:func:`solve_tile` is a pure function of plain arrays (:class:`FaceSetup`,
shared by every tile of a face, and :class:`PixelTile`), so tiles can be
mapped over any ``concurrent.futures.Executor`` or a cluster.

One model for both kinds of face
--------------------------------
Per channel, with ``q = (C - C') / (S - S')`` (:mod:`extraction.coefficients`)
and ``beta = 1 - alpha`` over the backdrop (``S = B``, the reference solids)::

    R = q - beta                      (2)
    F = C - (beta + R) S              (3)

so the colour the rectangle must explain in stripe photograph ``j`` is::

    d^j = C^j - F - beta B^j = C^j - C + (beta + R) S - beta B^j

Over a sidedrop the term ``(1 - alpha) B_1`` does not vary with the pattern:
the first sidedrop equation gives ``F + (1 - alpha) B_1 = C - R S`` from the
sidedrop's own solid photographs, so ``d^j = C^j - C + R S`` with ``R = q``:
the same expression with ``beta = 0``. This needs no photograph of the dark
backdrop ``B_1`` and no assumption that it is black, and is exactly
consistent with how ``R`` was solved; ``alpha`` and ``F`` come from the
backdrop.

In both cases the photograph of the first solid is fitted exactly (it
defines ``F``) and the second leaves ``(C' - C) + (beta + R)(S - S')``,
which is 0 wherever the channel is solved; the stripe photographs of each
axis go to :func:`extraction.intervals.search`.

References at the sensor's clip
-------------------------------
The solids' white and black, and each stripe channel's on and off, can sit
right at the sensor's clip, which holds the noise there: their mean sits
``0.4 sigma`` inside the clip (0.008 at a noise of 0.02), the gap
``S - S'`` and the profiles' contrast come out 1.6% short and ``R`` that
much too large. Before the solve (:func:`_unclipped`; the texture frame,
whose profiles are the reference photographs), each profile value and, per
channel, each solid whose tile shows at least
:data:`~extraction.coverage.CLIPPED_SHARE` of its values at the clip (and
at most :data:`~extraction.coverage.CLIPPED_MOST`) is
replaced by the level whose clipped noise has its mean
(:func:`extraction.coverage.censored_level`; one level a tile for a
clipped solid: near a clip the light is within a few deviations of it
wherever it is, and one clipped value does not tell its level). The noise
is a residual's, as if unclipped. On the glass sphere at camera noise 0.02
this is +0.3 dB, on the mirror +1.4, nothing lost at 0.002 (a clipped
object photograph, fitted as censored by EM, measured worse: the faint
reflections of the sidedrops carry too little above the clip).

Giving each pixel no more model than it needs
---------------------------------------------
Where ``|R| < r_min`` in every channel the face gets ``R = 0`` and no
rectangle (no search). Among candidate ``alpha`` whose errors tie (to
rounding) the one with the least ``|R|^2`` wins.

A boundary pixel whose backdrop rectangle comes out as its own cell sees
the backdrop straight through, twice over: ``(1 - alpha) B + R M(T, cell)``
is ``(1 - alpha + R) B``, the same for every ``(alpha + s, R + s)``, in the
photographs and in any composite. Noise, not the scene, then picks among
the nine ``alpha`` (an opaque edge comes out as, say, ``alpha = 1/4`` with
``R = 0.6`` of its own cell). Such a pixel is moved along that line to the
least ``|R|^2``, ``s = -mean(R)`` (within ``0 <= alpha <= 1``), and the
``r_min`` rule applied again: an opaque or grey edge becomes a plain
``alpha`` with no environment, a coloured one keeps only the colour
``alpha`` cannot carry. Its ``alpha`` is then off the nine-step grid.

Sub-texel rectangles
--------------------
Once a pixel's ``alpha``, ``R`` and whole-cell rectangle are chosen (and
folded), each side of a rectangle other than the pixel's own cell is refined to a fraction of a cell
(:func:`extraction.intervals.refine_fraction`) where that lowers the error
by more than :data:`MARGIN` times a residual's noise variance: a footprint
that straddles a stripe edge gets the edge's position from the fractions of
each colour it sees. Rectangles are then fractional cells.

Colour from every photograph
----------------------------
The two solids give ``R`` (and so ``F``) whatever the footprint's shape,
but from two photographs, so with all of their noise. Given the box, every
photograph is ``C^k - beta B^k = F + R m^k`` per channel, ``m^k`` the
texture's mean over the box, and a straight-line fit over all of them has
far less noise but carries any mismatch of the footprint. Between the two
lie the photographs whose stripes are all on or all off over the cells
the box touches: there the pattern's value over the box is known exactly,
as a solid's is, so their line carries only the mismatch of a footprint
that reaches past its box. The three estimates (solids, uniform
photographs, all photographs) are weighted by their inverse variances:
the solids' from the measured noise, the others' from what their own
residuals leave (noise and mismatch); ``F`` given that ``R`` likewise by
its own estimates' (the solid one photograph, each line's mean point a
mean over its photographs: weighted as ``R``'s, the solids kept nearly all
of ``F``'s weight at low noise; now +0.1 to +0.2 dB on the posed camera's
glass sphere, magnifier and thick lens, up to +0.1 at noise 0.02,
nothing lost). On the glass sphere at camera noise
0.02 the fit over all photographs gains 1.3 to 1.5 dB and the uniform
photographs another 0.2 (a guard of cells around the box, against
footprints that reach past it, measured worse); at 0.002 the solids keep
almost all the weight.

Colour where a face has no rectangle
------------------------------------
There every photograph of the face is ``C^j = F + (1 - alpha) B^j``
(a sidedrop's, with ``beta = 0``: the backdrop's black through the
object), so ``F`` is the mean over all of them, not equation (3)'s one
photograph (:func:`_plain_level`). Where ``alpha = 1`` the values are as
photographed, and a channel clipped at the sensor's black or white in
some of them gives the censored-normal level of the mean
(:func:`extraction.coverage.censored_level`): the mean of noise clipped at
a level ``z`` deviations inside the clip is biased by up to ``0.4 sigma``;
leaving the clipped values out biases it more (from ``+0.8 sigma`` at the
clip itself), the censored level by under ``0.03 sigma`` at any level.
Where no face has a rectangle and ``alpha = 1``, every photograph of every
face shows ``F``: :func:`extraction.extract.assemble` takes the mean of
the faces' (:attr:`TileResult.level`), ``1 / (faces * photos)`` of one
photograph's noise variance. On the diffuse object (64 texels, 14
photographs a face, three faces) this is 53.9 -> 68.4 dB texture-aligned
(65.0 from the backdrop's photographs alone), 52.2 -> 67.0 in the camera's
frame (with the flat field's black solid unclipped,
:func:`calibration.photometry.unclipped_black`); the mirror 52.4 -> 55.2.

The least model that explains the photographs
---------------------------------------------
Each face of each pixel then keeps its rectangle only where it explains the
photographs better than no environment at all, by more than it costs: the
Bayesian information criterion against the noise variance ``v`` of a
residual value, measured where the empty model is exact (object minus
reference photographs on the background pixels,
:func:`extraction.coverage.residual_variance`). Over ``n = 3 (photos - 1)``
values (the first solid defines ``F`` and is fitted exactly), a model
scores ``E / v`` plus what it costs: nothing for none, and for a box
:func:`box_penalty`, ``ln n`` for each of ``R``'s three numbers and, for
each axis, ``2 ln N``, what noise alone gains as the best of the ``N``
intervals the search tries (BIC's ``ln n`` for each side as if it were a
number fitted, 7 ln n in all, kept a box that noise invented at 17% of an
opaque object's pixels at camera noise 0.02, 6% now; the diffuse object at
that noise 40.6 -> 43.3 dB, nothing else by more than 0.15 dB, and at the
default noise nothing but the posed camera's diffuse object, +0.3). None
is the pixel as ``F + (1 - alpha) B`` alone: ``alpha = 1`` off the boundary, and on
the boundary the ``alpha`` that fits the two solids with ``R = 0``
(``1 - alpha`` the mean of ``q`` over the solved channels). A face whose
best model still leaves a mean squared residual above :data:`UNEXPLAINED`
times the noise's is flagged: no model of this extraction explains it (a
rim that sees two regions, rough glass, a misregistered frame).

A sidedrop through the backdrop's black
---------------------------------------
While a face shows its patterns the other monitors are black, so a
sidedrop's photographs are ``black + R (m - m')`` per channel, ``black``
the pixel's colour with every monitor black and ``m'`` the black solid's
level: the photograph the backdrop's fit models as ``F + (1 - alpha + R) S'``
from all of its photographs (:attr:`TileResult.black`). Through that
point a sidedrop's line has one unknown, where its own colour fit spends
its photographs on the intercept as well; where the idle monitors show the
black solid (:attr:`FaceSetup.pin`), :func:`extraction.extract.assemble`
adds that line as a fourth estimate (:func:`pin_to_black`, from the sums
the tiles return). Its ``R`` is also what judges a sidedrop's box, in
place of :func:`_select`'s ``R`` from the two solids: the box stays where
the ``chi^2`` of ``R`` through ``black`` against its own noise pays for it,
:func:`box_penalty` (``ln n`` for each of ``R``'s numbers, and for each
axis ``2 ln N``, the chi-square that noise alone gains as the best of the
``N`` intervals the search tries: a sidedrop's faint reflections are
where noise invents boxes). At camera noise 0.02 (64 x 64) this takes the
glass sphere from 35.3 to 36.1 dB over the smooth backgrounds, the
magnifier from 35.7 to 37.7, the mirror from 35.2 to 36.4; at 0.002
nothing moves by more than 0.1 dB but the mirror (+0.3).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from extraction import gaussian, regions
from extraction.coverage import CLIPPED_MOST, CLIPPED_SHARE, censored_level
from extraction.coefficients import backdrop_reflectance, color_ratio, foreground
from extraction.intervals import (
    AxisGrid,
    KeptArrays,
    face_table,
    interval_error,
    interval_means,
    pairwise_sum,
    refine_fraction,
    search,
)

#: Errors (mean squared, per photograph) closer than this count as a tie.
TIE = 1e-9
#: A sub-cell move of a rectangle's side must lower the squared error by
#: more than this many times a residual's noise variance.
MARGIN = 4.0
#: Of a box's parameters, those fitted as numbers: ``R``'s three (:func:`box_penalty`).
BOX_COLOURS = 3
#: A face is unexplained where its mean squared residual exceeds this many
#: times a residual's noise variance (measured as if unclipped,
#: :func:`extraction.coverage.residual_variance`): the mean of 27 squared
#: unit normals exceeds 3 by chance in under 1e-6.
UNEXPLAINED = 3.5
#: Floor of the noise variance for the criteria, so a noiseless synthetic
#: camera still prefers the smaller of two exact models.
VARIANCE_FLOOR = 1e-8


@dataclass(frozen=True)
class AxisSetup:
    """One axis of the search: the texture profiles' prefix sums and the grid.

    Attributes
    ----------
    prefix : (n + 1, J * 3) float64
        :func:`extraction.intervals.prefix_sums` of the backdrop's reference
        photographs of this axis' stripes.
    grid : AxisGrid
    blurred : ndarray or None
        :func:`extraction.gaussian.blurred_table` of the same profiles, for
        Gaussian footprints; None where they are not searched.
    ladder : (K,) float64 or None
        Its sigmas.
    """

    prefix: np.ndarray
    grid: AxisGrid
    blurred: np.ndarray | None = None
    ladder: np.ndarray | None = None


@dataclass(frozen=True)
class FaceSetup:
    """What every tile of one face shares.

    Attributes
    ----------
    axes : (AxisSetup, AxisSetup)
        The ``x`` (columns) and ``y`` (rows) axes.
    backdrop : bool
        True for the backdrop, where ``(1 - alpha) B^j`` varies with the
        pattern; False for a sidedrop.
    alphas : (k,) float64
        Candidate ``alpha`` of boundary pixels, ending with 1.
    guard, r_min : float
        As in :class:`extraction.settings.ExtractionSettings`.
    photos : int
        Photographs per face, ``n``, for the mean residual.
    subtexel : int
        Halvings of a cell by which rectangle sides are refined (0: whole cells).
    variance : float
        The noise variance of one residual value
        (:func:`extraction.coverage.residual_variance`).
    select : bool
        Drop rectangles that do not pay for their parameters (module notes).
    pin : bool
        A sidedrop whose idle monitors show its black solid: its colour
        fit's sums go to :func:`pin_to_black`, which also judges its boxes
        where ``select`` (the tile keeps every one), and which are boxes,
        never Gaussians.
    regions : bool
        Pixels one box leaves unexplained may take two (:mod:`extraction.regions`;
        not on a ``pin`` face, whose boxes are judged later).
    """

    axes: tuple[AxisSetup, AxisSetup]
    backdrop: bool
    alphas: np.ndarray
    guard: float
    r_min: float
    photos: int
    subtexel: int = 0
    variance: float = 0.0
    select: bool = False
    pin: bool = False
    regions: bool = False


@dataclass(frozen=True)
class PixelTile:
    """The photographs of one face at ``P`` pixels.

    Attributes
    ----------
    C, C2 : (P, 3) float32
        The object over the first and second solid (``solid-0``, ``solid-1``).
    S, S2 : (P, 3) float32
        The backdrop's reference photographs of the solids.
    objects : ((P, Jx, 3), (P, Jy, 3)) float32
        The object over the ``x`` and ``y`` stripes, the coarsest first.
    references : ((P, Jx, 3), (P, Jy, 3)) float32 or None
        The backdrop's reference photographs of the stripes; None for a
        sidedrop, whose model does not use them.
    boundary : (P,) bool
        Pixels whose ``alpha`` is searched; the others have ``alpha = 1``.
    own : (P, 4) int64
        ``(lo_x, hi_x, lo_y, hi_y)``: the cell of the profiles each pixel
        sees directly (:func:`extraction.frame.cell_bounds`).
    gain, offset : (P, 3) float32 or None
        Where the profiles are the camera's stripe colours as fractions
        (:mod:`extraction.frame`), each pixel's texture is
        ``offset + gain * profile``: its ``B - B'`` and ``B'``. None where
        the profiles are the reference photographs themselves.
    """

    C: np.ndarray
    C2: np.ndarray
    S: np.ndarray
    S2: np.ndarray
    objects: tuple[np.ndarray, np.ndarray]
    references: tuple[np.ndarray, np.ndarray] | None
    boundary: np.ndarray
    own: np.ndarray
    gain: np.ndarray | None = None
    offset: np.ndarray | None = None


@dataclass(frozen=True)
class TileResult:
    """The solve of one tile.

    Attributes
    ----------
    alpha : (P,) float32
    R : (P, 3) float32
    bounds : (P, 4) float64
        ``(lo_x, hi_x, lo_y, hi_y)`` in cells of the profiles (photograph
        pixels or texels), fractional where refined below a cell; all 0
        where the face has no rectangle.
    residual : (P,) float32
        Mean squared error per photograph at the optimum.
    unexplained : (P,) bool
        The face's best model leaves more than noise (module notes).
    gaussian : (P,) bool
        The rectangle is a Gaussian footprint's, 3 sigma either side of its
        centre (:mod:`extraction.gaussian`); else a box.
    F : (P, 3) float32 or None
        The backdrop's foreground colour (module notes); None for a sidedrop.
    black : (P, 3) float64 or None
        The backdrop's model of the photograph with every monitor black,
        ``F + (1 - alpha + R) S'``; None for a sidedrop.
    sums : (P, 7, 3) float64 or None
        A sidedrop's colour fit, for :func:`pin_to_black` once the
        backdrop's ``black`` is known, per channel: its three estimates of
        ``R`` summed with their weights, the weights' sum, then over the
        photographs the sums of ``y``, ``y^2``, ``y m``, ``m``, ``m^2``
        (``y`` the photograph, ``m`` the texture's mean over the box less
        the black solid's); all 0 where ``R`` is not fitted. None for the
        backdrop.
    level : (P, 3) float32 or None
        ``F`` as this face alone tells it where it has no rectangle: the
        mean of all its photographs, clip-aware (:func:`_plain_level`); a
        sidedrop's is the backdrop's black. :func:`extraction.extract.assemble`
        joins every face's where none has one and ``alpha = 1``.
    R2, bounds2 : (P, 3) float32 and (P, 4) float64, or None
        A second region's coefficient and rectangle where the pixel sees
        two (:mod:`extraction.regions`; ``R`` and ``bounds`` are the
        first's), 0 elsewhere; None where :attr:`FaceSetup.regions` is off.
    """

    alpha: np.ndarray
    R: np.ndarray
    bounds: np.ndarray
    residual: np.ndarray
    unexplained: np.ndarray
    gaussian: np.ndarray
    F: np.ndarray | None = None
    black: np.ndarray | None = None
    sums: np.ndarray | None = None
    level: np.ndarray | None = None
    R2: np.ndarray | None = None
    bounds2: np.ndarray | None = None


def solve_tile(setup: FaceSetup, tile: PixelTile) -> TileResult:
    """Best ``alpha``, ``R`` and rectangle of every pixel of a tile.

    Parameters
    ----------
    setup : FaceSetup
    tile : PixelTile

    Returns
    -------
    TileResult
    """
    setup, tile = _unclipped(setup, tile)
    q, solved = color_ratio(tile.C, tile.C2, tile.S, tile.S2, guard=setup.guard)
    alpha, R, bounds, error = _search(setup, tile, q, solved)
    if setup.backdrop:
        _fold_own_cells(setup, tile, solved, alpha, R, bounds, error)
    bounds = bounds.astype(np.float64)
    if setup.subtexel:
        _refine_sides(setup, tile, alpha, R, bounds, error)
    footprint = np.zeros(len(q), bool)  # True: a Gaussian footprint
    # A pinned sidedrop's boxes are judged through the backdrop's black from their colour fit, which a
    # Gaussian's pixels have none of: its reflections keep boxes.
    if setup.axes[0].blurred is not None and not setup.pin:
        footprint = _gaussian_sides(setup, tile, alpha, R, bounds, error)
    if setup.select and not setup.pin:
        _select(setup, tile, q, solved, alpha, R, bounds, error)
        footprint &= bounds[:, 1] > bounds[:, 0]
    R2, bounds2 = _second_regions(setup, tile, alpha, R, bounds, error, footprint)  # footprint too, in place
    two = np.zeros(len(q), bool) if R2 is None else bounds2[:, 1] > bounds2[:, 0]
    level = _plain_level(setup, tile, alpha)
    F, sums = _colour_fit(setup, tile, solved, alpha, R, bounds, error, footprint | two, level)
    total = R if R2 is None else R + R2
    if setup.backdrop:  # equation (3) with both regions' light
        F[two] = foreground(tile.C[two], tile.S[two], alpha[two], total[two])
    return TileResult(
        alpha=alpha.astype(np.float32),
        R=R.astype(np.float32),
        bounds=bounds,
        residual=(error / setup.photos).astype(np.float32),
        unexplained=_unexplained(error, setup.photos, setup.variance),
        gaussian=footprint,
        F=F.astype(np.float32) if setup.backdrop else None,
        black=F + (1.0 - alpha[:, None] + total) * tile.S2 if setup.backdrop else None,
        sums=sums if setup.pin else None,
        level=level.astype(np.float32),
        R2=None if R2 is None else R2.astype(np.float32),
        bounds2=bounds2,
    )


def _second_regions(
    setup: FaceSetup, tile: PixelTile, alpha: np.ndarray, R: np.ndarray, bounds: np.ndarray, error: np.ndarray,
    footprint: np.ndarray,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Where one box (or Gaussian) leaves the face unexplained, two boxes where they pay against it
    (:mod:`extraction.regions`).

    ``R``, ``bounds``, ``error`` and ``footprint`` become the first region's
    and the pair's, in place; returns the second's ``R2 (P, 3)`` and
    ``bounds2 (P, 4)``, 0 where a pixel keeps one (None where the setup
    searches none). A pixel that sees its own cell keeps it.
    """
    if not setup.regions or setup.pin:
        return None, None
    R2, bounds2 = np.zeros_like(R), np.zeros_like(bounds)
    rows, e, r_t, offsets = _left_by_box(setup, tile, alpha, R, bounds, error, footprint)
    if len(rows) == 0:
        return R2, bounds2
    prefixes = [axis.prefix for axis in setup.axes]
    one = error[rows] - e  # the stripes' part of the error the pixel's box or Gaussian leaves
    fit = regions.two_boxes(
        offsets, r_t, [(prefix, face_table(prefix), axis.grid) for prefix, axis in zip(prefixes, setup.axes)], one,
        variance=max(setup.variance, VARIANCE_FLOOR), r_min=setup.r_min, subtexel=setup.subtexel,
        explained=UNEXPLAINED * max(setup.variance, VARIANCE_FLOOR),
        penalty=box_penalty(tuple(axis.prefix.shape[0] - 1 for axis in setup.axes), 3 * (setup.photos - 1)),
        margin=max(MARGIN * setup.variance, TIE * setup.photos),
    )
    take = rows[fit.take]
    r1 = fit.R1[fit.take]
    if tile.gain is not None:  # back from the profiles' units (:func:`_profile_units`)
        gain = tile.gain[take]
        r1 = np.where(np.abs(gain) > 1e-9, r1 / np.where(np.abs(gain) > 1e-9, gain, 1.0), R[take] / 2.0)
    R2[take], R[take] = R[take] - r1, r1
    bounds[take], bounds2[take] = fit.bounds1[fit.take], fit.bounds2[fit.take]
    error[take] = e[fit.take] + fit.error[fit.take]
    footprint[take] = False
    return R2, bounds2


def _unexplained(error: np.ndarray, photos: int, variance: float) -> np.ndarray:
    """Where the squared error of a face's photographs is more than noise (module notes)."""
    return error / (3 * (photos - 1)) > UNEXPLAINED * max(variance, VARIANCE_FLOOR)


def pin_to_black(
    R: np.ndarray, sums: np.ndarray, black: np.ndarray, *, photos: int, variance: float, penalty: float | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A sidedrop's ``R`` with a fourth estimate: its line through the backdrop's all-black colour.

    A sidedrop's photographs are ``black + R (m - m')`` per channel, with
    ``black`` the pixel's colour while every monitor is black (the other
    monitors show black while a face shows its patterns) and ``m'`` the
    black solid's level. The backdrop's fit gives ``black`` from all of its
    photographs; the sidedrop's own line (:func:`_colour_fit`) spends its
    photographs on it as well. Through that point the line has one
    unknown, and its slope about twice the weight (module notes). It joins
    the three estimates of the colour fit by its inverse variance, from
    what its residual leaves (noise, and a ``black`` that misses). The box
    is then kept where that line's slope, against its own noise
    (``chi^2`` of ``R`` through ``black``), pays for the box
    (``penalty``): this judges a sidedrop's faint reflections instead of
    :func:`_select`'s ``R`` from the two solids alone (module notes).

    Parameters
    ----------
    R : (n, 3) float
        The sidedrop's coefficients from its tiles, kept where there is no fit.
    sums : (n, 7, 3) float64
        :attr:`TileResult.sums`.
    black : (n, 3) float
        :attr:`TileResult.black` of the backdrop at the same pixels.
    photos : int
        Photographs of the face.
    variance : float
        A residual's noise variance.
    penalty : float or None
        What a box costs (:func:`box_penalty`); None keeps every box.

    Returns
    -------
    R : (n, 3) float32
    residual : (n,) float32
        Mean squared error per photograph of the line of slope ``R`` through the photographs' means.
    unexplained : (n,) bool
    keep : (n,) bool
        False where the box no longer pays for itself: ``R`` is 0 there, and the rectangle is to go.
    """
    partial, weight, sy, syy, sym, sm, smm = (sums[:, k] for k in range(7))
    f = np.asarray(black, np.float64)
    fit = (weight > 0) & (smm > 1e-12)
    across = sym - f * sm  # sum (y - black) m over the photographs
    r_pin = across / np.where(fit, smm, 1.0)
    square = syy - 2.0 * f * sy + photos * f * f  # sum (y - black)^2
    w_pin = np.where(fit, smm, 1.0) * (photos - 1) / np.maximum(square - r_pin * across, 1e-300)
    r = np.where(fit, (partial + w_pin * r_pin) / np.where(fit, weight + w_pin, 1.0), R)
    # The residual of the line of that slope through the photographs' means (its best intercept: the
    # sidedrop's own F is not kept), as the tile's was; a black that misses does not count in it.
    spread_y, spread_ym, spread_m = syy - sy * sy / photos, sym - sy * sm / photos, smm - sm * sm / photos
    # Where the box is judged here (module notes): R through black against its noise, by what the box costs.
    chi = np.sum(np.where(fit, r_pin * r_pin * w_pin, 0.0), axis=1)
    keep = np.ones(len(r), bool) if penalty is None else chi > penalty
    r[~keep] = 0.0
    error = np.sum(np.maximum(spread_y - 2.0 * r * spread_ym + r * r * spread_m, 0.0), axis=1)
    return r.astype(np.float32), (error / photos).astype(np.float32), _unexplained(error, photos, variance), keep


def _unclipped(setup: FaceSetup, tile: PixelTile) -> tuple[FaceSetup, PixelTile]:
    """The references' levels where the sensor clipped them, as if it had not (module notes).

    Only where the profiles are the reference photographs themselves (the
    texture frame); a camera's stripe fractions are left as they are.
    """
    if tile.gain is not None:
        return setup, tile
    low, high, lo, hi = _clips(np.stack([tile.S, tile.S2], axis=1))
    if not (np.isfinite(lo).any() or np.isfinite(hi).any()):
        return setup, tile
    sigma = np.sqrt(max(setup.variance, VARIANCE_FLOOR) / 2.0)  # one photograph's noise
    solids = []
    for k, S in enumerate((tile.S, tile.S2)):
        share = np.mean(low[:, k] | high[:, k], axis=0)
        at = (share >= CLIPPED_SHARE) & (share <= CLIPPED_MOST)  # beyond: nothing tells its level
        level = censored_level(S.mean(axis=0, dtype=np.float64), sigma, lo, hi)
        solids.append(np.where(at, level, S).astype(np.float32))
    axes = tuple(replace(axis, prefix=unclipped_prefix(axis.prefix, sigma, lo, hi)) for axis in setup.axes)
    return replace(setup, axes=axes), replace(tile, S=solids[0], S2=solids[1])


_unclipped_prefixes = KeptArrays()


def unclipped_prefix(prefix: np.ndarray, sigma: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Prefix sums of the profiles whose every cell is unclipped (:func:`~extraction.coverage.censored_level`).

    Every tile of a face with the same clips asks for the same sums (a
    camera-sized face's profiles are 4096 cells of 33 values: most of a
    tile's :func:`_unclipped`), so each process keeps the last it made
    (:class:`~extraction.intervals.KeptArrays`). The array returned is
    read-only.

    Parameters
    ----------
    prefix : (n + 1, J * 3) float64
    sigma : float
        One photograph's noise.
    lo, hi : (3,) float64
        The clips per channel (:func:`_clips`).

    Returns
    -------
    (n + 1, J * 3) float64
    """
    prefix = np.ascontiguousarray(prefix, dtype=np.float64)
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)

    def build() -> np.ndarray:
        repeat = prefix.shape[1] // 3
        cells = censored_level(np.diff(prefix, axis=0), sigma, np.tile(lo, repeat), np.tile(hi, repeat))
        return np.concatenate([np.zeros((1, cells.shape[1])), np.cumsum(cells, axis=0)])

    return _unclipped_prefixes.get([prefix, np.float64(sigma), lo, hi], build)


def _clips(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Which photographed values sit at the sensor's clip: per channel the least and greatest value,
    where at least :data:`~extraction.coverage.CLIPPED_SHARE` of the values sit exactly there.

    Parameters
    ----------
    raw : (P, K, 3) float
        Photographs at a tile's pixels.

    Returns
    -------
    low, high : (P, K, 3) bool
        Values at the lower and at the upper clip.
    lo, hi : (3,) float64
        The clips (-inf, +inf in a channel with none).

    Examples
    --------
    >>> raw = np.array([0.0, 0.0, 0.3, 0.7, 1.0] * 20).reshape(-1, 1, 1).repeat(3, axis=2)
    >>> low, high, lo, hi = _clips(raw)
    >>> int(low.sum()), int(high.sum()), lo.tolist(), hi.tolist()
    (120, 60, [0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    """
    lo, hi = _clip_levels(raw)
    return raw <= lo, raw >= hi, lo, hi


def _clip_levels(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_clips`' ``lo, hi`` alone, ``(3,) float64``: two passes over ``raw`` and no temporaries."""
    flat = raw.reshape(-1, raw.shape[-1])
    if len(flat) == 0:
        return np.full(flat.shape[1], -np.inf), np.full(flat.shape[1], np.inf)
    lo, hi, at_lo, at_hi = _extremes(flat)
    lo, hi = lo.astype(np.float64), hi.astype(np.float64)
    size = len(flat)
    return np.where(at_lo >= CLIPPED_SHARE * size, lo, -np.inf), np.where(at_hi >= CLIPPED_SHARE * size, hi, np.inf)


@njit(cache=True, nogil=True)
def _extremes(flat):
    """Per column of ``flat`` ``(n, c)`` its least and greatest value and how many values equal each."""
    lo, hi = flat[0].copy(), flat[0].copy()
    for i in range(flat.shape[0]):
        for c in range(flat.shape[1]):
            lo[c], hi[c] = min(lo[c], flat[i, c]), max(hi[c], flat[i, c])
    at_lo, at_hi = np.zeros(flat.shape[1], np.int64), np.zeros(flat.shape[1], np.int64)
    for i in range(flat.shape[0]):
        for c in range(flat.shape[1]):
            at_lo[c] += flat[i, c] == lo[c]
            at_hi[c] += flat[i, c] == hi[c]
    return lo, hi, at_lo, at_hi


def _search(
    setup: FaceSetup, tile: PixelTile, q: np.ndarray, solved: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each pixel's best ``alpha`` of the grid (1 off the boundary), with its ``R``, rectangle and error."""
    tables = [face_table(axis.prefix) for axis in setup.axes]
    npix = len(q)
    best_e = np.full(npix, np.inf)
    best_r2 = np.zeros(npix)
    alpha = np.ones(npix)
    R = np.zeros((npix, 3))
    bounds = np.zeros((npix, 4), np.int64)
    tol = TIE * setup.photos
    for a in setup.alphas if setup.backdrop else setup.alphas[-1:]:
        rows = np.flatnonzero(tile.boundary | (a == 1.0)) if setup.backdrop else np.arange(npix)
        r = backdrop_reflectance(q[rows], solved[rows], a) if setup.backdrop else q[rows]
        none = np.all(np.abs(r) < setup.r_min, axis=1)
        r[none] = 0.0
        e, offsets = _offsets(setup, tile, rows, np.full(len(rows), a), r)
        r_t, offsets = _profile_units(tile, rows, r, offsets)
        box = np.zeros((len(rows), 4), np.int64)
        look = np.flatnonzero(~none)
        every = len(look) == len(rows)  # every pixel searched: its d as it is, not a copy
        for k, (axis, table, d) in enumerate(zip(setup.axes, tables, offsets)):
            e_axis = np.empty(len(rows))
            e_axis[none] = _squares(d[none])  # no rectangle: all of d is left
            lo, hi, e_look = search(d if every else d[look], r_t if every else r_t[look], axis.prefix, table, axis.grid)
            box[look, 2 * k], box[look, 2 * k + 1], e_axis[look] = lo, hi, e_look
            e += e_axis
        r2 = np.sum(r**2, axis=1)
        better = (e < best_e[rows] - tol) | ((e <= best_e[rows] + tol) & (r2 < best_r2[rows]))
        take = rows[better]
        best_e[take], best_r2[take], alpha[take] = e[better], r2[better], a
        R[take], bounds[take] = r[better], box[better]
    return alpha, R, bounds, best_e


def _refine_sides(
    setup: FaceSetup, tile: PixelTile, alpha: np.ndarray, R: np.ndarray, bounds: np.ndarray, error: np.ndarray
) -> None:
    """Every rectangle's sides refined to a fraction of a cell, in place (module notes).

    A pixel's own cell is left whole: there it sees the backdrop directly.
    """
    rows = np.flatnonzero((bounds[:, 1] > bounds[:, 0]) & ~np.all(bounds == tile.own, axis=1))
    if len(rows) == 0:
        return
    e, offsets = _offsets(setup, tile, rows, alpha[rows], R[rows])
    r_t, offsets = _profile_units(tile, rows, R[rows], offsets)
    margin = max(MARGIN * setup.variance, TIE * setup.photos)
    for k, (axis, d) in enumerate(zip(setup.axes, offsets)):
        lo, hi = bounds[rows, 2 * k].astype(np.int64), bounds[rows, 2 * k + 1].astype(np.int64)
        e_axis = interval_error(d, r_t, axis.prefix, lo, hi)
        bounds[rows, 2 * k], bounds[rows, 2 * k + 1], e_axis = refine_fraction(
            d, r_t, axis.prefix, lo, hi, e_axis, levels=setup.subtexel, margin=margin
        )
        e += e_axis
    error[rows] = e


def _left_by_box(
    setup: FaceSetup, tile: PixelTile, alpha: np.ndarray, R: np.ndarray, bounds: np.ndarray, error: np.ndarray,
    footprint: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
    """Pixels whose box (not their own cell) leaves them unexplained by more than its stored sides must leave.

    What a box's sides stored to ``2**-subtexel`` cells leave
    (:func:`extraction.regions.rounding`) is no footprint the box missed: a
    Gaussian or a second box fits it no better. ``footprint`` (Gaussians'
    sides, no stored box's) are judged on their error alone. Returns the
    rows, :func:`_offsets`' error there and ``R`` and ``d^j`` in the
    profiles' units (:func:`_profile_units`).
    """
    boxed = (bounds[:, 1] > bounds[:, 0]) & ~np.all(bounds == tile.own, axis=1)
    rows = np.flatnonzero(boxed & _unexplained(error, setup.photos, setup.variance))
    e, offsets = _offsets(setup, tile, rows, alpha[rows], R[rows])
    r_t, offsets = _profile_units(tile, rows, R[rows], offsets)
    prefixes = [axis.prefix for axis in setup.axes]
    stored = regions.rounding(offsets, r_t, prefixes, bounds[rows], step=0.5**setup.subtexel)
    stored[footprint[rows]] = 0.0
    left = _unexplained(error[rows] - stored, setup.photos, setup.variance)
    return rows[left], e[left], r_t[left], [d[left] for d in offsets]


def _gaussian_sides(
    setup: FaceSetup, tile: PixelTile, alpha: np.ndarray, R: np.ndarray, bounds: np.ndarray, error: np.ndarray
) -> np.ndarray:
    """Where a Gaussian footprint fits better than the box, its rectangle instead, in place; which pixels.

    Both have ``R`` and four numbers per face, so the lower error wins; only
    pixels the box leaves unexplained (:func:`_left_by_box`) are searched:
    where the box explains the photographs to the noise, the lower error a
    Gaussian of the same four numbers may reach is noise the photographs
    cannot tell from it, and the least model keeps the box.
    """
    chosen = np.zeros(len(alpha), bool)
    rows, _, r_t, offsets = _left_by_box(setup, tile, alpha, R, bounds, error, chosen)
    if len(rows) == 0:
        return chosen
    box_e, gauss_e, sides = np.zeros(len(rows)), np.zeros(len(rows)), []
    tried = np.ones(len(rows), bool)
    for k, (axis, d) in enumerate(zip(setup.axes, offsets)):
        lo, hi = bounds[rows, 2 * k], bounds[rows, 2 * k + 1]
        e_box = interval_error(d, r_t, axis.prefix, lo, hi)
        mu, sigma, e_g = gaussian.search(d, r_t, axis.blurred, axis.ladder, lo, hi, e_box)
        n = axis.prefix.shape[0] - 1
        tried &= sigma > 0
        sides.append((np.clip(mu - gaussian.SIDES * sigma, 0, n), np.clip(mu + gaussian.SIDES * sigma, 0, n)))
        box_e += e_box
        gauss_e += e_g
    better = tried & (gauss_e < box_e)
    take = rows[better]
    for k, (lo, hi) in enumerate(sides):
        bounds[take, 2 * k], bounds[take, 2 * k + 1] = lo[better], hi[better]
    error[take] += gauss_e[better] - box_e[better]
    chosen[take] = True
    return chosen


def _colour_fit(
    setup: FaceSetup,
    tile: PixelTile,
    solved: np.ndarray,
    alpha: np.ndarray,
    R: np.ndarray,
    bounds: np.ndarray,
    error: np.ndarray,
    skip: np.ndarray,
    level: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``R`` (in place) and ``F`` from every photograph as well as the solids; see the module notes.

    Rows without a box get ``F = level`` (:func:`_plain_level`); ``skip``
    (Gaussian footprints) keep their ``R`` and equation (3). Also returns
    :attr:`TileResult.sums`, ``(P, 7, 3)``.
    """
    seen = alpha if setup.backdrop else np.ones(len(alpha))  # a sidedrop's F is the backdrop's: only R counts
    beta = 1.0 - seen
    F = foreground(tile.C, tile.S, seen, R)
    empty = bounds[:, 1] <= bounds[:, 0]
    F[empty] = level[empty]
    rows = np.flatnonzero(~empty & ~skip)
    sums = np.zeros((len(alpha), 7, 3))
    if len(rows) == 0:
        return F, sums
    S, S2 = tile.S[rows], tile.S2[rows]
    # The photographs y = C^k - beta B^k, solids first (over a sidedrop, beta = 0).
    y, b = np.empty((len(rows), 2 + sum(o.shape[1] for o in tile.objects), 3)), beta[rows]
    at = 0
    for obj, ref, backdrop in ((tile.C[:, None], tile.S[:, None], True), (tile.C2[:, None], tile.S2[:, None], True),
                               *zip(tile.objects, tile.references or tile.objects, (setup.backdrop,) * 2)):
        _photo_rows(obj, ref, backdrop, rows, b, y, at)
        at += obj.shape[1]
    y_solid = y[:, 0]
    # The texture's means over the box, in the same columns: the solids', then each axis' (interval_means).
    m = np.empty(y.shape)
    m[:, 0], m[:, 1] = S, S2
    flat = [np.ones((len(rows), 2, 3), bool)]  # a solid is uniform over any footprint
    at = 2
    for k, (axis, stripes) in enumerate(zip(setup.axes, tile.objects)):
        lo, hi = bounds[rows, 2 * k], bounds[rows, 2 * k + 1]
        means = m[:, at : at + stripes.shape[1]]
        interval_means(axis.prefix, lo, hi, out=means.reshape(len(rows), -1))
        if tile.gain is not None:
            means[:] = tile.offset[rows][:, None] + tile.gain[rows][:, None] * means
        flat.append(_uniform(axis.prefix, lo, hi).reshape(means.shape))
        at += stripes.shape[1]
    flat = np.concatenate(flat, axis=1)
    r_all, y_all, m_all, spread, left, _ = _line(y, m, np.ones(flat.shape, bool))
    r_flat, y_flat, m_flat, spread_flat, left_flat, used = _line(y, m, flat)
    fit = solved[rows] & (spread > 1e-12)
    # Inverse-variance weights: the solids' from the noise alone (exact for any footprint), the others'
    # from what their residuals leave (noise and the footprint's mismatch).
    noise = max(setup.variance, VARIANCE_FLOOR)
    gap = (S - S2).astype(np.float64) ** 2
    w_solid = np.maximum(gap, 1e-12) / noise
    # A residual value differs two photographs, so one photograph's noise is half of ``noise``.
    w_flat = 1.0 / np.maximum(noise / 2.0 / np.maximum(spread_flat, 1e-12), left_flat)
    w_all = 1.0 / np.maximum(left, 1e-300)
    total = w_solid + w_flat + w_all
    R_solid = R[rows]
    partial = w_solid * R_solid + w_flat * r_flat + w_all * r_all
    r = np.where(fit, partial / total, R_solid)
    f_solid = y_solid - r * S  # equation (3) with this r
    # F given r by its own estimates' inverse variances (not R's): the solid is one photograph, each line's
    # mean point the mean of its photographs' residuals (noise and mismatch, each at least one photograph's noise).
    one = noise / 2.0
    v_flat = used / np.maximum(one, left_flat * spread_flat)
    v_all = flat.shape[1] / np.maximum(one, left * spread)
    f = (f_solid / one + v_flat * (y_flat - r * m_flat) + v_all * (y_all - r * m_all)) / (1.0 / one + v_flat + v_all)
    R[rows] = r
    F[rows] = np.where(fit, f, F[rows])
    fitted = np.empty((len(rows), 7, 3))
    fitted[:, 0], fitted[:, 1] = np.where(fit, partial, 0.0), np.where(fit, total, 0.0)
    e = np.empty(len(rows))
    _residual_sums(y, m, F[rows], R[rows], e, fitted)
    error[rows], sums[rows] = e, fitted
    return F, sums


@njit(cache=True, nogil=True)
def _photo_rows(objects, references, backdrop, rows, beta, out, at):
    """``objects - beta references`` ``(P, J, 3)`` at ``rows`` into ``out[:, at:at + J]`` (``objects`` alone
    where not ``backdrop``): numpy's operations on the float64 of the photographs, without its copies of the rows."""
    for i in range(len(rows)):
        p, b = rows[i], beta[i]
        for j in range(objects.shape[1]):
            for c in range(objects.shape[2]):
                v = np.float64(objects[p, j, c])
                out[i, at + j, c] = v - b * np.float64(references[p, j, c]) if backdrop else v


@njit(cache=True, nogil=True)
def _residual_sums(y, m, F, R, error, sums):
    """:func:`_colour_fit`'s squared error of ``y = F + R m`` per pixel, and :attr:`TileResult.sums` 2 to 6.

    ``error`` ``(P,)`` and ``sums`` ``(P, 7, 3)`` are written; the error is
    summed as numpy sums a row (pairwise), the others in order from the
    first photograph, so both are numpy's to the bit. The line through the
    all-black colour runs in the black solid's units, ``m - m'``
    (:func:`pin_to_black`).
    """
    npix, k, channels = y.shape
    squares = np.empty(k * channels)
    for p in range(npix):
        for j in range(k):
            for c in range(channels):
                e = y[p, j, c] - np.float64(F[p, c]) - R[p, c] * m[p, j, c]
                squares[j * channels + c] = e * e
        error[p] = pairwise_sum(squares)
        for c in range(channels):
            for j in range(k):
                v, above = y[p, j, c], m[p, j, c] - m[p, 1, c]
                if j == 0:
                    sy, syy, sya, sa, saa = v, v * v, v * above, above, above * above
                else:
                    sy, syy, sya, sa, saa = sy + v, syy + v * v, sya + v * above, sa + above, saa + above * above
            sums[p, 2, c], sums[p, 3, c], sums[p, 4, c], sums[p, 5, c], sums[p, 6, c] = sy, syy, sya, sa, saa


@njit(cache=True, nogil=True)
def _squares(d):
    """``np.sum(d**2, axis=(1, 2))`` of ``(P, J, 3)``, numpy's sum to the bit, without the squares' temporary."""
    out = np.empty(d.shape[0])
    squares = np.empty(d.shape[1] * d.shape[2])
    for p in range(d.shape[0]):
        for j in range(d.shape[1]):
            for c in range(d.shape[2]):
                squares[j * d.shape[2] + c] = d[p, j, c] * d[p, j, c]
        out[p] = pairwise_sum(squares)
    return out


def _plain_level(setup: FaceSetup, tile: PixelTile, alpha: np.ndarray) -> np.ndarray:
    """``F`` of a pixel where this face has no rectangle: the mean over all of the face's photographs.

    There every photograph is ``C^j = F + beta B^j`` (``beta = 1 - alpha``
    over the backdrop, 0 over a sidedrop, whose photographs all show the
    backdrop's black), so ``F`` is the mean of ``C^j - beta B^j``, with
    ``1 / photos`` of one photograph's noise variance (module notes). Where
    ``beta = 0`` the values are photographed ones, and a channel the sensor
    clipped in some of them gives the censored-normal level of their mean
    (:func:`extraction.coverage.censored_level`; the clips as
    :func:`_clips` finds them in the tile's photographs, the texture frame
    only: a camera frame's flat-fielded clips differ pixel by pixel).

    Parameters
    ----------
    alpha : (P,) float

    Returns
    -------
    (P, 3) float64
    """
    photos = np.concatenate([tile.C[:, None], tile.C2[:, None], *tile.objects], axis=1)
    mean = _photo_means(photos)
    if setup.backdrop:
        beta = 1.0 - np.asarray(alpha, np.float64)
        refs = np.concatenate([tile.S[:, None], tile.S2[:, None], *tile.references], axis=1)
        mean -= beta[:, None] * _photo_means(refs)
    else:
        beta = np.zeros(len(mean))
    lo, hi = _clip_levels(photos)
    opaque = beta == 0.0
    if tile.gain is None and opaque.any() and (np.isfinite(lo).any() or np.isfinite(hi).any()):
        sigma = np.sqrt(max(setup.variance, VARIANCE_FLOOR) / 2.0)  # one photograph's noise
        mean[opaque] = censored_level(mean[opaque], sigma, lo, hi)
    return mean


@njit(cache=True, nogil=True)
def _photo_means(photos):
    """``photos.mean(axis=1, dtype=np.float64)`` of ``(P, K, 3)``, in numpy's order, without its buffers."""
    npix, k, channels = photos.shape
    out = np.empty((npix, channels))
    for p in range(npix):
        for c in range(channels):
            total = np.float64(photos[p, 0, c])
            for j in range(1, k):
                total += photos[p, j, c]
            out[p, c] = total / k
    return out


def _line(
    y: np.ndarray, m: np.ndarray, use: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per channel the straight line ``y = f + r m`` through the photographs ``use`` keeps.

    Parameters
    ----------
    y, m : (P, K, 3) float64
    use : (P, K, 3) bool

    Returns
    -------
    r : (P, 3) float64
        The slope (0 where ``m`` does not vary).
    y_mean, m_mean : (P, 3) float64
        The means the line passes through, ``f = y_mean - r m_mean``.
    spread : (P, 3) float64
        ``sum (m - mean m)^2`` over the photographs used.
    left : (P, 3) float64
        The residual's variance per photograph over ``spread``: the slope's variance.
    used : (P, 3) float64
        How many photographs ``use`` keeps (counted here, where numpy's sum of ``use`` took as long as
        the line).
    """
    out = np.empty((6, *y.shape[::2]))
    _line_rows(y, m, use, out)
    return out[0], out[1], out[2], out[3], out[4], out[5]


@njit(cache=True, nogil=True)
def _line_rows(y, m, use, out):
    """:func:`_line` into ``out`` ``(6, P, 3)``: one pass a sum instead of numpy's temporaries.

    Each sum runs over the photographs in order from the first, as numpy's
    sums over the middle axis do, and ``use`` multiplies as numpy's does, so
    the results are numpy's to the bit.
    """
    npix, k, channels = y.shape
    for p in range(npix):
        for c in range(channels):
            used = 0
            sy, sm = y[p, 0, c] * use[p, 0, c], m[p, 0, c] * use[p, 0, c]
            for j in range(k):
                used += use[p, j, c]
                if j > 0:
                    sy += y[p, j, c] * use[p, j, c]
                    sm += m[p, j, c] * use[p, j, c]
            count = max(used, 1)
            my, mm = sy / count, sm / count
            spread, cross = 0.0, 0.0
            for j in range(k):
                dm, dy = (m[p, j, c] - mm) * use[p, j, c], (y[p, j, c] - my) * use[p, j, c]
                spread = dm * dm if j == 0 else spread + dm * dm
                cross = dm * dy if j == 0 else cross + dm * dy
            safe = spread if spread > 1e-12 else 1.0
            r = cross / safe
            left = 0.0
            for j in range(k):
                dm, dy = (m[p, j, c] - mm) * use[p, j, c], (y[p, j, c] - my) * use[p, j, c]
                e = dy - r * dm
                left = e * e if j == 0 else left + e * e
            out[0, p, c], out[1, p, c], out[2, p, c], out[3, p, c] = r, my, mm, spread
            out[4, p, c], out[5, p, c] = left / max(count - 2, 1) / safe, used


def _uniform(prefix: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Whether each profile is all on or all off over the cells ``[lo, hi)`` touch, ``(P, J * 3) bool``.

    Each profile is split at the midpoint of its range (the stripes' two
    colours), so a noisy reference profile counts as its stripes do.

    >>> from extraction.intervals import prefix_sums
    >>> pre = prefix_sums(np.array([[0, 0, 1, 1]] * 3, float).T[None])
    >>> _uniform(pre, np.array([0, 1, 2.5]), np.array([2, 3, 4])).tolist()
    [[True, True, True], [False, False, False], [True, True, True]]
    """
    prefix = np.ascontiguousarray(prefix, dtype=np.float64)
    count = _on_counts.get([prefix], lambda: _on_count(prefix))
    n = len(count) - 1
    a = np.clip(np.floor(lo).astype(np.int64), 0, n)
    b = np.clip(np.ceil(hi).astype(np.int64), 0, n)
    return _uniform_rows(count, a, b)


#: Every tile of a face asks for the same profiles' counts (a camera-sized face's are 4096 cells of 36
#: values, most of :func:`_uniform`): each process keeps the last it made.
_on_counts = KeptArrays()


def _on_count(prefix: np.ndarray) -> np.ndarray:
    """The running counts of cells on of each profile, ``(n + 1, J * 3) int64`` (:func:`_uniform`)."""
    cells = np.diff(prefix, axis=0)
    on = cells > (cells.max(axis=0) + cells.min(axis=0)) / 2.0
    count = np.zeros(prefix.shape, np.int64)
    count[1:] = np.cumsum(on, axis=0)
    return count


@njit(cache=True, nogil=True)
def _uniform_rows(count, a, b):
    """:func:`_uniform` from the profiles' running counts of cells on: none or all of ``[a, b)`` on."""
    out = np.empty((len(a), count.shape[1]), np.bool_)
    for p in range(len(a)):
        for col in range(count.shape[1]):
            inside = count[b[p], col] - count[a[p], col]
            out[p, col] = inside == 0 or inside == b[p] - a[p]
    return out


def _select(
    setup: FaceSetup,
    tile: PixelTile,
    q: np.ndarray,
    solved: np.ndarray,
    alpha: np.ndarray,
    R: np.ndarray,
    bounds: np.ndarray,
    error: np.ndarray,
) -> None:
    """Drop each rectangle that does not pay for its parameters, in place (module notes)."""
    rows = np.flatnonzero(bounds[:, 1] > bounds[:, 0])
    if len(rows) == 0:
        return
    a = alpha[rows].astype(np.float64)
    if setup.backdrop:
        edge = tile.boundary[rows]
        counts = np.maximum(solved[rows].sum(axis=1), 1)
        beta = np.clip(np.where(solved[rows], q[rows], 0.0).sum(axis=1) / counts, 0.0, 1.0)
        a = np.where(edge, 1.0 - beta, a)
    none = np.zeros((len(rows), 3))
    e, offsets = _offsets(setup, tile, rows, a, none)
    e += sum(_squares(d) for d in offsets)
    n = 3 * (setup.photos - 1)
    variance = max(setup.variance, VARIANCE_FLOOR)
    penalty = box_penalty(tuple(axis.prefix.shape[0] - 1 for axis in setup.axes), n)
    drop = e / variance <= error[rows] / variance + penalty
    take = rows[drop]
    alpha[take], R[take], bounds[take], error[take] = a[drop], 0.0, 0.0, e[drop]


def box_penalty(cells: tuple[int, int], values: int) -> float:
    """What a box costs (:func:`_select`, and a sidedrop's in :func:`pin_to_black`), in squared residuals
    over their noise variance.

    ``R`` is three numbers fitted to ``values`` values, ``ln values`` each
    (BIC). The sides are no numbers fitted but the best of every interval
    the search tries: noise alone lowers the best one's error by about
    ``2 ln N`` for ``N`` intervals (the greatest of ``N`` chi-square
    values), so each axis costs that, the length of the interval's name
    (MDL).

    >>> round(float(box_penalty((64, 64), 39)), 1)  # against 7 ln 39 = 25.6 for seven numbers fitted
    41.6
    """
    return BOX_COLOURS * np.log(values) + sum(2.0 * np.log(n * (n + 1) / 2.0) for n in cells)


def _fold_own_cells(
    setup: FaceSetup,
    tile: PixelTile,
    solved: np.ndarray,
    alpha: np.ndarray,
    R: np.ndarray,
    bounds: np.ndarray,
    error: np.ndarray,
) -> None:
    """Boundary pixels that see their own cell: the least ``R`` of the equivalent models, in place.

    See the module notes; ``error`` is recomputed for the folded model.
    """
    own = np.all(bounds == tile.own, axis=1)
    rows = np.flatnonzero(tile.boundary & own & np.all(solved, axis=1))
    shift = np.clip(-R[rows].mean(axis=1), -alpha[rows], 1.0 - alpha[rows])
    alpha[rows] += shift
    r = R[rows] + shift[:, None]
    none = np.all(np.abs(r) < setup.r_min, axis=1)
    r[none] = 0.0
    bounds[rows[none]] = 0
    e, offsets = _offsets(setup, tile, rows, alpha[rows], r)
    r_t, offsets = _profile_units(tile, rows, r, offsets)
    for k, (axis, d) in enumerate(zip(setup.axes, offsets)):
        lo, hi = (bounds[rows, 2 * k + i].astype(np.int64) for i in (0, 1))
        e += interval_error(d, r_t, axis.prefix, lo, hi)
    R[rows], error[rows] = r, e


def _offsets(
    setup: FaceSetup, tile: PixelTile, rows: np.ndarray, alpha: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, list[np.ndarray]]:
    """What the model leaves unexplained at ``rows`` before the rectangle (module notes).

    Parameters
    ----------
    rows : (n,) int
        Pixels of the tile.
    alpha : (n,) float
    R : (n, 3) float
        The face's reflectance coefficient there.

    Returns
    -------
    error : (n,) float64
        Squared error left in the photograph of the second solid.
    offsets : [(n, Jx, 3), (n, Jy, 3)] float64
        ``d^j`` of the stripe photographs of each axis.
    """
    beta = (1.0 - alpha) if setup.backdrop else np.zeros(len(rows))
    C = tile.C[rows].astype(np.float64)
    S = tile.S[rows].astype(np.float64)
    u = R + beta[:, None]
    error = np.sum((tile.C2[rows] - C + u * (S - tile.S2[rows])) ** 2, axis=1)
    offsets = []
    for k in range(2):
        d = np.empty((len(rows), *tile.objects[k].shape[1:]))
        refs = tile.references[k] if setup.backdrop else tile.objects[k]
        _offset_rows(tile.objects[k], refs, setup.backdrop, rows, C, u * S, beta, d)
        offsets.append(d)
    return error, offsets


@njit(cache=True, nogil=True)
def _offset_rows(objects, references, backdrop, rows, C, uS, beta, out):
    """:func:`_offsets`' ``d^j`` into ``out``: ``C^j - C + u S``, less ``beta B^j`` over the backdrop.

    The same operations in the same order as numpy's, without its copies of the rows.
    """
    for i in range(len(rows)):
        p = rows[i]
        for j in range(objects.shape[1]):
            for c in range(objects.shape[2]):
                d = np.float64(objects[p, j, c]) - C[i, c] + uS[i, c]
                if backdrop:
                    d -= beta[i] * np.float64(references[p, j, c])
                out[i, j, c] = d


def _profile_units(
    tile: PixelTile, rows: np.ndarray, R: np.ndarray, offsets: list[np.ndarray]
) -> tuple[np.ndarray, list[np.ndarray]]:
    """``R`` and ``d^j`` against the profiles: ``R M(o + g k, A) = R o + (R g) M(k, A)``.

    With the camera's stripe fractions as profiles, a pixel's texture is its
    own offset ``o`` plus gain ``g`` times them, so the search fits ``R g``
    to ``d^j - R o``: the same error, in the profiles' units.
    """
    if tile.gain is None:
        return R, offsets
    return R * tile.gain[rows], [d - (R * tile.offset[rows])[:, None, :] for d in offsets]
