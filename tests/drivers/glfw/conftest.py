"""A private Xvfb screen for the GLFW display tests (tests/xvfb.py)."""

from __future__ import annotations

import pytest

from ...xvfb import XvfbScreen, running_xvfb

SCREEN = (1600, 600)


@pytest.fixture(scope="session")
def xvfb(tmp_path_factory: pytest.TempPathFactory):
    """One Xvfb for the session's GLFW tests."""
    with running_xvfb(tmp_path_factory.mktemp("xvfb"), SCREEN) as screen:
        yield screen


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
