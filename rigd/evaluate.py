"""Accuracy on the virtual rig: composites against the simulator's ground truth.

The ground truth is the ray-traced light transport of the scene shown new
environments that were never displayed during capture; the environment-matte
composite and the traditional alpha composite (``F + (1 - alpha) B`` from the
same two solid photographs) are both scored by PSNR over the object's pixels.

Both are composited over the test environments at :data:`SUPERSAMPLE` times
the monitors' resolution, each texel repeated: the same light the monitor
would show, so the truth is unchanged, while a matte's sub-texel rectangles
select the fractions of texels they see (the paper's remedy for magnifying
objects, storing textures finer than the backdrop). A matte of whole-texel
rectangles composites exactly as over the monitors' own resolution.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import cv2
import numpy as np

from compositing.composite import alpha_composite, composite
from compositing.footprints import render
from drivers.virtual.backgrounds import BACKGROUNDS, background
from drivers.virtual.camera import VirtualCamera
from drivers.virtual.realism import Realism
from drivers.virtual.rig import VirtualRig
from extraction.matte import EnvironmentMatte, load_matte
from extraction.patterns import PatternSequence
from extraction.settings import ExtractionSettings
from rigd.extract import alpha_baseline, extract_session
from rigd.session import Session
from rigd.simulate import calibrate_rig, simulate


def psnr(image: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB over ``mask``, peak 1.

    Parameters
    ----------
    image, truth : ndarray of shape (H, W, 3)
    mask : ndarray of shape (H, W), bool
    """
    err = (np.asarray(image, np.float64) - np.asarray(truth, np.float64))[mask]
    mse = float(np.mean(err**2)) if err.size else 0.0
    return float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)


#: Exposure of the realistic camera in scored sessions: an ideal monitor's white at 80% of full scale,
#: where its shoulder has not yet rolled off and a measured response is still valid.
HEADROOM = 0.8


def truth(rig: VirtualRig, environment: Mapping[str, np.ndarray]) -> np.ndarray:
    """The object over a new environment, in the units a matte of ``rig`` composites in.

    A texture-aligned rig's matte is in the ideal monitors' light: the ray
    tracer's radiance. A camera-frame matte is linear, un-mixed into the
    backdrop's primaries and flat-fielded (1 is the backdrop's white above its
    black, as each pixel sees it), and a new environment is linear light in
    each monitor's own primaries (1 its white above its black): so each face
    emits ``primaries @ texture`` and the radiance is taken into the
    backdrop's primaries. Vignetting, the camera's response and cross-talk
    and the monitors' gamma and black are what calibration must remove; they
    are not in the truth.

    Parameters
    ----------
    environment : mapping of face name to (N, N, 3) float
        Linear textures.

    Returns
    -------
    (H, W, 3) float32
    """
    if rig.realism is None:
        return rig.ground_truth(environment)
    primaries = {face: np.asarray(rig.realism.monitor(face).primaries, np.float64) for face in rig.faces}
    emitted = {face: np.asarray(image, np.float64) @ primaries[face].T for face, image in environment.items()}
    radiance = rig.ground_truth(emitted).astype(np.float64)
    return (radiance @ np.linalg.inv(primaries[rig.faces[0]]).T).astype(np.float32)


#: How much finer than the monitors' texels test environments are composited (module notes).
SUPERSAMPLE = 8


def finer(environment: Mapping[str, np.ndarray], factor: int = SUPERSAMPLE) -> dict[str, np.ndarray]:
    """Each face's texture with every texel repeated ``factor`` times along both axes: the same picture.

    Examples
    --------
    >>> finer({"back": np.arange(2.0).reshape(1, 2, 1)}, 2)["back"][..., 0].tolist()
    [[0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 1.0, 1.0]]
    """
    return {face: np.repeat(np.repeat(image, factor, axis=0), factor, axis=1) for face, image in environment.items()}


def environments(faces: tuple[str, ...], resolution: int) -> dict[str, dict[str, np.ndarray]]:
    """New environments, one per background: it goes on the backdrop, the next ones on the sidedrops."""
    names = list(BACKGROUNDS)
    images = {name: background(name, resolution) for name in names}
    return {
        name: {face: images[names[(k + i) % len(names)]] for i, face in enumerate(faces)}
        for k, name in enumerate(names)
    }


