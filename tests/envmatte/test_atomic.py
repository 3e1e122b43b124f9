"""Atomic writes give files the mode an ordinary open() would: 0666 less the umask."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from envmatte.atomic import atomic_write_bytes, current_umask
from extraction.patterns import PatternSequence
from rigd.session import MANIFEST, FaceEntry, Session
from rigd.store import EVENTS, EventLog


@pytest.fixture
def umask():
    before = os.umask(0o022)
    os.umask(before)

    def set_(mask: int) -> None:
        os.umask(mask)

    yield set_
    os.umask(before)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("mask, mode", [(0o002, 0o664), (0o022, 0o644), (0o077, 0o600)])
def test_atomic_writes_honour_the_umask(tmp_path, umask, mask, mode):
    umask(mask)
    assert current_umask() == mask
    assert _mode(atomic_write_bytes(tmp_path / "f", b"x")) == mode


def test_a_group_shares_frames_manifests_and_the_event_log(tmp_path, umask):
    umask(0o002)
    root = tmp_path / "s"
    session = Session.create(
        root, sequence=PatternSequence(4), faces=[FaceEntry(name="back", role="backdrop")], response={"kind": "linear", "white": 255}
    )
    entry = session.add_frame("back", "reference", "solid-0", np.zeros((4, 4, 3), np.uint8))
    EventLog(root / EVENTS).append("created")
    for rel in (entry.path, MANIFEST, EVENTS):
        assert _mode(root / rel) == 0o664, rel
    assert _mode(root / "back" / "reference") & 0o070 == 0o070
