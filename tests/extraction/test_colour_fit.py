"""The colour fit of extraction.tiles: R and F from every photograph, on footprints its box does not match."""

import numpy as np

from extraction.extract import FacePhotos, extract_matte
from extraction.patterns import PatternSequence
from extraction.synthetic import box_photos


def _rectangles(rng, n, faces):
    """Per face and pixel a rectangle 2 to 7 texels a side, ``(faces, n, n, 4)`` in texture fractions."""
    lo, width = rng.integers(0, n - 9, (faces, n, n, 2)), rng.integers(2, 8, (faces, n, n, 2))
    return np.stack([lo[..., 0], lo[..., 0] + width[..., 0], lo[..., 1], lo[..., 1] + width[..., 1]], -1) / n


def _blurred_footprint_photos(rng, n, noise):
    """Photographs of footprints that are two boxes of half weight, one a texel right of the other.

    No box explains them exactly, as a real footprint's soft edges are not a
    box; the true ``R`` is still the total weight.
    """
    F = rng.uniform(0, 0.3, (n, n, 3))
    R = rng.uniform(0.4, 0.9, (1, n, n, 3))
    A = _rectangles(rng, n, 1)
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


def test_references_clipped_at_the_sensors_black_and_white_leave_r_unbiased():
    # A sensor clips the solids' white at 1 and black at 0, and the stripes' channels too: the noise held at
    # the clip moves their means 0.4 sigma inwards (0.008 at 0.02), and R from them is 1.6% too large.
    rng = np.random.default_rng(3)
    n, noise = 32, 0.02
    alpha = np.zeros((n, n))
    alpha[:, 12:] = 1.0  # a background on the left, where the noise is measured
    F = rng.uniform(0.15, 0.3, (n, n, 3)) * alpha[..., None]  # the object's own photographs stay off the clip
    R = rng.uniform(0.4, 0.6, (1, n, n, 3)) * alpha[..., None]
    A = _rectangles(rng, n, 1)
    seq = PatternSequence(n)
    (face,) = box_photos(seq, F, alpha, R, A * alpha[None, ..., None])

    def sensor(photos):
        return {k: np.clip(v + rng.normal(0, noise, v.shape), 0, 1).astype(np.float32) for k, v in photos.items()}

    matte = extract_matte(seq, [FacePhotos("back", sensor(face.objects), sensor(face.references))])
    inside = np.zeros((n, n), bool)
    inside[:, 16:] = True  # clear of the silhouette's boundary band
    error = (matte.R[0] - R[0])[inside]
    assert abs(float(np.mean(error))) < 0.001  # 0.008 with the clipped means
    assert abs(float(np.mean((matte.F - F)[inside]))) < 0.001  # -0.004


def test_a_faint_sidedrop_reflection_is_kept_and_noise_invents_fewer_through_the_backdrops_black():
    # The sidedrop's line through the backdrop's all-black colour has one unknown: R with less noise, and
    # boxes judged by that R against what the search's choice of interval costs.
    rng = np.random.default_rng(11)
    n, noise = 32, 0.02
    alpha = np.zeros((n, n))
    alpha[:, 8:] = 1.0
    F = rng.uniform(0.1, 0.2, (n, n, 3)) * alpha[..., None]
    R = np.zeros((2, n, n, 3))
    R[0] = rng.uniform(0.5, 0.8, (n, n, 3)) * alpha[..., None]
    seen = np.zeros((n, n), bool)
    seen[::2, 8:] = True  # a faint reflection of the sidedrop in every other row
    R[1][seen] = 0.08
    A = _rectangles(rng, n, 2) * (R.max(axis=-1) > 0)[..., None]
    seq = PatternSequence(n)

    def sensor(photos):
        if photos is None:
            return None
        return {k: np.clip(v + rng.normal(0, noise, v.shape), 0, 1).astype(np.float32) for k, v in photos.items()}

    faces = box_photos(seq, F, alpha, R, A, faces=("back", "left"))
    matte = extract_matte(seq, [FacePhotos(f.name, sensor(f.objects), sensor(f.references)) for f in faces])
    box = matte.A[1, ..., 1] > matte.A[1, ..., 0]
    inside = np.zeros((n, n), bool)
    inside[:, 10:] = True  # clear of the boundary band
    assert np.mean(box[seen & inside]) > 0.95
    assert np.mean(box[~seen & inside]) < 0.12  # 0.18 with the boxes judged by R from the solids
    error = (matte.R[1] - R[1])[seen & inside & box]
    # The solids alone: (C - C') / (S - S'), noise sigma sqrt 2 over a gap of 1.
    assert float(np.sqrt(np.mean(error**2))) < 0.6 * noise * np.sqrt(2)  # 0.70 of it through the sidedrop's own line


def test_pin_to_black_recovers_r_through_an_exact_black_and_drops_what_does_not_pay():
    from extraction.tiles import pin_to_black

    m = np.array([1.0, 0.0, 1, 0, 1, 1, 0, 0, 1, 0])[None, :, None].repeat(3, axis=2)  # the texture over the box
    black, R = np.full((2, 3), 0.1), np.array([[0.3, 0.2, 0.1], [0.0, 0.0, 0.0]])
    y = black[:, None] + R[:, None] * m
    k = m.shape[1]
    weight = np.ones((2, 3))
    sums = np.stack([0.5 * weight, weight, y.sum(1), (y * y).sum(1), (y * m).sum(1), m.sum(1).repeat(2, 0),
                     (m * m).sum(1).repeat(2, 0)], axis=1)  # the colour fit's own estimate: 0.5, weight 1
    r, residual, unexplained, keep = pin_to_black(
        np.zeros((2, 3)), sums, black, photos=k, variance=1e-4, penalty=10.0
    )
    np.testing.assert_allclose(r[0], R[0], atol=1e-6)  # the exact line outweighs the fit's estimate
    assert keep.tolist() == [True, False] and np.all(r[1] == 0)
    assert residual.max() < 1e-10 and not unexplained.any()
