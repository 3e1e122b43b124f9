"""Stability where the methods fail, on the virtual rig against the ray tracer's ground truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drivers.virtual.camera import VirtualCamera
from drivers.virtual.rig import VirtualRig
from extraction.patterns import PatternSequence
from extraction.settings import ExtractionSettings
from compositing.composite import composite
from extraction.matte import UNEXPLAINED
from rigd.evaluate import environments, evaluate_scene, finer, object_mask
from rigd.extract import extract_session
from rigd.simulate import simulate_session

pytestmark = pytest.mark.slow


def test_more_stripe_levels_never_cost_accuracy_on_the_magnifier_over_the_checker(tmp_path):
    """The magnifier's pixels see half a texel: at full levels whole-texel rectangles snap to one texel
    where the footprint straddles a checker square's edge, and the composite lost 8 dB to 5 levels."""

    def checker(levels: int, **settings) -> float:
        scores, _, _ = evaluate_scene(
            "magnifier", tmp_path / f"{levels}-{settings}", resolution=64, spp=4, levels=levels,
            settings=ExtractionSettings(**settings),
        )
        return {s.background: s.matte_db for s in scores}["checker"]

    figures = [checker(levels) for levels in (4, 5, 6)]
    for k in range(1, len(figures)):
        assert figures[k] >= max(figures[:k]) - 0.5, figures
    assert figures[-1] > checker(6, subtexel=0) + 5.0


@pytest.mark.parametrize("noise", [0.002, 0.006, 0.02])
def test_under_camera_noise_extraction_stays_finite_flags_what_it_cannot_explain_and_keeps_to_the_silhouette(
    tmp_path, noise
):
    rig = VirtualRig("glass-sphere", resolution=64, spp=4, camera=VirtualCamera(noise=noise, gamma=2.2))
    session = simulate_session(rig, tmp_path / "s", sequence=PatternSequence(64))
    matte = extract_session(session)
    for name, array in matte.arrays().items():
        assert np.all(np.isfinite(array)), name
    silhouette = (rig.transport.coverage > 0).astype(np.uint8)
    near = cv2.dilate(silhouette, np.ones((5, 5), np.uint8)) > 0  # the silhouette plus two pixels
    assert not np.any((matte.alpha > 0) & ~near)
    assert np.mean(matte.alpha[silhouette > 0] > 0) > 0.95
    # The pixels no model explains are flagged, and they are where the composite is worst.
    env = environments(rig.faces, rig.texture_resolution)["sky"]
    error = np.mean((composite(matte, finer(env)) - rig.ground_truth(env)) ** 2, axis=-1)
    inside, flagged = object_mask(rig), matte.model >= UNEXPLAINED
    assert 0.02 < np.mean(flagged[inside]) < 0.6
    assert error[inside & flagged].mean() > 2.0 * error[inside & ~flagged].mean()
    assert not np.any(flagged & ~inside & (matte.alpha == 0))


def _box_session(rng):
    """Box-model photographs of a disc of glass (one rectangle a pixel) in the middle of the frame."""
    from extraction.synthetic import box_photos

    n = 32
    y, x = np.mgrid[:n, :n]
    inside = np.hypot(x - n / 2 + 0.5, y - n / 2 + 0.5) < 11
    alpha = inside.astype(np.float64)
    F = 0.05 * alpha[..., None] * np.ones(3)
    R = 0.8 * alpha[None, ..., None] * np.ones(3)
    lo = rng.integers(0, n - 6, (n, n, 2)) / n
    A = (np.concatenate([lo[..., :1], lo[..., :1] + 5 / n, lo[..., 1:], lo[..., 1:] + 3 / n], axis=-1) * inside[..., None])[None]
    seq = PatternSequence(n)
    return seq, box_photos(seq, F, alpha, R, A, noise=0.003, rng=rng), inside


def _clipped(image):
    return np.minimum(image, 0.6)


def _shifted(image):
    return np.roll(image, 1, axis=1)


def _blurred(image):
    return cv2.GaussianBlur(image, (5, 5), 1.0)


@pytest.mark.parametrize("spoil", [_clipped, _shifted, _blurred], ids=["exposure-clipped", "misregistered", "blurred"])
def test_a_spoilt_photograph_is_survived_and_its_pixels_flagged(spoil):
    """Clipping at 60% of white, one stripe frame shifted by a pixel, or one blurred: finite, and flagged."""
    from extraction.extract import extract_matte

    seq, (face,), inside = _box_session(np.random.default_rng(3))
    clean = extract_matte(seq, [face])
    names = {_clipped: list(face.objects), _shifted: [p.name for p in seq.stripes("x")], _blurred: ["stripe-x-0"]}
    for name in names[spoil]:
        face.objects[name] = spoil(face.objects[name]).astype(np.float32)
    matte = extract_matte(seq, [face])
    for name, array in matte.arrays().items():
        assert np.all(np.isfinite(array)), name
    # A shifted frame contradicts the others where the picture changes: at the silhouette. Elsewhere a
    # frame of uniform glass shifted is another consistent box, which no test can tell from the truth.
    edge = inside & ~(cv2.erode(inside.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
    where = edge if spoil is _shifted else inside
    flagged, before = (np.mean(m.model[where] >= UNEXPLAINED) for m in (matte, clean))
    assert before < 0.05 and flagged > before + 0.2, (before, flagged)


def test_very_rough_glass_is_flagged_where_a_magnifier_is_not(tmp_path):
    flagged = {}
    for scene in ("rough-glass", "magnifier"):
        _, matte, rig = evaluate_scene(scene, tmp_path / scene, resolution=32, spp=16)
        flagged[scene] = float(np.mean(matte.model[object_mask(rig)] >= UNEXPLAINED))
    assert flagged["rough-glass"] > 0.8 and flagged["magnifier"] < 0.3, flagged
