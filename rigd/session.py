"""The session directory: every photograph of a capture, and the manifest that says what each is.

Layout (documented for technicians in ``docs/session-format.md``)::

    SESSION/
      manifest.json                      what was captured, how, and checksums
      back/reference/solid-0.png         backdrop alone, pattern solid-0
      back/object/stripe-x-8.png         object in front of the backdrop
      left/object/solid-0.png            object, the left sidedrop lit
      depth-120mm/                       the backdrop at a further stage depth (format 3):
        manifest.json, back/...            a session of its own, the backdrop alone

A frame is written (atomically) before the manifest that lists it, and the
manifest is rewritten atomically after each frame, so after a crash the
manifest lists only complete frames and nothing captured is lost.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import stat
import threading
from datetime import datetime, timezone
from pathlib import Path, PurePosixPath
from typing import Annotated, Any, Iterator, Literal, Optional

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

from calibration.photometry import Response
from envmatte.atomic import atomic_write_bytes, atomic_write_text
from envmatte.errors import (
    EnvMatteError,
    MissingFrameError,
    SessionFormatError,
)
from envmatte.images import decode_image, write_png
from extraction.patterns import PatternSequence
from rigd.frames import SUFFIX, decode_npy, write_npy

FORMAT = "envmatte-session"
VERSION = 2
MANIFEST = "manifest.json"
#: Where a camera-frame session keeps its registration (calibration.registration).
REGISTRATION = "registration.npz"
#: The registration drawn for a technician (calibration.registration_report).
REGISTRATION_REPORT = "registration.png"
Pass = Literal["reference", "object"]
Frame = Literal["texture", "camera"]
#: A manifest lists a few hundred frames (tens of kB); anything near this is not one.
MAX_MANIFEST_BYTES = 16 << 20


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True)


class FaceEntry(_Strict):
    """A monitor of the rig: the backdrop (seen by the camera) or a sidedrop (not seen)."""

    name: str = Field(pattern=r"^[a-z][a-z0-9-]*$")
    role: Literal["backdrop", "sidedrop"]

    @property
    def has_reference(self) -> bool:
        """Whether the face has a reference pass: the backdrop's only, as the camera cannot see a sidedrop."""
        return self.role == "backdrop"


def rig_faces(names: Sequence[str]) -> list[FaceEntry]:
    """A rig's faces in order: the first is the backdrop, the others sidedrops.

    Examples
    --------
    >>> [f.role for f in rig_faces(["back", "left"])]
    ['backdrop', 'sidedrop']
    """
    return [FaceEntry(name=name, role="backdrop" if i == 0 else "sidedrop") for i, name in enumerate(names)]


def _inside_the_session(path: str) -> str:
    # Refused on its text alone: nothing outside the session is ever looked at.
    parts = path.split("/")
    if path.startswith("/") or "\\" in path or "\0" in path or any(p in ("", ".", "..") for p in parts):
        raise ValueError(
            "paths are relative to the session directory, '/'-separated, "
            "without '.', '..' or empty parts (FACE/PASS/PATTERN.png)"
        )
    return path


#: A path inside the session directory, e.g. ``back/object/solid-0.png``.
SessionPath = Annotated[str, AfterValidator(_inside_the_session)]


class StoredFile(_Strict):
    """A file the session holds besides its frames."""

    path: SessionPath
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")


class FrameEntry(_Strict):
    """One stored photograph."""

    face: str
    pass_: Pass = Field(alias="pass")
    pattern: str
    path: SessionPath
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    #: The stage's position read back when the frame was taken, mm (version 3; None: no stage).
    stage_mm: Optional[float] = None


class DepthsEntry(_Strict):
    """A session captured with the backdrop at several stage depths (version 3).

    The first depth's frames are the session's own; each further depth's
    are a session of their own, the backdrop alone, in :func:`depth_dir`.
    """

    depths_mm: list[float] = Field(min_length=2, max_length=3)
    #: How each pixel's two rectangles are joined (extraction.depth.join_mattes).
    connection: Literal["orientation", "third-depth", "straight", "flipped"] = "orientation"
    #: How texture fractions scale with depth (extraction.depth); None for a monitor that keeps its size.
    perspective_mm: Optional[float] = Field(None, gt=0)


