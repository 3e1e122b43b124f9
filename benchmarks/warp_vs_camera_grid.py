"""Extraction on the camera's grid against warping every photograph into the texture frame first.

Run from the repository root::

    python benchmarks/warp_vs_camera_grid.py                 # every scene, 64 texels, a 192 x 144 camera
    python benchmarks/warp_vs_camera_grid.py --camera 96 72  # a camera coarser than the texture

Each scene is captured by the realistic camera's geometry (pose, lens,
monitor shape, the texture camera's noise) and registered. Then:

* **camera grid** (what the rig does): extraction on the camera's pixels
  (:mod:`extraction.frame`), composited there;
* **warp first**: every photograph resampled into the backdrop's texture
  frame through the fitted lens and homography (``cv2.remap``, bilinear, at
  each texel's centre), extracted as a texture-frame session, composited in
  the texture frame and sampled back at each camera pixel's registered
  texel (bilinear).

Both are scored against the ray tracer at the camera's pixels that see the
object in front of the backdrop; the table (mean PSNR over the four test
backgrounds, in dB) goes to stdout.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibration.registration import PlanarModel  # noqa: E402
from compositing.composite import composite  # noqa: E402
from drivers.virtual.realism import PRESETS  # noqa: E402
from drivers.virtual.rig import VirtualRig  # noqa: E402
from drivers.virtual.scenes import scene_names  # noqa: E402
from extraction.extract import FacePhotos, extract_matte  # noqa: E402
from extraction.patterns import PatternSequence  # noqa: E402
from rigd.evaluate import HEADROOM, environments, object_mask, psnr, truth  # noqa: E402
from rigd.extract import extract_session, face_photos, registration_of  # noqa: E402
from rigd.session import Session  # noqa: E402
from rigd.simulate import simulate_session  # noqa: E402

PHOTOMETRIC = ("vignetting", "toe", "shoulder", "response_gamma", "black_level", "crosstalk", "gamma", "black", "primaries")


def warped(faces: list[FacePhotos], model: PlanarModel, n: int) -> list[FacePhotos]:
    """Every photograph resampled at the camera point each texel centre maps to."""
    v, u = np.mgrid[:n, :n].astype(np.float64) + 0.5
    points = model.to_camera(np.column_stack([u.ravel(), v.ravel()])).astype(np.float32)
    map_x, map_y = points[:, 0].reshape(n, n), points[:, 1].reshape(n, n)

    def warp(photos):
        if photos is None:
            return None
        return {k: cv2.remap(p, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE) for k, p in photos.items()}

    return [FacePhotos(f.name, warp(f.objects), warp(f.references)) for f in faces]


def sampled_back(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A texture-frame image at each camera pixel's registered texel (bilinear; 0 off the backdrop)."""
    mx, my = (np.nan_to_num(c, nan=-10.0).astype(np.float32) - 0.5 for c in (u, v))
    return cv2.remap(image.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--texels", type=int, default=64)
    parser.add_argument("--camera", type=int, nargs=2, default=(192, 144), metavar=("W", "H"))
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--scenes", nargs="*", default=list(scene_names()))
    args = parser.parse_args(argv)
    realism = PRESETS["realistic"].without(*PHOTOMETRIC).updated({"camera": {"read_noise": 0.002, "shot_noise": 0.0}})
    n = args.texels
    print(f"Mean PSNR (dB), {n} texels, camera {args.camera[0]} x {args.camera[1]}, {args.spp} rays a pixel.\n")
    print("| scene | camera grid | warp first | difference |")
    print("|---|---|---|---|")
    for scene in args.scenes:
        rig = VirtualRig(scene, resolution=(args.camera[1], args.camera[0]), texture_resolution=n, spp=args.spp, realism=realism)
        rig.sensor.exposure = HEADROOM
        with tempfile.TemporaryDirectory() as tmp:
            session = simulate_session(rig, Path(tmp) / "s", sequence=PatternSequence(n))
            grid = extract_session(session)
            registration = registration_of(Session.open(Path(tmp) / "s"))
            faces = warped(face_photos(session), PlanarModel.from_dict(registration.model), n)
        flat = extract_matte(PatternSequence(n), faces)
        mask = object_mask(rig)
        scores = []
        for env in environments(rig.faces, n).values():
            expected = truth(rig, env)
            back = sampled_back(composite(flat, env), registration.u, registration.v)
            scores.append((psnr(composite(grid, env), expected, mask), psnr(back, expected, mask)))
        a, b = np.mean(scores, axis=0)
        print(f"| {scene} | {a:.1f} | {b:.1f} | {b - a:+.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
