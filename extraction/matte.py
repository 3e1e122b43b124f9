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
  :mod:`compositing.footprints`), 0 a box;
* ``A2`` and ``R2`` optionally, both or neither: per face a second
  rectangle ``(m, H, W, 4)`` and its coefficient ``(m, H, W, 3)``, where a
  pixel sees two separated regions of that face (the seed's figure 9,
  :mod:`extraction.regions`); ``R`` and ``A`` are then the first region's,
  and equation (1) sums ``R2 M(T, A2)`` as one more term of the face. Empty
  (``l == r``, ``R2 = 0``) where a pixel sees one region; such pixels'
  ``model`` is :data:`TWO_BOXES`.

A depth-corrected matte (:mod:`extraction.depth`, the seed paper's section 6)
also holds, for the faces the stage moved (the backdrop), the same per face
at a second, far depth: ``A_far (m, H, W, 4)`` (which may reach past the
texture, where the pixel's light leaves the face) and ``R_far (m, H, W, 3)``,
and the foreground colour and coverage there, ``F_far (H, W, 3)`` and
``alpha_far (H, W)`` (optional within the set: a matte joined before it
existed has ``R_far`` split with the near ``alpha``, and composites keep
that ``alpha`` at every depth); where a third depth was captured, the
same at that depth, ``A_mid``, ``R_mid``, ``F_mid`` and ``alpha_mid``
(optional, all four or none, with the record's ``middle_mm``: composites
interpolate through them);
``flip (m, H, W, 2)`` 1 where the beam joining a pixel's two rectangles is
flipped (a focal point between the depths) along columns, rows, else 0; and
``beam (m, H, W)`` 1 where the two depths agree and the beam is used, 0
where they disagree beyond the noise and the nearest depth's rectangle is
kept. ``depth`` (in ``meta.json``) records the depths and stage positions
(:func:`check_depth_record`). Faces without a second depth carry
``A_far = A``, ``R_far = R``, ``beam = 0``.

``faces`` names each face (``"back"`` first, then sidedrops such as ``"left"``,
``"right"``); ``meta`` is free JSON-able provenance (session, settings, times).

File format (``.npz``-compatible zip, no pickle anywhere): members
``meta.json`` (``{"format": "envmatte", "version": 3, "faces": [...],
"shape": [H, W], "meta": {...}}``, and ``"depth": {...}`` in a
depth-corrected matte) and one ``.npy`` file per array (``F``, ``alpha``,
``R``, ``A``, ``residual``, and ``direct``, ``model``, ``footprint``, ``A2``, ``R2``, ``A_far``,
``R_far``, ``F_far``, ``alpha_far``, ``A_mid``, ``R_mid``, ``F_mid``, ``alpha_mid``, ``flip``, ``beam``
where there are). ``numpy.load(path)``
can read the arrays; :func:`load_matte` also checks CRCs, shapes, dtypes and
ranges. Version 3 added ``model``, ``footprint`` and the depth members
(and later, optional within it, ``A2`` and ``R2``);
versions 1 (no ``direct``) and 2 still load.

The compact form (version 4, ``save_matte(..., compact=True)``) stores per
pixel only what its model uses, and :func:`load_matte` reads it back into
the same dense matte, bit for bit. ``pixels`` (``(ceil(H W / 8),) uint8``,
:func:`numpy.packbits` of the flat pixel order) marks the pixels that store
``F`` and ``alpha`` (and ``F_far``, ``alpha_far``, ``F_mid``, ``alpha_mid``); ``entries`` (``(m, ceil(H W / 8))
uint8``) marks per face the pixels that store ``R`` and ``A`` (and
``footprint``, ``A_far``, ``R_far``, ``A_mid``, ``R_mid``, ``flip``, ``beam``). Those members then
hold only the marked values: ``F (n, 3)``, ``alpha (n,)``, ``R (e, 3)``,
``A (e, 4)``, ..., the entries face after face, each face's in pixel order;
every other value is 0. A pixel or entry is marked where any of its values
is not 0, so an extracted matte's background pixels store nothing, its
opaque ones ``F`` and ``alpha``, its box and Gaussian ones ``R``, ``A`` (and
the footprint code) of the faces they use. ``residual`` (the confidence map,
nonzero at every pixel), ``direct`` (where the backdrop is seen, at every
pixel) and ``model`` stay dense. ``meta.json`` declares the counts,
``"compact": {"pixels": n, "entries": [e_0, ..., e_m-1]}``; the loader
checks them against the image's size before reading and against the marks
after, and bounds the dense matte it builds by ``max_bytes`` too.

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
#: The compact form's version (module notes); dense mattes are still written as :data:`VERSION`.
COMPACT_VERSION = 4
#: Versions this software reads: 1 had no ``direct`` member, 2 no ``model``, ``footprint`` or depth members.
READABLE = (1, 2, 3, 4)
_ARRAYS = ("F", "alpha", "R", "A", "residual")
_OPTIONAL = ("direct", "model", "footprint", "A2", "R2")
#: Optional members that belong together: a second region's rectangle and coefficient.
_SECOND = ("A2", "R2")
#: Members of a depth-corrected matte: all of them or none (but :data:`_DEPTH_OPTIONAL`).
_DEPTH = ("A_far", "R_far", "F_far", "flip", "beam")
#: The third depth's members: all or none, with the record's ``middle_mm``.
_DEPTH_MIDDLE = ("A_mid", "R_mid", "F_mid", "alpha_mid")
#: Depth members a depth-corrected matte may lack: mattes joined before ``alpha_far`` or the third depth's
#: members existed still load.
_DEPTH_OPTIONAL = ("alpha_far", *_DEPTH_MIDDLE)
#: How a depth-corrected matte's beams were connected: by the profile's flag, or per pixel from a third depth.
CONNECTIONS = ("orientation", "third-depth", "straight", "flipped")
#: Members the compact form stores at marked pixels, and at marked entries of each face.
_PIXEL = ("F", "alpha", "F_far", "alpha_far", "F_mid", "alpha_mid")
_ENTRY = ("R", "A", "footprint", "A2", "R2", "A_far", "R_far", "A_mid", "R_mid", "flip", "beam")
#: The compact form's marks.
_MARKS = ("pixels", "entries")
#: Members of another dtype than float32.
_DTYPES = {"model": np.dtype(np.uint8), "footprint": np.dtype(np.uint8), "pixels": np.dtype(np.uint8),
           "entries": np.dtype(np.uint8)}  # fmt: skip
#: Codes of the ``model`` member.
BACKGROUND, OPAQUE, BOX, GAUSSIAN, TWO_BOXES = 0, 1, 2, 3, 4
#: Added to a ``model`` code where no model explains the pixel's photographs.
UNEXPLAINED = 128
#: Default cap on a matte's arrays in memory: a 4096 x 4096 matte of three faces with ``direct`` is 2 GiB.
MAX_MATTE_BYTES = 2 << 30
MAX_FACES = 64
MAX_SIDE = 1 << 16


def _shapes(h: int, w: int, m: int) -> dict[str, tuple[int, ...]]:
    return {
        "F": (h, w, 3), "alpha": (h, w), "R": (m, h, w, 3), "A": (m, h, w, 4), "residual": (m, h, w), "direct": (h, w, 4),
        "model": (h, w), "footprint": (m, h, w), "A2": (m, h, w, 4), "R2": (m, h, w, 3),
        "A_far": (m, h, w, 4), "R_far": (m, h, w, 3), "F_far": (h, w, 3), "flip": (m, h, w, 2), "beam": (m, h, w),
        "alpha_far": (h, w), "A_mid": (m, h, w, 4), "R_mid": (m, h, w, 3), "F_mid": (h, w, 3), "alpha_mid": (h, w),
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
    A2: np.ndarray | None = None
    R2: np.ndarray | None = None
    A_far: np.ndarray | None = None
    R_far: np.ndarray | None = None
    F_far: np.ndarray | None = None
    alpha_far: np.ndarray | None = None
    A_mid: np.ndarray | None = None
    R_mid: np.ndarray | None = None
    F_mid: np.ndarray | None = None
    alpha_mid: np.ndarray | None = None
    flip: np.ndarray | None = None
    beam: np.ndarray | None = None
    #: The depth record of a depth-corrected matte (:func:`check_depth_record`), else None.
    depth: dict | None = None

    def __post_init__(self) -> None:
        self.faces = tuple(self.faces)
        problems = _check_arrays(self.arrays(), len(self.faces))
        if sum(getattr(self, k) is None for k in _SECOND) == 1:
            problems.append(f"{' and '.join(_SECOND)} belong together: a second region's rectangle and coefficient")
        present = [k for k in _DEPTH if getattr(self, k) is not None]
        if self.alpha_far is not None and not present:
            problems.append(f"alpha_far belongs to a depth-corrected matte, with {', '.join(_DEPTH)}")
        middle = [k for k in _DEPTH_MIDDLE if getattr(self, k) is not None]
        if middle and (len(middle) < len(_DEPTH_MIDDLE) or not present or (self.depth or {}).get("middle_mm") is None):
            problems.append(f"{', '.join(_DEPTH_MIDDLE)} belong together to a matte joined with a third depth")
        if present and (len(present) < len(_DEPTH) or self.depth is None):
            problems.append(f"a depth-corrected matte needs all of {', '.join(_DEPTH)} and its depth record")
        elif self.depth is not None:
            problems += check_depth_record(self.depth, list(self.faces)) if present else [
                f"a depth record needs the members {', '.join(_DEPTH)}"
            ]
        if problems:
            raise MatteFormatError("inconsistent environment matte: " + "; ".join(problems))

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the matte image."""
        return self.alpha.shape

    def arrays(self) -> dict[str, np.ndarray]:
        """The matte's arrays by member name, the optional ones only where there are."""
        names = _ARRAYS + tuple(k for k in _OPTIONAL + _DEPTH + _DEPTH_OPTIONAL if getattr(self, k) is not None)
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
    for name in ("alpha", "alpha_far", "alpha_mid"):
        a = arrays.get(name)
        if a is not None and (a.min() < 0 or a.max() > 1):
            problems.append(f"{name} lies outside [0, 1]")
    model = arrays.get("model")
    if model is not None and np.any((model & ~np.uint8(UNEXPLAINED)) > TWO_BOXES):
        problems.append(f"model holds codes other than {BACKGROUND} to {TWO_BOXES} (+{UNEXPLAINED})")
    footprint = arrays.get("footprint")
    if footprint is not None and np.any(footprint > 1):
        problems.append("footprint holds codes other than 0 (box) and 1 (Gaussian)")
    for name in ("A", "direct", "A2", "A_far", "A_mid"):
        A = arrays.get(name)
        if A is None:
            continue
        # A cross-section at another depth may reach past the texture: light that leaves the face there.
        if name in ("A", "direct", "A2") and A.size and (A.min() < 0 or A.max() > 1):
            problems.append(f"rectangles {name} lie outside the unit square")
        if np.any(A[..., 1] < A[..., 0]) or np.any(A[..., 3] < A[..., 2]):
            problems.append(f"some rectangles {name} have r < l or b < t")
    for name in ("flip", "beam"):
        flags = arrays.get(name)
        if flags is not None and not np.all((flags == 0) | (flags == 1)):
            problems.append(f"{name} must hold only 0 and 1")
    return problems


def check_depth_record(record: object, faces: list) -> list[str]:
    """Problems with a depth-corrected matte's ``depth`` record, as messages (empty if none).

    The record is a JSON object: ``faces`` (the faces the stage moved, a
    non-empty subset of the matte's), ``depths_mm`` ``[near, far]`` (the
    stage positions the two captures were planned at, distinct),
    ``positions_mm`` (the positions read back, one per captured depth, the
    third depth's last), ``middle_mm`` (the third depth, or null),
    ``perspective_mm`` (the distance from the camera's centre of projection
    to the near depth when texture fractions are fractions of the camera's
    view, or null when they are of a monitor that keeps its size; positive)
    and ``connection`` (one of :data:`CONNECTIONS`).
    """
    if not isinstance(record, dict):
        return ["must be an object"]
    problems = []

    def number(x: object) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x)

    moved = record.get("faces")
    if not isinstance(moved, list) or not moved or not set(moved) <= set(faces):
        problems.append(f"'faces' must be a non-empty list of the matte's faces ({', '.join(faces)})")
    depths = record.get("depths_mm")
    if not isinstance(depths, list) or len(depths) != 2 or not all(map(number, depths)) or depths[0] == depths[1]:
        problems.append("'depths_mm' must be two distinct numbers, [near, far]")
    positions = record.get("positions_mm")
    if not isinstance(positions, list) or not 2 <= len(positions) <= 3 or not all(map(number, positions)):
        problems.append("'positions_mm' must be the 2 or 3 stage positions read back")
    middle = record.get("middle_mm")
    if middle is not None and not number(middle):
        problems.append("'middle_mm' must be a number or null")
    perspective = record.get("perspective_mm")
    if perspective is not None and not (number(perspective) and perspective > 0):
        problems.append("'perspective_mm' must be a positive number or null")
    if record.get("connection") not in CONNECTIONS:
        problems.append(f"'connection' must be one of {', '.join(CONNECTIONS)}")
    return problems


def save_matte(matte: EnvironmentMatte, path: str | os.PathLike, *, compact: bool = False) -> Path:
    """Write ``matte`` atomically to ``path`` (conventionally ``*.npz``).

    ``compact=True`` writes the compact form (version 4, module notes),
    which :func:`load_matte` reads back into the same matte exactly; else
    the dense form (version 3), which older software reads too.
    """
    header = {
        "format": FORMAT,
        "version": COMPACT_VERSION if compact else VERSION,
        "faces": list(matte.faces),
        "shape": list(matte.shape),
        "meta": matte.meta,
    }
    if matte.depth is not None:
        header["depth"] = matte.depth
    arrays = matte.arrays()
    if compact:
        arrays, header["compact"] = _compacted(arrays, len(matte.faces))
    return write_npy_zip(path, header, arrays)


def _nonzero(a: np.ndarray, rows: int) -> np.ndarray:
    """``(rows,) bool``: where a row of ``a`` (split into ``rows`` along its first axes) has a bit set, -0.0 too."""
    return np.ascontiguousarray(a).view(np.uint8).reshape(rows, -1).any(axis=1)


def _compacted(arrays: dict[str, np.ndarray], m: int) -> tuple[dict[str, np.ndarray], dict]:
    """The compact form's members and its ``meta.json`` counts (module notes)."""
    h, w = arrays["alpha"].shape
    n = h * w
    pixel = np.zeros(n, bool)
    entry = np.zeros(m * n, bool)
    for name, a in arrays.items():
        if name in _PIXEL:
            pixel |= _nonzero(a, n)
        elif name in _ENTRY:
            entry |= _nonzero(a, m * n)
    out = {name: a for name, a in arrays.items() if name not in _PIXEL + _ENTRY}
    out["pixels"] = np.packbits(pixel)
    out["entries"] = np.packbits(entry.reshape(m, n), axis=1)
    for name, a in arrays.items():
        if name in _PIXEL:
            out[name] = a.reshape(n, *a.shape[2:])[pixel]
        elif name in _ENTRY:
            out[name] = a.reshape(m * n, *a.shape[3:])[entry]
    counts = {"pixels": int(pixel.sum()), "entries": entry.reshape(m, n).sum(axis=1).tolist()}
    return out, counts


def load_matte(path: str | os.PathLike, *, max_bytes: int = MAX_MATTE_BYTES) -> EnvironmentMatte:
    """Read a matte written by :func:`save_matte`, dense or compact, refusing anything damaged.

    Parameters
    ----------
    path : path
        The matte file (a regular file, not a device or pipe).
    max_bytes : int
        Largest total size of the arrays to load (default 2 GiB), those in
        the file and, for a compact one, the dense matte built from them.

    Raises
    ------
    MatteFormatError
        If the file is missing, not a regular file, truncated, fails a CRC,
        is of another format or version, declares arrays larger than
        ``max_bytes`` or members that disagree with its ``meta.json``, or
        holds arrays of the wrong shape, dtype or range, or (compact) marks
        other counts of values than it declares.
    """
    where = f"environment matte {Path(path)}"
    header, arrays = read_npy_zip(path, _FILE, max_bytes=max_bytes)
    if header["version"] == COMPACT_VERSION:
        arrays = _expanded(header, arrays, where, max_bytes)
    elif set(_MARKS) & set(arrays):
        raise MatteFormatError(
            f"{where} holds {' and '.join(sorted(set(_MARKS) & set(arrays)))} but is of dense version "
            f"{header['version']}; it is damaged or forged: {_FILE.redo}"
        )
    problems = _check_arrays(arrays, len(header["faces"]))
    if problems:
        raise MatteFormatError(f"{where} is inconsistent: " + "; ".join(problems))
    try:
        return EnvironmentMatte(
            **arrays, faces=tuple(header["faces"]), meta=header.get("meta", {}), depth=header.get("depth")
        )
    except MatteFormatError as exc:
        raise MatteFormatError(f"{where}: {exc}") from None


def _expanded(header: dict, arrays: dict[str, np.ndarray], where: str, max_bytes: int) -> dict[str, np.ndarray]:
    """The dense arrays of a compact matte's members, its marks checked against its values first."""
    missing = [name for name in _MARKS if name not in arrays]
    if missing:
        raise MatteFormatError(f"{where} lacks the member {missing[0]}.npy; it is incomplete")
    (h, w), m = header["shape"], len(header["faces"])
    n = h * w
    shapes = _shapes(h, w, m)
    dense = sum(
        int(np.prod(shapes[name])) * _DTYPES.get(name, np.dtype(np.float32)).itemsize
        for name in arrays if name not in _MARKS
    )  # fmt: skip
    if dense > max_bytes:
        raise MatteFormatError(
            f"{where} expands to {dense / 2**30:.1f} GiB of arrays, more than the {max_bytes / 2**30:.1f} GiB "
            f"allowed ({_FILE.limit})"
        )
    counts = {"pixels": [header["compact"]["pixels"]], "entries": header["compact"]["entries"]}
    marks = {}
    for name, declared in counts.items():
        bits = np.unpackbits(arrays[name].reshape(len(declared), -1), axis=1)
        if bits[:, n:].any():
            raise MatteFormatError(f"{where}: {name}.npy marks pixels past the image's {n}; it is damaged or forged")
        marked = bits[:, :n].sum(axis=1).tolist()
        if marked != declared:
            raise MatteFormatError(
                f"{where}: {name}.npy marks {marked} values where meta.json declares {declared}; "
                "it is damaged or forged"
            )
        marks[name] = bits[:, :n].reshape(-1).astype(bool)
    out = {name: a for name, a in arrays.items() if name not in _PIXEL + _ENTRY + _MARKS}
    for name, a in arrays.items():
        if name in _PIXEL + _ENTRY:
            rows = marks["pixels" if name in _PIXEL else "entries"]
            full = np.zeros((len(rows), *a.shape[1:]), a.dtype)
            full[rows] = a
            out[name] = full.reshape(shapes[name])
    return out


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
    counts = header.get("compact")
    if header["version"] != COMPACT_VERSION:
        if counts is not None:
            raise MatteFormatError(
                f"{where}: meta.json 'compact' belongs to version {COMPACT_VERSION}, not {header['version']}"
            )
        return
    n = shape[0] * shape[1]

    def count(x: object) -> bool:  # untrusted: at most one value a pixel
        return type(x) is int and 0 <= x <= n

    if (
        not isinstance(counts, dict)
        or not count(counts.get("pixels"))
        or not isinstance(counts.get("entries"), list)
        or len(counts["entries"]) != len(faces)
        or not all(map(count, counts["entries"]))
    ):
        raise MatteFormatError(
            f"{where}: meta.json 'compact' must be {{'pixels': n, 'entries': [one per face]}}, "
            f"each a count of 0 to the {n} pixels"
        )


def _declare(header: dict) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    (h, w), m = header["shape"], len(header["faces"])
    shapes = _shapes(h, w, m)
    packed = -(-h * w // 8)
    shapes.update(pixels=(packed,), entries=(m, packed))
    if header["version"] == COMPACT_VERSION:
        pixels, entries = header["compact"]["pixels"], sum(header["compact"]["entries"])
        shapes.update({name: (pixels, *shapes[name][2:]) for name in _PIXEL})
        shapes.update({name: (entries, *shapes[name][3:]) for name in _ENTRY})
    return {name: (shape, _DTYPES.get(name, np.dtype(np.float32))) for name, shape in shapes.items()}


_FILE = NpyZipFormat(
    kind="environment matte", format=FORMAT, versions=READABLE, required=_ARRAYS, optional=_OPTIONAL + _DEPTH + _DEPTH_OPTIONAL + _MARKS,
    error=MatteFormatError, redo="extract it again from its session", limit="load_matte(max_bytes=...)",
    check=_check_header, declare=_declare,
)  # fmt: skip