def footprint_correlation(rig: VirtualRig, face: str) -> np.ndarray:
    """The correlation of the columns and rows of each pixel's traced footprint on ``face``: its texels'
    centres weighted by their transport (the channels' mean), ``(H, W) float64``; 0 where it has no spread
    along either axis. Near 1 (-1) where the light lies along the diagonal from the top left (bottom left).
    """
    n = rig.texture_resolution
    weight = sum(rig.transport.matrices[face]).astype(np.float64) / 3.0
    v, u = np.divmod(np.arange(n * n, dtype=np.float64), n)
    total = np.maximum(np.asarray(weight.sum(axis=1)).ravel(), 1e-30)

    def mean(x: np.ndarray) -> np.ndarray:
        return (weight @ x) / total

    mu, mv = mean(u), mean(v)
    cuu, cvv, cuv = mean(u * u) - mu**2, mean(v * v) - mv**2, mean(u * v) - mu * mv
    spread = (cuu > 1e-9) & (cvv > 1e-9)
    rho = np.where(spread, cuv / np.sqrt(np.where(spread, cuu * cvv, 1.0)), 0.0)
    return rho.reshape(rig.shape)


@dataclass(frozen=True)
class Score:
    """PSNR (dB over the object's pixels) of one scene over one environment."""

    background: str
    matte_db: float
    alpha_db: float

    @property
    def gain_db(self) -> float:
        return self.matte_db - self.alpha_db


def object_mask(rig: VirtualRig) -> np.ndarray:
    """Pixels where any traced ray met the object and that would see the backdrop without it, ``(H, W) bool``.

    A camera that sees more than the backdrop (the room, the side monitors)
    can matte the object only where the backdrop is behind it, as the paper
    crops its photographs to the backdrop.
    """
    on_backdrop = np.all(np.isfinite(rig.texture_coordinates()), axis=-1)
    return (rig.transport.coverage > 0) & on_backdrop


def score(
    rig: VirtualRig,
    matte: EnvironmentMatte,
    baseline: tuple[np.ndarray, np.ndarray],
) -> tuple[list[Score], dict[str, dict[str, np.ndarray]]]:
    """Score ``matte`` of ``rig``'s scene over every test environment.

    Parameters
    ----------
    baseline : (F, alpha)
        The traditional alpha matte from the same photographs, ``(H, W, 3)``
        and ``(H, W)``.

    Returns
    -------
    scores : list of Score
    images : dict of background name to {"alpha", "matte", "truth"} images
    """
    F_a, alpha_a = baseline
    mask = object_mask(rig)
    scores, images = [], {}
    for name, env in environments(rig.faces, rig.texture_resolution).items():
        expected = truth(rig, env)
        fine = finer(env)
        ours = render(matte, fine)
        theirs = alpha_composite(F_a, alpha_a, fine[rig.faces[0]], direct=matte.direct)
        scores.append(Score(name, psnr(ours, expected, mask), psnr(theirs, expected, mask)))
        images[name] = {"alpha": theirs, "matte": ours, "truth": expected}
    return scores, images


#: Column titles of the comparison sheet, and the images they show.
COLUMNS = (("alpha matte", "alpha"), ("environment matte", "matte"), ("ray-traced truth", "truth"))


_FONT, _SCALE = cv2.FONT_HERSHEY_SIMPLEX, 0.6


def _draw_text(sheet: np.ndarray, text: str, org: tuple[int, int], *, boxed: bool = True) -> None:
    """Draw ``text`` into a float image in place: white on a darkened box, or black (``boxed=False``).

    OpenCV draws text on 8-bit images only; its antialiased stroke becomes
    the coverage with which the ink covers the image.
    """
    if boxed:  # legible on any background, the checker included
        (w, h), base = cv2.getTextSize(text, _FONT, _SCALE, 1)
        x, y = org
        sheet[max(y - h - 4, 0):y + base + 2, max(x - 4, 0):x + w + 4] *= np.float32(0.25)
    mask = np.zeros(sheet.shape[:2], np.uint8)
    cv2.putText(mask, text, org, _FONT, _SCALE, 255, 1, cv2.LINE_AA)
    cover = (mask.astype(np.float32) / 255.0)[..., None]
    sheet *= 1.0 - cover
    if boxed:
        sheet += cover


