"""Each downloaded photograph checked against the frame it is filed under, before it is stored.

:class:`FrameChecker` is the storage worker's check (:mod:`rigd.downloads`):
a photograph that shows another frame's code (a stale, repeated, dropped or
swapped frame, or one taken while the screen was half redrawn), or a
backdrop photograph of the object that no longer lines up with its
reference (a camera or monitor knocked), raises
:class:`~envmatte.errors.FrameMismatch`, and the engine takes the frame
again; the event log records why. The math is
:mod:`calibration.frame_checks`.

What can be checked when:

* the frame code, in a camera's frame (the texture frame's camera sees
  only the pattern region, not the margin the code is drawn in): located on
  the monitor from the white backdrop's reference photograph, the first the
  session takes, so from then on every photograph's code is read, the
  reference pass and the sidedrops' included;
* alignment, for the backdrop's stripe photographs of the object, once its
  two solids are stored (they show which pixels the object leaves alone).
"""

from __future__ import annotations

import threading

import numpy as np

from calibration.frame_checks import backdrop_noise, background_mask, disagreement, locate_backdrop, read_code
from calibration.photometry import linearize
from envmatte.errors import FrameMismatch
from extraction.coverage import coverage_threshold, noise_level
from extraction.frame_code import frame_value
from extraction.patterns import FIRST_SOLID, SECOND_SOLID
from extraction.settings import ExtractionSettings
from rigd.plan import Capture
from rigd.session import Session

#: A backdrop photograph of the object is misaligned where it disagrees with
#: its reference beyond the noise (:func:`calibration.frame_checks.disagreement`)
#: on more than this fraction of the lit backdrop the object leaves alone
#: and on at least :data:`MIN_DISAGREEING` pixels. The noise alone reaches
#: neither; a shift of one texel crosses both on every stripe edge.
#: Known limit: "left alone" is judged from the two solids, so a clear part
#: of the object that dims the backdrop by less than the coverage threshold
#: but shifts it (a thick, tilted, anti-reflection coated plate: n = 1.1 in
#: the virtual rig; plain glass loses 8% and is left out) disagrees on 3 to
#: 17% and is taken for a knocked camera; such a session needs
#: ``capture.check_alignment: false`` (tests/rigd/test_frame_checks.py, the plate scenes).
MISALIGNED = 0.005

#: Fewer disagreeing pixels than this are never a shift, however small the
#: backdrop: one stripe edge of a shifted photograph runs across the whole
#: backdrop, tens of pixels on the smallest useful camera, while the chance
#: that noise alone reaches this many on a backdrop of a million pixels is
#: below one in a thousand (about two in a million per pixel,
#: :data:`calibration.frame_checks.SIGMAS`).
MIN_DISAGREEING = 10


class FrameChecker:
    """Checks photographs of one session as they are downloaded.

    Parameters
    ----------
    session : Session
    camera : str
        The camera's name, for messages.
    eps : float
        The coverage threshold's floor (the camera noise may raise it).
    alignment : bool
        Check the backdrop's object photographs against their references
        (the profile's ``capture.check_alignment``); the frame code is read
        either way.
    """

    def __init__(self, session: Session, camera: str, *, eps: float = ExtractionSettings().eps, alignment: bool = True) -> None:
        self.session = session
        self.camera = camera
        self.eps = eps
        self.alignment = alignment
        self._faces = [f.name for f in session.faces]
        self._names = [p.name for p in session.sequence]
        self._coordinates: tuple[np.ndarray, np.ndarray] | None = None
        self._mask: np.ndarray | None = None
        self._noise = 0.0
        self._lock = threading.Lock()

    def __call__(self, cmd: Capture, image: np.ndarray) -> None:
        """Raise :class:`FrameMismatch` unless ``image`` shows frame ``cmd``, in place.

        Parameters
        ----------
        cmd : Capture
        image : (H, W, 3) uint8 or uint16
            The photograph as downloaded.
        """
        name = f"{cmd.face}/{cmd.pass_}/{cmd.pattern}"
        photo = linearize(image, self.session.manifest.response)
        sequence = self.session.sequence
        coordinates = self._code_coordinates(cmd, photo) if sequence.frame_code else None
        if coordinates is not None:
            want = frame_value(self._faces.index(cmd.face), self._names.index(cmd.pattern), len(self._names))
            reading = read_code(photo, *coordinates, sequence.resolution)
            if reading.value is None:
                raise FrameMismatch(self.camera, f"frame {name}: its frame code cannot be read ({reading.why}); taking it again")
            if reading.value != want:
                raise FrameMismatch(
                    self.camera,
                    f"frame {name} shows the code of {self._frame_of(reading.value)}, not its own "
                    "(a stale, repeated or swapped photograph); taking it again",
                )
        if self.alignment and cmd.pass_ == "object" and cmd.face == self._faces[0] and cmd.pattern.startswith("stripe-"):
            mask = self._background()
            if mask is not None:
                reference = linearize(self.session.read_frame(cmd.face, "reference", cmd.pattern), self.session.manifest.response)
                off = disagreement(photo, reference, mask, noise=self._noise, floor=self.eps)
                if off.disagreeing >= MIN_DISAGREEING and off.fraction > MISALIGNED:
                    raise FrameMismatch(
                        self.camera,
                        f"frame {name} disagrees with its reference on {100 * off.fraction:.1f}% ({off.disagreeing}) "
                        "of the backdrop's pixels the object leaves alone: the camera or the monitor moved "
                        "(check the mounts); taking it again",
                    )

    def _frame_of(self, value: int) -> str:
        """Which frame(s) of this session carry a code value, for messages."""
        n = len(self._names)
        frames = [f"{face}/{self._names[k]}" for i, face in enumerate(self._faces) for k in range(n) if frame_value(i, k, n) == value]
        return " or ".join(frames) or f"no frame of this session (value {value})"

    def _code_coordinates(self, cmd: Capture, photo: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Texel coordinates of each pixel on the backdrop's plane, where known (see the module notes)."""
        session = self.session
        if session.manifest.frame != "camera":
            return None
        key = (self._faces[0], "reference", FIRST_SOLID)
        with self._lock:
            if self._coordinates is None:
                if (cmd.face, cmd.pass_, cmd.pattern) == key:
                    white = photo
                elif session.has_frame(*key):
                    white = linearize(session.read_frame(*key), session.manifest.response)
                else:
                    return None
                self._coordinates = locate_backdrop(white, session.sequence.resolution, camera=self.camera)
            return self._coordinates

    def _background(self) -> np.ndarray | None:
        """Pixels the object leaves alone, once the backdrop's solids of both passes are stored."""
        with self._lock:
            if self._mask is None:
                back, session = self._faces[0], self.session
                keys = [(back, p, s) for p in ("object", "reference") for s in (FIRST_SOLID, SECOND_SOLID)]
                if not all(session.has_frame(*k) for k in keys):
                    return None
                obj, ref = ([linearize(session.read_frame(*k), session.manifest.response) for k in keys[i : i + 2]] for i in (0, 2))
                self._noise = backdrop_noise(*ref)
                threshold = coverage_threshold(self.eps, noise_level(ref[0]))
                self._mask = background_mask(tuple(obj), tuple(ref), threshold=threshold)
            return self._mask
