"""``rigctl start-session``, ``rigctl resume`` and ``rigctl sessions``: capture sessions from the command line.

Where rigd answers on its control socket the session runs in the daemon
and this process follows it; otherwise the engine runs in this process, and
a profile without a button asks the operator on the terminal (Enter confirms).
"""

from __future__ import annotations

import argparse
import json
import select
import sys
from dataclasses import asdict
from pathlib import Path

from rigd.cli_daemon import add_json_option, add_socket_option, daemon_running, endpoint, finish, follow
from rigd.cli_progress import Progress
from rigd.engine import Confirmations, SessionResult, Status, dry_run, full_plan, plan_summary
from rigd.plan import describe
from rigd.store import Event


def _profile(path: str | None):
    from rigd.profile import checked_profile

    return checked_profile(path or None)


class TerminalConfirmations(Confirmations):
    """Prompts on stderr, confirmed by pressing Enter on stdin (within the prompt timeout)."""

    def wait_confirm(self, message: str, *, object_present: bool, timeout: float) -> bool:
        print(f"\n{message} Press Enter when done.", file=sys.stderr, flush=True)
        try:
            ready, _, _ = select.select([sys.stdin], [], [], timeout)
        except (OSError, ValueError):  # no terminal (stdin closed or not selectable)
            return False
        if not ready:
            return False
        return sys.stdin.readline() != ""  # "" is end of file: nobody there


class _Bar:
    """A subscriber of the engine's events (called from its threads), drawn as rigctl's progress.

    Retries and warnings get a line of their own, above the bar.
    """

    def __init__(self) -> None:
        self._progress = Progress("capturing", "frame")

    def __call__(self, event: Event, status: Status) -> None:
        if event.kind in ("retry", "warning"):
            frame = event.fields.get("frame")
            self._progress.write(f"rigctl: {event.kind}{f' of {frame}' if frame else ''}: {event.fields.get('error')}")
        state = str(status.state)
        note = ""
        if status.prompt:
            note = ": waiting for the operator"
        elif status.time_left() is not None:
            note = f", {status.time_left():.0f} s left"
        faces = [f for f, s in status.extraction.items() if s == "done"]
        if faces:
            state += f"; extracted {','.join(faces)}"
        self._progress.update(status.frames_done, status.frames_total, state=state, note=note)

    def close(self) -> None:
        self._progress.close()


def _print_plan(plan, args: argparse.Namespace, head: str) -> None:
    if args.json:
        print(json.dumps({"dry_run": True, "what": head, "commands": [describe(c) for c in plan], "summary": plan_summary(plan)}))
        return
    print(head)
    width = len(str(len(plan)))
    for i, command in enumerate(plan, 1):
        print(f"{i:>{width}}  {describe(command)}")
    print(f"\n{len(plan)} commands: {plan_summary(plan)}")


def _finish(result: SessionResult, args: argparse.Namespace) -> None:
    """Print where everything is, or raise the error that stopped the session."""
    finish(result.to_dict(), as_json=args.json, error=result.error)


def _run(engine_call, confirmations, **kwargs) -> SessionResult:
    bar = _Bar()
    try:
        return engine_call(subscribers=[bar], confirmations=confirmations, **kwargs)
    finally:
        bar.close()


def _cmd_start(args: argparse.Namespace) -> None:
    from rigd.engine import start_session

    profile = _profile(args.profile)
    if args.dry_run:
        plan = dry_run(profile)
        skipped = len(full_plan(profile)) - len(plan)
        head = f"dry run of a session on rig {profile.name!r} (nothing is opened or written)"
        if skipped:
            head += f"\n(the reference pass of an earlier session is reused: {skipped} commands fewer)"
        _print_plan(plan, args, head)
        return
    daemon = endpoint(args, profile)
    if daemon_running(daemon):
        daemon.request("start_session", profile=_absolute(args.profile), object=args.object)
        finish(follow(daemon), as_json=args.json)
        return
    confirmations = TerminalConfirmations() if profile.button is None else None
    result = _run(start_session, confirmations, profile=profile, object_name=args.object)
    _finish(result, args)


def _absolute(path: str | None) -> str | None:
    """The daemon runs elsewhere: give it paths it can resolve."""
    return str(Path(path).resolve()) if path else None


def _session_path(name: str, profile_path: str | None) -> Path:
    from rigd.store import find_session

    return find_session(name, Path(_profile(profile_path).storage.root))


def _cmd_resume(args: argparse.Namespace) -> None:
    from rigd.engine import resume_session
    from rigd.store import SessionStore

    path = _session_path(args.session, args.profile)
    if args.dry_run:
        store = SessionStore(path.parent)
        stored = store.open(path)
        plan = dry_run(stored.profile, session=stored)
        _print_plan(plan, args, f"dry run of resuming {path}: {len(stored.stored())} frames stored")
        return
    from rigd.store import load_session_profile

    daemon = endpoint(args, _profile(args.profile) if args.profile else None)
    if daemon_running(daemon):
        daemon.request("resume", session=str(path.resolve()))
        finish(follow(daemon), as_json=args.json)
        return
    profile = load_session_profile(path)
    confirmations = TerminalConfirmations() if profile.button is None else None
    result = _run(resume_session, confirmations, path=path)
    _finish(result, args)


def _cmd_sessions(args: argparse.Namespace) -> None:
    from rigd.store import SessionStore

    profile = _profile(args.profile)
    store = SessionStore(profile.storage.root)
    rows = store.sessions()
    if args.json:
        print(json.dumps({"root": str(store.root), "sessions": [{**asdict(r), "path": str(r.path)} for r in rows]}))
        return
    if not rows:
        print(f"no sessions under {store.root}")
        return
    head = ("session", "object", "state", "frames", "created")
    table = [head] + [(r.name, r.object, r.state, f"{r.frames}/{r.expected}", r.created) for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(head))]
    for row in table:
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())


def _capture_command(sub, name: str, help: str, func, arguments: dict[str, str], dry_run: str) -> None:
    """A command that runs a session: its own ``arguments`` (flag -> help), then ``--dry-run``, ``--socket``, ``--json``."""
    parser = sub.add_parser(name, help=help)
    for flag, text in arguments.items():
        parser.add_argument(flag, help=text)
    parser.add_argument("--dry-run", action="store_true", help=dry_run)
    add_socket_option(parser)
    add_json_option(parser)
    parser.set_defaults(func=func)


def register(sub) -> None:
    """Add ``start-session``, ``resume`` and ``sessions`` to rigctl's subcommands."""
    _capture_command(
        sub, "start-session", "capture a session on the rig (through rigd if it runs, else in this process)", _cmd_start,
        {
            "--profile": "rig profile (YAML); default: the embedded virtual rig",
            "--object": "what is photographed, for the session's name and manifest",
        },
        "list the commands the session would run, and exit",
    )
    _capture_command(
        sub, "resume", "continue a paused, failed or interrupted session", _cmd_resume,
        {
            "session": "session directory, or its name under the profile's storage root",
            "--profile": "where to look for a session given by name (its storage root)",
        },
        "list the commands still to run, and exit",
    )

    sessions = sub.add_parser("sessions", help="list the sessions under the profile's storage root")
    sessions.add_argument("--profile", help="rig profile (YAML); default: the embedded virtual rig")
    add_json_option(sessions)
    sessions.set_defaults(func=_cmd_sessions)
