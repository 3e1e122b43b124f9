"""From a stored session to an environment matte: read, verify, linearise, extract."""

from __future__ import annotations

import functools
from concurrent.futures import Executor
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from calibration.photometry import flat_field, linearize, smoothed_solids
from calibration.registration import Registration, register
from calibration.registration_report import registration_image
from envmatte.errors import MissingFrameError
from envmatte.images import write_png
from extraction.alpha import alpha_only
from extraction.extract import FacePhotos, extract_matte
from extraction.frame import CameraFrame
from extraction.matte import EnvironmentMatte
from extraction.patterns import FIRST_SOLID, SECOND_SOLID
from extraction.settings import ExtractionSettings
from extraction.windows import FaceFrames
from rigd.depths import join_depths
from rigd.frames import face_frames
from rigd.session import REGISTRATION_REPORT, Session, depth_dir

#: The backdrop's solid photographs, which flat-field a camera-frame session.
SOLIDS = (FIRST_SOLID, SECOND_SOLID)


def load_face(
    session: Session, face: str, patterns: Sequence[str] | None = None, *, smooth: bool = True
) -> FacePhotos:
    """One face's stored photographs, checked against their checksums, linearised and, in a camera's frame, flat-fielded.

    A camera-frame session's photographs are divided by each pixel's view of
    the backdrop's white above its black (:func:`calibration.photometry.flat_field`),
    so vignetting leaves the matte; the solids are smoothed first
    (:func:`calibration.photometry.smoothed_solids`, unless ``smooth`` is
    False), and stand as the backdrop's references of ``solid-0`` and
    ``solid-1``, so their noise is not inherited by every value of the
    matte. ``patterns`` reads only those (every pattern of the sequence by
    default).

    Raises
    ------
    MissingFrameError
        Naming a frame the face lacks.
    """
    response = session.manifest.response
    entry = next(f for f in session.faces if f.name == face)

    def load(face: str, pass_: str, names) -> dict[str, np.ndarray]:
        return {name: linearize(session.read_frame(face, pass_, name), response) for name in names}

    names = [p.name for p in session.sequence] if patterns is None else list(patterns)
    objects = load(face, "object", names)
    references = load(face, "reference", names) if entry.has_reference else None
    if session.manifest.frame == "camera":
        guard = ExtractionSettings().guard
        if smooth:
            digests = tuple(session.frame_entry(session.backdrop, "reference", n).sha256 for n in SOLIDS)
            white, black = _smoothed_backdrop(session.root, digests, guard)
            if references is not None:
                references = {**references, FIRST_SOLID: white, SECOND_SOLID: black}
        else:
            has_solids = references is not None and set(SOLIDS) <= set(references)
            solids = references if has_solids else load(session.backdrop, "reference", SOLIDS)
            white, black = solids[FIRST_SOLID], solids[SECOND_SOLID]
        objects, references = (
            None if photos is None else {k: flat_field(v, white, black, guard=guard) for k, v in photos.items()}
            for photos in (objects, references)
        )
    return FacePhotos(name=face, objects=objects, references=references)


@functools.lru_cache(maxsize=2)
def _smoothed_backdrop(root: Path, digests: tuple[str, str], guard: float) -> tuple[np.ndarray, np.ndarray]:
    """The smoothed solids of the session at ``root``, read-only: made once for all its faces.

    Keyed by the solids' checksums as well, so solids taken again are smoothed again.
    """
    session = Session.open(root)
    white, black = (linearize(session.read_frame(session.backdrop, "reference", n), session.manifest.response)
                    for n in SOLIDS)  # fmt: skip
    solids = smoothed_solids(white, black, guard=guard)
    for image in solids:
        image.setflags(write=False)
    return solids


def stored_face(session: Session, face: str) -> FacePhotos | FaceFrames:
    """One face to extract: its frames read by windows where they are ``.npy`` files
    (:func:`rigd.frames.face_frames`), else its photographs in memory (:func:`load_face`)."""
    return face_frames(session, face) or load_face(session, face)


