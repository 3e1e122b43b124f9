"""Registration benchmark: camera photographs of one backdrop face -> dense texel map.

Run from the repository root::

    python benchmarks/bench_registration.py            # 1920 x 1280 camera, 512 texels
    python benchmarks/bench_registration.py --quick    # 320 x 240, a smoke check

The input is rendered by the tests' physical camera
(``tests/calibration/camera_sim.py``): a tilted, slightly curved monitor seen
through a distorting lens, 2 x 2 rays per pixel, with vignetting, colour gain,
crosstalk, a dark room and noise. Prints the wall-clock median of
:func:`calibration.registration.register` over the repeats and the accuracy
against the geometry's ground truth. Floor: 5 s at 1920 x 1280; exits with
status 1 if it is missed.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibration.registration import register  # noqa: E402
from extraction.patterns import PatternSequence  # noqa: E402
from tests.calibration.camera_sim import PhysicalCamera  # noqa: E402

FLOOR_S = 5.0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a 320 x 240 camera")
    parser.add_argument("--resolution", type=int, default=512, help="texels per side of the backdrop")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    width, height = (320, 240) if args.quick else (1920, 1280)
    # the same field of view as the tests' 160-pixel camera
    camera = PhysicalCamera(width=width, height=height, focal=230.0 * width / 160, curvature=0.05, supersample=2)
    sequence = PatternSequence(args.resolution)
    start = time.perf_counter()
    photos = camera.photograph(sequence)
    print(f"rendered {len(photos)} photographs of {width} x {height} in {time.perf_counter() - start:.1f} s")
    times = []
    for _ in range(args.repeat):
        start = time.perf_counter()
        reg = register(photos, sequence)
        times.append(time.perf_counter() - start)
    u, v, inside = camera.truth(sequence.resolution)
    both = inside & reg.valid
    error = np.hypot(reg.u - u, reg.v - v)[both]
    seconds = statistics.median(times)
    print(f"registration of a {width} x {height} face, {sequence.resolution} texels: {seconds:.2f} s "
          f"(median of {args.repeat}; floor {FLOOR_S:.0f} s)")  # fmt: skip
    print(f"  levels decoded: x {reg.levels['x']}, y {reg.levels['y']}; {reg.outlier_summary()}")
    print(f"  error against the geometry, texels: median {np.median(error):.4f}, "
          f"99th percentile {np.percentile(error, 99):.4f}, max {error.max():.4f}")  # fmt: skip
    print(f"  backdrop pixels registered: {both.sum()} of {inside.sum()}; lens {np.round(reg.model['distortion'], 4).tolist()}")
    if not args.quick and seconds > FLOOR_S:
        print(f"FLOOR MISSED: {seconds:.2f} s > {FLOOR_S:.0f} s")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
