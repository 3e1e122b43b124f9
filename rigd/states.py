"""The capture state machine: one enum of states and one table of legal transitions.

A session's foreground activity, in order::

    idle -> preparing -> reference -> object -> registering -> extracting -> done
                 \\____________^ (reference pass reused or already stored)
                  \\_____________________^ (resume: every frame stored)

* ``preparing``: open every device (all failures reported together),
  create or reopen the session directory, link a reused reference pass.
* ``reference``: the reference pass, object absent (the backdrop only: the
  camera cannot see a sidedrop).
* ``object``: the object pass over every face in turn, entered once the
  operator confirms the object is in place. The faces are a detail of the
  status (``engine.Status.face``), not states of their own: extraction of a
  finished face runs in the background while the next face is captured,
  so "which face" and "what runs" are not one linear sequence.
* ``registering``: every frame is stored; frames are checked and mapped into
  the backdrop's texture frame (the identity for ``frame: texture``;
  camera registration comes with the calibration stage).
* ``extracting``: waiting for the per-face extractions and assembling the
  matte and its composite.

Off the main line: ``paused`` (the operator did not confirm in time, or a
pause was asked for), ``failed`` (a device or extraction error) and
``aborted`` (the operator gave up). ``paused`` and ``failed`` are
*resumable* (:data:`RESUMABLE`): every stored frame is kept and
``rigctl resume`` goes back through ``preparing``. ``aborted`` and ``done``
are final.
"""

from __future__ import annotations

import enum
import logging
import threading
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Callable, Mapping

from envmatte.errors import StateError

log = logging.getLogger(__name__)


class State(str, enum.Enum):
    """States of a capture session; the value is what the event log records."""

    IDLE = "idle"
    PREPARING = "preparing"
    REFERENCE = "reference"
    OBJECT = "object"
    REGISTERING = "registering"
    EXTRACTING = "extracting"
    DONE = "done"
    PAUSED = "paused"
    FAILED = "failed"
    ABORTED = "aborted"

    def __str__(self) -> str:
        return self.value


S = State
#: States in which the session is working (devices open or extraction running).
ACTIVE = frozenset({S.PREPARING, S.REFERENCE, S.OBJECT, S.REGISTERING, S.EXTRACTING})
#: States a session can be resumed from: nothing stored is lost.
RESUMABLE = frozenset({S.PAUSED, S.FAILED})
#: States nothing leaves.
FINAL = frozenset({S.DONE, S.ABORTED})

#: THE table: every legal ``old -> new``. Anything else raises StateError.
TRANSITIONS: Mapping[State, frozenset[State]] = {
    S.IDLE: frozenset({S.PREPARING}),
    # After preparing, the first state with work left: a reused or stored
    # reference pass skips ``reference``; a resumed session with every
    # frame stored goes straight to ``registering``.
    # ``paused`` too: the first prompt may time out before any capture.
    S.PREPARING: frozenset({S.REFERENCE, S.OBJECT, S.REGISTERING, S.PAUSED, S.FAILED, S.ABORTED}),
    S.REFERENCE: frozenset({S.OBJECT, S.PAUSED, S.FAILED, S.ABORTED}),
    S.OBJECT: frozenset({S.REGISTERING, S.PAUSED, S.FAILED, S.ABORTED}),
    S.REGISTERING: frozenset({S.EXTRACTING, S.FAILED, S.ABORTED}),
    S.EXTRACTING: frozenset({S.DONE, S.FAILED, S.ABORTED}),
    S.PAUSED: frozenset({S.PREPARING, S.ABORTED}),
    S.FAILED: frozenset({S.PREPARING, S.ABORTED}),
    S.DONE: frozenset(),
    S.ABORTED: frozenset(),
}

assert set(TRANSITIONS) == set(State), "every state needs a row in TRANSITIONS"
assert all(S.FAILED in TRANSITIONS[s] and S.ABORTED in TRANSITIONS[s] for s in ACTIVE), (
    "every active state must be able to fail and abort"
)


@dataclass(frozen=True)
class Transition:
    """One recorded ``old -> new``, with what the caller said about it."""

    old: State
    new: State
    at: str
    info: Mapping[str, object] = field(default_factory=dict)


#: A hook is called after every transition, in the order hooks were added.
Hook = Callable[[Transition], None]


def can_transition(old: State, new: State) -> bool:
    """True if the table allows ``old -> new``."""
    return new in TRANSITIONS[old]


class StateMachine:
    """The state of one session, changed only through :meth:`transition`.

    Parameters
    ----------
    state : State
        Where to start: ``IDLE`` for a new session, the stored state for a
        reopened one.
    hooks : iterable of callables, optional
        Each called as ``hook(transition)`` after the state has changed
        (the event log, a status object, the daemon's notifier...).

    Thread safe: the capture thread and the storage worker may both fail a
    session; the lock keeps ``check, change, record`` one step.
    """

    def __init__(self, state: State = S.IDLE, hooks: tuple[Hook, ...] | list[Hook] = ()) -> None:
        self._state = State(state)
        self._hooks: list[Hook] = list(hooks)
        self._lock = threading.RLock()
        self.history: list[Transition] = []

    @property
    def state(self) -> State:
        return self._state

    @property
    def resumable(self) -> bool:
        return self._state in RESUMABLE

    def add_hook(self, hook: Hook) -> None:
        self._hooks.append(hook)

    def transition(self, new: State, **info: object) -> Transition:
        """Move to ``new`` if the table allows it; log it and call the hooks.

        Parameters
        ----------
        new : State
        **info
            Recorded with the transition (a face, an error message...).

        Raises
        ------
        StateError
            If ``old -> new`` is not in :data:`TRANSITIONS`; the state is unchanged.
        """
        new = State(new)
        with self._lock:
            old = self._state
            if not can_transition(old, new):
                allowed = ", ".join(sorted(s.value for s in TRANSITIONS[old])) or "none: it is final"
                raise StateError(f"a session cannot go from {old} to {new} (from {old} it can go to: {allowed})")
            self._state = new
            record = Transition(old, new, datetime.now(timezone.utc).isoformat(timespec="milliseconds"), dict(info))
            self.history.append(record)
            log.info("%s -> %s%s", old, new, "".join(f" {k}={v}" for k, v in info.items()))
            for hook in self._hooks:
                hook(record)
            return record

    def path(self) -> list[State]:
        """Every state visited so far, the start first: what tests compare."""
        if not self.history:
            return [self._state]
        return [self.history[0].old, *(t.new for t in self.history)]
