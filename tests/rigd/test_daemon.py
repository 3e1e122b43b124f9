"""rigd as a process: readiness and watchdog, sessions through rigctl, operator steps, SIGTERM."""

from __future__ import annotations

import json
import os
import resource
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from drivers.virtual.rig import VirtualRig
from extraction.matte import load_matte
from rigd.cli import main
from rigd.evaluate import score
from rigd.extract import alpha_baseline
from rigd.ipc import request
from rigd.session import Session

from .conftest import FRAMES, RES, SPP, write_profile

pytestmark = pytest.mark.slow


class Daemon:
    """``rigd`` in a subprocess, with a notify socket standing in for systemd."""

    def __init__(self, tmp: Path, profile: Path, *, open_files: tuple[int, int] | None = None) -> None:
        self.socket = tmp / "rigd.sock"
        self.notify_path = tmp / "notify.sock"
        self.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.notify.bind(str(self.notify_path))
        self.notify.settimeout(30)
        env = {**os.environ, "NOTIFY_SOCKET": str(self.notify_path), "WATCHDOG_USEC": "400000"}
        env.pop("WATCHDOG_PID", None)
        self.log = tmp / "rigd.log"
        with open(self.log, "w") as log:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "rigd.daemon", "--profile", str(profile), "--socket", str(self.socket), "--group", "no-such-group"],
                env=env, stderr=log,
                preexec_fn=None if open_files is None else lambda: resource.setrlimit(resource.RLIMIT_NOFILE, open_files),
            )
        self.messages: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)  # systemd reads every message
        self._reader.start()
        self.wait_for("READY=1")

    def _read(self) -> None:
        while True:
            try:
                self.messages.append(self.notify.recv(4096).decode())
            except OSError:  # closed, or no message for 30 s
                return

    def wait_for(self, state: str, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while not any(state in m for m in self.messages):
            if time.monotonic() > deadline or self.process.poll() is not None:
                pytest.fail(f"rigd never said {state}: {self.log.read_text()}")
            time.sleep(0.02)

    def stop(self) -> int:
        self.process.send_signal(signal.SIGTERM)
        try:
            return self.process.wait(timeout=30)
        finally:
            self.notify.close()
            self._reader.join(5)


@pytest.fixture
def daemon_for(tmp_path):
    started = []

    def start(profile: Path, **kwargs) -> Daemon:
        started.append(Daemon(tmp_path, profile, **kwargs))
        return started[0]

    yield start
    for d in started:
        if d.process.poll() is None:
            d.process.kill()
            d.process.wait()
        d.notify.close()


def rigctl(*args) -> int:
    return main([str(a) for a in args])


def test_start_session_through_a_running_daemon(tmp_path, daemon_for, capsys):
    profile = write_profile(tmp_path)
    rigd = daemon_for(profile)
    assert rigctl("start-session", "--profile", profile, "--socket", rigd.socket) == 0
    out = capsys.readouterr().out
    session = Path(out.split("session:")[1].split()[0])
    assert len(json.loads((session / "manifest.json").read_text())["frames"]) == FRAMES
    matte = load_matte(session / "matte.npz")
    rig = VirtualRig("glass-sphere", resolution=RES, spp=SPP, seed=0)
    scores, _ = score(rig, matte, alpha_baseline(Session.open(session)))
    assert min(s.gain_db for s in scores) >= 6.0
    rigd.wait_for("WATCHDOG=1")  # pinged from the healthy main loop
    assert rigctl("status", "--socket", rigd.socket) == 0
    assert "done" in capsys.readouterr().out
    assert rigctl("status", "--socket", rigd.socket, "--json") == 0
    status = json.loads(capsys.readouterr().out)  # one object, all of stdout
    assert status["result"] == {
        "state": "done", "session": str(session), "matte": str(session / "matte.npz"),
        "composite": str(session / "composite-sky.png"), "error": None, "resumable": False,
    }
    assert rigd.stop() == 0
    assert not rigd.socket.exists()
    assert any("STOPPING=1" in m for m in rigd.messages)


def test_operator_steps_pause_and_resume_through_the_daemon(tmp_path, daemon_for, capsys):
    # No button: the daemon waits for `rigctl confirm`; a slow camera leaves time to pause.
    profile = write_profile(tmp_path, button=None, camera={"settings": {"download_s": 0.05}}, timing={"prompt_timeout_s": 30.0})
    rigd = daemon_for(profile)
    request(rigd.socket, "start_session", profile=str(profile))

    def until(predicate, what):
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            status = request(rigd.socket, "status")
            if predicate(status):
                return status
            time.sleep(0.05)
        pytest.fail(f"rigd never got to: {what}; last status {status}")

    until(lambda s: s["prompt"], "the first prompt")
    assert rigctl("confirm", "--socket", rigd.socket) == 0  # the object is out of the rig
    until(lambda s: s["frames_done"] >= 3, "three frames stored")
    capsys.readouterr()
    assert rigctl("pause", "--socket", rigd.socket) == 0  # answered once paused, not when asked
    status = request(rigd.socket, "status")
    assert not status["running"] and status["result"]["state"] == "paused" and status["result"]["resumable"]
    session = status["result"]["session"]
    assert capsys.readouterr().out == f"state: paused, session: {session}\n"
    stored = len(json.loads((Path(session) / "manifest.json").read_text())["frames"])
    assert 3 <= stored < FRAMES
    time.sleep(0.2)
    assert len(json.loads((Path(session) / "manifest.json").read_text())["frames"]) == stored  # nothing after the ack
    assert rigctl("pause", "--socket", rigd.socket) == 1
    assert "no session is running: nothing to pause" in capsys.readouterr().err

    request(rigd.socket, "resume", session=session)
    # the reference pass is unfinished: first the object must (still) be out, then placed
    for step in ("Remove", "Place"):
        until(lambda s: s["prompt"] and step in s["prompt"], f"the prompt: {step} the object")
        assert rigctl("confirm", "--socket", rigd.socket) == 0
    status = until(lambda s: not s["running"], "the end of the session")
    assert status["result"]["state"] == "done", status["result"]
    assert len(json.loads((Path(session) / "manifest.json").read_text())["frames"]) == FRAMES
    assert rigctl("confirm", "--socket", rigd.socket) == 1
    assert "nothing to confirm" in capsys.readouterr().err
    assert rigd.stop() == 0


def test_sigterm_pauses_a_running_session_and_it_resumes_in_process(tmp_path, daemon_for, capsys):
    profile = write_profile(tmp_path, camera={"settings": {"download_s": 0.05}})
    rigd = daemon_for(profile)
    request(rigd.socket, "start_session", profile=str(profile))
    deadline = time.monotonic() + 60
    while request(rigd.socket, "status")["frames_done"] < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    session = Path(request(rigd.socket, "status")["session"])
    assert rigd.stop() == 0
    assert 3 <= len(json.loads((session / "manifest.json").read_text())["frames"]) < FRAMES
    # no daemon now: rigctl resumes in-process
    assert rigctl("resume", session, "--socket", rigd.socket) == 0
    assert len(json.loads((session / "manifest.json").read_text())["frames"]) == FRAMES


def test_a_thousand_idle_clients_neither_fail_the_capture_nor_slow_status(tmp_path, daemon_for):
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard != resource.RLIM_INFINITY and hard < 1200:
        pytest.skip(f"the test itself needs 1200 open files; the hard limit is {hard}")
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    profile = write_profile(tmp_path, camera={"settings": {"download_s": 0.01}})
    # rigd starts with a soft limit a thread per client would have run out of; it raises it to the hard one
    rigd = daemon_for(profile, open_files=(256, 1024))
    limits = Path(f"/proc/{rigd.process.pid}/limits").read_text()
    assert any(line.startswith("Max open files") and line.split()[3:5] == ["1024", "1024"] for line in limits.splitlines())
    idle = []
    try:
        request(rigd.socket, "start_session", profile=str(profile))
        for _ in range(1000):
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            idle.append(sock)
            sock.connect(str(rigd.socket))  # blocking: waits while the daemon's queue is full
        times = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            start = time.monotonic()
            status = request(rigd.socket, "status")
            times.append(time.monotonic() - start)
            if not status["running"]:
                break
            time.sleep(0.02)
    finally:
        for sock in idle:
            sock.close()
    assert status["result"]["state"] == "done", (status, rigd.log.read_text())
    session = Path(status["result"]["session"])
    assert len(json.loads((session / "manifest.json").read_text())["frames"]) == FRAMES
    assert statistics.median(times) < 0.1, times  # not blocked behind the idle clients: a bound on correctness, not speed
    assert "Too many open files" not in rigd.log.read_text()
    assert rigd.stop() == 0
