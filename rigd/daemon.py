"""``rigd``: the capture daemon.

It owns the rig's devices for one session at a time, runs the capture engine
in a worker thread, and answers ``rigctl`` over its control socket
(:mod:`rigd.ipc`). Clients cannot take the capture's descriptors: the soft
limit on open files is raised to the hard limit at start and the client cap
stays far below it (:func:`reserve_descriptors`). Under systemd it reports
readiness and pings the watchdog from its main loop while that loop and the
control socket are alive (:mod:`rigd.notify`). SIGTERM pauses a running
session (resumable) and exits.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import os
import resource
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

from envmatte.errors import EnvMatteError, StateError, UsageError
from rigd.engine import Confirmations, Engine, SessionResult, Status
from rigd.ipc import MAX_CLIENTS, AccessPolicy, ControlServer, daemon_socket_path
from rigd.notify import notify, watchdog_interval
from rigd.profile import RigProfile, checked_profile
from rigd.states import State
from rigd.store import Event, SessionStore, find_session, session_under

log = logging.getLogger("rigd")

#: Longest rigd answers a pause or an abort in, having waited for it to take effect; below rigctl's 10 s.
ACK_TIMEOUT_S = 8.0
#: Descriptors kept for the capture (frames being written, devices, pattern windows, extraction workers).
CAPTURE_DESCRIPTORS = 512


def reserve_descriptors(max_clients: int = MAX_CLIENTS, *, reserve: int = CAPTURE_DESCRIPTORS) -> int:
    """Raise the open-file soft limit to the hard limit; return a client cap that leaves ``reserve`` descriptors free.

    A storm of clients then meets the cap and is refused, and never the
    capture meets ``EMFILE`` while writing a frame.
    """
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard != soft:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
            soft = hard
        except (ValueError, OSError) as exc:  # an infinite hard limit the kernel caps lower
            log.warning("cannot raise the open-file limit from %d to %d: %s", soft, hard, exc)
    if soft == resource.RLIM_INFINITY:
        return max_clients
    cap = min(max_clients, soft - reserve)
    if cap < max_clients:
        log.warning(
            "only %d open files allowed (LimitNOFILE=): at most %d control clients, %d files kept for the capture",
            soft, max(cap, 1), reserve,
        )
    return max(cap, 1)


def status_dict(status: Status) -> dict[str, Any]:
    """A :class:`Status` as plain JSON-able data."""
    out = dataclasses.asdict(status)
    out["state"] = str(status.state)
    out["line"] = status.line()
    return out


class Daemon:
    """One rig, at most one session at a time, controlled by request handlers.

    Parameters
    ----------
    profile : RigProfile
        The rig; ``start_session`` may name another profile file.
    """

    #: Requests that read files or build an engine: served off the control loop, so ``status`` stays quick.
    BACKGROUND = ("start_session", "resume", "sessions", "pause", "abort")

    def __init__(self, profile: RigProfile) -> None:
        self.profile = profile
        self.confirmations = Confirmations()
        self._lock = threading.Lock()
        self._engine: Engine | None = None
        self._thread: threading.Thread | None = None
        self._status = Status()
        self._last: SessionResult | None = None

    @property
    def handlers(self) -> dict[str, Callable[..., Any]]:
        return {
            "status": self.status,
            "start_session": self.start_session,
            "resume": self.resume,
            "confirm": self.confirm,
            "abort": self.abort,
            "pause": self.pause,
            "sessions": self.sessions,
        }

    # -- requests ------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        with self._lock:
            out = status_dict(self._status)
            out["running"] = self._running()
            out["prompt"] = out["prompt"] or self.confirmations.pending
            if self._last is not None and not out["running"]:
                out["result"] = self._last.to_dict()
        return out

    def start_session(self, profile: str | None = None, object: str | None = None) -> dict[str, Any]:
        rig = checked_profile(profile) if profile else self.profile
        return self._launch(lambda: Engine(rig, object_name=object, **self._engine_options()))

    def resume(self, session: str) -> dict[str, Any]:
        root = Path(self.profile.storage.root)
        path = session_under(find_session(session, root), [root])
        store = SessionStore(path.parent)
        stored = store.open(path)
        return self._launch(lambda: Engine(stored.profile, store=store, session=stored, **self._engine_options()))

    def confirm(self, ok: bool = True) -> dict[str, Any]:
        if not self._running():
            raise UsageError("no session is running: nothing to confirm")
        self.confirmations.confirm(ok)
        return {"confirmed": bool(ok)}

    def abort(self) -> dict[str, Any]:
        return self._request("request_abort")

    def pause(self) -> dict[str, Any]:
        return self._request("request_pause")

    def sessions(self) -> list[dict[str, Any]]:
        return [dataclasses.asdict(row) for row in SessionStore(self.profile.storage.root).sessions()]

    # -- the engine's thread ---------------------------------------------------

    def _engine_options(self) -> dict[str, Any]:
        return {"confirmations": self.confirmations, "subscribers": [self._follow]}

    def _running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _launch(self, make: Callable[[], Engine]) -> dict[str, Any]:
        with self._lock:
            if self._running():
                raise UsageError(f"a session is already running ({self._status.session}); abort it or wait")
            engine = make()
            self._engine, self._last, self._status = engine, None, Status()
            self._thread = threading.Thread(target=self._run, args=(engine,), name="rigd-engine", daemon=True)
            self._thread.start()
        return {"started": True}

    def _run(self, engine: Engine) -> None:
        try:
            result = engine.run()
        except EnvMatteError as exc:  # the engine reports its own failures; this is a last resort
            log.error("session ended with an error: %s", exc)
            result = SessionResult(state=State.FAILED, session=None, error=exc)
        with self._lock:
            self._last = result
            self._status = result.status
        log.info("session %s ended: %s", result.session, result.state)

    def _follow(self, event: Event, status: Status) -> None:
        """A subscriber of the engine's events: what ``status`` answers."""
        with self._lock:
            self._status = status

    def _request(self, method: str) -> dict[str, Any]:
        """Ask the engine to pause or abort, and answer once it has (a StateError, and rigctl exits 1, if not)."""
        with self._lock:
            engine, thread = (self._engine, self._thread) if self._running() else (None, None)
        if engine is None:
            raise UsageError(f"no session is running: nothing to {method.removeprefix('request_')}")
        deadline = time.monotonic() + ACK_TIMEOUT_S
        state = getattr(engine, method)().wait(ACK_TIMEOUT_S)
        thread.join(max(deadline - time.monotonic(), 0.1))  # the result filed: a status right after this shows it
        with self._lock:
            session = self._status.session
        return {"state": str(state), "session": session}

    def stop(self, timeout: float = 30.0) -> None:
        """Pause a running session (resumable) and wait for the engine to let go of the devices."""
        with self._lock:
            engine, thread = self._engine, self._thread
        if thread is not None and thread.is_alive() and engine is not None:
            with contextlib.suppress(StateError):  # extracting: nothing left to pause, let it finish
                engine.request_pause("rigd is stopping")
            thread.join(timeout)


