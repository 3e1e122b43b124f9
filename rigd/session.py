"""The session directory: every photograph of a capture, and the manifest that says what each is.

Layout (documented for technicians in ``docs/session-format.md``)::

    SESSION/
      manifest.json                      what was captured, how, and checksums
      back/reference/solid-0.png         backdrop alone, pattern solid-0
      back/object/stripe-x-8.png         object in front of the backdrop
      left/object/solid-0.png            object, the left sidedrop lit

A frame is written (atomically) before the manifest that lists it, and the
manifest is rewritten atomically after each frame, so after a crash the
manifest lists only complete frames and nothing captured is lost.
"""

from __future__ import annotations

import hashlib
import json
import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator, Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from calibration.photometry import Response
from envmatte.atomic import atomic_write_bytes, atomic_write_text
from envmatte.errors import (
    EnvMatteError,
    MissingFrameError,
    SessionFormatError,
)
from envmatte.images import decode_image, write_png
from extraction.patterns import PatternSequence

FORMAT = "envmatte-session"
VERSION = 2
MANIFEST = "manifest.json"
#: Where a camera-frame session keeps its registration (calibration.registration).
REGISTRATION = "registration.npz"
Pass = Literal["reference", "object"]
Frame = Literal["texture", "camera"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True)


class FaceEntry(_Strict):
    """A monitor of the rig: the backdrop (seen by the camera) or a sidedrop (not seen)."""

    name: str = Field(pattern=r"^[a-z][a-z0-9-]*$")
    role: Literal["backdrop", "sidedrop"]


class StoredFile(_Strict):
    """A file the session holds besides its frames."""

    path: str
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")


class FrameEntry(_Strict):
    """One stored photograph."""

    face: str
    pass_: Pass = Field(alias="pass")
    pattern: str
    path: str
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")


class Manifest(_Strict):
    """``manifest.json``: the contract between a rig (or a renderer) and extraction."""

    format: Literal["envmatte-session"] = FORMAT
    version: Literal[1, 2] = VERSION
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

    @model_validator(mode="after")
    def _frame_needs_version_2(self) -> "Manifest":
        if self.version == 1 and self.frame != "texture":
            raise ValueError("camera-frame photographs need version 2 of the session format")
        if self.registration is not None and self.frame != "camera":
            raise ValueError("only a camera-frame session has a registration")
        return self


def frame_path(face: str, pass_: Pass, pattern: str) -> str:
    """Relative path of a frame inside the session directory."""
    return f"{face}/{pass_}/{pattern}.png"


def _validation_message(path: Path, exc: ValidationError) -> str:
    lines = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err["loc"]) or "(top level)"
        lines.append(f"  {where}: {err['msg']}")
    return f"{path} is not a valid session manifest:\n" + "\n".join(lines)


