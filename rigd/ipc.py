"""rigd's control socket: JSON requests over a unix domain socket, peers checked.

Wire format: one JSON object per line each way. A request is
``{"op": NAME, ...arguments}``; the reply is ``{"ok": true, "result": ...}``
or ``{"ok": false, "error": MESSAGE}``.

Access: the socket file is mode 0660 (owner and group), and every
connection's peer credentials (``SO_PEERCRED``) are checked as well: the
peer must be root, the daemon's own user, or a member of the rig group
(default ``rig``). File modes alone can be loosened by mistake; the kernel's
record of who is calling cannot.
"""

from __future__ import annotations

import grp
import json
import logging
import os
import pwd
import socket
import socketserver
import struct
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

from envmatte.errors import DaemonError, EnvMatteError

log = logging.getLogger(__name__)

#: Longest request line accepted, so a misbehaving client cannot exhaust memory.
MAX_REQUEST = 1 << 16


def default_socket_path() -> Path:
    """``$XDG_RUNTIME_DIR/rigd.sock``, or a per-user file in /tmp without one."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime:
        return Path(runtime) / "rigd.sock"
    return Path(f"/tmp/rigd-{os.getuid()}.sock")


@dataclass(frozen=True)
class Peer:
    pid: int
    uid: int
    gid: int


def peer_of(sock: socket.socket) -> Peer:
    """The kernel's record of who is at the other end of a unix socket."""
    raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    return Peer(*struct.unpack("3i", raw))


@dataclass(frozen=True)
class AccessPolicy:
    """Who may talk to the daemon: root, ``owner_uid``, or members of ``group``."""

    owner_uid: int
    group: str | None = "rig"

    def group_id(self) -> int | None:
        if self.group is None:
            return None
        try:
            return grp.getgrnam(self.group).gr_gid
        except KeyError:
            return None  # no such group on this machine: only the owner may connect

    def allows(self, peer: Peer) -> bool:
        if peer.uid in (0, self.owner_uid):
            return True
        gid = self.group_id()
        if gid is None:
            return False
        if peer.gid == gid:
            return True
        try:
            name = pwd.getpwuid(peer.uid).pw_name
        except KeyError:
            return False
        return gid in os.getgrouplist(name, peer.gid)


Handler = Callable[..., Any]


class ControlServer(socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
    """Serve ``handlers[op](**arguments)`` on a unix socket, one thread per connection."""

    daemon_threads = True

    def __init__(
        self,
        path: str | os.PathLike,
        handlers: Mapping[str, Handler],
        *,
        policy: AccessPolicy | None = None,
        mode: int = 0o660,
    ) -> None:
        self.path = Path(path)
        self.handlers = dict(handlers)
        self.policy = policy or AccessPolicy(owner_uid=os.getuid())
        _remove_stale_socket(self.path)
        # Create the socket file with no access at all, then open it to the
        # owner and group: never a moment with a wider mode.
        old = os.umask(0o777)
        try:
            super().__init__(str(self.path), _RequestHandler)
        finally:
            os.umask(old)
        os.chmod(self.path, mode)
        group = self.policy.group_id()
        if group is not None:
            try:
                os.chown(self.path, -1, group)
            except PermissionError:
                log.warning("cannot give %s to group %s; only its owner can connect", self.path, self.policy.group)

    def serve_in_thread(self) -> threading.Thread:
        thread = threading.Thread(target=self.serve_forever, name="rigd-control", daemon=True)
        thread.start()
        return thread

    def server_close(self) -> None:
        super().server_close()
        self.path.unlink(missing_ok=True)

    def dispatch(self, peer: Peer, request: Any) -> dict:
        if not self.policy.allows(peer):
            log.warning("refused a request from uid %d (pid %d)", peer.uid, peer.pid)
            return {"ok": False, "error": f"uid {peer.uid} may not control rigd: ask to be added to the '{self.policy.group}' group"}
        if not isinstance(request, dict) or not isinstance(request.get("op"), str):
            return {"ok": False, "error": "a request is a JSON object with an 'op' string"}
        arguments = {k: v for k, v in request.items() if k != "op"}
        handler = self.handlers.get(request["op"])
        if handler is None:
            return {"ok": False, "error": f"unknown request {request['op']!r}; known: {', '.join(sorted(self.handlers))}"}
        try:
            return {"ok": True, "result": handler(**arguments)}
        except EnvMatteError as exc:
            return {"ok": False, "error": str(exc)}
        except TypeError as exc:
            return {"ok": False, "error": f"bad arguments for {request['op']!r}: {exc}"}


class _RequestHandler(socketserver.StreamRequestHandler):
    server: ControlServer

    def handle(self) -> None:
        peer = peer_of(self.request)
        while True:
            line = self.rfile.readline(MAX_REQUEST + 1)
            if not line:
                return
            if len(line) > MAX_REQUEST:
                self._send({"ok": False, "error": f"request longer than {MAX_REQUEST} bytes"})
                return
            try:
                request = json.loads(line)
            except json.JSONDecodeError as exc:
                reply = {"ok": False, "error": f"not JSON: {exc}"}
            else:
                reply = self.server.dispatch(peer, request)
            self._send(reply)

    def _send(self, reply: dict) -> None:
        self.wfile.write(json.dumps(reply, default=str).encode() + b"\n")
        self.wfile.flush()


def _remove_stale_socket(path: Path) -> None:
    """Remove a socket file left by a dead daemon; refuse if one is alive."""
    if not path.exists():
        return
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(str(path))
    except (ConnectionRefusedError, FileNotFoundError):
        path.unlink(missing_ok=True)
    else:
        raise DaemonError(f"rigd is already running on {path}; stop it first (systemctl --user stop rigd)")
    finally:
        probe.close()


def request(path: str | os.PathLike, op: str, *, timeout: float = 10.0, **arguments: Any) -> Any:
    """Send one request to rigd and return its result.

    Raises
    ------
    DaemonError
        If no daemon listens at ``path``, access is refused, or it answers
        with an error.
    """
    path = Path(path)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout)
    try:
        try:
            sock.connect(str(path))
        except (FileNotFoundError, ConnectionRefusedError):
            raise DaemonError(f"rigd is not running (no socket at {path}); start it with: systemctl --user start rigd") from None
        except PermissionError:
            raise DaemonError(f"no permission to use {path}: ask to be added to the 'rig' group") from None
        sock.sendall(json.dumps({"op": op, **arguments}).encode() + b"\n")
        with sock.makefile("rb") as f:
            line = f.readline(MAX_REQUEST + 1)
    except socket.timeout:
        raise DaemonError(f"rigd did not answer {op!r} within {timeout:g} s") from None
    finally:
        sock.close()
    if not line:
        raise DaemonError(f"rigd closed the connection without answering {op!r}")
    reply = json.loads(line)
    if not reply.get("ok"):
        raise DaemonError(reply.get("error", "rigd refused the request"))
    return reply.get("result")
