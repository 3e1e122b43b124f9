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
  ``(m, H, W) float32``: a confidence map (0 is a perfect fit);
* ``direct`` optionally, per pixel the rectangle ``(l, r, t, b)`` of the
  backdrop it sees directly, ``(H, W, 4) float32`` in texture fractions,
  where ``B`` of equation (1) is looked up. A matte on a camera's pixel
  grid has it (from registration); without it pixel ``(i, j)`` sees its own
  cell ``[j/W, (j+1)/W) x [i/H, (i+1)/H)`` (the backdrop's texture frame);
* ``model`` optionally, per pixel the least model that explains its
  photographs, ``(H, W) uint8``: :data:`BACKGROUND` (nothing),
  :data:`OPAQUE` (``F`` and ``alpha``, no face), :data:`BOX` (a rectangle
  on at least one face), plus :data:`UNEXPLAINED` where even that leaves
  more than the camera's noise on some face (see :mod:`extraction.tiles`);
  :data:`GAUSSIAN` where some face's footprint is a Gaussian;
* ``footprint`` optionally, per face and pixel ``(m, H, W) uint8``: 1 where
  the rectangle ``A`` is a Gaussian footprint's, 3 sigma either side of its
  centre (:mod:`extraction.gaussian`; composited by
  :mod:`compositing.footprints`), 0 a box.

``faces`` names each face (``"back"`` first, then sidedrops such as ``"left"``,
``"right"``); ``meta`` is free JSON-able provenance (session, settings, times).

File format (``.npz``-compatible zip, no pickle anywhere): members
``meta.json`` (``{"format": "envmatte", "version": 3, "faces": [...],
"shape": [H, W], "meta": {...}}``) and one ``.npy`` file per array (``F``,
``alpha``, ``R``, ``A``, ``residual``, and ``direct``, ``model`` and
``footprint`` where there are). ``numpy.load(path)`` can read the arrays; :func:`load_matte`
also checks CRCs, shapes, dtypes and ranges. Versions 1 (no ``direct``) and
2 (no ``model``) still load.

:func:`load_matte` bounds its memory before it decompresses or allocates
anything: the file must be a regular file, the zip may hold only these
members, stored or deflated, and each ``.npy`` member's declared size and
array header must match the shape ``meta.json`` declares, whose total is
capped (``max_bytes``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from envmatte.errors import MatteFormatError
from envmatte.npyzip import NpyZipFormat, read_npy_zip, write_npy_zip

FORMAT = "envmatte"
VERSION = 3
#: Versions this software reads: 1 had no ``direct`` member, 2 no ``model``.
READABLE = (1, 2, 3)
_ARRAYS = ("F", "alpha", "R", "A", "residual")
_OPTIONAL = ("direct", "model", "footprint")
#: Members of another dtype than float32.
_DTYPES = {"model": np.dtype(np.uint8), "footprint": np.dtype(np.uint8)}
#: Codes of the ``model`` member.
BACKGROUND, OPAQUE, BOX, GAUSSIAN = 0, 1, 2, 3
#: Added to a ``model`` code where no model explains the pixel's photographs.
UNEXPLAINED = 128
#: Default cap on a matte's arrays in memory: a 4096 x 4096 matte of three faces with ``direct`` is 2 GiB.
MAX_MATTE_BYTES = 2 << 30
MAX_FACES = 64
MAX_SIDE = 1 << 16


def _shapes(h: int, w: int, m: int) -> dict[str, tuple[int, ...]]:
    return {
        "F": (h, w, 3), "alpha": (h, w), "R": (m, h, w, 3), "A": (m, h, w, 4), "residual": (m, h, w), "direct": (h, w, 4),
        "model": (h, w), "footprint": (m, h, w),
    }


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
    direct: np.ndarray | None = None
    model: np.ndarray | None = None
    footprint: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.faces = tuple(self.faces)
        problems = _check_arrays(self.arrays(), len(self.faces))
        if problems:
            raise MatteFormatError("inconsistent environment matte: " + "; ".join(problems))

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the matte image."""
        return self.alpha.shape

    def arrays(self) -> dict[str, np.ndarray]:
        """The matte's arrays by member name, the optional ones only where there are."""
        names = _ARRAYS + tuple(k for k in _OPTIONAL if getattr(self, k) is not None)
        return {k: getattr(self, k) for k in names}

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
    for name, shape in _shapes(h, w, m).items():
        if name not in arrays:
            continue
        a = arrays[name]
        dtype = _DTYPES.get(name, np.dtype(np.float32))
        if a.shape != shape:
            problems.append(f"{name} has shape {a.shape}, expected {shape}")
        elif a.dtype != dtype:
            problems.append(f"{name} has dtype {a.dtype}, expected {dtype}")
        elif np.issubdtype(dtype, np.floating) and not np.all(np.isfinite(a)):
            problems.append(f"{name} holds NaN or infinite values")
    if problems:
        return problems
    if alpha.min() < 0 or alpha.max() > 1:
        problems.append("alpha lies outside [0, 1]")
    model = arrays.get("model")
    if model is not None and np.any((model & ~np.uint8(UNEXPLAINED)) > GAUSSIAN):
        problems.append(f"model holds codes other than {BACKGROUND} to {GAUSSIAN} (+{UNEXPLAINED})")
    footprint = arrays.get("footprint")
    if footprint is not None and np.any(footprint > 1):
        problems.append("footprint holds codes other than 0 (box) and 1 (Gaussian)")
    for name in ("A", "direct"):
        A = arrays.get(name)
        if A is None:
            continue
        if A.size and (A.min() < 0 or A.max() > 1):
            problems.append(f"rectangles {name} lie outside the unit square")
        if np.any(A[..., 1] < A[..., 0]) or np.any(A[..., 3] < A[..., 2]):
            problems.append(f"some rectangles {name} have r < l or b < t")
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
    return write_npy_zip(path, header, matte.arrays())


def load_matte(path: str | os.PathLike, *, max_bytes: int = MAX_MATTE_BYTES) -> EnvironmentMatte:
    """Read a matte written by :func:`save_matte`, refusing anything damaged.

    Parameters
    ----------
    path : path
        The matte file (a regular file, not a device or pipe).
    max_bytes : int
        Largest total size of the arrays to load (default 2 GiB).

    Raises
    ------
    MatteFormatError
        If the file is missing, not a regular file, truncated, fails a CRC,
        is of another format or version, declares arrays larger than
        ``max_bytes`` or members that disagree with its ``meta.json``, or
        holds arrays of the wrong shape, dtype or range.
    """
    header, arrays = read_npy_zip(path, _FILE, max_bytes=max_bytes)
    problems = _check_arrays(arrays, len(header["faces"]))
    if problems:
        raise MatteFormatError(f"environment matte {Path(path)} is inconsistent: " + "; ".join(problems))
    return EnvironmentMatte(**arrays, faces=tuple(header["faces"]), meta=header.get("meta", {}))


def _check_header(header: dict, where: str) -> None:
    faces = header.get("faces")
    if not isinstance(faces, list) or not 1 <= len(faces) <= MAX_FACES or not all(isinstance(f, str) for f in faces):
        raise MatteFormatError(f"{where}: meta.json 'faces' must be a list of 1 to {MAX_FACES} face names")
    shape = header.get("shape")
    if (
        not isinstance(shape, list)
        or len(shape) != 2
        or not all(type(n) is int and 1 <= n <= MAX_SIDE for n in shape)
    ):
        raise MatteFormatError(f"{where}: meta.json 'shape' must be [H, W], each 1 to {MAX_SIDE}")
    if not isinstance(header.get("meta", {}), dict):
        raise MatteFormatError(f"{where}: meta.json 'meta' must be an object")


def _declare(header: dict) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    (h, w), m = header["shape"], len(header["faces"])
    return {name: (shape, _DTYPES.get(name, np.dtype(np.float32))) for name, shape in _shapes(h, w, m).items()}


_FILE = NpyZipFormat(
    kind="environment matte", format=FORMAT, versions=READABLE, required=_ARRAYS, optional=_OPTIONAL,
    error=MatteFormatError, redo="extract it again from its session", limit="load_matte(max_bytes=...)",
    check=_check_header, declare=_declare,
)  # fmt: skip
