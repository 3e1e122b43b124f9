"""Where a camera-frame session loses PSNR against a texture-aligned one: whole-texel snapping, the silhouette, the interior.

Run from the repository root::

    python benchmarks/camera_frame_loss.py                    # mirror and diffuse, 64 texels, 192 x 144
    python benchmarks/camera_frame_loss.py --scenes glass-sphere --spp 16

Each scene is captured texture-aligned and by the on-axis camera that frames
the backdrop exactly (``benchmarks/camera_frame_accuracy.py``'s second
column: same noise, registered, extracted on the camera's grid). The
texture-aligned column is :func:`rigd.evaluate.evaluate_scene`'s score
(over backgrounds :data:`rigd.evaluate.SUPERSAMPLE` times finer). The
camera-frame matte is composited three ways: over the backgrounds at the
monitors' own resolution with rectangles snapped to whole texels
(``Compositor(fractional=False)``, the compositor before exact fractional
means: a camera pixel a third of a texel wide that straddles a texel edge
sees one texel, not both); the same with exact fractional means (the
default); and as scored, over the finer backgrounds. Per test background the
table also splits the fractional composite's squared error between the
silhouette (pixels the object covers only in part, from the ray tracer) and
the interior, and scores the matte extracted again with the backdrop's
solids as photographed, not smoothed (``rigd.extract.load_face(smooth=False)``):
what the noise of one photograph of each solid, inherited by every value
of the matte, costs.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.camera_frame_accuracy import variants  # noqa: E402
from compositing.composite import Compositor  # noqa: E402
from extraction.extract import extract_matte  # noqa: E402
from rigd.evaluate import environments, evaluate_scene, object_mask, psnr, truth  # noqa: E402
from rigd.extract import camera_frame, load_face  # noqa: E402
from rigd.session import Session  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=["mirror", "diffuse"])
    parser.add_argument("--texels", type=int, default=64)
    parser.add_argument("--camera", type=int, nargs=2, default=(192, 144), metavar=("W", "H"))
    parser.add_argument("--spp", type=int, default=4)
    args = parser.parse_args(argv)
    label, realism = list(variants().items())[0]
    print(f"Camera-frame ({label}) against texture-aligned: PSNR (dB) over the object's pixels; "
          f"{args.texels} texels, camera {args.camera[0]} x {args.camera[1]}, {args.spp} rays a pixel.\n")
    print("| scene | background | texture-aligned | camera-frame, snapped | camera-frame, fractional "
          "| fractional, 8x finer backgrounds | silhouette's share of the squared error | silhouette / interior "
          "| fractional, solids as photographed |")
    print("|---|---|---|---|---|---|---|---|---|")
    for scene in args.scenes:
        with tempfile.TemporaryDirectory() as tmp:
            aligned, _, _ = evaluate_scene(scene, Path(tmp) / "t", resolution=args.texels, spp=args.spp)
            scores, matte, rig = evaluate_scene(
                scene, Path(tmp) / "c", resolution=args.texels, spp=args.spp, realism=realism,
                camera_shape=(args.camera[1], args.camera[0]),
            )
            session = Session.open(Path(tmp) / "c")
            faces = [load_face(session, face.name, smooth=False) for face in session.faces]
            raw = extract_matte(session.sequence, faces, frame=camera_frame(session))
        mask = object_mask(rig)
        silhouette = mask & (rig.transport.coverage < 1)
        interior = mask & ~silhouette
        shapes = {face: (args.texels, args.texels) for face in rig.faces}
        snapped, fractional = Compositor(matte, shapes, fractional=False), Compositor(matte, shapes)
        photographed = Compositor(raw, shapes)
        differences = []
        for base, ours, (name, env) in zip(aligned, scores, environments(rig.faces, rig.texture_resolution).items()):
            expected = truth(rig, env)
            image = fractional(env)
            err = ((image - expected) ** 2).sum(axis=-1)
            row = [psnr(snapped(env), expected, mask), psnr(image, expected, mask), ours.matte_db,
                   psnr(photographed(env), expected, mask)]
            differences.append([db - base.matte_db for db in row])
            print(f"| {scene} | {name} | {base.matte_db:.1f} | {row[0]:.1f} | {row[1]:.1f} | {row[2]:.1f} "
                  f"| {err[silhouette].sum() / err[mask].sum():.2f} "
                  f"| {psnr(image, expected, silhouette):.1f} / {psnr(image, expected, interior):.1f} | {row[3]:.1f} |")
        mean = np.mean(differences, axis=0)
        print(f"| {scene} | mean difference | | {mean[0]:+.1f} | {mean[1]:+.1f} | {mean[2]:+.1f} | | | {mean[3]:+.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
