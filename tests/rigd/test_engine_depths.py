"""A session over several backdrop depths on the virtual rig: stage positions per frame, resume, a stage alarm."""

from __future__ import annotations

import json

import numpy as np

from compositing.depth import composite_at_depth
from extraction.matte import load_matte
from rigd.engine import Engine, resume_session
from rigd.extract import extract_session
from rigd.plan import Capture, Move
from rigd.profile import load_profile
from rigd.session import Session, depth_dir
from rigd.states import State

from .conftest import RES, write_profile

DEPTHS = [0.0, 60.0]


def _profile(tmp_path, **stage_settings):
    return load_profile(write_profile(
        tmp_path,
        monitors=[{"role": "back", "driver": "virtual", "resolution": [RES, RES]}],
        stage={"driver": "virtual", "settings": {"speed_mm_s": 2000.0, **stage_settings}, "depths_mm": DEPTHS},
    ))  # fmt: skip


def _events(session):
    return [json.loads(line) for line in (session / "events.jsonl").read_text().splitlines()]


def test_every_frame_records_the_stage_position_and_the_matte_joins_the_depths(tmp_path):
    result = Engine(_profile(tmp_path)).run()
    assert result.state is State.DONE, result.error
    session = Session.open(result.session)
    far = session.at_depth(60.0)
    assert session.manifest.version == 3 and session.manifest.depths.depths_mm == DEPTHS
    assert (result.session / depth_dir(60.0) / "manifest.json").exists()
    assert session.manifest.frames and all(f.stage_mm == 0.0 for f in session.manifest.frames)
    assert far.manifest.frames and all(f.stage_mm == 60.0 for f in far.manifest.frames)
    assert not far.missing_frames() and not session.missing_frames()
    frames = [e for e in _events(result.session) if e["kind"] == "frame"]
    assert len(frames) == len(session.manifest.frames) + len(far.manifest.frames)
    assert all("stage_mm" in e for e in frames)
    assert result.status.frames_done == result.status.frames_total == len(frames)
    matte = load_matte(result.session / "matte.npz")
    assert matte.depth["depths_mm"] == DEPTHS and matte.depth["positions_mm"] == DEPTHS
    assert matte.depth["perspective_mm"] == 1750.0 and matte.beam[0].any()
    env = {"back": np.random.default_rng(0).uniform(0, 1, (RES, RES, 3)).astype(np.float32)}
    assert np.isfinite(composite_at_depth(matte, env, {"back": 30.0})).all()
    # rigctl extract joins the depths the same way.
    again = extract_session(session)
    assert again.depth == matte.depth
    np.testing.assert_array_equal(again.A_far, matte.A_far)


def test_a_stage_alarm_between_depths_leaves_a_resumable_session_that_resumes_there(tmp_path):
    # Moves: homing (0), to 0 mm (1), to 60 mm (2): the move to the far depth ends in alarm.
    profile = _profile(tmp_path, faults={"alarm_on": [2]})
    result = Engine(profile).run()
    assert result.state is State.FAILED and result.resumable, result.state
    assert "ALARM" in str(result.error) and "resume" in str(result.error)
    session = Session.open(result.session)
    assert session.at_depth(60.0) is None, "nothing was taken at the far depth"
    near = len(session.manifest.frames)
    assert near > 0
    # The virtual stage counts moves from open: the resumed run's homing and moves pass.
    again = resume_session(result.session, profile=_profile(tmp_path))
    assert again.state is State.DONE, again.error
    moves = [c for c in again.executed if isinstance(c, Move)]
    captures = [c for c in again.executed if isinstance(c, Capture)]
    assert moves[0].position_mm == 60.0, "the resumed session goes straight to the depth it had not reached"
    assert captures[0].depth_mm == 60.0
    assert len(Session.open(result.session).manifest.frames) == near + sum(c.depth_mm is None for c in captures)
    assert load_matte(result.session / "matte.npz").depth is not None


def test_a_damaged_frame_at_a_further_depth_is_taken_again_on_resume(tmp_path):
    profile = _profile(tmp_path)
    engine = Engine(profile)
    # Pause once the reference pass at the far depth has begun.
    engine.progress = lambda status: status.frames_done == 14 and engine.request_pause()
    paused = engine.run()
    assert paused.state is State.PAUSED, paused.error
    far = Session.open(paused.session).at_depth(60.0)
    damaged = far.manifest.frames[0]
    (far.root / damaged.path).write_bytes(b"not a png")
    done = resume_session(paused.session, profile=profile)
    assert done.state is State.DONE, done.error
    dropped = [e for e in _events(paused.session) if e["kind"] == "frame_dropped"]
    assert [e["frame"] for e in dropped] == [f"back/{damaged.pass_}/{damaged.pattern}/60mm"]
    assert not Session.open(paused.session).at_depth(60.0).damaged_frames()
