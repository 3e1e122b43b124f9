"""rigd's control socket: round trips, errors, and who may connect."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import tempfile
from pathlib import Path

import pytest

from envmatte.errors import DaemonError, UsageError
from rigd.ipc import AccessPolicy, ControlServer, Peer, request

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
