"""rigd's control socket: JSON requests over a unix domain socket, both ends checked.

Wire format: one JSON object per line each way. A request is
``{"op": NAME, ...arguments}``; the reply is ``{"ok": true, "result": ...}``
or ``{"ok": false, "error": MESSAGE}`` (with ``"refused": true`` when the
daemon turns the connection away before reading anything).

Where the socket lives (:func:`daemon_socket_path`): in a directory the
daemon owns and the rig group may enter, never a guessable name in a shared
directory such as /tmp (where anyone could create it first). The daemon
refuses a directory owned by another user or writable by group or others
(:func:`prepare_socket_dir`).

The daemon checks its peers: the socket file is mode 0660 (owner and
group), and every connection's peer credentials (``SO_PEERCRED``) are
checked on accept, before a byte is read: the peer must be root, the
daemon's own user, or a member of the rig group (default ``rig``). File
modes alone can be loosened by mistake; the kernel's record of who is
calling cannot.

The client checks the daemon: before sending anything, :func:`request`
asks the kernel who listens (``SO_PEERCRED`` on the client's end names the
listener) and refuses anyone but root, itself, or the daemon's user
(default ``rigd``), so a profile is never handed to an impostor.

The server (:class:`ControlServer`) is one thread with a ``selectors`` loop,
not a thread per connection: idle clients cost a descriptor each, no more.
Each request line must arrive whole within ``request_timeout`` seconds; at
most ``max_clients`` connections are held (when full, the longest-silent
connection makes room, else the newcomer is refused), and requests that
take time run on a few worker threads so that ``status`` stays quick.
"""

from __future__ import annotations

import errno
import grp
import json
import logging
import os
import pwd
import queue
import selectors
import socket
import stat
import struct
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Collection, Mapping

from envmatte.errors import (
    DaemonError,
    DaemonNotRunning,
    DaemonProtocolError,
    DaemonRefused,
    DaemonTimeout,
    DaemonUntrusted,
    EnvMatteError,
)

log = logging.getLogger(__name__)

#: Longest request line accepted, so a misbehaving client cannot exhaust memory.
MAX_REQUEST = 1 << 16
#: Longest reply a client reads (a long ``sessions`` list fits).
MAX_REPLY = 1 << 24
#: Seconds a client has to send a whole request line (and to read a reply).
REQUEST_TIMEOUT_S = 5.0
#: Connections held at once; far below the descriptors the capture keeps for itself.
MAX_CLIENTS = 64
#: Connections taken from the queue per turn of the loop.
ACCEPT_BATCH = 16
SOCKET_NAME = "rigd.sock"
#: The system unit's socket (``RuntimeDirectory=rigd``): /run is root's, so no one else can create it.
SYSTEM_SOCKET = Path("/run/rigd") / SOCKET_NAME
#: The account the system unit runs rigd as; clients trust a socket it serves.
DEFAULT_DAEMON_USER = "rigd"

_NO_PLACE = (
    "no place for rigd's control socket: XDG_RUNTIME_DIR is unset and rigd does not run under its systemd unit "
    "(RuntimeDirectory=rigd sets RUNTIME_DIRECTORY); set XDG_RUNTIME_DIR to your private runtime directory "
    "(a login session sets it), or give --socket PATH (daemon.socket in the profile) in a directory only "
    "rigd's user may write. rigd never falls back to the shared /tmp, where anyone could create the socket first"
)


def daemon_socket_path(environ: Mapping[str, str] | None = None) -> Path:
    """Where rigd listens by default.

    ``$RUNTIME_DIRECTORY/rigd.sock`` under systemd (``/run/rigd`` for the
    system unit, ``$XDG_RUNTIME_DIR/rigd`` for the user unit), else
    ``$XDG_RUNTIME_DIR/rigd/rigd.sock``.

    Raises
    ------
    DaemonError
        With neither variable set: there is no private place, and a shared
        one would let another user listen first.
    """
    env = os.environ if environ is None else environ
    runtime = env.get("RUNTIME_DIRECTORY")
    if runtime:
        return Path(runtime.split(":")[0]) / SOCKET_NAME
    xdg = env.get("XDG_RUNTIME_DIR")
    if xdg:
        return Path(xdg) / "rigd" / SOCKET_NAME
    raise DaemonError(_NO_PLACE)


