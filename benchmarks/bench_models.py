"""Per-pixel models against speed: extraction time per face and accuracy per scene, model and camera noise.

Run from the repository root::

    python benchmarks/bench_models.py            # 512 x 512 timing, every scene at 64, curves at 64
    python benchmarks/bench_models.py --quick    # 128 x 128 timing, three scenes at 64: a smoke check
    python benchmarks/bench_models.py --noise-loss glass-sphere   # the noise sweep's loss and where it sits (section 4)
    python benchmarks/bench_models.py --regions  # two boxes a pixel: the two-region pixels, every scene (section 5)
    python benchmarks/bench_models.py --rays --resolution 32   # rough glass and the sphere against rays a pixel (section 6)

The models (:mod:`extraction.tiles`):

- ``box``: one box per face with whole-texel sides (the extraction before
  sub-texel rectangles and model selection: ``subtexel=0, select=False``);
- ``sub-texel box``: its sides refined below a texel (``select=False``);
- ``selection``: the default, each pixel the least of background, opaque
  and sub-texel box that explains its photographs (BIC against the noise);
- ``selection with Gaussians``: and a Gaussian footprint per face where it
  fits better than the box (``gaussian=True``, the seed's section 5),
  composited with nested boxes (:mod:`compositing.footprints`);
- ``selection with two boxes``: and two boxes of a face where one leaves a
  pixel unexplained and two pay for themselves (``regions=True``, the
  seed's figure 9, :mod:`extraction.regions`);
- ``every model``: background, opaque, box, Gaussian and two boxes, each
  pixel the least that explains it (``gaussian=True, regions=True``).

1. **Extraction time** of one backdrop face of synthetic box photographs in
   which every pixel is covered, per model, the median CPU seconds of a few
   rounds (each round every model once), and its ratio to ``box`` (model
   selection must cost at most 3 times it). That face is noiseless and its
   rectangles' sides are no eighths of a texel: what the stored sides leave
   (:func:`extraction.regions.rounding`) is all that one box leaves, so two
   boxes are searched almost nowhere.
2. **Accuracy** of every scene per model, scored as the accuracy table is
   (``rigd.evaluate.score``), at 16 rays a pixel but rough glass at
   :data:`SCENE_SPP` (section 6): mean PSNR over the smooth backgrounds and over
   the checker, and where the squared error sits over the smooth
   backgrounds: the silhouette (pixels the object only partly covers), the
   rims (covered pixels within three pixels of it) and the interior.
3. **Curves**: PSNR against extraction time over the stripe levels, per
   model at the default camera noise and, for ``selection``, per camera
   noise, on the sweep scenes; drawn as ``models_vs_time.png`` (matplotlib)
   with a CSV and JSON of every point, in the output directory.
4. **Where the noise costs** (``--noise-loss SCENE``, alone): the dB that
   ``selection`` loses from the quietest camera to the noisiest (the
   issue's noise sweep: at most 3 dB on the glass sphere), then the matte
   of the noisiest photographs with members taken from the quietest one's
   (:func:`noise_loss`).
5. **Two regions a pixel** (``--regions``, alone): per scene, PSNR over the
   pixels whose traced transport has two or more separated regions of the
   backdrop (:meth:`~drivers.virtual.transport.LightTransport.regions`) and
   over the whole object, per model, with how many pixels took two boxes
   and how many of those truly see two regions, and the CPU seconds of
   the extraction (:func:`two_regions`).
6. **Rays a pixel** (``--rays``, alone): rough glass and the glass sphere
   per model at 16 to 1024 rays a pixel (:data:`RAYS`), PSNR and where
   the error sits (:func:`ray_counts`). The truth is traced with the same
   rays as the photographs, so a lobe of a few spikes is what the models
   must fit and what they are scored against.
7. **Slanted footprints** (``--slant``, alone): where the glass sphere's
   light comes from per region, by the surfaces its traced paths met and
   the face they ended on; how slanted the traced backdrop footprints are
   (their correlation) and how often the neighbours' rectangles give the
   slant's sign; PSNR and the checker's squared error per region with the
   boxes, with the slanted ones split, and with the traced coverage as
   the silhouette's alpha; the truth's own sampling against a truth of
   :data:`REFERENCE_SPP` rays (:func:`sphere_light`); then every scene per
   model, PSNR with the boxes as they are and split, from the same
   captures (:func:`slant_table`). ``--spp N``: the sphere alone, at N
   rays a pixel.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import importlib.util
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from bench_core import FACES, Captured, Repeats, capture, median_time, synthetic_backdrop
from compositing.footprints import render
from drivers.virtual.backgrounds import SMOOTH
from drivers.virtual.camera import VirtualCamera
from drivers.virtual.rig import VirtualRig
from drivers.virtual.scenes import scene_names
from envmatte.errors import EnvMatteError
from extraction.extract import extract_matte
from extraction.matte import TWO_BOXES, UNEXPLAINED, EnvironmentMatte
from extraction.patterns import PatternSequence, full_levels
from extraction.settings import ExtractionSettings
from rigd.evaluate import environments, finer, footprint_correlation, object_mask, psnr, score, truth

MODELS = {
    "box": ExtractionSettings(subtexel=0, select=False),
    "sub-texel box": ExtractionSettings(select=False),
    "selection": ExtractionSettings(),
    "selection with Gaussians": ExtractionSettings(gaussian=True),
    "selection with two boxes": ExtractionSettings(regions=True),
    "every model": ExtractionSettings(gaussian=True, regions=True),
}
#: The models of the two-region table (section 5).
REGION_MODELS = ("box", "selection", "selection with Gaussians", "selection with two boxes", "every model")
NOISES = (0.002, 0.006, 0.02)
SWEEP_SCENES = ("glass-sphere", "magnifier", "rough-glass")
SPP = 16
#: Scenes scored at more rays a pixel: rough glass's traced lobe is a few spikes at 16, which no footprint model
#: fits and the truth then holds; from 1024 its box and selection figures move by 0.1 dB (section 6).
SCENE_SPP = {"rough-glass": 1024}
RAYS_NOTE = f"{SPP} rays a pixel ({', '.join(f'{k} {v}' for k, v in SCENE_SPP.items())})"
#: The ray-count table (section 6): scenes, rays a pixel and models.
RAY_SCENES = ("rough-glass", "glass-sphere")
RAYS = (16, 64, 256, 1024)
RAY_MODELS = ("box", "selection", "selection with Gaussians", "selection with two boxes", "every model")
DEFAULT_OUTPUT = Path(__file__).resolve().parent / "out"


@dataclass(frozen=True)
class Point:
    scene: str
    model: str
    noise: float
    levels: int
    seconds: float  # extraction, all three faces
    smooth_db: float
    checker_db: float
    silhouette: float  # shares of the squared error over the smooth backgrounds
    rims: float
    interior: float


def regions(rig: VirtualRig) -> dict[str, np.ndarray]:
    """The object's pixels split into the silhouette, the rims and the interior, ``(H, W) bool`` each."""
    inside = object_mask(rig)
    silhouette = inside & (rig.transport.coverage < 1.0)
    solid = (rig.transport.coverage >= 1.0).astype(np.uint8)
    rims = inside & ~silhouette & (cv2.erode(solid, np.ones((7, 7), np.uint8), borderValue=1) == 0)
    return {"silhouette": silhouette, "rims": rims, "interior": inside & ~silhouette & ~rims}


