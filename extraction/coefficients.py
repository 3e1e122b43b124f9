"""Foreground colour and reflectance coefficients (Zongker et al. 1999, sections 3.2, 3.4).

Two photographs of the object over two solid colours ``S`` and ``S'`` give,
per RGB channel, the ratio ``q = (C - C') / (S - S')``. Over the backdrop
(``S = B``) equations (2) and (3) read::

    R_1(alpha) = q - (1 - alpha)                  (2)
    F(alpha)   = C - (1 - alpha + R_1) B          (3)

and over a sidedrop ``R_i = q``. Where ``|S - S'| < guard`` the channel is not
solved: ``R = 0`` there, and equation (3) with ``R_1 = 0`` gives
``F = C - (1 - alpha) B``.
"""

from __future__ import annotations

import numpy as np


def color_ratio(
    C: np.ndarray, C2: np.ndarray, S: np.ndarray, S2: np.ndarray, *, guard: float
) -> tuple[np.ndarray, np.ndarray]:
    """``q = (C - C') / (S - S')`` per channel, where the solids differ enough.

    Parameters
    ----------
    C, C2 : (..., 3) float
        The object over the first and the second solid.
    S, S2 : (..., 3) float
        The solids alone (for a sidedrop, the backdrop's reference
        photographs stand in, section 3.4).
    guard : float
        Channels with ``|S - S'| < guard`` are not solved.

    Returns
    -------
    q : (..., 3) float64
        The ratio, 0 where not solved.
    solved : (..., 3) bool
        ``|S - S'| >= guard``.
    """
    gap = np.asarray(S, np.float64) - S2
    solved = np.abs(gap) >= guard
    q = np.divide(np.asarray(C, np.float64) - C2, gap, out=np.zeros(gap.shape), where=solved)
    return q, solved


def backdrop_reflectance(q: np.ndarray, solved: np.ndarray, alpha: np.ndarray | float) -> np.ndarray:
    """Equation (2): ``R_1 = q - (1 - alpha)``, 0 in unsolved channels.

    Parameters
    ----------
    q, solved : (..., 3)
        From :func:`color_ratio` over the two solid backdrops.
    alpha : (...,) float or scalar

    Returns
    -------
    (..., 3) float64
    """
    beta = 1.0 - np.asarray(alpha, np.float64)[..., None]
    return np.where(solved, q - beta, 0.0)


def foreground(C: np.ndarray, B: np.ndarray, alpha: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Equation (3): ``F = C - (1 - alpha + R_1) B``.

    Where the channel is solved ``1 - alpha + R_1 = q`` by equation (2), so
    ``F = C - q B`` does not in fact depend on ``alpha``; it does where ``R_1``
    is 0 (an unsolved channel, or a pixel that sees nothing of the backdrop).

    Parameters
    ----------
    C : (H, W, 3) float
        The object over the first solid backdrop.
    B : (H, W, 3) float
        The first solid backdrop alone.
    alpha : (H, W) float
    R : (H, W, 3) float
        The backdrop's reflectance coefficient ``R_1``.

    Returns
    -------
    (H, W, 3) float32
    """
    return (C - (1.0 - alpha[..., None] + R) * B).astype(np.float32)
