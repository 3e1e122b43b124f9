"""Matte size on disk, loading time and compositing speed: per pixel what its model needs, or the largest model.

Run from the repository root::

    python benchmarks/bench_matte_size.py               # the glass sphere at 256 and the main job's matte
    python benchmarks/bench_matte_size.py --quick       # the sphere at 64 and the main job: a smoke check
    python benchmarks/bench_matte_size.py --matte M.npz # also any stored matte

The mattes: the glass sphere of the virtual rig (texture frame, three faces,
default extraction: per-pixel model selection) and the README's main job
(``configs/virtual.yaml`` run through ``rigctl start-session``: the camera's
pixel grid, three faces, with ``direct``). For each, three files:

* **compact**: ``save_matte(compact=True)`` (format version 4): background
  pixels store nothing, opaque ones ``F`` and ``alpha``, box ones ``R`` and
  ``A`` of the faces they use; ``residual``, ``direct`` and ``model`` dense;
* **dense**: the same matte as format version 3, every member at every
  pixel (its zeros deflate to little);
* **largest everywhere**: the matte as it would be if every pixel kept the
  largest model, a box on every face: each unused entry gets an ``R`` of
  about ``1e-20`` (distinct values, as fitted ones are) over the pixel's
  own cell (its ``direct`` rectangle, or a texel at the face's centre where
  it sees no backdrop), so the composite is the same to float32 rounding
  but every pixel carries, stores and composites a box on every face.
  Written dense (version 3).

Printed: bytes on disk (and of them, those of the members every form
stores at every pixel: ``residual``, ``direct``, ``model``), the members'
bytes uncompressed (in memory), median milliseconds of ``load_matte``, and median
frames/s of :class:`compositing.composite.Compositor` over new random
textures every frame (the best of :data:`ROUNDS` rounds in turn), which lists only the boxes a pixel uses (nonzero
``R``, non-empty rectangle): it skips background pixels and unused faces,
so the largest model everywhere costs what a compositor that does not skip
would. The compact file's loading is checked to give back the matte bit for
bit.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import yaml

from bench_core import FACES, Repeats, capture, frame_rate, median_time, traced_rig
from extraction.extract import extract_matte
from extraction.matte import BOX, EnvironmentMatte, load_matte, save_matte
from extraction.patterns import PatternSequence
from extraction.settings import ExtractionSettings

ROOT = Path(__file__).resolve().parents[1]
VIRTUAL = ROOT / "configs" / "virtual.yaml"
#: Members every form stores at every pixel.
DENSE = ("residual.npy", "direct.npy", "model.npy")
#: Rounds of compositing each matte, taking turns.
ROUNDS = 3
#: Coefficient of the boxes that stand in for the largest model: far below any texel's rounding.
NEGLIGIBLE = 1e-20


def sphere_matte(resolution: int) -> EnvironmentMatte:
    """The glass sphere's three-face matte, default extraction, texture frame."""
    rig, _ = traced_rig("glass-sphere", resolution, 4)
    sequence = PatternSequence(resolution)
    return extract_matte(sequence, capture(rig, sequence).photos, ExtractionSettings())


def main_job_matte(root: Path) -> tuple[EnvironmentMatte, int]:
    """The matte of ``rigctl start-session --profile configs/virtual.yaml``, and its texture resolution."""
    from rigd.cli import main

    data = yaml.safe_load(VIRTUAL.read_text())
    data["storage"]["root"] = str(root / "sessions")
    profile = root / "virtual.yaml"
    profile.write_text(yaml.safe_dump(data))
    if main(["-q", "start-session", "--profile", str(profile), "--socket", str(root / "none.sock")]) != 0:
        raise SystemExit("the main job failed")
    (matte,) = (root / "sessions").glob("*/matte.npz")
    return load_matte(matte), int(data["patterns"]["resolution"])