def serve(daemon: Daemon, socket_path: Path, *, group: str | None = "rig", stop: threading.Event | None = None) -> None:
    """Serve ``daemon`` on ``socket_path`` until ``stop`` is set (SIGTERM/SIGINT set it)."""
    stop = stop or threading.Event()
    clients = reserve_descriptors()
    server = ControlServer(
        socket_path, daemon.handlers, policy=AccessPolicy(owner_uid=os.getuid(), group=group),
        background=Daemon.BACKGROUND, max_clients=clients,
    )
    control = server.serve_in_thread()
    log.info("listening on %s (at most %d clients at once)", socket_path, clients)
    notify("READY=1", f"STATUS=idle, listening on {socket_path}")
    interval = watchdog_interval()
    try:
        while not stop.wait(min(interval or 1.0, 1.0)):
            if not control.is_alive():
                log.error("the control socket's thread died; no more watchdog pings")
                break
            if interval is not None:
                notify("WATCHDOG=1", f"STATUS={daemon.status()['line']}")
    finally:
        notify("STOPPING=1")
        daemon.stop()
        server.shutdown()
        server.server_close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rigd", description="The environment-matting capture daemon.")
    parser.add_argument("--profile", help="rig profile (YAML); default: the embedded virtual rig")
    parser.add_argument(
        "--socket", type=Path,
        help="control socket (default: the profile's daemon.socket, else $RUNTIME_DIRECTORY/rigd.sock under systemd, "
        "else $XDG_RUNTIME_DIR/rigd/rigd.sock)",
    )
    parser.add_argument("--group", help="group whose members may control rigd (default: the profile's daemon.group, rig)")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(name)s: %(message)s")
    try:
        profile = checked_profile(args.profile or None)
        socket_path = args.socket or profile.daemon.socket or daemon_socket_path()
        group = args.group if args.group is not None else profile.daemon.group
        stop = threading.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
        serve(Daemon(profile), socket_path, group=group, stop=stop)
    except EnvMatteError as exc:
        print(f"rigd: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
