"""``rigctl status``, ``confirm``, ``abort``, ``pause``, and running sessions through rigd when it is up.

Where a daemon listens on the control socket, ``rigctl start-session`` and
``rigctl resume`` hand the session to it and follow its progress; where none
runs, they run the same engine in-process (:mod:`rigd.cli_session`).

Every way of failing to reach the daemon (none running, a listener of
another user, a refusal, no answer, a garbled answer) is a
:class:`~envmatte.errors.DaemonError` that rigctl prints as one line.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from envmatte.errors import DaemonNotRunning, DaemonProtocolError, EnvMatteError
from rigd.cli_progress import Progress
from rigd.ipc import DEFAULT_DAEMON_USER, client_socket_path, request

#: How often a following rigctl asks the daemon for its status.
POLL_S = 0.2
#: What every ``status`` reply has; a reply without them is not from a rigd this rigctl knows.
STATUS_KEYS = ("state", "line", "session", "prompt", "running", "frames_done", "frames_total")
RESULT_KEYS = ("state", "session", "matte", "composite", "error", "resumable")


@dataclass(frozen=True)
class Endpoint:
    """Where rigd should listen, and the account besides root and this user that may serve it."""

    path: Path
    user: str | None = DEFAULT_DAEMON_USER

    def request(self, op: str, **arguments: Any) -> Any:
        return request(self.path, op, daemon_user=self.user, **arguments)

    def status(self) -> dict[str, Any]:
        status = self.request("status")
        result = status.get("result", {}) if isinstance(status, dict) else None
        if (
            not isinstance(status, dict) or any(key not in status for key in STATUS_KEYS)
            or not isinstance(result, dict) or (result and any(key not in result for key in RESULT_KEYS))
        ):
            raise DaemonProtocolError(f"rigd at {self.path} answered 'status' with {str(status)[:80]!r}, not a status")
        return status


def endpoint(args: argparse.Namespace, profile=None) -> Endpoint:
    """``--socket``, else the profile's ``daemon.socket``, else the user's own or the system daemon's socket."""
    settings = profile.daemon if profile is not None else None
    path = args.socket or (settings.socket if settings else None) or client_socket_path()
    return Endpoint(Path(path), settings.user if settings else DEFAULT_DAEMON_USER)


def daemon_running(daemon: Endpoint) -> bool:
    """True if a daemon answers; False if none runs (a refusal or an impostor still raises)."""
    if not daemon.path.exists():
        return False
    try:
        daemon.request("status", timeout=5.0)
    except DaemonNotRunning:
        return False
    return True


def follow(daemon: Endpoint) -> dict[str, Any]:
    """Show the daemon's session progress until it ends; return its result."""
    prompted = None
    with Progress("capturing (rigd)", "frame") as progress:
        while True:
            status = daemon.status()
            progress.update(status["frames_done"], status["frames_total"], state=status["state"])
            if status["prompt"] and status["prompt"] != prompted:
                prompted = status["prompt"]
                progress.write(f"rigd asks: {prompted}  (confirm with `rigctl confirm`)")
            if not status["running"] and "result" in status:
                return status["result"]
            time.sleep(POLL_S)


def finish(result: dict[str, Any], *, as_json: bool = False, error: EnvMatteError | None = None) -> None:
    """Print a session's result (rigd's, or the in-process one's), or raise its error.

    With ``as_json`` the result is one JSON object on stdout whatever the
    outcome; a session that did not finish still raises (rigctl exits 1).
    """
    if as_json:
        print(json.dumps(result))
    if result["state"] == "done":
        if not as_json:
            print(f"session:   {result['session']}")
            print(f"matte:     {result['matte']}")
            print(f"composite: {result['composite']}")
        return
    if result["resumable"]:
        print(
            f"rigctl: session {result['session']} is {result['state']}; "
            f"every stored frame is kept: `rigctl resume {result['session']}` continues it",
            file=sys.stderr,
        )
    raise error or EnvMatteError(result["error"] or f"session {result['session']} ended {result['state']}")


def _cmd_status(args: argparse.Namespace) -> None:
    status = endpoint(args).status()
    if args.json:
        print(json.dumps(status))
        return
    print(status["line"] + (f" ({status['session']})" if status["session"] else ""))
    if status["prompt"]:
        print(f"waiting for the operator: {status['prompt']}  (rigctl confirm)")
    if "result" in status:
        r = status["result"]
        print(f"last session: {r['session']} {r['state']}" + (f": {r['error']}" if r["error"] else ""))


def _simple(op: str, **arguments: Any):
    def run(args: argparse.Namespace) -> None:
        daemon = endpoint(args)
        result = daemon.request(op, **{k: getattr(args, v) for k, v in arguments.items()})
        if not isinstance(result, dict):
            raise DaemonProtocolError(f"rigd at {daemon.path} answered {op!r} with {str(result)[:80]!r}")
        print(", ".join(f"{k}: {v}" for k, v in result.items()))

    return run


def add_socket_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--socket", type=Path,
        help="rigd's control socket (default $XDG_RUNTIME_DIR/rigd/rigd.sock if your own rigd runs, else /run/rigd/rigd.sock)",
    )


def add_json_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout (for scripts), nothing else there")


def register(sub) -> None:
    """Add ``status``, ``confirm``, ``abort`` and ``pause`` to rigctl's subcommands."""
    status = sub.add_parser("status", help="what rigd is doing: state, frame n of N, rate, time left")
    add_json_option(status)
    status.set_defaults(func=_cmd_status)
    confirm = sub.add_parser("confirm", help="confirm the operator step rigd is waiting for")
    confirm.add_argument("--no", dest="ok", action="store_false", help="decline instead (the session pauses)")
    confirm.set_defaults(func=_simple("confirm", ok="ok"))
    abort = sub.add_parser("abort", help="abort the running session (stored frames are kept)")
    abort.set_defaults(func=_simple("abort"))
    pause = sub.add_parser("pause", help="pause the running session after the current frame (resumable)")
    pause.set_defaults(func=_simple("pause"))
    for parser in (status, confirm, abort, pause):
        add_socket_option(parser)
