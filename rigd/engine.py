"""The capture engine: runs a session's plan on the rig's devices, pipelined, resumable.

The plan is data (:mod:`rigd.plan`); the engine interprets it with one
handler per command type (:attr:`Engine.handlers`)::

    Show     that face's display shows the pattern; every other display is dark
    Settle   wait the profile's settle time
    Capture  camera.trigger, then (in the storage worker) download, check, store
    Prompt   the button (a virtual operator) or a confirmation queue
    Move     home the stage once, then move it

Pipelining
    ``Capture`` returns as soon as the sensor has exposed; a storage worker
    thread downloads, checks and stores the frame while the main thread
    shows and settles the next pattern, and the next trigger waits only for
    the sensor: frame k may still be downloading when k + 1 is exposed, but
    k - 1 must be stored (``max_pending = 2`` frames exposed and not yet
    stored). So downloads cannot pile up in memory, and a crash loses at
    most those two frames, which resume takes again.

Retries
    A trigger that times out is retried at once (the pattern is still on
    screen); a download that fails or a corrupt frame (not an array, wrong
    dtype, wrong shape: a transfer cut short) is retaken at the next
    ``Show`` (or before a ``Prompt`` or the end), by showing its pattern
    again, through the same handlers as the plan. A frame gets
    ``timing.retries`` retries; then the session fails, resumable, naming
    the frame and the camera.

Pause and abort
    Asked from another thread (:meth:`Engine.request_pause`), taken between
    two commands (a settle or a prompt on the confirmation queue is cut
    short); the :class:`Request` returned is answered once the run has
    stopped and let go of the rig, so a daemon acknowledges only what has
    taken effect.

Events
    Everything the run does is one event of :class:`rigd.store.EventStream`:
    written once to the session's log, folded into :class:`Status`, handed
    to the ``subscribers`` (rigd, rigctl's progress).

Extraction per face
    When a face's frames are all stored its extraction starts in the
    background (:mod:`rigd.pool` executes the tiles) while the next face is
    captured: the backdrop first (:func:`extraction.extract.prepare`, then
    its solve), each sidedrop after it (a sidedrop's solve needs the
    backdrop's coverage classes and texture profiles, not its alpha).
    When every face is solved the matte is assembled and saved
    atomically as ``matte.npz``, with ``composite-sky.png`` beside it (the
    matte over :mod:`compositing.preview`'s built-in sky).

States: :mod:`rigd.states`; frames in flight: :mod:`rigd.downloads`; extraction
face by face: :mod:`rigd.face_extraction`; storage and the event log: :mod:`rigd.store`.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from envmatte.errors import (
    DeviceError,
    DeviceTimeout,
    EnvMatteError,
    SessionFormatError,
    StateError,
    UsageError,
)
from envmatte.images import enlarge, write_image
from extraction.frame_code import backdrop_code, screens
from extraction.matte import EnvironmentMatte, save_matte
from extraction.patterns import PatternSequence
from rigd.calibrations import session_response
from rigd.downloads import FrameStorage, InFlight
from rigd.face_extraction import FaceExtractor
from rigd.frame_checks import FrameChecker
from rigd.plan import Capture, Command, Move, Prompt, Settle, Show, capture_plan, counts, depth_key, frame_key, remaining
from rigd.pool import extraction_settings, make_executor
from rigd.profile import RigProfile
from rigd.extract import join_session_depths
from rigd.session import DepthsEntry, rig_faces
from rigd.states import ACTIVE, FINAL, State, StateMachine, Transition
from rigd.store import (
    Event, EventLog, EventStream, SessionStore, StoredSession, find_session, fingerprint, last_state, storing,
)

log = logging.getLogger(__name__)

#: States a pause or an abort can stop (the first command of the plan not yet run, or capturing).
STOPPABLE = (State.IDLE, State.PREPARING, State.REFERENCE, State.OBJECT)

# -- status and progress ---------------------------------------------------------


@dataclass
class Status:
    """Where a session stands; a copy is passed to the progress callback.

    Attributes
    ----------
    state : State
    session : str or None
        The session directory, once it exists.
    frame : str or None
        The frame being captured, ``face/pass/pattern``.
    frames_done, frames_total : int
        Frames stored (in earlier runs too) and frames of a complete session.
    frames_this_run : int
    rate : float
        Frames stored per second in this run, operator waits left out.
    eta_s : float or None
        Seconds of capture left at that rate.
    prompt : str or None
        What the operator is asked to do, while the engine waits.
    retries : int
        Captures retried in this run.
    extraction : dict of face to str
        ``queued``, ``running``, ``done`` or ``failed``.
    error : str or None
    """

    state: State = State.IDLE
    session: str | None = None
    frame: str | None = None
    frames_done: int = 0
    frames_total: int = 0
    frames_this_run: int = 0
    rate: float = 0.0
    eta_s: float | None = None
    prompt: str | None = None
    retries: int = 0
    extraction: dict[str, str] = field(default_factory=dict)
    error: str | None = None

    def time_left(self) -> float | None:
        """``eta_s`` while frames are being captured; None otherwise (paused, extracting...)."""
        return self.eta_s if self.state in (State.REFERENCE, State.OBJECT) else None

    def line(self) -> str:
        """One line for a terminal: ``object 12/48 frames, 3.1 frames/s, 12 s left``."""
        parts = [f"{self.state} {self.frames_done}/{self.frames_total} frames"]
        if self.rate:
            parts.append(f"{self.rate:.1f} frames/s")
        if self.time_left() is not None:
            parts.append(f"{self.eta_s:.0f} s left")
        if self.prompt:
            parts.append(f"waiting: {self.prompt}")
        return ", ".join(parts)


Progress = Callable[[Status], None]
#: Told every event of the run (:class:`rigd.store.Event`) with the status after it.
Subscriber = Callable[[Event, Status], None]


class Confirmations:
    """Operator confirmations fed by the CLI or the daemon, for a rig without a button.

    Has the :class:`~drivers.protocols.Button` method the engine calls,
    :meth:`wait_confirm`; another thread calls :meth:`confirm`, or
    :meth:`cancel` (the engine does, for a pause or an abort).
    """

    def __init__(self) -> None:
        self._changed = threading.Condition()
        self._answers: collections.deque[bool] = collections.deque()
        self._cancelled = False
        self.pending: str | None = None
        self.name = "confirmations"

    def confirm(self, ok: bool = True) -> None:
        """Answer the pending (or the next) prompt."""
        with self._changed:
            self._answers.append(bool(ok))
            self._changed.notify_all()

    def cancel(self) -> None:
        """Give up the prompt waiting now, if any, as unconfirmed; a later prompt is not affected."""
        with self._changed:
            if self.pending is not None:
                self._cancelled = True
                self._changed.notify_all()

    def wait_confirm(self, message: str, *, object_present: bool, timeout: float) -> bool:
        with self._changed:
            self.pending, self._cancelled = message, False
            try:
                if not self._changed.wait_for(lambda: self._answers or self._cancelled, timeout) or self._cancelled:
                    return False
                return self._answers.popleft()
            finally:
                self.pending, self._cancelled = None, False


class Request:
    """A pause or an abort asked of a running engine; :meth:`wait` returns once it has taken effect.

    Attributes
    ----------
    state : State
        ``paused`` or ``aborted``: what was asked for.
    outcome : State or None
        The state the run ended in, once it has ended.
    """

    def __init__(self, state: State, reason: str) -> None:
        self.state, self.reason = state, reason
        self.outcome: State | None = None
        self._ended = threading.Event()

    @property
    def verb(self) -> str:
        return "pause" if self.state is State.PAUSED else "abort"

    def _end(self, outcome: State) -> None:
        self.outcome = outcome
        self._ended.set()

    def wait(self, timeout: float) -> State:
        """Wait until the run has stopped as asked: the state is reached, the devices let go, nothing more captured.

        Raises
        ------
        StateError
            When the run ended otherwise (done, failed) before the request was
            seen, or did not stop within ``timeout`` seconds (it still will).
        """
        if not self._ended.wait(timeout):
            raise StateError(
                f"the {self.verb} was asked for but has not taken effect within {timeout:g} s (the engine is still "
                f"in a command: a download, a move, a prompt on the button); `rigctl status` shows when it has"
            )
        if self.outcome is not self.state:
            raise StateError(f"the session ended {self.outcome} before the {self.verb} took effect")
        return self.outcome


@dataclass
class SessionResult:
    """How a run ended.

    Attributes
    ----------
    state : State
        ``done``, or ``paused`` / ``failed`` (resumable) / ``aborted``.
    session : Path or None
        None if the session never got a directory (its devices did not open).
    matte, composite : Path or None
        When done.
    error : EnvMatteError or None
        Why it failed or paused.
    transitions : list of Transition
        This run's.
    executed : list of Command
        The plan's commands as run (retakes not repeated), what a dry run lists.
    status : Status
    """

    state: State
    session: Path | None
    matte: Path | None = None
    composite: Path | None = None
    error: EnvMatteError | None = None
    transitions: list[Transition] = field(default_factory=list)
    executed: list[Command] = field(default_factory=list)
    status: Status = field(default_factory=Status)

    @property
    def resumable(self) -> bool:
        return self.state in (State.PAUSED, State.FAILED) and self.session is not None

    def to_dict(self) -> dict[str, Any]:
        """The result as rigd reports it (``status``'s ``result``) and ``rigctl --json`` prints it."""

        def text(value: object) -> str | None:
            return None if value is None else str(value)

        return {
            "state": str(self.state), "session": text(self.session), "matte": text(self.matte),
            "composite": text(self.composite), "error": text(self.error), "resumable": self.resumable,
        }


class _Interrupt(Exception):
    """Raised inside the engine to leave the plan: a pause or an abort."""

    def __init__(self, state: State, reason: str) -> None:
        super().__init__(reason)
        self.state = state
        self.reason = reason


# -- plans ----------------------------------------------------------------------


def sequence_of(profile: RigProfile) -> PatternSequence:
    p = profile.patterns
    return PatternSequence(
        p.resolution, levels=p.levels, solid_colors=p.solid_colors, stripe_colors=p.stripe_colors,
        frame_code=p.frame_code,
    )


def full_plan(profile: RigProfile) -> list[Command]:
    """Every command of a complete session on ``profile``'s rig."""
    faces = [(f.name, f.role) for f in rig_faces([m.role for m in profile.monitors])]
    stage = None
    if profile.stage is not None:
        stage = ("stage", profile.stage.depths_mm)
    return list(capture_plan(sequence_of(profile), faces, settle_s=profile.timing.settle_s, stage=stage))


def dry_run(
    profile: RigProfile, *, session: StoredSession | None = None, store: SessionStore | None = None
) -> list[Command]:
    """Exactly the commands a run would execute, with nothing opened or written.

    For a new session (``session`` None) a reference pass that would be
    reused (``storage.reuse_reference`` and a done session of the same
    fingerprint in ``store``) is left out, as the run leaves it out.
    """
    plan = full_plan(profile)
    if session is not None:
        return remaining(plan, session.stored())
    store = store or SessionStore(profile.storage.root)
    source = store.reference_source(fingerprint(profile)) if profile.storage.reuse_reference else None
    if source is None:
        return plan
    return remaining(plan, {k for k in source.stored() if k[1] == "reference" and len(k) == 3})


def plan_summary(plan: list[Command]) -> str:
    """``48 captures, 48 shows, 48 settles (9.6 s), 2 prompts``."""
    c = counts(plan)
    settle = sum(cmd.seconds for cmd in plan if isinstance(cmd, Settle))
    parts = []
    for kind in ("capture", "show", "settle", "prompt", "move"):
        if c.get(kind):
            extra = f" ({settle:.3g} s)" if kind == "settle" else ""
            parts.append(f"{c[kind]} {kind}{'s' if c[kind] != 1 else ''}{extra}")
    return ", ".join(parts) or "nothing to do"


# -- the engine ---------------------------------------------------------------------


OpenDevices = Callable[[RigProfile], Any]


def _default_open(profile: RigProfile):
    from drivers.registry import open_rig

    return open_rig(profile)


class Engine:
    """Runs one session (new or resumed) from its plan to ``done``, or to a resumable stop.

    Parameters
    ----------
    profile : RigProfile
    store : SessionStore
        Where sessions live (``profile.storage.root`` by default).
    session : StoredSession, optional
        A session to resume; a new one is created when None.
    object_name : str, optional
        Recorded in the manifest and the session's directory name; the
        profile's ``object`` by default.
    open_devices : callable, optional
        ``open_devices(profile) -> RigDevices`` (a context manager with
        ``displays``, ``camera``, ``stage``, ``button``);
        :func:`drivers.registry.open_rig` by default.
    progress : callable, optional
        Called with a copy of :class:`Status` after each event (a stored
        frame, a state change, a prompt...); from the engine's threads, so
        keep it short.
    subscribers : sequence of callable, optional
        Each called as ``subscriber(event, status)`` after each event of
        the one stream (:class:`rigd.store.EventStream`) that also writes
        the session's event log: the daemon and rigctl follow a run so.
    confirmations : Confirmations, optional
        Answers prompts when the profile has no button.
    max_pending : int
        Frames exposed but not yet stored, the one being exposed included;
        a trigger waits while there are this many.
    pipeline : bool
        False waits for each frame to be stored before the next Show (for
        benchmarks and for cameras that cannot download while exposing).
    extraction_timeout_s : float
        Longest to wait for the extraction once every frame is captured.
    check_frames : bool
        Check each photograph shows its frame, in place (:mod:`rigd.frame_checks`);
        False only to see what an unchecked rig would store.
    directory : path, optional
        The new session's directory (created; it must hold no session); a
        fresh one under the storage root by default.

    Attributes
    ----------
    handlers : dict of command type to callable
        How each plan command is run; a daemon may wrap them.
    machine : StateMachine
    """

    def __init__(
        self,
        profile: RigProfile,
        *,
        store: SessionStore | None = None,
        session: StoredSession | None = None,
        object_name: str | None = None,
        open_devices: OpenDevices | None = None,
        progress: Progress | None = None,
        subscribers: Sequence[Subscriber] = (),
        confirmations: Confirmations | None = None,
        max_pending: int = 2,
        pipeline: bool = True,
        extraction_timeout_s: float = 3600.0,
        check_frames: bool = True,
        directory: str | Path | None = None,
    ) -> None:
        if max_pending < 1:
            raise UsageError(f"max_pending must be at least 1, got {max_pending}")
        self.profile = profile
        self.store = store or SessionStore(profile.storage.root)
        self.stored = session
        self.object_name = object_name or profile.object
        self.open_devices = open_devices or _default_open
        self.progress = progress
        self.subscribers = list(subscribers)
        self.confirmations = confirmations
        self.max_pending = max_pending
        self.pipeline = pipeline
        self.extraction_timeout_s = extraction_timeout_s
        self.check_frames = check_frames
        self.directory = None if directory is None else Path(directory)
        self.sequence = sequence_of(profile)
        self.timing = profile.timing
        # The session's log is written through the stream, whoever records (the store, the extraction).
        self.events = EventStream()
        self.events.subscribe(self._follow)
        if session is not None:
            session.events = self.events
        self.machine = StateMachine(State.IDLE, hooks=[self._on_transition])
        self.status = Status()
        self.handlers: dict[type, Callable[[Any], None]] = {
            Show: self._show,
            Settle: self._settle,
            Capture: self._capture,
            Prompt: self._prompt,
            Move: self._move,
        }
        self.executed: list[Command] = []
        self.retaken: list[Capture] = []
        self.frame_shape: tuple | None = None
        self.frame_dtype: np.dtype | None = None
        self._devices: Any = None
        self._storage: FrameStorage | None = None
        self._extractor: FaceExtractor | None = None
        self._status_lock = threading.Lock()
        self._attempts: dict[tuple, int] = {}
        self._shot: list[Command] = []
        self._shots: dict[tuple, list[Command]] = {}
        # Faces lit now; None until the first Show, when nothing is known about the screens.
        self._lit: set[str] | None = None
        self._homed = False
        self._stage_mm: float | None = None  # read back after each Move
        self._stage_at: dict[tuple, float | None] = {}
        self._retaking = False
        self._patterns: dict[str, np.ndarray] = {}
        self._screens: dict[tuple[str, str], dict[str, np.ndarray | None]] = {}
        self._face_keys: dict[str, set] = {}
        self._requests: list[Request] = []  # not yet seen by the run
        self._asked: list[Request] = []  # every one, answered when the run ends
        self._request_lock = threading.Lock()
        self._ended = False
        self._wake = threading.Event()
        self._run_start: float | None = None
        self._waited = 0.0

    # -- requests from outside (the CLI's Ctrl-C, the daemon) --------------------

    def request_pause(self, reason: str = "a pause was asked for") -> Request:
        """Stop after the command running now; what is stored is kept; resumable.

        Returns at once; the returned :class:`Request`'s ``wait`` returns
        once the pause has taken effect.

        Raises
        ------
        StateError
            When there is nothing to pause: every frame is captured (the
            matte is being extracted), or the run has ended.
        """
        return self._ask(State.PAUSED, reason)

    def request_abort(self, reason: str = "the operator aborted the session") -> Request:
        """Stop after the command running now, for good (not resumable); as :meth:`request_pause`."""
        return self._ask(State.ABORTED, reason)

    def _ask(self, state: State, reason: str) -> Request:
        request = Request(state, reason)
        with self._request_lock:
            current = self.machine.state
            if self._ended or current not in STOPPABLE:
                why = (
                    "every frame is captured and the matte is being extracted; it ends on its own"
                    if current in (State.REGISTERING, State.EXTRACTING) else "it has ended"
                )
                raise StateError(f"cannot {request.verb} the session: it is {current} ({why})")
            self._requests.append(request)
            self._asked.append(request)
        self._wake.set()  # cuts a settle short
        if self.confirmations is not None:
            self.confirmations.cancel()  # a prompt on the terminal or rigctl confirm waits no longer
        return request

    # -- the run ------------------------------------------------------------------

    def run(self) -> SessionResult:
        """Run the session to its end or to a stop; never raises for a failure of the rig.

        Returns
        -------
        SessionResult

        Raises
        ------
        StateError
            For a session that cannot be resumed (done, aborted, or being
            captured by another process); nothing is changed then.
        """
        try:
            return self._run_to_end()
        finally:
            self._answer_requests()

    def _run_to_end(self) -> SessionResult:
        resuming = self.stored is not None
        if resuming:
            self.stored.lock()
            try:
                self._recover()
            except BaseException:
                self.stored.unlock()
                raise
        result_paths: dict[str, Path] = {}
        error: EnvMatteError | None = None
        try:
            result_paths = self._run(resuming)
        except _Interrupt as stop:
            error = StateError(stop.reason) if stop.state is State.PAUSED else None
            self._stop(stop.state, stop.reason)
        except EnvMatteError as exc:
            error = exc
            self._stop(State.FAILED, str(exc), exc)
        except KeyboardInterrupt:  # Ctrl-C: a pause, as far as the state allows
            self._stop(State.PAUSED, "interrupted by the operator (Ctrl-C)")
            raise
        except BaseException as exc:  # a bug: record it, keep what is stored, re-raise
            self._stop(State.FAILED, f"{type(exc).__name__}: {exc}", exc)
            raise
        finally:
            self._teardown()
            if self.stored is not None:
                self.stored.unlock()
        return SessionResult(
            state=self.machine.state,
            session=None if self.stored is None else self.stored.root,
            matte=result_paths.get("matte"),
            composite=result_paths.get("composite"),
            error=error,
            transitions=list(self.machine.history),
            executed=list(self.executed),
            status=self._snapshot(),
        )

    def _recover(self) -> None:
        """Take up a stored session's state; an active one was interrupted (its process died)."""
        state = last_state(EventLog.read(self.stored.events.path))
        if state is State.DONE:
            raise StateError(
                f"session {self.stored.root} is done (its matte is {self.stored.root / 'matte.npz'}); nothing to resume"
            )
        if state is State.ABORTED:
            raise StateError(f"session {self.stored.root} was aborted; start a new session instead")
        removed = self.stored.remove_temporaries()
        if removed:
            self.stored.record("cleanup", removed=removed)
        session = self.stored.session
        parts = [(session, ())] + [
            (other, (depth_key(d),)) for d in session.further_depths() if (other := session.at_depth(d)) is not None
        ]
        for part, suffix in parts:
            for key, why in part.damaged_frames():
                # A frame that cannot be used is taken again rather than failing extraction on every resume.
                part.forget_frame(*key)
                name = "/".join((*key, *suffix))
                self.stored.record("frame_dropped", frame=name, reason=why)
                log.warning("frame %s %s; it will be taken again", name, why)
        if state in (None, State.IDLE):  # no state recorded (laid out by hand, or older): as failed
            self.machine = StateMachine(State.FAILED, hooks=[self._on_transition])
        else:
            self.machine = StateMachine(state, hooks=[self._on_transition])
        if state in ACTIVE:
            self.machine.transition(
                State.FAILED,
                error=f"interrupted: the process capturing it ended in state {state} (killed or crashed)",
            )

    def _run(self, resuming: bool) -> dict[str, Path]:
        plan = full_plan(self.profile)
        self.machine.transition(State.PREPARING, resume=resuming)
        with contextlib.ExitStack() as stack:
            if not resuming:
                self._devices = stack.enter_context(self._open())
                self._create()
            todo = remaining(plan, self.stored.stored())
            if resuming:
                skipped = sum(isinstance(c, Capture) for c in plan) - sum(isinstance(c, Capture) for c in todo)
                self.stored.record("resumed", frames_stored=len(self.stored.stored()), captures_skipped=skipped)
                if any(isinstance(c, (Show, Capture, Move)) for c in todo):
                    self._devices = stack.enter_context(self._open())
            self._begin()
            pool = stack.enter_context(make_executor(self.profile.extraction))
            self._extractor = FaceExtractor(
                self.stored, extraction_settings(self.profile.extraction), pool, self.extraction_timeout_s,
                report=self._set_extraction,
            )
            stack.callback(self._close_extractor)
            for face in self._face_keys:
                if self._face_complete(face):
                    self._extractor.submit(face)
            if self._devices is not None:
                camera = self._devices.camera
                check = FrameChecker(
                    self.stored.session, camera.name, eps=self.profile.extraction.eps,
                    alignment=self.profile.capture.check_alignment,
                ) if self.check_frames else None
                self._storage = FrameStorage(
                    camera, self.timing.capture_timeout_s, self.max_pending,
                    store=self._store_frame, check=check, shape=self.frame_shape, dtype=self.frame_dtype,
                )
            self.events.publish(
                "plan", frames_total=sum(isinstance(c, Capture) for c in plan), frames_done=len(self.stored.stored())
            )
            for command in todo:
                self._check_requests()
                self.handlers[type(command)](command)
                self.executed.append(command)
            self._sync(drain=True)
            self._close_devices()
            self.machine.transition(State.REGISTERING)
            self._register()
            self.machine.transition(State.EXTRACTING)
            matte = join_session_depths(self.stored.session, self._extractor.finish(), extraction_settings(self.profile.extraction))
            paths = self._save(matte)
            self.machine.transition(State.DONE, matte=str(paths["matte"]))
            return paths

    def _open(self):
        """Open every device; DevicesUnavailable lists each that failed."""
        devices = self.open_devices(self.profile)
        try:
            if self.profile.camera.settings:
                devices.camera.configure(self.profile.camera.settings)
            if self.profile.stage is not None and devices.stage is None:
                raise DeviceError("stage", "the profile has a stage but no stage device was opened")
        except BaseException:
            devices.close()
            raise
        return devices

    def _create(self) -> None:
        """The new session's directory, and a reused reference pass."""
        self.stored = self.store.create(
            self.profile,
            object_name=self.object_name,
            sequence=self.sequence,
            response=session_response(self.profile, self._devices.camera.response, self.events),
            frame=self._devices.camera.frame,
            events=self.events,
            directory=self.directory,
        )
        self.status.session = str(self.stored.root)
        if self.profile.stage is not None and len(self.profile.stage.depths_mm) > 1:
            self.stored.session.set_depths(DepthsEntry(
                depths_mm=self.profile.stage.depths_mm, connection=self.profile.stage.connection,
                perspective_mm=getattr(self._devices.camera, "perspective_mm", None),
            ))  # fmt: skip
        if self.profile.storage.reuse_reference:
            source = self.store.reference_source(fingerprint(self.profile), exclude=self.stored.root)
            if source is not None:
                info = self.stored.reuse_reference(source)
                log.info("reusing the reference pass of %s (%s)", info["session"], info["method"])

    def _begin(self) -> None:
        """Counters and expectations from what the session already holds."""
        session = self.stored.session
        self.status.session = str(self.stored.root)
        for face, pass_, pattern in session.expected_frames():
            self._face_keys.setdefault(face, set()).add((face, pass_, pattern))
        if session.manifest.frames:
            first = session.manifest.frames[0]
            image = session.read_frame(first.face, first.pass_, first.pattern)
            self.frame_shape, self.frame_dtype = tuple(image.shape), image.dtype

    def _face_complete(self, face: str) -> bool:
        return self._face_keys[face] <= self.stored.stored()

    def _register(self) -> None:
        """Check the session is complete. Registration into the texture frame is the identity in format 1."""
        session = self.stored.session
        missing = session.missing_frames()
        for depth in session.further_depths():
            other = session.at_depth(depth)
            expected = other.missing_frames() if other is not None else [(session.backdrop, p, q.name) for p in ("reference", "object") for q in self.sequence]
            missing += [(*key, depth_key(depth)) for key in expected]
        if missing:
            raise SessionFormatError(
                f"the plan ran but {len(missing)} frame(s) are missing, the first {'/'.join(missing[0])}; resume to take them"
            )
        self.stored.record("registered", frame=self.stored.session.manifest.frame)

    def _save(self, matte: EnvironmentMatte) -> dict[str, Path]:
        from compositing.composite import composite
        from compositing.preview import PREVIEW, PREVIEW_SIDE, preview_environment

        root = self.stored.root
        matte.meta["session"] = {"path": str(root), "rig": self.stored.session.manifest.rig}
        env = preview_environment(matte.faces, self.sequence.resolution)
        composite_path = root / f"composite-{PREVIEW}.png"
        with storing(root):  # a full disk is a StorageError, the frames are kept
            matte_path = save_matte(matte, root / "matte.npz", compact=True)
            write_image(composite_path, enlarge(composite(matte, env), PREVIEW_SIDE))
        self.stored.record("matte", path=matte_path.name, composite=composite_path.name)
        return {"matte": matte_path, "composite": composite_path}

    # -- stopping -------------------------------------------------------------------

    def _check_requests(self) -> None:
        with self._request_lock:
            request = self._requests.pop(0) if self._requests else None
        if request is not None:
            raise _Interrupt(request.state, request.reason)

    def _answer_requests(self) -> None:
        """The run has ended (its devices let go): tell every pause and abort asked for how."""
        with self._request_lock:
            self._ended = True
            asked, self._requests = self._asked, []
        for request in asked:
            request._end(self.machine.state)

    def _stop(self, state: State, reason: str, exc: BaseException | None = None) -> None:
        """Store what is in flight, then go to ``state`` (paused, failed, aborted)."""
        if self._storage is not None:
            if not self._storage.wait_idle():
                log.warning("frames still downloading were given up")
        self.status.error = reason
        if self.stored is not None and exc is not None:
            self.stored.record("error", error=reason, type=type(exc).__name__)
        current = self.machine.state
        if current in FINAL or current is state:
            return
        if state is State.PAUSED and current not in (State.PREPARING, State.REFERENCE, State.OBJECT):
            state = State.FAILED  # nothing to pause: fail, resumable all the same
        resumable = state in (State.PAUSED, State.FAILED) and self.stored is not None
        self.machine.transition(state, error=reason, resumable=resumable)

    def _teardown(self) -> None:
        self._close_storage()
        self._close_extractor()
        if self._devices is not None:
            try:
                self._devices.close()
            except EnvMatteError as exc:
                log.warning("%s", exc)
            self._devices = None

    def _close_storage(self) -> None:
        if self._storage is not None:
            self._storage.close()
            self._storage = None

    def _close_extractor(self) -> None:
        if self._extractor is not None:
            self._extractor.close()

    def _close_devices(self) -> None:
        """Every frame is stored: release the rig before the (long) extraction."""
        self._close_storage()
        if self._devices is not None:
            devices, self._devices = self._devices, None
            try:
                devices.close()
            except EnvMatteError as exc:  # every frame is stored: not worth failing the session for
                log.warning("%s", exc)
                self.stored.record("warning", error=str(exc))

    # -- status -----------------------------------------------------------------------

    def _on_transition(self, t: Transition) -> None:
        self.events.append("state", old=t.old.value, new=t.new.value, **t.info)

    def _follow(self, event: Event) -> None:
        """The engine's own subscriber: fold ``event`` into :attr:`status`, then tell the others."""
        with self._status_lock:
            self._fold(self.status, event)
            status = replace(self.status, extraction=dict(self.status.extraction))
        for subscriber in self.subscribers:
            subscriber(event, status)
        if self.progress is not None:
            self.progress(status)

    def _fold(self, s: Status, event: Event) -> None:
        f = event.fields
        if event.kind == "state":
            s.state = State(f["new"])
        elif event.kind == "plan":
            s.frames_total, s.frames_done = f["frames_total"], f["frames_done"]
        elif event.kind == "frame":
            s.frames_done += 1
            s.frames_this_run += 1
            if self._run_start is not None:
                busy = max(time.monotonic() - self._run_start - self._waited, 1e-9)
                s.rate = s.frames_this_run / busy
                s.eta_s = (s.frames_total - s.frames_done) / s.rate if s.rate else None
        elif event.kind == "retry":
            s.retries += 1
        elif event.kind == "prompt":
            s.prompt = f["message"]
        elif event.kind in ("confirmed", "unconfirmed"):
            s.prompt = None
        elif event.kind == "extraction":
            s.extraction[f["face"]] = f["state"]

    def _snapshot(self) -> Status:
        with self._status_lock:
            return replace(self.status, extraction=dict(self.status.extraction))

    def _set_extraction(self, face: str, what: str) -> None:
        self.events.publish("extraction", face=face, state=what)

    def _store_frame(self, cmd: Capture, image: np.ndarray, fields: dict[str, Any]) -> None:
        """The storage worker's sink: store a checked frame durably (its event counts it), then start its face's extraction."""
        self.stored.store_frame(
            cmd.face, cmd.pass_, cmd.pattern, image, depth_mm=cmd.depth_mm, stage_mm=self._stage_at.get(frame_key(cmd)), **fields
        )
        # A further depth's frames are extracted with the session (join_session_depths), not face by face.
        if cmd.depth_mm is None and self._face_complete(cmd.face) and self._extractor is not None:
            self._extractor.submit(cmd.face)

    # -- handlers ---------------------------------------------------------------------

    def _enter(self, state: State) -> None:
        if self.machine.state is not state:
            self.machine.transition(state)

    def _shown(self, cmd: Show) -> dict[str, np.ndarray | None]:
        """What every monitor shows for ``cmd`` (the frame code included), cached per shot.

        Each pattern is rendered once; without the frame code every face shows that same array.
        """
        key = (cmd.face, cmd.pattern)
        if key not in self._screens:
            if cmd.pattern not in self._patterns:
                self._patterns[cmd.pattern] = self.sequence.render(cmd.pattern)
            faces = [f.name for f in self.stored.session.faces]
            image = self._patterns[cmd.pattern]
            self._screens[key] = screens(self.sequence, faces, cmd.face, cmd.pattern, image=image)
        return self._screens[key]

    def _show(self, cmd: Show) -> None:
        if not self._retaking:
            self._sync(drain=False)  # retake failed frames now: the screen changes anyway
        displays = self._devices.displays
        if cmd.face not in displays:
            raise DeviceError(f"{cmd.face} monitor", "the plan shows on it, but the rig has no such display")
        shown = self._shown(cmd)
        code = backdrop_code(self.sequence, list(shown), cmd.face, cmd.pattern)
        for face, display in displays.items():
            image = shown.get(face)
            if image is not None and code is not None and face == self.stored.session.faces[0].name:
                display.show(image, code=code)  # in the margin: displays without one never see the keyword
            elif image is not None:
                display.show(image)
            elif self._lit is None or face in self._lit:
                display.blank()
        self._lit = {face for face, image in shown.items() if image is not None}
        self._shot = [cmd]

    def _settle(self, cmd: Settle) -> None:
        self._shot.append(cmd)
        if cmd.seconds > 0:
            self._wake.wait(cmd.seconds)  # a pause or an abort cuts it short

    def _capture(self, cmd: Capture) -> None:
        key = frame_key(cmd)
        self._enter(State.REFERENCE if cmd.pass_ == "reference" else State.OBJECT)
        if self._run_start is None:
            self._run_start = time.monotonic()
        self._shots[key] = list(self._shot)
        self._stage_at[key] = self._stage_mm  # where the stage was when this frame was exposed
        with self._status_lock:
            self.status.frame = "/".join(key)
        camera = self._devices.camera
        storage = self._storage
        while True:
            storage.wait_room()
            self._raise_fatal()
            attempt = self._attempts[key] = self._attempts.get(key, 0) + 1
            try:
                exposure = camera.trigger(timeout=self.timing.capture_timeout_s)
            except DeviceError as exc:
                self._retry_or_fail(cmd, exc)
                continue  # the pattern is still on screen: expose again
            storage.put(InFlight(cmd, exposure, attempt, time.monotonic()))
            if not self.pipeline and not storage.wait_idle():
                raise DeviceTimeout(camera.name, f"frame {'/'.join(key)} did not download in time")
            return

    def _retry_or_fail(self, cmd: Capture, exc: DeviceError) -> None:
        key = frame_key(cmd)
        attempts = self._attempts.get(key, 1)
        name = "/".join(key)
        if attempts > self.timing.retries:
            raise DeviceError(
                exc.device,
                f"frame {name} failed {attempts} time(s), the last: {exc.reason}. Check the camera "
                f"(cable, power, card); the session keeps every stored frame: `rigctl resume` takes it from {name}",
            ) from exc
        self.stored.record("retry", frame=name, attempt=attempts, error=str(exc))
        log.warning("retrying %s (attempt %d of %d): %s", name, attempts + 1, self.timing.retries + 1, exc)

    def _raise_fatal(self) -> None:
        storage = self._storage
        if storage is not None and storage.fatal is not None:
            exc = storage.fatal
            if isinstance(exc, EnvMatteError):
                raise exc
            raise SessionFormatError(
                f"storing a frame in {self.stored.root} failed: {type(exc).__name__}: {exc}; "
                "check the disk (space, permissions), then resume"
            ) from exc

    def _sync(self, *, drain: bool) -> None:
        """Retake frames whose download failed; with ``drain``, until every frame is stored."""
        storage = self._storage
        if storage is None:
            return
        while True:
            if drain and not storage.wait_idle():
                raise DeviceTimeout(self._devices.camera.name, "downloads did not finish in time")
            self._raise_fatal()
            failures = storage.take_failures()
            if not failures:
                return
            for item, exc in failures:
                self._retry_or_fail(item.command, exc)
                self._retake(item.command)
            if not drain:
                return

    def _retake(self, cmd: Capture) -> None:
        """Show a failed frame's pattern again and take it again, through :attr:`handlers` as the plan runs."""
        self.retaken.append(cmd)
        self._retaking = True  # the Show of a retake must not start retaking in turn
        try:
            for c in [*self._shots.get(frame_key(cmd), []), cmd]:
                self.handlers[type(c)](c)
        finally:
            self._retaking = False

    def _prompt(self, cmd: Prompt) -> None:
        self._sync(drain=True)  # every frame stored before the object moves
        if not cmd.object_present:
            self._enter(State.REFERENCE)
        button = self._devices.button if self._devices is not None else None
        confirmer = button or self.confirmations
        if confirmer is None:
            raise UsageError(
                "the profile has no button and no confirmation queue was given; add a button to the profile "
                "or run the session from rigctl, which asks on the terminal"
            )
        self.stored.record("prompt", message=cmd.message, object_present=cmd.object_present)
        start = time.monotonic()
        ok = confirmer.wait_confirm(cmd.message, object_present=cmd.object_present, timeout=self.timing.prompt_timeout_s)
        self._waited += time.monotonic() - start
        self.stored.record("confirmed" if ok else "unconfirmed", message=cmd.message)
        if not ok:
            self._check_requests()  # the prompt was given up for a pause or an abort
            raise _Interrupt(
                State.PAUSED,
                f"the operator did not confirm {cmd.message!r} within {self.timing.prompt_timeout_s:g} s",
            )
        if cmd.object_present:
            self._enter(State.OBJECT)

    def _move(self, cmd: Move) -> None:
        stage = self._devices.stage
        if stage is None:
            raise DeviceError(cmd.stage, "the plan moves the stage, but the rig has none")
        timeout = self.timing.capture_timeout_s
        # Every frame of this depth stored (and retaken) before the stage leaves it.
        self._sync(drain=True)
        if not self._homed:
            stage.home(timeout=timeout)
            self._homed = True
        stage.move_to(cmd.position_mm, timeout=timeout)
        self._stage_mm = float(stage.position())  # read back: stored with every frame taken here
        self.stored.record("moved", stage=cmd.stage, to_mm=cmd.position_mm, at_mm=self._stage_mm)


# -- entry points ---------------------------------------------------------------------


def start_session(profile: RigProfile, **kwargs: Any) -> SessionResult:
    """Capture a new session on ``profile``'s rig; see :class:`Engine` for the options."""
    return Engine(profile, **kwargs).run()


def resume_session(
    path: str | Path, *, profile: RigProfile | None = None, store: SessionStore | None = None, **kwargs: Any
) -> SessionResult:
    """Continue a paused, failed or interrupted session at its first missing frame.

    Parameters
    ----------
    path : path
        The session directory (or its name under the storage root of ``store``).
    profile : RigProfile, optional
        Instead of the profile stored with the session.
    """
    path = find_session(path, store.root if store else profile.storage.root if profile else None)
    store = store or SessionStore(path.parent)
    stored = store.open(path, profile=profile)
    return Engine(stored.profile, store=store, session=stored, **kwargs).run()
