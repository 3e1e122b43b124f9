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
"""

from __future__ import annotations

import concurrent.futures
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from envmatte.errors import ExtractionError
from extraction.coefficients import foreground
from extraction.coverage import BACKGROUND, BOUNDARY, classify, covered
from extraction.intervals import axis_grid, prefix_sums, profiles
from extraction.matte import EnvironmentMatte
from extraction.patterns import PatternSequence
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
        ``(H, W, 3) float32``, linear, in the backdrop's texture frame.
    references : Mapping[str, ndarray] or None
        Pattern name -> the backdrop alone; the backdrop only (the camera
        cannot see a sidedrop).
    """

    name: str
    objects: Mapping[str, np.ndarray]
    references: Mapping[str, np.ndarray] | None = None


def extract_matte(
    sequence: PatternSequence,
    faces: Sequence[FacePhotos],
    settings: ExtractionSettings = ExtractionSettings(),
    *,
    progress: Callable[[int, int], None] | None = None,
    executor: concurrent.futures.Executor | None = None,
) -> EnvironmentMatte:
    """The environment matte of an object from its photographs.

    Parameters
    ----------
    sequence : PatternSequence
        The patterns every face showed.
    faces : sequence of FacePhotos
        The backdrop first, with reference photographs; then any sidedrops,
        without.
    settings : ExtractionSettings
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
    refs = images[0].references
    labels = classify(covered(((refs[p.name], images[0].objects[p.name]) for p in sequence), eps=settings.eps))
    axes = tuple(
        AxisSetup(
            prefix=prefix_sums(profiles([refs[p.name] for p in sequence.stripes(axis)], axis)),
            grid=axis_grid(n, texels=sequence.resolution, coarse_cells=settings.coarse_cells, depth=settings.depth),
        )
        for axis, n in zip("xy", (labels.shape[1], labels.shape[0]))
    )
    alphas = np.linspace(0.0, 1.0, settings.alpha_steps + 1)
    setups = [
        FaceSetup(
            axes=axes, backdrop=i == 0, alphas=alphas, guard=settings.guard, r_min=settings.r_min, photos=len(sequence)
        )
        for i in range(len(images))
    ]
    pixels = np.flatnonzero(labels.ravel() != BACKGROUND)
    chunks = [pixels[i : i + TILE_PIXELS] for i in range(0, len(pixels), TILE_PIXELS)]
    tasks = [(f, chunk) for f in range(len(images)) for chunk in chunks]
    boundary = labels.ravel() == BOUNDARY
    prepared = time.perf_counter()

    def arguments(f: int, chunk: np.ndarray) -> tuple[FaceSetup, PixelTile]:
        return setups[f], _tile(sequence, images[f].objects, refs, chunk, boundary[chunk] if f == 0 else None)

    results = _run(tasks, arguments, executor, progress)
    solved = time.perf_counter()
    matte = _assemble(sequence, images, labels, tasks, results)
    matte.meta.update(
        settings=settings.to_dict(),
        pixels={"covered": int(len(pixels)), "boundary": int(boundary.sum()), "total": int(labels.size)},
        tiles=len(tasks),
        seconds={
            "prepare": prepared - start,
            "solve": solved - prepared,
            "total": time.perf_counter() - start,
        },
    )
    return matte


def _run(
    tasks: list[tuple[int, np.ndarray]],
    arguments: Callable[[int, np.ndarray], tuple[FaceSetup, PixelTile]],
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
            results[i] = solve_tile(*arguments(*task))
            report(i + 1, total)
        return results
    futures = {executor.submit(solve_tile, *arguments(*task)): i for i, task in enumerate(tasks)}
    for done, future in enumerate(concurrent.futures.as_completed(futures), 1):
        results[futures[future]] = future.result()
        report(done, total)
    return results


def _tile(
    sequence: PatternSequence,
    objects: Mapping[str, np.ndarray],
    refs: Mapping[str, np.ndarray],
    chunk: np.ndarray,
    boundary: np.ndarray | None,
) -> PixelTile:
    """The photographs of one face at the flat pixel indices ``chunk``."""

    width = objects["solid-0"].shape[1]

    def at(image: np.ndarray) -> np.ndarray:
        return image.reshape(-1, 3)[chunk]

    def stripes(photos: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        return tuple(np.stack([at(photos[p.name]) for p in sequence.stripes(axis)], axis=1) for axis in "xy")

    return PixelTile(
        C=at(objects["solid-0"]),
        C2=at(objects["solid-1"]),
        S=at(refs["solid-0"]),
        S2=at(refs["solid-1"]),
        objects=stripes(objects),
        references=None if boundary is None else stripes(refs),
        boundary=np.zeros(len(chunk), bool) if boundary is None else boundary,
        pixel=np.stack([chunk % width, chunk // width], axis=1),
    )


def _assemble(
    sequence: PatternSequence,
    images: list[FacePhotos],
    labels: np.ndarray,
    tasks: list[tuple[int, np.ndarray]],
    results: list[TileResult],
) -> EnvironmentMatte:
    """Scatter tile results into the matte's arrays; ``F`` by equation (3)."""
    h, w = labels.shape
    m = len(images)
    alpha = np.zeros(h * w, np.float32)
    R = np.zeros((m, h * w, 3), np.float32)
    A = np.zeros((m, h * w, 4), np.float32)
    residual = np.zeros((m, h * w), np.float32)
    scale = np.float64([w, w, h, h])
    for (f, chunk), result in zip(tasks, results):
        if f == 0:
            alpha[chunk] = result.alpha
        R[f, chunk] = result.R
        A[f, chunk] = result.bounds / scale
        residual[f, chunk] = result.residual
    back = labels.ravel() == BACKGROUND
    refs = images[0].references
    for f, face in enumerate(images):
        objects = face.objects
        # The empty model: the backdrop seen straight through, or a sidedrop's constant C.
        seen = refs if f == 0 else {p.name: objects["solid-0"] for p in sequence}
        residual[f, back] = np.mean(
            [np.sum((objects[p.name] - seen[p.name]).reshape(-1, 3)[back] ** 2, axis=1) for p in sequence], axis=0
        )
    F = foreground(images[0].objects["solid-0"].reshape(-1, 3), refs["solid-0"].reshape(-1, 3), alpha, R[0])
    F[back] = 0.0
    return EnvironmentMatte(
        F=F.reshape(h, w, 3),
        alpha=alpha.reshape(h, w),
        R=R.reshape(m, h, w, 3),
        A=A.reshape(m, h, w, 4),
        residual=residual.reshape(m, h, w),
        faces=tuple(face.name for face in images),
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
    shape = checked[0].objects["solid-0"].shape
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
