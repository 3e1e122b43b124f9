"""The knobs of extraction (Zongker et al. 1999, section 3), as plain data."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from envmatte.errors import UsageError


@dataclass(frozen=True)
class ExtractionSettings:
    """Thresholds and search sizes of :func:`extraction.extract.extract_matte`.

    Parameters
    ----------
    eps : float
        Coverage threshold (section 3.1): a pixel is covered if, for any
        pattern, object and reference photograph differ by more than ``eps``
        in any channel. A floor: on a camera whose measured noise would
        cross it, the threshold rises to 7 times the noise
        (:func:`extraction.coverage.coverage_threshold`).
    guard : float
        Where the two solid backdrops differ by less than this in a channel,
        ``|B - B'| < guard``, equation (2) would divide by almost zero: the
        channel is not solved and gets ``R = 0``.
    coarse_cells : int
        At most this many cells per axis in the exhaustive coarse interval
        search (section 3.3); a cell is a power-of-two block of texels.
    depth : int or None
        Refinement levels after the coarse search, each halving the cell;
        ``None`` refines down to one photograph pixel.
    alpha_steps : int
        Boundary pixels try ``alpha`` in ``{0, 1/alpha_steps, ..., 1}``; the
        paper's nine values are ``alpha_steps = 8``.
    r_min : float
        A face whose ``|R|`` is below this in every channel of a pixel gets
        ``R = 0`` and an empty rectangle: the pixel sees nothing of it.
    subtexel : int
        Rectangle sides are refined to ``2**-subtexel`` of a cell (texel)
        where the photographs say more than the noise
        (:func:`extraction.intervals.refine_fraction`); 0 keeps whole cells.
    select : bool
        Each pixel keeps a face's rectangle only where it explains the
        photographs by more than its parameters cost against the camera's
        noise (:mod:`extraction.tiles`); False keeps every rectangle the
        ``r_min`` rule lets through.
    gaussian : bool
        Also fit each face an axis-aligned Gaussian footprint (the seed's
        section 5, :mod:`extraction.gaussian`) and keep it where it explains
        the photographs better than the box.
    regions : bool
        Pixels one box leaves unexplained may take two rectangles of a face
        with their own coefficients, where they pay for themselves (the
        seed's figure 9, :mod:`extraction.regions`).
    tile_pixels : int or None
        Covered pixels per tile, the unit of work of the extraction pool;
        with photographs read by windows it bounds what a worker holds
        (:mod:`extraction.windows`). None: :data:`extraction.extract.TILE_PIXELS`.
    """

    eps: float = 0.03
    guard: float = 0.05
    coarse_cells: int = 16
    depth: int | None = None
    alpha_steps: int = 8
    r_min: float = 0.01
    subtexel: int = 3
    select: bool = True
    gaussian: bool = False
    regions: bool = False
    tile_pixels: int | None = None

    def __post_init__(self) -> None:
        for name in ("eps", "guard", "r_min"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value >= 0):
                raise UsageError(f"extraction setting {name} must be a number >= 0, got {value!r}")
        if self.guard <= 0:
            raise UsageError(f"extraction setting guard must be > 0 (it guards a division), got {self.guard!r}")
        for name in ("select", "gaussian", "regions"):
            if not isinstance(getattr(self, name), bool):
                raise UsageError(f"extraction setting {name} must be true or false, got {getattr(self, name)!r}")
        if not (isinstance(self.subtexel, int) and 0 <= self.subtexel <= 8):
            raise UsageError(f"extraction setting subtexel must be an integer 0 to 8, got {self.subtexel!r}")
        for name in ("coarse_cells", "alpha_steps"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise UsageError(f"extraction setting {name} must be an integer >= 1, got {value!r}")
        if self.tile_pixels is not None and not (isinstance(self.tile_pixels, int) and self.tile_pixels >= 1):
            raise UsageError(f"extraction setting tile_pixels must be None or an integer >= 1, got {self.tile_pixels!r}")
        if self.depth is not None and not (isinstance(self.depth, int) and self.depth >= 0):
            raise UsageError(f"extraction setting depth must be None or an integer >= 0, got {self.depth!r}")

    def to_dict(self) -> dict:
        """Plain JSON-able values, for a matte's ``meta``."""
        return asdict(self)
