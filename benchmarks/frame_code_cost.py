"""What the frame code costs the matte: the glass sphere with and without it, camera frame and texture frame.

Run from the repository root::

    python benchmarks/frame_code_cost.py                 # 64 texels, a 192 x 144 camera, 16 rays a pixel
    python benchmarks/frame_code_cost.py --texels 128 --camera 288 216

The code is drawn in the backdrop monitor's margin below the pattern region
(extraction/frame_code.py), so the patterns are the same with or without
it; what may differ is the light of the code cells reaching camera pixels
(directly, beside the backdrop) and the noise drawn. Prints, per frame, the
mean PSNR (dB) over the object's pixels for the four test backgrounds, and
whether the code was read from every photograph of the camera-frame session.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibration.frame_checks import locate_backdrop, read_code  # noqa: E402
from calibration.photometry import linearize  # noqa: E402
from drivers.virtual.realism import PRESETS  # noqa: E402
from extraction.frame_code import frame_value  # noqa: E402
from rigd.evaluate import evaluate_scene  # noqa: E402
from rigd.session import Session  # noqa: E402


def codes_read(root: Path) -> tuple[int, int]:
    """(photographs whose code reads as their own, photographs) of a stored camera-frame session."""
    session = Session.open(root)
    faces, names = [f.name for f in session.faces], [p.name for p in session.sequence]
    n = session.sequence.resolution
    u, v = locate_backdrop(linearize(session.read_frame("back", "reference", "solid-0"), session.manifest.response), n)
    keys = list(session.expected_frames())
    good = 0
    for face, pass_, pattern in keys:
        photo = linearize(session.read_frame(face, pass_, pattern), session.manifest.response)
        good += read_code(photo, u, v, n).value == frame_value(faces.index(face), names.index(pattern), len(names))
    return good, len(keys)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="glass-sphere")
    parser.add_argument("--texels", type=int, default=64)
    parser.add_argument("--camera", type=int, nargs=2, default=(192, 144), metavar=("W", "H"))
    parser.add_argument("--spp", type=int, default=16)
    args = parser.parse_args(argv)
    print(f"{args.scene}, {args.texels} texels, {args.spp} rays a pixel; mean PSNR (dB) over the object's pixels\n")
    print("| frame | without the code | with the code | difference | codes read |")
    print("|---|---|---|---|---|")
    frames = {"texture (one pixel a texel)": None, f"camera {args.camera[0]} x {args.camera[1]}, realistic": PRESETS["realistic"]}
    for label, realism in frames.items():
        cells, read = [], "-"
        for frame_code in (False, True):
            with tempfile.TemporaryDirectory() as tmp:
                root = Path(tmp) / "s"
                scores, _, _ = evaluate_scene(
                    args.scene, root, resolution=args.texels, spp=args.spp, realism=realism,
                    camera_shape=(args.camera[1], args.camera[0]), calibrated=realism is not None, frame_code=frame_code,
                )
                if frame_code and realism is not None:
                    read = "{} of {}".format(*codes_read(root))
            cells.append(float(np.mean([s.matte_db for s in scores])))
        print(f"| {label} | {cells[0]:.2f} | {cells[1]:.2f} | {cells[1] - cells[0]:+.2f} | {read} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
