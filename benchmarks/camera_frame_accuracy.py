"""Accuracy of camera-frame sessions against texture-aligned ones, every scene of the virtual rig.

Run from the repository root::

    python benchmarks/camera_frame_accuracy.py              # 64 texels, a 192 x 144 camera
    python benchmarks/camera_frame_accuracy.py --texels 128

Each scene is captured by the texture-aligned camera (one pixel per texel,
format-1 style, its white at full scale) and by camera-frame rigs: an
on-axis camera framing the backdrop exactly with the texture camera's
sensor and exposure (the frame alone differs), the same at the realistic
camera's exposure (:data:`rigd.evaluate.HEADROOM`), and a camera that sees
the rig as a real one does: 14 degrees off axis at 3.4 box widths, radial
and tangential lens distortion, the backdrop tilted and bulging, the room
around it, at the texture camera's noise and then with the realistic shot
and read noise (the realistic preset without its photometric
imperfections, which need the photometric calibration job). Camera-frame
sessions are registered from their reference photographs and extracted on
the camera's pixel grid. All are scored by PSNR over the object's pixels
against the ray tracer; the table (markdown) goes to stdout, with
registration error against the true geometry.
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
from rigd.evaluate import HEADROOM, evaluate_scene  # noqa: E402
from rigd.extract import registration_of  # noqa: E402
from rigd.session import Session  # noqa: E402

#: The realistic preset's imperfections that photometric calibration, not registration, must undo.
PHOTOMETRIC = ("vignetting", "toe", "shoulder", "response_gamma", "black_level", "crosstalk", "gamma", "black", "primaries")


#: The column that compares the frame alone: the issue's "within 1 dB of texture-aligned".
SAME_CAPTURE = "registered, framing exactly, same exposure"


def variants() -> dict[str, tuple[Realism, float | None]]:
    """The camera-frame rigs of the table and their exposures, from least to most like a real one.

    Framing exactly, the camera's response is linear with no shoulder, so it
    is exposed as the texture-aligned camera is, its white at full scale
    (exposure 1); the texture-aligned path cannot be exposed lower, as it
    takes photographed values as the monitors' light. The other rigs take
    the realistic camera's exposure (None: :data:`rigd.evaluate.HEADROOM`).
    """
    geometry = PRESETS["realistic"].without(*PHOTOMETRIC)
    same_noise = {"camera": {"read_noise": 0.002, "shot_noise": 0.0}}  # the texture camera's noise
    framing = Realism().updated(same_noise)
    return {
        SAME_CAPTURE: (framing, 1.0),
        f"the same at {HEADROOM:.0%} exposure": (framing, None),
        "pose, lens, monitor shape": (geometry.updated(same_noise), None),
        "and the realistic sensor noise": (geometry, None),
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
    worst = dict.fromkeys(rigs, np.inf)
    for scene in scene_names():
        with tempfile.TemporaryDirectory() as tmp:
            aligned, _, _ = evaluate_scene(scene, Path(tmp) / "t", resolution=args.texels, spp=args.spp)
            base = np.mean([s.matte_db for s in aligned])
            cells = [f"{base:.1f}"]
            for k, (label, (realism, exposure)) in enumerate(rigs.items()):
                root = Path(tmp) / f"c{k}"
                scores, _, rig = evaluate_scene(
                    scene, root, resolution=args.texels, spp=args.spp, realism=realism,
                    camera_shape=(args.camera[1], args.camera[0]), exposure=exposure,
                )
                db = np.mean([s.matte_db for s in scores])
                cells.append(f"{db:.1f} ({db - base:+.1f})")
                worst[label] = min(worst[label], db - base)
            reg = registration_of(Session.open(root))
        truth = rig.texture_coordinates()
        err = np.hypot(reg.u - truth[..., 0], reg.v - truth[..., 1])
        err = err[np.isfinite(err)]
        print(f"| {scene} | " + " | ".join(cells) + f" | {np.median(err):.3f} / {np.quantile(err, 0.99):.3f} |")
    print("\nworst difference from texture-aligned: " + "; ".join(f"{k} {v:+.1f} dB" for k, v in worst.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