def point(rig: VirtualRig, sequence: PatternSequence, shots: Captured, model: str, noise: float) -> Point:
    matte, seconds = median_time(lambda: extract_matte(sequence, shots.photos, MODELS[model]), Repeats(1, 0.0))
    scores, _ = score(rig, matte, shots.baseline)
    parts = regions(rig)
    error = np.zeros(rig.shape)
    for name, env in environments(rig.faces, rig.texture_resolution).items():
        if name in SMOOTH:
            error += np.sum((render(matte, finer(env)) - truth(rig, env)) ** 2, axis=-1)
    total = sum(float(error[m].sum()) for m in parts.values()) or 1.0
    share = {k: float(error[m].sum()) / total for k, m in parts.items()}

    def mean(names) -> float:
        return float(np.mean([s.matte_db for s in scores if s.background in names]))

    return Point(rig.scene.name, model, noise, sequence.levels, seconds, mean(SMOOTH), mean(("checker",)), **share)


def rig_of(scene: str, resolution: int, noise: float, spp: int | None = None) -> VirtualRig:
    spp = spp or SCENE_SPP.get(scene, SPP)
    return VirtualRig(scene, resolution=resolution, spp=spp, faces=FACES, camera=VirtualCamera(noise=noise, gamma=2.2))


def timings(resolution: int, rounds: int) -> dict[str, float]:
    """Median CPU seconds of one fully covered backdrop face per model, the models taken in turn each round
    (so a change of the machine's load falls on all of them alike)."""
    sequence = PatternSequence(resolution)
    photos = synthetic_backdrop(sequence)
    extract_matte(sequence, photos, MODELS["every model"])  # numba compiles on first call
    seconds: dict[str, list[float]] = {name: [] for name in MODELS}
    for _ in range(rounds):
        for name, settings in MODELS.items():
            start = time.process_time()
            extract_matte(sequence, photos, settings)
            seconds[name].append(time.process_time() - start)
    return {name: float(np.median(s)) for name, s in seconds.items()}


