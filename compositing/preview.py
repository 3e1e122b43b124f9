"""A built-in environment to preview a new matte over: a sky above a horizon.

The capture engine writes ``composite-sky.png`` beside every matte so that a
technician sees at once whether the object looks right over something it was
never shown. Smooth, so a good matte looks like glass over a landscape, with a
horizon whose bend shows refraction. Defined on the unit square, so any
resolution samples the same picture; each sidedrop shows it mirrored, so the
horizon runs on around the rig.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: The preview's name (the composite is written as ``composite-<name>.png``).
PREVIEW = "sky"
#: Pixels on the long side that a preview composite is enlarged to at least
#: (by whole factors, :func:`envmatte.images.enlarge`), so one can see it.
PREVIEW_SIDE = 512

_ZENITH = np.array([0.25, 0.45, 0.95])
_HAZE = np.array([0.85, 0.9, 0.95])
_GROUND = np.array([0.35, 0.3, 0.18])


def sky_image(resolution: int) -> np.ndarray:
    """The preview picture: a sky fading to haze at a gently sloping horizon, dark ground below.

    Parameters
    ----------
    resolution : int
        Texels per side.

    Returns
    -------
    ndarray of shape (resolution, resolution, 3), float32
        Linear RGB in [0, 1]; row 0 is the top.

    >>> image = sky_image(8)
    >>> image.shape, image.dtype.name
    ((8, 8, 3), 'float32')
    >>> bool(image[0, :, 2].min() > image[-1, :, 2].max())  # blue sky above, ground below
    True
    """
    c = (np.arange(resolution) + 0.5) / resolution
    u, v = np.meshgrid(c, c, indexing="xy")
    horizon = 0.6 + 0.08 * (u - 0.5)
    height = np.clip((horizon - v) / horizon, 0.0, 1.0)[..., None]  # 1 at the top, 0 at the horizon
    sky = _HAZE + (_ZENITH - _HAZE) * np.sqrt(height)
    ground = _GROUND * (0.6 + 0.4 * v[..., None])
    below = (v > horizon)[..., None]
    return np.clip(np.where(below, ground, sky), 0.0, 1.0).astype(np.float32)


def preview_environment(faces: Sequence[str], resolution: int) -> dict[str, np.ndarray]:
    """The preview on every face of a matte: the backdrop (the first face) as is, the sidedrops mirrored.

    Parameters
    ----------
    faces : sequence of str
        The matte's faces, backdrop first.
    resolution : int
        Texels per side of each texture.

    Returns
    -------
    dict
        face -> ``(resolution, resolution, 3) float32`` linear RGB in [0, 1],
        the textures :func:`compositing.composite.composite` takes.

    >>> env = preview_environment(("back", "left"), 4)
    >>> bool(np.array_equal(env["left"], env["back"][:, ::-1]))
    True
    """
    image = sky_image(resolution)
    return {face: image if i == 0 else image[:, ::-1].copy() for i, face in enumerate(faces)}
