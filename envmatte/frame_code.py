"""The frame code's layout, shared by the displays that draw it and the checks that read it.

What the code is and why it lies in the monitor's margin:
:mod:`extraction.frame_code`. Positions are in the pattern's texels: texel
``(row, col)`` of the pattern region covers ``[col, col + 1) x [row, row +
1)``, rows growing downward past the region's ``resolution`` into the margin
below it.
"""

from __future__ import annotations

import numpy as np

#: White guard, black guard, eight value bits (most significant first), parity.
CELLS = 11
BITS = 8
#: A read bit must lie at least this far from the half-way level between the guards.
SURE = 0.25


def cell_size(resolution: int) -> int:
    """Side of a code cell in texels: four at least, so a camera with a pixel or more a texel sees each cell's inside.

    Examples
    --------
    >>> cell_size(64), cell_size(128), cell_size(512)
    (4, 5, 21)
    """
    return max(4, resolution // 24)


def gap(resolution: int) -> int:
    """Texel rows between the pattern region's bottom edge and the code (so a blurred edge does not reach it)."""
    return max(2, cell_size(resolution) // 2)


def fits(resolution: int) -> bool:
    """Whether the code's row is no wider than the pattern region (44 texels at least).

    Examples
    --------
    >>> fits(32), fits(64)
    (False, True)
    """
    return CELLS * cell_size(resolution) <= resolution


def code_box(resolution: int) -> tuple[int, int, int, int]:
    """``(row0, row1, col0, col1)``: the code's texels, below the region's left part (rows ``>= resolution``).

    Examples
    --------
    >>> code_box(128)
    (130, 135, 0, 55)
    """
    c, g = cell_size(resolution), gap(resolution)
    return resolution + g, resolution + g + c, 0, CELLS * c


def margin_rows(resolution: int) -> int:
    """Texel rows below the pattern region that the code needs (its gap and its cells).

    Examples
    --------
    >>> margin_rows(64), margin_rows(512)
    (6, 31)
    """
    return code_box(resolution)[1] - resolution


def margin_problem(
    resolution: int, screen: tuple[int, int], region: tuple[int, int, int, int] | None
) -> str | None:
    """Why a monitor cannot show the code below its pattern region, or None where it can.

    Parameters
    ----------
    resolution : int
        Texels per side of the patterns.
    screen : (width, height)
        The monitor's pixels.
    region : (x, y, w, h) or None
        The pattern region in the monitor (None: the whole screen, no margin).

    Examples
    --------
    >>> margin_problem(512, (1920, 1200), (448, 88, 1024, 1024)) is None
    True
    >>> margin_problem(128, (128, 128), None)
    'the frame code needs 7 texels (7 pixels) below the pattern region, the monitor has 0'
    """
    if not fits(resolution):
        return f"the frame code needs {CELLS * cell_size(resolution)} texels across, the patterns have {resolution}"
    x, y, w, h = region if region is not None else (0, 0, *screen)
    scale = w / resolution
    rows = margin_rows(resolution)
    need = int(np.ceil(rows * scale))
    below = screen[1] - (y + h)
    if need > below:
        return f"the frame code needs {rows} texels ({need} pixels) below the pattern region, the monitor has {below}"
    return None


def levels(value: int) -> np.ndarray:
    """``(CELLS,) float32``: each cell's display level (1 white, 0 black), guards first.

    Examples
    --------
    >>> levels(3).astype(int).tolist()
    [1, 0, 0, 0, 0, 0, 0, 0, 1, 1, 0]
    """
    if not 1 <= value <= 255:
        raise ValueError(f"a frame code is 1 to 255, got {value}")
    bits = [(value >> k) & 1 for k in range(BITS - 1, -1, -1)]
    return np.float32([1, 0, *bits, sum(bits) % 2])


def decode(means: np.ndarray) -> tuple[int | None, str]:
    """The value the cells' measured levels say: ``(value, "")``, or ``(None, why)`` where unsure.

    Parameters
    ----------
    means : (CELLS,) float
        Each cell's mean level (any linear unit), guards first.

    Examples
    --------
    >>> decode(levels(41) * 0.8 + 0.1)
    (41, '')
    >>> decode(np.full(CELLS, 0.5))[0] is None
    True
    """
    means = np.asarray(means, np.float64)
    white, black = means[0], means[1]
    contrast = white - black
    if not contrast > 0:
        return None, "the guards are not white over black"
    level = (means[2:] - black) / contrast
    unsure = np.abs(level - 0.5) < SURE
    if unsure.any():
        return None, f"{int(unsure.sum())} code cell(s) half-way between black and white"
    bits = (level > 0.5).astype(int)
    if bits[:-1].sum() % 2 != bits[-1]:
        return None, "the code's parity does not hold"
    return int("".join(map(str, bits[:-1])), 2), ""