def timing_table(seconds: dict[str, float]) -> str:
    rows = [f"| {name} | {s:.2f} | {s / seconds['box']:.2f}x |" for name, s in seconds.items()]
    return "\n".join(["| model | CPU seconds | against box |", "|---|---|---|", *rows])


def accuracy(scenes: Sequence[str], resolution: int) -> list[Point]:
    points = []
    for scene in scenes:
        rig = rig_of(scene, resolution, NOISES[0])
        sequence = PatternSequence(resolution)
        shots = capture(rig, sequence)
        points += [point(rig, sequence, shots, model, NOISES[0]) for model in MODELS]
        print(f"accuracy {scene}: done", flush=True)
    return points


def curves(scenes: Sequence[str], resolution: int, noises: Sequence[float]) -> list[Point]:
    points = []
    for scene in scenes:
        rig = rig_of(scene, resolution, noises[0])
        for noise in noises:
            rig.camera.noise = noise
            for levels in range(3, full_levels(resolution) + 1):
                sequence = PatternSequence(resolution, levels=levels)
                try:
                    shots = capture(rig, sequence)
                except EnvMatteError as error:  # e.g. the engine's frame checks refusing a very noisy frame
                    print(f"skipped {scene} at noise {noise}, {levels} levels: {error}", flush=True)
                    continue
                models = MODELS if noise == noises[0] else ("selection",)
                points += [point(rig, sequence, shots, model, noise) for model in models]
        print(f"curves {scene}: done", flush=True)
    return points