def registration_of(session: Session) -> Registration:
    """A camera-frame session's registration: the stored one, or one made now and stored with the session.

    It is made from the backdrop's reference photographs as each pixel
    photographed them (:func:`load_face` with ``smooth=False``): the
    decoding measures the camera's noise on the solids.

    Raises
    ------
    RegistrationError
        If the reference photographs cannot be registered to the backdrop.
    """
    path = session.stored_registration()
    if path is not None:
        return Registration.load(path)
    references = load_face(session, session.backdrop, smooth=False).references
    registration = register(references, session.sequence)
    registration.save(session.registration_path)
    session.list_registration()
    picture = registration_image(references[FIRST_SOLID], registration)
    write_png(session.root / REGISTRATION_REPORT, picture)
    return registration


def camera_frame(session: Session) -> CameraFrame | None:
    """Where the camera's pixels see the backdrop (:func:`registration_of`); None for a session in the texture frame."""
    if session.manifest.frame == "texture":
        return None
    return CameraFrame(registration_of(session).footprint)


def face_photos(session: Session) -> list[FacePhotos]:
    """Every face's photographs as linear float32 images, the backdrop first.

    Raises
    ------
    MissingFrameError
        Naming the first frame a complete session would have and this lacks.
    """
    _complete(session)
    return [load_face(session, face.name) for face in session.faces]


def _complete(session: Session) -> None:
    """Raise the MissingFrameError of the first frame a complete session would have and this lacks."""
    missing = session.missing_frames()
    if missing:
        session.read_frame(*missing[0])


def alpha_baseline(session: Session, *, guard: float = ExtractionSettings().guard) -> tuple[np.ndarray, np.ndarray]:
    """The traditional alpha matte ``(F, alpha)`` from the backdrop's two solid frames, in the matte's units.

    Returns
    -------
    F : ndarray of shape (H, W, 3), float32
    alpha : ndarray of shape (H, W), float32
    """
    back = load_face(session, session.backdrop, (FIRST_SOLID, SECOND_SOLID))
    return alpha_only(
        back.objects[FIRST_SOLID],
        back.objects[SECOND_SOLID],
        back.references[FIRST_SOLID],
        back.references[SECOND_SOLID],
        guard=guard,
    )


def extract_session(
    session: Session,
    settings: ExtractionSettings | None = None,
    *,
    progress: Callable[[int, int], None] | None = None,
    executor: Executor | None = None,
) -> EnvironmentMatte:
    """The environment matte of a complete session (registered first if it is in the camera's frame).

    A session in ``.npy`` frames is read tile by tile (:func:`stored_face`).
    """
    _complete(session)
    faces = [stored_face(session, face.name) for face in session.faces]
    matte = extract_matte(
        session.sequence,
        faces,
        settings or ExtractionSettings(),
        frame=camera_frame(session),
        progress=progress,
        executor=executor,
    )
    matte.meta["session"] = {"path": str(session.root), "rig": session.manifest.rig}
    return join_session_depths(session, matte, settings, executor=executor)


def join_session_depths(
    session: Session,
    near: EnvironmentMatte,
    settings: ExtractionSettings | None = None,
    *,
    executor: Executor | None = None,
) -> EnvironmentMatte:
    """``near`` (the matte of the session's own, first depth) joined with its further depths' mattes.

    A session of one depth gives ``near`` back. Each further depth's session
    (the backdrop alone) is extracted here, registered first if it is in
    the camera's frame; the stage positions recorded are the median read
    back over each depth's frames.
    """
    depths = session.manifest.depths
    if depths is None:
        return near
    first = depths.depths_mm[0]
    mattes, positions = {first: near}, [session.stage_position(first)]
    for depth in depths.depths_mm[1:]:
        other = session.at_depth(depth)
        if other is None:
            raise MissingFrameError(
                f"{session.root}: nothing was captured at {depth:g} mm (its folder {depth_dir(depth)} is missing); "
                "resume the session to take it"
            )
        faces = face_photos(other)
        mattes[depth] = extract_matte(
            other.sequence, faces, settings or ExtractionSettings(), frame=camera_frame(other), executor=executor
        )
        positions.append(other.stage_position(depth))
    return join_depths(
        mattes, positions, texels=session.sequence.resolution, connection=depths.connection,
        perspective_mm=depths.perspective_mm,
    )  # fmt: skip
