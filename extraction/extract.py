"""Environment matting: from photographs to an environment matte (Zongker et al. 1999, section 3).

The four stages of section 3, per call of :func:`extract_matte`:

1. coarse coverage and the background / boundary / foreground classes from
   the backdrop's reference and object photographs (:mod:`.coverage`);
2. the texture profiles of the stripes as prefix sums, from the backdrop's
   reference photographs, which stand in for every face's (:mod:`.intervals`);
3. per tile of covered pixels and per face, ``R`` from the two solids
   (equation 2), then the rectangle and, on the boundary, ``alpha``
   (:func:`.tiles.solve_tile`), mapped over an executor if one is given;
4. ``F`` by equation (3) from the backdrop's ``alpha`` and ``R_1``.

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
from extraction.coverage import BACKGROUND, BOUNDARY, classify, coverage_threshold, covered, noise_level
from extraction.frame import CameraFrame, camera_profiles, cell_bounds, own_cells, stripe_fractions
from extraction.intervals import axis_grid, prefix_sums, profiles
from extraction.matte import EnvironmentMatte
from extraction.patterns import FIRST_SOLID, SECOND_SOLID, PatternSequence
from extraction.settings import ExtractionSettings
from extraction.tiles import AxisSetup, FaceSetup, PixelTile, TileResult, solve_tile

#: Covered pixels per tile: large enough that a tile's fixed costs (its
#: ``Q`` tables, pickling for a process pool) stay small, small enough to
#: keep a few cores busy and a progress bar moving.
TILE_PIXELS = 16384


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
    own : (H*W, 4) int64
        Each pixel's directly seen cell of the profiles (lo_x, hi_x, lo_y, hi_y).
    colors : (2, 3) float64 or None
        In a camera's frame, the stripe colours as fractions of ``B - B'``
        (:func:`extraction.frame.stripe_fractions`), the profiles' units.
    alphas : (k,) float64
    chunks : list of (P,) int64
        The covered pixels' flat indices, one array per tile.
    noise : float
        The camera noise measured on the backdrop's reference photograph of
        ``solid-0`` (:func:`extraction.coverage.noise_level`).
    threshold : float
        The coverage threshold used: ``eps``, or more on a noisier camera.
    seconds : float
        Time :func:`prepare` took.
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
            photos=len(self.sequence),
        )


@dataclass(frozen=True)
class FaceSolution:
    """One face of the matte, solved: full-image arrays ready to assemble.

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
    """

    name: str
    alpha: np.ndarray | None
    R: np.ndarray
    A: np.ndarray
    residual: np.ndarray
    tiles: int
    seconds: float


def prepare(
    sequence: PatternSequence,
    backdrop: FacePhotos,
    settings: ExtractionSettings = ExtractionSettings(),
    *,
    frame: CameraFrame | None = None,
) -> Preparation:
    """Coverage, classes, texture profiles and tiles from the backdrop's photographs (stages 1 and 2).

    Parameters
    ----------
    sequence, backdrop, settings
        As for :func:`extract_matte`.
    frame : CameraFrame, optional
        Where the camera's pixels see the backdrop (from registration); the
        photographs are then on the camera's pixel grid and rectangles are
        searched over texels (:mod:`extraction.frame`). Without it the
        photographs are in the backdrop's texture frame.

    Raises
    ------
    ExtractionError
        As :func:`extract_matte`, for the backdrop's photographs, or if the
        frame is of another shape than the photographs.
    """
    start = time.perf_counter()
    back = _checked(sequence, [backdrop])[0]
    refs = back.references
    shape = refs[FIRST_SOLID].shape[:2]
    noise = noise_level(refs[FIRST_SOLID])
    threshold = coverage_threshold(settings.eps, noise)
    labels = classify(covered(((refs[p.name], back.objects[p.name]) for p in sequence), eps=threshold))
    if frame is None:
        colors = None
        tables = [profiles([refs[p.name] for p in sequence.stripes(axis)], axis) for axis in "xy"]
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
        )
        for table in tables
    )
    pixels = np.flatnonzero(labels.ravel() != BACKGROUND)
    return Preparation(
        sequence=sequence,
        settings=settings,
        backdrop=back,
        labels=labels,
        axes=axes,
        frame=frame,
        own=cell_bounds(direct.reshape(-1, 4), tuple(t.shape[1] for t in tables)),
        colors=colors,
        alphas=np.linspace(0.0, 1.0, settings.alpha_steps + 1),
        chunks=[pixels[i : i + TILE_PIXELS] for i in range(0, len(pixels), TILE_PIXELS)],
        noise=noise,
        threshold=threshold,
        seconds=time.perf_counter() - start,
    )


def _face_tasks(prep: Preparation, face: FacePhotos, backdrop: bool) -> list[tuple[FaceSetup, PixelTile]]:
    """The (setup, tile) arguments of :func:`solve_tile` for every tile of one face."""
    setup = prep.setup(backdrop)
    boundary = prep.labels.ravel() == BOUNDARY
    refs = prep.backdrop.references
    return [
        (setup, _tile(prep, face.objects, refs, chunk, boundary[chunk] if backdrop else None))
        for chunk in prep.chunks
    ]


def _checked_face(prep: Preparation, face: FacePhotos) -> tuple[FacePhotos, bool]:
    """``face`` checked against the backdrop of ``prep``; True if it is the backdrop.

    The backdrop's photographs were checked by :func:`prepare`; a face of
    that name means ``prep.backdrop`` itself (no second copy).
    """
    if face.name == prep.backdrop.name:
        return prep.backdrop, True
    return _checked(prep.sequence, [prep.backdrop, face])[1], False


def solve_face(
    prep: Preparation,
    face: FacePhotos,
    *,
    progress: Callable[[int, int], None] | None = None,
    executor: concurrent.futures.Executor | None = None,
) -> FaceSolution:
    """Solve one face (stage 3) over ``executor``: the backdrop (by name: ``prep.backdrop``) or a sidedrop.

    A sidedrop needs only its own object photographs and ``prep``; so faces
    can be solved one by one as their photographs arrive, and
    :func:`assemble` joins them.

    Raises
    ------
    ExtractionError
        If a photograph of ``face`` is missing, of another shape than the
        backdrop's, not floating point or not finite.
    """
    start = time.perf_counter()
    face, backdrop = _checked_face(prep, face)
    tasks = _face_tasks(prep, face, backdrop)
    results = _run(tasks, executor, progress)
    return _solution(prep, face, backdrop, results, time.perf_counter() - start)


def _solution(
    prep: Preparation, face: FacePhotos, backdrop: bool, results: list[TileResult], seconds: float
) -> FaceSolution:
    """Scatter one face's tile results into full-image arrays."""
    h, w = prep.shape
    alpha = np.zeros(h * w, np.float32) if backdrop else None
    R = np.zeros((h * w, 3), np.float32)
    A = np.zeros((h * w, 4), np.float32)
    residual = np.zeros(h * w, np.float32)
    nx, ny = prep.cells
    scale = np.float64([nx, nx, ny, ny])
    for chunk, result in zip(prep.chunks, results):
        if backdrop:
            alpha[chunk] = result.alpha
        R[chunk] = result.R
        A[chunk] = result.bounds / scale
        residual[chunk] = result.residual
    back = prep.labels.ravel() == BACKGROUND
    objects = face.objects
    # The empty model: the backdrop seen straight through, or a sidedrop's constant C.
    seen = prep.backdrop.references if backdrop else {p.name: objects[FIRST_SOLID] for p in prep.sequence}
    residual[back] = np.mean(
        [np.sum((objects[p.name] - seen[p.name]).reshape(-1, 3)[back] ** 2, axis=1) for p in prep.sequence], axis=0
    )
    return FaceSolution(face.name, alpha, R, A, residual, len(results), seconds)


