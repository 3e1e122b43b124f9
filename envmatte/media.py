"""Backgrounds that move: image files, folders, globs and videos, as linear light, frame by frame.

Shared by ``rigctl composite`` (a video or an image sequence composited
frame by frame) and the viewer (:mod:`rigd.viewer`). Frames of 8- and
16-bit images and of videos are decoded from sRGB, float images read as
linear (:func:`envmatte.images.read_linear_image`), unless told otherwise.
"""

from __future__ import annotations

import glob
import math
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from envmatte.errors import UsageError
from envmatte.images import COLORSPACES, read_linear_image, srgb_to_linear

VIDEO_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr")


class StillBackground:
    """A background image file, read once as linear light (``envmatte.images.read_linear_image``)."""

    def __init__(self, path: str | Path, *, colorspace: str | None = None):
        self.path = Path(path)
        self.image = read_linear_image(path, colorspace=colorspace)

    def index(self, seconds: float) -> int:
        """The frame shown at that time: always the one."""
        return 0

    def frame(self, seconds: float) -> np.ndarray:
        """The image, ``(Hi, Wi, 3) float32`` linear, at any time."""
        return self.image


class VideoBackground:
    """A video file, played in time and looped; frames are read in order, seeking only on a jump.

    Frames are 8-bit and sRGB-encoded, as videos are, unless ``colorspace`` is ``"linear"``.
    """

    def __init__(self, path: str | Path, *, colorspace: str | None = None):
        import cv2

        if colorspace is not None and colorspace not in COLORSPACES:
            raise UsageError(f"colour space {colorspace!r}: use one of {', '.join(COLORSPACES)}")
        self.path = Path(path)
        self.linear = colorspace == "linear"
        self._capture = cv2.VideoCapture(str(path))
        self.frames = int(self._capture.get(cv2.CAP_PROP_FRAME_COUNT))
        if not self._capture.isOpened() or self.frames <= 0:
            raise UsageError(f"video {self.path} cannot be opened or has no frames; check the file and its codec")
        self.fps = self._capture.get(cv2.CAP_PROP_FPS) or 25.0
        self._index = -1  # of the frame last read
        self._image: np.ndarray | None = None

    def index(self, seconds: float) -> int:
        """The frame shown ``seconds`` after the start."""
        return int(math.floor(seconds * self.fps)) % self.frames

    def frame(self, seconds: float) -> np.ndarray:
        """The frame at that time, ``(Hi, Wi, 3) float32`` RGB, linear light."""
        import cv2

        want = self.index(seconds)
        if want != self._index:
            if want != self._index + 1:
                self._capture.set(cv2.CAP_PROP_POS_FRAMES, want)
            ok, bgr = self._capture.read()
            if not ok:
                raise UsageError(f"video {self.path}: frame {want} cannot be read; the file may be truncated")
            values = np.ascontiguousarray(bgr[..., ::-1], dtype=np.float32) / np.float32(255)
            self._image = values if self.linear else srgb_to_linear(values)
            self._index = want
        return self._image

    def close(self) -> None:
        self._capture.release()


def open_backgrounds(
    specs: Sequence[str | Path], *, colorspace: str | None = None
) -> list[StillBackground | VideoBackground]:
    """Backgrounds from image or video files, folders of them and globs, in the order given (each folder sorted).

    ``colorspace`` is the files' transfer curve, as for ``read_linear_image``
    (default: sRGB for 8- and 16-bit files and videos, linear for float files).

    Raises
    ------
    UsageError
        Naming the path, if one matches nothing or none is given.
    """
    paths: list[Path] = []
    for spec in specs:
        spec = str(spec)
        if any(ch in spec for ch in "*?["):
            found = [Path(p) for p in sorted(glob.glob(spec))]
        elif Path(spec).is_dir():
            found = sorted(p for p in Path(spec).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES + VIDEO_SUFFIXES)
        elif Path(spec).is_file():
            found = [Path(spec)]
        else:
            raise UsageError(f"background {spec} does not exist; give image or video files, folders or globs")
        if not found:
            raise UsageError(f"background {spec} holds no images or videos ({', '.join(IMAGE_SUFFIXES)}, ...)")
        paths.extend(found)
    if not paths:
        raise UsageError("give at least one background image, folder, glob or video")
    return [
        (VideoBackground if p.suffix.lower() in VIDEO_SUFFIXES else StillBackground)(p, colorspace=colorspace)
        for p in paths
    ]


def frames(sources: Sequence[StillBackground | VideoBackground]) -> Iterator[np.ndarray]:
    """Every frame of the sources in turn: an image once, a video frame by frame.

    Yields
    ------
    (Hi, Wi, 3) float32
        Linear light.
    """
    for source in sources:
        count = source.frames if isinstance(source, VideoBackground) else 1
        for k in range(count):
            yield source.frame(k / source.fps if isinstance(source, VideoBackground) else 0.0)


def frame_count(sources: Sequence[StillBackground | VideoBackground]) -> int:
    """How many frames :func:`frames` yields."""
    return sum(s.frames if isinstance(s, VideoBackground) else 1 for s in sources)


#: Video containers ``rigctl composite`` writes, and the codec of each (as OpenCV's FourCC).
VIDEO_CODECS = {".avi": "MJPG", ".mp4": "mp4v", ".m4v": "mp4v", ".mov": "mp4v"}


def write_video(path: str | Path, images: Iterator[np.ndarray], *, fps: float) -> int:
    """Write linear frames as an 8-bit sRGB video, atomically (a temporary file renamed at the end).

    Parameters
    ----------
    path : path
        ``.avi`` (Motion JPEG) or ``.mp4``/``.m4v``/``.mov`` (MPEG-4 part 2).
    images : iterator of (H, W, 3) float
        Linear light, all of one size.
    fps : float

    Returns
    -------
    int
        Frames written.

    Raises
    ------
    UsageError
        For another container, a codec this OpenCV cannot write, or frames of different sizes.
    """
    import os

    import cv2

    from envmatte.images import linear_to_srgb, to_uint8

    path = Path(path)
    codec = VIDEO_CODECS.get(path.suffix.lower())
    if codec is None:
        raise UsageError(f"{path}: videos are written as {', '.join(VIDEO_CODECS)}")
    partial = path.with_name(f".{path.stem}.partial{path.suffix}")
    writer = None
    count = 0
    try:
        for image in images:
            frame = np.ascontiguousarray(to_uint8(linear_to_srgb(image))[..., ::-1])
            h, w = frame.shape[:2]
            if writer is None:
                writer = cv2.VideoWriter(str(partial), cv2.VideoWriter_fourcc(*codec), float(fps), (w, h))
                if not writer.isOpened():
                    raise UsageError(f"{path}: this OpenCV cannot write {codec} video; try .avi")
                size = (h, w)
            elif (h, w) != size:
                raise UsageError(f"{path}: frame {count} is {w} x {h}, the first was {size[1]} x {size[0]}")
            writer.write(frame)
            count += 1
        if writer is None:
            raise UsageError(f"{path}: no frames to write")
        writer.release()
        writer = None
        os.replace(partial, path)
    finally:
        if writer is not None:
            writer.release()
        partial.unlink(missing_ok=True)
    return count