def chart(points: Sequence[Point], path: Path, resolution: int) -> None:
    """PSNR against extraction time: a row per scene, smooth backgrounds left, checker right."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(dict.fromkeys(p.scene for p in points))
    fig, axes = plt.subplots(len(scenes), 2, figsize=(12, 4 * len(scenes)), squeeze=False)
    base = min(p.noise for p in points)
    series = [(m, base) for m in MODELS] + [("selection", n) for n in sorted({p.noise for p in points}) if n != base]
    for scene, row in zip(scenes, axes):
        for ax, field in zip(row, ("smooth_db", "checker_db")):
            for model, noise in series:
                pts = sorted((p for p in points if p.scene == scene and p.model == model and p.noise == noise),
                             key=lambda p: p.levels)
                style = "o-" if noise == base else "^--"
                ax.plot([p.seconds for p in pts], [getattr(p, field) for p in pts], style, label=f"{model}, noise {noise:g}")
                if pts:
                    ax.annotate(f"{pts[-1].levels} lv", (pts[-1].seconds, getattr(pts[-1], field)), fontsize=7,
                                xytext=(4, 2), textcoords="offset points")
            ax.set_xscale("log")
            ax.set_title(f"{scene}: {'smooth backgrounds' if field == 'smooth_db' else 'checker'}", fontsize=10)
            ax.set_ylabel("PSNR over the object (dB)")
            ax.grid(True, which="both", alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("extraction time, three faces (s, log scale); points: stripe levels 3..")
    axes[0][0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"Models against extraction time, {resolution} x {resolution}, {RAYS_NOTE}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table(points: Sequence[Point]) -> str:
    head = "| scene | model | smooth (dB) | checker (dB) | error: silhouette / rims / interior |"
    rows = [
        f"| {p.scene} | {p.model} | {p.smooth_db:.1f} | {p.checker_db:.1f} | "
        f"{p.silhouette:.0%} / {p.rims:.0%} / {p.interior:.0%} |"
        for p in points
    ]
    return "\n".join([head, "|---|---|---|---|---|", *rows])


def noise_loss(scene: str, resolution: int) -> str:
    """Where ``selection`` loses between the lowest and the highest noise: a table of swaps.

    The matte of the noisiest photographs composited with some of its
    members taken from the quietest one's: the dB a member gets back is the
    loss it carries (members interact: ``F`` is solved with ``alpha`` and
    ``R``). Also the squared error over the smooth backgrounds per region.
    """
    rig = rig_of(scene, resolution, NOISES[0])
    sequence = PatternSequence(resolution)
    mattes = {}
    for noise in (NOISES[0], NOISES[-1]):
        rig.camera.noise = noise
        shots = capture(rig, sequence)
        mattes[noise] = (extract_matte(sequence, shots.photos, MODELS["selection"]), shots.baseline)
    (quiet, _), (noisy, baseline) = mattes[NOISES[0]], mattes[NOISES[-1]]
    parts = regions(rig)
    envs = {name: env for name, env in environments(rig.faces, rig.texture_resolution).items() if name in SMOOTH}
    truths = {name: truth(rig, env) for name, env in envs.items()}
    rows, dbs = [], []
    swaps = (
        (), ("alpha",), ("F",), ("R",), ("A",), ("F", "R"), ("F", "R", "A"), ("alpha", "F", "R"), ("alpha", "F", "R", "A"),
    )  # fmt: skip
    for swap in swaps:
        arrays = {**noisy.arrays(), **{k: getattr(quiet, k) for k in swap}}
        matte = EnvironmentMatte(**arrays, faces=noisy.faces)
        scores, _ = score(rig, matte, baseline)
        error = sum(np.sum((render(matte, finer(env)) - truths[name]) ** 2, axis=-1) for name, env in envs.items())
        shares = " / ".join(f"{float(error[m].sum()) / len(envs):.3f}" for m in parts.values())
        db = np.mean([s.matte_db for s in scores if s.background in SMOOTH])
        dbs.append(db)
        rows.append(f"| {', '.join(swap) or 'none'} | {db:.2f} | {shares} |")
    head = f"| members from noise {NOISES[0]} | smooth (dB) | squared error: silhouette / rims / interior |"
    noisy_db, quiet_db = dbs[0], dbs[-1]  # no member swapped, and all of them: the quietest matte itself
    loss = (
        f"selection over the smooth backgrounds: {quiet_db:.2f} dB at noise {NOISES[0]}, "
        f"{noisy_db:.2f} dB at {NOISES[-1]}: {quiet_db - noisy_db:.2f} dB lost\n\n"
    )
    return loss + "\n".join([head, "|---|---|---|", *rows])


def scored_capture(scene: str, resolution: int, spp: int | None = None):
    """``scene``'s rig, its pattern sequence and captured photographs, the test environments and their truths."""
    rig = rig_of(scene, resolution, NOISES[0], spp)
    sequence = PatternSequence(resolution)
    shots = capture(rig, sequence)
    envs = environments(rig.faces, rig.texture_resolution)
    return rig, sequence, shots, envs, {name: truth(rig, env) for name, env in envs.items()}


def two_regions(scenes: Sequence[str], resolution: int) -> str:
    """Section 5: per scene and model, PSNR over the two-region pixels and over the object (a markdown table)."""
    rows = []
    for scene in scenes:
        rig, sequence, shots, envs, truths = scored_capture(scene, resolution)
        inside = object_mask(rig)
        two = inside & (rig.transport.regions(rig.faces[0]) >= 2)
        for model in REGION_MODELS:
            start = time.process_time()
            matte = extract_matte(sequence, shots.photos, MODELS[model])
            seconds = time.process_time() - start
            images = {name: render(matte, finer(env)) for name, env in envs.items()}

            def mean(mask: np.ndarray, names: Sequence[str]) -> float:
                if not mask.any():
                    return float("nan")
                return float(np.mean([psnr(images[n], truths[n], mask) for n in names]))

            chosen = (matte.model & ~np.uint8(UNEXPLAINED)) == TWO_BOXES
            rows.append(
                f"| {scene} | {model} | {int(two.sum())} of {int(inside.sum())} | {mean(two, SMOOTH):.1f} / "
                f"{mean(two, ('checker',)):.1f} | {mean(inside, SMOOTH):.1f} / {mean(inside, ('checker',)):.1f} | "
                f"{int(chosen.sum())} ({int((chosen & two).sum())}) | {seconds:.2f} |"
            )
        print(f"two regions {scene}: done", flush=True)
    head = ("| scene | model | two-region pixels | two-region pixels: smooth / checker (dB) | "
            "object: smooth / checker (dB) | two boxes (on two-region pixels) | extraction, CPU (s) |")  # fmt: skip
    return "\n".join([head, "|---|---|---|---|---|---|---|", *rows])