class Session:
    """A session directory opened for reading or for adding frames."""

    def __init__(self, root: Path, manifest: Manifest, sequence: PatternSequence) -> None:
        self.root = root
        self.manifest = manifest
        self.sequence = sequence
        self._frames = {(f.face, f.pass_, f.pattern): f for f in manifest.frames}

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
    ) -> "Session":
        """Start a new session in ``root`` (created; must not hold a session already).

        ``frame`` says whether the photographs will be in the backdrop's
        texture frame or the camera's own (to be registered).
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
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise SessionFormatError(
                f"{root} is not a session directory: {MANIFEST} is missing"
            ) from None
        except OSError as exc:
            raise SessionFormatError(f"{path} cannot be read: {exc.strerror}") from exc
        try:
            manifest = Manifest.model_validate_json(text)
        except ValidationError as exc:
            raise SessionFormatError(_validation_message(path, exc)) from exc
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
                if pass_ == "reference" and face.role == "sidedrop":
                    continue  # the camera cannot see a sidedrop
                for pattern in self.sequence:
                    yield face.name, pass_, pattern.name

    def has_frame(self, face: str, pass_: Pass, pattern: str) -> bool:
        return (face, pass_, pattern) in self._frames

    def missing_frames(self) -> list[tuple[str, Pass, str]]:
        return [key for key in self.expected_frames() if key not in self._frames]

    # -- frames ----------------------------------------------------------------

    def add_frame(self, face: str, pass_: Pass, pattern: str, image: np.ndarray) -> FrameEntry:
        """Store a photograph, then list it in the manifest (both atomically)."""
        rel = frame_path(face, pass_, pattern)
        dest = self.root / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        digest = write_png(dest, image)
        entry = FrameEntry(face=face, pass_=pass_, pattern=pattern, path=rel, sha256=digest)
        self._frames[(face, pass_, pattern)] = entry
        self.manifest.frames = list(self._frames.values())
        self._write_manifest()
        return entry

    def link_frame(self, face: str, pass_: Pass, pattern: str, source: Path, sha256: str) -> str:
        """List an already stored photograph (of another session) as this frame: hard link, else copy.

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
        source = Path(source)
        try:
            data = source.read_bytes()
        except OSError as exc:
            raise MissingFrameError(f"frame {source} to reuse cannot be read: {exc.strerror}") from exc
        if hashlib.sha256(data).hexdigest() != sha256:
            raise SessionFormatError(f"frame {source} to reuse does not match its checksum; it was damaged")
        rel = frame_path(face, pass_, pattern)
        dest = self.root / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.parent / f".{dest.name}.link.tmp"
        tmp.unlink(missing_ok=True)
        try:
            os.link(source, tmp)  # same file system: no second copy of the bytes
            os.replace(tmp, dest)
            method = "link"
        except OSError:
            tmp.unlink(missing_ok=True)
            atomic_write_bytes(dest, data)
            method = "copy"
        _fsync_dir(dest.parent)
        self._frames[(face, pass_, pattern)] = FrameEntry(face=face, pass_=pass_, pattern=pattern, path=rel, sha256=sha256)
        self.manifest.frames = list(self._frames.values())
        self._write_manifest()
        return method

    def damaged_frames(self) -> list[tuple[tuple[str, str, str], str]]:
        """Listed frames that are missing on disk or fail their checksum, with why."""
        bad = []
        for key, entry in self._frames.items():
            try:
                data = (self.root / entry.path).read_bytes()
            except OSError as exc:
                bad.append((key, f"cannot be read: {exc.strerror}"))
                continue
            if hashlib.sha256(data).hexdigest() != entry.sha256:
                bad.append((key, "does not match its checksum"))
        return bad

    def forget_frame(self, face: str, pass_: Pass, pattern: str) -> None:
        """Unlist a frame (so a resumed capture takes it again); its file is left to be replaced."""
        if self._frames.pop((face, pass_, pattern), None) is not None:
            self.manifest.frames = list(self._frames.values())
            self._write_manifest()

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
        entry = self._frames.get((face, pass_, pattern))
        if entry is None:
            raise MissingFrameError(
                f"session {self.root} has no {pass_} frame of pattern {pattern!r} on face {face!r} "
                f"(expected {frame_path(face, pass_, pattern)}); resume the capture to take it"
            )
        path = self.root / entry.path
        return decode_image(self._verified(entry, "frame"), name=f"frame {path}")

    # -- registration (camera-frame sessions) ----------------------------------

    @property
    def registration_path(self) -> Path:
        """Where this session's registration is (or will be) stored."""
        return self.root / REGISTRATION

    def list_registration(self) -> None:
        """List the registration written at :attr:`registration_path` in the manifest, with its checksum."""
        if self.manifest.frame != "camera":
            raise SessionFormatError(f"session {self.root} is in the texture frame; it needs no registration")
        digest = hashlib.sha256(self.registration_path.read_bytes()).hexdigest()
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
            data = path.read_bytes()
        except FileNotFoundError:
            raise MissingFrameError(
                f"{what} {path} is listed in the manifest but missing on disk; "
                "restore it from a backup or capture it again"
            ) from None
        if hashlib.sha256(data).hexdigest() != entry.sha256:
            raise SessionFormatError(
                f"{what} {path} does not match its checksum in {MANIFEST} (damaged after capture); "
                "restore it from a backup or capture it again"
            )
        return data

    def _write_manifest(self) -> None:
        text = json.dumps(self.manifest.model_dump(mode="json", by_alias=True), indent=2)
        atomic_write_text(self.root / MANIFEST, text + "\n")


def _fsync_dir(path: Path) -> None:
    """Make a rename in ``path`` durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