def depth_dir(depth_mm: float) -> str:
    """The folder, inside a session, of the backdrop's frames at a further depth: ``depth-120mm``."""
    return f"depth-{depth_mm:g}mm"


class Manifest(_Strict):
    """``manifest.json``: the contract between a rig (or a renderer) and extraction."""

    format: Literal["envmatte-session"] = FORMAT
    version: Literal[1, 2, 3] = VERSION
    created: str
    #: "texture": photographs are already in the backdrop's texture frame
    #: (pixel (i, j) sees backdrop cell (i, j)). "camera" (version 2): raw
    #: camera photographs, registered to the backdrop from its reference
    #: Gray-code photographs.
    frame: Frame = "texture"
    response: Response
    sequence: dict[str, Any]
    faces: list[FaceEntry]
    frames: list[FrameEntry] = []
    #: The stored registration of a camera-frame session, once made: a path
    #: inside the session and the SHA-256 of its bytes.
    registration: Optional[StoredFile] = None
    rig: dict[str, Any] = {}
    #: How new frames are stored: "png" (compressed), or "npy" (the samples
    #: as they are, so extraction reads any pixels of a frame without the
    #: rest: rigd/frames.py). Each frame's own path says what it is.
    frame_files: Literal["png", "npy"] = "png"
    #: The stage depths of a session captured at several (version 3).
    depths: Optional[DepthsEntry] = None

    @model_validator(mode="after")
    def _frame_needs_version_2(self) -> "Manifest":
        if self.version == 1 and self.frame != "texture":
            raise ValueError("camera-frame photographs need version 2 of the session format")
        if self.version < 3 and (self.depths is not None or any(f.stage_mm is not None for f in self.frames)):
            raise ValueError("stage depths and positions need version 3 of the session format")
        if self.registration is not None and self.frame != "camera":
            raise ValueError("only a camera-frame session has a registration")
        return self


def frame_path(face: str, pass_: Pass, pattern: str, suffix: str = ".png") -> str:
    """Relative path of a frame inside the session directory."""
    return f"{face}/{pass_}/{pattern}{suffix}"


def _validation_message(path: Path, exc: ValidationError) -> str:
    problems = []
    for err in exc.errors(include_url=False, include_input=False):
        where = ".".join(str(p) for p in err["loc"]) or "(top level)"
        problems.append(f"{where}: {err['msg']}")
    shown = "; ".join(problems[:5]) + (f"; and {len(problems) - 5} more" if len(problems) > 5 else "")
    return f"{path} is not a valid session manifest: {shown}"


# -- files inside a session: never through a link -----------------------------


def _refused_link(root: Path, rel: str) -> SessionFormatError:
    """The error for ``rel`` (or a folder on its way) being a link or not what it should be."""
    path = root
    for part in PurePosixPath(rel).parts:
        path = path / part
        try:
            info = os.lstat(path)
        except OSError:
            break
        if stat.S_ISLNK(info.st_mode):
            return SessionFormatError(
                f"{path} is a symbolic link; nothing in a session is followed through a link "
                "(replace it with the real file or folder)"
            )
        if path != root / rel and not stat.S_ISDIR(info.st_mode):
            return SessionFormatError(f"{path} is not a folder; the session's layout is damaged")
    return SessionFormatError(f"{root / rel} cannot be opened inside the session safely")


