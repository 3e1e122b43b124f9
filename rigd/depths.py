"""The mattes of a session's backdrop depths joined into one depth-corrected matte.

The plan (:mod:`rigd.plan`) captures the backdrop at every depth of the
profile's ``stage.depths_mm``; each depth's photographs extract into a matte
of their own. The first depth is the near one (its matte holds every face),
the last the far one, and with three depths the second is the third depth
that decides each pixel's connection (:func:`extraction.depth.join_mattes`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from envmatte.errors import ExtractionError
from extraction.depth import join_mattes
from extraction.matte import EnvironmentMatte


def join_depths(
    mattes: Mapping[float, EnvironmentMatte],
    positions_mm: Sequence[float],
    *,
    texels: int,
    connection: str = "orientation",
    perspective_mm: float | None = None,
) -> EnvironmentMatte:
    """One depth-corrected matte from the mattes of two or three depths.

    Parameters
    ----------
    mattes : mapping of depth (mm) to EnvironmentMatte
        In the order of the profile's ``stage.depths_mm``: near, far, or
        near, middle, far.
    positions_mm : sequence of float
        The stage positions read back at each depth, in the same order.
    texels, connection, perspective_mm
        As for :func:`extraction.depth.join_mattes` (a third-depth
        connection needs three depths).

    Raises
    ------
    ExtractionError
        For other than two or three depths.
    """
    depths = list(mattes)
    if len(depths) not in (2, 3) or len(positions_mm) != len(depths):
        raise ExtractionError(
            f"a depth-corrected matte joins 2 or 3 depths with a position each, got depths {depths} and "
            f"positions {list(positions_mm)}; list 2 or 3 depths in the profile's stage.depths_mm"
        )
    near, far = depths[0], depths[-1]
    middle = depths[1] if len(depths) == 3 else None
    order = [positions_mm[0], positions_mm[-1], *([positions_mm[1]] if middle is not None else [])]
    return join_mattes(
        mattes[near], mattes[far], depths_mm=(near, far), positions_mm=order, texels=texels,
        connection=connection, middle=None if middle is None else mattes[middle], middle_mm=middle,
        perspective_mm=perspective_mm,
    )  # fmt: skip
