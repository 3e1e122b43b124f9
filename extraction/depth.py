"""Depth-corrected mattes: each pixel's rectangles at two depths joined into a beam (Zongker et al. 1999, section 6).

A matte captured with the backdrop at one distance is right only there. With
the backdrop captured at a near depth ``z0`` and a far depth ``z1``, each
axis of a pixel's rectangle (columns ``[l, r]``, rows ``[t, b]``) at the two
depths is joined into a beam whose centre and size are linear in depth:
``l`` joined to ``l'`` and ``r`` to ``r'`` (*straight*), or ``l`` to ``r'``
and ``r`` to ``l'`` (*flipped*: a focal point lies between the depths, and
the size passes through zero). The rectangle at any depth ``z`` is the
beam's cross-section there (:func:`rectangles_at`), the two edges'
lines evaluated at ``z`` and sorted.

The connection (``connection=``) comes from a profile flag for every pixel
(``"straight"``, ``"flipped"``: the paper), or per pixel:

* ``"third-depth"`` (the paper's future work, :func:`choose_connection`):
  the connection whose cross-section at a third depth ``zm`` is nearer the
  rectangle captured there. That test needs footprints wider than their
  edges' uncertainty: where a lens magnifies, both connections predict
  about the same sub-texel rectangle at ``zm``; on the thick lens it picks
  the tracer's connection for about 40% of the pixels (sub-texel sides
  did not change that).
* ``"orientation"`` (the default, :func:`orientation_flips`): a pixel's
  footprint runs from its neighbours' on one side to theirs on the other,
  so it turns over between two depths where the image around it does; the
  rates come from the neighbours' centres, which resolve far less than a
  cell. With two depths it agrees with the tracer for about 90% of the
  thick lens's pixels: the misses ring the lens where a focal point lies
  near the near depth and the rate there is too small to read. With a
  third depth the three depths' rates are fitted by a line in depth (they
  are linear in it) and read at the near and far depths: 99% there.

A third depth then checks each beam. Where the far depth disagrees (a
rectangle empty there, ``R`` changed by more than ``r_tolerance``) or the
third depth is off the beam (``tolerance_texels``) while the near and third
depths agree, the beam runs through those two, extrapolated to the far
depth; its connection is then where its sides cross. This was worth 2 to 8
dB on the glass sphere (whose rim light changes course between the
depths), against keeping the nearest captured depth's rectangle. Pixels
where the near and third depths disagree too are flagged and keep the
nearest depth's rectangle (:func:`join_mattes`). So are those where the
near depth is the odd one: the third and far depths agree, and the
rectangle jumps from the near depth to the third (:data:`JUMP` times as
fast as on to the far one: the light through the sphere's rim takes
another path); the beam through the near and third depths would carry it
off the face. Worth 0.6 dB on the lens at 220 mm, 0.2 to 0.3 on the sphere.
The result keeps the third depth (``A_mid``, ``R_mid``, ``F_mid``,
``alpha_mid``): composites interpolate ``R``, ``alpha`` and ``F`` through it,
and flagged pixels take the nearest of the three depths
(:mod:`compositing.depth`). The rectangles stay on the near and far
depths' beam: cut piecewise through the third depth they came within 0.7
dB of it and fell below it past the far depth on the lens.

Where a footprint lies on the pixel's own cell, extraction may put part of
the light through the object into the pixel's direct view, ``(1 - alpha)
B``, instead of ``R`` (both fall by the sub-texel quantum, an eighth), and
not at every depth alike. The result keeps each depth's split: the far
depth's ``alpha`` as ``alpha_far`` with its own ``R``, both interpolated in
depth by compositing. A far ``R`` taken from the near depth (a rectangle
extended past the edge, a beam through the near and third depths) is split
as the far depth splits it. The depths are compared split alike (the far
``R`` as the near depth splits it).

Light that leaves the face
--------------------------
A beam that spreads or moves past the texture's edge is cut there: the
rectangle captured at that depth is clipped, and ``R`` falls to the part
that still lands on the face. Taken at face value the depths then disagree,
and the glass sphere's outer pixels (two fifths of them) lost the beam. So
a rectangle against the edge (within ``EDGE_TEXELS``: a texel only partly
lit there may be left out of it) whose ``R`` has fallen is first extended past
the edge until the part inside is that fraction of the whole
(:func:`unclip`), with the near depth's ``R``; a pixel whose light has left
the face altogether by the far depth gets the beam through the near and
third depths, extrapolated. Compositing
(:func:`compositing.depth.matte_at_depth`) scales ``R`` back by the part of
each cross-section on the face.

Texture fractions and metric positions
--------------------------------------
Rays leave the object along straight lines, so the beam is linear in a
frame fixed in the world. A monitor that keeps its size as the stage moves
it has texture fractions that are such a frame (``perspective_mm = None``).
A camera-aligned texture frame (the virtual rig's, whose backdrop fills the
camera's view at every depth) is a fraction of the view, which widens with
distance: a fraction ``f`` at depth ``z`` is the position
``(f - 0.5) (1 + (z - z0) / P)`` (in widths of the view at ``z0``), ``P``
the distance from the camera's centre of projection to the near depth,
the view's centre at ``f = 0.5``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from envmatte.errors import ExtractionError
from extraction.matte import CONNECTIONS, EnvironmentMatte

#: Default noise tolerance, in texels, of a third depth's rectangle edges against the beam through the other two.
TOLERANCE_TEXELS = 2.0
#: Default largest change of ``R`` between the depths, as a fraction of its size, for the beam to be used.
#: Extraction's ``R`` moves by its sub-texel quantum (an eighth) between depths; 0.15 flagged such pixels and
#: cost the thick lens 1 to 4 dB.
R_TOLERANCE = 0.3
#: Distance (texels) from the texture's edge within which a rectangle whose ``R`` fell is taken as cut by the edge.
EDGE_TEXELS = 1.0
#: Neighbours either side whose centres give the rates of :func:`orientation_flips` fitted through three depths.
FIT_REACH = 2
#: How many times faster than from the third depth to the far one a rectangle moves from the near depth to the
#: third where its light changed path between them (rather than leaving the beam by the far depth).
JUMP = 4.0


def _scale(z: float, z0: float, perspective_mm: float | None) -> float:
    """Width of the texture frame at depth ``z`` in widths at ``z0`` (1 for a monitor that keeps its size)."""
    return 1.0 if perspective_mm is None else 1.0 + (z - z0) / perspective_mm


def rectangles_at(
    near: np.ndarray,
    far: np.ndarray,
    flip: np.ndarray,
    depths_mm: tuple[float, float],
    depth_mm: float,
    *,
    perspective_mm: float | None = None,
    clip: bool = True,
) -> np.ndarray:
    """Cross-sections at ``depth_mm`` of the beams through rectangles at two depths.

    Parameters
    ----------
    near, far : (..., 4) float
        Rectangles ``(l, r, t, b)`` in texture fractions at ``depths_mm[0]``
        and ``depths_mm[1]``.
    flip : (..., 2) bool
        True where the beam is flipped along columns (``[..., 0]``), rows
        (``[..., 1]``).
    depths_mm : (z0, z1)
        The two captured depths, distinct.
    depth_mm : float
        Where to cut the beams: between, or beyond either depth (extrapolated).
    perspective_mm : float, optional
        See the module notes; None for fractions of a monitor that keeps its size.
    clip : bool
        Clip to the unit square (the texture); False to see how far a
        cross-section reaches past it.

    Returns
    -------
    (..., 4) float64
        ``(l, r, t, b)``.

    Examples
    --------
    A rectangle that doubles in width from one depth to the next is three
    times as wide twice as far; flipped, it passes through a point between.

    >>> near, far = np.array([0.4, 0.5, 0.0, 1.0]), np.array([0.4, 0.6, 0.0, 1.0])
    >>> rectangles_at(near, far, np.array([False, False]), (0.0, 10.0), 20.0).round(3).tolist()
    [0.4, 0.7, 0.0, 1.0]
    >>> rectangles_at(near, far, np.array([True, False]), (0.0, 10.0), 10 / 3).round(3).tolist()
    [0.467, 0.467, 0.0, 1.0]
    """
    z0, z1 = depths_mm
    t = (depth_mm - z0) / (z1 - z0)
    s0, s1, s = (_scale(z, z0, perspective_mm) for z in (z0, z1, depth_mm))
    near = np.asarray(near, np.float64)
    far = np.asarray(far, np.float64)
    lo0, hi0 = (near[..., 0::2] - 0.5) * s0, (near[..., 1::2] - 0.5) * s0
    lo1, hi1 = (far[..., 0::2] - 0.5) * s1, (far[..., 1::2] - 0.5) * s1
    lo1, hi1 = np.where(flip, hi1, lo1), np.where(flip, lo1, hi1)
    a = lo0 + t * (lo1 - lo0)
    b = hi0 + t * (hi1 - hi0)
    out = np.empty(np.broadcast_shapes(near.shape, far.shape))
    out[..., 0::2] = np.minimum(a, b) / s + 0.5
    out[..., 1::2] = np.maximum(a, b) / s + 0.5
    return np.clip(out, 0.0, 1.0) if clip else out


def choose_connection(
    near: np.ndarray,
    far: np.ndarray,
    middle: np.ndarray,
    depths_mm: tuple[float, float, float],
    *,
    perspective_mm: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel and axis, the connection the rectangle captured at a third depth agrees with.

    Parameters
    ----------
    near, far, middle : (..., 4) float
        Rectangles in texture fractions at ``depths_mm`` ``(z0, z1, zm)``.
    depths_mm : (z0, z1, zm)
        ``zm`` anywhere other than ``z0`` and ``z1`` (between them is best:
        the two connections differ most there).
    perspective_mm : float, optional
        See :func:`rectangles_at`.

    Returns
    -------
    flip : (..., 2) bool
        True where the flipped beam is nearer ``middle`` along columns, rows.
    error : (..., 2) float64
        The chosen beam's largest edge distance from ``middle`` at ``zm``, in
        texture fractions: how far the third depth is from the beam.
    """
    middle = np.asarray(middle, np.float64)
    errors = [_gap(near, far, middle, np.full(2, f), depths_mm, perspective_mm) for f in (False, True)]
    flip = errors[1] < errors[0]
    return flip, np.where(flip, errors[1], errors[0])