def client_socket_path(environ: Mapping[str, str] | None = None) -> Path:
    """Where rigctl looks for rigd: the user's own daemon if its socket exists, else the system unit's.

    >>> client_socket_path({"XDG_RUNTIME_DIR": "/nonexistent"}) in (Path("/nonexistent/rigd/rigd.sock"), SYSTEM_SOCKET)
    True
    """
    env = os.environ if environ is None else environ
    xdg = env.get("XDG_RUNTIME_DIR")
    if xdg:
        own = Path(xdg) / "rigd" / SOCKET_NAME
        if own.exists() or not SYSTEM_SOCKET.exists():
            return own
    return SYSTEM_SOCKET


def prepare_socket_dir(folder: Path, *, group_id: int | None = None) -> None:
    """Create rigd's socket directory (mode 0750, the rig group's) if missing; refuse one others could tamper with.

    Raises
    ------
    DaemonError
        If it cannot be created, is not a plain directory, belongs to
        another user, or is writable by its group or others (who could
        replace the socket with their own).
    """
    try:
        os.mkdir(folder, 0o750)
    except FileExistsError:
        pass
    except OSError as exc:
        raise DaemonError(f"cannot create rigd's socket directory {folder}: {exc.strerror}; create it or give --socket") from None
    else:
        os.chmod(folder, 0o750)  # mkdir's mode passes through the umask
        if group_id is not None:
            try:
                os.chown(folder, -1, group_id)
            except PermissionError:
                log.warning("cannot give %s to the rig group; only its owner can reach the socket", folder)
    st = os.lstat(folder)
    if not stat.S_ISDIR(st.st_mode):
        raise DaemonError(f"{folder} is not a directory (a symbolic link or a file): rigd's socket needs a directory of its own")
    if st.st_uid != os.geteuid():
        raise DaemonError(
            f"{folder} belongs to uid {st.st_uid}, not to rigd's user (uid {os.geteuid()}): another user could "
            "replace the socket there; give --socket a directory rigd's user owns"
        )
    if st.st_mode & 0o022:
        raise DaemonError(
            f"{folder} is writable by its group or by others (mode {stat.S_IMODE(st.st_mode):04o}): they could replace "
            f"rigd's socket; chmod 0750 {folder}, or give --socket a private directory"
        )


@dataclass(frozen=True)
class Peer:
    pid: int
    uid: int
    gid: int


def peer_of(sock: socket.socket) -> Peer:
    """The kernel's record of who is at the other end of a unix socket (for a client: the listener)."""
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


def trusted_uids(daemon_user: str | None = DEFAULT_DAEMON_USER) -> frozenset[int]:
    """Whom a client lets serve its requests: root, itself, and ``daemon_user`` where that account exists."""
    uids = {0, os.getuid()}
    if daemon_user:
        try:
            uids.add(pwd.getpwnam(daemon_user).pw_uid)
        except KeyError:
            pass
    return frozenset(uids)


Handler = Callable[..., Any]


@dataclass(eq=False)
class _Client:
    """One connection of the server: what has arrived, what is still to send, and its deadline."""

    sock: socket.socket
    peer: Peer
    deadline: float | None
    inbox: bytearray = field(default_factory=bytearray)
    outbox: bytearray = field(default_factory=bytearray)
    busy: bool = False  # a request is on a worker thread
    closing: bool = False  # close once the outbox is sent
    silent_since: float = 0.0

    @property
    def silent(self) -> bool:
        """Nothing half-read, nothing running, nothing to send: it can be let go without losing a request."""
        return not (self.inbox or self.outbox or self.busy)


