"""Named arrays in a zip of ``.npy`` members plus ``meta.json``: no pickle, atomic writes.

The environment matte and the registration files share this layout
(``numpy.load`` reads their arrays too). :func:`read_npy_zip` bounds its
memory before it decompresses or allocates anything: the file must be a
regular file, the zip may hold only the format's members, stored or
deflated, at compression ratios deflate can reach, ``meta.json`` is small,
and each ``.npy`` member's size and array header must match the shape and
dtype the format derives from ``meta.json``, whose total is capped. Every
problem is the caller's :class:`~envmatte.errors.FileFormatError` subclass,
one line that names the file and says what to do.
"""

from __future__ import annotations

import io
import json
import os
import stat
import zipfile
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from envmatte.atomic import atomic_write_bytes
from envmatte.errors import FileFormatError

MAX_META_BYTES = 1 << 20
#: Deflate cannot compress better than about 1032:1; a member claiming more is forged.
MAX_RATIO = 1100
NPY_HEADER_MAX = 1 << 16


@dataclass(frozen=True)
class NpyZipFormat:
    """What one kind of file holds, and how to tell a technician it is wrong.

    ``check(header, where)`` raises ``error`` for a ``meta.json`` whose
    fields the format refuses; ``declare(header)`` then gives the shape and
    dtype of every array the checked header implies, required and optional.
    """

    kind: str
    format: str
    versions: tuple[int, ...]
    required: tuple[str, ...]
    optional: tuple[str, ...]
    error: type[FileFormatError]
    redo: str
    limit: str
    check: Callable[[dict, str], None]
    declare: Callable[[dict], Mapping[str, tuple[tuple[int, ...], np.dtype]]]


