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
  cell ``[j/W, (j+1)/W) x [i/H, (i+1)/H)`` (the backdrop's texture frame).

``faces`` names each face (``"back"`` first, then sidedrops such as ``"left"``,
``"right"``); ``meta`` is free JSON-able provenance (session, settings, times).

File format (``.npz``-compatible zip, no pickle anywhere): members
``meta.json`` (``{"format": "envmatte", "version": 2, "faces": [...],
"shape": [H, W], "meta": {...}}``) and one ``.npy`` file per array (``F``,
``alpha``, ``R``, ``A``, ``residual``, and ``direct`` where there is one).
``numpy.load(path)`` can read the arrays; :func:`load_matte` also checks
CRCs, shapes, dtypes and ranges. Version 1 files (no ``direct``) still load.

:func:`load_matte` bounds its memory before it decompresses or allocates
anything: the file must be a regular file, the zip may hold only these
members, stored or deflated, and each ``.npy`` member's declared size and
array header must match the shape ``meta.json`` declares, whose total is
capped (``max_bytes``).
"""

from __future__ import annotations

import io
import json
import os
import stat
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from envmatte.atomic import atomic_write_bytes
from envmatte.errors import MatteFormatError

FORMAT = "envmatte"
VERSION = 2
#: Versions this software reads: 1 had no ``direct`` member.
READABLE = (1, 2)
_ARRAYS = ("F", "alpha", "R", "A", "residual")
_OPTIONAL = ("direct",)
_REQUIRED = frozenset({"meta.json", *(f"{name}.npy" for name in _ARRAYS)})
_MEMBERS = _REQUIRED | {f"{name}.npy" for name in _OPTIONAL}
#: Default cap on a matte's arrays in memory: a 4096 x 4096 matte of three faces with ``direct`` is 2 GiB.
MAX_MATTE_BYTES = 2 << 30
MAX_META_BYTES = 1 << 20
MAX_FACES = 64
MAX_SIDE = 1 << 16
#: Deflate cannot compress better than about 1032:1; a member claiming more is forged.
MAX_RATIO = 1100
_NPY_HEADER_MAX = 1 << 16


def _shapes(h: int, w: int, m: int) -> dict[str, tuple[int, ...]]:
    return {
        "F": (h, w, 3), "alpha": (h, w), "R": (m, h, w, 3), "A": (m, h, w, 4), "residual": (m, h, w), "direct": (h, w, 4),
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
        """The matte's arrays by member name, ``direct`` only where there is one."""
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
    path = Path(path)
    buf = io.BytesIO()
    header = {
        "format": FORMAT,
        "version": VERSION,
        "faces": list(matte.faces),
        "shape": list(matte.shape),
        "meta": matte.meta,
    }
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        z.writestr("meta.json", json.dumps(header, indent=2))
        for name, array in matte.arrays().items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(array), allow_pickle=False)
            z.writestr(f"{name}.npy", member.getvalue())
    atomic_write_bytes(path, buf.getvalue())
    return path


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
    path = Path(path)
    where = f"environment matte {path}"
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise MatteFormatError(f"{where} does not exist") from None
    except OSError as exc:
        raise MatteFormatError(f"{where} cannot be opened: {exc.strerror}") from exc
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise MatteFormatError(f"{where} is not a regular file; give the path of a .npz matte")
        try:
            z = zipfile.ZipFile(f)
        except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
            raise MatteFormatError(
                f"{where} is not a readable matte file (truncated or corrupt: {exc}); "
                "extract it again from its session"
            ) from exc
        with z:
            try:
                header, arrays = _read_members(z, where, max_bytes)
            except MatteFormatError:
                raise
            except (zipfile.BadZipFile, OSError, ValueError, EOFError, zlib.error, NotImplementedError) as exc:
                raise MatteFormatError(f"{where} is damaged ({exc}); extract it again from its session") from exc
    problems = _check_arrays(arrays, len(header["faces"]))
    if problems:
        raise MatteFormatError(f"{where} is inconsistent: " + "; ".join(problems))
    return EnvironmentMatte(**arrays, faces=tuple(header["faces"]), meta=header.get("meta", {}))


