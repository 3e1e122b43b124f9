"""A private Xvfb screen for tests that open real windows, read back independently of GL.

Xvfb runs with ``-fbdir``: the server keeps its screen in a memory-mapped XWD
file, so tests see the pixels the X server holds without going through
OpenGL or the driver's own read-back.
"""

from __future__ import annotations

import contextlib
import os
import select
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest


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


@contextlib.contextmanager
def running_xvfb(fbdir: Path, size: tuple[int, int]) -> Iterator[XvfbScreen]:
    """Start ``Xvfb -displayfd`` on a free display number; skip the test if Xvfb or glfw is missing."""
    if shutil.which("Xvfb") is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb); tests with windows need an X server")
    pytest.importorskip("glfw", reason="the glfw package cannot load its shared library")
    log = open(fbdir / "xvfb.log", "wb")
    read_fd, write_fd = os.pipe()
    width, height = size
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