def ray_counts(scenes: Sequence[str], resolution: int, counts: Sequence[int]) -> str:
    """Section 6: per scene, model and rays a pixel, PSNR and where the error sits (a markdown table)."""
    rows = []
    for scene in scenes:
        for spp in counts:
            rig = rig_of(scene, resolution, NOISES[0], spp)
            sequence = PatternSequence(resolution)
            shots = capture(rig, sequence)
            for model in RAY_MODELS:
                p = point(rig, sequence, shots, model, NOISES[0])
                rows.append(
                    f"| {scene} | {spp} | {model} | {p.smooth_db:.1f} | {p.checker_db:.1f} | "
                    f"{p.silhouette:.0%} / {p.rims:.0%} / {p.interior:.0%} |"
                )
            print(f"rays {scene} {spp}: done", flush=True)
    head = "| scene | rays a pixel | model | smooth (dB) | checker (dB) | error: silhouette / rims / interior |"
    return "\n".join([head, "|---|---|---|---|---|---|", *rows])


#: Rays a pixel of the truth that section 7 holds the benchmark's truth against.
REFERENCE_SPP = 256
#: What a traced path met before it ended, by the surfaces it crossed (a glass object's).
PATHS = ("direct", "reflected", "through", "internal")


def labelled_deposits(rig: VirtualRig) -> dict[str, np.ndarray]:
    """Every ray end of ``rig``'s trace: ``pixel``, ``face`` (-1 the room), ``texel``, RGB ``weight`` and
    ``path``, the index in :data:`PATHS` of the surfaces it met (none, one, two, more).

    Traces the scene again with the tracer's escape step wrapped, which ends each generation's rays
    (generation ``g`` has met ``g`` surfaces).
    """
    from drivers.virtual import tracer
    from drivers.virtual.geometry import hit_monitors

    ends, generation = [], [0]
    batch, escape = tracer._trace_batch, tracer._escape

    def each_batch(*args, **kwargs):
        generation[0] = 0
        return batch(*args, **kwargs)

    def each_escape(rays, resolution, room, tally):
        face, texel = hit_monitors(rays.o, rays.d, tally.faces, resolution, tally.shapes)
        ends.append((np.full(len(face), min(generation[0], 3)), rays.pixel, face, texel, rays.w / rig.spp))
        generation[0] += 1
        return escape(rays, resolution, room, tally)

    tracer._trace_batch, tracer._escape = each_batch, each_escape
    try:
        tracer.trace(rig.scene, rig.shape, rig.texture_resolution, rig.spp, rig.faces, rig.seed)
    finally:
        tracer._trace_batch, tracer._escape = batch, escape
    return dict(zip(("path", "pixel", "face", "texel", "weight"), (np.concatenate(k) for k in zip(*ends))))


