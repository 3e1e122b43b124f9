"""rigd's control socket: round trips, errors, who may connect, whom clients trust, and many clients at once."""

from __future__ import annotations

import json
import os
import socket
import stat
import statistics
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import pytest

from envmatte.errors import DaemonError, DaemonRefused, DaemonTimeout, UsageError
from rigd import ipc
from rigd.cli import main
from rigd.daemon import main as daemon_main
from rigd.ipc import SYSTEM_SOCKET, AccessPolicy, ControlServer, Peer, client_socket_path, daemon_socket_path, request

from .conftest import write_profile

NOBODY = 65534


@pytest.fixture
def socket_dir():
    # Not pytest's tmp_path: its parents are private to root, and one test
    # connects as another user.
    with tempfile.TemporaryDirectory(prefix="rigd-test-") as d:
        os.chmod(d, 0o755)
        yield Path(d)


def _serve(path, **kwargs):
    def fail():
        raise UsageError("no session is running")

    server = ControlServer(path, {"status": lambda: {"state": "idle"}, "echo": lambda **kw: kw, "fail": fail}, **kwargs)
    server.serve_in_thread()
    return server


def test_requests_round_trip_and_errors_come_back_as_daemon_errors(socket_dir):
    path = socket_dir / "rigd.sock"
    server = _serve(path)
    try:
        assert request(path, "status") == {"state": "idle"}
        assert request(path, "echo", frame=3, face="back") == {"frame": 3, "face": "back"}
        with pytest.raises(DaemonError, match="unknown request 'resume'.*echo, fail, status"):
            request(path, "resume")
        with pytest.raises(DaemonError, match="no session is running"):
            request(path, "fail")
        with pytest.raises(DaemonError, match="bad arguments"):
            request(path, "status", verbose=True)
        assert stat.S_IMODE(path.stat().st_mode) == 0o660
    finally:
        server.shutdown()
        server.server_close()
    assert not path.exists()
    with pytest.raises(DaemonError, match="rigd is not running"):
        request(path, "status")


def test_a_stale_socket_is_replaced_but_a_live_daemon_is_not(socket_dir):
    path = socket_dir / "rigd.sock"
    server = _serve(path)
    try:
        with pytest.raises(DaemonError, match="already running"):
            ControlServer(path, {})
    finally:
        server.shutdown()
        server.socket.close()  # the file stays behind, as after a crash
    assert path.exists()
    again = _serve(path)
    try:
        assert request(path, "status") == {"state": "idle"}
    finally:
        again.shutdown()
        again.server_close()


def test_policy_allows_root_owner_and_group_members_only():
    policy = AccessPolicy(owner_uid=1000, group="root")  # the root group exists everywhere
    assert policy.allows(Peer(pid=1, uid=0, gid=0))
    assert policy.allows(Peer(pid=1, uid=1000, gid=1000))
    assert policy.allows(Peer(pid=1, uid=4242, gid=0))  # primary group is the rig group
    assert not policy.allows(Peer(pid=1, uid=NOBODY, gid=NOBODY))
    assert not AccessPolicy(owner_uid=1000, group="no-such-group-here").allows(Peer(1, NOBODY, NOBODY))


# Sends nothing: the refusal comes on accept, before the daemon reads a byte.
_CLIENT = """
import json, socket, sys
s = socket.socket(socket.AF_UNIX)
try:
    s.connect(sys.argv[1])
except PermissionError:
    print("EACCES"); sys.exit(0)
print(s.makefile().readline().strip())
"""


def _python_for_anyone() -> str | None:
    """An interpreter another user can run (the venv's may live under /root)."""
    for candidate in ("/usr/bin/python3", "/usr/local/bin/python3"):
        if os.access(candidate, os.X_OK) and os.stat(candidate).st_mode & stat.S_IXOTH:
            return candidate
    return None


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to run a client as another user")
@pytest.mark.skipif(_python_for_anyone() is None, reason="no system python3 for the other user")
@pytest.mark.parametrize("mode, expect", [(0o660, "EACCES"), (0o666, "may not control rigd")])
def test_a_client_outside_the_owner_and_rig_group_is_refused(socket_dir, mode, expect):
    path = socket_dir / "rigd.sock"
    # mode 0666 takes the file permissions out of the way: the peer check alone must refuse
    server = _serve(path, policy=AccessPolicy(owner_uid=os.getuid(), group="no-such-group-here"), mode=mode)
    try:
        out = subprocess.run(
            [_python_for_anyone(), "-I", "-c", _CLIENT, str(path)], user=NOBODY, group=NOBODY,
            extra_groups=[], capture_output=True, text=True, timeout=30, cwd="/",
        )
        assert out.returncode == 0, out.stderr
        if expect == "EACCES":
            assert out.stdout.strip() == "EACCES"
        else:
            reply = json.loads(out.stdout)
            assert reply["ok"] is False and expect in reply["error"]
    finally:
        server.shutdown()
        server.server_close()


