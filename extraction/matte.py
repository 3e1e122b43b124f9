"""The environment matte and its file format.

An environment matte holds, per pixel of an ``H x W`` image (Zongker et al.
1999, equation 1)::

    C = F + (1 - alpha) B + sum_i R_i M(T_i, A_i)

* ``F``        foreground colour, ``(H, W, 3) float32``;
* ``alpha``    coverage, ``(H, W) float32`` in [0, 1];
* ``R``        per face ``i`` a colour coefficient, ``(m, H, W, 3) float32``;
* ``A``        per face an axis-aligned rectangle ``(l, r, t, b)`` of that
  face's texture, ``(m, H, W, 4) float32``, in texture fractions: columns
  ``l <= x < r`` and rows ``t <= y < b`` of the unit square, row 0 at the top.
  A pixel that sees nothing of a face has ``R = 0`` and an empty rectangle
  ``l == r``: it is given no more model than it needs;
* ``residual`` per face the mean squared fitting error per photograph,
  ``(m, H, W) float32``: a confidence map (0 is a perfect fit).

``faces`` names each face (``"back"`` first, then sidedrops such as ``"left"``,
``"right"``); ``meta`` is free JSON-able provenance (session, settings, times).

File format (``.npz``-compatible zip, no pickle anywhere): members
``meta.json`` (``{"format": "envmatte", "version": 1, "faces": [...],
"shape": [H, W], "meta": {...}}``) and one ``.npy`` file per array (``F``,
``alpha``, ``R``, ``A``, ``residual``). ``numpy.load(path)`` can read the
arrays; :func:`load_matte` also checks CRCs, shapes, dtypes and ranges.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from envmatte.errors import MatteFormatError
from envmatte.npyzip import read_npy_zip, write_npy_zip

FORMAT = "envmatte"
VERSION = 1
_ARRAYS = ("F", "alpha", "R", "A", "residual")


@dataclass
class EnvironmentMatte:
    """Per-pixel foreground, coverage and per-face (R, A); see module docs."""

    F: np.ndarray
    alpha: np.ndarray
    R: np.ndarray
    A: np.ndarray
    residual: np.ndarray
    faces: tuple[str, ...]
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.faces = tuple(self.faces)
        problems = _check_arrays(
            {k: getattr(self, k) for k in _ARRAYS}, len(self.faces)
        )
        if problems:
            raise MatteFormatError("inconsistent environment matte: " + "; ".join(problems))

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the matte image."""
        return self.alpha.shape

    def face_index(self, name: str) -> int:
        try:
            return self.faces.index(name)
        except ValueError:
            raise MatteFormatError(
                f"this matte has no face {name!r}; it has: {', '.join(self.faces)}"
            ) from None


def _check_arrays(arrays: dict[str, np.ndarray], m: int) -> list[str]:
    """Problems with shapes, dtypes and values, as messages (empty if none)."""
    problems = []
    alpha = arrays["alpha"]
    if alpha.ndim != 2:
        return [f"alpha must be (H, W), got shape {alpha.shape}"]
    h, w = alpha.shape
    want = {
        "F": (h, w, 3),
        "alpha": (h, w),
        "R": (m, h, w, 3),
        "A": (m, h, w, 4),
        "residual": (m, h, w),
    }
    for name, shape in want.items():
        a = arrays[name]
        if a.shape != shape:
            problems.append(f"{name} has shape {a.shape}, expected {shape}")
        elif a.dtype != np.float32:
            problems.append(f"{name} has dtype {a.dtype}, expected float32")
        elif not np.all(np.isfinite(a)):
            problems.append(f"{name} holds NaN or infinite values")
    if problems:
        return problems
    if alpha.min() < 0 or alpha.max() > 1:
        problems.append("alpha lies outside [0, 1]")
    A = arrays["A"]
    if A.size and (A.min() < 0 or A.max() > 1):
        problems.append("rectangles A lie outside the unit square")
    if np.any(A[..., 1] < A[..., 0]) or np.any(A[..., 3] < A[..., 2]):
        problems.append("some rectangles have r < l or b < t")
    return problems


def save_matte(matte: EnvironmentMatte, path: str | os.PathLike) -> Path:
    """Write ``matte`` atomically to ``path`` (conventionally ``*.npz``)."""
    header = {
        "format": FORMAT,
        "version": VERSION,
        "faces": list(matte.faces),
        "shape": list(matte.shape),
        "meta": matte.meta,
    }
    return write_npy_zip(path, header, {name: getattr(matte, name) for name in _ARRAYS})


def load_matte(path: str | os.PathLike) -> EnvironmentMatte:
    """Read a matte written by :func:`save_matte`, refusing anything damaged.

    Raises
    ------
    MatteFormatError
        If the file is missing, truncated, fails a CRC, is of another format
        or version, or holds arrays of the wrong shape, dtype or range.
    """
    where = f"environment matte {Path(path)}"
    header, arrays = read_npy_zip(
        path, _ARRAYS, kind="environment matte", format=FORMAT, version=VERSION, error=MatteFormatError,
        redo="extract it again from its session",
    )  # fmt: skip
    faces = header.get("faces")
    if not isinstance(faces, list) or not all(isinstance(f, str) for f in faces):
        raise MatteFormatError(f"{where}: meta.json 'faces' must be a list of face names")
    problems = _check_arrays(arrays, len(faces))
    if problems:
        raise MatteFormatError(f"{where} is inconsistent: " + "; ".join(problems))
    return EnvironmentMatte(**arrays, faces=tuple(faces), meta=header.get("meta", {}))
