"""Fixtures for the PTP driver tests: an emulated camera on an emulated USB bus, driven through pyusb."""

from __future__ import annotations

import logging

import pytest

from drivers.ptp.camera import PTPCamera
from drivers.ptp.emulator import EmulatedBackend, EmulatedCamera
from drivers.virtual import VirtualRig

#: Short timeouts so that every fault resolves in well under a second.
FAST = {
    "timeout_s": 0.3,
    "event_grace_s": 0.15,
    "reset_timeout_s": 0.4,
    "reconnect_timeout_s": 0.4,
    "capture_timeout_s": 3.0,
    "poll_interval_s": 0.02,
}


@pytest.fixture(scope="session")
def rig():
    return VirtualRig("glass-sphere", resolution=32, spp=1)


@pytest.fixture
def make(rig):
    """``make(settings=None, **emulator_kwargs) -> (PTPCamera, EmulatedCamera)``; cameras are closed afterwards."""
    cameras = []

    def _make(settings=None, **emu):
        emulator = EmulatedCamera(rig=rig, **emu)
        cam = PTPCamera("cam", {**FAST, **(settings or {})}, backend=EmulatedBackend(emulator))
        cameras.append(cam)
        return cam, emulator

    yield _make
    for cam in cameras:
        cam.close()


@pytest.fixture
def opened(make):
    cam, emu = make()
    cam.open()
    return cam, emu


@pytest.fixture
def ptplog(caplog):
    caplog.set_level(logging.DEBUG, logger="drivers.ptp")
    return caplog
