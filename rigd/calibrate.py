"""Photometric calibration as a job of the rig: photograph a calibration plan, calibrate, store.

The plan is data, as a session's is (:mod:`rigd.plan`): a list of small
commands interpreted by :class:`CalibrationJob` through a dict of handlers::

    Prompt       the operator removes the object (the button, or the terminal)
    Fill         one face shows a uniform drive level, every other monitor is dark
    Show         the backdrop shows a pattern: a session's Gray-code stripe or the ChArUco board
    SetExposure  the camera exposes for that many seconds from now on
    Settle       wait the profile's settle time after a Fill
    Photograph   trigger, download, check, store the photograph of one Shot

It is interpreted here and not by the session engine (:mod:`rigd.engine`):
that engine is built around a session directory (its manifest, frame keys,
resume, extraction per face), none of which a calibration has. What is
shared: the rig is opened the same way (``open_devices``, the profile's
camera settings applied), the same commands ``Prompt`` and ``Settle``, the
operator's confirmations, a failed trigger or download retried
``timing.retries`` times, and an event log (:class:`rigd.store.EventLog`).

Exposure goes through the camera-neutral
:class:`drivers.protocols.ExposureTime`: ``exposure_time()`` is the base
exposure (the one sessions use), and every ``SetExposure`` asks
``set_exposure_time(seconds)`` and keys the photograph by the time the
camera reports back (a PTP body rounds to its shutter speeds). A virtual
camera's exposure time is its gain ``exposure``. The camera is put back to
the base exposure at the end.

The backdrop's Gray-code stripes and a ChArUco board are photographed last,
at the base exposure: the stripes register the camera to the backdrop
(:func:`calibration.registration.register`, drawn as ``registration.png``),
the board is detected for the initial pose, cross-checked against that
registration, and for a focus figure (:func:`calibration.charuco.check_board`);
a camera too coarse for the board's markers gets a note in the report
instead. Neither changes the photometric calibration.

Storage: :mod:`rigd.calibrations`.
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Union

import numpy as np

from calibration.calibrate import calibrate, clipped_fractions, face_mask, linearize_with
from calibration.charuco import BOARD_SQUARES, BoardCheck, board_fits, board_name, board_squares, check_board, render_charuco
from calibration.plan import Shot, calibration_plan, grey_name
from calibration.registration import register
from calibration.report import refusal_text, write_report
from calibration.stored import PhotometricCalibration, save_calibration
from drivers.protocols import ExposureTime
from envmatte.atomic import atomic_write_text
from envmatte.errors import CalibrationError, DeviceError, EnvMatteError, RegistrationError, StateError, UsageError
from envmatte.images import write_png
from extraction.patterns import FIRST_SOLID, SECOND_SOLID, Color
from rigd.calibrations import FILE, PARTIAL, calibrations_root, folder_name
from rigd.engine import _default_open, sequence_of
from rigd.plan import REMOVE, Prompt, Settle, Show
from rigd.profile import RigProfile
from rigd.store import EventLog, fingerprint

log = logging.getLogger(__name__)

#: Scene points of the response recovery: single pixels, at most this many (see CalibrationJob).
RESPONSE_OPTIONS = {"block": 1, "points": 16384}


@dataclass(frozen=True)
class Fill:
    """Fill the whole of ``face`` with the uniform drive ``level`` (RGB in [0, 1]); every other monitor dark."""

    face: str
    level: Color


@dataclass(frozen=True)
class SetExposure:
    """Expose for ``seconds`` from the next photograph on."""

    seconds: float


@dataclass(frozen=True)
class Photograph:
    """Photograph what is shown as ``shot``."""

    shot: Shot


CalibrationCommand = Union[Prompt, Fill, Show, SetExposure, Settle, Photograph]


def calibration_commands(shots: Iterable[Shot], *, settle_s: float = 0.0) -> Iterator[CalibrationCommand]:
    """The commands that photograph ``shots`` in order, the object removed first.

    A ``SetExposure`` only where the exposure changes, a ``Fill`` (a
    ``Show`` for a shot of a pattern, and its ``Settle``) only where what is
    shown changes.

    Examples
    --------
    >>> shots = calibration_plan(["back"], exposure_s=1.0, greys=3, stops=1)[:4]
    >>> [type(c).__name__ for c in calibration_commands(shots)]
    ['Prompt', 'SetExposure', 'Fill', 'Photograph', 'Fill', 'Photograph', 'Fill', 'Photograph', 'SetExposure', 'Fill', 'Photograph']
    """
    yield Prompt(REMOVE, object_present=False)
    exposure: float | None = None
    shown: tuple[str, Color | str] | None = None
    for shot in shots:
        if shot.exposure_s != exposure:
            exposure = shot.exposure_s
            yield SetExposure(exposure)
        if (shot.face, shot.pattern or shot.level) != shown:
            shown = (shot.face, shot.pattern or shot.level)
            yield Fill(shot.face, shot.level) if shot.pattern is None else Show(shot.face, shot.pattern)
            if settle_s > 0:
                yield Settle(settle_s)
        yield Photograph(shot)


def profile_shots(profile: RigProfile, *, exposure_s: float, greys: int = 6, stops: int = 4) -> list[Shot]:
    """The calibration plan of ``profile``'s monitors (the backdrop first) around the base exposure.

    Last, on the backdrop: its sessions' Gray-code stripes and the ChArUco board (see the module notes).
    """
    faces = [m.role for m in profile.monitors]
    sequence = sequence_of(profile)
    patterns = [p.name for axis in ("x", "y") for p in sequence.stripes(axis)]
    if board_fits(sequence.resolution, BOARD_SQUARES):
        patterns.append(board_name(BOARD_SQUARES))
    return calibration_plan(
        faces, exposure_s=exposure_s, greys=greys, stops=stops, stripe_colors=profile.patterns.stripe_colors,
        patterns=patterns,
    )


def dry_run(profile: RigProfile, *, greys: int = 6, stops: int = 4) -> list[CalibrationCommand]:
    """The commands of a calibration with the base exposure taken as 1 (the camera's is read when it runs)."""
    return list(calibration_commands(profile_shots(profile, exposure_s=1.0, greys=greys, stops=stops), settle_s=profile.timing.settle_s))


#: One dry-run line per kind of calibration command; ``base`` is appended to exposures.
_LINES: dict[type, Callable[[Any, str], str]] = {
    Fill: lambda c, base: f"fill     {c.face:8s} ({', '.join(f'{v:.3f}' for v in c.level)})",
    Show: lambda c, base: f"show     {c.face:8s} {c.pattern}",
    SetExposure: lambda c, base: f"exposure {c.seconds:.6g}{base}",
    Photograph: lambda c, base: f"photo    {c.shot.key}",
    Settle: lambda c, base: f"settle   {c.seconds:.3g} s",
    Prompt: lambda c, base: f"prompt   {c.message}",
}


def describe(command: CalibrationCommand, *, base: str = "") -> str:
    """One line for dry runs and logs; ``base`` is appended to exposures (``" x base"``)."""
    line = _LINES.get(type(command))
    if line is None:
        raise TypeError(f"not a calibration command: {command!r}")
    return line(command, base)


# -- the job --------------------------------------------------------------------


@dataclass
class CalibrationResult:
    """A stored calibration.

    Attributes
    ----------
    path : Path
        Its ``calibration.json``.
    calibration : PhotometricCalibration
    report : Path
        ``report.png`` (``report.txt`` beside it).
    photos : int
        Photographs taken.
    retries : int
    board : BoardCheck or None
        The ChArUco board's check of the camera's view (None where the plan had no board).
    """

    path: Path
    calibration: PhotometricCalibration
    report: Path
    photos: int
    retries: int = 0
    board: BoardCheck | None = None


@dataclass
class CalibrationJob:
    """Photograph a calibration plan on ``profile``'s rig, calibrate, and store the result.

    Parameters
    ----------
    profile : RigProfile
    open_devices : callable, optional
        ``open_devices(profile) -> RigDevices``; :func:`drivers.registry.open_rig` by default.
    confirmations : object with ``wait_confirm``, optional
        Answers the prompt when the profile has no button
        (:class:`rigd.engine.Confirmations`, or the terminal's).
    greys, stops : int
        Of :func:`calibration.plan.calibration_plan`.
    progress : callable, optional
        ``progress(done, total)`` after each photograph.
    created : datetime, optional
        The calibration's time stamp (UTC; now by default).
    response_options : mapping
        Passed to :func:`calibration.response.recover_response`. By default
        scene points are single pixels, up to 16384 of them (larger images
        average blocks): a block of stored values averages a non-linear
        response over pixels that see different light (a face's edge,
        vignetting), which on a 48x36 image biases the response by 10% with
        4-pixel blocks, without any noise.

    Attributes
    ----------
    handlers : dict of command type to callable
    events : EventLog
        Written to the calibration's folder.
    """

    profile: RigProfile
    open_devices: Callable[[RigProfile], Any] | None = None
    confirmations: Any = None
    greys: int = 6
    stops: int = 4
    progress: Callable[[int, int], None] | None = None
    created: datetime | None = None
    response_options: Mapping[str, Any] = field(default_factory=lambda: dict(RESPONSE_OPTIONS))
    events: EventLog = field(default_factory=EventLog)

    def __post_init__(self) -> None:
        self.handlers: dict[type, Callable[[Any], None]] = {
            Prompt: self._prompt,
            Fill: self._fill,
            Show: self._show_pattern,
            SetExposure: self._set_exposure,
            Settle: self._settle,
            Photograph: self._photograph,
        }
        self._devices: Any = None
        self._work: Path | None = None
        self._exposure: float | None = None
        self._lit: set[str] | None = None
        self._photos: dict[Shot, np.ndarray] = {}
        self._total = 0
        self._retries = 0

    def run(self) -> CalibrationResult:
        """Open the rig, photograph the plan, calibrate, store; the rig is closed at the end.

        Raises
        ------
        EnvMatteError
            A device that fails (after its retries), an unconfirmed prompt, a
            calibration that does not validate or that its photographs cannot
            determine; the message names the folder that keeps the photographs
            already taken (with a ``report.txt`` of why, when all were taken).
        """
        profile_shots(self.profile, exposure_s=1.0, greys=self.greys, stops=self.stops)  # a bad plan fails here
        root = calibrations_root(self.profile)
        root.mkdir(parents=True, exist_ok=True)
        stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
        self._work = Path(tempfile.mkdtemp(prefix=f"{PARTIAL}{stamp}-", dir=root))
        self.events.attach(self._work / "events.jsonl")
        fp = fingerprint(self.profile)
        self.events.append("started", profile=self.profile.name, fingerprint=fp)
        try:
            with self._open() as devices:
                self._devices = devices
                camera = self._camera()
                base = camera.exposure_time()
                shots = profile_shots(self.profile, exposure_s=base, greys=self.greys, stops=self.stops)
                self._total = len(shots)
                self.events.append("plan", base_exposure_s=base, shots=len(shots), greys=self.greys, stops=self.stops)
                try:
                    for command in calibration_commands(shots, settle_s=self.profile.timing.settle_s):
                        self.handlers[type(command)](command)
                finally:
                    self._restore(camera, base)
            calibration = calibrate(self._photos, profile_hash=fp, created=self.created, **self.response_options)
        except EnvMatteError as exc:
            self.events.append("error", error=str(exc), type=type(exc).__name__)
            if isinstance(exc, CalibrationError) and self._photos and len(self._photos) == self._total:
                self._refused(str(exc))
            kept = f"the {len(self._photos)} photographs taken are kept in" if self._photos else "its event log is in"
            raise CalibrationError(f"{exc} ({kept} {self._work})") from exc
        return self._store(calibration)

    # -- devices ------------------------------------------------------------------

    def _open(self):
        devices = (self.open_devices or _default_open)(self.profile)
        try:
            if self.profile.camera.settings:
                devices.camera.configure(self.profile.camera.settings)
        except BaseException:
            devices.close()
            raise
        return devices

    def _camera(self) -> ExposureTime:
        camera = self._devices.camera
        if not isinstance(camera, ExposureTime):
            raise DeviceError(
                camera.name,
                "its driver cannot set the exposure time (no exposure_time/set_exposure_time), so the calibration "
                "cannot bracket exposures; use a camera driver that can",
            )
        return camera

    def _restore(self, camera: ExposureTime, base: float) -> None:
        try:
            camera.set_exposure_time(base)
        except EnvMatteError as exc:  # the rig is being given back: say so, keep the first error
            log.warning("could not put the camera back to %g s: %s", base, exc)

    # -- handlers -----------------------------------------------------------------

    def _prompt(self, cmd: Prompt) -> None:
        confirmer = self._devices.button or self.confirmations
        if confirmer is None:
            raise UsageError(
                "the profile has no button and no confirmation queue was given; add a button to the profile "
                "or run `rigctl calibrate`, which asks on the terminal"
            )
        self.events.append("prompt", message=cmd.message)
        timeout = self.profile.timing.prompt_timeout_s
        if not confirmer.wait_confirm(cmd.message, object_present=cmd.object_present, timeout=timeout):
            raise StateError(f"the operator did not confirm {cmd.message!r} within {timeout:g} s; nothing was calibrated")
        self.events.append("confirmed", message=cmd.message)

    def _fill(self, cmd: Fill) -> None:
        self._display(cmd.face, lambda width, height: np.full((height, width, 3), cmd.level, dtype=np.float32))

    def _show_pattern(self, cmd: Show) -> None:
        squares = board_squares(cmd.pattern)
        n = self.profile.patterns.resolution
        image = sequence_of(self.profile).render(cmd.pattern) if squares is None else render_charuco(n, squares=squares)
        self._display(cmd.face, lambda width, height: image)

    def _display(self, lit: str, image: Callable[[int, int], np.ndarray]) -> None:
        """Show ``image(width, height)`` on face ``lit``, every other monitor dark."""
        displays = self._devices.displays
        if lit not in displays:
            raise DeviceError(f"{lit} monitor", "the calibration shows on it, but the rig has no such display")
        for face, display in displays.items():
            if face == lit:
                display.show(image(*display.resolution))
            elif self._lit is None or face in self._lit:
                display.blank()
        self._lit = {lit}

    def _set_exposure(self, cmd: SetExposure) -> None:
        self._exposure = float(self._camera().set_exposure_time(cmd.seconds))
        if not np.isclose(self._exposure, cmd.seconds, rtol=1e-3):
            log.info("asked for %g s, the camera exposes %g s", cmd.seconds, self._exposure)

    def _settle(self, cmd: Settle) -> None:
        time.sleep(cmd.seconds)

    def _photograph(self, cmd: Photograph) -> None:
        camera = self._devices.camera
        shot = replace(cmd.shot, exposure_s=self._exposure)  # keyed by the exposure the camera took
        timeout = self.profile.timing.capture_timeout_s
        retries = self.profile.timing.retries
        for attempt in range(1, retries + 2):
            try:
                image = self._checked(camera.download(camera.trigger(timeout=timeout), timeout=timeout), camera.name)
                break
            except DeviceError as exc:
                if attempt > retries:
                    raise DeviceError(
                        exc.device, f"shot {shot.key} failed {attempt} time(s), the last: {exc.reason}; check the camera"
                    ) from exc
                self._retries += 1
                self.events.append("retry", shot=shot.key, attempt=attempt, error=str(exc))
                log.warning("retrying %s (attempt %d of %d): %s", shot.key, attempt + 1, retries + 1, exc)
        path = self._work / "frames" / f"{shot.key}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        digest = write_png(path, image)
        self._photos[shot] = image
        self.events.append("frame", shot=shot.key, sha256=digest)
        if self.progress is not None:
            self.progress(len(self._photos), self._total)

    def _checked(self, image: Any, camera: str) -> np.ndarray:
        """A photograph like the first: ``(H, W, 3)`` uint8 or uint16 (else a transfer cut short: retake)."""
        first = next(iter(self._photos.values()), None)
        ok = isinstance(image, np.ndarray) and image.ndim == 3 and image.shape[2] == 3
        ok = ok and image.dtype in (np.uint8, np.uint16)
        if ok and first is not None:
            ok = image.shape == first.shape and image.dtype == first.dtype
        if not ok:
            what = f"{image.shape} {image.dtype}" if isinstance(image, np.ndarray) else type(image).__name__
            want = f"{first.shape} {first.dtype}" if first is not None else "(H, W, 3) uint8 or uint16"
            raise DeviceError(camera, f"a corrupt photograph ({what}, expected {want})")
        return image

    # -- storing ------------------------------------------------------------------

    def _check_board(self, calibration: PhotometricCalibration) -> tuple[BoardCheck | None, Any]:
        """The board's check of the camera's view, and the registration from the stripes (None where it failed)."""
        patterns = {s.pattern: image for s, image in self._photos.items() if s.pattern is not None}
        board = patterns.pop(board_name(BOARD_SQUARES), None)
        if board is None:
            n = self.profile.patterns.resolution
            note = f"not shown: the patterns' {n} texels are too few for its markers; calibrate at a higher patterns.resolution"
            return BoardCheck(BOARD_SQUARES, float("nan"), note=note), None
        back, base = self.profile.monitors[0].role, calibration.exposure_s
        ends = {s.name: image for s, image in self._photos.items() if s.face == back and s.pattern is None
                and np.isclose(s.exposure_s, base) and s.name in (grey_name(0.0), grey_name(1.0))}
        photos = {name: linearize_with(image, calibration) for name, image in patterns.items()}
        photos[FIRST_SOLID], photos[SECOND_SOLID] = (linearize_with(ends[grey_name(v)], calibration) for v in (1.0, 0.0))
        registration, note = None, ""
        try:
            registration = register(photos, sequence_of(self.profile))
        except RegistrationError as exc:
            note = f"the stripes did not register ({exc})"
        backdrop = face_mask(photos[FIRST_SOLID], photos[SECOND_SOLID])
        check = check_board(linearize_with(board, calibration), backdrop, self.profile.patterns.resolution,
                            squares=BOARD_SQUARES, registration=registration)
        if note:
            check = replace(check, note=f"{check.note}; {note}" if check.note else note)
        return check, (photos[FIRST_SOLID], registration) if registration is not None else None

    def _refused(self, reason: str) -> None:
        """Every photograph was taken but they give no calibration: say why in ``report.txt`` beside them."""
        first = next(iter(self._photos.values()))
        clipped = clipped_fractions(self._photos, np.full(3, np.iinfo(first.dtype).max))
        atomic_write_text(self._work / "report.txt", refusal_text(reason, clipped))

    def _store(self, calibration: PhotometricCalibration) -> CalibrationResult:
        work = self._work
        save_calibration(calibration, work / FILE)
        board, registered = self._check_board(calibration)
        report, _ = write_report(calibration, work / "report.png", board=board, registered=registered)
        if board is not None:
            d = board.detection
            self.events.append("board", squares=board.squares, corners=0 if d is None else len(d.ids),
                               focus=None if d is None else d.focus, note=board.note)
        self.events.append("calibrated", id=str(calibration.id), photos=len(self._photos))
        final = work.parent / folder_name(calibration)
        os.rename(work, final)  # the folder appears complete, or not at all
        dirfd = os.open(final.parent, os.O_RDONLY)
        try:
            os.fsync(dirfd)
        finally:
            os.close(dirfd)
        log.info("calibration %s stored in %s", calibration.id, final)
        return CalibrationResult(
            path=final / FILE,
            calibration=calibration,
            report=final / report.name,
            photos=len(self._photos),
            retries=self._retries,
            board=board,
        )


def run_calibration(profile: RigProfile, **kwargs: Any) -> CalibrationResult:
    """Calibrate ``profile``'s rig; see :class:`CalibrationJob` for the options."""
    return CalibrationJob(profile, **kwargs).run()
