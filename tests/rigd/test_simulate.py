"""The virtual rig's sessions are run by the capture engine itself (one interpreter of plans)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from drivers.virtual.rig import VirtualRig
from envmatte.errors import SessionFormatError
from extraction.matte import load_matte
from extraction.patterns import PatternSequence
from rigd.extract import extract_session
from rigd.session import Session
from rigd.simulate import simulate
from rigd.states import State

N = 16


def test_a_simulated_session_goes_through_the_engine_and_its_matte_is_the_sessions_extraction(tmp_path):
    rig = VirtualRig("glass-sphere", resolution=N, spp=1, faces=("back", "left"))
    done: list[tuple[int, int]] = []
    result = simulate(rig, tmp_path / "s", sequence=PatternSequence(N), progress=lambda d, t: done.append((d, t)))
    assert result.state is State.DONE and result.session == tmp_path / "s"
    events = [json.loads(line) for line in (tmp_path / "s" / "events.jsonl").read_text().splitlines()]
    states = [e["new"] for e in events if e["kind"] == "state"]
    assert states == ["preparing", "reference", "object", "registering", "extracting", "done"]
    session = Session.open(result.session)
    frames = 3 * len(PatternSequence(N))  # back reference and object, left object
    assert len(session.manifest.frames) == frames and done[-1] == (frames, frames)
    # Every photograph checked against its frame, as on a real rig.
    assert sum(e["kind"] == "frame" for e in events) == frames
    ours, again = load_matte(result.matte), extract_session(session)
    assert (ours.alpha > 0).any()
    np.testing.assert_array_equal(ours.alpha, again.alpha)
    np.testing.assert_array_equal(ours.R, again.R)
    assert (tmp_path / "s" / "composite-sky.png").is_file()


def test_a_simulation_never_overwrites_a_session(tmp_path):
    rig = VirtualRig("glass-sphere", resolution=8, spp=1, faces=("back",))
    simulate(rig, tmp_path / "s", sequence=PatternSequence(8))
    with pytest.raises(SessionFormatError, match="already holds a session"):
        simulate(rig, tmp_path / "s", sequence=PatternSequence(8))
