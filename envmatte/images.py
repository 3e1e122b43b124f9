"""Image files in and out: PNG (8 or 16 bit), TIFF (8, 16 or float32), JPEG and OpenEXR (half or float), as RGB arrays.

OpenCV stores channels as BGR; everything here speaks RGB, row 0 at the top.
OpenEXR goes through the ``OpenEXR`` package (:mod:`envmatte.exr`), as
OpenCV's wheels are built without it.
Writes are atomic, so a crash never leaves half a frame under a real name.

Colour convention
-----------------
Mattes, textures and composites are *linear light* (values proportional to
radiance, 1 = the monitor's white). Files are sRGB-encoded unless they hold
floats: :func:`write_image` encodes 8- and 16-bit files with the sRGB transfer
curve (IEC 61966-2-1) and writes OpenEXR (half or float32) and 32-bit TIFF
(float32) linear;
:func:`read_linear_image` decodes 8- and 16-bit files from sRGB and reads float
files as linear. ``colorspace="linear"`` overrides both, for files that
already hold linear values. Camera frames are not images in this sense: they
are stored and read as the camera's raw codes (:func:`write_png`,
:func:`read_image`) and linearised by calibration.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import cv2
import numpy as np

from envmatte.atomic import atomic_write_bytes
from envmatte.errors import ImageReadError, UsageError
from envmatte.exr import EXR_MAGIC, encode_exr, read_exr_rgb

#: The transfer curves a file's values may be in.
COLORSPACES = ("srgb", "linear")
#: File extension -> (bit depths it can hold, the default). 32 means float32; for
#: OpenEXR 16 means half (float16: 11 significant bits, up to 65504).
FORMATS: dict[str, tuple[tuple[int, ...], int]] = {
    ".png": ((8, 16), 8),
    ".tif": ((8, 16, 32), 16),
    ".tiff": ((8, 16, 32), 16),
    ".jpg": ((8,), 8),
    ".jpeg": ((8,), 8),
    ".exr": ((16, 32), 32),
}


def srgb_to_linear(values: np.ndarray) -> np.ndarray:
    """Decode sRGB values in [0, 1] to linear light (IEC 61966-2-1).

    >>> round(float(srgb_to_linear(np.array(188 / 255))), 3)
    0.503
    """
    v = np.asarray(values, dtype=np.float32)
    return np.where(v <= 0.04045, v / np.float32(12.92), ((v + np.float32(0.055)) / np.float32(1.055)) ** np.float32(2.4))


def linear_to_srgb(values: np.ndarray) -> np.ndarray:
    """Encode linear light to sRGB values, clipped to [0, 1] (the inverse of :func:`srgb_to_linear`).

    >>> round(float(linear_to_srgb(np.array(0.5))) * 255)
    188
    """
    v = np.clip(np.asarray(values, dtype=np.float32), 0.0, 1.0)
    return np.where(v <= 0.0031308, v * np.float32(12.92), np.float32(1.055) * v ** np.float32(1 / 2.4) - np.float32(0.055))


def _check_colorspace(colorspace: str | None) -> None:
    if colorspace is not None and colorspace not in COLORSPACES:
        raise UsageError(f"colour space {colorspace!r}: use one of {', '.join(COLORSPACES)}")


def image_format(path: str | os.PathLike, bit_depth: int | None = None) -> tuple[str, int]:
    """The format (extension) and bit depth an image written to ``path`` gets.

    Raises :class:`UsageError` for an extension or bit depth it cannot hold,
    naming the accepted ones.

    >>> image_format("out.tif")
    ('.tif', 16)
    """
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise UsageError(f"{path}: cannot write {suffix or 'a file without an extension'}; use one of {', '.join(FORMATS)}")
    depths, default = FORMATS[suffix]
    depth = default if bit_depth is None else bit_depth
    if depth not in depths:
        held = " or ".join(_depth_name(suffix, d) for d in depths)
        raise UsageError(f"{path}: {suffix} files hold {held} samples, not bit depth {bit_depth}")
    return suffix, depth


def _depth_name(suffix: str, depth: int) -> str:
    if depth == 32:
        return "float32"
    return "half (16-bit float)" if suffix == ".exr" else f"{depth}-bit"


def _bgr(image: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(image[..., ::-1])


def _encode(suffix: str, samples: np.ndarray) -> bytes:
    try:
        ok, buf = cv2.imencode(suffix, _bgr(samples))
    except cv2.error:
        ok = False
    if not ok:
        raise UsageError(f"OpenCV could not encode the image as {suffix}")
    return buf.tobytes()


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an RGB image, its samples as they are.

    Parameters
    ----------
    image : ndarray of shape (H, W, 3), uint8 or uint16
    """
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype not in (np.uint8, np.uint16):
        raise UsageError(f"expected an (H, W, 3) uint8 or uint16 image, got {image.shape} {image.dtype}")
    return _encode(".png", image)


def write_png(path: str | os.PathLike, image: np.ndarray) -> str:
    """Write an RGB uint8/uint16 image atomically, samples as they are; return the file's SHA-256."""
    data = encode_png(image)
    atomic_write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


