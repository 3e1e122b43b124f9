"""The capture pattern sequence of one face, as plain data.

A face (one monitor) is photographed under two solid backdrops and under
one-dimensional Gray-code stripe patterns in magenta and green (Zongker et al.
1999, section 3): vertical stripes, whose colour varies along columns, find the
left and right edges ``l, r`` of a pixel's rectangle; horizontal stripes, which
vary along rows, find ``t, b``.

With ``levels = ceil(log2(resolution))`` every texel of an axis has its own
Gray code, so the sequence resolves one texel (512 texels -> 9 levels per
axis). Fewer levels trade resolution for fewer photographs.

The sequence is shared by the rig (what to show), the simulator (what to
render) and the extractor (what each photograph is); it serialises to JSON.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from typing import Iterator, Literal

import numpy as np

from envmatte.errors import PatternError
from envmatte.frame_code import fits

Color = tuple[float, float, float]

#: The names of the two solid backdrops, ``B`` and ``B'`` of equations (2) and (3).
FIRST_SOLID, SECOND_SOLID = "solid-0", "solid-1"
Axis = Literal["x", "y"]

#: Magenta and green: orthogonal in RGB and of similar luminance (section 3).
MAGENTA: Color = (1.0, 0.0, 1.0)
GREEN: Color = (0.0, 1.0, 0.0)
#: Solid backdrops whose difference is 1 in every channel, so B - B' never
#: comes near zero.
WHITE: Color = (1.0, 1.0, 1.0)
BLACK: Color = (0.0, 0.0, 0.0)


def gray_code(index: np.ndarray) -> np.ndarray:
    """Binary-reflected Gray code of non-negative integers.

    Parameters
    ----------
    index : ndarray of int
        Texel indices.

    Returns
    -------
    ndarray of int
        ``index ^ (index >> 1)``: neighbouring indices differ in one bit.

    Examples
    --------
    >>> gray_code(np.arange(4)).tolist()
    [0, 1, 3, 2]
    """
    index = np.asarray(index)
    return index ^ (index >> 1)


def full_levels(resolution: int) -> int:
    """Number of Gray-code bits that give every texel of an axis its own code."""
    return max(1, math.ceil(math.log2(resolution)))


@dataclass(frozen=True)
class Pattern:
    """One image of the sequence.

    ``kind`` is ``"solid"`` (``index`` 0 or 1: the two solid backdrops) or
    ``"stripe"``; a stripe has an ``axis`` (``"x"``: vertical stripes varying
    along columns; ``"y"``: horizontal stripes varying along rows) and a Gray
    code ``bit`` (0 is the finest).
    """

    name: str
    kind: Literal["solid", "stripe"]
    index: int = 0
    axis: Axis | None = None
    bit: int | None = None


@dataclass(frozen=True)
class PatternSequence:
    """The patterns shown on one face, and how to draw them.

    Parameters
    ----------
    resolution : int
        Texels per side of the square pattern texture.
    levels : int, optional
        Gray-code levels per axis, the coarsest first; defaults to
        :func:`full_levels` of ``resolution``.
    solid_colors : pair of RGB triples
        The two solid backdrops ``B`` and ``B'``.
    stripe_colors : pair of RGB triples
        Colours of a stripe whose Gray-code bit is 0 and 1.
    frame_code : bool
        Whether the rig draws the frame code (:mod:`extraction.frame_code`)
        in the backdrop monitor's margin, below the pattern region, with
        every pattern; the patterns themselves are unchanged.
    """

    resolution: int
    levels: int = 0
    solid_colors: tuple[Color, Color] = (WHITE, BLACK)
    stripe_colors: tuple[Color, Color] = (MAGENTA, GREEN)
    frame_code: bool = False

    def __post_init__(self) -> None:
        if self.resolution < 2:
            raise PatternError(f"resolution must be at least 2 texels, got {self.resolution}")
        most = full_levels(self.resolution)
        if self.levels == 0:
            object.__setattr__(self, "levels", most)
        if not 1 <= self.levels <= most:
            raise PatternError(
                f"levels must be between 1 and {most} for a resolution of "
                f"{self.resolution} texels, got {self.levels}"
            )
        for field in ("solid_colors", "stripe_colors"):
            pair = tuple(tuple(float(v) for v in c) for c in getattr(self, field))
            if len(pair) != 2 or any(len(c) != 3 or not all(0.0 <= v <= 1.0 for v in c) for c in pair):
                raise PatternError(f"{field} must be two RGB triples with values in [0, 1]")
            object.__setattr__(self, field, pair)
        if self.frame_code and not fits(self.resolution):
            raise PatternError(
                f"the frame code does not fit on a backdrop of {self.resolution} texels; "
                "turn frame_code off or raise the resolution"
            )
        gap = np.abs(np.subtract(*self.solid_colors))
        if gap.min() < 0.25:
            raise PatternError(
                "solid_colors must differ by at least 0.25 in every channel "
                f"(B - B' = {gap.tolist()}); otherwise R and F cannot be solved for"
            )

    @property
    def bits(self) -> range:
        """Gray-code bits in use, the coarsest first."""
        most = full_levels(self.resolution)
        return range(most - 1, most - 1 - self.levels, -1)

    @property
    def patterns(self) -> tuple[Pattern, ...]:
        """Every pattern in capture order: two solids, then x stripes, then y."""
        solids = tuple(Pattern(name, "solid", index=i) for i, name in enumerate((FIRST_SOLID, SECOND_SOLID)))
        stripes = tuple(
            Pattern(f"stripe-{axis}-{bit}", "stripe", axis=axis, bit=bit)
            for axis in ("x", "y")
            for bit in self.bits
        )
        return solids + stripes

    def __iter__(self) -> Iterator[Pattern]:
        return iter(self.patterns)

    def __len__(self) -> int:
        return 2 + 2 * self.levels

    def pattern(self, name: str) -> Pattern:
        """The pattern called ``name``; raises :class:`PatternError` if unknown."""
        for p in self.patterns:
            if p.name == name:
                return p
        raise PatternError(
            f"no pattern named {name!r} in this sequence; known: "
            + ", ".join(p.name for p in self.patterns)
        )

    def stripes(self, axis: Axis) -> tuple[Pattern, ...]:
        """The stripe patterns of one axis, the coarsest first."""
        return tuple(p for p in self.patterns if p.axis == axis)

    def profile(self, pattern: Pattern) -> np.ndarray:
        """Colour along the varying axis of a pattern.

        Returns
        -------
        ndarray of shape (resolution, 3), float32
            Row ``k`` is the colour of texel column ``k`` (axis ``x``) or
            texel row ``k`` (axis ``y``); constant for a solid.
        """
        n = self.resolution
        if pattern.kind == "solid":
            return np.tile(np.float32(self.solid_colors[pattern.index]), (n, 1))
        return np.float32(self.stripe_colors)[self.stripe_bits(pattern.bit)]

    def stripe_bits(self, bit: int) -> np.ndarray:
        """Which stripe colour each texel of an axis shows at Gray-code ``bit``.

        Returns
        -------
        ndarray of shape (resolution,), int64
            0 or 1: the index into ``stripe_colors``.

        Examples
        --------
        >>> PatternSequence(resolution=8).stripe_bits(1).tolist()
        [0, 0, 1, 1, 1, 1, 0, 0]
        """
        return (gray_code(np.arange(self.resolution, dtype=np.int64)) >> bit) & 1

    def render(self, pattern: Pattern | str) -> np.ndarray:
        """The pattern as a displayable texture.

        Returns
        -------
        ndarray of shape (resolution, resolution, 3), float32
            Row-major image, row 0 at the top, values in [0, 1].
        """
        if isinstance(pattern, str):
            pattern = self.pattern(pattern)
        n = self.resolution
        line = self.profile(pattern)
        if pattern.axis == "y":
            return np.ascontiguousarray(np.broadcast_to(line[:, None, :], (n, n, 3)))
        return np.ascontiguousarray(np.broadcast_to(line[None, :, :], (n, n, 3)))

    def to_dict(self) -> dict:
        """Plain-data description, with the derived pattern list for readers."""
        d = asdict(self)
        d["patterns"] = [asdict(p) for p in self.patterns]
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_dict(cls, data: dict) -> "PatternSequence":
        """Inverse of :meth:`to_dict`; checks a listed pattern list matches."""
        try:
            seq = cls(
                resolution=int(data["resolution"]),
                levels=int(data.get("levels", 0)),
                solid_colors=tuple(tuple(c) for c in data.get("solid_colors", (WHITE, BLACK))),
                stripe_colors=tuple(tuple(c) for c in data.get("stripe_colors", (MAGENTA, GREEN))),
                frame_code=bool(data.get("frame_code", False)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise PatternError(f"invalid pattern sequence description: {exc!r}") from exc
        listed = data.get("patterns")
        if listed is not None and [p.get("name") for p in listed] != [p.name for p in seq.patterns]:
            raise PatternError("the listed patterns do not match the sequence's resolution and levels")
        return seq

    @classmethod
    def from_json(cls, text: str) -> "PatternSequence":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise PatternError(f"pattern sequence is not valid JSON: {exc}") from exc
        return cls.from_dict(data)
