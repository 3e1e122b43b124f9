"""No process of a session outlives it: after ``kill -9`` its pool workers and helpers end within 5 s."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from .conftest import write_profile

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process tree from /proc")


def _stat(pid: int) -> tuple[int, str] | None:
    """(parent pid, start time) of a live process, None if it is gone or a zombie."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return None if fields[0] == "Z" else (int(fields[1]), fields[19])


def _descendants(root: int) -> dict[int, str]:
    """Every live descendant of ``root`` with its start time (so a reused pid is not mistaken for it)."""
    stats = {int(p): _stat(int(p)) for p in os.listdir("/proc") if p.isdigit()}
    found, frontier = {}, {root}
    while frontier:
        children = {pid for pid, st in stats.items() if st and st[0] in frontier and pid not in found}
        found.update({pid: stats[pid][1] for pid in children})
        frontier = children
    return found


def test_kill_9_of_a_session_leaves_no_worker_or_helper(tmp_path):
    profile = write_profile(
        tmp_path,
        camera={"settings": {"exposure_s": 0.1}},
        extraction={"executor": "process", "workers": 2},
    )
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    code = "import sys; from rigd.cli import main; sys.exit(main())"
    with (tmp_path / "stderr").open("wb") as log:  # the child keeps its own copy
        session = subprocess.Popen(
            [sys.executable, "-c", code, "start-session", "--profile", str(profile), "--socket", str(tmp_path / "none.sock")],
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=log,
        )
    try:
        deadline = time.monotonic() + 60
        helpers: dict[int, str] = {}
        # The forkserver, the resource tracker and a worker (the pool starts workers as tiles need them)
        # appear with the backdrop's extraction.
        while len(helpers) < 3 and time.monotonic() < deadline and session.poll() is None:
            time.sleep(0.05)
            helpers = _descendants(session.pid)
        if len(helpers) < 3 and session.poll() is not None:
            err = (tmp_path / "stderr").read_text(errors="replace")[-2000:]
            pytest.fail(f"the session ended (status {session.returncode}) before its pool started: {err}")
        assert len(helpers) >= 3, f"the session's pool never started (processes seen: {helpers})"
        helpers = {**helpers, **_descendants(session.pid)}  # any started since
        session.send_signal(signal.SIGKILL)
        session.wait()
        killed = time.monotonic()
        alive = helpers
        # A worker ends as soon as its watcher thread runs: within a tile's compiled kernel under a
        # load of 5 on 2 cores that took over 2 s.
        while alive and time.monotonic() - killed < 5.0:
            time.sleep(0.05)
            alive = {pid: start for pid, start in alive.items() if (_stat(pid) or (0, None))[1] == start}
        assert not alive, f"processes of the killed session still alive after 5 s: {sorted(alive)}"
    finally:
        if session.poll() is None:
            session.kill()
            session.wait()
