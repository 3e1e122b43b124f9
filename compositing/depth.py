"""Compositing a depth-corrected matte with each face's background at any depth (Zongker et al. 1999, section 6).

:func:`matte_at_depth` cuts each pixel's beam (:mod:`extraction.depth`)
where the face's new background stands, giving an ordinary matte; the
composite is then equation (1) of :mod:`compositing.composite`, unchanged.
At the near captured depth the matte is the near matte exactly, so a
composite there is the single-depth composite.

Between the captured depths ``F``, ``alpha`` (where the matte has
``alpha_far``) and a moved face's ``R`` are interpolated linearly in depth,
piecewise through the third depth where the matte has it (``A_mid``...),
and beyond them held at the nearest: they change only where a pixel's light
moves on or off the moved face, or extraction splits it otherwise between
``R`` and the direct view (the fraction of light the object passes does not
depend on where the background stands). Past the far depth of three, the
split is the median of the three depths' (``R`` moved with it): one depth's
odd split (an eighth of the light in the direct view at 300 mm on the
thick lens's centre) is not carried on; worth 0.8 to 0.9 dB there.

Where a cross-section reaches past the texture, that part of the pixel's
light misses the face, so ``R`` is scaled by the part that lands on it.
Between the captured depths that part has a second estimate: the light
each depth saw on the face (``R`` times its rectangle's part on the
texture), interpolated. The beam's part is right where a compact footprint
slides off the edge late; the light seen is right where rays strayed
outside the footprint's rectangle leave one by one well before it reaches
the edge (the glass sphere's rim). A composite takes their mean
(:data:`SEEN_WEIGHT`): on the sphere 1.5 and 2.5 dB above the beam's part
alone at 60 and 220 mm, and up to 3 dB above the light seen alone at 150
and 220 mm (0.6 dB below it at 60 mm); within 0.2 dB of either on the
thick lens.

Flagged pixels (``beam == 0``) keep the rectangle, ``R`` (and ``alpha``)
of the captured depth nearest the new one, of three where there are.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from compositing.composite import composite
from envmatte.errors import UsageError
from extraction.depth import on_texture, rectangles_at
from extraction.matte import EnvironmentMatte


#: Weight between the captured depths of the light they saw on a moved face, against the beam's part on it.
SEEN_WEIGHT = 0.5


def matte_at_depth(matte: EnvironmentMatte, depths_mm: Mapping[str, float]) -> EnvironmentMatte:
    """The single-depth matte of ``matte`` with face ``f``'s background at ``depths_mm[f]``.

    Parameters
    ----------
    matte : EnvironmentMatte
        A depth-corrected matte (or any matte, given only its faces' captured depths).
    depths_mm : mapping of face name to float
        Stage positions in millimetres, as the profile's ``stage.depths_mm``;
        a face left out stays at its captured (near) depth.

    Returns
    -------
    EnvironmentMatte
        ``residual`` and ``direct`` of ``matte``; ``F``, ``alpha``, ``R`` and
        ``A`` at those depths; no depth members.

    Raises
    ------
    UsageError
        Naming the face, if the matte has no such face, or was not captured
        at two depths for it and the depth asked is not its captured one.
    """
    record = matte.depth or {}
    moved = record.get("faces", [])
    near_mm, far_mm = record.get("depths_mm", (0.0, None))
    F, alpha, R, A = matte.F, matte.alpha, matte.R.copy(), matte.A.copy()
    for face, depth in depths_mm.items():
        if face not in matte.faces:
            raise UsageError(f"this matte has no face {face!r}; it has: {', '.join(matte.faces)}")
        depth = float(depth)
        if face not in moved:
            if depth != near_mm:
                where = f"only at {near_mm:g} mm" if moved else "at one depth only"
                raise UsageError(
                    f"face {face!r} of this matte was captured {where}: composite it there, or capture the "
                    "session with stage.depths_mm listing two depths or more"
                )
            continue
        if depth == near_mm:
            continue
        i = matte.face_index(face)
        knots = _knots(matte, i)
        weights = _weights([k.depth_mm for k in knots], depth)
        nearest = min(knots, key=lambda k: abs(depth - k.depth_mm))
        beam = (matte.beam[i] > 0.5)[..., None]
        through_alpha = sum(w * k.alpha for w, k in zip(weights, knots))
        through = sum(w * k.R for w, k in zip(weights, knots))
        if len(knots) == 3 and (depth - far_mm) * (far_mm - near_mm) > 0:
            # Past the far depth no depth says how extraction splits the light: the median of three drops an odd one.
            split = np.median([k.alpha for k in knots], axis=0)
            through = np.maximum(through + (split - through_alpha)[..., None], 0.0)
            through_alpha = split
        # F and alpha belong to the pixel, not a face: the first moved face's depth sets them.
        if face == moved[0]:
            F = sum(w * k.F for w, k in zip(weights, knots)).astype(np.float32)
            alpha = np.where(beam[..., 0], through_alpha, nearest.alpha).astype(np.float32)
        cut = rectangles_at(
            matte.A[i], matte.A_far[i], matte.flip[i] > 0.5, (near_mm, far_mm), depth,
            perspective_mm=record.get("perspective_mm"), clip=False,
        )  # fmt: skip
        cut = np.where(beam, cut, nearest.A)
        landed = through * on_texture(cut)[..., None]
        if min(k.depth_mm for k in knots) < depth < max(k.depth_mm for k in knots):
            seen = sum(w * k.R * on_texture(k.A)[..., None] for w, k in zip(weights, knots))
            landed = (1.0 - SEEN_WEIGHT) * landed + SEEN_WEIGHT * seen
        A[i] = np.clip(cut, 0.0, 1.0)
        R[i] = np.where(beam, landed, nearest.R * on_texture(nearest.A)[..., None])
    return EnvironmentMatte(
        F=F, alpha=alpha, R=R, A=A, residual=matte.residual, faces=matte.faces,
        meta=matte.meta, direct=matte.direct, model=matte.model, footprint=matte.footprint, A2=matte.A2, R2=matte.R2,
    )  # fmt: skip


class _Knot(NamedTuple):
    """One captured depth of a face of a depth-corrected matte."""

    depth_mm: float
    A: np.ndarray
    R: np.ndarray
    alpha: np.ndarray
    F: np.ndarray


def _knots(matte: EnvironmentMatte, i: int) -> list[_Knot]:
    """Face ``i`` at the near and far depths, and the third where the matte has it.

    A matte joined before ``alpha_far`` keeps the near ``alpha`` at every depth.
    """
    record = matte.depth
    near_mm, far_mm = record["depths_mm"]
    alpha_far = matte.alpha if matte.alpha_far is None else matte.alpha_far
    knots = [
        _Knot(near_mm, matte.A[i], matte.R[i], matte.alpha, matte.F),
        _Knot(far_mm, matte.A_far[i], matte.R_far[i], alpha_far, matte.F_far),
    ]
    if matte.A_mid is not None:
        knots.append(_Knot(record["middle_mm"], matte.A_mid[i], matte.R_mid[i], matte.alpha_mid, matte.F_mid))
    return knots


def _weights(depths_mm: list[float], depth_mm: float) -> list[float]:
    """Weights of values at ``depths_mm`` that interpolate them piecewise linearly at ``depth_mm``, held past the ends.

    >>> [round(w, 3) for w in _weights([0.0, 300.0, 120.0], 150.0)]
    [0.0, 0.167, 0.833]
    """
    order = np.argsort(depths_mm)
    zs = np.asarray(depths_mm, np.float64)[order]
    weights = [0.0] * len(depths_mm)
    for rank, k in enumerate(order):
        weights[k] = float(np.interp(depth_mm, zs, np.eye(len(zs))[rank]))
    return weights


def composite_at_depth(
    matte: EnvironmentMatte, textures: Mapping[str, np.ndarray], depths_mm: Mapping[str, float]
) -> np.ndarray:
    """Equation (1) with face ``f``'s texture standing at ``depths_mm[f]``.

    Parameters
    ----------
    matte : EnvironmentMatte
    textures : mapping of face name to (Ht, Wt, 3) float
        As for :func:`compositing.composite.composite`.
    depths_mm : mapping of face name to float
        See :func:`matte_at_depth`.

    Returns
    -------
    (H, W, 3) float32
    """
    return composite(matte_at_depth(matte, depths_mm), textures)