def unclip(
    A: np.ndarray, R: np.ndarray, R_ref: np.ndarray, *, least: float = 0.1, margin: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Rectangles cut by the texture's edge, extended past it so that the part inside is ``|R| / |R_ref|``.

    Parameters
    ----------
    A : (..., 4) float
        Rectangles ``(l, r, t, b)`` in texture fractions.
    R, R_ref : (..., 3) float
        Their coefficients, and those of the same pixels where all the light
        lands on the face (the near depth).
    least : float
        Smallest fraction inside that is extended; below it too little is
        left to say how far the rectangle reaches.
    margin : float
        A side within this distance of an edge (texture fractions) counts as
        touching it: a texel only partly lit at the edge may be left out of
        the rectangle found.

    Returns
    -------
    A : (..., 4) float64
        Extended along the axes that touch an edge (each axis by the same
        factor when both do), elsewhere unchanged.
    R : (..., 3) float64
        ``R_ref`` where extended, else ``R``.

    Examples
    --------
    Half of the light still lands on the face: the rectangle reaches as far
    past the left edge as it lies inside.

    >>> A, R = unclip(np.array([0.0, 0.2, 0.4, 0.5]), np.full(3, 0.4), np.full(3, 0.8))
    >>> A.round(3).tolist(), R.tolist()
    ([-0.2, 0.2, 0.4, 0.5], [0.8, 0.8, 0.8])
    """
    A = np.array(A, np.float64)
    R = np.asarray(R, np.float64)
    ref = np.abs(np.asarray(R_ref, np.float64)).mean(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inside = np.abs(R).mean(axis=-1) / ref
    lo, hi = A[..., 0::2], A[..., 1::2]
    at_lo, at_hi = lo <= margin, hi >= 1.0 - margin
    touch = (at_lo | at_hi) & (hi > lo)
    n = touch.sum(axis=-1)
    grow = _nonempty(A) & (n > 0) & (inside >= least) & (inside < 1.0)
    per_axis = np.where(grow, inside, 1.0) ** (1.0 / np.maximum(n, 1))
    size = hi - lo
    extra = np.where(touch & grow[..., None], size / per_axis[..., None] - size, 0.0)
    both = at_lo & at_hi
    A[..., 0::2] = lo - np.where(both, extra / 2, np.where(at_lo, extra, 0.0))
    A[..., 1::2] = hi + np.where(both, extra / 2, np.where(at_hi, extra, 0.0))
    return A, np.where(grow[..., None], R_ref, R)


def orientation_flips(
    near: np.ndarray,
    far: np.ndarray,
    *,
    reach: int = 3,
    middle: np.ndarray | None = None,
    depths_mm: tuple[float, float, float] | None = None,
    perspective_mm: float | None = None,
) -> np.ndarray:
    """Per pixel and axis, whether the image around the pixel turns over between two depths.

    The centres of a pixel's neighbours along each axis (up to ``reach``
    pixels either side, non-empty rectangles only) give, by least squares,
    the rate at which the seen position moves per pixel (:func:`image_rates`);
    its sign at the two depths differs where the footprint flips.

    With a third depth the rates are fitted first: rays leave the object
    along straight lines, so in a frame fixed in the world a neighbour's
    offset, and the rate, are linear in depth. The line through the three
    depths' rates (least squares) is then read at the near and far depths:
    where a focal point lies near a captured depth its own rate is too small
    to resolve, and the other two carry it. On the thick lens this agrees
    with the tracer for 99% of the pixels (the two-depth test: about 90%).

    Parameters
    ----------
    near, far : (H, W, 4) float
        One face's rectangles at the two depths.
    reach : int
        Neighbours used on each side.
    middle : (H, W, 4) float, optional
        The rectangles at a third depth.
    depths_mm : (z0, z1, zm), optional
        The three depths, with ``middle``.
    perspective_mm : float, optional
        See :func:`rectangles_at`.

    Returns
    -------
    (H, W, 2) bool
        True where flipped along columns, rows; False where a rate is 0
        (no neighbours, or a focal point at one of the depths).

    Examples
    --------
    >>> j = np.arange(5.0) / 10
    >>> near = np.stack(np.broadcast_arrays(j, j + 0.1, 0.0, 0.1), axis=-1)[None]
    >>> far = near[:, ::-1].copy()
    >>> orientation_flips(near, far)[0, :, 0].tolist()
    [True, True, True, True, True]

    Where the near rate is too small to resolve (every centre the same), the
    line through the three depths still turns over between near and far:

    >>> still = np.broadcast_to([0.5, 0.51, 0.0, 0.1], near.shape)
    >>> mid, far = near.copy(), near.copy()
    >>> mid[..., :2] = 0.3 - 0.2 * j[:, None] + [0.0, 0.01]
    >>> far[..., :2] = 0.5 - 0.6 * j[:, None] + [0.0, 0.01]
    >>> orientation_flips(still, far)[0, :, 0].tolist()
    [False, False, False, False, False]
    >>> orientation_flips(still, far, middle=mid, depths_mm=(0.0, 2.0, 1.0))[0, :, 0].tolist()
    [True, True, True, True, True]
    """
    if middle is None:
        return np.sign(image_rates(near, reach=reach)) * np.sign(image_rates(far, reach=reach)) < 0
    z = np.asarray(depths_mm, np.float64)
    rates = np.stack([
        image_rates(A, reach=reach) * _scale(d, z[0], perspective_mm) for A, d in zip((near, far, middle), z)
    ])  # fmt: skip
    dz = z - z.mean()
    slope = np.tensordot(dz, rates - rates.mean(axis=0), axes=(0, 0)) / (dz**2).sum()
    at_near = rates.mean(axis=0) + slope * dz[0]
    at_far = rates.mean(axis=0) + slope * dz[1]
    return np.sign(at_near) * np.sign(at_far) < 0


def image_rates(A: np.ndarray, *, reach: int = 3) -> np.ndarray:
    """Per pixel and axis, how fast the centre of the footprint moves per pixel: ``(H, W, 2)`` float64.

    By least squares over up to ``reach`` neighbours either side with
    non-empty rectangles; 0 where there are none. ``A`` is ``(H, W, 4)``.
    """
    A = np.asarray(A, np.float64)
    valid = _nonempty(A)
    rate = np.zeros((*A.shape[:2], 2))
    for axis in (0, 1):
        centre = (A[..., 2 * axis] + A[..., 2 * axis + 1]) / 2
        along = 1 - axis  # columns vary along the image's axis 1, rows along 0
        sxy = np.zeros(centre.shape)
        sxx = np.zeros(centre.shape)
        for o in (*range(-reach, 0), *range(1, reach + 1)):
            other, other_valid = _shifted(centre, o, along), _shifted(valid, o, along)
            ok = valid & other_valid
            sxy += np.where(ok, o * (other - centre), 0.0)
            sxx += np.where(ok, o * o, 0.0)
        rate[..., axis] = np.where(sxx > 0, sxy / np.maximum(sxx, 1.0), 0.0)
    return rate


def _shifted(a: np.ndarray, offset: int, axis: int) -> np.ndarray:
    """``a`` moved so that entry ``i`` holds ``a[i + offset]`` along ``axis``; zero (False) past the ends."""
    out = np.zeros_like(a)
    n = a.shape[axis]
    src = [slice(None)] * a.ndim
    dst = [slice(None)] * a.ndim
    src[axis] = slice(max(offset, 0), n + min(offset, 0))
    dst[axis] = slice(max(-offset, 0), n + min(-offset, 0))
    out[tuple(dst)] = a[tuple(src)]
    return out


def join_mattes(
    near: EnvironmentMatte,
    far: EnvironmentMatte,
    *,
    depths_mm: tuple[float, float],
    positions_mm: Sequence[float],
    texels: int,
    connection: str = "orientation",
    middle: EnvironmentMatte | None = None,
    middle_mm: float | None = None,
    perspective_mm: float | None = None,
    tolerance_texels: float = TOLERANCE_TEXELS,
    r_tolerance: float = R_TOLERANCE,
) -> EnvironmentMatte:
    """The depth-corrected matte of mattes captured with the backdrop at two (or three) depths.

    Parameters
    ----------
    near : EnvironmentMatte
        The matte at ``depths_mm[0]``, every face: its ``F``, ``alpha``,
        ``R``, ``A`` are the result's (a composite at that depth is the
        single-depth composite).
    far : EnvironmentMatte
        The matte at ``depths_mm[1]`` of the faces the stage moved (the
        backdrop), the same size as ``near``.
    depths_mm : (z0, z1)
        The planned stage positions of the two captures.
    positions_mm : sequence of float
        The positions read back, near, far (and middle): recorded.
    texels : int
        Texels per side of the moved faces' textures, for ``tolerance_texels``.
    connection : {"orientation", "third-depth", "straight", "flipped"}
        Per pixel (see the module notes; ``"third-depth"`` needs ``middle``),
        or the profile's flag for all pixels.
    middle, middle_mm : EnvironmentMatte and float, optional
        The matte of the moved faces at a third depth. With a flag it only
        flags the pixels where it disagrees.
    perspective_mm : float, optional
        See the module notes.
    tolerance_texels : float
        Largest distance (texels) of the middle rectangle's edges from the
        chosen beam for the beam to be used.
    r_tolerance : float
        Largest change of ``R`` between the depths, relative to its size.

    Returns
    -------
    EnvironmentMatte
        ``near`` with ``A_far``, ``R_far``, ``F_far``, ``alpha_far``, ``flip``, ``beam`` and the
        ``depth`` record (see :mod:`extraction.matte`); with ``middle``, also its ``A_mid``
        (extended past the texture's edge as the far depth's, :func:`unclip`), ``R_mid``,
        ``F_mid`` and ``alpha_mid``, which composites interpolate through.

    Raises
    ------
    ExtractionError
        Naming what is wrong: mattes of other sizes, a moved face the near
        matte lacks, an unknown connection, a third-depth connection without a middle depth.
    """
    if far.shape != near.shape or (middle is not None and middle.shape != near.shape):
        raise ExtractionError(
            f"the mattes at each depth must be the same size: near {near.shape}, far {far.shape}"
            + ("" if middle is None else f", middle {middle.shape}")
        )
    missing = [f for f in far.faces if f not in near.faces]
    if missing:
        raise ExtractionError(f"the near matte lacks the face(s) captured at the far depth: {', '.join(missing)}")
    if connection not in CONNECTIONS:
        raise ExtractionError(f"unknown connection {connection!r}; one of: {', '.join(CONNECTIONS)}")
    if connection == "third-depth" and (middle is None or middle_mm is None):
        raise ExtractionError(
            "a third-depth connection needs a third depth: list three depths in the profile's stage.depths_mm, "
            "or choose the orientation connection"
        )
    if (middle is None) != (middle_mm is None):
        raise ExtractionError("give both the middle matte and its depth, or neither")
    if any(m is not None and m.A2 is not None for m in (near, far, middle)):
        # A beam joins one rectangle per depth; which of two regions continues which is not known.
        raise ExtractionError(
            "mattes with second regions (extraction.regions) cannot be joined over depths yet; "
            "extract the depths with extraction.regions: false"
        )
    z0, z1 = (float(z) for z in depths_mm)
    A_far, R_far = near.A.copy(), near.R.copy()
    A_mid, R_mid = near.A.copy(), near.R.copy()
    flip = np.zeros((*near.R.shape[:3], 2), np.float32)
    beam = np.zeros(near.R.shape[:3], np.float32)
    flagged = np.full(flip.shape[1:], connection == "flipped")
    for face in far.faces:
        i, k = near.face_index(face), far.face_index(face)
        A0, R0 = near.A[i], near.R[i]
        R0_far = _split_as(near, far, R0)
        A1, R1 = unclip(far.A[k], far.R[k], R0_far, margin=EDGE_TEXELS / texels)
        A_far[i], R_far[i] = A1, R1
        ok = _agree(A0, R0, A1, _split_as(far, near, R1), r_tolerance)
        chosen = orientation_flips(A0, A1) if connection == "orientation" else flagged
        if middle is not None:
            m = middle.face_index(face)
            zm = float(middle_mm)
            Am, Rm = unclip(middle.A[m], middle.R[m], R0, margin=EDGE_TEXELS / texels)
            A_mid[i], R_mid[i] = Am, Rm
            if connection == "orientation":
                chosen = orientation_flips(
                    A0, A1, reach=FIT_REACH, middle=Am, depths_mm=(z0, z1, zm), perspective_mm=perspective_mm
                )
            if connection == "third-depth":
                chosen, error = choose_connection(A0, A1, Am, (z0, z1, zm), perspective_mm=perspective_mm)
            else:
                error = _gap(A0, A1, Am, chosen, (z0, z1, zm), perspective_mm)
            with_middle = _agree(A0, R0, Am, Rm, r_tolerance)
            ok &= with_middle & np.all(error * texels <= tolerance_texels, axis=-1)
            # The far depth disagrees, or the third is off the beam: the two depths that agree hold.
            gone = with_middle & ~ok
            # Unless the far depth agrees with the third and the near one jumped to it: the near one is odd.
            jump = _speed(A0, Am, (z0, zm), perspective_mm) > JUMP * _speed(Am, A1, (zm, z1), perspective_mm)
            gone &= ~(jump & _agree(Am, Rm, A1, _split_as(far, middle, R1), r_tolerance))
            inner = orientation_flips(A0, Am) if connection == "orientation" else flagged
            beyond, turned = _extended(A0, Am, inner, (z0, zm), z1, perspective_mm)
            # Of the light that would land on the face by the beam, what the far depth saw there.
            would = np.abs(R0_far).mean(axis=-1) * on_texture(beyond)
            saw = np.abs(far.R[k]).mean(axis=-1)
            seen = np.where(would > 0, np.clip(saw / np.where(would > 0, would, 1.0), 0.0, 1.0), 1.0)
            A_far[i][gone], R_far[i][gone] = beyond[gone], (R0_far * seen[..., None])[gone]
            chosen = np.where(gone[..., None], turned, chosen)
            ok |= gone
        flip[i] = chosen
        beam[i] = ok
    record = {
        "faces": list(far.faces),
        "depths_mm": [z0, z1],
        "positions_mm": [float(p) for p in positions_mm],
        "middle_mm": None if middle_mm is None else float(middle_mm),
        "perspective_mm": None if perspective_mm is None else float(perspective_mm),
        "connection": connection,
        "tolerance_texels": float(tolerance_texels),
        "r_tolerance": float(r_tolerance),
    }
    third = {} if middle is None else {
        "A_mid": A_mid.astype(np.float32), "R_mid": R_mid.astype(np.float32),
        "F_mid": middle.F, "alpha_mid": middle.alpha,
    }
    return EnvironmentMatte(
        F=near.F, alpha=near.alpha, R=near.R, A=near.A, residual=near.residual, faces=near.faces,
        meta=dict(near.meta), direct=near.direct, model=near.model, footprint=near.footprint, A_far=A_far.astype(np.float32), R_far=R_far.astype(np.float32),
        F_far=far.F, alpha_far=far.alpha, flip=flip, beam=beam, depth=record, **third,
    )  # fmt: skip


def _extended(near, middle, flip, depths_mm, depth_mm, perspective_mm) -> tuple[np.ndarray, np.ndarray]:
    """The beam through ``near`` and ``middle`` cut at ``depth_mm``, and its connection from ``near`` to that cut.

    The cut's sides are sorted, so the beam from ``near`` to it is flipped
    where its sides cross before ``depth_mm``: where the signed width, linear
    in depth, has turned negative there. Returns ``(..., 4)`` and ``(..., 2) bool``.
    """
    z0, zm = depths_mm
    s0, sm = _scale(z0, z0, perspective_mm), _scale(zm, z0, perspective_mm)
    w0 = (near[..., 1::2] - near[..., 0::2]) * s0
    wm = (middle[..., 1::2] - middle[..., 0::2]) * sm * np.where(flip, -1.0, 1.0)
    crossed = w0 + (depth_mm - z0) / (zm - z0) * (wm - w0) < 0
    return rectangles_at(near, middle, flip, depths_mm, depth_mm, perspective_mm=perspective_mm, clip=False), crossed


def on_texture(rect: np.ndarray) -> np.ndarray:
    """Fraction of each rectangle ``(..., 4)`` inside the unit square, per axis multiplied; ``(...)`` float64.

    A degenerate axis (a point) counts 1 inside and 0 outside.

    >>> on_texture(np.array([[-0.2, 0.2, 0.4, 0.5], [0.3, 0.3, 0.5, 0.5]])).round(3).tolist()
    [0.5, 1.0]
    """
    out = np.ones(rect.shape[:-1])
    for lo, hi in ((rect[..., 0], rect[..., 1]), (rect[..., 2], rect[..., 3])):
        inside = np.clip(hi, 0.0, 1.0) - np.clip(lo, 0.0, 1.0)
        span = hi - lo
        point = ((lo >= 0.0) & (lo <= 1.0)).astype(np.float64)
        out *= np.where(span > 0, inside / np.where(span > 0, span, 1.0), point)
    return out


def _speed(a: np.ndarray, b: np.ndarray, depths_mm: tuple[float, float], perspective_mm: float | None) -> np.ndarray:
    """How fast a rectangle's centre moves from ``a`` to ``b`` (``(..., 4)``), the faster axis, per mm; ``(...)``."""
    za, zb = depths_mm
    ca, cb = (((A[..., 0::2] + A[..., 1::2]) / 2 - 0.5) * _scale(z, za, perspective_mm) for A, z in ((a, za), (b, zb)))
    return np.abs(cb - ca).max(axis=-1) / abs(zb - za)


