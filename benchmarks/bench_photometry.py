"""Figures for docs/photometry.md: what a wrong declared response costs, and the calibration's accuracy and speed.

    PYTHONPATH=. python benchmarks/bench_photometry.py

1. A camera that stores sRGB but is declared ``{"kind": "gamma", "gamma": 2.2}``:
   the linear light it is read back as, against the truth, over the range.
2. The calibration of the test rig (tests/calibration/physics.py): response,
   cross-talk and monitor errors against the physics, and the time it takes.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "calibration"))

from physics import Camera, Rig, srgb  # noqa: E402

from calibration.calibrate import calibrate  # noqa: E402
from calibration.photometry import GammaResponse, linearize  # noqa: E402


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(10 * np.log10(1.0 / np.mean((a - b) ** 2)))


def srgb_declared_gamma() -> None:
    linear = np.linspace(0.0, 1.0, 100001)
    stored = np.rint(srgb(linear) * 65535).astype(np.uint16).reshape(1, -1, 1).repeat(3, axis=2)
    back = linearize(stored, GammaResponse(gamma=2.2))[0, :, 0].astype(np.float64)
    err = back - linear
    rel = np.abs(err[linear > 0.01]) / linear[linear > 0.01]
    worst = linear[np.argmax(np.abs(err))]
    print("sRGB camera declared gamma 2.2 (16-bit):")
    print(f"  PSNR over a uniform linear ramp      {psnr(back, linear):6.1f} dB")
    code = np.linspace(0, 1, 100001)
    lin_of_code = np.where(code <= 0.04045, code / 12.92, ((code + 0.055) / 1.055) ** 2.4)
    print(f"  PSNR over a uniform ramp of values   {psnr(code ** 2.2, lin_of_code):6.1f} dB")
    side = "dark" if err[np.argmax(np.abs(err))] < 0 else "bright"
    print(f"  largest error  {100 * np.abs(err).max():.2f}% of white (at linear {worst:.3f}, read {side})")
    print(f"  relative error above 1% of white: up to {100 * rel.max():.1f}% (mean {100 * rel.mean():.1f}%)")
    print(f"  at 0.1% of white: read {back[100] / linear[100]:.2f}x the truth")


def calibration_accuracy(name: str, camera: Camera) -> None:
    rig, base = Rig(camera=camera), 0.01
    photos = rig.calibration_photos(base, seed=7)
    start = time.perf_counter()
    cal = calibrate(photos, profile_hash="bench")
    took = time.perf_counter() - start
    print(f"calibration of the test rig, {name} ({len(photos)} shots of {rig.size}x{rig.size} px): {took:.2f} s")
    for c, t in enumerate(cal.channels):
        e = rig.response_error(t, c, base)
        print(
            f"  channel {'RGB'[c]}: response {e['psnr_db']:.1f} dB, error above 1% of saturation up to "
            f"{100 * e['relative']:.2f}%, below {100 * e['toe']:.3f}% of saturation; "
            f"black level {t.black:.1f} (true {camera.black:g})"
        )
    print(f"  cross-talk: largest entry error {np.abs(np.asarray(cal.crosstalk) - rig.true_crosstalk()).max():.4f}")
    for m in cal.monitors:
        t = rig.monitors[m.face]
        print(f"  {m.face}: gamma {m.gamma:.3f} (true {t.gamma}), black {m.black:.4f} (true {t.black})")


if __name__ == "__main__":
    srgb_declared_gamma()
    calibration_accuracy("filmic 16-bit camera", Camera())
    calibration_accuracy("sRGB 16-bit camera", Camera(response=srgb, black=0, read_noise=3))
    calibration_accuracy("filmic 8-bit camera", Camera(full=255, black=8, read_noise=0.4))
