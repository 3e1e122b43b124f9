"""Where a camera-frame session loses PSNR against a texture-aligned one: silhouette or interior, and the direct view.

Run from the repository root::

    python benchmarks/camera_frame_loss.py                    # mirror and diffuse, 64 texels, 192 x 144
    python benchmarks/camera_frame_loss.py --scenes glass-sphere --spp 16

Each scene is captured texture-aligned and by the on-axis camera that frames
the backdrop exactly (``benchmarks/camera_frame_accuracy.py``'s second
column: same noise, registered, extracted on the camera's grid). Per test
background the table splits the camera-frame composite's squared error
between the silhouette (pixels the object covers only in part, from the
ray tracer) and the interior, and scores it again with the ``(1 - alpha) B``
term taken exactly over each pixel's direct rectangle instead of over the
whole texels the compositor snaps it to: a camera pixel a third of a texel
wide that straddles a texel edge sees both texels, the snapped one only one.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import scipy.ndimage

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.camera_frame_accuracy import variants  # noqa: E402
from compositing.composite import composite  # noqa: E402
from compositing.sat import summed_area_table, texel_bounds  # noqa: E402
from rigd.evaluate import environments, evaluate_scene, object_mask, psnr, truth  # noqa: E402


def direct_mean(direct: np.ndarray, texture: np.ndarray, *, exact: bool) -> np.ndarray:
    """Mean of ``texture`` over each ``(l, r, t, b)`` rectangle, ``(H, W, 3)``: exactly, or over whole texels as the compositor does.

    The summed-area table of a texture of constant texels is bilinear
    within each texel, so interpolating it linearly gives the exact integral
    over a rectangle with fractional edges.
    """
    rows, cols = texture.shape[:2]
    l, r, t, b = (direct[..., i].astype(np.float64) for i in range(4))
    table = summed_area_table(texture)
    if exact:
        def at(y, x):
            return np.stack([scipy.ndimage.map_coordinates(table[..., c], [y * rows, x * cols], order=1) for c in range(3)], -1)
        area = ((r - l) * cols * (b - t) * rows)[..., None]
        return (at(b, r) - at(t, r) - at(b, l) + at(t, l)) / np.maximum(area, 1e-12)
    r0, r1 = texel_bounds(t, b, rows)
    c0, c1 = texel_bounds(l, r, cols)
    total = table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0]
    return total / ((r1 - r0) * (c1 - c0))[..., None]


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
    print("| scene | background | texture-aligned | camera-frame | silhouette's share of the squared error "
          "| silhouette / interior | direct view exact |")
    print("|---|---|---|---|---|---|---|")
    for scene in args.scenes:
        with tempfile.TemporaryDirectory() as tmp:
            aligned, _, _ = evaluate_scene(scene, Path(tmp) / "t", resolution=args.texels, spp=args.spp)
            scores, matte, rig = evaluate_scene(
                scene, Path(tmp) / "c", resolution=args.texels, spp=args.spp, realism=realism,
                camera_shape=(args.camera[1], args.camera[0]),
            )
        mask = object_mask(rig)
        silhouette = mask & (rig.transport.coverage < 1)
        interior = mask & ~silhouette
        open_part = (1 - matte.alpha)[..., None]
        means = [[], []]
        for base, ours, (name, env) in zip(aligned, scores, environments(rig.faces, rig.texture_resolution).items()):
            expected, image = truth(rig, env), composite(matte, env)
            err = ((image - expected) ** 2).sum(axis=-1)
            exact = image + open_part * (direct_mean(matte.direct, env["back"], exact=True)
                                         - direct_mean(matte.direct, env["back"], exact=False))
            fixed = psnr(exact, expected, mask)
            means[0].append(ours.matte_db - base.matte_db)
            means[1].append(fixed - base.matte_db)
            print(f"| {scene} | {name} | {base.matte_db:.1f} | {ours.matte_db:.1f} | {err[silhouette].sum() / err[mask].sum():.2f} "
                  f"| {psnr(image, expected, silhouette):.1f} / {psnr(image, expected, interior):.1f} | {fixed:.1f} |")
        print(f"| {scene} | mean difference | | {np.mean(means[0]):+.1f} | | | {np.mean(means[1]):+.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