# -- serving many clients from one loop -------------------------------------------------------


def _connect(path) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(10)
    sock.connect(str(path))
    return sock


def _read_reply(sock) -> dict:
    with sock.makefile("rb") as f:
        return json.loads(f.readline())


def test_a_client_holding_half_a_line_is_dropped_after_the_deadline(socket_dir):
    path = socket_dir / "rigd.sock"
    server = _serve(path, request_timeout=0.3)
    try:
        with _connect(path) as slow:
            slow.sendall(b'{"op": "sta')
            start = time.monotonic()
            reply = _read_reply(slow)
            waited = time.monotonic() - start
            assert slow.recv(1) == b""  # closed
        assert reply["ok"] is False and "no whole request line within 0.3 s" in reply["error"]
        assert 0.25 <= waited < 5.0
        assert request(path, "status") == {"state": "idle"}
    finally:
        server.shutdown()
        server.server_close()


def test_clients_beyond_the_cap_are_refused_unless_a_silent_one_makes_room(socket_dir):
    path = socket_dir / "rigd.sock"
    server = _serve(path, max_clients=3)
    holders = [_connect(path) for _ in range(3)]
    try:
        for sock in holders:
            sock.sendall(b'{"op": "echo", "half": ')  # each is in the middle of a request: none may go
        # the 4th waits while the loop takes the three; then it is turned away with the reason
        deadline = time.monotonic() + 10
        while len(server._clients) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        with pytest.raises(DaemonRefused, match="serving 3 clients, the most it takes"):
            request(path, "status")
        for sock in holders:
            sock.sendall(b'1}\n')
            assert _read_reply(sock) == {"ok": True, "result": {"half": 1}}
        # all three are silent now (answered, nothing pending): the oldest makes room for a newcomer
        assert request(path, "status") == {"state": "idle"}
        assert "closed this idle connection" in _read_reply(holders[0])["error"]
    finally:
        for sock in holders:
            sock.close()
        server.shutdown()
        server.server_close()


def test_a_request_that_takes_time_runs_off_the_loop_and_status_stays_quick(socket_dir):
    path = socket_dir / "rigd.sock"
    release = threading.Event()
    server = ControlServer(
        path, {"status": lambda: {"state": "idle"}, "slow": lambda: release.wait(10)}, background={"slow"}
    )
    server.serve_in_thread()
    try:
        answers = []
        slow = threading.Thread(target=lambda: answers.append(request(path, "slow")))
        slow.start()
        times = []
        for _ in range(5):
            start = time.monotonic()
            assert request(path, "status") == {"state": "idle"}
            times.append(time.monotonic() - start)
        assert slow.is_alive() and not answers  # still waiting in its worker
        assert statistics.median(times) < 0.1
        release.set()
        slow.join(10)
        assert answers == [True]
    finally:
        release.set()
        server.shutdown()
        server.server_close()


# -- what the client trusts, and how it fails ------------------------------------------------------


