"""New environments to composite over: procedural images that were never shown during capture.

Three are smooth and photo-like (where the box model should shine) and one is
high-frequency (where any footprint mismatch shows). Defined on the unit
square, so any resolution samples the same picture.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from envmatte.errors import SimulationError


def _grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Texel-centre coordinates: u along columns, v down rows, both in (0, 1)."""
    c = (np.arange(n) + 0.5) / n
    return np.meshgrid(c, c, indexing="xy")


def _sky(n: int) -> np.ndarray:
    u, v = _grid(n)
    horizon = 0.62 + 0.06 * np.sin(2 * np.pi * (1.3 * u + 0.2)) + 0.03 * np.sin(2 * np.pi * 3.1 * u)
    sky = np.stack([0.35 + 0.55 * v, 0.45 + 0.3 * v, 0.95 - 0.5 * v], axis=-1)
    land = np.stack([0.25 + 0.1 * u, 0.45 - 0.15 * v, 0.15 + 0.05 * u], axis=-1)
    blend = 1.0 / (1.0 + np.exp(-(v - horizon) * 60.0))
    return sky * (1 - blend[..., None]) + land * blend[..., None]


def _blobs(n: int) -> np.ndarray:
    u, v = _grid(n)
    rng = np.random.default_rng(7)
    image = np.full((n, n, 3), 0.35)
    for _ in range(10):
        cu, cv, s = rng.uniform(0.0, 1.0), rng.uniform(0.0, 1.0), rng.uniform(0.12, 0.3)
        color = rng.uniform(-0.35, 0.55, 3)
        image += color * np.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * s * s))[..., None]
    return image


def _waves(n: int) -> np.ndarray:
    u, v = _grid(n)
    r = 0.5 + 0.35 * np.sin(2 * np.pi * (1.1 * u + 0.4 * v))
    g = 0.5 + 0.35 * np.sin(2 * np.pi * (0.7 * v - 0.5 * u) + 1.0)
    b = 0.5 + 0.35 * np.cos(2 * np.pi * (0.9 * u * v + 0.6 * v))
    return np.stack([r, g, b], axis=-1)


def _checker(n: int) -> np.ndarray:
    u, v = _grid(n)
    # squares of 1/32 of the side: a few texels at capture resolutions.
    cell = (np.floor(u * 32) + np.floor(v * 32)) % 2
    a, b = np.array([0.9, 0.85, 0.2]), np.array([0.1, 0.2, 0.6])
    return a * cell[..., None] + b * (1 - cell[..., None])


BACKGROUNDS: dict[str, tuple[Callable[[int], np.ndarray], str]] = {
    "sky": (_sky, "smooth: a sky over rolling hills"),
    "blobs": (_blobs, "smooth: soft coloured blobs"),
    "waves": (_waves, "smooth: slow colour waves"),
    "checker": (_checker, "high-frequency: a checkerboard of 32 x 32 squares"),
}
SMOOTH = ("sky", "blobs", "waves")


def background(name: str, resolution: int) -> np.ndarray:
    """A named background.

    Returns
    -------
    ndarray of shape (resolution, resolution, 3), float32
        Linear RGB in [0, 1].
    """
    try:
        make, _ = BACKGROUNDS[name]
    except KeyError:
        raise SimulationError(
            f"unknown background {name!r}; known: {', '.join(BACKGROUNDS)}"
        ) from None
    return np.clip(make(resolution), 0.0, 1.0).astype(np.float32)
