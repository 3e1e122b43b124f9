"""``rigctl status``, ``confirm``, ``abort``, ``pause``, and running sessions through rigd when it is up.

Where a daemon listens on the control socket, ``rigctl start-session`` and
``rigctl resume`` hand the session to it and follow its progress; where none
runs, they run the same engine in-process (:mod:`rigd.cli_session`).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from envmatte.errors import DaemonError, EnvMatteError
from rigd.ipc import default_socket_path, request

#: How often a following rigctl asks the daemon for its status.
POLL_S = 0.2


def daemon_running(path: Path) -> bool:
    """True if a daemon answers at ``path``; False if none runs (a refusal still raises)."""
    if not path.exists():
        return False
    try:
        request(path, "status", timeout=5.0)
    except DaemonError as exc:
        if "not running" in str(exc):
            return False
        raise
    return True


def follow(path: Path) -> dict[str, Any]:
    """Show the daemon's session progress until it ends; return its result."""
    bar = tqdm(desc="capturing (rigd)", unit="frame", file=sys.stderr, dynamic_ncols=True)
    prompted = None
    try:
        while True:
            status = request(path, "status")
            bar.total = status["frames_total"] or None
            bar.n = status["frames_done"]
            bar.set_postfix_str(status["state"], refresh=True)
            if status["prompt"] and status["prompt"] != prompted:
                prompted = status["prompt"]
                tqdm.write(f"rigd asks: {prompted}  (confirm with `rigctl confirm`)", file=sys.stderr)
            if not status["running"] and "result" in status:
                return status["result"]
            time.sleep(POLL_S)
    finally:
        bar.close()


def finish(result: dict[str, Any]) -> None:
    """Print the daemon's session result like the in-process one, or raise its error."""
    if result["state"] == "done":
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
    raise EnvMatteError(result["error"] or f"session {result['session']} ended {result['state']}")


def _cmd_status(args: argparse.Namespace) -> None:
    status = request(args.socket, "status")
    print(status["line"] + (f" ({status['session']})" if status["session"] else ""))
    if status["prompt"]:
        print(f"waiting for the operator: {status['prompt']}  (rigctl confirm)")
    if "result" in status:
        r = status["result"]
        print(f"last session: {r['session']} {r['state']}" + (f": {r['error']}" if r["error"] else ""))


def _simple(op: str, **arguments: Any):
    def run(args: argparse.Namespace) -> None:
        result = request(args.socket, op, **{k: getattr(args, v) for k, v in arguments.items()})
        print(", ".join(f"{k}: {v}" for k, v in result.items()))

    return run


def add_socket_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--socket", type=Path, default=default_socket_path(), help=f"rigd's control socket (default {default_socket_path()})"
    )


def register(sub) -> None:
    """Add ``status``, ``confirm``, ``abort`` and ``pause`` to rigctl's subcommands."""
    status = sub.add_parser("status", help="what rigd is doing: state, frame n of N, rate, time left")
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
