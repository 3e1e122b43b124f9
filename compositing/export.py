"""An environment matte as one multi-layer OpenEXR file, for compositing packages.

Nuke, Blender and OpenImageIO read the matte's members as named layers
(``docs/outputs.md`` lists them). The default layer (``R``, ``G``, ``B``,
``A``) is ``F`` and ``alpha``: a premultiplied image, so any reader shows the
object and an ordinary "over" gives the traditional alpha composite
``F + (1 - alpha) B``; the other layers carry what equation (1) adds, per
face ``f``:

* ``R_f.R``, ``R_f.G``, ``R_f.B``: the colour coefficient ``R_i``;
* ``A_f.l``, ``A_f.r``, ``A_f.t``, ``A_f.b``: the rectangle ``A_i`` in
  texture fractions (columns ``l <= x < r``, rows ``t <= y < b``, row 0 at
  the top), always float32;
* ``residual.f``: the fitting residual;
* ``R2_f.R``, ``R2_f.G``, ``R2_f.B`` and ``A2_f.l`` ... ``A2_f.b``: where the
  matte has them, the second region's coefficient and rectangle (pixels
  that see two regions of the face; zero elsewhere);
* ``direct.l``, ``direct.r``, ``direct.t``, ``direct.b``: where the matte has
  one, the backdrop rectangle each pixel sees directly.

The header's ``envmatte:faces`` attribute lists the faces, backdrop first.
"""

from __future__ import annotations

import json
import os

import numpy as np

from envmatte.errors import UsageError
from envmatte.exr import write_exr
from extraction.matte import EnvironmentMatte

#: The channels of a rectangle, in the matte's order.
RECTANGLE = ("l", "r", "t", "b")
#: Version of this layer layout, written to the header.
LAYOUT = "1"


def matte_layers(matte: EnvironmentMatte, *, half: bool = False) -> dict[str, np.ndarray]:
    """The matte's members as named EXR channels.

    Parameters
    ----------
    matte : EnvironmentMatte
        ``H x W``, faces without ``.`` in their names (a dot separates layer
        and channel).
    half : bool, keyword-only
        Store colours, alpha and residuals as half (float16) instead of
        float32; rectangles stay float32, as half would move their edges by
        up to a texel of a 2048-texel face.

    Returns
    -------
    dict[str, ndarray (H, W)]
        Channel name -> samples, as listed in the module documentation.

    Raises
    ------
    UsageError
        Naming the face, if its name is empty or holds a dot.

    Examples
    --------
    >>> h = w = 2
    >>> matte = EnvironmentMatte(
    ...     F=np.zeros((h, w, 3), np.float32), alpha=np.ones((h, w), np.float32),
    ...     R=np.zeros((1, h, w, 3), np.float32), A=np.zeros((1, h, w, 4), np.float32),
    ...     residual=np.zeros((1, h, w), np.float32), faces=("back",))
    >>> sorted(matte_layers(matte))
    ['A', 'A_back.b', 'A_back.l', 'A_back.r', 'A_back.t', 'B', 'G', 'R', 'R_back.B', 'R_back.G', 'R_back.R', 'residual.back']
    """
    for face in matte.faces:
        if "." in face or not face:
            raise UsageError(f"face {face!r} cannot name an EXR layer (no dots, not empty); rename the face")
    colour = np.float16 if half else np.float32

    def rgb(prefix: str, values: np.ndarray) -> dict[str, np.ndarray]:
        return {f"{prefix}{c}": values[..., k].astype(colour) for k, c in enumerate("RGB")}

    def rectangle(layer: str, values: np.ndarray) -> dict[str, np.ndarray]:
        return {f"{layer}.{c}": values[..., k].astype(np.float32) for k, c in enumerate(RECTANGLE)}

    layers = {**rgb("", matte.F), "A": matte.alpha.astype(colour)}
    for i, face in enumerate(matte.faces):
        layers |= rgb(f"R_{face}.", matte.R[i])
        layers |= rectangle(f"A_{face}", matte.A[i])
        layers[f"residual.{face}"] = matte.residual[i].astype(colour)
        if matte.A2 is not None:
            layers |= rgb(f"R2_{face}.", matte.R2[i])
            layers |= rectangle(f"A2_{face}", matte.A2[i])
    if matte.direct is not None:
        layers |= rectangle("direct", matte.direct)
    return layers


def export_matte(matte: EnvironmentMatte, path: str | os.PathLike, *, half: bool = False) -> str:
    """Write the matte as a multi-layer OpenEXR file atomically; return its SHA-256.

    Parameters
    ----------
    matte : EnvironmentMatte
    path : path
        The ``.exr`` file, in an existing folder.
    half : bool, keyword-only
        As for :func:`matte_layers`.
    """
    attributes = {
        "envmatte:layout": LAYOUT,
        "envmatte:faces": ",".join(matte.faces),
        "envmatte:meta": json.dumps(matte.meta, sort_keys=True),
    }
    return write_exr(path, matte_layers(matte, half=half), attributes=attributes)