def _split_as(other: EnvironmentMatte, to: EnvironmentMatte, R: np.ndarray) -> np.ndarray:
    """``R`` of ``other`` with the light it puts in the pixel's direct view (``1 - alpha``) moved as ``to`` does.

    Where a footprint lies on the pixel's own cell, extraction may put part
    of the light through the object into ``(1 - alpha) B`` instead of ``R``
    (alpha and ``R`` fall together, in steps of the sub-texel quantum); the
    split differs from depth to depth, and ``R`` goes with its own depth's
    ``alpha``. ``(..., 3)``, not below 0.
    """
    return np.maximum(R + (to.alpha - other.alpha)[..., None], 0.0)


def _gap(near, far, middle, flip, depths_mm, perspective_mm) -> np.ndarray:
    """Largest edge distance per axis of the beams ``flip`` from ``middle`` at the third depth, ``(..., 2)``."""
    z0, z1, zm = depths_mm
    gap = np.abs(rectangles_at(near, far, flip, (z0, z1), zm, perspective_mm=perspective_mm, clip=False) - middle)
    return np.maximum(gap[..., 0::2], gap[..., 1::2])


def _nonempty(A: np.ndarray) -> np.ndarray:
    return (A[..., 1] > A[..., 0]) & (A[..., 3] > A[..., 2])


def _agree(A0: np.ndarray, R0: np.ndarray, A1: np.ndarray, R1: np.ndarray, r_tolerance: float) -> np.ndarray:
    """Pixels whose rectangles are non-empty at both depths and whose ``R`` is the same within ``r_tolerance``."""
    full = _nonempty(A0) & _nonempty(A1)
    size = np.maximum(np.abs(R0).max(axis=-1), np.abs(R1).max(axis=-1))
    return full & (np.abs(R1 - R0).max(axis=-1) <= r_tolerance * size) & (size > 0)
