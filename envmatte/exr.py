"""OpenEXR files through the ``OpenEXR`` package: named float channels in, and out atomically.

An EXR file is a set of named channels of one size, each ``half`` (float16)
or ``float`` (float32), and a header of attributes. Layers are a naming
convention: channel ``"F.R"`` is channel ``R`` of layer ``F``, and the
unprefixed ``R``, ``G``, ``B``, ``A`` are the default layer every reader
shows. OpenCV may be built without OpenEXR (the wheels are), so images go
through this module instead (:mod:`envmatte.images`).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import OpenEXR

from envmatte.atomic import atomic_write_bytes
from envmatte.errors import ImageReadError, UsageError

#: The first bytes of every OpenEXR file.
EXR_MAGIC = b"\x76\x2f\x31\x01"
#: Sample types a channel may be stored in.
SAMPLE_TYPES = (np.float16, np.float32)


def encode_exr(channels: Mapping[str, np.ndarray], *, attributes: Mapping[str, str] | None = None) -> bytes:
    """The bytes of a scanline OpenEXR file (ZIP compressed, lossless) holding ``channels``.

    Parameters
    ----------
    channels : Mapping[str, ndarray (H, W)]
        Channel name -> samples, all of one shape, each float16 or float32
        (stored as that type: ``half`` or ``float``).
    attributes : Mapping[str, str], optional
        Extra string attributes for the header (a reader keeps them).

    Raises
    ------
    UsageError
        Naming the channel, if it has another shape or sample type.
    """
    shapes = {np.shape(v) for v in channels.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise UsageError(f"an EXR file needs channels of one (H, W) shape, got {sorted(map(str, shapes))}")
    for name, values in channels.items():
        if np.asarray(values).dtype not in SAMPLE_TYPES:
            raise UsageError(f"EXR channel {name!r} must be float16 or float32, got {np.asarray(values).dtype}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, **(attributes or {})}
    pixels = {name: np.ascontiguousarray(values) for name, values in channels.items()}
    # The package writes to a path only; a private folder keeps the half-written file out of sight.
    with tempfile.TemporaryDirectory(prefix="envmatte-exr-") as folder:
        path = Path(folder) / "image.exr"
        with OpenEXR.File(header, pixels) as exr:
            exr.write(str(path))
        return path.read_bytes()


def write_exr(
    path: str | os.PathLike, channels: Mapping[str, np.ndarray], *, attributes: Mapping[str, str] | None = None
) -> str:
    """Write :func:`encode_exr`'s file atomically to ``path``; return its SHA-256."""
    data = encode_exr(channels, attributes=attributes)
    atomic_write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


def read_exr(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """Every channel of an OpenEXR file, as stored, and its header.

    Returns
    -------
    channels : dict[str, ndarray (H, W)]
        Channel name -> samples (float16, float32 or uint32 as stored).
    header : dict
        The file's attributes, as the ``OpenEXR`` package gives them.

    Raises
    ------
    ImageReadError
        Naming the file, if it is missing, not OpenEXR, or damaged.
    """
    path = Path(path)
    if not path.is_file():
        raise ImageReadError(f"image {path} does not exist")
    try:
        with OpenEXR.File(str(path), separate_channels=True) as exr:
            channels = {name: np.array(c.pixels) for name, c in exr.channels().items()}
            return channels, dict(exr.header())
    except Exception as exc:  # the package raises bare RuntimeError/OSError for any damage
        raise ImageReadError(f"image {path} is not a readable OpenEXR file ({exc}); write or copy it again") from None


def read_exr_rgb(path: str | os.PathLike) -> np.ndarray:
    """The default layer of an OpenEXR file as RGB float32 (a grey ``Y`` file repeated over three).

    Raises
    ------
    ImageReadError
        Naming the file and the channels it has, if it has neither ``R``,
        ``G``, ``B`` nor ``Y``, or values that are not finite.
    """
    channels, _ = read_exr(path)
    names = ("R", "G", "B") if all(c in channels for c in "RGB") else ("Y",) * 3 if "Y" in channels else None
    if names is None:
        raise ImageReadError(
            f"image {path} has no R, G, B (or Y) channels, only {', '.join(sorted(channels)) or 'none'}; "
            "write the picture as the file's default layer"
        )
    image = np.stack([channels[n].astype(np.float32) for n in names], axis=-1)
    if not np.all(np.isfinite(image)):
        raise ImageReadError(f"image {path} holds NaN or infinite values; replace them in the file")
    return image