def sphere_light(resolution: int, spp: int) -> str:
    """Section 7: the glass sphere's light per region and path, its footprints' slant, the checker's error."""
    from compositing.slant import slanted

    rig, sequence, shots, envs, truths = scored_capture("glass-sphere", resolution, spp)
    matte = extract_matte(sequence, shots.photos, MODELS["selection"])
    parts = regions(rig)
    ends = labelled_deposits(rig)
    names = ("room", *rig.faces)
    lines = ["| region | pixels | light a pixel by path and face (of 1) |", "|---|---|---|"]
    for region, mask in parts.items():
        inside = mask.ravel()[ends["pixel"]]
        light = np.bincount(
            (ends["path"] * len(names) + ends["face"] + 1)[inside], weights=ends["weight"].mean(axis=1)[inside],
            minlength=len(PATHS) * len(names),
        ) / mask.sum()
        cells = [f"{PATHS[k // len(names)]} {names[k % len(names)]} {x:.3f}" for k, x in enumerate(light) if x >= 0.005]
        lines.append(f"| {region} | {int(mask.sum())} | {', '.join(cells)} |")
    rho = footprint_correlation(rig, rig.faces[0])
    split = slanted(matte)
    halves = np.zeros(rig.shape, bool) if split.A2 is None else split.A2[0, ..., 1] > split.A2[0, ..., 0]
    down = halves & (split.A2[0, ..., 2] > split.A[0, ..., 2]) if split.A2 is not None else halves  # below the first
    rims = parts["rims"]
    agree = np.mean((np.sign(rho) > 0)[halves & rims] == down[halves & rims]) if np.any(halves & rims) else np.nan
    sides = np.stack([matte.A[0, ..., 1] - matte.A[0, ..., 0], matte.A[0, ..., 3] - matte.A[0, ..., 2]], axis=-1)
    lines += [
        "",
        f"rims: the backdrop's rectangles {' x '.join(f'{x:.2f}' for x in np.median(sides[rims], axis=0) * resolution)} "
        f"texels at the median; their traced footprints' |correlation| quartiles "
        f"{' / '.join(f'{q:.2f}' for q in np.percentile(np.abs(rho[rims]), [25, 50, 75]))}; "
        f"{int((halves & rims).sum())} of {int(rims.sum())} split, the neighbours' diagonal the traced one's at "
        f"{agree:.0%} of them; {int((halves & parts['interior']).sum())} of {int(parts['interior'].sum())} "
        "interior pixels split",
        "",
        "| composite | smooth (dB) | checker (dB) | checker's squared error: silhouette / rims / interior |",
        "|---|---|---|---|",
    ]
    mask = object_mask(rig)
    traced_alpha = dataclasses.replace(matte, alpha=np.where(parts["silhouette"], rig.transport.coverage, matte.alpha))
    errors = []
    for label, m, slant in (
        ("boxes", matte, False), ("slanted boxes split", matte, True),
        ("split, alpha the traced coverage on the silhouette", traced_alpha, True),
    ):  # fmt: skip
        images = {name: render(m, finer(env), slant=slant) for name, env in envs.items()}
        errors.append(np.sum((images["checker"] - truths["checker"]) ** 2, axis=-1))
        shares = " / ".join(f"{errors[-1][r].sum() / 3:.3f}" for r in parts.values())
        smooth = np.mean([psnr(images[name], truths[name], mask) for name in SMOOTH])
        lines.append(f"| {label} | {smooth:.2f} | {psnr(images['checker'], truths['checker'], mask):.2f} | {shares} |")
    tilt = np.abs(rho)
    bands = [(0.0, 0.3), (0.3, 0.6), (0.6, 1.01)]
    held = [errors[0][rims & (tilt >= lo) & (tilt < hi)].sum() / errors[0][rims].sum() for lo, hi in bands]
    lines += [
        "",
        f"rims: `R` on the backdrop {matte.R[0][rims].mean():.3f} against the traced "
        f"{rig.transport.face_weight(rig.faces[0])[rims].mean():.3f} (means); the boxes' checker error by the "
        "traced |correlation| " + ", ".join(f"{lo:g} to {min(hi, 1):g}: {h:.0%}" for (lo, hi), h in zip(bands, held)),
    ]
    if spp < REFERENCE_SPP:  # what the truth's own sampling leaves to any model of a pixel's area
        finer_truth = truth(rig_of("glass-sphere", resolution, NOISES[0], REFERENCE_SPP), envs["checker"])
        lines.append(
            f"\nthe truth at {spp} rays a pixel against the truth at {REFERENCE_SPP}, over the checker: "
            f"{psnr(truths['checker'], finer_truth, mask):.2f} dB"
        )
    return "\n".join(lines)


