"""The session store: session directories under a storage root, each with an append-only event log.

On top of :mod:`rigd.session` (frames and the manifest, written atomically)
a session captured by ``rigctl start-session`` holds::

    SESSION/
      manifest.json      frames and checksums (rewritten atomically per frame)
      events.jsonl       what happened, one JSON object a line, fsync'd per line
      profile.json       the rig profile it runs with, so ``rigctl resume`` needs nothing else
      .lock              held (flock) by the process capturing it
      matte.npz, composite-sky.png   when done

The event log is the session's history and the source of its state: state
changes, frames stored (with their checksum), retries, errors, reused
references, extraction. A line is written and fsync'd in one ``write``; a
crash can leave at most a torn last line, which readers skip and the next
writer cuts off (it was never acknowledged).

A frame is acknowledged (counted, reported) only after its PNG is fsync'd
and renamed, the manifest listing it is replaced, and its ``frame`` event
is fsync'd: so after a crash everything acknowledged is on disk.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import logging
import os
import re
import threading
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import numpy as np
from pydantic import ValidationError

from envmatte.atomic import atomic_write_text
from envmatte.errors import EnvMatteError, SessionFormatError, StateError, StorageError
from rigd.profile import RigProfile
from rigd.plan import depth_key
from rigd.session import MANIFEST, Frame, FrameEntry, Pass, Session, open_inside, read_inside, rig_faces
from rigd.states import ACTIVE, State

log = logging.getLogger(__name__)

EVENTS = "events.jsonl"
PROFILE = "profile.json"
LOCK = ".lock"
#: A profile is a few kB; the one stored with a session is checked against this before it is parsed.
MAX_PROFILE_BYTES = 1 << 20


# -- the event log --------------------------------------------------------------


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


class EventLog:
    """An append-only JSON-lines log, fsync'd per event.

    Parameters
    ----------
    path : Path or None
        The log file. None buffers events in memory until :meth:`attach`
        (a session's first transitions happen before its directory exists).
    """

    def __init__(self, path: Path | None = None) -> None:
        self._lock = threading.Lock()
        self._pending: list[dict[str, Any]] = []
        self.path: Path | None = None
        if path is not None:
            self.attach(path)

    def attach(self, path: Path) -> None:
        """Write to ``path`` from now on, starting with what was buffered."""
        with self._lock:
            self.path = Path(path)
            _cut_torn_tail(self.path)
            pending, self._pending = self._pending, []
            for event in pending:
                self._write(event)

    def append(self, kind: str, **fields: Any) -> dict[str, Any]:
        """Record one event (``t``: UTC time, ``kind``, then ``fields``); durable on return."""
        event = {"t": _now(), "kind": kind, **fields}
        with self._lock:
            if self.path is None:
                self._pending.append(event)
            else:
                self._write(event)
        return event

    def _write(self, event: dict[str, Any]) -> None:
        line = (json.dumps(event, default=str, separators=(",", ":")) + "\n").encode("utf-8")
        # One write() of the whole line: a crash tears at most this line.
        with storing(self.path):
            fd = open_inside(self.path.parent, self.path.name, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
            try:
                os.write(fd, line)
                os.fsync(fd)
            finally:
                os.close(fd)

    @staticmethod
    def read(path: Path) -> list[dict[str, Any]]:
        """Every complete event of a log; a torn (unterminated or unparsable) last line is skipped."""
        path = Path(path)
        try:
            data = read_inside(path.parent, path.name)
        except FileNotFoundError:
            return []
        events = []
        lines = data.split(b"\n")
        for i, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                event = json.loads(line)
                if not isinstance(event, dict):
                    raise ValueError("not an object")
                events.append(event)
            except (ValueError, RecursionError):  # not JSON, a 5000-digit number, nesting too deep
                if i < len(lines) - 1 and any(rest.strip() for rest in lines[i + 1 :]):
                    raise SessionFormatError(
                        f"{path}: line {i + 1} is not a JSON object but later lines are; the event log was edited "
                        "or damaged (move the line aside to resume)"
                    ) from None
        return events


@dataclass(frozen=True)
class Event:
    """One thing that happened in a run: what the event log records, and what its subscribers are told.

    Attributes
    ----------
    kind : str
        ``state``, ``frame``, ``retry``, ``prompt``, ``confirmed``, ... (docs/session-format.md).
    fields : mapping
        The event's own members (``old``/``new`` of a state, ``face``/``pass``/``pattern`` of a frame...).
    t : str
        UTC time, ISO 8601.
    logged : bool
        False for what only the subscribers see (progress that the log does not keep).
    """

    kind: str
    fields: Mapping[str, Any]
    t: str
    logged: bool = True


class EventStream(EventLog):
    """The one stream of a run's events: each written once to the session's log, then handed to every subscriber.

    Whatever records into the log (the engine, the store, the extraction)
    feeds the stream; :meth:`publish` adds events the log does not keep.
    Subscribers are called in order, from the thread that emitted, so keep
    them short.
    """

    def __init__(self, path: Path | None = None) -> None:
        super().__init__(path)
        self._subscribers: list[Callable[[Event], None]] = []

    def subscribe(self, subscriber: Callable[[Event], None]) -> None:
        self._subscribers.append(subscriber)

    def append(self, kind: str, **fields: Any) -> dict[str, Any]:
        record = super().append(kind, **fields)
        self._emit(Event(kind, fields, record["t"]))
        return record

    def publish(self, kind: str, **fields: Any) -> None:
        """An event for the subscribers only (not logged)."""
        self._emit(Event(kind, fields, _now(), logged=False))

    def _emit(self, event: Event) -> None:
        for subscriber in self._subscribers:
            subscriber(event)


@contextlib.contextmanager
def storing(where: Path) -> Iterator[None]:
    """Translate a failed write (a full disk, a read-only folder) into :class:`StorageError`."""
    try:
        yield
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise StorageError(
                f"no space left writing {exc.filename or where}; free space there (or set another storage.root) "
                "and resume: every stored frame is kept"
            ) from None
        raise StorageError(f"cannot write {exc.filename or where}: {exc.strerror or exc}") from exc


def _cut_torn_tail(path: Path) -> None:
    """Cut an unterminated last line off (a write torn by a crash), so the next line starts clean."""
    try:
        with os.fdopen(open_inside(path.parent, path.name, os.O_RDWR), "rb+") as f:
            data = f.read()
            if data and not data.endswith(b"\n"):
                f.truncate(data.rfind(b"\n") + 1)
                f.flush()
                os.fsync(f.fileno())
    except FileNotFoundError:
        pass


def last_state(events: list[dict[str, Any]]) -> State | None:
    """The state the last ``state`` event recorded, None if there is none."""
    for event in reversed(events):
        if event.get("kind") == "state":
            try:
                return State(event.get("new"))
            except (ValueError, TypeError):
                raise SessionFormatError(f"the event log records an unknown state {event.get('new')!r}") from None
    return None


# -- rig fingerprints ----------------------------------------------------------


def fingerprint(profile: RigProfile) -> str:
    """A hash of what a reference pass depends on: the monitors, the camera and the patterns.

    Two sessions with the same fingerprint photograph the same empty rig the
    same way, so one's reference pass may stand in for the other's
    (``storage.reuse_reference``). Timing, extraction and storage settings
    are left out; any change to a monitor, the camera (its settings
    included) or the patterns gives a new fingerprint. Which photometric
    calibration sessions use is left out: it changes no photograph, and a
    calibration is made for this fingerprint (:mod:`rigd.calibrations`).
    """
    data = profile.model_dump(
        mode="json",
        include={"monitors", "camera", "patterns"},
        exclude={"camera": {"calibration", "calibration_max_age_days"}},
    )
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


# -- one stored session --------------------------------------------------------


@dataclass(frozen=True)
class SessionSummary:
    """One line of ``rigctl sessions``."""

    name: str
    path: Path
    object: str
    state: str
    frames: int
    expected: int
    created: str
    running: bool


class StoredSession:
    """A session directory with its event log and profile, opened for capture or resume.

    Made by :meth:`SessionStore.create` or :meth:`SessionStore.open`.
    """

    def __init__(self, session: Session, events: EventLog, profile: RigProfile) -> None:
        self.session = session
        self.events = events
        self.profile = profile
        self._lock_fd: int | None = None

    @property
    def root(self) -> Path:
        return self.session.root

    @property
    def name(self) -> str:
        return self.session.root.name

    def stored(self) -> set[tuple]:
        """Keys (face, pass, pattern) of the frames stored so far, and (face, pass, pattern, depth) at further depths."""
        keys: set[tuple] = {(f.face, f.pass_, f.pattern) for f in self.session.manifest.frames}
        for depth in self.session.further_depths():
            other = self.session.at_depth(depth)
            if other is not None:
                keys |= {(f.face, f.pass_, f.pattern, depth_key(depth)) for f in other.manifest.frames}
        return keys

    def state(self) -> State | None:
        return last_state(EventLog.read(self.root / EVENTS))

    def read_events(self) -> list[dict[str, Any]]:
        return EventLog.read(self.root / EVENTS)

    def record(self, kind: str, **fields: Any) -> dict[str, Any]:
        return self.events.append(kind, **fields)

    def store_frame(
        self, face: str, pass_: Pass, pattern: str, image: np.ndarray, *, depth_mm: float | None = None,
        stage_mm: float | None = None, **fields: Any,
    ) -> FrameEntry:
        """Store a photograph durably (at a further depth in that depth's session), then log it; return only when all of that is on disk."""
        with storing(self.root):
            target = self.session if depth_mm is None else self.session.at_depth(depth_mm, create=True)
            entry = target.add_frame(face, pass_, pattern, image, stage_mm=stage_mm)
        where = {} if depth_mm is None else {"depth_mm": depth_mm}
        if stage_mm is not None:
            where["stage_mm"] = stage_mm
        self.events.append(
            "frame", face=face, **{"pass": pass_}, pattern=pattern, path=entry.path, sha256=entry.sha256, **where, **fields
        )
        return entry

    # -- exclusive access --------------------------------------------------------

    def lock(self) -> None:
        """Take the session's lock for this process and open its event log for writing.

        The kernel drops an ``flock`` when its process dies, so a session
        killed with SIGKILL is free to resume at once. Idempotent.

        Raises
        ------
        StateError
            If another process is capturing this session.
        """
        if self._lock_fd is None:
            self._lock_fd = _acquire(self.root)
        if self.events.path is None:
            # Only the lock holder may cut a torn line off the log's end.
            self.events.attach(self.root / EVENTS)

    def unlock(self) -> None:
        if self._lock_fd is not None:
            fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            os.close(self._lock_fd)
            self._lock_fd = None

    def remove_temporaries(self) -> list[str]:
        """Delete temporary files a killed writer left (``.NAME.XXXX.tmp``); their frames were never listed."""
        removed = []
        for path in self.root.rglob(".*.tmp"):
            path.unlink(missing_ok=True)
            removed.append(str(path.relative_to(self.root)))
        return removed

    # -- reusing a reference pass ------------------------------------------------

    def reuse_reference(self, source: "StoredSession") -> dict[str, Any]:
        """Link (or copy) every reference frame of ``source`` into this session.

        Each frame's bytes are checked against ``source``'s checksum first, so
        a damaged reference is never spread. Recorded in the manifest's
        ``rig.reference`` and as a ``reference_reused`` event.

        Returns
        -------
        dict
            ``{"session", "frames", "method"}`` (method ``link`` or ``copy``).
        """
        methods = set()
        count = 0
        for face, pass_, pattern in self.session.expected_frames():
            if pass_ != "reference" or self.session.has_frame(face, pass_, pattern):
                continue
            entry = next(
                (f for f in source.session.manifest.frames if (f.face, f.pass_, f.pattern) == (face, pass_, pattern)),
                None,
            )
            if entry is None:
                raise SessionFormatError(f"session {source.root} has no reference frame {face}/{pattern} to reuse")
            methods.add(self.session.link_frame(face, pass_, pattern, source.session, entry.sha256))
            count += 1
        info = {"session": source.name, "path": str(source.root), "frames": count, "method": "/".join(sorted(methods))}
        self.session.update_rig(reference=info)
        self.events.append("reference_reused", **info)
        return info


# -- the store of sessions -----------------------------------------------------


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "session"


def _claim(directory: Path) -> Path:
    """``directory``, created, for a new session; refused if it holds one already."""
    if (directory / MANIFEST).exists():
        raise SessionFormatError(f"{directory} already holds a session; choose a new directory (nothing was overwritten)")
    directory.mkdir(parents=True, exist_ok=True)
    return directory


class SessionStore:
    """The sessions under one storage root (``storage.root`` of a profile).

    Parameters
    ----------
    root : path
        Created on first use.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)

    def new_directory(self, object_name: str) -> Path:
        """A fresh, empty directory ``YYYYmmdd-HHMMSS-OBJECT[-n]`` under the root."""
        self.root.mkdir(parents=True, exist_ok=True)
        stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
        base = f"{stamp}-{_slug(object_name)}"
        for n in range(1, 1000):
            path = self.root / (base if n == 1 else f"{base}-{n}")
            try:
                path.mkdir()
            except FileExistsError:
                continue
            return path
        raise SessionFormatError(f"{self.root} holds 999 sessions named {base}; choose another storage root")

    def create(
        self,
        profile: RigProfile,
        *,
        object_name: str,
        sequence,
        response,
        events: EventLog,
        frame: Frame = "texture",
        rig: dict[str, Any] | None = None,
        directory: Path | None = None,
    ) -> StoredSession:
        """A new session for ``profile``: its directory, manifest, profile copy and event log; locked.

        ``events`` may hold buffered events (the transitions before the
        directory existed); they are written first. ``directory`` is the
        session's directory instead of a fresh one under the root.
        """
        root = self.new_directory(object_name) if directory is None else _claim(directory)
        fd = _acquire(root)  # before anything is in it: no reader ever sees it unlocked and half made
        faces = rig_faces([m.role for m in profile.monitors])
        atomic_write_text(root / PROFILE, profile.model_dump_json(indent=2) + "\n")
        session = Session.create(
            root,
            sequence=sequence,
            faces=faces,
            response=response,
            frame=frame,
            frame_files=profile.storage.frame_files,
            rig={
                "kind": profile.camera.driver,
                "profile": profile.name,
                "object": object_name,
                "fingerprint": fingerprint(profile),
                **(rig or {}),
            },
        )
        stored = StoredSession(session, events, profile)
        stored._lock_fd = fd
        events.attach(root / EVENTS)
        events.append("created", session=root.name, object=object_name, fingerprint=fingerprint(profile))
        return stored

    def open(self, path: str | os.PathLike, *, profile: RigProfile | None = None) -> StoredSession:
        """Reopen a stored session (its own ``profile.json`` unless ``profile`` is given).

        Raises
        ------
        SessionFormatError
            If it is not a session directory, or has no profile to run with.
        """
        path = find_session(path, self.root)
        session = Session.open(path)
        if profile is None:
            profile = load_session_profile(path)
        # The log is attached (for writing) only under the session's lock.
        return StoredSession(session, EventLog(), profile)

    def sessions(self) -> list[SessionSummary]:
        """Every session under the root, oldest first; directories that are not sessions are left out."""
        out = []
        if not self.root.is_dir():
            return out
        for path in sorted(p for p in self.root.iterdir() if p.is_dir()):
            try:
                session = Session.open(path)
            except EnvMatteError:
                continue
            events = EventLog.read(path / EVENTS)
            state = last_state(events)
            running = is_locked(path)
            label = "unknown" if state is None else state.value
            if state in ACTIVE and not running:
                label += " (interrupted)"
            elif running:
                label += " (running)"
            out.append(
                SessionSummary(
                    name=path.name,
                    path=path,
                    object=str(session.manifest.rig.get("object", "")),
                    state=label,
                    frames=len(session.manifest.frames),
                    expected=sum(1 for _ in session.expected_frames()),
                    created=session.manifest.created,
                    running=running,
                )
            )
        return out

    def reference_source(self, fp: str, *, exclude: Path | None = None) -> StoredSession | None:
        """The newest session that is done, with fingerprint ``fp`` and every reference frame intact."""
        best = None
        for summary in self.sessions():
            if summary.state != State.DONE.value or (exclude is not None and summary.path == exclude):
                continue
            try:
                candidate = self.open(summary.path)
            except EnvMatteError:
                continue
            if candidate.session.manifest.rig.get("fingerprint") != fp:
                continue
            key = (summary.created, summary.name)
            if best is None or key > best[0]:
                best = (key, candidate)
        return None if best is None else best[1]


def find_session(name: str | os.PathLike, root: str | os.PathLike | None = None) -> Path:
    """The session directory ``name`` names: itself if it holds a manifest, else ``root / name``.

    The one resolution of a session given on a command line or in a request
    (a path, or a name under the profile's storage ``root``).

    Raises
    ------
    SessionFormatError
        If neither is a session directory.
    """
    path = Path(name)
    if (path / MANIFEST).exists():
        return path
    if root is not None and (Path(root) / path / MANIFEST).exists():
        return Path(root) / path
    under = f" nor a session under {root}" if root is not None else ""
    raise SessionFormatError(f"no session {str(name)!r}: not a session directory ({MANIFEST} is missing){under}")


def session_under(path: str | os.PathLike, roots: list[Path]) -> Path:
    """``path`` resolved, if it is a session directory directly under one of the storage ``roots``.

    What a client asks the daemon to work on must lie where the daemon's
    profile keeps sessions: resolved first, so neither ``..`` nor a link
    leads elsewhere.

    Raises
    ------
    SessionFormatError
        If it lies anywhere else.
    """
    real = Path(os.path.realpath(path))
    for root in roots:
        if real.parent == Path(os.path.realpath(root)):
            return real
    where = ", ".join(str(Path(r).resolve()) for r in roots)
    raise SessionFormatError(f"{path} is not a session under this rig's storage root ({where}); rigd works only there")


def load_session_profile(path: Path) -> RigProfile:
    """The profile a session was captured with (``profile.json``)."""
    try:
        text = read_inside(Path(path), PROFILE, limit=MAX_PROFILE_BYTES).decode("utf-8")
    except FileNotFoundError:
        raise SessionFormatError(
            f"{path} has no {PROFILE}: it was not captured by rigctl start-session; pass --profile to resume it"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SessionFormatError(f"{Path(path) / PROFILE} cannot be read: {getattr(exc, 'strerror', None) or exc}") from exc
    try:
        return RigProfile.model_validate_json(text)
    except ValidationError as exc:
        first = exc.errors(include_url=False, include_input=False)[0]
        where = ".".join(str(p) for p in first["loc"]) or "(top level)"
        raise SessionFormatError(
            f"{Path(path) / PROFILE} does not validate as a rig profile: {where}: {first['msg']}"
            + (f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else "")
        ) from None


def _acquire(root: Path) -> int:
    """An fd holding ``root/.lock`` exclusively (with this pid written in it)."""
    fd = open_inside(Path(root), LOCK, os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "another process"
        os.close(fd)
        raise StateError(
            f"session {root} is being captured by process {holder}; wait for it to end "
            "(or stop that process) before resuming"
        ) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, str(os.getpid()).encode(), 0)
    return fd


def is_locked(path: Path) -> bool:
    """True if a live process holds the session's lock."""
    try:
        fd = open_inside(Path(path), LOCK, os.O_RDWR)
    except (FileNotFoundError, SessionFormatError):
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


@contextlib.contextmanager
def locked(stored: StoredSession) -> Iterator[StoredSession]:
    """Hold ``stored``'s lock for the block."""
    stored.lock()
    try:
        yield stored
    finally:
        stored.unlock()
