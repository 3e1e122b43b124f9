"""Trace time of the virtual rig: the texture-aligned camera against the realistic one.

Run from the repository root::

    python benchmarks/bench_virtual_camera.py            # the test rig and a 480 x 320 camera
    python benchmarks/bench_virtual_camera.py --quick    # the test rig only

Each row traces both light transports of a rig (with the object and empty)
and renders one photograph; times are wall-clock medians of ``--repeat``
runs on whatever machine runs this, single-threaded numpy.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from drivers.virtual.realism import PRESETS
from drivers.virtual.rig import VirtualRig

#: (label, camera (H, W), texels per side, spp, camera model)
RIGS = [
    ("test rig, texture camera", (72, 96), 64, 4, None),
    ("test rig, realistic", (72, 96), 64, 4, "realistic"),
    ("480 x 320, realistic", (320, 480), 256, 4, "realistic"),
    ("480 x 320, realistic", (320, 480), 256, 16, "realistic"),
]


def _trace(shape: tuple[int, int], n: int, spp: int, model: str | None, scene: str) -> tuple[float, float]:
    """Seconds to trace both transports, and to render and capture one photograph."""
    rig = VirtualRig(
        scene, resolution=shape, texture_resolution=n, spp=spp, realism=None if model is None else PRESETS[model]
    )
    start = time.perf_counter()
    rig.transport, rig.empty  # noqa: B018
    traced = time.perf_counter() - start
    pattern = np.random.default_rng(0).random((n, n, 3)).astype(np.float32)
    start = time.perf_counter()
    rig.photograph({"back": pattern}, with_object=True)
    return traced, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the test rig only")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--scene", default="glass-sphere")
    args = parser.parse_args()
    rigs = RIGS[:2] if args.quick else RIGS
    print(f"scene {args.scene}; medians of {args.repeat}")
    print(f"{'rig':28s} {'H x W':>9s} {'N':>4s} {'spp':>4s} {'trace s':>8s} {'photo ms':>9s}")
    for label, shape, n, spp, model in rigs:
        runs = [_trace(shape, n, spp, model, args.scene) for _ in range(args.repeat)]
        traced = statistics.median(r[0] for r in runs)
        photo = statistics.median(r[1] for r in runs)
        print(f"{label:28s} {shape[0]:>4d}x{shape[1]:<4d} {n:>4d} {spp:>4d} {traced:>8.2f} {photo * 1e3:>9.1f}")


if __name__ == "__main__":
    main()
