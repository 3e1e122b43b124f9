"""Stored frames read by windows: a session's ``.npy`` frame files, memory-mapped.

A session may keep its frames as ``.npy`` files (``storage.frame_files: npy``
in the profile; ``docs/session-format.md``) instead of PNG: the camera's
samples as they are, uncompressed, so any pixels of a frame can be read
without decoding the rest. :func:`face_frames` gives a face's frames as
:class:`SessionFrame` objects, the :class:`extraction.windows.Frame` that
extraction reads tile by tile, linearised (and flat-fielded, in a camera's
frame) exactly as :func:`rigd.extract.load_face` does whole images.

A frame's checksum covers its whole file: :func:`face_frames` checks every
frame of the face once, reading it in pieces, before extraction reads
windows of it; a window read later is not checked again.

A tile's window of a frame is one read of the span of rows its pixels lie
in, its pixels picked and linearised in one compiled pass through a table
of every stored value's linear value (:func:`linear_table`, made by
:func:`calibration.photometry.linearize` itself, so the values are those of
the whole image linearised): a tile of a camera-sized face reads some fifty
windows, and memory-mapping, copying, converting and dividing each one took
as long as a sixth of the tile's solve.
"""

from __future__ import annotations

import concurrent.futures
import functools
import hashlib
import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit
from pydantic import TypeAdapter

from calibration.photometry import Response, TableResponse, flat_field, linearize, smoothed_solids
from envmatte.atomic import atomic_write_bytes
from envmatte.errors import SessionFormatError
from extraction.patterns import FIRST_SOLID, SECOND_SOLID
from extraction.settings import ExtractionSettings
from extraction.windows import FaceFrames

#: The suffix of a frame file by the manifest's ``frame_files``.
SUFFIX = {"png": ".png", "npy": ".npy"}
#: A read of pixels spread over at most this many times their number reads their whole span.
_SPAN = 4
#: Bytes read at a time when checking a frame's checksum.
_PIECE = 8 << 20


def encode_npy(image: np.ndarray) -> bytes:
    """The ``.npy`` file of an ``(H, W, 3)`` uint8 or uint16 frame, C order."""
    image = np.ascontiguousarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype not in (np.uint8, np.uint16):
        raise SessionFormatError(f"a frame is (H, W, 3) uint8 or uint16, got {image.shape} {image.dtype}")
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, image, allow_pickle=False)
    return buffer.getvalue()


def write_npy(path: str | os.PathLike, image: np.ndarray) -> str:
    """Write a frame as ``.npy`` atomically; return the file's SHA-256."""
    data = encode_npy(image)
    atomic_write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


def _header(f, name: str) -> tuple[tuple[int, int], np.dtype, int]:
    """``(H, W)``, dtype and data offset of an open ``.npy`` frame file, or a SessionFormatError."""
    try:
        version = np.lib.format.read_magic(f)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read(f)
    except (ValueError, SyntaxError, EOFError) as exc:
        raise SessionFormatError(f"{name} is not a .npy frame ({exc}); capture it again") from None
    if len(shape) != 3 or shape[2] != 3 or fortran or dtype not in (np.uint8, np.uint16):
        raise SessionFormatError(
            f"{name} holds a {shape} {dtype} array{' in Fortran order' if fortran else ''}; "
            "a frame is (H, W, 3) uint8 or uint16 in C order"
        )
    return shape[:2], dtype, f.tell()


def decode_npy(data: bytes, *, name: str) -> np.ndarray:
    """A ``.npy`` frame's samples, ``(H, W, 3)`` uint8 or uint16.

    Raises
    ------
    SessionFormatError
        If it is not an ``(H, W, 3)`` uint8/uint16 array in C order, or is cut short.
    """
    f = io.BytesIO(data)
    (h, w), dtype, offset = _header(f, name)
    size = h * w * 3 * dtype.itemsize
    if len(data) - offset != size:
        raise SessionFormatError(f"{name} holds {len(data) - offset} bytes of samples, not {size}; capture it again")
    return np.frombuffer(data, dtype, count=h * w * 3, offset=offset).reshape(h, w, 3).copy()


