"""CPU compositing frame rate under load: the compositor against the one it replaced, side by side.

Run from the repository root::

    python benchmarks/bench_composite.py               # 512 x 512, three faces, quiet and beside 2 busy processes
    python benchmarks/bench_composite.py --load 0      # quiet only
    python benchmarks/bench_composite.py --quick       # 64 x 64, seconds: a smoke check

The matte is the worst case of ``bench_core.py``: every pixel half covered
and seeing all three faces through a random rectangle (one texel to a
quarter of the face), with new random 512 x 512 textures every frame, so
every frame builds three summed-area tables and gathers four boxes a pixel.

Compared, on the same matte, boxes and textures:

* **before**: the compositor as it was, numba ``parallel=True`` loops for
  the tables and the gather (kept below as the baseline), with numba's
  threads and with one;
* **now: snapped**: :class:`compositing.composite.Compositor` with
  ``fractional=False``, boxes snapped to whole texels as "before":
  ``uint32`` fixed-point tables (:func:`compositing.sat.fixed_point_table`),
  one 32-byte record a box, serial numba gathers that sum the three
  channels in one vector operation, shared out as small jobs, with the
  default threads and with one. Its largest difference from "before"
  (float64 tables) is printed: within half a fixed-point step per unit of
  ``R`` and ``1 - alpha``; and the same with ``fixed_point=False``, the
  float64 tables (``cv2.integral``) it takes for textures that fixed point
  cannot hold;
* **now: fractional**: the compositor's default, exact means over the
  rectangles' fractional edges (sixteen table reads a box, 48-byte
  records, their differences the integer sums over the nine texel boxes of
  first, inner and last texels), with the default threads and with one:
  the price of exactness against the snapped path (rectangles on whole
  texels, such as the backdrop through each pixel's own cell here, take
  its four reads);
* **previous**: both paths as they were before the gathers summed the
  channels as vectors, boxes of one texel read the texture and the tables
  summed three channels at once (the scalar loops and the passes as they
  were, kept below), with the default threads: whether the vector gathers
  and today's tables give the same bits on the same passes is printed.

For each ``--load N`` the script starts ``N`` busy processes
(``while True: pass``), times the variants in interleaved rounds (each
round runs every variant for a few frames after an untimed one, so a change
in the machine's load hits all of them alike), and kills the processes. Figures are median
frames/s and median CPU time a frame (every thread of this process: the
work, which load changes little); ratios against "before" are what a busy
machine measures fairly. Targets at 512 x 512: 150 frames/s quiet on two cores, 60 beside two
busy processes.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numba
import numpy as np
from numba import njit, prange

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# The viewer's benchmark: the same matte, textures and busy processes.
from bench_viewer import FACES, POOL, busy_processes, worst_case_matte  # noqa: E402
from compositing import composite, sat  # noqa: E402
from compositing.composite import (  # noqa: E402
    Compositor,
    _background_boxes,
    _background_rects,
    _face_boxes,
    _face_rects,
    _fractional_box,
)
from extraction.matte import EnvironmentMatte  # noqa: E402

TARGETS = {0: 150.0, 2: 60.0}  # frames/s at 512 x 512 by busy processes
TARGET_RESOLUTION = 512


# --- the baseline: the compositor's frame before it used cv2.integral and jobs --------------------


@njit(parallel=True, cache=True, nogil=True)
def _baseline_sat(image, out, blocks):
    h, w, c = image.shape
    out[0, :, :] = 0
    for i in prange(h):
        out[i + 1, 0, :] = 0
        for k in range(c):
            run = out[i + 1, 0, k]
            for j in range(w):
                run += image[i, j, k]
                out[i + 1, j + 1, k] = run
    for block in prange(blocks):
        for i in range(1, h + 1):
            for j in range(1 + block * w // blocks, 1 + (block + 1) * w // blocks):
                for k in range(c):
                    out[i, j, k] += out[i - 1, j, k]


@njit(parallel=True, cache=True, nogil=True)
def _baseline_gather(out, table, pixel, corners, weight):
    for k in prange(pixel.shape[0]):
        p = pixel[k]
        a, d, w = corners[k, 0], corners[k, 1], corners[k, 2]
        for ch in range(3):
            box = table[d, ch] - table[d - w, ch] - table[a + w, ch] + table[a, ch]
            out[p, ch] += weight[k, ch] * box


class Baseline:
    """The compositor as it was: float64 tables and gathers in numba parallel loops, over the same boxes."""

    def __init__(self, matte: EnvironmentMatte, shapes: dict[str, tuple[int, int]]):
        self.matte = matte
        back = matte.faces[0]
        self.passes = {
            face: [_face_boxes(matte, face, shape)] + ([_background_boxes(matte, shape)] if face == back else [])
            for face, shape in shapes.items()
        }

    def __call__(self, textures: dict[str, np.ndarray], threads: int) -> np.ndarray:
        numba.set_num_threads(threads)
        h, w = self.matte.shape
        out = self.matte.F.reshape(h * w, 3).astype(np.float32)  # a copy
        for face, image in textures.items():
            table = np.empty((image.shape[0] + 1, image.shape[1] + 1, 3))
            _baseline_sat(image, table, 4 * threads)
            for boxes in self.passes[face]:
                _baseline_gather(out, table.reshape(-1, 3), *boxes)
        return out.reshape(h, w, 3)


@njit(cache=True, nogil=True)
def _scalar_gather(out, table, records, weights, step, start, stop):
    # The snapped gather as it was: the channels one after another, in
    # int64 (float64 for a float64 table), the corners of the box four ahead
    # prefetched.
    columns = np.uint64(table.shape[1])
    for k in range(start, stop):
        if k + composite.PREFETCH_AHEAD < stop:
            for corner in range(4):
                composite._prefetch(table, np.uint64(records[k + composite.PREFETCH_AHEAD, corner]) * columns)
        a, b, c, d, p = records[k, 0], records[k, 1], records[k, 2], records[k, 3], records[k, 7]
        for ch in range(3):
            box = (table[d, ch] - table[b, ch]) - (table[c, ch] - table[a, ch])
            out[p, ch] += weights[k, 4 + ch] * (box * step)


@njit(cache=True, nogil=True)
def _scalar_gather_fractional(out, table, records, weights, step, stride, start, stop, wide):
    # The fractional gather as it was: the sums over the nine texel boxes
    # channel after channel, the differences in the type of ``wide`` (int64
    # for a fixed-point table, float64 for a float64 one), the rows of the
    # box four ahead prefetched.
    columns = np.uint64(table.shape[1])
    for k in range(start, stop):
        if k + composite.PREFETCH_AHEAD < stop:
            ahead = k + composite.PREFETCH_AHEAD
            _, ra, r1, r2, r3, rx, _, _, _, _, _ = _fractional_box(records, weights, ahead, stride)
            for row in (np.uint64(ra), r1, r2, r3):
                composite._prefetch(table, row * columns)
                composite._prefetch(table, (row + rx) * columns)
        p, a, y1, y2, y3, x2, x3, fx, lx, fy, ly = _fractional_box(records, weights, k, stride)
        for ch in range(3):
            f0, i0, l0 = _columns(table, a, x2, x3, ch, wide)
            f1, i1, l1 = _columns(table, y1, x2, x3, ch, wide)
            f2, i2, l2 = _columns(table, y2, x2, x3, ch, wide)
            f3, i3, l3 = _columns(table, y3, x2, x3, ch, wide)
            first = fx * (f1 - f0) + (i1 - i0) + lx * (l1 - l0)
            inner = fx * (f2 - f1) + (i2 - i1) + lx * (l2 - l1)
            last = fx * (f3 - f2) + (i3 - i2) + lx * (l3 - l2)
            out[p, ch] += weights[k, 8 + ch] * ((fy * first + inner + ly * last) * step)


@njit(cache=True, nogil=True, inline="always")
def _columns(table, row, x2, x3, ch, wide):
    s0, s1 = wide + table[row, ch], wide + table[row + np.uint32(1), ch]
    s2, s3 = wide + table[row + x2, ch], wide + table[row + x3, ch]
    return s1 - s0, s2 - s1, s3 - s2


def _scalar_fractional(out, table, *args) -> None:
    _scalar_gather_fractional(out, table, *args, np.int64(0) if table.dtype == np.uint32 else 0.0)


@njit(cache=True, nogil=True)
def _previous_fill_sat(image, out, scale, half):
    # The tables as they were summed: channel after channel, each texel cast and added in one loop.
    h, w, c = image.shape
    out[0, :, :] = 0
    for i in range(h):
        out[i + 1, 0, :] = 0
        for k in range(c):
            run = out[i + 1, 0, k]
            for j in range(w):
                out[i + 1, j + 1, k] = image[i, j, k] * scale + half
                run += out[i + 1, j + 1, k]
                out[i + 1, j + 1, k] = out[i, j + 1, k] + run


class Previous:
    """The compositor as it was before its gathers summed the channels as vectors, boxes of one texel read
    the texture and tables summed three channels at once: the scalar loops above, over the passes as they
    were."""

    def __init__(self, matte: EnvironmentMatte, shapes: dict[str, tuple[int, int]], threads: int, fractional: bool):
        self.compositor = Compositor(matte, shapes, threads=threads, fractional=fractional)
        bands, back = self.compositor._bands, matte.faces[0]
        self.compositor._passes = {
            face: [_previous_passes(_face_rects(matte, face), shape, bands, fractional)]
            + ([_previous_passes(_background_rects(matte), shape, bands, fractional)] if face == back else [])
            for face, shape in shapes.items()
        }

    def __call__(self, textures: dict[str, np.ndarray], *, scalar: bool = True) -> np.ndarray:
        """One frame, with the scalar gathers or (``scalar=False``) today's vector ones."""
        kept = composite._gather, composite._gather_fractional, sat._fill_sat
        if scalar:  # looked up at each call
            composite._gather, composite._gather_fractional = _scalar_gather, _scalar_fractional
            sat._fill_sat = _previous_fill_sat
        try:
            return self.compositor(textures)
        finally:
            composite._gather, composite._gather_fractional, sat._fill_sat = kept