def assemble(prep: Preparation, solutions: Sequence[FaceSolution]) -> EnvironmentMatte:
    """The matte from the solved faces, the backdrop first; ``F`` by equation (3) (stage 4).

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
    F = foreground(
        prep.backdrop.objects[FIRST_SOLID].reshape(-1, 3), refs[FIRST_SOLID].reshape(-1, 3), alpha, solutions[0].R
    )
    F[back] = 0.0
    m = len(solutions)
    matte = EnvironmentMatte(
        F=F.reshape(h, w, 3),
        alpha=alpha.reshape(h, w),
        R=np.stack([s.R for s in solutions]).reshape(m, h, w, 3),
        A=np.stack([s.A for s in solutions]).reshape(m, h, w, 4),
        residual=np.stack([s.residual for s in solutions]).reshape(m, h, w),
        faces=tuple(names),
        direct=None if prep.frame is None else prep.frame.direct,
    )
    matte.meta.update(
        settings=prep.settings.to_dict(),
        pixels={
            "covered": int(sum(len(c) for c in prep.chunks)),
            "boundary": int(np.sum(prep.labels == BOUNDARY)),
            "total": int(prep.labels.size),
        },
        tiles=int(sum(s.tiles for s in solutions)),
        coverage={"noise": prep.noise, "threshold": prep.threshold},
        frame="texture" if prep.frame is None else "camera",
    )
    if prep.colors is not None:
        matte.meta["stripe_fractions"] = prep.colors.tolist()
    return matte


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
    faces : sequence of FacePhotos
        The backdrop first, with reference photographs; then any sidedrops,
        without.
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
    prep = prepare(sequence, images[0], settings, frame=frame)
    # Every face's tiles at once (not face by face), so a pool stays busy.
    per_face = [_face_tasks(prep, face, i == 0) for i, face in enumerate([prep.backdrop, *images[1:]])]
    prepared = time.perf_counter()
    results = _run([task for tasks in per_face for task in tasks], executor, progress)
    solved = time.perf_counter()
    n = len(prep.chunks)
    solutions = [
        _solution(prep, face, i == 0, results[i * n : (i + 1) * n], 0.0)
        for i, face in enumerate([prep.backdrop, *images[1:]])
    ]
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
    tasks: list[tuple[FaceSetup, PixelTile]],
    executor: concurrent.futures.Executor | None,
    progress: Callable[[int, int], None] | None,
) -> list[TileResult]:
    """Solve every task, serially or over ``executor``, reporting progress."""
    report = progress or (lambda done, total: None)
    total = len(tasks)
    report(0, total)
    results: list[TileResult | None] = [None] * total
    if executor is None:
        for i, task in enumerate(tasks):
            results[i] = solve_tile(*task)
            report(i + 1, total)
        return results
    futures = {executor.submit(solve_tile, *task): i for i, task in enumerate(tasks)}
    for done, future in enumerate(concurrent.futures.as_completed(futures), 1):
        results[futures[future]] = future.result()
        report(done, total)
    return results


def _tile(
    prep: Preparation,
    objects: Mapping[str, np.ndarray],
    refs: Mapping[str, np.ndarray],
    chunk: np.ndarray,
    boundary: np.ndarray | None,
) -> PixelTile:
    """The photographs of one face at the flat pixel indices ``chunk``."""

    def at(image: np.ndarray) -> np.ndarray:
        return image.reshape(-1, 3)[chunk]

    def stripes(photos: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        return tuple(np.stack([at(photos[p.name]) for p in prep.sequence.stripes(axis)], axis=1) for axis in "xy")

    white, black = at(refs[FIRST_SOLID]), at(refs[SECOND_SOLID])
    camera = prep.colors is not None
    return PixelTile(
        C=at(objects[FIRST_SOLID]),
        C2=at(objects[SECOND_SOLID]),
        S=white,
        S2=black,
        objects=stripes(objects),
        references=None if boundary is None else stripes(refs),
        boundary=np.zeros(len(chunk), bool) if boundary is None else boundary,
        own=prep.own[chunk],
        gain=white - black if camera else None,
        offset=black if camera else None,
    )


def _checked(sequence: PatternSequence, faces: Sequence[FacePhotos]) -> list[FacePhotos]:
    """The faces with their photographs as float32 arrays of one shape, or an ExtractionError."""
    if len(faces) == 0:
        raise ExtractionError("no faces were given; the backdrop's photographs are needed at least")
    checked: list[FacePhotos] = []
    for i, face in enumerate(faces):
        if not isinstance(face.name, str) or not face.name:
            raise ExtractionError(f"face {i} has no name; name faces 'back', 'left', 'right', ...")
        if face.name in (c.name for c in checked):
            raise ExtractionError(f"face {face.name!r} is given twice")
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
            FacePhotos(
                name=face.name,
                objects=_pass(sequence, face.name, "object", face.objects),
                references=None if i else _pass(sequence, face.name, "reference", face.references),
            )
        )
    shape = checked[0].objects[FIRST_SOLID].shape
    for face in checked:
        for label, photos in (("object", face.objects), ("reference", face.references or {})):
            for name, image in photos.items():
                if image.shape != shape:
                    raise ExtractionError(
                        f"the {label} photograph of pattern {name!r} of face {face.name!r} has shape "
                        f"{image.shape}, but the backdrop's object photograph of solid-0 has {shape}"
                    )
    return checked


def _pass(sequence: PatternSequence, face: str, label: str, photos: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """One pass (object or reference photographs) of a face as float32 arrays, checked."""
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
        where = f"the {label} photograph of pattern {name!r} of face {face!r}"
        image = np.asarray(photos[name])
        if not np.issubdtype(image.dtype, np.floating):
            raise ExtractionError(
                f"{where} is {image.dtype}; extraction needs linear floating-point images (linearise first)"
            )
        if image.ndim != 3 or image.shape[2] != 3:
            raise ExtractionError(f"{where} has shape {image.shape}; expected (H, W, 3)")
        image = np.ascontiguousarray(image, dtype=np.float32)
        if not np.all(np.isfinite(image)):
            raise ExtractionError(f"{where} holds NaN or infinite values")
        arrays[name] = image
    return arrays