@dataclass(frozen=True)
class RawFrame:
    """One ``.npy`` frame file inside a session: where its samples are."""

    root: Path
    path: str
    shape: tuple[int, int]
    dtype: str
    offset: int

    def values(self, pixels: np.ndarray | slice | None = None) -> np.ndarray:
        """The samples, whole ``(H, W, 3)`` or at flat pixel indices ``(P, 3)`` (an array, or a slice of
        consecutive ones: a band of whole rows); only those are read."""
        from rigd.session import open_inside

        fd = open_inside(self.root, self.path)
        with open(fd, "rb") as f:
            # Unmapped when the last view goes, at return: the pages read leave this process.
            mapped = np.memmap(f, dtype=self.dtype, mode="r", offset=self.offset, shape=(*self.shape, 3))
            if pixels is None:
                return np.array(mapped)
            flat = mapped.reshape(-1, 3)
            if isinstance(pixels, slice):  # read as it lies
                return np.array(flat[pixels])
            if len(pixels) == 0:
                return flat[pixels]
            lo, hi = int(pixels.min()), int(pixels.max()) + 1
            if hi - lo == len(pixels) and np.all(np.diff(pixels) == 1):  # a band of whole rows: read as it lies
                return np.array(flat[lo:hi])
            if hi - lo > _SPAN * len(pixels):  # scattered: read only those pixels' pages
                return flat[pixels]
            # Close together (a tile's rows): one sequential read of the span, picked in memory.
            return np.array(flat[lo:hi])[pixels - lo]

    def linear_at(self, pixels: np.ndarray, table: np.ndarray) -> np.ndarray:
        """The samples at flat pixel indices ``(P,) int``, linearised by ``table`` (:func:`linear_table`),
        ``(P, 3) float32``: the span of rows they lie in read at once, without a memory map."""
        lo, hi = (int(pixels.min()), int(pixels.max()) + 1) if len(pixels) else (0, 0)
        if hi - lo > _SPAN * len(pixels):  # scattered: only those pixels' pages
            return _lookup(self.values(pixels).reshape(-1), np.arange(len(pixels)), table)
        from rigd.session import open_inside

        itemsize = np.dtype(self.dtype).itemsize
        fd = open_inside(self.root, self.path)
        try:
            data = os.pread(fd, (hi - lo) * 3 * itemsize, self.offset + lo * 3 * itemsize)
        finally:
            os.close(fd)
        if len(data) != (hi - lo) * 3 * itemsize:
            raise SessionFormatError(f"frame {self.root / self.path} is cut short; capture it again")
        return _lookup(np.frombuffer(data, self.dtype), pixels - lo, table)


@functools.lru_cache(maxsize=4)
def linear_table(response: str, dtype: str) -> np.ndarray | None:
    """Every stored value of ``dtype`` linearised per channel by ``response`` (its JSON), ``(3, levels)``
    float32, read-only; None where the response mixes the channels (a table's ``unmix``).

    :func:`~calibration.photometry.linearize` is a function of each sample and its channel alone
    otherwise, so looking the samples up in this table gives its values to the bit.

    >>> from calibration.photometry import GammaResponse
    >>> table = linear_table(GammaResponse(gamma=2.2).model_dump_json(), "<u2")
    >>> table.shape, bool(table[1, 65535] == 1.0)
    ((3, 65536), True)
    """
    model = TypeAdapter(Response).validate_json(response)
    if isinstance(model, TableResponse) and model.unmix is not None:
        return None
    levels = np.iinfo(np.dtype(dtype)).max + 1
    samples = np.repeat(np.arange(levels, dtype=np.dtype(dtype))[:, None, None], 3, axis=2)
    table = np.ascontiguousarray(linearize(samples, model)[:, 0].T)
    table.setflags(write=False)
    return table


@njit(cache=True, nogil=True)
def _lookup(samples, at, table):
    """``table[c, samples[3 k + c]]`` for each pixel ``k`` of ``at`` ``(P,)``, ``(P, 3) float32``."""
    out = np.empty((len(at), 3), np.float32)
    for i in range(len(at)):
        k = 3 * at[i]
        for c in range(3):
            out[i, c] = table[c, samples[k + c]]
    return out


@dataclass(frozen=True)
class SessionFrame:
    """A stored frame as extraction reads it: linear, and in a camera's frame flat-fielded.

    The :class:`extraction.windows.Frame` of a session; picklable, so a
    process or cluster worker that sees the session's storage reads its
    tile itself.

    Attributes
    ----------
    raw : RawFrame
    response : Response
        The camera response the session was captured with.
    white, black : RawFrame or None
        The backdrop's reference solids, in a camera-frame session
        (:func:`calibration.photometry.flat_field`).
    guard : float
    """

    raw: RawFrame
    response: Response
    white: RawFrame | None = None
    black: RawFrame | None = None
    guard: float = ExtractionSettings().guard

    @property
    def shape(self) -> tuple[int, int]:
        return self.raw.shape

    def whole(self) -> np.ndarray:
        return self._linear(None)

    def at(self, pixels: np.ndarray | slice) -> np.ndarray:
        return self._linear(pixels if isinstance(pixels, slice) else np.asarray(pixels))

    def _linear(self, pixels: np.ndarray | slice | None) -> np.ndarray:
        if self.white is None:
            return self._raw_linear(pixels)
        # The smoothed solids (rigd.extract.load_face) need whole photographs: made once per process.
        solids = _smoothed(self.white, self.black, self.response.model_dump_json(), self.guard)
        white, black = (s if pixels is None else s.reshape(-1, 3)[pixels] for s in solids)
        stand_in = {self.white: white, self.black: black}.get(self.raw)  # the backdrop's reference solids
        image = self._raw_linear(pixels) if stand_in is None else stand_in
        return flat_field(image, white, black, guard=self.guard)

    def _raw_linear(self, pixels: np.ndarray | slice | None) -> np.ndarray:
        """The frame's own samples linearised, whole or at ``pixels``."""
        table = None if not isinstance(pixels, np.ndarray) else linear_table(self.response.model_dump_json(), self.raw.dtype)
        if table is None:
            return linearize(self.raw.values(pixels), self.response)
        return self.raw.linear_at(pixels, table)


