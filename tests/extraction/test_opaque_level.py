"""F of a pixel that sees no monitor: every photograph of every face shows it (extraction.tiles, extract.assemble)."""

import numpy as np

from extraction.extract import FacePhotos, extract_matte
from extraction.matte import OPAQUE
from extraction.patterns import PatternSequence
from extraction.synthetic import box_photos

N = 32
FACES = ("back", "left", "right")


def _opaque_object(rng, F_range):
    """An opaque object over the right three quarters, no monitor seen: ``F``, ``alpha``, ``R``, ``A``, inside."""
    alpha = np.zeros((N, N))
    alpha[:, 8:] = 1.0  # a background on the left, where the noise is measured
    F = rng.uniform(*F_range, (N, N, 3)) * alpha[..., None]
    inside = np.zeros((N, N), bool)
    inside[:, 10:] = True  # clear of the silhouette's boundary band
    return F, alpha, np.zeros((len(FACES), N, N, 3)), np.zeros((len(FACES), N, N, 4)), inside


def _extract(rng, faces, F, alpha, R, A, noise, clip):
    seq = PatternSequence(N)

    def sensor(photos):
        if photos is None:
            return None
        noisy = {k: v + rng.normal(0, noise, v.shape) for k, v in photos.items()}
        return {k: (np.clip(v, 0, 1) if clip else v).astype(np.float32) for k, v in noisy.items()}

    shot = box_photos(seq, F, alpha, R[: len(faces)], A[: len(faces)], faces=faces)
    return seq, extract_matte(seq, [FacePhotos(f.name, sensor(f.objects), sensor(f.references)) for f in shot])


def test_an_opaque_pixels_f_has_the_noise_of_the_mean_of_every_photograph_of_every_face():
    # Equation (3) takes F from the one photograph over the first solid: rms = the noise. Every photograph
    # of every face shows F alone, so its error falls as 1 / sqrt(photographs).
    rng = np.random.default_rng(5)
    noise = 0.02
    F, alpha, R, A, inside = _opaque_object(rng, (0.2, 0.6))
    for faces in (FACES[:1], FACES):
        seq, matte = _extract(rng, faces, F, alpha, R, A, noise, clip=False)
        opaque = inside & (matte.model == OPAQUE) & (matte.alpha == 1.0)
        assert np.mean(opaque[inside]) > 0.8  # noise invents a box at a few pixels (their F: the colour fit's)
        rms = float(np.sqrt(np.mean((matte.F - F)[opaque] ** 2)))
        expected = noise / np.sqrt(len(seq) * len(faces))  # 0.0058 of the backdrop's 12, 0.0033 of all 36
        assert 0.85 * expected < rms < 1.15 * expected, (faces, rms, expected)  # from one photograph: 0.017


def test_noise_invents_few_backdrop_boxes_on_an_opaque_object():
    # Each side of a box is the best of every interval the search tries, not a number fitted: judged as one
    # (BIC's ln n), noise kept a box at 17% of the pixels at camera noise 0.02.
    rng = np.random.default_rng(5)
    F, alpha, R, A, inside = _opaque_object(rng, (0.2, 0.6))
    _, matte = _extract(rng, FACES[:1], F, alpha, R, A, 0.02, clip=False)
    assert np.mean((matte.A[0, ..., 1] > matte.A[0, ..., 0])[inside]) < 0.1


def test_an_opaque_pixels_f_near_the_sensors_black_is_unbiased():
    # A dark object, F a quarter to three quarters of the noise above the sensor's black: a third of its
    # values clipped at 0, which lifts one photograph, or a plain mean, by 0.0025 here; the censored-normal
    # level of the mean of every photograph is unbiased.
    rng = np.random.default_rng(9)
    noise = 0.02
    F, alpha, R, A, inside = _opaque_object(rng, (0.005, 0.015))
    _, matte = _extract(rng, FACES, F, alpha, R, A, noise, clip=True)
    opaque = inside & (matte.model == OPAQUE) & (matte.alpha == 1.0)
    assert np.mean(opaque[inside]) > 0.6
    bias = float(np.mean((matte.F - F)[opaque]))
    assert abs(bias) < 0.0008, bias  # -0.0002; from one photograph +0.0025
