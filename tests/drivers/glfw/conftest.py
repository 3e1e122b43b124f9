"""A private Xvfb screen for the GLFW display tests, read back independently of GL.

Xvfb is started once per session with ``-fbdir``: the server keeps its
screen in a memory-mapped XWD file, so the tests see the pixels the X
server holds without going through OpenGL or the driver's own read-back.
"""

from __future__ import annotations

import os
import select
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

SCREEN = (1600, 600)


@dataclass(frozen=True)
class XvfbScreen:
    """A running Xvfb: its ``DISPLAY`` string and its screen's pixels."""

    display: str
    fbfile: Path

    def pixels(self) -> np.ndarray:
        """The whole screen as ``(H, W, 3) uint8`` RGB, parsed from the XWD framebuffer file."""
        raw = np.fromfile(self.fbfile, dtype=np.uint8)
        header = raw[:100].view(">u4")
        header_size, width, height = int(header[0]), int(header[4]), int(header[5])
        byte_order, bpp, bytes_per_line = int(header[7]), int(header[11]), int(header[12])
        masks = [int(m) for m in header[14:17]]
        ncolors = int(header[19])
        assert bpp == 32, f"unexpected Xvfb framebuffer depth {bpp}"
        start = header_size + 12 * ncolors
        rows = raw[start : start + bytes_per_line * height].reshape(height, bytes_per_line)
        words = rows[:, : 4 * width].copy().view("<u4" if byte_order == 0 else ">u4").reshape(height, width)
        out = np.empty((height, width, 3), np.uint8)
        for c, mask in enumerate(masks):
            shift = (mask & -mask).bit_length() - 1
            out[:, :, c] = (words >> shift) & 0xFF
        return out


@pytest.fixture(scope="session")
def xvfb(tmp_path_factory: pytest.TempPathFactory):
    """Start ``Xvfb -displayfd`` on a free display number; skip if Xvfb is not installed."""
    if shutil.which("Xvfb") is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb); the GLFW display tests need an X server")
    pytest.importorskip("glfw", reason="the glfw package cannot load its shared library")
    fbdir = tmp_path_factory.mktemp("xvfb")
    log = open(fbdir / "xvfb.log", "wb")
    read_fd, write_fd = os.pipe()
    width, height = SCREEN
    proc = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write_fd), "-screen", "0", f"{width}x{height}x24",
         "-nolisten", "tcp", "-noreset", "-fbdir", str(fbdir)],
        pass_fds=(write_fd,),
        stdin=subprocess.DEVNULL,
        stdout=log,
        stderr=log,
    )
    os.close(write_fd)
    try:
        number = b""
        while not number.endswith(b"\n"):
            ready, _, _ = select.select([read_fd], [], [], 15.0)
            chunk = os.read(read_fd, 64) if ready else b""
            if not chunk:
                proc.kill()
                proc.wait()
                log.close()
                pytest.fail("Xvfb did not start: " + (fbdir / "xvfb.log").read_text(errors="replace")[-2000:])
            number += chunk
        yield XvfbScreen(display=f":{int(number)}", fbfile=fbdir / "Xvfb_screen0")
    finally:
        os.close(read_fd)
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        log.close()


@pytest.fixture
def screen(xvfb: XvfbScreen, monkeypatch: pytest.MonkeyPatch) -> XvfbScreen:
    """DISPLAY pointed at the session's Xvfb for one test (and no Wayland)."""
    monkeypatch.setenv("DISPLAY", xvfb.display)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    return xvfb


@pytest.fixture
def displays(screen: XvfbScreen):
    """Make GLFW displays; every one is closed after the test, and GLFW must then be stopped."""
    from drivers.glfw import GlfwDisplay
    from drivers.glfw.thread import GlfwThread

    made: list[GlfwDisplay] = []

    def make(name: str, **settings) -> GlfwDisplay:
        display = GlfwDisplay(name, settings)
        made.append(display)
        return display

    yield make
    for display in made:
        display.close()
    assert not GlfwThread.running(), "a display was left open: the GLFW thread still runs"
