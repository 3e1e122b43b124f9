"""Environment matting: from photographs to an environment matte (Zongker et al. 1999, section 3).

The four stages of section 3, per call of :func:`extract_matte`:

1. coarse coverage and the background / boundary / foreground classes from
   the backdrop's reference and object photographs (:mod:`.coverage`);
2. the texture profiles of the stripes as prefix sums, from the backdrop's
   reference photographs, which stand in for every face's (:mod:`.intervals`);
3. per tile of covered pixels and per face, ``R`` from the two solids
   (equation 2), then the rectangle and, on the boundary, ``alpha``
   (:func:`.tiles.solve_tile`), mapped over an executor if one is given;
4. ``F`` from the backdrop's solve (:mod:`.tiles`), and where no face has
   a rectangle and ``alpha = 1`` the mean of every face's photographs.

Background pixels get ``alpha = 0``, ``F = 0``, and ``R = 0`` with no
rectangle for every face. Their residual is that of this empty model: the
backdrop's ``C^j = B^j``, and a sidedrop's constant ``C^j = C``.

Per face: stages 1 and 2 need only the backdrop, and a sidedrop's solve
only its own object photographs besides, so a rig may call
:func:`prepare` once the backdrop is photographed, :func:`solve_face` as
each face's photographs arrive, and :func:`assemble` at the end;
:func:`extract_matte` is the three in one call.
"""

from __future__ import annotations

import concurrent.futures
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from envmatte.errors import ExtractionError
from extraction.coefficients import foreground
from extraction.coverage import (
    BACKGROUND, BOUNDARY, classify, coverage_threshold, noise_level, squares_variance,
)
from extraction.frame import CameraFrame, camera_profiles, cell_bounds, own_cells, stripe_fractions
from extraction.gaussian import blurred_table, sigmas
from extraction.intervals import axis_grid, prefix_sums
from extraction.matte import BOX, GAUSSIAN, OPAQUE, TWO_BOXES, UNEXPLAINED, EnvironmentMatte
from extraction.patterns import FIRST_SOLID, SECOND_SOLID, PatternSequence
from extraction.settings import ExtractionSettings
from extraction.tiles import AxisSetup, FaceSetup, PixelTile, TileResult, box_penalty, pin_to_black, solve_tile
from extraction.windows import (
    BandStatistics, BandTask, FaceFrames, Frame, WindowTask, Whole, bands, pixel_tile, prepare_band, solve_window,
)

#: Covered pixels per tile unless the settings say (``tile_pixels``): large
#: enough that a tile's fixed costs (pickling its setup for a process pool,
#: reading its rows of every frame) stay small; small enough that a face of
#: a million covered pixels makes dozens of tiles, which balance over a
#: pool's workers (9 tiles over 2 do not), and keep a progress bar moving.
#: The interval tables are built once per face and worker, not per tile.
TILE_PIXELS = 16384
#: Pixels per band (whole rows) of the backdrop's preparation (:func:`prepare`):
#: bounds what a band holds, a few photographs' bands at a time; an image
#: of up to this many pixels is one band.
PREPARE_PIXELS = 1 << 20
#: Background pixels per piece of the empty model's residual of a face given
#: as :class:`~extraction.windows.FaceFrames`: bounds what that step holds.
RESIDUAL_PIXELS = 1 << 18


@dataclass
class FacePhotos:
    """The photographs of one face, by pattern name.

    Attributes
    ----------
    name : str
        The face, e.g. ``"back"``, ``"left"``, ``"right"``.
    objects : Mapping[str, ndarray]
        Pattern name -> the object photographed while this face shows it,
        ``(H, W, 3) float32``, linear; in the backdrop's texture frame, or
        the camera's with a :class:`~extraction.frame.CameraFrame`.
    references : Mapping[str, ndarray] or None
        Pattern name -> the backdrop alone; the backdrop only (the camera
        cannot see a sidedrop).
    """

    name: str
    objects: Mapping[str, np.ndarray]
    references: Mapping[str, np.ndarray] | None = None


