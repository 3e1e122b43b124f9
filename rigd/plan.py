"""A capture session as data: a generator of small commands that an engine interprets.

The same plan drives the real rig, the virtual rig, dry runs (list the
commands), progress (count the captures) and resume (skip captures whose
frames are stored, :func:`remaining`).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Collection, Iterable, Iterator, Literal, Sequence, Union

from extraction.patterns import PatternSequence


@dataclass(frozen=True)
class Show:
    """Show ``pattern`` on ``face``; every other monitor goes dark."""

    face: str
    pattern: str


@dataclass(frozen=True)
class Capture:
    """Photograph what is shown and store it as this frame."""

    face: str
    pass_: Literal["reference", "object"]
    pattern: str


@dataclass(frozen=True)
class Prompt:
    """Ask the operator to do something and wait for confirmation."""

    message: str
    object_present: bool


@dataclass(frozen=True)
class Settle:
    """Wait for the monitor (and the room) to settle after a Show."""

    seconds: float


@dataclass(frozen=True)
class Move:
    """Move the stage to an absolute position and wait until it is idle there."""

    stage: str
    position_mm: float


Command = Union[Show, Settle, Capture, Prompt, Move]
FrameKey = tuple[str, str, str]  # (face, pass, pattern), as the session keys frames


def capture_plan(
    sequence: PatternSequence,
    faces: Sequence[tuple[str, str]],
    *,
    settle_s: float | None = None,
    stage: tuple[str, float] | None = None,
) -> Iterator[Command]:
    """Commands of a whole session.

    Parameters
    ----------
    sequence : PatternSequence
        Patterns shown on every face.
    faces : sequence of (name, role)
        The backdrop first (role ``"backdrop"``), then sidedrops.
    settle_s : float, optional
        If given, a ``Settle(settle_s)`` follows every ``Show``.
    stage : (name, position_mm), optional
        If given, the plan starts by moving that stage there. (One depth:
        a session of version 1 has no depth axis; several depths need a
        format that names them.)

    Yields
    ------
    Show, Capture or Prompt
        The reference pass (backdrop alone), an operator prompt to place the
        object, then the object pass over every face.
    """

    def shot(face: str, pass_: Literal["reference", "object"], pattern: str) -> Iterator[Command]:
        yield Show(face, pattern)
        if settle_s is not None:
            yield Settle(settle_s)
        yield Capture(face, pass_, pattern)

    if stage is not None:
        yield Move(*stage)
    yield Prompt(REMOVE, object_present=False)
    for name, role in faces:
        if role == "backdrop":  # the camera cannot see a sidedrop: no reference
            for pattern in sequence:
                yield from shot(name, "reference", pattern.name)
    yield Prompt(PLACE, object_present=True)
    for name, _ in faces:
        for pattern in sequence:
            yield from shot(name, "object", pattern.name)


REMOVE = "Remove the object from the rig."
PLACE = "Place the object in the rig."


def frame_key(capture: Capture) -> FrameKey:
    """The session's key of the frame a Capture stores."""
    return (capture.face, capture.pass_, capture.pattern)


def remaining(plan: Iterable[Command], stored: Collection[FrameKey]) -> list[Command]:
    """The commands still to run when the frames ``stored`` are already in the session.

    * a ``Capture`` whose frame is stored is dropped, and so are the ``Show``
      and ``Settle`` of its shot (the commands from a ``Show`` to its
      captures) when no capture of the shot is left;
    * a ``Prompt`` is kept if any capture is left before the next prompt,
      so the object is where the remaining captures need it (a resumed
      object pass asks again for the object to be placed);
    * a ``Move`` is kept if any capture is left after it.

    Parameters
    ----------
    plan : iterable of Command
    stored : collection of (face, pass, pattern)

    Returns
    -------
    list of Command
        A sub-sequence of ``plan``; the whole plan when nothing is stored,
        nothing when everything is.
    """
    # Group into blocks: a Prompt or Move alone, or a shot (Show, Settle..., Capture...).
    blocks: list[list[Command]] = []
    for command in plan:
        starts_block = isinstance(command, (Show, Prompt, Move)) or not blocks or not isinstance(
            blocks[-1][0], Show
        )
        if starts_block:
            blocks.append([command])
        else:
            blocks[-1].append(command)
    kept: list[list[Command]] = []
    for block in blocks:
        if isinstance(block[0], (Prompt, Move)):
            kept.append(block)
            continue
        todo = [c for c in block if not (isinstance(c, Capture) and frame_key(c) in stored)]
        if any(isinstance(c, Capture) for c in todo):
            kept.append(todo)
    out: list[Command] = []
    for i, block in enumerate(kept):
        head = block[0]
        if isinstance(head, (Prompt, Move)):
            later = kept[i + 1 :]
            if isinstance(head, Prompt):  # up to the next prompt only
                stop = next((j for j, b in enumerate(later) if isinstance(b[0], Prompt)), len(later))
                later = later[:stop]
            if not any(isinstance(b[0], Show) for b in later):
                continue
        out.extend(block)
    return out


def counts(plan: Iterable[Command]) -> dict[str, int]:
    """Commands of each kind, by lower-case class name (``show``, ``capture``...)."""
    return dict(Counter(type(c).__name__.lower() for c in plan))


def describe(command: Command) -> str:
    """One line saying what ``command`` does, for dry runs and logs."""
    if isinstance(command, Show):
        return f"show     {command.face:8s} {command.pattern}"
    if isinstance(command, Settle):
        return f"settle   {command.seconds:.3g} s"
    if isinstance(command, Capture):
        return f"capture  {command.face}/{command.pass_}/{command.pattern}"
    if isinstance(command, Prompt):
        return f"prompt   {command.message} (object {'present' if command.object_present else 'absent'})"
    if isinstance(command, Move):
        return f"move     {command.stage} to {command.position_mm:g} mm"
    raise TypeError(f"not a plan command: {command!r}")