def largest_everywhere(matte: EnvironmentMatte, texels: int) -> EnvironmentMatte:
    """``matte`` with a negligible box on every face where a pixel uses none (module notes)."""
    unused = ~(np.any(matte.R != 0, axis=-1) & (matte.A[..., 1] > matte.A[..., 0]))
    h, w = matte.shape
    rows, cols = np.mgrid[:h, :w].astype(np.float32)
    cells = np.stack([cols / w, (cols + 1) / w, rows / h, (rows + 1) / h], -1)
    own = cells if matte.direct is None else matte.direct
    centre = np.float32([0.5, 0.5 + 1 / texels, 0.5, 0.5 + 1 / texels])
    own = np.where((own[..., 1] > own[..., 0])[..., None], own, centre)  # camera pixels that see no backdrop
    # distinct coefficients, as a fitted box's are: constants would deflate to nothing
    noise = np.random.default_rng(0).uniform(1, 2, matte.R.shape).astype(np.float32)
    arrays = matte.arrays()
    arrays["R"] = np.where(unused[..., None], np.float32(NEGLIGIBLE) * noise, matte.R)
    arrays["A"] = np.where(unused[..., None], own.astype(np.float32), matte.A)
    if matte.model is not None:
        arrays["model"] = np.full_like(matte.model, BOX)
    return EnvironmentMatte(**arrays, faces=matte.faces, meta=matte.meta, depth=matte.depth)


def measure(name: str, matte: EnvironmentMatte, texels: int, root: Path, repeats: Repeats, frames: int) -> list[str]:
    """One table row per form of ``matte``."""
    faces = [f for f in FACES if f in matte.faces]
    forms = {
        "compact": (matte, True),
        "dense": (matte, False),
        "largest everywhere": (largest_everywhere(matte, texels), False),
    }
    cells, loaded = {}, {}
    for form, (m, compact) in forms.items():
        path = save_matte(m, root / f"{name}-{form}.npz".replace(" ", "-"), compact=compact)
        loaded[form], seconds = median_time(lambda: load_matte(path), repeats)
        if form == "compact":
            assert all(getattr(loaded[form], k).tobytes() == a.tobytes() for k, a in m.arrays().items()), "not exact"
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
        raw = sum(i.file_size for i in infos)
        everywhere = sum(i.compress_size for i in infos if i.filename in DENSE)
        boxes = int(np.sum(np.any(m.R != 0, axis=-1) & (m.A[..., 1] > m.A[..., 0])))
        size = path.stat().st_size
        cells[form] = f"| {name} | {form} | {size:,} | {everywhere:,} | {raw:,} | {seconds * 1e3:.1f} | {boxes:,} "
    # Both forms load into the same matte, which composites alike; the two mattes take turns, and each
    # keeps its best round, so a busy machine slows both alike.
    rates: dict[str, list[float]] = {"compact": [], "largest everywhere": []}
    for _ in range(ROUNDS):
        for form, got in rates.items():
            got.append(frame_rate(loaded[form], faces, texels, frames))
    fps = {"dense": "as compact", **{form: f"{max(got):.0f}" for form, got in rates.items()}}
    return [cells[form] + f"| {fps[form]} |" for form in forms]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the sphere at 64 x 64, few repeats (a smoke check)")
    parser.add_argument("--resolution", type=int, default=256, help="of the glass sphere (default 256)")
    parser.add_argument("--matte", type=Path, action="append", default=[], help="also this stored matte")
    parser.add_argument("--texels", type=int, default=512, help="texture side for --matte mattes (default 512)")
    args = parser.parse_args(argv)
    resolution = 64 if args.quick else args.resolution
    repeats, frames = (Repeats(3, 0.0), 20) if args.quick else (Repeats(5, 1.0), 100)
    with tempfile.TemporaryDirectory(prefix="bench-matte-size-") as tmp:
        root = Path(tmp)
        job, job_texels = main_job_matte(root)
        mattes = {f"glass sphere {resolution}": (sphere_matte(resolution), resolution), "main job": (job, job_texels)}
        mattes.update({str(p): (load_matte(p), args.texels) for p in args.matte})
        print(
            "| matte | form | bytes on disk | of which residual, direct, model | uncompressed | load (ms) | boxes "
            "| frames/s |\n|---|---|---|---|---|---|---|---|"
        )
        for name, (matte, texels) in mattes.items():
            codes = np.bincount(matte.model.ravel() & 127, minlength=4) if matte.model is not None else None
            print("\n".join(measure(name, matte, texels, root, repeats, frames)), flush=True)
            if codes is not None:
                print(f"|  | pixels: {codes[0]:,} background, {codes[1]:,} opaque, {codes[2]:,} box, "
                      f"{codes[3]:,} Gaussian of {matte.model.size:,} |  |  |  |  |  |  |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
