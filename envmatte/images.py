"""Image files in and out: PNG (8 or 16 bit), TIFF and JPEG, as RGB arrays.

OpenCV stores channels as BGR; everything here speaks RGB, row 0 at the top.
Writes are atomic, so a crash never leaves half a frame under a real name.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import cv2
import numpy as np

from envmatte.atomic import atomic_write_bytes
from envmatte.errors import ImageReadError, UsageError


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an RGB image.

    Parameters
    ----------
    image : ndarray of shape (H, W, 3), uint8 or uint16
    """
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype not in (np.uint8, np.uint16):
        raise UsageError(f"expected an (H, W, 3) uint8 or uint16 image, got {image.shape} {image.dtype}")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image[..., ::-1]))
    if not ok:
        raise UsageError("OpenCV could not encode the image as PNG")
    return buf.tobytes()


def write_png(path: str | os.PathLike, image: np.ndarray) -> str:
    """Write an RGB uint8/uint16 image atomically; return the file's SHA-256."""
    data = encode_png(image)
    atomic_write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Float image in [0, 1] -> uint8, rounding and clipping."""
    return np.clip(np.rint(np.asarray(image, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)


def decode_image(data: bytes, *, name: str) -> np.ndarray:
    """Decode image bytes to an RGB array of the stored dtype.

    Returns
    -------
    ndarray of shape (H, W, 3), uint8 or uint16
        Grey images are repeated over three channels; alpha is dropped.
    """
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageReadError(f"{name} is not a readable image (corrupt or truncated); take or copy it again")
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    elif image.shape[2] == 4:
        image = image[..., :3]
    if image.dtype not in (np.uint8, np.uint16):
        raise ImageReadError(f"{name} has {image.dtype} samples; use 8- or 16-bit images")
    return np.ascontiguousarray(image[..., ::-1])


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as RGB uint8/uint16, with errors that name the file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ImageReadError(f"image {path} does not exist") from None
    except OSError as exc:
        raise ImageReadError(f"image {path} cannot be read: {exc.strerror}") from exc
    return decode_image(data, name=f"image {path}")


def read_float_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image as float32 RGB in [0, 1] (8- or 16-bit full scale).

    Returns
    -------
    ndarray of shape (H, W, 3), float32
    """
    image = read_image(path)
    return image.astype(np.float32) / np.float32(np.iinfo(image.dtype).max)
