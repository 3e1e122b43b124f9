"""The backdrop prepared band by band: the same preparation and matte as from whole photographs."""

from __future__ import annotations

import concurrent.futures

import numpy as np
import pytest

from envmatte.errors import ExtractionError
from extraction import extract as extract_module
from extraction.extract import extract_matte, prepare
from extraction.patterns import PatternSequence
from extraction.synthetic import box_photos
from extraction.windows import FaceFrames

FIELDS = ("F", "alpha", "R", "A", "residual")


class ArrayFrame:
    """A photograph in memory posing as a frame that reads itself."""

    def __init__(self, image: np.ndarray) -> None:
        self.image = image

    @property
    def shape(self) -> tuple[int, int]:
        return self.image.shape[:2]

    def whole(self) -> np.ndarray:
        return self.image.copy()

    def at(self, pixels: np.ndarray) -> np.ndarray:
        return self.image.reshape(-1, 3)[pixels]


def _frames(face) -> FaceFrames:
    def wrap(photos):
        return None if photos is None else {name: ArrayFrame(image) for name, image in photos.items()}

    return FaceFrames(name=face.name, objects=wrap(face.objects), references=wrap(face.references))


@pytest.fixture(scope="module")
def scene():
    """A disk of box-model pixels over the backdrop and one sidedrop, 24 x 32 pixels."""
    rng = np.random.default_rng(3)
    h, w = 24, 32
    y, x = np.mgrid[:h, :w]
    inside = ((x - 16) ** 2 + (y - 12) ** 2 <= 60)[..., None]
    lo = rng.integers(0, 16, (2, h, w, 2))
    hi = lo + rng.integers(1, 9, (2, h, w, 2))
    A = np.stack([lo[..., 0], hi[..., 0], lo[..., 1], hi[..., 1]], axis=-1) / 32 * inside
    R = rng.uniform(0.2, 0.6, (2, h, w, 3)) * inside
    seq = PatternSequence(32)
    photos = box_photos(
        seq, 0.1 * inside * np.ones(3), inside[..., 0] * 1.0, R, A, faces=("back", "left"), noise=0.002, rng=rng
    )
    return seq, photos


def test_bands_over_a_pool_prepare_what_the_whole_photographs_do(scene, monkeypatch):
    seq, photos = scene
    whole = prepare(seq, photos[0])
    monkeypatch.setattr(extract_module, "PREPARE_PIXELS", 5 * 32)  # five rows a band: five bands
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        banded = prepare(seq, _frames(photos[0]), executor=pool)
    assert np.array_equal(banded.labels, whole.labels) and np.any(whole.labels != 0)
    # The sensor clip's share is measured in each band (extraction.coverage.unclipped_squares), so the noise
    # variance depends on the bands, a little; what ran them does not change it.
    assert banded.variance == pytest.approx(whole.variance, rel=0.02) and banded.threshold == whole.threshold
    serial = prepare(seq, _frames(photos[0]))
    assert serial.variance == banded.variance
    assert np.array_equal(banded.empty, whole.empty)
    for a, b in zip(banded.axes, whole.axes):  # the sums over rows are added band after band
        np.testing.assert_allclose(a.prefix, b.prefix, rtol=1e-12)
    # The empty model's residual of a background pixel, summed directly.
    back = np.flatnonzero(whole.labels.ravel() == 0)[:5]
    refs, objs = photos[0].references, photos[0].objects
    direct = np.mean([np.sum((objs[p.name].reshape(-1, 3)[back] - refs[p.name].reshape(-1, 3)[back]) ** 2, axis=1)
                      for p in seq], axis=0)
    np.testing.assert_allclose(whole.empty[back], direct, rtol=1e-6)


def test_frames_in_bands_give_the_matte_of_the_photographs_in_memory_in_the_same_bands(scene, monkeypatch):
    seq, photos = scene
    monkeypatch.setattr(extract_module, "PREPARE_PIXELS", 7 * 32)
    in_memory = extract_matte(seq, photos)
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        framed = extract_matte(seq, [_frames(face) for face in photos], executor=pool)
    for name in FIELDS:
        assert np.array_equal(getattr(framed, name), getattr(in_memory, name)), name


def test_a_band_that_reads_nan_names_the_photograph(scene, monkeypatch):
    seq, photos = scene
    frames = _frames(photos[0])
    spoilt = frames.objects["solid-1"].image.copy()
    spoilt[20, 3] = np.nan
    frames.objects["solid-1"] = ArrayFrame(spoilt)
    monkeypatch.setattr(extract_module, "PREPARE_PIXELS", 5 * 32)
    with pytest.raises(ExtractionError, match="object photograph of pattern 'solid-1' of face 'back' holds NaN"):
        prepare(seq, frames)


def test_a_band_whose_reference_reads_infinity_names_the_reference(scene, monkeypatch):
    seq, photos = scene
    frames = _frames(photos[0])
    spoilt = frames.references["stripe-x-2"].image.copy()
    spoilt[17, 7, 1] = np.inf
    frames.references["stripe-x-2"] = ArrayFrame(spoilt)
    monkeypatch.setattr(extract_module, "PREPARE_PIXELS", 5 * 32)
    with pytest.raises(ExtractionError, match="reference photograph of pattern 'stripe-x-2' of face 'back' holds NaN"):
        prepare(seq, frames)
