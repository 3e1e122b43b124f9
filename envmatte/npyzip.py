"""Named arrays in a zip of ``.npy`` members plus ``meta.json``: no pickle, atomic writes.

The environment matte and the registration files share this layout
(``numpy.load`` reads their arrays too). Reading refuses anything damaged
with the caller's :class:`~envmatte.errors.FileFormatError` subclass and a
message that names the file and says what to do.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
import zlib
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import numpy as np

from envmatte.atomic import atomic_write_bytes
from envmatte.errors import FileFormatError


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


def read_npy_zip(
    path: str | os.PathLike,
    names: Iterable[str],
    *,
    kind: str,
    format: str,
    version: int,
    error: type[FileFormatError],
    redo: str,
    check: Callable[[dict, zipfile.ZipFile, str], None] | None = None,
) -> tuple[dict, dict[str, np.ndarray]]:
    """Read a file of :func:`write_npy_zip`, refusing anything damaged.

    Parameters
    ----------
    path : path
    names : iterable of str
        The arrays to read.
    kind : str, keyword-only
        What the file is, for messages ("environment matte").
    format, version : keyword-only
        The ``meta.json`` ``format`` and ``version`` this software reads.
    error : FileFormatError subclass, keyword-only
        Raised for every problem.
    redo : str, keyword-only
        What the technician should do about a damaged file.
    check : callable, keyword-only
        ``check(header, zipfile, where)`` raises ``error`` for a header or
        members this format refuses (sizes, fields), before arrays are read.

    Returns
    -------
    header : dict
    arrays : dict of str to ndarray
    """
    where = f"{kind} {Path(path)}"
    try:
        z = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise error(f"{where} does not exist") from None
    except (zipfile.BadZipFile, OSError) as exc:
        raise error(f"{where} is not a readable {kind} file (truncated or corrupt: {exc}); {redo}") from exc
    with z:
        try:
            header = json.loads(z.read("meta.json"))
            got = header.get("format") if isinstance(header, dict) else None
            if got != format:
                raise error(f"{where} is of another format ({got!r}; a {kind} has {format!r})")
            if header.get("version") != version:
                raise error(f"{where} has format version {header.get('version')!r}; this software reads version {version}")
            if check is not None:
                check(header, z, where)
            arrays = {
                name: np.lib.format.read_array(io.BytesIO(z.read(f"{name}.npy")), allow_pickle=False) for name in names
            }
        except error:
            raise
        except KeyError as exc:
            raise error(f"{where} lacks the member {exc.args[0]}; it is incomplete") from exc
        except (zipfile.BadZipFile, OSError, ValueError, EOFError, zlib.error) as exc:
            raise error(f"{where} is damaged ({exc}); {redo}") from exc
    return header, arrays
