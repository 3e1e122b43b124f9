"""The capture plan over several backdrop depths, and resuming it."""

from __future__ import annotations

from extraction.patterns import PatternSequence
from rigd.plan import PLACE, REMOVE, Capture, Move, Prompt, capture_plan, describe, frame_key, remaining

SEQ = PatternSequence(8)
FACES = [("back", "backdrop"), ("left", "sidedrop")]
DEPTHS = [0.0, 40.0, 120.0]


def _plan():
    return list(capture_plan(SEQ, FACES, settle_s=0.1, stage=("stage", DEPTHS)))


def _depth_of(plan):
    """Each Capture with the stage position the plan has moved to by then."""
    at, out = None, []
    for c in plan:
        if isinstance(c, Move):
            at = c.position_mm
        elif isinstance(c, Capture):
            out.append((c, at))
    return out


def test_the_backdrop_is_captured_at_every_depth_and_the_sidedrops_once():
    plan = _plan()
    n = len(list(SEQ))
    captures = _depth_of(plan)
    for depth in DEPTHS:
        for pass_ in ("reference", "object"):
            here = [c for c, at in captures if c.face == "back" and c.pass_ == pass_ and at == depth]
            assert len(here) == n
            assert all(c.depth_mm == (None if depth == DEPTHS[0] else depth) for c in here)
    sides = [(c, at) for c, at in captures if c.face == "left"]
    assert len(sides) == n and all(at == DEPTHS[0] and c.depth_mm is None for c, at in sides)
    # Out to the far depth with the rig empty, back with the object: 2 (k - 1) moves after the first.
    assert [c.position_mm for c in plan if isinstance(c, Move)] == [0.0, 40.0, 120.0, 40.0, 0.0]
    assert [c.message for c in plan if isinstance(c, Prompt)] == [REMOVE, PLACE]
    keys = [frame_key(c) for c, _ in captures]
    assert len(set(keys)) == len(keys), "every frame has a key of its own"
    assert describe(captures[n][0]).endswith("at 40 mm")


def test_one_depth_gives_the_single_depth_plan():
    one = list(capture_plan(SEQ, FACES, stage=("stage", [12.5])))
    assert one == list(capture_plan(SEQ, FACES, stage=("stage", 12.5)))
    assert all(c.depth_mm is None for c in one if isinstance(c, Capture))


def _stored(plan, upto):
    return {frame_key(c) for c in plan[:upto] if isinstance(c, Capture)}


def test_a_crash_between_depths_resumes_at_the_next_depth():
    plan = _plan()
    # Stopped after the last reference frame at 40 mm, before the stage moved on.
    last = max(i for i, c in enumerate(plan) if isinstance(c, Capture) and c.pass_ == "reference" and c.depth_mm == 40.0)
    rest = remaining(plan, _stored(plan, last + 1))
    first_move = next(c for c in rest if isinstance(c, Move))
    first_capture = next(c for c in rest if isinstance(c, Capture))
    assert first_move == Move("stage", 120.0) and rest.index(first_move) < rest.index(first_capture)
    assert first_capture.depth_mm == 120.0 and first_capture.pass_ == "reference"
    assert rest[0] == Prompt(REMOVE, object_present=False), "the object must still be out for the reference"
    assert [c.position_mm for c in rest if isinstance(c, Move)] == [120.0, 40.0, 0.0]


def test_a_crash_in_the_object_pass_resumes_at_its_depth_with_the_object_placed():
    plan = _plan()
    # Part of the object pass at 40 mm is stored (the far depth's is complete).
    mid = next(i for i, c in enumerate(plan) if isinstance(c, Capture) and c.pass_ == "object" and c.depth_mm == 40.0)
    rest = remaining(plan, _stored(plan, mid + 6))
    assert rest[0] == Prompt(PLACE, object_present=True)
    assert rest[1] == Move("stage", 40.0)
    captures = _depth_of(rest)
    assert captures[0][0].depth_mm == 40.0 and captures[0][1] == 40.0
    assert all(at is not None for _, at in captures)
    assert remaining(plan, _stored(plan, len(plan))) == []