def slant_table(scenes: Sequence[str], resolution: int) -> str:
    """Section 7: per scene and model, PSNR smooth / checker with the boxes as they are and split."""
    rows = []
    for scene in scenes:
        rig, sequence, shots, envs, truths = scored_capture(scene, resolution)
        mask = object_mask(rig)
        for model in RAY_MODELS[:4]:
            matte = extract_matte(sequence, shots.photos, MODELS[model])
            cells = []
            for slant in (False, True):
                db = {name: psnr(render(matte, finer(env), slant=slant), truths[name], mask) for name, env in envs.items()}
                cells.append((float(np.mean([db[n] for n in SMOOTH])), db["checker"]))
            (a, b), (c, d) = cells
            rows.append(f"| {scene} | {model} | {a:.2f} / {b:.2f} | {c:.2f} / {d:.2f} | {c - a:+.2f} / {d - b:+.2f} |")
        print(f"slant {scene}: done", flush=True)
    head = "| scene | model | boxes: smooth / checker (dB) | slanted split | difference |"
    return "\n".join([head, "|---|---|---|---|---|", *rows])


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="128 x 128 timing, three scenes at 64 (a smoke check)")
    parser.add_argument("--resolution", type=int, default=64, help="of the accuracy table and curves (default 64)")
    parser.add_argument("-o", "--output", type=Path, default=DEFAULT_OUTPUT, help="where the chart, CSV and JSON go")
    parser.add_argument(
        "--noise-loss", metavar="SCENE", help=f"only where SCENE loses from noise {NOISES[0]} to {NOISES[-1]}"
    )
    parser.add_argument("--regions", action="store_true", help="only the two-region pixels of every scene (section 5)")
    parser.add_argument("--rays", action="store_true", help="only the ray-count table of rough glass and the sphere (section 6)")
    parser.add_argument("--slant", action="store_true", help="only the glass sphere's light and slanted boxes (section 7)")
    parser.add_argument("--spp", type=int, help=f"with --slant: the glass sphere alone, at SPP rays a pixel (else {SPP})")
    args = parser.parse_args(argv)
    if args.slant:
        n, spp = args.resolution, args.spp or SPP
        print(f"## The glass sphere at {n} x {n}, {spp} rays a pixel, camera noise {NOISES[0]}\n")
        print(sphere_light(n, spp))
        if args.spp is None:
            print(f"\n## Slanted boxes split, every scene at {n} x {n}, {RAYS_NOTE}, camera noise {NOISES[0]}\n")
            print(slant_table(tuple(scene_names()), n))
        return 0
    n = args.resolution
    sections = {  # flag: the one table it prints, its title
        "rays": (f"Rays a pixel at {n} x {n}, camera noise {NOISES[0]}", lambda: ray_counts(RAY_SCENES, n, RAYS)),
        "regions": (
            f"Two regions a pixel at {n} x {n}, {RAYS_NOTE}, camera noise {NOISES[0]}",
            lambda: two_regions(tuple(scene_names()), n),
        ),
        "noise_loss": (
            f"{args.noise_loss} at {n} x {n}: noise {NOISES[-1]}, members from {NOISES[0]}",
            lambda: noise_loss(args.noise_loss, n),
        ),
    }
    for flag, (title, make) in sections.items():
        if getattr(args, flag):
            print(f"## {title}\n")
            print(make())
            return 0
    face, resolution = (128, 64) if args.quick else (512, args.resolution)
    scenes = SWEEP_SCENES if args.quick else tuple(scene_names())
    seconds = timings(face, 1 if args.quick else 3)
    print(f"## Extraction of one {face} x {face} face, every pixel covered (median CPU seconds)\n")
    print(timing_table(seconds))
    points = accuracy(scenes, resolution)
    print(f"\n## Accuracy at {resolution} x {resolution}, {RAYS_NOTE}, camera noise {NOISES[0]}\n")
    print(table(points))
    swept = curves(SWEEP_SCENES[:2] if args.quick else SWEEP_SCENES, resolution, NOISES)
    args.output.mkdir(parents=True, exist_ok=True)
    rows = [asdict(p) for p in points + swept]
    with open(args.output / "models_vs_time.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (args.output / "models_vs_time.json").write_text(json.dumps({"timing": seconds, "points": rows}, indent=1))
    if importlib.util.find_spec("matplotlib") is None:
        print("chart not drawn (it needs matplotlib: pip install -e '.[bench]')")
    else:
        chart(swept, args.output / "models_vs_time.png", resolution)
        print(f"\nwrote {args.output / 'models_vs_time.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
