"""Accuracy of camera-frame sessions against texture-aligned ones, every scene of the virtual rig.

Run from the repository root::

    python benchmarks/camera_frame_accuracy.py              # 64 texels, a 192 x 144 camera
    python benchmarks/camera_frame_accuracy.py --texels 128

Each scene is captured twice: by the texture-aligned camera (one pixel per
texel, format-1 style) and by a camera that sees the rig as a real one
does: 14 degrees off axis at 3.4 box widths, radial and tangential lens
distortion, the backdrop tilted and bulging, the room around it, shot and
read noise (the realistic preset without its photometric imperfections,
which need the photometric calibration job). The camera-frame session is
registered from its reference photographs and extracted on the camera's
pixel grid. Both are scored by PSNR over the object's pixels against the
ray tracer; the table (markdown) goes to stdout, with registration error
against the true geometry.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.virtual.realism import PRESETS, Realism  # noqa: E402
from drivers.virtual.scenes import scene_names  # noqa: E402
from rigd.evaluate import evaluate_scene  # noqa: E402
from rigd.extract import registration_of  # noqa: E402
from rigd.session import Session  # noqa: E402

#: The realistic preset's imperfections that photometric calibration, not registration, must undo.
PHOTOMETRIC = ("vignetting", "toe", "shoulder", "response_gamma", "black_level", "crosstalk", "gamma", "black", "primaries")


def variants() -> dict[str, Realism]:
    """The camera-frame rigs of the table, from least to most like a real one."""
    geometry = PRESETS["realistic"].without(*PHOTOMETRIC)
    same_noise = {"camera": {"read_noise": 0.002, "shot_noise": 0.0}}  # the texture camera's noise
    return {
        "registered, framing exactly": Realism().updated(same_noise),
        "pose, lens, monitor shape": geometry.updated(same_noise),
        "and the realistic sensor noise": geometry,
    }


def photometry_table(args: argparse.Namespace) -> None:
    """Each photometric imperfection alone, and all together, with the declared response and calibrated."""
    full = PRESETS["realistic"]
    geometry = full.without(*PHOTOMETRIC)
    rows = {"none (pose, lens, monitor shape, noise)": geometry}
    rows.update({name: full.without(*(p for p in PHOTOMETRIC if p != name)) for name in PHOTOMETRIC})
    rows["all together"] = full
    print(f"{args.scene}: mean PSNR (dB) over the object's pixels that see the backdrop, four test backgrounds; "
          f"{args.texels} texels, camera {args.camera[0]} x {args.camera[1]}, {args.spp} rays a pixel.\n")
    print("| imperfection | declared response | calibrated | calibration gains |")
    print("|---|---|---|---|")
    for label, realism in rows.items():
        cells = []
        for calibrated in (False, True):
            with tempfile.TemporaryDirectory() as tmp:
                scores, _, _ = evaluate_scene(
                    args.scene, Path(tmp) / "s", resolution=args.texels, spp=args.spp, realism=realism,
                    camera_shape=(args.camera[1], args.camera[0]), calibrated=calibrated,
                )
            cells.append(np.mean([s.matte_db for s in scores]))
        print(f"| {label} | {cells[0]:.1f} | {cells[1]:.1f} | {cells[1] - cells[0]:+.1f} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--texels", type=int, default=64)
    parser.add_argument("--camera", type=int, nargs=2, default=(192, 144), metavar=("W", "H"))
    parser.add_argument("--spp", type=int, default=16)
    parser.add_argument(
        "--photometry", metavar="SCENE", dest="scene",
        help="instead: each photometric imperfection alone and all together, declared response against calibrated",
    )
    args = parser.parse_args(argv)
    if args.scene:
        photometry_table(args)
        return 0
    rigs = variants()
    print(f"Mean PSNR (dB) over the object's pixels that see the backdrop, four test backgrounds; "
          f"{args.texels} texels, camera frame {args.camera[0]} x {args.camera[1]}, {args.spp} rays a pixel.\n")
    print("| scene | texture-aligned | " + " | ".join(rigs) + " | registration median / p99 (texels) |")
    print("|---|---|" + "---|" * len(rigs) + "---|")
    worst = 0.0
    for scene in scene_names():
        with tempfile.TemporaryDirectory() as tmp:
            aligned, _, _ = evaluate_scene(scene, Path(tmp) / "t", resolution=args.texels, spp=args.spp)
            base = np.mean([s.matte_db for s in aligned])
            cells = [f"{base:.1f}"]
            for k, (label, realism) in enumerate(rigs.items()):
                root = Path(tmp) / f"c{k}"
                scores, _, rig = evaluate_scene(
                    scene, root, resolution=args.texels, spp=args.spp, realism=realism,
                    camera_shape=(args.camera[1], args.camera[0]),
                )
                db = np.mean([s.matte_db for s in scores])
                cells.append(f"{db:.1f} ({db - base:+.1f})")
                if k == 1:
                    worst = min(worst, db - base)
            reg = registration_of(Session.open(root))
        truth = rig.texture_coordinates()
        err = np.hypot(reg.u - truth[..., 0], reg.v - truth[..., 1])
        err = err[np.isfinite(err)]
        print(f"| {scene} | " + " | ".join(cells) + f" | {np.median(err):.3f} / {np.quantile(err, 0.99):.3f} |")
    print(f"\nworst difference with pose, lens and monitor shape at the same noise: {worst:+.1f} dB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
