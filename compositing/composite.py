"""Environment compositing: equation (1) of Zongker et al. 1999, section 4.

Each output pixel is::

    C = F + (1 - alpha) B + sum_i R_i M(T_i, A_i)

where ``M(T_i, A_i)`` is the mean of face ``i``'s texture over the pixel's
rectangle ``A_i`` and ``B`` is the mean of the backdrop texture (the matte's
first face, ``"back"``) over the rectangle the pixel sees directly: the
matte's ``direct`` rectangle, from registration, for a matte on a camera's
pixel grid, or else its own cell ``[j/W, (j+1)/W) x [i/H, (i+1)/H)``; the
backdrop seen directly through the uncovered part of the pixel. Means are
exact over the rectangles as they are, fractional edges and all, for
textures of constant texels (:func:`compositing.sat.fractional_box_mean`):
a pixel straddling a texel edge gets both texels in proportion. Built with
``fractional=False``, a compositor snaps rectangles to whole texels by the
rule of :func:`compositing.sat.texel_bounds` instead, as the GPU compositor
does. Means come from summed-area tables, so textures may have any
resolution (higher than the matte's for objects that magnify, section 4).
A box whose neighbours' rectangles say its light lies along one of its
diagonals (a refraction's streak on a rim) is composited as the two half
boxes on that diagonal, which explain the photographs exactly as the box
does (:mod:`compositing.slant`; ``slant=False`` keeps every box whole).

:class:`Compositor` does the per-matte work once and then composites frame
after frame; :func:`composite` is the one-shot form and
:func:`alpha_composite` the traditional ``F + (1 - alpha) B`` baseline of the
paper's comparisons.
"""

from __future__ import annotations

import itertools
import os
import threading
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numba
import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core.extending import intrinsic

from compositing.sat import fixed_point_rows, fixed_point_step, summable, summed_area_table, texel_bounds
from compositing.slant import slanted
from envmatte.errors import UsageError
from extraction.matte import EnvironmentMatte


class _Boxes(NamedTuple):
    """Weighted box sums one pass adds to the image, one per listed pixel."""

    pixel: np.ndarray  # (n,) flat pixel index, each at most once
    corners: np.ndarray  # (n, 3) flat table index of (r0, c0), of (r1, c1), and c1 - c0
    weight: np.ndarray  # (n, 3) float32 colour coefficient / box area


class _Rects(NamedTuple):
    """The rectangles one pass means over, one per listed pixel."""

    pixel: np.ndarray  # (n,) flat pixel index, ascending, each at most once
    rect: tuple[np.ndarray, ...]  # l, r, t, b, each (n,): fractions of the texture
    coefficient: np.ndarray  # (n, 3) colour coefficient of the mean


class _Pass(NamedTuple):
    """A pass's boxes as the gather reads them, one record a box.

    Snapped (32 bytes): ``records[k]`` is ``uint32`` flat table indices of
    the corners (r0, c0), (r0, c1), (r1, c0), (r1, c1), then the weights as
    float32 (``weights`` views the same memory), then the pixel: one stream
    instead of three. Fractional (48 bytes): see :func:`_fractional_pass`.
    Boxes of one texel (20 bytes): see :func:`_texel_pass`.
    """

    records: np.ndarray  # (n, 8), (n, 12) or (n, 5) uint32
    weights: np.ndarray  # float32, the same memory
    starts: np.ndarray  # (bands + 1,) int64: the first box of each band
    stride: int  # table entries a texel row, for fractional records; 0 for the others
    texel: bool = False  # boxes of one texel, read from the texture itself


class _Tables:
    """One face's summed-area tables, kept from frame to frame (fresh memory
    each frame costs page faults): fixed point, or float64 where needed or
    asked for. Each is followed in memory by one unused channel, which the
    gathers' 4-lane loads of its last entry read."""

    def __init__(self, shape: tuple[int, int], fixed_point: bool):
        ht, wt = shape
        self.shape = (ht + 1, wt + 1, 3)
        self.fixed_point = fixed_point
        self.levels = (2**32 - 1) // (ht * wt)  # steps up to the largest texel in fixed point
        self._arrays: dict[type, np.ndarray] = {}

    def array(self, dtype: type) -> np.ndarray:
        if dtype not in self._arrays:
            self._arrays[dtype] = _padded(self.shape, dtype)
        return self._arrays[dtype]


def _padded(shape: tuple[int, ...], dtype: type) -> np.ndarray:
    """An empty C-contiguous array with room for one more element after its end, which the vector code's
    4-lane loads of the last three channels read (and never write)."""
    size = int(np.prod(shape))
    return np.empty(size + 1, dtype)[:size].reshape(shape)