def open_inside(root: Path, rel: str, flags: int = os.O_RDONLY, mode: int = 0o666) -> int:
    """A file descriptor of ``root/rel``, opened without following any link below ``root``.

    Every folder on the way is opened with ``O_NOFOLLOW`` relative to the
    one before, and the file itself too; a new file gets ``mode`` less the
    umask.

    Raises
    ------
    SessionFormatError
        If ``rel`` or a folder on its way is a symbolic link or not a folder.
    OSError
        Anything else (a missing file: ``FileNotFoundError``).
    """
    *folders, name = PurePosixPath(rel).parts
    dirfd = os.open(root, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        for part in folders:
            nxt = os.open(part, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=dirfd)
            os.close(dirfd)
            dirfd = nxt
        return os.open(name, flags | os.O_NOFOLLOW | os.O_CLOEXEC, mode, dir_fd=dirfd)
    except OSError as exc:
        if exc.errno in (errno.ELOOP, errno.ENOTDIR):
            raise _refused_link(root, rel) from None
        raise
    finally:
        os.close(dirfd)


def read_inside(root: Path, rel: str, *, limit: int | None = None) -> bytes:
    """The bytes of the regular file ``root/rel`` (see :func:`open_inside`), at most ``limit``.

    Raises
    ------
    SessionFormatError
        If it is a link, a folder or another non-regular file, or larger than ``limit``.
    """
    path = root / rel
    fd = open_inside(root, rel, os.O_RDONLY | os.O_NONBLOCK)
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = "a folder" if stat.S_ISDIR(info.st_mode) else "not a regular file"
            raise SessionFormatError(f"{path} is {kind}; a session holds regular files only")
        if limit is not None and info.st_size > limit:
            raise SessionFormatError(f"{path} is {info.st_size} bytes, more than the {limit} such a file can be")
    except BaseException:
        os.close(fd)
        raise
    with open(fd, "rb") as f:
        return f.read()


def make_folders(root: Path, rel: str) -> Path:
    """Create (as needed) the folder ``root/rel``, refusing links and files on its way."""
    path = root
    for part in PurePosixPath(rel).parts:
        path = path / part
        try:
            os.mkdir(path)
        except FileExistsError:
            pass
        info = os.lstat(path)
        if stat.S_ISLNK(info.st_mode) or not stat.S_ISDIR(info.st_mode):
            raise _refused_link(root, rel)
    return path


def _check_frame_list(path: Path, frames: list[FrameEntry]) -> None:
    """Each (face, pass, pattern) and each path listed once."""
    keys: dict[tuple[str, str, str], int] = {}
    paths: dict[str, int] = {}
    for i, frame in enumerate(frames):
        key = (frame.face, frame.pass_, frame.pattern)
        if key in keys:
            raise SessionFormatError(
                f"{path}: frames[{i}] lists {frame.pass_} frame {frame.pattern!r} of face {frame.face!r} again "
                f"(first in frames[{keys[key]}]); remove one entry"
            )
        if frame.path in paths:
            raise SessionFormatError(
                f"{path}: frames[{i}] uses path {frame.path} of frames[{paths[frame.path]}] again; "
                "each frame needs its own file"
            )
        keys[key], paths[frame.path] = i, i


class Session:
    """A session directory opened for reading or for adding frames."""

    def __init__(self, root: Path, manifest: Manifest, sequence: PatternSequence) -> None:
        self.root = root
        self.manifest = manifest
        self.sequence = sequence
        self._frames = {(f.face, f.pass_, f.pattern): f for f in manifest.frames}
        # The storage worker lists frames while an extraction thread may list the registration: each write
        # dumps the manifest as it stands, so two writes interleaved could leave the older one on disk last.
        self._manifest_lock = threading.RLock()
        #: (shape, dtype) of the manifest's first frame, which every frame must match.
        self._format: tuple[tuple[int, ...], np.dtype] | None = None

    # -- creating and opening --------------------------------------------------

    @classmethod
    def create(
        cls,
        root: str | os.PathLike,
        *,
        sequence: PatternSequence,
        faces: list[FaceEntry],
        response: Response,
        frame: Frame = "texture",
        rig: dict[str, Any] | None = None,
        frame_files: Literal["png", "npy"] = "png",
    ) -> "Session":
        """Start a new session in ``root`` (created; must not hold a session already).

        ``frame`` says whether the photographs will be in the backdrop's
        texture frame or the camera's own (to be registered); ``frame_files``
        how frames are stored (:class:`Manifest`).
        """
        root = Path(root)
        if (root / MANIFEST).exists():
            raise SessionFormatError(
                f"{root} already holds a session; choose a new directory (nothing was overwritten)"
            )
        if not faces or faces[0].role != "backdrop" or any(f.role != "sidedrop" for f in faces[1:]):
            raise SessionFormatError("a session needs the backdrop face first, then sidedrops only")
        root.mkdir(parents=True, exist_ok=True)
        manifest = Manifest(
            created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
            response=response,
            frame=frame,
            sequence=sequence.to_dict(),
            faces=faces,
            rig=rig or {},
            frame_files=frame_files,
        )
        session = cls(root, manifest, sequence)
        session._write_manifest()
        return session

    @classmethod
    def open(cls, root: str | os.PathLike) -> "Session":
        """Open an existing session, validating its manifest."""
        root = Path(root)
        path = root / MANIFEST
        try:
            data = read_inside(root, MANIFEST, limit=MAX_MANIFEST_BYTES)
        except FileNotFoundError:
            raise SessionFormatError(
                f"{root} is not a session directory: {MANIFEST} is missing"
            ) from None
        except OSError as exc:
            raise SessionFormatError(f"{path} cannot be read: {exc.strerror}") from exc
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            line = data.count(b"\n", 0, exc.start) + 1
            raise SessionFormatError(f"{path}:{line}: not UTF-8 text (byte {exc.start}); a manifest is UTF-8 JSON") from None
        try:
            manifest = Manifest.model_validate_json(text)
        except ValidationError as exc:
            raise SessionFormatError(_validation_message(path, exc)) from None
        _check_frame_list(path, manifest.frames)
        try:
            sequence = PatternSequence.from_dict(manifest.sequence)
        except EnvMatteError as exc:
            raise SessionFormatError(f"{path}: field 'sequence': {exc}") from exc
        names = [f.name for f in manifest.faces]
        if not names or manifest.faces[0].role != "backdrop":
            raise SessionFormatError(f"{path}: field 'faces' must start with the backdrop face")
        known = {p.name for p in sequence}
        for i, frame in enumerate(manifest.frames):
            if frame.face not in names or frame.pattern not in known:
                raise SessionFormatError(
                    f"{path}: frames[{i}] names face {frame.face!r} / pattern {frame.pattern!r}, "
                    "which the manifest's faces and sequence do not have"
                )
        return cls(root, manifest, sequence)

    # -- what a complete session holds ----------------------------------------

    @property
    def faces(self) -> list[FaceEntry]:
        return self.manifest.faces

    @property
    def backdrop(self) -> str:
        return self.manifest.faces[0].name

    def expected_frames(self) -> Iterator[tuple[str, Pass, str]]:
        """Every (face, pass, pattern) of a complete session, in capture order."""
        for pass_ in ("reference", "object"):
            for face in self.faces:
                if pass_ == "reference" and not face.has_reference:
                    continue
                for pattern in self.sequence:
                    yield face.name, pass_, pattern.name

    def has_frame(self, face: str, pass_: Pass, pattern: str) -> bool:
        return (face, pass_, pattern) in self._frames

    def missing_frames(self) -> list[tuple[str, Pass, str]]:
        return [key for key in self.expected_frames() if key not in self._frames]

    # -- frames ----------------------------------------------------------------

    def add_frame(
        self, face: str, pass_: Pass, pattern: str, image: np.ndarray, *, stage_mm: float | None = None
    ) -> FrameEntry:
        """Store a photograph, then list it in the manifest (both atomically), with the stage's position."""
        rel = frame_path(face, pass_, pattern, SUFFIX[self.manifest.frame_files])
        dest = make_folders(self.root, f"{face}/{pass_}") / PurePosixPath(rel).name
        digest = (write_npy if self.manifest.frame_files == "npy" else write_png)(dest, image)
        entry = FrameEntry(face=face, pass_=pass_, pattern=pattern, path=rel, sha256=digest, stage_mm=stage_mm)
        with self._manifest_lock:
            if stage_mm is not None:
                self.manifest.version = 3
            self._frames[(face, pass_, pattern)] = entry
            self._write_manifest()
        return entry

    def link_frame(self, face: str, pass_: Pass, pattern: str, source: "Session", sha256: str) -> str:
        """List the same frame of session ``source`` as this frame: hard link, else copy.

        The source's bytes are checked against ``sha256`` first; the link
        or copy lands under a temporary name and is renamed, as
        :meth:`add_frame` does.

        Returns
        -------
        str
            ``"link"`` or ``"copy"``.

        Raises
        ------
        SessionFormatError
            If the source is missing or does not match its checksum.
        """
        entry = source._frames[(face, pass_, pattern)]
        source_path = source.root / entry.path
        try:
            data = read_inside(source.root, entry.path)
        except OSError as exc:
            raise MissingFrameError(f"frame {source_path} to reuse cannot be read: {exc.strerror}") from exc
        if hashlib.sha256(data).hexdigest() != sha256:
            raise SessionFormatError(f"frame {source_path} to reuse does not match its checksum; it was damaged")
        rel = frame_path(face, pass_, pattern, PurePosixPath(entry.path).suffix)  # the source's kind of file
        dest = make_folders(self.root, f"{face}/{pass_}") / PurePosixPath(rel).name
        tmp = dest.parent / f".{dest.name}.link.tmp"
        tmp.unlink(missing_ok=True)
        try:
            os.link(source_path, tmp, follow_symlinks=False)  # same file system: no second copy of the bytes
            os.replace(tmp, dest)
            method = "link"
        except OSError:
            tmp.unlink(missing_ok=True)
            atomic_write_bytes(dest, data)
            method = "copy"
        _fsync_dir(dest.parent)
        with self._manifest_lock:
            self._frames[(face, pass_, pattern)] = FrameEntry(
                face=face, pass_=pass_, pattern=pattern, path=rel, sha256=sha256
            )
            self._write_manifest()
        return method

    def damaged_frames(self) -> list[tuple[tuple[str, str, str], str]]:
        """Listed frames that are missing on disk or fail their checksum, with why."""
        bad = []
        for key, entry in self._frames.items():
            try:
                data = read_inside(self.root, entry.path)
            except SessionFormatError as exc:
                bad.append((key, str(exc)))
                continue
            except OSError as exc:
                bad.append((key, f"cannot be read: {exc.strerror}"))
                continue
            if hashlib.sha256(data).hexdigest() != entry.sha256:
                bad.append((key, "does not match its checksum"))
        return bad

    def forget_frame(self, face: str, pass_: Pass, pattern: str) -> None:
        """Unlist a frame (so a resumed capture takes it again); its file is left to be replaced."""
        with self._manifest_lock:
            if self._frames.pop((face, pass_, pattern), None) is not None:
                self._write_manifest()

    # -- several stage depths (version 3) ----------------------------------------

    def set_depths(self, depths: DepthsEntry) -> None:
        """Record that the backdrop is captured at ``depths`` (the first this directory's own)."""
        self.manifest.version = 3
        self.manifest.depths = depths
        self._write_manifest()

    def further_depths(self) -> list[float]:
        """The depths after the first, mm (none for a session of one depth)."""
        return [] if self.manifest.depths is None else list(self.manifest.depths.depths_mm[1:])

    def at_depth(self, depth_mm: float, *, create: bool = False) -> "Session | None":
        """The session of the backdrop's frames at a further depth; None if it has none yet (unless ``create``)."""
        if depth_mm not in self.further_depths():
            raise SessionFormatError(
                f"{self.root / MANIFEST}: the session has no further depth {depth_mm:g} mm; it has "
                + (", ".join(f"{d:g}" for d in self.further_depths()) or "none")
            )
        root = self.root / depth_dir(depth_mm)
        if (root / MANIFEST).exists():
            return Session.open(root)
        if not create:
            return None
        m = self.manifest
        return Session.create(
            root, sequence=self.sequence, faces=[m.faces[0]], response=m.response, frame=m.frame, rig={"depth_mm": depth_mm}
        )

    def stage_position(self, default: float) -> float:
        """The median stage position its frames were taken at, mm; ``default`` when none was read back."""
        positions = [f.stage_mm for f in self.manifest.frames if f.stage_mm is not None]
        return float(np.median(positions)) if positions else float(default)

    def update_rig(self, **fields: Any) -> None:
        """Add provenance to the manifest's ``rig`` (rewritten atomically)."""
        self.manifest.rig = {**self.manifest.rig, **fields}
        self._write_manifest()

    def read_frame(self, face: str, pass_: Pass, pattern: str) -> np.ndarray:
        """A stored photograph, checked against its checksum.

        Returns
        -------
        ndarray of shape (H, W, 3), uint8 or uint16
        """
        entry = self.frame_entry(face, pass_, pattern)
        path = self.root / entry.path
        decode = decode_npy if entry.path.endswith(SUFFIX["npy"]) else decode_image
        image = decode(self._verified(entry, "frame"), name=f"frame {path}")
        self._check_format(entry, image)
        return image

    def frame_entry(self, face: str, pass_: Pass, pattern: str) -> FrameEntry:
        """The manifest's entry of a frame, or a MissingFrameError saying what to do."""
        entry = self._frames.get((face, pass_, pattern))
        if entry is None:
            raise MissingFrameError(
                f"session {self.root} has no {pass_} frame of pattern {pattern!r} on face {face!r} "
                f"(expected {frame_path(face, pass_, pattern, SUFFIX[self.manifest.frame_files])}); "
                "resume the capture to take it"
            )
        return entry

    # -- registration (camera-frame sessions) ----------------------------------

    @property
    def registration_path(self) -> Path:
        """Where this session's registration is (or will be) stored."""
        return self.root / REGISTRATION

    def list_registration(self) -> None:
        """List the registration written at :attr:`registration_path` in the manifest, with its checksum."""
        if self.manifest.frame != "camera":
            raise SessionFormatError(f"session {self.root} is in the texture frame; it needs no registration")
        digest = hashlib.sha256(read_inside(self.root, REGISTRATION)).hexdigest()
        self.manifest.registration = StoredFile(path=REGISTRATION, sha256=digest)
        self._write_manifest()

    def stored_registration(self) -> Path | None:
        """The listed registration file, checked against its checksum; None if there is none yet."""
        entry = self.manifest.registration
        if entry is None:
            return None
        self._verified(entry, "registration")
        return self.root / entry.path

    def _verified(self, entry: FrameEntry | StoredFile, what: str) -> bytes:
        """The bytes of a listed file, or an error saying what to do if it is missing or damaged."""
        path = self.root / entry.path
        try:
            data = read_inside(self.root, entry.path)
        except FileNotFoundError:
            raise MissingFrameError(
                f"{what} {path} is listed in the manifest but missing on disk; "
                "restore it from a backup or capture it again"
            ) from None
        except OSError as exc:
            raise SessionFormatError(f"{what} {path} cannot be read: {exc.strerror}") from exc
        if hashlib.sha256(data).hexdigest() != entry.sha256:
            raise SessionFormatError(
                f"{what} {path} does not match its checksum in {MANIFEST} (damaged after capture); "
                "restore it from a backup or capture it again"
            )
        return data

    def _check_format(self, entry: FrameEntry, image: np.ndarray) -> None:
        """Refuse a frame whose size or bit depth differs from the manifest's first frame."""
        first = self.manifest.frames[0]
        if self._format is None:
            if entry is not first:
                first_key = (first.face, first.pass_, first.pattern)
                self.read_frame(*first_key)  # sets the reference format
            else:
                self._format = (image.shape, image.dtype)
                return
        shape, dtype = self._format
        if (image.shape, image.dtype) != (shape, dtype):
            raise SessionFormatError(
                f"frame {self.root / entry.path} is {_format_words(image.shape, image.dtype)}, but the session's "
                f"first frame {first.path} is {_format_words(shape, dtype)}; all frames of a session must agree "
                "(capture or convert it again)"
            )

    def _write_manifest(self) -> None:
        with self._manifest_lock:
            self.manifest.frames = list(self._frames.values())
            text = json.dumps(self.manifest.model_dump(mode="json", by_alias=True), indent=2)
            atomic_write_text(self.root / MANIFEST, text + "\n")


def _format_words(shape: tuple[int, ...], dtype: np.dtype) -> str:
    return f"{shape[1]}x{shape[0]} at {8 * np.dtype(dtype).itemsize} bits"


def _fsync_dir(path: Path) -> None:
    """Make a rename in ``path`` durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