class _Listener:
    """A bare listener: records what a client sends, and answers ``reply`` (or nothing) to each connection."""

    def __init__(self, path, reply: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.bind(str(path))
        self.sock.listen(1)
        self.reply = reply
        self.received: list[bytes] = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            with conn:
                conn.settimeout(5)
                if self.reply is not None:
                    conn.sendall(self.reply)
                data = b""
                try:
                    while chunk := conn.recv(4096):
                        data += chunk
                        if self.reply is not None:
                            break
                except OSError:
                    pass
                self.received.append(data)

    def close(self) -> None:
        self.sock.shutdown(socket.SHUT_RDWR)  # wakes the accept()
        self.thread.join(5)
        self.sock.close()


def test_an_impostor_listener_is_refused_before_the_profile_is_sent(socket_dir, tmp_path, monkeypatch, capsys):
    path = socket_dir / "rigd.sock"
    impostor = _Listener(path)
    real = ipc.peer_of
    # Tests run as one user: the kernel's answer is changed to a listener of another uid.
    monkeypatch.setattr(ipc, "peer_of", lambda sock: Peer(real(sock).pid, uid=4242, gid=4242))
    try:
        profile = write_profile(tmp_path)
        assert main(["start-session", "--profile", str(profile), "--socket", str(path)]) == 1
        assert main(["status", "--socket", str(path)]) == 1
    finally:
        impostor.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2
    assert all(f"refusing to use {path}: it is served by uid 4242" in line and "nothing was sent" in line for line in err)
    assert impostor.received == [b"", b""]  # connected, then left without a byte
    assert not (tmp_path / "sessions").exists()  # nor did it fall back to capturing in-process


def test_the_listener_may_be_root_the_user_or_the_daemon_user():
    assert {0, os.getuid()} <= ipc.trusted_uids(None)
    assert ipc.trusted_uids("root") == {0, os.getuid()}
    assert ipc.trusted_uids("no-such-user-here") == {0, os.getuid()}


@pytest.mark.parametrize(
    "make, expect",
    [
        ("dead", "rigd is not running"),
        ("garbled", "not JSON"),
        ("not a reply", "a line that is not a reply"),
        ("hangs up", "closed the connection without answering"),
    ],
)
def test_rigctl_reports_an_unusable_daemon_in_one_line(socket_dir, make, expect, capsys):
    path = socket_dir / "rigd.sock"
    if make == "dead":
        server = _serve(path)
        server.shutdown()
        server.socket.close()  # the file stays, nobody listens: as after a crash
        listener = None
    else:
        listener = _Listener(path, {"garbled": b"<html>\n", "not a reply": b"[1, 2]\n", "hangs up": b""}[make])
    try:
        assert main(["status", "--socket", str(path)]) == 1
    finally:
        if listener is not None:
            listener.close()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("rigctl: error: ") and expect in err
    assert "Traceback" not in err


def test_a_full_backlog_is_waited_for_then_reported(socket_dir):
    path = socket_dir / "rigd.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as stuck:  # listens, never accepts
        stuck.bind(str(path))
        stuck.listen(0)
        queued = []
        try:
            while True:
                sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                queued.append(sock)
                sock.setblocking(False)
                sock.connect(str(path))
        except BlockingIOError:
            pass
        try:
            with pytest.raises(DaemonTimeout, match="took no connection within 0.2 s"):
                request(path, "status", timeout=0.2)
        finally:
            for sock in queued:
                sock.close()


# -- where the socket lives -------------------------------------------------------------------------


def test_the_default_socket_is_in_a_private_runtime_directory_never_tmp():
    assert daemon_socket_path({"RUNTIME_DIRECTORY": "/run/rigd"}) == Path("/run/rigd/rigd.sock")
    assert daemon_socket_path({"XDG_RUNTIME_DIR": "/run/user/1000"}) == Path("/run/user/1000/rigd/rigd.sock")
    with pytest.raises(DaemonError, match="XDG_RUNTIME_DIR is unset.*--socket.*never falls back to the shared /tmp"):
        daemon_socket_path({})
    assert client_socket_path({}) == SYSTEM_SOCKET  # /run/rigd is root's to create


def test_rigd_without_a_runtime_directory_refuses_and_creates_nothing_in_tmp(monkeypatch, capsys):
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    monkeypatch.delenv("RUNTIME_DIRECTORY", raising=False)
    before = set(Path(tempfile.gettempdir()).glob("rigd*"))
    assert daemon_main([]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "set XDG_RUNTIME_DIR" in err
    assert set(Path(tempfile.gettempdir()).glob("rigd*")) == before


def test_the_socket_directory_is_made_0750_and_a_shared_one_is_refused(socket_dir):
    made = socket_dir / "rigd"
    server = _serve(made / "rigd.sock")
    try:
        assert stat.S_IMODE(made.stat().st_mode) == 0o750
    finally:
        server.shutdown()
        server.server_close()
    shared = socket_dir / "shared"
    shared.mkdir()
    os.chmod(shared, 0o1777)
    with pytest.raises(DaemonError, match="writable by its group or by others"):
        ControlServer(shared / "rigd.sock", {})
    assert not (shared / "rigd.sock").exists()


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to give a directory to another user")
def test_a_socket_directory_of_another_user_is_refused(socket_dir):
    theirs = socket_dir / "theirs"
    theirs.mkdir(mode=0o750)
    os.chown(theirs, NOBODY, NOBODY)
    with pytest.raises(DaemonError, match=f"belongs to uid {NOBODY}"):
        ControlServer(theirs / "rigd.sock", {})
