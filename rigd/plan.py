"""A capture session as data: a generator of small commands that an engine interprets.

The same plan drives the real rig, the virtual rig, dry runs (list the
commands), progress (count the captures) and resume (skip captures whose
frames are stored).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Literal, Sequence, Union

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


Command = Union[Show, Capture, Prompt]


def capture_plan(
    sequence: PatternSequence, faces: Sequence[tuple[str, str]]
) -> Iterator[Command]:
    """Commands of a whole session.

    Parameters
    ----------
    sequence : PatternSequence
        Patterns shown on every face.
    faces : sequence of (name, role)
        The backdrop first (role ``"backdrop"``), then sidedrops.

    Yields
    ------
    Show, Capture or Prompt
        The reference pass (backdrop alone), an operator prompt to place the
        object, then the object pass over every face.
    """
    yield Prompt("Remove the object from the rig.", object_present=False)
    for name, role in faces:
        if role == "backdrop":  # the camera cannot see a sidedrop: no reference
            for pattern in sequence:
                yield Show(name, pattern.name)
                yield Capture(name, "reference", pattern.name)
    yield Prompt("Place the object in the rig.", object_present=True)
    for name, _ in faces:
        for pattern in sequence:
            yield Show(name, pattern.name)
            yield Capture(name, "object", pattern.name)
