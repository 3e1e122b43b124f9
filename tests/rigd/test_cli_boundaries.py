"""rigctl at its edges: out-of-range options, missing folders, closed pipes, a full disk: one line each."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import rigd.session
from envmatte.images import to_uint8, write_png
from extraction.matte import EnvironmentMatte, save_matte
from extraction.patterns import PatternSequence
from rigd.cli import main
from rigd.profile import load_profile
from rigd.store import EventLog, SessionStore

from .conftest import write_profile

ROOT = Path(__file__).resolve().parents[2]


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    errors = [line for line in err.splitlines() if line.startswith("rigctl: error:")]
    assert len(errors) == 1, err
    return errors[0]


@pytest.mark.parametrize("value", ["0", "-3", "100000"])
def test_backgrounds_resolution_is_range_checked(tmp_path, capsys, value):
    assert main(["backgrounds", "--resolution", value, "-o", str(tmp_path / "bg")]) == 1
    assert f"--resolution {value}: give 2 to 8192" in _one_error_line(capsys)
    assert not (tmp_path / "bg").exists()


def test_output_into_a_missing_folder_is_a_clear_error(tmp_path, capsys):
    h = w = 4
    matte = save_matte(
        EnvironmentMatte(
            F=np.zeros((h, w, 3), np.float32), alpha=np.ones((h, w), np.float32), R=np.zeros((1, h, w, 3), np.float32),
            A=np.zeros((1, h, w, 4), np.float32), residual=np.zeros((1, h, w), np.float32), faces=("back",),
        ),
        tmp_path / "m.npz",
    )
    background = tmp_path / "bg.png"
    write_png(background, to_uint8(np.full((h, w, 3), 0.5)))
    missing = tmp_path / "no-such-folder"
    assert main(["composite", str(matte), "--background", str(background), "-o", str(missing / "out.png")]) == 1
    assert f"folder {missing} does not exist" in _one_error_line(capsys)
    assert main(["extract", str(tmp_path), "-o", str(missing / "m.npz")]) == 1
    assert f"folder {missing} does not exist" in _one_error_line(capsys)
    assert not missing.exists()


def _rigctl_into_a_closed_pipe(*args: str) -> subprocess.CompletedProcess:
    read, write = os.pipe()
    os.close(read)  # the reader is gone before rigctl writes a byte: every write fails with EPIPE
    try:
        return subprocess.run(
            [sys.executable, "-c", "import sys; from rigd.cli import main; sys.exit(main())", *args],
            stdout=write, stderr=subprocess.PIPE, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120,
        )
    finally:
        os.close(write)


def test_a_closed_pipe_ends_quietly(tmp_path):
    profile = load_profile(write_profile(tmp_path))
    stored = SessionStore(profile.storage.root).create(
        profile, object_name="glass", sequence=PatternSequence(profile.patterns.resolution),
        response={"kind": "linear", "white": 65535}, events=EventLog(),
    )
    stored.unlock()
    done = _rigctl_into_a_closed_pipe("resume", "--dry-run", str(stored.root))
    assert (done.returncode, done.stderr) == (141, b"")


def test_a_full_disk_is_one_line_and_keeps_what_was_stored(tmp_path, capsys, monkeypatch):
    real, calls = rigd.session.write_png, []

    def fills_up(path, image):
        calls.append(path)
        if len(calls) > 3:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real(path, image)

    monkeypatch.setattr(rigd.session, "write_png", fills_up)
    profile = write_profile(tmp_path)
    assert main(["start-session", "--profile", str(profile), "--socket", str(tmp_path / "none.sock")]) == 1
    line = _one_error_line(capsys)
    assert "no space left writing" in line and "resume" in line
    (session,) = (tmp_path / "sessions").iterdir()
    assert len(rigd.session.Session.open(session).manifest.frames) == 3
