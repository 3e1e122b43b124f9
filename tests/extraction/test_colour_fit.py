"""The colour fit of extraction.tiles: R and F from every photograph, on footprints its box does not match."""

import numpy as np

from extraction.extract import FacePhotos, extract_matte
from extraction.patterns import PatternSequence
from extraction.synthetic import box_photos


def _blurred_footprint_photos(rng, n, noise):
    """Photographs of footprints that are two boxes of half weight, one a texel right of the other.

    No box explains them exactly, as a real footprint's soft edges are not a
    box; the true ``R`` is still the total weight.
    """
    F = rng.uniform(0, 0.3, (n, n, 3))
    R = rng.uniform(0.4, 0.9, (1, n, n, 3))
    lo = rng.integers(0, n - 9, (n, n, 2))
    width = rng.integers(2, 8, (n, n, 2))
    A = np.stack([lo[..., 0], lo[..., 0] + width[..., 0], lo[..., 1], lo[..., 1] + width[..., 1]], -1)[None] / n
    seq = PatternSequence(n)
    shifted = A + np.array([1, 1, 0, 0]) / n
    halves = [box_photos(seq, F / 2, np.ones((n, n)), R / 2, a)[0] for a in (A, shifted)]
    objects = {}
    for name in halves[0].objects:
        image = halves[0].objects[name] + halves[1].objects[name]
        objects[name] = (image + rng.normal(0, noise, image.shape)).astype(np.float32)
    references = {k: (v + rng.normal(0, noise, v.shape)).astype(np.float32) for k, v in halves[0].references.items()}
    return seq, [FacePhotos("back", objects, references)], R


def test_a_footprint_its_box_does_not_match_gets_r_with_less_noise_than_the_solids():
    rng = np.random.default_rng(7)
    n, noise = 32, 0.02
    seq, photos, R = _blurred_footprint_photos(rng, n, noise)
    matte = extract_matte(seq, photos)
    error = matte.R[0] - R[0]
    # The solids alone: (C - C') / (S - S') - 0, four photographs of noise sigma over a gap of 1,
    # sigma sqrt(2 (1 + R^2)) at R about 0.65.
    solids = noise * np.sqrt(2 * (1 + 0.65**2))
    rms = float(np.sqrt(np.mean(error**2)))
    assert rms < 0.6 * solids, (rms, solids)
    assert abs(float(np.mean(error))) < 0.1 * solids  # and without the mismatch's bias
