"""A capture session as data: a generator of small commands that an engine interprets.

The same plan drives the real rig, the virtual rig, dry runs (list the
commands), progress (count the captures) and resume (skip captures whose
frames are stored, :func:`remaining`).

Several backdrop depths (the seed paper's section 6): the stage moves the
backdrop to each depth of the profile's ``stage.depths_mm`` for the
backdrop's passes; the sidedrops, which do not move, are photographed once,
at the first depth. The reference passes run from the first depth to the
last, the object passes back from the last to the first, so the stage never
travels twice between two depths and waits for the operator only once.
A capture at a depth other than the first names it (``Capture.depth_mm``):
its frame belongs to that depth's part of the session.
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
    #: The stage depth of a capture at a depth other than the session's first; None at the first.
    depth_mm: float | None = None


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
#: (face, pass, pattern) as the session keys frames, and :func:`depth_key` after them at a further depth.
FrameKey = Union[tuple[str, str, str], tuple[str, str, str, str]]


def capture_plan(
    sequence: PatternSequence,
    faces: Sequence[tuple[str, str]],
    *,
    settle_s: float | None = None,
    stage: tuple[str, float | Sequence[float]] | None = None,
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
    stage : (name, position_mm or positions_mm), optional
        If given, the plan starts by moving that stage to the (first)
        position; with several positions, the backdrop's passes are captured
        at each (see the module notes).

    Yields
    ------
    Move, Show, Settle, Capture or Prompt
        The reference pass (backdrop alone) at each depth, an operator
        prompt to place the object, then the object pass: the backdrop at
        each depth, back to the first, then the sidedrops.

    Examples
    --------
    >>> from extraction.patterns import PatternSequence
    >>> plan = capture_plan(PatternSequence(4), [("back", "backdrop")], stage=("stage", [0.0, 40.0]))
    >>> [describe(c) for c in plan if not isinstance(c, (Show, Capture))]  # doctest: +NORMALIZE_WHITESPACE
    ['move     stage to 0 mm', 'prompt   Remove the object from the rig. (object absent)',
     'move     stage to 40 mm', 'prompt   Place the object in the rig. (object present)',
     'move     stage to 0 mm']
    """

    def shot(face: str, pass_: Literal["reference", "object"], pattern: str, depth: float | None) -> Iterator[Command]:
        yield Show(face, pattern)
        if settle_s is not None:
            yield Settle(settle_s)
        yield Capture(face, pass_, pattern, depth)

    name, positions = (None, [None]) if stage is None else (stage[0], _positions(stage[1]))
    # Captures at the first depth are the session's own (depth_mm None).
    depths = [(p, None if k == 0 else p) for k, p in enumerate(positions)]
    backdrops = [f for f, role in faces if role == "backdrop"]  # the camera cannot see a sidedrop: no reference
    at = None

    def move(position: float | None) -> Iterator[Command]:
        nonlocal at
        if position is not None and position != at:
            yield Move(name, position)
        at = position

    yield from move(positions[0])
    yield Prompt(REMOVE, object_present=False)
    for position, depth in depths:
        yield from move(position)
        for face in backdrops:
            for pattern in sequence:
                yield from shot(face, "reference", pattern.name, depth)
    yield Prompt(PLACE, object_present=True)
    for position, depth in reversed(depths):
        yield from move(position)
        for face in backdrops:
            for pattern in sequence:
                yield from shot(face, "object", pattern.name, depth)
    for face, role in faces:
        if role != "backdrop":
            for pattern in sequence:
                yield from shot(face, "object", pattern.name, None)


def _positions(positions: float | Sequence[float]) -> list[float]:
    return [float(positions)] if isinstance(positions, (int, float)) else [float(p) for p in positions]


REMOVE = "Remove the object from the rig."
PLACE = "Place the object in the rig."


def frame_key(capture: Capture) -> FrameKey:
    """The session's key of the frame a Capture stores (with its depth at a depth other than the first)."""
    if capture.depth_mm is None:
        return (capture.face, capture.pass_, capture.pattern)
    return (capture.face, capture.pass_, capture.pattern, depth_key(capture.depth_mm))


def depth_key(depth_mm: float) -> str:
    """The last part of a frame's key at a further depth (so ``"/".join(key)`` names it): ``"120mm"``."""
    return f"{depth_mm:g}mm"


def remaining(plan: Iterable[Command], stored: Collection[FrameKey]) -> list[Command]:
    """The commands still to run when the frames ``stored`` are already in the session.

    * a ``Capture`` whose frame is stored is dropped, and so are the ``Show``
      and ``Settle`` of its shot (the commands from a ``Show`` to its
      captures) when no capture of the shot is left;
    * a ``Prompt`` is kept if any capture is left before the next prompt,
      so the object is where the remaining captures need it (a resumed
      object pass asks again for the object to be placed);
    * a ``Move`` is kept if any capture is left before the next move, so a
      resumed session moves the stage straight to the depth of its first
      missing frame (and every later move is kept).

    Parameters
    ----------
    plan : iterable of Command
    stored : collection of FrameKey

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
            stop = next((j for j, b in enumerate(later) if isinstance(b[0], type(head))), len(later))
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
        at = "" if command.depth_mm is None else f" at {command.depth_mm:g} mm"
        return f"capture  {command.face}/{command.pass_}/{command.pattern}{at}"
    if isinstance(command, Prompt):
        return f"prompt   {command.message} (object {'present' if command.object_present else 'absent'})"
    if isinstance(command, Move):
        return f"move     {command.stage} to {command.position_mm:g} mm"
    raise TypeError(f"not a plan command: {command!r}")