@functools.lru_cache(maxsize=2)
def _smoothed(white: RawFrame, black: RawFrame, response: str, guard: float) -> tuple[np.ndarray, np.ndarray]:
    """The linear solids of ``white`` and ``black`` smoothed (:func:`calibration.photometry.smoothed_solids`), read-only."""
    model = TypeAdapter(Response).validate_json(response)
    solids = smoothed_solids(linearize(white.values(), model), linearize(black.values(), model), guard=guard)
    for s in solids:
        s.setflags(write=False)
    return solids


def face_frames(session, face: str) -> FaceFrames | None:
    """One face's frames, each checked against its checksum, to be read by windows.

    Parameters
    ----------
    session : rigd.session.Session
    face : str

    Returns
    -------
    FaceFrames or None
        None where a frame the face needs is not a ``.npy`` file (a session
        in PNG frames): read it whole with :func:`rigd.extract.load_face`.

    Raises
    ------
    MissingFrameError
        Naming a frame the face lacks.
    SessionFormatError
        If a frame is damaged (checksum, header) or its size or bit depth
        differs from the others'.
    """
    entry = next(f for f in session.faces if f.name == face)
    names = [p.name for p in session.sequence]
    passes = ["object", "reference"] if entry.has_reference else ["object"]
    camera = session.manifest.frame == "camera"
    keys = [(face, pass_, name) for pass_ in passes for name in names]
    if camera and not entry.has_reference:
        keys += [(session.backdrop, "reference", name) for name in (FIRST_SOLID, SECOND_SOLID)]
    entries = {key: session.frame_entry(*key) for key in keys}
    if not all(e.path.endswith(SUFFIX["npy"]) for e in entries.values()):
        return None
    # hashlib lets go of the GIL: the checksums of a camera-sized face (gigabytes) on every core.
    with concurrent.futures.ThreadPoolExecutor(min(8, os.cpu_count() or 1)) as threads:
        raw = dict(zip(entries, threads.map(lambda e: _checked_raw(session, e), entries.values())))
    formats = {(r.shape, r.dtype) for r in raw.values()}
    if len(formats) > 1:
        raise SessionFormatError(
            f"the frames of face {face!r} of session {session.root} differ in size or bit depth ({sorted(formats)}); "
            "all frames of a session must agree (capture or convert them again)"
        )
    response = session.manifest.response
    white = black = None
    if camera:
        white, black = (raw[(session.backdrop, "reference", name)] for name in (FIRST_SOLID, SECOND_SOLID))

    def frames(pass_: str) -> dict[str, SessionFrame]:
        return {name: SessionFrame(raw[(face, pass_, name)], response, white, black) for name in names}

    return FaceFrames(
        name=face, objects=frames("object"), references=frames("reference") if entry.has_reference else None
    )


def _checked_raw(session, entry) -> RawFrame:
    """The :class:`RawFrame` of a listed ``.npy`` frame whose bytes match its checksum, read in pieces."""
    from rigd.session import open_inside

    path = session.root / entry.path
    name = f"frame {path}"
    digest = hashlib.sha256()
    try:
        fd = open_inside(session.root, entry.path)
    except FileNotFoundError:
        session.read_frame(entry.face, entry.pass_, entry.pattern)  # raises, saying what to do
        raise
    with open(fd, "rb") as f:
        shape, dtype, offset = _header(f, name)
        f.seek(0)
        while piece := f.read(_PIECE):
            digest.update(piece)
        size = f.tell()
    if digest.hexdigest() != entry.sha256:
        raise SessionFormatError(
            f"{name} does not match its checksum in manifest.json (damaged after capture); "
            "restore it from a backup or capture it again"
        )
    if size - offset != shape[0] * shape[1] * 3 * dtype.itemsize:
        raise SessionFormatError(f"{name} is cut short; capture it again")
    # Absolute: a cluster's worker reads it from its own working directory.
    return RawFrame(Path(os.path.abspath(session.root)), entry.path, tuple(shape), dtype.str, offset)