def comparison_sheet(
    images: Mapping[str, Mapping[str, np.ndarray]],
    scores: Sequence[Score] | None = None,
    *,
    tile: int = 256,
) -> np.ndarray:
    """A labelled sheet: per background a row of (alpha composite | environment matte | ground truth).

    Column titles head the sheet; each row names its background on the truth
    and, given ``scores`` (in the order of ``images``), prints each
    composite's PSNR on it. Tiles are scaled to ``tile`` pixels square, so the
    text is legible whatever the capture resolution.

    Parameters
    ----------
    images : dict of background name to {"alpha", "matte", "truth"} images
        Each ``(H, W, 3)`` float, linear light.
    scores : list of Score, optional

    Returns
    -------
    ndarray of shape (header + rows * (tile + gap), 3 * tile + 2 * gap, 3), float32
        Linear light in [0, 1]; the gaps and header are white.
    """
    gap, header = 4, 32
    width = 3 * tile + 2 * gap
    sheet = np.ones((header + len(images) * (tile + gap), width, 3), np.float32)
    for c, (title, _) in enumerate(COLUMNS):
        (w, _), _ = cv2.getTextSize(title, _FONT, _SCALE, 1)
        _draw_text(sheet, title, (c * (tile + gap) + max((tile - w) // 2, 2), header - 10), boxed=False)
    for r, (name, parts) in enumerate(images.items()):
        top = header + r * (tile + gap)
        for c, (_, key) in enumerate(COLUMNS):
            source = np.clip(np.asarray(parts[key], np.float32), 0.0, 1.0)
            grow = tile >= source.shape[0]
            tile_image = cv2.resize(source, (tile, tile), interpolation=cv2.INTER_NEAREST if grow else cv2.INTER_AREA)
            left = c * (tile + gap)
            sheet[top:top + tile, left:left + tile] = tile_image
        _draw_text(sheet, name, (2 * (tile + gap) + 8, top + 24))
        if scores is not None:
            s = scores[r]
            for c, db in enumerate((s.alpha_db, s.matte_db)):
                _draw_text(sheet, f"PSNR {db:.1f} dB", (c * (tile + gap) + 8, top + tile - 10))
    return sheet


def evaluate_scene(
    scene: str,
    root: str | os.PathLike,
    *,
    resolution: int = 64,
    spp: int = 16,
    levels: int = 0,
    seed: int = 0,
    realism: Realism | None = None,
    camera_shape: tuple[int, int] | None = None,
    calibrated: bool = False,
    frame_code: bool = False,
    settings: ExtractionSettings | None = None,
    exposure: float | None = None,
):
    """Capture ``scene`` on the virtual rig into ``root``, extract it and score it.

    Goes the whole way a real session goes, run by the capture engine
    (:func:`rigd.simulate.simulate`): the capture plan, 16-bit PNG frames
    through a gamma camera, checksums, frame checks, linearisation,
    extraction face by face.

    Parameters
    ----------
    resolution : int
        Texels per side of the patterns, and of the texture-aligned camera.
    realism : Realism, optional
        A camera that sees the rig as a real one does (its pose, lens and
        sensor, the monitors' shapes and photometry): the session is then in
        the camera's frame and is registered before extraction.
    camera_shape : (H, W), optional
        That camera's image size; ``resolution`` square by default.
    calibrated : bool
        Calibrate the rig photometrically first (:func:`rigd.simulate.calibrate_rig`,
        stored beside ``root``) and record the measured response in the
        session, instead of the camera's declared one.
    frame_code : bool
        Show the frame code in the backdrop's margin (a posed camera sees it).
    settings : ExtractionSettings, optional
        Extract the stored session again with these (the engine extracts
        with the profile's, which carry only some of them).
    exposure : float, optional
        The ideal monitor's white as a fraction of the sensor's full scale:
        by default :data:`HEADROOM` for a camera with ``realism`` and 1 for
        the texture-aligned camera. Two captures compared for their frame
        alone take the same exposure, so the same read noise weighs the same.

    Returns
    -------
    scores : list of Score
    matte : EnvironmentMatte
    rig : VirtualRig
    """
    if realism is None:
        camera = VirtualCamera(gamma=2.2, exposure=1.0 if exposure is None else exposure, seed=seed)
        rig = VirtualRig(scene, resolution=resolution, spp=spp, camera=camera, seed=seed)
    else:
        shape = camera_shape or (resolution, resolution)
        rig = VirtualRig(scene, resolution=shape, texture_resolution=resolution, spp=spp, seed=seed, realism=realism)
        # As a technician exposes a rig: the brightest white well below clipping.
        rig.sensor.exposure = HEADROOM if exposure is None else exposure
    root = Path(root)
    sequence = PatternSequence(resolution, levels=levels, frame_code=frame_code)
    calibration = calibrate_rig(rig, root.parent, sequence=sequence).path if calibrated else None
    result = simulate(rig, root, sequence=sequence, calibration=calibration)
    session = Session.open(result.session)
    matte = load_matte(result.matte) if settings is None else extract_session(session, settings)
    scores, _ = score(rig, matte, alpha_baseline(session))
    return scores, matte, rig


def accuracy_table(results: Mapping[str, list[Score]]) -> str:
    """Markdown table of PSNR per scene and background, matte against alpha-only."""
    names = [s.background for s in next(iter(results.values()))]
    head = "| scene | " + " | ".join(f"{n} (matte / alpha)" for n in names) + " | worst gain |"
    rule = "|---|" + "---|" * (len(names) + 1)
    rows = [
        f"| {scene} | "
        + " | ".join(f"{s.matte_db:.1f} / {s.alpha_db:.1f}" for s in scores)
        + f" | {min(s.gain_db for s in scores):+.1f} dB |"
        for scene, scores in results.items()
    ]
    return "\n".join([head, rule, *rows])


@dataclass(frozen=True)
class DepthScore:
    """PSNR (dB over the object's pixels, mean over the smooth backgrounds) with the backdrop at a depth not captured.

    ``corrected``: the depth-corrected matte of the captured depths;
    ``there``: a matte captured at that very depth; ``single``: the matte of
    the first depth alone, composited as if the backdrop had not moved.
    """

    depth_mm: float
    corrected_db: float
    there_db: float
    single_db: float


def evaluate_depths(
    scene: str,
    root: str | os.PathLike,
    *,
    captured_mm: Sequence[float] = (0.0, 120.0, 300.0),
    at_mm: Sequence[float] = (60.0, 150.0, 220.0, 380.0, 450.0),
    resolution: int = 32,
    spp: int = 16,
    seed: int = 0,
):
    """Capture ``scene`` with the backdrop at each of ``captured_mm``, join the mattes, and score it at ``at_mm``.

    ``captured_mm`` is in the order of a profile's ``stage.depths_mm``: near,
    far, or near, third, far (:func:`rigd.depths.join_depths`).

    Each depth is a session of its own on the texture-aligned virtual rig
    (16-bit frames through a gamma camera, stored, read back, extracted);
    the truth at each depth of ``at_mm`` is the ray-traced light transport
    with the backdrop there. Composites are over the backgrounds made
    :data:`SUPERSAMPLE` times finer (:func:`finer`), as in :func:`score`.

    Returns
    -------
    scores : list of DepthScore
    matte : EnvironmentMatte
        The depth-corrected matte.
    rig : VirtualRig
        The rig at the first depth.
    """
    from compositing.depth import matte_at_depth
    from drivers.virtual.backgrounds import SMOOTH
    from rigd.depths import join_depths

    # The backdrop alone: moved back, it would uncover the sidedrops' fronts to light the matte never saw there.
    rig = VirtualRig(
        scene, resolution=resolution, spp=spp, faces=("back",), camera=VirtualCamera(gamma=2.2, seed=seed), seed=seed
    )
    sequence = PatternSequence(resolution)

    def matte_at(depth: float) -> EnvironmentMatte:
        return load_matte(simulate(rig.at_depth(depth), Path(root) / f"{depth:g}mm", sequence=sequence).matte)

    mattes = {float(d): matte_at(float(d)) for d in captured_mm}
    near = mattes[float(captured_mm[0])]
    joined = join_depths(mattes, list(mattes), texels=resolution, perspective_mm=rig.perspective_mm)
    mask = object_mask(rig)
    scores = []
    for depth in at_mm:
        there, moved = matte_at(float(depth)), rig.at_depth(float(depth))
        dbs = []
        for name in SMOOTH:
            env = environments(rig.faces, resolution)[name]
            expected, fine = moved.ground_truth(env), finer(env)
            dbs.append([
                psnr(render(matte_at_depth(joined, {rig.faces[0]: float(depth)}), fine), expected, mask),
                psnr(render(there, fine), expected, mask),
                psnr(render(near, fine), expected, mask),
            ])  # fmt: skip
        scores.append(DepthScore(float(depth), *np.mean(dbs, axis=0).tolist()))
    return scores, joined, rig