def _read_members(z: zipfile.ZipFile, where: str, max_bytes: int) -> tuple[dict, dict[str, np.ndarray]]:
    """``meta.json`` and the arrays, each checked against what was declared before it is read."""
    infos = z.infolist()
    names = [i.filename for i in infos]
    if len(infos) > len(_MEMBERS) or set(names) - _MEMBERS or len(set(names)) != len(names):
        raise MatteFormatError(
            f"{where} holds other or repeated members ({', '.join(sorted(set(names) - _MEMBERS)) or 'duplicates'}); "
            "a matte holds only meta.json and F, alpha, R, A, residual (and direct) .npy"
        )
    members = {i.filename: i for i in infos}
    missing = sorted(_REQUIRED - set(names))
    if missing:
        raise MatteFormatError(f"{where} lacks the member {missing[0]}; it is incomplete")
    for info in infos:
        if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            raise MatteFormatError(f"{where}: member {info.filename} uses compression method {info.compress_type}; only stored or deflated")
        if info.file_size > MAX_RATIO * max(info.compress_size, 1):
            raise MatteFormatError(f"{where}: member {info.filename} claims a compression ratio beyond deflate's; it is forged or damaged")
    header = _read_header(z, members["meta.json"], where)
    (h, w), m = header["shape"], len(header["faces"])
    shapes = {name: shape for name, shape in _shapes(h, w, m).items() if f"{name}.npy" in members}
    total = 4 * sum(int(np.prod(shape)) for shape in shapes.values())
    if total > max_bytes:
        raise MatteFormatError(
            f"{where} declares a {w}x{h} matte of {m} faces, {total / 2**30:.1f} GiB of arrays, "
            f"more than the {max_bytes / 2**30:.1f} GiB allowed (load_matte(max_bytes=...))"
        )
    arrays = {}
    for name, shape in shapes.items():
        info = members[f"{name}.npy"]
        if info.file_size > 4 * int(np.prod(shape)) + _NPY_HEADER_MAX:
            raise MatteFormatError(f"{where}: member {info.filename} is larger than the {shape} its meta.json declares")
        with z.open(info) as member:
            arrays[name] = _read_npy(member, info, shape, f"{where}: member {info.filename}")
    return header, arrays


def _read_header(z: zipfile.ZipFile, info: zipfile.ZipInfo, where: str) -> dict:
    if info.file_size > MAX_META_BYTES:
        raise MatteFormatError(f"{where}: meta.json is {info.file_size} bytes; a matte's is a few kB")
    try:
        header = json.loads(z.read(info))
    except RecursionError:
        raise MatteFormatError(f"{where}: meta.json is nested too deeply") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MatteFormatError(f"{where}: meta.json is not JSON ({exc})") from None
    if not isinstance(header, dict):
        raise MatteFormatError(f"{where}: meta.json is a {type(header).__name__}, not an object")
    if header.get("format") != FORMAT:
        raise MatteFormatError(f"{where} is not an environment matte (format {header.get('format')!r})")
    if header.get("version") not in READABLE:
        raise MatteFormatError(
            f"{where} has format version {header.get('version')!r}; this software reads versions "
            + ", ".join(map(str, READABLE))
        )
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
    return header


def _read_npy(member, info: zipfile.ZipInfo, shape: tuple[int, ...], where: str) -> np.ndarray:
    """One array, its ``.npy`` header checked against ``shape`` before its data is read."""
    version = np.lib.format.read_magic(member)
    if version == (1, 0):
        got, fortran, dtype = np.lib.format.read_array_header_1_0(member, max_header_size=_NPY_HEADER_MAX)
    elif version == (2, 0):
        got, fortran, dtype = np.lib.format.read_array_header_2_0(member, max_header_size=_NPY_HEADER_MAX)
    else:
        raise MatteFormatError(f"{where} is .npy version {version}; expected 1.0 or 2.0")
    if tuple(got) != shape or dtype.kind != "f" or dtype.itemsize != 4:
        raise MatteFormatError(f"{where} holds {dtype} {tuple(got)}, but meta.json declares float32 {shape}")
    nbytes = 4 * int(np.prod(shape))
    if info.file_size != member.tell() + nbytes:
        raise MatteFormatError(f"{where} is {info.file_size} bytes, not the {member.tell() + nbytes} its header declares")
    out = np.empty(shape[::-1] if fortran else shape, dtype=dtype)
    view = memoryview(out).cast("B")
    done = 0
    while done < nbytes:
        n = member.readinto(view[done:])
        if not n:
            raise MatteFormatError(f"{where} is truncated")
        done += n
    out = out.T if fortran else out
    return out.astype(np.float32, copy=False)