class ControlServer:
    """Serve ``handlers[op](**arguments)`` on a unix socket from one event-loop thread.

    Parameters
    ----------
    path : path-like
        The socket; its directory is made (0750) or checked by :func:`prepare_socket_dir`.
    handlers : mapping of str to callable
        What each ``op`` runs; its return value is the reply's result.
    policy : AccessPolicy, optional
        Who may connect; default the daemon's own user and the ``rig`` group.
    mode : int
        The socket file's mode.
    background : collection of str
        Ops that may take time; they run on ``workers`` threads, the others on the loop.
    max_clients : int
        Connections held at once.
    request_timeout : float
        Seconds a client has for each whole request line and for taking its reply.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        handlers: Mapping[str, Handler],
        *,
        policy: AccessPolicy | None = None,
        mode: int = 0o660,
        background: Collection[str] = (),
        max_clients: int = MAX_CLIENTS,
        request_timeout: float = REQUEST_TIMEOUT_S,
        workers: int = 4,
    ) -> None:
        self.path = Path(path)
        self.handlers = dict(handlers)
        self.policy = policy or AccessPolicy(owner_uid=os.getuid())
        self.background = frozenset(background)
        self.max_clients = max_clients
        self.request_timeout = request_timeout
        group = self.policy.group_id()
        prepare_socket_dir(self.path.parent, group_id=group)
        _remove_stale_socket(self.path)
        self.socket = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        # Create the socket file with no access at all, then open it to the
        # owner and group: never a moment with a wider mode.
        old = os.umask(0o777)
        try:
            self.socket.bind(str(self.path))
        except OSError as exc:
            self.socket.close()
            raise DaemonError(f"cannot create rigd's control socket {self.path}: {exc.strerror or exc}; give --socket another path") from None
        finally:
            os.umask(old)
        os.chmod(self.path, mode)
        if group is not None:
            try:
                os.chown(self.path, -1, group)
            except PermissionError:
                log.warning("cannot give %s to group %s; only its owner can connect", self.path, self.policy.group)
        self.socket.listen(socket.SOMAXCONN)
        self.socket.setblocking(False)
        self._clients: dict[socket.socket, _Client] = {}
        self._done: queue.SimpleQueue[tuple[_Client, Future]] = queue.SimpleQueue()
        self._wake_r: socket.socket | None = None  # the loop's own: workers and shutdown() wake it through these
        self._wake_w: socket.socket | None = None
        self._stopping = False
        self._stopped = threading.Event()
        self._stopped.set()
        self._selector: selectors.BaseSelector | None = None
        self._listen_paused_until: float | None = None
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="rigd-request")  # threads start on demand

    # -- running -------------------------------------------------------------------

    def serve_forever(self) -> None:
        """Run the loop until :meth:`shutdown`."""
        self._stopped.clear()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        try:
            with selectors.DefaultSelector() as self._selector:
                self._selector.register(self.socket, selectors.EVENT_READ)
                self._selector.register(self._wake_r, selectors.EVENT_READ)
                while not self._stopping:
                    for key, _ in self._selector.select(self._timeout()):
                        if key.fileobj is self.socket:
                            self._accept()
                        elif key.fileobj is self._wake_r:
                            self._drain_wake()
                        else:
                            self._service(key.data)
                    self._finish_background()
                    self._expire()
                for client in list(self._clients.values()):
                    self._close(client)
        finally:
            self._selector = None
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._wake_r.close()
            self._wake_w.close()
            self._stopped.set()

    def serve_in_thread(self) -> threading.Thread:
        self._stopped.clear()  # so a shutdown() right after this waits for the loop
        thread = threading.Thread(target=self.serve_forever, name="rigd-control", daemon=True)
        thread.start()
        return thread

    def shutdown(self, timeout: float = 10.0) -> None:
        """Stop the loop and wait for it to close its connections."""
        self._stopping = True
        self._wake()
        self._stopped.wait(timeout)

    def server_close(self) -> None:
        self.socket.close()
        self.path.unlink(missing_ok=True)

    # -- requests --------------------------------------------------------------------

    def dispatch(self, request: Any) -> dict:
        """The reply to one parsed request."""
        if not isinstance(request, dict) or not isinstance(request.get("op"), str):
            return {"ok": False, "error": "a request is a JSON object with an 'op' string"}
        op = request["op"]
        arguments = {k: v for k, v in request.items() if k != "op"}
        handler = self.handlers.get(op)
        if handler is None:
            return {"ok": False, "error": f"unknown request {op!r}; known: {', '.join(sorted(self.handlers))}"}
        try:
            return {"ok": True, "result": handler(**arguments)}
        except EnvMatteError as exc:
            return {"ok": False, "error": str(exc)}
        except TypeError as exc:
            return {"ok": False, "error": f"bad arguments for {op!r}: {exc}"}
        except Exception as exc:  # a bug in one handler must not end the loop that serves every client
            log.exception("request %r failed", op)
            return {"ok": False, "error": f"rigd failed on {op!r}: {exc} (its log has the details)"}

    # -- the loop's steps ------------------------------------------------------------------

    def _timeout(self) -> float | None:
        deadlines = [c.deadline for c in self._clients.values() if c.deadline is not None]
        if self._listen_paused_until is not None:
            deadlines.append(self._listen_paused_until)
        if not deadlines:
            return None
        return max(0.0, min(deadlines) - time.monotonic())

    def _accept(self) -> None:
        for _ in range(ACCEPT_BATCH):  # then serve the clients already in: a storm of connections cannot starve them
            try:
                sock, _ = self.socket.accept()
            except BlockingIOError:
                return
            except OSError as exc:
                if exc.errno in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
                    # Out of descriptors: stop accepting for a moment instead of spinning on a readable listener.
                    log.warning("cannot accept a control connection (%s); pausing for a second", exc.strerror)
                    self._selector.unregister(self.socket)
                    self._listen_paused_until = time.monotonic() + 1.0
                    return
                raise
            sock.setblocking(False)
            peer = peer_of(sock)
            if not self.policy.allows(peer):
                log.warning("refused a connection from uid %d (pid %d)", peer.uid, peer.pid)
                _refuse(sock, f"uid {peer.uid} may not control rigd: ask to be added to the '{self.policy.group}' group")
                continue
            if len(self._clients) >= self.max_clients and not self._evict_one():
                log.debug("refused a connection from pid %d: %d clients already", peer.pid, len(self._clients))
                _refuse(sock, f"rigd is serving {len(self._clients)} clients, the most it takes; try again shortly")
                continue
            now = time.monotonic()
            client = _Client(sock, peer, deadline=now + self.request_timeout, silent_since=now)
            self._clients[sock] = client
            self._selector.register(sock, selectors.EVENT_READ, client)

    def _evict_one(self) -> bool:
        """Close the longest-silent connection to make room; False if every one is in the middle of a request."""
        for client in sorted((c for c in self._clients.values() if c.silent), key=lambda c: c.silent_since):
            try:
                waiting = client.sock.recv(1, socket.MSG_PEEK)
            except BlockingIOError:  # nothing sent: truly silent
                self._close(client, "rigd closed this idle connection to serve another client")
                return True
            except OSError:
                waiting = b""
            if not waiting:  # hung up
                self._close(client)
                return True
            # its request has arrived and the loop has not read it yet: keep it
        return False

    def _service(self, client: _Client) -> None:
        if client.outbox:
            self._flush(client)
            return
        try:
            data = client.sock.recv(MAX_REQUEST)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._close(client)
            return
        client.inbox += data
        if client.busy and len(client.inbox) > MAX_REQUEST:  # piling up lines while its request runs
            self._close(client, f"more than {MAX_REQUEST} bytes sent while a request ran; closed")
            return
        self._next_request(client)

    def _next_request(self, client: _Client) -> None:
        """Start the next whole line in ``client``'s inbox, if nothing else is under way."""
        if client.busy or client.outbox or client.closing:
            return
        end = client.inbox.find(b"\n")
        if end < 0:
            if len(client.inbox) > MAX_REQUEST:
                self._reply(client, {"ok": False, "error": f"request longer than {MAX_REQUEST} bytes"}, close=True)
            return
        line = bytes(client.inbox[:end])
        del client.inbox[: end + 1]
        if len(line) > MAX_REQUEST:
            self._reply(client, {"ok": False, "error": f"request longer than {MAX_REQUEST} bytes"}, close=True)
            return
        try:
            request = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            self._reply(client, {"ok": False, "error": f"not JSON: {exc}"})
            return
        if isinstance(request, dict) and request.get("op") in self.background:
            client.busy, client.deadline = True, None  # the handler's time is ours, not the client's
            future = self._pool.submit(self.dispatch, request)
            future.add_done_callback(lambda f: (self._done.put((client, f)), self._wake()))
            return
        self._reply(client, self.dispatch(request))

    def _finish_background(self) -> None:
        while True:
            try:
                client, future = self._done.get_nowait()
            except queue.Empty:
                return
            if self._clients.get(client.sock) is not client:
                continue  # it hung up meanwhile
            client.busy = False
            self._reply(client, future.result())

    def _reply(self, client: _Client, reply: dict, *, close: bool = False) -> None:
        client.outbox += json.dumps(reply, default=str).encode() + b"\n"
        client.closing = close
        client.deadline = time.monotonic() + self.request_timeout  # to take the reply, and to send the next line
        self._flush(client)

    def _flush(self, client: _Client) -> None:
        try:
            sent = client.sock.send(client.outbox)
        except BlockingIOError:
            sent = 0
        except OSError:
            self._close(client)
            return
        del client.outbox[:sent]
        if client.outbox:
            self._selector.modify(client.sock, selectors.EVENT_WRITE, client)
            return
        if client.closing:
            self._close(client)
            return
        self._selector.modify(client.sock, selectors.EVENT_READ, client)
        if not client.inbox:
            client.silent_since = time.monotonic()
        self._next_request(client)

    def _expire(self) -> None:
        now = time.monotonic()
        if self._listen_paused_until is not None and now >= self._listen_paused_until:
            self._listen_paused_until = None
            self._selector.register(self.socket, selectors.EVENT_READ)
        for client in [c for c in self._clients.values() if c.deadline is not None and c.deadline <= now]:
            log.debug("dropped pid %d: no whole request within %g s", client.peer.pid, self.request_timeout)
            self._close(client, f"no whole request line within {self.request_timeout:g} s; closed")

    def _close(self, client: _Client, message: str | None = None) -> None:
        """Let ``client`` go, telling it why unless that would cut into a reply half sent."""
        if self._clients.pop(client.sock, None) is not None:
            self._selector.unregister(client.sock)
        if message is not None and not client.outbox:
            _refuse(client.sock, message)
        client.sock.close()

    def _wake(self) -> None:
        if self._wake_w is None:
            return
        try:
            self._wake_w.send(b"\0")
        except OSError:  # full (the loop will wake anyway) or closed (shut down)
            pass

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(4096):
                pass
        except BlockingIOError:
            pass