def _previous_passes(rects, shape: tuple[int, int], bands: np.ndarray, fractional: bool) -> list:
    """A pass's records as they were: every box snapped, or fractional except those on whole texels."""
    if not fractional:
        return [composite._snapped_pass(rects, shape, bands)]
    (l, r, t, b), (ht, wt) = rects.rect, shape
    whole = composite._on_texel_edges(l, r, wt) & composite._on_texel_edges(t, b, ht)
    parts = ((composite._snapped_pass, whole), (composite._fractional_pass, ~whole))
    return composite._parts(rects, shape, bands, parts)


# --- timing ---------------------------------------------------------------------------------------


def interleaved_rates(
    cases: dict[str, Callable[[int], object]], rounds: int, block: int
) -> dict[str, tuple[float, float]]:
    """Median frames/s and CPU ms per frame (all threads) of each case, ``block`` frames at a time in ``rounds`` rounds."""
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in cases}
    for name, frame in cases.items():  # untimed: numba's kernels load, helper threads start
        frame(0)
    for r in range(rounds):
        for name, frame in cases.items():
            frame(r * block)  # untimed: threads the case before left spinning settle, this one's wake
            for k in range(block):
                start, cpu = time.perf_counter(), time.process_time()
                frame(r * block + k)
                times[name].append((time.perf_counter() - start, time.process_time() - cpu))
    return {
        name: (1.0 / statistics.median(w for w, _ in t), 1e3 * statistics.median(c for _, c in t))
        for name, t in times.items()
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--resolution", type=int, default=TARGET_RESOLUTION, help="matte and texture side (default 512)")
    parser.add_argument(
        "--load", type=int, nargs="+", default=[0, 2], metavar="N",
        help="busy processes to run beside the timing, one figure each (default: 0 2)",
    )
    parser.add_argument("--rounds", type=int, default=10, help="interleaved rounds (default 10)")
    parser.add_argument("--block", type=int, default=5, help="frames per case per round (default 5)")
    parser.add_argument("--quick", action="store_true", help="64 x 64, 2 rounds of 2 frames")
    args = parser.parse_args(argv)
    n = 64 if args.quick else args.resolution
    rounds, block = (2, 2) if args.quick else (args.rounds, args.block)
    threads = numba.get_num_threads()
    matte = worst_case_matte(n)
    shapes = {face: (n, n) for face in FACES}
    rng = np.random.default_rng(2)
    pool = [{face: rng.random((n, n, 3), dtype=np.float32) for face in FACES} for _ in range(POOL)]
    now = Compositor(matte, shapes, threads=threads, fractional=False)
    now_serial = Compositor(matte, shapes, threads=1, fractional=False)
    float64 = Compositor(matte, shapes, threads=threads, fractional=False, fixed_point=False)
    fractional = Compositor(matte, shapes, threads=threads)
    fractional_serial = Compositor(matte, shapes, threads=1)
    before = Baseline(matte, shapes)
    previous = Previous(matte, shapes, threads, fractional=False)
    previous_fractional = Previous(matte, shapes, threads, fractional=True)
    # The vector gathers and today's tables do the arithmetic of the scalar loops in their order: the same bits.
    same = all(np.array_equal(c(t), c(t, scalar=False)) for t in pool for c in (previous, previous_fractional))
    error = max(float(np.abs(now(t) - before(t, threads)).max()) for t in pool)
    cases = {
        f"before: numba parallel, {threads} threads": lambda k: before(pool[k % POOL], threads),
        "before: numba parallel, 1 thread": lambda k: before(pool[k % POOL], 1),
        f"previous: snapped, {threads} threads": lambda k: previous(pool[k % POOL]),
        f"now: snapped, {threads} threads": lambda k: now(pool[k % POOL]),
        "now: snapped, 1 thread": lambda k: now_serial(pool[k % POOL]),
        f"now: snapped, float64 tables, {threads} thr.": lambda k: float64(pool[k % POOL]),
        f"previous: fractional, {threads} threads": lambda k: previous_fractional(pool[k % POOL]),
        f"now: fractional, {threads} threads": lambda k: fractional(pool[k % POOL]),
        "now: fractional, 1 thread": lambda k: fractional_serial(pool[k % POOL]),
    }
    print(f"{n} x {n} matte, {len(FACES)} faces, {n} x {n} textures, every pixel using every face")
    print(f"numba threads {threads} ({numba.threading_layer() if error >= 0 else ''} layer); "
          f"largest |now - before| over {POOL} frames: {error:.2e}; "
          f"today's gathers and tables on the previous passes give its bits: {same}")
    baseline = next(iter(cases))
    for load in args.load:
        with busy_processes(load):
            rates = interleaved_rates(cases, rounds, block)
        print(f"\n{load} busy processes: median frames/s over {rounds} x {block} frames each")
        for name, (fps, cpu) in rates.items():
            print(f"  {name:<42}{fps:8.1f}/s  {fps / rates[baseline][0]:5.2f} x before  {cpu:6.1f} ms CPU a frame")
        cpu = {name: c for name, (_, c) in rates.items()}
        ratios = (f"{path} {cpu[f'now: {path}, {threads} threads'] / cpu[f'previous: {path}, {threads} threads']:.2f}"
                  for path in ("snapped", "fractional"))
        print(f"  CPU a frame, now / previous ({threads} threads): {', '.join(ratios)}")
        target = TARGETS.get(load)
        if target is not None and n == TARGET_RESOLUTION:
            best = max(rates[name][0] for name in cases if name.startswith("now"))
            print(f"  target {target:.0f}/s: {'met' if best >= target else 'missed'} ({best:.1f}/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