def write_npy_zip(path: str | os.PathLike, header: dict, arrays: Mapping[str, np.ndarray]) -> Path:
    """Write ``header`` as ``meta.json`` and each array as ``NAME.npy``, atomically."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        z.writestr("meta.json", json.dumps(header, indent=2))
        for name, array in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(array), allow_pickle=False)
            z.writestr(f"{name}.npy", member.getvalue())
    return atomic_write_bytes(path, buf.getvalue())


def read_npy_zip(path: str | os.PathLike, spec: NpyZipFormat, *, max_bytes: int) -> tuple[dict, dict[str, np.ndarray]]:
    """Read a file of :func:`write_npy_zip` of the format ``spec``, refusing anything damaged.

    Returns
    -------
    header : dict
        ``meta.json``, checked.
    arrays : dict of str to ndarray
        The arrays present, each of its declared shape and dtype.
    """
    where = f"{spec.kind} {Path(path)}"
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise spec.error(f"{where} does not exist") from None
    except OSError as exc:
        raise spec.error(f"{where} cannot be opened: {exc.strerror}") from exc
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise spec.error(f"{where} is not a regular file; give the path of the {spec.kind} file itself")
        try:
            z = zipfile.ZipFile(f)
        except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
            raise spec.error(
                f"{where} is not a readable {spec.kind} file (truncated or corrupt: {exc}); {spec.redo}"
            ) from exc
        with z:
            try:
                return _read_members(z, spec, where, max_bytes)
            except spec.error:
                raise
            except (zipfile.BadZipFile, OSError, ValueError, EOFError, zlib.error, NotImplementedError) as exc:
                raise spec.error(f"{where} is damaged ({exc}); {spec.redo}") from exc


def _read_members(z: zipfile.ZipFile, spec: NpyZipFormat, where: str, max_bytes: int) -> tuple[dict, dict]:
    """``meta.json`` and the arrays, each checked against what was declared before it is read."""
    required = {"meta.json", *(f"{name}.npy" for name in spec.required)}
    allowed = required | {f"{name}.npy" for name in spec.optional}
    infos = z.infolist()
    names = [i.filename for i in infos]
    if len(infos) > len(allowed) or set(names) - allowed or len(set(names)) != len(names):
        optional = f" (and {', '.join(spec.optional)})" if spec.optional else ""
        raise spec.error(
            f"{where} holds other or repeated members ({', '.join(sorted(set(names) - allowed)) or 'duplicates'}); "
            f"{spec.kind} files hold only meta.json and {', '.join(spec.required)}{optional} .npy"
        )
    missing = sorted(required - set(names))
    if missing:
        raise spec.error(f"{where} lacks the member {missing[0]}; it is incomplete")
    for info in infos:
        if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            raise spec.error(
                f"{where}: member {info.filename} uses compression method {info.compress_type}; only stored or deflated"
            )
        if info.file_size > MAX_RATIO * max(info.compress_size, 1):
            raise spec.error(
                f"{where}: member {info.filename} claims a compression ratio beyond deflate's; it is forged or damaged"
            )
    members = {i.filename: i for i in infos}
    header = _read_header(z, members["meta.json"], spec, where)
    declared = {name: d for name, d in spec.declare(header).items() if f"{name}.npy" in members}
    total = sum(int(np.prod(shape)) * np.dtype(dtype).itemsize for shape, dtype in declared.values())
    if total > max_bytes:
        raise spec.error(
            f"{where} declares {total / 2**30:.1f} GiB of arrays, more than the {max_bytes / 2**30:.1f} GiB "
            f"allowed ({spec.limit})"
        )
    arrays = {}
    for name, (shape, dtype) in declared.items():
        info = members[f"{name}.npy"]
        dtype = np.dtype(dtype)
        if info.file_size > dtype.itemsize * int(np.prod(shape)) + NPY_HEADER_MAX:
            raise spec.error(f"{where}: member {info.filename} is larger than the {shape} its meta.json declares")
        with z.open(info) as member:
            arrays[name] = _read_npy(member, info, shape, dtype, spec, f"{where}: member {info.filename}")
    return header, arrays


def _read_header(z: zipfile.ZipFile, info: zipfile.ZipInfo, spec: NpyZipFormat, where: str) -> dict:
    if info.file_size > MAX_META_BYTES:
        raise spec.error(f"{where}: meta.json is {info.file_size} bytes; it should be a few kB")
    try:
        header = json.loads(z.read(info))
    except RecursionError:
        raise spec.error(f"{where}: meta.json is nested too deeply") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise spec.error(f"{where}: meta.json is not JSON ({exc})") from None
    if not isinstance(header, dict):
        raise spec.error(f"{where}: meta.json is a {type(header).__name__}, not an object")
    if header.get("format") != spec.format:
        raise spec.error(f"{where} is of another format ({header.get('format')!r}; expected {spec.format!r})")
    if header.get("version") not in spec.versions:
        raise spec.error(
            f"{where} has format version {header.get('version')!r}; this software reads versions "
            + ", ".join(map(str, spec.versions))
        )
    spec.check(header, where)
    return header


def _read_npy(member, info: zipfile.ZipInfo, shape: tuple[int, ...], dtype: np.dtype, spec, where: str) -> np.ndarray:
    """One array, its ``.npy`` header checked against ``shape`` and ``dtype`` before its data is read."""
    version = np.lib.format.read_magic(member)
    if version == (1, 0):
        got, fortran, stored = np.lib.format.read_array_header_1_0(member, max_header_size=NPY_HEADER_MAX)
    elif version == (2, 0):
        got, fortran, stored = np.lib.format.read_array_header_2_0(member, max_header_size=NPY_HEADER_MAX)
    else:
        raise spec.error(f"{where} is .npy version {version}; expected 1.0 or 2.0")
    # either byte order, never objects: the data is read raw, so pickles cannot run
    if tuple(got) != shape or stored.kind != dtype.kind or stored.itemsize != dtype.itemsize:
        raise spec.error(f"{where} holds {stored} {tuple(got)}, but meta.json declares {dtype} {shape}")
    nbytes = dtype.itemsize * int(np.prod(shape))
    if info.file_size != member.tell() + nbytes:
        raise spec.error(f"{where} is {info.file_size} bytes, not the {member.tell() + nbytes} its header declares")
    out = np.empty(shape[::-1] if fortran else shape, dtype=stored)
    view = memoryview(out.reshape(-1).view(np.uint8))
    done = 0
    while done < nbytes:
        n = member.readinto(view[done:])
        if not n:
            raise spec.error(f"{where} is truncated")
        done += n
    out = out.T if fortran else out
    return out.astype(dtype, copy=False)
