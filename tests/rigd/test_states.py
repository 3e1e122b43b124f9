"""The capture state machine: one table of legal transitions, logged, with hooks."""

from __future__ import annotations

import logging

import pytest

from envmatte.errors import StateError
from rigd.states import ACTIVE, FINAL, RESUMABLE, TRANSITIONS, State, StateMachine, can_transition

S = State

HAPPY_PATH = [S.IDLE, S.PREPARING, S.REFERENCE, S.OBJECT, S.REGISTERING, S.EXTRACTING, S.DONE]


def test_the_happy_path_is_legal_and_recorded_in_order():
    seen = []
    machine = StateMachine(hooks=[seen.append])
    for state in HAPPY_PATH[1:]:
        machine.transition(state)
    assert machine.path() == HAPPY_PATH
    assert [(t.old, t.new) for t in seen] == list(zip(HAPPY_PATH, HAPPY_PATH[1:]))
    assert machine.state is S.DONE and not machine.resumable


def test_every_active_state_can_fail_and_abort_and_failures_resume_through_preparing():
    for state in ACTIVE:
        assert can_transition(state, S.FAILED) and can_transition(state, S.ABORTED)
    for state in RESUMABLE:
        assert TRANSITIONS[state] == {S.PREPARING, S.ABORTED}
    for state in FINAL:
        assert TRANSITIONS[state] == frozenset()


@pytest.mark.parametrize(
    "path, bad",
    [
        ([], S.REFERENCE),  # idle must prepare first
        ([S.PREPARING, S.REFERENCE], S.DONE),  # no skipping extraction
        ([S.PREPARING, S.REFERENCE, S.OBJECT], S.REFERENCE),  # no going back to the reference pass
        ([S.PREPARING, S.REFERENCE, S.OBJECT, S.REGISTERING], S.PAUSED),  # nothing to pause after capture
        ([S.PREPARING, S.ABORTED], S.PREPARING),  # aborted is final
        ([S.PREPARING, S.FAILED], S.OBJECT),  # a resume goes through preparing
    ],
)
def test_illegal_transitions_raise_and_leave_the_state_alone(path, bad):
    machine = StateMachine()
    for state in path:
        machine.transition(state)
    before = machine.state
    with pytest.raises(StateError, match=f"from {before} to {bad}"):
        machine.transition(bad)
    assert machine.state is before and len(machine.history) == len(path)


def test_transitions_are_logged_old_to_new_with_their_info(caplog):
    machine = StateMachine()
    with caplog.at_level(logging.INFO, logger="rigd.states"):
        machine.transition(S.PREPARING)
        machine.transition(S.FAILED, error="camera: no answer")
    assert "idle -> preparing" in caplog.text
    assert "preparing -> failed error=camera: no answer" in caplog.text
    assert machine.history[-1].info == {"error": "camera: no answer"} and machine.resumable


def test_a_stored_state_is_taken_up_and_resumed():
    machine = StateMachine(S.PAUSED)
    machine.transition(S.PREPARING)
    machine.transition(S.OBJECT)  # the reference pass is stored already
    assert machine.path() == [S.PAUSED, S.PREPARING, S.OBJECT]


def test_the_table_has_a_row_for_every_state_and_values_are_stable():
    assert set(TRANSITIONS) == set(State)
    # The event log stores the values: renaming one would orphan old sessions.
    assert [s.value for s in State] == [
        "idle", "preparing", "reference", "object", "registering", "extracting", "done", "paused", "failed", "aborted",
    ]
