"""CPU compositing frame rate under load: the compositor against the ones it replaced, side by side.

Run from the repository root::

    python benchmarks/bench_composite.py               # 512 x 512, three faces, quiet and beside 2 busy processes
    python benchmarks/bench_composite.py --load 0      # quiet only
    python benchmarks/bench_composite.py --quick       # 64 x 64, seconds: a smoke check

The matte is the worst case of ``bench_core.py``: every pixel half covered
and seeing all three faces through a random rectangle (one texel to a
quarter of the face), with new random 512 x 512 textures every frame, so
every frame builds three summed-area tables and gathers four boxes a pixel.

Compared, on the same matte, boxes and textures:

* **before**: the compositor of numba ``parallel=True`` loops for the
  tables and the gather (kept below as the baseline), with numba's threads
  and with one;
* **then**: ``compositing/composite.py`` as it was at commit
  :data:`THEN` (read with ``git show``, so only in a clone): tables built
  whole, one face ahead, and jobs taken in their list's order, a thread
  waiting for its job's table or band; with the default threads and one;
* **now: snapped**: :class:`compositing.composite.Compositor` with
  ``fractional=False``, boxes snapped to whole texels as "before":
  ``uint32`` fixed-point tables filled in strips of rows by all threads,
  each thread taking the first job whose jobs are done; with the default
  threads and with one. Its largest difference from "before" (float64
  tables) is printed: within half a fixed-point step per unit of ``R``
  and ``1 - alpha``; and the same with ``fixed_point=False``, the float64
  tables (``cv2.integral``) it takes for textures that fixed point cannot
  hold;
* **now: fractional**: the compositor's default, exact means over the
  rectangles' fractional edges (sixteen table reads a box), with the
  default threads and with one, beside "then" fractional.

For each ``--load N`` the script starts ``N`` busy processes
(``while True: pass``), times the variants in interleaved rounds (each
round runs every variant for a few frames after an untimed one, so a change
in the machine's load hits all of them alike), and kills the processes. Figures are median
frames/s and median CPU time a frame (every thread of this process: the
work, which load changes little); ratios against "then" are what a busy
machine measures fairly. Targets at 512 x 512: 150 frames/s quiet on two cores, 60 beside two
busy processes.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import ModuleType

# Before numba loads OpenMP: its threads otherwise spin some 10 ms of CPU
# after each of the baseline's parallel loops, taken from the next variant.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba  # noqa: E402
import numpy as np  # noqa: E402
from numba import njit, prange  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# The viewer's benchmark: the same matte, textures and busy processes.
from bench_viewer import FACES, POOL, busy_processes, worst_case_matte  # noqa: E402
from compositing.composite import Compositor, _background_boxes, _face_boxes  # noqa: E402
from extraction.matte import EnvironmentMatte  # noqa: E402

TARGETS = {0: 150.0, 2: 60.0}  # frames/s at 512 x 512 by busy processes
TARGET_RESOLUTION = 512
ROOT = Path(__file__).resolve().parents[1]

#: The commit whose compositor "then" is: the last before its tables were
#: filled in strips and its jobs taken as they became ready.
THEN = "6796365"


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


@contextlib.contextmanager
def compositor_at(commit: str) -> Iterator[ModuleType | None]:
    """``compositing/composite.py`` as it was at ``commit``, imported as a module of its own (its kernels
    compiled afresh); None where git or the commit is missing."""
    try:
        source = subprocess.run(
            ["git", "show", f"{commit}:compositing/composite.py"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        yield None
        return
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"composite_{commit}.py"
        path.write_text(source)
        spec = importlib.util.spec_from_file_location(path.stem, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        yield module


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
    with compositor_at(THEN) as then:
        return _compare(args, n, threads, matte, shapes, pool, rounds, block, then)


def _compare(args, n, threads, matte, shapes, pool, rounds, block, then: ModuleType | None) -> int:
    """Time every variant (see the module documentation) and print the figures."""
    before = Baseline(matte, shapes)
    built: dict[str, Callable] = {}
    for era, module in (("then", then), ("now", sys.modules[Compositor.__module__])):
        if module is None:
            continue
        for path, fractional in (("snapped", False), ("fractional", True)):
            for count in (threads, 1):
                built[f"{era}: {path}, {_threads(count)}"] = module.Compositor(
                    matte, shapes, threads=count, fractional=fractional
                )
    built[f"now: snapped, float64 tables, {_threads(threads)}"] = Compositor(
        matte, shapes, threads=threads, fractional=False, fixed_point=False
    )
    now = built[f"now: snapped, {_threads(threads)}"]
    error = max(float(np.abs(now(t) - before(t, threads)).max()) for t in pool)
    print(f"{n} x {n} matte, {len(FACES)} faces, {n} x {n} textures, every pixel using every face")
    print(f"numba threads {threads} ({numba.threading_layer()} layer); largest |now - before| over {POOL} frames: {error:.2e}")
    if then is None:
        print(f"(no git history here: the compositor of commit {THEN} is left out)")
    else:
        same = all(np.array_equal(c(t), built[name.replace("then", "now", 1)](t))
                   for name, c in built.items() if name.startswith("then") for t in pool)
        print(f"now composites the bits of the compositor of commit {THEN}: {same}")
    cases = {
        f"before: numba parallel, {_threads(threads)}": lambda k: before(pool[k % POOL], threads),
        "before: numba parallel, 1 thread": lambda k: before(pool[k % POOL], 1),
    }
    cases.update({name: (lambda k, c=c: c(pool[k % POOL])) for name, c in sorted(built.items(), key=_order)})
    for load in args.load:
        with busy_processes(load):
            rates = interleaved_rates(cases, rounds, block)
        print(f"\n{load} busy processes: median frames/s over {rounds} x {block} frames each")
        for name, (fps, cpu) in rates.items():
            past = rates.get(name.replace("now", "then", 1)) if name.startswith("now") else None
            ratio = f"{fps / past[0]:5.2f} x then" if past else " " * 11
            cpu_ratio = f"  ({cpu / past[1]:4.2f} x then)" if past else ""
            print(f"  {name:<44}{fps:8.1f}/s  {ratio}  {cpu:6.1f} ms CPU a frame{cpu_ratio}")
        target = TARGETS.get(load)
        if target is not None and n == TARGET_RESOLUTION:
            best = max(rates[name][0] for name in cases if name.startswith("now"))
            print(f"  target {target:.0f}/s: {'met' if best >= target else 'missed'} ({best:.1f}/s)")
    return 0


def _threads(count: int) -> str:
    return "1 thread" if count == 1 else f"{count} threads"


def _order(item: tuple[str, Callable]) -> tuple[bool, str, bool]:
    """Snapped before fractional, each "then" just before its "now"."""
    era, variant = item[0].split(": ", 1)
    return "fractional" in variant, variant, era == "now"


if __name__ == "__main__":
    sys.exit(main())
