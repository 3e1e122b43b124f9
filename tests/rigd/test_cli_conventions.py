"""rigctl follows the command-line conventions: --version, bare usage, did-you-mean, --json, -q, progress in logs."""

from __future__ import annotations

import argparse
import io
import json
import logging
from importlib import metadata

import numpy as np
import pytest

from envmatte.images import read_image, read_linear_image, srgb_to_linear, write_image
from rigd.cli import main
from rigd.cli_progress import Progress, verbosity
from rigd.cli_session import _Bar
from rigd.store import Event
from rigd.engine import Status
from rigd.states import State

from .conftest import FRAMES, write_profile


def rigctl(*args) -> int:
    return main([str(a) for a in args])


def test_version_prints_the_installed_version(capsys):
    with pytest.raises(SystemExit) as info:
        rigctl("--version")
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"rigctl {metadata.version('envmatte')}"


def test_bare_rigctl_lists_every_command_and_exits_2(capsys):
    assert rigctl() == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    for command in ("start-session", "resume", "sessions", "status", "composite", "demo", "doctor", "--version"):
        assert command in captured.err


@pytest.mark.parametrize("typed, meant", [("stauts", "status"), ("sesions", "sessions"), ("compsite", "composite")])
def test_a_mistyped_command_gets_did_you_mean(capsys, typed, meant):
    with pytest.raises(SystemExit) as info:
        rigctl(typed)
    assert info.value.code == 2
    assert f"did you mean {meant}" in capsys.readouterr().err


def test_a_word_like_no_command_lists_them_instead(capsys):
    with pytest.raises(SystemExit):
        rigctl("xyzzy")
    err = capsys.readouterr().err
    assert "did you mean" not in err and "start-session" in err


#: rigctl's default verbosity, as ``main`` sets it for a command.
DEFAULT = argparse.Namespace(quiet=False, verbose=0)
#: What the bar is told with each status: a stored frame.
FRAME = Event("frame", {"face": "back", "pass": "object", "pattern": "solid-0"}, "2026-01-01T00:00:00.000+00:00")


def test_progress_off_a_terminal_is_one_line_per_state_without_carriage_returns(capsys):
    with verbosity(DEFAULT):
        bar = _Bar()
        for done, state in [(0, State.REFERENCE), (1, State.REFERENCE), (2, State.REFERENCE), (3, State.OBJECT), (4, State.OBJECT)]:
            bar(FRAME, Status(state=state, frames_done=done, frames_total=4, eta_s=9.0))
        bar.close()
    err = capsys.readouterr().err
    assert "\r" not in err
    assert err.splitlines() == [
        "rigctl: capturing (reference): 0/4 frames",
        "rigctl: capturing (object): 3/4 frames",
        "rigctl: capturing (object): 4/4 frames",
    ]


def test_a_retry_gets_a_line_of_its_own(capsys):
    retry = Event("retry", {"frame": "back/object/solid-0", "attempt": 1, "error": "camera: no answer"}, FRAME.t)
    with verbosity(DEFAULT):
        bar = _Bar()
        bar(retry, Status(state=State.OBJECT, frames_done=1, frames_total=4, retries=1))
        bar.close()
    assert "rigctl: retry of back/object/solid-0: camera: no answer" in capsys.readouterr().err.splitlines()


def test_progress_on_a_terminal_is_a_bar_and_a_paused_session_has_no_eta(monkeypatch):
    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    term = Terminal()
    monkeypatch.setattr("sys.stderr", term)
    with verbosity(DEFAULT):
        bar = _Bar()
        bar(FRAME, Status(state=State.OBJECT, frames_done=1, frames_total=4, eta_s=15.0))
        assert "15 s left" in term.getvalue()
        bar(FRAME, Status(state=State.PAUSED, frames_done=2, frames_total=4, eta_s=15.0))
        bar.close()
    assert "\r" in term.getvalue()
    assert term.getvalue().rsplit("\r", 1)[-1].count("s left") == 0  # the last redraw, paused
    assert "s left" not in Status(state=State.PAUSED, frames_done=2, frames_total=4, rate=1.0, eta_s=15.0).line()
    assert "15 s left" in Status(state=State.OBJECT, frames_done=2, frames_total=4, rate=1.0, eta_s=15.0).line()


def test_quiet_silences_progress_and_verbose_adds_log_lines(capsys):
    for args, shown in [(argparse.Namespace(quiet=True, verbose=0), []), (DEFAULT, ["rigctl: x: 1/1 units"])]:
        with verbosity(args), Progress("x", "unit") as progress:
            progress(1, 1)
            logging.getLogger("rigd.engine").info("an engine detail")
        assert capsys.readouterr().err.splitlines() == shown
    with verbosity(argparse.Namespace(quiet=False, verbose=1)):
        logging.getLogger("rigd.engine").info("an engine detail")
    assert capsys.readouterr().err == "rigd.engine: an engine detail\n"