@dataclass(frozen=True)
class Preparation:
    """What every face's solve shares, from the backdrop's photographs alone.

    Made by :func:`prepare` as soon as the backdrop's reference and object
    passes exist, so a rig can solve the backdrop (and later each sidedrop,
    :func:`solve_face`) while it is still photographing the other faces.

    Attributes
    ----------
    sequence : PatternSequence
    settings : ExtractionSettings
    backdrop : FacePhotos
        The backdrop's photographs, checked, as float32.
    labels : (H, W) int
        Background / boundary / foreground classes (section 3.1).
    axes : (AxisSetup, AxisSetup)
        Texture profiles (prefix sums) and search grids, x then y: over
        photograph pixels in the texture frame, over texels in a camera's.
    frame : CameraFrame or None
        Where each pixel sees the backdrop; None for the texture frame.
    own : (N, 4) int64
        Each covered pixel's directly seen cell of the profiles (lo_x, hi_x,
        lo_y, hi_y), in the order of ``chunks`` joined (the others' are not
        needed: a camera-sized face's would be gigabytes).
    colors : (2, 3) float64 or None
        In a camera's frame, the stripe colours as fractions of ``B - B'``
        (:func:`extraction.frame.stripe_fractions`), the profiles' units.
    alphas : (k,) float64
    chunks : list of (P,) int64
        The covered pixels' flat indices, one array per tile.
    noise : float
        The camera noise measured on the backdrop's reference photograph of
        ``solid-0``, its first band of rows (:data:`PREPARE_PIXELS`,
        :func:`extraction.coverage.noise_level`).
    variance : float
        The noise variance of a residual value, measured on the background
        pixels (:func:`extraction.coverage.residual_variance`): what the
        per-pixel criteria of :mod:`extraction.tiles` are judged against.
    threshold : float
        The coverage threshold used: ``eps``, or more on a noisier camera.
    seconds : float
        Time :func:`prepare` took.
    frames : FaceFrames or None
        The backdrop's photographs as frames that read themselves, when it
        was given so: tiles then read their pixels themselves
        (:mod:`extraction.windows`), and ``backdrop`` reads whole
        photographs only when asked for one.
    empty : (H*W,) float32 or None
        The backdrop's residual of the empty model at every pixel, the
        backdrop seen straight through (its background pixels' residual).
    """

    sequence: PatternSequence
    settings: ExtractionSettings
    backdrop: FacePhotos
    labels: np.ndarray
    axes: tuple[AxisSetup, AxisSetup]
    frame: CameraFrame | None
    own: np.ndarray
    colors: np.ndarray | None
    alphas: np.ndarray
    chunks: list[np.ndarray]
    noise: float
    threshold: float
    seconds: float
    variance: float = 0.0
    frames: FaceFrames | None = None
    empty: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.labels.shape

    @property
    def cells(self) -> tuple[int, int]:
        """Cells of the profiles along ``x`` and ``y``: what rectangles are counted in."""
        return tuple(axis.prefix.shape[0] - 1 for axis in self.axes)

    def setup(self, backdrop: bool) -> FaceSetup:
        """The :class:`FaceSetup` of the backdrop (True) or of any sidedrop (False)."""
        s = self.settings
        return FaceSetup(
            axes=self.axes, backdrop=backdrop, alphas=self.alphas, guard=s.guard, r_min=s.r_min,
            photos=len(self.sequence), subtexel=s.subtexel, variance=self.variance, select=s.select,
            pin=not backdrop and not np.any(np.asarray(self.sequence.solid_colors[1])),
            regions=s.regions,
        )


@dataclass(frozen=True)
class FaceSolution:
    """One face of the matte, solved: full-image arrays ready to assemble, and what only
    :func:`assemble` reads, at the covered pixels alone.

    Attributes
    ----------
    name : str
    alpha : (H*W,) float32 or None
        The backdrop's coverage; None for a sidedrop (alpha is the backdrop's).
    R : (H*W, 3) float32
    A : (H*W, 4) float32
        Rectangles as texture fractions.
    residual : (H*W,) float32
        Including the empty model's residual on background pixels.
    tiles : int
    seconds : float
    unexplained : (H*W,) bool or None
        Pixels whose best model leaves more than noise (:mod:`.tiles`).
    gaussian : (H*W,) bool or None
        Pixels whose rectangle is a Gaussian footprint's.
    F : (H*W, 3) float32 or None
        The backdrop's foreground colour from its solve (:mod:`.tiles`), 0
        at background pixels; None for a sidedrop, or to take equation (3)
        from the solids.
    black : (N, 3) float32 or None
        The backdrop's colour of every covered pixel with every monitor
        black (:attr:`~extraction.tiles.TileResult.black`), in the order of
        :attr:`Preparation.chunks` joined; None for a sidedrop.
    sums : ((n,) int64, (n, 7, 3) float64) or None
        A sidedrop's pixels with a colour fit and its sums, for
        :func:`~extraction.tiles.pin_to_black` in :func:`assemble`.
    level : (N, 3) float32 or None
        ``F`` as this face's photographs alone tell it where it has no
        rectangle (:attr:`~extraction.tiles.TileResult.level`), at the
        covered pixels as ``black``.
    R2, A2 : (H*W, 3) and (H*W, 4) float32, or None
        A second region's coefficient and rectangle (texture fractions)
        where a pixel sees two (:mod:`.regions`), else 0; None where none was searched.
    """

    name: str
    alpha: np.ndarray | None
    R: np.ndarray
    A: np.ndarray
    residual: np.ndarray
    tiles: int
    seconds: float
    unexplained: np.ndarray | None = None
    gaussian: np.ndarray | None = None
    F: np.ndarray | None = None
    black: np.ndarray | None = None
    sums: tuple[np.ndarray, np.ndarray] | None = None
    level: np.ndarray | None = None
    R2: np.ndarray | None = None
    A2: np.ndarray | None = None


