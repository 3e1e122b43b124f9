"""The traditional alpha matte, the baseline environment mattes are compared with.

From the object over two solid backdrops, ``C = F + (1 - alpha) B`` and
``C' = F + (1 - alpha) B'``; Smith and Blinn's triangulation (1996, theorem
4) solves both in the least-squares sense over the three channels::

    alpha = 1 - sum_c (C_c - C'_c)(B_c - B'_c) / sum_c (B_c - B'_c)^2
    F     = C - (1 - alpha) B

The baseline composite over a new background is then ``F + (1 - alpha) B_new``:
whatever the object refracts or reflects is lost.
"""

from __future__ import annotations

import numpy as np


def alpha_only(
    C: np.ndarray, C2: np.ndarray, B: np.ndarray, B2: np.ndarray, *, guard: float
) -> tuple[np.ndarray, np.ndarray]:
    """Foreground colour and alpha by triangulation over two solid backdrops.

    Parameters
    ----------
    C, C2 : (H, W, 3) float
        The object over the first and the second solid backdrop.
    B, B2 : (H, W, 3) float
        The two backdrops alone.
    guard : float
        Channels with ``|B - B'| < guard`` carry no information on alpha
        and are left out of both sums; a pixel with no channel left is
        taken as opaque (``alpha = 1``, ``F = C``), which keeps what was
        photographed.

    Returns
    -------
    F : (H, W, 3) float32
    alpha : (H, W) float32
        Clipped to [0, 1].

    Examples
    --------
    >>> B, B2 = np.ones((1, 1, 3)), np.zeros((1, 1, 3))
    >>> F0 = np.full((1, 1, 3), 0.2)
    >>> F, alpha = alpha_only(F0 + 0.25 * B, F0 + 0.25 * B2, B, B2, guard=0.05)
    >>> float(alpha[0, 0]), round(float(F[0, 0, 0]), 6)
    (0.75, 0.2)
    """
    gap = np.asarray(B, np.float64) - B2
    used = np.abs(gap) >= guard
    num = np.sum(np.where(used, (np.asarray(C, np.float64) - C2) * gap, 0.0), axis=-1)
    den = np.sum(np.where(used, gap * gap, 0.0), axis=-1)
    alpha = 1.0 - np.divide(num, den, out=np.zeros_like(den), where=den > 0)
    alpha = np.clip(alpha, 0.0, 1.0)
    F = C - (1.0 - alpha[..., None]) * B
    return F.astype(np.float32), alpha.astype(np.float32)
