"""CPU time of the one-dimensional interval search's kernels (``extraction/intervals.py``) on noisy box data.

Run from the repository root; to compare two checkouts, run it in each::

    PYTHONPATH=$PWD python benchmarks/bench_search.py                          # 4096 cells, 20000 pixels
    PYTHONPATH=$PWD python benchmarks/bench_search.py --cells 1024 2048 4096   # bench_scale.py's face sizes
    PYTHONPATH=/other/checkout python benchmarks/bench_search.py               # the same, that checkout's code

Along one axis of ``--cells`` photograph pixels (as many pattern texels,
the stripe profiles of the real Gray-code sequence), each pixel sees a box
that moves smoothly from pixel to pixel (as an object's footprints do; boxes
at random places instead make every table entry a cache miss and the search
four times slower), with a random ``R`` and camera noise: what
:func:`extraction.tiles.solve_tile` hands the search of one axis. Times :func:`~extraction.intervals.search` (the table built before),
:func:`~extraction.intervals.refine_fraction` (three halvings, the
extraction's default) and :func:`~extraction.intervals.interval_error`,
the least CPU seconds of ``--rounds`` (``time.process_time``), and prints
microseconds per pixel and a digest of each one's results: equal digests
on two checkouts mean the same results to the bit. The code timed is the
``extraction`` that Python imports: ``PYTHONPATH=CHECKOUT`` picks a checkout.
"""

from __future__ import annotations

import argparse
import hashlib
import time

import numpy as np

from extraction import intervals
from extraction.patterns import PatternSequence

#: The camera noise of a photograph (standard deviation), as the virtual rig's default.
NOISE = 0.01
#: A sub-cell move must gain this many times a residual's noise variance (:data:`extraction.tiles.MARGIN`).
MARGIN = 4.0


def observations(n: int, pixels: int, seed: int = 0):
    """``(d, R, prefix, grid, lo, hi)``: noisy observations of planted boxes along an ``n``-cell axis."""
    seq = PatternSequence(n)
    profile = np.stack([seq.profile(p) for p in seq.stripes("x")]).astype(np.float64)
    prefix = intervals.prefix_sums(profile)
    grid = intervals.axis_grid(n, texels=n, coarse_cells=16, depth=None)
    rng = np.random.default_rng(seed)
    # Boxes that move smoothly from pixel to pixel, as an object's footprints do along a row of
    # photograph pixels (neighbours read neighbouring table entries), widths from 1 cell to all.
    t = np.linspace(0.0, 1.0, pixels)
    width = np.clip(np.round(n ** (0.5 + 0.5 * np.sin(2 * np.pi * t + 1.0))).astype(int), 1, n)
    lo = np.round((n - width) * (0.5 + 0.5 * np.sin(3 * np.pi * t))).astype(int)
    hi = lo + width
    R = rng.uniform(0.05, 1.0, (pixels, 3))
    means = (prefix[hi] - prefix[lo]) / width[:, None]
    d = means.reshape(pixels, -1, 3) * R[:, None, :] + rng.normal(0, NOISE, (pixels, len(profile), 3))
    return d, R, prefix, grid


def _digest(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:12]


def _timed(rounds: int, run):
    best, out = np.inf, None
    for _ in range(rounds):
        start = time.process_time()
        out = run()
        best = min(best, time.process_time() - start)
    return best, out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", type=int, nargs="+", default=[4096], help="cells (pixels and texels) along the axis")
    parser.add_argument("--pixels", type=int, default=20000, help="pixels searched")
    parser.add_argument("--rounds", type=int, default=3, help="runs of each kernel; the least CPU time is printed")
    args = parser.parse_args(argv)
    print(f"{'cells':>6} {'pixels':>7} {'kernel':16} {'cpu s':>7} {'us/pixel':>9} {'digest':>13}")
    for n in args.cells:
        d, R, prefix, grid = observations(n, args.pixels)
        table = intervals.face_table(prefix)
        small = slice(0, 64)  # compiles (or loads) the kernels outside the timing
        lo, hi, e = intervals.search(d[small], R[small], prefix, table, grid)
        intervals.refine_fraction(d[small], R[small], prefix, lo, hi, e, levels=3, margin=0.0)
        margin = MARGIN * 2 * NOISE**2  # a residual value differs two photographs
        seconds, (lo, hi, e) = _timed(args.rounds, lambda: intervals.search(d, R, prefix, table, grid))
        rows = [("search", seconds, _digest(lo, hi, e))]
        seconds, found = _timed(args.rounds, lambda: intervals.refine_fraction(d, R, prefix, lo, hi, e, levels=3, margin=margin))
        rows.append(("refine_fraction", seconds, _digest(*found)))
        seconds, error = _timed(args.rounds, lambda: intervals.interval_error(d, R, prefix, found[0], found[1]))
        rows.append(("interval_error", seconds, _digest(error)))
        for name, seconds, digest in rows:
            print(f"{n:6d} {args.pixels:7d} {name:16} {seconds:7.3f} {seconds / args.pixels * 1e6:9.2f} {digest:>13}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