def _refuse(sock: socket.socket, message: str) -> None:
    """Send one refusal line if it fits in the socket's buffer now, and close; never blocks."""
    try:
        sock.send(json.dumps({"ok": False, "refused": True, "error": message}).encode() + b"\n")
    except OSError:
        pass
    sock.close()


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
        raise DaemonError(f"rigd is already running on {path}; stop it first (systemctl --user stop rigd, or systemctl stop rigd)")
    finally:
        probe.close()


# -- the client ------------------------------------------------------------------------------


def request(
    path: str | os.PathLike,
    op: str,
    *,
    timeout: float = 10.0,
    daemon_user: str | None = DEFAULT_DAEMON_USER,
    **arguments: Any,
) -> Any:
    """Send one request to rigd and return its result.

    The listener's uid is checked before anything is sent: root, this
    user, or ``daemon_user``.

    Raises
    ------
    DaemonError
        A subclass for each way it can fail (not running, untrusted
        listener, refused, no answer in time, garbled answer), or
        DaemonError itself with the daemon's message when it answers with
        an error.
    """
    path = Path(path)
    deadline = time.monotonic() + timeout
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        _connect(sock, path, deadline, timeout)
        listener = peer_of(sock)
        if listener.uid not in trusted_uids(daemon_user):
            raise DaemonUntrusted(
                f"refusing to use {path}: it is served by uid {listener.uid}{_user_name(listener.uid)} (pid {listener.pid}), "
                f"not by root, you (uid {os.getuid()}) or rigd's user {daemon_user!r}; nothing was sent. Someone else may "
                "have created it: tell the administrator, and give --socket the real daemon's socket"
            )
        try:
            sock.settimeout(max(deadline - time.monotonic(), 0.001))
            try:
                sock.sendall(json.dumps({"op": op, **arguments}).encode() + b"\n")
            except (BrokenPipeError, ConnectionResetError):
                pass  # it refused us at once; its reason is waiting to be read
            line = _read_line(sock)
        except (socket.timeout, BlockingIOError):
            raise DaemonTimeout(f"rigd at {path} did not answer {op!r} within {timeout:g} s; is it stuck? (journalctl -u rigd)") from None
        except OSError as exc:
            raise DaemonProtocolError(f"the connection to rigd at {path} failed during {op!r}: {exc.strerror or exc}") from None
    return _result(line, path, op)