def prepare(
    sequence: PatternSequence,
    backdrop: FacePhotos | FaceFrames,
    settings: ExtractionSettings = ExtractionSettings(),
    *,
    frame: CameraFrame | None = None,
    executor: concurrent.futures.Executor | None = None,
) -> Preparation:
    """Coverage, classes, texture profiles and tiles from the backdrop's photographs (stages 1 and 2).

    Parameters
    ----------
    sequence, backdrop, settings
        As for :func:`extract_matte`. A backdrop given as
        :class:`~extraction.windows.FaceFrames` is read band by band of
        rows (:func:`~extraction.windows.prepare_band`), over ``executor``
        if one is given, and its faces' tiles read their own pixels.
    frame : CameraFrame, optional
        Where the camera's pixels see the backdrop (from registration); the
        photographs are then on the camera's pixel grid and rectangles are
        searched over texels (:mod:`extraction.frame`). Without it the
        photographs are in the backdrop's texture frame.
    executor : concurrent.futures.Executor, optional
        Runs the bands of a backdrop given as frames; photographs in memory
        are prepared here.

    Raises
    ------
    ExtractionError
        As :func:`extract_matte`, for the backdrop's photographs, or if the
        frame is of another shape than the photographs.
    """
    start = time.perf_counter()
    back = _checked(sequence, [backdrop])[0]
    frames = back if isinstance(back, FaceFrames) else None
    if frames is not None:
        back = _read_whole(frames)
    refs = back.references
    photos = frames or back
    shape = _shape(photos.references[FIRST_SOLID])[:2]
    rows = max(1, PREPARE_PIXELS // shape[1])
    # The noise from the first band's rows: a reference photograph is the same backdrop all over, and a
    # camera-sized one read whole (in float64, as noise_level works) would be gigabytes.
    first = photos.references[FIRST_SOLID]
    head = first[:rows] if isinstance(first, np.ndarray) else first.at(slice(0, min(rows, shape[0]) * shape[1]))
    noise = noise_level(head.reshape(-1, shape[1], 3))
    del first, head
    threshold = coverage_threshold(settings.eps, noise)
    stripes = tuple(tuple(p.name for p in sequence.stripes(axis)) for axis in "xy") if frame is None else ((), ())
    tasks = [
        (BandTask(photos.name, photos.objects, photos.references, tuple(p.name for p in sequence), stripes,
                  (top, min(top + rows, shape[0])), shape[1], threshold),)
        for top in range(0, shape[0], rows)
    ]
    stats: list[BandStatistics] = _run(prepare_band, tasks, executor if frames is not None else None, None)
    labels = classify(np.concatenate([s.covered for s in stats]))
    if frame is None:
        colors = None
        across = stats[0].sums[0]
        for s in stats[1:]:  # band after band, in order: the same sums whatever ran them
            across = across + s.sums[0]
        tables = [across / shape[0], np.concatenate([s.sums[1] for s in stats], axis=1)]
        direct = own_cells(shape)
    else:
        if frame.shape != shape:
            raise ExtractionError(
                f"the camera frame is {frame.shape[0]} x {frame.shape[1]} pixels but the photographs are "
                f"{shape[0]} x {shape[1]}; register the session again"
            )
        colors = stripe_fractions(sequence, refs, frame, guard=settings.guard)
        tables = [camera_profiles(sequence, axis, colors) for axis in "xy"]
        direct = frame.direct
    axes = tuple(
        AxisSetup(
            prefix=prefix_sums(table),
            grid=axis_grid(
                table.shape[1], texels=sequence.resolution, coarse_cells=settings.coarse_cells, depth=settings.depth
            ),
            **({"blurred": blurred_table(table, sigmas(table.shape[1])), "ladder": sigmas(table.shape[1])}
               if settings.gaussian else {}),
        )
        for table in tables
    )
    pixels = np.flatnonzero(labels.ravel() != BACKGROUND)
    # Band by band, the full-image arrays of a camera-sized face not made: the background's squares, and
    # the covered pixels' own cells (from one band's pixels at a time).
    squares = [s.squares[labels[slice(*t.rows)].ravel() == BACKGROUND] for s, (t,) in zip(stats, tasks)]
    variance = squares_variance(np.concatenate(squares), noise=noise)
    cells = tuple(t.shape[1] for t in tables)
    own = [cell_bounds(direct.reshape(-1, 4)[piece], cells) for piece in bands(pixels, PREPARE_PIXELS)]
    empty = np.concatenate([s.empty for s in stats])
    del squares, stats, direct
    size = settings.tile_pixels or TILE_PIXELS
    return Preparation(
        sequence=sequence,
        settings=settings,
        backdrop=back,
        labels=labels,
        axes=axes,
        frame=frame,
        own=np.concatenate(own) if own else np.zeros((0, 4), np.int64),
        colors=colors,
        alphas=np.linspace(0.0, 1.0, settings.alpha_steps + 1),
        chunks=bands(pixels, size),
        noise=noise,
        threshold=threshold,
        seconds=time.perf_counter() - start,
        variance=variance,
        frames=frames,
        empty=empty,
    )


def _face_tasks(
    prep: Preparation, face: FacePhotos | FaceFrames, backdrop: bool
) -> tuple[Callable[..., TileResult], list[tuple[FaceSetup, PixelTile | WindowTask]]]:
    """The function that solves a tile and its (setup, tile) arguments for every tile of one face.

    :func:`solve_tile` of tiles cut from photographs in memory, or, for
    frames that read themselves, :func:`~extraction.windows.solve_window`
    of tasks that say where each tile reads.
    """
    setup = prep.setup(backdrop)
    boundary = prep.labels.ravel() == BOUNDARY
    stripes = tuple(tuple(p.name for p in prep.sequence.stripes(axis)) for axis in "xy")
    camera = prep.colors is not None
    ends = np.cumsum([0, *map(len, prep.chunks)])
    owns = [prep.own[a:b] for a, b in zip(ends[:-1], ends[1:])]
    if prep.frames is None:
        refs = prep.backdrop.references
        return solve_tile, [
            (setup, _tile(face.objects, refs, chunk, boundary[chunk] if backdrop else None, own, stripes, camera))
            for chunk, own in zip(prep.chunks, owns)
        ]
    refs = prep.frames.references
    if not backdrop:  # a sidedrop's tiles read only the backdrop's solids of its references
        refs = {name: refs[name] for name in (FIRST_SOLID, SECOND_SOLID)}
    return solve_window, [
        (
            setup,
            WindowTask(
                face=face.name,
                objects=face.objects,
                references=refs,
                stripes=stripes,
                pixels=chunk,
                boundary=boundary[chunk] if backdrop else None,
                own=own,
                camera=camera,
            ),
        )
        for chunk, own in zip(prep.chunks, owns)
    ]


def _checked_face(prep: Preparation, face: FacePhotos | FaceFrames) -> tuple[FacePhotos | FaceFrames, bool]:
    """``face`` checked against the backdrop of ``prep``; True if it is the backdrop.

    The backdrop's photographs were checked by :func:`prepare`; a face of
    that name means the backdrop itself (no second copy).
    """
    if face.name == prep.backdrop.name:
        return prep.frames or prep.backdrop, True
    return _checked(prep.sequence, [prep.frames or prep.backdrop, face])[1], False


def solve_face(
    prep: Preparation,
    face: FacePhotos | FaceFrames,
    *,
    progress: Callable[[int, int], None] | None = None,
    executor: concurrent.futures.Executor | None = None,
    out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> FaceSolution:
    """Solve one face (stage 3) over ``executor``: the backdrop (by name: ``prep.backdrop``) or a sidedrop.

    A sidedrop needs only its own object photographs and ``prep``; so faces
    can be solved one by one as their photographs arrive, and
    :func:`assemble` joins them.

    Parameters
    ----------
    out : (R, A, residual), optional
        Zeroed float32 arrays the face's ``R (H*W, 3)``, ``A (H*W, 4)`` and
        ``residual (H*W,)`` are solved into: row ``i`` of each of
        :func:`face_stacks`' arrays for the ``i``-th face, so that
        :func:`assemble` stacks the faces without a copy.

    Raises
    ------
    ExtractionError
        If a photograph of ``face`` is missing, of another shape than the
        backdrop's, not floating point or not finite.
    """
    start = time.perf_counter()
    face, backdrop = _checked_face(prep, face)
    solve, tasks = _face_tasks(prep, face, backdrop)
    solution = _Solution(prep, face, backdrop, out)
    _run(solve, tasks, executor, progress, take=solution.add)
    return solution.finish(time.perf_counter() - start)


class _Solution:
    """One face's arrays, each tile's result scattered into them as it comes (and not kept).

    What becomes the matte is full-image; what only :func:`assemble` reads
    (``black``, ``level``) is kept at the covered pixels alone, a quarter of
    the bytes at the glass sphere's coverage.
    """

    def __init__(
        self,
        prep: Preparation,
        face: FacePhotos | FaceFrames,
        backdrop: bool,
        out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> None:
        h, w = prep.shape
        self.prep, self.face, self.backdrop, self.tiles = prep, face, backdrop, 0
        self.starts = np.cumsum([0, *map(len, prep.chunks)])  # tile i is covered pixels starts[i]..starts[i + 1]
        covered = int(self.starts[-1])
        self.alpha = np.zeros(h * w, np.float32) if backdrop else None
        self.R, self.A, self.residual = out or (s[0] for s in face_stacks(prep, 1))
        self.unexplained = np.zeros(h * w, bool)
        self.gaussian = np.zeros(h * w, bool)
        self.F = np.zeros((h * w, 3), np.float32) if backdrop else None
        self.black = np.zeros((covered, 3), np.float32) if backdrop else None
        self.level = np.zeros((covered, 3), np.float32)
        self.fitted: list[tuple[np.ndarray, np.ndarray]] = []
        self.R2: np.ndarray | None = None  # made where a tile searched second regions
        self.A2: np.ndarray | None = None
        nx, ny = prep.cells
        self.scale = np.float64([nx, nx, ny, ny])

    def add(self, i: int, result: TileResult) -> None:
        """The result of tile ``i`` (of ``prep.chunks``)."""
        chunk, covered = self.prep.chunks[i], slice(self.starts[i], self.starts[i + 1])
        if self.backdrop:
            self.alpha[chunk] = result.alpha
        self.R[chunk] = result.R
        self.A[chunk] = result.bounds / self.scale
        self.residual[chunk] = result.residual
        self.unexplained[chunk] = result.unexplained
        self.gaussian[chunk] = result.gaussian
        if self.backdrop and result.F is not None:
            self.F[chunk] = result.F
        if result.black is not None:
            self.black[covered] = result.black
        if result.level is not None:
            self.level[covered] = result.level
        if result.R2 is not None:
            if self.R2 is None:
                self.R2, self.A2 = np.zeros_like(self.R), np.zeros_like(self.A)
            self.R2[chunk] = result.R2
            self.A2[chunk] = result.bounds2 / self.scale
        if result.sums is not None:
            keep = np.flatnonzero(result.sums.any(axis=(1, 2)))  # the pixels with a box
            self.fitted.append((chunk[keep], result.sums[keep]))
        self.tiles += 1

    def finish(self, seconds: float) -> FaceSolution:
        """The solution, with the empty model's residual on the background pixels."""
        prep, face, backdrop, residual = self.prep, self.face, self.backdrop, self.residual
        background = prep.labels.ravel() == BACKGROUND
        names = [p.name for p in prep.sequence]
        if backdrop and prep.empty is not None:
            np.copyto(residual, prep.empty, where=background)  # no index array of the background's pixels
            return self._solution(seconds)
        back = np.flatnonzero(background)
        if isinstance(face, FacePhotos):
            residual[back] = _empty_residual(
                lambda photos, name: photos[name].reshape(-1, 3)[back], face, prep.backdrop, backdrop, names
            )
        else:  # piece by piece, each photograph read at those pixels only
            for piece in bands(back, RESIDUAL_PIXELS):
                residual[piece] = _empty_residual(
                    lambda frames, name: frames[name].at(piece), face, prep.frames, backdrop, names
                )
        return self._solution(seconds)

    def _solution(self, seconds: float) -> FaceSolution:
        fitted = self.fitted
        sums = (np.concatenate([c for c, _ in fitted]), np.concatenate([v for _, v in fitted])) if fitted else None
        return FaceSolution(
            self.face.name, self.alpha, self.R, self.A, self.residual, self.tiles, seconds, self.unexplained,
            self.gaussian, self.F, self.black, sums, self.level, self.R2, self.A2,
        )


def _empty_residual(
    gather: Callable[[Mapping, str], np.ndarray],
    face: FacePhotos | FaceFrames,
    back: FacePhotos | FaceFrames,
    backdrop: bool,
    names: list[str],
) -> np.ndarray:
    """The residual of the empty model at some background pixels: the backdrop seen straight
    through (``C^j = B^j``), or a sidedrop's constant ``C^j = C``.

    ``gather(photos, name)`` is photograph ``name`` of ``photos`` at those pixels.
    """
    constant = None if backdrop else gather(face.objects, FIRST_SOLID)

    def seen(name: str) -> np.ndarray:
        return gather(back.references, name) if backdrop else constant

    return np.mean([np.sum((gather(face.objects, name) - seen(name)) ** 2, axis=1) for name in names], axis=0)


def assemble(prep: Preparation, solutions: Sequence[FaceSolution]) -> EnvironmentMatte:
    """The matte from the solved faces, the backdrop first; ``F`` (stage 4).

    ``F`` is the backdrop's solve's (equation (3) without one), and at the
    pixels that see no monitor the mean of every face's photographs
    (:func:`_opaque_level`). The backdrop solution's ``F`` array becomes
    the matte's, completed in place, not copied.

    Sidedrops solved with :attr:`~extraction.tiles.FaceSetup.pin` get their
    ``R`` through the backdrop's all-black colour, and their boxes judged
    there (:func:`~extraction.tiles.pin_to_black`), in their solutions'
    arrays (assembling the same solutions again gives the same matte).

    Raises
    ------
    ExtractionError
        If the first solution is not the backdrop's or a face is given twice.
    """
    if not solutions or solutions[0].alpha is None or solutions[0].name != prep.backdrop.name:
        raise ExtractionError(f"assemble needs the backdrop {prep.backdrop.name!r}'s solution first")
    names = [s.name for s in solutions]
    if len(set(names)) != len(names) or any(s.alpha is not None for s in solutions[1:]):
        raise ExtractionError(f"assemble needs one backdrop then distinct sidedrops, got {names}")
    h, w = prep.shape
    alpha = solutions[0].alpha
    back = prep.labels.ravel() == BACKGROUND
    refs = prep.backdrop.references
    if solutions[0].F is not None:
        F = solutions[0].F  # not copied (a camera-sized face's is hundreds of megabytes): it becomes the matte's
    else:
        F = foreground(
            prep.backdrop.objects[FIRST_SOLID].reshape(-1, 3), refs[FIRST_SOLID].reshape(-1, 3), alpha, solutions[0].R
        )
        F[back] = 0.0  # the solve's is 0 there already, its pages never written (not resident)
    covered = np.concatenate(prep.chunks) if prep.chunks else np.zeros(0, np.int64)  # the order of black and level
    solutions = [solutions[0], *(_pinned(prep, covered, solutions[0], s) for s in solutions[1:])]
    m = len(solutions)
    # In bytes, face by face: a camera-sized face's full-image temporaries add up.
    boxed = np.zeros(h * w, bool)
    for s in solutions:
        boxed |= s.A[:, 1] > s.A[:, 0]
    _opaque_level(F, alpha, boxed, covered, solutions)
    model = np.where(boxed, np.uint8(BOX), np.uint8(OPAQUE))
    model[back] = 0
    del boxed
    footprint = None
    if prep.settings.gaussian and all(s.gaussian is not None for s in solutions):
        footprint = np.stack([s.gaussian for s in solutions]).astype(np.uint8).reshape(m, h, w)
        model[np.any(footprint, axis=0).ravel()] = GAUSSIAN
    A2 = R2 = None
    if any(s.A2 is not None for s in solutions):
        A2 = _stacked([np.zeros_like(s.A) if s.A2 is None else s.A2 for s in solutions]).reshape(m, h, w, 4)
        R2 = _stacked([np.zeros_like(s.R) if s.R2 is None else s.R2 for s in solutions]).reshape(m, h, w, 3)
        model[np.any(A2[..., 1] > A2[..., 0], axis=0).ravel()] = TWO_BOXES
    if all(s.unexplained is not None for s in solutions):
        flagged = np.zeros(h * w, bool)
        for s in solutions:
            flagged |= s.unexplained
        model[flagged & ~back] += UNEXPLAINED
    matte = EnvironmentMatte(
        F=F.reshape(h, w, 3),
        alpha=alpha.reshape(h, w),
        R=_stacked([s.R for s in solutions]).reshape(m, h, w, 3),
        A=_stacked([s.A for s in solutions]).reshape(m, h, w, 4),
        residual=_stacked([s.residual for s in solutions]).reshape(m, h, w),
        faces=tuple(names),
        direct=None if prep.frame is None else prep.frame.direct,
        model=model.reshape(h, w),
        footprint=footprint,
        A2=A2,
        R2=R2,
    )
    matte.meta.update(
        settings=prep.settings.to_dict(),
        pixels={
            "covered": int(sum(len(c) for c in prep.chunks)),
            "boundary": int(np.sum(prep.labels == BOUNDARY)),
            "total": int(prep.labels.size),
        },
        tiles=int(sum(s.tiles for s in solutions)),
        coverage={"noise": prep.noise, "threshold": prep.threshold, "residual_variance": prep.variance},
        frame="texture" if prep.frame is None else "camera",
    )
    if prep.colors is not None:
        matte.meta["stripe_fractions"] = prep.colors.tolist()
    return matte


def _opaque_level(
    F: np.ndarray, alpha: np.ndarray, boxed: np.ndarray, covered: np.ndarray, solutions: Sequence[FaceSolution]
) -> None:
    """``F`` of the pixels that see no monitor, in place: the mean of every face's photographs.

    With ``alpha = 1`` and no face's rectangle, every photograph of every
    face shows ``F`` (a sidedrop's, the backdrop's black through the
    object: ``F``), so ``F`` is the mean of the faces' levels
    (:attr:`~extraction.tiles.TileResult.level`, each the clip-aware mean
    of as many photographs), with ``1 / (faces * photos)`` of one
    photograph's noise variance.

    Parameters
    ----------
    F : (H*W, 3) float32
    alpha : (H*W,) float32
    boxed : (H*W,) bool
        Some face has a rectangle.
    covered : (N,) int64
        The covered pixels' flat indices, in the order of the solutions' ``level``.
    solutions : the faces, the backdrop first
    """
    if any(s.level is None for s in solutions):
        return
    plain = (alpha[covered] == 1.0) & ~boxed[covered]  # alpha is 0 where not covered
    F[covered[plain]] = np.mean([s.level[plain] for s in solutions], axis=0, dtype=np.float64)


def _pinned(prep: Preparation, covered: np.ndarray, backdrop: FaceSolution, side: FaceSolution) -> FaceSolution:
    """A sidedrop's solution with its ``R`` through the backdrop's all-black colour, and its boxes
    judged there (:func:`~extraction.tiles.pin_to_black`; :attr:`~extraction.tiles.FaceSetup.pin`).

    In place, not copied (a camera-sized face's arrays are hundreds of megabytes each); pinning
    again gives the same (the pinned values depend only on the sums and the backdrop's black).
    """
    if side.sums is None:
        return side
    if backdrop.black is None:
        raise ExtractionError(f"sidedrop {side.name!r} needs the backdrop's all-black colour; solve the backdrop again")
    rows, sums = side.sums
    R, A, residual, unexplained = side.R, side.A, side.residual, side.unexplained
    photos = len(prep.sequence)
    penalty = box_penalty(prep.cells, 3 * (photos - 1)) if prep.settings.select else None
    black = backdrop.black[np.searchsorted(covered, rows)]  # the covered pixels' order (FaceSolution.black)
    R[rows], residual[rows], unexplained[rows], keep = pin_to_black(
        R[rows], sums, black, photos=photos, variance=prep.variance, penalty=penalty
    )
    A[rows[~keep]] = 0.0
    return side


def face_stacks(prep: Preparation, faces: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zeroed arrays of ``faces`` faces' ``R``, ``A`` and residual, for :func:`solve_face`'s ``out``.

    Returns
    -------
    R : (faces, H*W, 3) float32
    A : (faces, H*W, 4) float32
    residual : (faces, H*W) float32
    """
    n = prep.labels.size
    return np.zeros((faces, n, 3), np.float32), np.zeros((faces, n, 4), np.float32), np.zeros((faces, n), np.float32)


def _stacked(arrays: list[np.ndarray]) -> np.ndarray:
    """``np.stack(arrays)``, but not copied where the arrays are the rows of one array, in order
    (:func:`face_stacks`), or there is one (a camera-sized face's arrays are hundreds of megabytes)."""
    base = arrays[0].base
    if len(arrays) == 1:
        return arrays[0][None]
    if isinstance(base, np.ndarray) and len(base) == len(arrays) and all(
        a.base is base and a.__array_interface__ == base[i].__array_interface__ for i, a in enumerate(arrays)
    ):
        return base
    return np.stack(arrays)


def extract_matte(
    sequence: PatternSequence,
    faces: Sequence[FacePhotos],
    settings: ExtractionSettings = ExtractionSettings(),
    *,
    frame: CameraFrame | None = None,
    progress: Callable[[int, int], None] | None = None,
    executor: concurrent.futures.Executor | None = None,
) -> EnvironmentMatte:
    """The environment matte of an object from its photographs.

    :func:`prepare`, :func:`solve_face` for every face and :func:`assemble`
    in one call, with every face's tiles submitted at once.

    Parameters
    ----------
    sequence : PatternSequence
        The patterns every face showed.
    faces : sequence of FacePhotos or FaceFrames
        The backdrop first, with reference photographs; then any sidedrops,
        without. All photographs in memory, or all frames that read
        themselves (:mod:`extraction.windows`): the tiles then read their
        own pixels, in the executor's workers.
    settings : ExtractionSettings
    frame : CameraFrame, optional
        For photographs on a camera's pixel grid: where each pixel sees the
        backdrop (see :func:`prepare`).
    progress : callable, optional
        Called as ``progress(done, total)`` with tiles solved so far.
    executor : concurrent.futures.Executor, optional
        Solves tiles concurrently (thread or process pool, or anything with
        ``submit``); serial when None.

    Returns
    -------
    EnvironmentMatte
        ``meta`` holds the settings, pixel counts and timings in seconds.

    Raises
    ------
    ExtractionError
        Naming the face and pattern, if a photograph is missing, unknown, of
        another shape, not floating point or not finite, or if the faces are
        not one backdrop followed by sidedrops.
    """
    start = time.perf_counter()
    images = _checked(sequence, faces)
    prep = prepare(sequence, images[0], settings, frame=frame, executor=executor)
    # Every face's tiles at once (not face by face), so a pool stays busy.
    faces = [prep.frames or prep.backdrop, *images[1:]]
    per_face = [_face_tasks(prep, face, i == 0) for i, face in enumerate(faces)]
    prepared = time.perf_counter()
    n = len(prep.chunks)
    stacks = face_stacks(prep, len(faces))
    outputs = [_Solution(prep, face, i == 0, tuple(s[i] for s in stacks)) for i, face in enumerate(faces)]
    _run(
        per_face[0][0], [task for _, tasks in per_face for task in tasks], executor, progress,
        take=lambda i, result: outputs[i // n].add(i % n, result),
    )
    del per_face
    solved = time.perf_counter()
    solutions = [output.finish(0.0) for output in outputs]
    del outputs
    matte = assemble(prep, solutions)
    matte.meta.update(
        seconds={
            "prepare": prepared - start,
            "solve": solved - prepared,
            "total": time.perf_counter() - start,
        },
    )
    return matte


def _run(
    solve: Callable[..., TileResult],
    tasks: list[tuple],
    executor: concurrent.futures.Executor | None,
    progress: Callable[[int, int], None] | None,
    *,
    take: Callable[[int, object], None] | None = None,
) -> list:
    """``solve`` every task, serially or over ``executor``, reporting progress.

    Each result is handed to ``take(i, result)`` as it comes, in any order,
    and not kept (a camera-sized face's tile results would be hundreds of
    megabytes beside the arrays they go into); without ``take`` they are
    returned in the order of ``tasks``.
    """
    report = progress or (lambda done, total: None)
    total = len(tasks)
    report(0, total)
    results: list = [None] * total
    keep = take or results.__setitem__
    if executor is None:
        for i, task in enumerate(tasks):
            keep(i, solve(*task))
            report(i + 1, total)
        return results
    futures = {executor.submit(solve, *task): i for i, task in enumerate(tasks)}
    for done, future in enumerate(concurrent.futures.as_completed(futures), 1):
        i = futures.pop(future)
        keep(i, future.result())
        report(done, total)
    return results


def _tile(
    objects: Mapping[str, np.ndarray],
    refs: Mapping[str, np.ndarray],
    chunk: np.ndarray,
    boundary: np.ndarray | None,
    own: np.ndarray,
    stripes: tuple[tuple[str, ...], tuple[str, ...]],
    camera: bool,
) -> PixelTile:
    """The photographs of one face in memory at the flat pixel indices ``chunk``."""
    return pixel_tile(
        lambda photos, name: photos[name].reshape(-1, 3)[chunk],
        objects, refs, stripes, boundary=boundary, own=own, camera=camera,
    )


def _checked(sequence: PatternSequence, faces: Sequence[FacePhotos | FaceFrames]) -> list[FacePhotos | FaceFrames]:
    """The faces with their photographs as float32 arrays of one shape (frames: checked by name and
    shape only; their pixels are checked as they are read), or an ExtractionError."""
    if len(faces) == 0:
        raise ExtractionError("no faces were given; the backdrop's photographs are needed at least")
    checked: list[FacePhotos | FaceFrames] = []
    for i, face in enumerate(faces):
        if not isinstance(face.name, str) or not face.name:
            raise ExtractionError(f"face {i} has no name; name faces 'back', 'left', 'right', ...")
        if face.name in (c.name for c in checked):
            raise ExtractionError(f"face {face.name!r} is given twice")
        if type(face) is not type(faces[0]):
            raise ExtractionError(
                f"face {face.name!r} and the backdrop must both be photographs in memory or both frames read by "
                "windows; give every face the same way"
            )
        if i == 0 and face.references is None:
            raise ExtractionError(
                f"the first face, {face.name!r}, is taken as the backdrop but has no reference photographs"
            )
        if i > 0 and face.references is not None:
            raise ExtractionError(
                f"face {face.name!r} is a sidedrop (only the first face is the backdrop) but has reference "
                "photographs; the camera cannot see a sidedrop, so leave them out (the backdrop's stand in)"
            )
        checked.append(
            type(face)(
                name=face.name,
                objects=_pass(sequence, face.name, "object", face.objects),
                references=None if i else _pass(sequence, face.name, "reference", face.references),
            )
        )
    shape = _shape(checked[0].objects[FIRST_SOLID])
    for face in checked:
        for label, photos in (("object", face.objects), ("reference", face.references or {})):
            for name, image in photos.items():
                if _shape(image) != shape:
                    raise ExtractionError(
                        f"the {label} photograph of pattern {name!r} of face {face.name!r} has shape "
                        f"{_shape(image)}, but the backdrop's object photograph of solid-0 has {shape}"
                    )
    return checked


def _shape(photo: np.ndarray | Frame) -> tuple[int, ...]:
    """An image's shape; a frame's as the image it reads."""
    return photo.shape if isinstance(photo, np.ndarray) else (*photo.shape, 3)


def _pass(
    sequence: PatternSequence, face: str, label: str, photos: Mapping[str, np.ndarray | Frame]
) -> dict[str, np.ndarray | Frame]:
    """One pass (object or reference photographs) of a face as float32 arrays, checked; frames as they are."""
    names = [p.name for p in sequence]
    unknown = sorted(set(photos) - set(names))
    if unknown:
        raise ExtractionError(
            f"face {face!r} has a {label} photograph of pattern {unknown[0]!r}, which is not in the "
            f"pattern sequence ({sequence.resolution} texels, {sequence.levels} levels); check the sequence"
        )
    arrays = {}
    for name in names:
        if name not in photos:
            raise ExtractionError(f"face {face!r} lacks the {label} photograph of pattern {name!r}")
        photo = photos[name]
        arrays[name] = photo if _is_frame(photo) else _image(_where(label, name, face), photo)
    return arrays


def _is_frame(photo: object) -> bool:
    return hasattr(photo, "at") and hasattr(photo, "whole")


def _where(label: str, name: str, face: str) -> str:
    return f"the {label} photograph of pattern {name!r} of face {face!r}"


def _image(where: str, image: np.ndarray) -> np.ndarray:
    """``image`` as a contiguous ``(H, W, 3) float32`` array, or an ExtractionError naming ``where``."""
    image = np.asarray(image)
    if not np.issubdtype(image.dtype, np.floating):
        raise ExtractionError(f"{where} is {image.dtype}; extraction needs linear floating-point images (linearise first)")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ExtractionError(f"{where} has shape {image.shape}; expected (H, W, 3)")
    image = np.ascontiguousarray(image, dtype=np.float32)
    if not np.all(np.isfinite(image)):
        raise ExtractionError(f"{where} holds NaN or infinite values")
    return image


def _read_whole(face: FaceFrames) -> FacePhotos:
    """``face`` as photographs each read whole (and checked) when asked for, and not kept."""

    def check(label: str):
        return lambda name, image: _image(_where(label, name, face.name), image)

    refs = None if face.references is None else Whole(face.references, check("reference"))
    return FacePhotos(name=face.name, objects=Whole(face.objects, check("object")), references=refs)