class Compositor:
    """Composites one environment matte over textures of fixed sizes.

    Parameters
    ----------
    matte : EnvironmentMatte
        The matte, ``H x W`` with faces ``matte.faces`` (backdrop first).
    texture_shapes : Mapping[str, tuple[int, int]]
        ``(Ht, Wt)`` of each face's texture, any resolution. A face left out
        is dark and can be given no texture.
    threads : int, keyword-only
        Threads a frame may use, the calling one included; by default
        numba's thread count (the cores, or ``NUMBA_NUM_THREADS``).
    fractional : bool, keyword-only
        Mean over each rectangle exactly, its fractional edges included
        (the default); or, if False, over the whole texels of
        :func:`compositing.sat.texel_bounds`, as the GPU compositor does
        (four table reads a box instead of sixteen).
    slant : bool, keyword-only
        Composite each box whose neighbours' rectangles say its light lies
        along a diagonal as the two half boxes on it
        (:func:`compositing.slant.slanted`; the default), or, if False,
        every box as it is.
    fixed_point : bool, keyword-only
        Sum textures in ``uint32`` fixed-point tables where that keeps their
        precision (the default; see the notes), or, if False, always in
        float64 tables (``cv2.integral``), as textures that fixed point
        cannot hold get anyway: slower, and exact to float64 rounding.

    Raises
    ------
    UsageError
        Naming the face, if it is not in the matte or its shape is not two
        positive ints; or if ``threads`` is not a positive int.

    Notes
    -----
    Construction lists, per face, the box means its pixels need: one for each
    pixel with a nonzero ``R`` and a non-empty rectangle, as its table
    corners (and, fractional, its edge texels' weights) and ``R`` over the
    box's area; the backdrop also gets one box per pixel with ``alpha < 1``,
    its direct rectangle or own cell weighted by ``1 - alpha``. A frame then
    costs one summed-area table per texture and, per listed box, sixteen
    table entries (fractional: the table at the rows and columns of the
    first and last texels, combined as the integer sums over the nine boxes
    of first, inner and last texels) or four (snapped, and fractional boxes
    whose edges all lie on texel edges), or one texel of the texture itself
    for a box of one texel (inside one, or on one: exact, with no
    fixed-point step), so a sparse matte costs in proportion to what it
    uses. Each entry's three channels are one 4-lane vector (LLVM IR built
    in this module: numba compiles the channel loops to scalar code), the
    same arithmetic in the same order. On the worst case of
    ``benchmarks/bench_composite.py`` (512 x 512, three faces, every pixel
    using every face) a fractional frame measured about twice the CPU time
    of a snapped one. Faces are
    gathered one after another, each pass reading a single table at random:
    one pass per pixel over all tables at once measured half as fast, and
    all faces band by band or boxes sorted by table row within a band
    slower too (the smaller working set, and pixels in order, win).

    The tables are in ``uint32`` fixed point
    (:func:`compositing.sat.fixed_point_table`), half the bytes of float64
    ones and a sixth to a quarter less CPU time a frame, wherever that keeps
    every box mean within half a step of the float64 one, the step being at
    most the texture's largest texel over :data:`FIXED_POINT_LEVELS`: for
    every texture of up to 2**21 - 1 texels (1448 x 1448) and for integer
    textures that fit exactly (8-bit up to 4096 x 4096), which then
    composite exactly as with float64 tables. A composite is therefore within
    ``sum_i |R_i| step_i / 2 + (1 - alpha) step_back / 2`` of the float64
    one, plus float32 rounding: 3e-5 times the largest texel per unit of
    ``R`` for 512 x 512 textures. Other textures (larger, or with a negative
    or non-finite texel) get float64 tables.

    A frame is a list of small jobs that the threads take as they become
    ready: each face's table step, its table in strips of rows
    (:func:`compositing.sat.fixed_point_rows`, one a thread), then its boxes
    in bands of :data:`BAND_PIXELS` pixels (:class:`_Frame`). A thread the
    system takes away for a while holds up one small job and what waits for
    it, not the frame: numba's parallel loops split the work evenly in
    advance and wait for the slowest share, which fell from 59 to 12
    frames/s beside two busy processes on two cores. The result does not
    depend on the threads (each pixel adds its faces in one order, and
    strips sum to the very integers of a whole table). The tables live in
    arrays kept from frame to frame (fresh memory each frame costs page
    faults), so calls from several threads take turns.

    Examples
    --------
    >>> H, W = 2, 3
    >>> matte = EnvironmentMatte(
    ...     F=np.zeros((H, W, 3), np.float32), alpha=np.ones((H, W), np.float32),
    ...     R=np.full((1, H, W, 3), 0.5, np.float32),
    ...     A=np.tile(np.float32([0, 1, 0, 1]), (1, H, W, 1)),
    ...     residual=np.zeros((1, H, W), np.float32), faces=("back",))
    >>> compositor = Compositor(matte, {"back": (4, 4)})
    >>> compositor({"back": np.full((4, 4, 3), 2.0)})[0, 0].tolist()
    [1.0, 1.0, 1.0]
    """

    def __init__(
        self,
        matte: EnvironmentMatte,
        texture_shapes: Mapping[str, tuple[int, int]],
        *,
        threads: int | None = None,
        fractional: bool = True,
        fixed_point: bool = True,
        slant: bool = True,
    ):
        self.matte = matte
        self.texture_shapes = {face: _checked_shape(matte, face, s) for face, s in texture_shapes.items()}
        if threads is None:
            threads = numba.get_num_threads()
        if not isinstance(threads, int) or isinstance(threads, bool) or threads < 1:
            raise UsageError(f"a compositor needs threads of 1 or more, got {threads!r}")
        self.threads = threads
        self.fractional = bool(fractional)
        self.fixed_point = bool(fixed_point)
        h, w = matte.shape
        for face, (ht, wt) in self.texture_shapes.items():
            if max((ht + 1) * (wt + 1), h * w) > 2**32 - 1:
                raise UsageError(
                    f"the texture shape for face {face!r} ({ht} x {wt}) or the matte ({h} x {w}) is too "
                    "large for 32-bit table indices; give smaller texture_shapes"
                )
        self._F = np.ascontiguousarray(matte.F.reshape(h * w, 3))
        # Bands of pixels, and each face's passes: its reflections, and for the
        # backdrop the backdrop seen directly, each one or two lists of records.
        self._bands = np.linspace(0, h * w, -(-h * w // BAND_PIXELS) + 1).astype(np.int64)
        back = matte.faces[0]
        build = _exact_passes if self.fractional else _snapped_passes
        boxes = slanted(matte) if slant else matte
        self._passes = {
            face: [build(_face_rects(boxes, face), shape, self._bands)
                   + (build(_face_rects(boxes, face, second=True), shape, self._bands) if boxes.A2 is not None else [])]
            + ([build(_background_rects(matte), shape, self._bands)] if face == back else [])
            for face, shape in self.texture_shapes.items()
        }
        self._tables = {face: _Tables(shape, self.fixed_point) for face, shape in self.texture_shapes.items()}
        self._plans: dict[tuple[str, ...], _Plan] = {}  # a frame's jobs by its faces
        self._lock = threading.Lock()

    def __call__(self, textures: Mapping[str, np.ndarray]) -> np.ndarray:
        """Composite over one frame's textures.

        Parameters
        ----------
        textures : Mapping[str, ndarray (Ht, Wt, 3)]
            One texture per face, of the shape given at construction, any real
            numeric dtype, in the units of ``F`` (``uint8`` is not rescaled).
            A face left out is dark.

        Returns
        -------
        ndarray, shape (H, W, 3), float32
            ``C`` of equation (1).

        Raises
        ------
        UsageError
            Naming the face, if a texture is for a face the matte lacks or
            that had no shape at construction, has the wrong shape, or is not
            a real 3-channel image.
        """
        check_textures(self.matte, self.texture_shapes, textures)
        with self._lock:  # one frame at a time in the tables
            faces = tuple(textures)
            if faces not in self._plans:
                self._plans[faces] = _plan(self, faces, self.threads)
            frame = _Frame(self, textures, self._plans[faces])
            frame.run()
        return frame.out.reshape(*self.matte.shape, 3)

    def contributions(
        self, textures: Mapping[str, np.ndarray]
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The terms of equation (1) one by one, as in the paper's figure 7.

        Parameters
        ----------
        textures : Mapping[str, ndarray (Ht, Wt, 3)]
            As for calling the compositor.

        Returns
        -------
        base : ndarray, shape (H, W, 3), float32
            ``F + (1 - alpha) B``: foreground and uncovered backdrop.
        faces : dict[str, ndarray (H, W, 3) float32]
            ``R_i M(T_i, A_i)`` for each face given a texture. ``base`` plus
            all of these is the composite.

        Raises
        ------
        UsageError
            As for calling the compositor.
        """
        shape = (*self.matte.shape, 3)
        check_textures(self.matte, self.texture_shapes, textures)
        base = _padded(self._F.shape, np.float32)
        base[:] = self._F
        faces = {}
        with self._lock:  # the tables are the compositor's
            for face, image in textures.items():
                sums = _table(image, self._tables[face])
                reflections, *background = self._passes[face]
                faces[face] = _padded(self._F.shape, np.float32)
                faces[face][:] = 0
                for boxes in reflections:
                    _run(faces[face], sums, boxes, 0, len(boxes.records))
                for boxes in itertools.chain(*background):
                    _run(base, sums, boxes, 0, len(boxes.records))
        return base.reshape(shape), {face: term.reshape(shape) for face, term in faces.items()}


#: Pixels per band, a frame's unit of work: enough that a job's call costs
#: little beside its work (about 0.1 ms a face), few enough that every
#: thread gets many.
BAND_PIXELS = 16384

#: A texture gets fixed-point tables if its largest texel is then at least
#: this many steps (or if it is of integers that fit exactly): a box mean is
#: within 1/4096 of the largest texel of the float64 one.
FIXED_POINT_LEVELS = 2048


class _Sums(NamedTuple):
    """What a frame's gathers read of one texture."""

    table: np.ndarray  # (entries, 3): the summed-area table, uint32 fixed point or float64
    step: float  # of the table's sums (1 for float64)
    texels: np.ndarray  # (Ht * Wt, 3): the texture itself (summable), for boxes of one texel and the table


def _prepare(image: np.ndarray, tables: _Tables) -> _Sums:
    """A texture's summed-area table to fill (:func:`_fill`): fixed point where that keeps its precision,
    else float64; the step of its sums, and its texels."""
    image = np.asarray(image)
    texels = summable(image).reshape(-1, 3)
    if tables.fixed_point and (tables.levels >= FIXED_POINT_LEVELS or image.dtype.kind in "ui"):
        step = fixed_point_step(image)
        if step is not None and (tables.levels >= FIXED_POINT_LEVELS or step == 1.0):
            return _Sums(tables.array(np.uint32).reshape(-1, 3), step, texels)
    return _Sums(tables.array(np.float64).reshape(-1, 3), 1.0, texels)


def _fill(sums: _Sums, tables: _Tables, start: int, stop: int) -> None:
    """Rows ``start .. stop - 1`` of a texture's table: a strip of a fixed-point table, or the whole
    float64 table for the strip from row 0 (``cv2.integral`` has no strips)."""
    image = sums.texels.reshape(tables.shape[0] - 1, tables.shape[1] - 1, 3)
    if sums.table.dtype == np.uint32:
        fixed_point_rows(image, sums.step, start, stop, out=tables.array(np.uint32))
    elif start == 0:
        summed_area_table(image, out=tables.array(np.float64))


def _table(image: np.ndarray, tables: _Tables) -> _Sums:
    """A texture's summed-area table, filled at once, the step of its sums and its texels."""
    sums = _prepare(image, tables)
    _fill(sums, tables, 0, tables.shape[0])
    return sums


def _strips(rows: int, count: int) -> list[tuple[int, int]]:
    """``count`` strips of a table's ``rows`` (fewer if it has fewer) that cost alike to fill: a strip
    also sums the texels above it, at :data:`ROW_ABOVE_COST` of a row's cost a row.

    >>> _strips(513, 2), _strips(2, 3)
    ([(0, 285), (285, 513)], [(0, 1), (1, 2)])
    """
    count = max(1, min(count, rows))
    shrink = 1 - ROW_ABOVE_COST
    edges = [round(rows * (1 - shrink**s) / (1 - shrink**count)) for s in range(count + 1)]
    return list(zip(edges[:-1], edges[1:]))


#: What summing a texture row into the row above a strip costs (the int32
#: casts vectorize), against filling a table row: measured 0.2 at 512 x 512.
ROW_ABOVE_COST = 0.2


class _Plan(NamedTuple):
    """A frame's jobs over one list of faces, built once (see :class:`_Frame`)."""

    jobs: list[tuple[Callable, tuple]]  # a method of _Frame, and its arguments
    waits: list[int]  # per job, how many jobs it waits for
    then: list[list[int]]  # per job, the jobs that wait for it
    threads: int  # the threads that take them


def _plan(compositor: Compositor, faces: tuple[str, ...], threads: int) -> _Plan:
    """The jobs of a frame over ``faces``: per face its step, its table's strips and its bands."""
    bands = range(len(compositor._bands) - 1)
    threads = min(threads, len(bands))  # a helper per band at most: a frame of one band is not worth waking one
    plan = _Plan([], [], [], threads)

    def job(method: Callable, args: tuple, after: list[int]) -> int:
        plan.jobs.append((method, args))
        plan.waits.append(len(after))
        plan.then.append([])
        for j in after:
            plan.then[j].append(len(plan.jobs) - 1)
        return len(plan.jobs) - 1

    # The steps first: each reads a whole texture, and the strips of every table wait for one.
    steps = [job(_Frame._prepare, (face,), []) for face in faces]
    before: list[int] = []  # per band, its job of the face before
    for i, face in enumerate(faces):
        rows = compositor._tables[face].shape[0]
        strips = [job(_Frame._fill, (face, *strip), [steps[i]]) for strip in _strips(rows, threads)]
        before = [job(_Frame._gather, (i, face, band), strips + before[band : band + 1]) for band in bands]
    return plan


class _Frame:
    """One call's jobs (a :class:`_Plan`): the steps of the faces' tables, then face by face its table in
    strips of rows and its boxes in bands of pixels.

    The calling thread and the helpers each take the first job of the list
    whose jobs it waits for are done, and sleep only where none is: a face's
    strips wait for its step, its bands for its strips, and a band for the
    same band of the face before (a band takes its faces in their order, so
    that every pixel sums in one order whatever the threads). So a thread
    the system takes away holds up only what waits for its job, where taking
    jobs in the list's order held up the other thread at the next job that
    waited. Faces go one after another, each table filled by all threads
    and then gathered by all of them band by band: one table at a time in
    the caches measured twice as fast as all faces per band. The list and
    what waits for what are built once per set of faces; a job costs a few
    microseconds of Python, and a frame of no boxes half the CPU time it
    took when each frame built its list.
    """

    def __init__(self, compositor: Compositor, textures: Mapping[str, np.ndarray], plan: _Plan):
        self.compositor = compositor
        self.textures = textures
        self.plan = plan
        # F goes into each band with its first face (as a job, while the band
        # is in the cache, on any thread), or here if there is none.
        self.out = _padded(compositor._F.shape, np.float32)
        if not textures:
            self.out[:] = compositor._F
        self.sums: dict[str, _Sums] = {}
        self.waits = list(plan.waits)  # per job, how many of the jobs it waits for are not done
        self.taken = [False] * len(plan.jobs)
        self.first = 0  # every job before it is taken
        self.done = self.running = self.asleep = 0
        self.changed = threading.Condition(threading.Lock())  # a job done or failed
        self.failure: BaseException | None = None

    def run(self) -> None:
        for _ in range(self.plan.threads - 1):
            _helpers(self.plan.threads - 1).submit(self._work)
        self._work()
        with self.changed:  # a failed frame's other jobs end before it is given up
            while self.running:
                self._sleep()
        if self.failure is not None:
            raise self.failure

    def _work(self) -> None:
        jobs, then = self.plan.jobs, self.plan.then
        with self.changed:
            while self.failure is None and self.done < len(jobs):
                k = self._ready()
                if k is None:
                    self._sleep()
                    continue
                self.taken[k] = True
                self.running += 1
                job, args = jobs[k]
                self.changed.release()
                try:
                    job(self, *args)
                    failed = None
                except BaseException as exc:  # the calling thread raises it
                    failed = exc
                self.changed.acquire()
                self.running -= 1
                if failed is not None:
                    self.failure = self.failure or failed
                else:
                    self.done += 1
                    for j in then[k]:
                        self.waits[j] -= 1
                if self.asleep:
                    self.changed.notify_all()

    def _sleep(self) -> None:
        """Wait for a job to end (the lock held)."""
        self.asleep += 1
        self.changed.wait()
        self.asleep -= 1

    def _ready(self) -> int | None:
        """The first job not taken whose jobs it waits for are done, if any (the lock held)."""
        taken, waits, count = self.taken, self.waits, len(self.taken)
        while self.first < count and taken[self.first]:
            self.first += 1
        for k in range(self.first, count):
            if not taken[k] and waits[k] == 0:
                return k
        return None

    def _prepare(self, face: str) -> None:
        self.sums[face] = _prepare(self.textures[face], self.compositor._tables[face])

    def _fill(self, face: str, start: int, stop: int) -> None:
        _fill(self.sums[face], self.compositor._tables[face], start, stop)

    def _gather(self, i: int, face: str, band: int) -> None:
        if i == 0:
            pixels = slice(*self.compositor._bands[band : band + 2])
            self.out[pixels] = self.compositor._F[pixels]
        for boxes in itertools.chain(*self.compositor._passes[face]):
            _run(self.out, self.sums[face], boxes, boxes.starts[band], boxes.starts[band + 1])


_POOL: tuple[ThreadPoolExecutor, int, int] | None = None  # the helpers, their number, their process
_POOL_LOCK = threading.Lock()


def _helpers(count: int) -> ThreadPoolExecutor:
    """The process's helper threads for frames, at least ``count`` of them.

    A forked child gets its own: its parent's threads do not exist there.
    """
    global _POOL
    with _POOL_LOCK:
        if _POOL is None or _POOL[1] < count or _POOL[2] != os.getpid():
            _POOL = ThreadPoolExecutor(max_workers=count, thread_name_prefix="compositor"), count, os.getpid()
        return _POOL[0]


def composite(matte: EnvironmentMatte, textures: Mapping[str, np.ndarray], *, slant: bool = True) -> np.ndarray:
    """Composite a matte over textures once (equation 1).

    Parameters
    ----------
    matte : EnvironmentMatte
        The matte, ``H x W``.
    textures : Mapping[str, ndarray (Ht, Wt, 3)]
        One texture per face, any resolution; a face left out is dark.
    slant : bool, keyword-only
        As for :class:`Compositor`.

    Returns
    -------
    ndarray, shape (H, W, 3), float32
        The composite. For many frames over one matte build a
        :class:`Compositor` instead, which does the per-matte work once.

    Raises
    ------
    UsageError
        Naming the face, as for :class:`Compositor`.
    """
    shapes = {face: _texture_shape(face, image) for face, image in textures.items()}
    return Compositor(matte, shapes, slant=slant)(textures)


def alpha_composite(
    F: np.ndarray, alpha: np.ndarray, background: np.ndarray, *, direct: np.ndarray | None = None
) -> np.ndarray:
    """Traditional matte composite ``F + (1 - alpha) B``.

    Parameters
    ----------
    F : ndarray, shape (H, W, 3)
        Foreground colour.
    alpha : ndarray, shape (H, W)
        Coverage (or, for a traditional matte, opacity) in [0, 1].
    background : ndarray, shape (Hb, Wb, 3)
        Background texture, any resolution; ``B`` is its mean over what
        each pixel sees directly, by the same rule as :class:`Compositor`.
    direct : ndarray, shape (H, W, 4), optional
        Each pixel's directly seen rectangle of the background, as in a
        matte on a camera's pixel grid; its own cell if omitted.

    Returns
    -------
    ndarray, shape (H, W, 3), float32

    Raises
    ------
    UsageError
        If the shapes do not match.
    """
    F = np.asarray(F, dtype=np.float32)
    alpha = np.asarray(alpha, dtype=np.float32)
    if F.ndim != 3 or F.shape[2] != 3 or alpha.shape != F.shape[:2]:
        raise UsageError(
            f"alpha_composite needs F (H, W, 3) and alpha (H, W), got {F.shape} and {alpha.shape}"
        )
    if direct is not None and np.shape(direct) != (*alpha.shape, 4):
        raise UsageError(f"alpha_composite needs direct (H, W, 4) for alpha {alpha.shape}, got {np.shape(direct)}")
    h, w = alpha.shape
    empty = np.zeros((1, h, w), np.float32)
    matte = EnvironmentMatte(
        F=F, alpha=alpha, R=np.zeros((1, h, w, 3), np.float32), A=np.zeros((1, h, w, 4), np.float32),
        residual=empty, faces=("back",), direct=None if direct is None else np.asarray(direct, np.float32),
    )
    return composite(matte, {"back": background})


def check_textures(
    matte: EnvironmentMatte, texture_shapes: Mapping[str, tuple[int, int]], textures: Mapping[str, np.ndarray]
) -> None:
    """Check one frame's textures against the shapes a compositor was built for.

    Raises
    ------
    UsageError
        Naming the face, as for calling :class:`Compositor`.
    """
    for face, image in textures.items():
        shape = _texture_shape(face, image)
        want = texture_shapes.get(face)
        if want is None:
            _require_face(matte, face)
            raise UsageError(
                f"no texture shape was given for face {face!r} when this compositor was "
                f"built; build it with {face!r} in texture_shapes"
            )
        if shape != want:
            raise UsageError(
                f"the texture for face {face!r} is {shape[0]} x {shape[1]} but this "
                f"compositor was built for {want[0]} x {want[1]}"
            )


def _texture_shape(face: str, image: np.ndarray) -> tuple[int, int]:
    """``(Ht, Wt)`` of a face's texture, checking it is a real RGB image."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype.kind not in "uif":
        raise UsageError(
            f"the texture for face {face!r} must be a real (Ht, Wt, 3) image, "
            f"got shape {image.shape} and dtype {image.dtype}"
        )
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise UsageError(f"the texture for face {face!r} is empty ({image.shape})")
    return image.shape[0], image.shape[1]


def _require_face(matte: EnvironmentMatte, face: str) -> None:
    if face not in matte.faces:
        raise UsageError(f"this matte has no face {face!r}; it has: {', '.join(matte.faces)}")


def _checked_shape(matte: EnvironmentMatte, face: str, shape) -> tuple[int, int]:
    _require_face(matte, face)
    try:
        ht, wt = (int(s) for s in shape)
    except (TypeError, ValueError):
        raise UsageError(f"the texture shape for face {face!r} must be (Ht, Wt), got {shape!r}") from None
    if ht <= 0 or wt <= 0:
        raise UsageError(f"the texture shape for face {face!r} must be positive, got {shape!r}")
    return ht, wt


def _face_rects(matte: EnvironmentMatte, face: str, *, second: bool = False) -> _Rects:
    """Rectangles of the pixels that use this face, weighted by their ``R``; or (``second``) the second
    regions' (``A2``, ``R2``), one more pass of the face's reflections."""
    i = matte.faces.index(face)
    R = (matte.R2 if second else matte.R)[i].reshape(-1, 3)
    l, r, t, b = (matte.A2 if second else matte.A)[i].reshape(-1, 4).T
    pixel = np.flatnonzero(np.any(R != 0, axis=1) & (r > l) & (b > t))
    return _Rects(pixel, (l[pixel], r[pixel], t[pixel], b[pixel]), R[pixel])


def _background_rects(matte: EnvironmentMatte) -> _Rects:
    """Directly seen rectangles of the pixels not fully covered, weighted by ``1 - alpha``:
    the ``direct`` rectangles of a camera-grid matte, else the pixels' own cells."""
    alpha = matte.alpha.reshape(-1)
    h, w = matte.shape
    if matte.direct is None:
        pixel = np.flatnonzero(alpha < 1)
        y, x = np.divmod(pixel, w)
        rect = (x / w, (x + 1) / w, y / h, (y + 1) / h)
    else:
        l, r, t, b = matte.direct.reshape(-1, 4).T
        # A pixel that sees no backdrop (the room around the monitor) gets no background.
        pixel = np.flatnonzero((alpha < 1) & (r > l) & (b > t))
        rect = (l[pixel], r[pixel], t[pixel], b[pixel])
    return _Rects(pixel, rect, np.repeat(1 - alpha[pixel, None], 3, axis=1))


def _face_boxes(matte: EnvironmentMatte, face: str, shape: tuple[int, int]) -> _Boxes:
    """Whole-texel boxes of the pixels that use this face, weighted by their ``R``."""
    return _snapped(_face_rects(matte, face), shape)


def _background_boxes(matte: EnvironmentMatte, shape: tuple[int, int]) -> _Boxes:
    """Whole-texel directly seen boxes of the pixels not fully covered, weighted by ``1 - alpha``."""
    return _snapped(_background_rects(matte), shape)


def _snapped(rects: _Rects, shape: tuple[int, int]) -> _Boxes:
    """Rectangles as boxes of whole texels (:func:`texel_bounds`), weighted by ``coefficient / area``."""
    l, r, t, b = rects.rect
    ht, wt = shape
    (r0, r1), (c0, c1) = texel_bounds(t, b, ht), texel_bounds(l, r, wt)
    stride = wt + 1
    # int32 indices stream faster; only a table or image past 2**31 needs int64.
    index = np.int32 if max((ht + 1) * stride, rects.pixel.max(initial=0) + 1) < 2**31 else np.int64
    corners = np.stack([r0 * stride + c0, r1 * stride + c1, c1 - c0], axis=1).astype(index)
    area = (r1 - r0) * (c1 - c0)
    weight = (rects.coefficient / area[:, None]).astype(np.float32)
    return _Boxes(rects.pixel.astype(index), corners, weight)


def _snapped_pass(rects: _Rects, shape: tuple[int, int], bands: np.ndarray) -> _Pass:
    """The 32-byte records of a pass's whole-texel boxes on a texture of ``shape``, and where each band starts."""
    boxes = _snapped(rects, shape)
    records = np.empty((len(boxes.pixel), 8), np.uint32)
    a, d, w = boxes.corners.T
    records[:, :4] = np.stack([a, a + w, d - w, d], axis=1)
    weights = records.view(np.float32)
    weights[:, 4:7] = boxes.weight
    records[:, 7] = boxes.pixel
    return _Pass(records, weights, np.searchsorted(boxes.pixel, bands).astype(np.int64), 0)


def _snapped_passes(rects: _Rects, shape: tuple[int, int], bands: np.ndarray) -> list[_Pass]:
    """A pass's rectangles as whole-texel boxes, in up to two lists of records: boxes of one texel, the others."""
    l, r, t, b = rects.rect
    ht, wt = shape
    (r0, r1), (c0, c1) = texel_bounds(t, b, ht), texel_bounds(l, r, wt)
    single = (r1 - r0 == 1) & (c1 - c0 == 1)
    others = _parts(rects, shape, bands, [(_snapped_pass, ~single)])
    return _texel_passes(rects, single, r0 * wt + c0, bands) + others


def _exact_passes(rects: _Rects, shape: tuple[int, int], bands: np.ndarray) -> list[_Pass]:
    """A pass's rectangles for exact means, in up to three lists of records.

    Rectangles inside one texel (or exactly on one), whose mean is that
    texel, read it from the texture. Rectangles whose edges all lie on texel
    edges (within :data:`WHOLE_TEXEL` of a texel) get the four-read records
    of whole texels, the same texels (:func:`compositing.sat.texel_bounds`
    rounds such edges to themselves); the others fractional ones.
    """
    l, r, t, b = rects.rect
    ht, wt = shape
    (_, _, x, x_last), (_, _, y, y_last) = _texel_span(l, r, wt), _texel_span(t, b, ht)
    single = (x_last == x) & (y_last == y)
    whole = ~single & _on_texel_edges(l, r, wt) & _on_texel_edges(t, b, ht)
    others = _parts(rects, shape, bands, [(_snapped_pass, whole), (_fractional_pass, ~single & ~whole)])
    return _texel_passes(rects, single, (y * wt + x).astype(np.int64), bands) + others


def _parts(rects: _Rects, shape: tuple[int, int], bands: np.ndarray, parts) -> list[_Pass]:
    """The records of each ``(build, chosen)`` part of the rectangles that chose any."""
    return [build(_subset(rects, chosen), shape, bands) for build, chosen in parts if chosen.any()]


def _texel_passes(rects: _Rects, chosen: np.ndarray, texel: np.ndarray, bands: np.ndarray) -> list[_Pass]:
    """The records of the chosen rectangles, each of one texel (flat indices ``texel``), if any."""
    return [_texel_pass(_subset(rects, chosen), texel[chosen], bands)] if chosen.any() else []


def _texel_pass(rects: _Rects, texel: np.ndarray, bands: np.ndarray) -> _Pass:
    """The 20-byte records of boxes of one texel each: ``uint32`` the texel's
    flat index in the texture, the colour coefficient as float32, three,
    and the pixel. The mean over one texel is the texel, read as it is
    (no fixed-point step), in one read a channel where a box takes four or
    sixteen, and in the texture's order where the rectangles are the
    pixels' own cells at the matte's resolution."""
    records = np.empty((len(rects.pixel), 5), np.uint32)
    records[:, 0] = texel
    weights = records.view(np.float32)
    weights[:, 1:4] = rects.coefficient
    records[:, 4] = rects.pixel
    return _Pass(records, weights, np.searchsorted(rects.pixel, bands).astype(np.int64), 0, texel=True)


#: How near, in texels, an edge must be to a texel edge for the exact mean to
#: take whole texels: a billionth of a texel changes a mean by less than
#: float32 resolves.
WHOLE_TEXEL = 1e-9


def _on_texel_edges(lo: np.ndarray, hi: np.ndarray, n: int) -> np.ndarray:
    """Whether each ``[lo, hi)``, clipped to the texture, spans one or more whole texels of ``n``."""
    x0 = np.clip(np.asarray(lo, np.float64) * n, 0, n)
    x1 = np.clip(np.asarray(hi, np.float64) * n, 0, n)
    k0, k1 = np.rint(x0), np.rint(x1)
    return (np.abs(x0 - k0) <= WHOLE_TEXEL) & (np.abs(x1 - k1) <= WHOLE_TEXEL) & (k1 > k0)


def _subset(rects: _Rects, chosen: np.ndarray) -> _Rects:
    return _Rects(rects.pixel[chosen], tuple(edge[chosen] for edge in rects.rect), rects.coefficient[chosen])


def _texel_span(lo: np.ndarray, hi: np.ndarray, n: int):
    """Edges ``[lo, hi)`` in texels, clipped to ``[0, n]``, and the first and
    last texels they touch, ``j0 <= j1`` (``j1 = j0`` for an empty range)."""
    x0 = np.clip(np.asarray(lo, np.float64) * n, 0, n)
    x1 = np.clip(np.asarray(hi, np.float64) * n, 0, n)
    j0 = np.minimum(np.floor(x0), n - 1)
    return x0, x1, j0, np.maximum(np.ceil(x1) - 1, j0)


def _axis(lo: np.ndarray, hi: np.ndarray, n: int):
    """One axis of fractional boxes, in texels: the first texel, the offset
    to the last, the weights of the first and last, and the extent.

    The rectangle ``[x0, x1]`` (clipped to ``[0, n]``) covers its first
    texel ``j0`` by ``j0 + 1 - x0``, the texels between whole, and its last
    ``j1`` by ``x1 - j1``; one inside a single texel (or empty) takes that
    texel whole, with last weight 0 and extent 1, so its mean is the texel.
    """
    x0, x1, j0, j1 = _texel_span(lo, hi, n)
    single = j1 == j0
    first = np.where(single, 1.0, j0 + 1 - x0)
    last = np.where(single, 0.0, x1 - j1)
    extent = np.where(single, 1.0, x1 - x0)
    offset = np.where(single, 1, j1 - j0)
    return j0.astype(np.int64), offset.astype(np.int64), first, last, extent


def _fractional_pass(rects: _Rects, shape: tuple[int, int], bands: np.ndarray) -> _Pass:
    """The 48-byte records of a pass's fractional boxes on a texture of ``shape``.

    ``records[k]`` is ``uint32`` ``a``, the flat table index of the first
    texel's corner (y0, x0); ``dx``, the columns to the last texel's corner;
    ``dy``, the flat offset to the last texel's row; the pixel; then as
    float32 the first and last texels' weights along x, then along y, and
    the colour coefficient over the area, three. :func:`_gather_fractional`
    reads the table at rows ``y0, y0 + 1, y0 + dy, y0 + dy + 1`` and columns
    ``x0, x0 + 1, x0 + dx, x0 + dx + 1`` (the last of each only where the
    last weight is nonzero, so that no read leaves the table).
    """
    l, r, t, b = rects.rect
    ht, wt = shape
    stride = wt + 1
    x0, dx, fx, lx, ex = _axis(l, r, wt)
    y0, dy, fy, ly, ey = _axis(t, b, ht)
    records = np.zeros((len(rects.pixel), 12), np.uint32)
    records[:, 0] = y0 * stride + x0
    records[:, 1] = dx
    records[:, 2] = dy * stride
    records[:, 3] = rects.pixel
    weights = records.view(np.float32)
    weights[:, 4:8] = np.stack([fx, lx, fy, ly], axis=1)
    weights[:, 8:11] = rects.coefficient / (ex * ey)[:, None]
    return _Pass(records, weights, np.searchsorted(rects.pixel, bands).astype(np.int64), stride)


def _run(out, sums: _Sums, boxes: _Pass, start, stop) -> None:
    """Add the boxes ``start <= k < stop`` of a pass to ``out``, from a table of :class:`_Tables`."""
    if boxes.texel:
        _gather_texels(out, sums.texels, boxes.records, boxes.weights, start, stop)
    elif boxes.stride:
        stride = np.uint32(boxes.stride)
        _gather_fractional(out, sums.table, boxes.records, boxes.weights, sums.step, stride, start, stop)
    else:
        _gather(out, sums.table, boxes.records, boxes.weights, sums.step, start, stop)


@njit(cache=True, nogil=True)
def _gather_texels(out, texels, records, weights, start, stop):
    # out[pixel] += coefficient * texel, the three channels at once (_add_texel).
    row = np.uint64(weights.shape[1])
    for k in range(np.uint64(start), np.uint64(stop)):
        _add_texel(out, texels, weights, records[k, 4], records[k, 0], k * row + np.uint64(1))


@njit(cache=True, nogil=True)
def _gather(out, table, records, weights, step, start, stop):
    # out[pixel] += weight * step * (the table's sum over the box), for the
    # boxes start <= k < stop, the three channels at once (_add_box).
    # Unsigned indices, boxes included, as numba checks signed ones for
    # negative values: that check took a quarter of the time, and for the
    # box index a sixth of the vector code's. Asking the cache for the
    # corners of a box a few ahead took a sixth off.
    row, ahead, end = np.uint64(weights.shape[1]), np.uint64(PREFETCH_AHEAD), np.uint64(stop)
    for k in range(np.uint64(start), end):
        if k + ahead < end:
            for corner in range(4):
                _prefetch(table, np.uint64(records[k + ahead, corner]) * _CHANNELS)
        a, b, c, d, p = records[k, 0], records[k, 1], records[k, 2], records[k, 3], records[k, 7]
        _add_box(out, table, weights, p, a, b, c, d, k * row + np.uint64(4), step)


@njit(cache=True, nogil=True)
def _gather_fractional(out, table, records, weights, step, stride, start, stop):
    # out[pixel] += coefficient * step * (the exact sum over the box), the
    # three channels at once (_add_fractional_box). Asking the cache for the
    # rows of a box a few ahead took a fifth off the gather at 512 x 512
    # textures: the 16 reads touch about twice the cache lines of 4, and
    # without it their misses wait box by box. The rows and columns to ask
    # for come from the records alone (a row past the last texel where its
    # weight is 0: a prefetch never faults), a tenth less time than decoding
    # the box ahead.
    row, below, end = np.uint64(weights.shape[1]), np.uint64(stride), np.uint64(stop)
    for k in range(np.uint64(start), end):
        if k + np.uint64(PREFETCH_AHEAD) < end:
            ahead = k + np.uint64(PREFETCH_AHEAD)
            first, across = np.uint64(records[ahead, 0]), np.uint64(records[ahead, 1])
            down = np.uint64(records[ahead, 2])
            for r in (first, first + below, first + down, first + down + below):  # its first and last columns
                _prefetch(table, r * _CHANNELS)
                _prefetch(table, (r + across) * _CHANNELS)
        p, a, y1, y2, y3, x2, x3, fx, lx, fy, ly = _fractional_box(records, weights, k, stride)
        _add_fractional_box(out, table, weights, p, a, y1, y2, y3, x2, x3, fx, lx, fy, ly, k * row + np.uint64(8), step)


#: Boxes ahead whose table entries the gathers ask the cache for (2 to 4
#: measured alike, 8 and 16 a third of the gain less).
PREFETCH_AHEAD = 4

#: Elements a table entry (the channels), as an unsigned constant: the
#: table's flat index of entry ``e`` is ``_CHANNELS * e``.
_CHANNELS = np.uint64(3)


@intrinsic
def _prefetch(typingctx, array, index):
    # Ask the cache for element ``index`` of a contiguous array, to be read
    # soon: LLVM's prefetch, a hint that never faults.
    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        byte, word = ir.IntType(8).as_pointer(), ir.IntType(32)
        hint = builder.module.declare_intrinsic(
            "llvm.prefetch", fnty=ir.FunctionType(ir.VoidType(), [byte, word, word, word])
        )
        # A read (0), kept in every cache level (3), of data (1).
        builder.call(hint, [builder.bitcast(builder.gep(data, [args[1]]), byte), word(0), word(3), word(1)])
        return context.get_dummy_value()

    return types.void(array, index), codegen


@njit(cache=True, nogil=True, inline="always")
def _fractional_box(records, weights, k, stride):
    # Box k of a fractional pass: its pixel; the flat table indices of its
    # rows a, a + stride, a + dy, a + dy + ey and the offsets dx, dx + ex of
    # its last columns (ex and ey 0 where the last weight is, so that no read
    # leaves the table); the first and last weights along x and along y.
    # Unsigned, as numba checks signed indices for negative values.
    one, zero = np.uint32(1), np.uint32(0)
    a, dx, dy, p = records[k, 0], records[k, 1], records[k, 2], records[k, 3]
    fx, lx, fy, ly = np.float64(weights[k, 4]), np.float64(weights[k, 5]), np.float64(weights[k, 6]), np.float64(weights[k, 7])
    ex = one if lx > 0 else zero
    ey = stride if ly > 0 else zero
    return p, a, a + stride, a + dy, a + dy + ey, dx, dx + ex, fx, lx, fy, ly


# --- the box sums of all three channels at once, as LLVM vectors -------------------------------
#
# numba compiles the channel loops to scalar code; these build the same
# arithmetic on 4-lane vectors (the three channels and one unused lane):
# one 16-byte load a table entry instead of three, and one vector operation
# where there were three. The operations and their order are those of the
# scalar code, in float64, so the sums are bit for bit the same. A table
# entry's load reads the first channel of the next entry too, which is why
# the tables of :class:`_Tables` have room after their end.

_I32, _I64, _F32, _F64 = ir.IntType(32), ir.IntType(64), ir.FloatType(), ir.DoubleType()
_LANES = 4


def _lanes(*picks: int) -> ir.Constant:
    """A shuffle mask taking these lanes."""
    return ir.Constant(ir.VectorType(_I32, len(picks)), list(picks))


def _int64(builder, value):
    return builder.zext(value, _I64) if value.type.width < 64 else value


def _address(builder, data, offset, vector):
    """``data + offset`` (elements) as a pointer to ``vector``."""
    return builder.bitcast(builder.gep(data, [_int64(builder, offset)]), vector.as_pointer())


def _entry(builder, table, index, offset=None):
    """Table entry ``index`` (three channels, then the next entry's first) as 4 lanes of the table's type;
    or, given ``offset``, the one that many elements after ``table + 3 index``."""
    row = builder.gep(table, [builder.mul(_int64(builder, index), _I64(3))])
    vector = ir.VectorType(table.type.pointee, _LANES)
    return builder.load(_address(builder, row, _I64(0) if offset is None else offset, vector), align=4)


def _difference(builder, high, low):
    """``high - low``; in uint32 modulo 2**32, exact for the non-negative box sums of a fixed-point table."""
    return builder.fsub(high, low) if high.type.element == _F64 else builder.sub(high, low)


def _float64(builder, value):
    """A box sum as 4 lanes of float64 (from uint32 exactly, as numba converts the scalar)."""
    return value if value.type.element == _F64 else builder.uitofp(value, ir.VectorType(_F64, _LANES))


def _splat(builder, scalar):
    """A float64 in every lane."""
    vector = ir.VectorType(_F64, _LANES)
    one = builder.insert_element(ir.Constant(vector, ir.Undefined), scalar, _I32(0))
    return builder.shuffle_vector(one, ir.Constant(vector, ir.Undefined), _lanes(*[0] * _LANES))


def _rgb(builder, data, offset, signed=False):
    """The three numbers at ``data[offset:offset + 3]`` as 4 lanes of float64, the last 0 (integers
    ``signed`` or not), converted as numba converts each."""
    element = data.type.pointee
    three, wide = ir.VectorType(element, 3), ir.VectorType(_F64, _LANES)
    value = builder.load(_address(builder, data, offset, three), align=1)
    padded = builder.shuffle_vector(value, ir.Constant(three, None), _lanes(*range(_LANES)))
    if element == _F64:
        return padded
    if element == _F32:
        return builder.fpext(padded, wide)
    return builder.sitofp(padded, wide) if signed else builder.uitofp(padded, wide)


def _add_rgb(builder, out, pixel, value):
    """``out[pixel] += value`` in float64, rounded to float32, as numba adds a float64 to a float32 element.

    One 4-lane load (the next pixel's first channel too: ``out`` has room
    after its end), and a store of the three lanes only, as another thread
    may be adding to the next pixel."""
    offset = builder.mul(_int64(builder, pixel), _I64(3))
    old = builder.load(_address(builder, out, offset, ir.VectorType(_F32, _LANES)), align=4)
    total = builder.fptrunc(builder.fadd(builder.fpext(old, value.type), value), old.type)
    three = builder.shuffle_vector(total, total, _lanes(0, 1, 2))
    builder.store(three, _address(builder, out, offset, three.type), align=4)


def _contiguous(*arrays) -> bool:
    """Whether every array is C-contiguous: the vector code indexes their memory directly."""
    return all(isinstance(a, types.Array) and a.layout == "C" for a in arrays)


def _data(context, builder, signature, args, k):
    return context.make_array(signature.args[k])(context, builder, args[k]).data


@intrinsic
def _add_texel(typingctx, out, texels, weights, pixel, texel, weight):
    # out[pixel] += weights[weight:weight + 3] * texels[texel], any real dtype of texels.
    if not _contiguous(out, texels, weights):
        return None
    signed = isinstance(texels.dtype, types.Integer) and texels.dtype.signed

    def codegen(context, builder, signature, args):
        o, t, w = (_data(context, builder, signature, args, k) for k in range(3))
        p, texel, offset = args[3:]
        value = _rgb(builder, t, builder.mul(_int64(builder, texel), _I64(3)), signed)
        _add_rgb(builder, o, p, builder.fmul(_rgb(builder, w, offset), value))
        return context.get_dummy_value()

    return types.void(out, texels, weights, pixel, texel, weight), codegen


@intrinsic
def _add_box(typingctx, out, table, weights, pixel, a, b, c, d, weight, step):
    # out[pixel] += weights[weight:weight + 3] * ((S[d] - S[b]) - (S[c] - S[a])) * step),
    # the corners' bracketed differences never negative, so that fixed-point
    # tables need no wrap-around.
    if not _contiguous(out, table, weights):
        return None

    def codegen(context, builder, signature, args):
        o, t, w = (_data(context, builder, signature, args, k) for k in range(3))
        p, a, b, c, d, offset, step = args[3:]
        A, B, C, D = (_entry(builder, t, corner) for corner in (a, b, c, d))
        box = _float64(builder, _difference(builder, _difference(builder, D, B), _difference(builder, C, A)))
        _add_rgb(builder, o, p, builder.fmul(_rgb(builder, w, offset), builder.fmul(box, _splat(builder, step))))
        return context.get_dummy_value()

    return types.void(out, table, weights, pixel, a, b, c, d, weight, step), codegen


@intrinsic
def _add_fractional_box(typingctx, out, table, weights, pixel, a, y1, y2, y3, x2, x3, fx, lx, fy, ly, weight, step):
    # out[pixel] += weights[weight:weight + 3] * (the exact sum over the box) * step.
    # Along x the box reads columns x0, x0 + 1, x0 + x2, x0 + x3 (x3 = x2 for
    # a box in one texel, whose last weight is 0), and likewise rows a, y1,
    # y2, y3: the differences of those 4 x 4 reads are the sums over the 3 x 3
    # texel boxes of the first, inner and last texels along each axis, which
    # the edge weights combine: 9 conversions and 6 multiplications where
    # interpolating the corners took 16 and 20, and only the 9 box sums are
    # rounded; no branches (one for boxes in one texel measured slower).
    if not _contiguous(out, table, weights):
        return None

    def codegen(context, builder, signature, args):
        o, t, w = (_data(context, builder, signature, args, k) for k in range(3))
        p, rows, (x2, x3), edges, (offset, step) = args[3], args[4:8], args[8:10], args[10:14], args[14:]
        fx, lx, fy, ly = (_splat(builder, edge) for edge in edges)

        # The columns as element offsets from a row's first entry, so that each
        # read is that row's address plus one of them.
        offsets = [_I64(0), _I64(3)] + [builder.mul(_int64(builder, x), _I64(3)) for x in (x2, x3)]

        def columns(row):  # the row's table differences over the first column, the inner ones and the last
            s = [_entry(builder, t, row, offset) for offset in offsets]
            return [_difference(builder, s[m + 1], s[m]) for m in range(3)]

        def strip(low, high):  # the sum over the rows between, the columns weighted
            first, inner, last = (_float64(builder, _difference(builder, h, l)) for l, h in zip(low, high))
            return builder.fadd(builder.fadd(builder.fmul(fx, first), inner), builder.fmul(lx, last))

        r0, r1, r2, r3 = (columns(row) for row in rows)
        first, inner, last = strip(r0, r1), strip(r1, r2), strip(r2, r3)
        total = builder.fadd(builder.fadd(builder.fmul(fy, first), inner), builder.fmul(ly, last))
        _add_rgb(builder, o, p, builder.fmul(_rgb(builder, w, offset), builder.fmul(total, _splat(builder, step))))
        return context.get_dummy_value()

    return types.void(out, table, weights, pixel, a, y1, y2, y3, x2, x3, fx, lx, fy, ly, weight, step), codegen
