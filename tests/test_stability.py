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
    rig = VirtualRig("glass-sphere", resolution=40, spp=4, camera=VirtualCamera(noise=noise, gamma=2.2), seed=1)
    session = simulate_session(rig, tmp_path / "s", sequence=PatternSequence(40))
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
