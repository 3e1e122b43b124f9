"""What to show and photograph for a photometric calibration, as data.

The capture daemon interprets the plan: for each :class:`Shot` it fills
``face`` with the uniform drive colour ``level`` (every other monitor dark),
photographs it at ``exposure_s`` and hands the photograph back keyed by the
shot (:func:`calibration.calibrate.calibrate`).

- On the reference face (the first, the backdrop) a ramp of uniform greys,
  black included, at every exposure of a bracket: a static scene under
  several exposures, from which the camera's response is recovered.
- On every face, at the base exposure: the grey ramp (the monitor's gamma and
  black level), the three primaries (the camera's cross-talk) and the two
  stripe colours of the patterns (the magenta/green balance of the face).
- Optionally, on the reference face at the base exposure, patterns rather
  than uniform colours (a :class:`Shot` with a ``pattern``): the Gray-code
  stripes of the sessions (with the ramp's black and white, the camera's
  registration to the backdrop) and a ChArUco board
  (:mod:`calibration.charuco`: the initial pose, cross-checked against that
  registration, and a focus figure).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from envmatte.errors import UsageError
from extraction.patterns import GREEN, MAGENTA, WHITE, Color

PRIMARIES: dict[str, Color] = {"red": (1.0, 0.0, 0.0), "green": (0.0, 1.0, 0.0), "blue": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class Shot:
    """Show ``level`` (an RGB drive in [0, 1]) on the whole of ``face``, photograph at ``exposure_s``.

    ``name`` is ``grey-<v>`` (a ramp step; ``grey-0.000`` is black), a
    primary (``red``, ``green``, ``blue``) or ``stripe-0`` / ``stripe-1``.
    A shot with a ``pattern`` shows that image instead (a session pattern's
    name such as ``stripe-x-3``, or a board's, ``charuco-4``); its name is the
    pattern's and ``level`` the brightest drive in it.
    """

    face: str
    name: str
    level: Color
    exposure_s: float
    pattern: str | None = None

    @property
    def key(self) -> str:
        """A file-name-safe label, unique within a plan: ``back/grey-0.500@0.01``."""
        return f"{self.face}/{self.name}@{self.exposure_s:.6g}"


def grey_name(value: float) -> str:
    """The shot name of a grey ramp step."""
    return f"grey-{value:.3f}"


def calibration_plan(
    faces: Sequence[str],
    *,
    exposure_s: float,
    greys: int = 6,
    stops: int = 4,
    stripe_colors: tuple[Color, Color] = (MAGENTA, GREEN),
    patterns: Sequence[str] = (),
) -> list[Shot]:
    """The shots of a photometric calibration.

    Parameters
    ----------
    faces : sequence of str
        Face names, the reference face (the backdrop) first.
    exposure_s : float
        Base exposure: the one sessions use, with the reference face's white
        unclipped.
    greys : int
        Steps of the grey ramp, black and white included (at least 3).
    stops : int
        The bracket runs from ``exposure_s / 2**stops`` to
        ``exposure_s * 2**stops`` in steps of x1.5 and x4/3 in turn.
    stripe_colors : pair of RGB triples
        The patterns' stripe colours (magenta and green).
    patterns : sequence of str
        Pattern names to photograph on the reference face at the base
        exposure, last (see the module notes).

    Returns
    -------
    list of Shot
        The bracket first, then face by face, then the patterns; no two shots share a key.

    Examples
    --------
    >>> plan = calibration_plan(["back", "left"], exposure_s=0.01, greys=3, stops=1)
    >>> [s.key for s in plan][:4]
    ['back/grey-0.000@0.005', 'back/grey-0.500@0.005', 'back/grey-1.000@0.005', 'back/grey-0.000@0.0075']
    >>> len(plan), plan[-1]
    (28, Shot(face='left', name='stripe-1', level=(0.0, 1.0, 0.0), exposure_s=0.01))
    """
    if not faces or len(set(faces)) != len(faces):
        raise UsageError(f"faces must be distinct names, the reference face first; got {list(faces)}")
    if not exposure_s > 0:
        raise UsageError(f"exposure_s must be positive, got {exposure_s}")
    if greys < 3 or stops < 1:
        raise UsageError(f"need greys >= 3 and stops >= 1, got greys={greys}, stops={stops}")
    ramp = [i / (greys - 1) for i in range(greys)]
    # Steps of x1.5 and x4/3 in turn: with every ratio a power of one number (2, say) the
    # response could only be recovered up to a wobble periodic in log exposure.
    bracket = [exposure_s * 2.0**k * m for k in range(-stops, stops) for m in (1.0, 1.5)] + [exposure_s * 2.0**stops]
    shots = [Shot(faces[0], grey_name(v), (v, v, v), t) for t in bracket for v in ramp]
    for face in faces:
        if face != faces[0]:
            shots += [Shot(face, grey_name(v), (v, v, v), exposure_s) for v in ramp]
        shots += [Shot(face, name, level, exposure_s) for name, level in PRIMARIES.items()]
        shots += [Shot(face, f"stripe-{i}", tuple(c), exposure_s) for i, c in enumerate(stripe_colors)]
    shots += [Shot(faces[0], name, WHITE, exposure_s, pattern=name) for name in dict.fromkeys(patterns)]
    return shots
