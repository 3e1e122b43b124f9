"""Frame rate of the GPU compositor (what ``rigctl view`` draws) beside the CPU compositor's.

Run from the repository root::

    python benchmarks/bench_viewer.py              # 512 x 512, three faces
    python benchmarks/bench_viewer.py --quick      # 64 x 64, seconds

Over a worst-case matte (every pixel covered, every pixel seeing every face
through a random rectangle, as in ``bench_core.py``) with new random
512 x 512 textures each frame, so each frame pays for uploading the textures
and building their summed-area tables. The GPU is timed twice: the viewer's
frame (composite into the GPU's float framebuffer, ``glFinish``) and a frame
read back to numpy. Each is measured quiet and again with two busy processes
(``python -c "while True: pass"``) beside it, killed at the end. Also prints
the largest difference between the two compositors.

On a machine without a GPU the offscreen context is Mesa's llvmpipe, a
rasteriser on the CPU: its figures are a CPU's, not a GPU's.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from compositing.composite import Compositor  # noqa: E402
from compositing.gpu import GpuCompositor, create_context  # noqa: E402
from extraction.matte import EnvironmentMatte  # noqa: E402

FACES = ("back", "left", "right")
POOL = 4  # distinct texture sets, cycled


def worst_case_matte(n: int, seed: int = 1) -> EnvironmentMatte:
    """Every pixel half covered and seeing every face through a random rectangle, one texel to a quarter wide."""
    rng = np.random.default_rng(seed)
    m = len(FACES)
    width = np.exp(rng.uniform(np.log(1 / n), np.log(0.25), (m, n, n, 2)))
    start = rng.uniform(0.0, 1.0 - width)
    A = np.stack([start[..., 0], start[..., 0] + width[..., 0], start[..., 1], start[..., 1] + width[..., 1]], -1)
    return EnvironmentMatte(
        F=rng.uniform(0.0, 0.1, (n, n, 3)).astype(np.float32), alpha=np.full((n, n), 0.5, np.float32),
        R=rng.uniform(0.1, 0.3, (m, n, n, 3)).astype(np.float32), A=np.clip(A, 0, 1).astype(np.float32),
        residual=np.zeros((m, n, n), np.float32), faces=FACES,
    )


def frames_per_second(frame: Callable[[int], object], frames: int) -> float:
    """Median frame rate of ``frame(k)`` over ``frames`` frames, after two untimed ones."""
    for k in range(2):
        frame(k)
    times = []
    for k in range(frames):
        start = time.perf_counter()
        frame(k)
        times.append(time.perf_counter() - start)
    return 1.0 / statistics.median(times)


@contextlib.contextmanager
def busy_processes(n: int) -> Iterator[None]:
    """``n`` processes that keep a core busy each, for as long as the block runs."""
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield
    finally:
        for proc in busy:
            proc.kill()
            proc.wait()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--resolution", type=int, default=512, help="matte and texture side (default 512)")
    parser.add_argument("--frames", type=int, default=20, help="timed frames per figure (default 20)")
    parser.add_argument("--quick", action="store_true", help="64 x 64, 5 frames")
    args = parser.parse_args(argv)
    n, frames = (64, 5) if args.quick else (args.resolution, args.frames)
    matte = worst_case_matte(n)
    shapes = {face: (n, n) for face in FACES}
    rng = np.random.default_rng(2)
    pool = [{face: rng.random((n, n, 3), dtype=np.float32) for face in FACES} for _ in range(POOL)]
    ctx = create_context()
    gpu = GpuCompositor(matte, shapes, ctx=ctx)
    cpu = Compositor(matte, shapes)
    error = max(float(np.abs(gpu(t) - cpu(t)).max()) for t in pool)

    def gpu_frame(k: int) -> None:
        gpu.render(pool[k % POOL])
        ctx.finish()

    cases = {
        "GPU (framebuffer, as the viewer draws)": gpu_frame,
        "GPU (read back to numpy)": lambda k: gpu(pool[k % POOL]),
        "CPU Compositor": lambda k: cpu(pool[k % POOL]),
    }
    print(f"{n} x {n} matte, {len(FACES)} faces, {n} x {n} textures, every pixel using every face")
    print(f"OpenGL: {ctx.info['GL_RENDERER']} ({ctx.info['GL_VERSION']})")
    if "llvmpipe" in ctx.info["GL_RENDERER"] or "softpipe" in ctx.info["GL_RENDERER"]:
        print("  (a rasteriser on the CPU: these GPU figures are a CPU's, not a GPU's)")
    print(f"largest |GPU - CPU| over {POOL} frames of [0, 1] textures: {error:.2e}")
    rates = {name: [frames_per_second(frame, frames)] for name, frame in cases.items()}
    with busy_processes(2):
        for name, frame in cases.items():
            rates[name].append(frames_per_second(frame, frames))
    print(f"{'frames/s':<42}{'quiet':>10}{'2 busy':>10}")
    for name, (quiet, loaded) in rates.items():
        print(f"{name:<42}{quiet:>10.1f}{loaded:>10.1f}")
    gpu.release()
    ctx.release()
    return 0


if __name__ == "__main__":
    sys.exit(main())
