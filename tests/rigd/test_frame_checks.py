"""Photographs that show another frame, or a shifted one, are caught and taken again (rigd/frame_checks.py).

The virtual camera delivers them (drivers/virtual/devices.py faults); the
engine must never store them under the wrong name.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration.frame_checks import read_code, texture_coordinates
from calibration.photometry import linearize
from extraction.frame_code import frame_value
from extraction.matte import load_matte
from rigd.engine import Engine
from rigd.profile import load_profile
from rigd.session import Session
from rigd.states import State

from .conftest import write_profile

RES = 64  # the frame code needs 33 texels at least
J = 2 + 2 * 6  # patterns per face at 64 texels


def run(tmp_path, faults=None, **patterns):
    settings = {"resolution": RES, "spp": 1, "faults": faults or {}}
    changes = {
        "monitors": [{"role": r, "driver": "virtual", "resolution": [RES, RES]} for r in ("back", "left", "right")],
        "camera": {"settings": settings},
        "patterns": {"resolution": RES, **patterns},
        "timing": {"capture_timeout_s": 2.0, "retries": 2},
    }
    result = Engine(load_profile(write_profile(tmp_path, **changes))).run()
    assert result.state is State.DONE, result.error
    return result


def events(result, kind):
    lines = (result.session / "events.jsonl").read_text().splitlines()
    return [e for e in map(json.loads, lines) if e["kind"] == kind]


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return run(tmp_path_factory.mktemp("clean"))


def test_every_stored_frame_shows_its_own_code(clean):
    session = Session.open(clean.session)
    faces = [f.name for f in session.faces]
    names = [p.name for p in session.sequence]
    u, v = texture_coordinates((RES, RES), RES)
    for face, pass_, pattern in session.expected_frames():
        photo = linearize(session.read_frame(face, pass_, pattern), session.manifest.response)
        assert read_code(photo, u, v, RES).value == frame_value(faces.index(face), names.index(pattern), len(names))
    assert not events(clean, "retry")


@pytest.mark.parametrize(
    "faults, frames",
    [
        ({"stale_on": [J + 5]}, 1),  # the backdrop's object pass, a stripe: a dropped or repeated frame
        ({"swap_on": [2 * J + 3]}, 2),  # two frames of the left sidedrop trade places
        ({"tear_on": [3]}, 1),  # a reference stripe taken while the screen was half redrawn
        ({"shift_on": {J + 4: [1.5, 0.0]}}, 1),  # the camera knocked by 1.5 texels across vertical stripes
    ],
    ids=["stale", "swapped", "torn", "shifted"],
)
def test_a_bad_frame_is_caught_logged_and_taken_again(tmp_path, clean, faults, frames):
    result = run(tmp_path, faults)
    retries = events(result, "retry")
    assert len(retries) == frames, [r["error"] for r in retries]
    assert all("taking it again" in r["error"] for r in retries)
    # What is stored is what a clean session stores (the world is the same; noise differs per photograph).
    session, reference = Session.open(result.session), Session.open(clean.session)
    for key in reference.expected_frames():
        a = session.read_frame(*key).astype(np.float64)
        b = reference.read_frame(*key).astype(np.float64)
        assert np.abs(a - b).mean() < 0.01 * 65535, key
    matte, want = load_matte(result.session / "matte.npz"), load_matte(clean.session / "matte.npz")
    assert np.array_equal(matte.alpha > 0, want.alpha > 0)


def test_a_shifted_frame_without_the_checks_grows_the_coverage(tmp_path, clean):
    """Why the alignment check matters: with it off, one shifted stripe photograph corrupts the matte."""
    profile = load_profile(write_profile(tmp_path, **{
        "monitors": [{"role": r, "driver": "virtual", "resolution": [RES, RES]} for r in ("back", "left", "right")],
        "camera": {"settings": {"resolution": RES, "spp": 1, "faults": {"shift_on": {J + 7: [1.5, 0.0]}}}},
        "patterns": {"resolution": RES},
    }))  # J + 7: the object photograph of the finest vertical stripes
    result = Engine(profile, check_frames=False).run()
    assert result.state is State.DONE
    covered = (load_matte(result.session / "matte.npz").alpha > 0).sum()
    assert covered > 2 * (load_matte(clean.session / "matte.npz").alpha > 0).sum()


def test_a_frame_code_too_big_for_the_patterns_is_refused_by_the_profile(tmp_path):
    from envmatte.errors import ProfileError

    with pytest.raises(ProfileError, match="frame_code.*does not fit on 32 texels"):
        load_profile(write_profile(tmp_path, patterns={"resolution": 32, "frame_code": True}))