def enlarge(image: np.ndarray, long_side: int) -> np.ndarray:
    """Repeat each pixel by the smallest whole factor that makes the long side at least ``long_side``.

    For pictures a person looks at: pixels stay square and keep their values
    (nearest neighbour), so the enlargement shows the image's own resolution.

    >>> enlarge(np.zeros((3, 2, 3)), 8).shape
    (9, 6, 3)
    """
    factor = max(1, -(-long_side // max(image.shape[:2])))
    return np.repeat(np.repeat(image, factor, axis=0), factor, axis=1)


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Float image in [0, 1] -> uint8, rounding and clipping."""
    return np.clip(np.rint(np.asarray(image, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)


def encode_image(image: np.ndarray, suffix: str, *, bit_depth: int | None = None, colorspace: str = "srgb") -> bytes:
    """File bytes of a linear-light float image in the format of ``suffix``.

    Parameters
    ----------
    image : ndarray of shape (H, W, 3), float
        Linear light; integer formats clip it to [0, 1], float ones keep any value.
    suffix : str
        ``.png``, ``.tif``, ``.tiff``, ``.jpg``, ``.jpeg`` or ``.exr``.
    bit_depth : int, optional
        8 or 16 for PNG (default 8); 8, 16 or 32 (float32) for TIFF (default
        16); JPEG is 8; OpenEXR 16 (half) or 32 (float32, the default).
    colorspace : {"srgb", "linear"}
        The transfer curve of 8- and 16-bit files; float files are always linear.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise UsageError(f"expected an (H, W, 3) image, got shape {image.shape}")
    _check_colorspace(colorspace)
    suffix, depth = image_format(f"image{suffix}", bit_depth)
    if suffix == ".exr":
        # Light beyond half's range saturates there rather than becoming infinite.
        samples = np.clip(image, -65504, 65504).astype(np.float16) if depth == 16 else image.astype(np.float32)
        return encode_exr({c: samples[..., k] for k, c in enumerate("RGB")})
    if depth == 32:
        return _encode(suffix, image.astype(np.float32))
    values = linear_to_srgb(image) if colorspace == "srgb" else np.clip(image, 0.0, 1.0)
    dtype = np.uint8 if depth == 8 else np.uint16
    peak = np.iinfo(dtype).max
    return _encode(suffix, np.rint(np.asarray(values, np.float64) * peak).astype(dtype))


def write_image(
    path: str | os.PathLike, image: np.ndarray, *, bit_depth: int | None = None, colorspace: str = "srgb"
) -> str:
    """Write a linear-light float image atomically in the format its extension names; return its SHA-256.

    See :func:`encode_image` for the formats and options. An unknown extension
    is refused (:class:`UsageError`) before anything is written.
    """
    suffix, _ = image_format(path, bit_depth)
    data = encode_image(image, suffix, bit_depth=bit_depth, colorspace=colorspace)
    atomic_write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


def _decode(data: bytes, name: str) -> np.ndarray:
    """RGB samples of any dtype OpenCV decodes; grey repeated over three channels, alpha dropped."""
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageReadError(f"{name} is not a readable image (corrupt or truncated); take or copy it again")
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    elif image.shape[2] == 4:
        image = image[..., :3]
    return _bgr(image)


def decode_image(data: bytes, *, name: str) -> np.ndarray:
    """Decode image bytes to an RGB array of the stored dtype.

    Returns
    -------
    ndarray of shape (H, W, 3), uint8 or uint16
        Grey images are repeated over three channels; alpha is dropped.
    """
    image = _decode(data, name)
    if image.dtype not in (np.uint8, np.uint16):
        raise ImageReadError(f"{name} has {image.dtype} samples; use 8- or 16-bit images")
    return image


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise ImageReadError(f"image {path} does not exist") from None
    except OSError as exc:
        raise ImageReadError(f"image {path} cannot be read: {exc.strerror}") from exc


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as RGB uint8/uint16, with errors that name the file."""
    path = Path(path)
    return decode_image(_read_bytes(path), name=f"image {path}")


def read_linear_image(path: str | os.PathLike, *, colorspace: str | None = None) -> np.ndarray:
    """Read an image as linear light: 8/16-bit files decoded from sRGB, float files as they are.

    Parameters
    ----------
    colorspace : {"srgb", "linear"}, optional
        The file's transfer curve, overriding the default (sRGB for 8- and
        16-bit files, linear for float ones).

    Returns
    -------
    ndarray of shape (H, W, 3), float32
        Full scale of an integer file is 1; float files keep any value.
    """
    _check_colorspace(colorspace)
    path = Path(path)
    data = _read_bytes(path)
    image = read_exr_rgb(path) if data[:4] == EXR_MAGIC else _decode(data, f"image {path}")
    if image.dtype in (np.uint8, np.uint16):
        values = image.astype(np.float32) / np.float32(np.iinfo(image.dtype).max)
        return srgb_to_linear(values) if (colorspace or "srgb") == "srgb" else values
    if image.dtype.kind != "f":
        raise ImageReadError(f"image {path} has {image.dtype} samples; use 8- or 16-bit or float images")
    values = image.astype(np.float32)
    if not np.all(np.isfinite(values)):
        raise ImageReadError(f"image {path} holds NaN or infinite values; replace them in the file")
    return srgb_to_linear(values) if colorspace == "srgb" else values


def read_float_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image as float32 RGB, its values as they are (8- or 16-bit full scale is 1).

    Returns
    -------
    ndarray of shape (H, W, 3), float32
    """
    return read_linear_image(path, colorspace="linear")