def test_json_results_are_one_object_on_stdout(tmp_path, capsys):
    profile = write_profile(tmp_path)
    assert rigctl("start-session", "--profile", profile, "--dry-run", "--json") == 0
    plan = json.loads(capsys.readouterr().out)
    assert plan["dry_run"] and len([c for c in plan["commands"] if c.startswith("capture")]) == FRAMES

    assert rigctl("start-session", "--profile", profile, "--object", "glass", "--json", "--socket", tmp_path / "none.sock") == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)  # the whole of stdout is the one object
    assert result["state"] == "done" and result["error"] is None and not result["resumable"]
    assert result["composite"].endswith("composite-sky.png")
    assert "\r" not in captured.err

    assert rigctl("sessions", "--profile", profile, "--json") == 0
    listing = json.loads(capsys.readouterr().out)
    (row,) = listing["sessions"]
    assert row["path"] == result["session"] and row["object"] == "glass"
    assert row["frames"] == row["expected"] == FRAMES and row["state"] == "done"

    # the engine's preview composite is an sRGB-encoded PNG of the linear composite
    assert read_image(result["composite"]).dtype == np.uint8


def test_composite_writes_by_extension_and_refuses_an_unknown_one(tmp_path, capsys):
    from extraction.matte import EnvironmentMatte, save_matte

    h = w = 4
    # nothing covered, no refraction: the composite is the background itself, so the file's values are known
    rect = np.broadcast_to(np.array([0, 1, 0, 1], np.float32), (1, h, w, 4)).copy()
    zeros = np.zeros((h, w), np.float32)
    matte = EnvironmentMatte(
        F=np.zeros((h, w, 3), np.float32), alpha=zeros, R=np.zeros((1, h, w, 3), np.float32),
        A=rect, residual=zeros[None], faces=("back",),
    )
    save_matte(matte, tmp_path / "m.npz")
    background = np.full((h, w, 3), 0.5, np.float32)
    write_image(tmp_path / "bg.png", background)  # 8-bit sRGB: code 188
    args = ("composite", tmp_path / "m.npz", "--background", tmp_path / "bg.png", "-o")
    assert rigctl(*args, tmp_path / "o.bmp") == 1
    err = capsys.readouterr().err
    assert err.startswith("rigctl: error:") and ".png" in err and ".exr" in err and not (tmp_path / "o.bmp").exists()

    assert rigctl(*args, tmp_path / "o.tif") == 0
    assert read_image(tmp_path / "o.tif").dtype == np.uint16
    # 188/255 decoded is 0.5029 linear: the background went in as linear light and came out as it
    np.testing.assert_allclose(read_linear_image(tmp_path / "o.tif"), 0.5029, atol=2e-4)
    assert rigctl(*args, tmp_path / "o32.tif", "--bit-depth", 32) == 0  # float32 linear: the light itself
    np.testing.assert_allclose(read_linear_image(tmp_path / "o32.tif"), srgb_to_linear(np.float32(188 / 255)), atol=1e-6)
    assert rigctl(*args, tmp_path / "o.jpg", "--bit-depth", 16) == 1
    assert "8-bit" in capsys.readouterr().err
    assert rigctl(*args, tmp_path / "o.png", "--colorspace", "linear") == 0
    # read as linear, the file's code 188 is 0.737 light, which the 8-bit output encodes back to sRGB
    np.testing.assert_allclose(read_linear_image(tmp_path / "o.png"), 188 / 255, atol=0.5 / 255 * 2.28)

    assert rigctl(*args, tmp_path / "o.exr") == 0  # float32 linear, as the 32-bit TIFF
    np.testing.assert_array_equal(read_linear_image(tmp_path / "o.exr"), read_linear_image(tmp_path / "o32.tif"))


@pytest.mark.parametrize("fmt, bit_depth, atol", [("png", None, 0.5 / 255 * 2.28), ("tif", 32, 0.0), ("exr", None, 0.0)])
def test_backgrounds_read_back_as_the_linear_light_they_are(tmp_path, capsys, fmt, bit_depth, atol):
    from drivers.virtual.backgrounds import BACKGROUNDS, background

    extra = ("--bit-depth", bit_depth) if bit_depth else ()
    assert rigctl("backgrounds", "--resolution", 16, "--format", fmt, *extra, "-o", tmp_path) == 0
    for name in BACKGROUNDS:
        truth = np.clip(background(name, 16), 0, 1) if fmt == "png" else background(name, 16).astype(np.float32)
        np.testing.assert_allclose(read_linear_image(tmp_path / f"{name}.{fmt}"), truth, atol=atol + 1e-7)