def _connect(sock: socket.socket, path: Path, deadline: float, timeout: float) -> None:
    sock.setblocking(False)  # a full backlog answers EAGAIN at once: wait for room, up to the deadline
    while True:
        try:
            sock.connect(str(path))
            return
        except BlockingIOError:
            if time.monotonic() >= deadline:
                raise DaemonTimeout(f"rigd at {path} took no connection within {timeout:g} s (its queue is full); try again") from None
            time.sleep(0.005)
        except (FileNotFoundError, ConnectionRefusedError):
            raise DaemonNotRunning(
                f"rigd is not running (no daemon at {path}); start it with: systemctl --user start rigd "
                "(systemctl start rigd on a shared lab machine), or give --socket"
            ) from None
        except PermissionError:
            raise DaemonRefused(f"no permission to use {path}: ask to be added to the 'rig' group") from None
        except OSError as exc:
            raise DaemonError(f"cannot connect to rigd at {path}: {exc.strerror or exc}") from None


def _read_line(sock: socket.socket) -> bytes:
    chunks = bytearray()
    while b"\n" not in chunks and len(chunks) <= MAX_REPLY:
        data = sock.recv(1 << 16)
        if not data:
            break
        chunks += data
    return bytes(chunks)


def _result(line: bytes, path: Path, op: str) -> Any:
    if not line:
        raise DaemonProtocolError(f"rigd at {path} closed the connection without answering {op!r}")
    try:
        reply = json.loads(line.split(b"\n", 1)[0])
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise DaemonProtocolError(f"rigd at {path} answered {op!r} with something that is not JSON: {line[:60]!r}") from None
    if not isinstance(reply, dict) or not isinstance(reply.get("ok"), bool):
        raise DaemonProtocolError(f"rigd at {path} answered {op!r} with a line that is not a reply: {line[:60]!r}")
    if not reply["ok"]:
        error = str(reply.get("error") or f"rigd refused {op!r}")
        raise DaemonRefused(error) if reply.get("refused") else DaemonError(error)
    return reply.get("result")


def _user_name(uid: int) -> str:
    try:
        return f" ({pwd.getpwuid(uid).pw_name})"
    except KeyError:
        return ""
